//! `neat-rt demo` (being built under issue 7).

/// Arguments of `neat-rt demo`.
#[derive(clap::Args)]
pub struct Args {}

/// Runs `neat-rt demo`.
pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("`neat-rt demo` is not available in this build yet (issue 7)")
}
