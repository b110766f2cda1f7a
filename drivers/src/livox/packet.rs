//! Pure decoder of Livox SDK2 sample packets (HAP, Mid-360): point cloud and IMU, one UDP
//! payload each. Layout from Livox-SDK2 `livox_lidar_def.h` (`LivoxLidarEthernetPacket`) and
//! the "Livox SDK Communication Protocol HAP" (little-endian throughout):
//! ```text
//!  0 u8  version (0)           1 u16 length (whole payload)   3 u16 time_interval (0.1 µs)
//!  5 u16 dot_num               7 u16 udp_cnt                  9 u8  frame_cnt
//! 10 u8  data_type             11 u8 time_type               12 12 bytes reserved
//! 24 u32 crc32 (CRC-32 of timestamp + data)                  28 u64 timestamp (ns)
//! 36 data: dot_num points
//!    data_type 1, Cartesian high (14 B): i32 x, y, z (mm), u8 reflectivity, u8 tag
//!    data_type 2, Cartesian low  (8 B):  i16 x, y, z (cm), u8 reflectivity, u8 tag
//!    data_type 0, IMU (24 B): f32 gyro x, y, z (rad/s), f32 acc x, y, z (g)
//! ```
//! Point i was measured at `timestamp + i · (time_interval · 100 / dot_num)` ns, integer
//! arithmetic as in livox_ros_driver2's `pub_handler.cpp`.

use crc::{CRC_32_ISO_HDLC, Crc};
use thiserror::Error;

pub const HEADER_SIZE: usize = 36;
pub const HIGH_POINT_SIZE: usize = 14;
pub const LOW_POINT_SIZE: usize = 8;
pub const IMU_DATA_SIZE: usize = 24;
const STANDARD_GRAVITY: f64 = 9.80665;

/// The SDK's FastCRC32 `crc32`: the common CRC-32 (reflected 0x04C11DB7, init/xorout all ones).
pub(crate) static CRC32: Crc<u32> = Crc::<u32>::new(&CRC_32_ISO_HDLC);

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DataType {
    Imu,
    CartesianHigh,
    CartesianLow,
}

impl DataType {
    pub fn code(self) -> u8 {
        match self {
            Self::Imu => 0,
            Self::CartesianHigh => 1,
            Self::CartesianLow => 2,
        }
    }

    fn point_size(self) -> usize {
        match self {
            Self::Imu => IMU_DATA_SIZE,
            Self::CartesianHigh => HIGH_POINT_SIZE,
            Self::CartesianLow => LOW_POINT_SIZE,
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Error)]
pub enum LivoxPacketError {
    #[error("payload of {0} bytes is shorter than the 36-byte header")]
    TooShort(usize),
    #[error("protocol version {0} is not 0")]
    Version(u8),
    #[error("header length {header} ≠ payload size {actual}")]
    Length { header: usize, actual: usize },
    #[error("data type {0} is not read (spherical and dual-echo are not supported)")]
    DataType(u8),
    #[error("{dots} points of type {data_type:?} need {need} bytes, the packet has {have}")]
    DotCount {
        dots: usize,
        data_type: DataType,
        need: usize,
        have: usize,
    },
    #[error("CRC-32 {found:#010x} ≠ computed {computed:#010x}")]
    BadCrc { found: u32, computed: u32 },
}

/// Header fields of one sample packet.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SampleHeader {
    pub time_interval_100ns: u16,
    pub dot_num: u16,
    pub udp_cnt: u16,
    pub frame_cnt: u8,
    pub data_type: DataType,
    /// 0: time since power-on; 1: PTP/gPTP; 2: GPS (per the protocol document).
    pub time_type: u8,
    pub timestamp_ns: u64,
}

impl SampleHeader {
    /// ns between consecutive points (the SDK's integer division).
    pub fn point_interval_ns(&self) -> u64 {
        if self.dot_num == 0 {
            0
        } else {
            self.time_interval_100ns as u64 * 100 / self.dot_num as u64
        }
    }
}

/// One point: metres in the LiDAR frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LivoxPoint {
    pub x: f32,
    pub y: f32,
    pub z: f32,
    pub reflectivity: u8,
    pub tag: u8,
    /// Sensor time, ns.
    pub t_ns: u64,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LivoxImu {
    pub timestamp_ns: u64,
    pub gyro_radps: [f64; 3],
    /// Specific force, m/s².
    pub accel_mps2: [f64; 3],
}

