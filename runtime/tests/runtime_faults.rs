//! Fault injection in lockstep (simulated clock, so reaction times are exact
//! and reproducible): each fault must produce a safe stop (throttle 0, brake
//! applied) within 2 control periods of the moment the fault is *detectable*
//! (the E2E timeout expiring, the corrupt frame arriving, the stale result
//! crossing `max_perception_age`), and be visible in the status frame.
//! Reaction times are printed (`cargo test -- --nocapture`).

mod runtime_common;

use neat_runtime::rtlog::RtLogger;
use neat_runtime::{ControlParams, Faults, State};
use runtime_common::Harness;
use std::sync::atomic::AtomicU64;

const PERIOD: u64 = 50_000_000;
const S: u64 = 1_000_000_000;

fn engaged_harness() -> (Harness, AtomicU64) {
    let mut p = ControlParams::default();
    // Fastest E2E reaction: one bad frame is a fault.
    p.e2e.max_consecutive_errors = 1;
    let h = Harness::new(0.3, None, p);
    (h, AtomicU64::new(0))
}

fn warm(h: &mut Harness, d: &AtomicU64) {
    let mut log = RtLogger::disabled(d);
    h.run_until(4 * S, &mut log);
    assert_eq!(
        h.ls.core().state(),
        State::Engaged,
        "not engaged before the fault"
    );
    assert!(h.veh.lock().unwrap().v_mps > 2.0);
}

fn check(h: &Harness, name: &str, detectable_ns: u64, fault: Faults) {
    let t = h
        .first_safe_stop_after(detectable_ns.saturating_sub(PERIOD))
        .unwrap_or_else(|| panic!("{name}: no safe stop"));
    let reaction = t.saturating_sub(detectable_ns);
    println!(
        "{name}: safe stop {:.1} ms after the fault became detectable",
        reaction as f64 / 1e6
    );
    assert!(reaction <= 2 * PERIOD, "{name}: reaction {reaction} ns");
    let bits = h.status_faults_at(t + 2 * PERIOD).expect("no status frame");
    assert!(
        bits as u32 & fault.0 != 0,
        "{name}: status faults {bits:#x} lack {fault}"
    );
}

#[test]
fn speed_frames_stop() {
    let (mut h, d) = engaged_harness();
    warm(&mut h, &d);
    let stop = 4 * S + 10_000_000;
    h.veh.lock().unwrap().mute_speed_from_ns = Some(stop);
    h.run_until(6 * S, &mut RtLogger::disabled(&d));
    // Last speed frame at 4.00 s; timeout = 3 cycles of 20 ms.
    check(
        &h,
        "speed timeout",
        4 * S + 60_000_000,
        Faults::SPEED_TIMEOUT,
    );
}

#[test]
fn speed_crc_corrupted() {
    let (mut h, d) = engaged_harness();
    warm(&mut h, &d);
    h.veh.lock().unwrap().corrupt_speed_from_ns = Some(4 * S + 10_000_000);
    h.run_until(6 * S, &mut RtLogger::disabled(&d));
    check(&h, "speed CRC", 4 * S + 20_000_000, Faults::SPEED_INVALID);
}

#[test]
fn driver_brake_override_disengages() {
    let (mut h, d) = engaged_harness();
    warm(&mut h, &d);
    h.veh.lock().unwrap().brake_override_at_ns = Some(4 * S + 10_000_000);
    h.run_until(5 * S, &mut RtLogger::disabled(&d));
    let r = h
        .records
        .iter()
        .find(|r| r.deadline_ns > 4 * S + 20_000_000 && r.state == State::Standby as u8)
        .expect("override did not disengage");
    // First heartbeat with the flag: 4.02 s; disengaged at the next tick.
    assert!(
        r.deadline_ns - (4 * S + 20_000_000) <= PERIOD,
        "{}",
        r.deadline_ns
    );
    assert_eq!((r.throttle, r.brake, r.steer), (0.0, 0.0, 0.0));
}

#[test]
fn perception_nan() {
    let (mut h, d) = engaged_harness();
    warm(&mut h, &d);
    h.ls.perception_mut().nan_from_ns = Some(4 * S + 1);
    h.run_until(6 * S, &mut RtLogger::disabled(&d));
    // Perception runs every 2nd tick (0.05 s, 0.15 s, ...): the first NaN result is at 4.05 s.
    check(&h, "perception NaN", 4 * S + PERIOD, Faults::PERCEPTION_NAN);
}

