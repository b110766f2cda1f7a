//! Association of estimate to truth by timestamp, as `evo.core.sync.associate_trajectories`
//! (evo 1.38, `SyncMethod.nearest_time`, no offset) does it, so that `minenav eval` and `evo_ape`
//! compare the same pose pairs.
//!
//! evo walks the *shorter* trajectory and, for each of its stamps, takes the nearest stamp of the
//! longer one within `max_diff` (a pose of the longer one may be used twice). Ties and the
//! `<= max_diff` test are decided in f64 seconds, the way numpy parses the file's decimal text,
//! not in exact ns: otherwise a 5 ms half-way case could pick the other neighbour than evo does.

use crate::eval::trajectory::Trajectory;
use crate::eval::tum::format_time_s;
use crate::sensors::TimeNs;
use anyhow::{Result, bail};

/// evo's default `--t_max_diff`, in seconds.
pub const DEFAULT_MAX_DIFF_S: f64 = 0.01;

/// Indices of the associated pairs: `truth.poses[truth_idx[k]]` goes with `est.poses[est_idx[k]]`.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Association {
    pub truth_idx: Vec<usize>,
    pub est_idx: Vec<usize>,
}

impl Association {
    pub fn len(&self) -> usize {
        self.truth_idx.len()
    }

    pub fn is_empty(&self) -> bool {
        self.truth_idx.is_empty()
    }
}

/// The time as evo holds it: the f64 nearest to the decimal text a TUM file carries.
/// (`t_ns as f64 / 1e9` rounds twice at epoch magnitudes and can land one ulp away.)
pub fn seconds_as_evo_reads_them(t_ns: TimeNs) -> f64 {
    format_time_s(t_ns).parse().unwrap_or(t_ns as f64 * 1e-9)
}

/// Pairs truth and estimate poses whose times differ by at most `max_diff_s`.
pub fn associate(truth: &Trajectory, est: &Trajectory, max_diff_s: f64) -> Result<Association> {
    if !(max_diff_s.is_finite() && max_diff_s >= 0.0) {
        bail!("max time difference {max_diff_s} s must be a non-negative number");
    }
    let est_longer = est.len() > truth.len();
    let (short, long) = if est_longer {
        (truth, est)
    } else {
        (est, truth)
    };
    let short_s: Vec<f64> = short
        .t_ns
        .iter()
        .map(|&t| seconds_as_evo_reads_them(t))
        .collect();
    let long_s: Vec<f64> = long
        .t_ns
        .iter()
        .map(|&t| seconds_as_evo_reads_them(t))
        .collect();
    let (short_idx, long_idx) = matching_time_indices(&short_s, &long_s, max_diff_s);
    if short_idx.is_empty() {
        bail!(
            "no estimate pose lies within {max_diff_s} s of a truth pose (truth {} … {} s, \
             estimate {} … {} s): are both in seconds since the Unix epoch?",
            format_time_s(truth.t_ns[0]),
            format_time_s(truth.t_ns[truth.len() - 1]),
            format_time_s(est.t_ns[0]),
            format_time_s(est.t_ns[est.len() - 1]),
        );
    }
    Ok(if est_longer {
        Association {
            truth_idx: short_idx,
            est_idx: long_idx,
        }
    } else {
        Association {
            truth_idx: long_idx,
            est_idx: short_idx,
        }
    })
}

/// evo's `matching_time_indices` for sorted stamps (the readers guarantee sorted input).
fn matching_time_indices(
    stamps_1: &[f64],
    stamps_2: &[f64],
    max_diff: f64,
) -> (Vec<usize>, Vec<usize>) {
    let mut out_1 = Vec::with_capacity(stamps_1.len());
    let mut out_2 = Vec::with_capacity(stamps_1.len());
    let (Some(&first_2), Some(&last_2)) = (stamps_2.first(), stamps_2.last()) else {
        return (out_1, out_2);
    };
    for (index_1, &stamp_1) in stamps_1.iter().enumerate() {
        if stamp_1 < first_2 - max_diff || stamp_1 > last_2 + max_diff {
            continue;
        }
        // np.searchsorted(side="right"): first index whose stamp is > stamp_1, clamped.
        let index_2 = stamps_2
            .partition_point(|&s| s <= stamp_1)
            .min(stamps_2.len() - 1);
        let diff_ub = stamps_2[index_2] - stamp_1;
        let diff_lb = if index_2 > 0 {
            stamp_1 - stamps_2[index_2 - 1]
        } else {
            f64::INFINITY
        };
        let best = if diff_ub <= max_diff && diff_ub < diff_lb {
            index_2
        } else if diff_lb <= max_diff && diff_lb <= diff_ub {
            index_2 - 1
        } else {
            continue;
        };
        out_1.push(index_1);
        out_2.push(best);
    }
    (out_1, out_2)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Isometry3;

    fn traj(times_ms: &[i64]) -> Trajectory {
        let mut t = Trajectory::default();
        for &ms in times_ms {
            t.push(
                1_700_000_000_000_000_000 + ms * 1_000_000,
                Isometry3::identity(),
            );
        }
        t
    }

    #[test]
    fn shorter_trajectory_drives_and_nearest_wins() {
        // Truth at 100 Hz, estimate at ~33 Hz with jitter: each estimate stamp takes its nearest.
        let truth = traj(&(0..20).map(|k| k * 10).collect::<Vec<_>>());
        let est = traj(&[1, 34, 66, 104, 180, 500]);
        let a = associate(&truth, &est, 0.01).unwrap();
        assert_eq!(a.est_idx, vec![0, 1, 2, 3, 4]);
        assert_eq!(a.truth_idx, vec![0, 3, 7, 10, 18]);
    }

    #[test]
    fn longer_estimate_is_searched_for_each_truth_stamp() {
        let truth = traj(&[0, 100, 200]);
        let est = traj(&(0..30).map(|k| k * 7).collect::<Vec<_>>());
        let a = associate(&truth, &est, 0.01).unwrap();
        assert_eq!(a.truth_idx, vec![0, 1, 2]);
        assert_eq!(a.est_idx, vec![0, 14, 29]); // 98 ms is nearer 100 than 105; 203 nearer 200
    }

    #[test]
    fn no_overlap_is_an_error() {
        let err = associate(&traj(&[0, 10]), &traj(&[5000, 5010]), 0.01).unwrap_err();
        assert!(err.to_string().contains("no estimate pose"), "{err}");
    }
}
