//! From the points a LiDAR sends to the points a sweep is registered with: each point's range
//! is checked in its LiDAR's frame (blind zone, max range), it is moved into I with `T_I_L`,
//! dropped if it falls in the vehicle's own box, and kept only if it is the first point of its
//! voxel (`filter_size_surf`). Keeping a real point — not a voxel centroid — keeps its own time,
//! so the survivors are deskewed exactly afterwards; deskewing only the few percent that survive
//! is what makes the whole pass cheap. Several LiDARs of one sweep share one voxel set, so their
//! points merge into one downsampled sweep.
//!
//! Nothing here assumes a LiDAR model: no beam table, no column count. Points come as the
//! PointCloud2 carries them, each with its own time.

use super::{OdometryConfig, voxel_key};
use crate::sensors::{LidarPoint, LidarScan, TimeNs};
use nalgebra::{Isometry3, Matrix3, Vector3};
use rustc_hash::FxHashMap;
use serde::Serialize;
use std::collections::hash_map::Entry;

/// A point of a sweep, in I.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SweepPoint {
    /// In I at the point's own time; after deskewing, in I at the sweep's end.
    pub p: Vector3<f64>,
    /// Measurement time, ns since the epoch.
    pub t: TimeNs,
    /// The LiDAR's intensity (reflectivity) as the PointCloud2 carries it: unused by the
    /// odometry, carried to the keyframes for the global map.
    pub intensity: f32,
    /// The LiDAR returns this point stands for: those of its voxel (1 for a point not from
    /// voxel downsampling). Returns are spread evenly over the scanner's field of view, so
    /// return-weighted fractions are fractions of what the LiDAR sees, near or far.
    pub returns: u32,
}

/// Points that the filters took out, by reason.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct PointRejections {
    pub non_finite: u64,
    pub blind: u64,
    pub beyond_range: u64,
    pub body: u64,
    /// Stamped more than `MAX_SWEEP_NS` after the scan's start.
    pub bad_time: u64,
    /// Outside the INS history when deskewed.
    pub outside_history: u64,
}

/// A point stamped later than this after its scan's start is not believed: no scanner sweeps
/// for longer, and one bad stamp must not hold the whole sweep back.
pub const MAX_SWEEP_NS: u32 = 1_000_000_000;

/// Reused between sweeps: the voxel set keeps its capacity, so a sweep does not allocate once
/// the first few have been seen.
pub struct Preprocessor {
    inv_voxel: f64,
    blind2: f32,
    range2: f32,
    box_min: Vector3<f64>,
    box_max: Vector3<f64>,
    use_box: bool,
    /// The voxels taken in this sweep, each with its point's index in the sweep's points.
    occupied: FxHashMap<u64, usize>,
}

impl Preprocessor {
    pub fn new(cfg: &OdometryConfig) -> Self {
        let box_min = Vector3::from(cfg.body_box_min_m);
        let box_max = Vector3::from(cfg.body_box_max_m);
        Self {
            inv_voxel: 1.0 / cfg.filter_size_surf,
            blind2: (cfg.blind_m * cfg.blind_m) as f32,
            range2: (cfg.max_range_m * cfg.max_range_m) as f32,
            use_box: (0..3).all(|k| box_max[k] > box_min[k]),
            box_min,
            box_max,
            occupied: FxHashMap::default(),
        }
    }

    /// Starts a new sweep (forgets which voxels are taken).
    pub fn begin_sweep(&mut self) {
        self.occupied.clear();
    }

