//! The estimator thread: takes measurements from the drivers' queues, merges them in time order,
//! runs the estimator, and hands each pose to the publisher.
//!
//! The merge is IMU-clocked: every other measurement waits in the reorder buffer
//! ([`crate::merge`]) until the first IMU sample after it is processed, so the estimator sees
//! time order, and an IMU sample is never held back waiting for a slower sensor (that would put
//! the slower sensor's latency on every pose). A measurement older than the last IMU sample (a
//! LiDAR scan is stamped with its first point and arrives after its sweep) is handed on at
//! once and counted as `merge_late`.
//!
//! Nothing here blocks on I/O or locks, or allocates per IMU sample: the queues and the reorder
//! buffer are fixed rings, the pose goes into shared memory. When every queue is empty the
//! thread parks until a driver wakes it.

use super::Wiring;
use super::backend::{KeyframeQueue, MapOdomCell};
use super::payload::{DriverHealth, HealthPayload, MAX_DRIVERS, PosePayload, kind};
use super::published::{PublishedPose, status};
use super::queue::{Receiver, Wake};
use crate::earth::EnuFrame;
use crate::estimator::{Estimator, PoseEstimate};
use crate::merge::ReorderBuffer;
use crate::sensors::{Measurement, TimeNs};
use minenav_drivers::health::Health;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

/// Where poses and health reports go (iceoryx2 in the daemon; a recorder in tests).
pub trait PoseSink {
    fn pose(&mut self, p: &PosePayload);
    fn health(&mut self, h: &HealthPayload);
}

/// One driver as the estimator thread sees it.
pub struct DriverLink {
    pub rx: Receiver,
    /// `payload::kind::*`.
    pub kind: u32,
    pub index: u32,
    pub health: Arc<Health>,
    /// No data for longer than this clears the sensor's `_OK` status bit.
    pub stale_after: Duration,
    last_data: Option<Instant>,
}

impl DriverLink {
    pub fn new(
        rx: Receiver,
        kind: u32,
        index: u32,
        health: Arc<Health>,
        stale_after: Duration,
    ) -> Self {
        Self {
            rx,
            kind,
            index,
            health,
            stale_after,
            last_data: None,
        }
    }

    fn fresh(&self, now: Instant) -> bool {
        self.last_data
            .is_some_and(|t| now.duration_since(t) <= self.stale_after)
    }

    fn report(&self, now: Instant) -> DriverHealth {
        let h = self.health.snapshot();
        let q = self.rx.stats();
        DriverHealth {
            kind: self.kind,
            index: self.index,
            frames_good: h.frames_good,
            bad_crc: h.bad_crc,
            resyncs: h.resyncs,
            gaps: h.gaps,
            late: h.late,
            bad_frame: h.bad_frame,
            device_errors: h.device_errors,
            foreign_packets: h.foreign,
            reconnects: h.reconnects,
            rejected: h.rejected,
            queued: q.pushed.load(Ordering::Relaxed),
            queue_dropped: q.dropped_oldest.load(Ordering::Relaxed),
            queue_full_waits: q.full_waits.load(Ordering::Relaxed),
            last_data_age_ns: self
                .last_data
                .map_or(-1, |t| now.duration_since(t).as_nanos() as i64),
        }
    }
}

fn kind_bits(kind: u32) -> (u32, u32) {
    match kind {
        kind::IMU => (status::IMU_OK, status::IMU_CONFIGURED),
        kind::WHEEL => (status::WHEEL_OK, status::WHEEL_CONFIGURED),
        kind::LIDAR => (status::LIDAR_OK, status::LIDAR_CONFIGURED),
        kind::UWB => (status::UWB_OK, status::UWB_CONFIGURED),
        kind::GNSS => (status::GNSS_OK, status::GNSS_CONFIGURED),
        _ => (0, 0),
    }
}

/// What the rest of the daemon (systemd notifications, the watchdog, tests) can see of the
/// estimator thread's progress.
#[derive(Debug, Default)]
pub struct Progress {
    pub poses: AtomicU64,
    pub aligned: AtomicBool,
    /// Time of the last IMU sample processed, ns.
    pub last_imu_t: std::sync::atomic::AtomicI64,
    /// The thread has ended (all sources finished, or stop).
    pub finished: AtomicBool,
    /// Status bits of the last pose published.
    pub status: std::sync::atomic::AtomicU32,
    /// IMU samples the estimator has taken (whether or not they gave a pose: while aligning
    /// without a known start position none do).
    pub imu_samples: AtomicU64,
}

/// How often the health service publishes.
const HEALTH_PERIOD: Duration = Duration::from_secs(1);
/// IMU samples taken in one go before the other queues are looked at again.
const IMU_BATCH: usize = 64;
/// Without IMU for this long, measurements waiting in the merge are released anyway.
const IMU_SILENCE: Duration = Duration::from_millis(500);
/// Entries of the reorder buffer (far more than waits between two IMU samples).
const MERGE_CAPACITY: usize = 4096;
/// After the IMU driver refused a reading (flagged invalid, out of range) the poses stay
/// DEGRADED this long: the held samples are a guess.
const IMU_REJECT_HOLD: Duration = Duration::from_secs(1);

