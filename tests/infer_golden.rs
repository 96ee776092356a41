//! Golden test of `neat-rt infer`: the seeded model, exported with the CLI into a
//! temporary directory, run on the committed 400x300 fixture images, must match
//! the independent PyTorch reference (tests/fixtures/golden/, see its README):
//! the encoder crops exactly, waypoints and raw logits/offsets within 1e-4, the
//! red-light count exactly; for attention_iters 1, 2, 3 and for plan_iters 2.
//! Repeated runs (20 processes) must be bit-identical.

mod common;

use neat_perception::preprocess::{crop_into, load_rgb};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;

const BIN: &str = env!("CARGO_BIN_EXE_neat-rt");
const TOL: f32 = 1e-4;

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures")
}

struct Inputs {
    images: [PathBuf; 3],
    speed: String,
    target: String,
}

fn inputs() -> Inputs {
    let text = std::fs::read_to_string(fixtures().join("inputs.json")).unwrap();
    let v: Value = serde_json::from_str(&text).unwrap();
    let img = |i: usize| fixtures().join(v["images"][i].as_str().unwrap());
    let t = &v["target_point_m"];
    Inputs {
        images: [img(0), img(1), img(2)],
        speed: format!("{}", v["velocity_mps"].as_f64().unwrap()),
        target: format!("{},{}", t[0].as_f64().unwrap(), t[1].as_f64().unwrap()),
    }
}

/// One golden file: `seed<S>_iters<N>.safetensors`.
struct Golden {
    seed: u64,
    iters: usize,
    bytes: Vec<u8>,
}

impl Golden {
    fn f32s(&self, name: &str) -> Vec<f32> {
        let st = safetensors::SafeTensors::deserialize(&self.bytes).unwrap();
        let t = st
            .tensor(name)
            .unwrap_or_else(|e| panic!("golden tensor {name}: {e}"));
        assert_eq!(t.dtype(), safetensors::Dtype::F32, "{name}");
        t.data()
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect()
    }

    fn i64(&self, name: &str) -> i64 {
        let st = safetensors::SafeTensors::deserialize(&self.bytes).unwrap();
        let t = st.tensor(name).unwrap();
        assert_eq!(t.dtype(), safetensors::Dtype::I64, "{name}");
        i64::from_le_bytes(t.data()[..8].try_into().unwrap())
    }
}

fn goldens() -> Vec<Golden> {
    let dir = fixtures().join("golden");
    let mut out = Vec::new();
    for entry in std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e} (golden fixtures missing)", dir.display()))
    {
        let path = entry.unwrap().path();
        let name = path.file_name().unwrap().to_string_lossy().into_owned();
        let Some(stem) = name.strip_suffix(".safetensors") else {
            continue;
        };
        let Some((seed, iters)) = stem
            .strip_prefix("seed")
            .and_then(|s| s.split_once("_iters"))
        else {
            continue;
        };
        out.push(Golden {
            seed: seed.parse().unwrap(),
            iters: iters.parse().unwrap(),
            bytes: std::fs::read(&path).unwrap(),
        });
    }
    out.sort_by_key(|g| (g.seed, g.iters));
    assert!(!out.is_empty(), "no golden fixtures in {}", dir.display());
    out
}

fn export(seed: u64, iters: usize, plan_iters: usize, dir: &Path) -> PathBuf {
    let model = dir.join(format!("model_s{seed}_a{iters}_p{plan_iters}"));
    let cfg = dir.join(format!("cfg_p{plan_iters}.toml"));
    std::fs::write(&cfg, format!("plan_iters = {plan_iters}\n")).unwrap();
    let (seed, iters) = (seed.to_string(), iters.to_string());
    common::export_model(
        &[
            "--seed".as_ref(),
            seed.as_ref(),
            "--attention-iters".as_ref(),
            iters.as_ref(),
            "--config".as_ref(),
            cfg.as_os_str(),
        ],
        &model,
    )
}

