//! [`LogWriter`]: measurements → an MCAP file with ROS 2 CDR messages (docs/formats.md "Sensor log").
//!
//! Messages go through the `mcap` crate's chunked writer (zstd, ~1 MiB chunks, with message
//! and chunk indexes and statistics in the summary), so memory stays bounded by one chunk plus
//! one serialised message however long the log is. The daemon's recorder writes unchunked
//! instead ([`LogWriter::recording`]): each message goes to the file as a record of its own, so
//! a file cut by a power loss reads up to its last complete message (a cut chunk loses the
//! whole chunk). One serialisation buffer is reused for
//! every message: a 131k-point PointCloud2 costs no allocation once the buffer has grown.

use std::borrow::Cow;
use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::{BufWriter, Seek, Write};
use std::path::Path;

use anyhow::{Context, Result, bail};

use super::cdr::CdrWriter;
use super::schema::{self, MsgDef};
use super::{frame, msgs, pointcloud, topic};
use crate::sensors::{LidarScan, Measurement, TimeNs};

/// QoS that `ros2 bag play` re-offers: reliable, volatile, as rosbag2 records a default
/// publisher. rosbag2's mcap plugin reads it from the channel metadata key below.
/// Channel metadata key of a daemon recording: `consumed` = the messages are in the order the
/// estimator handled them (the replay feeds them in file order, without re-sorting).
pub const ORDER_KEY: &str = "minenav_order";
pub const ORDER_CONSUMED: &str = "consumed";

const OFFERED_QOS_PROFILES: &str = "- history: 3\n  depth: 0\n  reliability: 1\n  durability: 2\n  deadline:\n    sec: 9223372036\n    nsec: 854775807\n  lifespan:\n    sec: 9223372036\n    nsec: 854775807\n  liveliness: 1\n  liveliness_lease_duration:\n    sec: 9223372036\n    nsec: 854775807\n  avoid_ros_namespace_conventions: false\n";

#[derive(Clone, Copy)]
struct ChannelSlot {
    id: u16,
    sequence: u32,
}

pub struct LogWriter<W: Write + Seek = BufWriter<File>> {
    mcap: mcap::Writer<W>,
    /// Reused serialisation buffer.
    buf: Vec<u8>,
    /// Channels by topic, created on first use.
    channels: HashMap<String, ChannelSlot>,
    qos: BTreeMap<String, String>,
}

impl LogWriter<BufWriter<File>> {
    /// Creates (or truncates) the file at `path`.
    pub fn create(path: &Path) -> Result<Self> {
        let file = File::create(path)
            .with_context(|| format!("cannot create sensor log {}", path.display()))?;
        Self::new(BufWriter::with_capacity(1 << 20, file))
            .with_context(|| format!("cannot start sensor log {}", path.display()))
    }
}

impl<S: Write> LogWriter<mcap::write::NoSeek<S>> {
    /// A daemon recording into `sink`: unchunked and uncompressed (each message a record of
    /// its own, written as it comes: a cut file reads up to its last complete message), never
    /// seeking back, its channels marked [`ORDER_CONSUMED`]. The summary still has the
    /// statistics; there is no chunk index, so it is read in file order.
    pub fn recording(sink: S) -> Result<Self> {
        let options = mcap::WriteOptions::new()
            .use_chunks(false)
            .disable_seeking(true)
            .compression(None);
        Self::with_options(mcap::write::NoSeek::new(sink), options, true)
    }
}

impl<W: Write + Seek> LogWriter<W> {
    pub fn new(sink: W) -> Result<Self> {
        let options = mcap::WriteOptions::new().compression(Some(mcap::Compression::Zstd));
        Self::with_options(sink, options, false)
    }

    fn with_options(sink: W, options: mcap::WriteOptions, consumed: bool) -> Result<Self> {
        let mcap = options
            .profile("ros2")
            .library(concat!("minenav ", env!("CARGO_PKG_VERSION")))
            .create(sink)
            .context("cannot write the MCAP header")?;
        let mut qos = BTreeMap::from([(
            "offered_qos_profiles".to_string(),
            OFFERED_QOS_PROFILES.to_string(),
        )]);
        if consumed {
            qos.insert(ORDER_KEY.to_string(), ORDER_CONSUMED.to_string());
        }
        Ok(Self {
            mcap,
            buf: Vec::new(),
            channels: HashMap::new(),
            qos,
        })
    }

    /// Writes `m` with log_time = the time a recorder would have received it: its measurement
    /// time, or for a LiDAR scan the time of its last point (a sweep is complete only then).
    pub fn write(&mut self, m: &Measurement) -> Result<()> {
        self.write_impl(m, None)
    }

    /// Writes `m` with an explicit receive time (a recorder stamps what it saw).
    pub fn write_received(&mut self, m: &Measurement, log_time: TimeNs) -> Result<()> {
        self.write_impl(m, Some(log_time))
    }

    /// Like `write(&Measurement::Lidar(scan))`, without moving the scan, so a caller can reuse
    /// its point buffer.
    pub fn write_scan(&mut self, scan: &LidarScan) -> Result<()> {
        let (topic, def, received) = encode_scan(&mut self.buf, scan)
            .with_context(|| format!("cannot encode the LiDAR message at t = {} ns", scan.t))?;
        self.emit(&topic, def, scan.t, received)
    }

