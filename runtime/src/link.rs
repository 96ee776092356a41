//! The vehicle link: the runtime's side of the CAN contract (`neat-can`).
//!
//! Received frames go through `neat_can::Inbox` (one E2E receiver per
//! message: CRC, alive counter, timeout) and update the latest vehicle
//! inputs; receiver health becomes [`Faults`]. Transmitted frames are sealed
//! by `neat_can::E2eSender`s. Everything here is allocation-free and driven by
//! explicit monotonic timestamps, so the same code runs in real time and in
//! lockstep simulation.

use crate::faults::Faults;
use crate::supervisor::{Actuation, State};
use neat_can::codec::{AnyMessage, DriverHeartbeat, RouteTarget, VehicleSpeed};
use neat_can::spec::{DRIVER_HEARTBEAT, ROUTE_TARGET, VEHICLE_SPEED};
use neat_can::{CanError, CanFrame, E2eConfig, E2eSender, FaultCause, Health, Inbox, RxEvent};

/// Latest supervised vehicle inputs.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct VehicleInputs {
    /// Speed, m/s (last valid frame).
    pub speed_mps: f32,
    /// Yaw rate, rad/s, counter-clockwise positive.
    pub yaw_rate_rps: f32,
    /// Route target point, metres, NEAT ego frame.
    pub target_m: [f32; 2],
    /// Driver heartbeat flags.
    pub heartbeat: DriverHeartbeat,
    /// Input faults (timeouts, E2E, bus).
    pub faults: Faults,
}

/// Counts of link events, for the status and telemetry.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct LinkCounters {
    /// Frames accepted.
    pub rx_ok: u64,
    /// Frames refused (E2E, range, unknown id).
    pub rx_errors: u64,
    /// Severe error frames ([`neat_can::BusErrorFrame::is_severe`]) and
    /// interface-down reports: each holds the bus fault.
    pub bus_errors: u64,
    /// Other error frames (lost arbitration, single bus errors, warnings,
    /// recovery): counted only.
    pub bus_notices: u64,
    /// Frames lost by a receive overrun.
    pub rx_lost: u64,
}

/// The runtime's end of the vehicle bus.
#[derive(Debug, Clone)]
pub struct VehicleLink {
    inbox: Inbox,
    inputs: VehicleInputs,
    actuation_tx: E2eSender,
    status_tx: E2eSender,
    camera_tx: E2eSender,
    bus_fault_until_us: u64,
    bus_down: bool,
    bus_hold_us: u64,
    counters: LinkCounters,
    /// Per input message (speed, route, heartbeat): a frame failed its
    /// checks since the message was last healthy (kept through a later
    /// timeout and its recovery, so the status still names the cause).
    invalid_since_valid: [bool; 3],
}

const INPUT_IDS: [u16; 3] = [VEHICLE_SPEED.id, ROUTE_TARGET.id, DRIVER_HEARTBEAT.id];
const INPUT_SPECS: [&neat_can::MessageSpec; 3] = [&VEHICLE_SPEED, &ROUTE_TARGET, &DRIVER_HEARTBEAT];

fn input_index(raw_id: u32) -> Option<usize> {
    INPUT_IDS.iter().position(|&id| u32::from(id) == raw_id)
}

impl VehicleLink {
    /// A link whose receivers start at `now_ns`. `bus_hold_ns`: how long a
    /// severe bus error frame keeps the `BUS_ERROR` fault set.
    pub fn new(cfg: E2eConfig, now_ns: u64, bus_hold_ns: u64) -> Self {
        Self {
            inbox: Inbox::for_node(neat_can::Node::Neat, cfg, now_ns / 1000),
            inputs: VehicleInputs::default(),
            actuation_tx: E2eSender::default(),
            status_tx: E2eSender::default(),
            camera_tx: E2eSender::default(),
            bus_fault_until_us: 0,
            bus_down: false,
            bus_hold_us: bus_hold_ns / 1000,
            counters: LinkCounters::default(),
            invalid_since_valid: [false; 3],
        }
    }

    /// Event counts.
    pub fn counters(&self) -> LinkCounters {
        self.counters
    }

    /// The inbox (per-message E2E counters).
    pub fn inbox(&self) -> &Inbox {
        &self.inbox
    }

