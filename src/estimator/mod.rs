//! The frontend estimator: takes measurements in time order, aligns at rest, then runs the
//! error-state filter — INS propagation, wheel + non-holonomic updates, LiDAR point-to-plane
//! updates on the local map, ZUPT — and gives one pose per IMU sample.
//!
//! Two phases ([`alignment`] while standing, then navigating) and one module per measurement
//! kind ([`wheel`], [`lidar`]). Every update is applied at its measurement's own time: a wheel
//! interval's end or a sweep's end lies between two IMU samples, so the filter is propagated
//! to it on the interpolated sample, updated, and propagated on to the next sample.
//!
//! No pose is given with a position the filter does not know: the static period's poses are
//! given when the alignment ends, back-filled with its result and flagged so; live, with a
//! configured start, provisional poses (the start pose, flagged aligning) come before them.
//!
//! Bad input is counted and logged once per kind, never a panic or a NaN in the state:
//! non-finite or out-of-order IMU samples are dropped, gaps are bridged by holding the last
//! sample, wheel counters that jump are rejected, wheel speeds that fail the χ² gate (slip) are
//! rejected, bad scans are skipped (see [`lidar`]), and a filter that diverges goes back to its
//! last good state.

mod alignment;
pub mod lidar;
pub mod map_lock;
pub mod saved_map;
pub mod target_fix;
mod wheel;

use crate::backend::{BackendInput, GnssObservation};
use crate::config::Config;
use crate::earth::{EnuFrame, Geodetic};
use crate::filter::wheel::{TickRejection, WheelOdometer, WheelSpeed};
use crate::filter::zupt::{ZeroVelocity, ZeroVelocityDetector};
use crate::filter::{Eskf, UpdateOutcome, interpolate_sample};
use crate::sensors::{
    GnssFix, ImuSample, LidarScan, Measurement, TargetBeacon, TimeNs, WheelTicks,
};
use alignment::Alignment;
pub use alignment::{RESUME_DIM, Resume};
use anyhow::Result;
use lidar::{LidarOdometry, ScanReport};
use nalgebra::{Isometry3, Matrix3, Matrix6, Translation3, UnitQuaternion, Vector3};
use serde::Serialize;
use std::collections::VecDeque;
use wheel::WheelGate;

pub use lidar::{Keyframe, ScanTiming};

/// Status bits of a pose (also what the daemon publishes).
pub mod status {
    /// Standing for the static alignment: the pose is the start pose.
    pub const ALIGNING: u32 = 1 << 0;
    /// Aligned; the filter runs.
    pub const NAVIGATING: u32 = 1 << 1;
    /// An aiding sensor the configuration expects is missing or refused (LiDAR without an
    /// accepted sweep for `lidar_odometry.timeout_s`, wheels refused by the gate for longer).
    pub const DEGRADED: u32 = 1 << 2;
    /// The last sweep had weak directions (along a featureless roadway).
    pub const LIDAR_DEGENERATE: u32 = 1 << 3;
    /// Given after the fact: a static-period pose sent once the start position was known.
    pub const BACKFILLED: u32 = 1 << 4;
    /// Aligning, but the vehicle moves (IMU or wheels): the static period waits for
    /// standstill (`alignment.rs`).
    pub const NOT_STILL: u32 = 1 << 5;
    /// Navigating from a state saved before a restart, not from an alignment.
    pub const RESUMED: u32 = 1 << 6;
    /// Localizing: the saved map holds the vehicle (`estimator::map_lock`).
    pub const MAP_LOCKED: u32 = 1 << 7;
}

/// What the estimator says about each IMU instant.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PoseEstimate {
    pub t: TimeNs,
    /// T_G_I.
    pub pose: Isometry3<f64>,
    pub velocity: Vector3<f64>,
    /// Bias-corrected angular rate of I relative to G, in I, rad/s.
    pub angular_rate: Vector3<f64>,
    /// Covariance of the pose error in G [δp (G, m), δθ (I, rad)]: the error state's first block
    /// plus the local map's start offset (`Eskf::pose_covariance`).
    pub covariance: Matrix6<f64>,
    /// [`status`] bits.
    pub status: u32,
    pub aligned: bool,
}

