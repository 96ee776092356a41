//! The real-time task set end to end on the in-process virtual bus: control
//! thread with absolute deadlines, CAN I/O on tokio, perception thread,
//! logger thread writing telemetry and the binary log; a vehicle thread on
//! another bus node. Checks behaviour (engagement, safe-stop frames on
//! shutdown, files decode), never wall-clock times.

mod runtime_common;

use neat_can::codec::{Actuation, RuntimeState};
use neat_can::{CanTx, RxEvent, VirtualBus};
use neat_runtime::realtime::{self, RunOptions};
use neat_runtime::{ControlParams, EgoState, Perceived, ScriptedPerception, State};
use runtime_common::SimVehicle;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};

#[test]
fn realtime_run_on_virtual_bus() {
    let dir = std::env::temp_dir().join(format!("neat-rt-realtime-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let bus = VirtualBus::new(4096);
    let (mut vtx, mut vrx) = bus.open(&[], false);
    let veh = Arc::new(Mutex::new(SimVehicle::new(0.2)));
    let stop = Arc::new(AtomicBool::new(false));
    let sent: Arc<Mutex<Vec<Actuation>>> = Arc::default();
    // Vehicle node: 10 ms steps on the monotonic clock.
    let vthread = {
        let (veh, stop, sent) = (veh.clone(), stop.clone(), sent.clone());
        std::thread::spawn(move || {
            let t0 = neat_runtime::rt::monotonic_ns();
            let mut k = 0u64;
            let mut out = Vec::new();
            while !stop.load(Ordering::SeqCst) {
                k += 1;
                neat_runtime::rt::sleep_until_ns(t0 + k * 10_000_000);
                let mut v = veh.lock().unwrap();
                while let Some(Ok(RxEvent::Frame(f))) = vrx.try_recv() {
                    if let Ok((a, _)) = neat_can::decode::<Actuation>(&f) {
                        sent.lock().unwrap().push(a);
                    }
                    v.on_runtime_frame(&f);
                }
                v.advance(0.01);
                out.clear();
                v.frames(k * 10_000_000, &mut out);
                for f in &out {
                    let _ = vtx.try_send(f);
                }
            }
        })
    };
    let v2 = veh.clone();
    let perception = ScriptedPerception::new(move |ego: &EgoState| -> Perceived {
        let v = v2.lock().unwrap();
        let e = EgoState { now_ns: 0, ..*ego };
        v.scripted(4.0, None, &e)
    });
    let params = ControlParams {
        period_ns: 20_000_000,
        max_perception_age_ns: 200_000_000,
        // A loaded CI machine may miss deadlines; do not safe-stop for it here.
        overrun_limit: 50,
        status_every: 5,
        ..Default::default()
    };
    // No CPU latency request: a test leaves the host's power management alone.
    let opts = RunOptions {
        exit_safe_stop_periods: 4,
        max_ticks: Some(150),
        telemetry_path: Some(dir.join("telemetry.bin")),
        log_path: Some(dir.join("rt.log")),
        ..RunOptions::unprivileged(params)
    };
    let b2 = bus.clone();
    let summary = realtime::run(&opts, move || Ok(b2.open(&[], true)), perception).unwrap();
    std::thread::sleep(std::time::Duration::from_millis(50));
    stop.store(true, Ordering::SeqCst);
    vthread.join().unwrap();

    assert_eq!(summary.control.ticks, 150 + 4);
    assert_eq!(summary.wake_latency.count(), summary.control.ticks);
    assert_eq!(summary.cpu_latency_held_us, None);
    assert!(summary.perception_frames > 5, "{summary:?}");
    assert!(summary.control.rx_events > 100, "{summary:?}");
    assert!(summary.frames_sent >= summary.control.ticks, "{summary:?}");
    assert_eq!(summary.final_state, Some(State::SafeStop));
    // Engaged until the shutdown: a clean stop, not a fault safe stop.
    assert_eq!(summary.control.ended_in_fault, None, "{summary:?}");
    assert_eq!(summary.perception_failures, 0);
    let acts = sent.lock().unwrap().clone();
    assert!(
        acts.iter().any(|a| a.state == RuntimeState::Engaged),
        "never engaged"
    );
    // The last frames are the shutdown safe stop: throttle 0, brake applied.
    let tail: Vec<_> = acts.iter().rev().take(4).collect();
    assert_eq!(tail.len(), 4);
    for a in tail {
        assert_eq!(a.state, RuntimeState::SafeStop);
        assert_eq!(a.throttle, 0.0);
        assert!(a.brake > 0.0);
    }
    // Telemetry and log files decode.
    let recs = neat_runtime::telemetry::read_file(&dir.join("telemetry.bin")).unwrap();
    assert_eq!(recs.len() as u64, summary.control.ticks);
    assert!(recs
        .windows(2)
        .all(|w| w[1].deadline_ns - w[0].deadline_ns >= 20_000_000));
    let events = neat_runtime::rtlog::decode_file(&dir.join("rt.log")).unwrap();
    assert!(events.iter().any(|e| e.text.contains("runtime started")));
    assert!(
        events.iter().any(|e| e.text.contains("to=engaged")),
        "no engage event"
    );
    assert!(events.iter().any(|e| e.text.contains("shutdown requested")));
    assert!(events.iter().any(|e| e.text.contains("perception frame")));
    let _ = std::fs::remove_dir_all(&dir);
}
