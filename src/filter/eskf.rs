//! Error-state Kalman filter: propagation with the INS and the generic iterated update.
//!
//! Continuous error dynamics for the right-multiplicative attitude error (derived from the
//! mechanization in `ins`; the Earth-rate terms cancel in δθ̇):
//!   δṗ = δv
//!   δθ̇ = −[ω − b_g]× δθ − δb_g − n_g
//!   δv̇ = −R [f − b_a]× δθ − R δb_a + (∂g/∂p) δp − 2 [ω_ie]× δv − R n_a
//!   δḃ_g = n_bg,  δḃ_a = n_ba,  δṡ = n_s
//!   δφ̇_m = n_φ |v|,  δρ̇_m = n_ρ |v|   (the local map's pose error wanders as the map is renewed:
//!   a random walk per metre travelled, none while the vehicle stands)
//! discretised per IMU interval with the exact attitude block `Exp(−(ω − b_g) dt)` and the
//! second-order terms of the position and velocity rows.
//!
//! Update (iterated, information form as FAST-LIO2 — K = (Hᵀ R⁻¹ H + P⁻¹)⁻¹ Hᵀ R⁻¹): a model
//! adds Λ = Hᵀ R⁻¹ H, η = Hᵀ R⁻¹ r and rᵀ R⁻¹ r at a linearisation point, for any number of rows;
//! Gauss-Newton iterates δ ← (P⁻¹ + Λ)⁻¹ (η + Λ δ); the posterior covariance (P⁻¹ + Λ)⁻¹ is
//! symmetric positive definite by construction. The χ² of the innovation follows from the same
//! sums (Woodbury): rᵀ S⁻¹ r = rᵀ R⁻¹ r − ηᵀ (P⁻¹ + Λ)⁻¹ η.

use super::state::{Cov, ErrorVec, MapFrame, N, State, idx};
use crate::config::{ImuConfig, WheelConfig};
use crate::ins::{ImuIncrement, Mechanization};
use crate::lidar::OdometryConfig;
use crate::math::so3;
use crate::sensors::ImuSample;
use nalgebra::{Matrix3, Matrix6, SMatrix, Vector3, Vector6};

/// The IMU sample at time `t` between samples `a` and `b` (rates and specific force linear
/// in time, as the mechanization takes them): lets the filter stop at a measurement's own
/// time (a wheel interval's end, a LiDAR sweep's end) instead of the nearest IMU sample.
pub fn interpolate_sample(a: &ImuSample, b: &ImuSample, t: i64) -> ImuSample {
    let span = (b.t - a.t) as f64;
    let w = if span > 0.0 {
        ((t - a.t) as f64 / span).clamp(0.0, 1.0)
    } else {
        1.0
    };
    ImuSample {
        t,
        gyro: a.gyro.lerp(&b.gyro, w),
        accel: a.accel.lerp(&b.accel, w),
    }
}

/// Continuous-time noise densities (σ per √Hz).
#[derive(Clone, Copy, Debug)]
pub struct ProcessNoise {
    pub gyro: f64,
    pub accel: f64,
    pub gyro_bias_rw: f64,
    pub accel_bias_rw: f64,
    pub scale_rw: f64,
    /// Random walk of the local map's rotation error, rad per √m travelled.
    pub map_rotation_rw: f64,
    /// Random walk of the local map's translation error, m per √m travelled.
    pub map_translation_rw: f64,
}

impl ProcessNoise {
    pub fn from_config(imu: &ImuConfig, wheel: &WheelConfig, lidar: &OdometryConfig) -> Self {
        Self {
            gyro: imu.gyroscope_noise_density,
            accel: imu.accelerometer_noise_density,
            gyro_bias_rw: imu.gyroscope_random_walk,
            accel_bias_rw: imu.accelerometer_random_walk,
            scale_rw: wheel.scale_factor_random_walk,
            map_rotation_rw: lidar.map_drift_deg_per_sqrt_m.to_radians(),
            map_translation_rw: lidar.map_drift_m_per_sqrt_m,
        }
    }

    /// Variances of the map's rotation and translation drift over `metres` of travel. Kept
    /// above a floor so that a map that does not drift (`map_drift_* = 0`) leaves the
    /// covariance positive definite.
    pub fn map_variances(&self, metres: f64) -> (f64, f64) {
        const FLOOR: f64 = 1e-14;
        (
            (self.map_rotation_rw.powi(2) * metres).max(FLOOR),
            (self.map_translation_rw.powi(2) * metres).max(FLOOR),
        )
    }
}

/// Normal equations a measurement model adds to.
#[derive(Clone, Debug)]
pub struct NormalEquations {
    /// Σ Hᵀ R⁻¹ H.
    pub lambda: Cov,
    /// Σ Hᵀ R⁻¹ r.
    pub eta: ErrorVec,
    /// Σ rᵀ R⁻¹ r.
    pub rr: f64,
    /// Number of scalar residuals.
    pub rows: usize,
}

impl Default for NormalEquations {
    fn default() -> Self {
        Self {
            lambda: Cov::zeros(),
            eta: ErrorVec::zeros(),
            rr: 0.0,
            rows: 0,
        }
    }
}

impl NormalEquations {
    /// Adds an M-row residual `r = z − h(x)` with Jacobian `H = ∂h/∂δx` and noise covariance
    /// `R` (must be positive definite; returns false otherwise).
    pub fn add<const M: usize>(
        &mut self,
        r: &SMatrix<f64, M, 1>,
        h: &SMatrix<f64, M, N>,
        noise: &SMatrix<f64, M, M>,
    ) -> bool {
        let Some(chol) = noise.cholesky() else {
            return false;
        };
        let r_inv = chol.inverse();
        let ht_rinv = h.transpose() * r_inv;
        self.lambda += ht_rinv * h;
        self.eta += ht_rinv * r;
        self.rr += (r.transpose() * r_inv * r)[0];
        self.rows += M;
        true
    }

