//! `neat-rt demo` on the plant's rendered camera views: the PNG strips it
//! writes (three views side by side, the perception result on the front
//! view) exist at the plant times they are named for, have the strip's size,
//! and their views are the renderer's pictures of the recorded pose.

mod common;

use nalgebra::Point2;
use neat_plant::render::camera::{VIEW_HEIGHT_PX, VIEW_WIDTH_PX};
use neat_plant::{
    CameraViews, LightPhase, RenderPose, Renderer, Route, TrafficLight, VehicleParams, View,
};
use std::path::{Path, PathBuf};
use std::process::Command;

fn neat_rt() -> Command {
    Command::new(env!("CARGO_BIN_EXE_neat-rt"))
}

const W: u32 = VIEW_WIDTH_PX;
const H: u32 = VIEW_HEIGHT_PX;

/// The strips in `dir`, sorted by name (plant time), with their side files.
fn strips(dir: &Path) -> Vec<(PathBuf, serde_json::Value)> {
    let mut pngs: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| {
            let name = p.file_name().unwrap().to_string_lossy().into_owned();
            name.starts_with("strip-t") && name.ends_with("s.png")
        })
        .collect();
    pngs.sort();
    pngs.into_iter()
        .map(|p| {
            let text = std::fs::read_to_string(p.with_extension("json")).unwrap();
            (p, serde_json::from_str(&text).unwrap())
        })
        .collect()
}

/// Checks one strip against the renderer; returns its plant time, seconds.
fn check_strip(png: &Path, info: &serde_json::Value) -> f64 {
    let img = image::open(png).unwrap().to_rgb8();
    assert_eq!(img.dimensions(), (3 * W, H), "{}", png.display());
    let time_s = info["time_s"].as_f64().unwrap();
    // Named for its plant time at 0.1 s resolution. The name is compared as a
    // number: `time_s` comes back through JSON, whose float parsing may land one
    // ulp off, and a time on a rounding boundary (1.15 s) then formats to the
    // neighbouring tenth.
    let name = png.file_name().unwrap().to_string_lossy().into_owned();
    let named_s: f64 = name
        .strip_prefix("strip-t")
        .and_then(|n| n.strip_suffix("s.png"))
        .and_then(|t| t.parse().ok())
        .unwrap_or_else(|| panic!("{name}: not strip-t<seconds>s.png"));
    assert_eq!(name, format!("strip-t{named_s:07.1}s.png"));
    assert!(
        (named_s - time_s).abs() <= 0.05 + 1e-9,
        "{name} is not named for plant time {time_s} s"
    );
    let route = Route::from_arg(info["route"].as_str().unwrap()).unwrap();
    let light = info["light"]
        .as_str()
        .map(|s| TrafficLight::parse_spec(s).unwrap());
    let rig = neat_plant::render::CameraRig::neat(&VehicleParams::default());
    let renderer = Renderer::new(&route, light.as_ref(), rig).unwrap();
    let pose = RenderPose {
        position_m: Point2::new(
            info["position_m"][0].as_f64().unwrap(),
            info["position_m"][1].as_f64().unwrap(),
        ),
        yaw_rad: info["yaw_rad"].as_f64().unwrap(),
        light: serde_json::from_value::<Option<LightPhase>>(info["light_phase"].clone()).unwrap(),
    };
    let mut views = CameraViews::new(W, H);
    renderer.render(&pose, &mut views).unwrap();
    // Strip order: left | front | right.
    for (view, x0) in [(View::Left, 0), (View::Front, W), (View::Right, 2 * W)] {
        let mut same = 0usize;
        for v in 0..H {
            for u in 0..W {
                let i = ((v * W + u) * 3) as usize;
                same += usize::from(img.get_pixel(x0 + u, v).0 == views.view(view)[i..i + 3]);
            }
        }
        let frac = same as f64 / (W * H) as f64;
        // The side views are the renderer's bytes; the front view carries
        // the drawn result (vote box, label, waypoints) on a small part.
        let want = if view == View::Front { 0.9 } else { 1.0 };
        assert!(
            frac >= want,
            "{} {view:?}: {frac} of the pixels match",
            png.display()
        );
    }
    let vote = img.get_pixel(W + 18, 18).0;
    let want = match info["red_light"].as_bool() {
        Some(true) => [230, 20, 20],
        Some(false) => [20, 190, 60],
        None => [128, 128, 128],
    };
    assert_eq!(vote, want, "{}: vote box", png.display());
    time_s
}

#[test]
fn the_scripted_demo_writes_strips_of_the_rendered_views() {
    let dir = tempfile::tempdir().unwrap();
    let out_dir = dir.path().join("demo");
    let out = neat_rt()
        .args(["demo", "--perception", "scripted", "--seconds", "3.5"])
        .args(["--strip-every-s", "1", "--out"])
        .arg(&out_dir)
        .output()
        .expect("run neat-rt demo");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "demo failed: {}\n{stdout}",
        String::from_utf8_lossy(&out.stderr)
    );
    let strips = strips(&out_dir);
    assert!(strips.len() >= 2, "{stdout}");
    let mut last_s = -1.0;
    for (png, info) in &strips {
        let t = check_strip(png, info);
        assert!(t >= last_s + 1.0 - 1e-9, "strips {last_s} s and {t} s");
        last_s = t;
        // Scripted perception always has waypoints.
        assert_eq!(info["waypoints_m"].as_array().unwrap().len(), 4);
    }
    assert!(stdout.contains("view strips"), "{stdout}");
}

#[test]
fn the_model_demo_runs_the_network_on_the_rendered_views() {
    let dir = tempfile::tempdir().unwrap();
    let out_dir = dir.path().join("demo");
    let model = common::export_model(&["--seed", "1"], &dir.path().join("model"));
    let out = neat_rt()
        .args([
            "demo",
            "--seconds",
            "4",
            "--threads",
            "2",
            "--strip-every-s",
            "1",
        ])
        .arg("--model")
        .arg(&model)
        .arg("--out")
        .arg(&out_dir)
        .output()
        .expect("run neat-rt demo");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "demo failed: {}\n{stdout}",
        String::from_utf8_lossy(&out.stderr)
    );
    println!("{stdout}");
    let strips = strips(&out_dir);
    assert!(!strips.is_empty(), "no strip written\n{stdout}");
    for (png, info) in &strips {
        check_strip(png, info);
    }
    // The network produced results on them: a vote and waypoints.
    assert!(
        strips.iter().any(|(_, i)| i["red_light"].is_boolean()
            && !i["waypoints_m"].as_array().unwrap().is_empty()),
        "{stdout}"
    );
}
