//! The mine-roadway simulator behind `minenav sim SCENARIO -o DIR` (issue 2).

pub mod beacons;
pub mod gnss;
pub mod imu;
pub mod lidar;
pub mod locate;
pub mod motion;
pub mod quadrature;
pub mod route;
pub mod scenario;
pub mod speed;
pub mod wheels;
pub mod world;

/// Arguments of `minenav sim`.
#[derive(clap::Args, Debug)]
pub struct SimArgs {}

/// Runs `minenav sim`.
pub fn run(_args: &SimArgs) -> anyhow::Result<()> {
    anyhow::bail!("minenav sim is being built")
}
