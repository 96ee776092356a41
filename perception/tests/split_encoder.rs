//! The split encoder path (per-camera trunks on worker threads) against
//! `encoder.onnx`: features within 1e-5 and the same decoded outputs,
//! bit-identical run to run; older model directories without the split graphs
//! fall back to `encoder.onnx`.

mod common;

use common::max_abs_diff;
use neat_export::export::{export_from, WeightsInput};
use neat_export::ExportOptions;
use neat_models::contract::MANIFEST_FILE;
use neat_models::contract::{ENCODER_FUSION_FILE, ENCODER_HEAD_FILE, ENCODER_TAIL_FILE};
use neat_models::manifest::write_atomic;
use neat_models::NeatConfig;
use neat_perception::{
    CameraFrame, EncoderMode, Perception, PerceptionError, PerceptionOptions, PlanStart,
    SyntheticSource,
};
use std::path::{Path, PathBuf};

const TOL: f32 = 1e-5;

fn export(dir: &Path) -> PathBuf {
    let out = dir.join("model");
    let opts = ExportOptions {
        verify_with_tract: false,
        ..ExportOptions::default()
    };
    export_from(&WeightsInput::Seed(1), &NeatConfig::default(), &out, opts).unwrap();
    out
}

fn frames(n: u64) -> Vec<CameraFrame> {
    SyntheticSource::collect(400, 300, n)
}

fn opts(threads: usize) -> PerceptionOptions {
    PerceptionOptions {
        threads,
        plan_start: PlanStart::Fresh,
    }
}

/// Features and waypoints of every frame, as bits.
fn run_all(p: &mut Perception, fs: &[CameraFrame]) -> Vec<(Vec<f32>, Vec<f32>)> {
    fs.iter()
        .map(|f| {
            let out = p.run(f).unwrap();
            let wp = out.waypoints_m.iter().flatten().copied().collect();
            (p.features().unwrap().to_vec(), wp)
        })
        .collect()
}

#[test]
fn split_encoder_matches_encoder_onnx_and_is_deterministic() {
    let tmp = tempfile::tempdir().unwrap();
    let model = export(tmp.path());
    let fs = frames(2);

    let split1 = Perception::load(&model, opts(1)).unwrap();
    assert_eq!(
        (split1.encoder_mode(), split1.encoder_workers()),
        (EncoderMode::Split, 1),
        "threads 1 + split graphs: one worker"
    );
    drop(split1);
    let mut whole1 = Perception::load_with_encoder(&model, opts(1), EncoderMode::Whole).unwrap();
    let mut split = Perception::load(&model, opts(2)).unwrap();
    assert_eq!(
        split.encoder_mode(),
        EncoderMode::Split,
        "threads 2 + split graphs"
    );
    assert_eq!(split.encoder_workers(), 2);
    let mut whole2 = Perception::load_with_encoder(&model, opts(2), EncoderMode::Whole).unwrap();
    assert_eq!(whole2.encoder_workers(), 0);

    let w1 = run_all(&mut whole1, &fs);
    let s = run_all(&mut split, &fs);
    let w2 = run_all(&mut whole2, &fs);
    for (i, ((a, b), c)) in s.iter().zip(&w1).zip(&w2).enumerate() {
        let d1 = max_abs_diff(&a.0, &b.0);
        let d2 = max_abs_diff(&a.0, &c.0);
        eprintln!("frame {i}: split vs encoder.onnx features max |diff| {d1:.2e} (1 thread), {d2:.2e} (2 threads)");
        assert!(a.0.iter().all(|v| v.is_finite()));
        assert!(d1 <= TOL && d2 <= TOL, "features differ: {d1} {d2}");
        assert!(max_abs_diff(&a.1, &b.1) <= 1e-4, "waypoints differ");
    }
    // The two frames differ, so the comparison is not on constant features.
    assert!(max_abs_diff(&s[0].0, &s[1].0) > 1e-3);

    // Run to run: a second split instance and a second pass give the same bits.
    let mut split_b = Perception::load(&model, opts(2)).unwrap();
    let again = run_all(&mut split_b, &fs);
    let again2 = run_all(&mut split, &fs);
    for (x, y) in [(&s, &again), (&s, &again2)] {
        for ((fa, wa), (fb, wb)) in x.iter().zip(y.iter()) {
            assert!(fa.iter().zip(fb).all(|(p, q)| p.to_bits() == q.to_bits()));
            assert!(wa.iter().zip(wb).all(|(p, q)| p.to_bits() == q.to_bits()));
        }
    }
}

#[test]
fn older_export_without_split_graphs_uses_encoder_onnx() {
    let tmp = tempfile::tempdir().unwrap();
    let model = export(tmp.path());
    // Rewrite the manifest as an older exporter wrote it: no split entry, no split files.
    let path = model.join(MANIFEST_FILE);
    let mut m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    m["contract"]
        .as_object_mut()
        .unwrap()
        .remove("split_encoder");
    let split_files = [ENCODER_HEAD_FILE, ENCODER_TAIL_FILE, ENCODER_FUSION_FILE];
    m["graphs"]
        .as_array_mut()
        .unwrap()
        .retain(|g| !split_files.contains(&g["file"].as_str().unwrap()));
    for f in split_files {
        std::fs::remove_file(model.join(f)).unwrap();
    }
    write_atomic(&path, serde_json::to_string_pretty(&m).unwrap().as_bytes()).unwrap();

    let mut p = Perception::load(&model, opts(2)).unwrap();
    assert_eq!(p.encoder_mode(), EncoderMode::Whole);
    let out = p.run(&frames(1)[0]).unwrap();
    assert!(out.waypoints_m.iter().flatten().all(|v| v.is_finite()));

    let e = Perception::load_with_encoder(&model, opts(2), EncoderMode::Split)
        .err()
        .expect("split without split graphs must fail");
    assert!(matches!(e, PerceptionError::Unsupported { .. }), "{e}");
    assert!(e.to_string().contains("split encoder"), "{e}");
}
