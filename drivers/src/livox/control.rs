//! Livox SDK2 control commands: the frame the host and the LiDAR exchange on the command port,
//! and the few commands that make a HAP stream. From the "Livox SDK Communication Protocol
//! HAP" (§ frame format, § 0x0100 parameter configuration, key-value list) and Livox-SDK2
//! `sdk_protocol.cpp` (which CRCs cover what):
//! ```text
//!  0 u8  sof 0xAA        1 u8 version 0         2 u16 length (whole frame)   4 u32 seq_num
//!  8 u16 cmd_id         10 u8 cmd_type (0 request, 1 ack)   11 u8 sender_type (0 host, 1 LiDAR)
//! 12 6 bytes reserved   18 u16 crc16_h: CRC-16/CCITT-FALSE of bytes 0..18
//! 20 u32 crc32_d: CRC-32 of the data (0 when there is none)   24 data
//! ```
//! Parameter configuration (cmd 0x0100) data: `u16 key_num, u16 reserved, key_num × {u16 key,
//! u16 length, value}`; its ack: `u8 ret_code, u16 error_key`.

use super::packet::CRC32;
use crc::{CRC_16_IBM_3740, Crc};
use std::net::Ipv4Addr;
use thiserror::Error;

/// FastCRC16 `ccitt`: poly 0x1021, init 0xFFFF, not reflected (catalogued as CRC-16/IBM-3740,
/// a.k.a. CCITT-FALSE).
static CRC16: Crc<u16> = Crc::<u16>::new(&CRC_16_IBM_3740);

pub const SOF: u8 = 0xAA;
pub const FRAME_HEADER_SIZE: usize = 24;
/// Default UDP ports of a HAP (livox_ros_driver2 `HAP_config.json`).
pub const HAP_CMD_PORT: u16 = 56000;
pub const HAP_POINT_PORT: u16 = 57000;
pub const HAP_IMU_PORT: u16 = 58000;

pub const CMD_DISCOVERY: u16 = 0x0000;
pub const CMD_PARAM_CONFIG: u16 = 0x0100;
pub const CMD_PARAM_QUERY: u16 = 0x0101;

pub const KEY_PCL_DATA_TYPE: u16 = 0x0000;
pub const KEY_POINT_SEND_EN: u16 = 0x0003;
pub const KEY_POINT_HOST_IP: u16 = 0x0006;
pub const KEY_IMU_HOST_IP: u16 = 0x0007;
pub const KEY_WORK_MODE: u16 = 0x001A;
pub const KEY_IMU_DATA_EN: u16 = 0x001C;

/// Target work modes (key 0x001A).
pub const WORK_MODE_NORMAL: u8 = 0x01;
pub const WORK_MODE_WAKE_UP: u8 = 0x02;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CmdType {
    Request,
    Ack,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Sender {
    Host,
    Lidar,
}

#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ControlFrame {
    pub seq_num: u32,
    pub cmd_id: u16,
    pub cmd_type: CmdType,
    pub sender: Sender,
    pub data: Vec<u8>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Error)]
pub enum ControlError {
    #[error("frame of {0} bytes is shorter than the 24-byte header")]
    TooShort(usize),
    #[error("start byte {0:#04x} is not 0xAA")]
    Sof(u8),
    #[error("version {0} is not 0")]
    Version(u8),
    #[error("header length {header} ≠ frame size {actual}")]
    Length { header: usize, actual: usize },
    #[error("header CRC-16 {found:#06x} ≠ computed {computed:#06x}")]
    HeaderCrc { found: u16, computed: u16 },
    #[error("data CRC-32 {found:#010x} ≠ computed {computed:#010x}")]
    DataCrc { found: u32, computed: u32 },
    #[error("cmd_type {0} / sender_type {1} out of range")]
    Kind(u8, u8),
    #[error("data too short for the command")]
    Data,
}

impl ControlFrame {
    pub fn encode(&self) -> Vec<u8> {
        let len = FRAME_HEADER_SIZE + self.data.len();
        let mut b = Vec::with_capacity(len);
        b.push(SOF);
        b.push(0);
        b.extend_from_slice(&(len as u16).to_le_bytes());
        b.extend_from_slice(&self.seq_num.to_le_bytes());
        b.extend_from_slice(&self.cmd_id.to_le_bytes());
        b.push(match self.cmd_type {
            CmdType::Request => 0,
            CmdType::Ack => 1,
        });
        b.push(match self.sender {
            Sender::Host => 0,
            Sender::Lidar => 1,
        });
        b.extend_from_slice(&[0; 6]);
        let crc16 = CRC16.checksum(&b[..18]);
        b.extend_from_slice(&crc16.to_le_bytes());
        let crc32 = if self.data.is_empty() {
            0
        } else {
            CRC32.checksum(&self.data)
        };
        b.extend_from_slice(&crc32.to_le_bytes());
        b.extend_from_slice(&self.data);
        b
    }

