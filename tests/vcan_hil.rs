//! Hardware-in-the-loop tests over real SocketCAN: fault injection, closed
//! loop, interface down/up, signals and task death. The harness (bus,
//! recorder, vehicle, scripted perception, scenarios, reaction times) is
//! `tests/hil/`.

mod hil;

use hil::*;

use neat_can::codec::{DriverHeartbeat, RuntimeState};
use neat_can::spec::{ACTUATION, DRIVER_HEARTBEAT, ROUTE_TARGET, VEHICLE_SPEED};
use neat_can::{CanError, CanFrame, CanRx, CanTx, RxEvent};
use neat_plant::can::{NodeControls, MSG_HEARTBEAT, MSG_ROUTE_TARGET, MSG_SPEED};
use neat_plant::LightPhase;
use neat_runtime::config::RuntimeConfig;
use neat_runtime::rt::monotonic_ns;
use neat_runtime::Faults;
use std::process::Command;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

// ------------------------------------------------------------------ fault tests

/// The simple faults: one row each (fault, injection, expected bit,
/// reaction bound), run by the thin tests below.
const FAULT_CASES: &[FaultCase] = &[
    FaultCase {
        name: "speed frames stop",
        injection: Injection::FramesStop {
            msg: MSG_SPEED,
            id: VEHICLE_SPEED.id,
            cycle_ms: VEHICLE_SPEED.cycle_ms,
        },
        fault: Faults::SPEED_TIMEOUT,
        bound_us: CONTRACT_US,
    },
    FaultCase {
        name: "route target stops",
        injection: Injection::FramesStop {
            msg: MSG_ROUTE_TARGET,
            id: ROUTE_TARGET.id,
            cycle_ms: ROUTE_TARGET.cycle_ms,
        },
        fault: Faults::ROUTE_TIMEOUT,
        bound_us: CONTRACT_US,
    },
    FaultCase {
        name: "heartbeat stops",
        injection: Injection::FramesStop {
            msg: MSG_HEARTBEAT,
            id: DRIVER_HEARTBEAT.id,
            cycle_ms: DRIVER_HEARTBEAT.cycle_ms,
        },
        fault: Faults::HEARTBEAT_TIMEOUT,
        bound_us: CONTRACT_US,
    },
    FaultCase {
        name: "speed CRC corrupted",
        injection: Injection::BadFrames {
            id: VEHICLE_SPEED.id,
            inject: |c| NodeControls::set(&c.controls.corrupt_crc, MSG_SPEED, true),
            is_bad: |_, f| {
                matches!(
                    neat_can::decode::<neat_can::VehicleSpeed>(f),
                    Err(CanError::CrcMismatch { .. })
                )
            },
        },
        fault: Faults::SPEED_INVALID,
        bound_us: CONTRACT_US,
    },
    FaultCase {
        name: "heartbeat counter frozen",
        injection: Injection::BadFrames {
            id: DRIVER_HEARTBEAT.id,
            inject: |c| NodeControls::set(&c.controls.freeze_counter, MSG_HEARTBEAT, true),
            is_bad: |prev, f| counter_of(prev) == counter_of(f),
        },
        fault: Faults::HEARTBEAT_INVALID,
        bound_us: CONTRACT_US,
    },
    FaultCase {
        name: "route target counter jumps",
        injection: Injection::BadFrames {
            id: ROUTE_TARGET.id,
            inject: |c| NodeControls::set(&c.controls.jump_counter, MSG_ROUTE_TARGET, true),
            is_bad: |prev, f| {
                (counter_of(f).wrapping_sub(counter_of(prev)) & 0x0F)
                    > neat_can::E2eConfig::default().max_delta_counter
            },
        },
        fault: Faults::ROUTE_INVALID,
        bound_us: CONTRACT_US,
    },
];

/// Runs the row of [`FAULT_CASES`] named `name`.
fn fault_case(name: &str) {
    let case = FAULT_CASES
        .iter()
        .find(|c| c.name == name)
        .unwrap_or_else(|| panic!("no fault case {name:?}"));
    run_fault_case(case);
}

#[test]
#[ignore = "needs vcan: tests/vm/run.sh"]
fn vcan_fault_speed_frames_stop() {
    fault_case("speed frames stop");
}

#[test]
#[ignore = "needs vcan: tests/vm/run.sh"]
fn vcan_fault_route_target_stops() {
    fault_case("route target stops");
}

#[test]
#[ignore = "needs vcan: tests/vm/run.sh"]
fn vcan_fault_heartbeat_stops() {
    fault_case("heartbeat stops");
}

#[test]
#[ignore = "needs vcan: tests/vm/run.sh"]
fn vcan_fault_speed_crc_corrupted() {
    fault_case("speed CRC corrupted");
}

#[test]
#[ignore = "needs vcan: tests/vm/run.sh"]
fn vcan_fault_heartbeat_counter_frozen() {
    fault_case("heartbeat counter frozen");
}

#[test]
#[ignore = "needs vcan: tests/vm/run.sh"]
fn vcan_fault_route_target_counter_jumps() {
    fault_case("route target counter jumps");
}