    fn write_impl(&mut self, m: &Measurement, log_time: Option<TimeNs>) -> Result<()> {
        let t = m.time();
        let (topic, def, received) = encode(&mut self.buf, m)
            .with_context(|| format!("cannot encode the {} message at t = {t} ns", kind_name(m)))?;
        self.emit(&topic, def, t, log_time.unwrap_or(received))
    }

    /// Sends the message in `self.buf` on `topic`.
    fn emit(
        &mut self,
        topic: &str,
        def: &MsgDef,
        publish_time: TimeNs,
        log_time: TimeNs,
    ) -> Result<()> {
        let to_u64 = |t: TimeNs, what: &str| {
            u64::try_from(t).with_context(|| {
                format!("{what} {t} ns on {topic} is before 1970, which MCAP cannot store")
            })
        };
        let publish_time = to_u64(publish_time, "measurement time")?;
        let log_time = to_u64(log_time, "receive time")?;
        let slot = match self.channels.get_mut(topic) {
            Some(slot) => slot,
            None => {
                let schema_id = self
                    .mcap
                    .add_schema(def.name, "ros2msg", schema::full_definition(def).as_bytes())
                    .with_context(|| format!("cannot write the schema of {}", def.name))?;
                let id = self
                    .mcap
                    .add_channel(schema_id, topic, "cdr", &self.qos)
                    .with_context(|| format!("cannot write the channel {topic}"))?;
                self.channels
                    .entry(topic.to_string())
                    .or_insert(ChannelSlot { id, sequence: 0 })
            }
        };
        let header = mcap::records::MessageHeader {
            channel_id: slot.id,
            sequence: slot.sequence,
            log_time,
            publish_time,
        };
        slot.sequence = slot.sequence.wrapping_add(1);
        self.mcap
            .write_to_known_channel(&header, &self.buf)
            .with_context(|| format!("cannot write a message on {topic} at {publish_time} ns"))
    }

    /// Hands everything written so far to the sink and flushes it (the recorder's sink then
    /// syncs to the device). A chunked log closes its current chunk.
    pub fn flush(&mut self) -> Result<()> {
        self.mcap.flush().context("cannot flush the sensor log")
    }

    /// Writes the summary (indexes, statistics) and footer and returns the sink, flushed.
    /// A writer dropped without `finish()` still writes them (the `mcap` crate's Drop), but
    /// silently: call `finish()` to see errors.
    pub fn finish(mut self) -> Result<W> {
        self.mcap
            .finish()
            .context("cannot write the MCAP summary and footer")?;
        let mut sink = self.mcap.into_inner();
        sink.flush().context("cannot flush the sensor log")?;
        Ok(sink)
    }
}

/// Serialises `m` into `buf`; returns its topic, its type and its natural receive time.
fn encode(
    buf: &mut Vec<u8>,
    m: &Measurement,
) -> Result<(Cow<'static, str>, &'static MsgDef, TimeNs)> {
    let w = &mut CdrWriter::new(buf);
    let t = m.time();
    Ok(match m {
        Measurement::Imu(s) => {
            msgs::write_imu(w, s, frame::IMU)?;
            (topic::IMU.into(), &schema::IMU, t)
        }
        Measurement::Wheel(s) => {
            msgs::write_wheel(w, s, frame::WHEEL)?;
            (topic::WHEEL.into(), &schema::WHEEL_TICKS, t)
        }
        Measurement::Beacon(s) => {
            msgs::write_beacon(w, s, frame::UWB)?;
            (topic::BEACON.into(), &schema::TARGET_BEACON, t)
        }
        Measurement::Gnss(s) => {
            msgs::write_gnss(w, s, frame::GNSS)?;
            (topic::GNSS.into(), &schema::NAV_SAT_FIX, t)
        }
        Measurement::Truth(s) => {
            msgs::write_truth(w, s, frame::TRUTH)?;
            (topic::TRUTH.into(), &schema::POSE_STAMPED, t)
        }
        Measurement::Lidar(scan) => return encode_scan(buf, scan),
    })
}

fn encode_scan(
    buf: &mut Vec<u8>,
    scan: &LidarScan,
) -> Result<(Cow<'static, str>, &'static MsgDef, TimeNs)> {
    if scan.sensor.is_empty() || scan.sensor.contains(['/', ' ']) {
        bail!(
            "LiDAR name {:?} cannot form the topic /lidar/<name>/points",
            scan.sensor
        );
    }
    let end = pointcloud::write_point_cloud(&mut CdrWriter::new(buf), scan)?;
    Ok((
        topic::lidar(&scan.sensor).into(),
        &schema::POINT_CLOUD2,
        end,
    ))
}

fn kind_name(m: &Measurement) -> &'static str {
    match m {
        Measurement::Imu(_) => "IMU",
        Measurement::Wheel(_) => "wheel",
        Measurement::Lidar(_) => "LiDAR",
        Measurement::Beacon(_) => "UWB beacon",
        Measurement::Gnss(_) => "GNSS",
        Measurement::Truth(_) => "truth pose",
    }
}
