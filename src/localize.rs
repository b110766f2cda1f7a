//! Localization on a saved map (`[mode] kind = "localize"`, issue 18): the map a mapping drive
//! saved — a daemon's state directory or a `minenav replay` output directory — is loaded once,
//! frozen into the frontend's voxel map, and tracked against without growing it. The backend
//! does not run (nothing is added to the map), so the published pose is the frontend's, in the
//! saved map's frame.
//!
//! The start is the alignment's (levelling and gyrocompassing for the attitude; the position
//! from a target sighting, `alignment.position_source = "target"`, or from the config). Whether
//! the map holds the vehicle is `MAP_LOCKED` ([`MapLock`] in `estimator::lidar`): a sweep locks
//! when it registers and the map explains at least `min_match_fraction` of its LiDAR returns; a sweep
//! the map explains less of (the roadway changed there) is not used — the filter goes on on the
//! INS and the wheels, and says so — and the next sweep that matches again locks again.
//! Targets seen while driving correct the pose, or relocalize it when they disagree with it
//! (`estimator::target_fix`).

use crate::config::Config;
use crate::map::GlobalMap;
use crate::map_files::MapInputs;
use crate::runtime::map_store::{restore, run_map};
use anyhow::{Context, Result, bail, ensure};
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// What the daemon does with its LiDAR map.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ModeKind {
    /// Build the map (the frontend's local map, the backend's graph and global map).
    #[default]
    Map,
    /// Track against a saved map, frozen.
    Localize,
}

/// `[mode]` of the config.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ModeConfig {
    pub kind: ModeKind,
    /// The saved map (localize): a daemon's state directory (holding `map/index.json`) or a
    /// `minenav replay` output directory (holding `map.json`). Default: the daemon's state
    /// directory (`daemon.state_file`'s, else `$STATE_DIRECTORY`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub map: Option<PathBuf>,
    /// A registered sweep is locked to the map when the map's planes explain at least this
    /// fraction of its LiDAR returns (`SweepPoint::returns`: the share of the scanner's view).
    pub min_match_fraction: f64,
    /// Without a locked sweep for this long the pose is no longer `MAP_LOCKED`, s.
    pub unlock_after_s: f64,
    /// 1σ of the saved map's own placement in G: translation, m, and rotation, degrees.
    pub map_sigma_m: f64,
    pub map_sigma_deg: f64,
    /// The saved map is loaded one point per voxel of this size, m.
    pub map_voxel_m: f64,
}

impl Default for ModeConfig {
    fn default() -> Self {
        Self {
            kind: ModeKind::Map,
            map: None,
            // Half: a sweep whose points mostly lie off the saved surfaces is looking at a
            // changed roadway (a new wall, a collapse, a parked machine filling the view), and
            // registering the rest of it is how a localizer locks onto the wrong place.
            min_match_fraction: 0.5,
            // The LiDAR's own timeout (`lidar_odometry.timeout_s`): ten sweeps at 10 Hz.
            unlock_after_s: 1.0,
            // A target survey by total station is good to millimetres; a map placed on the
            // targets by the backend to about its targets' sphere fit (1-2 cm).
            map_sigma_m: 0.02,
            map_sigma_deg: 0.02,
            // The registration scans every point of the seven voxels about each query, so its
            // time grows with the map's fill: the global map's 0.1 m grid fills the frontend's
            // voxels to their cap, more than a mapping frontend's own map holds, and its sweeps
            // cost more than mapping's. Coarser is faster until a plane's `plane_neighbours`
            // no longer lie within a third of `max_neighbour_distance_m`: spacing
            // (1 m / 3)·√(π / 5) = 0.26 m at the defaults; at 0.5 m the error grows. Measured:
            // `python3 benches/localize.py` (mapping and localizing sweep times side by side).
            map_voxel_m: 0.3,
        }
    }
}

impl ModeConfig {
    pub fn localizes(&self) -> bool {
        self.kind == ModeKind::Localize
    }

    /// Range problems: (key, message).
    pub fn problems(&self) -> Vec<(&'static str, String)> {
        let mut out = Vec::new();
        if !(self.min_match_fraction > 0.0 && self.min_match_fraction <= 1.0) {
            out.push(("min_match_fraction", "must be in (0, 1]".into()));
        }
        for (k, v) in [
            ("unlock_after_s", self.unlock_after_s),
            ("map_sigma_m", self.map_sigma_m),
            ("map_sigma_deg", self.map_sigma_deg),
            ("map_voxel_m", self.map_voxel_m),
        ] {
            if !(v.is_finite() && v > 0.0) {
                out.push((k, "must be a positive number".into()));
            }
        }
        out
    }
}

/// The directory the saved map is read from: `[mode] map`, else the daemon's state directory.
pub fn map_source(cfg: &Config) -> Result<PathBuf> {
    if let Some(m) = &cfg.mode.map {
        return Ok(m.clone());
    }
    match crate::runtime::state_file::path(cfg) {
        Some(state) => Ok(restore::dir_beside(&state)),
        None => bail!(
            "[mode] kind = \"localize\" needs the saved map: set [mode] map (a state directory \
             or a `minenav replay` output directory), or run under systemd's StateDirectory="
        ),
    }
}

/// The saved map's points in G, one per `[mode] map_voxel_m`, from `dir`: a state directory's map
/// (its inputs run through the config's backend) or a replay's output directory.
pub fn saved_map_points(dir: &Path, cfg: &Config) -> Result<Vec<Vector3<f64>>> {
    let run = if run_map::map_dir(dir).is_some() {
        run_map::load(dir, cfg)?
    } else {
        let r = MapInputs::load(dir)?;
        let (o, c) = (r.inputs.origin, cfg.origin_geodetic());
        ensure!(
            (o.lat - c.lat).abs() < 1e-9
                && (o.lon - c.lon).abs() < 1e-9
                && (o.h - c.h).abs() < 1e-3,
            "{}: the saved map is in the frame of another [origin] than the config's",
            dir.display()
        );
        r
    };
    let map = GlobalMap::build(run.clouds, &run.poses, cfg.mode.map_voxel_m)
        .with_context(|| format!("cannot build the saved map of {}", dir.display()))?;
    let points: Vec<Vector3<f64>> = map
        .points()
        .iter()
        .map(|q| Vector3::new(q.p[0] as f64, q.p[1] as f64, q.p[2] as f64))
        .collect();
    ensure!(
        !points.is_empty(),
        "{}: the saved map has no point",
        dir.display()
    );
    Ok(points)
}
