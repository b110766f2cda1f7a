//! Ouster OS-series LiDAR over UDP.
//!
//! - [`metadata`]: sensor metadata JSON (fw 1.x, 2.x and 3.x layouts) → [`SensorInfo`];
//! - [`profile`], [`packet`]: the byte layout and the pure packet decoder (CRC-64 checked);
//! - [`assembler`]: packets → [`LidarFrame`]s by frame id (lost packets counted);
//! - [`xyz`]: the SDK's XYZ formula as a per-pixel table;
//! - [`encode`]: frames → packets (simulator, tests);
//! - [`imu`]: the IMU packet;
//! - [`pcap`], [`source`]: capture replay and the live UDP loop behind one [`LidarSource`] trait.

pub mod assembler;
pub mod decode;
pub mod encode;
pub mod frame;
pub mod imu;
pub mod metadata;
pub mod packet;
pub mod pcap;
pub mod ply;
pub mod profile;
pub mod source;
pub mod xyz;

pub use crate::source::PacketAssembler;
pub use assembler::{AssemblyStats, FrameAssembler};
pub use decode::decode_pcap;
pub use encode::{Footer, PacketEncoder};
pub use frame::{LidarFrame, Point, Returns};
pub use metadata::SensorInfo;
pub use profile::{LidarProfile, PacketFormat};
pub use source::{LidarSource, PcapLidarSource, UdpLidarSource};
pub use xyz::XyzLut;
