//! The error metrics of `minenav eval`, each the same number evo computes on the same pairs:
//! APE translation (`evo.core.metrics.APE`, `PoseRelation.translation_part`), RPE translation
//! per path distance (`metrics.RPE`, `delta_unit=meters`, consecutive pairs taken from the
//! estimate), plus the paper's start-to-end drift and the yaw error.

use crate::eval::trajectory::Trajectory;
use nalgebra::{Isometry3, Rotation3, Vector3};

/// Summary of a set of errors, as `evo.core.metrics.PE.get_all_statistics` reports it
/// (std is the population standard deviation, numpy's default; median averages the middle two).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Stats {
    pub count: usize,
    pub rmse: f64,
    pub mean: f64,
    pub median: f64,
    pub std: f64,
    pub min: f64,
    pub max: f64,
}

impl Stats {
    /// `None` for an empty set: there is no mean of nothing.
    pub fn of(errors: &[f64]) -> Option<Stats> {
        if errors.is_empty() {
            return None;
        }
        let n = errors.len() as f64;
        let mean = errors.iter().sum::<f64>() / n;
        let rmse = (errors.iter().map(|e| e * e).sum::<f64>() / n).sqrt();
        let std = (errors.iter().map(|e| (e - mean) * (e - mean)).sum::<f64>() / n).sqrt();
        let mut sorted = errors.to_vec();
        sorted.sort_by(f64::total_cmp);
        let mid = sorted.len() / 2;
        let median = if sorted.len() % 2 == 1 {
            sorted[mid]
        } else {
            0.5 * (sorted[mid - 1] + sorted[mid])
        };
        Some(Stats {
            count: errors.len(),
            rmse,
            mean,
            median,
            std,
            min: sorted[0],
            max: sorted[sorted.len() - 1],
        })
    }
}

/// Per associated pair: ‖p_est − p_true‖ after applying `T_align` (identity: no alignment) to the
/// estimate. `truth` and `est` are the associated trajectories (same length, pair k ↔ pair k).
pub fn ape_translation(truth: &Trajectory, est: &Trajectory, t_align: &Isometry3<f64>) -> Vec<f64> {
    debug_assert_eq!(truth.len(), est.len());
    truth
        .poses
        .iter()
        .zip(&est.poses)
        .map(|(q, p)| {
            (t_align * nalgebra::Point3::from(p.translation.vector)
                - nalgebra::Point3::from(q.translation.vector))
            .norm()
        })
        .collect()
}

/// evo's `filter_pairs_by_path` with `all_pairs=False` (evo ≥ 1.38): the first pose starts a
/// pair chain; walking on, each pose at which the path since the last chain pose reaches `delta_m`
/// joins the chain; consecutive chain poses are the pairs. (Tolerance only matters for all_pairs.)
pub fn pairs_by_path(
    positions: impl Iterator<Item = Vector3<f64>>,
    delta_m: f64,
) -> Vec<(usize, usize)> {
    let mut ids: Vec<usize> = Vec::new();
    let mut previous: Option<Vector3<f64>> = None;
    let mut path = 0.0;
    for (i, p) in positions.enumerate() {
        match previous {
            None => ids.push(0),
            Some(prev) => {
                path += (p - prev).norm();
                if path >= delta_m {
                    ids.push(i);
                    path = 0.0;
                }
            }
        }
        previous = Some(p);
    }
    ids.windows(2).map(|w| (w[0], w[1])).collect()
}

/// Relative pose error translation per pair (i, j): E = (Q_i⁻¹ Q_j)⁻¹ (P_i⁻¹ P_j), ‖t(E)‖,
/// Q the truth, P the estimate (TUM RGB-D benchmark notation, evo's `RPE.rpe_base`).
/// Pairs come from the estimate's path, as evo_rpe does by default.
pub fn rpe_translation(
    truth: &Trajectory,
    est: &Trajectory,
    delta_m: f64,
) -> (Vec<(usize, usize)>, Vec<f64>) {
    let pairs = pairs_by_path(est.poses.iter().map(|p| p.translation.vector), delta_m);
    let errors = pairs
        .iter()
        .map(|&(i, j)| {
            let q_rel = truth.poses[i].inv_mul(&truth.poses[j]);
            let p_rel = est.poses[i].inv_mul(&est.poses[j]);
            q_rel.inv_mul(&p_rel).translation.vector.norm()
        })
        .collect();
    (pairs, errors)
}

