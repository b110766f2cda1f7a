//! The frontend estimator: takes measurements in time order, aligns at rest, then runs the
//! error-state filter (INS propagation, wheel + non-holonomic updates, ZUPT), and gives one pose
//! per IMU sample — during alignment too, flagged not aligned.
//!
//! Bad input is counted and logged once per kind, never a panic or a NaN in the state:
//! non-finite or out-of-order IMU samples are dropped, gaps are bridged by holding the last
//! sample, wheel counters that jump are rejected, wheel speeds that fail the χ² gate (slip) are
//! rejected, and a filter that diverges goes back to its last good state.

use crate::config::{Config, PositionSource};
use crate::earth::{EnuFrame, Geodetic};
use crate::filter::alignment::StaticAccumulator;
use crate::filter::wheel::{TickRejection, WheelOdometer, WheelVelocity};
use crate::filter::zupt::{ZeroVelocity, ZeroVelocityDetector};
use crate::filter::{Cov, Eskf, ProcessNoise, State, UpdateOutcome, idx};
use crate::ins::Mechanization;
use crate::sensors::{
    GnssFix, ImuSample, LidarScan, Measurement, TargetBeacon, TimeNs, WheelTicks,
};
use crate::targets::start::{SightingAccumulator, StartFix, Tag, start_from_targets};
use crate::targets::{DetectorRejections, detect};
use anyhow::Result;
use nalgebra::{Isometry3, Matrix3, Translation3, UnitQuaternion, Vector3};
use serde::Serialize;

/// What the estimator says about each IMU instant.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PoseEstimate {
    pub t: TimeNs,
    /// T_G_I.
    pub pose: Isometry3<f64>,
    pub velocity: Vector3<f64>,
    pub aligned: bool,
}

/// Counted events (written to the replay's summary; later published as health).
#[derive(Clone, Debug, Default, Serialize, PartialEq, Eq)]
pub struct Counters {
    pub imu_samples: u64,
    pub imu_non_finite: u64,
    pub imu_out_of_order: u64,
    pub imu_duplicate: u64,
    pub imu_gaps_bridged: u64,
    pub wheel_updates: u64,
    pub wheel_rejected_gate: u64,
    /// Times the gate rejected the wheels for longer than `wheel.gate_recovery_s` and the
    /// filter's covariance was inflated instead.
    pub wheel_gate_recoveries: u64,
    pub wheel_rejected_jump: u64,
    pub wheel_rejected_gap: u64,
    pub wheel_out_of_order: u64,
    pub wheel_failed: u64,
    pub zupt_updates: u64,
    pub filter_resets: u64,
    pub gnss_fixes_used: u64,
    pub gnss_fixes_ignored: u64,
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
    /// Bright clusters the detector did not take as targets, by reason.
    pub target_rejections: DetectorRejections,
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

enum Phase {
    Aligning {
        acc: StaticAccumulator,
        buffer: Vec<ImuSample>,
        gnss: Vec<Vector3<f64>>,
        /// Spheres seen, in I (position source "target").
        sightings: SightingAccumulator,
        /// Tags heard, latest position per id, in G.
        tags: Vec<Tag>,
        /// Scans searched for targets, and the LiDARs they came from.
        scans: usize,
        lidars: Vec<String>,
    },
    Navigating(Box<Eskf>),
}

impl Phase {
    fn aligning(capacity: usize) -> Phase {
        Phase::Aligning {
            acc: StaticAccumulator::default(),
            buffer: Vec::with_capacity(capacity),
            gnss: Vec::new(),
            // Detections of one sphere in a standing vehicle's scans agree to centimetres.
            sightings: SightingAccumulator::new(0.2),
            tags: Vec::new(),
            scans: 0,
            lidars: Vec::new(),
        }
    }
}

pub struct Estimator {
    cfg: Config,
    frame: EnuFrame,
    phase: Phase,
    last_imu: Option<ImuSample>,
    odometer: WheelOdometer,
    detector: ZeroVelocityDetector,
    t_i_o: Isometry3<f64>,
    last_zupt: TimeNs,
    /// Start of the current run of gate rejections of the wheel speed.
    wheel_rejected_since: Option<TimeNs>,
    counters: Counters,
    start: Option<StartReport>,
    /// Radius the detector fits (the surveyed targets' mean, 0.15 m without a survey).
    target_radius: f64,
    /// Kinds of bad input already logged (log once, count always).
    logged: u32,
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

/// ZUPT at most this often while stopped: the updates are strongly correlated at IMU rate.
const ZUPT_PERIOD_NS: i64 = 100_000_000;

impl Estimator {
    pub fn new(cfg: &Config) -> Result<Self> {
        let frame = EnuFrame::new(cfg.origin_geodetic());
        let window = (cfg.filter.zupt_window_s * cfg.imu.rate_hz)
            .round()
            .max(2.0) as usize;
        let expected = (cfg.alignment.static_duration_s * cfg.imu.rate_hz * 1.2) as usize + 16;
        Ok(Self {
            t_i_o: cfg.wheel.t_i_o()?,
            frame,
            phase: Phase::aligning(expected),
            last_imu: None,
            odometer: WheelOdometer::new(&cfg.wheel),
            detector: ZeroVelocityDetector::new(
                window,
                cfg.filter.zupt_gyro_threshold,
                cfg.filter.zupt_accel_threshold,
            ),
            last_zupt: i64::MIN,
            wheel_rejected_since: None,
            counters: Counters::default(),
            start: None,
            target_radius: if cfg.targets.is_empty() {
                0.15
            } else {
                cfg.targets.iter().map(|t| t.radius_m).sum::<f64>() / cfg.targets.len() as f64
            },
            logged: 0,
            cfg: cfg.clone(),
        })
    }

