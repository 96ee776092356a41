//! Bad input to `neat-rt infer` / `neat-rt bev`: each case exits non-zero with
//! an error naming the input, and `bev` writes nothing.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

const BIN: &str = env!("CARGO_BIN_EXE_neat-rt");

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/images")
        .join(name)
}

/// One seeded model shared by the tests of this file.
fn model() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let tmp = common::scratch_dir("infer_errors");
        common::export_model(&["--seed", "1"], &tmp.join("model"))
    })
}

fn infer(model: &Path, images: [&Path; 3], speed: &str, target: &str) -> Output {
    Command::new(BIN)
        .arg("infer")
        .arg("--model")
        .arg(model)
        .arg("--front")
        .arg(images[0])
        .arg("--left")
        .arg(images[1])
        .arg("--right")
        .arg(images[2])
        .args(["--speed", speed, "--target", target, "--json"])
        .output()
        .unwrap()
}

fn assert_fails_naming(out: &Output, needle: &str) {
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success(),
        "expected failure, got: {}",
        String::from_utf8_lossy(&out.stdout)
    );
    assert!(
        err.contains(needle),
        "stderr does not name {needle:?}: {err}"
    );
    assert!(out.stdout.is_empty(), "nothing on stdout on error");
}

#[test]
fn bad_images_are_named() {
    let tmp = tempfile::tempdir().unwrap();
    let front = fixture("front.png");
    let left = fixture("left.png");
    let right = fixture("right.png");

    let missing = tmp.path().join("missing.png");
    let out = infer(model(), [&front, &missing, &right], "4.2", "1.5,-12");
    assert_fails_naming(&out, "missing.png");

    let corrupt = tmp.path().join("corrupt.png");
    let bytes = std::fs::read(&front).unwrap();
    std::fs::write(&corrupt, &bytes[..bytes.len() / 3]).unwrap();
    let out = infer(model(), [&front, &left, &corrupt], "4.2", "1.5,-12");
    assert_fails_naming(&out, "corrupt.png");

    let small = tmp.path().join("small.png");
    neat_perception::image::RgbImage::new(300, 200)
        .save(&small)
        .unwrap();
    let out = infer(model(), [&small, &left, &right], "4.2", "1.5,-12");
    assert_fails_naming(&out, "small.png");
    assert_fails_naming(&out, "300x200");

    let rgba = tmp.path().join("rgba.png");
    neat_perception::image::RgbaImage::new(400, 300)
        .save(&rgba)
        .unwrap();
    let out = infer(model(), [&front, &rgba, &right], "4.2", "1.5,-12");
    assert_fails_naming(&out, "rgba.png");

    let grey = tmp.path().join("grey.png");
    neat_perception::image::GrayImage::new(400, 300)
        .save(&grey)
        .unwrap();
    let out = infer(model(), [&front, &left, &grey], "4.2", "1.5,-12");
    assert_fails_naming(&out, "grey.png");
}

#[test]
fn non_finite_numbers_are_named() {
    let [f, l, r] = [
        fixture("front.png"),
        fixture("left.png"),
        fixture("right.png"),
    ];
    let out = infer(model(), [&f, &l, &r], "nan", "1.5,-12");
    assert_fails_naming(&out, "--speed");
    let out = infer(model(), [&f, &l, &r], "4.2", "inf,-12");
    assert_fails_naming(&out, "--target");
    let out = infer(model(), [&f, &l, &r], "4.2", "1.5,-NaN");
    assert_fails_naming(&out, "--target");
    let out = infer(model(), [&f, &l, &r], "4.2", "1.5");
    assert_fails_naming(&out, "--target");
}

#[test]
fn implausible_numbers_are_refused_with_the_limit() {
    let [f, l, r] = [
        fixture("front.png"),
        fixture("left.png"),
        fixture("right.png"),
    ];
    for (speed, target, option, limit) in [
        ("-1e30", "1.5,-12", "--speed", "MAX_SPEED_MPS"),
        ("100.5", "1.5,-12", "--speed", "MAX_SPEED_MPS"),
        ("4.2", "1e30,-12", "--target", "MAX_TARGET_M"),
        ("4.2", "1.5,-1e30", "--target", "MAX_TARGET_M"),
    ] {
        let out = infer(model(), [&f, &l, &r], speed, target);
        assert_fails_naming(&out, option);
        assert_fails_naming(&out, limit);
    }
}

#[test]
fn bad_model_directories_are_named() {
    let [f, l, r] = [
        fixture("front.png"),
        fixture("left.png"),
        fixture("right.png"),
    ];
    let tmp = tempfile::tempdir().unwrap();
    let out = infer(tmp.path(), [&f, &l, &r], "4.2", "1.5,-12");
    assert_fails_naming(&out, "manifest.json");

    let copy = tmp.path().join("tampered");
    std::fs::create_dir(&copy).unwrap();
    for name in ["encoder.onnx", "field.onnx", "manifest.json"] {
        std::fs::copy(model().join(name), copy.join(name)).unwrap();
    }
    let mut field = std::fs::read(copy.join("field.onnx")).unwrap();
    let last = field.len() - 1;
    field[last] ^= 1;
    std::fs::write(copy.join("field.onnx"), field).unwrap();
    let out = infer(&copy, [&f, &l, &r], "4.2", "1.5,-12");
    assert_fails_naming(&out, "field.onnx");
    assert_fails_naming(&out, "SHA-256");
}

#[test]
fn bev_writes_nothing_on_error() {
    let [f, l, r] = [
        fixture("front.png"),
        fixture("left.png"),
        fixture("right.png"),
    ];
    let tmp = tempfile::tempdir().unwrap();
    let out_dir = tmp.path().join("bev");
    let out = Command::new(BIN)
        .arg("bev")
        .arg("--model")
        .arg(model())
        .arg("--front")
        .arg(&f)
        .arg("--left")
        .arg(tmp.path().join("nope.png"))
        .arg("--right")
        .arg(&r)
        .args([
            "--speed", "4.2", "--target", "1.5,-12", "--res", "8", "--out",
        ])
        .arg(&out_dir)
        .output()
        .unwrap();
    assert_fails_naming(&out, "nope.png");
    assert!(!out_dir.exists());
    let _ = l;
}

#[test]
fn dataset_errors_are_named() {
    let tmp = tempfile::tempdir().unwrap();
    for d in ["rgb_front", "rgb_left", "rgb_right"] {
        std::fs::create_dir_all(tmp.path().join(d)).unwrap();
    }
    let out = Command::new(BIN)
        .arg("infer")
        .arg("--model")
        .arg(model())
        .arg("--dataset")
        .arg(tmp.path())
        .args(["--frames", "0..2"])
        .output()
        .unwrap();
    assert_fails_naming(&out, "measurements");
}