#[test]
#[ignore = "needs vcan: tests/vm/run.sh"]
fn vcan_fault_driver_brake_override() {
    let name = "driver brake override";
    let o = fault_run(name, VEHICLE_SPEED.id, |c| {
        c.controls.brake_override.store(true, Ordering::SeqCst)
    });
    let t_fault = o.mark_us("fault");
    o.assert_sane(t_fault);
    let t_flag = o
        .log
        .with_id(DRIVER_HEARTBEAT.id)
        .filter(|f| f.t_us >= t_fault)
        .find(|f| {
            neat_can::decode::<DriverHeartbeat>(&f.frame).is_ok_and(|(h, _)| h.brake_pedal_override)
        })
        .map(|f| f.t_us)
        .unwrap_or_else(|| panic!("{name}: no heartbeat with the override flag"));
    let acts = o.log.actuations();
    let (t_off, a) = acts
        .iter()
        .find(|(t, a)| *t >= t_flag && a.state != RuntimeState::Engaged)
        .copied()
        .unwrap_or_else(|| panic!("{name}: still engaged after the override"));
    let reaction = t_off - t_flag;
    report(&format!(
        "{name}: reaction {:.1} ms (first flagged heartbeat -> first actuation frame in {:?}, throttle {})",
        reaction as f64 / 1e3,
        a.state,
        a.throttle
    ));
    o.report_timing();
    assert_eq!(
        a.state,
        RuntimeState::Standby,
        "{name}: disengages to Standby"
    );
    assert_eq!(a.throttle, 0.0, "{name}: throttle");
    assert!(reaction <= CONTRACT_US, "{name}: reaction {reaction} us");
    // No engaged frame and no throttle afterwards, and the car slows down
    // (the pedal brakes it).
    assert!(
        acts.iter()
            .filter(|(t, _)| *t >= t_off)
            .all(|(_, a)| a.state == RuntimeState::Standby && a.throttle == 0.0),
        "{name}: re-engaged or throttle while the driver brakes"
    );
    let v_end = o.samples.last().map_or(0.0, |s| s.speed_mps);
    assert!(v_end < 1.0, "{name}: vehicle still at {v_end} m/s");
}

#[test]
#[ignore = "needs vcan: tests/vm/run.sh"]
fn vcan_fault_perception_stalls() {
    let name = "perception stalls";
    let o = fault_run(name, VEHICLE_SPEED.id, |c| {
        c.perception.mode.store(PERC_STALL, Ordering::SeqCst)
    });
    let last_capture = o.perc_last_good_capture_ns;
    assert!(o.perc_first_bad_ns > 0, "{name}: the stall never began");
    let max_age_ns = RuntimeConfig::default()
        .control_params()
        .max_perception_age_ns;
    o.check_fault(
        name,
        o.to_bus_us(last_capture + max_age_ns),
        Faults::PERCEPTION_STALE,
    );
}

#[test]
#[ignore = "needs vcan: tests/vm/run.sh"]
fn vcan_fault_perception_nan() {
    let name = "perception NaN";
    let o = fault_run(name, VEHICLE_SPEED.id, |c| {
        c.perception.mode.store(PERC_NAN, Ordering::SeqCst)
    });
    assert!(o.perc_first_bad_ns > 0, "{name}: no NaN result produced");
    o.check_fault(
        name,
        o.to_bus_us(o.perc_first_bad_ns),
        Faults::PERCEPTION_NAN,
    );
}

