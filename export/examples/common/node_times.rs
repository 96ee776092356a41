//! Per-node wall time of a tract plan, shared by the export examples: one
//! untimed run names the nodes, `runs` timed runs are averaged.

use std::time::Instant;
use tract_onnx::prelude::*;

/// Mean wall time per node (ms, `"name op"`), in plan order, over `runs` runs
/// after one untimed run.
pub fn node_times(
    plan: &std::sync::Arc<TypedSimplePlan>,
    input: &Tensor,
    runs: usize,
) -> Vec<(String, f64)> {
    let mut state = plan.spawn().unwrap();
    let mut acc: Vec<(String, f64)> = Vec::new();
    for r in 0..=runs {
        let mut i = 0;
        state
            .run_plan_with_eval(
                tvec!(input.clone().into_tvalue()),
                |ctx, st, node, inputs| {
                    let t0 = Instant::now();
                    let out = tract_onnx::tract_core::plan::eval(ctx, st, node, inputs);
                    let dt = t0.elapsed().as_secs_f64() * 1e3;
                    if r == 0 {
                        acc.push((format!("{} {}", node.name, node.op.name()), 0.0));
                    } else {
                        acc[i].1 += dt / runs as f64;
                    }
                    i += 1;
                    out
                },
            )
            .unwrap();
    }
    acc
}
