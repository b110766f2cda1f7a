//! `[reality]`: what a real vehicle has and the filter's model does not (issue 20). Every field
//! defaults to "off", so a scenario without this table gives the same bytes as before: no extra
//! random draw is made for an effect that is off, and the effects that are on draw from their
//! own streams (`imu::streams::REALITY_*`) or, inside a LiDAR column, after the draws that
//! were already there.
//!
//! - IMU: per-axis scale factors and axis misalignment (a fixed 3×3 error E, measured =
//!   (I + E)·true + bias + noise), and a first-order Gauss–Markov bias instability beside the
//!   constant + random-walk bias the filter models.
//! - Wheels: the samples are stamped `latency_ms` after the instant they measure; the
//!   configuration states a track `track_error_m` off the true one.
//! - The start: config.toml's surveyed start position is off by `start_position_error_m`.
//! - LiDARs (`[[reality.lidars]]`, by name): the scan stamps run `time_offset_ms` ahead of the
//!   IMU's clock; config.toml's T_I_L is the true one times a calibration error; airborne dust
//!   returns a fraction of the rays at short random ranges; at a range edge a return can be a
//!   mixed pixel, at a range between the two surfaces.
//! - Movers (`[[reality.movers]]`): boxes (vehicles, people) driving along a polyline.

use nalgebra::{Isometry3, Matrix3, Translation3, UnitQuaternion, Vector3};
use rand::Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use super::scenario::{FieldError, MountSpec};
use crate::sensors::TimeNs;

fn is_default<T: Default + PartialEq>(v: &T) -> bool {
    *v == T::default()
}

/// `[reality]`.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize, Default)]
#[serde(deny_unknown_fields)]
pub struct RealitySpec {
    #[serde(default, skip_serializing_if = "is_default")]
    pub imu: ImuReality,
    #[serde(default, skip_serializing_if = "is_default")]
    pub wheels: WheelReality,
    /// Added to the true start of I in the configured (surveyed) start position, [e, n, u] m.
    #[serde(default, skip_serializing_if = "is_default")]
    pub start_position_error_m: [f64; 3],
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub lidars: Vec<LidarReality>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub movers: Vec<MoverSpec>,
}

/// `[reality.imu]`: errors of a real IMU outside the filter's model.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct ImuReality {
    /// 1σ of each gyro axis's scale-factor error, ppm (a navigation FOG: tens of ppm).
    pub gyro_scale_factor_ppm: f64,
    /// 1σ of each accelerometer axis's scale-factor error, ppm.
    pub accel_scale_factor_ppm: f64,
    /// 1σ of each off-diagonal element of the axis misalignment, µrad (both triads).
    pub misalignment_urad: f64,
    /// Stationary 1σ of the first-order Gauss–Markov gyro bias, °/h.
    pub gyro_bias_instability_deg_per_h: f64,
    /// Stationary 1σ of the Gauss–Markov accelerometer bias, µg.
    pub accel_bias_instability_ug: f64,
    /// Correlation time of both Gauss–Markov biases, s (0: the instability is off).
    pub bias_correlation_time_s: f64,
}

/// `[reality.wheels]`.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct WheelReality {
    /// A sample is stamped this long after the instant its counts were latched, ms (≥ 0).
    pub latency_ms: f64,
    /// config.toml states `track_m` + this, m.
    pub track_error_m: f64,
}

/// `[[reality.lidars]]`: one LiDAR's (by `name`) effects.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct LidarReality {
    /// The `sensors.lidars[].name` this applies to.
    pub name: String,
    /// The scan's stamps are this much later than the IMU clock's reading at the same
    /// instant, ms (the receive time is not changed).
    #[serde(default)]
    pub time_offset_ms: f64,
    /// config.toml's T_I_L = the true T_I_L · this (a hand calibration's error, in L).
    #[serde(default)]
    pub calibration_error: MountSpec,
    /// Fraction of the rays that return from airborne dust (0..1).
    #[serde(default)]
    pub dust_fraction: f64,
    /// A dust return's range is uniform between the LiDAR's `min_range_m` and this, m.
    #[serde(default = "d_dust_range")]
    pub dust_max_range_m: f64,
    /// Probability that a ray at a range edge (OS1: its neighbour beam in the column is more
    /// than `mixed_pixel_edge_m` nearer or farther) returns a mixed pixel (0..1).
    #[serde(default)]
    pub mixed_pixel_probability: f64,
    /// The range jump that makes an edge, m.
    #[serde(default = "d_edge")]
    pub mixed_pixel_edge_m: f64,
}

