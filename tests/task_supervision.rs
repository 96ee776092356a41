//! `neat-rt run` as a process: a task panic (the HIL fault-injection hook
//! `NEAT_RT_INJECT_PANIC`) ends the run with safe-stop periods and exit 7;
//! SIGHUP and SIGQUIT end it like SIGTERM (shutdown periods, flushed files,
//! exit 0); configuration and usage errors get their exit codes. Scripted
//! perception on the in-process virtual bus: no model, no vehicle (so the
//! runtime never engages and its stop frames are those of the idle state;
//! the safe stop of an engaged vehicle is proven by
//! `runtime/tests/runtime_supervision.rs` and `vcan_task_panic_*`).

use neat_runtime::{Faults, State};
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

fn neat_rt() -> Command {
    Command::new(env!("CARGO_BIN_EXE_neat-rt"))
}

fn write_config(dir: &Path, extra: &str) -> PathBuf {
    let cfg = format!(
        r#"
[can]
transport = "virtual"

[perception]
mode = "scripted"
{extra}

[logging]
telemetry = "{tel}"
log = "{log}"
"#,
        tel = dir.join("telemetry.bin").display(),
        log = dir.join("rt.log").display(),
    );
    let path = dir.join("neat.toml");
    std::fs::write(&path, cfg).expect("write config");
    path
}

/// Runs `neat-rt run` with `env` set; a hang fails after 60 s.
fn run_with_env(cfg: &Path, env: &[(&str, &str)]) -> Output {
    let mut cmd = neat_rt();
    cmd.args(["run", "--ticks", "400", "--config"])
        .arg(cfg)
        .env_remove("NEAT_RT_INJECT_PANIC")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    for (k, v) in env {
        cmd.env(k, v);
    }
    let mut child = cmd.spawn().expect("start neat-rt run");
    let t0 = Instant::now();
    while child.try_wait().expect("wait").is_none() {
        if t0.elapsed() > Duration::from_secs(60) {
            let _ = child.kill();
            break;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    child.wait_with_output().expect("output")
}

#[test]
fn an_injected_perception_panic_ends_in_stop_frames_and_exit_7() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = write_config(dir.path(), "");
    let out = run_with_env(&cfg, &[("NEAT_RT_INJECT_PANIC", "perception@20")]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(7), "{stderr}");
    assert!(
        stderr.contains("the perception task panicked") && stderr.contains("injected panic"),
        "{stderr}"
    );
    // The control task saw the dead task and sent its exit periods, with
    // `task_failed` set, as stop frames; it never reached `--ticks`.
    let recs = neat_runtime::telemetry::read_file(&dir.path().join("telemetry.bin")).unwrap();
    assert!(recs.len() < 400, "{} ticks", recs.len());
    let tail: Vec<_> = recs
        .iter()
        .rev()
        .take_while(|r| r.faults.contains(Faults::TASK_FAILED))
        .collect();
    assert!(
        tail.len() >= 3,
        "{} task_failed ticks at the end",
        tail.len()
    );
    assert!(tail
        .iter()
        .all(|r| r.throttle == 0.0 && r.state() != Some(State::Engaged)));
    let texts: Vec<_> = neat_runtime::rtlog::decode_file(&dir.path().join("rt.log"))
        .unwrap()
        .into_iter()
        .map(|e| e.text)
        .collect();
    assert!(texts.iter().any(|t| t.contains("task failed")), "{texts:?}");
}

#[test]
fn an_injected_control_panic_is_answered_by_can_io_and_exit_7() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = write_config(dir.path(), "");
    let out = run_with_env(&cfg, &[("NEAT_RT_INJECT_PANIC", "control@20")]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(7), "{stderr}");
    assert!(stderr.contains("the control task panicked"), "{stderr}");
    assert!(
        stderr.contains("sent 3 safe-stop periods"),
        "the CAN I/O task names the periods it sent: {stderr}"
    );
    let recs = neat_runtime::telemetry::read_file(&dir.path().join("telemetry.bin")).unwrap();
    assert_eq!(recs.len(), 20, "the telemetry ends where control died");
}

