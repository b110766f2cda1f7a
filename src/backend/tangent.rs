//! The backend's conventions in one place: how the frontend's pose covariance becomes the pose
//! graph's, and how the frontend's motion between two keyframes becomes an odometry factor.
//!
//! Frontend (`Eskf::pose_covariance`, docs/conventions.md): a pose `(R, p)` of I in G perturbed as
//! `p' = p + δp` (δp in G) and `R' = R · Exp(δθ)` (δθ in I), ordered `[δp; δθ]`.
//! Graph (`graph::factor`): `X ⊕ ξ = X · Exp(ξ)`, `ξ = [ρ; φ]` translation first. To first order
//! `X · Exp(ξ) = (R · Exp(φ), p + R ρ)`, so `ρ = Rᵀ δp` and `φ = δθ`: the map is one rotation
//! of the translation block.

use crate::math::{se3, so3};
use nalgebra::{Isometry3, Matrix3, Matrix6, SymmetricEigen};

/// `J` with `ξ = J [δp; δθ]` at a pose of rotation `r`.
fn frontend_to_graph_jacobian(r: &Matrix3<f64>) -> Matrix6<f64> {
    let mut j = Matrix6::identity();
    j.fixed_view_mut::<3, 3>(0, 0).copy_from(&r.transpose());
    j
}

/// The frontend's covariance of `pose` (δp in G, δθ in I) in the graph's tangent at `pose`.
pub fn frontend_to_graph(pose: &Isometry3<f64>, cov: &Matrix6<f64>) -> Matrix6<f64> {
    let j = frontend_to_graph_jacobian(&pose.rotation.to_rotation_matrix().into_inner());
    symmetric(&(j * cov * j.transpose()))
}

/// The inverse of [`frontend_to_graph`]: a graph marginal as the frontend (and the published
/// pose) states it.
pub fn graph_to_frontend(pose: &Isometry3<f64>, cov: &Matrix6<f64>) -> Matrix6<f64> {
    let r = pose.rotation.to_rotation_matrix().into_inner();
    let mut j = Matrix6::identity();
    j.fixed_view_mut::<3, 3>(0, 0).copy_from(&r);
    symmetric(&(j * cov * j.transpose()))
}

/// Carries a frontend-convention covariance of the pose `from` to the pose `to = from · Δ`
/// when `Δ` itself is exact: a turn δθ at `from` moves `to` by `−R_from [Δp]× δθ` and turns it by
/// `ΔRᵀ δθ` (the same carrying as the local map's start offset in `Eskf::pose_covariance`).
pub fn carry_frontend(
    from: &Isometry3<f64>,
    to: &Isometry3<f64>,
    cov: &Matrix6<f64>,
) -> Matrix6<f64> {
    let d = from.inverse() * to;
    let r_from = from.rotation.to_rotation_matrix().into_inner();
    let dr = d.rotation.to_rotation_matrix().into_inner();
    let mut j = Matrix6::identity();
    j.fixed_view_mut::<3, 3>(0, 3)
        .copy_from(&(-r_from * so3::hat(&d.translation.vector)));
    j.fixed_view_mut::<3, 3>(3, 3).copy_from(&dr.transpose());
    symmetric(&(j * cov * j.transpose()))
}

/// Noise floor of an odometry factor: what the frontend's own covariance cannot be trusted to
/// go below over a step of `distance_m` (random walk per metre), plus a constant.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OdometryFloor {
    pub sigma_m_per_sqrt_m: f64,
    pub sigma_rad_per_sqrt_m: f64,
    pub sigma_m_min: f64,
    pub sigma_rad_min: f64,
}

impl OdometryFloor {
    /// Diagonal floor covariance (graph tangent) for a step of `distance_m`.
    pub fn covariance(&self, distance_m: f64) -> Matrix6<f64> {
        let d = distance_m.max(0.0);
        let t = self.sigma_m_per_sqrt_m.powi(2) * d + self.sigma_m_min.powi(2);
        let r = self.sigma_rad_per_sqrt_m.powi(2) * d + self.sigma_rad_min.powi(2);
        Matrix6::from_diagonal(&nalgebra::Vector6::new(t, t, t, r, r, r))
    }
}

