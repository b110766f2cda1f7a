//! Sensors that reset, clocks that step, frames flagged invalid, floods (issue 17): each fault
//! as the driver sees it, on real bytes (a captured Ouster stream, encoded HAP and KVH
//! messages), and what must follow: frames flow again, memory stays bounded, an invalid
//! reading never reaches the estimator, a read returns in time for the stop flag.

use minenav_drivers::clock::ClockConfig;
use minenav_drivers::health::HealthSnapshot;
use minenav_drivers::kvh::frame::MAX_LEN;
use minenav_drivers::kvh::{Format, KvhConfig, KvhDecoder, KvhEncoder, RotationFormat};
use minenav_drivers::livox::LivoxAssembler;
use minenav_drivers::livox::encode::{RawPoint, SampleMeta, encode_points};
use minenav_drivers::livox::packet::DataType;
use minenav_drivers::ouster::packet::crc64;
use minenav_drivers::ouster::pcap::UdpPcapReader;
use minenav_drivers::ouster::{FrameAssembler, LidarSource, SensorInfo, UdpLidarSource};
use minenav_drivers::serial::{Chunk, StreamDecoder};
use minenav_drivers::source::{ImuReading, Stamped};
use std::collections::VecDeque;
use std::net::UdpSocket;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

fn ouster_data(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../shared/data/ouster")
        .join(name)
}

/// The lidar payloads of a real OS-1-128 capture (eUDP header: serial number and init id).
fn ouster_payloads() -> (SensorInfo, Vec<Vec<u8>>) {
    let info = SensorInfo::from_file(&ouster_data("OS-1-128_v2.3.0_1024x10.json")).unwrap();
    let path = ouster_data("OS-1-128_v2.3.0_1024x10_lb_n3.pcap");
    let mut r = UdpPcapReader::new(std::fs::File::open(path).unwrap()).unwrap();
    let (mut buf, mut out) = (Vec::new(), Vec::new());
    while let Some(m) = r.next_into(&mut buf).unwrap() {
        if m.dst.port() == 7502 {
            out.push(buf.clone());
        }
    }
    (info, out)
}

/// The packet as a re-initialised sensor sends it: another init id, frame ids from
/// `frame_base`, its footer CRC recomputed (a placeholder footer stays one).
fn reinitialised(p: &[u8], init_id: u32, frame_base: u16) -> Vec<u8> {
    let mut b = p.to_vec();
    let fid = u16::from_le_bytes([b[2], b[3]]);
    b[2..4].copy_from_slice(
        &fid.wrapping_sub(1795)
            .wrapping_add(frame_base)
            .to_le_bytes(),
    );
    b[4..7].copy_from_slice(&init_id.to_le_bytes()[..3]);
    let n = b.len();
    let footer = u64::from_le_bytes(b[n - 8..].try_into().unwrap());
    if footer != 0xdead_beef_0000_c0de && footer != 0 {
        let crc = crc64(&b[..n - 8]);
        b[n - 8..].copy_from_slice(&crc.to_le_bytes());
    }
    b
}

#[test]
fn ouster_reinitialisation_is_adopted_and_frames_flow_again() {
    let (info, payloads) = ouster_payloads();
    let old = info.init_id.expect("the metadata names an init id");
    let mut asm = FrameAssembler::new(&info, false);
    let mut t = 1_000_000_000i64;
    for p in &payloads {
        asm.push(p, t);
        t += 100_000;
    }
    asm.flush();
    let mut before = 0;
    while asm.next_frame().is_some() {
        before += 1;
    }
    assert_eq!(before, 3);
    // The sensor re-initialises (a power cycle, a config change): new init id, frame ids
    // from 0. 0.3 s of its stream must give frames again, all three.
    let new = (old + 12_345) & 0x00ff_ffff;
    for p in &payloads {
        asm.push(&reinitialised(p, new, 0), t);
        t += 100_000;
    }
    asm.flush();
    let mut after = Vec::new();
    while let Some(f) = asm.next_frame() {
        after.push(f);
    }
    assert_eq!(
        after
            .iter()
            .map(|f| (f.init_id, f.frame_id))
            .collect::<Vec<_>>(),
        vec![(new, 0), (new, 1), (new, 2)],
        "frames after the re-initialisation"
    );
    let tally = asm.take_tally();
    assert!(
        tally.resyncs >= 1,
        "the re-initialisation is counted: {tally:?}"
    );
    // Another sensor's serial number is still refused.
    let mut foreign = reinitialised(&payloads[0], new, 10);
    foreign[7] ^= 0x01;
    let n = foreign.len();
    let crc = crc64(&foreign[..n - 8]);
    foreign[n - 8..].copy_from_slice(&crc.to_le_bytes());
    let was = asm.stats().packets_foreign;
    asm.push(&foreign, t);
    assert_eq!(
        asm.stats().packets_foreign,
        was + 1,
        "a foreign serial number"
    );
}

