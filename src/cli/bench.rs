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

struct LoopSamples {
    wake_us: Vec<f64>,
    step_us: Vec<f64>,
    overruns: u64,
    skipped: u64,
    alloc_total: u64,
    alloc_max: u64,
    interrupts: BTreeMap<String, u64>,
}

/// The timed control loop on the calling (already configured) thread.
fn control_loop(
    ctl: &mut NeatController,
    sets: &[(Waypoints, f32, [f32; 2], bool)],
    periods: usize,
    period_us: u64,
    cpu: usize,
) -> anyhow::Result<LoopSamples> {
    let mut s = LoopSamples {
        wake_us: Vec::with_capacity(periods),
        step_us: Vec::with_capacity(periods),
        overruns: 0,
        skipped: 0,
        alloc_total: 0,
        alloc_max: 0,
        interrupts: BTreeMap::new(),
    };
    let mut timer = PeriodicTimer::new(period_us * 1000);
    // Warm-up periods (page faults, caches), not recorded.
    for set in sets.iter().take(20) {
        timer.wait();
        step(ctl, set)?;
    }
    let irq0 = cpu_interrupts(cpu);
    count_allocations(true);
    for k in 0..periods {
        let wake = timer.wait();
        let a0 = allocations_here();
        let t0 = Instant::now();
        step(ctl, &sets[k % sets.len()])?;
        let dt = t0.elapsed();
        s.wake_us.push(wake.latency_ns as f64 / 1e3);
        s.step_us.push(dt.as_nanos() as f64 / 1e3);
        s.overruns += u64::from(wake.overran);
        s.skipped += u64::from(wake.skipped);
        let a = allocations_here() - a0;
        s.alloc_total += a;
        s.alloc_max = s.alloc_max.max(a);
    }
    count_allocations(false);
    s.interrupts = interrupt_delta(&irq0, &cpu_interrupts(cpu));
    Ok(s)
}

/// Spawns the control thread (pinned, FIFO when permitted) and runs `f` on it.
fn on_control_thread<T: Send>(
    args: &Args,
    f: impl FnOnce(Granted) -> anyhow::Result<T> + Send,
) -> anyhow::Result<T> {
    let policy = RtPolicy {
        fifo_priority: args.fifo_priority,
        cpu: Some(args.control_cpu),
        mlockall: true,
    };
    std::thread::scope(|sc| {
        std::thread::Builder::new()
            .name("neat-bench-control".into())
            .spawn_scoped(sc, move || {
                let g = apply_realtime(&policy, "bench-control");
                f(g.into())
            })
            .context("spawning the control thread")?
            .join()
            .map_err(|_| anyhow::anyhow!("control thread panicked"))?
    })
}

