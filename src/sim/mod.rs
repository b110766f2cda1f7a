//! The mine-roadway simulator behind `minenav sim SCENARIO -o DIR` (issue 2).

pub mod beacons;
pub mod gnss;
pub mod imu;
pub mod lidar;
pub mod locate;
pub mod motion;
pub mod output;
pub mod quadrature;
pub mod reality;
pub mod route;
pub mod scans;
pub mod scenario;
pub mod speed;
pub mod wheels;
pub mod world;

pub use motion::{KinematicState, Motion};
pub use output::{SimOptions, SimOutput, simulate};
pub use scenario::Scenario;

/// Arguments of `minenav sim`.
#[derive(clap::Args, Debug)]
pub struct SimArgs {
    /// A scenario file, or a built-in scenario: roadway-500m, parallel-roadways,
    /// short-corridor, stationary.
    pub scenario: String,
    /// Output directory (created): sensors.mcap, truth.tum, config.toml, truth.json.
    #[arg(short = 'o', long = "out")]
    pub out: std::path::PathBuf,
    /// Do not simulate the LiDARs (IMU, wheels, UWB, GNSS and truth only).
    #[arg(long)]
    pub no_lidar: bool,
    /// No progress bar.
    #[arg(long, short = 'q')]
    pub quiet: bool,
}

/// Runs `minenav sim`.
pub fn run(args: &SimArgs) -> anyhow::Result<()> {
    let scenario = Scenario::load(&args.scenario)?;
    let started = std::time::Instant::now();
    let out = simulate(
        &scenario,
        &args.out,
        &SimOptions {
            no_lidar: args.no_lidar,
            progress: !args.quiet,
        },
    )?;
    let c = &out.counts;
    tracing::info!(
        "simulated {:.1} s of {} in {:.1} s: {} IMU, {} wheel, {} UWB, {} GNSS, {} LiDAR scans ({} points) -> {}",
        out.duration_s,
        scenario.source_name,
        started.elapsed().as_secs_f64(),
        c.imu,
        c.wheel,
        c.beacon,
        c.gnss,
        c.lidar_scans,
        c.lidar_points,
        out.dir.display()
    );
    Ok(())
}
