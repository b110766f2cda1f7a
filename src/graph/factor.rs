//! Factors of the pose graph: their residuals, errors and Jacobians.
//!
//! Nodes are poses `T_G_I` (the body frame I in G). Perturbations are on the right,
//! `X ⊕ δ = X · Exp(δ)`, with `δ = [ρ; φ]` translation first (`math::se3`). Information matrices
//! are in the same order (translation first, as g2o writes them). A factor's error is
//! `½ ρ(rᵀ Ω r)` with `ρ` its robust kernel: with no kernel this is GTSAM's `0.5 Σ rᵀΩr`, and the
//! between residual is GTSAM's `BetweenFactor<Pose3>` one, `Log(Z⁻¹ · X_i⁻¹ · X_j)` (GTSAM orders
//! the same tangent rotation first; the numbers are equal once Ω is permuted alike).

use super::robust::Kernel;
use crate::math::{se3, so3};
use nalgebra::{Isometry3, Matrix3, Matrix6, Vector3, Vector6};

/// A pose `T_G_I`.
pub type Pose = Isometry3<f64>;

/// Index of a node in its [`super::PoseGraph`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct NodeId(pub usize);

/// What a factor measures.
#[derive(Clone, Debug, PartialEq)]
pub enum Measurement {
    /// Relative pose `T_from_to` (odometry, loop closure): residual `Log(Z⁻¹ · X_from⁻¹ · X_to)`.
    Between {
        from: NodeId,
        to: NodeId,
        t_from_to: Pose,
    },
    /// A point fixed to the node at `p_rel` (in I) observed at `p_target` (in G), e.g. a surveyed
    /// target: residual `p + R · p_rel − p_target` (3 rows).
    Position {
        node: NodeId,
        p_rel: Vector3<f64>,
        p_target: Vector3<f64>,
    },
    /// A full pose `T_G_I`: residual `Log(Z⁻¹ · X)`.
    Prior { node: NodeId, t_g_node: Pose },
}

/// One factor: a measurement, its information matrix and a robust kernel.
#[derive(Clone, Debug, PartialEq)]
pub struct Factor {
    pub measurement: Measurement,
    /// 6×6 (translation first); a position factor uses the top-left 3×3 only, the rest is zero.
    pub information: Matrix6<f64>,
    pub kernel: Kernel,
}

/// Why a factor cannot enter the graph.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Refusal {
    /// A NaN or infinity in the measurement, the information or the kernel parameter.
    NonFinite,
    /// A rotation that is not a unit quaternion.
    NotUnitQuaternion,
    /// Information not symmetric positive definite.
    NotPositiveDefinite,
    /// A node that the graph does not have.
    MissingNode,
    /// A between factor from a node to itself.
    SelfEdge,
    /// A robust kernel with a parameter ≤ 0.
    BadKernel,
}

impl std::fmt::Display for Refusal {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Refusal::NonFinite => "non-finite value",
            Refusal::NotUnitQuaternion => "quaternion is not of unit norm",
            Refusal::NotPositiveDefinite => "information matrix is not symmetric positive definite",
            Refusal::MissingNode => "refers to a node the graph does not have",
            Refusal::SelfEdge => "between factor from a node to itself",
            Refusal::BadKernel => "robust kernel parameter must be finite and > 0",
        })
    }
}

impl Factor {
    /// A between factor with a 6×6 information (translation first).
    pub fn between(from: NodeId, to: NodeId, t_from_to: Pose, information: Matrix6<f64>) -> Self {
        let measurement = Measurement::Between {
            from,
            to,
            t_from_to,
        };
        Self {
            measurement,
            information,
            kernel: Kernel::None,
        }
    }

    /// A position factor with a 3×3 information.
    pub fn position(
        node: NodeId,
        p_rel: Vector3<f64>,
        p_target: Vector3<f64>,
        information: Matrix3<f64>,
    ) -> Self {
        let mut info = Matrix6::zeros();
        info.fixed_view_mut::<3, 3>(0, 0).copy_from(&information);
        let measurement = Measurement::Position {
            node,
            p_rel,
            p_target,
        };
        Self {
            measurement,
            information: info,
            kernel: Kernel::None,
        }
    }