/// The odometry factor between two keyframes of the frontend: the relative pose
/// `Z = T_i⁻¹ T_j` and its covariance in the graph's tangent at `Z`.
///
/// With right perturbations `X_j = X_i · Z` gives `ξ_j = Ad(Z⁻¹) ξ_i + ξ_z` to first order; if the
/// frontend's error over the step is independent of its error at `i` (a random walk: the
/// considered start offset and everything else it had at `i` are carried rigidly),
/// `Σ_z = Σ_j − Ad(Z⁻¹) Σ_i Ad(Z⁻¹)ᵀ`. That difference is projected onto the positive
/// semi-definite cone (an update between the keyframes can make it indefinite) and the floor
/// added.
pub fn odometry_between(
    t_i: &Isometry3<f64>,
    cov_i: &Matrix6<f64>,
    t_j: &Isometry3<f64>,
    cov_j: &Matrix6<f64>,
    floor: &OdometryFloor,
) -> (Isometry3<f64>, Matrix6<f64>) {
    let z = t_i.inverse() * t_j;
    let gi = frontend_to_graph(t_i, cov_i);
    let gj = frontend_to_graph(t_j, cov_j);
    let ad = se3::adjoint(&z.inverse());
    let growth = psd_part(&(gj - ad * gi * ad.transpose()));
    (
        z,
        symmetric(&(growth + floor.covariance(z.translation.vector.norm()))),
    )
}

/// The part of a symmetric matrix on the positive semi-definite cone (negative eigenvalues set
/// to zero): the nearest PSD matrix in the Frobenius norm.
pub fn psd_part(m: &Matrix6<f64>) -> Matrix6<f64> {
    let e = SymmetricEigen::new(symmetric(m));
    let d = e.eigenvalues.map(|v| v.max(0.0));
    symmetric(&(e.eigenvectors * Matrix6::from_diagonal(&d) * e.eigenvectors.transpose()))
}

