//! `neat-rt bev` (being built under issue 3).

/// Arguments of `neat-rt bev`.
#[derive(clap::Args)]
pub struct Args {}

/// Runs `neat-rt bev`.
pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("`neat-rt bev` is not available in this build yet (issue 3)")
}
