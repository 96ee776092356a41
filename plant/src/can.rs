//! The plant on CAN, like a real vehicle: consumes `NEAT_Actuation`, publishes
//! `NEAT_VehicleSpeed` and `NEAT_DriverHeartbeat` every 20 ms and
//! `NEAT_RouteTarget` every 100 ms (their DBC cycle times), each with E2E
//! protection (CRC8 + alive counter) from `neat-can`.
//!
//! [`VehicleNode`] is the synchronous core, driven by explicit time (lockstep
//! tests feed it frames and call [`VehicleNode::poll`]); [`run`] drives it in
//! real time on any `neat-can` transport (virtual bus or SocketCAN).
//! [`NodeControls`] are atomics a test (or `neat-rt plant`) flips while the
//! node runs: driver inputs and fault injection on the published messages.

use crate::plant::Plant;
use crate::vehicle::Actuation;
use neat_can::spec::{ACTUATION, DRIVER_HEARTBEAT, ROUTE_TARGET, VEHICLE_SPEED};
use neat_can::{
    CanError, CanFrame, CanRx, CanTx, DriverHeartbeat, E2eConfig, E2eCounters, E2eReceiver,
    Message, RouteTarget, RuntimeState, RxEvent, VehicleSpeed,
};
use neat_models::limits::{MAX_SPEED_MPS, MAX_TARGET_M, MAX_YAW_RATE_RADPS, MIN_SPEED_MPS};
use std::sync::atomic::{AtomicBool, AtomicU8, Ordering};
use std::time::Duration;

/// Bit of [`NodeControls`] masks: `NEAT_VehicleSpeed`.
pub const MSG_SPEED: u8 = 1;
/// Bit of [`NodeControls`] masks: `NEAT_DriverHeartbeat`.
pub const MSG_HEARTBEAT: u8 = 2;
/// Bit of [`NodeControls`] masks: `NEAT_RouteTarget`.
pub const MSG_ROUTE_TARGET: u8 = 4;

/// Counter increment used by the "counter jumps" injection (beyond the
/// default maximum delta of 2).
pub const JUMP_DELTA: u8 = 5;

/// Driver inputs and fault injection, shared with the running node.
/// Every field is an atomic, so flipping one never blocks the node.
#[derive(Debug, Default)]
pub struct NodeControls {
    /// The driver asks for autonomous driving.
    pub engage_request: AtomicBool,
    /// The driver presses the brake pedal (the plant also brakes fully).
    pub brake_override: AtomicBool,
    /// The driver applies steering torque.
    pub steering_override: AtomicBool,
    /// The driver presses the accelerator pedal.
    pub accelerator_override: AtomicBool,
    /// Messages (`MSG_*` bits) not sent at all.
    pub mute: AtomicU8,
    /// Messages sent with a wrong CRC.
    pub corrupt_crc: AtomicU8,
    /// Messages sent with a frozen alive counter.
    pub freeze_counter: AtomicU8,
    /// Messages whose alive counter advances by [`JUMP_DELTA`] per frame.
    pub jump_counter: AtomicU8,
}

impl NodeControls {
    fn has(mask: &AtomicU8, msg: u8) -> bool {
        mask.load(Ordering::Relaxed) & msg != 0
    }

    /// Sets or clears `msg` bits in `mask`.
    pub fn set(mask: &AtomicU8, msg: u8, on: bool) {
        if on {
            mask.fetch_or(msg, Ordering::Relaxed);
        } else {
            mask.fetch_and(!msg, Ordering::Relaxed);
        }
    }
}

/// Behaviour of the vehicle node.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NodeConfig {
    /// E2E receiver settings for `NEAT_Actuation`.
    pub e2e: E2eConfig,
    /// Brake the vehicle applies by itself when it has no valid command to
    /// follow (runtime not engaged or not stopping, actuation timed out or
    /// faulty). A road vehicle would hand back to the driver; on a HIL bench
    /// there is no driver, so it holds the car.
    pub fallback_brake: f32,
}

impl Default for NodeConfig {
    fn default() -> Self {
        Self {
            e2e: E2eConfig::default(),
            fallback_brake: 1.0,
        }
    }
}

