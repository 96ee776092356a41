//! `neat-rt`: the NEAT driving network on vehicle compute.
//!
//! One binary, one subcommand per job; each subcommand lives in `src/cli/`.

mod cli;
mod exit;
mod logexport;
mod plot;
mod views;

use clap::{Parser, Subcommand};
use std::process::ExitCode;

/// The bench's allocation counts (its control thread counts, nothing else
/// does); memory comes from the system allocator.
#[global_allocator]
static ALLOC: neat_alloc_counter::CountingAlloc = neat_alloc_counter::CountingAlloc;

/// NEAT on vehicle compute: export, inference, control, CAN, runtime, HIL, benchmarks.
#[derive(Parser)]
#[command(name = "neat-rt", version, about, after_help = exit::HELP)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Export NEAT to ONNX (encoder.onnx, field.onnx, manifest.json).
    Export(cli::export::Args),
    /// Run one frame (or a recorded drive) through the model and print the result.
    Infer(cli::infer::Args),
    /// Draw the BEV semantic map, offset flow and attention maps as PNGs.
    Bev(cli::bev::Args),
    /// Run the control law over a JSONL file of steps.
    Control(cli::control::Args),
    /// Send, decode or monitor CAN frames by DBC message name.
    #[command(subcommand)]
    Can(cli::can::Args),
    /// Run the real-time runtime.
    Run(cli::run::Args),
    /// The main job: runtime against the simulated vehicle on an embedded default.
    Demo(cli::demo::Args),
    /// Run the vehicle plant model on a CAN interface (HIL benches).
    Plant(cli::plant::Args),
    /// V4L2 cameras: list devices, snap a synchronised frame set, monitor rates.
    #[command(subcommand)]
    Cameras(cli::cameras::Args),
    /// Worst-case timing harness.
    Bench(cli::bench::Args),
    /// Measure the fastest trunk conv forms and encoder layout on this machine (writes tuning.json).
    Tune(cli::tune::Args),
    /// Decode binary real-time logs, or export a run as MCAP, CSV or JSON.
    #[command(subcommand)]
    Log(cli::log::Args),
    /// Draw PNG plots from a telemetry file.
    Report(cli::report::Args),
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .init();
    // Usage errors exit with clap's code 2 here, `--help` with 0.
    let result = match Cli::parse().command {
        Command::Export(a) => cli::export::run(a),
        Command::Infer(a) => cli::infer::run(a),
        Command::Bev(a) => cli::bev::run(a),
        Command::Control(a) => cli::control::run(a),
        Command::Can(a) => cli::can::run(a),
        Command::Run(a) => cli::run::run(a),
        Command::Demo(a) => cli::demo::run(a),
        Command::Plant(a) => cli::plant::run(a),
        Command::Cameras(a) => cli::cameras::run(a),
        Command::Bench(a) => cli::bench::run(a),
        Command::Tune(a) => cli::tune::run(a),
        Command::Log(a) => cli::log::run(a),
        Command::Report(a) => cli::report::run(a),
    };
    match result {
        Ok(()) => ExitCode::from(exit::OK),
        Err(e) => {
            eprintln!("error: {}", exit::message_of(&e));
            ExitCode::from(exit::code_of(&e))
        }
    }
}
