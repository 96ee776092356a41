//! Field graph timing, naive vs factored form, in tract (single thread).
//!
//! `cargo run -p neat-export --example field_bench -- [frames] [attention_iters]` (dependencies,
//! tract included, are optimised in the dev profile).
//! Prints min / median per form and the ratio; no assertion (timings are not tests).

use neat_export::encoder::build_encoder;
use neat_export::field::build_field;
use neat_export::{FieldForm, WeightSet};
use neat_models::grid::QuerySet;
use neat_models::NeatConfig;
use std::time::Instant;
use tract_onnx::prelude::*;

fn plan(bytes: &[u8], shapes: &[Vec<usize>]) -> TractResult<std::sync::Arc<TypedRunnableModel>> {
    let mut m = tract_onnx::onnx().model_for_read(&mut &bytes[..])?;
    if std::env::var_os("NEAT_NO_ATTENTION").is_some() && shapes.len() == 3 {
        m.select_outputs_by_name(["occupancy", "offsets"])?;
    }
    for (i, s) in shapes.iter().enumerate() {
        m = m.with_input_fact(i, f32::fact(s).into())?;
    }
    m.into_optimized()?.into_runnable()
}

fn main() -> TractResult<()> {
    let args: Vec<String> = std::env::args().collect();
    let frames: usize = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(20);
    let iters: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(2);
    let cfg = NeatConfig {
        attention_iters: iters,
        ..NeatConfig::default()
    };
    let w = WeightSet::seeded(1, &cfg)?;
    let c = cfg.crop_px as usize;
    let enc = plan(
        &build_encoder(&w, &cfg, Default::default())?,
        &[vec![1, 3, 3, c, c], vec![1]],
    )?;
    let img: Vec<f32> = (0..3 * 3 * c * c).map(|i| (i % 251) as f32).collect();
    let feats = enc
        .run(tvec!(
            Tensor::from_shape(&[1, 3, 3, c, c], &img)?.into(),
            Tensor::from_shape(&[1], &[4.2f32])?.into()
        ))?
        .remove(0);
    let qs = QuerySet::official(&cfg);
    let q = qs.len();
    let flat: Vec<f32> = qs.queries.iter().flat_map(|p| p.iter().copied()).collect();
    let queries = Tensor::from_shape(&[1, q, 3], &flat)?;
    let target = Tensor::from_shape(&[1, 2], &[1.5f32, -12.0])?;
    let shapes = [
        vec![1, cfg.num_tokens(), cfg.n_embd],
        vec![1, 2],
        vec![1, q, 3],
    ];
    let mut medians = Vec::new();
    for form in [FieldForm::Naive, FieldForm::Factored] {
        let bytes = build_field(&w, &cfg, form)?;
        let p = plan(&bytes, &shapes)?;
        let mut state = p.spawn()?;
        let mut times = Vec::with_capacity(frames);
        for _ in 0..frames + 2 {
            let t0 = Instant::now();
            let out = state.run(tvec!(
                feats.clone(),
                target.clone().into(),
                queries.clone().into()
            ))?;
            times.push(t0.elapsed().as_secs_f64() * 1e3);
            std::hint::black_box(out);
        }
        times.drain(..2);
        if std::env::var_os("NEAT_PROFILE").is_some() {
            // Time per op kind over a few frames (tract's eval, wrapped).
            let mut per_op: std::collections::BTreeMap<String, f64> = Default::default();
            let mut per_node: std::collections::BTreeMap<String, f64> = Default::default();
            for _ in 0..3 {
                let inputs = tvec!(feats.clone(), target.clone().into(), queries.clone().into());
                state.run_plan_with_eval(inputs, |ctx, st, node, inp| {
                    let shapes: Vec<String> =
                        inp.iter().map(|t| format!("{:?}", t.shape())).collect();
                    let t0 = Instant::now();
                    let r = tract_onnx::tract_core::plan::eval(ctx, st, node, inp);
                    let dt = t0.elapsed().as_secs_f64() * 1e3 / 3.0;
                    let name = node.op().name().to_string();
                    *per_op.entry(name).or_default() += dt;
                    let key = format!(
                        "{} {} {:?} {}",
                        node.id,
                        node.name,
                        node.op(),
                        shapes.join(" ")
                    );
                    *per_node.entry(key).or_default() += dt;
                    r
                })?;
            }
            if std::env::var_os("NEAT_PROFILE_NODES").is_some() {
                let mut v: Vec<_> = per_node.into_iter().collect();
                v.sort_by(|a, b| b.1.total_cmp(&a.1));
                for (k, ms) in v.iter().take(25) {
                    let k: String = k.chars().take(400).collect();
                    println!("  {ms:8.2} ms {k}");
                }
            }
            let mut v: Vec<_> = per_op.into_iter().collect();
            v.sort_by(|a, b| b.1.total_cmp(&a.1));
            for (k, ms) in v.iter().take(8) {
                println!("    {k:24} {ms:8.2} ms/frame");
            }
        }
        times.sort_by(|a, b| a.total_cmp(b));
        let med = times[times.len() / 2];
        println!(
            "field {:8} iters {iters} Q {q}: min {:.2} ms, median {:.2} ms, max {:.2} ms ({} frames, {} bytes)",
            form.as_str(),
            times[0],
            med,
            times[times.len() - 1],
            frames,
            bytes.len()
        );
        medians.push(med);
    }
    println!(
        "naive / factored median ratio: {:.2}x",
        medians[0] / medians[1]
    );
    Ok(())
}
