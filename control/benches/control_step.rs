//! Criterion bench of one control step of the fixed-point NEAT controller
//! (`cargo bench -p neat-control --bench control_step`); its instruction
//! count, free of timing noise, is `benches/control_step_instructions.sh`.
//!
//! The inputs cycle through a set of realistic waypoint sets so that branch
//! prediction does not see one fixed input.

use criterion::{criterion_group, criterion_main, Criterion};
use neat_control::ControllerConfig;
use neat_control::{ControlInput, ControllerOptions, NeatController};

mod inputs;
use inputs::inputs;
use std::hint::black_box;

fn bench_step(c: &mut Criterion) {
    let cfg = ControllerConfig::default();
    let sets = inputs(256);
    let mut ctl = NeatController::new(&cfg, ControllerOptions::default());
    let mut k = 0usize;
    c.bench_function("neat_control_step", |b| {
        b.iter(|| {
            let (w, speed, target, red) = &sets[k & 255];
            k = k.wrapping_add(1);
            let o = ctl.step(black_box(&ControlInput {
                waypoints_m: w,
                speed_mps: *speed,
                target_m: *target,
                red_light: *red,
            }));
            black_box(o)
        })
    });
}

criterion_group!(benches, bench_step);
criterion_main!(benches);
