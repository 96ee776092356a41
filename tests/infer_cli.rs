//! `neat-rt infer --dataset` and `neat-rt bev` end to end on the seeded model.

mod common;

use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;

const BIN: &str = env!("CARGO_BIN_EXE_neat-rt");

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/images")
        .join(name)
}

fn export(dir: &Path) -> PathBuf {
    common::export_model(&["--seed", "1"], &dir.join("model"))
}

fn run(args: &[&std::ffi::OsStr]) -> String {
    let out = Command::new(BIN).args(args).output().unwrap();
    assert!(
        out.status.success(),
        "{:?}: {}",
        args,
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

#[test]
fn dataset_frames_match_single_frame_runs_and_bev_draws() {
    let tmp = tempfile::tempdir().unwrap();
    let model = export(tmp.path());

    // A two-frame route in the official layout (`rgb/` front folder variant);
    // frame 2 swaps left and right so the frames differ.
    let route = tmp.path().join("route");
    for d in ["rgb", "rgb_left", "rgb_right", "measurements"] {
        std::fs::create_dir_all(route.join(d)).unwrap();
    }
    let (front, left, right) = (
        fixture("front.png"),
        fixture("left.png"),
        fixture("right.png"),
    );
    for (i, (l, r)) in [(1, (&left, &right)), (2, (&right, &left))] {
        let name = format!("{i:04}.png");
        std::fs::copy(&front, route.join("rgb").join(&name)).unwrap();
        std::fs::copy(l, route.join("rgb_left").join(&name)).unwrap();
        std::fs::copy(r, route.join("rgb_right").join(&name)).unwrap();
        // Heading 0: target = (dy, -dx) = (1.5, -12.0) in the NEAT ego frame.
        let m = r#"{"x": 10.0, "y": 20.0, "theta": 0.0, "speed": 4.2, "x_command": 22.0, "y_command": 21.5}"#;
        std::fs::write(route.join("measurements").join(format!("{i:04}.json")), m).unwrap();
    }
    let text = run(&[
        "infer".as_ref(),
        "--model".as_ref(),
        model.as_os_str(),
        "--dataset".as_ref(),
        route.as_os_str(),
        "--frames".as_ref(),
        "1..=2".as_ref(),
    ]);
    let lines: Vec<Value> = text
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 2);
    assert_eq!(lines[0]["frame"], 1);
    assert_eq!(lines[1]["frame"], 2);
    assert_ne!(lines[0]["waypoints"], lines[1]["waypoints"]);
    for l in &lines {
        for key in ["steer", "throttle", "brake", "red_light", "red_light_count"] {
            assert!(!l[key].is_null(), "{key}");
        }
        for stage in ["preprocess", "encoder", "field", "decode"] {
            assert!(l["timing_ms"][stage].as_f64().unwrap() >= 0.0);
        }
    }

    let single = run(&[
        "infer".as_ref(),
        "--model".as_ref(),
        model.as_os_str(),
        "--front".as_ref(),
        front.as_os_str(),
        "--left".as_ref(),
        left.as_os_str(),
        "--right".as_ref(),
        right.as_os_str(),
        "--speed".as_ref(),
        "4.2".as_ref(),
        "--target".as_ref(),
        "1.5,-12".as_ref(),
        "--json".as_ref(),
    ]);
    let single: Value = serde_json::from_str(single.trim()).unwrap();
    assert_eq!(single["waypoints"], lines[0]["waypoints"]);
    assert_eq!(single["red_light_count"], lines[0]["red_light_count"]);
    assert_eq!(single["steer"], lines[0]["steer"]);

    let bev = tmp.path().join("bev");
    let msg = run(&[
        "bev".as_ref(),
        "--model".as_ref(),
        model.as_os_str(),
        "--front".as_ref(),
        front.as_os_str(),
        "--left".as_ref(),
        left.as_os_str(),
        "--right".as_ref(),
        right.as_os_str(),
        "--speed".as_ref(),
        "4.2".as_ref(),
        "--target".as_ref(),
        "1.5,-12".as_ref(),
        "--res".as_ref(),
        "20".as_ref(),
        "--out".as_ref(),
        bev.as_os_str(),
    ]);
    assert!(msg.contains("wrote"), "{msg}");
    for t in 0..5 {
        for kind in ["semantic", "flow"] {
            let img = neat_perception::preprocess::load_rgb(&bev.join(format!("{kind}_t{t}.png")))
                .unwrap();
            assert_eq!(img.dimensions(), (400, 400), "{kind}_t{t}");
        }
    }
    let att = neat_perception::preprocess::load_rgb(&bev.join("attention.png")).unwrap();
    assert_eq!(att.dimensions(), (768, 256));
    // The attention overlay must differ from the plain crops (weights are drawn).
    let crops = neat_perception::preprocess::load_rgb(&bev.join("crops.png")).unwrap();
    assert_ne!(att, crops);
}
