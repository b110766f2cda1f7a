//! End to end through real interfaces: a simulated drive fed to `minenav run` as a vehicle
//! would — KVH frames and tag lines over pseudo-terminals, the wheels from a candump file,
//! Ouster packets over UDP on 127.0.0.1 — and read back over iceoryx2 in this process.
//! Faults on the way: the M-SINS port disappears for 0.3 s and comes back, a rogue sender
//! floods the LiDAR port. Both are counted, navigation goes on, and the poses' APE against the
//! truth stays that of the offline replay.

mod live_support;

use live_support::*;
use minenav::eval::{Trajectory, evaluate, read_tum};
use minenav::runtime::payload::{HealthPayload, kind};
use minenav::runtime::publisher::{open_health_subscriber, open_pose_subscriber};
use minenav_drivers::kvh::KvhEncoder;
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
use std::net::UdpSocket;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn ouster(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data/ouster")
        .join(name)
}

/// The UDP payloads of a real capture (3 frames of an OS-1-128).
fn capture_payloads() -> Vec<Vec<u8>> {
    let f = std::fs::File::open(ouster("OS-1-128_v2.3.0_1024x10_lb_n3.pcap")).expect("capture");
    let mut r = minenav_drivers::ouster::pcap::UdpPcapReader::new(f).expect("pcap");
    let mut buf = Vec::new();
    let mut out = Vec::new();
    while let Some(m) = r.next_into(&mut buf).expect("read") {
        if m.dst.port() == 7502 {
            out.push(buf.clone());
        }
    }
    out
}

