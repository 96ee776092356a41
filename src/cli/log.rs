//! `neat-rt log decode FILE`: prints a binary real-time log as text.

use std::path::PathBuf;

/// Arguments of `neat-rt log`.
#[derive(clap::Args)]
pub struct Args {
    #[command(subcommand)]
    command: LogCommand,
}

#[derive(clap::Subcommand)]
enum LogCommand {
    /// Decode a binary log written by `neat-rt run` (`[logging] log = ...`).
    Decode {
        /// The log file.
        file: PathBuf,
    },
}

/// Runs `neat-rt log`.
pub fn run(args: Args) -> anyhow::Result<()> {
    match args.command {
        LogCommand::Decode { file } => {
            let events = neat_runtime::rtlog::decode_file(&file)?;
            use std::io::Write;
            let mut out = std::io::BufWriter::new(std::io::stdout().lock());
            for e in &events {
                writeln!(out, "{}", e.text)?;
            }
            out.flush()?;
            Ok(())
        }
    }
}