pub struct EstimatorLoop {
    estimator: Estimator,
    frame: EnuFrame,
    imu: DriverLink,
    others: Vec<DriverLink>,
    merge: ReorderBuffer,
    cell: Arc<MapOdomCell>,
    keyframes: Arc<KeyframeQueue>,
    progress: Arc<Progress>,
    stop: Arc<AtomicBool>,
    seq: u64,
    merge_late: u64,
    last_imu_t: TimeNs,
    last_imu_host: Instant,
    last_status: u32,
    health: HealthPayload,
    instance_id: u64,
    /// Where the navigation state goes once per second (the state writer's slot).
    state: Option<super::state_file::Slot>,
    /// The IMU driver's `rejected` count as last seen, and when it last grew.
    imu_rejected: u64,
    imu_rejected_at: Option<Instant>,
    /// The live view's end of its queue (`runtime::view`), when it runs.
    view: Option<super::view::ViewTap>,
    /// The recorder's end: every measurement goes there once the estimator has used it.
    record: Option<super::recorder::RecordTap>,
}

impl EstimatorLoop {
    /// The loop over `wiring`'s shared handles: the correction cell it reads, the keyframe
    /// queue the estimator's keyframes go to, the progress it reports, the stop flag.
    pub fn new(
        estimator: Estimator,
        frame: EnuFrame,
        imu: DriverLink,
        others: Vec<DriverLink>,
        wiring: &Wiring,
    ) -> Self {
        let mut estimator = estimator;
        // Consumers see the vehicle while it aligns (the start pose, flagged aligning); the
        // back-filled static poses that follow the alignment are past and not published.
        estimator.set_provisional_poses(true);
        // The sink runs on this thread: it only moves the input into the bounded queue
        // (a full one refuses and counts, it never waits for the backend).
        estimator.set_backend_sink(wiring.keyframes.sink());
        Self {
            estimator,
            frame,
            imu,
            others,
            merge: ReorderBuffer::with_capacity(MERGE_CAPACITY),
            cell: Arc::clone(&wiring.cell),
            keyframes: Arc::clone(&wiring.keyframes),
            progress: Arc::clone(&wiring.progress),
            stop: Arc::clone(&wiring.stop),
            seq: 0,
            merge_late: 0,
            last_imu_t: TimeNs::MIN,
            last_imu_host: Instant::now(),
            last_status: 0,
            health: HealthPayload {
                instance_id: wiring.instance_id,
                ..HealthPayload::default()
            },
            instance_id: wiring.instance_id,
            state: wiring.state.clone(),
            imu_rejected: 0,
            imu_rejected_at: None,
            view: None,
            record: None,
        }
    }

    /// Records every measurement the estimator consumes, in that order, through `tap`.
    pub fn record_into(&mut self, tap: super::recorder::RecordTap) {
        self.record = Some(tap);
    }

    /// A measurement other than the IMU's to the estimator, then to the recorder (moved: no
    /// copy, no allocation).
    fn consume(&mut self, m: Measurement) {
        self.estimator.handle(&m, &mut |_| {});
        if let Some(r) = &self.record {
            r.offer(m);
        }
    }

    /// Feeds the live view: decimated pose copies, sweeps and the map while subscribed, the
    /// health report, GNSS fixes (never waiting for it in the daemon).
    pub fn with_view(mut self, tap: super::view::ViewTap) -> Self {
        self.view = Some(tap);
        self
    }

    /// Runs until every source has ended or `stop` is set; returns the estimator.
    pub fn run(mut self, sink: &mut dyn PoseSink, wake: &Wake) -> Estimator {
        wake.register_current();
        let mut next_health = Instant::now();
        loop {
            let now = Instant::now();
            let mut busy = false;
            for i in 0..self.others.len() {
                while let Some(m) = self.others[i].rx.pop() {
                    busy = true;
                    self.others[i].last_data = Some(now);
                    self.feed_other(m);
                }
            }
            for _ in 0..IMU_BATCH {
                let Some(m) = self.imu.rx.pop() else { break };
                busy = true;
                self.imu.last_data = Some(now);
                self.last_imu_host = now;
                self.progress.imu_samples.fetch_add(1, Ordering::Relaxed);
                self.on_imu(m, sink, now);
            }
            if now >= next_health {
                self.publish_health(sink, now);
                self.save_state();
                next_health = now + HEALTH_PERIOD;
            }
            if busy {
                continue;
            }
            if self.stop.load(Ordering::Relaxed)
                || (self.imu.rx.finished() && self.others.iter().all(|l| l.rx.finished()))
            {
                break;
            }
            if !self.merge.is_empty() && now.duration_since(self.last_imu_host) > IMU_SILENCE {
                let limit = self
                    .merge
                    .newest()
                    .saturating_sub(IMU_SILENCE.as_nanos() as i64);
                while let Some(m) = self.merge.pop_until(limit) {
                    self.consume(m);
                }
            }
            std::thread::park_timeout(Duration::from_millis(50));
        }
        while let Some(m) = self.merge.pop_any() {
            self.consume(m);
        }
        self.publish_health(sink, Instant::now());
        self.save_state();
        self.progress.finished.store(true, Ordering::Release);
        self.estimator
    }

