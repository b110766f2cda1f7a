//! SE(3) on `nalgebra::Isometry3`: `exp`, `log`, adjoint, left/right Jacobians.
//!
//! Tangent vector `ξ = [ρ; φ]` (translation first, then rotation), `T = Exp(ξ)` with
//! `R = Exp(φ)`, `t = J_l(φ) ρ` (Barfoot, "State Estimation for Robotics", §7.1.9).

use super::so3;
use nalgebra::{Isometry3, Matrix3, Matrix6, Translation3, UnitQuaternion, Vector3, Vector6};

fn split(xi: &Vector6<f64>) -> (Vector3<f64>, Vector3<f64>) {
    (
        xi.fixed_rows::<3>(0).into_owned(),
        xi.fixed_rows::<3>(3).into_owned(),
    )
}

/// Exp: `ξ = [ρ; φ]` → pose.
pub fn exp(xi: &Vector6<f64>) -> Isometry3<f64> {
    let (rho, phi) = split(xi);
    let t = so3::left_jacobian(&phi) * rho;
    Isometry3::from_parts(Translation3::from(t), so3::exp_quat(&phi))
}

/// Log: pose → `ξ = [ρ; φ]` with |φ| ≤ π.
pub fn log(pose: &Isometry3<f64>) -> Vector6<f64> {
    let phi = so3::log_quat(&pose.rotation);
    let rho = so3::left_jacobian_inv(&phi) * pose.translation.vector;
    let mut xi = Vector6::zeros();
    xi.fixed_rows_mut::<3>(0).copy_from(&rho);
    xi.fixed_rows_mut::<3>(3).copy_from(&phi);
    xi
}

/// Adjoint `Ad(T)` with `T Exp(ξ) T⁻¹ = Exp(Ad(T) ξ)`: `[[R, [t]× R], [0, R]]`.
pub fn adjoint(pose: &Isometry3<f64>) -> Matrix6<f64> {
    let r = pose.rotation.to_rotation_matrix().into_inner();
    let tr = so3::hat(&pose.translation.vector) * r;
    block(&r, &tr, &Matrix3::zeros(), &r)
}

fn block(a: &Matrix3<f64>, b: &Matrix3<f64>, c: &Matrix3<f64>, d: &Matrix3<f64>) -> Matrix6<f64> {
    let mut m = Matrix6::zeros();
    m.fixed_view_mut::<3, 3>(0, 0).copy_from(a);
    m.fixed_view_mut::<3, 3>(0, 3).copy_from(b);
    m.fixed_view_mut::<3, 3>(3, 0).copy_from(c);
    m.fixed_view_mut::<3, 3>(3, 3).copy_from(d);
    m
}

/// Barfoot's `Q(ρ, φ)`, the translation–rotation block of the left Jacobian.
fn q_block(rho: &Vector3<f64>, phi: &Vector3<f64>) -> Matrix3<f64> {
    let t2 = phi.norm_squared();
    // Below 0.1 rad the closed forms cancel badly (θ⁵ in a denominator): three-term series.
    let (c1, c2, c3) = if t2 < 0.01 {
        (
            1.0 / 6.0 - t2 / 120.0 + t2 * t2 / 5040.0,
            1.0 / 24.0 - t2 / 720.0 + t2 * t2 / 40320.0,
            1.0 / 120.0 - t2 / 2520.0 + t2 * t2 / 120960.0,
        )
    } else {
        let t = t2.sqrt();
        let (s, c) = t.sin_cos();
        (
            (t - s) / (t2 * t),
            (t2 + 2.0 * c - 2.0) / (2.0 * t2 * t2),
            (2.0 * t - 3.0 * s + t * c) / (2.0 * t2 * t2 * t),
        )
    };
    let p = so3::hat(phi);
    let r = so3::hat(rho);
    let pr = p * r;
    let rp = r * p;
    let prp = pr * p;
    r * 0.5 + (pr + rp + prp) * c1 + (p * pr + rp * p - prp * 3.0) * c2 + (prp * p + p * prp) * c3
}

/// Left Jacobian: `Exp(ξ + δ) ≈ Exp(J_l(ξ) δ) Exp(ξ)`.
pub fn left_jacobian(xi: &Vector6<f64>) -> Matrix6<f64> {
    let (rho, phi) = split(xi);
    let jl = so3::left_jacobian(&phi);
    block(&jl, &q_block(&rho, &phi), &Matrix3::zeros(), &jl)
}

/// Right Jacobian: `Exp(ξ + δ) ≈ Exp(ξ) Exp(J_r(ξ) δ)`; `J_r(ξ) = J_l(−ξ)`.
pub fn right_jacobian(xi: &Vector6<f64>) -> Matrix6<f64> {
    left_jacobian(&-xi)
}

/// `J_l(ξ)⁻¹ = [[J⁻¹, −J⁻¹ Q J⁻¹], [0, J⁻¹]]` with `J = J_l(φ)`.
pub fn left_jacobian_inv(xi: &Vector6<f64>) -> Matrix6<f64> {
    let (rho, phi) = split(xi);
    let ji = so3::left_jacobian_inv(&phi);
    block(
        &ji,
        &(-ji * q_block(&rho, &phi) * ji),
        &Matrix3::zeros(),
        &ji,
    )
}

