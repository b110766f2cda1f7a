//! The live drivers of `minenav run`: one thread per configured device, each pulling its
//! [`Source`], converting items to [`Measurement`]s at the driver's edge, and pushing them into
//! its queue. A device that fails (a serial adapter unplugged, an interface down) is reopened
//! every [`RETRY`] until it comes back (counted as `reconnects`); navigation goes on meanwhile.

use super::Wiring;
use super::estimator_thread::DriverLink;
use super::payload::kind;
use super::queue::Sender;
use crate::config::{Config, TargetSurvey};
use crate::sensors::{self, Measurement};
use anyhow::{Context, Result, bail};
use minenav_drivers::can::{CandumpSource, SocketCanSource, WheelDecoder};
use minenav_drivers::clock::{ClockConfig, ClockMap};
use minenav_drivers::gnss::NmeaDecoder;
use minenav_drivers::health::{Health, HealthSnapshot};
use minenav_drivers::kvh::KvhDecoder;
use minenav_drivers::livox::{HapConfig, HapSource, LivoxFrame};
use minenav_drivers::ouster::{FrameAssembler, LidarFrame, Point, SensorInfo, UdpLidarSource};
use minenav_drivers::serial::{LiveSerial, SerialConfig, StreamSource};
use minenav_drivers::source::{self as ds, Next, Source, Stamped};
use minenav_drivers::uwb::{DwmLocation, DwmPollConfig, DwmPoller, TagLineDecoder};
use nalgebra::Vector3;
use std::net::{IpAddr, SocketAddr};
use std::sync::Arc;
use std::time::Duration;

/// Wait between attempts to reopen a failed device.
pub const RETRY: Duration = Duration::from_millis(500);

/// A thread to start: its name and its body.
pub type Driver = (String, Box<dyn FnOnce() -> Result<()> + Send>);

/// The drivers of a config, their queues and the estimator's links to them.
pub struct LivePlan {
    pub imu: DriverLink,
    pub others: Vec<DriverLink>,
    pub drivers: Vec<Driver>,
}

fn serial(path: &str, baud: u32) -> SerialConfig {
    SerialConfig {
        path: path.to_string(),
        baud,
        read_timeout_ms: 50,
    }
}

/// The threads of a plan being built, and the links the estimator thread will read.
struct Threads<'a> {
    wiring: &'a Wiring,
    drivers: Vec<Driver>,
    others: Vec<DriverLink>,
}

impl Threads<'_> {
    /// A driver thread named `name` (its queue's name, its log prefix) that [`pump`]s `open`'s
    /// source through `convert` into a new queue; returns the estimator's link to that queue.
    fn spawn<S, F, C, M>(
        &mut self,
        name: &str,
        kind: u32,
        index: u32,
        paced: bool,
        open: F,
        convert: C,
    ) -> DriverLink
    where
        S: Source,
        F: FnMut() -> Result<S> + Send + 'static,
        C: FnMut(Stamped<S::Item>) -> M + Send + 'static,
        M: IntoIterator<Item = Measurement>,
    {
        let (tx, health, link) = self.wiring.link(name, kind, index);
        let label = name.to_string();
        self.drivers.push((
            name.replace('/', "-"),
            Box::new(move || pump(&label, open, convert, &tx, &health, paced)),
        ));
        link
    }

    /// A driver other than the IMU.
    fn add<S, F, C, M>(&mut self, name: &str, kind: u32, index: u32, open: F, convert: C)
    where
        S: Source,
        F: FnMut() -> Result<S> + Send + 'static,
        C: FnMut(Stamped<S::Item>) -> M + Send + 'static,
        M: IntoIterator<Item = Measurement>,
    {
        let link = self.spawn(name, kind, index, false, open, convert);
        self.others.push(link);
    }
}

