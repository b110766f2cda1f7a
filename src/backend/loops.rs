//! Loop-closure registration: a keyframe's scan against a local submap of an earlier place
//! (the candidate keyframe and its neighbours, in the candidate's frame), point-to-plane
//! Gauss–Newton on SE(3) from the graph's current relative pose.
//!
//! Residual per point q (in the new keyframe's frame): `r = n · (T q) + d` against the plane
//! fitted to its nearest submap points. With `T ⊕ ξ = T · Exp(ξ)`, ξ = [ρ; φ],
//! `∂(T q)/∂ρ = R` and `∂(T q)/∂φ = −R [q]×`. A roadway constrains nothing along its axis: the
//! step is taken against a weak prior at the initial guess (so the solution stays there along
//! such directions), and the loop factor's information is the registration's own (weak there
//! too), scaled down to an effective number of independent rows: neighbouring points on one
//! plane share its error.

use crate::lidar::plane::fit_plane;
use crate::lidar::voxel_map::{Neighbours, VoxelMap};
use crate::math::{se3, so3};
use nalgebra::{Isometry3, Matrix6, RowVector6, Vector3, Vector6};

/// Registration parameters (`[backend]` keys `loop_*`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LoopParams {
    pub max_iterations: usize,
    /// 1σ of a point-to-plane residual, m.
    pub point_sigma_m: f64,
    /// A point further than this from its plane is not an inlier, m.
    pub max_point_distance_m: f64,
    /// Accepted only if this fraction of the scan's points found a plane within the distance.
    pub min_inlier_fraction: f64,
    /// … and the inliers' RMS residual is at most this, m.
    pub max_rms_m: f64,
    /// The registration may move the initial guess by at most this much (translation, m) …
    pub max_correction_m: f64,
    /// … and rotation, rad.
    pub max_correction_rad: f64,
    /// The factor's information is that of this many independent rows at most.
    pub effective_rows: f64,
    /// 1σ of the weak prior at the initial guess: translation m, rotation rad.
    pub prior_sigma_m: f64,
    pub prior_sigma_rad: f64,
    /// Submap voxel size (plane neighbourhoods), m.
    pub voxel_m: f64,
}

/// An accepted registration.
#[derive(Clone, Copy, Debug)]
pub struct LoopResult {
    /// Pose of the new keyframe in the candidate's frame.
    pub t_old_new: Isometry3<f64>,
    /// Information of the relative pose (graph tangent at `t_old_new`, translation first).
    pub information: Matrix6<f64>,
    pub rms_m: f64,
    pub inliers: usize,
    pub iterations: usize,
    /// Smallest eigenvalue of the normalised information (1 per row along a direction every
    /// normal points in): how well the place is pinned down in its weakest direction.
    pub weakest: f64,
}

/// Why a registration was refused.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum LoopRefusal {
    TooFewPoints,
    DidNotConverge,
    FewInliers,
    PoorFit,
    TooLargeCorrection,
}

