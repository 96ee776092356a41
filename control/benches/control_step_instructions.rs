//! The control step as a fixed amount of work for `valgrind --tool=callgrind`:
//! `STEPS` controller steps inside one function (`measured_steps`), so the
//! instructions counted there divided by `STEPS` is the instruction count of
//! one step, a figure that does not depend on machine noise.
//! `benches/control_step_instructions.sh` builds it, runs callgrind and
//! prints the figures. Run natively it only executes the steps.
//!
//! Cases (first argument): `varied` cycles the timed bench's inputs
//! (4-waypoint plans, red light now and then); `full-plan` feeds plans of
//! `MAX_PRED_LEN` waypoints (the longest the law accepts, the most work per
//! step) with a speed far from the desired one.

use neat_control::{ControlInput, ControllerConfig, ControllerOptions, NeatController};
use neat_control::{Waypoints, MAX_PRED_LEN};
use std::hint::black_box;

mod inputs;

/// Steps per run: enough that start-up work is negligible beside them.
const STEPS: usize = 100_000;

/// Input sets of the longest plan the law accepts.
fn full_plans(count: usize) -> Vec<(Waypoints, f32, [f32; 2], bool)> {
    (0..count)
        .map(|k| {
            let t = k as f32 * 0.61;
            let mut w = Waypoints::new();
            for i in 1..=MAX_PRED_LEN {
                let i = i as f32;
                let _ = w.push([t.cos() * 0.3 * i * i, -(2.0 + t.sin()) * i]);
            }
            (w, 0.5, [t.sin() * 12.0, -25.0], false)
        })
        .collect()
}

#[inline(never)]
fn measured_steps(ctl: &mut NeatController, sets: &[(Waypoints, f32, [f32; 2], bool)]) -> u32 {
    let mut failures = 0u32;
    for k in 0..STEPS {
        let (w, speed_mps, target_m, red_light) = &sets[k % sets.len()];
        let out = ctl.step(black_box(&ControlInput {
            waypoints_m: w,
            speed_mps: *speed_mps,
            target_m: *target_m,
            red_light: *red_light,
        }));
        failures += u32::from(black_box(out).is_err());
    }
    failures
}

fn main() {
    // `cargo bench` passes `--bench`; the case is the first other argument.
    let case = std::env::args()
        .skip(1)
        .find(|a| !a.starts_with("--"))
        .unwrap_or_else(|| "varied".to_string());
    let sets = match case.as_str() {
        "varied" => inputs::inputs(256),
        "full-plan" => full_plans(256),
        other => {
            eprintln!("unknown case {other:?} (expected varied or full-plan)");
            std::process::exit(2);
        }
    };
    let mut ctl = NeatController::new(&ControllerConfig::default(), ControllerOptions::default());
    let failures = measured_steps(&mut ctl, &sets);
    println!("case {case}: {STEPS} steps, {failures} rejected inputs");
    if failures > 0 {
        std::process::exit(1);
    }
}