/// Counted events (written to the replay's summary; later published as health).
#[derive(Clone, Debug, Default, Serialize, PartialEq)]
pub struct Counters {
    pub imu_samples: u64,
    pub imu_non_finite: u64,
    pub imu_out_of_order: u64,
    pub imu_duplicate: u64,
    pub imu_gaps_bridged: u64,
    pub wheel_updates: u64,
    pub wheel_rejected_gate: u64,
    /// Times the gate rejected the wheels for longer than `wheel.gate_recovery_s` and the
    /// filter's pose and velocity covariance was inflated instead.
    pub wheel_gate_recoveries: u64,
    pub wheel_rejected_jump: u64,
    pub wheel_rejected_gap: u64,
    pub wheel_out_of_order: u64,
    pub wheel_failed: u64,
    pub zupt_updates: u64,
    pub filter_resets: u64,
    pub gnss_fixes_used: u64,
    pub gnss_fixes_ignored: u64,
    /// Scans not used for odometry (LiDAR disabled, or during alignment without targets).
    pub lidar_scans_unused: u64,
    /// Scans from a LiDAR the config does not list.
    pub lidar_unknown_sensor: u64,
    pub beacons_unused: u64,
    /// Beacons whose broadcast position disagrees with the configured survey by more than
    /// `target_detection.association_gate_m` (the survey is used).
    pub beacon_survey_mismatch: u64,
    /// Beacons with a non-finite position.
    pub beacon_invalid: u64,
    /// Spheres detected in the scans of the static period.
    pub target_detections: u64,
    /// Static periods restarted because the IMU or the wheels showed motion.
    pub alignment_restarts: u64,
    /// Bright clusters the detector did not take as targets, by reason.
    pub target_rejections: crate::targets::DetectorRejections,
    /// The LiDAR frontend's own counters.
    pub lidar: lidar::LidarCounters,
    /// Localizing: the lock to the saved map.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub localize: Option<map_lock::LockCounters>,
    /// Localizing with targets: their corrections and relocalizations.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub localize_targets: Option<target_fix::TargetFixCounters>,
}

/// Where the start position came from (replay's summary.json).
#[derive(Clone, Debug, Default, Serialize, PartialEq)]
pub struct StartReport {
    /// "configured", "gnss" or "target".
    pub source: String,
    pub position_m: [f64; 3],
    /// 1σ per axis, m.
    pub sigma_m: [f64; 3],
    /// Targets used (source "target").
    pub target_ids: Vec<u32>,
    /// Source "target": spheres seen often enough, spheres left out as intermittent, tags heard.
    pub spheres_seen: usize,
    pub spheres_intermittent: usize,
    pub tags_heard: Vec<u32>,
    /// Why the configured source could not be used, if it could not.
    pub fallback: Option<String>,
}

/// Kinds of bad input already logged: log once, count always.
#[derive(Default)]
pub struct Logged(u32);

impl Logged {
    pub fn once(&mut self, kind: u32, msg: &str) {
        if self.0 & kind == 0 {
            self.0 |= kind;
            tracing::warn!("{msg} (counted; logged once)");
        }
    }
}

const LOG_NAN: u32 = 1;
const LOG_ORDER: u32 = 2;
const LOG_GAP: u32 = 4;
const LOG_SLIP: u32 = 8;
const LOG_JUMP: u32 = 16;
const LOG_MOVED: u32 = 32;
const LOG_RECOVERY: u32 = 64;
const LOG_LIDAR_NAME: u32 = 128;
const LOG_SURVEY: u32 = 256;
const LOG_BEACON: u32 = 512;
pub(crate) const LOG_LIDAR_ORDER: u32 = 1024;
pub(crate) const LOG_LIDAR_UNREGISTERED: u32 = 2048;

/// ZUPT at most this often while stopped: the updates are strongly correlated at IMU rate.
pub(crate) const ZUPT_PERIOD_NS: i64 = 100_000_000;

enum Phase {
    Aligning(Box<Alignment>),
    Navigating(Box<Navigation>),
}

/// The navigating phase: the filter, where it is in time, and the updates waiting for it.
struct Navigation {
    filter: Eskf,
    /// The sample the filter was last propagated to (interpolated at a measurement's time).
    at: ImuSample,
    /// Wheel speeds waiting for the IMU to pass their stamps (fixed capacity).
    wheels: VecDeque<WheelSpeed>,
    last_zupt: TimeNs,
}

const WHEEL_QUEUE: usize = 8;