/// Counts of what the node did (saturating).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct NodeStats {
    /// Frames published.
    pub tx_frames: u64,
    /// Frames the transport refused (queue full, interface down).
    pub tx_errors: u64,
    /// Valid actuation frames received.
    pub actuation_ok: u64,
    /// Actuation frames refused (CRC, counter, range, DLC, ...).
    pub actuation_errors: u64,
    /// Frames with other identifiers (ignored).
    pub foreign_frames: u64,
    /// Error frames or receive errors from the transport.
    pub rx_errors: u64,
    /// Polls in which the fallback brake was applied instead of a command.
    pub fallback_polls: u64,
}

struct Publisher {
    counter: u8,
    next_due_us: u64,
    cycle_us: u64,
    bit: u8,
}

impl Publisher {
    fn new(cycle_ms: u32, bit: u8, start_us: u64) -> Self {
        Self {
            counter: 0,
            next_due_us: start_us,
            cycle_us: cycle_ms as u64 * 1000,
            bit,
        }
    }

    /// True when a frame is due at `now_us`; schedules the next one (never
    /// bursts to catch up after a stall).
    fn due(&mut self, now_us: u64) -> bool {
        if now_us < self.next_due_us {
            return false;
        }
        self.next_due_us += self.cycle_us;
        if self.next_due_us <= now_us {
            self.next_due_us = now_us + self.cycle_us;
        }
        true
    }

    fn seal<M: Message>(
        &mut self,
        msg: &M,
        c: &NodeControls,
    ) -> Result<Option<CanFrame>, CanError> {
        if NodeControls::has(&c.mute, self.bit) {
            return Ok(None);
        }
        let mut f = neat_can::encode(msg, self.counter)?;
        if !NodeControls::has(&c.freeze_counter, self.bit) {
            let step = if NodeControls::has(&c.jump_counter, self.bit) {
                JUMP_DELTA
            } else {
                1
            };
            self.counter = (self.counter + step) & 0x0f;
        }
        if NodeControls::has(&c.corrupt_crc, self.bit) {
            f.payload_mut()[0] ^= 0x5a;
        }
        Ok(Some(f))
    }
}

/// The vehicle as a CAN node (synchronous, allocation-free per call).
pub struct VehicleNode {
    plant: Plant,
    cfg: NodeConfig,
    start_us: u64,
    actuation_rx: E2eReceiver,
    last_command: Option<Actuation>,
    speed: Publisher,
    heartbeat: Publisher,
    target: Publisher,
    stats: NodeStats,
    following: bool,
}

fn clamp_f32(v: f64, lo: f64, hi: f64) -> f32 {
    if v.is_finite() {
        v.clamp(lo, hi) as f32
    } else {
        0.0
    }
}

impl VehicleNode {
    /// A node around `plant`, whose plant time 0 is monotonic time `start_us`.
    pub fn new(plant: Plant, cfg: NodeConfig, start_us: u64) -> Self {
        Self {
            plant,
            cfg,
            start_us,
            actuation_rx: E2eReceiver::new(&ACTUATION, cfg.e2e, start_us),
            last_command: None,
            speed: Publisher::new(VEHICLE_SPEED.cycle_ms, MSG_SPEED, start_us),
            heartbeat: Publisher::new(DRIVER_HEARTBEAT.cycle_ms, MSG_HEARTBEAT, start_us),
            target: Publisher::new(ROUTE_TARGET.cycle_ms, MSG_ROUTE_TARGET, start_us),
            stats: NodeStats::default(),
            following: false,
        }
    }

    /// The simulated vehicle.
    pub fn plant(&self) -> &Plant {
        &self.plant
    }

    /// Mutable access to the vehicle (e.g. to place it).
    pub fn plant_mut(&mut self) -> &mut Plant {
        &mut self.plant
    }

    /// What the node did so far.
    pub fn stats(&self) -> &NodeStats {
        &self.stats
    }

    /// E2E counts of the received actuation frames.
    pub fn actuation_counters(&self) -> &E2eCounters {
        self.actuation_rx.counters()
    }

    /// The last valid actuation command received, if any.
    pub fn last_command(&self) -> Option<Actuation> {
        self.last_command
    }

    /// True when the last poll followed the runtime's command (not the fallback).
    pub fn following_command(&self) -> bool {
        self.following
    }

