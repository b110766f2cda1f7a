//! A vehicle on one machine for `minenav run` (the end-to-end test and the latency bench): the
//! M-SINS and the UWB receiver behind pseudo-terminals (their device paths are symlinks, so a
//! port can disappear and come back), the wheels as a candump file, a LiDAR on 127.0.0.1.
#![allow(dead_code)]

use minenav::log::LogReader;
use minenav::sensors::Measurement;
use minenav_drivers::kvh::{KvhConfig, KvhEncoder};
use minenav_drivers::serial::PtyPair;
use minenav_drivers::source::{BeaconReading, ImuReading};
use std::io::Write;
use std::path::{Path, PathBuf};

pub const BIN: &str = env!("CARGO_BIN_EXE_minenav");

/// Simulates short-corridor cut down to a 3 s static start and 30 m (≈ 16 s), without LiDAR,
/// into `dir/sim`; returns that directory (`sensors.mcap`, `truth.tum`, `config.toml`).
pub fn short_drive_log(dir: &Path) -> PathBuf {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let scenario = dir.join("scenario.toml");
    std::fs::write(
        &scenario,
        std::fs::read_to_string(root.join("scenarios/short-corridor.toml"))
            .unwrap()
            .replace("static_start_s = 10.0", "static_start_s = 3.0")
            .replace("[40.0, 0.0, 0.0], [40.0, 21.5, 0.0]", "[30.0, 0.0, 0.0]"),
    )
    .unwrap();
    let sim = dir.join("sim");
    assert!(
        std::process::Command::new(BIN)
            .args(["sim", scenario.to_str().unwrap(), "--no-lidar", "-q", "-o"])
            .arg(&sim)
            .status()
            .unwrap()
            .success()
    );
    sim
}

/// `[imu.kvh]` of the rig: format A at 100 Hz, rates and accelerations.
pub const KVH_TOML: &str = "[imu.kvh]\nformat = \"a\"\nrate_hz = 100.0\nrotation = \"rate\"\n";

pub fn kvh_config() -> KvhConfig {
    toml::from_str::<toml::Table>(KVH_TOML).unwrap()["imu"]["kvh"]
        .clone()
        .try_into()
        .unwrap()
}

/// A serial device: a pty whose slave path is reached through a symlink the config names.
pub struct SerialDevice {
    pub link: PathBuf,
    pty: Option<PtyPair>,
}

impl SerialDevice {
    pub fn new(link: PathBuf) -> Self {
        let mut d = Self { link, pty: None };
        d.plug();
        d
    }
    /// A new port appears under the same name.
    pub fn plug(&mut self) {
        let pty = PtyPair::open().expect("openpty");
        let _ = std::fs::remove_file(&self.link);
        std::os::unix::fs::symlink(&pty.slave_path, &self.link).expect("symlink");
        self.pty = Some(pty);
    }
    /// The port goes away (an adapter unplugged): its reader gets an error, the path is gone.
    pub fn unplug(&mut self) {
        self.pty = None;
        let _ = std::fs::remove_file(&self.link);
    }
    pub fn write(&mut self, bytes: &[u8]) {
        if let Some(p) = &mut self.pty {
            // A port nobody reads fills up; the test does not care about those bytes.
            let _ = p.master.write_all(bytes);
        }
    }
    /// What the daemon wrote to the device within `timeout` (0 bytes: nothing, or unplugged).
    pub fn read_timeout(&mut self, buf: &mut [u8], timeout: std::time::Duration) -> usize {
        use std::io::Read;
        use std::os::fd::AsRawFd;
        let Some(p) = &mut self.pty else {
            std::thread::sleep(timeout);
            return 0;
        };
        let mut fds = libc::pollfd {
            fd: p.master.as_raw_fd(),
            events: libc::POLLIN,
            revents: 0,
        };
        // SAFETY: one valid pollfd, for the duration of the call.
        let ready = unsafe { libc::poll(&mut fds, 1, timeout.as_millis() as libc::c_int) };
        if ready <= 0 || fds.revents & libc::POLLIN == 0 {
            if fds.revents & libc::POLLHUP != 0 {
                // Nobody has the port open (the daemon is between sessions).
                std::thread::sleep(timeout);
            }
            return 0;
        }
        p.master.read(buf).unwrap_or(0)
    }
}