    pub fn counters(&self) -> Counters {
        let mut c = self.counters.clone();
        if let Phase::Navigating(f) = &self.phase {
            c.filter_resets = f.resets();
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
            Phase::Navigating(f) => Some(f),
            Phase::Aligning { .. } => None,
        }
    }

    fn log_once(&mut self, kind: u32, msg: &str) {
        if self.logged & kind == 0 {
            self.logged |= kind;
            tracing::warn!("{msg} (counted; logged once)");
        }
    }

    /// Feeds one measurement; `out` receives a pose per accepted IMU sample.
    pub fn handle(&mut self, m: &Measurement, out: &mut dyn FnMut(&PoseEstimate)) {
        match m {
            Measurement::Imu(s) => self.on_imu(s, out),
            Measurement::Wheel(w) => self.on_wheel(w),
            Measurement::Gnss(g) => self.on_gnss(g),
            Measurement::Lidar(scan) => self.on_lidar(scan),
            Measurement::Beacon(b) => self.on_beacon(b),
            Measurement::Truth(_) => {}
        }
    }

    fn on_imu(&mut self, s: &ImuSample, out: &mut dyn FnMut(&PoseEstimate)) {
        if !(s.gyro.iter().chain(s.accel.iter()).all(|v| v.is_finite())) {
            self.counters.imu_non_finite += 1;
            self.log_once(LOG_NAN, "IMU sample with NaN or infinity dropped");
            return;
        }
        if let Some(prev) = self.last_imu {
            if s.t == prev.t {
                self.counters.imu_duplicate += 1;
                self.log_once(LOG_ORDER, "IMU sample repeated or out of order dropped");
                return;
            }
            if s.t < prev.t {
                self.counters.imu_out_of_order += 1;
                self.log_once(LOG_ORDER, "IMU sample repeated or out of order dropped");
                return;
            }
            let gap = (s.t - prev.t) as f64 * 1e-9;
            if gap > self.cfg.imu.max_gap_s {
                self.counters.imu_gaps_bridged += 1;
                self.log_once(
                    LOG_GAP,
                    &format!("IMU gap of {gap:.3} s bridged by holding the last sample"),
                );
                self.bridge(&prev, s);
            }
        }
        self.counters.imu_samples += 1;
        self.detector.push_imu(&s.gyro, &s.accel);
        let prev = self.last_imu.replace(*s);
        let estimate = match &mut self.phase {
            Phase::Aligning { acc, buffer, .. } => {
                acc.add(s.t, &s.gyro, &s.accel);
                buffer.push(*s);
                let done = acc.duration_s() >= self.cfg.alignment.static_duration_s;
                let pose = self.provisional_pose();
                if done {
                    self.finish_alignment();
                }
                PoseEstimate {
                    t: s.t,
                    pose,
                    velocity: Vector3::zeros(),
                    aligned: false,
                }
            }
            Phase::Navigating(f) => {
                if let Some(p) = prev
                    && p.t < s.t
                {
                    f.propagate(&p, s);
                    if !f.healthy() {
                        f.reset("non-finite state after propagation");
                    }
                }
                if self.cfg.enable.zupt
                    && self.detector.is_stationary()
                    && s.t.saturating_sub(self.last_zupt) >= ZUPT_PERIOD_NS
                {
                    self.last_zupt = s.t;
                    let max_iter = self.cfg.filter.max_iteration;
                    if let UpdateOutcome::Accepted { .. } = f.update(
                        &mut ZeroVelocity {
                            sigma: self.cfg.filter.zupt_sigma_mps,
                        },
                        max_iter,
                        None,
                    ) {
                        self.counters.zupt_updates += 1;
                    }
                }
                let x = &f.x;
                PoseEstimate {
                    t: s.t,
                    pose: pose_of(&x.nav.p, &x.nav.r),
                    velocity: x.nav.v,
                    aligned: true,
                }
            }
        };
        out(&estimate);
    }

