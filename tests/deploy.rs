//! The deployment kit: the shipped example configuration `deploy/neat.toml`
//! is exactly the built-in defaults, names every key and documents each one;
//! `neat-rt run --print-config` prints it in shortest decimal form;
//! `realtime.require = true` refuses a run it cannot grant, naming what;
//! under systemd (`$NOTIFY_SOCKET`) a run sends `READY=1`, watchdog
//! keep-alives while the control task ticks, and `STOPPING=1`.

use neat_runtime::config::RuntimeConfig;
use std::collections::BTreeMap;

const FILE: &str = include_str!("../deploy/neat.toml");
const PATH: &str = "deploy/neat.toml";

/// Dotted key -> value of every leaf of a JSON tree (nulls included).
fn leaves(prefix: &str, v: &serde_json::Value, out: &mut BTreeMap<String, serde_json::Value>) {
    match v {
        serde_json::Value::Object(m) => {
            for (k, v) in m {
                let key = if prefix.is_empty() {
                    k.clone()
                } else {
                    format!("{prefix}.{k}")
                };
                leaves(&key, v, out);
            }
        }
        other => {
            out.insert(prefix.to_string(), other.clone());
        }
    }
}

fn json_leaves<T: serde::Serialize>(v: &T) -> BTreeMap<String, serde_json::Value> {
    let mut out = BTreeMap::new();
    leaves("", &serde_json::to_value(v).unwrap(), &mut out);
    out
}

/// Dotted keys written (not commented out) in a TOML text of `[table]`
/// headers and `key = value` lines (the form of `deploy/neat.toml`).
fn toml_keys(text: &str) -> Vec<String> {
    let mut table = String::new();
    let mut keys = Vec::new();
    for line in text.lines().map(str::trim) {
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        if let Some(t) = line.strip_prefix('[').and_then(|l| l.strip_suffix(']')) {
            table = t.trim().to_string();
        } else if let Some((k, _)) = line.split_once('=') {
            keys.push(format!("{table}.{}", k.trim()));
        }
    }
    keys
}

#[test]
fn example_config_parses_to_exactly_the_defaults() {
    let parsed = RuntimeConfig::from_toml_str(FILE, PATH)
        .unwrap_or_else(|e| panic!("{PATH} does not parse: {e}"));
    let (got, want) = (json_leaves(&parsed), json_leaves(&RuntimeConfig::default()));
    let differ: Vec<String> = want
        .iter()
        .filter(|(k, v)| got.get(*k) != Some(v))
        .map(|(k, v)| format!("{k}: file {:?}, default {v}", got.get(k)))
        .collect();
    assert!(
        differ.is_empty(),
        "{PATH} differs from RuntimeConfig::default() at: {}",
        differ.join("; ")
    );
    assert_eq!(parsed, RuntimeConfig::default());
}

#[test]
fn example_config_names_every_key() {
    let written = toml_keys(FILE);
    let mut missing = Vec::new();
    for (key, value) in json_leaves(&RuntimeConfig::default()) {
        let leaf = key.rsplit('.').next().unwrap();
        let shown = if value.is_null() {
            // Unset by default: shown commented out.
            FILE.lines()
                .any(|l| l.trim_start().starts_with(&format!("# {leaf} = ")))
        } else {
            written.contains(&key)
        };
        if !shown {
            missing.push(key);
        }
    }
    assert!(
        missing.is_empty(),
        "{PATH} does not show these keys of RuntimeConfig::default(): {}",
        missing.join(", ")
    );
}

#[test]
fn every_key_in_the_example_config_has_a_comment_above_it() {
    let lines: Vec<&str> = FILE.lines().collect();
    for (i, l) in lines.iter().enumerate() {
        let t = l.trim();
        if t.is_empty() || t.starts_with('#') || t.starts_with('[') {
            continue;
        }
        let above = lines[..i].iter().rev().find(|p| !p.trim().is_empty());
        assert!(
            above.is_some_and(|p| p.trim_start().starts_with('#')),
            "{PATH}:{}: `{t}` has no comment (unit, range, default) above it",
            i + 1
        );
    }
}

fn neat_rt() -> std::process::Command {
    std::process::Command::new(env!("CARGO_BIN_EXE_neat-rt"))
}

