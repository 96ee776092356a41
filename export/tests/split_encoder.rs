//! The split encoder (trunk head per camera, trunk tail per camera, fusion)
//! computes the same features as `encoder.onnx` within 1e-5, bit-identically
//! run to run, for one and two time steps, in both conv forms, which agree.

mod common;

use common::*;
use neat_export::encoder::{build_encoder, build_encoder_fusion, build_trunk_part, TrunkPart};
use neat_export::{ConvForm, WeightSet};
use neat_models::{ModelContract, NeatConfig};

const TOL: f32 = 1e-5;

struct Split {
    head: Plan,
    tail: Plan,
    fusion: Plan,
}

impl Split {
    fn build(w: &WeightSet, cfg: &NeatConfig, form: ConvForm) -> Self {
        let c = ModelContract::for_config(cfg).split_encoder.unwrap();
        let shapes = |g: &neat_models::contract::GraphContract| -> Vec<Vec<usize>> {
            g.inputs.iter().map(|s| s.concrete_shape(0)).collect()
        };
        Self {
            head: plan(
                &build_trunk_part(w, cfg, form, TrunkPart::Head).unwrap(),
                &shapes(&c.head),
            ),
            tail: plan(
                &build_trunk_part(w, cfg, form, TrunkPart::Tail).unwrap(),
                &shapes(&c.tail),
            ),
            fusion: plan(&build_encoder_fusion(w, cfg).unwrap(), &shapes(&c.fusion)),
        }
    }

    /// Heads and tails per image slot, then the fusion.
    fn features(&self, cfg: &NeatConfig, images: &[f32], velocity: f32) -> Vec<f32> {
        let c = cfg.crop_px as usize;
        let plane = 3 * c * c;
        let mut fusion_in = Vec::new();
        for (i, img) in images.chunks_exact(plane).enumerate() {
            let mid = run(&self.head, &[(vec![1, 3, c, c], img.to_vec())]);
            assert_eq!(
                mid[0].0,
                vec![1, 128, c / 8, c / 8],
                "head output, slot {i}"
            );
            let tok = run(&self.tail, &[mid[0].clone()]);
            assert_eq!(tok[0].0, vec![1, cfg.anchors(), cfg.n_embd], "tail output");
            fusion_in.push(tok[0].clone());
        }
        fusion_in.push((vec![1], vec![velocity]));
        let out = run(&self.fusion, &fusion_in);
        assert_eq!(out[0].0, vec![1, cfg.num_tokens(), cfg.n_embd]);
        out.into_iter().next().unwrap().1
    }
}

fn check(cfg: &NeatConfig, form: ConvForm) -> Vec<f32> {
    let w = WeightSet::seeded(1, cfg).unwrap();
    let images = synthetic_images(cfg);
    let enc = plan(&build_encoder(&w, cfg, form).unwrap(), &encoder_shapes(cfg));
    let whole = run(
        &enc,
        &[
            (encoder_shapes(cfg)[0].clone(), images.clone()),
            (vec![1], vec![4.2]),
        ],
    )
    .remove(0)
    .1;
    let split = Split::build(&w, cfg, form);
    let a = split.features(cfg, &images, 4.2);
    let b = split.features(cfg, &images, 4.2);
    let diff = max_abs_diff(&a, &whole);
    eprintln!(
        "split vs encoder.onnx (seq_len {}): max |diff| {diff:.2e}",
        cfg.seq_len
    );
    assert!(a.iter().all(|v| v.is_finite()));
    assert!(diff <= TOL, "split features differ by {diff}");
    assert!(
        a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()),
        "split path not bit-identical run to run"
    );
    // The slots are not interchangeable: swapping two cameras changes the features.
    let c = cfg.crop_px as usize;
    let plane = 3 * c * c;
    let mut swapped = images.clone();
    swapped[..plane].copy_from_slice(&images[plane..2 * plane]);
    swapped[plane..2 * plane].copy_from_slice(&images[..plane]);
    let s = split.features(cfg, &swapped, 4.2);
    assert!(max_abs_diff(&s, &a) > 1e-3, "token order ignored");
    whole
}

/// `Conv` nodes of a serialised graph.
fn conv_nodes(onnx: &[u8]) -> usize {
    use prost::Message;
    let m = tract_onnx::pb::ModelProto::decode(onnx).unwrap();
    let g = m.graph.unwrap();
    g.node.iter().filter(|n| n.op_type == "Conv").count()
}

#[test]
fn split_encoder_matches_encoder_onnx() {
    let cfg = NeatConfig::default();
    let direct = check(&cfg, ConvForm::Direct);
    let winograd = check(&cfg, ConvForm::Winograd);
    // Both conv forms compute the same features (the golden tests hold the
    // default form to PyTorch at 1e-4).
    let diff = max_abs_diff(&direct, &winograd);
    eprintln!("direct vs Winograd encoder: max |diff| {diff:.2e}");
    assert!(diff <= TOL, "conv forms differ by {diff}");
    // The Winograd form really replaces the stride-1 3x3 convs of layer2 (7),
    // layer3 (11) and layer4 (5) at crop 256: 36 Conv nodes in ResNet-34, 13 left.
    let w = WeightSet::seeded(1, &cfg).unwrap();
    assert_eq!(
        conv_nodes(&build_encoder(&w, &cfg, ConvForm::Direct).unwrap()),
        36
    );
    assert_eq!(
        conv_nodes(&build_encoder(&w, &cfg, ConvForm::Winograd).unwrap()),
        13
    );
}

#[test]
fn split_encoder_matches_encoder_onnx_with_two_time_steps() {
    check(
        &NeatConfig {
            seq_len: 2,
            crop_px: 128,
            vert_anchors: 4,
            horz_anchors: 4,
            ..NeatConfig::default()
        },
        ConvForm::Winograd,
    );
}