/// A checked view of one sample packet.
#[derive(Clone, Copy, Debug)]
pub struct SamplePacket<'a> {
    pub header: SampleHeader,
    data: &'a [u8],
}

/// Parses and checks a payload. `verify_crc`: the SDK itself does not check sample CRCs;
/// we do by default, and a mismatch is an error the caller counts.
pub fn parse(bytes: &[u8], verify_crc: bool) -> Result<SamplePacket<'_>, LivoxPacketError> {
    if bytes.len() < HEADER_SIZE {
        return Err(LivoxPacketError::TooShort(bytes.len()));
    }
    if bytes[0] != 0 {
        return Err(LivoxPacketError::Version(bytes[0]));
    }
    let length = u16::from_le_bytes([bytes[1], bytes[2]]) as usize;
    if length != bytes.len() {
        return Err(LivoxPacketError::Length {
            header: length,
            actual: bytes.len(),
        });
    }
    let data_type = match bytes[10] {
        0 => DataType::Imu,
        1 => DataType::CartesianHigh,
        2 => DataType::CartesianLow,
        other => return Err(LivoxPacketError::DataType(other)),
    };
    let dots = u16::from_le_bytes([bytes[5], bytes[6]]) as usize;
    let data = &bytes[HEADER_SIZE..];
    let need = dots * data_type.point_size();
    if need != data.len() {
        return Err(LivoxPacketError::DotCount {
            dots,
            data_type,
            need,
            have: data.len(),
        });
    }
    if verify_crc {
        let found = u32::from_le_bytes([bytes[24], bytes[25], bytes[26], bytes[27]]);
        let computed = CRC32.checksum(&bytes[28..]);
        if found != computed {
            return Err(LivoxPacketError::BadCrc { found, computed });
        }
    }
    let mut ts = [0u8; 8];
    ts.copy_from_slice(&bytes[28..36]);
    Ok(SamplePacket {
        header: SampleHeader {
            time_interval_100ns: u16::from_le_bytes([bytes[3], bytes[4]]),
            dot_num: dots as u16,
            udp_cnt: u16::from_le_bytes([bytes[7], bytes[8]]),
            frame_cnt: bytes[9],
            data_type,
            time_type: bytes[11],
            timestamp_ns: u64::from_le_bytes(ts),
        },
        data,
    })
}

impl SamplePacket<'_> {
    /// The points (none for an IMU packet), in measurement order.
    pub fn points(&self) -> impl Iterator<Item = LivoxPoint> + '_ {
        let h = self.header;
        let dt = h.point_interval_ns();
        let size = match h.data_type {
            DataType::Imu => usize::MAX,
            t => t.point_size(),
        };
        let chunks = if size == usize::MAX {
            [].chunks_exact(1)
        } else {
            self.data.chunks_exact(size)
        };
        chunks.enumerate().map(move |(i, p)| {
            let t_ns = h.timestamp_ns.wrapping_add(i as u64 * dt);
            match h.data_type {
                DataType::CartesianHigh => {
                    let c = |o: usize| i32::from_le_bytes([p[o], p[o + 1], p[o + 2], p[o + 3]]);
                    LivoxPoint {
                        x: c(0) as f32 / 1000.0,
                        y: c(4) as f32 / 1000.0,
                        z: c(8) as f32 / 1000.0,
                        reflectivity: p[12],
                        tag: p[13],
                        t_ns,
                    }
                }
                _ => {
                    let c = |o: usize| i16::from_le_bytes([p[o], p[o + 1]]);
                    LivoxPoint {
                        x: c(0) as f32 / 100.0,
                        y: c(2) as f32 / 100.0,
                        z: c(4) as f32 / 100.0,
                        reflectivity: p[6],
                        tag: p[7],
                        t_ns,
                    }
                }
            }
        })
    }

    /// The IMU sample, if this is an IMU packet (one sample per packet).
    pub fn imu(&self) -> Option<LivoxImu> {
        if self.header.data_type != DataType::Imu || self.data.len() < IMU_DATA_SIZE {
            return None;
        }
        let f = |i: usize| {
            let o = 4 * i;
            f32::from_le_bytes([
                self.data[o],
                self.data[o + 1],
                self.data[o + 2],
                self.data[o + 3],
            ]) as f64
        };
        Some(LivoxImu {
            timestamp_ns: self.header.timestamp_ns,
            gyro_radps: [f(0), f(1), f(2)],
            accel_mps2: [f(3), f(4), f(5)].map(|g| g * STANDARD_GRAVITY),
        })
    }
}
