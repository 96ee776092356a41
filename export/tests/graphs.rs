//! Exported graphs load and optimise in tract, agree across field forms, and
//! the model directory is written atomically.

mod common;

use common::*;
use neat_export::encoder::build_encoder;
use neat_export::field::build_field;
use neat_export::{export_model, ExportError, ExportExtras, ExportOptions, FieldForm, WeightSet};
use neat_models::contract::{ENCODER_FILE, FIELD_FILE, MANIFEST_FILE};
use neat_models::manifest::WeightsSource;
use neat_models::{Manifest, NeatConfig};

fn cfg_iters(n: usize) -> NeatConfig {
    NeatConfig {
        attention_iters: n,
        ..NeatConfig::default()
    }
}

/// Features from the seeded encoder on the synthetic images (shared by tests).
fn seeded_features(w: &WeightSet, cfg: &NeatConfig) -> Vec<f32> {
    let enc = build_encoder(w, cfg, Default::default()).unwrap();
    let p = plan(&enc, &encoder_shapes(cfg));
    let out = run(
        &p,
        &[
            (encoder_shapes(cfg)[0].clone(), synthetic_images(cfg)),
            (vec![1], vec![4.2]),
        ],
    );
    assert_eq!(out[0].0, vec![1, cfg.num_tokens(), cfg.n_embd]);
    out.into_iter().next().unwrap().1
}

#[test]
fn field_forms_agree_and_optimise_for_several_query_counts() {
    let cfg = cfg_iters(2);
    let w = WeightSet::seeded(1, &cfg).unwrap();
    let feats = seeded_features(&w, &cfg);
    assert!(feats.iter().all(|v| v.is_finite()));
    let queries = official_queries(&cfg);
    for iters in [1, 2, 3] {
        let cfg = cfg_iters(iters);
        let naive = build_field(&w, &cfg, FieldForm::Naive).unwrap();
        let fact = build_field(&w, &cfg, FieldForm::Factored).unwrap();
        let inputs = |q: usize| {
            vec![
                (vec![1, 192, 512], feats.clone()),
                (vec![1, 2], vec![1.5, -12.0]),
                (vec![1, q, 3], queries[..q * 3].to_vec()),
            ]
        };
        for q in [517, 1, 37] {
            let a = run(&plan(&naive, &field_shapes(&cfg, q)), &inputs(q));
            let b = run(&plan(&fact, &field_shapes(&cfg, q)), &inputs(q));
            assert_eq!(a[0].0, vec![1, 5, q]);
            assert_eq!(a[1].0, vec![1, 2, q]);
            assert_eq!(a[2].0, vec![1, 192, q]);
            for (name, (x, y)) in ["occupancy", "offsets", "attention"]
                .iter()
                .zip(a.iter().zip(&b))
            {
                assert_eq!(x.0, y.0, "{name} shape");
                let d = max_abs_diff(&x.1, &y.1);
                println!("iters {iters} q {q} {name}: naive vs factored max|diff| {d:.3e}");
                assert!(d <= 1e-4, "{name} iters {iters} q {q}: {d}");
            }
            // Attention weights over tokens sum to 1 per query.
            let att = &a[2].1;
            for qi in 0..q {
                let s: f32 = (0..192).map(|t| att[t * q + qi]).sum();
                assert!((s - 1.0).abs() < 1e-4, "query {qi}: {s}");
            }
        }
    }
}

#[test]
fn export_writes_verified_manifest_and_replaces_previous_export() {
    let cfg = NeatConfig::default();
    let w = WeightSet::seeded(7, &cfg).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("model");
    let m = export_model(
        &w,
        WeightsSource::Seed { seed: 7 },
        &cfg,
        &out,
        ExportOptions::default(),
        ExportExtras::None,
    )
    .unwrap();
    let loaded = Manifest::load_verified(&out).unwrap();
    assert_eq!(loaded, m);
    // encoder, field and the split encoder (head, tail, fusion).
    assert_eq!(m.graphs.len(), 5);
    assert!(m.has_split_encoder());
    assert!(out.join(ENCODER_FILE).is_file() && out.join(FIELD_FILE).is_file());
    // Re-export over a previous export (naive form this time) replaces it.
    let opts = ExportOptions {
        field_form: FieldForm::Naive,
        verify_with_tract: false,
        ..Default::default()
    };
    let m2 = export_model(
        &w,
        WeightsSource::Seed { seed: 7 },
        &cfg,
        &out,
        opts,
        ExportExtras::None,
    )
    .unwrap();
    assert_ne!(m2.graphs[1].sha256, m.graphs[1].sha256);
    assert_eq!(Manifest::load_verified(&out).unwrap(), m2);
    // Encoder bytes are identical: the export is deterministic.
    assert_eq!(m2.graphs[0].sha256, m.graphs[0].sha256);
    let names: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(names.len(), 1, "no temporary left behind: {names:?}");
}

#[test]
fn failed_export_writes_nothing() {
    let cfg = NeatConfig::default();
    let mut w = WeightSet::seeded(7, &cfg).unwrap();
    w.decoder.remove("fc_off.bias");
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("model");
    let e = export_model(
        &w,
        WeightsSource::Seed { seed: 7 },
        &cfg,
        &out,
        ExportOptions::default(),
        ExportExtras::None,
    )
    .unwrap_err();
    assert!(matches!(e, ExportError::MissingKey { .. }), "{e}");
    assert!(e.to_string().contains("fc_off.bias"), "{e}");
    assert_eq!(
        std::fs::read_dir(dir.path()).unwrap().count(),
        0,
        "nothing written"
    );

    // A non-empty directory that is not a previous export is not replaced.
    std::fs::create_dir(&out).unwrap();
    std::fs::write(out.join("notes.txt"), b"keep").unwrap();
    let w = WeightSet::seeded(7, &cfg).unwrap();
    let e = export_model(
        &w,
        WeightsSource::Seed { seed: 7 },
        &cfg,
        &out,
        ExportOptions::default(),
        ExportExtras::None,
    )
    .unwrap_err();
    assert!(matches!(e, ExportError::Output { .. }), "{e}");
    assert!(out.join("notes.txt").is_file() && !out.join(MANIFEST_FILE).exists());
}