    /// A full-pose prior with a 6×6 information (translation first).
    pub fn prior(node: NodeId, t_g_node: Pose, information: Matrix6<f64>) -> Self {
        let measurement = Measurement::Prior { node, t_g_node };
        Self {
            measurement,
            information,
            kernel: Kernel::None,
        }
    }

    /// The same factor under a robust kernel.
    pub fn with_kernel(mut self, kernel: Kernel) -> Self {
        self.kernel = kernel;
        self
    }

    /// Rows of the residual: 3 for a position, 6 otherwise.
    pub fn dim(&self) -> usize {
        match self.measurement {
            Measurement::Position { .. } => 3,
            _ => 6,
        }
    }

    /// The nodes the factor constrains (one or two).
    pub fn nodes(&self) -> (NodeId, Option<NodeId>) {
        match self.measurement {
            Measurement::Between { from, to, .. } => (from, Some(to)),
            Measurement::Position { node, .. } | Measurement::Prior { node, .. } => (node, None),
        }
    }

    /// Checks everything but the existence of the nodes.
    pub fn validate(&self) -> Result<(), Refusal> {
        let finite = match &self.measurement {
            Measurement::Between { t_from_to, .. } => is_finite_pose(t_from_to),
            Measurement::Prior { t_g_node, .. } => is_finite_pose(t_g_node),
            Measurement::Position {
                p_rel, p_target, ..
            } => p_rel.iter().chain(p_target.iter()).all(|v| v.is_finite()),
        };
        if !finite || !self.information.iter().all(|v| v.is_finite()) {
            return Err(Refusal::NonFinite);
        }
        match &self.measurement {
            Measurement::Between { t_from_to: p, .. } | Measurement::Prior { t_g_node: p, .. }
                if !is_unit_quaternion(p) =>
            {
                return Err(Refusal::NotUnitQuaternion);
            }
            Measurement::Between { from, to, .. } if from == to => {
                return Err(Refusal::SelfEdge);
            }
            _ => {}
        }
        let n = self.dim();
        let info = self.information.view((0, 0), (n, n)).into_owned();
        let asym = (&info - info.transpose()).abs().max();
        if asym > 1e-9 * info.abs().max() || info.cholesky().is_none() {
            return Err(Refusal::NotPositiveDefinite);
        }
        if !self.kernel.is_valid() {
            return Err(Refusal::BadKernel);
        }
        Ok(())
    }

    /// The residual at the given poses (rows beyond [`Factor::dim`] are zero).
    pub fn residual(&self, poses: &[Pose]) -> Vector6<f64> {
        match &self.measurement {
            Measurement::Between {
                from,
                to,
                t_from_to,
            } => between_residual(&poses[from.0], &poses[to.0], t_from_to),
            Measurement::Position {
                node,
                p_rel,
                p_target,
            } => {
                let r = position_residual(&poses[node.0], p_rel, p_target);
                Vector6::new(r.x, r.y, r.z, 0.0, 0.0, 0.0)
            }
            Measurement::Prior { node, t_g_node } => {
                se3::log(&(t_g_node.inverse() * poses[node.0]))
            }
        }
    }

    /// `½ ρ(rᵀ Ω r)`.
    pub fn error(&self, poses: &[Pose]) -> f64 {
        let r = self.residual(poses);
        0.5 * self.kernel.rho(r.dot(&(self.information * r)))
    }