/// Sends datagrams from 127.0.0.2 (loopback answers all of 127/8) until `stop`.
fn flood(
    to: std::net::SocketAddr,
    payload: Vec<u8>,
    stop: Arc<AtomicBool>,
) -> std::thread::JoinHandle<u64> {
    std::thread::spawn(move || {
        let s = UdpSocket::bind("127.0.0.2:0").expect("bind 127.0.0.2");
        let mut n = 0u64;
        while !stop.load(Ordering::Relaxed) {
            let _ = s.send_to(&payload, to);
            n += 1;
        }
        n
    })
}

#[test]
fn a_read_returns_in_time_under_a_flood_of_foreign_packets() {
    let (info, payloads) = ouster_payloads();
    let idle = Duration::from_millis(100);
    let mut src = UdpLidarSource::bind(
        "127.0.0.1:0".parse().unwrap(),
        FrameAssembler::new(&info, false),
        ClockConfig::default(),
        idle,
    )
    .unwrap()
    .accept_only("127.0.0.1".parse().unwrap());
    let to = src.local_addr().unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let flooder = flood(to, payloads[0].clone(), Arc::clone(&stop));
    std::thread::sleep(Duration::from_millis(50));
    // Each call must come back (no frame: idle) within about the idle timeout, so that the
    // driver thread sees its stop flag; before the fix it never returned.
    let (tx, rx) = std::sync::mpsc::channel();
    let reader = std::thread::spawn(move || {
        for _ in 0..5 {
            let t = Instant::now();
            let r = src.next_frame().map(|f| f.is_some());
            let _ = tx.send((t.elapsed(), r.ok()));
        }
        src.health()
    });
    for _ in 0..5 {
        let got = rx.recv_timeout(Duration::from_secs(3));
        if got.is_err() {
            stop.store(true, Ordering::Relaxed);
        }
        let (took, frame) = got.expect("next_frame returned under the flood");
        assert_eq!(frame, Some(false), "no frame from a foreign sender");
        assert!(took < 3 * idle, "a read took {took:?} under the flood");
    }
    stop.store(true, Ordering::Relaxed);
    let sent = flooder.join().unwrap();
    let h: HealthSnapshot = reader.join().unwrap();
    assert!(h.foreign > 0 && h.foreign <= sent, "{h:?}, {sent} sent");
    assert_eq!(h.frames_good, 0);
}

const PERIOD_NS: u64 = 100_000_000;

/// A HAP point packet of 96 points at sensor time `t_ns`.
fn hap_packet(t_ns: u64, udp_cnt: u16) -> Vec<u8> {
    let meta = SampleMeta {
        timestamp_ns: t_ns,
        time_interval_100ns: 9_900,
        udp_cnt,
        frame_cnt: 0,
        time_type: 0,
    };
    let pts: Vec<_> = (0..96)
        .map(|i| RawPoint {
            xyz_m: [5.0, i as f64 * 0.1, 1.0],
            reflectivity: 10,
            tag: 0,
        })
        .collect();
    encode_points(&meta, DataType::CartesianHigh, &pts).unwrap()
}

/// Feeds 1 ms-spaced packets from sensor time `t0` for `ms` ms; returns the frames' starts.
fn feed_hap(asm: &mut LivoxAssembler, t0: u64, ms: u64, cnt: &mut u16) -> Vec<u64> {
    let mut starts = Vec::new();
    for k in 0..ms {
        asm.push(&hap_packet(t0 + k * 1_000_000, *cnt), 0);
        *cnt = cnt.wrapping_add(1);
        while let Some(f) = asm.next_frame() {
            starts.push(f.start_time_ns);
        }
    }
    starts
}

#[test]
fn livox_future_packet_and_clock_step_do_not_lock_the_lidar_out() {
    let mut asm = LivoxAssembler::new(PERIOD_NS, true);
    let mut cnt = 0u16;
    let t0 = 1_700_000_000_000_000_000u64; // PTP time
    let first = feed_hap(&mut asm, t0, 300, &mut cnt);
    assert_eq!(first.len(), 2, "{first:?}");
    let resumed_at = t0 + 300 * 1_000_000;
    // One CRC-valid packet ten years ahead.
    asm.push(&hap_packet(t0 + 10 * 365 * 86_400_000_000_000, cnt), 0);
    cnt = cnt.wrapping_add(1);
    let after_future = feed_hap(&mut asm, resumed_at, 1000, &mut cnt);
    assert!(
        after_future.len() >= 8,
        "frames within 1 s after a future packet: {after_future:?}"
    );
    assert!(
        after_future.iter().all(|&s| s < t0 + 10_000_000_000),
        "no frame from the far-future packet: {after_future:?}"
    );
    // The clock steps back: PTP lost, time since power-on.
    let boot = 42_000_000_000u64;
    let after_step = feed_hap(&mut asm, boot, 1000, &mut cnt);
    let on_new_base = after_step
        .iter()
        .filter(|&&s| s >= boot && s < boot + 1_000_000_000)
        .count();
    assert!(
        on_new_base >= 8,
        "frames within 1 s after the clock stepped back: {after_step:?}"
    );
    let tally = asm.take_tally();
    // The lone future packet and the first of the new time base are held back; the step
    // restarts the windows once.
    assert!(
        tally.rejected >= 2 && tally.resyncs >= 1,
        "both jumps counted: {tally:?}"
    );
}