/// `[origin]` and a silent M-SINS on `imu` (`minenav run` needs one), services under `prefix`:
/// a live config for tests of one other device, which `extra` configures.
pub fn device_config(imu: &Path, prefix: &str, extra: &str) -> String {
    format!(
        "[origin]\nlatitude_deg = 39.0\nlongitude_deg = 110.0\nheight_m = 1200.0\n\
         [imu]\ndevice = \"{}\"\n{KVH_TOML}[daemon]\nservice_prefix = \"{prefix}\"\n{extra}",
        imu.display()
    )
}

/// `minenav run --config CFG`, its stderr kept.
pub struct Daemon(Option<std::process::Child>);

impl Daemon {
    pub fn start(cfg: &Path) -> Self {
        let check = std::process::Command::new(BIN)
            .arg("check-config")
            .arg(cfg)
            .output()
            .expect("check-config runs");
        assert!(
            check.status.success(),
            "{}",
            String::from_utf8_lossy(&check.stderr)
        );
        let child = std::process::Command::new(BIN)
            .arg("run")
            .arg("--config")
            .arg(cfg)
            .stderr(std::process::Stdio::piped())
            .spawn()
            .expect("daemon starts");
        Self(Some(child))
    }
    /// SIGTERM; what it said. Panics unless it stopped cleanly.
    pub fn stop(mut self) -> String {
        let child = self.0.take().expect("running");
        let _ = std::process::Command::new("kill")
            .arg(child.id().to_string())
            .status();
        let out = child.wait_with_output().expect("daemon ends");
        let err = String::from_utf8_lossy(&out.stderr).into_owned();
        assert!(out.status.success(), "daemon: {err}");
        err
    }
}