#[test]
fn an_unknown_injection_target_is_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = write_config(dir.path(), "");
    let out = run_with_env(&cfg, &[("NEAT_RT_INJECT_PANIC", "brakes")]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("NEAT_RT_INJECT_PANIC") && stderr.contains("brakes"),
        "{stderr}"
    );
}

/// Starts a run, waits until the control loop has written 10 ticks, sends
/// `sig`, and checks the clean stop: exit 0, shutdown periods at the end of
/// the telemetry, a log that decodes and names the shutdown.
fn signal_ends_run_cleanly(sig: libc::c_int, name: &str) {
    let dir = tempfile::tempdir().unwrap();
    let cfg = write_config(dir.path(), "");
    let child = neat_rt()
        .args(["run", "--config"])
        .arg(&cfg)
        .env_remove("NEAT_RT_INJECT_PANIC")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start neat-rt run");
    let tel = dir.path().join("telemetry.bin");
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs(60) {
        std::thread::sleep(Duration::from_millis(100));
        if neat_runtime::telemetry::read_file(&tel).is_ok_and(|r| r.len() >= 10) {
            break;
        }
    }
    // SAFETY: plain kill(2) on our own child.
    assert_eq!(unsafe { libc::kill(child.id() as libc::pid_t, sig) }, 0);
    let out = child.wait_with_output().expect("wait for neat-rt run");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(
        out.status.code(),
        Some(0),
        "{name}: {:?}\n{stdout}\n{stderr}",
        out.status
    );
    assert!(
        stdout.contains("ended in           clean stop"),
        "{name}: {stdout}"
    );
    let recs = neat_runtime::telemetry::read_file(&tel).expect("telemetry");
    let tail = recs
        .iter()
        .rev()
        .take_while(|r| r.faults.contains(Faults::SHUTDOWN))
        .count();
    assert!(tail >= 3, "{name}: {tail} shutdown ticks at the end");
    let log = dir.path().join("rt.log");
    assert!(
        std::fs::metadata(&log).unwrap().len() > 0,
        "{name}: empty log"
    );
    let events = neat_runtime::rtlog::decode_file(&log).expect("log decodes");
    assert!(
        events.iter().any(|e| e.text.contains("shutdown requested")),
        "{name}: no shutdown event"
    );
}

#[test]
fn sighup_ends_the_run_with_shutdown_periods_and_exit_0() {
    signal_ends_run_cleanly(libc::SIGHUP, "SIGHUP");
}

#[test]
fn sigquit_ends_the_run_with_shutdown_periods_and_exit_0() {
    signal_ends_run_cleanly(libc::SIGQUIT, "SIGQUIT");
}

#[test]
fn a_closed_stdout_does_not_kill_the_run() {
    // The summary goes to a pipe whose reader has gone: no SIGPIPE death, no
    // panic on EPIPE; the exit code still tells how the run ended.
    let dir = tempfile::tempdir().unwrap();
    let cfg = write_config(dir.path(), "");
    let mut child = neat_rt()
        .args(["run", "--ticks", "10", "--config"])
        .arg(&cfg)
        .env_remove("NEAT_RT_INJECT_PANIC")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start neat-rt run");
    drop(child.stdout.take());
    let out = child.wait_with_output().expect("wait");
    assert_eq!(
        out.status.code(),
        Some(0),
        "{:?} {}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn config_and_usage_errors_have_their_exit_codes() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = write_config(dir.path(), "min_period_ms = 0.0");
    let out = neat_rt()
        .args(["run", "--config"])
        .arg(&cfg)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(3), "{stderr}");
    assert!(stderr.contains("perception.min_period_ms"), "{stderr}");
    let out = neat_rt().arg("run").output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--config"));
    let out = neat_rt().arg("--no-such-flag").output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    let help = neat_rt().arg("--help").output().unwrap();
    let text = String::from_utf8_lossy(&help.stdout);
    assert!(help.status.success());
    for line in [
        "Exit status:",
        "7  a runtime task died",
        "6  `run` ended after a fault",
    ] {
        assert!(text.contains(line), "--help lacks {line:?}:\n{text}");
    }
}
