//! `neat-rt infer` on altered model directories: every alteration is refused
//! before anything runs, with an error naming the file or field, a non-zero
//! exit and no panic.

mod common;

use neat_models::contract::{ENCODER_FILE, ENCODER_HEAD_FILE, FIELD_FILE, MANIFEST_FILE};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

const BIN: &str = env!("CARGO_BIN_EXE_neat-rt");

fn image(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/images")
        .join(name)
}

/// A small seeded model (crop 64, 2x2 anchors), exported once for this file.
fn model() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let tmp = common::scratch_dir("model_integrity");
        let cfg = tmp.join("small.toml");
        std::fs::write(&cfg, "crop_px = 64\nvert_anchors = 2\nhorz_anchors = 2\n").unwrap();
        let args = [
            "--seed".as_ref(),
            "1".as_ref(),
            "--config".as_ref(),
            cfg.as_os_str(),
        ];
        common::export_model(&args, &tmp.join("model"))
    })
}

/// A copy of the model directory to alter.
fn copy_model(tmp: &Path) -> PathBuf {
    let dir = tmp.join("model");
    std::fs::create_dir(&dir).unwrap();
    for e in std::fs::read_dir(model()).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), dir.join(e.file_name())).unwrap();
    }
    dir
}

fn edit_manifest(dir: &Path, edit: impl FnOnce(&mut serde_json::Value)) {
    let path = dir.join(MANIFEST_FILE);
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    edit(&mut v);
    std::fs::write(&path, serde_json::to_string_pretty(&v).unwrap()).unwrap();
}

fn infer(model: &Path) -> Output {
    Command::new(BIN)
        .arg("infer")
        .arg("--model")
        .arg(model)
        .arg("--front")
        .arg(image("front.png"))
        .arg("--left")
        .arg(image("left.png"))
        .arg("--right")
        .arg(image("right.png"))
        .args(["--speed", "4.2", "--target", "1.5,-12", "--json"])
        .output()
        .unwrap()
}

fn assert_refused(out: &Output, needles: &[&str]) {
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "expected failure: {err}");
    assert!(!err.contains("panicked"), "panicked: {err}");
    assert!(out.stdout.is_empty(), "nothing on stdout on error");
    for n in needles {
        assert!(err.contains(n), "stderr does not name {n:?}: {err}");
    }
}

#[test]
fn unaltered_model_runs() {
    let out = infer(model());
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn edited_manifest_shapes_are_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = copy_model(tmp.path());
    edit_manifest(&dir, |v| {
        v["contract"]["encoder"]["inputs"][0]["shape"][3] = 100000.into();
        v["contract"]["field"]["inputs"][2]["shape"][2] = 7.into();
    });
    assert_refused(&infer(&dir), &[MANIFEST_FILE, "encoder graph", "100000"]);
}

#[test]
fn config_edited_with_its_hash_is_refused_by_the_graphs_own_shapes() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = copy_model(tmp.path());
    // A consistent manifest for another crop: the graphs still declare 64.
    edit_manifest(&dir, |v| {
        let mut cfg: neat_models::NeatConfig = serde_json::from_value(v["config"].clone()).unwrap();
        cfg.crop_px = 96;
        v["config_sha256"] = neat_models::manifest::config_sha256(&cfg).into();
        v["contract"] = serde_json::to_value(neat_models::ModelContract::for_config(&cfg)).unwrap();
        v["config"] = serde_json::to_value(&cfg).unwrap();
    });
    assert_refused(&infer(&dir), &["encoder_head.onnx", "`camera`", "96"]);

    let dir2 = tmp.path().join("unhashed");
    std::fs::rename(&dir, &dir2).unwrap();
    let dir = copy_model(tmp.path());
    edit_manifest(&dir, |v| v["config"]["light_x_steps"] = 8.into());
    assert_refused(&infer(&dir), &["config_sha256"]);
}

#[test]
fn unlisted_graphs_are_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = copy_model(tmp.path());
    edit_manifest(&dir, |v| {
        v["graphs"]
            .as_array_mut()
            .unwrap()
            .retain(|g| g["file"] != ENCODER_FILE);
    });
    assert_refused(&infer(&dir), &[ENCODER_FILE, "not listed"]);

    let dir2 = tmp.path().join("extra");
    std::fs::rename(&dir, &dir2).unwrap();
    let dir = copy_model(tmp.path());
    std::fs::copy(dir.join(FIELD_FILE), dir.join("field_v2.onnx")).unwrap();
    assert_refused(&infer(&dir), &["field_v2.onnx", "not listed"]);
}

#[test]
fn tampered_graphs_are_refused_even_when_not_run() {
    // The default encoder mode runs the split graphs, not encoder.onnx.
    for file in [ENCODER_FILE, ENCODER_HEAD_FILE, FIELD_FILE] {
        let tmp = tempfile::tempdir().unwrap();
        let dir = copy_model(tmp.path());
        let mut bytes = std::fs::read(dir.join(file)).unwrap();
        let mid = bytes.len() / 2;
        bytes[mid] ^= 1;
        std::fs::write(dir.join(file), bytes).unwrap();
        assert_refused(&infer(&dir), &[file, "SHA-256"]);
    }
    let tmp = tempfile::tempdir().unwrap();
    let dir = copy_model(tmp.path());
    std::fs::OpenOptions::new()
        .append(true)
        .open(dir.join(FIELD_FILE))
        .unwrap()
        .set_len(10)
        .unwrap();
    assert_refused(&infer(&dir), &[FIELD_FILE, "bytes"]);
}
