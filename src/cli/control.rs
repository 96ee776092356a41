//! `neat-rt control` (being built under issue 4).

/// Arguments of `neat-rt control`.
#[derive(clap::Args)]
pub struct Args {}

/// Runs `neat-rt control`.
pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("`neat-rt control` is not available in this build yet (issue 4)")
}
