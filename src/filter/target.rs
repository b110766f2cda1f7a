//! A target sighting as a filter measurement (localizing, `estimator::target_fix`): a sphere
//! seen at c in I that is the surveyed target q in G says q = p + R c.
//!
//! With the error state δp in G and δθ in I (R ← R Exp(δθ)): r = q − (p + R c), and
//! ∂h/∂δp = I, ∂h/∂δθ = −R [c]×. The noise is the detection's (in I, rotated into G) plus the
//! survey's.

use super::eskf::{MeasurementModel, NormalEquations};
use super::state::{N, State, idx};
use crate::math::so3::hat;
use nalgebra::{Matrix3, SMatrix, Vector3};

pub struct TargetSighting {
    /// The sphere's centre in I.
    pub centre_i: Vector3<f64>,
    /// Its covariance in I, m².
    pub covariance_i: Matrix3<f64>,
    /// The target's surveyed centre in G.
    pub target_g: Vector3<f64>,
    /// 1σ of the survey, m.
    pub survey_sigma_m: f64,
}

impl TargetSighting {
    /// h(x) = p + R c: where the sphere is in G by the state `x`.
    pub fn predicted(&self, x: &State) -> Vector3<f64> {
        x.nav.p + x.nav.r * self.centre_i
    }

    /// ∂h/∂δx at `x`.
    pub fn jacobian(&self, x: &State) -> SMatrix<f64, 3, N> {
        let mut h = SMatrix::<f64, 3, N>::zeros();
        h.fixed_view_mut::<3, 3>(0, idx::P)
            .copy_from(&Matrix3::identity());
        h.fixed_view_mut::<3, 3>(0, idx::TH)
            .copy_from(&(-x.nav.r * hat(&self.centre_i)));
        h
    }

    /// The measurement noise in G at `x`, m².
    pub fn noise(&self, x: &State) -> Matrix3<f64> {
        x.nav.r * self.covariance_i * x.nav.r.transpose()
            + Matrix3::identity() * self.survey_sigma_m.powi(2)
    }
}

impl MeasurementModel for TargetSighting {
    fn accumulate(&mut self, x: &State, eq: &mut NormalEquations) -> bool {
        let r = self.target_g - self.predicted(x);
        eq.add(&r, &self.jacobian(x), &self.noise(x))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::filter::ErrorVec;
    use crate::math::so3;

    #[test]
    fn jacobian_matches_finite_differences() {
        let x = State::new(
            Vector3::new(40.0, 18.0, 1.2),
            so3::exp(&Vector3::new(0.04, -0.08, 1.9)),
            Vector3::new(1.5, -0.3, 0.1),
        );
        let m = TargetSighting {
            centre_i: Vector3::new(2.1, -1.4, 0.6),
            covariance_i: Matrix3::identity() * 1e-4,
            target_g: Vector3::zeros(),
            survey_sigma_m: 0.02,
        };
        let analytic = m.jacobian(&x);
        let step = 1e-6;
        for c in 0..N {
            let mut d = ErrorVec::zeros();
            d[c] = step;
            let num = (m.predicted(&x.boxplus(&d)) - m.predicted(&x.boxplus(&(-d)))) / (2.0 * step);
            let col = analytic.column(c);
            assert!(
                (num - col).norm() < 1e-7 * (1.0 + col.norm()),
                "column {c}: numeric {num:?}, analytic {col:?}"
            );
        }
    }
}
