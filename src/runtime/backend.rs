//! The seam between the estimator thread and the (coming) backend thread (docs/architecture.md):
//! keyframes go out through a bounded queue, the correction `T_map_odom` comes back through a
//! lock-free single-value cell. The published pose is `T_map_odom · T_odom_body` (REP-105:
//! `odom` is continuous, `map` may jump when the backend corrects it).
//!
//! Until the backend lands the cell holds the identity and nobody takes the keyframes: the
//! queue fills and refuses the rest (counted, in the health service and the run summary).

use crate::estimator::Keyframe;
use arc_swap::ArcSwap;
use crossbeam_queue::ArrayQueue;
use nalgebra::Isometry3;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

/// `T_map_odom`, written by the backend, read by the estimator thread at IMU rate. A read is a
/// few atomic operations (no lock, no allocation); a write allocates on the backend's side.
pub struct MapOdomCell {
    t_map_odom: ArcSwap<Isometry3<f64>>,
}

impl Default for MapOdomCell {
    fn default() -> Self {
        Self {
            t_map_odom: ArcSwap::from_pointee(Isometry3::identity()),
        }
    }
}

impl MapOdomCell {
    pub fn get(&self) -> Isometry3<f64> {
        **self.t_map_odom.load()
    }
    pub fn set(&self, t_map_odom: Isometry3<f64>) {
        self.t_map_odom.store(Arc::new(t_map_odom));
    }
}

/// Keyframes from the estimator thread to the backend thread. Bounded; a full queue refuses
/// the newest keyframe (counted) rather than block the estimator.
pub struct KeyframeQueue {
    ring: ArrayQueue<Keyframe>,
    pub accepted: AtomicU64,
    pub refused: AtomicU64,
}

impl KeyframeQueue {
    pub fn new(capacity: usize) -> Arc<Self> {
        Arc::new(Self {
            ring: ArrayQueue::new(capacity.max(1)),
            accepted: AtomicU64::new(0),
            refused: AtomicU64::new(0),
        })
    }
    /// Estimator side: never blocks, never allocates (the keyframe is moved into the ring).
    pub fn offer(&self, k: Keyframe) -> bool {
        let ok = self.ring.push(k).is_ok();
        let counter = if ok { &self.accepted } else { &self.refused };
        counter.fetch_add(1, Ordering::Relaxed);
        ok
    }
    /// The estimator's keyframe sink (`Estimator::set_keyframe_sink`) that offers to this queue.
    pub fn sink(self: &Arc<Self>) -> Box<dyn FnMut(Keyframe) + Send> {
        let q = Arc::clone(self);
        Box::new(move |k| {
            q.offer(k);
        })
    }
    /// Backend side.
    pub fn take(&self) -> Option<Keyframe> {
        self.ring.pop()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    #[test]
    fn cell_starts_at_identity_and_takes_the_backends_correction() {
        let cell = MapOdomCell::default();
        assert_eq!(cell.get(), Isometry3::identity());
        let c = Isometry3::from_parts(
            Translation3::new(1.0, 2.0, 3.0),
            UnitQuaternion::from_euler_angles(0.0, 0.0, 0.1),
        );
        let reader = std::thread::scope(|s| {
            s.spawn(|| cell.set(c)).join().unwrap();
            s.spawn(|| cell.get()).join().unwrap()
        });
        assert_eq!(reader, c);
    }

    #[test]
    fn a_full_keyframe_queue_refuses_and_counts() {
        let q = KeyframeQueue::new(1);
        let k = |t| Keyframe {
            t,
            t_odom_body: Isometry3::identity(),
            covariance: nalgebra::Matrix6::identity(),
            points: vec![[1.0, 2.0, 3.0]],
            intensities: vec![10.0],
        };
        // Through the estimator's sink, as the estimator thread does.
        let mut sink = q.sink();
        sink(k(1));
        sink(k(2));
        sink(k(3));
        assert_eq!(q.accepted.load(Ordering::Relaxed), 1);
        assert_eq!(q.refused.load(Ordering::Relaxed), 2);
        assert_eq!(q.take().map(|k| k.t), Some(1), "the oldest is kept");
        assert!(q.take().is_none());
        sink(k(4));
        assert_eq!(q.take().map(|k| k.t), Some(4), "room again once taken");
    }
}
