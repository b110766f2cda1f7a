//! Livox SDK2 (HAP) protocol. There is no real HAP capture, so the byte strings here were
//! written by hand from the documented layout (Livox-SDK2 `livox_lidar_def.h`, "Livox SDK
//! Communication Protocol HAP") with the checksums computed by Python's standard library,
//! independently of this crate:
//! `binascii.crc_hqx(header18, 0xFFFF)` (CRC-16/CCITT-FALSE) and `zlib.crc32(data)`.

use minenav_drivers::livox::control::{
    self, CmdType, ControlError, ControlFrame, KEY_WORK_MODE, Sender, WORK_MODE_NORMAL,
};
use minenav_drivers::livox::encode::{RawPoint, SampleMeta, encode_imu, encode_points};
use minenav_drivers::livox::packet::{DataType, LivoxPacketError, parse};
use minenav_drivers::livox::{LivoxAssembler, LivoxFrame};

fn hex(s: &str) -> Vec<u8> {
    (0..s.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap())
        .collect()
}

/// Set work mode normal (key 0x001A = 0x01), seq 1: crc16 0x2835, crc32 0xade7d56f.
const WORK_MODE_FRAME: &str = "aa002100010000000001000000000000000035286fd5e7ad010000001a00010001";
/// The LiDAR's ack to it: ret_code 0, error_key 0.
const ACK_FRAME: &str = "aa001b00010000000001010100000000000075e312d941ff000000";
/// Cartesian high, 2 points, timestamp 1 s, time_interval 1 µs, udp_cnt 7, frame_cnt 3.
const HIGH_PACKET: &str = "0040000a000200070003010000000000000000000000000031bd7bca00ca9a3b00000000d2040000d2e9ffff8e030000c800ffffffff02000000307500001110";
/// Cartesian low, 1 point (123, −456, 7) cm, timestamp 5 µs, udp_cnt 65535, time_type 1.
const LOW_PACKET: &str =
    "002c0000000100ffff0002010000000000000000000000003f2a5aab88130000000000007b0038fe07006300";

#[test]
fn work_mode_command_matches_the_hand_computed_bytes() {
    let frame = control::set_work_mode(1, WORK_MODE_NORMAL);
    assert_eq!(frame.encode(), hex(WORK_MODE_FRAME));
    let back = ControlFrame::decode(&hex(WORK_MODE_FRAME)).unwrap();
    assert_eq!(back, frame);
    assert_eq!(back.data[4..6], KEY_WORK_MODE.to_le_bytes());
}

#[test]
fn ack_decodes_and_reports_success() {
    let f = ControlFrame::decode(&hex(ACK_FRAME)).unwrap();
    assert_eq!(
        (f.seq_num, f.cmd_id, f.cmd_type, f.sender),
        (1, 0x0100, CmdType::Ack, Sender::Lidar)
    );
    let ack = control::parse_param_ack(&f).unwrap();
    assert_eq!((ack.ret_code, ack.error_key), (0, 0));
}

#[test]
fn control_frame_corruption_is_detected() {
    let good = hex(WORK_MODE_FRAME);
    let mut b = good.clone();
    b[8] ^= 1; // cmd id: header CRC
    assert!(matches!(
        ControlFrame::decode(&b),
        Err(ControlError::HeaderCrc { .. })
    ));
    let mut b = good.clone();
    b[32] ^= 1; // the value: data CRC
    assert!(matches!(
        ControlFrame::decode(&b),
        Err(ControlError::DataCrc { .. })
    ));
    assert!(matches!(
        ControlFrame::decode(&good[..20]),
        Err(ControlError::TooShort(20))
    ));
    assert!(matches!(
        ControlFrame::decode(&good[..30]),
        Err(ControlError::Length { .. })
    ));
}

