//! The shared `LidarSource` contract on the Livox assembler: the same encoded HAP stream
//! through a real UDP socket pair on 127.0.0.1 and through a pcap replay gives the same frames.

use minenav_drivers::clock::ClockConfig;
use minenav_drivers::livox::encode::{RawPoint, SampleMeta, encode_imu, encode_points};
use minenav_drivers::livox::packet::DataType;
use minenav_drivers::livox::{LivoxAssembler, LivoxFrame};
use minenav_drivers::ouster::{LidarSource, PcapLidarSource, UdpLidarSource};
use pcap_file::pcap::{PcapPacket, PcapWriter};
use std::net::UdpSocket;
use std::time::Duration;

const PORT: u16 = 57000;

/// 0.3 s of a HAP: a 100-point packet per ms and an IMU packet every 5 ms.
fn stream() -> Vec<Vec<u8>> {
    let mut out = Vec::new();
    for k in 0..300u16 {
        let t = 7_000_000_000 + k as u64 * 1_000_000;
        let meta = SampleMeta {
            timestamp_ns: t,
            time_interval_100ns: 9_900,
            udp_cnt: k,
            frame_cnt: 0,
            time_type: 0,
        };
        let pts: Vec<_> = (0..100)
            .map(|i| RawPoint {
                xyz_m: [5.0, i as f64 * 0.1, k as f64 * 0.01],
                reflectivity: i as u8,
                tag: 0,
            })
            .collect();
        out.push(encode_points(&meta, DataType::CartesianHigh, &pts).unwrap());
        if k % 5 == 0 {
            let m = SampleMeta {
                udp_cnt: k / 5,
                ..meta
            };
            out.push(encode_imu(&m, [0.0, 0.0, 0.01], [0.0, 0.0, 9.81]));
        }
    }
    out
}

fn check<S: LidarSource<Frame = LivoxFrame>>(src: &mut S) -> Vec<LivoxFrame> {
    let mut frames = Vec::new();
    while let Some(f) = src.next_frame().unwrap() {
        frames.push(f);
        if frames.len() == 3 {
            break;
        }
    }
    assert_eq!(frames.len(), 3);
    for (i, f) in frames.iter().enumerate() {
        assert_eq!(f.start_time_ns, 7_000_000_000 + i as u64 * 100_000_000);
        assert_eq!(
            (f.points.len(), f.packets, f.packets_lost),
            (10_000, 100, 0)
        );
    }
    let h = src.health();
    assert_eq!(h.frames_good, 360, "300 point + 60 IMU packets");
    assert_eq!((h.bad_crc, h.bad_frame, h.gaps, h.late), (0, 0, 0, 0));
    frames
}

fn strip(mut frames: Vec<LivoxFrame>) -> Vec<LivoxFrame> {
    for f in &mut frames {
        f.host_time_ns = 0;
        f.time_ns = 0;
    }
    frames
}

fn write_pcap(path: &std::path::Path, payloads: &[Vec<u8>]) {
    let mut w = PcapWriter::new(std::fs::File::create(path).unwrap()).unwrap();
    for (i, p) in payloads.iter().enumerate() {
        let mut rec = vec![0u8; 12];
        rec.extend_from_slice(&[0x08, 0x00, 0x45, 0]);
        rec.extend_from_slice(&((28 + p.len()) as u16).to_be_bytes());
        rec.extend_from_slice(&[
            0, 0, 0x40, 0, 64, 17, 0, 0, 192, 168, 1, 100, 192, 168, 1, 50,
        ]);
        rec.extend_from_slice(&PORT.to_be_bytes());
        rec.extend_from_slice(&PORT.to_be_bytes());
        rec.extend_from_slice(&((8 + p.len()) as u16).to_be_bytes());
        rec.extend_from_slice(&[0, 0]);
        rec.extend_from_slice(p);
        let ts = Duration::from_micros(1_700_000_000_000_000 + i as u64 * 500);
        w.write_packet(&PcapPacket::new(ts, rec.len() as u32, &rec))
            .unwrap();
    }
}

#[test]
fn live_udp_and_pcap_replay_give_the_same_frames() {
    let payloads = stream();
    let dir = std::env::temp_dir().join(format!("minenav-livox-src-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("hap.pcap");
    write_pcap(&path, &payloads);
    let mut replay = PcapLidarSource::open(
        &path,
        Some(PORT),
        LivoxAssembler::new(100_000_000, true),
        ClockConfig::default(),
    )
    .unwrap();
    let from_file = strip(check(&mut replay));
    std::fs::remove_dir_all(&dir).ok();

    let rx = UdpSocket::bind("127.0.0.1:0").unwrap();
    let addr = rx.local_addr().unwrap();
    let mut live = UdpLidarSource::from_socket(
        rx,
        LivoxAssembler::new(100_000_000, true),
        ClockConfig::default(),
        Duration::from_millis(500),
    )
    .unwrap();
    let sender = std::thread::spawn(move || {
        let tx = UdpSocket::bind("127.0.0.1:0").unwrap();
        for (i, p) in payloads.iter().enumerate() {
            tx.send_to(p, addr).unwrap();
            if i % 8 == 0 {
                std::thread::sleep(Duration::from_micros(200));
            }
        }
    });
    let from_udp = strip(check(&mut live));
    sender.join().unwrap();
    assert_eq!(from_udp, from_file);
}

#[test]
fn decode_pcap_writes_a_line_and_a_ply_per_frame() {
    let dir = std::env::temp_dir().join(format!("minenav-livox-decode-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("hap.pcap");
    write_pcap(&path, &stream());
    let opts = minenav_drivers::decode::DecodeOptions {
        points_dir: Some(dir.join("ply")),
        ..Default::default()
    };
    let mut out = Vec::new();
    let s = minenav_drivers::livox::decode_pcap(&path, &opts, &mut out).unwrap();
    assert_eq!(s.measurements, 3);
    let text = String::from_utf8(out).unwrap();
    let first: serde_json::Value = serde_json::from_str(text.lines().next().unwrap()).unwrap();
    assert_eq!(first["points"], 10_000);
    assert_eq!(first["sensor_time_ns"], 7_000_000_000u64);
    let ply = std::fs::read(dir.join("ply/livox_000002.ply")).unwrap();
    let needle = b"element vertex 10000\n";
    assert!(ply.windows(needle.len()).any(|w| w == needle));
    std::fs::remove_dir_all(&dir).ok();
}
