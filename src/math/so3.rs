//! SO(3): `hat`, `vee`, `exp`, `log` and the left/right Jacobians.
//!
//! Small angles take explicit Taylor branches (θ < `SMALL_ANGLE`), so every function is accurate
//! to machine precision down to θ = 0; `log` is computed from the quaternion with `atan2`, which
//! stays accurate up to θ = π.

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};

/// Below this angle the closed forms lose digits to cancellation; use series instead.
const SMALL_ANGLE: f64 = 1e-4;

/// The skew-symmetric matrix `[w]×` with `[w]× v = w × v`.
#[inline]
pub fn hat(w: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -w.z, w.y, w.z, 0.0, -w.x, -w.y, w.x, 0.0)
}

/// Inverse of [`hat`] (reads the skew part of `m`).
#[inline]
pub fn vee(m: &Matrix3<f64>) -> Vector3<f64> {
    Vector3::new(
        0.5 * (m[(2, 1)] - m[(1, 2)]),
        0.5 * (m[(0, 2)] - m[(2, 0)]),
        0.5 * (m[(1, 0)] - m[(0, 1)]),
    )
}

/// `(sin θ / θ, (1 − cos θ) / θ², (θ − sin θ) / θ³)` for θ = |w|, with Taylor branches.
#[inline]
fn rodrigues_coefficients(theta2: f64) -> (f64, f64, f64) {
    if theta2 < SMALL_ANGLE * SMALL_ANGLE {
        (
            1.0 - theta2 / 6.0 * (1.0 - theta2 / 20.0),
            0.5 - theta2 / 24.0 * (1.0 - theta2 / 30.0),
            1.0 / 6.0 - theta2 / 120.0 * (1.0 - theta2 / 42.0),
        )
    } else {
        let theta = theta2.sqrt();
        let (s, c) = theta.sin_cos();
        (
            s / theta,
            (1.0 - c) / theta2,
            (theta - s) / (theta2 * theta),
        )
    }
}

/// Exp: rotation vector → rotation matrix (Rodrigues).
#[inline]
pub fn exp(w: &Vector3<f64>) -> Matrix3<f64> {
    let (a, b, _) = rodrigues_coefficients(w.norm_squared());
    let k = hat(w);
    Matrix3::identity() + k * a + k * k * b
}

/// Exp as a unit quaternion.
#[inline]
pub fn exp_quat(w: &Vector3<f64>) -> UnitQuaternion<f64> {
    let theta2 = w.norm_squared();
    let half = if theta2 < SMALL_ANGLE * SMALL_ANGLE {
        // sin(θ/2)/θ ≈ 1/2 − θ²/48
        (0.5 - theta2 / 48.0, 1.0 - theta2 / 8.0)
    } else {
        let theta = theta2.sqrt();
        let (s, c) = (0.5 * theta).sin_cos();
        (s / theta, c)
    };
    UnitQuaternion::new_normalize(nalgebra::Quaternion::new(
        half.1,
        w.x * half.0,
        w.y * half.0,
        w.z * half.0,
    ))
}

/// Log: unit quaternion → rotation vector with |w| ≤ π.
#[inline]
pub fn log_quat(q: &UnitQuaternion<f64>) -> Vector3<f64> {
    // q and −q are the same rotation: take the one with w ≥ 0 so the angle is ≤ π.
    let (w, v) = if q.w < 0.0 {
        (-q.w, -q.imag())
    } else {
        (q.w, q.imag())
    };
    let n = v.norm();
    if n < 1e-8 {
        // θ = 2 atan2(n, w) ≈ 2 n / w (1 − n²/(3w²)).
        v * (2.0 / w) * (1.0 - n * n / (3.0 * w * w))
    } else {
        v * (2.0 * n.atan2(w) / n)
    }
}

/// Log: rotation matrix → rotation vector with |w| ≤ π.
#[inline]
pub fn log(r: &Matrix3<f64>) -> Vector3<f64> {
    log_quat(&UnitQuaternion::from_rotation_matrix(
        &Rotation3::from_matrix_unchecked(*r),
    ))
}

/// Right Jacobian `J_r(w)`: `Exp(w + δ) ≈ Exp(w) Exp(J_r(w) δ)`.
#[inline]
pub fn right_jacobian(w: &Vector3<f64>) -> Matrix3<f64> {
    let (_, b, c) = rodrigues_coefficients(w.norm_squared());
    let k = hat(w);
    Matrix3::identity() - k * b + k * k * c
}

/// Left Jacobian `J_l(w) = J_r(−w)`: `Exp(w + δ) ≈ Exp(J_l(w) δ) Exp(w)`.
#[inline]
pub fn left_jacobian(w: &Vector3<f64>) -> Matrix3<f64> {
    right_jacobian(&-w)
}

/// `J_r(w)⁻¹ = I + ½[w]× + (1/θ² − (1 + cos θ)/(2 θ sin θ)) [w]×²`.
#[inline]
pub fn right_jacobian_inv(w: &Vector3<f64>) -> Matrix3<f64> {
    let theta2 = w.norm_squared();
    let d = if theta2 < SMALL_ANGLE * SMALL_ANGLE {
        1.0 / 12.0 + theta2 / 720.0
    } else {
        let theta = theta2.sqrt();
        let (s, c) = theta.sin_cos();
        1.0 / theta2 - (1.0 + c) / (2.0 * theta * s)
    };
    let k = hat(w);
    Matrix3::identity() + k * 0.5 + k * k * d
}