fn d_dust_range() -> f64 {
    5.0
}
fn d_edge() -> f64 {
    0.5
}

/// Reflectivity of a dust return (fine coal dust scatters weakly: the intensity model's rock
/// gives 0.2 at normal incidence).
pub const DUST_REFLECTIVITY: f64 = 0.05;

/// `[[reality.movers]]`: a box driving along `path` (floor points).
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct MoverSpec {
    /// Floor points [e, n, u] m the box's base centre follows (≥ 2).
    pub path: Vec<[f64; 3]>,
    /// Length (along the path), width, height, m.
    pub size_m: [f64; 3],
    /// m/s (> 0).
    pub speed_mps: f64,
    /// It stands at the path's start until this time, then drives, then stands at its end, s.
    #[serde(default)]
    pub start_s: f64,
    /// 0..1. Default 0.3.
    #[serde(default = "d_mover_reflectivity")]
    pub reflectivity: f64,
}

fn d_mover_reflectivity() -> f64 {
    0.3
}

impl RealitySpec {
    /// True when no effect is on (the table absent or all defaults).
    pub fn is_off(&self) -> bool {
        *self == Self::default()
    }

    pub fn lidar(&self, name: &str) -> Option<&LidarReality> {
        self.lidars.iter().find(|l| l.name == name)
    }

    pub fn validate(&self, lidar_names: &[&str]) -> Result<(), FieldError> {
        let check = |ok: bool, field: String, msg: &str| {
            if ok {
                Ok(())
            } else {
                Err(FieldError::new(field, msg))
            }
        };
        let nonneg = |v: f64, max: f64| v.is_finite() && (0.0..=max).contains(&v);
        let i = &self.imu;
        for (v, name, max) in [
            (i.gyro_scale_factor_ppm, "gyro_scale_factor_ppm", 1e5),
            (i.accel_scale_factor_ppm, "accel_scale_factor_ppm", 1e5),
            (i.misalignment_urad, "misalignment_urad", 1e5),
            (
                i.gyro_bias_instability_deg_per_h,
                "gyro_bias_instability_deg_per_h",
                1000.0,
            ),
            (
                i.accel_bias_instability_ug,
                "accel_bias_instability_ug",
                1e5,
            ),
            (i.bias_correlation_time_s, "bias_correlation_time_s", 1e6),
        ] {
            check(
                nonneg(v, max),
                format!("reality.imu.{name}"),
                &format!("must be in [0, {max}]"),
            )?;
        }
        check(
            nonneg(self.wheels.latency_ms, 1000.0),
            "reality.wheels.latency_ms".into(),
            "must be in [0, 1000] ms",
        )?;
        check(
            self.wheels.track_error_m.is_finite() && self.wheels.track_error_m.abs() < 1.0,
            "reality.wheels.track_error_m".into(),
            "must be within ±1 m",
        )?;
        check(
            self.start_position_error_m
                .iter()
                .all(|v| v.is_finite() && v.abs() < 100.0),
            "reality.start_position_error_m".into(),
            "each component must be within ±100 m",
        )?;
        for (k, l) in self.lidars.iter().enumerate() {
            let f = |n: &str| format!("reality.lidars[{k}].{n}");
            check(
                lidar_names.contains(&l.name.as_str()),
                f("name"),
                "names no sensors.lidars entry",
            )?;
            check(
                l.time_offset_ms.is_finite() && l.time_offset_ms.abs() <= 1000.0,
                f("time_offset_ms"),
                "must be within ±1000 ms",
            )?;
            let e = &l.calibration_error;
            check(
                e.translation_m
                    .iter()
                    .all(|v| v.is_finite() && v.abs() < 1.0)
                    && e.rpy_deg.iter().all(|v| v.is_finite() && v.abs() < 10.0),
                f("calibration_error"),
                "translation within ±1 m, angles within ±10°",
            )?;
            check(
                (0.0..1.0).contains(&l.dust_fraction),
                f("dust_fraction"),
                "must be in [0, 1)",
            )?;
            check(
                nonneg(l.dust_max_range_m, 100.0),
                f("dust_max_range_m"),
                "must be in [0, 100] m",
            )?;
            check(
                (0.0..=1.0).contains(&l.mixed_pixel_probability),
                f("mixed_pixel_probability"),
                "must be in [0, 1]",
            )?;
            check(
                l.mixed_pixel_edge_m.is_finite() && l.mixed_pixel_edge_m > 0.0,
                f("mixed_pixel_edge_m"),
                "must be > 0 m",
            )?;
        }
        for (k, m) in self.movers.iter().enumerate() {
            let f = |n: &str| format!("reality.movers[{k}].{n}");
            check(
                m.path.len() >= 2 && m.path.iter().flatten().all(|v| v.is_finite()),
                f("path"),
                "needs at least two finite points",
            )?;
            check(
                m.path
                    .windows(2)
                    .all(|w| (Vector3::from(w[1]) - Vector3::from(w[0])).norm() > 1e-3),
                f("path"),
                "consecutive points must be more than 1 mm apart",
            )?;
            check(
                m.size_m
                    .iter()
                    .all(|v| v.is_finite() && *v > 0.0 && *v < 50.0),
                f("size_m"),
                "each side must be in (0, 50) m",
            )?;
            check(
                m.speed_mps.is_finite() && m.speed_mps > 0.0 && m.speed_mps <= 30.0,
                f("speed_mps"),
                "must be in (0, 30] m/s",
            )?;
            check(
                m.start_s.is_finite() && m.start_s >= 0.0,
                f("start_s"),
                "must be ≥ 0 s",
            )?;
            check(
                (0.0..=1.0).contains(&m.reflectivity),
                f("reflectivity"),
                "must be in [0, 1]",
            )?;
        }
        Ok(())
    }
}

