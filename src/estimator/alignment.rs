//! The aligning phase: the vehicle stands; the static samples are summed for levelling and
//! gyrocompassing, GNSS fixes, spheres and tags are gathered for the start position, and at the
//! end the filter is built — its prior in the error state's own frame — and refined by running
//! the buffered samples through it again with zero-velocity updates.
//!
//! Standstill: a daemon restarted by its watchdog may come up in a moving vehicle, so the
//! static period is checked, not assumed. The IMU samples are averaged in blocks of the ZUPT
//! window; a block whose mean gyro or specific force departs from the period's mean so far by
//! more than the ZUPT thresholds is motion (a turn, a speed change: noise averages out over a
//! block, motion does not), and a wheel interval with pulses is motion. Motion restarts the
//! static period (counted `alignment_restarts`, flagged NOT_STILL). When the configuration has
//! live wheels the period also needs one still wheel interval before it may end, and it may end
//! early on wheel motion (the "shorter period") only after one: a vehicle at constant speed
//! looks still to the IMU alone.

use super::{Counters, Logged, PoseEstimate, StartReport, ZUPT_PERIOD_NS, status};
use crate::config::{Config, PositionSource};
use crate::earth::{EnuFrame, Geodetic};
use crate::filter::alignment::{CoarseAlignment, StaticAccumulator};
use crate::filter::zupt::ZeroVelocity;
use crate::filter::{Cov, Eskf, ProcessNoise, State, UpdateOutcome, idx};
use crate::ins::Mechanization;
use crate::math::so3;
use crate::sensors::{ImuSample, LidarScan, TargetBeacon};
use crate::targets::detect;
use crate::targets::start::{SightingAccumulator, StartFix, Tag, start_from_targets};
use nalgebra::{Isometry3, Matrix3, Matrix6, Point3, Vector3};

pub struct Alignment {
    still: StandstillTest,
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
}

/// What the aligning phase hands to the navigating one.
pub struct Aligned {
    pub filter: Eskf,
    pub report: StartReport,
    /// The last buffered sample: where the filter is.
    pub at: ImuSample,
    pub last_zupt: i64,
}

/// The IMU side of the standstill test: block means against the period's mean.
struct StandstillTest {
    block: usize,
    gyro_threshold: f64,
    accel_threshold: f64,
    /// The current block: sums and count.
    bg: Vector3<f64>,
    ba: Vector3<f64>,
    bn: usize,
    /// Finished blocks of this static period.
    tg: Vector3<f64>,
    ta: Vector3<f64>,
    tn: usize,
    /// A wheel interval without pulses was seen in this period.
    wheels_still: bool,
    /// The last restart was for motion (until a block or wheel interval shows standstill).
    moving: bool,
}

impl StandstillTest {
    fn new(cfg: &Config) -> Self {
        Self {
            block: (cfg.filter.zupt_window_s * cfg.imu.rate_hz)
                .round()
                .max(2.0) as usize,
            gyro_threshold: cfg.filter.zupt_gyro_threshold,
            accel_threshold: cfg.filter.zupt_accel_threshold,
            bg: Vector3::zeros(),
            ba: Vector3::zeros(),
            bn: 0,
            tg: Vector3::zeros(),
            ta: Vector3::zeros(),
            tn: 0,
            wheels_still: false,
            moving: false,
        }
    }

    /// Adds a sample; false when a finished block shows motion.
    fn add(&mut self, gyro: &Vector3<f64>, accel: &Vector3<f64>) -> bool {
        self.bg += gyro;
        self.ba += accel;
        self.bn += 1;
        if self.bn < self.block {
            return true;
        }
        let (mg, ma) = (self.bg / self.bn as f64, self.ba / self.bn as f64);
        let still = self.tn == 0 || {
            let n = self.tn as f64;
            (mg - self.tg / n).amax() <= self.gyro_threshold
                && (ma - self.ta / n).amax() <= self.accel_threshold
        };
        if still {
            self.tg += mg;
            self.ta += ma;
            self.tn += 1;
            self.moving = false;
        }
        self.bg = Vector3::zeros();
        self.ba = Vector3::zeros();
        self.bn = 0;
        still
    }
}

