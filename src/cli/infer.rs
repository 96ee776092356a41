//! `neat-rt infer` (being built under issue 3).

/// Arguments of `neat-rt infer`.
#[derive(clap::Args)]
pub struct Args {}

/// Runs `neat-rt infer`.
pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("`neat-rt infer` is not available in this build yet (issue 3)")
}
