//! `neat-rt run` and `neat-rt demo` end to end with the seeded NEAT model as
//! the perception stage: the real task set in real time, the network
//! on its own thread, results reaching the control loop, SIGTERM ending in
//! safe-stop frames and exit status 0; the demo against the simulated vehicle.
//!
//! Timing on a shared 2-core machine is noisy, so these tests assert what the
//! runtime must do (results used, ticks, states, exit paths, files), never how
//! fast; the measured figures are printed.

mod common;

use neat_runtime::State;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn neat_rt() -> Command {
    Command::new(env!("CARGO_BIN_EXE_neat-rt"))
}

/// Exports the seeded model (seed 1, default config) into `dir/model`.
fn seeded_model(dir: &Path) -> PathBuf {
    common::export_model(&["--seed", "1"], &dir.join("model"))
}

fn write_config(dir: &Path, model: &Path) -> PathBuf {
    let cfg = format!(
        r#"
[control]
period_ms = 50.0
# The network takes ~0.5-2 s per frame on 2 shared cores.
max_perception_age_ms = 8000.0

[can]
transport = "virtual"

[perception]
mode = "model"
model_dir = "{model}"
source = "synthetic"
threads = 1

[logging]
telemetry = "{tel}"
"#,
        model = model.display(),
        tel = dir.join("telemetry.bin").display()
    );
    let path = dir.join("neat.toml");
    std::fs::write(&path, cfg).expect("write config");
    path
}

/// The number after `key` on the first summary line that starts with `key` and a number.
fn summary_field(stdout: &str, key: &str) -> Option<u64> {
    stdout
        .lines()
        .filter_map(|l| l.strip_prefix(key))
        .find_map(|rest| rest.split_whitespace().next()?.parse().ok())
}

#[test]
fn run_with_model_perception_publishes_results_and_stops_on_sigterm() {
    let dir = tempfile::tempdir().unwrap();
    let model = seeded_model(dir.path());
    let cfg = write_config(dir.path(), &model);
    let child = neat_rt()
        .args(["run", "--config"])
        .arg(&cfg)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start neat-rt run");
    let pid = child.id() as libc::pid_t;
    // Let the network deliver a few results: wait until the telemetry shows
    // three distinct results used by the control loop (or give up after 120 s).
    let tel = dir.path().join("telemetry.bin");
    let t0 = Instant::now();
    let mut seen = 0u64;
    while t0.elapsed() < Duration::from_secs(120) {
        std::thread::sleep(Duration::from_millis(500));
        if let Ok(recs) = neat_runtime::telemetry::read_file(&tel) {
            seen = recs.iter().map(|r| r.perception_seq).max().unwrap_or(0);
            if seen >= 3 {
                break;
            }
        }
    }
    // SAFETY: plain kill(2) on our own child.
    assert_eq!(unsafe { libc::kill(pid, libc::SIGTERM) }, 0);
    let out = child.wait_with_output().expect("wait for neat-rt run");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success(),
        "exit after SIGTERM: {:?}\n{stdout}\n{stderr}",
        out.status
    );
    assert!(
        seen >= 3,
        "only {seen} perception results in 120 s\n{stdout}"
    );
    println!("{stdout}");

    let recs = neat_runtime::telemetry::read_file(&tel).expect("telemetry");
    let results = summary_field(&stdout, "perception").expect("perception line");
    assert!(results >= 3, "{stdout}");
    // The control loop used the network's results while they were fresh.
    let used: Vec<_> = recs.iter().filter(|r| r.perception_seq > 0).collect();
    assert!(!used.is_empty());
    assert!(used.iter().all(|r| r.perception_latency_ns > 0));
    // No vehicle on the bus: inputs time out, so the runtime never engages,
    // and every actuation sent is a stop (throttle 0).
    assert!(
        recs.iter().all(|r| r.state() != Some(State::Engaged)),
        "engaged without a vehicle"
    );
    assert!(recs.iter().all(|r| r.throttle == 0.0));
    // SIGTERM: at least 3 shutdown periods sent after the request (the
    // runtime was never engaged, so they are stop frames of the idle state).
    let tail = recs
        .iter()
        .rev()
        .take_while(|r| r.faults.contains(neat_runtime::Faults::SHUTDOWN))
        .count();
    assert!(tail >= 3, "shutdown ticks at the end: {tail}");
    assert!(recs[recs.len() - tail..]
        .iter()
        .all(|r| r.throttle == 0.0 && r.state() != Some(State::Engaged)));
}

#[test]
fn demo_with_the_seeded_model_runs_the_whole_stack() {
    let dir = tempfile::tempdir().unwrap();
    let out_dir = dir.path().join("demo");
    let out = neat_rt()
        .args(["demo", "--seconds", "8", "--threads", "1", "--out"])
        .arg(&out_dir)
        .output()
        .expect("run neat-rt demo");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "demo failed: {}\n{stdout}",
        String::from_utf8_lossy(&out.stderr)
    );
    println!("{stdout}");
    // It exported the model it needed, ran 8 s of 50 ms ticks plus the
    // shutdown's safe-stop periods, and the network produced results.
    assert!(out_dir.join("model-seed1/manifest.json").is_file());
    let ticks = summary_field(&stdout, "ticks").expect("ticks line");
    assert!((160..=170).contains(&ticks), "{stdout}");
    assert!(
        summary_field(&stdout, "perception").unwrap_or(0) >= 1,
        "{stdout}"
    );
    for f in [
        "latency_histogram.png",
        "actuation.png",
        "speed.png",
        "summary.txt",
    ] {
        assert!(out_dir.join(f).is_file(), "{f} missing");
    }
    let recs = neat_runtime::telemetry::read_file(&out_dir.join("telemetry.bin")).unwrap();
    assert_eq!(recs.len() as u64, ticks);
    assert!(recs.iter().any(|r| r.perception_seq > 0));
    // Supervisor invariant on everything sent: never throttle and brake together.
    assert!(recs.iter().all(|r| r.throttle == 0.0 || r.brake == 0.0));
}

#[test]
fn run_refuses_a_perception_age_limit_shorter_than_one_frame() {
    // 50 ms (the shortest the config allows, one control period) is far below
    // one frame of the network on a CPU: every result would be stale, so the
    // runtime must refuse to start and name the setting, before any frame is sent.
    let dir = tempfile::tempdir().unwrap();
    let model = seeded_model(dir.path());
    let cfg = write_config(dir.path(), &model);
    let text = std::fs::read_to_string(&cfg).unwrap();
    let text = text.replace(
        "max_perception_age_ms = 8000.0",
        "max_perception_age_ms = 50.0",
    );
    assert!(text.contains("max_perception_age_ms = 50.0"));
    std::fs::write(&cfg, text).unwrap();
    let out = neat_rt()
        .args(["run", "--ticks", "5", "--config"])
        .arg(&cfg)
        .output()
        .expect("run neat-rt run");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "must refuse: {stderr}");
    assert!(
        stderr.contains("control.max_perception_age_ms = 50 ms")
            && stderr.contains("warm-up frames"),
        "the error names the setting and the measured frame: {stderr}"
    );
    assert!(
        !dir.path().join("telemetry.bin").exists(),
        "nothing ran: {stderr}"
    );
}
