//! Bounded memory over a long run: `neat-rt run` (scripted perception,
//! virtual bus, 50 ms period, recorder on with telemetry, log and CAN log,
//! rotating at 256 KiB with 3 files kept) for `NEAT_RSS_MINUTES` (default
//! 30), its VmRSS sampled from /proc at the start and after every minute.
//!
//! Criterion: after the warm-up minute, no sample exceeds the sample taken
//! at the end of minute 1 by more than `NEAT_RSS_BOUND_KB` (default 1024
//! kB). The samples go to `NEAT_RSS_OUT` (default
//! `target/tmp/rss-samples.json`) and stdout. `tests/run-all.sh` runs it in
//! the background while the other tests run.

use std::os::unix::process::CommandExt;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

fn env_u64(key: &str, default: u64) -> u64 {
    std::env::var(key)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// VmRSS of `pid`, kB.
fn rss_kb(pid: u32) -> Option<u64> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    s.lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))?
        .split_whitespace()
        .next()?
        .parse()
        .ok()
}

fn cpu_model() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find_map(|l| l.strip_prefix("model name"))
                .map(|l| l.trim_start_matches([' ', '\t', ':']).to_string())
        })
        .unwrap_or_default()
}

/// Ends the run when the test ends, also on a failed assertion.
struct Kill(Child);

impl Drop for Kill {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

#[test]
#[ignore = "long: 30 minutes by default (tests/run-all.sh runs it in the background)"]
fn rss_stays_flat_over_a_long_run() {
    let minutes = env_u64("NEAT_RSS_MINUTES", 30).max(2);
    let bound_kb = env_u64("NEAT_RSS_BOUND_KB", 1024);
    let out_path = std::env::var("NEAT_RSS_OUT")
        .unwrap_or_else(|_| concat!(env!("CARGO_TARGET_TMPDIR"), "/rss-samples.json").to_string());
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("neat.toml");
    std::fs::write(
        &cfg,
        format!(
            r#"
[control]
period_ms = 50.0
max_perception_age_ms = 500.0

[can]
transport = "virtual"

[perception]
mode = "scripted"

[realtime]
cpu_latency_request = false

[realtime.control]
fifo_priority = 0
mlockall = false

[realtime.perception]
fifo_priority = 0

[logging]
telemetry = "{tel}"
log = "{log}"
can = true
max_bytes = 262144
keep_files = 3
"#,
            tel = dir.path().join("telemetry.bin").display(),
            log = dir.path().join("rt.log").display(),
        ),
    )
    .unwrap();
    let run_out = dir.path().join("run.out");
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_neat-rt"));
    cmd.args(["run", "--config"])
        .arg(&cfg)
        .stdout(std::fs::File::create(&run_out).unwrap())
        .stderr(Stdio::null());
    // SAFETY: prctl only, between fork and exec: the run dies with this test.
    unsafe {
        cmd.pre_exec(|| {
            libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL);
            Ok(())
        });
    }
    let mut child = Kill(cmd.spawn().unwrap());
    let pid = child.0.id();
    let t0 = Instant::now();
    let mut samples_kb = vec![rss_kb(pid).unwrap_or(0)];
    println!("minute 0: VmRSS {} kB", samples_kb[0]);
    for m in 1..=minutes {
        let next = Duration::from_secs(60 * m);
        std::thread::sleep(next.saturating_sub(t0.elapsed()));
        let kb = rss_kb(pid).unwrap_or_else(|| panic!("neat-rt run ended before minute {m}"));
        samples_kb.push(kb);
        println!("minute {m}: VmRSS {kb} kB");
    }
    // SAFETY: plain kill(2) of our own child.
    unsafe { libc::kill(pid as i32, libc::SIGTERM) };
    let exit_code = child.0.wait().ok().and_then(|s| s.code());
    let summary = std::fs::read_to_string(&run_out).unwrap_or_default();
    let warm_kb = samples_kb[1];
    let peak_kb = samples_kb[1..].iter().copied().max().unwrap_or(0);
    let growth_kb = peak_kb.saturating_sub(warm_kb);
    let segments = |stem: &str| {
        std::fs::read_dir(dir.path())
            .unwrap()
            .flatten()
            .filter(|e| {
                let n = e.file_name().to_string_lossy().into_owned();
                n.starts_with(&format!("{stem}-")) && !n.starts_with('.')
            })
            .count()
    };
    let files_kept = [segments("telemetry"), segments("rt"), segments("can")];
    // "recorded B bytes in F files (R old removed, S syncs)"
    let recorded: Vec<u64> = summary
        .lines()
        .find_map(|l| l.strip_prefix("recorded"))
        .map(|l| {
            l.split(|c: char| !c.is_ascii_digit())
                .filter_map(|w| w.parse().ok())
                .collect()
        })
        .unwrap_or_default();
    let result = serde_json::json!({
        "what": "VmRSS of `neat-rt run` (scripted perception, virtual bus, 50 ms period, telemetry + log + CAN log rotating at 256 KiB, 3 files kept), sampled every minute",
        "date_utc": neat_runtime::recorder::utc_stamp(now_ns()),
        "machine": { "cpu": cpu_model(), "cpus": std::thread::available_parallelism().map_or(0, |n| n.get()) },
        "minutes": minutes,
        "samples_kb": samples_kb,
        "criterion": format!("max(samples from minute 1 on) - sample at minute 1 <= {bound_kb} kB"),
        "warm_kb": warm_kb,
        "peak_after_warm_kb": peak_kb,
        "growth_kb": growth_kb,
        "bound_kb": bound_kb,
        "recorded_bytes_files_removed_syncs": recorded,
        "files_kept": { "telemetry": files_kept[0], "log": files_kept[1], "can": files_kept[2] },
        "exit_status": exit_code,
        "pass": growth_kb <= bound_kb && exit_code == Some(0),
    });
    let text = serde_json::to_string_pretty(&result).unwrap();
    if let Some(parent) = std::path::Path::new(&out_path).parent() {
        let _ = std::fs::create_dir_all(parent);
    }
    std::fs::write(&out_path, format!("{text}\n")).unwrap();
    println!("{text}\n(written to {out_path})");
    assert_eq!(
        exit_code,
        Some(0),
        "neat-rt run did not end cleanly:\n{summary}"
    );
    assert!(
        growth_kb <= bound_kb,
        "VmRSS grew {growth_kb} kB after the warm-up minute (bound {bound_kb} kB): {samples_kb:?}"
    );
    for (stream, n) in ["telemetry", "log", "can"].iter().zip(files_kept) {
        assert!(n <= 3, "{n} {stream} files kept, limit 3");
    }
}

/// CLOCK_REALTIME now, ns.
fn now_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}