fn symmetric(m: &Matrix6<f64>) -> Matrix6<f64> {
    (m + m.transpose()) * 0.5
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion, Vector3, Vector6};
    use rand::SeedableRng;
    use rand_distr::{Distribution, StandardNormal};

    fn pose(t: [f64; 3], rpy: [f64; 3]) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(t[0], t[1], t[2]),
            UnitQuaternion::from_euler_angles(rpy[0], rpy[1], rpy[2]),
        )
    }

    /// A random covariance with correlations and very different scales per axis.
    fn covariance(rng: &mut rand_chacha::ChaCha8Rng) -> Matrix6<f64> {
        let a = Matrix6::<f64>::from_fn(|_, _| StandardNormal.sample(rng));
        let s = Matrix6::from_diagonal(&Vector6::new(0.03, 0.01, 0.02, 0.004, 0.002, 0.006));
        s * (a * a.transpose() / 6.0 + Matrix6::identity() * 0.2) * s
    }

    fn sample(rng: &mut rand_chacha::ChaCha8Rng, cov: &Matrix6<f64>) -> Vector6<f64> {
        let l = cov.cholesky().unwrap().l();
        l * Vector6::from_fn(|_, _| StandardNormal.sample(rng))
    }

    /// Perturbs a pose the frontend's way.
    fn perturb_frontend(x: &Isometry3<f64>, d: &Vector6<f64>) -> Isometry3<f64> {
        let r = x.rotation * so3::exp_quat(&d.fixed_rows::<3>(3).into_owned());
        Isometry3::from_parts(
            Translation3::from(x.translation.vector + d.fixed_rows::<3>(0)),
            r,
        )
    }

    fn sample_covariance(xs: &[Vector6<f64>]) -> Matrix6<f64> {
        let mean = xs.iter().sum::<Vector6<f64>>() / xs.len() as f64;
        xs.iter()
            .map(|x| (x - mean) * (x - mean).transpose())
            .sum::<Matrix6<f64>>()
            / (xs.len() - 1) as f64
    }

    /// `|A − B|` relative to the diagonal scale of B (entrywise, normalised by √(B_ii B_jj)).
    fn assert_close(a: &Matrix6<f64>, b: &Matrix6<f64>, tol: f64, what: &str) {
        for i in 0..6 {
            for j in 0..6 {
                let scale = (b[(i, i)] * b[(j, j)]).sqrt();
                let e = (a[(i, j)] - b[(i, j)]).abs() / scale;
                assert!(
                    e < tol,
                    "{what}: ({i},{j}) {} vs {}: {e}",
                    a[(i, j)],
                    b[(i, j)]
                );
            }
        }
    }

    #[test]
    fn frontend_covariance_in_the_graph_tangent_matches_monte_carlo() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let x = pose([10.0, -4.0, 2.0], [0.3, -0.2, 2.1]);
        let cov = covariance(&mut rng);
        let xs: Vec<Vector6<f64>> = (0..40_000)
            .map(|_| {
                let perturbed = perturb_frontend(&x, &sample(&mut rng, &cov));
                se3::log(&(x.inverse() * perturbed))
            })
            .collect();
        assert_close(
            &frontend_to_graph(&x, &cov),
            &sample_covariance(&xs),
            0.03,
            "graph tangent",
        );
        let back = graph_to_frontend(&x, &frontend_to_graph(&x, &cov));
        assert!((back - cov).norm() < 1e-15);
    }

    #[test]
    fn carrying_a_covariance_matches_monte_carlo() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(8);
        let from = pose([1.0, 2.0, 0.5], [0.05, 0.1, -0.7]);
        let delta = pose([30.0, 5.0, -1.0], [0.0, 0.02, 1.2]);
        let to = from * delta;
        let cov = covariance(&mut rng);
        let xs: Vec<Vector6<f64>> = (0..40_000)
            .map(|_| {
                let moved = perturb_frontend(&from, &sample(&mut rng, &cov)) * delta;
                let dp = moved.translation.vector - to.translation.vector;
                let dth = so3::log_quat(&(to.rotation.inverse() * moved.rotation));
                Vector6::new(dp.x, dp.y, dp.z, dth.x, dth.y, dth.z)
            })
            .collect();
        assert_close(
            &carry_frontend(&from, &to, &cov),
            &sample_covariance(&xs),
            0.03,
            "carried",
        );
    }

    /// Simulates the frontend's error as a random walk: the error at j is the error at i carried
    /// rigidly plus an independent step error. The odometry factor's covariance must be that of
    /// the step, as the relative pose's spread shows.
    #[test]
    fn odometry_covariance_is_the_step_error_of_a_random_walk() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        let t_i = pose([100.0, 40.0, -3.0], [0.02, -0.03, 0.8]);
        let z_true = pose([1.0, 0.05, 0.01], [0.0, 0.001, 0.17]);
        let t_j = t_i * z_true;
        let cov_i = covariance(&mut rng);
        let step = covariance(&mut rng) * 0.01; // the step's own error, in the graph tangent at Z
        // Σ_j = Ad(Z⁻¹) Σ_i Ad(Z⁻¹)ᵀ + step, stated in the frontend's convention.
        let ad = se3::adjoint(&z_true.inverse());
        let gj = ad * frontend_to_graph(&t_i, &cov_i) * ad.transpose() + step;
        let cov_j = graph_to_frontend(&t_j, &gj);
        let zero = OdometryFloor {
            sigma_m_per_sqrt_m: 0.0,
            sigma_rad_per_sqrt_m: 0.0,
            sigma_m_min: 0.0,
            sigma_rad_min: 0.0,
        };
        let (z, cz) = odometry_between(&t_i, &cov_i, &t_j, &cov_j, &zero);
        assert!((z.translation.vector - z_true.translation.vector).norm() < 1e-12);
        assert_close(&cz, &step, 1e-6, "step covariance");
        // And against a Monte-Carlo of the relative pose of sampled estimates.
        let xs: Vec<Vector6<f64>> = (0..40_000)
            .map(|_| {
                let ei = sample(&mut rng, &frontend_to_graph(&t_i, &cov_i));
                let es = sample(&mut rng, &step);
                let xi = t_i * se3::exp(&ei);
                let xj = xi * z_true * se3::exp(&es);
                se3::log(&(z_true.inverse() * (xi.inverse() * xj)))
            })
            .collect();
        assert_close(&cz, &sample_covariance(&xs), 0.03, "relative pose spread");
    }

    #[test]
    fn an_indefinite_difference_is_projected_and_the_floor_added() {
        // The frontend became more certain while standing between two keyframes (an update).
        let t_i = pose([3.0, 1.0, 0.0], [0.0, 0.0, 0.4]);
        let cov_i = Matrix6::identity() * 1e-4;
        let cov_j = Matrix6::identity() * 0.5e-4;
        let floor = OdometryFloor {
            sigma_m_per_sqrt_m: 0.01,
            sigma_rad_per_sqrt_m: 0.01,
            sigma_m_min: 0.001,
            sigma_rad_min: 1e-4,
        };
        let (z, c) = odometry_between(&t_i, &cov_i, &t_i, &cov_j, &floor);
        assert!(se3::log(&z).norm() < 1e-12);
        let expected = Matrix6::from_diagonal(&Vector6::new(1e-6, 1e-6, 1e-6, 1e-8, 1e-8, 1e-8));
        assert!((c - expected).norm() < 1e-15, "{c}");
        // Moving 4 m adds the per-metre part.
        let t_j = t_i * pose([4.0, 0.0, 0.0], [0.0; 3]);
        let (_, c) = odometry_between(
            &t_i,
            &(Matrix6::identity() * 1e-9),
            &t_j,
            &(Matrix6::identity() * 1e-9),
            &floor,
        );
        assert!(c[(0, 0)] >= 4.0 * 1e-4 + 1e-6 - 1e-12, "{c}");
        assert!(c.cholesky().is_some());
        let _ = Vector3::<f64>::zeros();
    }
}
