//! `neat-rt tune --model DIR`: measures which conv form of each split-encoder
//! trunk stage, whether the encoder runs split or as one graph at each
//! thread count (and which perception thread count) is fastest on this
//! machine and writes the choice to `DIR/tuning.json` (atomically), keyed by
//! the CPU signature, the tract release and the model's manifest hash.
//! `run`, `demo` and `bench` then build perception from those forms; a file
//! for another machine, tract or model is ignored there with a warning. The
//! measurement is `neat_perception::tune`; this parses, calls and prints.

use anyhow::Context;
use neat_perception::tune::{measure, TuneOptions};
use std::path::PathBuf;

/// Arguments of `neat-rt tune`.
#[derive(clap::Args)]
pub struct Args {
    /// Model directory (written by `neat-rt export`, ideally with `--trunk-forms all`).
    #[arg(long)]
    pub model: PathBuf,
    /// Timed runs per trunk candidate, and timed frames per thread count.
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u64).range(1..=10_000))]
    pub frames: u64,
    /// Thread counts tried for whole frames, 1..=N (default: the logical CPUs, at most 4).
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..=64))]
    pub max_threads: Option<u64>,
    /// Print the tuning file's JSON instead of a summary.
    #[arg(long)]
    pub json: bool,
}

/// Runs `neat-rt tune`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
    let opts = TuneOptions {
        runs: usize::try_from(args.frames)?,
        max_threads: args.max_threads.map_or(Ok(cpus.min(4)), usize::try_from)?,
    };
    let tuning = measure(&args.model, opts, &mut |line| {
        eprintln!("neat-rt tune: {line}")
    })
    .with_context(|| format!("tuning the model {}", args.model.display()))?;
    let path = tuning
        .save(&args.model)
        .with_context(|| format!("writing the tuning of {}", args.model.display()))?;
    if args.json {
        println!("{}", serde_json::to_string(&tuning)?);
        return Ok(());
    }
    println!("cpu          {}", tuning.cpu.describe());
    println!("tract        {}", tuning.tract_version);
    for (stage, cands) in [
        ("head", &tuning.head_candidates),
        ("tail", &tuning.tail_candidates),
    ] {
        for c in cands.iter() {
            println!(
                "{stage} {:<9} min {:8.1}  median {:8.1}  max {:8.1} ms  ({} runs)",
                c.form, c.timing.min_ms, c.timing.median_ms, c.timing.max_ms, c.timing.runs
            );
        }
    }
    let ms = |t: &neat_perception::tuning::Timing| {
        format!(
            "min {:.1} / median {:.1} / max {:.1} ms",
            t.min_ms, t.median_ms, t.max_ms
        )
    };
    for f in &tuning.frames {
        println!(
            "frame, {} thread(s): tuned {}; export's own forms {}; encoder as one graph {} (runs: {})",
            f.threads,
            ms(&f.tuned),
            ms(&f.default),
            ms(&f.whole),
            if f.whole_is_faster() { "whole" } else { "split" }
        );
    }
    println!(
        "chosen       head {}, tail {}, fastest at {} thread(s)",
        tuning.head_form, tuning.tail_form, tuning.threads
    );
    println!("written      {}", path.display());
    Ok(())
}
