//! The estimator thread's end of the view: a bounded queue of events to the view thread.
//!
//! Nothing here blocks or allocates per IMU sample: a pose is a fixed-size copy of the
//! published payload, decimated to `pose_rate_hz` by its measurement time, and only while a
//! sink (a client's subscription, a recording) wants it. Sweeps and the local map are copied
//! (allocated) at their own low rates, and only while their channels are subscribed. A full
//! queue drops the new event and counts it — the daemon never waits for the view; a replay
//! (`lossless`) waits, since nothing is at stake there but completeness.

use crate::estimator::Estimator;
use crate::estimator::lidar::SweepSnapshot;
use crate::runtime::payload::{DriverHealth, HealthPayload, PosePayload};
use crate::sensors::{GnssFix, TimeNs};
use crossbeam_queue::ArrayQueue;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};

/// What crosses from the estimator thread to the view thread. The reports travel inline (the
/// queue's slots are allocated once): boxing them would allocate on the estimator thread.
#[allow(clippy::large_enum_variant)]
pub enum Event {
    Pose(PosePayload),
    Health(HealthPayload),
    Sweep(Box<SweepSnapshot>),
    /// The local map's points in the frontend's frame (odom).
    LocalMap {
        t: TimeNs,
        points: Vec<[f32; 3]>,
    },
    Gnss(GnssFix),
}

/// Some channel has a sink: poses, health, GNSS are sent.
pub const WANT_ANY: u32 = 1;
/// The sweep, degeneracy or scene channel has a sink: sweeps are snapshot.
pub const WANT_SWEEP: u32 = 2;
/// The local map channel has a sink.
pub const WANT_MAP: u32 = 4;

/// Shared by both ends: what the sinks want (set by the view thread) and the counters.
#[derive(Debug, Default)]
pub struct ViewShared {
    pub wants: AtomicU32,
    /// Events queued, and dropped because the queue was full.
    pub queued: AtomicU64,
    pub dropped: AtomicU64,
    /// Messages logged to the channels (each goes to every subscribed sink).
    pub sent: AtomicU64,
    /// The server could not start, or the recording could not be written.
    pub errors: AtomicU64,
    /// WebSocket clients connected now.
    pub clients: AtomicU64,
    /// The estimator side has finished (no more events).
    pub closed: AtomicBool,
    /// The view thread has ended (a lossless tap stops waiting for it).
    pub ended: AtomicBool,
}

pub struct ViewTap {
    queue: Arc<ArrayQueue<Event>>,
    shared: Arc<ViewShared>,
    view_thread: std::thread::Thread,
    lossless: bool,
    pose_period_ns: i64,
    next_pose_t: TimeNs,
    map_period_ns: i64,
    next_map_t: TimeNs,
    sweep_points: usize,
    map_points: usize,
    snapshots_on: bool,
}

impl ViewTap {
    pub(super) fn new(
        queue: Arc<ArrayQueue<Event>>,
        shared: Arc<ViewShared>,
        view_thread: std::thread::Thread,
        cfg: &super::ViewConfig,
        lossless: bool,
    ) -> Self {
        Self {
            queue,
            shared,
            view_thread,
            lossless,
            pose_period_ns: (1e9 / cfg.pose_rate_hz) as i64,
            next_pose_t: TimeNs::MIN,
            map_period_ns: (1e9 / cfg.map_rate_hz) as i64,
            next_map_t: TimeNs::MIN,
            sweep_points: cfg.sweep_points,
            map_points: cfg.map_points,
            snapshots_on: false,
        }
    }

    fn wants(&self) -> u32 {
        self.shared.wants.load(Ordering::Relaxed)
    }

    /// The published pose, every `1 / pose_rate_hz` of measurement time.
    pub fn pose(&mut self, p: &PosePayload) {
        if self.wants() & WANT_ANY == 0 || p.t_ns < self.next_pose_t {
            return;
        }
        self.next_pose_t = p.t_ns.saturating_add(self.pose_period_ns);
        self.push(Event::Pose(*p));
    }

