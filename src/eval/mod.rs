//! eval (being built).

/// Arguments of `minenav eval`.
#[derive(clap::Args, Debug)]
pub struct EvalArgs {}

/// Runs `minenav eval`.
pub fn run(_args: &EvalArgs) -> anyhow::Result<()> {
    anyhow::bail!("minenav eval is being built")
}