#[test]
fn perception_error() {
    let (mut h, d) = engaged_harness();
    warm(&mut h, &d);
    h.ls.perception_mut().fail_from_ns = Some(4 * S + 1);
    h.run_until(6 * S, &mut RtLogger::disabled(&d));
    check(
        &h,
        "perception error",
        4 * S + PERIOD,
        Faults::PERCEPTION_ERROR,
    );
}

#[test]
fn perception_stalls() {
    let (mut h, d) = engaged_harness();
    warm(&mut h, &d);
    // The last result is from the 3.95 s run, captured 30 ms earlier (3.92 s);
    // it is stale once older than max_perception_age (250 ms): after 4.17 s.
    h.ls.perception_mut().stall_from_ns = Some(4 * S + 1);
    h.run_until(6 * S, &mut RtLogger::disabled(&d));
    let max_age = ControlParams::default().max_perception_age_ns;
    check(
        &h,
        "perception stall",
        3_920_000_000 + max_age,
        Faults::PERCEPTION_STALE,
    );
}

#[test]
fn shutdown_sends_safe_stop() {
    let (mut h, d) = engaged_harness();
    warm(&mut h, &d);
    h.ls.request_shutdown();
    h.run_until(5 * S, &mut RtLogger::disabled(&d));
    check(&h, "shutdown", 4 * S, Faults::SHUTDOWN);
    // Brake keeps ramping to the safe-stop level; the vehicle slows down.
    let last = h.records.last().unwrap();
    assert_eq!(last.state, State::SafeStop as u8);
    assert!(last.brake >= ControlParams::default().supervisor.safe_stop_brake);
}

#[test]
fn recovery_after_speed_returns() {
    let (mut h, d) = engaged_harness();
    warm(&mut h, &d);
    h.veh.lock().unwrap().mute_speed_from_ns = Some(4 * S + 10_000_000);
    h.run_until(5 * S, &mut RtLogger::disabled(&d));
    assert_eq!(h.ls.core().state(), State::SafeStop);
    h.veh.lock().unwrap().mute_speed_from_ns = None;
    // The driver (fixture) releases and presses engage again; E2E needs 3 good frames.
    h.run_until(8 * S, &mut RtLogger::disabled(&d));
    assert_eq!(h.ls.core().state(), State::Engaged, "did not re-engage");
}

/// An error frame with class `class` and controller detail `ctrl`.
fn error_frame(class: u32, ctrl: u8) -> neat_can::RxEvent {
    neat_can::RxEvent::Error(neat_can::BusErrorFrame::new(class, ctrl))
}

#[test]
fn a_busy_bus_keeps_driving_and_bus_off_stops() {
    use neat_can::BusErrorFrame as E;
    let (mut h, d) = engaged_harness();
    warm(&mut h, &d);
    // One second of normal shared-bus life: a lost arbitration, a bus error
    // or an error-warning report every 10 ms.
    let benign = [
        error_frame(E::LOST_ARBITRATION, 0),
        error_frame(E::PROTOCOL | E::BUS_ERROR, 0),
        error_frame(E::CONTROLLER, E::CTRL_TX_WARNING),
    ];
    let mut t = h.t_ns;
    for k in 0..100 {
        t += 10_000_000;
        h.run_until(t, &mut RtLogger::disabled(&d));
        h.ls.on_event(Ok(benign[k % benign.len()]), t);
    }
    h.run_until(t + 2 * PERIOD, &mut RtLogger::disabled(&d));
    assert_eq!(
        h.ls.core().state(),
        State::Engaged,
        "a busy bus stopped the car"
    );
    assert!(
        h.records
            .iter()
            .all(|r| !r.faults.contains(Faults::BUS_ERROR)),
        "benign error frames set bus_error"
    );
    assert!(h.ls.core().link().counters().bus_notices >= 100);
    // Bus-off: detectable the moment its error frame arrives.
    let t = h.t_ns + 3_000_000;
    h.run_until(t, &mut RtLogger::disabled(&d));
    h.ls.on_event(Ok(error_frame(E::BUS_OFF, 0)), t);
    h.run_until(t + S, &mut RtLogger::disabled(&d));
    check(&h, "bus-off error frame", t, Faults::BUS_ERROR);
}
