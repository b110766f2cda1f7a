//! Serde types of one simulated LiDAR in a scenario file (`[[sensors.lidars]]`).

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::sim::world::spec::SpecError;

/// The LiDAR models the simulator knows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
pub enum LidarModel {
    /// Ouster OS1-128: 128 beams uniformly over ±22.5° elevation, spinning.
    #[serde(rename = "os1-128")]
    Os1_128,
    /// Ouster OS1-64: 64 beams over ±22.5°.
    #[serde(rename = "os1-64")]
    Os1_64,
    /// Ouster OS1-32: 32 beams over ±22.5°.
    #[serde(rename = "os1-32")]
    Os1_32,
    /// Livox HAP-like solid state: 120° × 25° field of view around +x, non-repetitive pattern,
    /// 452 000 points/s, frames at `rate_hz`.
    #[serde(rename = "hap")]
    Hap,
}

impl LidarModel {
    /// Number of beams (rings): OS1 channels; HAP has 6 laser lines.
    pub fn beams(self) -> u16 {
        match self {
            LidarModel::Os1_128 => 128,
            LidarModel::Os1_64 => 64,
            LidarModel::Os1_32 => 32,
            LidarModel::Hap => 6,
        }
    }

    /// True for the spinning Ouster models.
    pub fn is_spinning(self) -> bool {
        !matches!(self, LidarModel::Hap)
    }
}

/// The vehicle's own body as an axis-aligned box in I: returns that would hit it are dropped.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct BodyBoxSpec {
    /// Corner with the smallest x, y, z, in I, m.
    pub min_m: [f64; 3],
    /// Corner with the largest x, y, z, in I, m (each > min).
    pub max_m: [f64; 3],
}

/// One LiDAR: model, timing, mounting and noise.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct LidarSpec {
    /// Unique name: topic `/lidar/<name>/points`, frame_id `<name>`. Letters, digits, `_`.
    pub name: String,
    /// `"os1-128"`, `"os1-64"`, `"os1-32"` or `"hap"`.
    pub model: LidarModel,
    /// OS1 only: columns per revolution, 512, 1024 or 2048. Default 1024.
    #[serde(default)]
    pub columns: Option<u32>,
    /// Scans (revolutions or frames) per second. OS1: 10 or 20 (2048 columns: 10 only).
    /// HAP: 1..=20. Default 10.
    #[serde(default = "default_rate")]
    pub rate_hz: f64,
    /// Translation of T_I_L: position of L's origin in I, m. Default [0, 0, 0].
    #[serde(default)]
    pub translation_m: [f64; 3],
    /// Rotation of T_I_L as roll, pitch, yaw in degrees: R_I_L = Rz(yaw) · Ry(pitch) · Rx(roll)
    /// (intrinsic z-y'-x''). Give this or `rotation_row_major`, not both. Default [0, 0, 0].
    #[serde(default)]
    pub rpy_deg: Option<[f64; 3]>,
    /// Rotation of T_I_L as a row-major 3×3 matrix R_I_L (columns = L's axes in I); must be
    /// orthonormal with determinant +1 (to 1e-6).
    #[serde(default)]
    pub rotation_row_major: Option<[f64; 9]>,
    /// Range noise, standard deviation of a Gaussian, m (0..=1). Default 0.02 (OS1 datasheet:
    /// ±3 cm precision at short range).
    #[serde(default = "default_range_noise")]
    pub range_noise_m: f64,
    /// Returns closer than this are dropped, m. Default 0.5 (OS1 minimum range 0.3–0.8 m).
    #[serde(default = "default_min_range")]
    pub min_range_m: f64,
    /// Returns farther than this are dropped, m (> min_range_m). Default 100.
    #[serde(default = "default_max_range")]
    pub max_range_m: f64,
    /// Probability that a return is lost (dust, dropouts), 0..1. Default 0.
    #[serde(default)]
    pub dropout_probability: f64,
    /// Vehicle body box for self-occlusion. Default: none.
    #[serde(default)]
    pub body_box: Option<BodyBoxSpec>,
}

fn default_rate() -> f64 {
    10.0
}
fn default_range_noise() -> f64 {
    0.02
}
fn default_min_range() -> f64 {
    0.5
}
fn default_max_range() -> f64 {
    100.0
}

/// Rotation matrices this close to orthonormal are accepted.
const ROTATION_TOLERANCE: f64 = 1e-6;

impl LidarSpec {
    /// Columns per scan for OS1 (default 1024); for HAP the number of points per frame.
    pub fn points_per_column_and_columns(&self) -> (u32, u32) {
        match self.model {
            LidarModel::Hap => (1, (HAP_POINTS_PER_SECOND / self.rate_hz).round() as u32),
            m => (m.beams() as u32, self.columns.unwrap_or(1024)),
        }
    }

    /// The scan period in ns.
    pub fn period_ns(&self) -> i64 {
        (1e9 / self.rate_hz).round() as i64
    }

