//! Ouster IMU UDP packet (profile LEGACY, 48 bytes, little-endian):
//! ```text
//!  0 u64 diagnostic system time ns   8 u64 accelerometer read time ns   16 u64 gyro read time ns
//! 24 f32 ×3 linear acceleration, g   36 f32 ×3 angular velocity, deg/s
//! ```
//! Axes are the IMU frame (`imu_to_sensor_transform` places it in the sensor frame).

use super::packet::{u32_at, u64_at};
use thiserror::Error;

pub const IMU_PACKET_SIZE: usize = 48;
/// The SDK's and the datasheet's g.
const STANDARD_GRAVITY: f64 = 9.80665;

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ImuSample {
    pub sys_time_ns: u64,
    pub accel_time_ns: u64,
    pub gyro_time_ns: u64,
    /// Specific force, m/s².
    pub accel_mps2: [f64; 3],
    /// Angular rate, rad/s.
    pub gyro_radps: [f64; 3],
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Error)]
pub enum ImuPacketError {
    #[error("IMU packet is {0} bytes, must be 48")]
    WrongSize(usize),
    #[error("IMU packet carries a non-finite value")]
    NotFinite,
}

pub fn parse_imu(bytes: &[u8]) -> Result<ImuSample, ImuPacketError> {
    if bytes.len() != IMU_PACKET_SIZE {
        return Err(ImuPacketError::WrongSize(bytes.len()));
    }
    let f = |o: usize| f32::from_bits(u32_at(bytes, o)) as f64;
    let accel = [f(24), f(28), f(32)].map(|g| g * STANDARD_GRAVITY);
    let gyro = [f(36), f(40), f(44)].map(f64::to_radians);
    if accel.iter().chain(&gyro).any(|x| !x.is_finite()) {
        return Err(ImuPacketError::NotFinite);
    }
    Ok(ImuSample {
        sys_time_ns: u64_at(bytes, 0),
        accel_time_ns: u64_at(bytes, 8),
        gyro_time_ns: u64_at(bytes, 16),
        accel_mps2: accel,
        gyro_radps: gyro,
    })
}