/// `J_r(ξ)⁻¹ = J_l(−ξ)⁻¹`.
pub fn right_jacobian_inv(xi: &Vector6<f64>) -> Matrix6<f64> {
    left_jacobian_inv(&-xi)
}

/// A pose from a translation and a rotation matrix (re-orthonormalised).
pub fn from_rt(r: &Matrix3<f64>, t: &Vector3<f64>) -> Isometry3<f64> {
    Isometry3::from_parts(Translation3::from(*t), UnitQuaternion::from_matrix(r))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::numdiff::{assert_dmatrix_close, numerical_jacobian_matrix};
    use nalgebra::DMatrix;
    use proptest::prelude::*;

    fn hard_twists() -> Vec<Vector6<f64>> {
        let rho = Vector3::new(1.5, -0.7, 2.0);
        let axis = Vector3::new(-0.2, 0.9, 0.4).normalize();
        let mut v = Vec::new();
        for theta in [
            0.0,
            1e-11,
            1e-6,
            0.0999,
            0.1001,
            0.5,
            2.0,
            std::f64::consts::PI - 1e-3,
        ] {
            let mut xi = Vector6::zeros();
            xi.fixed_rows_mut::<3>(0).copy_from(&rho);
            xi.fixed_rows_mut::<3>(3).copy_from(&(axis * theta));
            v.push(xi);
        }
        v
    }

    fn to_dm(m: &Matrix6<f64>) -> DMatrix<f64> {
        DMatrix::from_iterator(6, 6, m.iter().cloned())
    }

    fn v6(d: &[f64]) -> Vector6<f64> {
        Vector6::from_column_slice(d)
    }

    #[test]
    fn exp_log_roundtrip_on_hard_cases() {
        for xi in hard_twists() {
            let back = log(&exp(&xi));
            assert!((back - xi).norm() < 1e-9, "{xi:?} -> {back:?}");
        }
    }

    #[test]
    fn exp_of_pure_translation_and_pure_rotation() {
        let xi = Vector6::new(1.0, 2.0, 3.0, 0.0, 0.0, 0.0);
        assert!((exp(&xi).translation.vector - Vector3::new(1.0, 2.0, 3.0)).norm() < 1e-15);
        // A rotation of π/2 about z applied to ρ = (1,0,0) moves along an arc: t = J_l ρ = (2/π, 2/π, 0).
        let xi = Vector6::new(
            std::f64::consts::FRAC_PI_2,
            0.0,
            0.0,
            0.0,
            0.0,
            std::f64::consts::FRAC_PI_2,
        );
        let t = exp(&xi).translation.vector;
        assert!((t - Vector3::new(1.0, 1.0, 0.0)).norm() < 1e-12, "{t:?}");
    }

    #[test]
    fn jacobians_match_finite_differences() {
        for xi in hard_twists() {
            let x0 = exp(&xi);
            let num_l = numerical_jacobian_matrix(
                &|d: &[f64]| {
                    log(&(exp(&(xi + v6(d))) * x0.inverse()))
                        .as_slice()
                        .to_vec()
                },
                &[0.0; 6],
                1e-6,
            );
            assert_dmatrix_close(&to_dm(&left_jacobian(&xi)), &num_l, 1e-7, "SE3 J_l");
            let num_r = numerical_jacobian_matrix(
                &|d: &[f64]| {
                    log(&(x0.inverse() * exp(&(xi + v6(d)))))
                        .as_slice()
                        .to_vec()
                },
                &[0.0; 6],
                1e-6,
            );
            assert_dmatrix_close(&to_dm(&right_jacobian(&xi)), &num_r, 1e-7, "SE3 J_r");
            let id = left_jacobian(&xi) * left_jacobian_inv(&xi);
            assert!((id - Matrix6::identity()).norm() < 1e-10);
            let id = right_jacobian(&xi) * right_jacobian_inv(&xi);
            assert!((id - Matrix6::identity()).norm() < 1e-10);
        }
    }

    #[test]
    fn adjoint_matches_finite_differences() {
        for xi in hard_twists() {
            let t = exp(&xi);
            let num = numerical_jacobian_matrix(
                &|d: &[f64]| log(&(t * exp(&v6(d)) * t.inverse())).as_slice().to_vec(),
                &[0.0; 6],
                1e-6,
            );
            assert_dmatrix_close(&to_dm(&adjoint(&t)), &num, 1e-7, "Ad");
        }
    }

    proptest! {
        #[test]
        fn roundtrip(a in prop::array::uniform6(-3.0f64..3.0)) {
            let mut xi = v6(&a);
            let phi = xi.fixed_rows::<3>(3).norm();
            if phi > 3.0 { let s = 3.0 / phi; for i in 3..6 { xi[i] *= s; } }
            prop_assert!((log(&exp(&xi)) - xi).norm() < 1e-8);
        }
    }
}
