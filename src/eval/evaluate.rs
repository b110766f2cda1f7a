//! One evaluation of an estimate against the truth: associate, align, compute every metric.

use crate::eval::align::umeyama_se3;
use crate::eval::metrics::{
    Stats, ape_translation, rpe_translation, start_end_error, yaw_error_deg,
};
use crate::eval::sync::{Association, associate};
use crate::eval::trajectory::Trajectory;
use anyhow::Result;
use nalgebra::{Isometry3, Vector3};

/// The RPE path distances `minenav eval` reports, in metres.
pub const RPE_DELTAS_M: [f64; 2] = [1.0, 10.0];

/// Everything `minenav eval` prints and plots.
#[derive(Clone, Debug)]
pub struct Evaluation {
    pub truth_poses: usize,
    pub est_poses: usize,
    pub max_diff_s: f64,
    pub association: Association,
    /// The associated pairs, truth side and estimate side.
    pub truth: Trajectory,
    pub est: Trajectory,
    /// Distance travelled along the associated truth positions, per pair (plots' x axis).
    pub distance_m: Vec<f64>,
    /// APE translation per pair, no alignment (both trajectories are in G).
    pub ape: Vec<f64>,
    pub ape_stats: Stats,
    /// T_G_Gest from SE(3) Umeyama (no scale), or why there is none.
    pub alignment: Result<Isometry3<f64>, String>,
    pub ape_aligned_stats: Option<Stats>,
    /// Per delta of [`RPE_DELTAS_M`]: statistics (None when the path is shorter than the delta).
    pub rpe: Vec<(f64, Option<Stats>)>,
    pub start_end_m: f64,
    /// yaw(R_est) − yaw(R_true) per pair, degrees, wrapped to (−180°, 180°].
    pub yaw_err_deg: Vec<f64>,
    pub yaw_stats: Stats,
    pub yaw_abs_stats: Stats,
}

impl Evaluation {
    pub fn duration_s(&self) -> f64 {
        self.truth.duration_s()
    }

    pub fn distance_travelled_m(&self) -> f64 {
        self.distance_m.last().copied().unwrap_or(0.0)
    }
}

/// Evaluates `est` against `truth` (both T_G_I), pairing stamps within `max_diff_s`.
pub fn evaluate(
    truth_full: &Trajectory,
    est_full: &Trajectory,
    max_diff_s: f64,
) -> Result<Evaluation> {
    let association = associate(truth_full, est_full, max_diff_s)?;
    let truth = truth_full.select(&association.truth_idx);
    let est = est_full.select(&association.est_idx);

    let ape = ape_translation(&truth, &est, &Isometry3::identity());
    let ape_stats = Stats::of(&ape).expect("association is never empty");

    let est_points: Vec<Vector3<f64>> = est.poses.iter().map(|p| p.translation.vector).collect();
    let truth_points: Vec<Vector3<f64>> =
        truth.poses.iter().map(|p| p.translation.vector).collect();
    let alignment = umeyama_se3(&est_points, &truth_points).map_err(|e| format!("{e:#}"));
    if let Err(why) = &alignment {
        tracing::warn!("no aligned APE: {why}");
    }
    let ape_aligned_stats = alignment
        .as_ref()
        .ok()
        .and_then(|t| Stats::of(&ape_translation(&truth, &est, t)));

    let rpe = RPE_DELTAS_M
        .iter()
        .map(|&delta| {
            let (_, errors) = rpe_translation(&truth, &est, delta);
            if errors.is_empty() {
                tracing::warn!("no RPE for {delta} m: the associated estimate travels less than {delta} m of path");
            }
            (delta, Stats::of(&errors))
        })
        .collect();

    let yaw_err_deg = yaw_error_deg(&truth, &est);
    let yaw_stats = Stats::of(&yaw_err_deg).expect("association is never empty");
    let yaw_abs: Vec<f64> = yaw_err_deg.iter().map(|e| e.abs()).collect();
    let yaw_abs_stats = Stats::of(&yaw_abs).expect("association is never empty");

    Ok(Evaluation {
        truth_poses: truth_full.len(),
        est_poses: est_full.len(),
        max_diff_s,
        distance_m: truth.distances(),
        start_end_m: start_end_error(&truth, &est),
        association,
        truth,
        est,
        ape,
        ape_stats,
        alignment,
        ape_aligned_stats,
        rpe,
        yaw_err_deg,
        yaw_stats,
        yaw_abs_stats,
    })
}
