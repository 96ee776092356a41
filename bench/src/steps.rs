//! Controller steps timed back to back (varied inputs, fastest of runs, re-timed slowest steps, allocation counts).

use crate::machine::{cpu_interrupts, interrupt_delta};
use crate::stats::{quantile_sorted, Stats};
use crate::Result;
use crate::{ControlSteps, Granted, RetimedStep};
use neat_alloc_counter::set_counting;
use neat_control::{ControlInput, NeatController};
use neat_models::Waypoints;
use std::time::{Duration, Instant};

/// One controller input: waypoints (m), speed (m/s), route target (m), red light.
pub(crate) type InputSet = (Waypoints, f32, [f32; 2], bool);

// ---- control inputs ------------------------------------------------------

/// 1024 varied controller input sets (straight and curved paths, 4 or 8
/// waypoints, red light now and then), built before any timing.
pub(crate) fn input_sets() -> Vec<InputSet> {
    (0..1024)
        .map(|k| {
            let t = k as f32 * 0.37;
            let mut w = Waypoints::new();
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
        .collect()
}

pub(crate) fn step(ctl: &mut NeatController, set: &InputSet) -> Result<()> {
    let (w, s, t, r) = set;
    std::hint::black_box(ctl.step(std::hint::black_box(&ControlInput {
        waypoints_m: w,
        speed_mps: *s,
        target_m: *t,
        red_light: *r,
    }))?);
    Ok(())
}

// ---- phases ---------------------------------------------------------------

/// Back-to-back steps between two untimed pauses (about 30 ms of work).
pub(crate) const STEPS_PER_BURST: usize = 10_000;

/// Timed runs of each step from the same controller state (see
/// `ControlSteps::step_fastest_run_us`).
pub(crate) const RUNS_PER_STEP: usize = 3;

/// Steps with the slowest fastest-of-[`RUNS_PER_STEP`] run that are kept (their
/// controller state and input) and timed again after the loop.
pub(crate) const RETIMED_STEPS: usize = 16;

/// Later runs of each kept step, in rounds [`RETIME_GAP`] apart.
pub(crate) const RETIMES: usize = 100;

/// Pause between re-timing rounds: a platform slowdown that covered a step's
/// three back-to-back runs does not cover runs milliseconds apart.
pub(crate) const RETIME_GAP: Duration = Duration::from_millis(5);

pub(crate) fn control_steps(
    ctl: &mut NeatController,
    sets: &[InputSet],
    n: usize,
    cpu: usize,
    rt: Granted,
) -> Result<ControlSteps> {
    let mut ns = vec![0u32; n];
    let mut fastest = vec![0u32; n];
    for set in sets.iter().cycle().take(10_000) {
        step(ctl, set)?;
    }
    let elapsed_ns = |t0: Instant| t0.elapsed().as_nanos().min(u32::MAX as u128) as u32;
    // Kept steps: (fastest run ns, step, controller state before it). The
    // states are made here, so keeping one later is a move, not an allocation.
    let mut kept: Vec<(u32, usize, NeatController)> =
        (0..RETIMED_STEPS).map(|_| (0, 0, ctl.clone())).collect();
    let mut kept_min = 0usize;
    let irq0 = cpu_interrupts(cpu);
    let a0 = set_counting(true);
    for (k, (slot, best)) in ns.iter_mut().zip(fastest.iter_mut()).enumerate() {
        if k % STEPS_PER_BURST == 0 && k > 0 {
            // Untimed pause: a SCHED_FIFO thread busy for longer than the
            // kernel's RT budget (sched_rt_runtime_us, 0.95 s per 1 s) is
            // throttled for the rest of the second, which would time the
            // throttle, not the step.
            std::thread::sleep(Duration::from_millis(1));
        }
        let set = &sets[k % sets.len()];
        // A plain copy (fixed-capacity state, no allocation), outside the timing.
        let before = ctl.clone();
        let t0 = Instant::now();
        step(ctl, set)?;
        *slot = elapsed_ns(t0);
        *best = *slot;
        for _ in 1..RUNS_PER_STEP {
            ctl.clone_from(&before);
            let t0 = Instant::now();
            step(ctl, set)?;
            *best = (*best).min(elapsed_ns(t0));
        }
        if *best > kept[kept_min].0 {
            kept[kept_min] = (*best, k, before);
            kept_min = (0..RETIMED_STEPS).min_by_key(|&i| kept[i].0).unwrap_or(0);
        }
    }
    // The timed loop's allocations (the re-timing below sets up its buffers).
    let allocations = set_counting(false) - a0;
    let control_cpu_interrupts = interrupt_delta(&irq0, &cpu_interrupts(cpu));
    // Re-time the kept steps, then leave the controller where the loop left it.
    let after = ctl.clone();
    kept.retain(|s| s.0 > 0);
    kept.sort_by_key(|s| std::cmp::Reverse(s.0));
    let mut reruns = vec![[0u32; RETIMES]; kept.len()];
    for r in 0..RETIMES {
        std::thread::sleep(RETIME_GAP);
        for ((_, k, state), runs) in kept.iter().zip(reruns.iter_mut()) {
            ctl.clone_from(state);
            let t0 = Instant::now();
            step(ctl, &sets[k % sets.len()])?;
            runs[r] = elapsed_ns(t0);
        }
    }
    ctl.clone_from(&after);
    let slowest_steps_retimed: Vec<RetimedStep> = kept
        .iter()
        .zip(reruns.iter_mut())
        .map(|((best, k, _), runs)| {
            runs.sort_unstable();
            RetimedStep {
                step: *k,
                input_set: k % sets.len(),
                first_run_us: ns[*k] as f64 / 1e3,
                fastest_of_runs_us: *best as f64 / 1e3,
                retimed_fastest_us: runs[0] as f64 / 1e3,
                retimed_p50_us: quantile_sorted(&runs[..], 0.5) as f64 / 1e3,
            }
        })
        .collect();
    let retimed_fastest_max_us = slowest_steps_retimed
        .iter()
        .map(|s| s.retimed_fastest_us)
        .fold(0.0, f64::max);
    let over = ns.iter().filter(|&&t| t > 5000).count();
    let fastest_over = fastest.iter().filter(|&&t| t > 5000).count();
    // Per input set: the median of its steps, to tell a slow input from preemption.
    let mut per_set: Vec<Vec<u32>> = vec![Vec::new(); sets.len()];
    for (k, &t) in ns.iter().enumerate() {
        per_set[k % sets.len()].push(t);
    }
    let (slowest_set, slowest_ns) = per_set
        .iter_mut()
        .enumerate()
        .map(|(i, v)| {
            v.sort_unstable();
            (
                i,
                if v.is_empty() {
                    0
                } else {
                    quantile_sorted(&v[..], 0.5)
                },
            )
        })
        .max_by_key(|&(_, m)| m)
        .unwrap_or((0, 0));
    let mut us: Vec<f64> = ns.iter().map(|&t| t as f64 / 1e3).collect();
    let mut best_us: Vec<f64> = fastest.iter().map(|&t| t as f64 / 1e3).collect();
    Ok(ControlSteps {
        steps: n,
        step_us: Stats::of(&mut us),
        steps_over_5us: over,
        runs_per_step: RUNS_PER_STEP,
        step_fastest_run_us: Stats::of(&mut best_us),
        steps_fastest_run_over_5us: fastest_over,
        control_cpu_interrupts,
        slowest_steps_retimed,
        retimed_fastest_max_us,
        slowest_input_set: slowest_set,
        slowest_input_set_p50_us: slowest_ns as f64 / 1e3,
        allocations,
        cpu,
        rt,
    })
}