fn infer(model: &Path, threads: usize) -> Value {
    let i = inputs();
    let out = Command::new(BIN)
        .arg("infer")
        .arg("--model")
        .arg(model)
        .arg("--front")
        .arg(&i.images[0])
        .arg("--left")
        .arg(&i.images[1])
        .arg("--right")
        .arg(&i.images[2])
        .args(["--speed", &i.speed, "--target", &i.target])
        .args(["--threads", &threads.to_string(), "--json", "--raw"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "infer failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

fn floats(v: &Value) -> Vec<f32> {
    match v {
        Value::Array(a) => a.iter().flat_map(floats).collect(),
        Value::Number(n) => vec![n.as_f64().unwrap() as f32],
        other => panic!("not numeric: {other}"),
    }
}

fn max_diff(a: &[f32], b: &[f32], what: &str) -> f32 {
    assert_eq!(a.len(), b.len(), "{what}: length");
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

/// `[K][Q_total]` golden columns `range` as `[Q][K]` rows, flattened.
fn golden_rows(data: &[f32], k: usize, q_total: usize, range: std::ops::Range<usize>) -> Vec<f32> {
    range
        .flat_map(|q| (0..k).map(move |c| data[c * q_total + q]))
        .collect()
}

/// Compares one infer output with a golden file; returns the max diffs.
fn check(out: &Value, g: &Golden, pass2: bool) -> [f32; 4] {
    let plan_len = g.i64("plan_len") as usize;
    let occ = g.f32s("occupancy");
    let off = g.f32s("offsets");
    let k = 5;
    let q_total = occ.len() / k;
    let wp_name = if pass2 {
        "waypoints_pass2"
    } else {
        "waypoints"
    };
    let wp = max_diff(&floats(&out["waypoints"]), &g.f32s(wp_name), "waypoints");
    assert_eq!(
        out["red_light_count"].as_i64().unwrap(),
        g.i64("red_light_count"),
        "red-light count, seed {} iters {}",
        g.seed,
        g.iters
    );
    assert_eq!(
        out["red_light"].as_bool().unwrap(),
        g.i64("red_light_count") > 0
    );
    let light = max_diff(
        &floats(&out["light_occupancy"]),
        &golden_rows(&occ, k, q_total, plan_len..q_total),
        "light_occupancy",
    );
    let (plan_occ, plan_off) = if pass2 {
        // The reference stores the first pass's outputs only.
        (0.0, 0.0)
    } else {
        (
            max_diff(
                &floats(&out["plan_occupancy"]),
                &golden_rows(&occ, k, q_total, 0..plan_len),
                "plan_occupancy",
            ),
            max_diff(
                &floats(&out["plan_offsets"]),
                &golden_rows(&off, 2, q_total, 0..plan_len),
                "plan_offsets",
            ),
        )
    };
    let d = [wp, plan_occ, plan_off, light];
    for (name, v) in [
        "waypoints",
        "plan_occupancy",
        "plan_offsets",
        "light_occupancy",
    ]
    .iter()
    .zip(d)
    {
        assert!(
            v <= TOL,
            "seed {} iters {} pass2 {pass2}: {name} max diff {v} > {TOL}",
            g.seed,
            g.iters
        );
    }
    d
}

#[test]
fn crops_of_400x300_fixture_images_match_reference() {
    let st_bytes = std::fs::read(fixtures().join("golden/crops.safetensors")).unwrap();
    let st = safetensors::SafeTensors::deserialize(&st_bytes).unwrap();
    let crops = st.tensor("crops").unwrap();
    assert_eq!(crops.shape(), &[1, 3, 3, 256, 256]);
    assert_eq!(crops.dtype(), safetensors::Dtype::U8);
    let plane = 3 * 256 * 256;
    for (i, path) in inputs().images.iter().enumerate() {
        let img = load_rgb(path).unwrap();
        assert_eq!(img.dimensions(), (400, 300), "{}", path.display());
        let mut out = vec![0.0f32; plane];
        crop_into(&img, 256, "fixture", &mut out).unwrap();
        let want = &crops.data()[i * plane..(i + 1) * plane];
        let mismatches = out
            .iter()
            .zip(want)
            .filter(|(a, b)| **a != **b as f32)
            .count();
        assert_eq!(
            mismatches,
            0,
            "{}: crop differs from reference",
            path.display()
        );
    }
}

#[test]
fn infer_matches_golden_reference_and_is_reproducible() {
    let tmp = tempfile::tempdir().unwrap();
    let goldens = goldens();
    for g in &goldens {
        let model = export(g.seed, g.iters, 1, tmp.path());
        let out = infer(&model, 1);
        let d = check(&out, g, false);
        println!(
            "seed {} iters {}: max |diff| waypoints {:.2e} plan_occupancy {:.2e} plan_offsets {:.2e} light_occupancy {:.2e}, red {}",
            g.seed, g.iters, d[0], d[1], d[2], d[3], out["red_light_count"]
        );
        let out2 = infer(&model, 2);
        let d2 = check(&out2, g, false);
        let same = strip_timing(&out) == strip_timing(&out2);
        println!(
            "  2 threads: max |diff| {:.2e} {:.2e} {:.2e} {:.2e}; bit-identical to 1 thread: {same}",
            d2[0], d2[1], d2[2], d2[3]
        );
    }
    // plan_iters = 2: passes 2.. run on the refined plan grid alone.
    let g = goldens.iter().find(|g| g.iters == 2).unwrap_or(&goldens[0]);
    let model = export(g.seed, g.iters, 2, tmp.path());
    let out = infer(&model, 1);
    let d = check(&out, g, true);
    println!(
        "seed {} iters {} plan_iters 2: waypoints {:.2e} light_occupancy {:.2e}",
        g.seed, g.iters, d[0], d[3]
    );
    let again = tmp.path().join("again");
    std::fs::create_dir_all(&again).unwrap();
    let p1 = infer(&export(g.seed, g.iters, 1, &again), 1);
    assert_ne!(
        p1["waypoints"], out["waypoints"],
        "the second pass must move the plan"
    );
}

fn strip_timing(v: &Value) -> Value {
    let mut v = v.clone();
    v.as_object_mut().unwrap().remove("timing_ms");
    v
}

#[test]
fn twenty_runs_are_bit_identical() {
    let tmp = tempfile::tempdir().unwrap();
    let g = &goldens()[0];
    let model = export(g.seed, g.iters, 1, tmp.path());
    let first = strip_timing(&infer(&model, 1));
    for run in 1..20 {
        let again = strip_timing(&infer(&model, 1));
        assert_eq!(first, again, "run {run} differs from run 0");
    }
}
