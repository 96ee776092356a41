//! `neat-rt tune` end to end on the seeded model exported with every trunk
//! form: a short tune (`--frames 2`) writes a valid `tuning.json` for this
//! machine, `bench` reports it applied, and a stale or malformed file is
//! reported ignored with the reason. No timing is asserted.

mod common;

use serde_json::Value;
use std::path::Path;
use std::process::{Command, Output};

const BIN: &str = env!("CARGO_BIN_EXE_neat-rt");

fn ok(out: &Output) -> String {
    assert!(
        out.status.success(),
        "status {:?}: {}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout.clone()).unwrap()
}

/// `bench`'s `tuning` block and stderr for one short frame.
fn bench_tuning(model: &Path) -> (Value, String) {
    let out = Command::new(BIN)
        .args(["bench", "--model"])
        .arg(model)
        .args(["--frames", "1", "--warmup", "0", "--control-steps", "0"])
        .args(["--periods", "0", "--json"])
        .output()
        .unwrap();
    let v: Value = serde_json::from_str(ok(&out).trim()).unwrap();
    (
        v["tuning"].clone(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn tune_writes_a_valid_file_that_bench_applies_and_a_stale_one_is_ignored() {
    let tmp = tempfile::tempdir().unwrap();
    let model = common::export_model(
        &["--seed", "1", "--no-verify", "--trunk-forms", "all"],
        &tmp.path().join("model"),
    );
    let (before, _) = bench_tuning(&model);
    assert_eq!(before["status"], "absent", "{before}");

    let out = Command::new(BIN)
        .args(["tune", "--model"])
        .arg(&model)
        .args(["--frames", "2", "--max-threads", "1", "--json"])
        .output()
        .unwrap();
    let printed: Value = serde_json::from_str(ok(&out).trim()).unwrap();
    let text = std::fs::read_to_string(model.join("tuning.json")).unwrap();
    let file: Value = serde_json::from_str(&text).unwrap();
    assert_eq!(printed, file);
    assert_eq!(file["format"], 2);
    assert_eq!(
        file["model_sha256"],
        neat_models::manifest::sha256_file(&model.join("manifest.json")).unwrap()
    );
    assert!(file["cpu"]["vendor"]
        .as_str()
        .is_some_and(|s| !s.is_empty()));
    for stage in ["head", "tail"] {
        let cands = file[format!("{stage}_candidates")].as_array().unwrap();
        let mut forms: Vec<&str> = cands.iter().map(|c| c["form"].as_str().unwrap()).collect();
        // Fastest median first, and the choice is the first.
        assert_eq!(file[format!("{stage}_form")], forms[0], "{stage}");
        forms.sort_unstable();
        assert_eq!(forms, ["direct", "winograd", "winograd4"], "{stage}");
        for c in cands {
            assert_eq!(c["timing"]["runs"], 2);
            let t = &c["timing"];
            assert!(t["min_ms"].as_f64() <= t["median_ms"].as_f64());
            assert!(t["median_ms"].as_f64() <= t["max_ms"].as_f64());
            // The forms are one function: f32 rounding apart.
            assert!(c["max_abs_diff"].as_f64().unwrap() < 1e-3, "{c}");
        }
    }
    assert_eq!(file["frames"].as_array().unwrap().len(), 1);
    assert_eq!(file["threads"], 1);
    let frame = &file["frames"][0];
    for layout in ["tuned", "default", "whole"] {
        assert_eq!(frame[layout]["runs"], 2, "{frame}");
    }

    // `bench` runs at one thread, the count measured: the split encoder in
    // the chosen forms, or the one graph (the export's own form) where that
    // measured faster.
    let (applied, _) = bench_tuning(&model);
    assert_eq!(applied["status"], "applied", "{applied}");
    let whole = frame["whole"]["median_ms"].as_f64() < frame["tuned"]["median_ms"].as_f64();
    if whole {
        assert_eq!(applied["encoder"], "whole", "{applied}");
        assert_eq!(applied["head_form"], "winograd");
        assert_eq!(applied["tail_form"], "winograd");
    } else {
        assert_eq!(applied["encoder"], "split", "{applied}");
        assert_eq!(applied["head_form"], file["head_form"]);
        assert_eq!(applied["tail_form"], file["tail_form"]);
    }

    // Measured with another tract: ignored with the reason, a warning logged.
    let mut stale = file.clone();
    stale["tract_version"] = "0.1.0".into();
    std::fs::write(model.join("tuning.json"), stale.to_string()).unwrap();
    let (ignored, stderr) = bench_tuning(&model);
    assert_eq!(ignored["status"], "ignored");
    assert!(
        ignored["reason"].as_str().unwrap().contains("tract 0.1.0"),
        "{ignored}"
    );
    assert!(
        stderr.contains("WARN") && stderr.contains("tuning.json"),
        "{stderr}"
    );
    assert_eq!(ignored["head_form"], "winograd");

    std::fs::write(model.join("tuning.json"), b"not json").unwrap();
    let (ignored, _) = bench_tuning(&model);
    assert!(ignored["reason"].as_str().unwrap().starts_with("malformed"));

    // A bad count is a usage error.
    let out = Command::new(BIN)
        .args(["tune", "--model"])
        .arg(&model)
        .args(["--frames", "0"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
}
