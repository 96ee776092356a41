//! `neat-rt export` (being built under issue 2).

/// Arguments of `neat-rt export`.
#[derive(clap::Args)]
pub struct Args {}

/// Runs `neat-rt export`.
pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("`neat-rt export` is not available in this build yet (issue 2)")
}
