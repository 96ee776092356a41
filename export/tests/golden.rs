//! THE golden test: the seeded model exported to ONNX and run in tract
//! matches the independent PyTorch reference (export/reference/, fixtures in
//! tests/fixtures/golden/, see the README there) within 1e-4, at
//! attention_iters 1, 2 and 3, for both field forms.

mod common;

use common::*;
use neat_export::export::{export_from, WeightsInput};
use neat_export::{ConvForm, ExportOptions, FieldForm};
use neat_models::contract::{ENCODER_FILE, FIELD_FILE};
use neat_models::decode::{apply_plan_offsets, red_light_count, waypoints_m};
use neat_models::NeatConfig;
use std::path::{Path, PathBuf};

const SEED: u64 = 1;
const TOL: f32 = 1e-4;

fn golden_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/fixtures/golden")
}

struct Fixture {
    bytes: Vec<u8>,
}

impl Fixture {
    fn load(name: &str) -> Self {
        let p = golden_dir().join(name);
        let bytes =
            std::fs::read(&p).unwrap_or_else(|e| panic!("golden fixture {}: {e}", p.display()));
        Self { bytes }
    }

    fn tensor(&self, name: &str) -> (Vec<usize>, Vec<f32>) {
        let st = safetensors::SafeTensors::deserialize(&self.bytes).unwrap();
        let v = st
            .tensor(name)
            .unwrap_or_else(|e| panic!("fixture tensor {name}: {e}"));
        let data = match v.dtype() {
            safetensors::Dtype::F32 => v
                .data()
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect(),
            safetensors::Dtype::U8 => v.data().iter().map(|b| *b as f32).collect(),
            safetensors::Dtype::I64 => v
                .data()
                .chunks_exact(8)
                .map(|b| i64::from_le_bytes(b.try_into().unwrap()) as f32)
                .collect(),
            d => panic!("fixture tensor {name}: unexpected dtype {d:?}"),
        };
        (v.shape().to_vec(), data)
    }
}

fn to_queries(flat: &[f32]) -> Vec<[f32; 3]> {
    flat.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect()
}

fn golden_for(form: FieldForm, conv_form: ConvForm) {
    let crops = Fixture::load("crops.safetensors").tensor("crops");
    let mut report = Vec::new();
    for iters in [1usize, 2, 3] {
        let cfg = NeatConfig {
            attention_iters: iters,
            ..NeatConfig::default()
        };
        let fx = Fixture::load(&format!("seed{SEED}_iters{iters}.safetensors"));
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("model");
        let opts = ExportOptions {
            field_form: form,
            conv_form,
            verify_with_tract: false,
        };
        export_from(&WeightsInput::Seed(SEED), &cfg, &out, opts).unwrap();
        let enc = plan(
            &std::fs::read(out.join(ENCODER_FILE)).unwrap(),
            &encoder_shapes(&cfg),
        );
        let (_, velocity) = fx.tensor("velocity");
        let feats = run(&enc, &[crops.clone(), (vec![1], velocity)]).remove(0);
        let (fshape, gold_feats) = fx.tensor("features");
        assert_eq!(feats.0, fshape);
        let d_feat = max_abs_diff(&feats.1, &gold_feats);

        let (qshape, queries) = fx.tensor("queries");
        let q = qshape[1];
        let (_, target) = fx.tensor("target_point");
        let field_bytes = std::fs::read(out.join(FIELD_FILE)).unwrap();
        let field = plan(&field_bytes, &field_shapes(&cfg, q));
        let outs = run(
            &field,
            &[
                feats.clone(),
                (vec![1, 2], target.clone()),
                (qshape.clone(), queries.clone()),
            ],
        );
        let mut diffs = vec![("features", d_feat)];
        for ((name, (shape, got)), gold) in ["occupancy", "offsets", "attention"]
            .iter()
            .zip(&outs)
            .zip(["occupancy", "offsets", "attention"])
        {
            let (gshape, gv) = fx.tensor(gold);
            assert_eq!(shape, &gshape, "{name} shape");
            diffs.push((name, max_abs_diff(got, &gv)));
        }

        // Decoding: one plan pass on the joint query set, as the runtime does.
        let plan_len = cfg.plan_queries();
        let all = to_queries(&queries);
        let mut plan_q = all[..plan_len].to_vec();
        apply_plan_offsets(&mut plan_q, &outs[1].1, q).unwrap();
        let wps = waypoints_m(&plan_q, &cfg);
        let wflat: Vec<f32> = wps.iter().flat_map(|w| w.iter().copied()).collect();
        let (_, gold_wps) = fx.tensor("waypoints");
        let d_wp = max_abs_diff(&wflat, &gold_wps);
        diffs.push(("waypoints", d_wp));
        let red = red_light_count(
            &outs[0].1,
            cfg.num_class,
            q,
            plan_len..q,
            cfg.red_light_class,
        )
        .unwrap();
        let (_, gold_red) = fx.tensor("red_light_count");

        // Second plan pass (plan_iters = 2) on the refined plan grid alone.
        let field5 = plan(&field_bytes, &field_shapes(&cfg, plan_len));
        let pq: Vec<f32> = plan_q.iter().flat_map(|p| p.iter().copied()).collect();
        let o2 = run(
            &field5,
            &[feats, (vec![1, 2], target), (vec![1, plan_len, 3], pq)],
        );
        apply_plan_offsets(&mut plan_q, &o2[1].1, plan_len).unwrap();
        let w2: Vec<f32> = waypoints_m(&plan_q, &cfg)
            .iter()
            .flat_map(|w| w.iter().copied())
            .collect();
        let (_, gold_w2) = fx.tensor("waypoints_pass2");
        diffs.push(("waypoints_pass2", max_abs_diff(&w2, &gold_w2)));

        println!(
            "golden {} {} iters {iters}: {} | red lights {red} (reference {})",
            form.as_str(),
            conv_form.as_str(),
            diffs
                .iter()
                .map(|(n, d)| format!("{n} {d:.2e}"))
                .collect::<Vec<_>>()
                .join(", "),
            gold_red[0]
        );
        report.push((iters, diffs.clone(), red, gold_red[0] as usize));
    }
    for (iters, diffs, red, gold_red) in report {
        for (name, d) in diffs {
            assert!(
                d <= TOL,
                "{} {} iters {iters}: {name} max|diff| {d:.3e} > {TOL}",
                form.as_str(),
                conv_form.as_str()
            );
        }
        assert_eq!(
            red,
            gold_red,
            "{} iters {iters}: red-light count",
            form.as_str()
        );
        assert!(
            red > 0 && red < 512,
            "fixture is degenerate: {red} red lights"
        );
    }
}

// The naive field goes with the direct convolutions (the official structure
// throughout), the factored field with each Winograd encoder: every conv form
// is held to PyTorch.

#[test]
fn golden_factored() {
    golden_for(FieldForm::Factored, ConvForm::Winograd);
}

#[test]
fn golden_factored_winograd4() {
    golden_for(FieldForm::Factored, ConvForm::Winograd4);
}

#[test]
fn golden_naive() {
    golden_for(FieldForm::Naive, ConvForm::Direct);
}
