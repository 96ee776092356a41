//! `neat-rt bench` end to end on the seeded model: the JSON interface,
//! the control phases (allocation counts, periods), the interleaved baseline, the PNG
//! and bad arguments. No timing is asserted, only structure and counts.

mod common;

use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;

const BIN: &str = env!("CARGO_BIN_EXE_neat-rt");

fn export(dir: &Path) -> PathBuf {
    common::export_model(&["--seed", "1", "--no-verify"], &dir.join("model"))
}

fn stats_ok(v: &Value, key: &str) {
    let s = &v[key];
    let get = |k: &str| {
        s[k].as_f64()
            .unwrap_or_else(|| panic!("{key}.{k} missing in {v}"))
    };
    let (min, p50, p99, p999, max) = (get("min"), get("p50"), get("p99"), get("p999"), get("max"));
    assert!(
        0.0 <= min && min <= p50 && p50 <= p99 && p99 <= p999 && p999 <= max,
        "{key}: {s}"
    );
}

#[test]
fn bench_json_has_every_stage_control_phases_and_baseline() {
    let tmp = tempfile::tempdir().unwrap();
    let model = export(tmp.path());
    let png = tmp.path().join("wake.png");
    let out = Command::new(BIN)
        .args(["bench", "--model"])
        .arg(&model)
        .args(["--frames", "2", "--warmup", "1", "--threads", "1", "--json"])
        .args([
            "--control-steps",
            "20000",
            "--periods",
            "200",
            "--period-us",
            "500",
        ])
        .args(["--load", "model", "--baseline-model"])
        .arg(&model)
        .arg("--png")
        .arg(&png)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8(out.stdout).unwrap();
    let lines: Vec<&str> = stdout.lines().filter(|l| !l.trim().is_empty()).collect();
    assert_eq!(lines.len(), 1, "one JSON object: {stdout}");
    let v: Value = serde_json::from_str(lines[0]).unwrap();
    for key in [
        "frame_ms",
        "preprocess_ms",
        "encoder_ms",
        "field_ms",
        "decode_ms",
        "control_us",
    ] {
        stats_ok(&v, key);
    }
    assert_eq!(v["frames"], 2);
    assert_eq!(v["threads"], 1);
    assert!(v["cpu"].as_str().is_some_and(|s| !s.is_empty()));
    assert!(v["machine"]["logical_cpus"].as_u64().unwrap() >= 1);
    assert_eq!(v["machine"]["arch"], std::env::consts::ARCH);
    assert!(v["machine"]["tract"]["isa"]
        .as_str()
        .is_some_and(|s| !s.is_empty()));
    // Every graph the frame runs names the kernels of its matrix products.
    let kernels = v["kernels"].as_array().expect("kernels");
    assert!(
        kernels.iter().any(|k| k["graph"] == "field.onnx"
            && k["macs"].as_u64().unwrap_or(0) > 0
            && k["kernel"].as_str().is_some_and(|s| !s.is_empty())),
        "no kernel of field.onnx: {kernels:?}"
    );
    assert!(
        kernels.iter().any(|k| k["graph"]
            .as_str()
            .is_some_and(|g| g.starts_with("encoder"))),
        "no encoder kernel: {kernels:?}"
    );

    let steps = &v["control_steps"];
    assert_eq!(steps["steps"], 20000);
    assert_eq!(steps["allocations"], 0, "the controller step allocates");
    stats_ok(steps, "step_us");

    let lp = &v["control_loop"];
    assert_eq!(lp["periods"], 200);
    assert_eq!(lp["period_us"], 500);
    assert_eq!(lp["allocations_total"], 0, "the control tick allocates");
    assert_eq!(lp["load"]["kind"], "model");
    stats_ok(lp, "wakeup_us");

    // The same model as its own baseline: both columns are filled.
    let b = &v["baseline"];
    stats_ok(b, "field_ms");
    assert!(b["field_ratio_p50"].as_f64().unwrap() > 0.0);

    let img = image::open(&png).unwrap();
    assert_eq!((img.width(), img.height()), (1000, 600));
}

#[test]
fn bench_refuses_bad_arguments_by_name() {
    let tmp = tempfile::tempdir().unwrap();
    let missing = tmp.path().join("nope");
    let cases: [(&[&str], &str); 4] = [
        (&["--frames", "0"], "--frames"),
        (&["--period-us", "0"], "--period-us"),
        (&["--control-cpu", "4096"], "--control-cpu"),
        (&["--load-seconds", "0"], "--load-seconds"),
    ];
    for (args, name) in cases {
        let out = Command::new(BIN)
            .args(["bench", "--model"])
            .arg(&missing)
            .args(args)
            .output()
            .unwrap();
        assert!(!out.status.success(), "{args:?} accepted");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(name), "{args:?}: {err}");
    }
    // A missing model directory is named.
    let out = Command::new(BIN)
        .args(["bench", "--model"])
        .arg(&missing)
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("nope"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}