#[test]
fn streaming_configuration_round_trips() {
    let f = control::configure_streaming(
        42,
        "192.168.1.50".parse().unwrap(),
        57000,
        Some(58000),
        true,
    );
    let back = ControlFrame::decode(&f.encode()).unwrap();
    assert_eq!(back, f);
    // key_num 5, then the point destination: key 0x0006, 8 bytes: IP, host port, LiDAR port.
    assert_eq!(back.data[..4], [5, 0, 0, 0]);
    assert_eq!(
        back.data[4..16],
        [0x06, 0x00, 8, 0, 192, 168, 1, 50, 0xa8, 0xde, 0xa8, 0xde]
    );
    // Last key: work mode normal.
    assert_eq!(back.data[back.data.len() - 5..], [0x1a, 0x00, 1, 0, 1]);
}

#[test]
fn high_resolution_points_decode_from_the_documented_layout() {
    let b = hex(HIGH_PACKET);
    let p = parse(&b, true).unwrap();
    let h = p.header;
    assert_eq!(
        (h.dot_num, h.udp_cnt, h.frame_cnt, h.data_type),
        (2, 7, 3, DataType::CartesianHigh)
    );
    assert_eq!(h.timestamp_ns, 1_000_000_000);
    // time_interval 10 × 0.1 µs over 2 points: 500 ns apart.
    assert_eq!(h.point_interval_ns(), 500);
    let pts: Vec<_> = p.points().collect();
    assert_eq!(pts.len(), 2);
    assert_eq!((pts[0].x, pts[0].y, pts[0].z), (1.234, -5.678, 0.910));
    assert_eq!(
        (pts[0].reflectivity, pts[0].tag, pts[0].t_ns),
        (200, 0, 1_000_000_000)
    );
    assert_eq!((pts[1].x, pts[1].y, pts[1].z), (-0.001, 0.002, 30.0));
    assert_eq!(
        (pts[1].reflectivity, pts[1].tag, pts[1].t_ns),
        (17, 0x10, 1_000_000_500)
    );
}

#[test]
fn low_resolution_points_decode_from_the_documented_layout() {
    let b = hex(LOW_PACKET);
    let p = parse(&b, true).unwrap();
    assert_eq!(
        (p.header.data_type, p.header.time_type, p.header.udp_cnt),
        (DataType::CartesianLow, 1, 65535)
    );
    let pts: Vec<_> = p.points().collect();
    assert_eq!((pts[0].x, pts[0].y, pts[0].z), (1.23, -4.56, 0.07));
    assert_eq!((pts[0].reflectivity, pts[0].t_ns), (99, 5_000));
}

#[test]
fn bad_packets_are_errors_not_panics() {
    let good = hex(HIGH_PACKET);
    let mut b = good.clone();
    b[40] ^= 0x80;
    assert!(matches!(
        parse(&b, true),
        Err(LivoxPacketError::BadCrc { .. })
    ));
    assert!(parse(&b, false).is_ok(), "CRC check can be turned off");
    assert!(matches!(
        parse(&good[..35], true),
        Err(LivoxPacketError::TooShort(35))
    ));
    let mut b = good.clone();
    b[5] = 3; // dot_num 3 but 2 points of data
    assert!(matches!(
        parse(&b, false),
        Err(LivoxPacketError::DotCount { .. })
    ));
    let mut b = good.clone();
    b[10] = 3; // spherical
    assert!(matches!(
        parse(&b, false),
        Err(LivoxPacketError::DataType(3))
    ));
}

#[test]
fn encoder_writes_the_documented_bytes() {
    let meta = SampleMeta {
        timestamp_ns: 1_000_000_000,
        time_interval_100ns: 10,
        udp_cnt: 7,
        frame_cnt: 3,
        time_type: 0,
    };
    let pts = [
        RawPoint {
            xyz_m: [1.234, -5.678, 0.910],
            reflectivity: 200,
            tag: 0,
        },
        RawPoint {
            xyz_m: [-0.001, 0.002, 30.0],
            reflectivity: 17,
            tag: 0x10,
        },
    ];
    assert_eq!(
        encode_points(&meta, DataType::CartesianHigh, &pts).unwrap(),
        hex(HIGH_PACKET)
    );
    let meta = SampleMeta {
        timestamp_ns: 5_000,
        time_interval_100ns: 0,
        udp_cnt: 65535,
        frame_cnt: 0,
        time_type: 1,
    };
    let pts = [RawPoint {
        xyz_m: [1.23, -4.56, 0.07],
        reflectivity: 99,
        tag: 0,
    }];
    assert_eq!(
        encode_points(&meta, DataType::CartesianLow, &pts).unwrap(),
        hex(LOW_PACKET)
    );
    let far = [RawPoint {
        xyz_m: [400.0, 0.0, 0.0],
        reflectivity: 0,
        tag: 0,
    }];
    assert!(
        encode_points(&meta, DataType::CartesianLow, &far).is_err(),
        "400 m does not fit in cm i16"
    );
}

