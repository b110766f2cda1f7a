//! Chordal initialisation (Carlone et al., "Initialization techniques for 3D SLAM", ICRA 2015):
//! rotations first, by linear least squares on the rotation matrices with the orthogonality
//! constraint dropped, each projected back to SO(3); then positions by linear least squares with
//! those rotations held. Both are sparse linear solves on the same Cholesky path as the solver.
//! Only between factors take part; fixed nodes (or node 0 when none is fixed) are the anchors.

use super::connectivity::Components;
use super::factor::{Factor, Measurement, Pose};
use super::linear::{BlockSystem, SymbolicError};
use nalgebra::{Matrix3, Vector3};

/// Why the initialisation could not be computed.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum ChordalError {
    #[error("the graph has no nodes")]
    Empty,
    #[error("the between factors do not connect every node to a fixed node")]
    NotConnected,
    #[error("the normal equations are singular (a zero or degenerate edge weight)")]
    Singular,
    #[error(transparent)]
    Symbolic(#[from] SymbolicError),
}

/// New poses for every node from the between factors and the anchors' current poses.
pub fn chordal_initialization(
    poses: &[Pose],
    fixed: &[bool],
    factors: &[Factor],
) -> Result<Vec<Pose>, ChordalError> {
    if poses.is_empty() {
        return Err(ChordalError::Empty);
    }
    let mut anchor = fixed.to_vec();
    if !anchor.iter().any(|&f| f) {
        anchor[0] = true;
    }
    let mut components = Components::of(poses.len(), &anchor, factors, false);
    if (0..poses.len()).any(|n| !components.is_anchored(n)) {
        return Err(ChordalError::NotConnected);
    }
    let mut var_of = vec![None; poses.len()];
    let mut n_vars = 0;
    for (n, &a) in anchor.iter().enumerate() {
        if !a {
            var_of[n] = Some(n_vars);
            n_vars += 1;
        }
    }
    let edges: Vec<(usize, usize, &Pose, &nalgebra::Matrix6<f64>)> = factors
        .iter()
        .filter_map(|f| match &f.measurement {
            Measurement::Between {
                from,
                to,
                t_from_to,
            } => Some((from.0, to.0, t_from_to, &f.information)),
            _ => None,
        })
        .collect();
    let pairs: Vec<(usize, usize)> = edges
        .iter()
        .filter_map(|&(i, j, _, _)| Some((var_of[i]?, var_of[j]?)))
        .collect();
    let mut sys = BlockSystem::new(3, n_vars, pairs.iter().copied())?;

    // Rotations: the rows of R_j equal those of R_i · Z, i.e. x_j − Zᵀ x_i = 0 for each row x of
    // the matrices (three independent problems with one matrix). Weight: mean rotation precision.
    let mut rhs = vec![0.0; 3 * n_vars * 3];
    for &(i, j, z, info) in &edges {
        let zr = z.rotation.to_rotation_matrix().into_inner();
        let w = (info[(3, 3)] + info[(4, 4)] + info[(5, 5)]) / 3.0;
        // Residual J_i x_i + J_j x_j with J_i = −Zᵀ, J_j = I.
        match (var_of[i], var_of[j]) {
            (Some(vi), Some(vj)) => {
                sys.add_block(vi, vi, &(Matrix3::identity() * w));
                sys.add_block(vj, vj, &(Matrix3::identity() * w));
                sys.add_block(vi, vj, &(-zr * w));
            }
            (Some(vi), None) => {
                // x_j known: minimise |Zᵀ x_i − x_j|² → H += w I, b += w Z x_j.
                sys.add_block(vi, vi, &(Matrix3::identity() * w));
                let rj = poses[j].rotation.to_rotation_matrix().into_inner();
                for row in 0..3 {
                    let xj = rj.row(row).transpose();
                    add3(&mut rhs, row * n_vars + vi, &(zr * xj * w));
                }
            }
            (None, Some(vj)) => {
                sys.add_block(vj, vj, &(Matrix3::identity() * w));
                let ri = poses[i].rotation.to_rotation_matrix().into_inner();
                for row in 0..3 {
                    let xi = ri.row(row).transpose();
                    add3(&mut rhs, row * n_vars + vj, &(zr.transpose() * xi * w));
                }
            }
            (None, None) => {}
        }
    }
    sys.factorize().map_err(|_| ChordalError::Singular)?;
    for row in 0..3 {
        sys.solve_in_place(&mut rhs[row * n_vars * 3..(row + 1) * n_vars * 3]);
    }
    let mut rotations: Vec<Matrix3<f64>> = poses
        .iter()
        .map(|p| p.rotation.to_rotation_matrix().into_inner())
        .collect();
    for (n, v) in var_of.iter().enumerate() {
        if let Some(v) = *v {
            let m = Matrix3::from_fn(|r, c| rhs[r * n_vars * 3 + v * 3 + c]);
            rotations[n] = project_to_so3(&m);
        }
    }

    // Positions: t_j − t_i − R_i t_ij = 0 in G, weighted by the translation information rotated
    // into G. The between residual's translation is expressed in the measured `to` frame,
    // R_i · Z_R (factor.rs: Log(Z⁻¹ X_i⁻¹ X_j)), so W = (R_i Z_R) Ω_t (R_i Z_R)ᵀ.
    sys.clear();
    let mut b = vec![0.0; 3 * n_vars];
    for &(i, j, z, info) in &edges {
        let ri = rotations[i];
        let rm = ri * z.rotation.to_rotation_matrix().into_inner();
        let wt: Matrix3<f64> = rm * info.fixed_view::<3, 3>(0, 0) * rm.transpose();
        let c = ri * z.translation.vector; // t_j − t_i should equal c
        let ti = poses[i].translation.vector;
        let tj = poses[j].translation.vector;
        match (var_of[i], var_of[j]) {
            (Some(vi), Some(vj)) => {
                sys.add_block(vi, vi, &wt);
                sys.add_block(vj, vj, &wt);
                sys.add_block(vi, vj, &(-wt));
                add3(&mut b, vj, &(wt * c));
                add3(&mut b, vi, &(-wt * c));
            }
            (Some(vi), None) => {
                sys.add_block(vi, vi, &wt);
                add3(&mut b, vi, &(wt * (tj - c)));
            }
            (None, Some(vj)) => {
                sys.add_block(vj, vj, &wt);
                add3(&mut b, vj, &(wt * (ti + c)));
            }
            (None, None) => {}
        }
    }
    sys.factorize().map_err(|_| ChordalError::Singular)?;
    sys.solve_in_place(&mut b);
    Ok((0..poses.len())
        .map(|n| match var_of[n] {
            Some(v) => crate::math::se3::from_rt(
                &rotations[n],
                &Vector3::new(b[3 * v], b[3 * v + 1], b[3 * v + 2]),
            ),
            None => poses[n],
        })
        .collect())
}

