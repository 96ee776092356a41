//! The flight recorder through `neat-rt run` as a child process (scripted
//! perception, virtual bus): `kill -9` at a random moment loses at most the
//! last two periods of telemetry; a full disk (RLIMIT_FSIZE) degrades the log
//! but not the run; every run writes new files; bad paths are refused by key;
//! the MCAP export reads back in the `mcap` Python package with the same
//! counts and values; the CAN log decodes in cantools with `can/neat.dbc`.
//! The long RSS run is `tests/recorder_rss.rs`.

use neat_runtime::recorder::stream_files;
use neat_runtime::rt::monotonic_ns;
use neat_runtime::telemetry::{self, TickRecord};
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

fn neat_rt() -> Command {
    Command::new(env!("CARGO_BIN_EXE_neat-rt"))
}

/// A scripted, virtual-bus config with `period_ms` recording telemetry and
/// log into `dir`.
fn config(dir: &Path, period_ms: u64, extra_logging: &str) -> PathBuf {
    let text = format!(
        r#"
[control]
period_ms = {period_ms}.0
max_perception_age_ms = 500.0
status_period_ms = 100.0

[can]
transport = "virtual"

[perception]
mode = "scripted"
min_period_ms = 50.0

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
{extra_logging}
"#,
        tel = dir.join("telemetry.bin").display(),
        log = dir.join("rt.log").display(),
    );
    let p = dir.join("neat.toml");
    std::fs::write(&p, text).unwrap();
    p
}

fn run_ticks(cfg: &Path, ticks: u64) -> Output {
    neat_rt()
        .args(["run", "--ticks", &ticks.to_string(), "--config"])
        .arg(cfg)
        .output()
        .expect("start neat-rt run")
}

fn assert_contiguous(recs: &[TickRecord], what: &str) {
    assert!(!recs.is_empty(), "{what}: no records");
    for (i, r) in recs.iter().enumerate() {
        assert_eq!(r.tick, i as u64, "{what}: tick {i} missing or out of order");
    }
}