#[test]
#[ignore = "needs vcan: tests/vm/run.sh"]
fn vcan_fault_interface_down_and_up() {
    let name = "interface down/up";
    let o = run_scenario(
        Setup {
            quiet_until: Some("down"),
            ..Setup::new(name, "straight:300", 400)
        },
        |c| {
            c.engage(3.0);
            c.hold(Duration::from_millis(300));
            c.mark("down");
            c.bus.set_up(false);
            c.hold(Duration::from_millis(500));
            c.bus.set_up(true);
            c.mark("up");
            // Frames flow again and the runtime shows its latched safe stop.
            c.wait(
                "SafeStop frames after up",
                Duration::from_secs(5),
                Ctl::state_is(RuntimeState::SafeStop),
            );
            c.hold(Duration::from_millis(500));
            // The driver releases the engage request: Standby once faults clear.
            c.controls.engage_request.store(false, Ordering::SeqCst);
            c.mark("release");
            c.wait(
                "Standby after the faults clear",
                Duration::from_secs(5),
                Ctl::state_is(RuntimeState::Standby),
            );
            c.hold(Duration::from_millis(300));
            c.controls.engage_request.store(true, Ordering::SeqCst);
            c.mark("press");
            c.wait(
                "re-engaged",
                Duration::from_secs(5),
                Ctl::state_is(RuntimeState::Engaged),
            );
            c.hold(Duration::from_millis(1000));
            assert!(
                !c.done.load(Ordering::SeqCst),
                "{name}: the run ended before 1 s of re-engaged driving (guest too slow?)"
            );
        },
    );
    let (t_down, t_up) = (o.mark_us("down"), o.mark_us("up"));
    o.assert_sane(t_down);
    let down_mono = o.marks["down"].0;
    // The decision, from telemetry (monotonic): first safe-stop tick after the
    // interface went down.
    let rec = o
        .telemetry
        .iter()
        .find(|r| {
            r.woke_ns >= down_mono
                && r.state == neat_runtime::State::SafeStop as u8
                && r.throttle == 0.0
                && r.brake > 0.0
        })
        .unwrap_or_else(|| panic!("{name}: no safe-stop tick after the interface went down"));
    let decided_us = (rec.woke_ns - down_mono) / 1000;
    // On the bus: nothing while down; the first actuation after up is a safe stop.
    let acts = o.log.actuations();
    let during = acts
        .iter()
        .filter(|(t, _)| *t > t_down + 5_000 && *t < t_up)
        .count();
    let (t_first, first) = acts
        .iter()
        .find(|(t, _)| *t >= t_up)
        .copied()
        .unwrap_or_else(|| panic!("{name}: no actuation frame after up"));
    let st_after = o
        .log
        .status_after(t_up)
        .unwrap_or_else(|| panic!("{name}: no status frame after up"));
    let t_release = o.mark_us("release");
    let t_press = o.mark_us("press");
    let standby = acts
        .iter()
        .find(|(t, a)| *t >= t_release && a.state == RuntimeState::Standby)
        .map(|(t, _)| *t);
    let reengaged = acts
        .iter()
        .find(|(t, a)| *t >= t_press && a.state == RuntimeState::Engaged && a.throttle > 0.0)
        .map(|(t, _)| *t);
    report(&format!(
        "{name}: safe stop decided {:.1} ms after `ip link set down` (telemetry, faults {}); {} actuation frames while down; first frame {:.1} ms after up: {:?} brake {:.2}; first status after up names {}; Standby {:.1} ms after release; re-engaged with throttle {:.1} ms after press; runtime tx errors {}, vehicle tx errors {}",
        decided_us as f64 / 1e3,
        rec.faults,
        during,
        (t_first - t_up) as f64 / 1e3,
        first.state,
        first.brake,
        Faults(u32::from(st_after.1.fault_bits)),
        standby.map_or(f64::NAN, |t| (t - t_release) as f64 / 1e3),
        reengaged.map_or(f64::NAN, |t| (t - t_press) as f64 / 1e3),
        o.summary.as_ref().map_or(0, |s| s.tx_errors),
        o.vehicle_tx_errors,
    ));
    o.report_timing();
    assert!(
        decided_us <= CONTRACT_US,
        "{name}: safe stop decided {decided_us} us after down"
    );
    assert!(
        rec.faults.contains(Faults::BUS_ERROR),
        "{name}: the deciding tick's faults {} lack bus_error",
        rec.faults
    );
    assert!(
        is_safe_stop(&first),
        "{name}: first actuation after up is {first:?}, not the latched safe stop"
    );
    assert!(
        !Faults(u32::from(st_after.1.fault_bits)).is_empty(),
        "{name}: first status after up shows no fault"
    );
    assert!(standby.is_some(), "{name}: no recovery to Standby");
    assert!(reengaged.is_some(), "{name}: re-engage did not work");
}

#[test]
#[ignore = "needs vcan: tests/vm/run.sh"]
fn vcan_sigterm_sends_safe_stop_then_exits_0() {
    let name = "SIGTERM";
    let o = run_scenario(
        Setup {
            runtime: RuntimeMode::Child,
            quiet_until: Some("sigterm"),
            ..Setup::new(name, "straight:300", 0)
        },
        |c| {
            // Process start-up in an emulated guest is slow: engage() waits.
            c.engage(2.0);
            c.hold(Duration::from_millis(500));
            let pid = c.child_pid.load(Ordering::SeqCst);
            assert!(pid > 0, "no child pid");
            c.mark("sigterm");
            let st = Command::new("kill")
                .args(["-TERM", &pid.to_string()])
                .status()
                .expect("run kill");
            assert!(st.success(), "kill -TERM {pid}: {st}");
            // Delivered by now (spawning `kill` takes a while in the guest).
            c.mark("sigterm sent");
        },
    );
    let t_sig = o.mark_us("sigterm");
    o.assert_sane(t_sig);
    let status = o.child_exit.expect("child status");
    let acts = o.log.actuations();
    let after: Vec<_> = acts.iter().filter(|(t, _)| *t >= t_sig).collect();
    let stops = after.iter().filter(|(_, a)| is_safe_stop(a)).count();
    let first = after
        .iter()
        .find(|(_, a)| is_safe_stop(a))
        .map(|(t, _)| *t)
        .unwrap_or_else(|| panic!("{name}: no safe-stop frame after the signal"));
    let shutdown_named =
        o.log.statuses().iter().any(|(t, s)| {
            *t >= t_sig && Faults(u32::from(s.fault_bits)).contains(Faults::SHUTDOWN)
        });
    let exit_after_last = o.mark_us("child exited") - after.last().map_or(t_sig, |(t, _)| *t);
    let t_sent = o.mark_us("sigterm sent");
    // Frames of ticks that began before the signal was delivered may still
    // show the old state; from the first safe-stop frame on, nothing else.
    let from_first: Vec<_> = after.iter().filter(|(t, _)| *t >= first).collect();
    report(&format!(
        "{name}: first safe-stop frame {:.1} ms after starting kill -TERM ({:.1} ms after it returned); {stops} safe-stop frames, {} actuation frames in all after the signal; status names shutdown: {shutdown_named}; exit {status} {:.1} ms after the last frame",
        (first - t_sig) as f64 / 1e3,
        (first as f64 - t_sent as f64) / 1e3,
        after.len(),
        exit_after_last as f64 / 1e3,
    ));
    assert!(
        status.success(),
        "{name}: neat-rt run exited with {status}; output:\n{}",
        o.child_output
    );
    assert!(
        first - t_sig <= CONTRACT_US,
        "{name}: first safe stop {} us after the signal",
        first - t_sig
    );
    assert!(stops >= 3, "{name}: {stops} safe-stop periods (< 3)");
    assert!(
        from_first.iter().all(|(_, a)| is_safe_stop(a)),
        "{name}: a non-safe-stop actuation frame after the first safe-stop one"
    );
    assert!(
        after.iter().filter(|(t, _)| *t >= t_sent).count() <= from_first.len() + 1,
        "{name}: more than one control period of old frames after the signal was delivered"
    );
    assert!(shutdown_named, "{name}: no status frame names shutdown");
    assert!(
        o.child_output.contains("ticks"),
        "{name}: no run summary printed:\n{}",
        o.child_output
    );
}