    /// Handles one receive-path event observed at `now_ns`.
    pub fn on_event(&mut self, event: Result<RxEvent, CanError>, now_ns: u64) {
        let now_us = now_ns / 1000;
        match event {
            Ok(RxEvent::Frame(f)) => {
                // Any frame means the interface is up again.
                self.bus_down = false;
                let idx = input_index(f.id().raw());
                match self.inbox.on_frame(&f, now_us) {
                    Ok((msg, _)) => {
                        self.counters.rx_ok += 1;
                        // Only a healthy message forgets its bad frames: a
                        // frame accepted while recovering (e.g. the first one
                        // after a timeout, taken as initial whatever its
                        // counter) must not hide the cause from the status.
                        if let Some(i) = idx {
                            let healthy = self
                                .inbox
                                .receiver(INPUT_SPECS[i])
                                .is_some_and(|r| r.health() == Health::Valid);
                            if healthy {
                                self.invalid_since_valid[i] = false;
                            }
                        }
                        match msg {
                            AnyMessage::VehicleSpeed(VehicleSpeed {
                                speed_mps,
                                yaw_rate_radps,
                            }) => {
                                self.inputs.speed_mps = speed_mps;
                                self.inputs.yaw_rate_rps = yaw_rate_radps;
                            }
                            AnyMessage::RouteTarget(RouteTarget { x_m, y_m }) => {
                                self.inputs.target_m = [x_m, y_m];
                            }
                            AnyMessage::DriverHeartbeat(h) => self.inputs.heartbeat = h,
                            _ => {}
                        }
                    }
                    Err(_) => {
                        self.counters.rx_errors += 1;
                        if let Some(i) = idx {
                            self.invalid_since_valid[i] = true;
                        }
                    }
                }
            }
            Ok(RxEvent::Error(e)) => {
                let _ = self.inbox.on_error_frame(e);
                if e.is_severe() {
                    self.counters.bus_errors += 1;
                    self.bus_fault_until_us = now_us.saturating_add(self.bus_hold_us);
                } else {
                    // Lost arbitration, single bit errors, warnings: a busy bus, not a fault.
                    self.counters.bus_notices += 1;
                }
            }
            Err(CanError::InterfaceDown) => {
                self.counters.bus_errors += 1;
                self.bus_down = true;
            }
            Err(CanError::RxOverrun { lost }) => {
                self.counters.rx_lost = self.counters.rx_lost.saturating_add(lost);
            }
            Err(_) => self.counters.rx_errors += 1,
        }
    }

    /// Marks the interface up or down (from the transport's state).
    pub fn set_bus_down(&mut self, down: bool) {
        self.bus_down = down;
    }

    /// The inputs as of the last [`Self::inputs`] call, with the latest values
    /// received since (no timeout applied).
    pub fn last_inputs(&self) -> VehicleInputs {
        self.inputs
    }

    /// Applies timeouts at `now_ns` and returns the supervised inputs.
    pub fn inputs(&mut self, now_ns: u64) -> VehicleInputs {
        let now_us = now_ns / 1000;
        let _ = self.inbox.poll(now_us);
        let mut f = Faults::NONE;
        let table = [
            (&VEHICLE_SPEED, Faults::SPEED_TIMEOUT, Faults::SPEED_INVALID),
            (&ROUTE_TARGET, Faults::ROUTE_TIMEOUT, Faults::ROUTE_INVALID),
            (
                &DRIVER_HEARTBEAT,
                Faults::HEARTBEAT_TIMEOUT,
                Faults::HEARTBEAT_INVALID,
            ),
        ];
        for (i, (spec, timeout, invalid)) in table.into_iter().enumerate() {
            let health = self.inbox.receiver(spec).map(|r| r.health());
            if health != Some(Health::Valid) && self.invalid_since_valid[i] {
                f.insert(invalid);
            }
            match health {
                Some(Health::Valid) => {}
                // Not yet received counts as missing.
                Some(Health::Init) | Some(Health::Faulty(FaultCause::Timeout)) | None => {
                    f.insert(timeout)
                }
                Some(Health::Faulty(FaultCause::ConsecutiveErrors)) => f.insert(invalid),
            }
        }
        f.set_if(
            self.bus_down || now_us < self.bus_fault_until_us,
            Faults::BUS_ERROR,
        );
        self.inputs.faults = f;
        self.inputs
    }

    /// Seals an actuation frame for `a` (command and state).
    pub fn actuation_frame(&mut self, a: &Actuation) -> Result<CanFrame, CanError> {
        self.actuation_tx.protect(a)
    }

