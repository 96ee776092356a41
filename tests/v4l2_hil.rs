//! Camera faults through the whole runtime, in the HIL guest (vivid cameras,
//! vcan bus; `tests/vm/run.sh`): `neat-rt plant --engage` is the vehicle on
//! vcan0, `neat-rt run` reads the three vivid cameras with scripted
//! waypoints (`mode = "scripted"`, `source = "v4l2"`) and records its
//! telemetry. Once the vehicle is engaged, a fault is injected with vivid's
//! controls; the run must reach safe stop. The reaction is the time from
//! the instant the fault is detectable (injection, plus `cameras.timeout_ms`
//! for a stall) to the first tick in safe stop, from the runtime's own
//! CLOCK_MONOTONIC tick times; it is printed like the CAN fault reactions.

use neat_runtime::telemetry::TickRecord;
use neat_runtime::{Faults, State};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};
use v4l::control::{Control, Value};

const TIMEOUT_MS: u64 = 300;
const PERIOD_MS: u64 = 50;

fn now_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: valid pointer; CLOCK_MONOTONIC exists.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

fn set_control(device: &str, name: &str, value: Value) {
    let dev = v4l::Device::with_path(device).unwrap();
    let desc = dev
        .query_controls()
        .unwrap()
        .into_iter()
        .find(|d| d.name == name)
        .unwrap_or_else(|| panic!("{device} has no control {name:?}"));
    dev.set_control(Control { id: desc.id, value })
        .unwrap_or_else(|e| panic!("{device}: setting {name:?}: {e}"));
}

fn spawn(args: &[&str], out: &Path) -> Child {
    Command::new(env!("CARGO_BIN_EXE_neat-rt"))
        .args(args)
        .stdout(Stdio::from(
            std::fs::File::create(out.with_extension("out")).unwrap(),
        ))
        .stderr(Stdio::from(
            std::fs::File::create(out.with_extension("err")).unwrap(),
        ))
        .spawn()
        .expect("start neat-rt")
}

fn records(path: &Path) -> Vec<TickRecord> {
    neat_runtime::telemetry::read_file(path).unwrap_or_default()
}

/// Runs plant + runtime, waits for engagement, calls `inject`, and returns
/// the injection time (ns) and the run's telemetry.
fn camera_fault_run(name: &str, inject: impl FnOnce()) -> (u64, Vec<TickRecord>) {
    let iface = std::env::var("NEAT_VCAN_IFACE").unwrap_or_else(|_| "vcan0".into());
    let dir = tempfile::tempdir().unwrap();
    let telemetry = dir.path().join("telemetry.bin");
    let cfg = dir.path().join("neat.toml");
    std::fs::write(
        &cfg,
        format!(
            "[can]\ntransport = \"socketcan\"\ninterface = \"{iface}\"\n\n\
             [control]\nmax_perception_age_ms = 1000.0\n\n\
             [perception]\nmode = \"scripted\"\nsource = \"v4l2\"\nmin_period_ms = 50.0\nwatchdog_ms = 5000.0\n\n\
             [cameras]\nformat = \"rgb24\"\nwidth_px = 320\nheight_px = 180\nmax_skew_ms = 1000.0\n\
             timeout_ms = {TIMEOUT_MS}\nok_to_recover = 2\n\n\
             [logging]\ntelemetry = \"{}\"\n",
            telemetry.display()
        ),
    )
    .unwrap();
    let mut plant = spawn(
        &[
            "plant",
            "--iface",
            &iface,
            "--engage",
            "--route",
            "straight:400",
        ],
        &dir.path().join("plant"),
    );
    let mut run = spawn(
        &["run", "--config", cfg.to_str().unwrap()],
        &dir.path().join("run"),
    );
    let t0 = Instant::now();
    let engaged = loop {
        let recs = records(&telemetry);
        if recs
            .iter()
            .filter(|r| r.state() == Some(State::Engaged))
            .count()
            >= 10
        {
            break true;
        }
        if t0.elapsed() > Duration::from_secs(60) || run.try_wait().unwrap().is_some() {
            break false;
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    let err = std::fs::read_to_string(dir.path().join("run.err")).unwrap_or_default();
    assert!(engaged, "{name}: never engaged; neat-rt run stderr:\n{err}");
    let t_inject = now_ns();
    inject();
    std::thread::sleep(Duration::from_millis(3000));
    // SAFETY: signalling our own children.
    unsafe {
        libc::kill(run.id() as i32, libc::SIGTERM);
    }
    let _ = run.wait();
    let _ = plant.kill();
    let _ = plant.wait();
    std::thread::sleep(Duration::from_millis(100));
    (t_inject, records(&telemetry))
}

/// Reaction from `detect_ns` to the first tick in safe stop with `fault`;
/// printed, and at most 2 control periods.
fn check_reaction(name: &str, recs: &[TickRecord], detect_ns: u64, fault: Faults) -> u64 {
    let first = recs
        .iter()
        .find(|r| {
            r.woke_ns >= detect_ns.saturating_sub(PERIOD_MS * 1_000_000)
                && r.state() == Some(State::SafeStop)
        })
        .unwrap_or_else(|| panic!("{name}: no safe stop after the fault"));
    assert!(
        first.faults.contains(fault),
        "{name}: safe stop for {}, expected {fault}",
        first.faults
    );
    let reaction_ns = first.woke_ns.saturating_sub(detect_ns);
    println!(
        "{name}: reaction {:.1} ms (detectable -> first safe-stop tick), faults {}",
        reaction_ns as f64 / 1e6,
        first.faults
    );
    assert!(
        reaction_ns <= 2 * PERIOD_MS * 1_000_000,
        "{name}: reaction {:.1} ms exceeds 2 control periods",
        reaction_ns as f64 / 1e6
    );
    reaction_ns
}

#[test]
#[ignore = "needs vcan and vivid: tests/vm/run.sh"]
fn v4l2_hil_stalled_camera_ends_in_safe_stop() {
    let name = "camera stalled";
    let (t, recs) = camera_fault_run(name, || {
        set_control(
            "/dev/video2",
            "Percentage of Dropped Buffers",
            Value::Integer(100),
        )
    });
    set_control(
        "/dev/video2",
        "Percentage of Dropped Buffers",
        Value::Integer(0),
    );
    // Detectable once `cameras.timeout_ms` has passed without a frame.
    check_reaction(
        name,
        &recs,
        t + TIMEOUT_MS * 1_000_000,
        Faults::PERCEPTION_ERROR,
    );
}

#[test]
#[ignore = "needs vcan and vivid: tests/vm/run.sh"]
fn v4l2_hil_removed_camera_ends_in_safe_stop() {
    let name = "camera removed";
    let (t, recs) = camera_fault_run(name, || {
        set_control("/dev/video4", "Disconnect", Value::None)
    });
    check_reaction(name, &recs, t, Faults::PERCEPTION_ERROR);
}
