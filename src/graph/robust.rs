//! Robust kernels on the squared Mahalanobis distance `s = rᵀ Ω r` of one factor.
//!
//! A factor's error is `½ ρ(s)`; the solver weighs its normal equations by `w = ρ'(s)`
//! (iteratively reweighted least squares). `ρ` is GTSAM's `2 · loss(√s)` for the same kernel, so
//! errors compare with GTSAM's robust noise models.

/// The kernel applied to one factor.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Kernel {
    /// Plain least squares: `ρ(s) = s`.
    None,
    /// Huber with threshold `k` (in Mahalanobis units): quadratic inside, linear outside.
    Huber(f64),
    /// Cauchy (Lorentzian) with scale `k`: `ρ(s) = k² ln(1 + s/k²)`.
    Cauchy(f64),
    /// Geman-McClure with scale `c`: `ρ(s) = c² s / (c² + s)`. It is what switchable constraints
    /// (Sünderhauf & Protzel 2012) become once the switch variable is eliminated (Black &
    /// Rangarajan's duality): the optimal switch is `c² / (c² + s)` and the weight its square.
    /// [`super::PoseGraph`] runs it under graduated non-convexity (Yang et al. 2020): the scale
    /// starts at `c √μ` with μ large enough to make the loop convex and shrinks to `c`.
    GemanMcClure(f64),
}

impl Kernel {
    /// True when the parameter is usable (finite and positive).
    pub fn is_valid(&self) -> bool {
        match *self {
            Kernel::None => true,
            Kernel::Huber(k) | Kernel::Cauchy(k) | Kernel::GemanMcClure(k) => {
                k.is_finite() && k > 0.0
            }
        }
    }

    /// `ρ(s)`.
    pub fn rho(&self, s: f64) -> f64 {
        match *self {
            Kernel::None => s,
            Kernel::Huber(k) => {
                let r = s.sqrt();
                if r <= k { s } else { 2.0 * k * r - k * k }
            }
            Kernel::Cauchy(k) => k * k * (s / (k * k)).ln_1p(),
            Kernel::GemanMcClure(c) => c * c * s / (c * c + s),
        }
    }

    /// `ρ'(s)`, the IRLS weight.
    pub fn weight(&self, s: f64) -> f64 {
        match *self {
            Kernel::None => 1.0,
            Kernel::Huber(k) => {
                let r = s.sqrt();
                if r <= k { 1.0 } else { k / r }
            }
            Kernel::Cauchy(k) => 1.0 / (1.0 + s / (k * k)),
            Kernel::GemanMcClure(c) => {
                let a = c * c / (c * c + s);
                a * a
            }
        }
    }

    /// The same kernel with its scale multiplied by `√μ` (GNC's continuation; μ = 1 is the
    /// kernel itself).
    pub fn scaled(&self, mu: f64) -> Kernel {
        match *self {
            Kernel::GemanMcClure(c) => Kernel::GemanMcClure(c * mu.sqrt()),
            k => k,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn weight_is_the_derivative_of_rho() {
        for kernel in [
            Kernel::None,
            Kernel::Huber(1.345),
            Kernel::Cauchy(2.0),
            Kernel::GemanMcClure(3.0),
        ] {
            for s in [0.01, 0.5, 1.0, 3.0, 25.0, 1e4] {
                let h = 1e-6 * s;
                let num = (kernel.rho(s + h) - kernel.rho(s - h)) / (2.0 * h);
                assert!((num - kernel.weight(s)).abs() < 1e-6, "{kernel:?} s={s}");
            }
        }
    }

    #[test]
    fn huber_matches_gtsam_loss() {
        // GTSAM Huber loss(x) = x²/2 (|x| ≤ k), k|x| − k²/2 otherwise; our error is ½ρ(x²).
        let k = 1.5;
        for x in [0.3f64, 1.5, 4.0] {
            let gtsam = if x <= k {
                0.5 * x * x
            } else {
                k * x - 0.5 * k * k
            };
            assert!((0.5 * Kernel::Huber(k).rho(x * x) - gtsam).abs() < 1e-12);
        }
        assert!(!Kernel::Cauchy(f64::NAN).is_valid() && !Kernel::Huber(0.0).is_valid());
    }
}
