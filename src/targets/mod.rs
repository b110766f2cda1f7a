//! Spherical targets (docs/architecture.md): detection in a LiDAR scan, and the start position from a
//! target whose UWB tag is heard.
//!
//! Detection: bright points (intensity ≥ `min_intensity`) → Euclidean clusters → sphere fit with
//! the known radius (robust, then least squares) → centre and covariance in L. A cluster is a
//! target only if it has enough points, fits the sphere to within a few σ of the range noise, is
//! no larger than the sphere, and is curved like it (the free-radius fit agrees with the known
//! radius): a bright flat sign or a reflective vest is not a target. A sphere-like bright decoy
//! does pass; identity comes from association with the tags heard, not from the detector.

pub mod cluster;
pub mod sphere_fit;
pub mod start;

use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

use crate::sensors::LidarPoint;

/// Detector parameters (`[target_detection]` in the config).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DetectorConfig {
    /// Points at least this bright are target candidates (the sensor's intensity unit).
    pub min_intensity: f32,
    /// Bright points closer than this belong to one cluster, m.
    pub cluster_distance_m: f64,
    /// A target needs at least this many points.
    pub min_points: usize,
    /// 1σ range noise of the LiDAR, m (Huber threshold, inlier cut, covariance floor).
    pub range_sigma_m: f64,
    /// The free-radius fit must be within this fraction of the known radius.
    pub radius_tolerance: f64,
    /// Targets farther than this are not detected (too few points to trust), m.
    pub max_range_m: f64,
    /// For the start position: a sphere must be detected in at least this fraction of the
    /// scans of the static period (a real target in view is seen in nearly every scan; a
    /// bright object that passes the tests only with some noise draws is not).
    pub min_detection_rate: f64,
    /// Sphere/tag pairings that put the vehicle within this distance of each other agree, m.
    pub association_gate_m: f64,
    /// 1σ of a tag's surveyed position, m.
    pub survey_sigma_m: f64,
}

impl Default for DetectorConfig {
    fn default() -> Self {
        DetectorConfig {
            min_intensity: 60.0,
            cluster_distance_m: 0.3,
            min_points: 6,
            range_sigma_m: 0.02,
            radius_tolerance: 0.5,
            max_range_m: 20.0,
            min_detection_rate: 0.5,
            association_gate_m: 0.5,
            survey_sigma_m: 0.02,
        }
    }
}

/// A sphere found in a scan, in the LiDAR frame L.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Detection {
    pub centre: Vector3<f64>,
    /// Covariance of the centre, m².
    pub covariance: Matrix3<f64>,
    /// Inlier points of the fit.
    pub points: usize,
    /// RMS radial residual, m.
    pub rms: f64,
    /// Mean time offset of the cluster's points in their scan, ns (when the sphere was seen).
    pub t_offset_ns: i64,
}

/// Why bright clusters were not taken as targets (counted by the caller).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct DetectorRejections {
    pub too_few_points: u64,
    pub too_large: u64,
    pub too_far: u64,
    pub fit_failed: u64,
    pub poor_fit: u64,
    /// A plane fits the cluster at least as well as the sphere.
    pub flat: u64,
    pub not_spherical: u64,
}