    /// Propagates across a gap by holding `prev` at the nominal rate up to just before `next`.
    fn bridge(&mut self, prev: &ImuSample, next: &ImuSample) {
        let Phase::Navigating(f) = &mut self.phase else {
            return;
        };
        let step = (1e9 / self.cfg.imu.rate_hz) as i64;
        let mut a = *prev;
        while a.t + step < next.t {
            let b = ImuSample {
                t: a.t + step,
                ..*prev
            };
            f.propagate(&a, &b);
            a = b;
        }
        self.last_imu = Some(a);
    }

    /// During alignment: the start position and the attitude from the means so far.
    fn provisional_pose(&self) -> Isometry3<f64> {
        let p = self.start_position();
        let r = match &self.phase {
            Phase::Aligning { acc, .. } => acc
                .align(&self.frame.gravity(&p), &self.frame.earth_rate(), 0.0)
                .map_or(Matrix3::identity(), |a| a.r_g_i),
            Phase::Navigating(f) => f.x.nav.r,
        };
        pose_of(&p, &r)
    }

    fn start_position(&self) -> Vector3<f64> {
        if let Phase::Aligning { gnss, .. } = &self.phase
            && self.cfg.alignment.position_source == PositionSource::Gnss
            && !gnss.is_empty()
        {
            return gnss.iter().sum::<Vector3<f64>>() / gnss.len() as f64;
        }
        Vector3::from_column_slice(&self.cfg.alignment.position_m)
    }

    /// True if the scans and beacons of the static period are wanted for the start position.
    fn targets_wanted(&self) -> bool {
        self.cfg.enable.targets && self.cfg.alignment.position_source == PositionSource::Target
    }

    /// During alignment (position source "target"): detects the spheres in the scan and keeps
    /// them, in I. Otherwise the scan is not used yet (LiDAR odometry is a later stage).
    fn on_lidar(&mut self, scan: &LidarScan) {
        let wanted = self.targets_wanted();
        let Phase::Aligning {
            sightings,
            scans,
            lidars,
            ..
        } = &mut self.phase
        else {
            self.counters.lidar_scans_unused += 1;
            return;
        };
        if !wanted {
            self.counters.lidar_scans_unused += 1;
            return;
        }
        let Some(t_i_l) = self
            .cfg
            .lidars
            .iter()
            .find(|l| l.name == scan.sensor)
            .and_then(|l| l.t_i_l().ok())
        else {
            self.counters.lidar_unknown_sensor += 1;
            if self.logged & LOG_LIDAR_NAME == 0 {
                self.logged |= LOG_LIDAR_NAME;
                tracing::warn!(
                    sensor = scan.sensor,
                    "scan from a LiDAR that no [[lidar]] table names: ignored (counted; logged once)"
                );
            }
            return;
        };
        *scans += 1;
        if !lidars.contains(&scan.sensor) {
            lidars.push(scan.sensor.clone());
        }
        let found = detect(
            &scan.points,
            self.target_radius,
            &self.cfg.target_detection,
            &mut self.counters.target_rejections,
        );
        let r = t_i_l.rotation.to_rotation_matrix().into_inner();
        for d in &found {
            let c = t_i_l * nalgebra::Point3::from(d.centre);
            sightings.add(&c.coords, &(r * d.covariance * r.transpose()));
        }
        self.counters.target_detections += found.len() as u64;
    }