fn normal3<R: Rng + ?Sized>(rng: &mut R) -> Vector3<f64> {
    let mut n = || -> f64 { StandardNormal.sample(rng) };
    Vector3::new(n(), n(), n())
}

/// A drawn error matrix E: diagonal = scale factors (σ `sf`), off-diagonal = misalignment
/// (σ `mis`), dimensionless.
fn error_matrix<R: Rng + ?Sized>(rng: &mut R, sf: f64, mis: f64) -> Matrix3<f64> {
    let mut e = Matrix3::zeros();
    for r in 0..3 {
        for c in 0..3 {
            let n: f64 = StandardNormal.sample(rng);
            e[(r, c)] = n * if r == c { sf } else { mis };
        }
    }
    e
}

/// The drawn IMU errors of one run and the Gauss–Markov state.
#[derive(Clone, Debug)]
pub struct ImuErrors {
    /// measured = (I + E)·true + … for the gyros and the accelerometers.
    pub e_gyro: Matrix3<f64>,
    pub e_accel: Matrix3<f64>,
    /// Gauss–Markov biases now (I frame).
    pub gm_gyro: Vector3<f64>,
    pub gm_accel: Vector3<f64>,
    /// e^(−dt/τ) and the driving noise's per-sample σ factor √(1 − e^(−2dt/τ)).
    phi: f64,
    drive: f64,
    sigma_g: f64,
    sigma_a: f64,
}

impl ImuErrors {
    /// None when every IMU effect is off. `rng` draws the constants (its own stream).
    pub fn new<R: Rng + ?Sized>(spec: &ImuReality, rate_hz: f64, rng: &mut R) -> Option<Self> {
        if *spec == ImuReality::default() {
            return None;
        }
        let e_gyro = error_matrix(
            rng,
            spec.gyro_scale_factor_ppm * 1e-6,
            spec.misalignment_urad * 1e-6,
        );
        let e_accel = error_matrix(
            rng,
            spec.accel_scale_factor_ppm * 1e-6,
            spec.misalignment_urad * 1e-6,
        );
        let on = spec.bias_correlation_time_s > 0.0;
        let sigma_g = if on {
            spec.gyro_bias_instability_deg_per_h * std::f64::consts::PI / 180.0 / 3600.0
        } else {
            0.0
        };
        let sigma_a = if on {
            spec.accel_bias_instability_ug * 1e-6 * super::scenario::G0
        } else {
            0.0
        };
        let phi = if on {
            (-1.0 / (rate_hz * spec.bias_correlation_time_s)).exp()
        } else {
            0.0
        };
        // Started in its stationary distribution.
        let gm_gyro = normal3(rng) * sigma_g;
        let gm_accel = normal3(rng) * sigma_a;
        Some(Self {
            e_gyro,
            e_accel,
            gm_gyro,
            gm_accel,
            phi,
            drive: (1.0 - phi * phi).sqrt(),
            sigma_g,
            sigma_a,
        })
    }