    /// Adds rows that touch only the pose part of the error state (δp, δθ: the first six
    /// entries), already summed by the caller: `lambda` = Σ hᵀ R⁻¹ h, `eta` = Σ hᵀ R⁻¹ r and
    /// `rr` = Σ rᵀ R⁻¹ r over `rows` scalar residuals. A LiDAR scan's thousands of
    /// point-to-plane rows (6 non-zeros each) enter this way, not as 16-wide rows.
    pub fn add_pose_block(
        &mut self,
        lambda: &Matrix6<f64>,
        eta: &Vector6<f64>,
        rr: f64,
        rows: usize,
    ) {
        const _: () = assert!(idx::P == 0 && idx::TH == 3);
        let mut block = self.lambda.fixed_view_mut::<6, 6>(0, 0);
        block += lambda;
        let mut head = self.eta.fixed_rows_mut::<6>(0);
        head += eta;
        self.rr += rr;
        self.rows += rows;
    }

    /// Adds point-to-plane rows against the local map, summed by the caller over the pose part
    /// (δp, δθ) as for [`Self::add_pose_block`]. Each row also depends on the map's pose
    /// error: its full row is `[hᵀ, hᵀ S]` over (δp, δθ | δφ_m, δρ_m), with the same `S` for
    /// every point (see [`map_coupling`]), so the 12×12 block follows from the 6×6 sums.
    pub fn add_map_relative_block(
        &mut self,
        lambda: &Matrix6<f64>,
        eta: &Vector6<f64>,
        rr: f64,
        rows: usize,
        s: &Matrix6<f64>,
    ) {
        const _: () = assert!(idx::MT == idx::MR + 3);
        self.add_pose_block(lambda, eta, rr, rows);
        let ls = lambda * s;
        let mut pm = self.lambda.fixed_view_mut::<6, 6>(idx::P, idx::MR);
        pm += ls;
        let mut mp = self.lambda.fixed_view_mut::<6, 6>(idx::MR, idx::P);
        mp += ls.transpose();
        let mut mm = self.lambda.fixed_view_mut::<6, 6>(idx::MR, idx::MR);
        mm += s.transpose() * ls;
        let mut em = self.eta.fixed_rows_mut::<6>(idx::MR);
        em += s.transpose() * eta;
    }
}

/// `S` with `∂h/∂(δφ_m, δρ_m) = ∂h/∂(δp, δθ) · S` for any point-to-plane residual h against
/// the map, at the iterate `x`. With the map's error a turn δφ about the anchor c and a shift
/// δρ, a map plane (n, q) moves to (Exp(δφ) n, Exp(δφ)(q − c) + c + δρ), so for the point
/// R p + t: ∂h/∂δφ = (n × (R p + t − c))ᵀ and ∂h/∂δρ = −nᵀ. With the pose row
/// [nᵀ, (p × Rᵀ n)ᵀ] that is S = [[ [t − c]×, −I ], [ −Rᵀ, 0 ]].
pub fn map_coupling(x: &State) -> Matrix6<f64> {
    let mut s = Matrix6::zeros();
    s.fixed_view_mut::<3, 3>(0, 0)
        .copy_from(&so3::hat(&(x.nav.p - x.map.anchor)));
    s.fixed_view_mut::<3, 3>(0, 3)
        .copy_from(&(-Matrix3::identity()));
    s.fixed_view_mut::<3, 3>(3, 0)
        .copy_from(&(-x.nav.r.transpose()));
    s
}

/// A measurement model: fills the normal equations at a linearisation point.
pub trait MeasurementModel {
    /// Adds this measurement's rows linearised at `x`; false when it cannot be linearised there.
    fn accumulate(&mut self, x: &State, eq: &mut NormalEquations) -> bool;

    /// Told the Gauss-Newton step just taken; true when the iteration may stop. The default
    /// stops when the step vanishes. A model that re-associates while iterating (the LiDAR's
    /// nearest planes, as FAST-LIO2) uses this to decide when to search again and to ask for
    /// one more pass with fresh associations after convergence.
    fn converged(&mut self, step: &ErrorVec) -> bool {
        step.amax() < 1e-10
    }
}

/// The innovation gate of an update: on the χ² at the prior, rᵀ(H P Hᵀ + R)⁻¹r.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Gate {
    None,
    /// Refused above this χ².
    Total(f64),
    /// Refused above this χ² per scalar row (for models whose row count varies, a LiDAR sweep).
    PerRow(f64),
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub enum UpdateOutcome {
    Accepted {
        chi2: f64,
        iterations: u32,
    },
    /// Innovation χ² above the gate: the measurement is not used.
    Rejected {
        chi2: f64,
    },
    /// The model could not be linearised or the equations were singular.
    Failed,
}

pub struct Eskf {
    pub x: State,
    pub p: Cov,
    mech: Mechanization,
    noise: ProcessNoise,
    last_good: (State, Cov),
    resets: u64,
    /// Where the local map was started and the covariance of its offset in G then, (δφ, δρ)
    /// about that point (see `start_map`).
    map_start: Option<(Vector3<f64>, Matrix6<f64>)>,
    /// The map is a saved one, fixed in G (`fix_map`): it does not drift.
    map_fixed: bool,
}

impl Eskf {
    pub fn new(x: State, p: Cov, mech: Mechanization, noise: ProcessNoise) -> Self {
        Self {
            x,
            p,
            mech,
            noise,
            last_good: (x, p),
            resets: 0,
            map_start: None,
            map_fixed: false,
        }
    }

    pub fn mechanization(&self) -> &Mechanization {
        &self.mech
    }

    /// Times the filter found itself diverged and went back to its last good state.
    pub fn resets(&self) -> u64 {
        self.resets
    }

    /// Bias-corrected angular rate relative to G (what the vehicle turns at), in I.
    pub fn rate_relative_to_g(&self, gyro: &Vector3<f64>) -> Vector3<f64> {
        gyro - self.x.b_g - self.x.nav.r.transpose() * self.mech.omega_ie()
    }