    /// Residual and Jacobians `J_r_x` of each node (in the order of [`Factor::nodes`]).
    pub fn linearize(&self, poses: &[Pose]) -> Linearized {
        match &self.measurement {
            Measurement::Between {
                from,
                to,
                t_from_to,
            } => {
                let (xi, xj) = (&poses[from.0], &poses[to.0]);
                let r = between_residual(xi, xj, t_from_to);
                let j_r_xj = se3::right_jacobian_inv(&r);
                let j_r_xi = -j_r_xj * se3::adjoint(&(xj.inverse() * xi));
                Linearized {
                    r,
                    j: [j_r_xi, j_r_xj],
                }
            }
            Measurement::Position {
                node,
                p_rel,
                p_target,
            } => {
                let x = &poses[node.0];
                let rot = x.rotation.to_rotation_matrix().into_inner();
                let r3 = position_residual(x, p_rel, p_target);
                let mut j = Matrix6::zeros();
                j.fixed_view_mut::<3, 3>(0, 0).copy_from(&rot);
                j.fixed_view_mut::<3, 3>(0, 3)
                    .copy_from(&(-rot * so3::hat(p_rel)));
                let r = Vector6::new(r3.x, r3.y, r3.z, 0.0, 0.0, 0.0);
                Linearized {
                    r,
                    j: [j, Matrix6::zeros()],
                }
            }
            Measurement::Prior { node, t_g_node } => {
                let r = se3::log(&(t_g_node.inverse() * poses[node.0]));
                Linearized {
                    r,
                    j: [se3::right_jacobian_inv(&r), Matrix6::zeros()],
                }
            }
        }
    }
}

/// Every number of the pose finite.
pub fn is_finite_pose(p: &Pose) -> bool {
    p.translation.vector.iter().all(|v| v.is_finite())
        && p.rotation.coords.iter().all(|v| v.is_finite())
}

/// The rotation's quaternion of unit norm to 1e-9: an `Isometry3` built from raw coordinates
/// (`new_unchecked`) that is not would scale every rotated vector.
pub fn is_unit_quaternion(p: &Pose) -> bool {
    (p.rotation.coords.norm() - 1.0).abs() <= 1e-9
}

/// A factor linearised at the current poses: `r(X ⊕ δ) ≈ r + Σ J[k] δ_k`.
pub struct Linearized {
    pub r: Vector6<f64>,
    /// `J_r_x` for the factor's first and (between factors) second node.
    pub j: [Matrix6<f64>; 2],
}

/// `Log(Z⁻¹ · X_i⁻¹ · X_j)`.
pub fn between_residual(xi: &Pose, xj: &Pose, t_i_j: &Pose) -> Vector6<f64> {
    se3::log(&(t_i_j.inverse() * (xi.inverse() * xj)))
}

