//! Map update (issue 18): a later mapping drive over part of a saved map, in the same frame
//! (both drives tied to the surveyed targets by their backends), extends it; where it drove,
//! its view replaces the earlier one's, so a changed roadway (a new wall, a roof fall) is not
//! doubled.
//!
//! The rule, per point of the earlier drive: it is superseded when the later drive passed at
//! least as close to it as the keyframe that measured it (its distance in that keyframe's I),
//! within `margin_m`. The later drive then had as good a view of that place: what it saw there
//! is the roadway now, and a point it did not see again is gone (or hidden behind a new wall).
//! Places the later drive did not come as close to — a roadway it did not enter, the far side
//! of a junction — keep the earlier points. Distances to the later drive are to its keyframe
//! positions joined into a path (sampled every `SAMPLE_M`), taken per cell of `CELL_M`.

use super::KeyframeCloud;
use nalgebra::{Isometry3, Vector3};
use rayon::prelude::*;
use rustc_hash::FxHashMap;
use serde::Serialize;

/// Cell edge of the distance lookup, m: a point's distance is its cell centre's (±0.22 m).
const CELL_M: f64 = 0.25;
/// Spacing of the later drive's path samples, m.
const SAMPLE_M: f64 = 0.25;
/// Consecutive keyframes farther apart than this are not joined (the drive was not
/// continuous there), m.
const MAX_JOIN_M: f64 = 10.0;

/// What an update did.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct UpdateStats {
    pub earlier_keyframes: usize,
    pub earlier_points: usize,
    /// Earlier points the later drive superseded.
    pub superseded_points: usize,
    /// Earlier keyframes left with no point (dropped).
    pub emptied_keyframes: usize,
    pub later_keyframes: usize,
    pub later_points: usize,
}

/// The later drive's path: its keyframe positions, joined where consecutive, every `SAMPLE_M`.
fn path_samples(poses: &[Isometry3<f64>]) -> Vec<Vector3<f64>> {
    let mut out: Vec<Vector3<f64>> = Vec::new();
    for (k, pose) in poses.iter().enumerate() {
        let b = pose.translation.vector;
        if let Some(prev) = k.checked_sub(1).map(|j| poses[j].translation.vector) {
            let len = (b - prev).norm();
            if len <= MAX_JOIN_M {
                let n = (len / SAMPLE_M).ceil() as usize;
                out.extend((1..n).map(|i| prev + (b - prev) * (i as f64 / n as f64)));
            }
        }
        out.push(b);
    }
    out
}

fn cell_of(p: &Vector3<f64>) -> [i64; 3] {
    [0, 1, 2].map(|k| (p[k] / CELL_M).floor() as i64)
}

/// Removes from the earlier drive's keyframes (`earlier`, under `earlier_poses`) the points the
/// later drive (its keyframes under `later_poses`) superseded; keyframes left empty are
/// dropped. Returns the earlier keyframes that remain with their poses.
pub fn supersede(
    earlier: Vec<KeyframeCloud>,
    earlier_poses: &[Isometry3<f64>],
    later_poses: &[Isometry3<f64>],
    margin_m: f64,
    stats: &mut UpdateStats,
) -> (Vec<KeyframeCloud>, Vec<Isometry3<f64>>) {
    let path = path_samples(later_poses);
    stats.earlier_keyframes = earlier.len();
    stats.earlier_points = earlier.iter().map(KeyframeCloud::len).sum();
    // The cells the earlier points fall in, then each cell's distance to the path.
    let mut cells: FxHashMap<[i64; 3], f64> = FxHashMap::default();
    for (cloud, pose) in earlier.iter().zip(earlier_poses) {
        for k in 0..cloud.len() {
            cells.insert(
                cell_of(&(pose * nalgebra::Point3::from(cloud.point(k))).coords),
                0.0,
            );
        }
    }
    let keys: Vec<[i64; 3]> = cells.keys().copied().collect();
    let dist: Vec<f64> = keys
        .par_iter()
        .map(|c| {
            let centre = Vector3::new(
                (c[0] as f64 + 0.5) * CELL_M,
                (c[1] as f64 + 0.5) * CELL_M,
                (c[2] as f64 + 0.5) * CELL_M,
            );
            path.iter()
                .map(|s| (s - centre).norm_squared())
                .fold(f64::INFINITY, f64::min)
                .sqrt()
        })
        .collect();
    for (c, d) in keys.iter().zip(dist) {
        cells.insert(*c, d);
    }
    let mut kept = (Vec::new(), Vec::new());
    for (mut cloud, pose) in earlier.into_iter().zip(earlier_poses) {
        let before = cloud.len();
        cloud.retain(|p| {
            let g = (pose * nalgebra::Point3::from(p)).coords;
            let d_later = cells.get(&cell_of(&g)).copied().unwrap_or(f64::INFINITY);
            d_later > p.norm() + margin_m
        });
        stats.superseded_points += before - cloud.len();
        if cloud.is_empty() {
            stats.emptied_keyframes += 1;
        } else {
            kept.0.push(cloud);
            kept.1.push(*pose);
        }
    }
    kept
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cloud(t: i64, pts: &[[f32; 3]]) -> KeyframeCloud {
        KeyframeCloud::new(t, pts, &vec![1.0; pts.len()]).0
    }

    #[test]
    fn what_the_later_drive_came_as_close_to_is_replaced_the_rest_kept() {
        // The earlier drive: keyframes at x = 0 and x = 20 along a roadway (y = 0), each with a
        // wall point 2.5 m to its left and a point 30 m ahead.
        let earlier = vec![
            cloud(1, &[[0.0, 2.5, 0.0], [30.0, 0.0, 0.0]]),
            cloud(2, &[[0.0, 2.5, 0.0]]),
        ];
        let poses = [
            Isometry3::translation(0.0, 0.0, 0.0),
            Isometry3::translation(20.0, 0.0, 0.0),
        ];
        // The later drive: from x = 15 to x = 25 at y = 0.1, keyframes 1 m apart.
        let later: Vec<_> = (15..=25)
            .map(|x| Isometry3::translation(x as f64, 0.1, 0.0))
            .collect();
        let mut st = UpdateStats::default();
        let (kept, kept_poses) = supersede(earlier, &poses, &later, 1.0, &mut st);
        // The wall point at x = 20 (the later drive passed 2.4 m from it) and the point 30 m
        // ahead of x = 0 (at x = 30: 5 m from the later drive's end) go; the wall point at
        // x = 0 (15 m from the later drive) stays, and so does its keyframe; the second
        // keyframe is left empty and dropped.
        assert_eq!(st.superseded_points, 2);
        assert_eq!(st.emptied_keyframes, 1);
        assert_eq!(kept.len(), 1);
        assert_eq!(kept_poses.len(), 1);
        assert_eq!(kept[0].len(), 1);
        assert!((kept[0].point(0) - Vector3::new(0.0, 2.5, 0.0)).norm() < 0.01);
    }

    #[test]
    fn the_path_is_joined_only_where_the_drive_was_continuous() {
        let poses = [
            Isometry3::translation(0.0, 0.0, 0.0),
            Isometry3::translation(1.0, 0.0, 0.0),
            Isometry3::translation(100.0, 0.0, 0.0),
        ];
        let s = path_samples(&poses);
        assert_eq!(s.len(), 6); // 0, 0.25, 0.5, 0.75, 1, then 100 alone
        assert!(s.iter().all(|p| p.x <= 1.0 || p.x == 100.0));
    }
}