/// A control task that panics while the vehicle drives: the CAN I/O task
/// seals the safe-stop periods itself (E2E counters continuing the dead
/// task's), the status frame names `task_failed`, and `neat-rt run` exits 7.
/// The panic is the HIL fault-injection hook (`NEAT_RT_INJECT_PANIC=control`,
/// fired by SIGUSR1); the reaction is timed from the `kill -USR1` (start).
#[test]
#[ignore = "needs vcan: tests/vm/run.sh"]
fn vcan_task_panic_control_sends_safe_stop_then_exits_7() {
    let name = "control task panic";
    let o = run_scenario(
        Setup {
            runtime: RuntimeMode::Child,
            quiet_until: Some("panic"),
            child_env: Some(("NEAT_RT_INJECT_PANIC", "control")),
            ..Setup::new(name, "straight:300", 0)
        },
        |c| {
            c.engage(2.0);
            c.hold(Duration::from_millis(500));
            let pid = c.child_pid.load(Ordering::SeqCst);
            assert!(pid > 0, "no child pid");
            c.mark("panic");
            let st = Command::new("kill")
                .args(["-USR1", &pid.to_string()])
                .status()
                .expect("run kill");
            assert!(st.success(), "kill -USR1 {pid}: {st}");
        },
    );
    let t_panic = o.mark_us("panic");
    o.assert_sane(t_panic);
    let status = o.child_exit.expect("child status");
    let acts = o.log.actuations();
    let after: Vec<_> = acts.iter().filter(|(t, _)| *t >= t_panic).collect();
    let first = after
        .iter()
        .find(|(_, a)| is_safe_stop(a))
        .map(|(t, _)| *t)
        .unwrap_or_else(|| panic!("{name}: no safe-stop frame after the panic"));
    // The injection fires at the control task's first tick after the signal,
    // so the fault happens one period after its last actuation frame: the
    // reaction is timed from there (and never from before the signal).
    let last_normal = acts
        .iter()
        .filter(|(t, a)| *t < first && !is_safe_stop(a))
        .map(|(t, _)| *t)
        .next_back()
        .unwrap_or(t_panic);
    let t_fault = (last_normal + PERIOD_US).max(t_panic);
    let from_first: Vec<_> = after.iter().filter(|(t, _)| *t >= first).collect();
    let raw: Vec<_> = o.log.with_id(ACTUATION.id).collect();
    let counter_breaks = raw
        .windows(2)
        .filter(|w| counter_of(&w[1].frame) != (counter_of(&w[0].frame) + 1) & 0x0F)
        .count();
    let task_failed_named = o.log.statuses().iter().any(|(t, s)| {
        *t >= t_panic && Faults(u32::from(s.fault_bits)).contains(Faults::TASK_FAILED)
    });
    report(&format!(
        "{name}: first safe-stop frame {:.1} ms after the panicking tick ({:.1} ms after starting kill -USR1); {} safe-stop frames after it; E2E counter breaks {counter_breaks}; status names task_failed: {task_failed_named}; exit {status}",
        (first - t_fault) as f64 / 1e3,
        (first - t_panic) as f64 / 1e3,
        from_first.len(),
    ));
    assert_eq!(
        status.code(),
        Some(7),
        "{name}: neat-rt run exited with {status}; output:\n{}",
        o.child_output
    );
    assert!(
        first - t_fault <= CONTRACT_US,
        "{name}: first safe stop {} us after the panicking tick",
        first - t_fault
    );
    assert!(
        from_first.len() >= 3,
        "{name}: {} safe-stop periods (< 3)",
        from_first.len()
    );
    assert!(
        from_first.iter().all(|(_, a)| is_safe_stop(a)),
        "{name}: a non-safe-stop actuation frame after the first safe-stop one"
    );
    assert_eq!(counter_breaks, 0, "{name}: actuation E2E counter broken");
    assert!(
        task_failed_named,
        "{name}: no status frame names task_failed"
    );
    assert!(
        o.child_output.contains("the control task panicked"),
        "{name}: the error does not name the task:\n{}",
        o.child_output
    );
}

// ------------------------------------------------------------------ closed loop

/// Largest |lateral error| of the samples after `from_s` seconds of
/// engagement, its RMS, and the number of samples.
fn lateral_stats(o: &Outcome, from_s: f64, until_progress_m: f64) -> (f64, f64, usize) {
    let t0 = o.marks["engaged"].0;
    let sel: Vec<f64> = o
        .samples
        .iter()
        .filter(|s| s.t_ns >= t0 + (from_s * 1e9) as u64 && s.progress_m < until_progress_m)
        .map(|s| s.lateral_m)
        .collect();
    let max = sel.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let rms = (sel.iter().map(|v| v * v).sum::<f64>() / sel.len().max(1) as f64).sqrt();
    (max, rms, sel.len())
}