/// Registers `scan` (points in the new keyframe's frame) to `submap` (points in the candidate
/// keyframe's frame) from `guess` = T_old_new.
pub fn register(
    scan: &[Vector3<f64>],
    submap: &[Vector3<f64>],
    guess: &Isometry3<f64>,
    p: &LoopParams,
) -> Result<LoopResult, LoopRefusal> {
    if scan.len() < 50 || submap.len() < 50 {
        return Err(LoopRefusal::TooFewPoints);
    }
    let map = submap_voxels(submap, p.voxel_m);
    let prior = Matrix6::from_diagonal(&Vector6::new(
        p.prior_sigma_m.powi(-2),
        p.prior_sigma_m.powi(-2),
        p.prior_sigma_m.powi(-2),
        p.prior_sigma_rad.powi(-2),
        p.prior_sigma_rad.powi(-2),
        p.prior_sigma_rad.powi(-2),
    ));
    let w = p.point_sigma_m.powi(-2);
    let mut t = *guess;
    let mut nb = Neighbours::default();
    let mut converged = false;
    let mut iterations = 0;
    for it in 0..p.max_iterations.max(1) {
        iterations = it + 1;
        let acc = accumulate(scan, &map, &t, p, &mut nb);
        // MAP step: the registration plus the weak prior at the guess.
        let offset = se3::log(&(guess.inverse() * t));
        let h = acc.h * w + prior;
        let b = acc.b * w + prior * offset;
        let Some(chol) = h.cholesky() else {
            return Err(LoopRefusal::DidNotConverge);
        };
        let step = -chol.solve(&b);
        t *= se3::exp(&step);
        let (dt, dr) = (
            step.fixed_rows::<3>(0).norm(),
            step.fixed_rows::<3>(3).norm(),
        );
        if dt < 1e-4 && dr < 1e-5 {
            converged = true;
            break;
        }
        // Nearest-neighbour re-association can leave the last steps hopping between two
        // neighbours: a step under a millimetre at the last iteration is converged too.
        converged = dt < 1e-3 && dr < 1e-4;
    }
    if !converged {
        return Err(LoopRefusal::DidNotConverge);
    }
    // Statistics and information at the solution.
    let acc = accumulate(scan, &map, &t, p, &mut nb);
    if (acc.inliers as f64) < p.min_inlier_fraction * scan.len() as f64 {
        return Err(LoopRefusal::FewInliers);
    }
    let rms = (acc.sse / acc.inliers.max(1) as f64).sqrt();
    if rms > p.max_rms_m {
        return Err(LoopRefusal::PoorFit);
    }
    let moved = guess.inverse() * t;
    if moved.translation.vector.norm() > p.max_correction_m
        || moved.rotation.angle() > p.max_correction_rad
    {
        return Err(LoopRefusal::TooLargeCorrection);
    }
    let n = acc.inliers as f64;
    let scale = (p.effective_rows / n).min(1.0);
    let weakest = (acc.h_unit / n).symmetric_eigenvalues().min();
    Ok(LoopResult {
        t_old_new: t,
        information: acc.h * (w * scale),
        rms_m: rms,
        inliers: acc.inliers,
        iterations,
        weakest,
    })
}

fn submap_voxels(points: &[Vector3<f64>], voxel_m: f64) -> VoxelMap {
    let cfg = crate::lidar::OdometryConfig {
        filter_size_map: voxel_m,
        map_points_per_voxel: 10,
        map_min_point_distance_m: voxel_m * 0.1,
        map_radius_m: f64::INFINITY,
        ..Default::default()
    };
    let mut map = VoxelMap::new(&cfg);
    for q in points {
        map.insert(q);
    }
    map
}

#[derive(Default)]
struct Accumulated {
    h: Matrix6<f64>,
    b: Vector6<f64>,
    /// Σ J_unitᵀ J_unit with the rotation columns per metre of lever removed: the geometry only.
    h_unit: Matrix6<f64>,
    sse: f64,
    inliers: usize,
}

fn accumulate(
    scan: &[Vector3<f64>],
    map: &VoxelMap,
    t: &Isometry3<f64>,
    p: &LoopParams,
    nb: &mut Neighbours,
) -> Accumulated {
    let r = t.rotation.to_rotation_matrix().into_inner();
    let mut acc = Accumulated::default();
    for q in scan {
        let x = t * nalgebra::Point3::from(*q);
        map.nearest(&x.coords, 5, nb);
        if nb.len < 5 || nb.dist2[nb.len - 1] > (2.0 * p.voxel_m).powi(2) {
            continue;
        }
        let Some(plane) = fit_plane(&nb.points[..nb.len], 0.1) else {
            continue;
        };
        let res = plane.normal.dot(&x.coords) + plane.d;
        if res.abs() > p.max_point_distance_m {
            continue;
        }
        let jr = plane.normal.transpose() * r;
        let jphi = -(plane.normal.transpose() * r * so3::hat(q));
        let j = RowVector6::new(jr[0], jr[1], jr[2], jphi[0], jphi[1], jphi[2]);
        acc.h += j.transpose() * j;
        acc.b += j.transpose() * res;
        let lever = q.norm().max(1.0);
        let ju = RowVector6::new(
            jr[0],
            jr[1],
            jr[2],
            jphi[0] / lever,
            jphi[1] / lever,
            jphi[2] / lever,
        );
        acc.h_unit += ju.transpose() * ju;
        acc.sse += res * res;
        acc.inliers += 1;
    }
    acc
}

