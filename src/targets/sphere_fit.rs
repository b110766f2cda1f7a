//! Least-squares sphere fits to the points of one cluster.
//!
//! - [`fit_known_radius`]: the centre of a sphere of known radius (the targets are made to a
//!   drawing: 300 mm), robust first (Huber-weighted Gauss-Newton), then plain least squares on
//!   the inliers, with the centre's covariance from the residuals.
//! - [`fit_free_radius`]: the algebraic (Kåsa) fit with the radius free, used only to check that
//!   the cluster is curved like the target and not, say, a flat reflective sign.
//!
//! A LiDAR sees less than half of a sphere (the cap facing it), so the centre lies behind the
//! visible surface: the start guess is the centroid pushed back along the line of sight.

use nalgebra::{Matrix3, Matrix4, Vector3, Vector4};

/// A fitted centre.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SphereFit {
    pub centre: Vector3<f64>,
    /// Covariance of the centre, m².
    pub covariance: Matrix3<f64>,
    /// RMS of the radial residuals |p − c| − r of the inliers, m.
    pub rms: f64,
    /// Points kept as inliers.
    pub inliers: usize,
}

/// Radial residual of point p for centre c and radius r, and its gradient with respect to c.
#[inline]
pub fn residual(p: &Vector3<f64>, c: &Vector3<f64>, r: f64) -> (f64, Vector3<f64>) {
    let d = p - c;
    let n = d.norm();
    if n < 1e-12 {
        return (-r, Vector3::zeros());
    }
    (n - r, -d / n)
}

/// Fits the centre of a sphere of radius `radius` seen from `viewpoint` (the sensor origin, in
/// the points' frame). `sigma` is the expected point noise (range noise), m: it sets the Huber
/// threshold, the inlier cut (3σ after the robust stage) and the covariance's floor. None if
/// there are fewer than 4 points or the fit does not converge.
pub fn fit_known_radius(
    points: &[Vector3<f64>],
    radius: f64,
    viewpoint: &Vector3<f64>,
    sigma: f64,
) -> Option<SphereFit> {
    if points.len() < 4 {
        return None;
    }
    let centroid = points.iter().sum::<Vector3<f64>>() / points.len() as f64;
    let los = centroid - viewpoint;
    let los_n = los.norm();
    if los_n < 1e-6 {
        return None;
    }
    // The visible cap's centroid sits about r/2 in front of the centre.
    let mut c = centroid + los / los_n * (0.5 * radius);
    let huber = 1.5 * sigma;
    for _ in 0..30 {
        let step = gauss_newton_step(points, &c, radius, |e| {
            let a = e.abs();
            if a <= huber { 1.0 } else { huber / a }
        })?;
        c += step;
        if step.norm() < 1e-7 {
            break;
        }
    }
    // Inliers within 3σ (at least 4), then a plain least-squares polish.
    let cut = 3.0 * sigma;
    let inliers: Vec<Vector3<f64>> = points
        .iter()
        .copied()
        .filter(|p| residual(p, &c, radius).0.abs() <= cut)
        .collect();
    if inliers.len() < 4 {
        return None;
    }
    for _ in 0..10 {
        let step = gauss_newton_step(&inliers, &c, radius, |_| 1.0)?;
        c += step;
        if step.norm() < 1e-9 {
            break;
        }
    }
    let mut jtj = Matrix3::zeros();
    let mut sse = 0.0;
    for p in &inliers {
        let (e, j) = residual(p, &c, radius);
        jtj += j * j.transpose();
        sse += e * e;
    }
    let n = inliers.len();
    let rms = (sse / n as f64).sqrt();
    // Residual variance with 3 dof used, but never below the sensor's noise: a few points can
    // fit by chance.
    let var = (sse / (n.saturating_sub(3).max(1)) as f64).max(sigma * sigma);
    let covariance = jtj.try_inverse()? * var;
    if !covariance.iter().all(|v| v.is_finite()) || !c.iter().all(|v| v.is_finite()) {
        return None;
    }
    Some(SphereFit {
        centre: c,
        covariance,
        rms,
        inliers: n,
    })
}

/// One weighted Gauss-Newton step on Σ w(e) e² with e the radial residual.
fn gauss_newton_step(
    points: &[Vector3<f64>],
    c: &Vector3<f64>,
    radius: f64,
    weight: impl Fn(f64) -> f64,
) -> Option<Vector3<f64>> {
    let mut h = Matrix3::zeros();
    let mut g = Vector3::zeros();
    for p in points {
        let (e, j) = residual(p, c, radius);
        let w = weight(e);
        h += w * j * j.transpose();
        g += w * j * e;
    }
    // Levenberg damping keeps a cap seen almost edge-on (ill-conditioned) from jumping.
    let damp = 1e-9 * h.trace().max(1e-12);
    h += Matrix3::identity() * damp;
    let step = -(h.cholesky()?.solve(&g));
    step.iter().all(|v| v.is_finite()).then_some(step)
}

/// Algebraic sphere fit with the radius free: |p|² = 2 c·p + k, r² = k + |c|². Returns (centre,
/// radius); None for fewer than 4 points or a degenerate (planar, collinear) set.
pub fn fit_free_radius(points: &[Vector3<f64>]) -> Option<(Vector3<f64>, f64)> {
    if points.len() < 4 {
        return None;
    }
    // Centred for conditioning.
    let mean = points.iter().sum::<Vector3<f64>>() / points.len() as f64;
    let mut a = Matrix4::zeros();
    let mut b = Vector4::zeros();
    for p in points {
        let q = p - mean;
        let row = Vector4::new(2.0 * q.x, 2.0 * q.y, 2.0 * q.z, 1.0);
        a += row * row.transpose();
        b += row * q.norm_squared();
    }
    let x = a.cholesky()?.solve(&b);
    let c = Vector3::new(x[0], x[1], x[2]);
    let r2 = x[3] + c.norm_squared();
    if !(r2 > 0.0 && r2.is_finite()) {
        return None;
    }
    Some((c + mean, r2.sqrt()))
}

