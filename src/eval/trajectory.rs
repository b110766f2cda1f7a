//! A timed sequence of poses T_G_I, as read from or written to TUM/KITTI files.

use crate::sensors::TimeNs;
use nalgebra::{Isometry3, Vector3};

/// Poses of the body I in G, sorted by strictly increasing time (ns since the Unix epoch).
/// Kept as two parallel arrays so metric loops walk plain slices.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Trajectory {
    pub t_ns: Vec<TimeNs>,
    pub poses: Vec<Isometry3<f64>>,
}

impl Trajectory {
    pub fn with_capacity(n: usize) -> Self {
        Self {
            t_ns: Vec::with_capacity(n),
            poses: Vec::with_capacity(n),
        }
    }

    pub fn push(&mut self, t_ns: TimeNs, pose: Isometry3<f64>) {
        self.t_ns.push(t_ns);
        self.poses.push(pose);
    }

    pub fn len(&self) -> usize {
        self.t_ns.len()
    }

    pub fn is_empty(&self) -> bool {
        self.t_ns.is_empty()
    }

    pub fn iter(&self) -> impl Iterator<Item = (TimeNs, &Isometry3<f64>)> {
        self.t_ns.iter().copied().zip(self.poses.iter())
    }

    pub fn position(&self, i: usize) -> Vector3<f64> {
        self.poses[i].translation.vector
    }

    /// Cumulative distance travelled along the positions, starting at 0 (evo's `distances`).
    pub fn distances(&self) -> Vec<f64> {
        let mut out = Vec::with_capacity(self.len());
        let mut sum = 0.0;
        for i in 0..self.len() {
            if i > 0 {
                sum += (self.position(i) - self.position(i - 1)).norm();
            }
            out.push(sum);
        }
        out
    }

    /// Duration from the first to the last pose in seconds (0 when empty).
    pub fn duration_s(&self) -> f64 {
        match (self.t_ns.first(), self.t_ns.last()) {
            (Some(a), Some(b)) => (b - a) as f64 * 1e-9,
            _ => 0.0,
        }
    }

    /// Poses at the given indices, in that order.
    pub fn select(&self, indices: &[usize]) -> Trajectory {
        Trajectory {
            t_ns: indices.iter().map(|&i| self.t_ns[i]).collect(),
            poses: indices.iter().map(|&i| self.poses[i]).collect(),
        }
    }
}