/// `p + R · p_rel − p_target`.
pub fn position_residual(x: &Pose, p_rel: &Vector3<f64>, p_target: &Vector3<f64>) -> Vector3<f64> {
    x.translation.vector + x.rotation * p_rel - p_target
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::numdiff::{assert_dmatrix_close, numerical_jacobian_matrix};
    use nalgebra::{DMatrix, UnitQuaternion};

    fn pose(t: [f64; 3], w: [f64; 3]) -> Pose {
        Isometry3::from_parts(
            Vector3::from(t).into(),
            UnitQuaternion::from_scaled_axis(Vector3::from(w)),
        )
    }

    /// Poses far from identity, near π, and nearly equal (residual ≈ 0).
    fn cases() -> Vec<(Pose, Pose, Pose)> {
        vec![
            (
                pose([1.0, 2.0, -0.5], [0.3, -0.2, 0.9]),
                pose([-2.0, 0.5, 1.0], [-1.2, 0.4, 2.0]),
                pose([0.4, -1.0, 0.2], [0.1, 0.2, -0.3]),
            ),
            (
                pose([0.0; 3], [0.0; 3]),
                pose([1.0, 0.0, 0.0], [0.0, 0.0, 3.0]),
                pose([1.0, 1e-3, 0.0], [0.0, 0.0, 3.0]),
            ),
            (
                pose([5.0, -3.0, 2.0], [2.5, 0.5, -0.7]),
                pose([5.1, -3.0, 2.0], [2.5, 0.5, -0.69]),
                pose([0.0; 3], [0.0; 3]),
            ),
        ]
    }

    fn check(factor: &Factor, poses: &[Pose], n_nodes: usize) {
        let lin = factor.linearize(poses);
        assert!((lin.r - factor.residual(poses)).norm() < 1e-14);
        for k in 0..n_nodes {
            let node = if k == 0 {
                factor.nodes().0
            } else {
                factor.nodes().1.unwrap()
            };
            let num = numerical_jacobian_matrix(
                &|d: &[f64]| {
                    let mut p = poses.to_vec();
                    p[node.0] *= se3::exp(&Vector6::from_column_slice(d));
                    factor.residual(&p).as_slice()[..factor.dim()].to_vec()
                },
                &[0.0; 6],
                1e-6,
            );
            let ana = DMatrix::from_fn(factor.dim(), 6, |r, c| lin.j[k][(r, c)]);
            assert_dmatrix_close(
                &ana,
                &num,
                1e-7,
                &format!("J_r_x{k} of {:?}", factor.measurement),
            );
        }
    }

    #[test]
    fn jacobians_match_finite_differences() {
        let info = Matrix6::identity();
        for (a, b, z) in cases() {
            let poses = [a, b];
            check(&Factor::between(NodeId(0), NodeId(1), z, info), &poses, 2);
            check(&Factor::between(NodeId(1), NodeId(0), z, info), &poses, 2);
            check(&Factor::prior(NodeId(1), z, info), &poses, 1);
            let f = Factor::position(
                NodeId(0),
                Vector3::new(0.3, -1.2, 2.0),
                b.translation.vector,
                Matrix3::identity(),
            );
            check(&f, &poses, 1);
        }
    }

    #[test]
    fn between_error_is_zero_at_the_measurement_and_half_mahalanobis_otherwise() {
        let (a, b, _) = cases()[0];
        let info = Matrix6::from_diagonal(&Vector6::new(100.0, 100.0, 100.0, 25.0, 25.0, 25.0));
        let f = Factor::between(NodeId(0), NodeId(1), a.inverse() * b, info);
        assert!(f.error(&[a, b]) < 1e-20);
        // Move b by 0.1 m along its own x: r = (0.1, 0, 0, 0, 0, 0), error = ½ · 100 · 0.01.
        let b2 = b * pose([0.1, 0.0, 0.0], [0.0; 3]);
        assert!((f.error(&[a, b2]) - 0.5).abs() < 1e-12);
    }

    #[test]
    fn bad_factors_are_refused() {
        let z = pose([1.0, 0.0, 0.0], [0.0; 3]);
        let ok = Factor::between(NodeId(0), NodeId(1), z, Matrix6::identity());
        assert_eq!(ok.validate(), Ok(()));
        let mut nan = ok.clone();
        nan.information[(2, 2)] = f64::NAN;
        assert_eq!(nan.validate(), Err(Refusal::NonFinite));
        let mut not_pd = ok.clone();
        not_pd.information[(4, 4)] = -1.0;
        assert_eq!(not_pd.validate(), Err(Refusal::NotPositiveDefinite));
        let mut asym = ok.clone();
        asym.information[(0, 1)] = 0.5;
        assert_eq!(asym.validate(), Err(Refusal::NotPositiveDefinite));
        let self_loop = Factor::between(NodeId(1), NodeId(1), z, Matrix6::identity());
        assert_eq!(self_loop.validate(), Err(Refusal::SelfEdge));
        assert_eq!(
            ok.clone().with_kernel(Kernel::Huber(-1.0)).validate(),
            Err(Refusal::BadKernel)
        );
        let pos = Factor::position(
            NodeId(0),
            Vector3::zeros(),
            Vector3::new(f64::INFINITY, 0.0, 0.0),
            Matrix3::identity(),
        );
        assert_eq!(pos.validate(), Err(Refusal::NonFinite));
    }
}