/// Detects spheres of radius `radius` among the points of one scan (in L; the sensor at the
/// origin). Non-finite points are skipped.
pub fn detect(
    points: &[LidarPoint],
    radius: f64,
    cfg: &DetectorConfig,
    rejections: &mut DetectorRejections,
) -> Vec<Detection> {
    let (bright, offsets): (Vec<Vector3<f64>>, Vec<i64>) = points
        .iter()
        .filter(|p| p.intensity >= cfg.min_intensity)
        .map(|p| {
            (
                Vector3::new(p.x as f64, p.y as f64, p.z as f64),
                p.t_offset_ns as i64,
            )
        })
        .filter(|(p, _)| p.iter().all(|v| v.is_finite()))
        .unzip();
    let mut out = Vec::new();
    for members in cluster::euclidean_clusters(&bright, cfg.cluster_distance_m) {
        if members.len() < cfg.min_points {
            rejections.too_few_points += 1;
            continue;
        }
        let pts: Vec<Vector3<f64>> = members.iter().map(|&i| bright[i]).collect();
        if extent(&pts) > 2.0 * radius + 4.0 * cfg.range_sigma_m {
            rejections.too_large += 1;
            continue;
        }
        let Some(fit) =
            sphere_fit::fit_known_radius(&pts, radius, &Vector3::zeros(), cfg.range_sigma_m)
        else {
            rejections.fit_failed += 1;
            continue;
        };
        if fit.centre.norm() > cfg.max_range_m {
            rejections.too_far += 1;
            continue;
        }
        if fit.inliers < cfg.min_points || fit.rms > 2.0 * cfg.range_sigma_m {
            rejections.poor_fit += 1;
            continue;
        }
        // A bright flat thing (a steel roof-bolt plate, a sign) of about the sphere's size fits
        // the sphere to within the noise too; it fits a plane better. Same number of
        // parameters (3), so the smaller residual wins.
        let cut = 3.0 * cfg.range_sigma_m;
        let inliers: Vec<Vector3<f64>> = pts
            .iter()
            .copied()
            .filter(|p| sphere_fit::residual(p, &fit.centre, radius).0.abs() <= cut)
            .collect();
        if sphere_fit::plane_sse(&inliers) <= fit.rms * fit.rms * fit.inliers as f64 {
            rejections.flat += 1;
            continue;
        }
        // Curvature check, only where the cap has enough points and depth to show it: with
        // noise comparable to the cap's depth the free radius is meaningless.
        if pts.len() >= 12
            && cap_depth(&pts, &fit.centre, radius) > 4.0 * cfg.range_sigma_m
            && let Some((_, r)) = sphere_fit::fit_free_radius(&pts)
            && (r - radius).abs() > cfg.radius_tolerance * radius
        {
            rejections.not_spherical += 1;
            continue;
        }
        let t_offset_ns =
            members.iter().map(|&i| offsets[i] as i128).sum::<i128>() / members.len() as i128;
        out.push(Detection {
            centre: fit.centre,
            covariance: fit.covariance,
            points: fit.inliers,
            rms: fit.rms,
            t_offset_ns: t_offset_ns as i64,
        });
    }
    out
}

/// Largest distance of a point from the cluster's centroid, doubled (a cheap diameter bound).
fn extent(points: &[Vector3<f64>]) -> f64 {
    let c = points.iter().sum::<Vector3<f64>>() / points.len() as f64;
    2.0 * points.iter().map(|p| (p - c).norm()).fold(0.0, f64::max)
}

