//! SE(3) alignment of the estimate onto the truth by Umeyama's method without scale, as
//! `evo.core.geometry.umeyama_alignment(..., with_scale=False)` computes it.
//! Umeyama, S.: Least-squares estimation of transformation parameters between two point
//! patterns. IEEE PAMI 13(4), 1991 — equation numbers below are the paper's.

use anyhow::{Result, bail};
use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};

/// The T_G_Gest that minimises Σ‖p_true,k − T · p_est,k‖² over rotations and translations.
/// Fails, as evo does, when the points span less than a plane (e.g. a straight line): the
/// rotation about that line is then undetermined.
pub fn umeyama_se3(est: &[Vector3<f64>], truth: &[Vector3<f64>]) -> Result<Isometry3<f64>> {
    if est.len() != truth.len() || est.is_empty() {
        bail!(
            "alignment needs equally many estimate and truth points (got {} and {})",
            est.len(),
            truth.len()
        );
    }
    let n = est.len() as f64;
    // Means, eq. 34 and 35.
    let mean_x = est.iter().sum::<Vector3<f64>>() / n;
    let mean_y = truth.iter().sum::<Vector3<f64>>() / n;
    // Covariance, eq. 38.
    let mut cov = Matrix3::zeros();
    for (x, y) in est.iter().zip(truth) {
        cov += (y - mean_y) * (x - mean_x).transpose();
    }
    cov /= n;
    let svd = cov.svd(true, true);
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
        bail!("SVD of the alignment covariance did not converge");
    };
    let rank = svd
        .singular_values
        .iter()
        .filter(|&&d| d > f64::EPSILON)
        .count();
    if rank < 2 {
        bail!(
            "degenerate covariance rank {rank} (the associated positions lie on a line or a point): \
             SE(3) alignment is not possible"
        );
    }
    // S, eq. 43: keep a right-handed rotation (Kabsch).
    let mut s = Matrix3::identity();
    if u.determinant() * v_t.determinant() < 0.0 {
        s[(2, 2)] = -1.0;
    }
    // Rotation, eq. 40; translation, eq. 41 with c = 1.
    let r = Rotation3::from_matrix_unchecked(u * s * v_t);
    let t = mean_y - r * mean_x;
    Ok(Isometry3::from_parts(
        Translation3::from(t),
        UnitQuaternion::from_rotation_matrix(&r),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn recovers_a_known_rigid_motion() {
        let truth: Vec<Vector3<f64>> = (0..50)
            .map(|k| Vector3::new(k as f64, (k as f64 * 0.3).sin() * 5.0, 0.1 * k as f64))
            .collect();
        let t_known = Isometry3::new(Vector3::new(3.0, -2.0, 0.5), Vector3::new(0.01, -0.02, 0.7));
        // est = T⁻¹ · truth, so aligning est onto truth must give T back.
        let est: Vec<Vector3<f64>> = truth
            .iter()
            .map(|p| t_known.inverse_transform_vector(&(p - t_known.translation.vector)))
            .collect();
        let t = umeyama_se3(&est, &truth).unwrap();
        assert!(
            (t.translation.vector - t_known.translation.vector).norm() < 1e-9,
            "{t}"
        );
        assert!(t.rotation.angle_to(&t_known.rotation) < 1e-9);
    }

    #[test]
    fn a_straight_line_is_degenerate() {
        let line: Vec<Vector3<f64>> = (0..10).map(|k| Vector3::new(k as f64, 0.0, 0.0)).collect();
        assert!(
            umeyama_se3(&line, &line)
                .unwrap_err()
                .to_string()
                .contains("degenerate")
        );
    }
}