    /// Hands the writer a copy of the navigation state (no allocation, no I/O here).
    fn save_state(&self) {
        let (Some(slot), Some(f)) = (&self.state, self.estimator.filter()) else {
            return;
        };
        if self.last_imu_t == TimeNs::MIN || !f.healthy() {
            return;
        }
        if let Ok(mut s) = slot.lock() {
            *s = Some(crate::estimator::Resume::of(f, self.last_imu_t));
        }
    }

    fn feed_other(&mut self, m: Measurement) {
        if matches!(m, Measurement::Truth(_)) {
            return;
        }
        if let (Measurement::Gnss(g), Some(v)) = (&m, &mut self.view) {
            v.gnss(g);
        }
        if m.time() <= self.last_imu_t || self.merge.is_late(m.time()) {
            self.merge_late += 1;
            self.consume(m);
        } else if let Some(early) = self.merge.push(m) {
            self.consume(early);
        }
    }

    fn on_imu(&mut self, m: Measurement, sink: &mut dyn PoseSink, now: Instant) {
        let Measurement::Imu(s) = m else {
            self.feed_other(m);
            return;
        };
        while let Some(x) = self.merge.pop_until(s.t) {
            self.consume(x);
        }
        let mut estimate: Option<PoseEstimate> = None;
        self.estimator
            .handle(&Measurement::Imu(s), &mut |e| estimate = Some(*e));
        if let Some(r) = &self.record {
            r.offer(Measurement::Imu(s));
        }
        self.last_imu_t = self.last_imu_t.max(s.t);
        let Some(e) = estimate else { return };
        let bits = self.sensor_bits(now);
        let correction = self.cell.correction();
        let mut p = PublishedPose::from_estimator(
            &e,
            &self.estimator,
            &self.frame,
            &s.gyro,
            &correction.t_map_odom,
            self.seq,
            bits,
        );
        p.apply_backend(&correction);
        p.instance_id = self.instance_id;
        if self.imu_degraded(now) && p.status & status::NAVIGATING != 0 {
            p.status |= status::DEGRADED;
        }
        self.seq += 1;
        self.last_status = p.status;
        self.progress.status.store(p.status, Ordering::Relaxed);
        let payload = PosePayload::from_pose(&p);
        sink.pose(&payload);
        if let Some(v) = &mut self.view {
            v.pose(&payload);
            v.after_imu(&mut self.estimator, s.t);
        }
        self.progress.poses.fetch_add(1, Ordering::Relaxed);
        self.progress.aligned.store(e.aligned, Ordering::Relaxed);
        self.progress.last_imu_t.store(s.t, Ordering::Relaxed);
    }

    /// Whether the IMU driver refused a reading within [`IMU_REJECT_HOLD`] (one atomic load).
    fn imu_degraded(&mut self, now: Instant) -> bool {
        let r = self.imu.health.rejected.load(Ordering::Relaxed);
        if r != self.imu_rejected {
            self.imu_rejected = r;
            self.imu_rejected_at = Some(now);
        }
        self.imu_rejected_at
            .is_some_and(|t| now.duration_since(t) <= IMU_REJECT_HOLD)
    }

    /// `_CONFIGURED` for every kind with a driver; `_OK` only if every driver of that kind
    /// is fresh (one dead LiDAR of two clears `LIDAR_OK`, and so degrades the pose).
    fn sensor_bits(&self, now: Instant) -> u32 {
        let (mut bits, mut stale) = (0, 0);
        for l in std::iter::once(&self.imu).chain(self.others.iter()) {
            let (ok, configured) = kind_bits(l.kind);
            bits |= configured;
            if l.fresh(now) {
                bits |= ok;
            } else {
                stale |= ok;
            }
        }
        bits & !stale
    }

    fn publish_health(&mut self, sink: &mut dyn PoseSink, now: Instant) {
        let h = &mut self.health;
        h.seq += 1;
        h.t_ns = wall_ns();
        h.status = self.last_status;
        h.poses = self.seq;
        h.merge_late = self.merge_late;
        h.set_counters(&self.estimator.counters());
        h.keyframes = self.keyframes.accepted.load(Ordering::Relaxed);
        h.keyframes_refused = self.keyframes.refused.load(Ordering::Relaxed);
        let links = std::iter::once(&self.imu).chain(self.others.iter());
        let mut count = 0;
        for (slot, l) in h.drivers.iter_mut().zip(links.take(MAX_DRIVERS)) {
            *slot = l.report(now);
            count += 1;
        }
        if let (Some(v), Some(slot)) = (&self.view, h.drivers.get_mut(count)) {
            *slot = v.report();
            count += 1;
        }
        if let (Some(r), Some(slot)) = (&self.record, h.drivers.get_mut(count)) {
            *slot = r.report();
            count += 1;
        }
        h.driver_count = count as u64;
        sink.health(h);
        if let Some(v) = &mut self.view {
            v.health(h);
        }
    }
}

/// Host wall time, ns since the Unix epoch.
pub fn wall_ns() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as i64)
}
