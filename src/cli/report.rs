//! `neat-rt report` (being built under issue 6).

/// Arguments of `neat-rt report`.
#[derive(clap::Args)]
pub struct Args {}

/// Runs `neat-rt report`.
pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("`neat-rt report` is not available in this build yet (issue 6)")
}
