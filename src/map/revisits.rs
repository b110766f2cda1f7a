//! Doubled walls: where the vehicle saw a surface on two passes (a cross-cut driven through
//! twice, a loop), how far apart the two passes put it.
//!
//! The kept keyframe clouds (every stored point, before the voxel merge) are placed under the
//! map's poses and binned in cubic cells. Within a cell, points of keyframes closer in time than
//! `min_gap_s` belong to one pass. A cell is measured when it is planar (a wall, roof or floor
//! patch) and at least two passes have enough points in it: the offset between two passes is
//! the distance of their centroids along the joint plane's normal, the spread the RMS of all
//! the cell's points about that plane. A single-pass cell's spread is the floor the sensor's
//! range noise sets, reported beside it for comparison.

use super::GlobalMap;
use crate::lidar::plane::smallest_eigenpair;
use nalgebra::{Matrix3, Point3, Vector3};
use rustc_hash::FxHashMap;
use serde::Serialize;

/// Points a pass needs in a cell before its centroid counts.
const MIN_PASS_POINTS: usize = 10;
/// A cell is planar when its variance along the normal is below this fraction of the variance
/// along the next axis: a patch of a 0.5 m cell is ~0.02 m² in-plane, noise ~1e-4 m² normal.
const PLANAR_RATIO: f64 = 0.05;

#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct RevisitReport {
    pub cell_m: f64,
    pub min_gap_s: f64,
    /// Planar cells with points of one pass only, and of two or more.
    pub single_pass_cells: usize,
    pub revisited_cells: usize,
    /// |offset| between the passes of a revisited cell (the largest pair's), m.
    pub offset_median_m: Option<f64>,
    pub offset_p95_m: Option<f64>,
    pub offset_max_m: Option<f64>,
    /// RMS of the points about the cell's plane, m: revisited cells and single-pass cells.
    pub spread_revisited_median_m: Option<f64>,
    pub spread_revisited_p95_m: Option<f64>,
    pub spread_single_median_m: Option<f64>,
}

/// Sums of one pass's points in a cell (relative to the cell's corner, for precision).
#[derive(Clone, Copy)]
struct Moments {
    last_t_ns: i64,
    n: usize,
    sum: Vector3<f64>,
    outer: Matrix3<f64>,
}

impl Moments {
    fn new(t: i64) -> Self {
        Self {
            last_t_ns: t,
            n: 0,
            sum: Vector3::zeros(),
            outer: Matrix3::zeros(),
        }
    }
    fn add(&mut self, p: &Vector3<f64>) {
        self.n += 1;
        self.sum += p;
        self.outer += p * p.transpose();
    }
    fn centroid(&self) -> Vector3<f64> {
        self.sum / self.n as f64
    }
}