pub struct Estimator {
    cfg: Config,
    frame: EnuFrame,
    phase: Phase,
    last_imu: Option<ImuSample>,
    odometer: WheelOdometer,
    detector: ZeroVelocityDetector,
    gate: WheelGate,
    lidar: Option<LidarOdometry>,
    counters: Counters,
    start: Option<StartReport>,
    /// Radius the detector fits (the surveyed targets' mean, 0.15 m without a survey).
    target_radius: f64,
    /// Give provisional poses while aligning (see [`Estimator::set_provisional_poses`]).
    provisional_poses: bool,
    /// Keyframes, tags heard and GNSS fixes while navigating, for the backend.
    backend_sink: Option<Box<dyn FnMut(BackendInput) + Send>>,
    logged: Logged,
    /// A saved state to navigate from at the next IMU sample ([`Estimator::resume_from`]).
    resume: Option<Resume>,
    resumed: bool,
}

impl Estimator {
    pub fn new(cfg: &Config) -> Result<Self> {
        let frame = EnuFrame::new(cfg.origin_geodetic());
        let window = (cfg.filter.zupt_window_s * cfg.imu.rate_hz)
            .round()
            .max(2.0) as usize;
        let mut lidar = (cfg.enable.lidar && !cfg.lidars.is_empty())
            .then(|| LidarOdometry::new(cfg))
            .transpose()?;
        if cfg.mode.localizes() {
            let Some(l) = &mut lidar else {
                anyhow::bail!("[mode] kind = \"localize\" needs a [[lidar]] and enable.lidar");
            };
            let dir = crate::localize::map_source(cfg)?;
            let points = crate::localize::saved_map_points(&dir, cfg)?;
            tracing::info!(
                "localizing on the saved map {} ({} points)",
                dir.display(),
                points.len()
            );
            // Localizing, the spheres and tags go to the frontend (no backend runs).
            let radius = target_radius(cfg);
            let targets = cfg.enable.targets.then(|| target_fix::TargetFixConfig {
                window_ns: (cfg.backend.beacon_window_s * 1e9) as i64,
                gate_chi2: cfg.backend.target_gate_chi2,
                association_gate_m: cfg.target_detection.association_gate_m,
                survey_sigma_m: cfg.target_detection.survey_sigma_m,
                merge_m: 2.0 * radius,
            });
            if targets.is_some() {
                l.detect_targets(cfg.target_detection.clone(), radius);
            }
            l.localize_on(&points, &cfg.mode, targets);
        }
        Ok(Self {
            gate: WheelGate::new(cfg)?,
            frame,
            phase: Phase::Aligning(Box::new(Alignment::new(Self::static_capacity(cfg), cfg))),
            last_imu: None,
            odometer: WheelOdometer::new(&cfg.wheel),
            detector: ZeroVelocityDetector::new(
                window,
                cfg.filter.zupt_gyro_threshold,
                cfg.filter.zupt_accel_threshold,
            ),
            lidar,
            counters: Counters::default(),
            start: None,
            target_radius: target_radius(cfg),
            provisional_poses: false,
            backend_sink: None,
            logged: Logged::default(),
            resume: None,
            resumed: false,
            cfg: cfg.clone(),
        })
    }

    /// Navigates from a state saved before a restart (from the next IMU sample on, flagged
    /// RESUMED) instead of aligning. Ignored once aligned.
    pub fn resume_from(&mut self, r: Resume) {
        if matches!(self.phase, Phase::Aligning(_)) {
            self.resume = Some(r);
        }
    }

    /// Whether the navigation was resumed from a saved state.
    pub fn resumed(&self) -> bool {
        self.resumed
    }

    /// Live use: while aligning with a configured start, give a pose per sample — the start
    /// position and the attitude of the means so far, flagged aligning — so that consumers see
    /// the vehicle before it is aligned. Either way, the static period's poses are given again,
    /// back-filled with the final alignment, when it ends (all a replay writes).
    pub fn set_provisional_poses(&mut self, on: bool) {
        self.provisional_poses = on;
    }

    fn static_capacity(cfg: &Config) -> usize {
        (cfg.alignment.static_duration_s * cfg.imu.rate_hz * 1.2) as usize + 16
    }

    /// The LiDAR's local map (points in the map's frame), if the LiDAR is on.
    pub fn lidar_map(&self) -> Option<&crate::lidar::VoxelMap> {
        self.lidar.as_ref().map(|l| l.map())
    }

    /// The live view: a snapshot of every processed sweep with at most `budget` points
    /// ([`Estimator::take_sweep_snapshot`]); `None` stops.
    pub fn snapshot_sweeps(&mut self, budget: Option<usize>) {
        if let Some(l) = &mut self.lidar {
            l.snapshot_sweeps(budget);
        }
    }