#[test]
fn livox_points_per_frame_are_capped() {
    // 3000 packets in one 100 ms window (a storm, or a forged stream).
    let mut asm = LivoxAssembler::new(PERIOD_NS, true);
    let t0 = 5_000_000_000u64;
    for k in 0..3000u64 {
        asm.push(&hap_packet(t0 + k * 30_000, k as u16), 0);
    }
    asm.flush();
    let f = asm.next_frame().expect("the frame");
    let cap = asm.point_cap();
    assert!(
        cap > 0 && f.points.len() <= cap,
        "{} points, cap {cap}",
        f.points.len()
    );
    // The cap is twice a HAP's nominal 452 000 points/s over the frame.
    assert_eq!(cap, 2 * 452_000 * (PERIOD_NS as usize) / 1_000_000_000);
    let tally = asm.take_tally();
    assert!(
        tally.rejected > 0,
        "the capped packets are counted: {tally:?}"
    );
}

fn kvh_cfg() -> KvhConfig {
    KvhConfig {
        format: Format::A,
        rate_hz: 1000.0,
        rotation: RotationFormat::Rate,
        ..KvhConfig::default()
    }
}

fn reading(gyro_z: f64, status: u8) -> ImuReading {
    ImuReading {
        gyro_rad_s: [1e-4, -2e-4, gyro_z],
        accel_m_s2: [0.01, -0.02, 9.80],
        temperature_c: 30.0,
        status,
        sequence: 0,
    }
}

fn decode(readings: &[ImuReading]) -> (Vec<Stamped<ImuReading>>, HealthSnapshot) {
    let mut enc = KvhEncoder::new(kvh_cfg()).unwrap();
    let mut d = KvhDecoder::new(kvh_cfg()).unwrap();
    let mut out = VecDeque::new();
    let mut buf = [0u8; MAX_LEN];
    for (k, r) in readings.iter().enumerate() {
        let n = enc.encode(r, &mut buf);
        let rx = Chunk {
            len: n,
            host_rx_ns: 1_000_000_000 + k as i64 * 1_000_000,
            live: true,
        };
        d.push(&buf[..n], rx, &mut out);
    }
    (out.into_iter().collect(), d.health().snapshot())
}

#[test]
fn kvh_frames_flagged_invalid_never_reach_the_estimator() {
    // Ten frames whose gyro bits say invalid, carrying a 5 rad/s glitch on z.
    let mut r: Vec<_> = (0..100).map(|_| reading(1e-3, 0x77)).collect();
    for x in &mut r[40..50] {
        *x = reading(5.0, 0x70);
    }
    let (out, h) = decode(&r);
    let turned: f64 = out.iter().map(|s| s.value.gyro_rad_s[2] * 1e-3).sum();
    assert!(
        turned.abs() < 1e-3,
        "heading turned by {:.3}° through invalid frames",
        turned.to_degrees()
    );
    assert!(out.iter().all(|s| s.value.gyro_rad_s[2].abs() < 0.01));
    assert_eq!(h.rejected, 10, "{h:?}");
    assert_eq!(
        h.frames_good, 100,
        "held samples keep the stream's rhythm: {h:?}"
    );
}

#[test]
fn kvh_readings_beyond_the_unit_range_are_gated() {
    // ±490 °/s and ±10 g (KVH 1750 datasheet): 20 rad/s and 30 g are no motion of this IMU.
    let mut r: Vec<_> = (0..50).map(|_| reading(1e-3, 0x77)).collect();
    r[10] = reading(20.0, 0x77);
    r[20].accel_m_s2 = [0.0, 0.0, 30.0 * 9.80665];
    r[30].gyro_rad_s[0] = f64::NAN;
    let (out, h) = decode(&r);
    assert_eq!(h.rejected, 3, "{h:?}");
    for s in &out {
        assert!(
            s.value
                .gyro_rad_s
                .iter()
                .all(|w| w.is_finite() && w.abs() < 1.0)
        );
        assert!(s.value.accel_m_s2[2] < 20.0);
    }
}