/// Points of a keyframe downsampled to one per voxel of `voxel_m` (the first in each), then to
/// at most `max_points` (every k-th), for the backend to keep: loop registration needs the
/// place's shape, not every return, and the backend keeps every keyframe's.
pub fn downsample(points: &[[f32; 3]], voxel_m: f64, max_points: usize) -> Vec<[f32; 3]> {
    let kept = voxel_downsample(points, voxel_m);
    if kept.len() <= max_points.max(1) {
        return kept;
    }
    let step = kept.len().div_ceil(max_points.max(1));
    kept.into_iter().step_by(step).collect()
}

fn voxel_downsample(points: &[[f32; 3]], voxel_m: f64) -> Vec<[f32; 3]> {
    let inv = 1.0 / voxel_m;
    let mut seen = rustc_hash::FxHashSet::default();
    points
        .iter()
        .filter(|q| q.iter().all(|v| v.is_finite()))
        .filter(|q| {
            let key = crate::lidar::voxel_key(
                (q[0] as f64 * inv).floor() as i64,
                (q[1] as f64 * inv).floor() as i64,
                (q[2] as f64 * inv).floor() as i64,
            );
            seen.insert(key)
        })
        .copied()
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal, Uniform};

    fn params() -> LoopParams {
        LoopParams {
            max_iterations: 30,
            point_sigma_m: 0.02,
            max_point_distance_m: 0.3,
            min_inlier_fraction: 0.5,
            max_rms_m: 0.05,
            max_correction_m: 1.0,
            max_correction_rad: 0.05,
            effective_rows: 100.0,
            prior_sigma_m: 1.0,
            prior_sigma_rad: 0.05,
            voxel_m: 0.5,
        }
    }

    /// Points on the surfaces of a box room (walls, floor, roof) with a pillar, or a long
    /// roadway (two walls, floor, roof: nothing along x).
    fn room(rng: &mut rand_chacha::ChaCha8Rng, roadway: bool, n: usize) -> Vec<Vector3<f64>> {
        let noise = Normal::new(0.0, 0.01).unwrap();
        let (lx, ly, lz) = if roadway {
            (60.0, 5.0, 4.0)
        } else {
            (20.0, 12.0, 4.0)
        };
        let u = Uniform::new(0.0f64, 1.0).unwrap();
        (0..n)
            .map(|k| {
                let (a, b) = (u.sample(rng), u.sample(rng));
                let faces = if roadway { 4 } else { 6 };
                let mut p = match k % (faces + 1) {
                    0 => Vector3::new(a * lx - lx / 2.0, -ly / 2.0, b * lz),
                    1 => Vector3::new(a * lx - lx / 2.0, ly / 2.0, b * lz),
                    2 => Vector3::new(a * lx - lx / 2.0, b * ly - ly / 2.0, 0.0),
                    3 => Vector3::new(a * lx - lx / 2.0, b * ly - ly / 2.0, lz),
                    4 if roadway => Vector3::new(a * lx - lx / 2.0, -ly / 2.0, b * lz),
                    4 => Vector3::new(-lx / 2.0, b * ly - ly / 2.0, a * lz),
                    5 => Vector3::new(lx / 2.0, b * ly - ly / 2.0, a * lz),
                    _ if roadway => Vector3::new(a * lx - lx / 2.0, ly / 2.0, b * lz),
                    // A 1 m pillar at (3, 2).
                    _ => Vector3::new(
                        3.0 + 0.5 * (a * std::f64::consts::TAU).cos(),
                        2.0 + 0.5 * (a * std::f64::consts::TAU).sin(),
                        b * lz,
                    ),
                };
                p += Vector3::new(noise.sample(rng), noise.sample(rng), noise.sample(rng));
                p
            })
            .collect()
    }

    #[test]
    fn recovers_a_known_offset_in_a_room() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let submap = room(&mut rng, false, 30_000);
        let truth = Isometry3::from_parts(
            Translation3::new(0.3, -0.2, 0.05),
            UnitQuaternion::from_euler_angles(0.0, 0.0, 0.02),
        );
        // The new scan sees the same room from `truth`: its points are truth⁻¹ · world.
        let scan: Vec<Vector3<f64>> = room(&mut rng, false, 5_000)
            .iter()
            .map(|p| {
                truth
                    .inverse_transform_point(&nalgebra::Point3::from(*p))
                    .coords
            })
            .collect();
        let r = register(&scan, &submap, &Isometry3::identity(), &params()).unwrap();
        let e = se3::log(&(truth.inverse() * r.t_old_new));
        assert!(e.fixed_rows::<3>(0).norm() < 0.01, "{e}");
        assert!(e.fixed_rows::<3>(3).norm() < 1e-3, "{e}");
        eprintln!("room: weakest {}, {} iterations", r.weakest, r.iterations);
        assert!(
            r.weakest > 0.05,
            "a room pins every direction: {}",
            r.weakest
        );
        // The information is capped at the effective rows: σ along x ≥ σ/√rows.
        let cov = r.information.try_inverse().unwrap();
        assert!(cov[(0, 0)].sqrt() >= 0.02 / 100f64.sqrt() * 0.99);
    }

    #[test]
    fn a_roadway_leaves_its_axis_to_the_guess_and_says_so() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
        let submap = room(&mut rng, true, 30_000);
        let truth =
            Isometry3::from_parts(Translation3::new(0.5, 0.1, 0.0), UnitQuaternion::identity());
        let scan: Vec<Vector3<f64>> = room(&mut rng, true, 5_000)
            .iter()
            .map(|p| {
                truth
                    .inverse_transform_point(&nalgebra::Point3::from(*p))
                    .coords
            })
            .collect();
        let r = register(&scan, &submap, &Isometry3::identity(), &params()).unwrap();
        let t = r.t_old_new.translation.vector;
        assert!((t.y - 0.1).abs() < 0.01, "across the roadway: found {t}");
        assert!(t.x.abs() < 0.05, "along the axis the guess stays: {t}");
        eprintln!(
            "roadway: weakest {}, {} iterations",
            r.weakest, r.iterations
        );
        assert!(r.weakest < 0.02, "the axis is weak: {}", r.weakest);
        // The information along x is little.
        assert!(r.information[(0, 0)] < 0.05 * r.information[(1, 1)]);
    }

    #[test]
    fn a_wrong_place_is_refused() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let submap = room(&mut rng, false, 20_000);
        let scan: Vec<Vector3<f64>> = room(&mut rng, true, 5_000);
        let r = register(&scan, &submap, &Isometry3::identity(), &params());
        assert!(r.is_err(), "{:?}", r.map(|r| r.rms_m));
        assert_eq!(
            register(&scan[..10], &submap, &Isometry3::identity(), &params()).unwrap_err(),
            LoopRefusal::TooFewPoints
        );
    }

    #[test]
    fn downsampling_keeps_one_point_per_voxel() {
        let pts = [
            [0.1f32, 0.1, 0.1],
            [0.2, 0.2, 0.2],
            [0.6, 0.1, 0.1],
            [f32::NAN, 0.0, 0.0],
        ];
        assert_eq!(downsample(&pts, 0.5, 100).len(), 2);
        assert_eq!(downsample(&pts, 0.5, 1).len(), 1);
    }
}
