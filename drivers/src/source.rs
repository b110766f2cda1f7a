//! What every driver hands on: time-stamped readings, pulled one at a time from a source. One
//! trait, [`Source`], for every driver (serial M-SINS, CAN wheels, UWB, NMEA GNSS, and the
//! Ouster/Livox UDP and pcap sources, whose items are assembled frames), so a live device and
//! a recorded replay are interchangeable.
//!
//! The readings here are the drivers' own frame types, with what only the device says (KVH
//! temperature, status and sequence; GNSS quality fields). The estimator's measurement types
//! are [`crate::measurement`]; the daemon converts at the driver's edge (`src/runtime/live.rs`).
//!
//! A source is pulled by its own I/O thread. [`Next::Idle`] lets that thread look at its
//! shutdown flag when the device is quiet; [`Next::End`] says the stream is over (a replay file
//! ran out, a device closed). Errors are for the interface failing (port gone), never for bad
//! bytes: those are counted in [`Health`] and skipped.

use crate::clock::ClockMap;
use crate::health::{Health, HealthSnapshot};
use serde::Serialize;
use std::sync::Arc;

/// A measurement and its time on the host clock (i64 ns since the Unix epoch, docs/conventions.md).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Stamped<T> {
    pub t_ns: i64,
    pub value: T,
}

/// One pull from a source.
#[derive(Clone, Debug, PartialEq)]
pub enum Next<T> {
    Item(Stamped<T>),
    /// Nothing arrived within the read timeout; call again.
    Idle,
    /// The stream is over.
    End,
}

/// A stream of measurements of one kind, with its health counters.
pub trait Source {
    type Item;
    fn next(&mut self) -> anyhow::Result<Next<Self::Item>>;
    /// Counters shared with whoever reports health (clone the `Arc` to keep reading them).
    fn health(&self) -> &Arc<Health>;
}

/// One M-SINS sample in the IMU's own axes: what the gyros and accelerometers measure.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct ImuReading {
    /// ω_ib in rad/s (includes Earth rate and biases). In delta-angle mode: Δθ / period.
    pub gyro_rad_s: [f64; 3],
    /// Specific force in m/s². In delta-velocity mode: Δv / period.
    pub accel_m_s2: [f64; 3],
    /// Sensor temperature, °C.
    pub temperature_c: f32,
    /// Validity bits as the sensor sends them (KVH: bits 0–2 gyro x y z, 4–6 accel x y z).
    pub status: u8,
    /// The sensor's message counter.
    pub sequence: u8,
}

/// Cumulative encoder pulses of the left and right wheel (counter wraps already unwrapped).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub struct WheelCounts {
    pub left: i64,
    pub right: i64,
}

/// What a target's UWB tag broadcasts (docs/formats.md `/uwb/beacon`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct BeaconReading {
    pub id: u32,
    pub latitude_deg: f64,
    pub longitude_deg: f64,
    /// Height above the WGS-84 ellipsoid, m.
    pub height_m: f64,
    pub rssi_dbm: f32,
}

/// The names these readings had before the measurement types moved to [`crate::measurement`]:
/// `can/` and `uwb/` (the devices branch) still use them. Rename the uses and drop these.
#[doc(hidden)]
pub type WheelTicks = WheelCounts;
#[doc(hidden)]
pub type TargetBeacon = BeaconReading;

/// NMEA/gpsd fix mode.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum FixMode {
    NoFix = 1,
    Fix2d = 2,
    Fix3d = 3,
}

/// One GNSS epoch: what the receiver said about one instant (GGA + RMC + GST merged).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct GnssEpoch {
    /// UTC of the fix, ns since the Unix epoch, when the receiver gave a date and a time.
    pub utc_ns: Option<i64>,
    pub mode: FixMode,
    pub latitude_deg: Option<f64>,
    pub longitude_deg: Option<f64>,
    /// Altitude above mean sea level (GGA), m.
    pub altitude_msl_m: Option<f64>,
    /// Geoid separation (GGA): height above the ellipsoid = altitude_msl_m + this.
    pub geoid_separation_m: Option<f64>,
    /// GGA quality indicator (0 invalid, 1 GPS, 2 DGPS, 4 RTK fixed, 5 RTK float, …).
    pub quality: Option<u8>,
    pub satellites: Option<u32>,
    pub hdop: Option<f64>,
    /// 1-σ errors from GST (latitude, longitude, altitude), m.
    pub sigma_lat_m: Option<f64>,
    pub sigma_lon_m: Option<f64>,
    pub sigma_alt_m: Option<f64>,
}

/// The M-SINS.
pub trait ImuSource: Source<Item = ImuReading> {}
impl<S: Source<Item = ImuReading>> ImuSource for S {}

/// The wheel encoders.
pub trait WheelSource: Source<Item = WheelCounts> {}
impl<S: Source<Item = WheelCounts>> WheelSource for S {}

/// The UWB receiver that hears the targets' tags.
pub trait BeaconSource: Source<Item = BeaconReading> {}
impl<S: Source<Item = BeaconReading>> BeaconSource for S {}

/// The GNSS receiver (surface only).
pub trait GnssSource: Source<Item = GnssEpoch> {}
impl<S: Source<Item = GnssEpoch>> GnssSource for S {}

/// Packets → frames for one LiDAR protocol (pure; no I/O): Ouster's and Livox's assemblers,
/// fed by the generic UDP and pcap frame sources (`ouster::source`).
pub trait PacketAssembler {
    type Frame;
    /// Feeds one UDP payload that arrived at `host_rx_ns`.
    fn push(&mut self, payload: &[u8], host_rx_ns: i64);
    fn next_frame(&mut self) -> Option<Self::Frame>;
    /// Hands on the frame in progress (end of input, or silence on a live link).
    fn flush(&mut self);
    fn has_partial(&self) -> bool;
    /// Health counts since the last call.
    fn take_tally(&mut self) -> HealthSnapshot;
    /// Sets the frame's host-clock time from its sensor time; returns whether it was late.
    fn stamp(&self, frame: &mut Self::Frame, clock: &mut ClockMap) -> bool;
    /// Takes a consumed frame's buffers back (optional).
    fn recycle(&mut self, _frame: Self::Frame) {}
}