/// With `NEAT_HIL_TRACE=1`, prints the plant trace every 0.25 s.
fn trace(o: &Outcome) {
    if std::env::var("NEAT_HIL_TRACE").as_deref() != Ok("1") {
        return;
    }
    let mut next = 0u64;
    for s in &o.samples {
        if s.t_ns >= next {
            report(&format!(
                "{} trace: t {:.2} s progress {:.1} m lateral {:+.3} m speed {:.2} m/s line {:?} light {:?}",
                o.name,
                (s.t_ns - o.samples[0].t_ns) as f64 * 1e-9,
                s.progress_m,
                s.lateral_m,
                s.speed_mps,
                s.to_stop_line_m,
                s.light
            ));
            next = s.t_ns + 250_000_000;
        }
    }
}

fn closed_loop(name: &'static str, route: &'static str, offset_m: f64, ticks: u64) -> Outcome {
    closed_loop_on(name, route, offset_m, ticks, false)
}

fn closed_loop_on(
    name: &'static str,
    route: &'static str,
    offset_m: f64,
    ticks: u64,
    gnss: bool,
) -> Outcome {
    run_scenario(
        Setup {
            start_offset_m: offset_m,
            quiet_until: None,
            gnss,
            ..Setup::new(name, route, ticks)
        },
        |c| {
            c.engage(0.0);
        },
    )
}

// Geometry shared by the tracking bounds. The scripted waypoints lie on
// the route, 3 m apart (`PlantConfig` cruise 6 m/s x 0.5 s); the NEAT law
// aims at the waypoint whose segment midpoint is nearest 4 m, i.e. the
// first one, 3 m ahead along the route. Its steer is a PID on the aim
// angle (units of 90 deg) with kp 0.75, ki 0.75 on the mean of the last 40
// angles (2 s), kd 0.3; the plant turns steer 1 into 0.61 rad of wheel
// angle (wheelbase 2.9 m) through a 0.1 s lag.

/// Straight route, starting 0.5 m right of it.
///
/// Bounds: with P only the law is a pursuit of the 3 m aim point, which
/// closes an offset e at a heading of atan(e / 3 m) and never crosses the
/// route. The integral term (a 2 s moving average of the aim angle) keeps
/// steering towards the route for about one window after the offset is
/// gone, so the vehicle overshoots and the error rings down with a period
/// of about 6 s (host run on the virtual bus: overshoot 0.24 m, i.e. 48 % of
/// the start offset; 0.12 m 10 s after engaging). Asserted: |lateral| never
/// beyond the start offset (+0.05 m for the integration step), overshoot on
/// the far side <= 0.35 m (70 %: room for the guest's extra control and
/// perception latency, which adds phase lag), and <= 0.2 m from 10 s after
/// engaging (two ring-down periods later).
#[test]
#[ignore = "needs vcan: tests/vm/run.sh"]
fn vcan_closed_loop_straight_route() {
    let name = "closed loop straight";
    let start_m = 0.5;
    let o = closed_loop(name, "straight:200", start_m, 320);
    check_straight_tracking(name, start_m, &o);
}

/// The straight-route bounds of [`vcan_closed_loop_straight_route`].
fn check_straight_tracking(name: &str, start_m: f64, o: &Outcome) {
    let (max_all, rms_all, n_all) = lateral_stats(o, 0.0, 190.0);
    let (max_late, rms_late, n_late) = lateral_stats(o, 10.0, 190.0);
    let overshoot = o.samples.iter().fold(0.0f64, |m, s| m.max(-s.lateral_m));
    let end = o.samples.last().copied().expect("samples");
    report(&format!(
        "{name}: start offset {start_m} m; |lateral| max {max_all:.3} m rms {rms_all:.3} m ({n_all} samples); overshoot {overshoot:.3} m; from 10 s after engaging max {max_late:.3} m rms {rms_late:.3} m ({n_late}); progress {:.1} m, end speed {:.2} m/s",
        end.progress_m, end.speed_mps
    ));
    o.report_timing();
    trace(o);
    o.assert_sane(o.mark_us("engaged"));
    assert!(
        n_late >= 200,
        "{name}: under 1 s of samples after 10 s ({n_late})"
    );
    assert!(
        max_all <= start_m + 0.05,
        "{name}: max |lateral| {max_all} m"
    );
    assert!(overshoot <= 0.35, "{name}: overshoot {overshoot} m");
    assert!(max_late <= 0.2, "{name}: |lateral| after 10 s {max_late} m");
    assert!(
        end.progress_m > 40.0,
        "{name}: progress {} m",
        end.progress_m
    );
}

/// The GNSS status frames of a run: (bus time, message).
fn gnss_statuses(o: &Outcome) -> Vec<(u64, neat_can::GnssStatus)> {
    o.log
        .with_id(neat_can::spec::GNSS_STATUS.id)
        .filter_map(|f| {
            Some((
                f.t_us,
                neat_can::decode::<neat_can::GnssStatus>(&f.frame).ok()?.0,
            ))
        })
        .collect()
}

