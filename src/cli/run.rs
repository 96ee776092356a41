//! `neat-rt run` (being built under issue 6).

/// Arguments of `neat-rt run`.
#[derive(clap::Args)]
pub struct Args {}

/// Runs `neat-rt run`.
pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("`neat-rt run` is not available in this build yet (issue 6)")
}
