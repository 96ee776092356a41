//! `kill -9` of a running task set at a random moment: the telemetry on disk
//! holds every tick up to at most two control periods before the kill (the
//! ticks' own timestamps against the kill time), and both files decode.
//!
//! The child is this test binary re-run with `NEAT_RECORDER_CHILD` set: it
//! runs `realtime::run` (scripted perception, virtual bus) until killed, with
//! the product's scheduling where the process may use it (control SCHED_FIFO,
//! which puts the logger at the lowest real-time priority): the bound is then
//! the recorder's, whatever else the machine runs. Where SCHED_FIFO is
//! refused, both run with normal scheduling and a busy machine can delay them.

use neat_runtime::realtime::{self, RunOptions};
use neat_runtime::rt::{monotonic_ns, RtPolicy};
use neat_runtime::{ControlParams, EgoState, Perceived, ScriptedPerception};
use std::path::Path;
use std::time::{Duration, Instant};

const PERIOD_NS: u64 = 50_000_000;

/// The child's body: runs until killed. Ignored unless re-run as the child.
#[test]
#[ignore = "the child process of kill_9_loses_at_most_two_periods"]
fn recorder_kill_child() {
    let Ok(dir) = std::env::var("NEAT_RECORDER_CHILD") else {
        return;
    };
    let dir = Path::new(&dir);
    let opts = RunOptions {
        telemetry_path: Some(dir.join("telemetry.bin")),
        log_path: Some(dir.join("rt.log")),
        rt_control: RtPolicy {
            fifo_priority: 80,
            cpu: None,
            mlockall: false,
        },
        ..RunOptions::unprivileged(ControlParams {
            period_ns: PERIOD_NS,
            ..Default::default()
        })
    };
    let perception = ScriptedPerception::new(|_: &EgoState| -> Perceived {
        let mut waypoints = neat_models::Waypoints::new();
        for i in 1..=4 {
            let _ = waypoints.push([0.0, -2.0 * i as f32]);
        }
        Perceived::Ok {
            waypoints,
            red_light: false,
        }
    });
    let bus = neat_can::VirtualBus::new(1024);
    let _ = realtime::run(&opts, move || Ok(bus.open(&[], true)), perception);
}

#[test]
fn kill_9_loses_at_most_two_periods() {
    let mut lost = Vec::new();
    for round in 0..3u64 {
        let dir = tempfile::tempdir().unwrap();
        let mut child = std::process::Command::new(std::env::current_exe().unwrap())
            .args(["recorder_kill_child", "--exact", "--ignored", "--nocapture"])
            .env("NEAT_RECORDER_CHILD", dir.path())
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .unwrap();
        let tel = dir.path().join("telemetry.bin");
        let t0 = Instant::now();
        while !neat_runtime::telemetry::read_file(&tel).is_ok_and(|r| r.len() >= 10) {
            assert!(t0.elapsed() < Duration::from_secs(60), "no telemetry");
            std::thread::sleep(Duration::from_millis(20));
        }
        // A moment that is no multiple of anything the recorder does.
        let wait_ms = (monotonic_ns() / 1000 + round * 337) % 1500;
        std::thread::sleep(Duration::from_millis(wait_ms));
        let kill_ns = monotonic_ns();
        // SAFETY: plain kill(2) of our own child.
        assert_eq!(unsafe { libc::kill(child.id() as i32, libc::SIGKILL) }, 0);
        child.wait().unwrap();
        let f = neat_runtime::telemetry::open_file(&tel).unwrap();
        for (i, r) in f.records.iter().enumerate() {
            assert_eq!(r.tick, i as u64, "tick {i} missing");
        }
        let last = f.records.last().unwrap();
        let behind_ns = kill_ns.saturating_sub(last.woke_ns);
        assert!(
            behind_ns <= 2 * PERIOD_NS,
            "round {round}: the last tick on disk woke {:.1} ms before the kill",
            behind_ns as f64 / 1e6
        );
        // Ticks the control loop ran after the last one on disk.
        lost.push((behind_ns / PERIOD_NS, behind_ns as f64 / 1e6));
        let log = neat_runtime::rtlog::open_file(&dir.path().join("rt.log")).unwrap();
        assert!(log
            .events
            .iter()
            .any(|e| e.text.contains("runtime started")));
    }
    println!("kill -9 (ticks lost, ms from the last tick on disk to the kill): {lost:?}");
}