    /// Handles one received frame at monotonic time `now_us`.
    pub fn receive(&mut self, frame: &CanFrame, now_us: u64) {
        if frame.id().raw() != ACTUATION.id as u32 {
            self.stats.foreign_frames = self.stats.foreign_frames.saturating_add(1);
            return;
        }
        match self.actuation_rx.receive::<Actuation>(frame, now_us) {
            Ok((cmd, _)) => {
                self.last_command = Some(cmd);
                self.stats.actuation_ok = self.stats.actuation_ok.saturating_add(1);
            }
            Err(_) => self.stats.actuation_errors = self.stats.actuation_errors.saturating_add(1),
        }
    }

    /// Counts a transport receive error or error frame.
    pub fn note_rx_error(&mut self) {
        self.stats.rx_errors = self.stats.rx_errors.saturating_add(1);
    }

    /// Advances the vehicle to `now_us`, picks the command to follow from
    /// now on, and hands every frame due at `now_us` to `send`.
    pub fn poll(
        &mut self,
        now_us: u64,
        controls: &NodeControls,
        mut send: impl FnMut(&CanFrame) -> Result<(), CanError>,
    ) {
        let plant_ns = now_us.saturating_sub(self.start_us).saturating_mul(1000);
        // Time never goes back here: now_us is monotonic and the plant only
        // moves in whole steps below it.
        let _ = self.plant.advance_to(plant_ns.max(self.plant.time_ns()));

        let _ = self.actuation_rx.poll(now_us);
        let brake_pedal = controls.brake_override.load(Ordering::Relaxed);
        let valid = self.actuation_rx.is_valid();
        let cmd = match self.last_command {
            Some(c)
                if valid && matches!(c.state, RuntimeState::Engaged | RuntimeState::SafeStop) =>
            {
                self.following = true;
                c
            }
            _ => {
                self.following = false;
                self.stats.fallback_polls = self.stats.fallback_polls.saturating_add(1);
                Actuation {
                    brake: self.cfg.fallback_brake,
                    ..Actuation::default()
                }
            }
        };
        let cmd = if brake_pedal {
            Actuation {
                throttle: 0.0,
                brake: 1.0,
                ..cmd
            }
        } else {
            cmd
        };
        // Decoded frames are range-checked by neat-can, so this only refuses
        // a bad fallback_brake; then the previous command stays.
        let _ = self.plant.set_command(cmd);

        let st = *self.plant.state();
        let mut out = |f: Result<Option<CanFrame>, CanError>, stats: &mut NodeStats| {
            if let Ok(Some(frame)) = f {
                match send(&frame) {
                    Ok(()) => stats.tx_frames = stats.tx_frames.saturating_add(1),
                    Err(_) => stats.tx_errors = stats.tx_errors.saturating_add(1),
                }
            }
        };
        if self.speed.due(now_us) {
            let msg = VehicleSpeed {
                speed_mps: clamp_f32(st.speed_mps, MIN_SPEED_MPS, MAX_SPEED_MPS),
                yaw_rate_radps: clamp_f32(
                    st.yaw_rate_rad_s,
                    -MAX_YAW_RATE_RADPS,
                    MAX_YAW_RATE_RADPS,
                ),
            };
            out(self.speed.seal(&msg, controls), &mut self.stats);
        }
        if self.heartbeat.due(now_us) {
            let msg = DriverHeartbeat {
                engage_request: controls.engage_request.load(Ordering::Relaxed),
                brake_pedal_override: brake_pedal,
                steering_override: controls.steering_override.load(Ordering::Relaxed),
                accelerator_override: controls.accelerator_override.load(Ordering::Relaxed),
            };
            out(self.heartbeat.seal(&msg, controls), &mut self.stats);
        }
        if self.target.due(now_us) {
            let t = self.plant.route_target_ego_m();
            let msg = RouteTarget {
                x_m: clamp_f32(t.x as f64, -MAX_TARGET_M, MAX_TARGET_M),
                y_m: clamp_f32(t.y as f64, -MAX_TARGET_M, MAX_TARGET_M),
            };
            out(self.target.seal(&msg, controls), &mut self.stats);
        }
    }
}

/// Shortest poll period of [`run`] (a shorter one, zero included, is raised to it).
pub const MIN_POLL_PERIOD: Duration = Duration::from_millis(1);

/// Longest poll period of [`run`] (a longer one is lowered to it).
pub const MAX_POLL_PERIOD: Duration = Duration::from_secs(1);