/// `J_l(w)⁻¹ = J_r(−w)⁻¹`.
#[inline]
pub fn left_jacobian_inv(w: &Vector3<f64>) -> Matrix3<f64> {
    right_jacobian_inv(&-w)
}

/// One Newton step towards the nearest rotation, `R (3I − RᵀR) / 2`: removes the rounding a
/// product of rotations accumulates (quadratic convergence; no trigonometry, no iteration).
#[inline]
pub fn reorthonormalize(r: &Matrix3<f64>) -> Matrix3<f64> {
    r * (Matrix3::identity() * 3.0 - r.transpose() * r) * 0.5
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::numdiff::{assert_matrix_close, numerical_jacobian};
    use proptest::prelude::*;

    /// The hard cases of manif/Sophus tests: zero, tiny, ordinary, close to and at π.
    pub(crate) fn hard_rotation_vectors() -> Vec<Vector3<f64>> {
        let axis = Vector3::new(0.3, -0.5, 0.8).normalize();
        let mut v = vec![Vector3::zeros()];
        for theta in [
            1e-11,
            1e-7,
            1e-4 * 0.999,
            1e-4 * 1.001,
            0.1,
            1.0,
            3.0,
            std::f64::consts::PI - 1e-6,
            std::f64::consts::PI,
        ] {
            v.push(axis * theta);
        }
        v.push(Vector3::new(std::f64::consts::PI, 0.0, 0.0));
        v
    }

    fn rotvec() -> impl Strategy<Value = Vector3<f64>> {
        (
            -1.0f64..1.0,
            -1.0f64..1.0,
            -1.0f64..1.0,
            0.0f64..std::f64::consts::PI,
        )
            .prop_map(|(x, y, z, t)| {
                let v = Vector3::new(x, y, z);
                if v.norm() < 1e-6 {
                    Vector3::zeros()
                } else {
                    v.normalize() * t
                }
            })
    }

    #[test]
    fn exp_matches_nalgebra_and_log_inverts_on_hard_cases() {
        for w in hard_rotation_vectors() {
            let r = exp(&w);
            let reference = Rotation3::new(w).into_inner();
            assert_matrix_close(&r, &reference, 1e-14, "exp vs nalgebra");
            assert!((r.transpose() * r - Matrix3::identity()).norm() < 1e-14);
            let back = log(&r);
            // At θ = π, w and −w are the same rotation.
            let ok = (back - w).norm() < 1e-9
                || (w.norm() > std::f64::consts::PI - 1e-3 && (back + w).norm() < 1e-9);
            assert!(ok, "log(exp({w:?})) = {back:?}");
            assert!((exp_quat(&w).to_rotation_matrix().into_inner() - r).norm() < 1e-14);
        }
    }

    #[test]
    fn tiny_angles_keep_full_precision() {
        let w = Vector3::new(1e-11, -2e-11, 3e-11);
        let back = log(&exp(&w));
        assert!((back - w).norm() < 1e-24, "{back:?}");
        let back = log_quat(&exp_quat(&w));
        assert!((back - w).norm() < 1e-24);
    }

    #[test]
    fn hat_vee_and_cross_product() {
        let w = Vector3::new(0.1, -2.0, 3.5);
        let v = Vector3::new(-1.0, 0.25, 4.0);
        assert!((hat(&w) * v - w.cross(&v)).norm() < 1e-15);
        assert_eq!(vee(&hat(&w)), w);
    }

    #[test]
    fn jacobians_match_finite_differences_on_hard_cases() {
        for w in hard_rotation_vectors() {
            if w.norm() > 3.1 {
                continue; // log wraps at π: finite differences cross the cut.
            }
            // J_r: δ ↦ Log(Exp(w)ᵀ Exp(w + δ)).
            let r0 = exp(&w);
            let j = numerical_jacobian(
                &|d: &[f64]| {
                    let dw = Vector3::new(d[0], d[1], d[2]);
                    log(&(r0.transpose() * exp(&(w + dw)))).as_slice().to_vec()
                },
                &[0.0; 3],
                1e-6,
            );
            assert_matrix_close(
                &right_jacobian(&w),
                &Matrix3::from_row_slice(&j),
                1e-8,
                "J_r",
            );
            let j = numerical_jacobian(
                &|d: &[f64]| {
                    let dw = Vector3::new(d[0], d[1], d[2]);
                    log(&(exp(&(w + dw)) * r0.transpose())).as_slice().to_vec()
                },
                &[0.0; 3],
                1e-6,
            );
            assert_matrix_close(
                &left_jacobian(&w),
                &Matrix3::from_row_slice(&j),
                1e-8,
                "J_l",
            );
            assert_matrix_close(
                &(right_jacobian(&w) * right_jacobian_inv(&w)),
                &Matrix3::identity(),
                1e-12,
                "J_r J_r⁻¹",
            );
            assert_matrix_close(
                &(left_jacobian(&w) * left_jacobian_inv(&w)),
                &Matrix3::identity(),
                1e-12,
                "J_l J_l⁻¹",
            );
        }
    }

    proptest! {
        #[test]
        fn exp_log_roundtrip(w in rotvec()) {
            let back = log(&exp(&w));
            prop_assert!((back - w).norm() < 1e-9 || w.norm() > std::f64::consts::PI - 1e-6);
        }

        #[test]
        fn adjoint_identity(w in rotvec(), v in rotvec()) {
            // R Exp(v) Rᵀ = Exp(R v)
            let r = exp(&w);
            let lhs = r * exp(&v) * r.transpose();
            prop_assert!((lhs - exp(&(r * v))).norm() < 1e-12);
        }
    }
}