    /// During alignment (position source "target"): keeps the target position each tag gives —
    /// the configured survey's where it has the id.
    fn on_beacon(&mut self, b: &TargetBeacon) {
        if !(b.latitude_deg.is_finite() && b.longitude_deg.is_finite() && b.height_m.is_finite())
            || b.latitude_deg.abs() > 90.0
        {
            self.counters.beacon_invalid += 1;
            self.log_once(LOG_BEACON, "UWB beacon with an invalid position dropped");
            return;
        }
        let wanted = self.targets_wanted();
        if !wanted || !matches!(self.phase, Phase::Aligning { .. }) {
            self.counters.beacons_unused += 1;
            return;
        }
        let geo = |lat, lon, h| self.frame.to_enu(&Geodetic::from_degrees(lat, lon, h));
        let mut q = geo(b.latitude_deg, b.longitude_deg, b.height_m);
        if let Some(s) = self.cfg.targets.iter().find(|t| t.id == b.id) {
            let surveyed = geo(s.latitude_deg, s.longitude_deg, s.height_m);
            if (surveyed - q).norm() > self.cfg.target_detection.association_gate_m {
                self.counters.beacon_survey_mismatch += 1;
                let msg = format!(
                    "tag {} broadcasts a position {:.2} m from its survey: the survey is used",
                    b.id,
                    (surveyed - q).norm()
                );
                self.log_once(LOG_SURVEY, &msg);
            }
            q = surveyed;
        }
        if let Phase::Aligning { tags, .. } = &mut self.phase {
            match tags.iter_mut().find(|t| t.id == b.id) {
                Some(t) => t.position = q,
                None => tags.push(Tag {
                    id: b.id,
                    position: q,
                }),
            }
        }
    }

    /// The start position for the configured source, its covariance and the report; falls back
    /// to `alignment.position_m` (and says why) when the source gives nothing.
    fn resolve_start(
        &self,
        r_g_i: &Matrix3<f64>,
        attitude_cov: &Matrix3<f64>,
    ) -> (Vector3<f64>, Matrix3<f64>, StartReport) {
        let configured = Vector3::from_column_slice(&self.cfg.alignment.position_m);
        let cfg_cov = Matrix3::identity() * self.cfg.alignment.position_sigma_m.powi(2);
        let Phase::Aligning {
            gnss,
            sightings,
            tags,
            scans,
            lidars,
            ..
        } = &self.phase
        else {
            return (configured, cfg_cov, StartReport::default());
        };
        let report = |source: &str, p: &Vector3<f64>, c: &Matrix3<f64>| StartReport {
            source: source.into(),
            position_m: [p.x, p.y, p.z],
            sigma_m: [c[(0, 0)].sqrt(), c[(1, 1)].sqrt(), c[(2, 2)].sqrt()],
            target_ids: Vec::new(),
            fallback: None,
            ..StartReport::default()
        };
        let fallback = |why: String| {
            tracing::warn!("start position: {why}; using alignment.position_m");
            let mut r = report("configured", &configured, &cfg_cov);
            r.fallback = Some(why);
            (configured, cfg_cov, r)
        };
        match self.cfg.alignment.position_source {
            PositionSource::Configured => (
                configured,
                cfg_cov,
                report("configured", &configured, &cfg_cov),
            ),
            PositionSource::Gnss if gnss.is_empty() => {
                fallback("no usable GNSS fix during the static period".into())
            }
            PositionSource::Gnss => {
                let p = self.start_position(); // the mean fix
                (p, cfg_cov, report("gnss", &p, &cfg_cov))
            }
            PositionSource::Target if !self.cfg.enable.targets => {
                fallback("targets are disabled ([enable] targets / --disable targets)".into())
            }
            PositionSource::Target => {
                let td = &self.cfg.target_detection;
                let per_lidar = *scans as f64 / lidars.len().max(1) as f64;
                let (steady, intermittent): (Vec<_>, Vec<_>) = sightings
                    .sightings()
                    .into_iter()
                    .partition(|s| s.scans as f64 >= td.min_detection_rate * per_lidar);
                let mut tags_heard: Vec<u32> = tags.iter().map(|t| t.id).collect();
                tags_heard.sort_unstable();
                let found = start_from_targets(
                    &steady,
                    tags,
                    r_g_i,
                    attitude_cov,
                    td.survey_sigma_m,
                    td.association_gate_m,
                );
                let (p, c, mut r) = match found {
                    Ok(StartFix {
                        position,
                        covariance,
                        target_ids,
                        spread_m,
                    }) => {
                        tracing::info!(?target_ids, spread_m, "start position from targets");
                        let mut r = report("target", &position, &covariance);
                        r.target_ids = target_ids;
                        (position, covariance, r)
                    }
                    Err(e) => fallback(format!("from targets: {e}")),
                };
                r.spheres_seen = steady.len();
                r.spheres_intermittent = intermittent.len();
                r.tags_heard = tags_heard;
                (p, c, r)
            }
        }
    }