    /// The newest sweep's snapshot since the last call (no allocation when there is none).
    pub fn take_sweep_snapshot(&mut self) -> Option<Box<lidar::SweepSnapshot>> {
        self.lidar.as_mut().and_then(|l| l.take_snapshot())
    }

    /// The local map's points in the frontend's frame (odom; the map's own frame moved by the
    /// filter's estimate of its drift), at most `budget` of them by an even stride. `None`
    /// before the filter runs, without LiDAR, or while the map is empty.
    pub fn local_map_points(&self, budget: usize) -> Option<Vec<[f32; 3]>> {
        let (map, f) = (self.lidar_map()?, self.filter()?);
        if map.is_empty() {
            return None;
        }
        let stride = map.point_count().div_ceil(budget.max(1)).max(1);
        Some(
            map.points()
                .step_by(stride)
                .map(|q| {
                    let p = f.x.map.to_g(&q);
                    [p.x as f32, p.y as f32, p.z as f32]
                })
                .collect(),
        )
    }

    pub fn counters(&self) -> Counters {
        let mut c = self.counters.clone();
        if let Phase::Navigating(n) = &self.phase {
            c.filter_resets = n.filter.resets();
        }
        if let Some(l) = &self.lidar {
            c.lidar = l.counters().clone();
            c.localize = l.lock_counters().cloned();
            c.localize_targets = l.target_fix_counters().cloned();
        }
        c
    }

    /// Where the start position came from, once aligned.
    pub fn start_report(&self) -> Option<&StartReport> {
        self.start.as_ref()
    }

    pub fn is_aligned(&self) -> bool {
        matches!(self.phase, Phase::Navigating(_))
    }

    /// The filter, once aligned.
    pub fn filter(&self) -> Option<&Eskf> {
        match &self.phase {
            Phase::Navigating(n) => Some(&n.filter),
            Phase::Aligning(_) => None,
        }
    }

    /// From now on the backend's inputs go to `sink`: the keyframes (with the spheres seen in
    /// them, when targets are on), and while navigating the tags heard and the GNSS fixes. The
    /// sink runs on the estimator's thread and must not block.
    pub fn set_backend_sink(&mut self, sink: Box<dyn FnMut(BackendInput) + Send>) {
        // Localizing adds nothing to the map: no keyframes, no backend inputs.
        if self.cfg.mode.localizes() {
            return;
        }
        let targets = self.cfg.enable.targets && self.cfg.runs_backend();
        if let Some(l) = &mut self.lidar {
            l.want_keyframes(true);
            if targets {
                l.detect_targets(self.cfg.target_detection.clone(), self.target_radius);
            }
        }
        self.backend_sink = Some(sink);
    }

    fn to_backend(&mut self, input: BackendInput) {
        if let Some(sink) = &mut self.backend_sink {
            sink(input);
        }
    }

    /// Keeps a report and the stage timings of every sweep (replay's degeneracy.jsonl and
    /// timing.json); off by default so a daemon running for weeks does not grow.
    pub fn collect_scan_reports(&mut self, on: bool) {
        if let Some(l) = &mut self.lidar {
            l.collect_reports(on);
        }
    }

    /// The sweep reports collected since the last call.
    pub fn take_scan_reports(&mut self) -> Vec<ScanReport> {
        self.lidar
            .as_mut()
            .map_or_else(Vec::new, |l| l.take_reports())
    }

    /// Feeds one measurement; `out` receives the poses it gives.
    pub fn handle(&mut self, m: &Measurement, out: &mut dyn FnMut(&PoseEstimate)) {
        match m {
            Measurement::Imu(s) => self.on_imu(s, out),
            Measurement::Wheel(w) => self.on_wheel(w, out),
            Measurement::Gnss(g) => self.on_gnss(g),
            Measurement::Lidar(scan) => self.on_lidar(scan),
            Measurement::Beacon(b) => self.on_beacon(b),
            Measurement::Truth(_) => {}
        }
    }

