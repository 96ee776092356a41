//! `neat-rt bench` (being built under issue 8).

/// Arguments of `neat-rt bench`.
#[derive(clap::Args)]
pub struct Args {}

/// Runs `neat-rt bench`.
pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("`neat-rt bench` is not available in this build yet (issue 8)")
}