    /// Seals a runtime status frame.
    pub fn status_frame(
        &mut self,
        state: State,
        faults: Faults,
        deadline_misses: u64,
        perception_age_ms: u32,
        perception_latency_ms: u32,
        log_degraded: bool,
    ) -> Result<CanFrame, CanError> {
        self.status_tx.protect(&neat_can::codec::RuntimeStatus {
            state,
            fault_bits: (faults.0 & 0xFFFF) as u16,
            deadline_misses: deadline_misses.min(u32::MAX as u64) as u32,
            perception_age_ms: perception_age_ms.min(1023),
            perception_latency_ms: perception_latency_ms.min(1023),
            log_degraded,
        })
    }

    /// Seals a camera status frame from a snapshot of the cameras' health.
    pub fn camera_status_frame(
        &mut self,
        s: &neat_cameras::StatusSnapshot,
    ) -> Result<CanFrame, CanError> {
        self.camera_tx.protect(&neat_can::CameraStatus {
            faults: s.faults.map(|f| f.bits() & 0x3F),
            skew_01ms: s.skew_01ms,
            dropped_frames: (s.dropped % 256) as u8,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use neat_can::codec::DriverHeartbeat;

    const MS: u64 = 1_000_000;

    #[test]
    fn frozen_counter_stays_named_through_timeout_and_reinitial_frames() {
        let cfg = E2eConfig {
            max_consecutive_errors: 1,
            ..E2eConfig::default()
        };
        let mut link = VehicleLink::new(cfg, 0, 0);
        let hb = DriverHeartbeat::default();
        let mut t = 0;
        // Healthy heartbeat every 20 ms for 200 ms.
        for c in 0..10u8 {
            t += 20 * MS;
            let f = neat_can::encode(&hb, c).unwrap();
            link.on_event(Ok(RxEvent::Frame(f)), t);
        }
        assert!(!link.inputs(t).faults.contains(Faults::HEARTBEAT_INVALID));
        // Frozen counter: the same counter on every frame. Past the 60 ms
        // timeout the receiver takes one of them as initial again; the cause
        // must still be named at every tick.
        for k in 0..20 {
            t += 20 * MS;
            let f = neat_can::encode(&hb, 9).unwrap();
            link.on_event(Ok(RxEvent::Frame(f)), t);
            let faults = link.inputs(t).faults;
            assert!(
                faults.contains(Faults::HEARTBEAT_INVALID),
                "frame {k}: faults {faults}"
            );
        }
        // A healthy counter again: after recovery the fault clears.
        for c in 10..16u8 {
            t += 20 * MS;
            let f = neat_can::encode(&hb, c).unwrap();
            link.on_event(Ok(RxEvent::Frame(f)), t);
        }
        let faults = link.inputs(t).faults;
        assert!(
            !faults.contains(Faults::HEARTBEAT_INVALID)
                && !faults.contains(Faults::HEARTBEAT_TIMEOUT),
            "{faults}"
        );
    }

    #[test]
    fn only_severe_error_frames_hold_the_bus_fault() {
        use neat_can::BusErrorFrame as E;
        let hold = 200 * MS;
        let mut link = VehicleLink::new(E2eConfig::default(), 0, hold);
        let err = |class: u32, ctrl: u8| Ok(RxEvent::Error(E::new(class, ctrl)));
        // A busy bus: lost arbitration, single bus errors, a warning level.
        let mut t = 10 * MS;
        for e in [
            err(E::LOST_ARBITRATION, 0),
            err(E::PROTOCOL | E::BUS_ERROR, 0),
            err(E::CONTROLLER, E::CTRL_TX_WARNING),
            err(E::RESTARTED, 0),
        ] {
            link.on_event(e, t);
            assert!(!link.inputs(t).faults.contains(Faults::BUS_ERROR), "at {t}");
            t += MS;
        }
        assert_eq!(link.counters().bus_notices, 4);
        assert_eq!(link.counters().bus_errors, 0);
        // Error-passive: the fault holds for `hold`, then clears by itself.
        link.on_event(err(E::CONTROLLER, E::CTRL_TX_PASSIVE), t);
        assert!(link.inputs(t).faults.contains(Faults::BUS_ERROR));
        assert!(link
            .inputs(t + hold - MS)
            .faults
            .contains(Faults::BUS_ERROR));
        assert!(!link.inputs(t + hold).faults.contains(Faults::BUS_ERROR));
        // Bus-off likewise.
        t += 2 * hold;
        link.on_event(err(E::BUS_OFF, 0), t);
        assert!(link.inputs(t).faults.contains(Faults::BUS_ERROR));
        assert_eq!(link.counters().bus_errors, 2);
        assert_eq!(link.counters().bus_notices, 4);
    }
}
