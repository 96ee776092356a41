//! `neat-rt plant` (being built under issue 7).

/// Arguments of `neat-rt plant`.
#[derive(clap::Args)]
pub struct Args {}

/// Runs `neat-rt plant`.
pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("`neat-rt plant` is not available in this build yet (issue 7)")
}
