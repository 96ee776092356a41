//! Direct `Conv` against the Winograd F(2x2, 3x3) form for ResNet-34's
//! stride-1 3x3 shapes at the NEAT crop (256 px), in tract, single thread,
//! interleaved run by run. Prints min / p50 / max per form and the ratio.
//!
//!     cargo run --release --example winograd_bench [-- BATCH [RUNS]]

use neat_export::winograd::{single_conv_graph, ConvShape};
use std::time::Instant;
use tract_onnx::prelude::*;

fn values(n: usize, seed: u64) -> Vec<f32> {
    let mut s = seed.wrapping_add(0x9E3779B97F4A7C15);
    (0..n)
        .map(|_| {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
        })
        .collect()
}

fn plan(s: ConvShape, batch: usize, form: usize) -> std::sync::Arc<TypedSimplePlan> {
    let w = values(s.out_channels * s.in_channels * 9, 1);
    let b = values(s.out_channels, 2);
    // A ReLU after the conv, as in the network (lets tract fuse it on the direct path).
    let bytes = single_conv_graph(s, batch, &w, &b, form == 1, true);
    tract_onnx::onnx()
        .model_for_read(&mut bytes.as_slice())
        .unwrap()
        .into_optimized()
        .unwrap()
        .into_runnable()
        .unwrap()
}

/// ResNet-34's square stride-1 3x3 shape with `c` channels at `hw` pixels.
fn square(c: usize, hw: usize) -> ConvShape {
    ConvShape {
        in_channels: c,
        out_channels: c,
        height_px: hw,
        width_px: hw,
    }
}

/// Per-node wall time of one form at one shape (`PROFILE=form,channels[,batch]`).
fn profile(form: usize, c: usize, batch: usize) {
    let hw = 64 * 64 / c;
    let s = square(c, hw);
    let x = Tensor::from_shape(&[batch, c, hw, hw], &values(batch * c * hw * hw, 3)).unwrap();
    let p = plan(s, batch, form);
    let mut st = p.spawn().unwrap();
    let mut acc: Vec<(String, f64)> = Vec::new();
    for r in 0..6 {
        let mut i = 0;
        st.run_plan_with_eval(tvec!(x.clone().into_tvalue()), |ctx, state, node, input| {
            let t0 = Instant::now();
            let out = tract_onnx::tract_core::plan::eval(ctx, state, node, input);
            let dt = t0.elapsed().as_secs_f64() * 1e3;
            if r == 0 {
                acc.push((format!("{} {}", node.name, node.op.name()), 0.0));
            } else {
                acc[i].1 += dt / 5.0;
            }
            i += 1;
            out
        })
        .unwrap();
    }
    for (n, t) in acc {
        println!("{t:8.3} ms  {n}");
    }
}

fn main() {
    if let Ok(p) = std::env::var("PROFILE") {
        let v: Vec<usize> = p.split(',').map(|x| x.parse().unwrap()).collect();
        profile(v[0], v[1], v.get(2).copied().unwrap_or(1));
        return;
    }
    let args: Vec<String> = std::env::args().collect();
    let batch: usize = args.get(1).map(|a| a.parse().unwrap()).unwrap_or(3);
    let runs: usize = args.get(2).map(|a| a.parse().unwrap()).unwrap_or(20);
    println!("batch {batch}, {runs} runs, ms per conv");
    println!(
        "{:>22} {:>24} {:>24} {:>7}",
        "shape", "direct min/p50/max", "winograd min/p50/max", "p50 d/w"
    );
    for (c, hw) in [(64, 64), (128, 32), (256, 16), (512, 8)] {
        let s = square(c, hw);
        let x = Tensor::from_shape(&[batch, c, hw, hw], &values(batch * c * hw * hw, 3)).unwrap();
        let plans = [plan(s, batch, 0), plan(s, batch, 1)];
        let mut states: Vec<_> = plans.iter().map(|p| p.spawn().unwrap()).collect();
        let mut times = [Vec::new(), Vec::new()];
        for r in 0..runs + 2 {
            for (i, st) in states.iter_mut().enumerate() {
                let t0 = Instant::now();
                let _ = st.run(tvec!(x.clone().into_tvalue())).unwrap();
                if r >= 2 {
                    times[i].push(t0.elapsed().as_secs_f64() * 1e3);
                }
            }
        }
        let stat = |v: &mut Vec<f64>| {
            v.sort_by(|a, b| a.partial_cmp(b).unwrap());
            (v[0], v[v.len() / 2], v[v.len() - 1])
        };
        let d = stat(&mut times[0]);
        let w = stat(&mut times[1]);
        println!(
            "{:>22} {:>8.2}/{:>6.2}/{:>7.2} {:>8.2}/{:>6.2}/{:>7.2} {:>7.2}",
            format!("{c}ch {hw}x{hw}"),
            d.0,
            d.1,
            d.2,
            w.0,
            w.1,
            w.2,
            d.1 / w.1
        );
    }
}
