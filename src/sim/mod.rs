//! sim (being built).

/// Arguments of `minenav sim`.
#[derive(clap::Args, Debug)]
pub struct SimArgs {}

/// Runs `minenav sim`.
pub fn run(_args: &SimArgs) -> anyhow::Result<()> {
    anyhow::bail!("minenav sim is being built")
}
