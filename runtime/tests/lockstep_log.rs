//! The lockstep CAN log as an artefact: a closed-loop scripted drive (engage,
//! cruise, red-light stop and restart) through the whole lockstep stack,
//! every frame on the bus as a candump line. The same inputs give the same
//! bytes; with `NEAT_LOCKSTEP_LOG=FILE` the log is also written to FILE, so
//! that builds for different architectures can be compared
//! (`tests/arm/run.sh` hashes the x86_64 and aarch64 logs).

mod runtime_common;

use neat_runtime::rtlog::RtLogger;
use neat_runtime::ControlParams;
use runtime_common::Harness;
use std::sync::atomic::AtomicU64;

/// 12 s simulated at 10 ms steps, lateral start offset 0.5 m, red light 8-10 s.
fn drive() -> String {
    let mut h = Harness::new(0.5, Some((8.0, 10.0)), ControlParams::default());
    let dropped = AtomicU64::new(0);
    let mut log = RtLogger::disabled(&dropped);
    h.run_until(12_000_000_000, &mut log);
    h.log
}

#[test]
fn lockstep_can_log_is_reproducible_and_written_on_request() {
    let a = drive();
    let b = drive();
    let lines = a.lines().count();
    assert!(lines > 1500, "log too short: {lines} lines");
    assert!(a == b, "two lockstep runs differ");
    // The runtime's actuation (0x120) and status (0x310) frames are in it,
    // next to the vehicle's.
    let ids: std::collections::BTreeSet<&str> = a
        .lines()
        .filter_map(|l| l.split_whitespace().nth(2)?.split('#').next())
        .collect();
    assert!(
        ids.contains("120") && ids.contains("310") && ids.len() >= 5,
        "frame ids in the log: {ids:?}"
    );
    if let Some(path) = std::env::var_os("NEAT_LOCKSTEP_LOG") {
        std::fs::write(&path, &a)
            .unwrap_or_else(|e| panic!("write {}: {e}", std::path::Path::new(&path).display()));
        eprintln!(
            "lockstep log: {lines} lines, {} bytes -> {}",
            a.len(),
            std::path::Path::new(&path).display()
        );
    }
}