/// Builds the drivers the config asks for. Fails, naming the key, if a device is
/// misconfigured; a device that is merely absent is waited for by its thread.
pub fn plan(cfg: &Config, wiring: &Wiring) -> Result<LivePlan> {
    let mut t = Threads {
        wiring,
        drivers: Vec::new(),
        others: Vec::new(),
    };

    let Some(device) = cfg.imu.device.clone() else {
        bail!(
            "`imu.device` is not set: `minenav run` needs the M-SINS serial port (or --replay LOG)"
        );
    };
    if cfg.imu.protocol != "kvh" {
        bail!("`imu.protocol` = {:?}: allowed: \"kvh\"", cfg.imu.protocol);
    }
    KvhDecoder::new(cfg.imu.kvh.clone()).context("`[imu.kvh]`")?;
    let (kvh, baud) = (cfg.imu.kvh.clone(), cfg.imu.baud);
    let imu = t.spawn(
        "imu",
        kind::IMU,
        0,
        false,
        move || {
            Ok(StreamSource::new(
                KvhDecoder::new(kvh.clone())?,
                LiveSerial::open(&serial(&device, baud))?,
            ))
        },
        imu_measurement,
    );

    if let Some(can) = cfg.wheel.can.clone() {
        let counters = can.counters().context("`[wheel.can]`")?;
        let decoder = move || WheelDecoder::new(counters.clone());
        if let Some(path) = cfg.wheel.candump.clone() {
            // A recording in place of the bus: paced by its own times.
            let link = t.spawn(
                "wheel",
                kind::WHEEL,
                0,
                true,
                move || {
                    CandumpSource::open(&path, decoder(), ClockMap::new(ClockConfig::default())?)
                },
                wheel_measurement,
            );
            t.others.push(link);
        } else {
            let Some(interface) = can.interface.clone() else {
                bail!("`[wheel.can]` needs `interface` (e.g. \"can0\") or `wheel.candump`");
            };
            t.add(
                "wheel",
                kind::WHEEL,
                0,
                move || {
                    SocketCanSource::open(
                        &interface,
                        Duration::from_millis(50),
                        decoder(),
                        ClockMap::new(ClockConfig::default())?,
                    )
                },
                wheel_measurement,
            );
        }
    }

    if let Some(device) = cfg.uwb.device.clone() {
        let baud = cfg.uwb.baud;
        match cfg.uwb.protocol.as_str() {
            "tag-line" => t.add(
                "uwb",
                kind::UWB,
                0,
                move || {
                    Ok(StreamSource::new(
                        TagLineDecoder::new(ClockConfig::default())?,
                        LiveSerial::open(&serial(&device, baud))?,
                    ))
                },
                beacon_measurement,
            ),
            "dwm1001" => {
                let poll = DwmPollConfig {
                    // Short reads: a request falls due while the thread waits for bytes.
                    serial: SerialConfig {
                        read_timeout_ms: 10,
                        ..serial(&device, baud)
                    },
                    rate_hz: cfg.uwb.rate_hz,
                    response_timeout_ms: cfg.uwb.response_timeout_ms,
                };
                t.add(
                    "uwb",
                    kind::UWB,
                    0,
                    move || DwmPoller::open(&poll, ClockConfig::default()),
                    dwm_beacons(cfg.targets.clone()),
                );
            }
            other => bail!(
                "`uwb.protocol` = {other:?}: allowed: {}",
                crate::config::UWB_PROTOCOLS.join(", ")
            ),
        }
    }

    if let Some(device) = cfg.gnss.device.clone() {
        NmeaDecoder::new(cfg.gnss.nmea.clone()).context("`[gnss.nmea]`")?;
        let (nmea, baud) = (cfg.gnss.nmea.clone(), cfg.gnss.baud);
        t.add(
            "gnss",
            kind::GNSS,
            0,
            move || {
                Ok(StreamSource::new(
                    NmeaDecoder::new(nmea.clone())?,
                    LiveSerial::open(&serial(&device, baud))?,
                ))
            },
            gnss_measurement,
        );
    }

    for (i, l) in cfg.lidars.iter().enumerate() {
        let Some(address) = l.address.clone() else {
            continue;
        };
        let key = format!("lidar[{i}]");
        let addr: SocketAddr = address
            .parse()
            .with_context(|| format!("`{key}.address` = {address:?}: expected IP:PORT"))?;
        let Some(sensor) = &l.sensor_address else {
            bail!(
                "`{key}.sensor_address` is required with `address` (packets from any other sender are dropped)"
            );
        };
        let sensor: IpAddr = sensor.parse().with_context(|| {
            format!("`{key}.sensor_address` = {sensor:?}: expected an IP address")
        })?;
        let (queue, name) = (format!("lidar/{}", l.name), l.name.clone());
        if l.model == "hap" {
            let (IpAddr::V4(sensor), true) = (sensor, addr.is_ipv4()) else {
                bail!("`{key}.address`, `{key}.sensor_address`: a Livox HAP speaks IPv4 only");
            };
            let hap = HapConfig {
                address: addr,
                sensor,
                command_port: l.command_port,
                period_ns: (1e9 / l.rate_hz) as u64,
                // The control client's defaults: 1.5 s per try, then `pump`'s retry.
                ack_timeout_ms: 500,
                attempts: 3,
            };
            t.add(
                &queue,
                kind::LIDAR,
                i as u32,
                move || HapSource::open(&hap),
                move |s| livox_measurement(&name, s),
            );
            continue;
        }
        let Some(meta) = &l.metadata else {
            bail!("`{key}.metadata` is required with `address` (the sensor's metadata JSON)");
        };
        let info = SensorInfo::from_file(meta)
            .with_context(|| format!("`{key}.metadata` = {}", meta.display()))?;
        t.add(
            &queue,
            kind::LIDAR,
            i as u32,
            move || {
                Ok(UdpLidarSource::bind(
                    addr,
                    FrameAssembler::new(&info, true),
                    ClockConfig::default(),
                    Duration::from_millis(100),
                )?
                .accept_only(sensor))
            },
            move |s| lidar_measurement(&name, s),
        );
    }
    Ok(LivePlan {
        imu,
        others: t.others,
        drivers: t.drivers,
    })
}