    /// Coarse alignment from the static means, then fine alignment: the buffered static samples
    /// are run through the filter again with zero-velocity updates, refining tilt and biases.
    fn finish_alignment(&mut self) {
        let p_provisional = self.start_position();
        let Phase::Aligning { acc, .. } = &self.phase else {
            return;
        };
        // Gyrocompassing is the M-SINS's own alignment and always knows the Earth rate; the
        // `earth_rate` switch (the paper's ablation) only concerns the mechanization.
        let Some(coarse) = acc.align(
            &self.frame.gravity(&p_provisional),
            &self.frame.earth_rate(),
            0.0,
        ) else {
            return;
        };
        let mech = Mechanization::new(self.frame.clone(), self.cfg.enable.earth_rate);
        let noise = ProcessNoise::from_config(&self.cfg.imu, &self.cfg.wheel);
        let imu = &self.cfg.imu;
        let lat = self.frame.origin().lat;
        let g = 9.8;
        let tilt_sigma = (imu.accelerometer_bias / g).max(1e-5) * 2.0;
        let heading_sigma = {
            let omega_h = crate::earth::OMEGA_IE * lat.cos();
            let noise = imu.gyroscope_noise_density / coarse.duration_s.max(1.0).sqrt();
            ((imu.gyroscope_bias.powi(2) + noise.powi(2)).sqrt() / omega_h).clamp(1e-4, 0.5) * 2.0
        };
        let attitude_cov = Matrix3::from_diagonal(&Vector3::new(
            tilt_sigma.powi(2),
            tilt_sigma.powi(2),
            heading_sigma.powi(2),
        ));
        let (p0, p0_cov, report) = self.resolve_start(&coarse.r_g_i, &attitude_cov);
        self.start = Some(report);
        let Phase::Aligning { buffer, .. } = &mut self.phase else {
            return;
        };
        let buffer = std::mem::take(buffer);
        let mut p = Cov::zeros();
        let set = |p: &mut Cov, start: usize, len: usize, sigma: f64| {
            for i in start..start + len {
                p[(i, i)] = sigma * sigma;
            }
        };
        p.fixed_view_mut::<3, 3>(idx::P, idx::P).copy_from(&p0_cov);
        set(&mut p, idx::TH, 2, tilt_sigma);
        set(&mut p, idx::TH + 2, 1, heading_sigma);
        set(&mut p, idx::V, 3, 0.01);
        set(&mut p, idx::BG, 3, imu.gyroscope_bias);
        set(&mut p, idx::BA, 3, imu.accelerometer_bias);
        set(&mut p, idx::S, 1, self.cfg.wheel.scale_factor_sigma);
        let mut eskf = Eskf::new(
            State::new(p0, coarse.r_g_i, Vector3::zeros()),
            p,
            mech,
            noise,
        );
        let zupt_sigma = self.cfg.filter.zupt_sigma_mps;
        let max_iter = self.cfg.filter.max_iteration;
        let mut last_zupt = i64::MIN;
        for w in buffer.windows(2) {
            eskf.propagate(&w[0], &w[1]);
            if self.cfg.enable.zupt && w[1].t.saturating_sub(last_zupt) >= ZUPT_PERIOD_NS {
                last_zupt = w[1].t;
                if let UpdateOutcome::Accepted { .. } =
                    eskf.update(&mut ZeroVelocity { sigma: zupt_sigma }, max_iter, None)
                {
                    self.counters.zupt_updates += 1;
                }
            }
        }
        tracing::info!(
            samples = coarse.samples,
            duration_s = coarse.duration_s,
            heading_sigma_deg = heading_sigma.to_degrees() / 2.0,
            "aligned: levelled and gyrocompassed, refined with zero-velocity updates"
        );
        self.last_zupt = last_zupt;
        self.phase = Phase::Navigating(Box::new(eskf));
    }

