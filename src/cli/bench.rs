//! `neat-rt bench`: worst-case timing harness: frame stages, control steps, control-loop jitter.
//!
//! Phases, in order, each reported in the one JSON object:
//! 1. **frames**: `--frames` synthetic frames through perception (preprocess,
//!    encoder, field, decode) and the control step; min/p50/p99/p99.9/max per stage.
//!    With `--baseline-model DIR` a second model (e.g. the naive field export) runs
//!    on the same frames, interleaved frame by frame, so both see the same load.
//! 2. **control steps**: `--control-steps` back-to-back controller steps on the
//!    control thread (pinned, SCHED_FIFO when permitted), each timed; allocations counted.
//! 3. **control loop**: `--periods` periods of `--period-us` on absolute
//!    `CLOCK_MONOTONIC` deadlines (`neat_runtime::rt::PeriodicTimer`, the
//!    runtime's own timer), as cyclictest measures: wake-up latency per period,
//!    step time, overruns and allocations per tick. With `--load model` the real
//!    network runs continuously on the other core meanwhile (its frame times are
//!    reported too).
//!
//! `--load-seconds S` runs only the perception load for S seconds (so a script can
//! time cyclictest against the same load). `--png FILE` draws the wake-up latency
//! histogram. Nothing here asserts a time.

use anyhow::{bail, Context};
use neat_control::{ControlInput, ControllerOptions, NeatController};
use neat_models::Waypoints;
use neat_perception::{
    CameraFrame, FrameSource, Perception, PerceptionOptions, PlanStart, SyntheticSource,
};
use neat_runtime::rt::{apply_realtime, CpuLatencyRequest, PeriodicTimer, RtGranted, RtPolicy};
use serde::Serialize;
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// Arguments of `neat-rt bench`.
#[derive(clap::Args)]
pub struct Args {
    /// Model directory (encoder.onnx, field.onnx, manifest.json).
    #[arg(long)]
    pub model: PathBuf,
    /// Timed frames.
    #[arg(long, default_value_t = 1000)]
    pub frames: usize,
    /// Untimed warm-up frames before the timed ones.
    #[arg(long, default_value_t = 3)]
    pub warmup: usize,
    /// Threads of tract's executor.
    #[arg(long, default_value_t = 1)]
    pub threads: usize,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Back-to-back controller steps timed one by one (0: skip).
    #[arg(long, default_value_t = 1_000_000)]
    pub control_steps: usize,
    /// Control-loop periods timed (wake-up latency; 0: skip).
    #[arg(long, default_value_t = 10_000)]
    pub periods: usize,
    /// Control-loop period, microseconds (cyclictest's default interval is 1000).
    #[arg(long, default_value_t = 1000)]
    pub period_us: u64,
    /// Background load on the other core while the control loop is timed.
    #[arg(long, value_enum, default_value_t = LoadKind::None)]
    pub load: LoadKind,
    /// Core of the control thread.
    #[arg(long, default_value_t = 0)]
    pub control_cpu: usize,
    /// Core of the load thread (default: the next core after `--control-cpu`).
    #[arg(long)]
    pub load_cpu: Option<usize>,
    /// SCHED_FIFO priority of the control thread (0: normal scheduling).
    #[arg(long, default_value_t = 80)]
    pub fifo_priority: u8,
    /// Only run the perception load for this many seconds and report its frames.
    #[arg(long)]
    pub load_seconds: Option<f64>,
    /// Write the wake-up latency histogram here (PNG).
    #[arg(long)]
    pub png: Option<PathBuf>,
    /// A second model directory timed on the same frames, interleaved frame by
    /// frame with `--model` (e.g. a `--field-form naive` export), so that both
    /// see the same background load; reported under `baseline` with ratios.
    #[arg(long)]
    pub baseline_model: Option<PathBuf>,
}

/// Background load of the control-loop phase.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum LoadKind {
    /// Nothing else runs.
    None,
    /// The perception network runs frame after frame on the other core.
    Model,
}

mod alloc;
mod machine;
mod plot;
use alloc::*;
use machine::*;
use plot::*;
mod steps;
mod table;
use steps::*;
use table::*;
mod load;
use load::*;
mod control_loop;
use control_loop::*;
mod phases;

// ---- statistics ----------------------------------------------------------

/// Order statistics of one stage.
#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
pub struct Stats {
    min: f64,
    p50: f64,
    p99: f64,
    p999: f64,
    max: f64,
}

impl Stats {
    /// Nearest-rank percentiles of `v` (sorted in place; the definition of
    /// `neat_runtime::stats`); zeros when empty.
    fn of(v: &mut [f64]) -> Stats {
        if v.is_empty() {
            return Stats {
                min: 0.0,
                p50: 0.0,
                p99: 0.0,
                p999: 0.0,
                max: 0.0,
            };
        }
        v.sort_by(f64::total_cmp);
        let q = |p: f64| {
            let rank = neat_runtime::stats::nearest_rank(v.len(), p);
            v[rank - 1]
        };
        Stats {
            min: v[0],
            p50: q(0.5),
            p99: q(0.99),
            p999: q(0.999),
            max: v[v.len() - 1],
        }
    }
}

#[derive(Serialize)]
struct Machine {
    arch: &'static str,
    vendor: String,
    cpu: String,
    /// Vector and matrix extensions (`/proc/cpuinfo`).
    cpu_flags: Vec<String>,
    /// tract's view: its release, the instruction set it detected, its kernel tiers.
    tract: neat_perception::TractMachine,
    logical_cpus: usize,
    kernel: String,
    load_average_start: String,
    load_average_end: String,
}

