//! The global map (no I/O): the keyframes' deskewed points placed under one pose per keyframe
//! in G and voxel-downsampled, each map point keeping its intensity, keyframe id and time.
//!
//! The per-keyframe clouds are kept (compactly, in I) so that when the poses change — a loop
//! closes and the backend moves every keyframe — only the merge is redone
//! (`GlobalMap::rebuild`), not the pipeline. The merge keeps, per voxel, the real point nearest
//! the voxel's centre (not a centroid): its intensity, keyframe and time stay those of one
//! measurement, and the result does not depend on the order keyframes come in.

pub mod config;
pub mod picture;
pub mod revisits;
pub mod summary;
pub mod update;

pub use config::{MapConfig, MapFormat};
pub use summary::MapSummary;

use crate::sensors::TimeNs;
use nalgebra::{Isometry3, Point3, Vector3};
use rustc_hash::FxHashMap;

/// Resolution of a keyframe's stored points: 1 cm, below an OS1's ±3 cm range precision
/// (Ouster OS1 datasheet), so that a point costs 6 bytes instead of 12.
pub const KEYFRAME_RESOLUTION_M: f64 = 0.01;
/// The farthest a stored point may lie from I (i16 at 1 cm): beyond any `max_range_m` a
/// LiDAR datasheet gives for these sensors (OS1: 200 m at most).
pub const KEYFRAME_MAX_OFFSET_M: f64 = i16::MAX as f64 * KEYFRAME_RESOLUTION_M;

/// One keyframe's deskewed points, in I at the keyframe's time.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct KeyframeCloud {
    /// The keyframe's time (the instant its points are deskewed to), ns since the epoch.
    pub t: TimeNs,
    /// Points in I, in units of `KEYFRAME_RESOLUTION_M`.
    points: Vec<[i16; 3]>,
    intensities: Vec<f32>,
}

impl KeyframeCloud {
    /// From the estimator's keyframe points (in I, m) and intensities. Returns the cloud and the
    /// number of points dropped because they lie farther than `KEYFRAME_MAX_OFFSET_M` on an
    /// axis (or are not finite).
    pub fn new(t: TimeNs, points: &[[f32; 3]], intensities: &[f32]) -> (Self, usize) {
        let inv = 1.0 / KEYFRAME_RESOLUTION_M;
        let mut cloud = Self {
            t,
            points: Vec::with_capacity(points.len()),
            intensities: Vec::with_capacity(points.len()),
        };
        let mut dropped = 0;
        for (k, p) in points.iter().enumerate() {
            let q = p.map(|v| (f64::from(v) * inv).round());
            if !q
                .iter()
                .all(|v| v.is_finite() && v.abs() <= f64::from(i16::MAX))
            {
                dropped += 1;
                continue;
            }
            cloud.points.push(q.map(|v| v as i16));
            cloud
                .intensities
                .push(intensities.get(k).copied().unwrap_or(0.0));
        }
        (cloud, dropped)
    }

    pub fn len(&self) -> usize {
        self.points.len()
    }

    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// The k-th point in I, m.
    pub fn point(&self, k: usize) -> Vector3<f64> {
        let q = self.points[k];
        Vector3::new(f64::from(q[0]), f64::from(q[1]), f64::from(q[2])) * KEYFRAME_RESOLUTION_M
    }

    pub fn intensity(&self, k: usize) -> f32 {
        self.intensities[k]
    }

    /// Keeps the points (in I, m) for which `keep` says so.
    pub fn retain(&mut self, mut keep: impl FnMut(Vector3<f64>) -> bool) {
        let kept: Vec<bool> = (0..self.len()).map(|k| keep(self.point(k))).collect();
        let mut flags = kept.iter();
        self.points.retain(|_| *flags.next().unwrap_or(&false));
        let mut flags = kept.iter();
        self.intensities.retain(|_| *flags.next().unwrap_or(&false));
    }

    /// Bytes of heap this cloud holds.
    pub fn heap_bytes(&self) -> usize {
        self.points.capacity() * 6 + self.intensities.capacity() * 4
    }
}

/// One point of the global map.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MapPoint {
    /// Position in G, m (f32: 1 mm or better within 16 km of the origin).
    pub p: [f32; 3],
    pub intensity: f32,
    /// Index of the keyframe the point was measured in (its time: `GlobalMap::time_of`).
    pub keyframe: u32,
}

/// Whether a target's position was surveyed (the config's `[[target]]`) or estimated by the
/// backend from the LiDAR.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TargetSource {
    Surveyed,
    Estimated,
}

/// A target on the map.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MapTarget {
    pub id: u32,
    /// Centre in G, m.
    pub p_g: [f64; 3],
    pub source: TargetSource,
}

/// Axis-aligned extent in G, m.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Extent {
    pub min: Vector3<f64>,
    pub max: Vector3<f64>,
}

impl Extent {
    pub fn empty() -> Self {
        Self {
            min: Vector3::repeat(f64::INFINITY),
            max: Vector3::repeat(f64::NEG_INFINITY),
        }
    }
    pub fn add(&mut self, p: &Vector3<f64>) {
        self.min = self.min.inf(p);
        self.max = self.max.sup(p);
    }
    pub fn is_empty(&self) -> bool {
        (0..3).any(|k| self.min[k] > self.max[k])
    }
}

/// Why a map cannot be built from what it was given.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum MapError {
    #[error("{poses} poses for {keyframes} keyframes: the map needs one pose per keyframe")]
    PoseCount { keyframes: usize, poses: usize },
    #[error("the pose of keyframe {0} is not finite")]
    BadPose(usize),
    #[error("map voxel size {0} m: must be a positive number of at least 1 cm")]
    BadVoxel(f64),
}

