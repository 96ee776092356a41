//! `neat-rt log` (being built under issue 6).

/// Arguments of `neat-rt log`.
#[derive(clap::Args)]
pub struct Args {}

/// Runs `neat-rt log`.
pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("`neat-rt log` is not available in this build yet (issue 6)")
}
