//! Time to rebuild a run's global map after a loop closure, and the map's heap:
//! `cargo run --release --example map_rebuild -- OUT` on a `minenav replay` output directory.
//!
//! The "loop closure" spreads a correction over the keyframes as a pose-graph optimiser does
//! at the end of a loop: keyframe k of n is moved by (k/n) × (0.5 m, −0.3 m, 0.05 m) and turned
//! by (k/n) × 0.2° about the vertical — every keyframe moves, so the whole merge is redone.

use minenav::map::GlobalMap;
use minenav::map_files::MapInputs;
use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use std::time::Instant;

fn main() -> anyhow::Result<()> {
    let run = std::env::args()
        .nth(1)
        .ok_or_else(|| anyhow::anyhow!("usage: map_rebuild OUT (a minenav replay directory)"))?;
    let clock = Instant::now();
    let r = MapInputs::load(std::path::Path::new(&run))?;
    let (inputs, clouds, poses) = (r.inputs, r.clouds, r.poses);
    let load_s = clock.elapsed().as_secs_f64();
    let points_in: usize = clouds.iter().map(|c| c.len()).sum();
    let clock = Instant::now();
    let mut map = GlobalMap::build(clouds, &poses, inputs.voxel_m)?;
    let build_s = clock.elapsed().as_secs_f64();
    let n = poses.len().max(1) as f64;
    let closed: Vec<Isometry3<f64>> = poses
        .iter()
        .enumerate()
        .map(|(k, p)| {
            let f = k as f64 / n;
            Isometry3::from_parts(
                Translation3::new(0.5 * f, -0.3 * f, 0.05 * f),
                UnitQuaternion::from_euler_angles(0.0, 0.0, (0.2 * f).to_radians()),
            ) * p
        })
        .collect();
    let mut times = Vec::new();
    for _ in 0..3 {
        let clock = Instant::now();
        map.rebuild(&closed)?;
        times.push(clock.elapsed().as_secs_f64());
        map.rebuild(&poses)?;
    }
    times.sort_by(f64::total_cmp);
    println!(
        "{}",
        serde_json::json!({
            "keyframes": poses.len(),
            "keyframe_points": points_in,
            "map_points": map.points().len(),
            "voxel_m": map.voxel_m(),
            "load_s": load_s,
            "build_s": build_s,
            "rebuild_s_median_of_3": times[1],
            "map_heap_mb": map.heap_bytes() as f64 / 1e6,
        })
    );
    Ok(())
}