/// The straight closed loop with the route target planned from GNSS (the
/// vehicle's NMEA through gpsd; `NEAT_RouteTarget` muted): the same bounds
/// as the CAN-target run, no route fault while driving (any fault after
/// engaging discards the attempt as a guest stall, and a runtime that
/// faults every attempt fails), and GNSS status frames with a healthy fix.
#[test]
#[ignore = "needs vcan and gpsd: tests/vm/run.sh"]
fn gnss_closed_loop_straight_route() {
    let name = "gnss closed loop straight";
    let start_m = 0.5;
    let o = closed_loop_on(name, "straight:200", start_m, 320, true);
    check_straight_tracking(name, start_m, &o);
    let t0 = o.mark_us("engaged");
    let st = gnss_statuses(&o);
    let driving: Vec<_> = st.iter().filter(|(t, _)| *t >= t0).collect();
    let worst_age = driving.iter().map(|(_, s)| s.fix_age_ms).max().unwrap_or(0);
    let worst_dist = driving
        .iter()
        .fold(0.0f32, |m, (_, s)| m.max(s.dist_to_route_m));
    let g = o.summary.as_ref().and_then(|s| s.gnss).expect("gnss stats");
    report(&format!(
        "{name}: {} GNSS status frames after engaging, fix age max {worst_age} ms, distance to route max {worst_dist:.2} m; {} fixes of {} TPV, {} bad lines, {} disconnects",
        driving.len(), g.fixes, g.tpv, g.bad_lines, g.disconnects
    ));
    assert!(
        driving.len() >= 50,
        "{name}: {} GNSS status frames",
        driving.len()
    );
    assert!(
        driving
            .iter()
            .all(|(_, s)| !s.no_fix && !s.fix_stale && !s.off_route && s.fix_mode >= 2),
        "{name}: a GNSS fault while driving"
    );
    assert!(
        o.log.with_id(ROUTE_TARGET.id).next().is_none(),
        "{name}: route target frames on the bus"
    );
}

/// The NMEA feed stops while driving: the last fix goes stale after
/// `route.max_fix_age_ms` (1000 ms), a `route_timeout` safe stop. Detectable
/// at the last fix's UTC time plus that age. The last fix is the one the
/// runtime got: gpsd may hold back the report of the feed's last epoch (it
/// can close an epoch only when the next one starts), so it is read off the
/// stale GNSS status frames (bus time minus the fix age they carry, the
/// earliest of them: each lies at most the frame's send delay plus the age's
/// 1 ms resolution after the fix), and the feed's last write is reported
/// beside it.
#[test]
#[ignore = "needs vcan and gpsd: tests/vm/run.sh"]
fn gnss_fault_lost_fix_stops() {
    let name = "gnss lost fix";
    let o = run_scenario(
        Setup {
            gnss: true,
            ..Setup::new(name, "straight:300", FAULT_RUN_TICKS + 40)
        },
        |c| {
            c.engage(3.0);
            c.hold(Duration::from_millis(300));
            c.mark("fault");
            c.gnss_stop.store(true, Ordering::SeqCst);
            c.hold(Duration::from_millis(2500));
            assert!(
                !c.done.load(Ordering::SeqCst),
                "{name}: the run ended less than 2.5 s after the feed stopped (guest too slow?)"
            );
        },
    );
    let fed_us = o.gnss_last_fix_us;
    assert!(fed_us > 0, "{name}: no fix was fed");
    let statuses = gnss_statuses(&o);
    let got_us = statuses
        .iter()
        .filter(|(_, s)| s.fix_stale)
        .map(|(t, s)| t - u64::from(s.fix_age_ms) * 1000)
        .min()
        .expect("a GNSS status frame naming the stale fix")
        .saturating_sub(1000);
    assert!(
        got_us <= fed_us + 5000,
        "{name}: the runtime's last fix {got_us} is later than the feed's last write {fed_us}"
    );
    report(&format!(
        "{name}: the runtime's last fix {:.1} ms before the feed's last write",
        (fed_us as f64 - got_us as f64) / 1e3
    ));
    let age_us = neat_route::RouteConfig::default().max_fix_age_ms * 1000;
    let detect = got_us + age_us;
    o.check_fault(name, detect, Faults::ROUTE_TIMEOUT);
    let stale = statuses
        .into_iter()
        .find(|(t, s)| *t >= detect && s.fix_stale)
        .expect("a GNSS status frame naming the stale fix");
    report(&format!(
        "{name}: GNSS status names the stale fix {:.1} ms after detectable (fix age {} ms)",
        (stale.0 - detect) as f64 / 1e3,
        stale.1.fix_age_ms
    ));
}

/// Arc length of the curved route's turn: from 10 m to 10 + 25 pi / 2 m.
const TURN_START_M: f64 = 10.0;
const TURN_END_M: f64 = 10.0 + 39.27;