    /// A replay's pose (`minenav replay`: what the daemon would have published, T_map_body),
    /// as a payload with the fields the view shows.
    pub fn replay_pose(&mut self, t: TimeNs, t_map_body: &nalgebra::Isometry3<f64>, status: u32) {
        if self.wants() & WANT_ANY == 0 || t < self.next_pose_t {
            return;
        }
        let (p, q) = (
            t_map_body.translation.vector,
            t_map_body.rotation.quaternion(),
        );
        let payload = PosePayload {
            version: crate::runtime::payload::PAYLOAD_VERSION,
            status,
            seq: 0,
            t_ns: t,
            position_m: [p.x, p.y, p.z],
            geodetic: [0.0; 3],
            quaternion_xyzw: [q.i, q.j, q.k, q.w],
            velocity_mps: [0.0; 3],
            angular_rate_rad_s: [0.0; 3],
            covariance: [0.0; 36],
            instance_id: 0,
        };
        self.pose(&payload);
    }

    pub fn health(&mut self, h: &HealthPayload) {
        if self.wants() & WANT_ANY != 0 {
            self.push(Event::Health(*h));
        }
    }

    pub fn gnss(&mut self, g: &GnssFix) {
        if self.wants() & WANT_ANY != 0 {
            self.push(Event::Gnss(*g));
        }
    }

    /// After an IMU sample at `t`: the sweep it may have finished, the local map when due.
    /// Turns the estimator's sweep snapshots on and off as the sinks come and go.
    pub fn after_imu(&mut self, est: &mut Estimator, t: TimeNs) {
        let wants = self.wants();
        let on = wants & WANT_SWEEP != 0;
        if on != self.snapshots_on {
            est.snapshot_sweeps(on.then_some(self.sweep_points));
            self.snapshots_on = on;
        }
        if on && let Some(s) = est.take_sweep_snapshot() {
            self.push(Event::Sweep(s));
        }
        if wants & WANT_MAP != 0 && t >= self.next_map_t {
            self.next_map_t = t.saturating_add(self.map_period_ns);
            if let Some(points) = est.local_map_points(self.map_points) {
                self.push(Event::LocalMap { t, points });
            }
        }
    }

    fn push(&self, mut e: Event) {
        loop {
            match self.queue.push(e) {
                Ok(()) => {
                    self.shared.queued.fetch_add(1, Ordering::Relaxed);
                    self.view_thread.unpark();
                    return;
                }
                Err(back) if self.lossless && !self.shared.ended.load(Ordering::Acquire) => {
                    e = back;
                    self.view_thread.unpark();
                    std::thread::yield_now();
                }
                Err(_) => {
                    self.shared.dropped.fetch_add(1, Ordering::Relaxed);
                    return;
                }
            }
        }
    }

    /// The view's line in the health report (a driver slot of kind `VIEW`).
    pub fn report(&self) -> DriverHealth {
        view_report(&self.shared)
    }
}

/// The view's counters as a health report's driver slot: `queued`, `queue_dropped` (the
/// estimator → view queue was full), `frames_good` (messages logged to the channels),
/// `device_errors` (the server could not start, the recording could not be written).
pub fn view_report(s: &ViewShared) -> DriverHealth {
    DriverHealth {
        kind: crate::runtime::payload::kind::VIEW,
        frames_good: s.sent.load(Ordering::Relaxed),
        device_errors: s.errors.load(Ordering::Relaxed),
        queued: s.queued.load(Ordering::Relaxed),
        queue_dropped: s.dropped.load(Ordering::Relaxed),
        last_data_age_ns: -1,
        ..DriverHealth::default()
    }
}

impl Drop for ViewTap {
    fn drop(&mut self) {
        self.shared.closed.store(true, Ordering::Release);
        self.view_thread.unpark();
    }
}