    /// Appends the points of `scan` that pass the filters and are first in their voxel to `out`;
    /// returns the time of its latest accepted point (the scan's end), if any.
    pub fn add_scan(
        &mut self,
        scan: &LidarScan,
        t_i_l: &Isometry3<f64>,
        out: &mut Vec<SweepPoint>,
        rejected: &mut PointRejections,
    ) -> Option<TimeNs> {
        // f32 for the per-point work (points within a few hundred metres: 30 µm at worst), f64
        // for the few that survive.
        let r: Matrix3<f32> = t_i_l.rotation.to_rotation_matrix().into_inner().cast();
        let t: Vector3<f32> = t_i_l.translation.vector.cast();
        let (box_min, box_max): (Vector3<f32>, Vector3<f32>) =
            (self.box_min.cast(), self.box_max.cast());
        let inv = self.inv_voxel as f32;
        let mut latest: Option<TimeNs> = None;
        for q in &scan.points {
            let LidarPoint {
                x,
                y,
                z,
                t_offset_ns,
                intensity,
                ..
            } = *q;
            if !(x.is_finite() && y.is_finite() && z.is_finite()) {
                rejected.non_finite += 1;
                continue;
            }
            let range2 = x * x + y * y + z * z;
            if range2 < self.blind2 {
                rejected.blind += 1;
                continue;
            }
            if range2 > self.range2 {
                rejected.beyond_range += 1;
                continue;
            }
            if t_offset_ns > MAX_SWEEP_NS {
                rejected.bad_time += 1;
                continue;
            }
            let p = r * Vector3::new(x, y, z) + t;
            if self.use_box && (0..3).all(|k| p[k] >= box_min[k] && p[k] <= box_max[k]) {
                rejected.body += 1;
                continue;
            }
            let key = voxel_key(
                (p.x * inv).floor() as i64,
                (p.y * inv).floor() as i64,
                (p.z * inv).floor() as i64,
            );
            match self.occupied.entry(key) {
                Entry::Occupied(e) => {
                    if let Some(kept) = out.get_mut(*e.get()) {
                        kept.returns += 1;
                    }
                    continue;
                }
                Entry::Vacant(e) => {
                    e.insert(out.len());
                }
            }
            let time = scan.t + t_offset_ns as TimeNs;
            latest = Some(latest.map_or(time, |l| l.max(time)));
            out.push(SweepPoint {
                p: p.cast(),
                t: time,
                intensity,
                returns: 1,
            });
        }
        latest
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn point(x: f32, y: f32, z: f32, t: u32) -> LidarPoint {
        LidarPoint {
            x,
            y,
            z,
            intensity: 10.0,
            t_offset_ns: t,
            ring: 0,
        }
    }

    #[test]
    fn filters_and_one_point_per_voxel() {
        let cfg = OdometryConfig {
            body_box_min_m: [-1.0, -1.0, -1.0],
            body_box_max_m: [1.0, 1.0, 1.0],
            ..OdometryConfig::default()
        };
        let mut pre = Preprocessor::new(&cfg);
        let scan = LidarScan {
            t: 1_000,
            sensor: "front".into(),
            points: vec![
                point(f32::NAN, 0.0, 0.0, 0),
                point(0.1, 0.0, 0.0, 0),   // blind
                point(100.0, 0.0, 0.0, 0), // beyond range
                LidarPoint {
                    intensity: 42.0,
                    ..point(5.0, 0.1, 0.1, 10) // kept
                },
                point(5.1, 0.2, 0.15, 20),           // same voxel: dropped
                point(5.0, 2.0, 0.1, 30),            // kept
                point(5.0, 2.0, 0.1, 2_000_000_000), // bad time
                point(-1.7, 0.0, 0.0, 40),           // in the body box once moved by T_I_L
            ],
        };
        // LiDAR 2 m ahead of I.
        let t_i_l = Isometry3::translation(2.0, 0.0, 0.0);
        let mut out = Vec::new();
        let mut rej = PointRejections::default();
        pre.begin_sweep();
        let end = pre.add_scan(&scan, &t_i_l, &mut out, &mut rej);
        assert_eq!(out.len(), 2);
        assert_eq!(end, Some(1_030));
        assert!((out[0].p - Vector3::new(7.0, 0.1, 0.1)).norm() < 1e-6);
        // The intensity rides along to the keyframes (the global map's).
        assert_eq!((out[0].intensity, out[1].intensity), (42.0, 10.0));
        // The first point stands for its voxel's two returns.
        assert_eq!((out[0].returns, out[1].returns), (2, 1));
        assert_eq!(
            rej,
            PointRejections {
                non_finite: 1,
                blind: 1,
                beyond_range: 1,
                body: 1,
                bad_time: 1,
                outside_history: 0,
            }
        );
        // A second LiDAR of the same sweep whose point falls in a taken voxel adds nothing.
        let other = LidarScan {
            t: 1_005,
            sensor: "rear".into(),
            points: vec![point(5.0, 0.12, 0.12, 0)],
        };
        assert_eq!(pre.add_scan(&other, &t_i_l, &mut out, &mut rej), None);
        assert_eq!(out.len(), 2);
    }
}
