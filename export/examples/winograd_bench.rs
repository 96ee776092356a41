//! Direct `Conv` against the Winograd F(2x2, 3x3) and F(4x4, 3x3) forms for ResNet-34's
//! stride-1 3x3 shapes at the NEAT crop (256 px), in tract, single thread,
//! interleaved run by run. Prints min / p50 / max per form and the ratio.
//!
//!     cargo run --release --example winograd_bench [-- BATCH [RUNS]]

use neat_export::winograd::{single_conv_graph, ConvShape, ConvTiling};
use std::time::Instant;
use tract_onnx::prelude::*;

#[path = "common/node_times.rs"]
mod node_times;

fn values(n: usize, seed: u64) -> Vec<f32> {
    neat_export::weights::seeded_values(seed, n)
}

fn plan(s: ConvShape, batch: usize, form: ConvTiling) -> std::sync::Arc<TypedSimplePlan> {
    let w = values(s.out_channels * s.in_channels * 9, 1);
    let b = values(s.out_channels, 2);
    // A ReLU after the conv, as in the network (lets tract fuse it on the direct path).
    let bytes = single_conv_graph(s, batch, &w, &b, form, true);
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

/// The forms compared, in column order (`PROFILE`'s form index).
const FORMS: [ConvTiling; 3] = [ConvTiling::Direct, ConvTiling::F2, ConvTiling::F4];

/// Per-node wall time of one form at one shape (`PROFILE=form,channels[,batch]`).
fn profile(form: ConvTiling, c: usize, batch: usize) {
    let hw = 64 * 64 / c;
    let s = square(c, hw);
    let x = Tensor::from_shape(&[batch, c, hw, hw], &values(batch * c * hw * hw, 3)).unwrap();
    let p = plan(s, batch, form);
    let acc = node_times::node_times(&p, &x, 5);
    for (n, t) in acc {
        println!("{t:8.3} ms  {n}");
    }
}

fn main() {
    if let Ok(p) = std::env::var("PROFILE") {
        let v: Vec<usize> = p.split(',').map(|x| x.parse().unwrap()).collect();
        profile(FORMS[v[0]], v[1], v.get(2).copied().unwrap_or(1));
        return;
    }
    let args: Vec<String> = std::env::args().collect();
    let batch: usize = args.get(1).map(|a| a.parse().unwrap()).unwrap_or(3);
    let runs: usize = args.get(2).map(|a| a.parse().unwrap()).unwrap_or(20);
    println!("batch {batch}, {runs} runs, ms per conv, min/p50/max");
    println!(
        "{:>14} {:>22} {:>22} {:>22} {:>8} {:>8}",
        "shape", "direct", "F(2x2,3x3)", "F(4x4,3x3)", "d/F2", "d/F4"
    );
    for (c, hw) in [(64, 64), (128, 32), (256, 16), (512, 8)] {
        let s = square(c, hw);
        let x = Tensor::from_shape(&[batch, c, hw, hw], &values(batch * c * hw * hw, 3)).unwrap();
        let plans: Vec<_> = FORMS.iter().map(|&f| plan(s, batch, f)).collect();
        let mut states: Vec<_> = plans.iter().map(|p| p.spawn().unwrap()).collect();
        let mut times = vec![Vec::new(); FORMS.len()];
        for r in 0..runs + 2 {
            for (i, st) in states.iter_mut().enumerate() {
                let t0 = Instant::now();
                let _ = st.run(tvec!(x.clone().into_tvalue())).unwrap();
                if r >= 2 {
                    times[i].push(t0.elapsed().as_secs_f64() * 1e3);
                }
            }
        }
        let stat: Vec<(f64, f64, f64)> = times
            .iter_mut()
            .map(|v| {
                v.sort_by(|a, b| a.partial_cmp(b).unwrap());
                (v[0], v[v.len() / 2], v[v.len() - 1])
            })
            .collect();
        let cell = |t: (f64, f64, f64)| format!("{:.2}/{:.2}/{:.2}", t.0, t.1, t.2);
        println!(
            "{:>14} {:>22} {:>22} {:>22} {:>8.2} {:>8.2}",
            format!("{c}ch {hw}x{hw}"),
            cell(stat[0]),
            cell(stat[1]),
            cell(stat[2]),
            stat[0].1 / stat[1].1,
            stat[0].1 / stat[2].1
        );
    }
}