/// Whether the configuration has live wheels (`minenav run` with `[wheel.can]`).
fn live_wheels(cfg: &Config) -> bool {
    cfg.enable.wheels && cfg.wheel.can.is_some()
}

impl Alignment {
    pub fn new(capacity: usize, cfg: &Config) -> Self {
        Self {
            still: StandstillTest::new(cfg),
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

    /// Adds a static sample; false if the IMU shows motion: the caller restarts the period.
    pub fn add_imu(&mut self, s: &ImuSample) -> bool {
        if !self.still.add(&s.gyro, &s.accel) {
            return false;
        }
        self.acc.add(s.t, &s.gyro, &s.accel);
        self.buffer.push(*s);
        true
    }

    /// A still wheel interval in this period.
    pub fn wheels_still(&mut self) {
        self.still.wheels_still = true;
        self.still.moving = false;
    }

    /// The period restarts because the vehicle moves: what was gathered goes, the flag stays
    /// until standstill is seen again. The buffer keeps its capacity (no allocation).
    pub fn restart_for_motion(&mut self, cfg: &Config) {
        let mut buffer = std::mem::take(&mut self.buffer);
        buffer.clear();
        *self = Self {
            buffer,
            ..Self::new(0, cfg)
        };
        self.still.moving = true;
    }

    /// The period was restarted for motion and no standstill has been seen since.
    pub fn moving(&self) -> bool {
        self.still.moving
    }

    /// Long enough, and the wheels (if live) have shown standstill.
    pub fn complete(&self, cfg: &Config) -> bool {
        self.duration_s() >= cfg.alignment.static_duration_s
            && (!live_wheels(cfg) || self.still.wheels_still)
    }

    /// On wheel motion: whether the period so far may serve (long enough, and the wheels
    /// were seen still in it), rather than restart.
    pub fn may_end_early(&self, cfg: &Config) -> bool {
        self.duration_s() >= 0.25 * cfg.alignment.static_duration_s.max(1.0)
            && self.still.wheels_still
    }

    pub fn duration_s(&self) -> f64 {
        self.acc.duration_s()
    }

    /// Whether the start position is known before the alignment ends (only when configured:
    /// GNSS and targets give it at the end).
    pub fn position_known(cfg: &Config) -> bool {
        cfg.alignment.position_source == PositionSource::Configured
    }

    /// The start position as known so far: the configured one, or the mean GNSS fix.
    pub fn start_position(&self, cfg: &Config) -> Vector3<f64> {
        if cfg.alignment.position_source == PositionSource::Gnss && !self.gnss.is_empty() {
            return self.gnss.iter().sum::<Vector3<f64>>() / self.gnss.len() as f64;
        }
        Vector3::from_column_slice(&cfg.alignment.position_m)
    }

    /// The attitude from the means so far (identity before the first sample).
    pub fn provisional_attitude(&self, frame: &EnuFrame, p: &Vector3<f64>) -> Matrix3<f64> {
        self.acc
            .align(&frame.gravity(p), &frame.earth_rate(), 0.0)
            .map_or(Matrix3::identity(), |a| a.r_g_i)
    }

    pub fn add_gnss(&mut self, p_body: Vector3<f64>) {
        self.gnss.push(p_body);
    }

    /// Detects the spheres of a static scan and keeps them, in I.
    pub fn add_target_scan(
        &mut self,
        scan: &LidarScan,
        t_i_l: &Isometry3<f64>,
        radius: f64,
        cfg: &Config,
        counters: &mut Counters,
    ) {
        self.scans += 1;
        if !self.lidars.contains(&scan.sensor) {
            self.lidars.push(scan.sensor.clone());
        }
        let found = detect(
            &scan.points,
            radius,
            &cfg.target_detection,
            &mut counters.target_rejections,
        );
        let r = t_i_l.rotation.to_rotation_matrix().into_inner();
        for d in &found {
            let c = t_i_l * Point3::from(d.centre);
            self.sightings
                .add(&c.coords, &(r * d.covariance * r.transpose()));
        }
        counters.target_detections += found.len() as u64;
    }

    /// Keeps the position a tag gives (the configured survey's where it has the id).
    pub fn add_tag(&mut self, b: &TargetBeacon, position: Vector3<f64>) {
        match self.tags.iter_mut().find(|t| t.id == b.id) {
            Some(t) => t.position = position,
            None => self.tags.push(Tag { id: b.id, position }),
        }
    }

    /// The start position for the configured source, its covariance, the lever from I to the
    /// targets it came from (in G; zero otherwise) and the report; falls back to
    /// `alignment.position_m` (and says why) when the source gives nothing.
    fn resolve_start(
        &self,
        cfg: &Config,
        r_g_i: &Matrix3<f64>,
        attitude_cov_g: &Matrix3<f64>,
    ) -> (Vector3<f64>, Matrix3<f64>, Vector3<f64>, StartReport) {
        let configured = Vector3::from_column_slice(&cfg.alignment.position_m);
        let cfg_cov = Matrix3::identity() * cfg.alignment.position_sigma_m.powi(2);
        let none = Vector3::zeros();
        let report = |source: &str, p: &Vector3<f64>, c: &Matrix3<f64>| StartReport {
            source: source.into(),
            position_m: [p.x, p.y, p.z],
            sigma_m: [c[(0, 0)].sqrt(), c[(1, 1)].sqrt(), c[(2, 2)].sqrt()],
            ..StartReport::default()
        };
        let fallback = |why: String| {
            tracing::warn!("start position: {why}; using alignment.position_m");
            let mut r = report("configured", &configured, &cfg_cov);
            r.fallback = Some(why);
            (configured, cfg_cov, none, r)
        };
        match cfg.alignment.position_source {
            PositionSource::Configured => (
                configured,
                cfg_cov,
                none,
                report("configured", &configured, &cfg_cov),
            ),
            PositionSource::Gnss if self.gnss.is_empty() => {
                fallback("no usable GNSS fix during the static period".into())
            }
            PositionSource::Gnss => {
                let p = self.start_position(cfg); // the mean fix
                (p, cfg_cov, none, report("gnss", &p, &cfg_cov))
            }
            PositionSource::Target if !cfg.enable.targets => {
                fallback("targets are disabled ([enable] targets / --disable targets)".into())
            }
            PositionSource::Target => {
                let td = &cfg.target_detection;
                let per_lidar = self.scans as f64 / self.lidars.len().max(1) as f64;
                let (steady, intermittent): (Vec<_>, Vec<_>) = self
                    .sightings
                    .sightings()
                    .into_iter()
                    .partition(|s| s.scans as f64 >= td.min_detection_rate * per_lidar);
                let mut tags_heard: Vec<u32> = self.tags.iter().map(|t| t.id).collect();
                tags_heard.sort_unstable();
                let found = start_from_targets(
                    &steady,
                    &self.tags,
                    r_g_i,
                    attitude_cov_g,
                    td.survey_sigma_m,
                    td.association_gate_m,
                );
                let (p, c, lever, mut r) = match found {
                    Ok(StartFix {
                        position,
                        covariance,
                        target_ids,
                        spread_m,
                        lever,
                    }) => {
                        tracing::info!(?target_ids, spread_m, "start position from targets");
                        let mut r = report("target", &position, &covariance);
                        r.target_ids = target_ids;
                        (position, covariance, lever, r)
                    }
                    Err(e) => fallback(format!("from targets: {e}")),
                };
                r.spheres_seen = steady.len();
                r.spheres_intermittent = intermittent.len();
                r.tags_heard = tags_heard;
                (p, c, lever, r)
            }
        }
    }

    /// Coarse alignment from the static means, then fine alignment: the buffered samples run
    /// through the filter again with zero-velocity updates, refining tilt and biases; `out`
    /// gets the pose of every buffered sample from it (back-filled: until now the start
    /// position, or the heading, was not known). None when the means give no attitude.
    pub fn finish(
        &mut self,
        cfg: &Config,
        frame: &EnuFrame,
        counters: &mut Counters,
        out: &mut dyn FnMut(&PoseEstimate),
    ) -> Option<Aligned> {
        let p_provisional = self.start_position(cfg);
        // Gyrocompassing is the M-SINS's own alignment and always knows the Earth rate; the
        // `earth_rate` switch (the paper's ablation) only concerns the mechanization.
        let coarse = self
            .acc
            .align(&frame.gravity(&p_provisional), &frame.earth_rate(), 0.0)?;
        let attitude_cov_g = attitude_prior_g(cfg, frame, &coarse);
        let (p0, p0_cov, lever, report) = self.resolve_start(cfg, &coarse.r_g_i, &attitude_cov_g);
        let p = prior(cfg, &coarse.r_g_i, &p0_cov, &attitude_cov_g, &lever);
        let mech = Mechanization::new(frame.clone(), cfg.enable.earth_rate);
        let noise = ProcessNoise::from_config(&cfg.imu, &cfg.wheel, &cfg.lidar_odometry);
        let mut eskf = Eskf::new(
            State::new(p0, coarse.r_g_i, Vector3::zeros()),
            p,
            mech,
            noise,
        );
        let buffer = std::mem::take(&mut self.buffer);
        let zupt_sigma = cfg.filter.zupt_sigma_mps;
        let mut last_zupt = i64::MIN;
        let emit = |eskf: &Eskf, s: &ImuSample, out: &mut dyn FnMut(&PoseEstimate)| {
            out(&super::estimate_of(
                eskf,
                s,
                status::ALIGNING | status::BACKFILLED,
            ));
        };
        if let Some(first) = buffer.first() {
            emit(&eskf, first, out);
        }
        for w in buffer.windows(2) {
            eskf.propagate(&w[0], &w[1]);
            if cfg.enable.zupt && w[1].t.saturating_sub(last_zupt) >= ZUPT_PERIOD_NS {
                last_zupt = w[1].t;
                if let UpdateOutcome::Accepted { .. } = eskf.update(
                    &mut ZeroVelocity { sigma: zupt_sigma },
                    cfg.filter.max_iteration,
                    None,
                ) {
                    counters.zupt_updates += 1;
                }
            }
            emit(&eskf, &w[1], out);
        }
        tracing::info!(
            samples = coarse.samples,
            duration_s = coarse.duration_s,
            heading_sigma_deg = attitude_cov_g[(2, 2)].sqrt().to_degrees(),
            "aligned: levelled and gyrocompassed, refined with zero-velocity updates"
        );
        Some(Aligned {
            filter: eskf,
            report,
            at: *buffer.last()?,
            last_zupt,
        })
    }
}

/// Tilt and heading variances of the coarse alignment, in G (east, north, up small angles):
/// tilt from the accelerometer bias, heading from the east gyro bias and the gyro noise over
/// the static period, each doubled for margin.
fn attitude_prior_g(cfg: &Config, frame: &EnuFrame, coarse: &CoarseAlignment) -> Matrix3<f64> {
    let imu = &cfg.imu;
    let g = 9.8;
    let tilt_sigma = (imu.accelerometer_bias / g).max(1e-5) * 2.0;
    let omega_h = crate::earth::OMEGA_IE * frame.origin().lat.cos();
    let noise = imu.gyroscope_noise_density / coarse.duration_s.max(1.0).sqrt();
    let heading_sigma =
        ((imu.gyroscope_bias.powi(2) + noise.powi(2)).sqrt() / omega_h).clamp(1e-4, 0.5) * 2.0;
    Matrix3::from_diagonal(&Vector3::new(
        tilt_sigma.powi(2),
        tilt_sigma.powi(2),
        heading_sigma.powi(2),
    ))
}

/// The filter's prior. The attitude error is budgeted in G, but the error state's δθ is in I
/// (R_true = R Exp(δθ)): δθ = Rᵀ δθ_G, so its block is Rᵀ C_G R. A start fixed from targets at
/// `lever` (in G) moves with the attitude error, δp = [lever]× δθ_G: that cross-covariance is
/// kept (the position block already holds its variance).
fn prior(
    cfg: &Config,
    r_g_i: &Matrix3<f64>,
    p0_cov: &Matrix3<f64>,
    attitude_cov_g: &Matrix3<f64>,
    lever: &Vector3<f64>,
) -> Cov {
    let mut p = Cov::zeros();
    let imu = &cfg.imu;
    let att_body = r_g_i.transpose() * attitude_cov_g * r_g_i;
    let cross = so3::hat(lever) * attitude_cov_g * r_g_i;
    let mut pose = Matrix6::zeros();
    pose.fixed_view_mut::<3, 3>(0, 0).copy_from(p0_cov);
    pose.fixed_view_mut::<3, 3>(0, 3).copy_from(&cross);
    pose.fixed_view_mut::<3, 3>(3, 0)
        .copy_from(&cross.transpose());
    pose.fixed_view_mut::<3, 3>(3, 3).copy_from(&att_body);
    p.fixed_view_mut::<6, 6>(idx::P, idx::P).copy_from(&pose);
    let mut set = |start: usize, len: usize, sigma: f64| {
        for i in start..start + len {
            p[(i, i)] = sigma * sigma;
        }
    };
    set(idx::V, 3, 0.01);
    set(idx::BG, 3, imu.gyroscope_bias);
    set(idx::BA, 3, imu.accelerometer_bias);
    set(idx::S, 1, cfg.wheel.scale_factor_sigma);
    // No LiDAR map yet (the first sweep starts one, `Eskf::start_map`): its block only has to
    // be positive definite until then — a metre of its drift, as `start_map` sets it.
    let (rot, trans) =
        ProcessNoise::from_config(&cfg.imu, &cfg.wheel, &cfg.lidar_odometry).map_variances(1.0);
    for k in 0..3 {
        p[(idx::MR + k, idx::MR + k)] = rot;
        p[(idx::MT + k, idx::MT + k)] = trans;
    }
    p
}

/// The tag position of a beacon in G (the configured survey's where it has the id), or None
/// for an invalid position; counts and logs a broadcast that disagrees with the survey.
pub fn tag_position(
    b: &TargetBeacon,
    cfg: &Config,
    frame: &EnuFrame,
    counters: &mut Counters,
    logged: &mut Logged,
) -> Vector3<f64> {
    let geo = |lat, lon, h| frame.to_enu(&Geodetic::from_degrees(lat, lon, h));
    let q = geo(b.latitude_deg, b.longitude_deg, b.height_m);
    let Some(s) = cfg.targets.iter().find(|t| t.id == b.id) else {
        return q;
    };
    let surveyed = geo(s.latitude_deg, s.longitude_deg, s.height_m);
    let off = (surveyed - q).norm();
    if off > cfg.target_detection.association_gate_m {
        counters.beacon_survey_mismatch += 1;
        logged.once(
            super::LOG_SURVEY,
            &format!(
                "tag {} broadcasts a position {off:.2} m from its survey: the survey is used",
                b.id
            ),
        );
    }
    surveyed
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The prior's attitude block is the G budget seen from I: a heading variance (about G's
    /// up) lands on I's up axis rotated with the vehicle, not on I's z whatever the tilt.
    #[test]
    fn attitude_prior_is_rotated_into_the_error_state_frame() {
        let cfg = Config::from_toml_str(
            "[origin]\nlatitude_deg = 39.0\nlongitude_deg = 110.0\nheight_m = 1200.0\n",
            "t",
        )
        .unwrap();
        // A vehicle pitched 20° nose up on an incline, heading north-east.
        let r = so3::exp(&Vector3::new(0.0, 0.0, 0.8)) * so3::exp(&Vector3::new(0.0, -0.35, 0.0));
        let c_g = Matrix3::from_diagonal(&Vector3::new(1e-8, 1e-8, 1e-5));
        let lever = Vector3::new(6.0, 2.0, 1.0);
        let pos =
            Matrix3::identity() * 1e-4 + so3::hat(&lever) * c_g * so3::hat(&lever).transpose();
        let p = prior(&cfg, &r, &pos, &c_g, &lever);
        let att = p.fixed_view::<3, 3>(idx::TH, idx::TH).into_owned();
        // Variance of the heading error = variance of (R δθ)_z.
        let up_in_body = r.transpose() * Vector3::z();
        assert!(((up_in_body.transpose() * att * up_in_body)[0] - 1e-5).abs() < 1e-12);
        assert!((att - r.transpose() * c_g * r).amax() < 1e-18);
        // The body z axis is tilted 20°: it does not carry the whole heading variance.
        assert!(att[(2, 2)] < 0.95e-5);
        // Cross-covariance of a target start: δp = [lever]× δθ_G.
        let cross = p.fixed_view::<3, 3>(idx::P, idx::TH).into_owned();
        let expect = so3::hat(&lever) * c_g * r;
        assert!((cross - expect).amax() < 1e-18);
        assert!((cross[(0, 2)].abs() + cross[(1, 2)].abs()) > 0.0);
        assert!(p.cholesky().is_some(), "prior positive definite");
    }
}

/// Error-state blocks a saved navigation state carries: δp, δθ, δv, δb_g, δb_a.
pub const RESUME_DIM: usize = 15;

/// A navigation state carried over a restart (`runtime/state_file.rs` reads and writes it):
/// the filter's nominal state and the covariance of its navigation and bias blocks.
#[derive(Clone, Debug, PartialEq)]
pub struct Resume {
    /// IMU time of the state, ns.
    pub t: i64,
    pub p: Vector3<f64>,
    pub r: Matrix3<f64>,
    pub v: Vector3<f64>,
    pub b_g: Vector3<f64>,
    pub b_a: Vector3<f64>,
    pub scale: f64,
    /// Covariance of (δp, δθ, δv, δb_g, δb_a) as the filter holds it (`idx` order).
    pub cov: nalgebra::SMatrix<f64, RESUME_DIM, RESUME_DIM>,
}

impl Resume {
    /// The state of a running filter at IMU time `t`.
    pub fn of(f: &Eskf, t: i64) -> Self {
        Self {
            t,
            p: f.x.nav.p,
            r: f.x.nav.r,
            v: f.x.nav.v,
            b_g: f.x.b_g,
            b_a: f.x.b_a,
            scale: f.x.scale,
            cov: f.p.fixed_view::<RESUME_DIM, RESUME_DIM>(0, 0).into_owned(),
        }
    }
}

/// The filter resumed from `r` at the first sample after the restart, `at`: the vehicle is
/// taken to have kept its velocity over the outage (position moved on by v · gap), and the
/// covariance grows for what it may have done instead (`daemon.resume_sigma_*`): velocity
/// variance + σ_v², position + (σ_v · gap)², attitude + (σ_ω · gap)². The LiDAR map and the
/// wheel scale start from the prior, as after an alignment.
pub fn resumed(cfg: &Config, frame: &EnuFrame, r: &Resume, at: &ImuSample) -> Aligned {
    let gap = (at.t.saturating_sub(r.t)).max(0) as f64 * 1e-9;
    let zero = Matrix3::zeros();
    let mut p = prior(cfg, &r.r, &zero, &zero, &Vector3::zeros());
    p.fixed_view_mut::<RESUME_DIM, RESUME_DIM>(0, 0)
        .copy_from(&r.cov);
    let (sv, sw) = (
        cfg.daemon.resume_sigma_speed_mps,
        cfg.daemon.resume_sigma_rate_rad_s,
    );
    for k in 0..3 {
        p[(idx::V + k, idx::V + k)] += sv * sv;
        p[(idx::P + k, idx::P + k)] += (sv * gap).powi(2);
        p[(idx::TH + k, idx::TH + k)] += (sw * gap).powi(2);
    }
    let mut state = State::new(r.p + r.v * gap, r.r, r.v);
    state.b_g = r.b_g;
    state.b_a = r.b_a;
    state.scale = r.scale;
    let mech = Mechanization::new(frame.clone(), cfg.enable.earth_rate);
    let noise = ProcessNoise::from_config(&cfg.imu, &cfg.wheel, &cfg.lidar_odometry);
    let filter = Eskf::new(state, p, mech, noise);
    let pos = filter.x.nav.p;
    let report = StartReport {
        source: "resumed".into(),
        position_m: [pos.x, pos.y, pos.z],
        sigma_m: [0, 1, 2].map(|k| filter.p[(idx::P + k, idx::P + k)].sqrt()),
        ..StartReport::default()
    };
    Aligned {
        filter,
        report,
        at: *at,
        last_zupt: i64::MIN,
    }
}
