//! The int8 trunk convolution (`QuantizeLinear`, `ConvInteger`, per-channel
//! dequantisation; `neat_export::quantize`) against the f32 direct `Conv` for
//! ResNet-34's stride-1 3x3 shapes at the NEAT crop (256 px), one image, in
//! tract, interleaved run by run. Prints min / p50 / max per form, the ratio
//! and the kernel tract chose for each form's matrix product.
//!
//!     cargo run --release --example int8_conv_bench [-- RUNS]

use neat_export::onnx::{GraphBuilder, IoDim};
use neat_export::quantize::{emit_int8_conv, ActivationQuant, ActivationRange, FoldedConv};
use std::time::Instant;
use tract_onnx::prelude::*;

#[path = "common/node_times.rs"]
mod node_times;

fn values(n: usize, seed: u64) -> Vec<f32> {
    neat_export::weights::seeded_values(seed, n)
}

/// One 3x3 stride-1 conv and its ReLU, f32 or int8 (inputs in 0..`x_max`).
fn graph(c: usize, hw: usize, int8: bool, x_max: f32) -> Vec<u8> {
    let w = values(c * c * 9, 1);
    let b = values(c, 2);
    let mut g = GraphBuilder::new();
    let dims = [1, c, hw, hw].map(IoDim::Fixed);
    let x = g.input("x", &dims);
    let y = if int8 {
        let conv = FoldedConv {
            name: "conv",
            x: &x,
            weight: &w,
            shape: &[c, c, 3, 3],
            bias: &b,
            stride: 1,
            pad: 1,
        };
        let act = ActivationQuant::from_range(ActivationRange {
            min: 0.0,
            max: x_max,
        })
        .unwrap();
        if std::env::var("X_I8").is_ok() {
            emit_i8_input_conv(&mut g, &conv, x_max / 127.0)
        } else {
            emit_int8_conv(&mut g, &conv, act).unwrap()
        }
    } else {
        g.conv2d("conv", &x, &w, &[c, c, 3, 3], &b, 1, 1)
    };
    let y = g.relu(&y);
    g.output(&y, "y", &dims);
    g.finish("bench", "0")
}

/// The same conv with int8 (not uint8) inputs, zero point 0 (`X_I8=1`): the
/// form without zero-point compensation, to time tract's kernel alone.
fn emit_i8_input_conv(g: &mut GraphBuilder, c: &FoldedConv<'_>, x_scale: f32) -> String {
    use neat_export::onnx::Attr;
    let q = neat_export::quantize::quantize_per_channel(c.weight, c.shape[0]).unwrap();
    let xs = g.f32_const("xs", &[], &[x_scale]);
    let xzp = g.i8_const("xzp", &[], &[0]);
    let xq = g.node("QuantizeLinear", &[c.x, &xs, &xzp], &[]);
    let wq = g.i8_const("wq", c.shape, &q.values);
    let acc = g.node(
        "ConvInteger",
        &[&xq, &wq],
        &[
            ("kernel_shape", Attr::Ints(vec![3, 3])),
            ("pads", Attr::Ints(vec![1, 1, 1, 1])),
        ],
    );
    g.node("Cast", &[&acc], &[("to", Attr::Int(1))])
}

fn plan(bytes: &[u8]) -> std::sync::Arc<TypedSimplePlan> {
    tract_onnx::onnx()
        .model_for_read(&mut &bytes[..])
        .unwrap()
        .into_optimized()
        .unwrap()
        .into_runnable()
        .unwrap()
}

fn kernels(p: &TypedSimplePlan) -> String {
    let mut names: Vec<String> = p
        .model()
        .nodes()
        .iter()
        .filter(|n| n.op.name().contains("MatMul"))
        .flat_map(|n| n.op.info().unwrap_or_default())
        .filter(|i| i.starts_with("Mult"))
        .collect();
    names.dedup();
    names.join(" | ")
}

fn stats(mut v: Vec<f64>) -> (f64, f64, f64) {
    v.sort_by(f64::total_cmp);
    (v[0], v[v.len() / 2], v[v.len() - 1])
}

/// Per-node wall time of the int8 form at `c` channels (`PROFILE=c`), 5 runs.
fn profile(c: usize) {
    let hw = 64 * 64 / c;
    let x: Vec<f32> = values(c * hw * hw, 3)
        .iter()
        .map(|v| v.abs() * 4.0)
        .collect();
    let x = Tensor::from_shape(&[1, c, hw, hw], &x).unwrap();
    let p = plan(&graph(c, hw, true, 4.0));
    let acc = node_times::node_times(&p, &x, 5);
    for (n, t) in acc {
        println!("{t:8.3} ms  {n}");
    }
}

fn main() {
    if let Ok(c) = std::env::var("PROFILE") {
        profile(c.parse().unwrap());
        return;
    }
    let args: Vec<String> = std::env::args().collect();
    let runs: usize = args.get(1).map(|a| a.parse().unwrap()).unwrap_or(20);
    println!("{runs} runs, one thread, ms per conv + ReLU, min/p50/max");
    println!("| shape | f32 direct | int8 | f32 / int8 (p50) |");
    println!("|---|---|---|---|");
    let mut kernel_lines = Vec::new();
    for (c, hw) in [(64, 64), (128, 32), (256, 16), (512, 8)] {
        let x_max = 4.0;
        let x: Vec<f32> = values(c * hw * hw, 3)
            .iter()
            .map(|v| (v.abs() * 4.0).min(x_max))
            .collect();
        let x = Tensor::from_shape(&[1, c, hw, hw], &x).unwrap();
        let f = plan(&graph(c, hw, false, x_max));
        let q = plan(&graph(c, hw, true, x_max));
        let (mut tf, mut tq) = (Vec::new(), Vec::new());
        for r in 0..runs + 2 {
            let t0 = Instant::now();
            f.run(tvec!(x.clone().into())).unwrap();
            let t1 = Instant::now();
            q.run(tvec!(x.clone().into())).unwrap();
            let t2 = Instant::now();
            if r >= 2 {
                tf.push((t1 - t0).as_secs_f64() * 1e3);
                tq.push((t2 - t1).as_secs_f64() * 1e3);
            }
        }
        let (a, b) = (stats(tf), stats(tq));
        println!(
            "| {c} ch {hw}x{hw} | {:.2}/{:.2}/{:.2} | {:.2}/{:.2}/{:.2} | {:.2} |",
            a.0,
            a.1,
            a.2,
            b.0,
            b.1,
            b.2,
            a.1 / b.1
        );
        kernel_lines.push(format!(
            "{c} ch: f32 {} ; int8 {}",
            kernels(&f),
            kernels(&q)
        ));
    }
    for k in kernel_lines {
        println!("{k}");
    }
}