    pub fn decode(b: &[u8]) -> Result<Self, ControlError> {
        if b.len() < FRAME_HEADER_SIZE {
            return Err(ControlError::TooShort(b.len()));
        }
        if b[0] != SOF {
            return Err(ControlError::Sof(b[0]));
        }
        if b[1] != 0 {
            return Err(ControlError::Version(b[1]));
        }
        let len = u16::from_le_bytes([b[2], b[3]]) as usize;
        if len != b.len() {
            return Err(ControlError::Length {
                header: len,
                actual: b.len(),
            });
        }
        let found16 = u16::from_le_bytes([b[18], b[19]]);
        let computed16 = CRC16.checksum(&b[..18]);
        if found16 != computed16 {
            return Err(ControlError::HeaderCrc {
                found: found16,
                computed: computed16,
            });
        }
        let data = &b[FRAME_HEADER_SIZE..];
        let found32 = u32::from_le_bytes([b[20], b[21], b[22], b[23]]);
        let computed32 = if data.is_empty() {
            0
        } else {
            CRC32.checksum(data)
        };
        if found32 != computed32 {
            return Err(ControlError::DataCrc {
                found: found32,
                computed: computed32,
            });
        }
        let cmd_type = match b[10] {
            0 => CmdType::Request,
            1 => CmdType::Ack,
            _ => return Err(ControlError::Kind(b[10], b[11])),
        };
        let sender = match b[11] {
            0 => Sender::Host,
            1 => Sender::Lidar,
            _ => return Err(ControlError::Kind(b[10], b[11])),
        };
        Ok(Self {
            seq_num: u32::from_le_bytes([b[4], b[5], b[6], b[7]]),
            cmd_id: u16::from_le_bytes([b[8], b[9]]),
            cmd_type,
            sender,
            data: data.to_vec(),
        })
    }
}

/// A parameter-configuration request (cmd 0x0100) setting the given keys.
pub fn param_config(seq_num: u32, kvs: &[(u16, &[u8])]) -> ControlFrame {
    let mut data = Vec::new();
    data.extend_from_slice(&(kvs.len() as u16).to_le_bytes());
    data.extend_from_slice(&[0, 0]);
    for (key, value) in kvs {
        data.extend_from_slice(&key.to_le_bytes());
        data.extend_from_slice(&(value.len() as u16).to_le_bytes());
        data.extend_from_slice(value);
    }
    ControlFrame {
        seq_num,
        cmd_id: CMD_PARAM_CONFIG,
        cmd_type: CmdType::Request,
        sender: Sender::Host,
        data,
    }
}

/// The request that puts the LiDAR in sampling mode (work mode normal).
pub fn set_work_mode(seq_num: u32, mode: u8) -> ControlFrame {
    param_config(seq_num, &[(KEY_WORK_MODE, &[mode])])
}

/// Where to send points (host IP, host port, LiDAR port), which point type, IMU samples on
/// (to `host_imu_port`) or off (`None`: the vehicle's own M-SINS is the IMU), and sampling
/// mode: everything a fresh HAP needs to stream to this host.
pub fn configure_streaming(
    seq_num: u32,
    host: Ipv4Addr,
    host_point_port: u16,
    host_imu_port: Option<u16>,
    high_resolution: bool,
) -> ControlFrame {
    let ip_cfg = |host_port: u16, lidar_port: u16| {
        let mut v = host.octets().to_vec();
        v.extend_from_slice(&host_port.to_le_bytes());
        v.extend_from_slice(&lidar_port.to_le_bytes());
        v
    };
    let point = ip_cfg(host_point_port, HAP_POINT_PORT);
    let pcl_type = [if high_resolution { 1u8 } else { 2 }];
    match host_imu_port {
        Some(port) => {
            let imu = ip_cfg(port, HAP_IMU_PORT);
            param_config(
                seq_num,
                &[
                    (KEY_POINT_HOST_IP, &point),
                    (KEY_IMU_HOST_IP, &imu),
                    (KEY_PCL_DATA_TYPE, &pcl_type),
                    (KEY_IMU_DATA_EN, &[1]),
                    (KEY_WORK_MODE, &[WORK_MODE_NORMAL]),
                ],
            )
        }
        // Said explicitly: a HAP keeps what an earlier host configured.
        None => param_config(
            seq_num,
            &[
                (KEY_POINT_HOST_IP, &point),
                (KEY_PCL_DATA_TYPE, &pcl_type),
                (KEY_IMU_DATA_EN, &[0]),
                (KEY_WORK_MODE, &[WORK_MODE_NORMAL]),
            ],
        ),
    }
}

/// The LiDAR's answer to a parameter configuration: `ret_code` 0 is success; otherwise
/// `error_key` names the key it refused.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ParamAck {
    pub ret_code: u8,
    pub error_key: u16,
}

pub fn parse_param_ack(frame: &ControlFrame) -> Result<ParamAck, ControlError> {
    if frame.cmd_id != CMD_PARAM_CONFIG || frame.cmd_type != CmdType::Ack || frame.data.len() < 3 {
        return Err(ControlError::Data);
    }
    Ok(ParamAck {
        ret_code: frame.data[0],
        error_key: u16::from_le_bytes([frame.data[1], frame.data[2]]),
    })
}