#[test]
fn simulated_drive_through_real_interfaces() {
    let dir = tempfile::tempdir().expect("tempdir");
    let sim = short_drive_log(dir.path());
    let rec = read_log(&sim.join("sensors.mcap"));
    let t0_sim = rec.imu[0].t;
    // Host time of the first sample: time enough for the daemon to start.
    let t0_host = now_ns() + 1_500_000_000;
    let shift = t0_host - t0_sim;

    let mut imu = SerialDevice::new(dir.path().join("imu"));
    let mut uwb = SerialDevice::new(dir.path().join("uwb"));
    let candump = dir.path().join("wheels.log");
    write_candump(&candump, &rec.wheel, shift);
    let lidar_port = {
        let s = UdpSocket::bind("127.0.0.1:0").unwrap();
        s.local_addr().unwrap().port()
    };
    let meta = ouster("OS-1-128_v2.3.0_1024x10.json");
    let prefix = format!("minenav-live-{}", std::process::id());
    let cfg_text = live_config(
        &std::fs::read_to_string(sim.join("config.toml")).unwrap(),
        &imu.link,
        Some(&uwb.link),
        &candump,
        Some((lidar_port, &meta)),
        &prefix,
    );
    let cfg = dir.path().join("live.toml");
    std::fs::write(&cfg, &cfg_text).unwrap();
    let check = Command::new(BIN)
        .arg("check-config")
        .arg(&cfg)
        .output()
        .unwrap();
    assert!(
        check.status.success(),
        "{}",
        String::from_utf8_lossy(&check.stderr)
    );

    let daemon = Command::new(BIN)
        .arg("run")
        .arg("--config")
        .arg(&cfg)
        .stderr(Stdio::piped())
        .spawn()
        .expect("daemon starts");

    // The consumer: this process.
    let node = iceoryx2::prelude::NodeBuilder::new()
        .create::<iceoryx2::prelude::ipc::Service>()
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(20);
    let (poses, health) = loop {
        match (
            open_pose_subscriber(&node, &prefix),
            open_health_subscriber(&node, &prefix),
        ) {
            (Ok(p), Ok(h)) => break (p, h),
            _ => {
                assert!(
                    Instant::now() < deadline,
                    "the daemon never offered its services"
                );
                std::thread::sleep(Duration::from_millis(20));
            }
        }
    };

    // The devices, in real time.
    let n = rec.imu.len();
    let (outage_from, outage_to) = (n * 6 / 10, n * 6 / 10 + 30); // 0.3 s without the M-SINS
    let rogue = 50;
    let feeder = std::thread::spawn(move || {
        let mut enc = KvhEncoder::new(kvh_config()).unwrap();
        let mut beacons = rec.beacons.iter().peekable();
        let payloads = capture_payloads();
        for (k, s) in rec.imu.iter().enumerate() {
            sleep_until_ns(s.t + shift);
            if k == outage_from {
                imu.unplug();
            }
            if k == outage_to {
                imu.plug();
                enc = KvhEncoder::new(kvh_config()).unwrap();
            }
            if !(outage_from..outage_to).contains(&k) {
                imu.write(&kvh_bytes(&mut enc, s));
            }
            while let Some(b) = beacons.next_if(|b| b.t <= s.t) {
                uwb.write(&tag_line(b));
            }
            if k == 500 {
                // A short piece of LiDAR from the sensor, and a rogue sender on its port.
                let sensor = UdpSocket::bind("127.0.0.1:0").unwrap();
                let laptop = UdpSocket::bind("127.0.0.2:0").unwrap();
                for p in &payloads {
                    sensor.send_to(p, ("127.0.0.1", lidar_port)).unwrap();
                    std::thread::sleep(Duration::from_micros(200));
                }
                for _ in 0..rogue {
                    laptop
                        .send_to(&payloads[0], ("127.0.0.1", lidar_port))
                        .unwrap();
                }
            }
        }
        (
            rec.imu.len(),
            rec.beacons.len(),
            rec.wheel.len(),
            payloads.len(),
        )
    });

    let mut got: Vec<(i64, u64, u32, Isometry3<f64>)> = Vec::new();
    let mut last_health: Option<HealthPayload> = None;
    let end = Instant::now() + Duration::from_secs(60);
    while !feeder.is_finished() && Instant::now() < end {
        while let Some(s) = poses.receive().unwrap() {
            let q = s.quaternion_xyzw;
            let p = s.position_m;
            got.push((
                s.t_ns,
                s.seq,
                s.status,
                Isometry3::from_parts(
                    Translation3::new(p[0], p[1], p[2]),
                    UnitQuaternion::from_quaternion(Quaternion::new(q[3], q[0], q[1], q[2])),
                ),
            ));
        }
        while let Some(h) = health.receive().unwrap() {
            last_health = Some(*h);
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let (n_imu, n_beacons, n_wheel, n_packets) = feeder.join().expect("feeder");
    std::thread::sleep(Duration::from_millis(1500)); // one more health report
    while let Some(s) = poses.receive().unwrap() {
        got.push((s.t_ns, s.seq, s.status, Isometry3::identity()));
    }
    while let Some(h) = health.receive().unwrap() {
        last_health = Some(*h);
    }
    let _ = Command::new("kill").arg(daemon.id().to_string()).status();
    let out = daemon.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "daemon: {err}");

    // Every sample the M-SINS sent became a pose, in order, none lost on the way.
    let sent = n_imu - (outage_to - outage_from);
    assert!(
        got.len() as f64 >= 0.98 * sent as f64,
        "{} poses of {sent} samples; {err}",
        got.len()
    );
    assert!(
        got.windows(2)
            .all(|w| w[1].1 == w[0].1 + 1 && w[1].0 > w[0].0)
    );
    // Navigation went on after the outage.
    let after = got
        .iter()
        .filter(|g| g.0 > t0_host + (outage_to as i64) * 10_000_000);
    assert!(after.clone().count() > 500);
    assert!(
        after.clone().all(|g| g.2 & 2 != 0),
        "navigating after the outage"
    );

    let h = last_health.expect("health reports");
    let driver = |k: u32| {
        h.drivers[..h.driver_count as usize]
            .iter()
            .find(|d| d.kind == k)
            .copied()
            .expect("driver reported")
    };
    let (i, w, u, l) = (
        driver(kind::IMU),
        driver(kind::WHEEL),
        driver(kind::UWB),
        driver(kind::LIDAR),
    );
    assert!(i.reconnects >= 1, "IMU reconnect counted: {i:?}");
    assert_eq!(u.frames_good, n_beacons as u64, "{u:?}");
    assert_eq!(w.queued, n_wheel as u64, "{w:?}");
    assert_eq!(l.foreign_packets, rogue, "{l:?}");
    assert_eq!(l.frames_good, n_packets as u64, "{l:?}");
    assert!(l.queued >= 2, "LiDAR scans reached the estimator: {l:?}");

    // APE against the truth, live vs the offline replay of the same log.
    let offline_dir = dir.path().join("offline");
    assert!(
        Command::new(BIN)
            .arg("replay")
            .arg(sim.join("sensors.mcap"))
            .arg("--config")
            .arg(sim.join("config.toml"))
            .arg("-o")
            .arg(&offline_dir)
            .arg("--quiet")
            .status()
            .unwrap()
            .success()
    );
    let truth = read_tum(sim.join("truth.tum")).unwrap();
    let offline = read_tum(offline_dir.join("trajectory.tum")).unwrap();
    // Up to the outage the live poses are the offline ones; after it the estimator has
    // bridged a gap the offline log does not have, so only "it navigates on" is asserted.
    let outage_t = rec_t(t0_sim, outage_from);
    let mut before = Trajectory::default();
    let mut whole = Trajectory::default();
    for (t, _, status, pose) in &got {
        if status & 2 != 0 && *pose != Isometry3::identity() {
            whole.push(t - shift, *pose);
            if t - shift < outage_t {
                before.push(t - shift, *pose);
            }
        }
    }
    let ape = |est: &Trajectory| evaluate(&truth, est, 0.006).unwrap().ape_stats.rmse;
    let offline_before = Trajectory {
        t_ns: offline
            .t_ns
            .iter()
            .copied()
            .filter(|&t| t < outage_t)
            .collect(),
        poses: offline
            .t_ns
            .iter()
            .zip(&offline.poses)
            .filter(|(t, _)| **t < outage_t)
            .map(|(_, p)| *p)
            .collect(),
    };
    let (live_b, off_b, live_all, off_all) = (
        ape(&before),
        ape(&offline_before),
        ape(&whole),
        ape(&offline),
    );
    eprintln!(
        "APE RMSE up to the outage: live {live_b:.4} m, offline {off_b:.4} m; \
         whole run: live {live_all:.4} m, offline {off_all:.4} m"
    );
    assert!(
        (live_b - off_b).abs() < 0.02,
        "live APE {live_b} m vs offline {off_b} m before the outage"
    );
    assert!(
        live_all.is_finite() && live_all < 10.0,
        "lost after the outage: {live_all} m"
    );
}

/// Sim time of the k-th IMU sample (100 Hz from the first).
fn rec_t(t0: i64, k: usize) -> i64 {
    t0 + k as i64 * 10_000_000
}

/// The real `dwm_loc_get` reply of a DWM1001 tag ranging to 4 anchors.
fn dwm_reply() -> Vec<u8> {
    std::fs::read(
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../shared/data/uwb/dwm1001_loc_get_tag_4anchors.bin"),
    )
    .expect("DWM1001 capture")
}

/// A DWM1001 tag behind a pty: the daemon polls it (`dwm_loc_get`), a fake module answers
/// each request with the real reply; two of its four anchors are surveyed targets. Half-way
/// the port disappears for 0.3 s and comes back.
#[test]
fn dwm1001_is_polled_over_a_pty_and_its_port_may_come_and_go() {
    let dir = tempfile::tempdir().expect("tempdir");
    let imu = SerialDevice::new(dir.path().join("imu"));
    let mut uwb = SerialDevice::new(dir.path().join("uwb"));
    let reply = dwm_reply();
    let (loc, _) = minenav_drivers::uwb::dwm1001::decode(&reply).expect("the capture decodes");
    let (a, b) = (loc.ranges[0].address, loc.ranges[2].address);
    let prefix = format!("minenav-dwm-{}", std::process::id());
    let cfg = dir.path().join("live.toml");
    std::fs::write(
        &cfg,
        device_config(
            &imu.link,
            &prefix,
            &format!(
                "[uwb]\ndevice = \"{}\"\nprotocol = \"dwm1001\"\nrate_hz = 20.0\n\
                 [[target]]\nid = {a}\nlatitude_deg = 39.0001\nlongitude_deg = 110.0\nheight_m = 1200.0\n\
                 [[target]]\nid = {b}\nlatitude_deg = 39.0\nlongitude_deg = 110.0001\nheight_m = 1200.0\n",
                uwb.link.display()
            ),
        ),
    )
    .unwrap();
    let daemon = Daemon::start(&cfg);

    // The module: every `0C 00` answered. 30 replies, the port away for 0.3 s, 30 more.
    let (mut requests, mut replies, mut other_bytes) = (0u64, 0u64, 0u64);
    let mut pending: Vec<u8> = Vec::new();
    let mut unplugged = false;
    let deadline = Instant::now() + Duration::from_secs(30);
    while replies < 60 {
        assert!(
            Instant::now() < deadline,
            "{requests} requests, {replies} replies"
        );
        if replies == 30 && !unplugged {
            uwb.unplug();
            std::thread::sleep(Duration::from_millis(300));
            uwb.plug();
            unplugged = true;
            pending.clear();
        }
        let mut buf = [0u8; 64];
        let n = uwb.read_timeout(&mut buf, Duration::from_millis(20));
        pending.extend_from_slice(&buf[..n]);
        while pending.len() >= 2 {
            if pending[..2] == [0x0C, 0x00] {
                requests += 1;
                uwb.write(&reply);
                replies += 1;
                pending.drain(..2);
            } else {
                other_bytes += 1;
                pending.remove(0);
            }
        }
    }
    let h = latest_health(&prefix, Duration::from_millis(1500));
    let err = daemon.stop();
    let u = driver_health(&h, kind::UWB);
    eprintln!("DWM1001: {requests} requests, {replies} replies; daemon's UWB health {u:?}");
    assert_eq!(other_bytes, 0, "the daemon writes only requests");
    // A reply written just before the unplug may be lost with the port.
    assert!(
        u.frames_good <= replies && u.frames_good + 2 >= replies,
        "{replies} replies: {u:?}; {err}"
    );
    assert_eq!(
        u.queued,
        2 * u.frames_good,
        "two surveyed anchors per reply: {u:?}"
    );
    assert_eq!(u.reconnects, 1, "{u:?}");
    assert!(u.device_errors >= 1, "the port going away counted: {u:?}");
    assert_eq!((u.bad_frame, u.resyncs), (0, 0), "{u:?}");
    assert!(
        h.beacons_unused > 0,
        "the beacons reached the estimator: {h:?}"
    );
    assert!(err.contains("is no [[target]] id"), "{err}");
}

/// A Livox HAP on 127.0.0.1: a fake one that ignores the daemon's first configuration (three
/// attempts), sends points to the port before it answers the second, then streams three
/// frames while a stranger sends on the same port, then falls silent.
#[test]
fn livox_hap_is_configured_streams_and_strangers_are_dropped() {
    use minenav_drivers::livox::control::{
        CmdType, ControlFrame, HAP_POINT_PORT, KEY_IMU_DATA_EN, KEY_POINT_HOST_IP, Sender,
    };
    use minenav_drivers::livox::encode::{RawPoint, SampleMeta, encode_points};
    use minenav_drivers::livox::packet::DataType;

    let dir = tempfile::tempdir().expect("tempdir");
    let imu = SerialDevice::new(dir.path().join("imu"));
    let command = UdpSocket::bind("127.0.0.1:0").unwrap();
    command
        .set_read_timeout(Some(Duration::from_secs(15)))
        .unwrap();
    let point_port = {
        let s = UdpSocket::bind("127.0.0.1:0").unwrap();
        s.local_addr().unwrap().port()
    };
    let prefix = format!("minenav-hap-{}", std::process::id());
    let cfg = dir.path().join("live.toml");
    std::fs::write(
        &cfg,
        device_config(
            &imu.link,
            &prefix,
            &format!(
                "[[lidar]]\nname = \"hap\"\nmodel = \"hap\"\naddress = \"127.0.0.1:{point_port}\"\n\
                 sensor_address = \"127.0.0.1\"\ncommand_port = {}\n",
                command.local_addr().unwrap().port()
            ),
        ),
    )
    .unwrap();
    let daemon = Daemon::start(&cfg);

    let mut buf = [0u8; 1500];
    let mut request = || {
        let (n, from) = command
            .recv_from(&mut buf)
            .expect("a configuration request");
        let f = ControlFrame::decode(&buf[..n]).expect("a valid command frame");
        assert_eq!(
            (f.cmd_id, f.cmd_type, f.sender),
            (0x0100, CmdType::Request, Sender::Host)
        );
        (f, from)
    };
    let ack = |f: &ControlFrame| {
        ControlFrame {
            seq_num: f.seq_num,
            cmd_id: f.cmd_id,
            cmd_type: CmdType::Ack,
            sender: Sender::Lidar,
            data: vec![0, 0, 0],
        }
        .encode()
    };
    // Three attempts unanswered: the daemon gives up this session and opens a new one.
    for _ in 0..3 {
        request();
    }
    let (f, from) = request();
    let keys = key_values(&f.data);
    let mut want = vec![127, 0, 0, 1];
    want.extend_from_slice(&point_port.to_le_bytes());
    want.extend_from_slice(&HAP_POINT_PORT.to_le_bytes());
    assert_eq!(keys[&KEY_POINT_HOST_IP], want, "points to this host's port");
    assert_eq!(keys[&KEY_IMU_DATA_EN], [0], "IMU samples off");

    let sensor = UdpSocket::bind("127.0.0.1:0").unwrap();
    let stranger = UdpSocket::bind("127.0.0.2:0").unwrap();
    let packet = |k: u16| {
        let points: Vec<RawPoint> = (0..96)
            .map(|i| {
                let a = f64::from(i) * 0.05;
                RawPoint {
                    xyz_m: [5.0 * a.cos(), 5.0 * a.sin(), 0.5],
                    reflectivity: 40,
                    tag: 0,
                }
            })
            .collect();
        let meta = SampleMeta {
            timestamp_ns: 1_000_000_000 + u64::from(k) * 10_000_000,
            time_interval_100ns: 1000,
            udp_cnt: k,
            frame_cnt: 0,
            time_type: 0,
        };
        encode_points(&meta, DataType::CartesianHigh, &points).unwrap()
    };
    // Before the ACK: queued on the daemon's port, to be discarded.
    for k in 0..5 {
        sensor
            .send_to(&packet(k), ("127.0.0.1", point_port))
            .unwrap();
    }
    std::thread::sleep(Duration::from_millis(100));
    command.send_to(&ack(&f), from).unwrap();
    std::thread::sleep(Duration::from_millis(200));
    // Three 100 ms frames of ten packets, and a stranger on the same port.
    let (sent, strangers) = (30u16, 10u64);
    for k in 0..sent {
        sensor
            .send_to(&packet(100 + k), ("127.0.0.1", point_port))
            .unwrap();
        if u64::from(k) < strangers {
            stranger
                .send_to(&packet(k), ("127.0.0.1", point_port))
                .unwrap();
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    // Silence: after 2 s the daemon configures the HAP again.
    let (f, from) = request();
    command.send_to(&ack(&f), from).unwrap();
    let h = latest_health(&prefix, Duration::from_millis(1200));
    let err = daemon.stop();
    let l = driver_health(&h, kind::LIDAR);
    eprintln!("HAP: daemon's LiDAR health {l:?}");
    assert_eq!(l.frames_good, u64::from(sent), "{l:?}; {err}");
    assert_eq!(l.foreign_packets, strangers, "{l:?}");
    assert_eq!(
        l.resyncs, 1,
        "the datagrams from before the ACK, once: {l:?}"
    );
    assert_eq!(l.queued, 3, "three frames: {l:?}");
    assert_eq!((l.bad_frame, l.bad_crc, l.gaps), (0, 0, 0), "{l:?}");
    assert!(l.reconnects >= 1 && l.device_errors >= 1, "{l:?}");
    assert!(err.contains("no valid ACK"), "the silent HAP logged: {err}");
    assert!(err.contains("stopped streaming"), "{err}");
}

/// The key-value list of a parameter configuration request.
fn key_values(data: &[u8]) -> std::collections::BTreeMap<u16, Vec<u8>> {
    let n = u16::from_le_bytes([data[0], data[1]]) as usize;
    let mut kv = std::collections::BTreeMap::new();
    let mut o = 4;
    for _ in 0..n {
        let key = u16::from_le_bytes([data[o], data[o + 1]]);
        let len = u16::from_le_bytes([data[o + 2], data[o + 3]]) as usize;
        kv.insert(key, data[o + 4..o + 4 + len].to_vec());
        o += 4 + len;
    }
    kv
}
