//! The map's inputs, kept beside a run's output so the map can be rebuilt without the log:
//! `keyframes.ply` (every keyframe's points in I, with intensity and keyframe id),
//! `keyframe_poses.tum` (the pose each keyframe was placed under, line k = keyframe k) and
//! `map.json` (origin, voxel, targets). `trajectory.tum` is the replay's own.

use crate::earth::Geodetic;
use crate::eval::TumWriter;
use crate::map::{KeyframeCloud, MapTarget};
use crate::sensors::TimeNs;
use anyhow::{Context, Result, bail};
use nalgebra::Isometry3;
use serde::{Deserialize, Serialize};
use std::path::Path;

pub const MAP_JSON: &str = "map.json";
const KEYFRAMES_PLY: &str = "keyframes.ply";
const KEYFRAME_POSES: &str = "keyframe_poses.tum";
/// map.json's layout version.
const VERSION: u32 = 1;

/// `map.json`.
#[derive(Clone, Debug)]
pub struct MapInputs {
    pub origin: Geodetic,
    pub voxel_m: f64,
    pub targets: Vec<MapTarget>,
    pub keyframe_times: Vec<TimeNs>,
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct MapJson {
    version: u32,
    origin_latitude_deg: f64,
    origin_longitude_deg: f64,
    origin_height_m: f64,
    voxel_m: f64,
    keyframes: usize,
    targets: Vec<MapTarget>,
}

impl MapInputs {
    pub fn write(&self, out: &Path) -> Result<()> {
        let j = MapJson {
            version: VERSION,
            origin_latitude_deg: self.origin.lat_deg(),
            origin_longitude_deg: self.origin.lon_deg(),
            origin_height_m: self.origin.h,
            voxel_m: self.voxel_m,
            keyframes: self.keyframe_times.len(),
            targets: self.targets.clone(),
        };
        let path = out.join(MAP_JSON);
        std::fs::write(&path, serde_json::to_string_pretty(&j)? + "\n")
            .with_context(|| format!("cannot write {}", path.display()))
    }

    /// Reads a run's map inputs.
    pub fn load(run: &Path) -> Result<RunMap> {
        let path = run.join(MAP_JSON);
        let text = std::fs::read_to_string(&path).with_context(|| {
            format!(
                "cannot read {} (written by `minenav replay` with [map] formats set)",
                path.display()
            )
        })?;
        let j: MapJson = serde_json::from_str(&text)
            .with_context(|| format!("{} is not a minenav map.json", path.display()))?;
        if j.version != VERSION {
            bail!(
                "{}: version {} (this minenav reads {VERSION})",
                path.display(),
                j.version
            );
        }
        let poses = read_trajectory(&run.join(KEYFRAME_POSES))?;
        if poses.len() != j.keyframes {
            bail!(
                "{}: {} poses for the {} keyframes of {}",
                run.join(KEYFRAME_POSES).display(),
                poses.len(),
                j.keyframes,
                path.display()
            );
        }
        let times: Vec<TimeNs> = poses.iter().map(|p| p.0).collect();
        let clouds = super::ply::read_keyframes(&run.join(KEYFRAMES_PLY), &times)?;
        let trajectory = read_trajectory(&run.join("trajectory.tum"))?;
        Ok(RunMap {
            inputs: Self {
                origin: Geodetic::from_degrees(
                    j.origin_latitude_deg,
                    j.origin_longitude_deg,
                    j.origin_height_m,
                ),
                voxel_m: j.voxel_m,
                targets: j.targets,
                keyframe_times: times,
            },
            clouds,
            poses: poses.into_iter().map(|p| p.1).collect(),
            trajectory,
        })
    }
}

/// What a run kept of its map.
pub struct RunMap {
    pub inputs: MapInputs,
    /// Keyframe k's cloud, in I.
    pub clouds: Vec<KeyframeCloud>,
    /// Keyframe k's pose (T_G_I) the map was built under.
    pub poses: Vec<Isometry3<f64>>,
    /// The run's trajectory (`trajectory.tum`).
    pub trajectory: Vec<(TimeNs, Isometry3<f64>)>,
}

/// `keyframes.ply` and `keyframe_poses.tum` (the poses are written by the caller's order).
pub fn write_keyframes(out: &Path, keyframes: &[KeyframeCloud]) -> Result<()> {
    super::ply::write_keyframes(&out.join(KEYFRAMES_PLY), keyframes)
}

/// The poses the map is built under, one per keyframe.
pub fn write_keyframe_poses(
    out: &Path,
    keyframes: &[KeyframeCloud],
    poses: &[Isometry3<f64>],
) -> Result<()> {
    let mut w = TumWriter::create(out.join(KEYFRAME_POSES))?;
    for (k, p) in keyframes.iter().zip(poses) {
        w.write(k.t, p)?;
    }
    w.finish()?;
    Ok(())
}

/// A TUM file as (t, T_G_I) pairs.
pub fn read_trajectory(path: &Path) -> Result<Vec<(TimeNs, Isometry3<f64>)>> {
    let t = crate::eval::read_tum(path)?;
    Ok(t.iter().map(|(t, p)| (t, *p)).collect())
}
