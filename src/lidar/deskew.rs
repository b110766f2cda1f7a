//! The vehicle's motion during a sweep, from the INS alone, and the deskewing it allows.
//!
//! A sweep takes 0.1 s; at 3 m/s and 0.5 rad/s its first point is taken 0.3 m and 3° from its
//! last. Every point is moved to the sweep's end with the relative pose of I between its time
//! and the end (FAST-LIO2's backward propagation does the same). The history is a chain of the
//! INS's own increments, C_{k+1} = C_k · (T_k⁻¹ T_{k+1}), with T_k, T_{k+1} the nominal states
//! before and after each propagation step: a filter update between two steps moves the absolute
//! state but not the increments, so the relative poses stay those the INS measured. Fixed
//! capacity, allocated once: pushing a step is part of the per-IMU-sample path.

use super::preprocess::{PointRejections, SweepPoint};
use crate::ins::NavState;
use crate::math::so3;
use crate::sensors::TimeNs;
use nalgebra::{Matrix3, Vector3};

#[derive(Clone, Copy, Debug)]
struct Entry {
    t: TimeNs,
    r: Matrix3<f64>,
    p: Vector3<f64>,
}

pub struct PoseHistory {
    ring: Vec<Entry>,
    /// Index of the oldest entry.
    head: usize,
    len: usize,
    since_orthonormalised: u32,
}

impl PoseHistory {
    /// Room for `capacity` IMU steps (size it for a few sweeps at the IMU rate).
    pub fn new(capacity: usize) -> Self {
        let empty = Entry {
            t: 0,
            r: Matrix3::identity(),
            p: Vector3::zeros(),
        };
        Self {
            ring: vec![empty; capacity.max(4)],
            head: 0,
            len: 0,
            since_orthonormalised: 0,
        }
    }

    pub fn clear(&mut self) {
        self.len = 0;
    }

    /// Time span covered.
    pub fn span(&self) -> Option<(TimeNs, TimeNs)> {
        (self.len > 0).then(|| (self.at(0).t, self.at(self.len - 1).t))
    }

    fn at(&self, i: usize) -> &Entry {
        &self.ring[(self.head + i) % self.ring.len()]
    }

    fn push(&mut self, e: Entry) {
        if self.len == self.ring.len() {
            self.head = (self.head + 1) % self.ring.len();
            self.len -= 1;
        }
        let slot = (self.head + self.len) % self.ring.len();
        self.ring[slot] = e;
        self.len += 1;
    }

    /// Records one propagation step from `before` (at the time of the newest entry) to `after`
    /// at `t`. The first call only starts the chain.
    pub fn push_step(&mut self, t: TimeNs, before: &NavState, after: &NavState) {
        let Some(last) = (self.len > 0).then(|| *self.at(self.len - 1)) else {
            self.push(Entry {
                t,
                r: Matrix3::identity(),
                p: Vector3::zeros(),
            });
            return;
        };
        if t <= last.t {
            return;
        }
        let d_r = before.r.transpose() * after.r;
        let d_p = before.r.transpose() * (after.p - before.p);
        let mut r = last.r * d_r;
        self.since_orthonormalised += 1;
        if self.since_orthonormalised >= 1000 {
            r = so3::reorthonormalize(&r);
            self.since_orthonormalised = 0;
        }
        self.push(Entry {
            t,
            r,
            p: last.p + last.r * d_p,
        });
    }

    /// Starts the chain at `t` (navigation begins, or the history was broken).
    pub fn restart(&mut self, t: TimeNs) {
        self.clear();
        self.push(Entry {
            t,
            r: Matrix3::identity(),
            p: Vector3::zeros(),
        });
    }

    /// Index of the last entry at or before `t` (None before the oldest or after the newest).
    fn bracket(&self, t: TimeNs) -> Option<usize> {
        if self.len == 0 || t < self.at(0).t || t > self.at(self.len - 1).t {
            return None;
        }
        let (mut lo, mut hi) = (0, self.len - 1);
        while lo < hi {
            let mid = (lo + hi).div_ceil(2);
            if self.at(mid).t <= t {
                lo = mid;
            } else {
                hi = mid - 1;
            }
        }
        Some(lo)
    }

    /// The chain pose at `t`, interpolated within its step (rotation along the step's geodesic).
    fn pose_at(&self, t: TimeNs) -> Option<(Matrix3<f64>, Vector3<f64>)> {
        let k = self.bracket(t)?;
        let a = self.at(k);
        if k + 1 == self.len || a.t == t {
            return Some((a.r, a.p));
        }
        let b = self.at(k + 1);
        let w = (t - a.t) as f64 / (b.t - a.t) as f64;
        let phi = so3::log(&(a.r.transpose() * b.r));
        Some((a.r * so3::exp(&(phi * w)), a.p.lerp(&b.p, w)))
    }