    fn on_imu(&mut self, s: &ImuSample, out: &mut dyn FnMut(&PoseEstimate)) {
        if !(s.gyro.iter().chain(s.accel.iter()).all(|v| v.is_finite())) {
            self.counters.imu_non_finite += 1;
            self.logged
                .once(LOG_NAN, "IMU sample with NaN or infinity dropped");
            return;
        }
        if let Some(prev) = self.last_imu {
            if s.t <= prev.t {
                if s.t == prev.t {
                    self.counters.imu_duplicate += 1;
                } else {
                    self.counters.imu_out_of_order += 1;
                }
                self.logged
                    .once(LOG_ORDER, "IMU sample repeated or out of order dropped");
                return;
            }
            let gap = (s.t - prev.t) as f64 * 1e-9;
            if gap > self.cfg.imu.max_gap_s {
                self.counters.imu_gaps_bridged += 1;
                self.logged.once(
                    LOG_GAP,
                    &format!("IMU gap of {gap:.3} s bridged by holding the last sample"),
                );
                self.bridge(&prev, s);
            }
        }
        self.counters.imu_samples += 1;
        self.detector.push_imu(&s.gyro, &s.accel);
        self.last_imu = Some(*s);
        if let Some(r) = self.resume.take() {
            if r.t > s.t {
                // A state from after this sample (a clock stepped back) says nothing of where
                // the vehicle is now.
                tracing::warn!(
                    "saved state is {:.3} s newer than the IMU's first sample: not resumed, \
                     aligning afresh",
                    (r.t - s.t) as f64 * 1e-9
                );
            } else {
                let aligned = alignment::resumed(&self.cfg, &self.frame, &r, s);
                tracing::info!(
                    "resumed from the saved state of {:.1} s ago: no alignment",
                    (s.t - r.t) as f64 * 1e-9
                );
                self.resumed = true;
                self.navigate(aligned);
                if let Some(e) = self.current_estimate() {
                    out(&e);
                }
                return;
            }
        }
        match &mut self.phase {
            Phase::Aligning(a) => {
                if !a.add_imu(s) {
                    self.counters.alignment_restarts += 1;
                    self.logged.once(
                        LOG_MOVED,
                        "vehicle moving during alignment: restarting the static period",
                    );
                    a.restart_for_motion(&self.cfg);
                }
                if self.provisional_poses && Alignment::position_known(&self.cfg) {
                    let p = a.start_position(&self.cfg);
                    let r = a.provisional_attitude(&self.frame, &p);
                    out(&PoseEstimate {
                        t: s.t,
                        pose: pose_of(&p, &r),
                        velocity: Vector3::zeros(),
                        angular_rate: Vector3::zeros(),
                        covariance: Matrix6::identity()
                            * self.cfg.alignment.position_sigma_m.powi(2),
                        status: status::ALIGNING | if a.moving() { status::NOT_STILL } else { 0 },
                        aligned: false,
                    });
                }
                if a.complete(&self.cfg) {
                    self.finish_alignment(out);
                }
            }
            Phase::Navigating(_) => {
                self.advance(s);
                self.zupt(s);
                if let Some(e) = self.current_estimate() {
                    out(&e);
                }
            }
        }
    }

    /// The pose of the navigating filter at its sample.
    fn current_estimate(&self) -> Option<PoseEstimate> {
        let Phase::Navigating(n) = &self.phase else {
            return None;
        };
        let mut bits = status::NAVIGATING;
        if self.degraded(n.at.t) {
            bits |= status::DEGRADED;
        }
        if self.lidar.as_ref().is_some_and(|l| l.degenerate()) {
            bits |= status::LIDAR_DEGENERATE;
        }
        if self.resumed {
            bits |= status::RESUMED;
        }
        if self
            .lidar
            .as_ref()
            .and_then(|l| l.map_locked(n.at.t))
            .unwrap_or(false)
        {
            bits |= status::MAP_LOCKED;
        }
        Some(estimate_of(&n.filter, &n.at, bits))
    }

    fn degraded(&self, t: TimeNs) -> bool {
        let lidar = self
            .lidar
            .as_ref()
            .is_some_and(|l| l.silent_for(t) > self.cfg.lidar_odometry.timeout_s);
        lidar || (self.cfg.enable.wheels && self.gate.refused_for(t) > 1.0)
    }