/// A 90 deg left turn of radius 25 m between straights.
///
/// Bound: on the arc the wheel angle needed is atan(2.9 / 25) = 0.116 rad,
/// steer 0.19. Entering it, the integral window (2 s) still holds the
/// straight's zero angles, so for the first seconds P alone (0.75) must
/// produce it: aim angle 0.19 / 0.75 x 90 deg = 22.7 deg. A vehicle d
/// outside the arc, tangent to it, sees the 3 m aim point at
/// atan((d + R (1 - cos(3 / R))) / 3 m), so d = 3 tan(22.7 deg) - 0.18 =
/// 1.07 m outside (to the right); as the window fills, P + I (1.5) need only
/// 11.3 deg (d = 0.42 m). Leaving the arc is the mirror image: the window
/// still holds the arc's angles, whose I share P alone must cancel on the
/// straight; at most the entry's P-only level, so at most the same 1.07 m,
/// now inside (host run: 0.74 m). Both sides are bounded by 1.07 m plus
/// 0.25 m for the actuator lag and the guest's extra latency (0.3 s at
/// 6 m/s is 1.8 m of travel while the heading turns at 0.24 rad/s): 1.3 m.
/// After the turn the error rings down like the straight test (half-period
/// ratio <= 0.7): 5 s after the exit (about one period) it is asserted
/// <= 0.8 m (0.7 x 1.07 m + margin; host run: 0.52 m).
#[test]
#[ignore = "needs vcan: tests/vm/run.sh"]
fn vcan_closed_loop_curved_route() {
    let name = "closed loop curved";
    let o = closed_loop(name, "straight:10,left:25:90,straight:100", 0.0, 360);
    let outside = o.samples.iter().fold(0.0f64, |m, s| m.max(s.lateral_m));
    let inside = o.samples.iter().fold(0.0f64, |m, s| m.max(-s.lateral_m));
    let on_arc: Vec<f64> = o
        .samples
        .iter()
        .filter(|s| s.progress_m > TURN_START_M && s.progress_m < TURN_END_M)
        .map(|s| s.lateral_m)
        .collect();
    let rms_arc = (on_arc.iter().map(|v| v * v).sum::<f64>() / on_arc.len().max(1) as f64).sqrt();
    let t_exit = o
        .samples
        .iter()
        .find(|s| s.progress_m >= TURN_END_M)
        .map(|s| s.t_ns);
    let after: Vec<f64> = o
        .samples
        .iter()
        .filter(|s| t_exit.is_some_and(|t| s.t_ns >= t + 5_000_000_000))
        .map(|s| s.lateral_m.abs())
        .collect();
    let max_after = after.iter().fold(0.0f64, |m, v| m.max(*v));
    let end = o.samples.last().copied().expect("samples");
    report(&format!(
        "{name}: left turn r 25 m: max outside {outside:.3} m, max inside {inside:.3} m, rms on the arc {rms_arc:.3} m ({} samples); 5 s after the turn max |lateral| {max_after:.3} m ({} samples); progress {:.1} m, end speed {:.2} m/s",
        on_arc.len(),
        after.len(),
        end.progress_m,
        end.speed_mps
    ));
    o.report_timing();
    trace(&o);
    o.assert_sane(o.mark_us("engaged"));
    assert!(
        after.len() >= 200,
        "{name}: under 1 s of samples 5 s after the turn ({}; progress {} m)",
        after.len(),
        end.progress_m
    );
    assert!(outside <= 1.3, "{name}: {outside} m outside the turn");
    assert!(outside >= 0.3, "{name}: only {outside} m outside: the P-only transient of the law is missing (steer scale?)");
    assert!(inside <= 1.3, "{name}: {inside} m inside the turn");
    assert!(max_after <= 0.8, "{name}: {max_after} m 5 s after the turn");
}

/// Red light at 30 m for the first 14 s of plant time: the vehicle stops
/// before the line (front bumper short of it) and starts again on green.
///
/// Bound: scripted perception raises the red-light flag once the line is
/// within `light_detect_range_m` (15 m) of the front bumper; the law then
/// scales the desired speed by `red_light_mult` and brakes fully. From
/// ~6.5 m/s, one control period (0.05 s), the 0.1 s perception period and
/// the 0.15 s brake lag cost ~2 m, braking at up to 8 m/s^2 another ~2.6 m:
/// the vehicle stops ~10 m before the line (host run: 11.2 m), so 0 < gap
/// < 15 m is asserted (the line is never crossed on red, and the stop is
/// caused by the light, not by something earlier).
#[test]
#[ignore = "needs vcan: tests/vm/run.sh"]
fn vcan_closed_loop_red_light() {
    let name = "closed loop red light";
    let o = run_scenario(
        Setup {
            light: Some("30@red:14,green:1000"),
            quiet_until: None,
            ..Setup::new(name, "straight:150", 400)
        },
        |c| {
            c.engage(0.0);
        },
    );
    o.report_timing();
    trace(&o);
    o.assert_sane(o.mark_us("engaged"));
    let red: Vec<&Sample> = o
        .samples
        .iter()
        .filter(|s| s.light == Some(LightPhase::Red))
        .collect();
    let min_gap = red
        .iter()
        .filter_map(|s| s.to_stop_line_m)
        .fold(f64::INFINITY, f64::min);
    let stopped_at = red
        .iter()
        .find(|s| s.speed_mps < 0.05 && s.progress_m > 10.0)
        .map(|s| (s.progress_m, s.to_stop_line_m.unwrap_or(f64::NAN)));
    let green_from = o
        .samples
        .iter()
        .find(|s| s.light == Some(LightPhase::Green))
        .map(|s| s.t_ns);
    let end = o.samples.last().copied().expect("samples");
    let restart = green_from.and_then(|g| {
        o.samples
            .iter()
            .find(|s| s.t_ns >= g && s.speed_mps > 1.0)
            .map(|s| (s.t_ns - g) as f64 * 1e-9)
    });
    report(&format!(
        "{name}: stopped at {:?} (progress m, front bumper to line m); closest to the line while red {min_gap:.2} m; restarted (> 1 m/s) {:?} s after green; end progress {:.1} m speed {:.2} m/s",
        stopped_at, restart, end.progress_m, end.speed_mps
    ));
    let (_, gap) = stopped_at.unwrap_or_else(|| panic!("{name}: never stopped at the red light"));
    assert!(
        min_gap >= 0.0,
        "{name}: crossed the line on red ({min_gap} m)"
    );
    assert!(
        gap < 15.0,
        "{name}: stopped {gap} m before the line (too early)"
    );
    assert!(restart.is_some(), "{name}: did not start again on green");
    assert!(
        end.progress_m > 30.0,
        "{name}: did not pass the line after green (progress {} m)",
        end.progress_m
    );
}

