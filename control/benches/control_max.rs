//! Worst-case step time of the fixed-point NEAT controller over 1e6 steps
//! (issue 8 target: <= 5 us). `cargo bench -p neat-control --bench control_max`.
//!
//! Times every step with `Instant` (the timer's own cost, ~20-30 ns, is
//! included) and prints median, p99, p99.99 and max. Run on an idle machine:
//! the max includes any preemption by the OS.

use neat_control::{ControlInput, ControllerOptions, NeatController};
use neat_models::{ControllerConfig, Waypoints};
use std::hint::black_box;
use std::time::Instant;

const STEPS: usize = 1_000_000;

fn main() {
    // `cargo bench` passes `--bench`; any other argument is ignored.
    let cfg = ControllerConfig::default();
    let sets: Vec<(Waypoints, f32, [f32; 2], bool)> = (0..1024)
        .map(|k| {
            let t = k as f32 * 0.37;
            let mut w = Waypoints::new();
            // Every 4th set has the maximum 8 waypoints (longest path).
            let count = if k % 4 == 3 { 8 } else { 4 };
            for i in 1..=count {
                let i = i as f32;
                let _ = w.push([t.sin() * 0.4 * i * i, -(1.5 + t.cos()) * i]);
            }
            (
                w,
                (t * 0.7).sin().abs() * 7.0,
                [t.cos() * 10.0, -12.0],
                k % 17 == 0,
            )
        })
        .collect();
    let mut ctl = NeatController::new(&cfg, ControllerOptions::default());
    let mut ns = vec![0u32; STEPS];
    // Warm-up.
    for (w, s, t, r) in sets.iter().cycle().take(10_000) {
        let _ = black_box(ctl.step(&ControlInput {
            waypoints_m: w,
            speed_mps: *s,
            target_m: *t,
            red_light: *r,
        }));
    }
    for (k, slot) in ns.iter_mut().enumerate() {
        let (w, s, t, r) = &sets[k & 1023];
        let inp = ControlInput {
            waypoints_m: w,
            speed_mps: *s,
            target_m: *t,
            red_light: *r,
        };
        let t0 = Instant::now();
        let o = ctl.step(black_box(&inp));
        let dt = t0.elapsed();
        black_box(o).expect("finite inputs");
        *slot = dt.as_nanos().min(u32::MAX as u128) as u32;
    }
    ns.sort_unstable();
    let pct = |p: f64| ns[((STEPS as f64 - 1.0) * p) as usize];
    let over = ns.iter().filter(|&&t| t > 5000).count();
    println!(
        "control step over {STEPS} steps: median {} ns, p99 {} ns, p99.9 {} ns, p99.99 {} ns, max {} ns; \
         {over} steps over 5000 ns (issue 8 target: max <= 5000 ns)",
        pct(0.5),
        pct(0.99),
        pct(0.999),
        pct(0.9999),
        ns[STEPS - 1]
    );
}