/// Runs `node` in real time on a transport until `stop` resolves: polls every
/// `poll_period` (use <= 5 ms so 20 ms messages keep their cycle within a few
/// ms; clamped to [`MIN_POLL_PERIOD`]..=[`MAX_POLL_PERIOD`]) and handles
/// frames as they arrive. `now_us` is the monotonic clock the
/// node was created on. Receive errors (interface down, error frames) are
/// counted and the node goes on; the SocketCAN transport reconnects itself.
/// `after_poll` sees the node after every poll (for telemetry).
#[allow(clippy::too_many_arguments)]
pub async fn run<T: CanTx, R: CanRx>(
    node: &mut VehicleNode,
    controls: &NodeControls,
    tx: &mut T,
    rx: &mut R,
    poll_period: Duration,
    now_us: impl Fn() -> u64,
    stop: impl std::future::Future<Output = ()>,
    mut after_poll: impl FnMut(&VehicleNode),
) {
    let poll_period = poll_period.clamp(MIN_POLL_PERIOD, MAX_POLL_PERIOD);
    let mut tick = tokio::time::interval(poll_period);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    tokio::pin!(stop);
    loop {
        tokio::select! {
            _ = &mut stop => break,
            _ = tick.tick() => {
                node.poll(now_us(), controls, |f| tx.try_send(f));
                after_poll(node);
            }
            ev = rx.recv() => match ev {
                Ok(RxEvent::Frame(f)) => node.receive(&f, now_us()),
                Ok(RxEvent::Error(_)) => node.note_rx_error(),
                Err(_) => {
                    node.note_rx_error();
                    // Interface down: do not spin; the tick keeps publishing
                    // attempts (counted as tx errors) meanwhile.
                    tokio::time::sleep(poll_period).await;
                }
            },
        }
    }
}