/// `neat-rt run --print-config [--config FILE]`: its stdout.
fn print_config(config: Option<&std::path::Path>) -> String {
    let mut cmd = neat_rt();
    cmd.args(["run", "--print-config"]);
    if let Some(c) = config {
        cmd.arg("--config").arg(c);
    }
    let out = cmd.output().unwrap();
    assert!(
        out.status.success(),
        "--print-config failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

#[test]
fn print_config_prints_the_example_values_in_shortest_form() {
    let defaults = print_config(None);
    assert!(
        defaults.contains("max_steer_delta_per_tick = 0.1\n")
            && defaults.contains("safe_stop_steer_delta_per_tick = 0.05\n"),
        "{defaults}"
    );
    assert!(
        !defaults.contains("0000000"),
        "a value printed widened:\n{defaults}"
    );
    let example = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join(PATH);
    assert_eq!(print_config(Some(&example)), defaults);
    // What it prints reads back to the same values.
    let dir = tempfile::tempdir().unwrap();
    let again = dir.path().join("printed.toml");
    std::fs::write(&again, &defaults).unwrap();
    assert_eq!(print_config(Some(&again)), defaults);
}

/// A run that needs nothing but this process: scripted perception on the
/// in-process bus, no real-time requests unless `realtime` adds them.
fn scripted_config(dir: &std::path::Path, realtime: &str) -> std::path::PathBuf {
    let path = dir.join("neat.toml");
    std::fs::write(
        &path,
        format!(
            r#"
[can]
transport = "virtual"

[perception]
mode = "scripted"

[realtime]
cpu_latency_request = false
{realtime}

[realtime.control]
fifo_priority = 0
mlockall = false
"#
        ),
    )
    .unwrap();
    path
}

#[test]
fn realtime_require_refuses_the_run_naming_what_was_refused() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = scripted_config(
        dir.path(),
        "require = true\n\n[realtime.perception]\nfifo_priority = 0\ncpu = 1023\nmlockall = false\n",
    );
    let out = neat_rt()
        .args(["run", "--ticks", "5", "--config"])
        .arg(&cfg)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(
        out.status.code(),
        Some(8),
        "exit code of a refused run: {stderr}"
    );
    assert!(
        stderr.contains("realtime.require = true")
            && stderr.contains("pinning the perception task to CPU 1023 (realtime.perception.cpu)"),
        "{stderr}"
    );
    // The same request without `require` is a warning and the run goes on.
    let cfg = scripted_config(
        dir.path(),
        "require = false\n\n[realtime.perception]\nfifo_priority = 0\ncpu = 1023\nmlockall = false\n",
    );
    let out = neat_rt()
        .args(["run", "--ticks", "5", "--config"])
        .arg(&cfg)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("ticks"), "no run summary: {stdout}");
}

#[test]
fn under_systemd_a_run_notifies_ready_keepalives_and_stopping() {
    use std::os::unix::net::UnixDatagram;
    let dir = tempfile::tempdir().unwrap();
    let cfg = scripted_config(dir.path(), "");
    let sock_path = dir.path().join("notify");
    let sock = UnixDatagram::bind(&sock_path).unwrap();
    sock.set_read_timeout(Some(std::time::Duration::from_secs(20)))
        .unwrap();
    // 40 ticks of 50 ms: 2 s of keep-alives at most every 100 ms.
    let child = neat_rt()
        .args(["run", "--ticks", "40", "--config"])
        .arg(&cfg)
        .env("NOTIFY_SOCKET", &sock_path)
        .env("WATCHDOG_USEC", "200000")
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut got = Vec::new();
    let mut buf = [0u8; 256];
    while let Ok(n) = sock.recv(&mut buf) {
        let m = String::from_utf8_lossy(&buf[..n]).into_owned();
        let last = m == "STOPPING=1";
        got.push(m);
        if last {
            break;
        }
    }
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(
        got.first().map(String::as_str),
        Some("READY=1"),
        "{got:?} {stderr}"
    );
    assert_eq!(
        got.last().map(String::as_str),
        Some("STOPPING=1"),
        "{got:?} {stderr}"
    );
    let keepalives = got.iter().filter(|m| *m == "WATCHDOG=1").count();
    assert!(
        keepalives >= 3 && keepalives == got.len() - 2,
        "{got:?} {stderr}"
    );
}