// ------------------------------------------------------------------ transport contract

/// The SocketCAN receive half's contract as the runtime's CAN I/O task uses
/// it: `recv()` inside a `select!` with a 1 ms transmit tick (so each
/// `recv()` future is dropped within 1 ms). After `ip link set down` the
/// half must report `InterfaceDown` and, once the interface is up again,
/// deliver frames again ("reopens the socket with back-off"). Checked for a
/// 1 ms tick (the runtime's), a 20 ms one, and a 2 s one (longer than the
/// largest back-off, so a `recv()` future lives through a whole reconnect);
/// frames come from a `SocketCanTx` on another thread every 5 ms.
#[test]
#[ignore = "needs vcan: tests/vm/run.sh"]
fn vcan_socketcan_rx_recovers_after_down_up_under_select() {
    let Bus::Vcan(iface) = Bus::from_env() else {
        panic!("needs vcan (NEAT_HIL_TRANSPORT=virtual has no interface to take down)")
    };
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let bus = Bus::Vcan(iface.clone());
    let mut failures = Vec::new();
    for tick_ms in [1u64, 20, 2000] {
        let stop = Arc::new(AtomicBool::new(false));
        let up_at = Arc::new(AtomicU64::new(0));
        let sent_after_up = Arc::new(AtomicU64::new(0));
        let sender = {
            let (iface, stop, up_at, bus, sent_after_up) = (
                iface.clone(),
                stop.clone(),
                up_at.clone(),
                bus.clone(),
                sent_after_up.clone(),
            );
            std::thread::spawn(move || {
                // Inside a runtime: the transmit half reopens its (tokio)
                // socket after the interface comes back.
                let rt = tokio::runtime::Builder::new_current_thread()
                    .enable_all()
                    .build()
                    .unwrap();
                rt.block_on(async {
                    let (mut tx, _rx) = neat_can::socketcan_bus::open(
                        &neat_can::socketcan_bus::SocketCanConfig::new(&iface),
                    )
                    .expect("open sender");
                    let f = CanFrame::new(neat_can::CanId::Standard(0x7A0), &[1, 2]).unwrap();
                    let t0 = Instant::now();
                    let (mut downed, mut upped) = (false, false);
                    while !stop.load(Ordering::SeqCst) {
                        if tx.try_send(&f).is_ok() && upped {
                            sent_after_up.fetch_add(1, Ordering::SeqCst);
                        }
                        if !downed && t0.elapsed() > Duration::from_millis(500) {
                            bus.set_up(false);
                            downed = true;
                        }
                        if !upped && t0.elapsed() > Duration::from_millis(1000) {
                            bus.set_up(true);
                            up_at.store(monotonic_ns(), Ordering::SeqCst);
                            upped = true;
                        }
                        tokio::time::sleep(Duration::from_millis(5)).await;
                    }
                })
            })
        };
        let (before, downs, after, first_after_ms) = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap()
            .block_on(async {
                let cfg = neat_can::socketcan_bus::SocketCanConfig::new(&iface);
                let (_tx, mut rx) = neat_can::socketcan_bus::open(&cfg).expect("open receiver");
                let mut tick = tokio::time::interval(Duration::from_millis(tick_ms));
                tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
                let t0 = Instant::now();
                let (mut before, mut downs, mut after) = (0u32, 0u32, 0u32);
                let mut first_after_ms = None;
                while t0.elapsed() < Duration::from_millis(3500) {
                    tokio::select! {
                        biased;
                        _ = tick.tick() => {}
                        ev = rx.recv() => match ev {
                            Ok(RxEvent::Frame(_)) => {
                                let up = up_at.load(Ordering::SeqCst);
                                if up == 0 {
                                    before += 1;
                                } else {
                                    after += 1;
                                    first_after_ms.get_or_insert((monotonic_ns() - up) as f64 / 1e6);
                                }
                            }
                            Err(CanError::InterfaceDown) => downs += 1,
                            _ => {}
                        }
                    }
                }
                (before, downs, after, first_after_ms)
            });
        stop.store(true, Ordering::SeqCst);
        sender.join().expect("sender");
        // Leave the interface up for the next test whatever happened.
        bus.set_up(true);
        report(&format!(
            "SocketCAN rx under a {tick_ms} ms select tick: {before} frames before down, {downs} InterfaceDown reports, {after} frames received in the 2.5 s after up (first {first_after_ms:?} ms after up) of {} sent after up",
            sent_after_up.load(Ordering::SeqCst)
        ));
        if before == 0 || downs == 0 || after == 0 {
            failures.push(format!(
                "{tick_ms} ms tick: before {before}, down reports {downs}, after up {after}"
            ));
        }
    }
    assert!(
        failures.is_empty(),
        "SocketCanRx does not recover after down/up when recv() futures are dropped by a select tick: {}",
        failures.join("; ")
    );
}