/// Waits until the telemetry holds at least `n` ticks.
fn wait_for_ticks(tel: &Path, n: usize, limit: Duration) -> bool {
    let t0 = Instant::now();
    while t0.elapsed() < limit {
        if telemetry::read_file(tel).is_ok_and(|r| r.len() >= n) {
            return true;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    false
}

#[test]
fn kill_9_at_a_random_moment_loses_at_most_two_periods() {
    // The product's period: the recorder drains every 20 ms.
    let period_ms = 50;
    let period_ns = period_ms * 1_000_000;
    let mut lost = Vec::new();
    for round in 0..3u64 {
        let dir = tempfile::tempdir().unwrap();
        let cfg = config(dir.path(), period_ms, "");
        let tel = dir.path().join("telemetry.bin");
        let mut child = neat_rt()
            .args(["run", "--config"])
            .arg(&cfg)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("start neat-rt run");
        assert!(
            wait_for_ticks(&tel, 10, Duration::from_secs(60)),
            "round {round}: no telemetry"
        );
        // A moment that is no multiple of anything the recorder does.
        let wait_ms = (monotonic_ns() / 1000 + round * 337) % 1500;
        std::thread::sleep(Duration::from_millis(wait_ms));
        let kill_ns = monotonic_ns();
        // SAFETY: plain kill(2) of our own child.
        assert_eq!(unsafe { libc::kill(child.id() as i32, libc::SIGKILL) }, 0);
        child.wait().unwrap();
        let f = telemetry::open_file(&tel).unwrap();
        assert_contiguous(&f.records, "after kill -9");
        let last = f.records.last().unwrap();
        let behind_ns = kill_ns.saturating_sub(last.woke_ns);
        assert!(
            behind_ns <= 2 * period_ns,
            "round {round}: the last tick on disk woke {:.1} ms before the kill",
            behind_ns as f64 / 1e6
        );
        lost.push((behind_ns / period_ns, behind_ns as f64 / 1e6));
        // The log decodes too (its tail may be cut).
        let log = neat_runtime::rtlog::open_file(&dir.path().join("rt.log")).unwrap();
        assert!(log
            .events
            .iter()
            .any(|e| e.text.contains("runtime started")));
    }
    println!("kill -9: (ticks lost, ms from the last tick on disk to the kill) {lost:?}");
}

#[test]
fn a_full_disk_degrades_the_log_but_not_the_run() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = config(dir.path(), 20, "");
    let limit_bytes: libc::rlim_t = 12 * 1024;
    let mut cmd = neat_rt();
    cmd.args(["run", "--ticks", "150", "--config"]).arg(&cfg);
    // SAFETY: only async-signal-safe calls between fork and exec.
    unsafe {
        cmd.pre_exec(move || {
            let lim = libc::rlimit {
                rlim_cur: limit_bytes,
                rlim_max: limit_bytes,
            };
            if libc::setrlimit(libc::RLIMIT_FSIZE, &lim) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            // Ignored, so that a write past the limit fails with EFBIG.
            libc::signal(libc::SIGXFSZ, libc::SIG_IGN);
            Ok(())
        });
    }
    let out = cmd.output().expect("start neat-rt run");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stdout}\n{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    let ticks: u64 = stdout
        .lines()
        .find_map(|l| {
            l.strip_prefix("ticks")?
                .split_whitespace()
                .next()?
                .parse()
                .ok()
        })
        .unwrap_or(0);
    assert!(ticks >= 150, "the run went on: {stdout}");
    assert!(stdout.contains("log degraded       yes"), "{stdout}");
    let f = telemetry::open_file(&dir.path().join("telemetry.bin")).unwrap();
    assert_contiguous(&f.records, "full disk");
    assert!((f.records.len() as u64) < ticks, "the limit cut the file");
    for p in stream_files(&dir.path().join("telemetry.bin")) {
        assert!(std::fs::metadata(&p).unwrap().len() <= limit_bytes);
    }
    // The wire bit (STS_LogDegraded) is covered by runtime/tests/recorder_status.rs.
    println!("{stdout}");
}

#[test]
fn every_run_writes_new_files_and_the_path_links_the_newest() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = config(dir.path(), 20, "");
    for _ in 0..2 {
        let out = run_ticks(&cfg, 5);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        // Distinct stamps: runs start at least a second apart.
        std::thread::sleep(Duration::from_millis(1100));
    }
    let link = dir.path().join("telemetry.bin");
    let files = stream_files(&link);
    assert_eq!(files.len(), 2, "{files:?}");
    for p in &files {
        assert_contiguous(&telemetry::read_file(p).unwrap(), "each run");
    }
    let target = std::fs::read_link(&link).unwrap();
    assert_eq!(Some(target.as_os_str()), files[1].file_name());
    assert_eq!(stream_files(&dir.path().join("rt.log")).len(), 2);
}

#[test]
fn same_or_unwritable_paths_are_refused_before_the_run() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("neat.toml");
    let same = dir.path().join("both.bin");
    std::fs::write(
        &p,
        format!(
            "[can]\ntransport = \"virtual\"\n[perception]\nmode = \"scripted\"\n\
             [logging]\ntelemetry = \"{0}\"\nlog = \"{0}\"\n",
            same.display()
        ),
    )
    .unwrap();
    let out = run_ticks(&p, 5);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(stderr.contains("logging.log"), "{stderr}");
    assert!(!same.exists());
    std::fs::write(
        &p,
        "[can]\ntransport = \"virtual\"\n[perception]\nmode = \"scripted\"\n\
         [logging]\ntelemetry = \"/proc/self/no-such-dir/t.bin\"\n",
    )
    .unwrap();
    let out = run_ticks(&p, 5);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "must refuse: {stderr}");
    assert!(stderr.contains("logging.telemetry"), "{stderr}");
    assert!(!stderr.contains("ticks "), "nothing ran: {stderr}");
}

