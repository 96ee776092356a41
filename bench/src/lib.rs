//! The timing harness of `neat-rt bench`: perception stages, back-to-back
//! controller steps and the control loop's wake-up latency, with or without
//! the network as load on another core, and what the machine is.
//!
//! Phases, in order, each reported in one [`Report`]:
//! 1. **frames**: synthetic frames through perception (preprocess, encoder,
//!    field, decode) and the control step; min/p50/p99/p99.9/max per stage.
//!    With a baseline model a second model runs on the same frames,
//!    interleaved frame by frame, so both see the same load.
//! 2. **control steps**: back-to-back controller steps on the control thread
//!    (pinned, SCHED_FIFO when permitted), each timed; allocations counted.
//! 3. **control loop**: periods on absolute `CLOCK_MONOTONIC` deadlines
//!    (`neat_runtime::rt::PeriodicTimer`, the runtime's own timer), as
//!    cyclictest measures: wake-up latency per period, step time, overruns
//!    and allocations per tick; with [`LoadKind::Model`] the network runs on
//!    the other core meanwhile.
//!
//! Percentiles are `neat_runtime::stats`' nearest-rank definition. Allocation
//! counts need [`neat_alloc_counter::CountingAlloc`] as the process's global
//! allocator; [`run`] refuses to count without it. Nothing here asserts a time.
//!
//! ```
//! let cfg = neat_bench::Config::new("models/none".into());
//! assert_eq!(cfg.frames, 1000);
//! assert!(neat_bench::run(&neat_bench::Config { frames: 0, ..cfg }).is_err());
//! ```

#![deny(missing_docs)]
#![forbid(unsafe_code)]

use neat_runtime::rt::RtGranted;
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::PathBuf;

mod control_loop;
mod load;
mod machine;
mod phases;
mod stats;
mod steps;
mod table;

pub use load::load_only;
pub use phases::{run, Outcome};
pub use stats::{histogram_1us, Stats};
pub use table::table;

/// What `neat-rt bench` measures and where (with the `cli` feature, its
/// command-line options).
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "cli", derive(clap::Args))]
pub struct Config {
    /// Model directory (encoder.onnx, field.onnx, manifest.json).
    #[cfg_attr(feature = "cli", arg(long))]
    pub model: PathBuf,
    /// Timed frames.
    #[cfg_attr(feature = "cli", arg(long, default_value_t = Config::FRAMES))]
    pub frames: usize,
    /// Untimed warm-up frames before the timed ones.
    #[cfg_attr(feature = "cli", arg(long, default_value_t = Config::WARMUP))]
    pub warmup: usize,
    /// Threads of tract's executor.
    #[cfg_attr(feature = "cli", arg(long, default_value_t = 1))]
    pub threads: usize,
    /// Back-to-back controller steps timed one by one (0: skip).
    #[cfg_attr(feature = "cli", arg(long, default_value_t = Config::CONTROL_STEPS))]
    pub control_steps: usize,
    /// Control-loop periods timed (wake-up latency; 0: skip).
    #[cfg_attr(feature = "cli", arg(long, default_value_t = Config::PERIODS))]
    pub periods: usize,
    /// Control-loop period, microseconds (cyclictest's default interval is 1000).
    #[cfg_attr(feature = "cli", arg(long, default_value_t = Config::PERIOD_US))]
    pub period_us: u64,
    /// Background load on the other core while the control loop is timed.
    #[cfg_attr(feature = "cli", arg(long, value_enum, default_value_t = LoadKind::None))]
    pub load: LoadKind,
    /// Core of the control thread.
    #[cfg_attr(feature = "cli", arg(long, default_value_t = 0))]
    pub control_cpu: usize,
    /// Core of the load thread (default: the next core after `--control-cpu`).
    #[cfg_attr(feature = "cli", arg(long))]
    pub load_cpu: Option<usize>,
    /// SCHED_FIFO priority of the control thread (0: normal scheduling).
    #[cfg_attr(feature = "cli", arg(long, default_value_t = Config::FIFO_PRIORITY))]
    pub fifo_priority: u8,
    /// A second model directory timed on the same frames, interleaved frame by
    /// frame with `--model` (e.g. a `--field-form naive` export), so that both
    /// see the same background load; reported under `baseline` with ratios.
    #[cfg_attr(feature = "cli", arg(long))]
    pub baseline_model: Option<PathBuf>,
}

impl Config {
    const FRAMES: usize = 1000;
    const WARMUP: usize = 3;
    const CONTROL_STEPS: usize = 1_000_000;
    const PERIODS: usize = 10_000;
    const PERIOD_US: u64 = 1000;
    const FIFO_PRIORITY: u8 = 80;