    /// Relative pose T_I(t_to)⁻¹ · T_I(t_from) as (R, p).
    pub fn relative(&self, t_from: TimeNs, t_to: TimeNs) -> Option<(Matrix3<f64>, Vector3<f64>)> {
        let (r_to, p_to) = self.pose_at(t_to)?;
        let (r_from, p_from) = self.pose_at(t_from)?;
        Some((
            r_to.transpose() * r_from,
            r_to.transpose() * (p_from - p_to),
        ))
    }

    /// Moves every point to I at `t_end`; points outside the history are removed and counted.
    /// Points of one time (a spinning LiDAR's column) share one pose.
    pub fn deskew(
        &self,
        t_end: TimeNs,
        points: &mut Vec<SweepPoint>,
        rejected: &mut PointRejections,
    ) {
        let Some((r_end, p_end)) = self.pose_at(t_end) else {
            rejected.outside_history += points.len() as u64;
            points.clear();
            return;
        };
        let (r_end_t, mut cached) = (
            r_end.transpose(),
            None::<(TimeNs, Matrix3<f64>, Vector3<f64>)>,
        );
        let before = points.len();
        points.retain_mut(|q| {
            let (r, p) = match cached {
                Some((t, r, p)) if t == q.t => (r, p),
                _ => {
                    let Some((r, p)) = self.pose_at(q.t) else {
                        return false;
                    };
                    let rel = (r_end_t * r, r_end_t * (p - p_end));
                    cached = Some((q.t, rel.0, rel.1));
                    rel
                }
            };
            q.p = r * q.p + p;
            q.t = t_end;
            true
        });
        rejected.outside_history += (before - points.len()) as u64;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    /// A vehicle turning at a constant rate while driving forward: the chain reproduces the
    /// relative poses of the closed-form motion, and deskewing moves a point exactly there.
    #[test]
    fn relative_poses_of_a_constant_turn_and_exact_deskewing() {
        let (speed, rate) = (3.0, 0.5);
        let truth = |t: f64| NavState {
            p: Vector3::new((rate * t).sin(), 1.0 - (rate * t).cos(), 0.0) * (speed / rate),
            r: so3::exp(&Vector3::new(0.0, 0.0, rate * t)),
            v: Vector3::zeros(),
        };
        let step = 10_000_000i64;
        // 30 steps of 10 ms, then an interpolated relative pose.
        let mut h = PoseHistory::new(64);
        let mut prev = truth(0.0);
        h.push_step(0, &prev, &prev);
        for k in 1..=30 {
            let next = truth(k as f64 * 0.01);
            h.push_step(k * step, &prev, &next);
            prev = next;
        }
        let (t_from, t_to) = (0.053, 0.3);
        let (r, p) = h
            .relative((t_from * 1e9) as i64, (t_to * 1e9) as i64)
            .unwrap();
        let (a, b) = (truth(t_from), truth(t_to));
        let r_true = b.r.transpose() * a.r;
        let p_true = b.r.transpose() * (a.p - b.p);
        assert!((r - r_true).amax() < 1e-12);
        // Linear interpolation of the position inside a 10 ms step of a 6 m-radius turn.
        assert!((p - p_true).norm() < 2e-4, "{}", (p - p_true).norm());
        // A world point seen at t_from, deskewed to t_to, is where I at t_to sees it.
        let world = Vector3::new(8.0, 3.0, 1.0);
        let seen = a.r.transpose() * (world - a.p);
        let mut pts = vec![SweepPoint {
            p: seen,
            t: (t_from * 1e9) as i64,
            intensity: 0.0,
            returns: 1,
        }];
        let mut rej = PointRejections::default();
        h.deskew((t_to * 1e9) as i64, &mut pts, &mut rej);
        let expect = b.r.transpose() * (world - b.p);
        assert!((pts[0].p - expect).norm() < 2e-4);
        // Outside the history: removed and counted.
        let mut pts = vec![SweepPoint {
            p: seen,
            t: -5,
            intensity: 0.0,
            returns: 1,
        }];
        h.deskew((t_to * 1e9) as i64, &mut pts, &mut rej);
        assert!(pts.is_empty());
        assert_eq!(rej.outside_history, 1);
    }

    /// An update between two steps changes the absolute state, not the chain.
    #[test]
    fn updates_between_steps_do_not_enter_the_chain() {
        let nav = |x: f64, yaw: f64| NavState {
            p: Vector3::new(x, 0.0, 0.0),
            r: so3::exp(&Vector3::new(0.0, 0.0, yaw)),
            v: Vector3::zeros(),
        };
        let mut h = PoseHistory::new(8);
        h.push_step(0, &nav(0.0, 0.0), &nav(0.0, 0.0));
        h.push_step(10, &nav(0.0, 0.0), &nav(0.03, 0.0));
        // The filter corrects the state to x = 0.5 (a jump of 0.47 m) before the next step.
        h.push_step(20, &nav(0.5, 0.0), &nav(0.53, 0.0));
        let (_, p) = h.relative(0, 20).unwrap();
        assert!((p - Vector3::new(-0.06, 0.0, 0.0)).norm() < 1e-12, "{p}");
    }
}