/// Measures `map`'s revisited surfaces in cells of `cell_m`, passes `min_gap_s` apart.
pub fn revisits(map: &GlobalMap, cell_m: f64, min_gap_s: f64) -> RevisitReport {
    let inv = 1.0 / cell_m;
    let gap_ns = (min_gap_s * 1e9) as i64;
    let mut cells: FxHashMap<[i32; 3], Vec<Moments>> = FxHashMap::default();
    // Keyframes in time order, so that a cell's passes come one after the other.
    let mut order: Vec<usize> = (0..map.keyframes().len()).collect();
    order.sort_by_key(|&k| map.keyframes()[k].t);
    for k in order {
        let (cloud, pose) = (&map.keyframes()[k], &map.poses()[k]);
        for i in 0..cloud.len() {
            let p = (pose * Point3::from(cloud.point(i))).coords;
            let key = (p * inv).map(|v| v.floor() as i32);
            let corner = Vector3::new(key.x, key.y, key.z).cast::<f64>() * cell_m;
            let passes = cells.entry([key.x, key.y, key.z]).or_default();
            match passes.last_mut() {
                Some(m) if cloud.t - m.last_t_ns <= gap_ns => {
                    m.last_t_ns = cloud.t;
                    m.add(&(p - corner));
                }
                _ => {
                    let mut m = Moments::new(cloud.t);
                    m.add(&(p - corner));
                    passes.push(m);
                }
            }
        }
    }
    let (mut offsets, mut spread_revisited, mut spread_single) =
        (Vec::new(), Vec::new(), Vec::new());
    for passes in cells.values() {
        let full: Vec<&Moments> = passes.iter().filter(|m| m.n >= MIN_PASS_POINTS).collect();
        if full.is_empty() {
            continue;
        }
        let n: usize = full.iter().map(|m| m.n).sum();
        let sum: Vector3<f64> = full.iter().map(|m| m.sum).sum();
        let outer: Matrix3<f64> = full.iter().map(|m| m.outer).sum();
        let mean = sum / n as f64;
        let cov = outer / n as f64 - mean * mean.transpose();
        let Some((l0, l1, normal)) = smallest_eigenpair(&cov) else {
            continue;
        };
        if !(l1 > 0.0 && l0.max(0.0) <= PLANAR_RATIO * l1) {
            continue;
        }
        let spread = l0.max(0.0).sqrt();
        if full.len() == 1 {
            spread_single.push(spread);
            continue;
        }
        spread_revisited.push(spread);
        let mut worst: f64 = 0.0;
        for (a, ma) in full.iter().enumerate() {
            for mb in &full[a + 1..] {
                worst = worst.max(normal.dot(&(ma.centroid() - mb.centroid())).abs());
            }
        }
        offsets.push(worst);
    }
    RevisitReport {
        cell_m,
        min_gap_s,
        single_pass_cells: spread_single.len(),
        revisited_cells: offsets.len(),
        offset_median_m: quantile(&mut offsets, 0.5),
        offset_p95_m: quantile(&mut offsets, 0.95),
        offset_max_m: quantile(&mut offsets, 1.0),
        spread_revisited_median_m: quantile(&mut spread_revisited, 0.5),
        spread_revisited_p95_m: quantile(&mut spread_revisited, 0.95),
        spread_single_median_m: quantile(&mut spread_single, 0.5),
    }
}

/// The q-quantile (nearest rank) of `v`, None when empty.
fn quantile(v: &mut [f64], q: f64) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let k = ((q * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1;
    Some(v[k])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::map::KeyframeCloud;
    use nalgebra::{Isometry3, Translation3};

    /// A wall x = 1 m seen by a keyframe at the origin: a 2 m × 2 m grid, 5 cm apart.
    fn wall_cloud(t_s: f64) -> KeyframeCloud {
        let mut pts = Vec::new();
        for i in 0..40 {
            for j in 0..40 {
                pts.push([1.0, -1.0 + 0.05 * i as f32 + 0.01, 0.05 * j as f32 + 0.01]);
            }
        }
        let ints = vec![0.0; pts.len()];
        KeyframeCloud::new((t_s * 1e9) as i64, &pts, &ints).0
    }

    fn report(second_pass_x: f64, second_t_s: f64) -> RevisitReport {
        let clouds = vec![wall_cloud(0.0), wall_cloud(0.5), wall_cloud(second_t_s)];
        let poses = [
            Isometry3::identity(),
            Isometry3::identity(),
            Isometry3::from_parts(
                Translation3::new(second_pass_x, 0.0, 0.0),
                nalgebra::UnitQuaternion::identity(),
            ),
        ];
        let map = GlobalMap::build(clouds, &poses, 0.1).unwrap();
        revisits(&map, 0.5, 60.0)
    }

    #[test]
    fn a_wall_placed_3_cm_off_on_the_second_pass_is_measured_3_cm_doubled() {
        let r = report(0.03, 300.0);
        assert_eq!(r.single_pass_cells, 0);
        assert!(r.revisited_cells >= 12, "{r:?}");
        for v in [r.offset_median_m, r.offset_max_m] {
            assert!((v.unwrap() - 0.03).abs() < 0.002, "{r:?}");
        }
        // Two sheets 3 cm apart: ±1.5 cm about the middle (the 1 cm grid rounding adds little).
        assert!(
            (r.spread_revisited_median_m.unwrap() - 0.015).abs() < 0.003,
            "{r:?}"
        );
    }

    #[test]
    fn one_pass_in_two_keyframes_is_not_a_revisit_and_a_true_wall_has_no_offset() {
        let same_pass = report(0.03, 10.0);
        assert_eq!(same_pass.revisited_cells, 0, "{same_pass:?}");
        assert!(same_pass.single_pass_cells >= 12);
        let aligned = report(0.0, 300.0);
        assert!(aligned.offset_max_m.unwrap() < 1e-6, "{aligned:?}");
    }
}
