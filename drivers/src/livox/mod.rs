//! Livox HAP (and other SDK2 LiDARs) over UDP.
//!
//! - [`packet`]: pure decoder of point-cloud (Cartesian high / low) and IMU packets, per-point
//!   time from `time_interval`;
//! - [`assembler`]: packets → time-window frames (lost packets from `udp_cnt`);
//! - [`control`]: the SDK2 control frame (CRC-16 header, CRC-32 data) and the commands that
//!   make a HAP stream (work mode normal, destinations, point type);
//! - [`client`]: sends them over UDP and waits for the CRC-checked ACKs, with retries;
//! - [`encode`]: point and IMU packets for the simulator and tests;
//! - [`live`]: the live source, [`HapSource`]: the handshake, then the points over UDP.
//!
//! The UDP and replay sources are the shared ones of `ouster::source` (`UdpLidarSource`,
//! `PcapLidarSource`) with a [`LivoxAssembler`].

pub mod assembler;
pub mod client;
pub mod control;
pub mod decode;
pub mod encode;
pub mod live;
pub mod packet;

pub use assembler::{LivoxAssembler, LivoxFrame};
pub use client::{ControlConfig, ControlFailure, ControlStats, HapControl};
pub use decode::decode_pcap;
pub use live::{HapConfig, HapSource};
