//! The point-to-plane measurement model of the iterated update (FAST-LIO2 eqs. 12–14; the
//! paper's eqs. 13–17).
//!
//! A deskewed point p (in I at the sweep's end) lands at q = R p + t in G, and at q_M in the
//! local map's frame (the map stores its points there; `State::map` is its pose in G). Its
//! residual against the plane n·x + d = 0 of its nearest map neighbours is h = n·q_M + d, and
//! with n in G and R_true = R Exp(δθ): ∂h/∂δp = nᵀ, ∂h/∂δθ = −nᵀ R [p]× = (p × Rᵀn)ᵀ — six
//! non-zeros per row, summed into a 6×6 block, never a 22-wide row. The same row times one
//! 6×6 matrix is its dependence on the map's own pose error (`filter::map_coupling`): the map
//! was built from earlier poses of this filter, so the LiDAR measures the vehicle against them,
//! and over a long drive the INS (not the map) holds the heading.
//!
//! Iteration control as FAST-LIO2: the nearest planes are searched at the first iteration and
//! again after a step that converged; in between, the stored planes are re-linearised at the new
//! iterate. The update stops after a second converged step (or at `max_iteration`).
//! Per-point outliers are dropped by FAST-LIO2's test 1 − 0.9 |h| / √|p| > 0.9 (a residual may
//! grow with the square root of the range), and the rows left are weighted by Huber's kernel
//! (`robust_kernel_k`). The weak directions of the summed information
//! are projected out ([`super::degeneracy`]).
//!
//! The point loop runs in fixed chunks whose partial sums are added in chunk order, so the
//! result is the same bit for bit on one thread or many.

use super::degeneracy::{Degeneracy, analyse};
use super::plane::fit_plane;
use super::voxel_map::{Neighbours, VoxelMap};
use super::{OdometryConfig, SweepPoint};
use crate::filter::{ErrorVec, MeasurementModel, NormalEquations, State, idx, map_coupling};
use nalgebra::{Matrix3, Matrix6, Vector3, Vector6};
use serde::Serialize;

/// The plane a point was associated with (`valid` false: none, or an outlier).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Plane {
    pub normal: Vector3<f64>,
    pub d: f64,
    pub valid: bool,
}

/// What one scan's registration did.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct RegistrationStats {
    pub points: usize,
    /// Points with a plane at the last iteration.
    pub matched: usize,
    /// The LiDAR returns the points stand for (`SweepPoint::returns`), and those of the
    /// matched points: the share of the LiDAR's view the map explained.
    pub returns: u64,
    pub returns_matched: u64,
    pub searches: u32,
    pub iterations: u32,
    /// RMS point-to-plane residual of the matched points at the last linearisation, m.
    pub residual_rms_m: f64,
    /// Innovation χ² at the prior per matched row, Huber-weighted (0 when there was no update).
    pub nis_per_row: f64,
    /// Mean squared residual of the matched rows at the prior, in `point_noise_m`² (what the
    /// innovation gate tests: the prior's own share of the innovation is left out, small
    /// beside the point noise once the LiDAR registers).
    pub prior_residual_per_row: f64,
    pub degeneracy: Option<Degeneracy>,
}

/// Fewer matched points than this give no update (a wall's worth of planes at least).
pub const MIN_MATCHED: usize = 30;

const CHUNK: usize = 512;

/// Steps below these are converged (m, rad).
const CONVERGED_TRANSLATION_M: f64 = 1e-3;
const CONVERGED_ROTATION_RAD: f64 = 1e-4;

pub struct PointToPlane<'a> {
    points: &'a [SweepPoint],
    map: &'a VoxelMap,
    cfg: &'a OdometryConfig,
    planes: &'a mut [Plane],
    threads: usize,
    search: bool,
    converged_steps: u32,
    pub stats: RegistrationStats,
}

/// Partial sums of one chunk.
#[derive(Clone, Copy)]
struct Sums {
    lambda: Matrix6<f64>,
    eta: Vector6<f64>,
    rr: f64,
    /// Σ h² without the kernel's weights.
    rr_raw: f64,
    rows: usize,
    /// The LiDAR returns the rows' points stand for.
    returns: u64,
}

impl Sums {
    fn zero() -> Self {
        Self {
            lambda: Matrix6::zeros(),
            eta: Vector6::zeros(),
            rr: 0.0,
            rr_raw: 0.0,
            rows: 0,
            returns: 0,
        }
    }
}