    /// Propagates nominal state and covariance from sample `s0` to sample `s1`. No allocation.
    pub fn propagate(&mut self, s0: &ImuSample, s1: &ImuSample) {
        let dt = (s1.t - s0.t) as f64 * 1e-9;
        if dt <= 0.0 {
            return;
        }
        let inc = ImuIncrement {
            dt,
            w0: s0.gyro - self.x.b_g,
            w1: s1.gyro - self.x.b_g,
            f0: s0.accel - self.x.b_a,
            f1: s1.accel - self.x.b_a,
        };
        let f_mat = self.transition(&inc);
        let metres = self.x.nav.v.norm() * dt;
        self.x.nav = self.mech.propagate(&self.x.nav, &inc);
        // F P Fᵀ where only the first 9 rows of F (position, attitude, velocity) differ from
        // the identity, and those rows are zero past the accelerometer bias (nothing in the
        // INS depends on the wheel scale or the map): 9 × 15 blocks, a quarter of the dense
        // product's work.
        const K: usize = idx::S;
        let f_top = f_mat.fixed_view::<9, K>(0, 0);
        let mut fp = self.p;
        fp.fixed_rows_mut::<9>(0)
            .copy_from(&(f_top * self.p.fixed_rows::<K>(0)));
        let mut next = fp;
        next.fixed_columns_mut::<9>(0)
            .copy_from(&(fp.fixed_columns::<K>(0) * f_top.transpose()));
        self.p = next;
        self.add_process_noise(dt, metres);
        if self.healthy() {
            self.last_good = (self.x, self.p);
        } else {
            self.reset("non-finite state or covariance after propagation");
        }
    }

    /// Error-state transition over one interval, linearised at the state before it. Rows 9..N
    /// (biases, scale factor, map) are the identity and rows 0..9 are zero from column 15 on;
    /// `propagate` relies on both.
    pub fn transition(&self, u: &ImuIncrement) -> Cov {
        let h = u.dt;
        let w = (u.w0 + u.w1) * 0.5;
        let f = (u.f0 + u.f1) * 0.5;
        let r = self.x.nav.r;
        let rf = r * so3::hat(&f);
        // Body-frame velocity increment and ∫ Exp(θ(τ)) dτ to first order in the rotation: a
        // vehicle turning at 0.5 rad/s changes them by 0.25 % per 10 ms step.
        let dv_body = f * h + w.cross(&f) * (h * h / 2.0);
        let rot_integral = Matrix3::identity() * h + so3::hat(&w) * (h * h / 2.0);
        let mut m = Cov::identity();
        let mut set = |row: usize, col: usize, b: &Matrix3<f64>| {
            m.fixed_view_mut::<3, 3>(row, col).copy_from(b)
        };
        let g_grad = self.mech.gravity_gradient(&self.x.nav.p);
        let i3 = Matrix3::identity();
        // Position rows.
        set(idx::P, idx::V, &(i3 * h));
        set(idx::P, idx::TH, &(-rf * (h * h / 2.0)));
        set(idx::P, idx::BG, &(rf * (h * h * h / 6.0)));
        set(idx::P, idx::BA, &(-r * (h * h / 2.0)));
        // Attitude rows.
        set(idx::TH, idx::TH, &so3::exp(&(-w * h)));
        set(idx::TH, idx::BG, &(-so3::right_jacobian(&(w * h)) * h));
        // Velocity rows.
        set(idx::V, idx::P, &(g_grad * h));
        set(idx::V, idx::TH, &(-r * so3::hat(&dv_body)));
        set(
            idx::V,
            idx::V,
            &(i3 - so3::hat(&self.mech.omega_ie()) * (2.0 * h)),
        );
        set(idx::V, idx::BA, &(-r * rot_integral));
        set(idx::V, idx::BG, &(rf * (h * h / 2.0)));
        m
    }

    /// Process noise of an interval of `dt` seconds over which the vehicle moved `metres`.
    fn add_process_noise(&mut self, dt: f64, metres: f64) {
        let n = &self.noise;
        let add = |p: &mut Cov, start: usize, len: usize, var: f64| {
            for i in start..start + len {
                p[(i, i)] += var;
            }
        };
        // White noise on rate and specific force integrate into attitude, velocity (and, at
        // second order, position) errors; isotropic densities make R Q Rᵀ = Q.
        let qa = n.accel * n.accel * dt;
        add(&mut self.p, idx::TH, 3, n.gyro * n.gyro * dt);
        add(&mut self.p, idx::V, 3, qa);
        add(&mut self.p, idx::P, 3, qa * dt * dt / 3.0);
        for i in 0..3 {
            self.p[(idx::P + i, idx::V + i)] += qa * dt / 2.0;
            self.p[(idx::V + i, idx::P + i)] += qa * dt / 2.0;
        }
        add(
            &mut self.p,
            idx::BG,
            3,
            n.gyro_bias_rw * n.gyro_bias_rw * dt,
        );
        add(
            &mut self.p,
            idx::BA,
            3,
            n.accel_bias_rw * n.accel_bias_rw * dt,
        );
        add(&mut self.p, idx::S, 1, n.scale_rw * n.scale_rw * dt);
        if metres > 0.0 {
            let (rot, trans) = n.map_variances(metres);
            add(&mut self.p, idx::MR, 3, rot);
            add(&mut self.p, idx::MT, 3, trans);
        }
    }

    /// Moves the anchor of the map's rotation error to `c` (the vehicle, before a LiDAR
    /// update): the same map error is then (δφ, δρ − [c − c_old]× δφ), P ← J P Jᵀ.
    pub fn anchor_map_at(&mut self, c: &Vector3<f64>) {
        let d = so3::hat(&(c - self.x.map.anchor));
        // Rows, then columns (J P, then (J P) Jᵀ).
        let rows = d * self.p.fixed_rows::<3>(idx::MR);
        let mut t = self.p.fixed_rows_mut::<3>(idx::MT);
        t -= rows;
        let cols = self.p.fixed_columns::<3>(idx::MR) * d.transpose();
        let mut t = self.p.fixed_columns_mut::<3>(idx::MT);
        t -= cols;
        self.x.map.anchor = *c;
    }

