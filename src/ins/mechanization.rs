//! Strapdown mechanization between two IMU samples.
//!
//! Continuous model (G Earth-fixed, I body):
//!   ṗ = v,  v̇ = R (f − b_a) + g(p) − 2 ω_ie × v,  Ṙ = R [ω − b_g]× − [ω_ie]× R.
//! Samples are instantaneous values at their stamps (ROS `sensor_msgs/Imu`); between two samples
//! ω and f are taken linear in time. The rotation increment uses the two-sample coning term
//! `(1/12) ω_k × ω_{k+1} dt²`; the velocity increment integrates `exp([θ(τ)]×) f(τ)` to second
//! order in the rotation (rotation and sculling terms, evaluated in closed form for linear
//! inputs), and the position uses Simpson's rule on the velocity. On a stationary vehicle every
//! term cancels exactly, so the INS creates no motion out of the Earth rate, gravity or Coriolis.

use crate::earth::EnuFrame;
use crate::math::so3;
use nalgebra::{Matrix3, Vector3};
use std::cell::Cell;

/// Gravity is re-evaluated exactly (geodetic conversion, Somigliana) when the vehicle has moved
/// this far from the last evaluation; in between it is extrapolated with the gradient measured
/// there. The second-order remainder is |Δp|² γ / R² ≈ 2.4e-11 m/s² at 10 m.
const GRAVITY_REFRESH_M: f64 = 10.0;

/// g at a point and its gradient ∂g/∂p there.
#[derive(Clone, Copy, Debug)]
struct GravityCache {
    p: Vector3<f64>,
    g: Vector3<f64>,
    gradient: Matrix3<f64>,
}

/// Nominal navigation state of I in G.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NavState {
    pub p: Vector3<f64>,
    /// R_GI.
    pub r: Matrix3<f64>,
    pub v: Vector3<f64>,
}

/// Bias-corrected inputs of one interval [t_k, t_k + dt].
#[derive(Clone, Copy, Debug)]
pub struct ImuIncrement {
    pub dt: f64,
    /// ω − b_g at t_k and t_k+1 (rad/s, in I, including the Earth rate as the gyro sees it).
    pub w0: Vector3<f64>,
    pub w1: Vector3<f64>,
    /// f − b_a at t_k and t_k+1 (m/s², in I).
    pub f0: Vector3<f64>,
    pub f1: Vector3<f64>,
}

/// The mechanization and its Earth model.
#[derive(Clone, Debug)]
pub struct Mechanization {
    frame: EnuFrame,
    /// ω_ie^G, or zero with Earth-rate compensation disabled (ablation).
    omega_ie: Vector3<f64>,
    gravity_cache: Cell<Option<GravityCache>>,
}

impl Mechanization {
    pub fn new(frame: EnuFrame, earth_rate: bool) -> Self {
        let omega_ie = if earth_rate {
            frame.earth_rate()
        } else {
            Vector3::zeros()
        };
        Self {
            frame,
            omega_ie,
            gravity_cache: Cell::new(None),
        }
    }

    pub fn frame(&self) -> &EnuFrame {
        &self.frame
    }

    /// ω_ie^G as the mechanization uses it (zero when the compensation is disabled).
    pub fn omega_ie(&self) -> Vector3<f64> {
        self.omega_ie
    }

    /// Gravity at `p` in G: exact at the cache point, extrapolated with the gradient within
    /// `GRAVITY_REFRESH_M` of it.
    pub fn gravity(&self, p: &Vector3<f64>) -> Vector3<f64> {
        let cache = match self.gravity_cache.get() {
            Some(c) if (p - c.p).norm_squared() < GRAVITY_REFRESH_M * GRAVITY_REFRESH_M => c,
            _ => {
                let c = self.evaluate_gravity(p);
                self.gravity_cache.set(Some(c));
                c
            }
        };
        cache.g + cache.gradient * (p - cache.p)
    }

    /// ∂g/∂p near `p`, as measured at the gravity cache point (the error state's transition
    /// uses it).
    pub fn gravity_gradient(&self, p: &Vector3<f64>) -> Matrix3<f64> {
        self.gravity(p);
        self.gravity_cache
            .get()
            .map_or_else(Matrix3::zeros, |c| c.gradient)
    }