    fn on_wheel(&mut self, w: &WheelTicks) {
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
                self.log_once(
                    LOG_JUMP,
                    "wheel counter jumped (reset or wrap): interval rejected",
                );
                return;
            }
        };
        self.detector.set_wheels_still(speed.still);
        if let Phase::Aligning { acc, .. } = &self.phase
            && !speed.still
        {
            // The vehicle moved before the static period was over: align with what we have.
            if acc.duration_s() >= 0.25 * self.cfg.alignment.static_duration_s.max(1.0) {
                self.log_once(
                    LOG_MOVED,
                    "vehicle moved before the static period ended: aligning on the shorter period",
                );
                self.finish_alignment();
            } else {
                self.log_once(
                    LOG_MOVED,
                    "vehicle moving during alignment: restarting the static period",
                );
                self.phase = Phase::aligning(0);
            }
        }
        if !self.cfg.enable.wheels {
            return;
        }
        let Phase::Navigating(f) = &mut self.phase else {
            return;
        };
        let Some(imu) = self.last_imu else { return };
        let x = f.x;
        let omega_body = f.rate_relative_to_g(&imu.gyro);
        let mech = f.mechanization();
        let a_g = x.nav.r * (imu.accel - x.b_a) + mech.gravity(&x.nav.p)
            - 2.0 * mech.omega_ie().cross(&x.nav.v);
        let r_io = self.t_i_o.rotation.to_rotation_matrix().into_inner();
        let accel_forward = (r_io.transpose() * x.nav.r.transpose() * a_g).x;
        let mut model = WheelVelocity {
            speed,
            omega_body,
            accel_forward,
            omega_ie: mech.omega_ie(),
            t_i_o: self.t_i_o,
            nonholonomic_sigma: self
                .cfg
                .enable
                .nonholonomic
                .then_some(self.cfg.wheel.nonholonomic_sigma_mps),
        };
        let gate = self.cfg.wheel.gate_chi2;
        let max_iter = self.cfg.filter.max_iteration;
        match f.update(&mut model, max_iter, Some(gate)) {
            UpdateOutcome::Accepted { .. } => {
                self.counters.wheel_updates += 1;
                self.wheel_rejected_since = None;
            }
            UpdateOutcome::Rejected { chi2 } => {
                self.counters.wheel_rejected_gate += 1;
                let since = *self.wheel_rejected_since.get_or_insert(speed.t);
                if (speed.t - since) as f64 * 1e-9 < self.cfg.wheel.gate_recovery_s {
                    self.log_once(
                        LOG_SLIP,
                        &format!("wheel speed rejected by the χ² gate ({chi2:.1}): slip?"),
                    );
                    return;
                }
                // Rejected for longer than any slip lasts: the filter is overconfident, not the
                // wheels wrong. Inflate its covariance to make the innovation consistent.
                f.inflate(chi2 / gate);
                if let UpdateOutcome::Accepted { .. } = f.update(&mut model, max_iter, None) {
                    self.counters.wheel_updates += 1;
                }
                self.counters.wheel_gate_recoveries += 1;
                self.wheel_rejected_since = None;
                let msg = format!(
                    "wheel speed rejected for over {} s: filter covariance inflated ×{:.1}",
                    self.cfg.wheel.gate_recovery_s,
                    chi2 / gate
                );
                self.log_once(LOG_RECOVERY, &msg);
            }
            UpdateOutcome::Failed => self.counters.wheel_failed += 1,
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
        let p_ant = self.frame.to_enu(&Geodetic::from_degrees(
            g.latitude_deg,
            g.longitude_deg,
            g.altitude_m,
        ));
        let lever = Vector3::from_column_slice(&self.cfg.gnss.lever_arm_m);
        let r = self
            .provisional_pose()
            .rotation
            .to_rotation_matrix()
            .into_inner();
        if let Phase::Aligning { gnss, .. } = &mut self.phase {
            gnss.push(p_ant - r * lever);
            self.counters.gnss_fixes_used += 1;
        } else {
            // Position aiding from GNSS belongs to the backend (GNSS factors).
            self.counters.gnss_fixes_ignored += 1;
        }
    }
}

fn pose_of(p: &Vector3<f64>, r: &Matrix3<f64>) -> Isometry3<f64> {
    Isometry3::from_parts(Translation3::from(*p), UnitQuaternion::from_matrix(r))
}
