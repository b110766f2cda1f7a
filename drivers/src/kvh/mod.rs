//! KVH 1750 / 1775 fibre-optic IMU over RS-422: formats A and B.
//!
//! `frame.rs` is the byte layout (pure, with an encoder for the simulator and tests);
//! `stream.rs` finds messages in a byte stream, checks sequence numbers, applies the configured
//! units and stamps each sample. Another INS's protocol is one more pair of files implementing
//! [`crate::serial::StreamDecoder`] with `Item = ImuReading`; everything downstream
//! ([`crate::source::ImuSource`], the tests, `decode`) stays as it is.

pub mod frame;
pub mod stream;

pub use frame::{Format, Frame, FrameError};
pub use stream::{KvhDecoder, KvhEncoder};

use crate::clock::ClockConfig;
use anyhow::{Result, ensure};
use serde::Deserialize;

/// Standard gravity: the KVH reports acceleration in g (ICD table 5-2).
pub const G0: f64 = 9.806_65;
const FOOT_M: f64 = 0.3048;

/// What the rotation numbers are (`=ROTFMT`).
#[derive(Clone, Copy, Debug, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum RotationFormat {
    /// Angular rate.
    Rate,
    /// Angle turned since the previous message (the factory default).
    Delta,
}

/// `=ROTUNITS`.
#[derive(Clone, Copy, Debug, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum AngleUnit {
    Rad,
    Deg,
}

/// What the linear numbers are (`=LINFMT`, `=LINUNITS`).
#[derive(Clone, Copy, Debug, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum LinearFormat {
    /// Acceleration in g (the factory default).
    AccelerationG,
    /// Velocity change since the previous message, m/s.
    DeltaVelocityMps,
    /// Velocity change since the previous message, ft/s.
    DeltaVelocityFps,
}

/// `=TEMPUNITS`.
#[derive(Clone, Copy, Debug, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum TemperatureUnit {
    C,
    CentiC,
    F,
    CentiF,
}

/// `[imu.kvh]`: the message format the KVH unit is set to.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct KvhConfig {
    /// Message format the unit is set to (`=OUTPUTFMT`): "a" (36 B) or "b" (40 B, with a µs
    /// timestamp). Messages of the other format are decoded too, but counted as `bad_frame`.
    pub format: Format,
    /// Data rate (`=DR`), Hz: the sample period for delta mode and for format A's clock.
    pub rate_hz: f64,
    pub rotation: RotationFormat,
    pub angle_unit: AngleUnit,
    pub linear: LinearFormat,
    pub temperature_unit: TemperatureUnit,
    /// Measuring range of the gyros, °/s: a reading beyond it on any axis is no motion of
    /// this unit (a glitch) and is held like one flagged invalid. KVH 1750/1775 datasheets:
    /// ±490 °/s.
    pub max_rate_deg_s: f64,
    /// Measuring range of the accelerometers, g (KVH 1750 datasheet: ±10 g).
    pub max_accel_g: f64,
    pub clock: ClockConfig,
}

impl Default for KvhConfig {
    fn default() -> Self {
        Self {
            format: Format::A,
            rate_hz: 1000.0,
            rotation: RotationFormat::Delta,
            angle_unit: AngleUnit::Rad,
            linear: LinearFormat::AccelerationG,
            temperature_unit: TemperatureUnit::C,
            max_rate_deg_s: 490.0,
            max_accel_g: 10.0,
            clock: ClockConfig::default(),
        }
    }
}

impl KvhConfig {
    pub fn validate(&self) -> Result<()> {
        ensure!(
            self.rate_hz.is_finite() && (1.0..=5000.0).contains(&self.rate_hz),
            "kvh.rate_hz must be 1..=5000 Hz (the unit's =DR range), got {}",
            self.rate_hz
        );
        ensure!(
            self.max_rate_deg_s.is_finite() && self.max_rate_deg_s > 0.0,
            "kvh.max_rate_deg_s must be a positive number of °/s, got {}",
            self.max_rate_deg_s
        );
        ensure!(
            self.max_accel_g.is_finite() && self.max_accel_g > 0.0,
            "kvh.max_accel_g must be a positive number of g, got {}",
            self.max_accel_g
        );
        self.clock.validate()
    }

    pub fn period_s(&self) -> f64 {
        1.0 / self.rate_hz
    }

    /// Raw rotation number → rad/s.
    pub fn rotation_to_rad_s(&self, raw: f32) -> f64 {
        let angle = match self.angle_unit {
            AngleUnit::Rad => f64::from(raw),
            AngleUnit::Deg => f64::from(raw).to_radians(),
        };
        match self.rotation {
            RotationFormat::Rate => angle,
            RotationFormat::Delta => angle * self.rate_hz,
        }
    }

    /// rad/s → raw rotation number (encoder).
    pub fn rad_s_to_rotation(&self, w: f64) -> f32 {
        let a = match self.rotation {
            RotationFormat::Rate => w,
            RotationFormat::Delta => w / self.rate_hz,
        };
        (match self.angle_unit {
            AngleUnit::Rad => a,
            AngleUnit::Deg => a.to_degrees(),
        }) as f32
    }

    /// Raw linear number → m/s².
    pub fn linear_to_m_s2(&self, raw: f32) -> f64 {
        let v = f64::from(raw);
        match self.linear {
            LinearFormat::AccelerationG => v * G0,
            LinearFormat::DeltaVelocityMps => v * self.rate_hz,
            LinearFormat::DeltaVelocityFps => v * FOOT_M * self.rate_hz,
        }
    }

    /// m/s² → raw linear number (encoder).
    pub fn m_s2_to_linear(&self, f: f64) -> f32 {
        (match self.linear {
            LinearFormat::AccelerationG => f / G0,
            LinearFormat::DeltaVelocityMps => f / self.rate_hz,
            LinearFormat::DeltaVelocityFps => f / self.rate_hz / FOOT_M,
        }) as f32
    }

    pub fn temperature_to_c(&self, raw: i16) -> f32 {
        let v = f32::from(raw);
        match self.temperature_unit {
            TemperatureUnit::C => v,
            TemperatureUnit::CentiC => v / 100.0,
            TemperatureUnit::F => (v - 32.0) * 5.0 / 9.0,
            TemperatureUnit::CentiF => (v / 100.0 - 32.0) * 5.0 / 9.0,
        }
    }

    pub fn c_to_temperature(&self, c: f32) -> i16 {
        let v = match self.temperature_unit {
            TemperatureUnit::C => c,
            TemperatureUnit::CentiC => c * 100.0,
            TemperatureUnit::F => c * 9.0 / 5.0 + 32.0,
            TemperatureUnit::CentiF => (c * 9.0 / 5.0 + 32.0) * 100.0,
        };
        // `as` saturates: an out-of-range temperature becomes i16::MIN/MAX, never UB or panic.
        v.round() as i16
    }
}