    /// The errored (gyro, accel) of true ones, with the Gauss–Markov bias now.
    pub fn apply(&self, gyro: &Vector3<f64>, accel: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
        (
            gyro + self.e_gyro * gyro + self.gm_gyro,
            accel + self.e_accel * accel + self.gm_accel,
        )
    }

    /// One sample period of the Gauss–Markov process (its own stream `rng`).
    pub fn step<R: Rng + ?Sized>(&mut self, rng: &mut R) {
        if self.sigma_g > 0.0 || self.sigma_a > 0.0 {
            self.gm_gyro = self.gm_gyro * self.phi + normal3(rng) * (self.sigma_g * self.drive);
            self.gm_accel = self.gm_accel * self.phi + normal3(rng) * (self.sigma_a * self.drive);
        }
    }
}

impl LidarReality {
    /// The T_I_L config.toml states.
    pub fn configured_t_i_l(&self, truth: &Isometry3<f64>) -> Isometry3<f64> {
        truth * self.calibration_error.isometry()
    }

    pub fn time_offset_ns(&self) -> TimeNs {
        (self.time_offset_ms * 1e6).round() as TimeNs
    }
}

/// A mover's box at one instant: the pose of its centre in G and its half sizes.
#[derive(Clone, Copy, Debug)]
pub struct MoverBox {
    pub pose: Isometry3<f64>,
    pub half: Vector3<f64>,
    pub reflectivity: f64,
}

impl MoverSpec {
    fn length(&self) -> f64 {
        self.path
            .windows(2)
            .map(|w| (Vector3::from(w[1]) - Vector3::from(w[0])).norm())
            .sum()
    }

    /// The box at `t` s since the scenario start.
    pub fn at(&self, t: f64) -> MoverBox {
        let mut s = ((t - self.start_s) * self.speed_mps).clamp(0.0, self.length());
        let last = self.path.len() - 2;
        let mut seg = (Vector3::zeros(), Vector3::x());
        for (k, w) in self.path.windows(2).enumerate() {
            seg = (Vector3::from(w[0]), Vector3::from(w[1]));
            let l = (seg.1 - seg.0).norm();
            if s <= l || k == last {
                break;
            }
            s -= l;
        }
        let d = seg.1 - seg.0;
        let base = seg.0 + d * (s / d.norm()).min(1.0);
        let yaw = d.y.atan2(d.x);
        let half = Vector3::from(self.size_m) / 2.0;
        MoverBox {
            pose: Isometry3::from_parts(
                Translation3::from(base + Vector3::z() * half.z),
                UnitQuaternion::from_euler_angles(0.0, 0.0, yaw),
            ),
            half,
            reflectivity: self.reflectivity,
        }
    }
}