fn add3(v: &mut [f64], block: usize, x: &Vector3<f64>) {
    for k in 0..3 {
        v[3 * block + k] += x[k];
    }
}

/// The rotation nearest to `m` in the Frobenius norm: `U diag(1, 1, det(UVᵀ)) Vᵀ`.
pub fn project_to_so3(m: &Matrix3<f64>) -> Matrix3<f64> {
    let svd = m.svd(true, true);
    let (u, vt) = (svd.u.expect("asked for U"), svd.v_t.expect("asked for Vᵀ"));
    let d = (u * vt).determinant().signum();
    u * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d)) * vt
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::graph::NodeId;
    use nalgebra::{Matrix6, UnitQuaternion};

    #[test]
    fn recovers_an_exactly_consistent_graph() {
        let truth: Vec<Pose> = (0..6)
            .map(|k| {
                let a = k as f64;
                Pose::from_parts(
                    Vector3::new(a.cos() * 3.0, a.sin() * 3.0, 0.2 * a).into(),
                    UnitQuaternion::from_scaled_axis(Vector3::new(0.1 * a, -0.2, 0.9 * a)),
                )
            })
            .collect();
        let mut factors = Vec::new();
        for (i, j) in [(0, 1), (1, 2), (2, 3), (3, 4), (4, 5), (5, 0), (1, 4)] {
            let z = truth[i].inverse() * truth[j];
            factors.push(Factor::between(
                NodeId(i),
                NodeId(j),
                z,
                Matrix6::identity(),
            ));
        }
        let mut guess = vec![Pose::identity(); 6];
        guess[0] = truth[0];
        let mut fixed = vec![false; 6];
        fixed[0] = true;
        let out = chordal_initialization(&guess, &fixed, &factors).unwrap();
        for (a, b) in out.iter().zip(&truth) {
            assert!((a.translation.vector - b.translation.vector).norm() < 1e-9);
            assert!(a.rotation.angle_to(&b.rotation) < 1e-9);
        }
    }

    #[test]
    fn positions_are_the_weighted_optimum_under_anisotropic_translation_information() {
        // Exact rotations, noisy translations, an information that trusts x 100× more than z:
        // with the rotations held the between residual is linear in the positions, so the
        // chordal positions must be a stationary point of the total error.
        let truth: Vec<Pose> = (0..8)
            .map(|k| {
                let a = 0.7 * k as f64;
                Pose::from_parts(
                    Vector3::new(4.0 * a.cos(), 4.0 * a.sin(), 0.3 * a).into(),
                    UnitQuaternion::from_scaled_axis(Vector3::new(0.4 * a, -0.3, 1.1 * a)),
                )
            })
            .collect();
        let info = Matrix6::from_diagonal(&nalgebra::Vector6::new(1e4, 1e3, 1e2, 1e4, 1e4, 1e4));
        let mut factors = Vec::new();
        for (n, (i, j)) in [
            (0, 1),
            (1, 2),
            (2, 3),
            (3, 4),
            (4, 5),
            (5, 6),
            (6, 7),
            (7, 0),
            (2, 6),
        ]
        .into_iter()
        .enumerate()
        {
            let mut z = truth[i].inverse() * truth[j];
            let s = n as f64;
            z.translation.vector += Vector3::new(0.05 * s.sin(), -0.04 * s.cos(), 0.06);
            factors.push(Factor::between(NodeId(i), NodeId(j), z, info));
        }
        let mut fixed = vec![false; 8];
        fixed[0] = true;
        let out = chordal_initialization(&truth, &fixed, &factors).unwrap();
        for (a, b) in out.iter().zip(&truth) {
            assert!(a.rotation.angle_to(&b.rotation) < 1e-9);
        }
        let err = |p: &[Pose]| -> f64 { factors.iter().map(|f| f.error(p)).sum() };
        let h = 1e-6;
        for n in 1..8 {
            for k in 0..3 {
                let mut plus = out.clone();
                let mut minus = out.clone();
                plus[n].translation.vector[k] += h;
                minus[n].translation.vector[k] -= h;
                let grad = (err(&plus) - err(&minus)) / (2.0 * h);
                assert!(grad.abs() < 1e-3, "node {n} axis {k}: dE/dt = {grad}");
            }
        }
    }

    #[test]
    fn disconnected_node_is_an_error() {
        let f = Factor::between(NodeId(0), NodeId(1), Pose::identity(), Matrix6::identity());
        let poses = vec![Pose::identity(); 3];
        let err = chordal_initialization(&poses, &[true, false, false], &[f]);
        assert_eq!(err, Err(ChordalError::NotConnected));
    }
}