impl<'a> PointToPlane<'a> {
    /// `planes` is scratch of the points' length (kept between scans to avoid allocating).
    pub fn new(
        points: &'a [SweepPoint],
        map: &'a VoxelMap,
        cfg: &'a OdometryConfig,
        planes: &'a mut [Plane],
        threads: usize,
    ) -> Self {
        assert_eq!(points.len(), planes.len());
        Self {
            points,
            map,
            cfg,
            planes,
            threads,
            search: true,
            converged_steps: 0,
            stats: RegistrationStats {
                points: points.len(),
                returns: points.iter().map(|p| p.returns as u64).sum(),
                ..RegistrationStats::default()
            },
        }
    }
}

/// ∂h/∂(δp, δθ) of a point p (in I) against a map plane of normal `n_m` (in the map), with
/// `r_map` the map's rotation in G and `r_mi_t` = R_MIᵀ.
#[inline]
fn pose_row(
    r_map: &Matrix3<f64>,
    r_mi_t: &Matrix3<f64>,
    n_m: &Vector3<f64>,
    p: &Vector3<f64>,
) -> Vector6<f64> {
    let n = r_map * n_m;
    let rot = p.cross(&(r_mi_t * n_m));
    Vector6::new(n.x, n.y, n.z, rot.x, rot.y, rot.z)
}

/// One chunk: (re-)associate if searching, then sum the rows of the inliers.
fn chunk(
    x: &State,
    map: &VoxelMap,
    cfg: &OdometryConfig,
    points: &[SweepPoint],
    planes: &mut [Plane],
    search: bool,
) -> Sums {
    let (r_m, t_m) = x.map.pose_in_map(&x.nav.r, &x.nav.p);
    // Normals found in the map turn into G for the rows: Rᵀ n_G = Rᵀ R_GM n_M = R_MIᵀ n_M.
    let r_mt = r_m.transpose();
    let map_r = x.map.r;
    let k = cfg.plane_neighbours;
    let max_d2 = cfg.max_neighbour_distance_m * cfg.max_neighbour_distance_m;
    let mut nb = Neighbours::default();
    let mut s = Sums::zero();
    // Huber's kernel as iteratively reweighted least squares: a row beyond c = k·σ counts
    // with weight c/|h| (its cost grows linearly), so a few rows on dust, a mixed pixel or a
    // passing vehicle cannot pull the pose as their squares would.
    let huber = cfg.robust_kernel_k * cfg.point_noise_m;
    for (pt, plane) in points.iter().zip(planes.iter_mut()) {
        let q = r_m * pt.p + t_m;
        if search {
            *plane = Plane::default();
            map.nearest(&q, k, &mut nb);
            if nb.len < k || nb.dist2[k - 1] > max_d2 {
                continue;
            }
            let Some(f) = fit_plane(&nb.points[..k], cfg.plane_threshold_m) else {
                continue;
            };
            plane.normal = f.normal;
            plane.d = f.d;
        } else if plane.normal == Vector3::zeros() {
            continue;
        }
        let h = plane.normal.dot(&q) + plane.d;
        // FAST-LIO2's outlier test, applied at every linearisation.
        plane.valid = 1.0 - 0.9 * h.abs() / pt.p.norm().sqrt() > 0.9;
        if !plane.valid {
            continue;
        }
        let row = pose_row(&map_r, &r_mt, &plane.normal, &pt.p);
        let w = if huber > 0.0 && h.abs() > huber {
            huber / h.abs()
        } else {
            1.0
        };
        // r = z − h(x) with z = 0.
        s.lambda += row * row.transpose() * w;
        s.eta -= row * (h * w);
        s.rr += h * h * w;
        s.rr_raw += h * h;
        s.rows += 1;
        s.returns += pt.returns as u64;
    }
    s
}

