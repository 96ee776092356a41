//! Lockstep determinism: two runs of the same synthetic drive give
//! byte-identical candump logs of every frame on the bus; a changed input
//! changes the log. Also closed-loop sanity of the scripted drive.

mod runtime_common;

use neat_can::candump::LogRecord;
use neat_can::RxEvent;
use neat_runtime::rtlog::RtLogger;
use neat_runtime::{ControlParams, Lockstep, ScriptedPerception, State, TickRecord};
use runtime_common::SimVehicle;
use std::sync::atomic::AtomicU64;
use std::sync::{Arc, Mutex};

struct Run {
    log: String,
    records: Vec<TickRecord>,
    vehicle: SimVehicle,
}

fn drive(seconds: u64, y0_m: f32, red: Option<(f32, f32)>) -> Run {
    let veh = Arc::new(Mutex::new(SimVehicle::new(y0_m)));
    let v2 = veh.clone();
    let perception = ScriptedPerception::new(move |ego| v2.lock().unwrap().scripted(6.0, red, ego));
    let params = ControlParams::default();
    let mut ls = Lockstep::new(
        params,
        &neat_models::ControllerConfig::default(),
        perception,
        0,
        2,
        30_000_000,
    );
    let dropped = AtomicU64::new(0);
    let mut log = RtLogger::disabled(&dropped);
    let mut lines = String::new();
    let mut records = Vec::new();
    let mut out = Vec::new();
    let step_ns = 10_000_000u64;
    let mut t = 0u64;
    let push = |lines: &mut String, t: u64, f: &neat_can::CanFrame| {
        let r = LogRecord {
            t_us: t / 1000,
            iface: "vcan0".into(),
            event: RxEvent::Frame(*f),
        };
        lines.push_str(&r.to_line().unwrap());
        lines.push('\n');
    };
    while t < seconds * 1_000_000_000 {
        t += step_ns;
        {
            let mut v = veh.lock().unwrap();
            v.advance(step_ns as f32 * 1e-9);
            out.clear();
            v.frames(t, &mut out);
        }
        for f in &out {
            push(&mut lines, t, f);
            ls.on_event(Ok(RxEvent::Frame(*f)), t);
        }
        while ls.next_tick_ns() <= t {
            let tick_t = ls.next_tick_ns();
            let (frames, rec) = ls.step(&mut log);
            let mut v = veh.lock().unwrap();
            for f in &frames {
                push(&mut lines, tick_t, f);
                v.on_runtime_frame(f);
            }
            records.push(rec);
        }
    }
    let vehicle = veh.lock().unwrap().clone();
    Run {
        log: lines,
        records,
        vehicle,
    }
}

#[test]
fn two_lockstep_runs_give_identical_candump_logs() {
    let a = drive(12, 0.5, Some((8.0, 10.0)));
    let b = drive(12, 0.5, Some((8.0, 10.0)));
    assert!(
        a.log.lines().count() > 1500,
        "log too short: {}",
        a.log.lines().count()
    );
    assert_eq!(a.log.len(), b.log.len());
    assert!(a.log == b.log, "lockstep runs differ");
    // The log is sensitive to its inputs: another start offset changes it.
    let c = drive(12, 0.8, Some((8.0, 10.0)));
    assert_ne!(a.log, c.log);
}

#[test]
fn scripted_drive_engages_tracks_and_stops_for_red() {
    let r = drive(14, 0.5, Some((8.0, 11.0)));
    let engaged = r
        .records
        .iter()
        .position(|x| x.state == State::Engaged as u8)
        .expect("never engaged");
    // Heartbeat engage request at 0.5 s; inputs need their first frames.
    assert!(r.records[engaged].deadline_ns < 1_500_000_000);
    // No fault once engaged and until the end.
    for x in &r.records[engaged..] {
        assert_eq!(
            x.state,
            State::Engaged as u8,
            "left Engaged at tick {}: faults {}",
            x.tick,
            x.faults
        );
        assert!(x.throttle == 0.0 || x.brake == 0.0);
    }
    // Moving at ~cruise before the red light, lateral error shrinks.
    let at = |s: f32| &r.records[(s * 20.0) as usize];
    assert!(at(7.5).speed_mps > 3.0, "speed {}", at(7.5).speed_mps);
    // Stopped during the red light, moving again after it.
    assert!(
        at(10.9).speed_mps < 0.5,
        "speed at red {}",
        at(10.9).speed_mps
    );
    assert!(
        r.vehicle.v_mps > 1.0,
        "did not restart: {}",
        r.vehicle.v_mps
    );
    assert!(r.vehicle.y_m.abs() < 0.3, "lateral error {}", r.vehicle.y_m);
}