/// Runs `neat-rt bench`.
pub fn run(args: Args) -> anyhow::Result<()> {
    // Each count sizes a sample buffer allocated up front: bounded here.
    for (option, n, max) in [
        ("--frames", args.frames, 1_000_000),
        ("--warmup", args.warmup, 1_000_000),
        ("--control-steps", args.control_steps, 100_000_000),
        ("--periods", args.periods, 100_000_000),
    ] {
        if n > max || (option == "--frames" && n == 0) {
            bail!(
                "{option} {n}: must be in {}..={max}",
                usize::from(option == "--frames")
            );
        }
    }
    if !(1..=1_000_000).contains(&args.period_us) {
        bail!(
            "--period-us {}: must be in 1..=1000000 (1 s)",
            args.period_us
        );
    }
    let cpus = logical_cpus();
    if args.control_cpu >= cpus {
        bail!(
            "--control-cpu {} does not exist ({cpus} logical CPUs)",
            args.control_cpu
        );
    }
    let load_cpu = args.load_cpu.unwrap_or((args.control_cpu + 1) % cpus);
    if load_cpu >= cpus {
        bail!("--load-cpu {load_cpu} does not exist ({cpus} logical CPUs)");
    }
    if let Some(secs) = args.load_seconds {
        let load_for = super::args::duration_s("--load-seconds", secs)?;
        return load_only(&args.model, load_cpu, load_for);
    }
    let load_start = load_average();
    let mut perception = Perception::load(
        &args.model,
        PerceptionOptions {
            threads: args.threads,
            plan_start: PlanStart::Warm,
        },
    )?;
    let ctrl_cfg = perception.config().controller;
    let mut controller = NeatController::new(&ctrl_cfg, ControllerOptions::default());
    let mut source = SyntheticSource::new(400, 300, None);
    let mut frame = CameraFrame::blank(400, 300);
    let n = args.frames;
    let mut base = match &args.baseline_model {
        Some(dir) => Some(Perception::load(
            dir,
            PerceptionOptions {
                threads: args.threads,
                plan_start: PlanStart::Warm,
            },
        )?),
        None => None,
    };
    let mut cols: [Vec<f64>; 6] = std::array::from_fn(|_| Vec::with_capacity(n));
    let mut base_cols: [Vec<f64>; 3] = std::array::from_fn(|_| Vec::with_capacity(n));
    for i in 0..args.warmup + n {
        source.next_frame(&mut frame)?;
        // Alternate which model runs first so neither always gets the warmer cache.
        let base_out = match base.as_mut() {
            Some(b) if i % 2 == 0 => Some(b.run(&frame)?.timings),
            _ => None,
        };
        let t0 = Instant::now();
        let out = perception.run(&frame)?;
        let c0 = Instant::now();
        controller.step(&ControlInput {
            waypoints_m: &out.waypoints_m[..],
            speed_mps: frame.speed_mps,
            target_m: frame.target_point_m,
            red_light: out.red_light,
        })?;
        let c1 = Instant::now();
        let base_out = match (base.as_mut(), base_out) {
            (Some(b), None) => Some(b.run(&frame)?.timings),
            (_, done) => done,
        };
        if i < args.warmup {
            continue;
        }
        let t = out.timings;
        let ms = |d: Duration| d.as_secs_f64() * 1e3;
        if let Some(bt) = base_out {
            base_cols[0].push(ms(bt.encoder));
            base_cols[1].push(ms(bt.field));
            base_cols[2].push(ms(bt.total()));
        }
        cols[0].push(ms(c1 - t0));
        cols[1].push(ms(t.preprocess));
        cols[2].push(ms(t.encoder));
        cols[3].push(ms(t.field));
        cols[4].push(ms(t.decode));
        cols[5].push((c1 - c0).as_secs_f64() * 1e6);
    }

    let sets = input_sets();
    let steps = if args.control_steps > 0 {
        let ctl = &mut controller;
        let sets = &sets;
        let (n, cpu) = (args.control_steps, args.control_cpu);
        Some(on_control_thread(&args, move |g| {
            control_steps(ctl, sets, n, cpu, g)
        })?)
    } else {
        None
    };

    let (control_loop, wake_us) = if args.periods > 0 {
        let (l, w) = timed_loop(&args, &mut controller, &sets, load_cpu)?;
        (Some(l), w)
    } else {
        (None, Vec::new())
    };

    let [mut f, mut p, mut e, mut fi, mut d, mut c] = cols;
    let baseline = args.baseline_model.as_ref().map(|dir| {
        let [mut be, mut bf, mut bt] = base_cols;
        // The model's own perception frame (without the control step) for the ratio.
        let mut own: Vec<f64> = (0..p.len()).map(|k| p[k] + e[k] + fi[k] + d[k]).collect();
        let (bf, own_field) = (Stats::of(&mut bf), Stats::of(&mut fi.clone()));
        let (bt, own_frame) = (Stats::of(&mut bt), Stats::of(&mut own));
        Baseline {
            model: dir.display().to_string(),
            encoder_ms: Stats::of(&mut be),
            field_ratio_p50: bf.p50 / own_field.p50,
            field_ratio_min: bf.min / own_field.min,
            frame_ratio_p50: bt.p50 / own_frame.p50,
            field_ms: bf,
            frame_ms: bt,
        }
    });
    let report = Report {
        frames: n,
        threads: args.threads,
        encoder_mode: format!("{:?}", perception.encoder_mode()).to_lowercase(),
        encoder_workers: perception.encoder_workers(),
        kernels: perception.kernel_uses(),
        cpu: cpu_model(),
        model: args.model.display().to_string(),
        machine: Machine {
            arch: std::env::consts::ARCH,
            vendor: cpu_vendor(),
            cpu: cpu_model(),
            cpu_flags: cpu_vector_flags(),
            tract: neat_perception::TractMachine::detect(),
            logical_cpus: cpus,
            kernel: kernel(),
            load_average_start: load_start,
            load_average_end: load_average(),
        },
        frame_ms: Stats::of(&mut f),
        preprocess_ms: Stats::of(&mut p),
        encoder_ms: Stats::of(&mut e),
        field_ms: Stats::of(&mut fi),
        decode_ms: Stats::of(&mut d),
        control_us: Stats::of(&mut c),
        baseline,
        control_steps: steps,
        control_loop,
    };
    if let (Some(png), Some(cl)) = (&args.png, &report.control_loop) {
        latency_png(&wake_us, cl, png)?;
    }
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        print_table(&report);
    }
    Ok(())
}