impl Drop for Daemon {
    /// A test that fails half-way does not leave a daemon behind.
    fn drop(&mut self) {
        if let Some(mut c) = self.0.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// The newest health report of the daemon on `prefix` after listening for `listen`.
pub fn latest_health(
    prefix: &str,
    listen: std::time::Duration,
) -> minenav::runtime::payload::HealthPayload {
    use std::time::{Duration, Instant};
    let node = iceoryx2::prelude::NodeBuilder::new()
        .create::<iceoryx2::prelude::ipc::Service>()
        .expect("node");
    let deadline = Instant::now() + Duration::from_secs(20);
    let sub = loop {
        match minenav::runtime::publisher::open_health_subscriber(&node, prefix) {
            Ok(s) => break s,
            Err(e) => {
                assert!(Instant::now() < deadline, "no health service: {e:#}");
                std::thread::sleep(Duration::from_millis(20));
            }
        }
    };
    let end = Instant::now() + listen;
    let mut last = None;
    while Instant::now() < end || last.is_none() {
        assert!(Instant::now() < deadline + listen, "no health report");
        while let Some(h) = sub.receive().expect("receive") {
            last = Some(*h);
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    last.expect("a report")
}

/// The health of the first driver of `kind` in a report.
pub fn driver_health(
    h: &minenav::runtime::payload::HealthPayload,
    kind: u32,
) -> minenav::runtime::payload::DriverHealth {
    h.drivers[..h.driver_count as usize]
        .iter()
        .find(|d| d.kind == kind)
        .copied()
        .unwrap_or_else(|| panic!("no driver of kind {kind} reported"))
}

/// The measurements of a simulated log, by kind.
#[derive(Default)]
pub struct Recorded {
    pub imu: Vec<minenav::sensors::ImuSample>,
    pub wheel: Vec<minenav::sensors::WheelTicks>,
    pub beacons: Vec<minenav::sensors::TargetBeacon>,
}

pub fn read_log(path: &Path) -> Recorded {
    let reader = LogReader::open(path).expect("log");
    let mut r = Recorded::default();
    for m in reader.messages().expect("messages") {
        match m.expect("message").measurement {
            Measurement::Imu(s) => r.imu.push(s),
            Measurement::Wheel(w) => r.wheel.push(w),
            Measurement::Beacon(b) => r.beacons.push(b),
            _ => {}
        }
    }
    r
}

/// KVH bytes of one sample.
pub fn kvh_bytes(enc: &mut KvhEncoder, s: &minenav::sensors::ImuSample) -> Vec<u8> {
    let mut buf = [0u8; minenav_drivers::kvh::frame::MAX_LEN];
    let n = enc.encode(
        &ImuReading {
            gyro_rad_s: s.gyro.into(),
            accel_m_s2: s.accel.into(),
            temperature_c: 30.0,
            status: 0x77,
            sequence: 0,
        },
        &mut buf,
    );
    buf[..n].to_vec()
}

pub fn tag_line(b: &minenav::sensors::TargetBeacon) -> Vec<u8> {
    let mut s = String::new();
    minenav_drivers::uwb::tag_line::encode(
        &BeaconReading {
            id: b.id,
            latitude_deg: b.latitude_deg,
            longitude_deg: b.longitude_deg,
            height_m: b.height_m,
            rssi_dbm: b.rssi_dbm,
        },
        &mut s,
    );
    s.into_bytes()
}

/// The wheel ticks as a candump log, shifted by `shift_ns` (sim time → host time); both
/// counters 32-bit big-endian in frame 0x123.
pub fn write_candump(path: &Path, wheel: &[minenav::sensors::WheelTicks], shift_ns: i64) {
    let mut text = String::new();
    for w in wheel {
        let t = w.t + shift_ns;
        text.push_str(&format!(
            "({}.{:06}) can0 123#{:08X}{:08X}\n",
            t.div_euclid(1_000_000_000),
            t.rem_euclid(1_000_000_000) / 1000,
            w.left as u32,
            w.right as u32
        ));
    }
    std::fs::write(path, text).expect("write candump");
}

/// The `[wheel.can]` layout of `write_candump`.
pub const WHEEL_CAN_TOML: &str = "[wheel.can]\n\
    left = { id = 0x123, byte_offset = 0, bit_length = 32, byte_order = \"big\" }\n\
    right = { id = 0x123, byte_offset = 4, bit_length = 32, byte_order = \"big\" }\n";

/// The simulator's config turned into a live one.
pub fn live_config(
    sim_config: &str,
    imu: &Path,
    uwb: Option<&Path>,
    candump: &Path,
    lidar: Option<(u16, &Path)>,
    prefix: &str,
) -> String {
    let mut c = sim_config
        .replacen(
            "[imu]\n",
            &format!("[imu]\ndevice = \"{}\"\nbaud = 921600\n", imu.display()),
            1,
        )
        .replacen(
            "[wheel]\n",
            &format!("[wheel]\ncandump = \"{}\"\n", candump.display()),
            1,
        );
    c.push_str(&format!("\n{KVH_TOML}\n{WHEEL_CAN_TOML}\n"));
    if let Some(uwb) = uwb {
        c.push_str(&format!("[uwb]\ndevice = \"{}\"\n", uwb.display()));
    }
    c.push_str(&format!("[daemon]\nservice_prefix = \"{prefix}\"\n"));
    if let Some((port, meta)) = lidar {
        c.push_str(&format!(
            "[[lidar]]\nname = \"front\"\nmodel = \"os1-128\"\naddress = \"127.0.0.1:{port}\"\n\
             sensor_address = \"127.0.0.1\"\nmetadata = \"{}\"\n",
            meta.display()
        ));
    }
    c
}

/// Host time, ns since the Unix epoch (what the daemon's clock reads).
pub fn now_ns() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_nanos() as i64
}

pub fn sleep_until_ns(t: i64) {
    let now = now_ns();
    if t > now {
        std::thread::sleep(std::time::Duration::from_nanos((t - now) as u64));
    }
}
