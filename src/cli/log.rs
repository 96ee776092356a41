//! `neat-rt log decode FILE`: prints a binary real-time log as text.
//! `neat-rt log export --format mcap|csv|json`: a run's telemetry and log for
//! Foxglove (MCAP), PlotJuggler (CSV) or scripts (JSON Lines).

use crate::logexport;
use std::path::PathBuf;

/// Output format of `neat-rt log export`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Format {
    /// MCAP with JSON-schema channels (Foxglove, `mcap` tools).
    Mcap,
    /// CSV, one row per tick (and `<out>.events.csv` for log events).
    Csv,
    /// JSON Lines, one message per line with its topic.
    Json,
}

/// Subcommands of `neat-rt log`.
#[derive(clap::Subcommand)]
pub enum Args {
    /// Decode a binary log written by `neat-rt run` (`[logging] log = ...`).
    Decode {
        /// The log file (or the configured path linking to the newest).
        file: PathBuf,
    },
    /// Export a run's telemetry, log and CAN log: topics /neat/telemetry,
    /// /neat/actuation, /neat/perception, /neat/state, /neat/events, /neat/can.
    Export {
        /// Output format.
        #[arg(long, value_enum)]
        format: Format,
        /// Telemetry file (`[logging] telemetry`); every file of its run is read.
        #[arg(long)]
        telemetry: Option<PathBuf>,
        /// Log file (`[logging] log`); every file of its run is read.
        #[arg(long)]
        log: Option<PathBuf>,
        /// CAN log (`logging.can`, candump format); every file of its run is read.
        #[arg(long)]
        can: Option<PathBuf>,
        /// Output file.
        #[arg(long)]
        out: PathBuf,
    },
}

fn warn_damage(warnings: &[String]) {
    for w in warnings {
        eprintln!("warning: {w}");
    }
}

/// Runs `neat-rt log`.
pub fn run(args: Args) -> anyhow::Result<()> {
    match args {
        Args::Decode { file } => {
            let log = neat_runtime::rtlog::open_file(&file)?;
            let warnings: Vec<String> = log
                .damage
                .iter()
                .map(|d| format!("log {}: {d}", file.display()))
                .collect();
            use std::io::Write;
            let mut out = std::io::BufWriter::new(std::io::stdout().lock());
            for e in &log.events {
                writeln!(out, "{}", e.text)?;
            }
            out.flush()?;
            warn_damage(&warnings);
            Ok(())
        }
        Args::Export {
            format,
            telemetry,
            log,
            can,
            out,
        } => {
            if telemetry.is_none() && log.is_none() && can.is_none() {
                anyhow::bail!(
                    "log export needs --telemetry FILE, --log FILE, --can FILE or several"
                );
            }
            let mut rec = logexport::Recording::default();
            if let Some(t) = &telemetry {
                logexport::load_telemetry(t, &mut rec)?;
            }
            if let Some(l) = &log {
                logexport::load_log(l, &mut rec)?;
            }
            if let Some(c) = &can {
                logexport::load_can(c, &mut rec)?;
            }
            warn_damage(&rec.warnings);
            match format {
                Format::Mcap => {
                    let n = logexport::write_mcap(&rec, &out)?;
                    println!("wrote {} ({n} messages)", out.display());
                }
                Format::Json => {
                    let n = logexport::write_json(&rec, &out)?;
                    println!("wrote {} ({n} messages)", out.display());
                }
                Format::Csv => {
                    for f in logexport::write_csv(&rec, &out)? {
                        println!("wrote {}", f.display());
                    }
                }
            }
            println!(
                "{} ticks, {} log events, {} CAN frames from {} files",
                rec.ticks.len(),
                rec.events.len(),
                rec.can.len(),
                rec.files.len()
            );
            Ok(())
        }
    }
}