#[test]
fn imu_round_trips() {
    let meta = SampleMeta {
        timestamp_ns: 77,
        time_interval_100ns: 0,
        udp_cnt: 0,
        frame_cnt: 0,
        time_type: 0,
    };
    let b = encode_imu(&meta, [0.01, -0.02, 0.5], [0.1, 0.2, 9.80665]);
    let p = parse(&b, true).unwrap();
    let s = p.imu().unwrap();
    assert_eq!(s.timestamp_ns, 77);
    assert!((s.gyro_radps[2] - 0.5).abs() < 1e-6);
    assert!((s.accel_mps2[2] - 9.80665).abs() < 1e-5);
    assert_eq!(p.points().count(), 0);
}

/// 10 Hz frames from packets of 100 points every 1 ms (a HAP's ~452 000 pts/s, thinned).
pub fn synthetic_stream(n_packets: u16, skip: &[u16]) -> Vec<Vec<u8>> {
    let mut out = Vec::new();
    for k in 0..n_packets {
        if skip.contains(&k) {
            continue;
        }
        let meta = SampleMeta {
            timestamp_ns: 3_000_000_000 + k as u64 * 1_000_000,
            time_interval_100ns: 9_900,
            udp_cnt: k,
            frame_cnt: 0,
            time_type: 0,
        };
        let pts: Vec<_> = (0..100)
            .map(|i| RawPoint {
                xyz_m: [10.0 + i as f64 * 0.01, k as f64 * 0.001, 1.0],
                reflectivity: (i % 256) as u8,
                tag: 0,
            })
            .collect();
        out.push(encode_points(&meta, DataType::CartesianHigh, &pts).unwrap());
    }
    out
}

fn assemble(packets: &[Vec<u8>]) -> (Vec<LivoxFrame>, minenav_drivers::health::HealthSnapshot) {
    let mut a = LivoxAssembler::new(100_000_000, true);
    for p in packets {
        a.push(p, 0);
    }
    a.flush();
    let mut frames = Vec::new();
    while let Some(f) = a.next_frame() {
        frames.push(f);
    }
    (frames, a.take_tally())
}

#[test]
fn frames_are_time_windows_and_lost_packets_are_counted() {
    let (frames, tally) = assemble(&synthetic_stream(250, &[120, 121, 130]));
    assert_eq!(
        frames.len(),
        3,
        "0.25 s at 10 Hz: two full windows and a partial one"
    );
    assert_eq!(frames[0].start_time_ns, 3_000_000_000);
    assert_eq!(frames[1].start_time_ns, 3_100_000_000);
    assert_eq!(frames[0].points.len(), 100 * 100);
    assert_eq!(frames[1].points.len(), 97 * 100);
    assert_eq!((frames[1].packets, frames[1].packets_lost), (97, 3));
    assert_eq!(tally.gaps, 3);
    assert_eq!(tally.frames_good, 247);
    // Per-point time: time_interval 9 900 × 0.1 µs over 100 points = 9 900 ns apart, so
    // point 99 of packet 1 is 1 ms + 99 × 9.9 µs after the window start.
    let p = frames[0].points[199];
    assert_eq!(p.t_ns, 1_000_000 + 99 * 9_900);
    assert_eq!(frames[0].points[199].ring, 99 % 6);
    assert_eq!(frames[0].valid_count(), 10_000);
}

#[test]
fn a_late_packet_is_dropped_and_counted() {
    let mut s = synthetic_stream(150, &[]);
    let late = s.remove(50);
    s.push(late); // packet 50 (frame 0) arrives after frame 1 started
    let (frames, tally) = assemble(&s);
    assert_eq!(frames[0].points.len(), 99 * 100);
    assert_eq!(tally.late, 1);
}