/// The global map: the kept keyframe clouds and their merge under the current poses.
#[derive(Clone, Debug)]
pub struct GlobalMap {
    keyframes: Vec<KeyframeCloud>,
    poses: Vec<Isometry3<f64>>,
    voxel_m: f64,
    points: Vec<MapPoint>,
}

impl GlobalMap {
    /// Places keyframe k's cloud under `poses[k]` (T_G_I of keyframe k: the best trajectory the
    /// run has) and merges them at `voxel_m`. The keyframe id is its index.
    pub fn build(
        keyframes: Vec<KeyframeCloud>,
        poses: &[Isometry3<f64>],
        voxel_m: f64,
    ) -> Result<Self, MapError> {
        if !(voxel_m.is_finite() && voxel_m >= 0.01) {
            return Err(MapError::BadVoxel(voxel_m));
        }
        let mut map = Self {
            keyframes,
            poses: Vec::new(),
            voxel_m,
            points: Vec::new(),
        };
        map.rebuild(poses)?;
        Ok(map)
    }

    /// New poses (a loop closed): the merge is redone on the kept clouds.
    pub fn rebuild(&mut self, poses: &[Isometry3<f64>]) -> Result<(), MapError> {
        if poses.len() != self.keyframes.len() {
            return Err(MapError::PoseCount {
                keyframes: self.keyframes.len(),
                poses: poses.len(),
            });
        }
        if let Some(k) = poses.iter().position(|p| {
            !(p.translation.vector.iter().all(|v| v.is_finite())
                && p.rotation.coords.iter().all(|v| v.is_finite()))
        }) {
            return Err(MapError::BadPose(k));
        }
        self.poses = poses.to_vec();
        self.merge();
        Ok(())
    }

    /// The same clouds and poses at another voxel size.
    pub fn with_voxel(mut self, voxel_m: f64) -> Result<Self, MapError> {
        if !(voxel_m.is_finite() && voxel_m >= 0.01) {
            return Err(MapError::BadVoxel(voxel_m));
        }
        self.voxel_m = voxel_m;
        self.merge();
        Ok(self)
    }

    fn merge(&mut self) {
        let inv = 1.0 / self.voxel_m;
        // Voxel → (index into `points`, squared distance of that point to the voxel centre).
        let mut best: FxHashMap<[i32; 3], (u32, f64)> = FxHashMap::default();
        best.reserve(self.points.len());
        self.points.clear();
        for (id, (cloud, pose)) in self.keyframes.iter().zip(&self.poses).enumerate() {
            for k in 0..cloud.len() {
                let p = pose * Point3::from(cloud.point(k));
                let v = p.coords * inv;
                let key = [v.x.floor() as i32, v.y.floor() as i32, v.z.floor() as i32];
                let centre = Vector3::new(
                    f64::from(key[0]) + 0.5,
                    f64::from(key[1]) + 0.5,
                    f64::from(key[2]) + 0.5,
                );
                let d2 = (v - centre).norm_squared();
                let point = MapPoint {
                    p: [p.x as f32, p.y as f32, p.z as f32],
                    intensity: cloud.intensity(k),
                    keyframe: id as u32,
                };
                match best.entry(key) {
                    std::collections::hash_map::Entry::Vacant(e) => {
                        e.insert((self.points.len() as u32, d2));
                        self.points.push(point);
                    }
                    // Strictly nearer wins; a tie keeps the earlier keyframe (order-free).
                    std::collections::hash_map::Entry::Occupied(mut e) => {
                        let (i, d) = *e.get();
                        if d2 < d {
                            e.insert((i, d2));
                            self.points[i as usize] = point;
                        }
                    }
                }
            }
        }
        // Sorted by voxel so that every file lists the points in one reproducible order.
        let mut order: Vec<([i32; 3], u32)> = best.into_iter().map(|(k, (i, _))| (k, i)).collect();
        order.sort_unstable_by_key(|&(k, _)| k);
        let points = std::mem::take(&mut self.points);
        self.points = order.iter().map(|&(_, i)| points[i as usize]).collect();
    }

    pub fn points(&self) -> &[MapPoint] {
        &self.points
    }

    pub fn keyframes(&self) -> &[KeyframeCloud] {
        &self.keyframes
    }

    pub fn poses(&self) -> &[Isometry3<f64>] {
        &self.poses
    }

    /// Time of a map point: its keyframe's, ns since the epoch.
    pub fn time_of(&self, q: &MapPoint) -> TimeNs {
        self.keyframes[q.keyframe as usize].t
    }

    pub fn voxel_m(&self) -> f64 {
        self.voxel_m
    }

    pub fn extent(&self) -> Extent {
        let mut e = Extent::empty();
        for q in &self.points {
            e.add(&Vector3::new(
                f64::from(q.p[0]),
                f64::from(q.p[1]),
                f64::from(q.p[2]),
            ));
        }
        e
    }

    /// Bytes of heap the map holds (kept clouds and merged points).
    pub fn heap_bytes(&self) -> usize {
        self.keyframes
            .iter()
            .map(KeyframeCloud::heap_bytes)
            .sum::<usize>()
            + self.keyframes.capacity() * std::mem::size_of::<KeyframeCloud>()
            + self.poses.capacity() * std::mem::size_of::<Isometry3<f64>>()
            + self.points.capacity() * std::mem::size_of::<MapPoint>()
    }
}

#[cfg(test)]
mod tests;
