//! What `minenav map info` reports: extent, points, keyframes, targets, length driven, time span.

use super::{Extent, GlobalMap, MapTarget};
use crate::sensors::TimeNs;
use nalgebra::Isometry3;
use serde::Serialize;

#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct MapSummary {
    pub points: usize,
    pub keyframes: usize,
    pub voxel_m: f64,
    /// Extent of the map points in G (ENU at the origin), m; null when the map is empty.
    pub extent_min_m: Option<[f64; 3]>,
    pub extent_max_m: Option<[f64; 3]>,
    pub targets_surveyed: usize,
    pub targets_estimated: usize,
    /// Along the trajectory, m.
    pub length_driven_m: f64,
    /// First and last time of the trajectory, s since the epoch.
    pub time_span_s: Option<[f64; 2]>,
    pub duration_s: f64,
}

impl MapSummary {
    pub fn new(
        map: &GlobalMap,
        trajectory: &[(TimeNs, Isometry3<f64>)],
        targets: &[MapTarget],
    ) -> Self {
        let e: Extent = map.extent();
        let length = trajectory
            .windows(2)
            .map(|w| (w[1].1.translation.vector - w[0].1.translation.vector).norm())
            .sum();
        let span = match (trajectory.first(), trajectory.last()) {
            (Some(a), Some(b)) => Some([a.0 as f64 * 1e-9, b.0 as f64 * 1e-9]),
            _ => None,
        };
        let surveyed = targets
            .iter()
            .filter(|t| t.source == super::TargetSource::Surveyed)
            .count();
        Self {
            points: map.points().len(),
            keyframes: map.keyframes().len(),
            voxel_m: map.voxel_m(),
            extent_min_m: (!e.is_empty()).then(|| e.min.into()),
            extent_max_m: (!e.is_empty()).then(|| e.max.into()),
            targets_surveyed: surveyed,
            targets_estimated: targets.len() - surveyed,
            length_driven_m: length,
            duration_s: span.map_or(0.0, |s| s[1] - s[0]),
            time_span_s: span,
        }
    }
}