#[derive(Serialize, Clone, Copy)]
struct Granted {
    fifo: bool,
    mlocked: bool,
    pinned: bool,
}

impl From<RtGranted> for Granted {
    fn from(g: RtGranted) -> Self {
        Self {
            fifo: g.fifo,
            mlocked: g.mlocked,
            pinned: g.pinned,
        }
    }
}

#[derive(Serialize)]
struct ControlSteps {
    steps: usize,
    /// Each step's first run: the time the control loop would see, including
    /// any interrupt or hypervisor preemption that hit it.
    step_us: Stats,
    steps_over_5us: usize,
    /// Runs per step: after the timed first run, the controller state from
    /// before the step is restored and the same step is timed again.
    runs_per_step: usize,
    /// Per step, the fastest of its runs: the step's own execution time on
    /// that state and input. One preemption inflates one run, not all of them,
    /// so this separates the code path's worst case from platform interference.
    step_fastest_run_us: Stats,
    steps_fastest_run_over_5us: usize,
    /// Interrupts taken by the control CPU during the timed steps (see
    /// [`ControlLoop::control_cpu_interrupts`]).
    control_cpu_interrupts: BTreeMap<String, u64>,
    /// The [`RETIMED_STEPS`] steps with the slowest fastest run, each run
    /// [`RETIMES`] more times after the loop from its saved state and input,
    /// rounds milliseconds apart; slowest first. A step whose code path is slow
    /// stays slow here; one slowed by the platform does not.
    slowest_steps_retimed: Vec<RetimedStep>,
    /// Of those, the largest fastest re-run: the longest execution time found
    /// for any step once its interference is gone.
    retimed_fastest_max_us: f64,
    /// Index (into the 1024 input sets) of the set with the slowest median step.
    slowest_input_set: usize,
    slowest_input_set_p50_us: f64,
    allocations: u64,
    cpu: usize,
    rt: Granted,
}

/// One of the slowest steps, timed again (see [`ControlSteps::slowest_steps_retimed`]).
#[derive(Serialize)]
struct RetimedStep {
    /// Index of the step in the timed sequence.
    step: usize,
    /// Its input set.
    input_set: usize,
    /// First run, as the loop saw it.
    first_run_us: f64,
    /// Fastest of its back-to-back runs.
    fastest_of_runs_us: f64,
    /// Fastest and median of the later re-runs.
    retimed_fastest_us: f64,
    retimed_p50_us: f64,
}

#[derive(Serialize)]
struct LoadReport {
    kind: LoadKind,
    cpu: Option<usize>,
    frames: usize,
    frame_ms: Stats,
}

#[derive(Serialize)]
struct ControlLoop {
    periods: usize,
    period_us: u64,
    /// `/dev/cpu_dma_latency` held at 0 during the loop (as cyclictest does).
    cpu_dma_latency_zero: bool,
    /// Time the hypervisor took the control CPU away during the loop, ms.
    steal_ms: Option<f64>,
    cpu: usize,
    rt: Granted,
    /// Wake-up latency: actual wake-up minus the absolute deadline.
    wakeup_us: Stats,
    /// The same latencies in 1 us buckets, `[bucket_us, periods]`, non-empty
    /// buckets only: runs can be pooled exactly (as cyclictest's `-h`).
    wakeup_histogram_us: Vec<[u64; 2]>,
    /// Interrupts taken by the control CPU during the timed periods, by
    /// `/proc/interrupts` row (LOC timer, RES reschedule, CAL function call,
    /// TLB shootdown, ...): where the platform interfered.
    control_cpu_interrupts: BTreeMap<String, u64>,
    /// Controller step inside the tick.
    step_us: Stats,
    overruns: u64,
    skipped_deadlines: u64,
    allocations_total: u64,
    allocations_max_per_tick: u64,
    load: LoadReport,
}

/// The `--baseline-model` timed interleaved with the model.
#[derive(Serialize)]
struct Baseline {
    model: String,
    encoder_ms: Stats,
    field_ms: Stats,
    frame_ms: Stats,
    /// baseline / model, per statistic, of the field stage.
    field_ratio_p50: f64,
    field_ratio_min: f64,
    /// baseline / model of the whole perception frame (p50).
    frame_ratio_p50: f64,
}

#[derive(Serialize)]
struct Report {
    frames: usize,
    threads: usize,
    /// `whole` (encoder.onnx) or `split` (per-camera trunks on workers).
    encoder_mode: String,
    /// Worker threads of the split encoder (0 for `whole`).
    encoder_workers: usize,
    cpu: String,
    model: String,
    machine: Machine,
    /// The matrix-product kernels tract chose in each plan of the model.
    kernels: Vec<neat_perception::KernelUse>,
    frame_ms: Stats,
    preprocess_ms: Stats,
    encoder_ms: Stats,
    field_ms: Stats,
    decode_ms: Stats,
    control_us: Stats,
    #[serde(skip_serializing_if = "Option::is_none")]
    baseline: Option<Baseline>,
    #[serde(skip_serializing_if = "Option::is_none")]
    control_steps: Option<ControlSteps>,
    #[serde(skip_serializing_if = "Option::is_none")]
    control_loop: Option<ControlLoop>,
}

/// Runs `neat-rt bench`.
pub fn run(args: Args) -> anyhow::Result<()> {
    phases::run_phases(args)
}

#[cfg(test)]
mod tests;
