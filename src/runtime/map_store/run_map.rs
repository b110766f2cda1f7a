//! `minenav map info|export` on a daemon's state directory: the saved inputs run through the
//! backend (its final graph), the keyframes' clouds placed under its poses — the same map a
//! replay of the drive writes (`map_files::RunMap`). Reads only: a running daemon's map may be
//! looked at.

use super::MapStore;
use crate::backend::{BackendInput, CorrectionTrack};
use crate::config::Config;
use crate::map::{KeyframeCloud, MapTarget, TargetSource};
use crate::map_files::{MapInputs, RunMap};
use anyhow::{Context, Result, ensure};
use std::path::{Path, PathBuf};

/// The map directory of `dir`: `dir/map` (a state directory) or `dir` itself.
pub fn map_dir(dir: &Path) -> Option<PathBuf> {
    [dir.join("map"), dir.to_path_buf()]
        .into_iter()
        .find(|d| d.join("index.json").is_file())
}

/// The map saved in the state directory `dir`, under the backend of `cfg`.
pub fn load(dir: &Path, cfg: &Config) -> Result<RunMap> {
    let map = map_dir(dir)
        .with_context(|| format!("{}: no saved map (map/index.json) in it", dir.display()))?;
    let o = &cfg.origin;
    let (inputs, rec) = MapStore::read(&map, [o.latitude_deg, o.longitude_deg, o.height_m])?;
    if rec.torn_bytes > 0 {
        eprintln!(
            "map: {}: {} bytes after its last good record (being written, or cut) left out",
            map.display(),
            rec.torn_bytes
        );
    }
    let mut backend = crate::runtime::backend::backend_of(cfg)?;
    for i in &inputs {
        backend.handle(i);
    }
    backend.finish();
    let corrections = CorrectionTrack::new(&backend.keyframe_poses());
    let (mut clouds, mut poses) = (Vec::new(), Vec::new());
    for i in &inputs {
        if let BackendInput::Keyframe(k) = i {
            clouds.push(KeyframeCloud::new(k.t, &k.points, &k.intensities).0);
            poses.push(corrections.at(k.t) * k.t_odom_body);
        }
    }
    ensure!(
        !clouds.is_empty(),
        "{}: the saved map has no keyframe",
        map.display()
    );
    let targets = backend
        .target_reports()
        .into_iter()
        .filter_map(|t| match (t.surveyed_g, t.estimated_g) {
            (Some(p), _) => Some((t.id, p, TargetSource::Surveyed)),
            (None, Some(p)) => Some((t.id, p, TargetSource::Estimated)),
            _ => None,
        })
        .map(|(id, p_g, source)| MapTarget { id, p_g, source })
        .collect();
    Ok(RunMap {
        inputs: MapInputs {
            origin: cfg.origin_geodetic(),
            voxel_m: cfg.map.voxel_m,
            targets,
            keyframe_times: clouds.iter().map(|c| c.t).collect(),
        },
        trajectory: clouds
            .iter()
            .map(|c| c.t)
            .zip(poses.iter().copied())
            .collect(),
        clouds,
        poses,
    })
}
