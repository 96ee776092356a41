//! `neat-rt run --config neat.toml`: the real-time runtime on a vehicle bus.
//!
//! Loads and validates the config, the model (or scripted perception), opens
//! the CAN interface, then runs the task set (control, CAN I/O, perception,
//! logger) until a shutdown signal (SIGINT, SIGTERM, SIGHUP, SIGQUIT) or
//! `--ticks`; it then sends safe-stop frames for at least 3 periods and
//! exits 0, or 6 when the vehicle was in a safe stop for a fault ([`crate::exit`]).
//! A dying task ends the run the same way, with exit 7. Prints a summary
//! with the control loop's wake-up latency (min/p50/p99/p99.9/max).
//!
//! HIL fault injection: with `NEAT_RT_INJECT_PANIC=task[@tick]` in the
//! environment (task `control`, `can_io`, `perception` or `logger`) that task
//! panics at control tick `tick`, or on SIGUSR1 (`neat_runtime::PanicInjection`);
//! unset, nothing is armed.

use crate::exit;
use neat_runtime::config::RuntimeConfig;
use neat_runtime::PanicInjection;
use std::path::PathBuf;

mod summary;
pub use summary::*;

/// Arguments of `neat-rt run`.
#[derive(clap::Args)]
pub struct Args {
    /// Runtime configuration (TOML).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Stop after this many control ticks (then safe stop and exit).
    #[arg(long)]
    pub ticks: Option<u64>,
    /// Print the configuration in force as TOML and exit: the `--config`
    /// file's values (validated), or every built-in default.
    #[arg(long)]
    pub print_config: bool,
}

/// Runs `neat-rt run`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let cfg = match &args.config {
        Some(p) => RuntimeConfig::from_file(p)?,
        None if args.print_config => RuntimeConfig::default(),
        None => {
            return Err(exit::coded(
                exit::USAGE,
                "`--config FILE` is required (see `neat-rt run --print-config`)",
            ))
        }
    };
    if args.print_config {
        print!("{}", cfg.to_toml());
        return Ok(());
    }
    let inject_panic = PanicInjection::from_env().map_err(anyhow::Error::msg)?;
    let summary = neat_runtime::startup::run_from_config(&cfg, args.ticks, inject_panic)?;
    print_summary(&summary, cfg.control_params().period_ns);
    if let Some(faults) = summary.control.ended_in_fault {
        return Err(exit::coded(
            exit::FAULT_STOP,
            format!("the run ended in a safe stop for a fault ({faults})"),
        ));
    }
    Ok(())
}
