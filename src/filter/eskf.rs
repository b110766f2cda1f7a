//! Error-state Kalman filter: propagation with the INS and the generic iterated update.
//!
//! Continuous error dynamics for the right-multiplicative attitude error (derived from the
//! mechanization in `ins`; the Earth-rate terms cancel in δθ̇):
//!   δṗ = δv
//!   δθ̇ = −[ω − b_g]× δθ − δb_g − n_g
//!   δv̇ = −R [f − b_a]× δθ − R δb_a + (∂g/∂p) δp − 2 [ω_ie]× δv − R n_a
//!   δḃ_g = n_bg,  δḃ_a = n_ba,  δṡ = n_s
//! discretised per IMU interval with the exact attitude block `Exp(−(ω − b_g) dt)` and the
//! second-order terms of the position and velocity rows.
//!
//! Update (iterated, information form as FAST-LIO2 — K = (Hᵀ R⁻¹ H + P⁻¹)⁻¹ Hᵀ R⁻¹): a model
//! adds Λ = Hᵀ R⁻¹ H, η = Hᵀ R⁻¹ r and rᵀ R⁻¹ r at a linearisation point, for any number of rows;
//! Gauss-Newton iterates δ ← (P⁻¹ + Λ)⁻¹ (η + Λ δ); the posterior covariance (P⁻¹ + Λ)⁻¹ is
//! symmetric positive definite by construction. The χ² of the innovation follows from the same
//! sums (Woodbury): rᵀ S⁻¹ r = rᵀ R⁻¹ r − ηᵀ (P⁻¹ + Λ)⁻¹ η.

use super::state::{Cov, ErrorVec, N, State, idx};
use crate::config::{ImuConfig, WheelConfig};
use crate::ins::{ImuIncrement, Mechanization};
use crate::math::so3;
use crate::sensors::ImuSample;
use nalgebra::{Matrix3, SMatrix, Vector3};

/// Continuous-time noise densities (σ per √Hz).
#[derive(Clone, Copy, Debug)]
pub struct ProcessNoise {
    pub gyro: f64,
    pub accel: f64,
    pub gyro_bias_rw: f64,
    pub accel_bias_rw: f64,
    pub scale_rw: f64,
}

impl ProcessNoise {
    pub fn from_config(imu: &ImuConfig, wheel: &WheelConfig) -> Self {
        Self {
            gyro: imu.gyroscope_noise_density,
            accel: imu.accelerometer_noise_density,
            gyro_bias_rw: imu.gyroscope_random_walk,
            accel_bias_rw: imu.accelerometer_random_walk,
            scale_rw: wheel.scale_factor_random_walk,
        }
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
}

/// A measurement model: fills the normal equations at a linearisation point.
pub trait MeasurementModel {
    /// Adds this measurement's rows linearised at `x`; false when it cannot be linearised there.
    fn accumulate(&mut self, x: &State, eq: &mut NormalEquations) -> bool;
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
        self.x.nav = self.mech.propagate(&self.x.nav, &inc);
        // F P Fᵀ where only the first 9 rows of F (position, attitude, velocity) differ from
        // the identity: 45 % of the dense product's work.
        let f_top = f_mat.fixed_rows::<9>(0);
        let mut fp = self.p;
        fp.fixed_rows_mut::<9>(0).copy_from(&(f_top * self.p));
        let mut next = fp;
        next.fixed_columns_mut::<9>(0)
            .copy_from(&(fp * f_top.transpose()));
        self.p = next;
        self.add_process_noise(dt);
    }

    /// Error-state transition over one interval, linearised at the state before it. Rows 9..16
    /// (biases, scale factor) are the identity; `propagate` relies on that.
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

    fn add_process_noise(&mut self, dt: f64) {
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
    }

    /// Iterated update with at most `max_iter` Gauss-Newton steps; with `gate`, a measurement
    /// whose innovation χ² (at the prior) exceeds it is rejected and the state left unchanged.
    pub fn update(
        &mut self,
        model: &mut dyn MeasurementModel,
        max_iter: u32,
        gate: Option<f64>,
    ) -> UpdateOutcome {
        let Some(p_inv) = self.p.cholesky().map(|c| c.inverse()) else {
            self.reset("covariance is not positive definite before an update");
            return UpdateOutcome::Failed;
        };
        let x0 = self.x;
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
                if let Some(g) = gate
                    && chi2 > g
                {
                    return UpdateOutcome::Rejected { chi2 };
                }
            }
            let next = chol.solve(&(eq.eta + eq.lambda * delta));
            posterior = chol.inverse();
            iterations = it + 1;
            let step = (next - delta).amax();
            delta = next;
            xi = x0.boxplus(&delta);
            if step < 1e-10 {
                break;
            }
        }
        self.x = xi;
        self.p = (posterior + posterior.transpose()) * 0.5;
        if !self.healthy() {
            self.reset("state or covariance not finite / not positive after an update");
            return UpdateOutcome::Failed;
        }
        self.last_good = (self.x, self.p);
        UpdateOutcome::Accepted { chi2, iterations }
    }

    /// Scales the covariance by `factor` (≥ 1): the filter admits it was overconfident.
    pub fn inflate(&mut self, factor: f64) {
        if factor.is_finite() && factor > 1.0 {
            self.p *= factor;
        }
    }

    /// Finite state and a covariance with a positive, finite diagonal.
    pub fn healthy(&self) -> bool {
        self.x.is_finite() && (0..N).all(|i| self.p[(i, i)].is_finite() && self.p[(i, i)] > 0.0)
    }

    /// Goes back to the last good state (after an update that diverged, or when propagation
    /// produced a non-finite covariance) and says so.
    pub fn reset(&mut self, why: &str) {
        self.resets += 1;
        tracing::warn!(
            resets = self.resets,
            "filter diverged ({why}): back to the last good state"
        );
        let (x, p) = self.last_good;
        // Keep the latest time's velocity/position if finite; otherwise the whole last good state.
        self.x = if self.x.is_finite() {
            State {
                b_g: x.b_g,
                b_a: x.b_a,
                scale: x.scale,
                ..self.x
            }
        } else {
            x
        };
        self.p = p;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::earth::{EnuFrame, Geodetic};
    use crate::math::numdiff::{assert_dmatrix_close, numerical_jacobian_matrix};
    use nalgebra::DMatrix;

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
        let noise = ProcessNoise::from_config(&ImuConfig::default(), &WheelConfig::default());
        Eskf::new(x, Cov::identity() * 1e-4, mech, noise)
    }

    /// The transition matrix is the Jacobian of the nominal propagation w.r.t. the error state.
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
        let num = numerical_jacobian_matrix(
            &|d: &[f64]| {
                let xd = x0.boxplus(&ErrorVec::from_column_slice(d));
                let next = State {
                    nav: eskf.mechanization().propagate(&xd.nav, &inc_at(&xd)),
                    ..xd
                };
                next.boxminus(&x1).as_slice().to_vec()
            },
            &[0.0; N],
            1e-6,
        );
        let analytic = eskf.transition(&inc_at(&x0));
        let a = DMatrix::from_iterator(N, N, analytic.iter().cloned());
        // Terms of order ω² f dt³ are left out of F (≈ 3e-7 here).
        assert_dmatrix_close(&a, &num, 1e-6, "F");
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
            e.add_process_noise(0.01);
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
}