impl MeasurementModel for PointToPlane<'_> {
    fn accumulate(&mut self, x: &State, eq: &mut NormalEquations) -> bool {
        let (search, map, cfg, points) = (self.search, self.map, self.cfg, self.points);
        let planes = &mut *self.planes;
        let chunks = points.len().div_ceil(CHUNK);
        let mut partials = vec![Sums::zero(); chunks];
        let fill = |pts: &[SweepPoint], pls: &mut [Plane], out: &mut [Sums]| {
            for ((p, l), o) in pts.chunks(CHUNK).zip(pls.chunks_mut(CHUNK)).zip(out) {
                *o = chunk(x, map, cfg, p, l, search);
            }
        };
        let threads = self.threads.clamp(1, chunks.max(1));
        if threads == 1 {
            fill(points, planes, &mut partials);
        } else {
            // Contiguous runs of chunks, the first on this thread; the partial sums are the
            // same chunk by chunk as on one thread.
            let per = chunks.div_ceil(threads);
            let fill = &fill;
            let mut spawn_failed = false;
            std::thread::scope(|scope| {
                let mut runs = points
                    .chunks(per * CHUNK)
                    .zip(planes.chunks_mut(per * CHUNK))
                    .zip(partials.chunks_mut(per));
                let first = runs.next();
                for ((p, l), o) in runs {
                    let spawned = std::thread::Builder::new()
                        .name("minenav-lidar".into())
                        .spawn_scoped(scope, move || fill(p, l, o));
                    if let Err(e) = spawned {
                        tracing::warn!(
                            "LiDAR worker thread not started ({e}): this sweep on one thread"
                        );
                        spawn_failed = true;
                    }
                }
                if let Some(((p, l), o)) = first {
                    fill(p, l, o);
                }
            });
            if spawn_failed {
                // Every chunk again on this thread (a chunk's work is idempotent).
                fill(points, planes, &mut partials);
            }
        }
        let mut total = Sums::zero();
        for p in &partials {
            total.lambda += p.lambda;
            total.eta += p.eta;
            total.rr += p.rr;
            total.rr_raw += p.rr_raw;
            total.rows += p.rows;
            total.returns += p.returns;
        }
        if search {
            self.stats.searches += 1;
        }
        self.stats.iterations += 1;
        self.stats.matched = total.rows;
        self.stats.returns_matched = total.returns;
        let mean_square = total.rr_raw / total.rows.max(1) as f64;
        self.stats.residual_rms_m = mean_square.sqrt();
        if self.stats.iterations == 1 {
            self.stats.prior_residual_per_row = mean_square / self.cfg.point_noise_m.powi(2);
        }
        if total.rows < MIN_MATCHED {
            self.stats.degeneracy = None;
            return false;
        }
        let deg = analyse(&total.lambda, total.rows, self.cfg.degeneracy_threshold);
        let q = deg.projection;
        let w = 1.0 / (self.cfg.point_noise_m * self.cfg.point_noise_m);
        let lambda = q.transpose() * total.lambda * q * w;
        let eta = q.transpose() * total.eta * w;
        eq.add_map_relative_block(&lambda, &eta, total.rr * w, total.rows, &map_coupling(x));
        self.stats.degeneracy = Some(deg);
        true
    }

    fn converged(&mut self, step: &ErrorVec) -> bool {
        let dp = step
            .fixed_rows::<3>(idx::P)
            .amax()
            .max(step.fixed_rows::<3>(idx::MT).amax());
        let dth = step
            .fixed_rows::<3>(idx::TH)
            .amax()
            .max(step.fixed_rows::<3>(idx::MR).amax());
        let small = dp < CONVERGED_TRANSLATION_M && dth < CONVERGED_ROTATION_RAD;
        if small {
            self.converged_steps += 1;
        }
        // Search again after a converged step (the associations may have changed at the new
        // pose), keep the planes while the pose still moves.
        self.search = small;
        self.converged_steps >= 2
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::so3;

    /// h of a point against a fixed map plane (normal and offset in the map), at state x.
    fn h(x: &State, n_m: &Vector3<f64>, d_m: f64, p: &Vector3<f64>) -> f64 {
        let (r, t) = x.map.pose_in_map(&x.nav.r, &x.nav.p);
        n_m.dot(&(r * p + t)) + d_m
    }

    /// The row and its map part `row · S` against central differences of h over all 22
    /// error-state coordinates, at a state with a map turned, shifted and anchored away from
    /// both G's origin and the vehicle.
    #[test]
    fn rows_match_finite_differences_including_the_map_error() {
        let mut x = State::new(
            Vector3::new(812.0, -344.0, -21.0),
            so3::exp(&Vector3::new(0.05, -0.1, 2.4)),
            Vector3::new(2.0, 1.0, 0.0),
        );
        x.map.r = so3::exp(&Vector3::new(0.002, -0.001, 0.03));
        x.map.t = Vector3::new(3.0, -2.0, 0.4);
        x.map.anchor = Vector3::new(805.0, -340.0, -20.0);
        let n_m = Vector3::new(0.3, -0.8, 0.2).normalize();
        let d_m = -12.0;
        let p = Vector3::new(7.0, -3.0, 1.5);
        let (r_m, _) = x.map.pose_in_map(&x.nav.r, &x.nav.p);
        let row = pose_row(&x.map.r, &r_m.transpose(), &n_m, &p);
        let map_part = row.transpose() * map_coupling(&x);
        for c in 0..crate::filter::N {
            let mut dx = ErrorVec::zeros();
            dx[c] = 1e-6;
            let num =
                (h(&x.boxplus(&dx), &n_m, d_m, &p) - h(&x.boxplus(&(-dx)), &n_m, d_m, &p)) / 2e-6;
            let analytic = match c {
                c if c < 6 => row[c],
                c if (idx::MR..idx::MR + 6).contains(&c) => map_part[c - idx::MR],
                _ => 0.0,
            };
            assert!(
                (num - analytic).abs() < 1e-6,
                "column {c}: numeric {num}, analytic {analytic}"
            );
        }
    }
}