/// How deep the visible cap is along the line of sight: the spread of the points' distances
/// from the sensor, measured relative to the sphere's front (0 for a single ring of points).
fn cap_depth(points: &[Vector3<f64>], centre: &Vector3<f64>, radius: f64) -> f64 {
    let front = centre.norm() - radius;
    points.iter().map(|p| p.norm() - front).fold(0.0, f64::max)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn point(p: Vector3<f64>, intensity: f32) -> LidarPoint {
        LidarPoint {
            x: p.x as f32,
            y: p.y as f32,
            z: p.z as f32,
            intensity,
            t_offset_ns: 0,
            ring: 0,
        }
    }

    /// A noise-free ray-cast sphere on a grid of beams, plus dim rock and a bright flat sign.
    fn scene(centre: Vector3<f64>, r: f64) -> Vec<LidarPoint> {
        let mut pts = Vec::new();
        for i in -40..=40 {
            for j in -20..=20 {
                let az = i as f64 * 0.003;
                let el = j as f64 * 0.003;
                let d = Vector3::new(az.cos() * el.cos(), az.sin() * el.cos(), el.sin());
                // The pattern rotated to look at the centre.
                let look = nalgebra::Rotation3::rotation_between(&Vector3::x(), &centre).unwrap();
                let dir = look * d;
                let b = dir.dot(&centre);
                let disc = b * b - (centre.norm_squared() - r * r);
                if disc >= 0.0 {
                    pts.push(point(dir * (b - disc.sqrt()), 90.0));
                } else {
                    pts.push(point(dir * (centre.norm() + 3.0), 15.0));
                }
            }
        }
        // A bright sign: a 0.4 m square plane, 3 m to the side.
        for i in 0..20 {
            for j in 0..20 {
                let p = centre + Vector3::new(0.0, 3.0 + i as f64 * 0.02, j as f64 * 0.02);
                pts.push(point(p, 95.0));
            }
        }
        pts
    }

    #[test]
    fn finds_the_sphere_and_rejects_the_sign() {
        let c = Vector3::new(7.0, 1.0, 0.4);
        let mut rej = DetectorRejections::default();
        let found = detect(&scene(c, 0.15), 0.15, &DetectorConfig::default(), &mut rej);
        assert_eq!(found.len(), 1, "{found:?} {rej:?}");
        assert!((found[0].centre - c).norm() < 2e-3, "{:?}", found[0].centre);
        assert_eq!(
            rej.too_large + rej.not_spherical + rej.poor_fit,
            1,
            "{rej:?}"
        );
    }

    /// One noisy OS1-512-like sweep (0.7° × 0.35°) of a sphere, or of a square plate of the
    /// sphere's radius facing the sensor at 45°, at 4.5 m.
    fn noisy_sweep(plate: bool, seed: u64) -> Vec<LidarPoint> {
        use rand::SeedableRng;
        use rand_distr::{Distribution, Normal};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let noise = Normal::new(0.0, 0.02).unwrap();
        let c = Vector3::new(4.5, 0.3, 0.2);
        let n = Vector3::new(-1.0, 1.0, 0.0).normalize();
        let (u, v) = (Vector3::new(1.0, 1.0, 0.0).normalize(), Vector3::z());
        let mut pts = Vec::new();
        for i in -20..=20 {
            for j in -20..=20 {
                let (az, el) = (
                    (i as f64 * 0.7).to_radians(),
                    (j as f64 * 0.35).to_radians(),
                );
                let d = Vector3::new(az.cos() * el.cos(), az.sin() * el.cos(), el.sin());
                let t = if plate {
                    let t = n.dot(&c) / n.dot(&d);
                    let q = d * t - c;
                    (q.dot(&u).abs() <= 0.075 && q.dot(&v).abs() <= 0.075).then_some(t)
                } else {
                    let b = d.dot(&c);
                    let disc = b * b - (c.norm_squared() - 0.15 * 0.15);
                    (disc >= 0.0).then(|| b - disc.sqrt())
                };
                if let Some(t) = t {
                    pts.push(point(d * (t + noise.sample(&mut rng)), 90.0));
                }
            }
        }
        pts
    }

    #[test]
    fn a_sphere_is_found_in_nearly_every_sweep_a_flat_plate_in_few() {
        let cfg = DetectorConfig::default();
        let mut rej = DetectorRejections::default();
        let rate = |plate: bool, rej: &mut DetectorRejections| {
            (0..200)
                .filter(|&k| detect(&noisy_sweep(plate, k), 0.15, &cfg, rej).len() == 1)
                .count() as f64
                / 200.0
        };
        let sphere = rate(false, &mut rej);
        let plate = rate(true, &mut rej);
        eprintln!("detected in: sphere {sphere}, plate {plate} of the sweeps");
        assert!(sphere >= 0.9, "sphere found in {sphere}");
        assert!(
            plate < cfg.min_detection_rate,
            "plate found in {plate}: the start position's detection-rate filter relies on it"
        );
        assert!(rej.flat > 0, "{rej:?}");
    }

    #[test]
    fn garbage_never_panics() {
        let mut pts = scene(Vector3::new(3.0, 0.0, 0.0), 0.15);
        pts.push(point(Vector3::new(f64::NAN, 0.0, 0.0), 100.0));
        pts.push(point(Vector3::new(0.0, 0.0, 0.0), 100.0));
        let mut rej = DetectorRejections::default();
        let found = detect(&pts, 0.15, &DetectorConfig::default(), &mut rej);
        assert_eq!(found.len(), 1);
        assert!(detect(&[], 0.15, &DetectorConfig::default(), &mut rej).is_empty());
    }
}