    /// Applies what is due up to `s` (wheel speeds, a sweep), each at its own time, then
    /// propagates the filter to `s`.
    fn advance(&mut self, s: &ImuSample) {
        loop {
            let Phase::Navigating(n) = &mut self.phase else {
                return;
            };
            if let Some(l) = &mut self.lidar {
                l.close_due(s.t, &mut self.logged);
            }
            let wheel_t = n.wheels.front().map(|w| w.t);
            // A sweep that came after its end is due now.
            let sweep_t = self
                .lidar
                .as_ref()
                .and_then(|l| l.ready_at())
                .map(|t| t.max(n.at.t));
            let due = match (wheel_t, sweep_t) {
                (Some(a), Some(b)) => a.min(b),
                (Some(a), None) => a,
                (None, Some(b)) => b,
                (None, None) => break,
            };
            if due > s.t {
                break;
            }
            self.propagate_to(due, s);
            if wheel_t == Some(due) {
                let Phase::Navigating(n) = &mut self.phase else {
                    return;
                };
                if let Some(w) = n.wheels.pop_front() {
                    self.apply_wheel(&w);
                }
            } else {
                self.apply_sweep();
            }
        }
        self.propagate_to(s.t, s);
    }

    /// Propagates from the filter's sample to time `t` ≤ `next.t` on the sample interpolated
    /// between them (to `next` itself at its time).
    fn propagate_to(&mut self, t: TimeNs, next: &ImuSample) {
        let Phase::Navigating(n) = &mut self.phase else {
            return;
        };
        if t <= n.at.t {
            return;
        }
        let target = if t >= next.t {
            *next
        } else {
            interpolate_sample(&n.at, next, t)
        };
        let before = n.filter.x.nav;
        n.filter.propagate(&n.at, &target);
        if let Some(l) = &mut self.lidar {
            l.record_step(target.t, &before, &n.filter.x.nav);
        }
        n.at = target;
    }

    fn zupt(&mut self, s: &ImuSample) {
        let Phase::Navigating(n) = &mut self.phase else {
            return;
        };
        if self.cfg.enable.zupt
            && self.detector.is_stationary()
            && s.t.saturating_sub(n.last_zupt) >= ZUPT_PERIOD_NS
        {
            n.last_zupt = s.t;
            let mut model = ZeroVelocity {
                sigma: self.cfg.filter.zupt_sigma_mps,
            };
            if let UpdateOutcome::Accepted { .. } =
                n.filter
                    .update(&mut model, self.cfg.filter.max_iteration, None)
            {
                self.counters.zupt_updates += 1;
            }
        }
    }

    fn apply_wheel(&mut self, w: &WheelSpeed) {
        let Phase::Navigating(n) = &mut self.phase else {
            return;
        };
        let lidar_registered = self.lidar.as_ref().and_then(|l| l.last_registered());
        self.gate.apply(
            &mut n.filter,
            w,
            &n.at,
            lidar_registered,
            &self.cfg,
            &mut self.counters,
            &mut self.logged,
        );
    }

    fn apply_sweep(&mut self) {
        let (Phase::Navigating(n), Some(l)) = (&mut self.phase, &mut self.lidar) else {
            return;
        };
        l.process(
            &mut n.filter,
            n.at.t,
            self.cfg.filter.max_iteration,
            &mut self.logged,
        );
        if let Some(k) = l.take_keyframe() {
            self.to_backend(BackendInput::Keyframe(k));
        }
    }

    /// Propagates across a gap by holding `prev` at the nominal rate up to just before `next`.
    fn bridge(&mut self, prev: &ImuSample, next: &ImuSample) {
        if !matches!(self.phase, Phase::Navigating(_)) {
            return;
        }
        let step = (1e9 / self.cfg.imu.rate_hz) as i64;
        let mut a = *prev;
        while a.t + step < next.t {
            let b = ImuSample {
                t: a.t + step,
                ..*prev
            };
            self.advance(&b);
            a = b;
        }
        self.last_imu = Some(a);
    }

    fn finish_alignment(&mut self, out: &mut dyn FnMut(&PoseEstimate)) {
        let Phase::Aligning(a) = &mut self.phase else {
            return;
        };
        let Some(aligned) = a.finish(&self.cfg, &self.frame, &mut self.counters, out) else {
            return;
        };
        self.navigate(aligned);
    }

    /// Into the navigating phase with the filter the alignment (or a resume) built.
    fn navigate(&mut self, aligned: alignment::Aligned) {
        self.start = Some(aligned.report);
        if let Some(l) = &mut self.lidar {
            l.start(aligned.at.t);
        }
        self.phase = Phase::Navigating(Box::new(Navigation {
            filter: aligned.filter,
            at: aligned.at,
            wheels: VecDeque::with_capacity(WHEEL_QUEUE),
            last_zupt: aligned.last_zupt,
        }));
    }

    fn targets_wanted(&self) -> bool {
        self.cfg.enable.targets
            && self.cfg.alignment.position_source == crate::config::PositionSource::Target
    }