/// One driver's thread body: open, pull, convert, push; reopen on failure or when the device
/// closes; return on stop (or at the end of a recorded input). `paced`: the source is a
/// recording played in place of a device: hold each item until the host clock reaches its
/// time, and stop at its end.
pub fn pump<S, F, C, M>(
    name: &str,
    mut open: F,
    mut convert: C,
    tx: &Sender,
    health: &Arc<Health>,
    paced: bool,
) -> Result<()>
where
    S: Source,
    F: FnMut() -> Result<S>,
    C: FnMut(Stamped<S::Item>) -> M,
    M: IntoIterator<Item = Measurement>,
{
    let mut opened_before = false;
    let mut logged_failure = false;
    while !tx.stopping() {
        let mut src = match open() {
            Ok(s) => s,
            Err(e) => {
                if !logged_failure {
                    tracing::warn!("{name}: {e:#}; retrying every {RETRY:?}");
                    logged_failure = true;
                }
                std::thread::sleep(RETRY);
                continue;
            }
        };
        if opened_before {
            health.add_reconnects(1);
            tracing::info!("{name}: device back");
        }
        opened_before = true;
        logged_failure = false;
        // Every open makes new counters: from zero, so what the source counted while it
        // opened (a HAP's datagrams from before the handshake) is reported too.
        let mut seen = HealthSnapshot::default();
        loop {
            let next = src.next();
            let now = src.health().snapshot();
            health.add(&now.since(&seen));
            seen = now;
            match next {
                Ok(Next::Item(item)) => {
                    if paced && !wait_until(item.t_ns, tx) {
                        return Ok(());
                    }
                    for m in convert(item) {
                        if !tx.send(m) {
                            return Ok(());
                        }
                    }
                }
                Ok(Next::Idle) => {
                    if tx.stopping() {
                        return Ok(());
                    }
                }
                // A recording ends; a device that closes (a pty whose other end went, a USB
                // adapter pulled) is waited for.
                Ok(Next::End) if paced => return Ok(()),
                Ok(Next::End) => {
                    health.add_device_errors(1);
                    tracing::warn!("{name}: the device closed; reopening");
                    break;
                }
                Err(e) => {
                    health.add_device_errors(1);
                    tracing::warn!("{name}: {e:#}; reopening");
                    break;
                }
            }
        }
        std::thread::sleep(RETRY);
    }
    Ok(())
}

/// Sleeps until the host clock reads `t_ns`, in short steps so a stop is seen; false if the
/// runtime stops meanwhile.
fn wait_until(t_ns: i64, tx: &Sender) -> bool {
    const STEP_NS: i64 = 100_000_000;
    loop {
        if tx.stopping() {
            return false;
        }
        let left = t_ns - super::estimator_thread::wall_ns();
        if left <= 0 {
            return true;
        }
        std::thread::sleep(Duration::from_nanos(left.min(STEP_NS) as u64));
    }
}

/// The drivers' frame types → the estimator's measurements (the driver's edge).
pub fn imu_measurement(s: Stamped<ds::ImuReading>) -> Option<Measurement> {
    Some(Measurement::Imu(sensors::ImuSample {
        t: s.t_ns,
        gyro: Vector3::from(s.value.gyro_rad_s),
        accel: Vector3::from(s.value.accel_m_s2),
    }))
}

pub fn wheel_measurement(s: Stamped<ds::WheelCounts>) -> Option<Measurement> {
    Some(Measurement::Wheel(sensors::WheelTicks {
        t: s.t_ns,
        left: s.value.left,
        right: s.value.right,
    }))
}

