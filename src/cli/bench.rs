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

// ---- allocation counting -------------------------------------------------

/// Global allocator that counts the allocations of threads that opted in
/// (the bench's control thread). Hand-written because it must observe single
/// threads while others (the perception load) allocate freely: a thread-local
/// flag, read once per allocation, is its whole cost when nothing counts; the
/// memory itself comes from the system allocator.
struct CountingAlloc;

thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

#[inline]
fn note_allocation() {
    // `try_with`: never panics, even during thread teardown.
    if COUNTING.try_with(Cell::get).unwrap_or(false) {
        let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
    }
}

/// Allocations counted on this thread so far.
fn allocations_here() -> u64 {
    ALLOCATIONS.with(Cell::get)
}

// SAFETY: every call is forwarded unchanged to `System`; the flag and the
// counter are const-initialised thread-locals without destructors (no allocation).
unsafe impl GlobalAlloc for CountingAlloc {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note_allocation();
        // SAFETY: the caller's contract for this call is passed on unchanged.
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note_allocation();
        // SAFETY: the caller's contract for this call is passed on unchanged.
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note_allocation();
        // SAFETY: the caller's contract for this call is passed on unchanged.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: the caller's contract for this call is passed on unchanged.
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: CountingAlloc = CountingAlloc;

/// Starts or stops counting this thread's allocations; returns its count now.
fn count_allocations(on: bool) -> u64 {
    COUNTING.with(|c| c.set(on));
    allocations_here()
}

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
    cpu: String,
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

fn cpu_model() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split_once(':'))
                .map(|(_, v)| v.trim().to_string())
        })
        .unwrap_or_else(|| "unknown".to_string())
}

fn load_average() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_else(|_| "unknown".to_string())
}

fn kernel() -> String {
    std::fs::read_to_string("/proc/sys/kernel/osrelease")
        .map(|s| s.trim().to_string())
        .unwrap_or_else(|_| "unknown".to_string())
}

/// Hypervisor steal time of `cpu` so far, ms (`/proc/stat`, USER_HZ = 100 assumed
/// as on every Linux ABI Rust targets); `None` where unreadable.
fn steal_ms(cpu: usize) -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/stat").ok()?;
    let name = format!("cpu{cpu}");
    let line = stat
        .lines()
        .find(|l| l.split_whitespace().next() == Some(name.as_str()))?;
    // cpuN user nice system idle iowait irq softirq steal ...
    let ticks: f64 = line.split_whitespace().nth(8)?.parse().ok()?;
    Some(ticks * 10.0)
}

/// Interrupt counts of `cpu` per `/proc/interrupts` row; empty where unreadable.
fn cpu_interrupts(cpu: usize) -> BTreeMap<String, u64> {
    let text = std::fs::read_to_string("/proc/interrupts").unwrap_or_default();
    parse_cpu_interrupts(&text, cpu)
}

fn parse_cpu_interrupts(text: &str, cpu: usize) -> BTreeMap<String, u64> {
    let mut lines = text.lines();
    // Header: one `CPUn` column per online CPU, in order.
    let col = lines
        .next()
        .and_then(|h| h.split_whitespace().position(|c| c == format!("CPU{cpu}")));
    let Some(col) = col else {
        return BTreeMap::new();
    };
    lines
        .filter_map(|l| {
            let mut f = l.split_whitespace();
            let name = f.next()?.trim_end_matches(':').to_string();
            let n = f.nth(col)?.parse().ok()?;
            Some((name, n))
        })
        .collect()
}

/// `after - before` per row, rows that moved only.
fn interrupt_delta(
    before: &BTreeMap<String, u64>,
    after: &BTreeMap<String, u64>,
) -> BTreeMap<String, u64> {
    after
        .iter()
        .filter_map(|(k, &b)| {
            let d = b.saturating_sub(before.get(k).copied().unwrap_or(0));
            (d > 0).then(|| (k.clone(), d))
        })
        .collect()
}

/// 1 us buckets of `v` (us), non-empty only, ascending.
fn histogram_1us(v: &[f64]) -> Vec<[u64; 2]> {
    let mut h: BTreeMap<u64, u64> = BTreeMap::new();
    for &x in v {
        *h.entry(x.max(0.0) as u64).or_default() += 1;
    }
    h.into_iter().map(|(k, n)| [k, n]).collect()
}