/// Runs `node` on SocketCAN interface `iface` (kernel filter: actuation
/// only) on its own single-threaded tokio runtime, for `duration` or until
/// SIGINT/SIGTERM. What `neat-rt plant` runs.
pub fn run_on_socketcan(
    iface: &str,
    node: &mut VehicleNode,
    controls: &NodeControls,
    duration: Option<Duration>,
    start: std::time::Instant,
    after_poll: impl FnMut(&VehicleNode),
) -> Result<(), CanError> {
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(|e| CanError::Io {
            op: "start tokio runtime",
            kind: e.kind(),
        })?;
    rt.block_on(async {
        let cfg =
            neat_can::socketcan_bus::SocketCanConfig::new(iface).with_filters_for([&ACTUATION]);
        let (mut tx, mut rx) = neat_can::socketcan_bus::open(&cfg)?;
        let stop = async {
            let mut term =
                tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()).ok();
            let term = async {
                match term.as_mut() {
                    Some(t) => {
                        t.recv().await;
                    }
                    None => std::future::pending::<()>().await,
                }
            };
            let limit = async {
                match duration {
                    Some(d) => tokio::time::sleep(d).await,
                    None => std::future::pending::<()>().await,
                }
            };
            tokio::select! {
                _ = tokio::signal::ctrl_c() => {}
                _ = term => {}
                _ = limit => {}
            }
        };
        let now_us = move || start.elapsed().as_micros() as u64;
        run(
            node,
            controls,
            &mut tx,
            &mut rx,
            Duration::from_millis(2),
            now_us,
            stop,
            after_poll,
        )
        .await;
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{PlantConfig, Route, VehicleParams};
    use neat_can::{decode, E2eSender};

    fn node() -> VehicleNode {
        let plant = Plant::new(
            VehicleParams::default(),
            PlantConfig::default(),
            Route::straight(200.0).unwrap(),
            None,
        )
        .unwrap();
        VehicleNode::new(plant, NodeConfig::default(), 1_000_000)
    }

    fn collect(n: &mut VehicleNode, now_us: u64, c: &NodeControls) -> Vec<CanFrame> {
        let mut v = Vec::new();
        n.poll(now_us, c, |f| {
            v.push(*f);
            Ok(())
        });
        v
    }

    #[test]
    fn publishes_at_dbc_rates_with_valid_e2e() {
        let mut n = node();
        let c = NodeControls::default();
        let mut frames = Vec::new();
        for k in 0..100u64 {
            // 1 s in 10 ms polls
            frames.extend(collect(&mut n, 1_000_000 + k * 10_000, &c));
        }
        let count = |id: u16| frames.iter().filter(|f| f.id().raw() == id as u32).count();
        assert_eq!(count(VEHICLE_SPEED.id), 50);
        assert_eq!(count(DRIVER_HEARTBEAT.id), 50);
        assert_eq!(count(ROUTE_TARGET.id), 10);
        let mut rx = E2eReceiver::new(&VEHICLE_SPEED, E2eConfig::default(), 1_000_000);
        for (i, f) in frames
            .iter()
            .filter(|f| f.id().raw() == VEHICLE_SPEED.id as u32)
            .enumerate()
        {
            rx.receive::<VehicleSpeed>(f, 1_000_000 + i as u64 * 20_000)
                .expect("valid speed frame");
        }
        let t = frames
            .iter()
            .find(|f| f.id().raw() == ROUTE_TARGET.id as u32)
            .unwrap();
        let (rt, _) = decode::<RouteTarget>(t).unwrap();
        assert!(rt.x_m.abs() < 0.01 && (rt.y_m + 8.0).abs() < 0.01, "{rt:?}");
    }

    #[test]
    fn follows_engaged_commands_and_falls_back_on_timeout() {
        let mut n = node();
        let c = NodeControls::default();
        let mut tx = E2eSender::starting_at(0);
        let go = neat_can::Actuation {
            steer: 0.0,
            throttle: 0.8,
            brake: 0.0,
            state: RuntimeState::Engaged,
        };
        let mut t = 1_000_000;
        for _ in 0..40 {
            // 2 s of commands every 50 ms
            n.receive(&tx.protect(&go).unwrap(), t);
            collect(&mut n, t, &c);
            t += 50_000;
        }
        assert!(n.following_command());
        let v = n.plant().state().speed_mps;
        assert!(v > 2.0, "speed {v}");
        // Silence: after 3 cycles (150 ms) the plant brakes by itself; 1 s
        // later it is slower than when the commands stopped.
        for _ in 0..100 {
            t += 10_000;
            collect(&mut n, t, &c);
        }
        assert!(!n.following_command());
        assert!(n.plant().state().speed_mps < v);
        assert!(n.stats().fallback_polls > 0);
        // Standby commands are not followed either.
        let standby = neat_can::Actuation {
            state: RuntimeState::Standby,
            ..go
        };
        for _ in 0..5 {
            n.receive(&tx.protect(&standby).unwrap(), t);
            collect(&mut n, t, &c);
            t += 50_000;
        }
        assert!(!n.following_command());
    }

    #[test]
    fn injections_break_e2e_as_asked() {
        let mut n = node();
        let c = NodeControls::default();
        NodeControls::set(&c.corrupt_crc, MSG_SPEED, true);
        NodeControls::set(&c.mute, MSG_ROUTE_TARGET, true);
        c.brake_override.store(true, Ordering::Relaxed);
        let f = collect(&mut n, 1_000_000, &c);
        assert!(f.iter().all(|f| f.id().raw() != ROUTE_TARGET.id as u32));
        let sp = f
            .iter()
            .find(|f| f.id().raw() == VEHICLE_SPEED.id as u32)
            .unwrap();
        assert!(decode::<VehicleSpeed>(sp).is_err(), "CRC must be wrong");
        let hb = f
            .iter()
            .find(|f| f.id().raw() == DRIVER_HEARTBEAT.id as u32)
            .unwrap();
        assert!(
            decode::<DriverHeartbeat>(hb)
                .unwrap()
                .0
                .brake_pedal_override
        );
        NodeControls::set(&c.corrupt_crc, MSG_SPEED, false);
        NodeControls::set(&c.freeze_counter, MSG_SPEED, true);
        let a = collect(&mut n, 1_020_000, &c);
        let b = collect(&mut n, 1_040_000, &c);
        let ctr = |v: &[CanFrame]| {
            let f = v
                .iter()
                .find(|f| f.id().raw() == VEHICLE_SPEED.id as u32)
                .unwrap();
            decode::<VehicleSpeed>(f).unwrap().1
        };
        assert_eq!(ctr(&a), ctr(&b), "frozen counter");
        NodeControls::set(&c.freeze_counter, MSG_SPEED, false);
        NodeControls::set(&c.jump_counter, MSG_SPEED, true);
        let d = collect(&mut n, 1_060_000, &c);
        let e = collect(&mut n, 1_080_000, &c);
        assert_eq!((ctr(&e) + 16 - ctr(&d)) % 16, JUMP_DELTA);
    }
}
