//! Livox SDK2 sample packets from points / IMU samples, in the layout of `packet.rs` (the
//! simulator's and the tests' way to produce what a HAP sends).

use super::packet::{CRC32, DataType, HEADER_SIZE, HIGH_POINT_SIZE, LOW_POINT_SIZE};
use anyhow::{Result, ensure};

/// What the header carries besides the points.
#[derive(Clone, Copy, Debug)]
pub struct SampleMeta {
    pub timestamp_ns: u64,
    /// Time from first to last point, 0.1 µs units (the sensor's `time_interval`).
    pub time_interval_100ns: u16,
    pub udp_cnt: u16,
    pub frame_cnt: u8,
    pub time_type: u8,
}

/// One point to encode: metres, reflectivity, tag.
#[derive(Clone, Copy, Debug)]
pub struct RawPoint {
    pub xyz_m: [f64; 3],
    pub reflectivity: u8,
    pub tag: u8,
}

fn header(meta: &SampleMeta, data_type: DataType, dots: usize, data_len: usize) -> Vec<u8> {
    let len = HEADER_SIZE + data_len;
    let mut b = Vec::with_capacity(len);
    b.push(0);
    b.extend_from_slice(&(len as u16).to_le_bytes());
    b.extend_from_slice(&meta.time_interval_100ns.to_le_bytes());
    b.extend_from_slice(&(dots as u16).to_le_bytes());
    b.extend_from_slice(&meta.udp_cnt.to_le_bytes());
    b.push(meta.frame_cnt);
    b.push(data_type.code());
    b.push(meta.time_type);
    b.extend_from_slice(&[0; 12]);
    b.extend_from_slice(&[0; 4]); // CRC, filled in last
    b.extend_from_slice(&meta.timestamp_ns.to_le_bytes());
    b
}

fn seal(mut b: Vec<u8>) -> Vec<u8> {
    let crc = CRC32.checksum(&b[28..]);
    b[24..28].copy_from_slice(&crc.to_le_bytes());
    b
}

/// A point packet; coordinates rounded to the type's unit (mm high, cm low). Coordinates that
/// do not fit the type are an error.
pub fn encode_points(
    meta: &SampleMeta,
    data_type: DataType,
    points: &[RawPoint],
) -> Result<Vec<u8>> {
    let (size, unit) = match data_type {
        DataType::CartesianHigh => (HIGH_POINT_SIZE, 1e3),
        DataType::CartesianLow => (LOW_POINT_SIZE, 1e2),
        DataType::Imu => anyhow::bail!("use encode_imu for IMU packets"),
    };
    ensure!(
        HEADER_SIZE + points.len() * size <= u16::MAX as usize,
        "{} points do not fit one packet",
        points.len()
    );
    let mut b = header(meta, data_type, points.len(), points.len() * size);
    for p in points {
        let q = p.xyz_m.map(|v| (v * unit).round());
        match data_type {
            DataType::CartesianHigh => {
                for v in q {
                    ensure!(v.abs() < i32::MAX as f64, "coordinate {v} mm out of range");
                    b.extend_from_slice(&(v as i32).to_le_bytes());
                }
            }
            _ => {
                for v in q {
                    ensure!(
                        (i16::MIN as f64..=i16::MAX as f64).contains(&v),
                        "coordinate {v} cm does not fit the low-resolution type (±327 m)"
                    );
                    b.extend_from_slice(&(v as i16).to_le_bytes());
                }
            }
        }
        b.push(p.reflectivity);
        b.push(p.tag);
    }
    Ok(seal(b))
}

/// An IMU packet: gyro in rad/s, specific force in m/s² (sent in g).
pub fn encode_imu(meta: &SampleMeta, gyro_radps: [f64; 3], accel_mps2: [f64; 3]) -> Vec<u8> {
    let mut b = header(meta, DataType::Imu, 1, 24);
    for v in gyro_radps {
        b.extend_from_slice(&(v as f32).to_le_bytes());
    }
    for v in accel_mps2 {
        b.extend_from_slice(&((v / 9.80665) as f32).to_le_bytes());
    }
    seal(b)
}
