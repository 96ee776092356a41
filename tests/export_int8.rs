//! `neat-rt export --precision int8`: the seeded model calibrated on
//! rendered views of the plant's world and measured against fp32 on other
//! views; a crippled calibration refused with its figures, nothing written.

use neat_perception::{Perception, PerceptionOptions};
use neat_plant::{
    CameraViews, LightPhase, Plant, PlantConfig, RenderPose, Renderer, Route, TrafficLight,
    VehicleParams, View,
};
use std::path::Path;
use std::process::Command;

const BIN: &str = env!("CARGO_BIN_EXE_neat-rt");

/// The demo's world: a straight, a left turn, a straight; the light at 45 m.
fn renderer() -> Renderer {
    let plant = Plant::new(
        VehicleParams::default(),
        PlantConfig::default(),
        Route::parse_spec("straight:60,left:25:90,straight:150").unwrap(),
        Some(TrafficLight::parse_spec("45@red:12,green:1000").unwrap()),
    )
    .unwrap();
    Renderer::for_plant(&plant).unwrap()
}

/// Writes the three views of the route's start heading north at each
/// distance `y_m` (the light red on every other pose) as `plant --render-out` names them.
fn render_set(dir: &Path, ys_m: &[f64]) {
    std::fs::create_dir_all(dir).unwrap();
    let r = renderer();
    let mut views = CameraViews::new(r.rig().width_px, r.rig().height_px);
    for (i, &y) in ys_m.iter().enumerate() {
        let pose = RenderPose {
            position_m: nalgebra::Point2::new(0.0, y),
            yaw_rad: std::f64::consts::FRAC_PI_2,
            light: Some(if i % 2 == 0 {
                LightPhase::Red
            } else {
                LightPhase::Green
            }),
        };
        r.render(&pose, &mut views).unwrap();
        for view in View::ALL {
            let name = view.name();
            let img = views.to_rgb_image(view).unwrap();
            img.save(dir.join(format!("{name}-t{:07.1}s.png", i as f64)))
                .unwrap();
        }
    }
}

fn export_int8(cal: &Path, eval: &Path, out: &Path) -> std::process::Output {
    Command::new(BIN)
        .args([
            "export",
            "--seed",
            "1",
            "--precision",
            "int8",
            "--calibration",
        ])
        .arg(cal)
        .arg("--evaluation")
        .arg(eval)
        .arg("--out")
        .arg(out)
        .output()
        .unwrap()
}

#[test]
fn seeded_int8_export_meets_the_contract_and_records_its_figures() {
    let tmp = tempfile::tempdir().unwrap();
    let (cal, eval, out) = (
        tmp.path().join("cal"),
        tmp.path().join("eval"),
        tmp.path().join("m"),
    );
    // Few frames: the int8 trunk is slow on tract's AVX2 integer kernel.
    render_set(&cal, &[0.0, 9.0, 18.0]);
    render_set(&eval, &[4.5, 22.5]);
    let o = export_int8(&cal, &eval, &out);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "int8 export failed: {stderr}");
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("manifest.json")).unwrap()).unwrap();
    assert_eq!(m["precision"], "int8");
    let q = &m["quantization"];
    assert_eq!(q["calibration_frames"], 3);
    let f = &q["figures"];
    assert_eq!(f["frames"], 2);
    let num = |k: &str| f[k].as_f64().unwrap();
    let c = neat_models::precision::REDUCED_PRECISION_CONTRACT;
    assert!(
        num("max_waypoint_deviation_m") <= c.max_waypoint_deviation_m,
        "{f}"
    );
    assert!(
        num("mean_waypoint_deviation_m") <= c.mean_waypoint_deviation_m,
        "{f}"
    );
    assert!(
        num("red_light_agreement") >= c.min_red_light_agreement,
        "{f}"
    );
    assert!(
        num("bev_argmax_agreement") >= c.min_bev_argmax_agreement,
        "{f}"
    );
    // Not the fp32 graph under another name: the waypoints moved, a little.
    assert!(num("max_waypoint_deviation_m") > 0.0, "{f}");
    // The runtime loads it like any other export, and its trunk products run
    // on tract's integer kernels (i32 accumulators).
    let p = Perception::load(&out, PerceptionOptions::default()).unwrap();
    assert_eq!(p.manifest().precision, neat_models::Precision::Int8);
    let uses = p.kernel_uses();
    assert!(
        uses.iter()
            .any(|k| k.graph.contains("head") && k.kernel.contains("i32")),
        "{uses:?}"
    );
    assert!(
        uses.iter()
            .any(|k| k.graph.contains("tail") && k.kernel.contains("i32")),
        "{uses:?}"
    );
}

#[test]
fn crippled_calibration_is_refused_with_its_figures_and_nothing_is_written() {
    let tmp = tempfile::tempdir().unwrap();
    let (cal, eval, out) = (
        tmp.path().join("black"),
        tmp.path().join("eval"),
        tmp.path().join("m"),
    );
    // Black frames: every activation range is that of an empty scene, so the
    // rendered scenes of the evaluation saturate the trunk's inputs.
    std::fs::create_dir_all(&cal).unwrap();
    for name in ["front", "left", "right"] {
        image::RgbImage::new(400, 300)
            .save(cal.join(format!("{name}-t00000.0s.png")))
            .unwrap();
    }
    render_set(&eval, &[4.5, 22.5]);
    let o = export_int8(&cal, &eval, &out);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "a crippled calibration was accepted");
    assert!(stderr.contains("accuracy contract missed"), "{stderr}");
    assert!(stderr.contains("2 frames: waypoints max"), "{stderr}");
    assert!(!out.exists(), "a refused export left {}", out.display());
    let left: Vec<_> = std::fs::read_dir(tmp.path())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(
        left.len(),
        2,
        "temporaries left beside the output: {left:?}"
    );
}