    fn on_lidar(&mut self, scan: &LidarScan) {
        let Some(t_i_l) = self
            .cfg
            .lidars
            .iter()
            .find(|l| l.name == scan.sensor)
            .and_then(|l| l.t_i_l().ok())
        else {
            self.counters.lidar_unknown_sensor += 1;
            self.logged.once(
                LOG_LIDAR_NAME,
                &format!(
                    "scan from LiDAR {:?}, which no [[lidar]] table names: ignored",
                    scan.sensor
                ),
            );
            return;
        };
        let wanted = self.targets_wanted();
        match &mut self.phase {
            Phase::Aligning(a) if wanted => a.add_target_scan(
                scan,
                &t_i_l,
                self.target_radius,
                &self.cfg,
                &mut self.counters,
            ),
            Phase::Aligning(_) => self.counters.lidar_scans_unused += 1,
            Phase::Navigating(_) => match &mut self.lidar {
                Some(l) => l.add_scan(scan, &mut self.logged),
                None => self.counters.lidar_scans_unused += 1,
            },
        }
    }

    fn on_beacon(&mut self, b: &TargetBeacon) {
        if !(b.latitude_deg.is_finite() && b.longitude_deg.is_finite() && b.height_m.is_finite())
            || b.latitude_deg.abs() > 90.0
        {
            self.counters.beacon_invalid += 1;
            self.logged
                .once(LOG_BEACON, "UWB beacon with an invalid position dropped");
            return;
        }
        if matches!(self.phase, Phase::Navigating(_))
            && self.cfg.enable.targets
            && self.backend_sink.is_some()
        {
            let position_g = self.frame.to_enu(&Geodetic::from_degrees(
                b.latitude_deg,
                b.longitude_deg,
                b.height_m,
            ));
            self.to_backend(BackendInput::Beacon {
                t: b.t,
                id: b.id,
                position_g,
            });
            return;
        }
        // Localizing, the frontend hears the tags from the start: those of the static period
        // are in range for its first sweeps.
        let localizing = self.lidar.as_ref().is_some_and(|l| l.hears_tags());
        let for_alignment = self.targets_wanted() && matches!(self.phase, Phase::Aligning(_));
        if !(localizing || for_alignment) {
            self.counters.beacons_unused += 1;
            return;
        }
        let q = alignment::tag_position(
            b,
            &self.cfg,
            &self.frame,
            &mut self.counters,
            &mut self.logged,
        );
        if localizing && let Some(l) = &mut self.lidar {
            l.hear_tag(b.t, b.id, q);
        }
        if for_alignment && let Phase::Aligning(a) = &mut self.phase {
            a.add_tag(b, q);
        }
    }

    fn on_wheel(&mut self, w: &WheelTicks, out: &mut dyn FnMut(&PoseEstimate)) {
        let speed = match self.odometer.push(w) {
            Ok(Some(s)) => s,
            Ok(None) => return,
            Err(TickRejection::OutOfOrder) => {
                self.counters.wheel_out_of_order += 1;
                return;
            }
            Err(TickRejection::Gap) => {
                self.counters.wheel_rejected_gap += 1;
                return;
            }
            Err(TickRejection::Jump) => {
                self.counters.wheel_rejected_jump += 1;
                self.logged.once(
                    LOG_JUMP,
                    "wheel counter jumped (reset or wrap): interval rejected",
                );
                return;
            }
        };
        self.detector.set_wheels_still(speed.still);
        if let Phase::Aligning(a) = &mut self.phase {
            if speed.still {
                a.wheels_still();
            } else if a.may_end_early(&self.cfg) {
                // The vehicle moved before the static period was over: align with what we have.
                self.logged.once(
                    LOG_MOVED,
                    "vehicle moved before the static period ended: aligning on the shorter period",
                );
                self.finish_alignment(out);
            } else {
                self.counters.alignment_restarts += 1;
                self.logged.once(
                    LOG_MOVED,
                    "vehicle moving during alignment: restarting the static period",
                );
                a.restart_for_motion(&self.cfg);
            }
        }
        if !self.cfg.enable.wheels {
            return;
        }
        let Phase::Navigating(n) = &mut self.phase else {
            return;
        };
        if speed.t <= n.at.t {
            // Stamped before the filter's time (a tie with an IMU sample): applied now.
            self.apply_wheel(&speed);
            return;
        }
        if n.wheels.len() == WHEEL_QUEUE {
            // The IMU stopped while the wheels go on: the oldest speed is applied now.
            if let Some(old) = n.wheels.pop_front() {
                self.apply_wheel(&old);
            }
        }
        if let Phase::Navigating(n) = &mut self.phase {
            n.wheels.push_back(speed);
        }
    }