    /// T_I_L: the pose of this LiDAR in I.
    pub fn t_i_l(&self) -> Isometry3<f64> {
        let t = Translation3::from(Vector3::from(self.translation_m));
        let q = match (self.rpy_deg, self.rotation_row_major) {
            (_, Some(m)) => UnitQuaternion::from_rotation_matrix(
                &Rotation3::from_matrix_unchecked(Matrix3::from_row_slice(&m)),
            ),
            (Some([r, p, y]), None) => {
                UnitQuaternion::from_euler_angles(r.to_radians(), p.to_radians(), y.to_radians())
            }
            (None, None) => UnitQuaternion::identity(),
        };
        Isometry3::from_parts(t, q)
    }

    /// Checks every field; `path` is this LiDAR's TOML path (e.g. `sensors.lidars[0]`).
    pub fn validate(&self, path: &str) -> Result<(), SpecError> {
        let f = |name: &str| format!("{path}.{name}");
        if self.name.is_empty()
            || !self
                .name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '_')
        {
            return Err(SpecError::new(
                f("name"),
                format!(
                    "{:?} is not a valid name: use letters, digits and '_' (it becomes a topic)",
                    self.name
                ),
            ));
        }
        match self.model {
            LidarModel::Hap => {
                if self.columns.is_some() {
                    return Err(SpecError::new(
                        f("columns"),
                        "only the OS1 models have columns; remove it for \"hap\"",
                    ));
                }
                if !(1.0..=20.0).contains(&self.rate_hz) {
                    return Err(SpecError::new(
                        f("rate_hz"),
                        format!("{} Hz: a HAP frame rate must be 1..=20 Hz", self.rate_hz),
                    ));
                }
            }
            _ => {
                let columns = self.columns.unwrap_or(1024);
                if ![512, 1024, 2048].contains(&columns) {
                    return Err(SpecError::new(
                        f("columns"),
                        format!("{columns}: an OS1 has 512, 1024 or 2048 columns"),
                    ));
                }
                if self.rate_hz != 10.0 && self.rate_hz != 20.0 {
                    return Err(SpecError::new(
                        f("rate_hz"),
                        format!("{} Hz: an OS1 spins at 10 or 20 Hz", self.rate_hz),
                    ));
                }
                if columns == 2048 && self.rate_hz != 10.0 {
                    return Err(SpecError::new(
                        f("rate_hz"),
                        "an OS1 at 2048 columns spins at 10 Hz only",
                    ));
                }
            }
        }
        if self
            .translation_m
            .iter()
            .any(|v| !v.is_finite() || v.abs() > 100.0)
        {
            return Err(SpecError::new(
                f("translation_m"),
                "each component must be finite and within ±100 m",
            ));
        }
        match (self.rpy_deg, self.rotation_row_major) {
            (Some(_), Some(_)) => {
                return Err(SpecError::new(
                    f("rotation_row_major"),
                    "give either rpy_deg or rotation_row_major, not both",
                ));
            }
            (Some(rpy), None) if rpy.iter().any(|v| !v.is_finite()) => {
                return Err(SpecError::new(f("rpy_deg"), "angles must be finite"));
            }
            (None, Some(m)) => {
                let r = Matrix3::from_row_slice(&m);
                let err = (r.transpose() * r - Matrix3::identity()).abs().max();
                if !err.is_finite() || err > ROTATION_TOLERANCE || r.determinant() < 0.0 {
                    return Err(SpecError::new(
                        f("rotation_row_major"),
                        format!(
                            "not a rotation (|RᵀR − I| = {err:.2e}, det = {:.6}); need \
                             orthonormal with det +1",
                            r.determinant()
                        ),
                    ));
                }
            }
            _ => {}
        }
        if !(0.0..=1.0).contains(&self.range_noise_m) {
            return Err(SpecError::new(f("range_noise_m"), "must be in 0..=1 m"));
        }
        if !(self.min_range_m >= 0.0 && self.min_range_m < self.max_range_m)
            || !(self.max_range_m <= 1000.0)
        {
            return Err(SpecError::new(
                f("max_range_m"),
                format!(
                    "need 0 <= min_range_m ({}) < max_range_m ({}) <= 1000",
                    self.min_range_m, self.max_range_m
                ),
            ));
        }
        if !(0.0..1.0).contains(&self.dropout_probability) {
            return Err(SpecError::new(f("dropout_probability"), "must be in 0..1"));
        }
        if let Some(b) = self.body_box
            && (0..3).any(|k| {
                !(b.min_m[k] < b.max_m[k]) || !b.min_m[k].is_finite() || !b.max_m[k].is_finite()
            })
        {
            return Err(SpecError::new(
                f("body_box"),
                "min_m must be below max_m on every axis (finite numbers)",
            ));
        }
        Ok(())
    }
}

/// Livox HAP point rate.
pub const HAP_POINTS_PER_SECOND: f64 = 452_000.0;
