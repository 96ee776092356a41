//! `neat-rt can` (being built under issue 5).

/// Arguments of `neat-rt can`.
#[derive(clap::Args)]
pub struct Args {}

/// Runs `neat-rt can`.
pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("`neat-rt can` is not available in this build yet (issue 5)")
}
