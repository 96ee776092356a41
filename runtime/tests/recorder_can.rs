//! The flight recorder's CAN log (`logging.can`): a run of the task set on
//! the in-process virtual bus with a vehicle node and a tap node on the same
//! bus. The candump log next to the telemetry parses, and its frames are the
//! tap's (identifiers, data and order), from the first frame the runtime's
//! node could see; every frame the runtime sent is in it, timestamps are
//! CLOCK_REALTIME within the run and never go back.

mod runtime_common;

use neat_can::{CanFrame, CanTx, RxEvent, VirtualBus};
use neat_runtime::canlog::CanLogOptions;
use neat_runtime::realtime::{self, RunOptions};
use neat_runtime::recorder::RecordingOptions;
use neat_runtime::{ControlParams, EgoState, Perceived, ScriptedPerception};
use runtime_common::SimVehicle;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

fn realtime_now_us() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_micros() as u64
}

#[test]
fn can_log_holds_every_frame_the_bus_tap_saw_in_order() {
    let dir = tempfile::tempdir().unwrap();
    let bus = VirtualBus::new(8192);
    // The tap: every frame on the bus, in bus order.
    let (_tap_tx, mut tap_rx) = bus.open(&[], false);
    let (mut vtx, mut vrx) = bus.open(&[], false);
    let veh = Arc::new(Mutex::new(SimVehicle::new(0.2)));
    let stop = Arc::new(AtomicBool::new(false));
    let vthread = {
        let (veh, stop) = (veh.clone(), stop.clone());
        std::thread::spawn(move || {
            let t0 = neat_runtime::rt::monotonic_ns();
            let mut k = 0u64;
            let mut out = Vec::new();
            while !stop.load(Ordering::SeqCst) {
                k += 1;
                neat_runtime::rt::sleep_until_ns(t0 + k * 10_000_000);
                let mut v = veh.lock().unwrap();
                while let Some(Ok(RxEvent::Frame(f))) = vrx.try_recv() {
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
        v.scripted(4.0, None, &EgoState { now_ns: 0, ..*ego })
    });
    let can_log = dir.path().join("can.log");
    let opts = RunOptions {
        exit_safe_stop_periods: 4,
        max_ticks: Some(100),
        telemetry_path: Some(dir.path().join("telemetry.bin")),
        recording: RecordingOptions {
            can_log: Some(CanLogOptions {
                path: can_log.clone(),
                iface: "vbus0".into(),
                sent_frames_echoed: true,
            }),
            ..Default::default()
        },
        ..RunOptions::unprivileged(ControlParams {
            period_ns: 20_000_000,
            max_perception_age_ns: 200_000_000,
            overrun_limit: 50,
            status_every: 5,
            ..Default::default()
        })
    };
    let t_start_us = realtime_now_us();
    let b2 = bus.clone();
    let summary = realtime::run(&opts, move || Ok(b2.open(&[], true)), perception).unwrap();
    let t_end_us = realtime_now_us();
    std::thread::sleep(Duration::from_millis(50));
    stop.store(true, Ordering::SeqCst);
    vthread.join().unwrap();

    let mut tapped: Vec<CanFrame> = Vec::new();
    while let Some(ev) = tap_rx.try_recv() {
        if let Ok(RxEvent::Frame(f)) = ev {
            tapped.push(f);
        }
    }
    let recs = neat_can::candump::read_log_file(&can_log).unwrap();
    assert!(!recs.is_empty(), "empty CAN log");
    assert!(!summary.recorder.log_degraded, "{:?}", summary.recorder);
    assert_eq!(summary.recorder.can_frames, recs.len() as u64);
    assert_eq!(
        summary.recorder.can_log_file.as_deref(),
        Some(
            dir.path()
                .join(std::fs::read_link(&can_log).unwrap())
                .as_path()
        )
    );
    let logged: Vec<CanFrame> = recs
        .iter()
        .map(|r| match r.event {
            RxEvent::Frame(f) => f,
            RxEvent::Error(e) => panic!("no error frame was on the bus: {e:?}"),
        })
        .collect();
    // The runtime's node opened after the tap: its log starts somewhere in
    // the tap's sequence and from there is the same sequence.
    let start = (0..tapped.len())
        .find(|&i| tapped[i..].starts_with(&logged))
        .unwrap_or_else(|| {
            let first_diff = logged
                .iter()
                .zip(&tapped)
                .position(|(a, b)| a != b)
                .unwrap_or(0);
            panic!(
                "the CAN log ({} frames) is not a run of the tap's {} frames (first difference at {first_diff})",
                logged.len(),
                tapped.len()
            )
        });
    // Every frame the runtime sent, the last safe-stop frames included.
    let own = logged
        .iter()
        .filter(|f| {
            neat_can::spec::message_for_id(f.id())
                .is_ok_and(|m| m.sender == neat_can::spec::Node::Neat)
        })
        .count() as u64;
    assert_eq!(own, summary.frames_sent, "sent frames in the log");
    assert!(logged.len() as u64 > own, "received frames in the log too");
    assert!(start < tapped.len());
    for r in &recs {
        assert_eq!(r.iface, "vbus0");
        assert!(
            r.t_us + 1000 >= t_start_us && r.t_us <= t_end_us + 1000,
            "timestamp {} outside the run [{t_start_us}, {t_end_us}] us",
            r.t_us
        );
    }
    assert!(recs.windows(2).all(|w| w[1].t_us >= w[0].t_us));
}
