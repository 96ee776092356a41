//! Unit tests of `control.rs`.

use super::*;
use neat_can::codec::{DriverHeartbeat, RouteTarget, VehicleSpeed};
use neat_can::{E2eSender, RxEvent};
use std::sync::atomic::AtomicU64;

const MS: u64 = 1_000_000;

/// A core fed by a scripted vehicle: speed and heartbeat every 20 ms,
/// route target every 100 ms (until `heartbeat_until_ns`), a fresh
/// straight-road perception result every tick.
struct Rig {
    core: ControlCore,
    speed: E2eSender,
    hb: E2eSender,
    route: E2eSender,
    t_ns: u64,
    tick: u64,
    /// The waypoints every perception result carries.
    wps: [[f32; 2]; 4],
    /// Report a full transmit queue to every tick.
    tx_overflow: bool,
    /// The last tick's faults.
    faults: Faults,
}

impl Rig {
    fn new() -> Self {
        Self {
            core: ControlCore::new(ControlParams::default(), &ControllerConfig::default(), 0),
            speed: E2eSender::default(),
            hb: E2eSender::default(),
            route: E2eSender::default(),
            t_ns: 0,
            tick: 0,
            wps: [[0.0, -3.0], [0.0, -6.0], [0.0, -9.0], [0.0, -12.0]],
            tx_overflow: false,
            faults: Faults::NONE,
        }
    }

    /// Runs until `end_ns` in 10 ms steps; returns the last tick's state and actuation.
    fn run(&mut self, end_ns: u64, engage: bool, heartbeat: bool) -> (State, f32, f32) {
        let d = AtomicU64::new(0);
        let mut log = RtLogger::disabled(&d);
        let mut last = (State::Init, 0.0, 0.0);
        while self.t_ns < end_ns {
            self.t_ns += 10 * MS;
            let t = self.t_ns;
            let link = self.core.link_mut();
            if t.is_multiple_of(20 * MS) {
                let f = self.speed.protect(&VehicleSpeed {
                    speed_mps: 3.0,
                    yaw_rate_radps: 0.0,
                });
                link.on_event(Ok(RxEvent::Frame(f.unwrap())), t);
                if heartbeat {
                    let h = DriverHeartbeat {
                        engage_request: engage,
                        ..Default::default()
                    };
                    link.on_event(Ok(RxEvent::Frame(self.hb.protect(&h).unwrap())), t);
                }
            }
            if t.is_multiple_of(100 * MS) {
                let r = RouteTarget {
                    x_m: 0.0,
                    y_m: -8.0,
                };
                link.on_event(Ok(RxEvent::Frame(self.route.protect(&r).unwrap())), t);
            }
            if t.is_multiple_of(50 * MS) {
                let p =
                    PerceptionResult::new(self.tick + 1, t - 10 * MS, t - 5 * MS, &self.wps, false);
                let input = TickInput {
                    tick: self.tick,
                    deadline_ns: t,
                    woke_ns: t,
                    overran: false,
                    perception: p,
                    perception_read_ns: t,
                    shutdown: false,
                    tx_overflow: self.tx_overflow,
                    task_failed: false,
                };
                let mut clock = || t;
                let (_, rec) = self.core.tick(&input, &mut clock, &mut log);
                self.faults = rec.faults;
                self.tick += 1;
                last = (self.core.state(), rec.throttle, rec.brake);
            }
        }
        last
    }
}

#[test]
fn camera_status_goes_out_with_each_status_frame_only_when_set() {
    let d = AtomicU64::new(0);
    let mut log = RtLogger::disabled(&d);
    let mut core = ControlCore::new(ControlParams::default(), &ControllerConfig::default(), 0);
    let tick = |core: &mut ControlCore, log: &mut RtLogger<'_>, k: u64| {
        let input = TickInput {
            tick: k,
            deadline_ns: k * 50 * MS,
            woke_ns: k * 50 * MS,
            overran: false,
            perception: PerceptionResult::NONE,
            perception_read_ns: k * 50 * MS,
            shutdown: false,
            tx_overflow: false,
            task_failed: false,
        };
        let t = k * 50 * MS;
        core.tick(&input, &mut || t, log).0
    };
    let ids = |f: &TickFrames| f.iter().map(|f| f.id().raw()).collect::<Vec<_>>();
    assert_eq!(ids(&tick(&mut core, &mut log, 0)), [0x120, 0x310]);
    let cams = std::sync::Arc::new(neat_cameras::SharedStatus::default());
    cams.set_faults([
        neat_cameras::CamFaults::STALLED | neat_cameras::CamFaults::RECOVERING,
        neat_cameras::CamFaults::default(),
        neat_cameras::CamFaults::GONE,
    ]);
    cams.set_skew_ns(3_250_000);
    core.set_camera_status(Some(cams));
    // Status ticks only (every `status_every` = 2).
    assert_eq!(ids(&tick(&mut core, &mut log, 1)), [0x120]);
    let frames = tick(&mut core, &mut log, 2);
    assert_eq!(ids(&frames), [0x120, 0x310, 0x320]);
    let (m, _) = neat_can::decode::<neat_can::CameraStatus>(&frames[2]).unwrap();
    assert_eq!(m.faults, [0b10_0010, 0, 0b1_0000]);
    assert_eq!(m.skew_01ms, 32);
}

