//! Per-node wall time of an ONNX graph in tract (single thread), to find
//! where a graph form spends its time. Inputs are pseudo-random.
//!
//!     cargo run --release --example profile_onnx -- MODEL.onnx "1,192,512;1,2;1,517,3" [RUNS]
//!
//! Prints the time per op kind and the slowest nodes (mean over RUNS after one warm-up).

use std::collections::BTreeMap;
use std::time::Instant;
use tract_onnx::prelude::*;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let path = &args[1];
    let shapes: Vec<Vec<usize>> = args[2]
        .split(';')
        .map(|s| s.split(',').map(|d| d.parse().unwrap()).collect())
        .collect();
    let runs: usize = args.get(3).map(|a| a.parse().unwrap()).unwrap_or(5);
    let mut model = tract_onnx::onnx().model_for_path(path).unwrap();
    for (i, s) in shapes.iter().enumerate() {
        model = model.with_input_fact(i, f32::fact(s).into()).unwrap();
    }
    let plan = model.into_optimized().unwrap().into_runnable().unwrap();
    let mut state = plan.spawn().unwrap();
    let inputs: TVec<TValue> = shapes
        .iter()
        .enumerate()
        .map(|(i, s)| {
            let v = neat_export::weights::seeded_values(12345 + i as u64, s.iter().product());
            Tensor::from_shape(s, &v).unwrap().into_tvalue()
        })
        .collect();
    let mut per_node: Vec<(String, String, f64)> = Vec::new();
    let mut total = 0.0;
    for r in 0..runs + 1 {
        let mut i = 0;
        let t0 = Instant::now();
        state
            .run_plan_with_eval(inputs.clone(), |ctx, st, node, input| {
                let t = Instant::now();
                let out = tract_onnx::tract_core::plan::eval(ctx, st, node, input);
                let dt = t.elapsed().as_secs_f64() * 1e3;
                if r == 0 {
                    per_node.push((node.name.clone(), node.op.name().to_string(), 0.0));
                } else {
                    per_node[i].2 += dt / runs as f64;
                }
                i += 1;
                out
            })
            .unwrap();
        if r > 0 {
            total += t0.elapsed().as_secs_f64() * 1e3 / runs as f64;
        }
    }
    let mut kinds: BTreeMap<String, (f64, usize)> = BTreeMap::new();
    for (_, k, t) in &per_node {
        let e = kinds.entry(k.clone()).or_default();
        e.0 += t;
        e.1 += 1;
    }
    let mut kinds: Vec<_> = kinds.into_iter().collect();
    kinds.sort_by(|a, b| b.1 .0.partial_cmp(&a.1 .0).unwrap());
    println!("total {total:.2} ms per run ({} nodes)", per_node.len());
    for (k, (t, n)) in kinds.iter().take(15) {
        println!("{t:9.3} ms {n:5} x {k}");
    }
    per_node.sort_by(|a, b| b.2.partial_cmp(&a.2).unwrap());
    println!("slowest nodes:");
    for (n, k, t) in per_node.iter().take(20) {
        println!("{t:9.3} ms  {k:<20} {n}");
    }
}
