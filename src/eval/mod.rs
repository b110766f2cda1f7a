//! Trajectory evaluation (`minenav eval TRUTH.tum EST.tum`) and the trajectory file formats.
//!
//! Files: `trajectory` (the type), `tum` / `kitti` (formats at the edge, FORMATS.md).

pub mod kitti;
pub mod trajectory;
pub mod tum;

pub use kitti::KittiWriter;
pub use trajectory::Trajectory;
pub use tum::{TumWriter, parse_tum, read_tum, write_tum};

/// Arguments of `minenav eval`.
#[derive(clap::Args, Debug)]
pub struct EvalArgs {}

/// Runs `minenav eval`.
pub fn run(_args: &EvalArgs) -> anyhow::Result<()> {
    anyhow::bail!("minenav eval is being built")
}