fn timed_loop(
    args: &Args,
    controller: &mut NeatController,
    sets: &[(Waypoints, f32, [f32; 2], bool)],
    load_cpu: usize,
) -> anyhow::Result<(ControlLoop, Vec<f64>)> {
    let stop = AtomicBool::new(false);
    let ready = AtomicBool::new(false);
    let mut load_times: Vec<f64> = Vec::with_capacity(1 << 16);
    // The runtime's own request, at 0 us as cyclictest holds it.
    let dma = CpuLatencyRequest::hold(0).ok();
    let steal0 = steal_ms(args.control_cpu);
    let (periods, period_us, cpu) = (args.periods, args.period_us, args.control_cpu);
    let (samples, granted, load_frames) = std::thread::scope(|sc| -> anyhow::Result<_> {
        let loader = if args.load == LoadKind::Model {
            let (stop, ready, times) = (&stop, &ready, &mut load_times);
            let model = args.model.as_path();
            let h = std::thread::Builder::new()
                .name("neat-bench-load".into())
                .spawn_scoped(sc, move || {
                    perception_load(model, Some(load_cpu), stop, ready, times)
                })
                .context("spawning the load thread")?;
            // Let the load reach steady state (plans warm) before timing.
            wait_ready(ready, &h)?;
            Some(h)
        } else {
            None
        };
        let res = on_control_thread(args, move |g| {
            control_loop(controller, sets, periods, period_us, cpu).map(|s| (s, g))
        });
        stop.store(true, Ordering::Relaxed);
        let frames = match loader {
            Some(h) => h
                .join()
                .map_err(|_| anyhow::anyhow!("load thread panicked"))??,
            None => 0,
        };
        let (s, g) = res?;
        Ok((s, g, frames))
    })?;
    let LoopSamples {
        mut wake_us,
        mut step_us,
        overruns,
        skipped,
        alloc_total,
        alloc_max,
        interrupts,
    } = samples;
    let raw = wake_us.clone();
    let l = ControlLoop {
        periods,
        period_us,
        cpu_dma_latency_zero: dma.is_some(),
        steal_ms: steal0.zip(steal_ms(args.control_cpu)).map(|(a, b)| b - a),
        cpu: args.control_cpu,
        rt: granted,
        wakeup_histogram_us: histogram_1us(&wake_us),
        wakeup_us: Stats::of(&mut wake_us),
        control_cpu_interrupts: interrupts,
        step_us: Stats::of(&mut step_us),
        overruns,
        skipped_deadlines: skipped,
        allocations_total: alloc_total,
        allocations_max_per_tick: alloc_max,
        load: LoadReport {
            kind: args.load,
            cpu: (args.load == LoadKind::Model).then_some(load_cpu),
            frames: load_frames,
            frame_ms: Stats::of(&mut load_times),
        },
    };
    Ok((l, raw))
}

/// Waits until the load thread has run its first frame (or has ended).
fn wait_ready(
    ready: &AtomicBool,
    h: &std::thread::ScopedJoinHandle<'_, anyhow::Result<usize>>,
) -> anyhow::Result<()> {
    while !ready.load(Ordering::Relaxed) {
        if h.is_finished() {
            bail!("the load thread ended before its first frame");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    Ok(())
}

#[cfg(test)]
mod tests;