impl MoverBox {
    /// The range along the unit ray (origin, dir in G) to the box, within `max`, with |cos| of
    /// the incidence on the face hit (slab test in the box's frame).
    pub fn intersect(
        &self,
        origin: &Vector3<f64>,
        dir: &Vector3<f64>,
        max: f64,
    ) -> Option<(f64, f64)> {
        let inv = self.pose.inverse();
        let o = inv.transform_vector(&(origin - self.pose.translation.vector));
        let d = inv.rotation * dir;
        let (mut t0, mut t1) = (0.0f64, max);
        let mut axis = None;
        for k in 0..3 {
            if d[k].abs() < 1e-12 {
                if o[k].abs() > self.half[k] {
                    return None;
                }
                continue;
            }
            let a = (-self.half[k] - o[k]) / d[k];
            let b = (self.half[k] - o[k]) / d[k];
            let (near, far) = (a.min(b), a.max(b));
            if near > t0 {
                t0 = near;
                axis = Some(k);
            }
            t1 = t1.min(far);
            if t0 > t1 {
                return None;
            }
        }
        // A ray from inside the box (axis None) is not a return.
        axis.map(|k| (t0, d[k].abs()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mover() -> MoverSpec {
        MoverSpec {
            path: vec![[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [10.0, 10.0, 0.0]],
            size_m: [4.0, 2.0, 2.0],
            speed_mps: 2.0,
            start_s: 1.0,
            reflectivity: 0.3,
        }
    }

    #[test]
    fn a_mover_stands_then_drives_its_path_then_stands() {
        let m = mover();
        let p = |t: f64| m.at(t).pose.translation.vector;
        assert!((p(0.0) - Vector3::new(0.0, 0.0, 1.0)).norm() < 1e-12);
        assert!((p(3.0) - Vector3::new(4.0, 0.0, 1.0)).norm() < 1e-12);
        // 7.5 s of driving = 15 m: 5 m up the second leg, facing north.
        let b = m.at(8.5);
        assert!((b.pose.translation.vector - Vector3::new(10.0, 5.0, 1.0)).norm() < 1e-9);
        assert!((b.pose.rotation.euler_angles().2 - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        assert!((p(100.0) - Vector3::new(10.0, 10.0, 1.0)).norm() < 1e-9);
    }

    #[test]
    fn a_ray_hits_the_box_face_it_enters() {
        let b = mover().at(0.0); // centre (0, 0, 1), 4 × 2 × 2 along x
        let hit = b.intersect(&Vector3::new(-10.0, 0.0, 1.0), &Vector3::x(), 100.0);
        let (r, cos) = hit.unwrap();
        assert!((r - 8.0).abs() < 1e-12 && (cos - 1.0).abs() < 1e-12);
        let oblique = Vector3::new(1.0, 1.0, 0.0).normalize();
        let (r, _) = b
            .intersect(&Vector3::new(-2.0, -3.0, 1.0), &oblique, 100.0)
            .unwrap();
        assert!((r - 2.0f64.sqrt() * 2.0).abs() < 1e-9, "{r}"); // enters y = -1 at x = 0
        assert!(
            b.intersect(&Vector3::new(-10.0, 0.0, 1.0), &Vector3::x(), 7.0)
                .is_none()
        );
        assert!(
            b.intersect(&Vector3::new(-10.0, 0.0, 5.0), &Vector3::x(), 100.0)
                .is_none()
        );
    }

    #[test]
    fn the_imu_errors_are_drawn_with_their_sigma_and_off_is_none() {
        use rand::SeedableRng;
        let mut rng = rand_chacha::ChaCha20Rng::seed_from_u64(1);
        assert!(ImuErrors::new(&ImuReality::default(), 100.0, &mut rng).is_none());
        let spec = ImuReality {
            gyro_scale_factor_ppm: 30.0,
            misalignment_urad: 100.0,
            ..ImuReality::default()
        };
        let (mut diag, mut off) = (0.0, 0.0);
        let n = 300;
        for _ in 0..n {
            let e = ImuErrors::new(&spec, 100.0, &mut rng).unwrap();
            for r in 0..3 {
                for c in 0..3 {
                    let v = e.e_gyro[(r, c)].powi(2);
                    if r == c { diag += v } else { off += v }
                }
            }
            assert_eq!(e.e_accel.diagonal(), Vector3::zeros());
        }
        let sd = (diag / (3 * n) as f64).sqrt() / 30e-6;
        let so = (off / (6 * n) as f64).sqrt() / 100e-6;
        assert!(
            (sd - 1.0).abs() < 0.1 && (so - 1.0).abs() < 0.1,
            "{sd} {so}"
        );
    }

    #[test]
    fn the_gauss_markov_bias_keeps_its_stationary_sigma() {
        use rand::SeedableRng;
        let mut rng = rand_chacha::ChaCha20Rng::seed_from_u64(2);
        let spec = ImuReality {
            gyro_bias_instability_deg_per_h: 1.0,
            bias_correlation_time_s: 1.0,
            ..ImuReality::default()
        };
        let mut e = ImuErrors::new(&spec, 100.0, &mut rng).unwrap();
        let (mut sum2, mut lag1, mut k) = (0.0, 0.0, 0.0);
        for _ in 0..200_000 {
            let before = e.gm_gyro.x;
            e.step(&mut rng);
            sum2 += e.gm_gyro.x.powi(2);
            lag1 += e.gm_gyro.x * before;
            k += 1.0;
        }
        let sigma = 1.0 * std::f64::consts::PI / 180.0 / 3600.0;
        let ratio = (sum2 / k).sqrt() / sigma;
        // 200 000 samples of a process correlated over 100: ~2000 independent ones (±2 %).
        assert!((ratio - 1.0).abs() < 0.08, "{ratio}");
        assert!((lag1 / sum2 - (-0.01f64).exp()).abs() < 0.01);
    }
}