#[test]
fn heartbeat_loss_while_engaged_is_a_safe_stop_and_its_return_no_new_press() {
    let mut r = Rig::new();
    assert_eq!(r.run(500 * MS, false, true).0, State::Standby);
    assert_eq!(r.run(1000 * MS, true, true).0, State::Engaged);
    // Heartbeat lost: timeout 60 ms, then the next tick safe-stops (brake on).
    let (state, throttle, brake) = r.run(1200 * MS, true, false);
    assert_eq!(state, State::SafeStop);
    assert_eq!(throttle, 0.0);
    assert!(brake > 0.0, "brake {brake}");
    assert!(r
        .core
        .link()
        .last_inputs()
        .faults
        .contains(Faults::HEARTBEAT_TIMEOUT));
    // It comes back with the request still held: stays latched.
    assert_eq!(r.run(1800 * MS, true, true).0, State::SafeStop);
    // Release and press again: engaged.
    r.run(2000 * MS, false, true);
    assert_eq!(r.run(2300 * MS, true, true).0, State::Engaged);
}

#[test]
fn far_finite_waypoints_are_a_perception_fault_not_a_command() {
    let mut r = Rig::new();
    r.run(500 * MS, false, true);
    assert_eq!(r.run(1000 * MS, true, true).0, State::Engaged);
    // Finite, but kilometres ahead: the controller would saturate them
    // into a command instead of refusing.
    r.wps = [[0.0, -1e3], [0.0, -2e3], [0.0, -3e3], [0.0, -4e3]];
    let (state, throttle, brake) = r.run(1100 * MS, true, true);
    assert_eq!(state, State::SafeStop);
    assert_eq!(throttle, 0.0);
    assert!(brake > 0.0, "brake {brake}");
    assert!(
        r.faults.contains(Faults::PERCEPTION_IMPLAUSIBLE),
        "{}",
        r.faults
    );
    assert!(!r.faults.contains(Faults::CONTROL_ERROR), "{}", r.faults);
    // Just inside the default 100 m range is a plausible result again.
    r.wps = [[0.0, -20.0], [0.0, -40.0], [0.0, -60.0], [0.0, -99.0]];
    r.run(1200 * MS, true, true);
    assert!(
        !r.faults.contains(Faults::PERCEPTION_IMPLAUSIBLE),
        "{}",
        r.faults
    );
}

#[test]
fn a_result_captured_after_the_tick_woke_is_fresh_one_stamped_after_its_read_is_not() {
    let mut core = ControlCore::new(ControlParams::default(), &ControllerConfig::default(), 0);
    let d = AtomicU64::new(0);
    let mut log = RtLogger::disabled(&d);
    let wake = 1000 * MS;
    let wps = [[0.0, -3.0], [0.0, -6.0]];
    let input = |tick, capture_ns, read_ns, task_failed| TickInput {
        tick,
        deadline_ns: wake,
        woke_ns: wake,
        overran: false,
        perception: PerceptionResult::new(1, capture_ns, capture_ns, &wps, false),
        perception_read_ns: read_ns,
        shutdown: false,
        tx_overflow: false,
        task_failed,
    };
    let mut clock = || wake;
    // Fast perception: captured 0.3 ms after the wake-up, read at 0.5 ms.
    let (_, rec) = core.tick(
        &input(0, wake + 300_000, wake + 500_000, false),
        &mut clock,
        &mut log,
    );
    assert!(
        !rec.faults.contains(Faults::PERCEPTION_STALE),
        "{}",
        rec.faults
    );
    assert_eq!(rec.perception_age_ns, 0);
    // Stamped after it was read: a clock error, never fresh.
    let (_, rec) = core.tick(
        &input(1, wake + 900_000, wake + 500_000, false),
        &mut clock,
        &mut log,
    );
    assert!(
        rec.faults.contains(Faults::PERCEPTION_STALE),
        "{}",
        rec.faults
    );
    // A dead task is a fault of its own.
    let (_, rec) = core.tick(&input(2, wake, wake, true), &mut clock, &mut log);
    assert!(rec.faults.contains(Faults::TASK_FAILED), "{}", rec.faults);
}

#[test]
fn a_full_transmit_queue_is_a_fault_and_a_safe_stop() {
    let mut r = Rig::new();
    r.run(500 * MS, false, true);
    assert_eq!(r.run(1000 * MS, true, true).0, State::Engaged);
    r.tx_overflow = true;
    let (state, _, brake) = r.run(1050 * MS, true, true);
    assert_eq!(state, State::SafeStop);
    assert!(brake > 0.0, "brake {brake}");
    assert!(r.faults.contains(Faults::TX_OVERFLOW), "{}", r.faults);
    // Drained again: the bit clears (the stop stays latched).
    r.tx_overflow = false;
    r.run(1150 * MS, true, true);
    assert!(!r.faults.contains(Faults::TX_OVERFLOW), "{}", r.faults);
    assert_eq!(r.core.state(), State::SafeStop);
}
