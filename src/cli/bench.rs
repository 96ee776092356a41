//! `neat-rt bench`: worst-case timing harness: frame stages, control steps,
//! control-loop jitter (the harness is the `neat-bench` crate; this parses
//! the options, runs it and prints its report).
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

use anyhow::Context;
use neat_bench::BenchError;
use std::path::PathBuf;

/// Arguments of `neat-rt bench`: what the harness measures, and how its
/// report is shown.
#[derive(clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub bench: neat_bench::Config,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Only run the perception load for this many seconds and report its frames.
    #[arg(long)]
    pub load_seconds: Option<f64>,
    /// Write the wake-up latency histogram here (PNG).
    #[arg(long)]
    pub png: Option<PathBuf>,
}

/// A perception error keeps its own type, so that its exit code is the model's.
fn bench_error(e: BenchError) -> anyhow::Error {
    match e {
        BenchError::Perception(p) => p.into(),
        other => other.into(),
    }
}

/// Runs `neat-rt bench`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let cfg = &args.bench;
    if let Some(secs) = args.load_seconds {
        cfg.check().map_err(bench_error)?;
        let load_for = crate::cli::args::duration_s("--load-seconds", secs)?;
        let report = neat_bench::load_only(cfg, load_for, |cpu| {
            // Scripts wait for this line before timing anything against the load.
            let secs = load_for.as_secs_f64();
            eprintln!("neat-rt bench: load running on cpu {cpu} for {secs} s");
        })
        .map_err(bench_error)?;
        println!("{}", serde_json::to_string(&report)?);
        return Ok(());
    }
    let out = neat_bench::run(cfg).map_err(bench_error)?;
    if let (Some(png), Some(title)) = (&args.png, out.report.wakeup_title()) {
        crate::plot::histogram_png(
            &crate::plot::Histogram {
                title: &title,
                x_desc: "wake-up latency (us)",
                y_desc: "periods (log)",
                bins: 100,
                log_counts: true,
            },
            &out.wakeup_us,
            png,
        )
        .with_context(|| format!("--png {}", png.display()))?;
    }
    if args.json {
        println!("{}", serde_json::to_string(&out.report)?);
    } else {
        print!("{}", neat_bench::table(&out.report));
    }
    Ok(())
}