    /// The defaults of `neat-rt bench` for `model`.
    pub fn new(model: PathBuf) -> Self {
        Self {
            model,
            frames: Self::FRAMES,
            warmup: Self::WARMUP,
            threads: 1,
            control_steps: Self::CONTROL_STEPS,
            periods: Self::PERIODS,
            period_us: Self::PERIOD_US,
            load: LoadKind::None,
            control_cpu: 0,
            load_cpu: None,
            fifo_priority: Self::FIFO_PRIORITY,
            baseline_model: None,
        }
    }
}

/// Background load of the control-loop phase.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum LoadKind {
    /// Nothing else runs.
    None,
    /// The perception network runs frame after frame on the other core.
    Model,
}

/// The result of a bench step.
pub(crate) type Result<T, E = BenchError> = std::result::Result<T, E>;

/// Why a bench did not run or did not finish.
#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    /// A count or period outside its bounds.
    #[error("{option} {value}: must be in {range}")]
    OutOfRange {
        /// The option (`--frames`, ...).
        option: &'static str,
        /// The value given.
        value: u64,
        /// The accepted range.
        range: String,
    },
    /// A core that this machine does not have.
    #[error("{option} {cpu} does not exist ({cpus} logical CPUs)")]
    NoSuchCpu {
        /// The option (`--control-cpu`, `--load-cpu`).
        option: &'static str,
        /// The core asked for.
        cpu: usize,
        /// Logical CPUs of the machine.
        cpus: usize,
    },
    /// Perception failed (load, frame source, run).
    #[error(transparent)]
    Perception(#[from] neat_perception::PerceptionError),
    /// The controller refused a step.
    #[error("controller step: {0}")]
    Control(#[from] neat_control::ControlError),
    /// A thread of the bench could not be started.
    #[error("spawning the {thread} thread")]
    Spawn {
        /// Which thread.
        thread: &'static str,
        /// The system's reason.
        #[source]
        source: std::io::Error,
    },
    /// A thread of the bench panicked.
    #[error("{0} thread panicked")]
    Panicked(&'static str),
    /// The load thread stopped before its first frame.
    #[error("the load thread ended before its first frame")]
    LoadEnded,
    /// Allocation counts were asked for without the counting allocator.
    #[error(
        "neat_alloc_counter::CountingAlloc is not the global allocator: allocations would count 0"
    )]
    NoAllocationCounter,
}

// ---- the report: one JSON object, its keys the fields' names ----------

#[derive(Serialize)]
pub(crate) struct Machine {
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
pub(crate) struct Granted {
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
pub(crate) struct ControlSteps {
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
    /// [`ControlLoop`]`::control_cpu_interrupts`).
    control_cpu_interrupts: BTreeMap<String, u64>,
    /// The `RETIMED_STEPS` steps with the slowest fastest run, each run
    /// `RETIMES` more times after the loop from its saved state and input,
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
pub(crate) struct RetimedStep {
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

/// The perception load: its core and frame times.
#[derive(Serialize)]
pub struct LoadReport {
    kind: LoadKind,
    cpu: Option<usize>,
    frames: usize,
    frame_ms: Stats,
}

#[derive(Serialize)]
pub(crate) struct ControlLoop {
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
pub(crate) struct Baseline {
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

/// Everything one `neat-rt bench` run measured (its JSON object).
#[derive(Serialize)]
pub struct Report {
    frames: usize,
    threads: usize,
    /// `whole` (encoder.onnx) or `split` (per-camera trunks on workers).
    encoder_mode: String,
    /// Worker threads of the split encoder (0 for `whole`).
    encoder_workers: usize,
    /// Precision of the model's encoder trunks (`fp32`, `int8`), from its manifest.
    precision: String,
    cpu: String,
    model: String,
    machine: Machine,
    /// The matrix-product kernels tract chose in each plan of the model.
    kernels: Vec<neat_perception::KernelUse>,
    /// The model's `tuning.json`: applied, absent or ignored (with the
    /// reason), and the trunk forms the encoder runs.
    tuning: neat_perception::TuningReport,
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

impl Report {
    /// Title of the wake-up latency plot (`None` without a control loop).
    pub fn wakeup_title(&self) -> Option<String> {
        self.control_loop.as_ref().map(|cl| {
            format!(
                "control wake-up latency: {} periods of {} us, load {:?}, max {:.1} us",
                cl.periods, cl.period_us, cl.load.kind, cl.wakeup_us.max
            )
        })
    }
}

#[cfg(test)]
#[global_allocator]
static ALLOC: neat_alloc_counter::CountingAlloc = neat_alloc_counter::CountingAlloc;

#[cfg(test)]
mod tests;