    /// Starts a new local map at the current pose. The map is built from this pose, so it is
    /// off in G by this pose's error: a map point inserted at q = R p + t is off by
    /// δp + (R δθ) × (q − t). That offset is *considered*, not estimated: the state's map
    /// error is the map's drift since now (zero, plus one metre of its random walk so that P
    /// stays positive definite), and the start pose's covariance is kept to be added to every
    /// reported pose covariance ([`Self::pose_covariance`]). Estimating the offset instead
    /// (a map block correlated with the pose) leaves the heading to one weak signal, the
    /// map-relative tilt rate against the Earth rate, which a map rebuilt as the vehicle
    /// drives corrupts: on roadway-500m it turned a 0.006° heading error into 0.25° in 30 s.
    pub fn start_map(&mut self) {
        // (δφ, δρ) of the map = (R δθ, δp) of the pose now.
        let mut g = Matrix6::zeros();
        g.fixed_view_mut::<3, 3>(0, 3).copy_from(&self.x.nav.r);
        g.fixed_view_mut::<3, 3>(3, 0)
            .copy_from(&Matrix3::identity());
        let pose = self.p.fixed_view::<6, 6>(idx::P, idx::P).into_owned();
        self.restart_map_states(g * pose * g.transpose());
        self.last_good = (self.x, self.p);
    }

    /// The map states at zero, anchored at the vehicle, uncorrelated, with the variance of one
    /// metre of drift (P stays positive definite); `considered`: the map's own offset in G,
    /// (δφ, δρ), carried in the reported covariance ([`Self::pose_covariance`]).
    fn restart_map_states(&mut self, considered: Matrix6<f64>) {
        self.x.map = MapFrame {
            anchor: self.x.nav.p,
            ..Default::default()
        };
        self.map_start = Some((self.x.nav.p, considered));
        let zero = SMatrix::<f64, 6, N>::zeros();
        self.p.fixed_rows_mut::<6>(idx::MR).copy_from(&zero);
        self.p
            .fixed_columns_mut::<6>(idx::MR)
            .copy_from(&zero.transpose());
        let (rot, trans) = self.noise.map_variances(1.0);
        for k in 0..3 {
            self.p[(idx::MR + k, idx::MR + k)] = rot;
            self.p[(idx::MT + k, idx::MT + k)] = trans;
        }
    }

    /// Tracks against a saved map, fixed in G (localization): the saved map is the frame the
    /// vehicle navigates in, so its states are zero and stay so (no drift: a frozen map is not
    /// renewed; the variance of one metre of the nominal drift keeps P positive definite).
    /// Its placement in G (`rot_var` rad², `trans_var` m²: how well the mapping drive tied it
    /// to the survey) is *considered*, like a new map's start offset ([`Self::start_map`]):
    /// added to every reported pose covariance, never estimated — estimated, the wheels'
    /// scale error and the INS would move the map under the vehicle.
    pub fn fix_map(&mut self, rot_var: f64, trans_var: f64) {
        self.restart_map_states(Matrix6::from_diagonal(&nalgebra::Vector6::new(
            rot_var, rot_var, rot_var, trans_var, trans_var, trans_var,
        )));
        self.noise.map_rotation_rw = 0.0;
        self.noise.map_translation_rw = 0.0;
        self.map_fixed = true;
        self.last_good = (self.x, self.p);
    }

    /// Puts the vehicle at `p` (in G) with position covariance `cov`, uncorrelated with the
    /// rest of the state (a relocalization: the position the filter had is what was wrong;
    /// its attitude, velocity and biases stay).
    pub fn relocate(&mut self, p: Vector3<f64>, cov: Matrix3<f64>) {
        self.x.nav.p = p;
        let zero = SMatrix::<f64, 3, N>::zeros();
        self.p.fixed_rows_mut::<3>(idx::P).copy_from(&zero);
        self.p
            .fixed_columns_mut::<3>(idx::P)
            .copy_from(&zero.transpose());
        self.p
            .fixed_view_mut::<3, 3>(idx::P, idx::P)
            .copy_from(&((cov + cov.transpose()) * 0.5));
        self.last_good = (self.x, self.p);
    }

    /// Whether [`Self::fix_map`] holds.
    pub fn map_fixed(&self) -> bool {
        self.map_fixed
    }