pub fn beacon_measurement(s: Stamped<ds::BeaconReading>) -> Option<Measurement> {
    let b = s.value;
    Some(Measurement::Beacon(sensors::TargetBeacon {
        t: s.t_ns,
        id: b.id,
        latitude_deg: b.latitude_deg,
        longitude_deg: b.longitude_deg,
        height_m: b.height_m,
        rssi_dbm: b.rssi_dbm,
    }))
}

/// NMEA epoch → NavSatFix semantics: ellipsoidal height, NavSatStatus from the GGA quality,
/// a diagonal ENU covariance from GST's σ (or from HDOP × 5 m, "approximated").
pub fn gnss_measurement(s: Stamped<ds::GnssEpoch>) -> Option<Measurement> {
    let f = s.value;
    let (Some(lat), Some(lon)) = (f.latitude_deg, f.longitude_deg) else {
        return None;
    };
    let status = match (f.mode, f.quality) {
        (ds::FixMode::NoFix, _) | (_, Some(0)) => -1,
        (_, Some(4)) => 2,
        (_, Some(2)) => 1,
        _ => 0,
    };
    let altitude = f.altitude_msl_m.unwrap_or(0.0) + f.geoid_separation_m.unwrap_or(0.0);
    let mut cov = [0.0; 9];
    let cov_type = match (f.sigma_lat_m, f.sigma_lon_m, f.sigma_alt_m) {
        (Some(n), Some(e), Some(u)) => {
            cov[0] = e * e;
            cov[4] = n * n;
            cov[8] = u * u;
            2
        }
        _ => {
            let h = f.hdop.unwrap_or(10.0) * 5.0;
            cov[0] = h * h;
            cov[4] = h * h;
            cov[8] = 4.0 * h * h;
            1
        }
    };
    Some(Measurement::Gnss(sensors::GnssFix {
        t: s.t_ns,
        status,
        latitude_deg: lat,
        longitude_deg: lon,
        altitude_m: altitude,
        position_covariance: cov,
        position_covariance_type: cov_type,
    }))
}

/// DWM1001 replies → beacons: each anchor in the reply's range list whose address is a
/// `[[target]] id` is that target heard, at its surveyed position (the module knows its anchors
/// only in its own network's frame, and reports no signal strength: `rssi_dbm` is NaN). Other
/// anchors (the network's fixed ones) are not targets: logged once each, not handed on.
pub fn dwm_beacons(
    targets: Vec<TargetSurvey>,
) -> impl FnMut(Stamped<DwmLocation>) -> Vec<Measurement> {
    /// Anchors logged as unknown, at most (a bound on the log and on the list).
    const LOGGED: usize = 64;
    let mut unknown: Vec<u64> = Vec::new();
    move |s| {
        let mut out = Vec::new();
        for r in &s.value.ranges {
            match targets.iter().find(|t| u64::from(t.id) == r.address) {
                Some(t) => out.push(Measurement::Beacon(sensors::TargetBeacon {
                    t: s.t_ns,
                    id: t.id,
                    latitude_deg: t.latitude_deg,
                    longitude_deg: t.longitude_deg,
                    height_m: t.height_m,
                    rssi_dbm: f32::NAN,
                })),
                None if unknown.len() < LOGGED && !unknown.contains(&r.address) => {
                    unknown.push(r.address);
                    tracing::info!(
                        "uwb: anchor {:#06x} is no [[target]] id: its ranges are not used",
                        r.address
                    );
                }
                None => {}
            }
        }
        out
    }
}

fn lidar_point(p: &Point) -> sensors::LidarPoint {
    sensors::LidarPoint {
        x: p.x,
        y: p.y,
        z: p.z,
        intensity: p.intensity,
        t_offset_ns: p.t_ns,
        ring: p.ring,
    }
}

pub fn lidar_measurement(name: &str, s: Stamped<LidarFrame>) -> Option<Measurement> {
    let mut points = Vec::new();
    s.value.points(&mut points);
    Some(Measurement::Lidar(sensors::LidarScan {
        t: s.t_ns,
        sensor: name.to_string(),
        points: points.iter().map(lidar_point).collect(),
    }))
}

/// A HAP frame's returns; a zero point is "no return" (the SDK leaves them in).
pub fn livox_measurement(name: &str, s: Stamped<LivoxFrame>) -> Option<Measurement> {
    Some(Measurement::Lidar(sensors::LidarScan {
        t: s.t_ns,
        sensor: name.to_string(),
        points: s
            .value
            .points
            .iter()
            .filter(|p| p.x != 0.0 || p.y != 0.0 || p.z != 0.0)
            .map(lidar_point)
            .collect(),
    }))
}
