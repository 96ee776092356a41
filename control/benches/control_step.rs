//! Criterion bench of one control step of the fixed-point NEAT controller
//! (`cargo bench -p neat-control --bench control_step`).
//!
//! The inputs cycle through a set of realistic waypoint sets so that branch
//! prediction does not see one fixed input.

use criterion::{criterion_group, criterion_main, Criterion};
use neat_control::{ControlInput, ControllerOptions, NeatController};
use neat_control::{ControllerConfig, Waypoints};
use std::hint::black_box;

/// Realistic inputs: curving 4-waypoint plans, varied speed and targets.
pub fn inputs(count: usize) -> Vec<(Waypoints, f32, [f32; 2], bool)> {
    (0..count)
        .map(|k| {
            let t = k as f32 * 0.37;
            let mut w = Waypoints::new();
            for i in 1..=4 {
                let i = i as f32;
                let _ = w.push([t.sin() * 0.4 * i * i, -(1.5 + t.cos()) * i]);
            }
            let speed = (t * 0.7).sin().abs() * 7.0;
            (
                w,
                speed,
                [t.cos() * 10.0, -8.0 - 20.0 * (t * 0.3).sin().abs()],
                k % 17 == 0,
            )
        })
        .collect()
}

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