const READ_MCAP: &str = r#"
import json, sys
from mcap.reader import make_reader
counts, ticks, speeds = {}, [], []
with open(sys.argv[1], "rb") as f:
    for schema, channel, message in make_reader(f).iter_messages():
        assert schema.encoding == "jsonschema" and channel.message_encoding == "json"
        counts[channel.topic] = counts.get(channel.topic, 0) + 1
        if channel.topic == "/neat/telemetry":
            m = json.loads(message.data)
            ticks.append(m["tick"])
            speeds.append(m["speed_mps"])
            assert message.log_time == m["t_utc_ns"]
print(json.dumps({"counts": counts, "ticks": ticks, "speeds": speeds}))
"#;

#[test]
fn mcap_export_reads_back_in_the_python_mcap_package() {
    if Command::new("python3").arg("--version").output().is_err() {
        println!("skipped: python3 is not installed");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let cfg = config(dir.path(), 20, "");
    let out = run_ticks(&cfg, 60);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let (tel, log) = (dir.path().join("telemetry.bin"), dir.path().join("rt.log"));
    let mcap = dir.path().join("run.mcap");
    let exp = neat_rt()
        .args(["log", "export", "--format", "mcap", "--telemetry"])
        .arg(&tel)
        .arg("--log")
        .arg(&log)
        .arg("--out")
        .arg(&mcap)
        .output()
        .unwrap();
    assert!(
        exp.status.success(),
        "{}",
        String::from_utf8_lossy(&exp.stderr)
    );
    let py = Command::new("python3")
        .args(["-c", READ_MCAP])
        .arg(&mcap)
        .output()
        .unwrap();
    let pyerr = String::from_utf8_lossy(&py.stderr);
    assert!(
        py.status.success(),
        "python mcap reader failed (install it with `pip install mcap`): {pyerr}"
    );
    let got: serde_json::Value = serde_json::from_slice(&py.stdout).unwrap();
    let recs = telemetry::read_file(&tel).unwrap();
    let events = neat_runtime::rtlog::decode_file(&log).unwrap();
    let changes = events
        .iter()
        .filter(|e| {
            [
                neat_runtime::rtlog::id::STATE,
                neat_runtime::rtlog::id::FAULTS,
            ]
            .contains(&e.event.callsite)
        })
        .count();
    let mut seqs: Vec<u64> = recs
        .iter()
        .map(|r| r.perception_seq)
        .filter(|s| *s != 0)
        .collect();
    seqs.dedup();
    let c = &got["counts"];
    assert_eq!(c["/neat/telemetry"], recs.len(), "{got}");
    assert_eq!(c["/neat/actuation"], recs.len(), "{got}");
    assert_eq!(c["/neat/events"], events.len(), "{got}");
    assert_eq!(c["/neat/state"], changes, "{got}");
    assert_eq!(c["/neat/perception"], seqs.len(), "{got}");
    let ticks: Vec<u64> = recs.iter().map(|r| r.tick).collect();
    assert_eq!(got["ticks"], serde_json::json!(ticks));
    let speeds: Vec<f64> = got["speeds"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    for (r, s) in recs.iter().zip(&speeds) {
        assert!((f64::from(r.speed_mps) - s).abs() < 1e-6);
    }

    // CSV: one row per tick, as many fields as columns; JSON: one line per message.
    let csv = dir.path().join("run.csv");
    let exp = neat_rt()
        .args(["log", "export", "--format", "csv", "--telemetry"])
        .arg(&tel)
        .arg("--log")
        .arg(&log)
        .arg("--out")
        .arg(&csv)
        .output()
        .unwrap();
    assert!(
        exp.status.success(),
        "{}",
        String::from_utf8_lossy(&exp.stderr)
    );
    let text = std::fs::read_to_string(&csv).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    assert!(header.contains(&"speed_mps") && header.contains(&"wake_latency_us"));
    let rows: Vec<&str> = lines.collect();
    assert_eq!(rows.len(), recs.len());
    for r in &rows {
        assert_eq!(r.split(',').count(), header.len(), "{r}");
    }
    assert!(dir.path().join("run.events.csv").exists());
    let json = dir.path().join("run.jsonl");
    let exp = neat_rt()
        .args(["log", "export", "--format", "json", "--telemetry"])
        .arg(&tel)
        .arg("--out")
        .arg(&json)
        .output()
        .unwrap();
    assert!(
        exp.status.success(),
        "{}",
        String::from_utf8_lossy(&exp.stderr)
    );
    let n = std::fs::read_to_string(&json).unwrap().lines().count();
    assert_eq!(n, 2 * recs.len() + seqs.len());
}

#[test]
fn can_log_decodes_with_cantools_and_the_dbc() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = config(dir.path(), 20, "can = true\n");
    let out = run_ticks(&cfg, 60);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let log = dir.path().join("can.log");
    let recs = neat_can::candump::read_log_file(&log).unwrap();
    let frames_sent: usize = stdout
        .lines()
        .find_map(|l| {
            l.strip_prefix("frames sent")?
                .split_whitespace()
                .next()?
                .parse()
                .ok()
        })
        .unwrap();
    // No other node on this virtual bus: the log is what the runtime sent.
    assert_eq!(recs.len(), frames_sent, "{stdout}");
    assert!(
        stdout.contains(&format!("({frames_sent} frames)")),
        "{stdout}"
    );
    let names: Vec<&str> = recs
        .iter()
        .map(|r| match r.event {
            neat_can::RxEvent::Frame(f) => neat_can::spec::message_for_id(f.id()).unwrap().name,
            neat_can::RxEvent::Error(e) => panic!("error frame {e:?}"),
        })
        .collect();

    // `log export` joins the CAN log as /neat/can: every frame, decoded by
    // the contract, on the telemetry's monotonic clock.
    let json = dir.path().join("export.jsonl");
    let ex = neat_rt()
        .args(["log", "export", "--format", "json", "--telemetry"])
        .arg(dir.path().join("telemetry.bin"))
        .arg("--can")
        .arg(&log)
        .arg("--out")
        .arg(&json)
        .output()
        .unwrap();
    assert!(
        ex.status.success(),
        "{}",
        String::from_utf8_lossy(&ex.stderr)
    );
    let lines: Vec<serde_json::Value> = std::fs::read_to_string(&json)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let can: Vec<&serde_json::Value> = lines.iter().filter(|v| v["topic"] == "/neat/can").collect();
    let ticks: Vec<u64> = lines
        .iter()
        .filter(|v| v["topic"] == "/neat/telemetry")
        .map(|v| v["t_mono_ns"].as_u64().unwrap())
        .collect();
    assert_eq!(
        can.len(),
        recs.len(),
        "one /neat/can message per CAN log frame"
    );
    let exported: Vec<&str> = can.iter().map(|v| v["name"].as_str().unwrap()).collect();
    assert_eq!(exported, names, "exported frames in CAN log order");
    assert!(
        can.iter().all(|v| v["valid"] == true),
        "every frame passes the contract"
    );
    let (t0, t1) = (ticks[0], *ticks.last().unwrap());
    for v in &can {
        let t = v["t_mono_ns"].as_u64().unwrap();
        // Sent from ticks: on the ticks' clock, within the run (plus the
        // anchor's and the wall clock's microsecond resolution).
        assert!(
            t + 1_000_000 >= t0 && t <= t1 + 200_000_000,
            "CAN frame at {t} ns outside the run's ticks {t0}..{t1}"
        );
    }

    if Command::new("python3")
        .args(["-c", "import cantools"])
        .output()
        .map_or(true, |o| !o.status.success())
    {
        println!("cantools read-back skipped: python3 -m pip install cantools");
        return;
    }
    let dbc = concat!(env!("CARGO_MANIFEST_DIR"), "/can/neat.dbc");
    let py = Command::new("python3")
        .args(["-m", "cantools", "decode", "--single-line", dbc])
        .stdin(std::fs::File::open(&log).unwrap())
        .output()
        .unwrap();
    assert!(
        py.status.success(),
        "{}",
        String::from_utf8_lossy(&py.stderr)
    );
    let text = String::from_utf8_lossy(&py.stdout);
    let decoded: Vec<&str> = text
        .lines()
        .map(|l| {
            let m = l.split(" :: ").nth(1).unwrap_or("");
            m.split('(').next().unwrap_or("")
        })
        .collect();
    assert_eq!(decoded, names, "cantools' message names, line by line");
}
