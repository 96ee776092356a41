//! Helpers shared by the exporter's system tests: run exported graphs in tract.
#![allow(dead_code)]

use neat_models::NeatConfig;
use tract_onnx::prelude::*;

/// An optimised, runnable tract plan.
pub type Plan = std::sync::Arc<TypedRunnableModel>;

/// Loads ONNX bytes with concrete input shapes and optimises them.
pub fn plan(bytes: &[u8], shapes: &[Vec<usize>]) -> Plan {
    let mut m = tract_onnx::onnx()
        .model_for_read(&mut &bytes[..])
        .expect("parse");
    for (i, s) in shapes.iter().enumerate() {
        m = m.with_input_fact(i, f32::fact(s).into()).expect("fact");
    }
    m.into_optimized()
        .expect("optimise")
        .into_runnable()
        .expect("runnable")
}

/// Runs a plan on f32 inputs; returns every output as (shape, values).
pub fn run(plan: &Plan, inputs: &[(Vec<usize>, Vec<f32>)]) -> Vec<(Vec<usize>, Vec<f32>)> {
    let inputs: TVec<TValue> = inputs
        .iter()
        .map(|(s, d)| Tensor::from_shape(s, d).expect("input").into())
        .collect();
    plan.run(inputs)
        .expect("run")
        .iter()
        .map(|t| {
            let v = t.to_plain_array_view::<f32>().expect("f32");
            (t.shape().to_vec(), v.iter().copied().collect())
        })
        .collect()
}

/// Encoder input shapes for `cfg`.
pub fn encoder_shapes(cfg: &NeatConfig) -> Vec<Vec<usize>> {
    let c = cfg.crop_px as usize;
    vec![vec![1, cfg.num_images(), 3, c, c], vec![1]]
}

/// Field input shapes for `cfg` and `q` queries.
pub fn field_shapes(cfg: &NeatConfig, q: usize) -> Vec<Vec<usize>> {
    vec![
        vec![1, cfg.num_tokens(), cfg.n_embd],
        vec![1, 2],
        vec![1, q, 3],
    ]
}

/// A smooth synthetic camera batch, raw 0..255.
pub fn synthetic_images(cfg: &NeatConfig) -> Vec<f32> {
    let c = cfg.crop_px as usize;
    let mut v = Vec::with_capacity(cfg.num_images() * 3 * c * c);
    for s in 0..cfg.num_images() {
        for ch in 0..3 {
            for y in 0..c {
                for x in 0..c {
                    let f = ((x * (s + 1) + 3 * y + 40 * ch) % 256) as f32;
                    let g = (((x / 16 + y / 16 + s) % 2) * 60) as f32;
                    v.push((0.7 * f + g).min(255.0));
                }
            }
        }
    }
    v
}

/// Official query set: plan grid then light grid, flattened `[Q*3]`.
pub fn official_queries(cfg: &NeatConfig) -> Vec<f32> {
    let mut q: Vec<f32> = Vec::new();
    for p in neat_models::grid::plan_grid(cfg).iter() {
        q.extend_from_slice(p);
    }
    for p in neat_models::grid::light_grid(cfg).iter() {
        q.extend_from_slice(p);
    }
    q
}

/// Largest absolute difference of two equally long slices.
pub fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len(), "length mismatch");
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}