    fn evaluate_gravity(&self, p: &Vector3<f64>) -> GravityCache {
        let step = 1.0;
        let mut gradient = Matrix3::zeros();
        for axis in 0..3 {
            let mut d = Vector3::zeros();
            d[axis] = step;
            let diff = (self.frame.gravity(&(p + d)) - self.frame.gravity(&(p - d))) / (2.0 * step);
            gradient.set_column(axis, &diff);
        }
        GravityCache {
            p: *p,
            g: self.frame.gravity(p),
            gradient,
        }
    }

    /// Velocity increment of the specific force over `[0, h]` expressed in the frame of I at 0,
    /// relative to G's rotation: `∫₀ʰ exp([θ(τ)]×) f(τ) dτ` to second order in θ, with
    /// `θ(τ) = a τ + b τ²/2` (a = rate at 0, b = its slope) and `f(τ) = c + d τ`.
    fn delta_v_body(
        a: &Vector3<f64>,
        b: &Vector3<f64>,
        c: &Vector3<f64>,
        d: &Vector3<f64>,
        h: f64,
    ) -> Vector3<f64> {
        let h2 = h * h;
        let h3 = h2 * h;
        let h4 = h3 * h;
        let first = c * h + d * (h2 / 2.0);
        // ∫ θ × f
        let rot = a.cross(c) * (h2 / 2.0)
            + (a.cross(d) + b.cross(c) * 0.5) * (h3 / 3.0)
            + b.cross(d) * (h4 / 8.0);
        // ∫ ½ θ × (θ × f), leading term.
        let second = a.cross(&a.cross(c)) * (h3 / 6.0);
        first + rot + second
    }

    /// Rotation vector of the body relative to G over `[0, h]` for rates linear from `a` with slope
    /// `b` (including the coning term).
    fn delta_theta(a: &Vector3<f64>, b: &Vector3<f64>, h: f64) -> Vector3<f64> {
        // ∫ω = a h + b h²/2; coning ½∫θ×ω = (1/12) a × (a + b h) h² for linear rates.
        a * h + b * (h * h / 2.0) + a.cross(b) * (h * h * h / 12.0)
    }

    /// Propagates `s` over one interval. No heap allocation.
    pub fn propagate(&self, s: &NavState, u: &ImuIncrement) -> NavState {
        let h = u.dt;
        // R_k+1 = exp(−[ω_ie]× h) R_k exp(θ_gyro): the Earth turns under the body.
        let b_gyro = (u.w1 - u.w0) / h;
        let theta_gyro = Self::delta_theta(&u.w0, &b_gyro, h);
        let r_next = so3::exp(&(-self.omega_ie * h)) * s.r * so3::exp(&theta_gyro);
        // Rates relative to G at both ends (the gyro sees ω_GI + Rᵀ ω_ie; the Earth's share in
        // body axes turns with the body, so it is removed with R at each end).
        let a = u.w0 - s.r.transpose() * self.omega_ie;
        let a1 = u.w1 - r_next.transpose() * self.omega_ie;
        let b = (a1 - a) / h;
        let c = u.f0;
        let d = (u.f1 - u.f0) / h;

        let dv_full = s.r * Self::delta_v_body(&a, &b, &c, &d, h);
        let dv_half = s.r * Self::delta_v_body(&a, &b, &c, &d, h / 2.0);

        // Gravity and Coriolis at the middle of the interval.
        let p_mid = s.p + s.v * (h / 2.0);
        let g = self.gravity(&p_mid);
        let v_mid_guess = s.v + dv_half + g * (h / 2.0);
        let coriolis = -2.0 * self.omega_ie.cross(&v_mid_guess);
        let accel_other = g + coriolis;

        let v_next = s.v + dv_full + accel_other * h;
        // Simpson on v(τ) = v0 + Δv_f(τ) + a_o τ: ∫ = v0 h + h/6 (4 Δv_f(h/2) + Δv_f(h)) + a_o h²/2.
        let p_next =
            s.p + s.v * h + (dv_half * 4.0 + dv_full) * (h / 6.0) + accel_other * (h * h / 2.0);
        NavState {
            p: p_next,
            r: so3::reorthonormalize(&r_next),
            v: v_next,
        }
    }
}
