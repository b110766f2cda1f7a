//! The backend thread and its seam with the estimator thread (docs/architecture.md): the
//! estimator's backend inputs (keyframes, tags heard, GNSS fixes) go out through a bounded queue,
//! the correction comes back through a lock-free single-value cell. The published pose is
//! `T_map_odom · T_odom_body` (REP-105: `odom` is continuous, `map` may jump when the backend
//! corrects it).
//!
//! The backend never holds up the estimator: a full queue refuses the input (counted, in the
//! health service and the run summary), and the estimator reads whatever correction the cell
//! holds.

use crate::backend::survey::Survey;
use crate::backend::{Backend, BackendCounters, BackendInput, Correction};
use crate::config::Config;
use crate::earth::{EnuFrame, Geodetic};
use anyhow::{Context, Result};
use arc_swap::ArcSwap;
use crossbeam_queue::ArrayQueue;
use nalgebra::Isometry3;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// The backend's correction, written by the backend, read by the estimator thread at IMU rate.
/// A read is a few atomic operations (no lock, no allocation); a write allocates on the
/// backend's side.
pub struct MapOdomCell {
    correction: ArcSwap<Correction>,
}

impl Default for MapOdomCell {
    fn default() -> Self {
        Self {
            correction: ArcSwap::from_pointee(Correction::identity()),
        }
    }
}

impl MapOdomCell {
    /// `T_map_odom`.
    pub fn get(&self) -> Isometry3<f64> {
        self.correction.load().t_map_odom
    }
    /// The whole correction (with the corrected keyframe's covariance).
    pub fn correction(&self) -> Correction {
        **self.correction.load()
    }
    pub fn set(&self, c: Correction) {
        self.correction.store(Arc::new(c));
    }
}

/// The backend's inputs from the estimator thread to the backend thread. Bounded; a full queue
/// refuses the newest input (counted) rather than block the estimator.
pub struct KeyframeQueue {
    ring: ArrayQueue<BackendInput>,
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
    /// Estimator side: never blocks, never allocates (the input is moved into the ring).
    pub fn offer(&self, k: BackendInput) -> bool {
        let ok = self.ring.push(k).is_ok();
        let counter = if ok { &self.accepted } else { &self.refused };
        counter.fetch_add(1, Ordering::Relaxed);
        ok
    }
    /// The estimator's backend sink (`Estimator::set_backend_sink`) that offers to this queue.
    pub fn sink(self: &Arc<Self>) -> Box<dyn FnMut(BackendInput) + Send> {
        let q = Arc::clone(self);
        Box::new(move |k| {
            q.offer(k);
        })
    }
    /// Backend side.
    pub fn take(&self) -> Option<BackendInput> {
        self.ring.pop()
    }
}

/// The targets' survey: the config's `[[target]]` tables and `backend.survey_file`.
pub fn survey_of(cfg: &Config) -> Result<Survey> {
    let frame = EnuFrame::new(cfg.origin_geodetic());
    let mut s = Survey::default();
    for t in &cfg.targets {
        let q = frame.to_enu(&Geodetic::from_degrees(
            t.latitude_deg,
            t.longitude_deg,
            t.height_m,
        ));
        s.insert(t.id, q, &format!("[[target]] id {}", t.id))?;
    }
    if let Some(path) = &cfg.backend.survey_file {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read the survey file {}", path.display()))?;
        s.add_csv(&text, &path.display().to_string(), &frame)?;
    }
    Ok(s)
}

/// The backend from a config (its switches, its survey).
pub fn backend_of(cfg: &Config) -> Result<Backend> {
    Ok(Backend::new(
        &cfg.backend,
        survey_of(cfg)?,
        cfg.target_detection.survey_sigma_m,
        cfg.enable.targets,
        cfg.enable.loops,
        cfg.enable.gnss,
    ))
}

/// What the backend thread has done, for the health report.
#[derive(Default)]
pub struct BackendStatus {
    pub counters: Mutex<BackendCounters>,
    pub corrections: AtomicU64,
}

/// Runs `backend` on the queue's inputs until `stop` (set once no more inputs come), taking
/// every input queued before it, publishing each correction in `cell`.
/// Polls the queue every few milliseconds when it is empty (keyframes come a few times a
/// second).
pub fn run_backend(
    mut backend: Backend,
    queue: Arc<KeyframeQueue>,
    cell: Arc<MapOdomCell>,
    status: Arc<BackendStatus>,
    stop: Arc<AtomicBool>,
    mut store: Option<super::map_store::MapStore>,
) -> Backend {
    loop {
        // Read before draining: once set, nothing more comes, so what this drain takes is all.
        let stopping = stop.load(Ordering::Acquire);
        let mut busy = false;
        while let Some(input) = queue.take() {
            busy = true;
            // Already in the restored map (a replayed log restarted before its end).
            if store.as_ref().is_some_and(|s| s.holds(&input)) {
                continue;
            }
            if let Some(c) = backend.handle(&input) {
                cell.set(c);
                status.corrections.fetch_add(1, Ordering::Relaxed);
            }
            // The map on disk: committed (synced) once this returns; a failure is counted and
            // logged, the backend goes on in memory.
            if let Some(s) = store.as_mut() {
                s.save(&input);
            }
        }
        if busy && let Ok(mut c) = status.counters.lock() {
            *c = backend.counters().clone();
        }
        if stopping {
            return backend;
        }
        if !busy {
            std::thread::sleep(Duration::from_millis(5));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::estimator::Keyframe;
    use nalgebra::{Translation3, UnitQuaternion};

    #[test]
    fn cell_starts_at_identity_and_takes_the_backends_correction() {
        let cell = MapOdomCell::default();
        assert_eq!(cell.get(), Isometry3::identity());
        let c = Isometry3::from_parts(
            Translation3::new(1.0, 2.0, 3.0),
            UnitQuaternion::from_euler_angles(0.0, 0.0, 0.1),
        );
        let correction = Correction {
            t_map_odom: c,
            ..Correction::identity()
        };
        let reader = std::thread::scope(|s| {
            s.spawn(|| cell.set(correction)).join().unwrap();
            s.spawn(|| cell.get()).join().unwrap()
        });
        assert_eq!(reader, c);
    }

    #[test]
    fn a_full_keyframe_queue_refuses_and_counts() {
        let q = KeyframeQueue::new(1);
        let k = |t| {
            BackendInput::Keyframe(Keyframe {
                t,
                t_odom_body: Isometry3::identity(),
                covariance: nalgebra::Matrix6::identity(),
                points: vec![[1.0, 2.0, 3.0]],
                intensities: vec![10.0],
                spheres: Vec::new(),
            })
        };
        let t_of = |i: Option<BackendInput>| match i {
            Some(BackendInput::Keyframe(k)) => Some(k.t),
            _ => None,
        };
        // Through the estimator's sink, as the estimator thread does.
        let mut sink = q.sink();
        sink(k(1));
        sink(k(2));
        sink(k(3));
        assert_eq!(q.accepted.load(Ordering::Relaxed), 1);
        assert_eq!(q.refused.load(Ordering::Relaxed), 2);
        assert_eq!(t_of(q.take()), Some(1), "the oldest is kept");
        assert!(q.take().is_none());
        sink(k(4));
        assert_eq!(t_of(q.take()), Some(4), "room again once taken");
    }
}
