//! `[lidar_odometry]`: the LiDAR frontend's parameters, named as FAST-LIO users know them where a
//! FAST-LIO name exists (`blind`, `filter_size_surf`, `filter_size_map`, `max_iteration` is
//! `[filter]`'s), all in SI units.

use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OdometryConfig {
    /// Points closer than this to their LiDAR are dropped (the housing, dust at the window), m.
    pub blind_m: f64,
    /// Points farther than this from their LiDAR are dropped, m.
    pub max_range_m: f64,
    /// Points inside this box in I (min corner, max corner) are the vehicle itself and dropped;
    /// an empty box (min = max) drops nothing, m.
    pub body_box_min_m: [f64; 3],
    pub body_box_max_m: [f64; 3],
    /// Voxel size of the sweep's downsampling: one point per voxel, m.
    pub filter_size_surf: f64,
    /// Voxel size of the local map, m.
    pub filter_size_map: f64,
    /// Points per map voxel at most (≤ 20).
    pub map_points_per_voxel: usize,
    /// A point closer than this to a point of its map voxel is not inserted, m.
    pub map_min_point_distance_m: f64,
    /// Map voxels farther than this from the vehicle are evicted (memory stays bounded), m.
    pub map_radius_m: f64,
    /// Neighbours a plane is fitted to (FAST-LIO: 5).
    pub plane_neighbours: usize,
    /// The farthest neighbour may be at most this far from the point, m.
    pub max_neighbour_distance_m: f64,
    /// Every neighbour must lie within this distance of the fitted plane, m.
    pub plane_threshold_m: f64,
    /// 1σ of a point-to-plane residual, m (FAST-LIO's `laser_point_cov` = σ²: 0.001 m²).
    pub point_noise_m: f64,
    /// A direction is weak when the LiDAR's information along it, per point (normalised: 1 for
    /// every normal along it), is below this; the LiDAR then does not move the state along it.
    pub degeneracy_threshold: f64,
    /// Threads for the point-to-plane search: 1 = on the estimator thread (deterministic either
    /// way), 0 = all cores.
    pub threads: usize,
    /// A keyframe (for the backend) every this much travel, m …
    pub keyframe_distance_m: f64,
    /// … or this much rotation, degrees.
    pub keyframe_angle_deg: f64,
    /// Without an accepted scan for this long the pose is flagged degraded, s.
    pub timeout_s: f64,
    /// The local map is built from the filter's own poses and renewed as the vehicle drives
    /// on, so it drifts from where it was started like any LiDAR odometry: a random walk of
    /// this many degrees of rotation per √m travelled …
    pub map_drift_deg_per_sqrt_m: f64,
    /// … and this many metres of translation per √m.
    pub map_drift_m_per_sqrt_m: f64,
    /// Huber's kernel on the point rows: a residual beyond this many `point_noise_m` is
    /// down-weighted (1.345: 95 % efficiency on Gaussian rows, Huber 1981); 0 = off.
    pub robust_kernel_k: f64,
    /// A sweep whose matched rows' mean squared residual at the prior exceeds this many
    /// `point_noise_m`² is refused (its rows do not fit the map as the noise model says).
    /// Huber's weights are not applied here: they would hide a sweep off everywhere.
    pub nis_gate_per_row: f64,
    /// A registration that moves the pose by more than this from the INS prior is refused,
    /// m and degrees (no INS + wheels drifts that far over `timeout_s`).
    pub max_correction_m: f64,
    pub max_correction_deg: f64,
    /// After this long of sweeps arriving but refused, the map is started again at the INS
    /// pose (the old one no longer fits), s.
    pub reseed_after_s: f64,
    /// A registered sweep's point that found no plane of the map goes in only when its map
    /// voxel has a point again this long after (dust and moving bodies do not), s; 0 = at
    /// once (FAST-LIO).
    pub confirm_s: f64,
}

impl Default for OdometryConfig {
    fn default() -> Self {
        Self {
            blind_m: 0.5,
            max_range_m: 80.0,
            body_box_min_m: [0.0; 3],
            body_box_max_m: [0.0; 3],
            filter_size_surf: 0.5,
            filter_size_map: 0.5,
            map_points_per_voxel: 10,
            map_min_point_distance_m: 0.1,
            map_radius_m: 100.0,
            plane_neighbours: 5,
            max_neighbour_distance_m: 1.0,
            plane_threshold_m: 0.1,
            point_noise_m: 0.0316,
            degeneracy_threshold: 0.01,
            threads: 1,
            keyframe_distance_m: 1.0,
            keyframe_angle_deg: 10.0,
            timeout_s: 1.0,
            map_drift_deg_per_sqrt_m: 0.001,
            map_drift_m_per_sqrt_m: 0.0001,
            robust_kernel_k: 1.345,
            nis_gate_per_row: 9.0,
            max_correction_m: 0.5,
            max_correction_deg: 2.0,
            reseed_after_s: 2.0,
            confirm_s: 1.0,
        }
    }
}

/// Most points a map voxel holds (the voxel's array size).
pub const MAX_POINTS_PER_VOXEL: usize = 20;
/// Most neighbours a plane is fitted to.
pub const MAX_PLANE_NEIGHBOURS: usize = 10;
