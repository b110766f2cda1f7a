//! Times whole `minenav sim` runs (the target: `roadway-500m` in under 2 minutes here).
//! One run is a minute, so this is a plain timer, not a criterion loop:
//!
//!   cargo bench --bench sim_run                 # roadway-500m
//!   cargo bench --bench sim_run -- short-corridor parallel-roadways
//!
//! Prints wall time, rays cast per second (all cores), points, and the log size; the output
//! directory is removed afterwards unless MINENAV_SIM_KEEP is set.

use minenav::sim::{Scenario, SimOptions, simulate};
use std::time::Instant;

fn main() -> anyhow::Result<()> {
    let names: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with("--"))
        .collect();
    let names = if names.is_empty() {
        vec!["roadway-500m".to_string()]
    } else {
        names
    };
    for name in names {
        let scenario = Scenario::load(&name)?;
        let rays_per_s_of_sim: f64 = scenario
            .spec
            .sensors
            .lidars
            .iter()
            .map(|l| {
                let (per_col, cols) = l.points_per_column_and_columns();
                if l.model.is_spinning() {
                    (per_col * cols) as f64 * l.rate_hz
                } else {
                    cols as f64 * l.rate_hz
                }
            })
            .sum();
        let dir = std::env::temp_dir().join(format!("minenav-bench-{name}-{}", std::process::id()));
        let started = Instant::now();
        let out = simulate(
            &scenario,
            &dir,
            &SimOptions {
                no_lidar: false,
                progress: false,
            },
        )?;
        let wall = started.elapsed().as_secs_f64();
        let size = std::fs::metadata(dir.join("sensors.mcap"))?.len();
        let rays = rays_per_s_of_sim * out.duration_s;
        let c = &out.counts;
        println!(
            "{name}: {:.0} s simulated in {wall:.1} s wall ({:.1}x real time); {} scans, {:.1} M rays ({:.2} M rays/s wall, all cores), {:.1} M points; sensors.mcap {:.2} GB ({:.1} MB per simulated s); {} IMU, {} wheel, {} UWB, {} GNSS",
            out.duration_s,
            out.duration_s / wall,
            c.lidar_scans,
            rays / 1e6,
            rays / wall / 1e6,
            c.lidar_points as f64 / 1e6,
            size as f64 / 1e9,
            size as f64 / 1e6 / out.duration_s,
            c.imu,
            c.wheel,
            c.beacon,
            c.gnss
        );
        if std::env::var_os("MINENAV_SIM_KEEP").is_none() {
            let _ = std::fs::remove_dir_all(&dir);
        } else {
            println!("  kept in {}", dir.display());
        }
    }
    Ok(())
}
