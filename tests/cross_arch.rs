//! Cross-architecture comparison of the network's outputs, run by
//! `tests/arm/run.sh` after it has written, into `$NEAT_CROSS_DIR`,
//! `infer-x86_64.json` and one `infer-aarch64-<kernels>.json` per tract kernel
//! family (`neat-rt infer --json --raw` on the seeded model, seed 1, default
//! config, the fixture images of `tests/fixtures/inputs.json`). Every output
//! must agree with every other and with the PyTorch golden reference within
//! the golden tolerance; the waypoints are printed side by side.

use serde_json::Value;
use std::path::{Path, PathBuf};

/// The golden tolerance (`export/tests/golden.rs`, `tests/infer_golden.rs`).
const TOL: f32 = 1e-4;

fn floats(v: &Value) -> Vec<f32> {
    match v {
        Value::Array(a) => a.iter().flat_map(floats).collect(),
        Value::Number(n) => vec![n.as_f64().unwrap_or(f64::NAN) as f32],
        other => panic!("not numeric: {other}"),
    }
}

fn max_diff(a: &[f32], b: &[f32], what: &str) -> f32 {
    assert_eq!(a.len(), b.len(), "{what}: lengths differ");
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

/// The golden reference for the seeded model at its default config
/// (seed 1, attention_iters 2, plan_iters 1), in the JSON output's layout.
struct Golden {
    waypoints: Vec<f32>,
    plan_occupancy: Vec<f32>,
    plan_offsets: Vec<f32>,
    light_occupancy: Vec<f32>,
    red_light_count: i64,
}

fn golden() -> Golden {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/golden/seed1_iters2.safetensors");
    let bytes = std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let f32s = |name: &str| -> Vec<f32> {
        st.tensor(name)
            .unwrap_or_else(|e| panic!("golden tensor {name}: {e}"))
            .data()
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect()
    };
    let i64_of = |name: &str| -> i64 {
        let t = st.tensor(name).unwrap();
        i64::from_le_bytes(t.data()[..8].try_into().unwrap())
    };
    let plan_len = i64_of("plan_len") as usize;
    // Stored as [K][Q_total]; the JSON has [Q][K] rows.
    let rows = |data: &[f32], k: usize, range: std::ops::Range<usize>| -> Vec<f32> {
        let q_total = data.len() / k;
        range
            .flat_map(|q| (0..k).map(move |c| data[c * q_total + q]))
            .collect()
    };
    let occ = f32s("occupancy");
    let off = f32s("offsets");
    let q_total = occ.len() / 5;
    Golden {
        waypoints: f32s("waypoints"),
        plan_occupancy: rows(&occ, 5, 0..plan_len),
        plan_offsets: rows(&off, 2, 0..plan_len),
        light_occupancy: rows(&occ, 5, plan_len..q_total),
        red_light_count: i64_of("red_light_count"),
    }
}

fn outputs(dir: &Path) -> Vec<(String, Value)> {
    let mut out = Vec::new();
    let mut names: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.unwrap().path())
        .filter(|p| {
            let n = p.file_name().unwrap().to_string_lossy();
            n.starts_with("infer-") && n.ends_with(".json")
        })
        .collect();
    names.sort();
    for p in names {
        let label = p.file_stem().unwrap().to_string_lossy()["infer-".len()..].to_string();
        let text = std::fs::read_to_string(&p).unwrap();
        let v: Value = serde_json::from_str(&text)
            .unwrap_or_else(|e| panic!("{}: not JSON: {e}", p.display()));
        out.push((label, v));
    }
    out
}

const FIELDS: [&str; 4] = [
    "waypoints",
    "plan_occupancy",
    "plan_offsets",
    "light_occupancy",
];

#[test]
#[ignore = "run by tests/arm/run.sh with NEAT_CROSS_DIR"]
fn network_outputs_agree_across_architectures() {
    let dir = PathBuf::from(std::env::var_os("NEAT_CROSS_DIR").expect("NEAT_CROSS_DIR"));
    let outs = outputs(&dir);
    assert!(
        outs.iter().any(|(l, _)| l == "x86_64")
            && outs.iter().any(|(l, _)| l.starts_with("aarch64")),
        "need infer-x86_64.json and infer-aarch64-*.json in {}",
        dir.display()
    );
    let g = golden();
    let gold = |f: &str| match f {
        "waypoints" => &g.waypoints,
        "plan_occupancy" => &g.plan_occupancy,
        "plan_offsets" => &g.plan_offsets,
        _ => &g.light_occupancy,
    };
    let mut worst = Vec::new();
    println!("max |diff| per output (tolerance {TOL:e})");
    for (label, v) in &outs {
        assert_eq!(
            v["red_light_count"].as_i64(),
            Some(g.red_light_count),
            "{label}: red-light count"
        );
        let mut line = format!("  {label:<18} vs PyTorch:");
        for f in FIELDS {
            let d = max_diff(&floats(&v[f]), gold(f), f);
            line.push_str(&format!(" {f} {d:.2e}"));
            worst.push((format!("{label} vs PyTorch: {f}"), d));
        }
        println!("{line}");
    }
    let x86 = &outs.iter().find(|(l, _)| l == "x86_64").unwrap().1;
    for (label, v) in outs.iter().filter(|(l, _)| l != "x86_64") {
        let mut line = format!("  {label:<18} vs x86_64: ");
        for f in FIELDS {
            let d = max_diff(&floats(&v[f]), &floats(&x86[f]), f);
            line.push_str(&format!(" {f} {d:.2e}"));
            worst.push((format!("{label} vs x86_64: {f}"), d));
        }
        let same = v["waypoints"] == x86["waypoints"];
        println!("{line}; waypoints bit-identical: {same}");
    }

    println!("\nwaypoints, m (x right, y forward negative)");
    let mut header = format!("  {:<3}", "#");
    for (label, _) in &outs {
        header.push_str(&format!(" {label:>24}"));
    }
    header.push_str(&format!(" {:>24}", "PyTorch"));
    println!("{header}");
    let wps: Vec<Vec<f32>> = outs.iter().map(|(_, v)| floats(&v["waypoints"])).collect();
    for i in 0..g.waypoints.len() / 2 {
        let mut row = format!("  {i:<3}");
        for w in wps.iter().chain(std::iter::once(&g.waypoints)) {
            row.push_str(&format!(" {:>11.6},{:>12.6}", w[2 * i], w[2 * i + 1]));
        }
        println!("{row}");
    }
    println!(
        "  red light: {} of the light queries on every build (PyTorch {})",
        x86["red_light_count"], g.red_light_count
    );

    let over: Vec<String> = worst
        .iter()
        .filter(|(_, d)| d.is_nan() || *d > TOL)
        .map(|(n, d)| format!("{n} {d:.3e}"))
        .collect();
    assert!(over.is_empty(), "beyond {TOL:e}: {}", over.join("; "));
}