/// ‖(p_est,end − p_est,start) − (p_true,end − p_true,start)‖ over the associated pairs: the
/// paper's start-to-end drift, independent of where either trajectory starts.
pub fn start_end_error(truth: &Trajectory, est: &Trajectory) -> f64 {
    let n = truth.len();
    if n == 0 {
        return 0.0;
    }
    let d_est = est.position(n - 1) - est.position(0);
    let d_true = truth.position(n - 1) - truth.position(0);
    (d_est - d_true).norm()
}

/// Yaw (rotation about G's up axis, ZYX convention): the heading of I's x axis from East
/// towards North, in radians.
pub fn yaw(pose: &Isometry3<f64>) -> f64 {
    let r: Rotation3<f64> = pose.rotation.to_rotation_matrix();
    let m = r.matrix();
    m[(1, 0)].atan2(m[(0, 0)])
}

/// Wraps an angle in degrees to (−180°, 180°].
pub fn wrap_deg(angle_deg: f64) -> f64 {
    let w = angle_deg.rem_euclid(360.0);
    if w > 180.0 { w - 360.0 } else { w }
}

/// Per associated pair: yaw(R_est) − yaw(R_true), wrapped to (−180°, 180°].
pub fn yaw_error_deg(truth: &Trajectory, est: &Trajectory) -> Vec<f64> {
    truth
        .poses
        .iter()
        .zip(&est.poses)
        .map(|(q, p)| wrap_deg((yaw(p) - yaw(q)).to_degrees()))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    fn line(n: usize, step: f64, yaw_rad: f64) -> Trajectory {
        let mut t = Trajectory::default();
        let rot = UnitQuaternion::from_euler_angles(0.0, 0.0, yaw_rad);
        for k in 0..n {
            let p = rot * Vector3::new(k as f64 * step, 0.0, 0.0);
            t.push(
                k as i64 * 10_000_000,
                Isometry3::from_parts(Translation3::from(p), rot),
            );
        }
        t
    }

    #[test]
    fn stats_match_hand_values() {
        let s = Stats::of(&[3.0, 1.0, 4.0, 2.0]).unwrap();
        assert_eq!(
            (s.count, s.min, s.max, s.median, s.mean),
            (4, 1.0, 4.0, 2.5, 2.5)
        );
        assert!((s.rmse - 7.5f64.sqrt()).abs() < 1e-15);
        assert!((s.std - 1.25f64.sqrt()).abs() < 1e-15);
        assert_eq!(Stats::of(&[5.0]).unwrap().median, 5.0);
        assert!(Stats::of(&[]).is_none());
    }

    #[test]
    fn path_pairs_follow_evo() {
        // Steps of 0.4 m: path reaches ≥ 1 m at every 3rd pose (1.2 m), reset each time.
        let pos = (0..10).map(|k| Vector3::new(0.4 * k as f64, 0.0, 0.0));
        assert_eq!(pairs_by_path(pos, 1.0), vec![(0, 3), (3, 6), (6, 9)]);
        let short = (0..2).map(|k| Vector3::new(0.4 * k as f64, 0.0, 0.0));
        assert!(pairs_by_path(short, 1.0).is_empty());
    }

    #[test]
    fn rpe_on_a_straight_line_with_scale_error() {
        // Truth steps 0.25 m, estimate 1 % long (0.2525 m): pairs every 4 estimate poses
        // (1.01 m ≥ 1 m), each with a relative translation error of 0.01 m.
        let truth = line(41, 0.25, 0.3);
        let est = line(41, 0.2525, 0.3);
        let (pairs, err) = rpe_translation(&truth, &est, 1.0);
        assert_eq!(pairs.len(), 10);
        assert_eq!(pairs[0], (0, 4));
        for e in err {
            assert!((e - 0.01).abs() < 1e-12, "{e}");
        }
        // Start-to-end: 40 steps × 2.5 mm.
        assert!((start_end_error(&truth, &est) - 0.1).abs() < 1e-12);
    }

    #[test]
    fn yaw_error_wraps() {
        assert_eq!(wrap_deg(190.0), -170.0);
        assert_eq!(wrap_deg(-180.0), 180.0);
        assert_eq!(wrap_deg(180.0), 180.0);
        assert_eq!(wrap_deg(-190.0), 170.0);
        let truth = line(3, 1.0, 179f64.to_radians());
        let est = line(3, 1.0, (-179f64).to_radians());
        for e in yaw_error_deg(&truth, &est) {
            assert!((e - 2.0).abs() < 1e-9, "{e}");
        }
    }
}