    /// Covariance of the pose (δp in G, δθ in I) in G: the filter's, relative to the local
    /// map's start, plus the start pose's own error carried to where the vehicle is now (a
    /// map turned by φ about c moves the vehicle by φ × (p − c) and turns it by Rᵀ φ).
    pub fn pose_covariance(&self) -> Matrix6<f64> {
        let own = self.p.fixed_view::<6, 6>(idx::P, idx::P).into_owned();
        let Some((c, start)) = &self.map_start else {
            return own;
        };
        let mut j = Matrix6::zeros();
        j.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&(-so3::hat(&(self.x.nav.p - c))));
        j.fixed_view_mut::<3, 3>(0, 3)
            .copy_from(&Matrix3::identity());
        j.fixed_view_mut::<3, 3>(3, 0)
            .copy_from(&self.x.nav.r.transpose());
        own + j * start * j.transpose()
    }

    /// Iterated update with at most `max_iter` Gauss-Newton steps; with `gate`, a measurement
    /// whose innovation χ² (at the prior) exceeds it is rejected and the state left unchanged.
    pub fn update(
        &mut self,
        model: &mut dyn MeasurementModel,
        max_iter: u32,
        gate: Option<f64>,
    ) -> UpdateOutcome {
        self.update_gated(model, max_iter, gate.map_or(Gate::None, Gate::Total))
    }

    /// Puts back a state and covariance saved before an update whose result the caller
    /// refuses (e.g. a LiDAR correction too large to be believed).
    pub fn restore(&mut self, x: State, p: Cov) {
        self.x = x;
        self.p = p;
        self.last_good = (x, p);
    }

    /// [`Self::update`] with any [`Gate`].
    pub fn update_gated(
        &mut self,
        model: &mut dyn MeasurementModel,
        max_iter: u32,
        gate: Gate,
    ) -> UpdateOutcome {
        let Some(p_inv) = self.p.cholesky().map(|c| c.inverse()) else {
            self.reset("covariance is not positive definite before an update");
            return UpdateOutcome::Failed;
        };
        let (x0, p0) = (self.x, self.p);
        let mut delta = ErrorVec::zeros();
        let mut xi = x0;
        let mut chi2 = 0.0;
        let mut posterior = self.p;
        let mut iterations = 0;
        for it in 0..max_iter.max(1) {
            let mut eq = NormalEquations::default();
            if !model.accumulate(&xi, &mut eq) || eq.rows == 0 {
                return UpdateOutcome::Failed;
            }
            let Some(chol) = (p_inv + eq.lambda).cholesky() else {
                return UpdateOutcome::Failed;
            };
            if it == 0 {
                chi2 = eq.rr - eq.eta.dot(&chol.solve(&eq.eta));
                let limit = match gate {
                    Gate::None => f64::INFINITY,
                    Gate::Total(g) => g,
                    Gate::PerRow(g) => g * eq.rows as f64,
                };
                // (A NaN χ² passes on to the health check below, which resets the filter.)
                if chi2 > limit {
                    return UpdateOutcome::Rejected { chi2 };
                }
            }
            // Gauss-Newton on the MAP cost about x0 (Bell & Cathey 1993; FAST-LIO2 eq. 18):
            // δ ← (P⁻¹ + Λ)⁻¹ (η + Λ δ), with r and H of this iterate.
            let next = chol.solve(&(eq.eta + eq.lambda * delta));
            posterior = chol.inverse();
            iterations = it + 1;
            let step = next - delta;
            delta = next;
            xi = x0.boxplus(&delta);
            if model.converged(&step) {
                break;
            }
        }
        self.x = xi;
        self.p = (posterior + posterior.transpose()) * 0.5;
        if !self.healthy() {
            // A failed update keeps nothing of its step.
            self.x = x0;
            self.p = p0;
            self.count_reset("state or covariance not finite / not positive after an update");
            return UpdateOutcome::Failed;
        }
        self.last_good = (self.x, self.p);
        UpdateOutcome::Accepted { chi2, iterations }
    }

    /// Scales the position, attitude and velocity blocks of the covariance by `factor` (≥ 1),
    /// with their cross terms, so that `P ← D P Dᵀ` stays positive definite: the filter admits
    /// it was overconfident about where it is, not about its biases (the gyro-bias prior is
    /// what holds the heading for half an hour) or the wheel scale.
    pub fn inflate(&mut self, factor: f64) {
        if !(factor.is_finite() && factor > 1.0) {
            return;
        }
        let s = factor.sqrt();
        for i in 0..N {
            for j in 0..N {
                let d = |k: usize| if k < idx::BG { s } else { 1.0 };
                self.p[(i, j)] *= d(i) * d(j);
            }
        }
        self.last_good = (self.x, self.p);
    }

    /// Finite state and a covariance with a positive, finite diagonal.
    pub fn healthy(&self) -> bool {
        self.x.is_finite() && (0..N).all(|i| self.p[(i, i)].is_finite() && self.p[(i, i)] > 0.0)
    }

    /// Marks the current state and covariance as good (after a healthy propagation): what
    /// `reset` goes back to. Saved together, so a reset never pairs a newer state with an
    /// older covariance.
    pub fn mark_good(&mut self) {
        self.last_good = (self.x, self.p);
    }

    /// Goes back to the last good state and covariance (when propagation produced a non-finite
    /// state or covariance) and says so.
    pub fn reset(&mut self, why: &str) {
        self.count_reset(why);
        (self.x, self.p) = self.last_good;
    }

    fn count_reset(&mut self, why: &str) {
        self.resets += 1;
        tracing::warn!(
            resets = self.resets,
            "filter diverged ({why}): back to the last good state"
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::earth::{EnuFrame, Geodetic};

    fn filter() -> Eskf {
        let mech = Mechanization::new(
            EnuFrame::new(Geodetic::from_degrees(39.0, 110.0, 1000.0)),
            true,
        );
        let x = State {
            b_g: Vector3::new(1e-6, -2e-6, 3e-6),
            b_a: Vector3::new(1e-3, -2e-3, 5e-4),
            ..State::new(
                Vector3::new(30.0, -20.0, -5.0),
                so3::exp(&Vector3::new(0.05, -0.1, 1.2)),
                Vector3::new(2.0, 1.5, -0.2),
            )
        };
        let noise = ProcessNoise::from_config(
            &ImuConfig::default(),
            &WheelConfig::default(),
            &OdometryConfig::default(),
        );
        Eskf::new(x, Cov::identity() * 1e-4, mech, noise)
    }

    /// Central differences of `f` with a step per input coordinate (columns of the Jacobian).
    fn jacobian_with_steps(f: &dyn Fn(&ErrorVec) -> ErrorVec, steps: &[f64; N]) -> Cov {
        let mut j = Cov::zeros();
        for c in 0..N {
            let mut d = ErrorVec::zeros();
            d[c] = steps[c];
            j.set_column(c, &((f(&d) - f(&(-d))) / (2.0 * steps[c])));
        }
        j
    }

    /// The transition matrix is the Jacobian of the nominal propagation w.r.t. the error state,
    /// block by block with a relative tolerance: a block of 1e-8 (the gravity gradient times dt)
    /// or 1e-6 (Coriolis) must be right, not merely small. Diagonal blocks are compared without
    /// their identity part, so a missing −2[ω_ie]× dt fails too.
    #[test]
    fn transition_matches_finite_differences_of_the_mechanization() {
        let eskf = filter();
        let s0 = ImuSample {
            t: 0,
            gyro: Vector3::new(0.02, -0.01, 0.4),
            accel: Vector3::new(0.5, 0.3, 9.9),
        };
        let s1 = ImuSample {
            t: 10_000_000,
            gyro: Vector3::new(0.03, -0.02, 0.38),
            accel: Vector3::new(0.45, 0.35, 9.85),
        };
        let inc_at = |x: &State| ImuIncrement {
            dt: 0.01,
            w0: s0.gyro - x.b_g,
            w1: s1.gyro - x.b_g,
            f0: s0.accel - x.b_a,
            f1: s1.accel - x.b_a,
        };
        let x0 = eskf.x;
        let x1 = State {
            nav: eskf.mechanization().propagate(&x0.nav, &inc_at(&x0)),
            ..x0
        };
        let step_of = |d: &ErrorVec| {
            let xd = x0.boxplus(d);
            let next = State {
                nav: eskf.mechanization().propagate(&xd.nav, &inc_at(&xd)),
                ..xd
            };
            next.boxminus(&x1)
        };
        // Steps per block: metres move gravity measurably (its gradient is 3e-6 /s²), angles and
        // biases stay in the linear range.
        let mut steps = [1e-6; N];
        steps[idx::P..idx::P + 3].fill(1e-1);
        steps[idx::V..idx::V + 3].fill(1e-3);
        steps[idx::BA..idx::BA + 3].fill(1e-4);
        steps[idx::S] = 1e-3;
        let num = jacobian_with_steps(&step_of, &steps);
        let analytic = eskf.transition(&inc_at(&x0));
        let blocks = [
            (idx::P, 3),
            (idx::TH, 3),
            (idx::V, 3),
            (idx::BG, 3),
            (idx::BA, 3),
            (idx::S, 1),
            (idx::MR, 3),
            (idx::MT, 3),
        ];
        for &(r0, rn) in &blocks {
            for &(c0, cn) in &blocks {
                let eye = |m: &Cov| {
                    let mut b = m.view((r0, c0), (rn, cn)).into_owned();
                    if r0 == c0 {
                        for k in 0..rn {
                            b[(k, k)] -= 1.0;
                        }
                    }
                    b
                };
                let (a, n) = (eye(&analytic), eye(&num));
                let scale = n.amax();
                // Terms of order ω² f dt³ are left out of F: 2 % of the small blocks, and an
                // absolute 1e-9 below which the finite differences themselves are noise.
                let tol = 2e-2 * scale + 1e-9;
                assert!(
                    (&a - &n).amax() <= tol,
                    "F block ({r0},{c0}): analytic {a} numeric {n}"
                );
            }
        }
        // The blocks the tolerance is meant to catch are really there.
        let grad = eskf.mechanization().gravity_gradient(&x0.nav.p);
        assert!(grad.amax() > 1e-6);
        assert!((analytic.fixed_view::<3, 3>(idx::V, idx::P) - grad * 0.01).amax() < 1e-15);
    }

    /// The gradient the transition uses is that of the exact WGS-84 normal gravity: free-air
    /// +3.086e-6 /s² per metre up, −γ/R per metre horizontally (gravity turns to the centre).
    #[test]
    fn gravity_gradient_matches_finite_differences_and_the_closed_form() {
        let eskf = filter();
        let mech = eskf.mechanization();
        let frame = mech.frame();
        let p = Vector3::new(800.0, -600.0, -120.0);
        let grad = mech.gravity_gradient(&p);
        let mut num = Matrix3::zeros();
        for axis in 0..3 {
            let mut d = Vector3::zeros();
            d[axis] = 5.0;
            num.set_column(
                axis,
                &((frame.gravity(&(p + d)) - frame.gravity(&(p - d))) / 10.0),
            );
        }
        assert!((grad - num).amax() < 1e-9, "{grad} vs {num}");
        let gamma = frame.gravity(&p).norm();
        let r_earth = 6.371e6;
        assert!((grad[(2, 2)] - 2.0 * gamma / r_earth).abs() < 0.01 * grad[(2, 2)].abs() + 2e-8);
        assert!((grad[(0, 0)] + gamma / r_earth).abs() < 0.02 * gamma / r_earth);
        assert!((grad[(1, 1)] + gamma / r_earth).abs() < 0.02 * gamma / r_earth);
    }

    /// A linear measurement of the error state: r = z − H (x ⊟ x_ref).
    struct Linear {
        x_ref: State,
        z: SMatrix<f64, 4, 1>,
        h: SMatrix<f64, 4, N>,
        noise: SMatrix<f64, 4, 4>,
    }
    impl MeasurementModel for Linear {
        fn accumulate(&mut self, x: &State, eq: &mut NormalEquations) -> bool {
            let r = self.z - self.h * x.boxminus(&self.x_ref);
            eq.add(&r, &self.h, &self.noise)
        }
    }

    fn random_problem(seed: u64) -> (Eskf, Linear) {
        use rand::{RngExt, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut eskf = filter();
        let a = Cov::from_fn(|_, _| rng.random_range(-1.0..1.0));
        eskf.p = a * a.transpose() * 1e-3 + Cov::identity() * 1e-5;
        let h = SMatrix::<f64, 4, N>::from_fn(|_, _| rng.random_range(-2.0..2.0));
        let b = SMatrix::<f64, 4, 4>::from_fn(|_, _| rng.random_range(-1.0..1.0));
        let noise = b * b.transpose() * 1e-2 + SMatrix::<f64, 4, 4>::identity() * 1e-3;
        let z = SMatrix::<f64, 4, 1>::from_fn(|_, _| rng.random_range(-0.1..0.1));
        let x_ref = eskf.x;
        (eskf, Linear { x_ref, z, h, noise })
    }

    /// The information-form iterated update equals the textbook covariance form
    /// K = P Hᵀ (H P Hᵀ + R)⁻¹, δ = K r, P⁺ = (I − K H) P on a linear problem, and its Woodbury
    /// χ² equals rᵀ (H P Hᵀ + R)⁻¹ r.
    #[test]
    fn update_equals_the_covariance_form_and_chi2_the_direct_one() {
        for seed in 0..20 {
            let (mut eskf, mut model) = random_problem(seed);
            let (p, x0) = (eskf.p, eskf.x);
            let r = model.z;
            let s = model.h * p * model.h.transpose() + model.noise;
            let s_inv = s.try_inverse().unwrap();
            let k = p * model.h.transpose() * s_inv;
            let delta = k * r;
            let p_post = (Cov::identity() - k * model.h) * p;
            let chi2_direct = (r.transpose() * s_inv * r)[0];
            let UpdateOutcome::Accepted { chi2, .. } = eskf.update(&mut model, 5, None) else {
                panic!("update refused")
            };
            let got = eskf.x.boxminus(&x0);
            assert!(
                (got - delta).amax() < 1e-9 * delta.amax().max(1e-3),
                "seed {seed}: δ {got} vs {delta}"
            );
            assert!((eskf.p - p_post).amax() < 1e-9 * p.amax(), "seed {seed}: P");
            assert!(
                (chi2 - chi2_direct).abs() < 1e-8 * chi2_direct.max(1.0),
                "seed {seed}: χ² {chi2} vs {chi2_direct}"
            );
        }
    }

    /// A gated-out update and a failed one leave state and covariance exactly as they were.
    #[test]
    fn rejected_and_failed_updates_keep_nothing() {
        let (mut eskf, mut model) = random_problem(7);
        let (x0, p0) = (eskf.x, eskf.p);
        assert!(matches!(
            eskf.update(&mut model, 5, Some(1e-9)),
            UpdateOutcome::Rejected { .. }
        ));
        assert_eq!((eskf.x, eskf.p), (x0, p0));
        assert_eq!(eskf.update(&mut Poison, 3, None), UpdateOutcome::Failed);
        assert_eq!((eskf.x, eskf.p), (x0, p0));
    }

    /// The per-row gate scales with the rows: the same χ² passes PerRow(χ²/4 + ε) and fails
    /// PerRow(χ²/4 − ε) on the 4-row problem, and `restore` puts a refused result back.
    #[test]
    fn the_per_row_gate_scales_with_the_rows_and_restore_undoes_an_update() {
        let (mut eskf, mut model) = random_problem(11);
        let (x0, p0) = (eskf.x, eskf.p);
        let UpdateOutcome::Accepted { chi2, .. } = eskf.update(&mut model, 5, None) else {
            panic!("update refused")
        };
        eskf.restore(x0, p0);
        assert_eq!((eskf.x, eskf.p), (x0, p0));
        let per_row = chi2 / 4.0;
        assert!(matches!(
            eskf.update_gated(&mut model, 5, Gate::PerRow(per_row * 0.999)),
            UpdateOutcome::Rejected { .. }
        ));
        assert_eq!((eskf.x, eskf.p), (x0, p0));
        assert!(matches!(
            eskf.update_gated(&mut model, 5, Gate::PerRow(per_row * 1.001)),
            UpdateOutcome::Accepted { .. }
        ));
    }

    /// Inflation scales p, θ, v and their cross terms only, and keeps P positive definite.
    #[test]
    fn inflation_leaves_bias_and_scale_blocks_alone() {
        let (mut eskf, _) = random_problem(3);
        let p0 = eskf.p;
        eskf.inflate(4.0);
        for i in 0..N {
            for j in 0..N {
                let f = match (i < idx::BG, j < idx::BG) {
                    (true, true) => 4.0,
                    (false, false) => 1.0,
                    _ => 2.0,
                };
                assert!((eskf.p[(i, j)] - f * p0[(i, j)]).abs() < 1e-15, "({i},{j})");
            }
        }
        assert!(eskf.p.cholesky().is_some());
    }

    struct Poison;
    impl MeasurementModel for Poison {
        fn accumulate(&mut self, _x: &State, eq: &mut NormalEquations) -> bool {
            let h = SMatrix::<f64, 1, N>::from_fn(|_, c| if c == idx::V { 1.0 } else { 0.0 });
            eq.add(
                &SMatrix::<f64, 1, 1>::new(f64::NAN),
                &h,
                &SMatrix::<f64, 1, 1>::new(1.0),
            )
        }
    }

    #[test]
    fn a_diverging_update_resets_to_the_last_good_state() {
        let mut eskf = filter();
        let before = eskf.x;
        assert_eq!(eskf.update(&mut Poison, 3, None), UpdateOutcome::Failed);
        assert_eq!(eskf.resets(), 1);
        assert!(eskf.healthy());
        assert_eq!(eskf.x, before);
    }

    #[test]
    fn block_covariance_propagation_equals_the_dense_product() {
        let mut eskf = filter();
        let mut p = Cov::identity() * 1e-4;
        for i in 0..N {
            for j in 0..N {
                p[(i, j)] += 1e-6 * ((i * 7 + j * 3) % 5) as f64 * if i == j { 1.0 } else { 0.1 };
            }
        }
        p = (p + p.transpose()) * 0.5;
        eskf.p = p;
        let s0 = ImuSample {
            t: 0,
            gyro: Vector3::new(0.02, -0.01, 0.4),
            accel: Vector3::new(0.5, 0.3, 9.9),
        };
        let s1 = ImuSample {
            t: 10_000_000,
            gyro: Vector3::new(0.03, -0.02, 0.38),
            accel: Vector3::new(0.45, 0.35, 9.85),
        };
        let inc = ImuIncrement {
            dt: 0.01,
            w0: s0.gyro - eskf.x.b_g,
            w1: s1.gyro - eskf.x.b_g,
            f0: s0.accel - eskf.x.b_a,
            f1: s1.accel - eskf.x.b_a,
        };
        let f = eskf.transition(&inc);
        let mut dense = f * p * f.transpose();
        let noise_only = {
            let mut e = filter();
            e.p = Cov::zeros();
            let metres = e.x.nav.v.norm() * 0.01;
            e.add_process_noise(0.01, metres);
            e.p
        };
        dense += noise_only;
        eskf.propagate(&s0, &s1);
        assert!(
            (eskf.p - dense).amax() < 1e-18,
            "{}",
            (eskf.p - dense).amax()
        );
    }

    /// Where a map point q (in G) truly is, to first order in the error state: through the map's
    /// error, Δq = δφ_m × (q − c) + δρ_m.
    fn map_point_jacobian(x: &State, q: &Vector3<f64>) -> SMatrix<f64, 3, N> {
        let mut j = SMatrix::<f64, 3, N>::zeros();
        j.fixed_view_mut::<3, 3>(0, idx::MR)
            .copy_from(&(-so3::hat(&(q - x.map.anchor))));
        j.fixed_view_mut::<3, 3>(0, idx::MT)
            .copy_from(&Matrix3::identity());
        j
    }

    fn random_cov(seed: u64) -> Cov {
        let mut state = seed;
        let mut next = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((state >> 11) as f64 / (1u64 << 53) as f64) - 0.5
        };
        let a = Cov::from_fn(|_, _| next() * 0.01);
        a * a.transpose() + Cov::identity() * 1e-8
    }

    /// Moving the anchor changes how the map's error is written, not what it is: the
    /// covariance of any map point, and its cross-covariance with the pose, stay the same.
    #[test]
    fn anchoring_the_map_elsewhere_keeps_every_map_points_uncertainty() {
        let mut e = filter();
        e.p = random_cov(7);
        e.x.map.anchor = Vector3::new(-400.0, 250.0, 12.0);
        let before = (e.x, e.p);
        e.anchor_map_at(&Vector3::new(35.0, -18.0, -4.0));
        assert_eq!(e.x.map.anchor, Vector3::new(35.0, -18.0, -4.0));
        for q in [
            Vector3::new(40.0, -20.0, -3.0),
            Vector3::new(-1000.0, 5.0, 0.0),
        ] {
            let (j0, j1) = (
                map_point_jacobian(&before.0, &q),
                map_point_jacobian(&e.x, &q),
            );
            let (c0, c1) = (j0 * before.1 * j0.transpose(), j1 * e.p * j1.transpose());
            assert!((c0 - c1).amax() <= 1e-9 * c0.amax(), "{c0} {c1}");
            let pose = |p: &Cov, j: &SMatrix<f64, 3, N>| j * p.fixed_columns::<6>(idx::P);
            assert!((pose(&before.1, &j0) - pose(&e.p, &j1)).amax() <= 1e-9 * c0.amax());
        }
        assert!(e.p.cholesky().is_some());
    }

    /// A map started at the pose: the state's map error restarts at zero (the map's drift from
    /// now on), the start pose's own error is carried in the reported covariance, moved to
    /// where the vehicle goes: a heading error at the start grows into a position error.
    #[test]
    fn a_map_started_at_the_pose_keeps_the_poses_error_in_the_reported_covariance() {
        let mut e = filter();
        for (k, sigma) in [0.1, 0.2, 0.05, 1e-3, 2e-3, 3e-3].iter().enumerate() {
            e.p[(k, k)] = sigma * sigma;
        }
        let start = e.p.fixed_view::<6, 6>(idx::P, idx::P).into_owned();
        e.start_map();
        assert_eq!(e.x.map.anchor, e.x.nav.p);
        assert!(e.p.cholesky().is_some(), "P positive definite");
        assert_eq!(e.p.fixed_view::<6, 6>(idx::P, idx::MR), Matrix6::zeros());
        // Right at the start the report holds the pose's own covariance twice over (the
        // filter's and the map's, which it will soon be tied to).
        assert!((e.pose_covariance() - start * 2.0).amax() < 1e-15);
        // 100 m on, with the filter's own pose pinned to the map (its covariance tiny), the
        // start heading's variance σ²_ψ is a lateral position variance of σ²_ψ · (100 m)².
        e.p.fixed_view_mut::<6, 6>(idx::P, idx::P)
            .copy_from(&(Matrix6::identity() * 1e-12));
        let up = e.x.nav.r.transpose() * Vector3::z();
        let psi_var = (up.transpose() * start.fixed_view::<3, 3>(3, 3) * up)[0];
        let east = Vector3::x() * 100.0;
        e.x.nav.p += east;
        let c = e.pose_covariance();
        let north = Vector3::y();
        let lateral = (north.transpose() * c.fixed_view::<3, 3>(0, 0) * north)[0];
        let expect = start[(1, 1)] + psi_var * 1e4 + 1e-12;
        assert!(
            (lateral / expect - 1.0).abs() < 1e-9,
            "{lateral} vs {expect}"
        );
        assert!(c.cholesky().is_some());
    }

    /// The map's pose error wanders with distance, not time: standing still adds nothing,
    /// 100 m at 2 m/s add σ² · 100 m.
    #[test]
    fn the_map_error_grows_with_distance_not_time() {
        let mut e = filter();
        let rw = e.noise.map_rotation_rw;
        let step = 10_000_000;
        let sample = |k: i64| ImuSample {
            t: k * step,
            gyro: Vector3::zeros(),
            accel: Vector3::new(0.0, 0.0, 9.8),
        };
        let drive = |e: &mut Eskf, speed: f64, steps: i64| {
            let before = e.p[(idx::MR + 2, idx::MR + 2)];
            for k in 0..steps {
                e.x.nav.v = Vector3::new(speed, 0.0, 0.0);
                e.propagate(&sample(k), &sample(k + 1));
            }
            e.p[(idx::MR + 2, idx::MR + 2)] - before
        };
        assert_eq!(drive(&mut e, 0.0, 1000), 0.0);
        let grown = drive(&mut e, 2.0, 5000);
        assert!((grown / (rw * rw * 100.0) - 1.0).abs() < 1e-6, "{grown}");
    }
}