fn logical_cpus() -> usize {
    std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1)
}

// ---- control inputs ------------------------------------------------------

/// 1024 varied controller input sets (straight and curved paths, 4 or 8
/// waypoints, red light now and then), built before any timing.
fn input_sets() -> Vec<(Waypoints, f32, [f32; 2], bool)> {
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

fn step(ctl: &mut NeatController, set: &(Waypoints, f32, [f32; 2], bool)) -> anyhow::Result<()> {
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
const STEPS_PER_BURST: usize = 10_000;

/// Timed runs of each step from the same controller state (see
/// [`ControlSteps::step_fastest_run_us`]).
const RUNS_PER_STEP: usize = 3;

/// Steps with the slowest fastest-of-[`RUNS_PER_STEP`] run that are kept (their
/// controller state and input) and timed again after the loop.
const RETIMED_STEPS: usize = 16;

/// Later runs of each kept step, in rounds [`RETIME_GAP`] apart.
const RETIMES: usize = 100;

/// Pause between re-timing rounds: a platform slowdown that covered a step's
/// three back-to-back runs does not cover runs milliseconds apart.
const RETIME_GAP: Duration = Duration::from_millis(5);

fn control_steps(
    ctl: &mut NeatController,
    sets: &[(Waypoints, f32, [f32; 2], bool)],
    n: usize,
    cpu: usize,
    rt: Granted,
) -> anyhow::Result<ControlSteps> {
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
    let a0 = count_allocations(true);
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
    let allocations = count_allocations(false) - a0;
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
                retimed_p50_us: runs[RETIMES / 2] as f64 / 1e3,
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
            (i, v.get(v.len() / 2).copied().unwrap_or(0))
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

/// Runs perception frame after frame until `stop`, recording frame times (ms)
/// into `times` (preallocated; frames beyond its capacity are counted only).
/// The network is loaded here, after pinning, so that every thread it starts
/// (the split encoder's worker, tract's executor) inherits the pin and the
/// load stays on `cpu`; `ready` is set after the first frame.
fn perception_load(
    model: &Path,
    cpu: Option<usize>,
    stop: &AtomicBool,
    ready: &AtomicBool,
    times: &mut Vec<f64>,
) -> anyhow::Result<usize> {
    if let Some(cpu) = cpu {
        apply_realtime(
            &RtPolicy {
                fifo_priority: 0,
                cpu: Some(cpu),
                mlockall: false,
            },
            "bench-load",
        );
    }
    let mut perception = Perception::load(
        model,
        PerceptionOptions {
            threads: 1,
            plan_start: PlanStart::Warm,
        },
    )?;
    let mut source = SyntheticSource::new(400, 300, None);
    let mut frame = CameraFrame::blank(400, 300);
    let mut n = 0usize;
    while !stop.load(Ordering::Relaxed) {
        source.next_frame(&mut frame)?;
        let t0 = Instant::now();
        perception.run(&frame)?;
        ready.store(true, Ordering::Relaxed);
        if times.len() < times.capacity() {
            times.push(t0.elapsed().as_secs_f64() * 1e3);
        }
        n += 1;
    }
    Ok(n)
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
        cpu: cpu_model(),
        model: args.model.display().to_string(),
        machine: Machine {
            cpu: cpu_model(),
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

fn load_only(model: &Path, cpu: usize, load_for: Duration) -> anyhow::Result<()> {
    let stop = AtomicBool::new(false);
    let ready = AtomicBool::new(false);
    let mut times = Vec::with_capacity(1 << 16);
    let frames = std::thread::scope(|sc| -> anyhow::Result<usize> {
        let (stop_ref, ready_ref, t) = (&stop, &ready, &mut times);
        let h = sc.spawn(move || perception_load(model, Some(cpu), stop_ref, ready_ref, t));
        if let Err(e) = wait_ready(&ready, &h) {
            return match h.join() {
                Ok(Err(load_err)) => Err(load_err),
                _ => Err(e),
            };
        }
        // Scripts wait for this line before timing anything against the load.
        let secs = load_for.as_secs_f64();
        eprintln!("neat-rt bench: load running on cpu {cpu} for {secs} s");
        std::thread::sleep(load_for);
        stop.store(true, Ordering::Relaxed);
        h.join()
            .map_err(|_| anyhow::anyhow!("load thread panicked"))?
    })?;
    let r = LoadReport {
        kind: LoadKind::Model,
        cpu: Some(cpu),
        frames,
        frame_ms: Stats::of(&mut times),
    };
    println!("{}", serde_json::to_string(&r)?);
    Ok(())
}

fn print_table(report: &Report) {
    println!(
        "{} frames, {} thread(s), encoder {} ({} workers), {} (load {} -> {})",
        report.frames,
        report.threads,
        report.encoder_mode,
        report.encoder_workers,
        report.cpu,
        report.machine.load_average_start,
        report.machine.load_average_end
    );
    println!(
        "{:<16} {:>10} {:>10} {:>10} {:>10} {:>10}",
        "stage", "min", "p50", "p99", "p99.9", "max"
    );
    let mut rows = vec![
        ("frame ms", report.frame_ms),
        ("preprocess ms", report.preprocess_ms),
        ("encoder ms", report.encoder_ms),
        ("field ms", report.field_ms),
        ("decode ms", report.decode_ms),
        ("control us", report.control_us),
    ];
    if let Some(b) = &report.baseline {
        rows.push(("base field ms", b.field_ms));
        rows.push(("base frame ms", b.frame_ms));
    }
    if let Some(s) = &report.control_steps {
        rows.push(("step us (1e6)", s.step_us));
        rows.push(("step fastest us", s.step_fastest_run_us));
    }
    if let Some(l) = &report.control_loop {
        rows.push(("wake-up us", l.wakeup_us));
        rows.push(("tick step us", l.step_us));
        if l.load.kind == LoadKind::Model {
            rows.push(("load frame ms", l.load.frame_ms));
        }
    }
    for (name, s) in rows {
        println!(
            "{name:<16} {:>10.3} {:>10.3} {:>10.3} {:>10.3} {:>10.3}",
            s.min, s.p50, s.p99, s.p999, s.max
        );
    }
    if let Some(s) = &report.control_steps {
        println!(
            "control steps: {} over 5 us ({} with the fastest of {} runs; the {} slowest re-timed {}x: max {:.3} us), {} allocations, rt {:?}",
            s.steps_over_5us,
            s.steps_fastest_run_over_5us,
            s.runs_per_step,
            s.slowest_steps_retimed.len(),
            RETIMES,
            s.retimed_fastest_max_us,
            s.allocations,
            (s.rt.fifo, s.rt.mlocked, s.rt.pinned)
        );
    }
    if let Some(l) = &report.control_loop {
        println!(
            "control loop: {} periods of {} us, {} overruns, {} allocations (max {} per tick), load {:?} ({} frames)",
            l.periods,
            l.period_us,
            l.overruns,
            l.allocations_total,
            l.allocations_max_per_tick,
            l.load.kind,
            l.load.frames
        );
    }
}

// ---- histogram -------------------------------------------------------------

const FONT_PATHS: &[&str] = &[
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
];

fn register_font() -> bool {
    static DONE: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *DONE.get_or_init(|| {
        for p in FONT_PATHS {
            if let Ok(bytes) = std::fs::read(p) {
                // The font must live for the process: leaked once.
                let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
                if plotters::style::register_font(
                    "sans-serif",
                    plotters::style::FontStyle::Normal,
                    bytes,
                )
                .is_ok()
                {
                    return true;
                }
            }
        }
        tracing::warn!("no TrueType font found; the histogram is drawn without labels");
        false
    })
}

/// Counts per bin of `bins` equal bins over `[0, max]` (values above go to the last).
fn histogram(v: &[f64], max: f64, bins: usize) -> Vec<u32> {
    let bw = max / bins as f64;
    let mut counts = vec![0u32; bins];
    for x in v {
        let i = if bw > 0.0 { (x / bw) as usize } else { 0 };
        counts[i.min(bins - 1)] += 1;
    }
    counts
}

/// Wake-up latency histogram, log-scale counts so that the tail is visible.
fn latency_png(lat_us: &[f64], cl: &ControlLoop, path: &Path) -> anyhow::Result<()> {
    use plotters::prelude::*;
    const W: u32 = 1000;
    const H: u32 = 600;
    let err = |e: &dyn std::fmt::Debug| anyhow::anyhow!("plotting {}: {e:?}", path.display());
    let text = register_font();
    let max = lat_us.iter().copied().fold(1.0, f64::max);
    let bins = 100usize;
    let bw = max / bins as f64;
    let counts = histogram(lat_us, max, bins);
    let top = counts.iter().copied().max().unwrap_or(1).max(1);
    let mut buf = vec![0u8; (W * H * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (W, H)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| err(&e))?;
        let mut b = ChartBuilder::on(&root);
        b.margin(20);
        if text {
            let caption = format!(
                "control wake-up latency: {} periods of {} us, load {:?}, max {:.1} us",
                cl.periods, cl.period_us, cl.load.kind, cl.wakeup_us.max
            );
            b.caption(caption, ("sans-serif", 20))
                .x_label_area_size(40)
                .y_label_area_size(60);
        }
        let mut chart = b
            .build_cartesian_2d(0.0..max * 1.02, (0.5f64..top as f64 * 2.0).log_scale())
            .map_err(|e| err(&e))?;
        if text {
            chart
                .configure_mesh()
                .x_desc("wake-up latency (us)")
                .y_desc("periods (log)")
                .draw()
                .map_err(|e| err(&e))?;
        }
        chart
            .draw_series(
                counts
                    .iter()
                    .enumerate()
                    .filter(|(_, &c)| c > 0)
                    .map(|(i, &c)| {
                        let x0 = i as f64 * bw;
                        Rectangle::new([(x0, 0.5), (x0 + bw, c as f64)], BLUE.filled())
                    }),
            )
            .map_err(|e| err(&e))?;
        root.present().map_err(|e| err(&e))?;
    }
    let img = image::RgbImage::from_raw(W, H, buf).context("plot buffer size")?;
    let mut png = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)?;
    neat_models::manifest::write_atomic(path, &png)
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_rank_percentiles() {
        let mut v: Vec<f64> = (1..=100).rev().map(f64::from).collect();
        let s = Stats::of(&mut v);
        assert_eq!(
            (s.min, s.p50, s.p99, s.p999, s.max),
            (1.0, 50.0, 99.0, 100.0, 100.0)
        );
        assert_eq!(Stats::of(&mut []).max, 0.0);
        // Even count: the lower middle sample, as `neat-rt run` reports it.
        let s = Stats::of(&mut [4.0, 1.0, 3.0, 2.0]);
        assert_eq!((s.min, s.p50, s.p99, s.max), (1.0, 2.0, 4.0, 4.0));
        let run = neat_runtime::stats::percentiles(&[4, 1, 3, 2]);
        assert_eq!(run[1] as f64, s.p50);
    }

    #[test]
    fn counting_allocator_counts_only_while_opted_in() {
        let a0 = count_allocations(true);
        let v: Vec<u8> = std::hint::black_box(Vec::with_capacity(64));
        let a1 = count_allocations(false);
        let w: Vec<u8> = std::hint::black_box(Vec::with_capacity(64));
        assert_eq!(a1 - a0, 1, "one allocation while counting");
        assert_eq!(allocations_here(), a1, "none counted after opting out");
        drop((v, w));
    }

    #[test]
    fn controller_steps_do_not_allocate() {
        let sets = input_sets();
        let mut ctl = NeatController::new(
            &neat_models::ControllerConfig::default(),
            ControllerOptions::default(),
        );
        let r = control_steps(
            &mut ctl,
            &sets,
            20_000,
            0,
            Granted {
                fifo: false,
                mlocked: false,
                pinned: false,
            },
        )
        .unwrap();
        assert_eq!(r.allocations, 0);
        assert_eq!(r.steps, 20_000);
        assert_eq!(r.runs_per_step, RUNS_PER_STEP);
        assert!(r.step_fastest_run_us.max <= r.step_us.max);
        assert!(r.step_fastest_run_us.p50 <= r.step_us.p50);
        // The kept steps are the slowest by fastest run, slowest first, and
        // their record matches the per-step numbers.
        let kept = &r.slowest_steps_retimed;
        assert_eq!(kept.len(), RETIMED_STEPS);
        assert_eq!(kept[0].fastest_of_runs_us, r.step_fastest_run_us.max);
        assert!(kept
            .windows(2)
            .all(|w| w[0].fastest_of_runs_us >= w[1].fastest_of_runs_us));
        for s in kept {
            assert!(s.fastest_of_runs_us <= s.first_run_us);
            assert!(s.retimed_fastest_us <= s.retimed_p50_us);
            assert!(s.retimed_fastest_us > 0.0);
            assert_eq!(s.input_set, s.step % sets.len());
        }
        assert_eq!(
            r.retimed_fastest_max_us,
            kept.iter()
                .map(|s| s.retimed_fastest_us)
                .fold(0.0, f64::max)
        );
    }

    #[test]
    fn repeated_step_runs_leave_the_controller_as_one_run_would() {
        // The repeats restore the state from before the step: after the timed
        // steps the controller must be where single steps take it.
        let sets = input_sets();
        let cfg = neat_models::ControllerConfig::default();
        let mut timed = NeatController::new(&cfg, ControllerOptions::default());
        let mut plain = NeatController::new(&cfg, ControllerOptions::default());
        let granted = Granted {
            fifo: false,
            mlocked: false,
            pinned: false,
        };
        control_steps(&mut timed, &sets, 3000, 0, granted).unwrap();
        // Same sequence as `control_steps`: its warm-up, then the timed steps.
        for set in sets.iter().cycle().take(10_000) {
            step(&mut plain, set).unwrap();
        }
        for k in 0..3000 {
            step(&mut plain, &sets[k % sets.len()]).unwrap();
        }
        for set in sets.iter().take(50) {
            let input = ControlInput {
                waypoints_m: &set.0,
                speed_mps: set.1,
                target_m: set.2,
                red_light: set.3,
            };
            assert_eq!(timed.step(&input).unwrap(), plain.step(&input).unwrap());
        }
    }

    #[test]
    fn interrupts_of_one_cpu_by_row() {
        let before = "           CPU0       CPU1\n  \
             1:          9          0   IO-APIC    1-edge      i8042\n \
            LOC:    1000    2000   Local timer interrupts\n \
            ERR:          0\n \
            TLB:       5       7   TLB shootdowns\n";
        let after = before.replace("1000", "1013").replace("    7 ", "    9 ");
        let (b0, a0) = (
            parse_cpu_interrupts(before, 0),
            parse_cpu_interrupts(&after, 0),
        );
        assert_eq!(b0.get("LOC"), Some(&1000));
        assert_eq!(b0.get("1"), Some(&9));
        assert_eq!(b0.get("ERR"), Some(&0));
        let d0 = interrupt_delta(&b0, &a0);
        assert_eq!(
            d0.into_iter().collect::<Vec<_>>(),
            [("LOC".to_string(), 13)]
        );
        let d1 = interrupt_delta(
            &parse_cpu_interrupts(before, 1),
            &parse_cpu_interrupts(&after, 1),
        );
        assert_eq!(d1.into_iter().collect::<Vec<_>>(), [("TLB".to_string(), 2)]);
        // ERR has no CPU1 column; an absent CPU gives nothing.
        assert!(!parse_cpu_interrupts(before, 1).contains_key("ERR"));
        assert!(parse_cpu_interrupts(before, 2).is_empty());
    }

    #[test]
    fn one_microsecond_buckets() {
        let h = histogram_1us(&[0.2, 12.9, 12.1, 13.0, 250.5]);
        assert_eq!(h, vec![[0, 1], [12, 2], [13, 1], [250, 1]]);
    }

    #[test]
    fn histogram_bins_cover_the_range() {
        let c = histogram(&[0.0, 0.5, 1.0, 9.99, 10.0, 50.0], 10.0, 10);
        assert_eq!(c.iter().sum::<u32>(), 6);
        assert_eq!(c[0], 2);
        assert_eq!(c[9], 3);
    }
}