/// Sum of squared distances of the points to their best-fitting plane (the smallest eigenvalue
/// of the scatter matrix): what a flat object would leave.
pub fn plane_sse(points: &[Vector3<f64>]) -> f64 {
    if points.len() < 3 {
        return 0.0;
    }
    let mean = points.iter().sum::<Vector3<f64>>() / points.len() as f64;
    let scatter = points.iter().fold(Matrix3::zeros(), |m, p| {
        let q = p - mean;
        m + q * q.transpose()
    });
    scatter.symmetric_eigenvalues().min().max(0.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use rand_distr::StandardNormal;

    /// Points on the cap of a sphere that a sensor at the origin sees, with range noise.
    fn cap(c: &Vector3<f64>, r: f64, n: usize, noise: f64, seed: u64) -> Vec<Vector3<f64>> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let axis = c.normalize();
        let mut out = Vec::new();
        while out.len() < n {
            // A ray towards a random point of the silhouette disc.
            let u: Vector3<f64> = Vector3::new(
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
            );
            let lateral = (u - axis * u.dot(&axis)) * r;
            if lateral.norm() > r * 0.98 {
                continue;
            }
            let d = (c + lateral).normalize();
            let b = d.dot(c);
            let disc = b * b - (c.norm_squared() - r * r);
            if disc < 0.0 {
                continue;
            }
            let t = b - disc.sqrt();
            let e: f64 = rng.sample(StandardNormal);
            out.push(d * (t + e * noise));
        }
        out
    }

    #[test]
    fn residual_gradient_matches_finite_differences() {
        let p = Vector3::new(1.0, 2.0, -0.5);
        let c = Vector3::new(0.9, 1.7, -0.2);
        let (_, j) = residual(&p, &c, 0.15);
        for k in 0..3 {
            let mut cp = c;
            cp[k] += 1e-6;
            let mut cm = c;
            cm[k] -= 1e-6;
            let fd = (residual(&p, &cp, 0.15).0 - residual(&p, &cm, 0.15).0) / 2e-6;
            assert!((fd - j[k]).abs() < 1e-8, "{k}: {fd} vs {}", j[k]);
        }
    }

    #[test]
    fn known_radius_fit_recovers_the_centre_from_a_noisy_cap() {
        let c = Vector3::new(6.0, -2.0, 1.0);
        let pts = cap(&c, 0.15, 40, 0.01, 3);
        let fit = fit_known_radius(&pts, 0.15, &Vector3::zeros(), 0.01).unwrap();
        let err = fit.centre - c;
        assert!(err.norm() < 0.02, "centre error {err:?}");
        // The error is consistent with the covariance (loosely: 4σ on the worst axis).
        let m = (err.transpose() * fit.covariance.try_inverse().unwrap() * err)[0];
        assert!(m < 16.0, "Mahalanobis² {m}");
        assert!(fit.rms < 0.02);
    }

    #[test]
    fn known_radius_fit_rejects_an_outlier() {
        let c = Vector3::new(4.0, 1.0, 0.5);
        let mut pts = cap(&c, 0.15, 30, 0.005, 5);
        pts.push(c + Vector3::new(-0.5, 0.0, 0.0)); // a stray bright point in front
        let fit = fit_known_radius(&pts, 0.15, &Vector3::zeros(), 0.005).unwrap();
        assert_eq!(fit.inliers, 30);
        assert!((fit.centre - c).norm() < 0.01);
    }

    #[test]
    fn plane_sse_is_zero_on_a_plane_and_large_on_a_cap() {
        let plane: Vec<_> = (0..25)
            .map(|i| Vector3::new(1.0 + 0.1 * (i % 5) as f64, 2.0, (i / 5) as f64 * 0.1))
            .collect();
        assert!(plane_sse(&plane) < 1e-20);
        let c = Vector3::new(5.0, 0.0, 0.0);
        let pts = cap(&c, 0.15, 40, 0.0, 2);
        let sphere_sse: f64 = pts.iter().map(|p| residual(p, &c, 0.15).0.powi(2)).sum();
        assert!(sphere_sse < 1e-20 && plane_sse(&pts) > 40.0 * 0.01f64.powi(2));
    }

    #[test]
    fn free_radius_fit_tells_a_sphere_from_a_plane_patch() {
        let c = Vector3::new(5.0, 0.0, 0.0);
        let pts = cap(&c, 0.15, 60, 0.002, 9);
        let (fc, r) = fit_free_radius(&pts).unwrap();
        assert!((r - 0.15).abs() < 0.02, "radius {r}");
        assert!((fc - c).norm() < 0.03);
        // A flat square patch facing the sensor: the free fit's radius is far from 0.15.
        let plane: Vec<_> = (0..49)
            .map(|i| Vector3::new(5.0, (i % 7) as f64 * 0.05, (i / 7) as f64 * 0.05))
            .collect();
        match fit_free_radius(&plane) {
            None => {}
            Some((_, r)) => assert!(r > 1.0, "plane radius {r}"),
        }
    }
}