    fn on_gnss(&mut self, g: &GnssFix) {
        let usable = g.status >= self.cfg.gnss.min_status
            && g.latitude_deg.is_finite()
            && g.longitude_deg.is_finite()
            && g.altitude_m.is_finite();
        if !usable || !self.cfg.enable.gnss {
            self.counters.gnss_fixes_ignored += 1;
            return;
        }
        let Phase::Aligning(a) = &mut self.phase else {
            // Position aiding from GNSS is the backend's (GNSS factors).
            self.gnss_to_backend(g);
            return;
        };
        let p_ant = self.frame.to_enu(&Geodetic::from_degrees(
            g.latitude_deg,
            g.longitude_deg,
            g.altitude_m,
        ));
        let lever = Vector3::from_column_slice(&self.cfg.gnss.lever_arm_m);
        let p = a.start_position(&self.cfg);
        let r = a.provisional_attitude(&self.frame, &p);
        a.add_gnss(p_ant - r * lever);
        self.counters.gnss_fixes_used += 1;
    }
}

impl Estimator {
    /// A fix while navigating: where the antenna was in the frontend's frame at the fix (the
    /// filter stands at the IMU sample just after it: moved back by its velocity), for the
    /// backend's GNSS factor.
    fn gnss_to_backend(&mut self, g: &GnssFix) {
        let Phase::Navigating(n) = &self.phase else {
            return;
        };
        if self.backend_sink.is_none() {
            self.counters.gnss_fixes_ignored += 1;
            return;
        }
        let x = &n.filter.x.nav;
        let lever = Vector3::from_column_slice(&self.cfg.gnss.lever_arm_m);
        let dt = (n.at.t - g.t) as f64 * 1e-9;
        let antenna_odom = x.p + x.r * lever - x.v * dt;
        let position_g = self.frame.to_enu(&Geodetic::from_degrees(
            g.latitude_deg,
            g.longitude_deg,
            g.altitude_m,
        ));
        let covariance_g = gnss_covariance(g);
        self.counters.gnss_fixes_used += 1;
        self.to_backend(BackendInput::Gnss(GnssObservation {
            t: g.t,
            antenna_odom,
            position_g,
            covariance_g,
        }));
    }
}

/// A fix's covariance in ENU: the receiver's where it gives one (NavSatFix's
/// `position_covariance`, from the DOP), else by fix kind: RTK 5 cm, SBAS 1 m, autonomous 3 m
/// horizontal 1σ (typical receiver specifications), vertical twice that.
fn gnss_covariance(g: &GnssFix) -> Matrix3<f64> {
    let given = Matrix3::from_row_slice(&g.position_covariance);
    if g.position_covariance_type > 0
        && given.iter().all(|v| v.is_finite())
        && given.cholesky().is_some()
    {
        return (given + given.transpose()) * 0.5;
    }
    let h = match g.status {
        s if s >= 2 => 0.05,
        1 => 1.0,
        _ => 3.0,
    };
    Matrix3::from_diagonal(&Vector3::new(h * h, h * h, 4.0 * h * h))
}

/// The pose estimate of a filter at its sample `s`.
pub(crate) fn estimate_of(f: &Eskf, s: &ImuSample, status: u32) -> PoseEstimate {
    let x = &f.x;
    PoseEstimate {
        t: s.t,
        pose: pose_of(&x.nav.p, &x.nav.r),
        velocity: x.nav.v,
        angular_rate: f.rate_relative_to_g(&s.gyro),
        covariance: f.pose_covariance(),
        status,
        aligned: status & status::NAVIGATING != 0,
    }
}

fn pose_of(p: &Vector3<f64>, r: &Matrix3<f64>) -> Isometry3<f64> {
    Isometry3::from_parts(Translation3::from(*p), UnitQuaternion::from_matrix(r))
}

/// The radius the detector fits: the surveyed targets' mean, 0.15 m without a survey.
fn target_radius(cfg: &Config) -> f64 {
    if cfg.targets.is_empty() {
        0.15
    } else {
        cfg.targets.iter().map(|t| t.radius_m).sum::<f64>() / cfg.targets.len() as f64
    }
}
