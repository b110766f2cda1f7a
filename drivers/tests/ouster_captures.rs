//! The Ouster decoder against real captures (ouster-sdk's test pcaps, BSD-3; see
//! ../shared/data/SOURCES.md). The frame ids, pixel counts, range sums and the XYZ of pixel
//! (0, 0) are the vendor SDK's numbers from SOURCES.md; the other checks are physical (gravity,
//! frame period) or round trips through the encoder.

use minenav_drivers::clock::ClockConfig;
use minenav_drivers::ouster::imu::parse_imu;
use minenav_drivers::ouster::packet::{CrcStatus, LidarPacket};
use minenav_drivers::ouster::pcap::UdpPcapReader;
use minenav_drivers::ouster::{
    Footer, FrameAssembler, LidarFrame, LidarProfile, LidarSource, PacketEncoder, PcapLidarSource,
    SensorInfo,
};
use std::path::PathBuf;

fn data(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../shared/data/ouster")
        .join(name)
}

fn frames_of(
    pcap: &str,
    json: &str,
) -> (
    SensorInfo,
    Vec<LidarFrame>,
    minenav_drivers::health::HealthSnapshot,
) {
    let info = SensorInfo::from_file(&data(json)).unwrap();
    let asm = FrameAssembler::new(&info, true);
    let port = Some(info.udp_port_lidar.unwrap_or(7502));
    let mut src = PcapLidarSource::open(&data(pcap), port, asm, ClockConfig::default()).unwrap();
    let mut frames = Vec::new();
    while let Some(f) = src.next_frame().unwrap() {
        frames.push(f);
    }
    let h = src.health();
    (info, frames, h)
}

#[test]
fn os2_128_rng19_frame_matches_the_sdk() {
    let (_, frames, health) = frames_of(
        "OS-2-128-U1_v2.3.0_1024x10.pcap",
        "OS-2-128-U1_v2.3.0_1024x10.json",
    );
    assert_eq!(frames.len(), 1);
    let f = &frames[0];
    assert_eq!(f.frame_id, 1259);
    assert!(
        f.is_complete(),
        "{} of {} packets",
        f.packets_received,
        f.packets_expected
    );
    assert_eq!(f.valid_pixel_count(), 119_682);
    assert_eq!(f.range_sum_mm(), 2_210_930_148);
    let i = f.index(0, 0);
    assert_eq!(f.range_mm[i], 50_880);
    let [x, y, z] = f.xyz[i];
    let want = [-49.9531f32, 1.8050, 9.5748];
    for (got, want) in [x, y, z].iter().zip(want) {
        assert!(
            (got - want).abs() < 1e-3,
            "pixel (0,0) xyz {:?} vs SDK {:?}",
            [x, y, z],
            want
        );
    }
    assert_eq!(health.frames_good, 64);
    assert_eq!(
        (health.bad_crc, health.bad_frame, health.gaps, health.late),
        (0, 0, 0, 0)
    );
}

#[test]
fn os1_32_legacy_frame_matches_the_sdk() {
    let (_, frames, health) = frames_of(
        "OS-1-32-G_v2.1.1_1024x10.pcap",
        "OS-1-32-G_v2.1.1_1024x10.json",
    );
    assert_eq!(frames.len(), 1);
    let f = &frames[0];
    assert_eq!(f.frame_id, 638);
    assert!(f.is_complete());
    assert_eq!(f.valid_pixel_count(), 27_310);
    assert_eq!(f.range_sum_mm(), 484_039_339);
    assert_eq!(health.frames_good, 64);
}

/// (destination port, payload) of every UDP datagram in a capture.
fn datagrams(pcap: &str) -> Vec<(u16, Vec<u8>)> {
    let file = std::fs::File::open(data(pcap)).unwrap();
    let mut r = UdpPcapReader::new(std::io::BufReader::new(file)).unwrap();
    let mut buf = Vec::new();
    let mut out = Vec::new();
    while let Some(meta) = r.next_into(&mut buf).unwrap() {
        out.push((meta.dst.port(), buf.clone()));
    }
    out
}

#[test]
fn fw3_capture_carries_valid_crc_on_every_packet() {
    let info = SensorInfo::from_file(&data("crc_test.json")).unwrap();
    let fmt = info
        .profile
        .format(info.pixels_per_column, info.columns_per_packet);
    let lidar: Vec<_> = datagrams("crc_test.pcap")
        .into_iter()
        .filter(|(p, _)| *p == 7502)
        .collect();
    assert_eq!(lidar.len(), 34);
    for (_, b) in &lidar {
        assert_eq!(LidarPacket::parse(&fmt, b).unwrap().crc, CrcStatus::Valid);
    }
    // v2.3.0 packets carry the placeholder: nothing to check, not an error.
    let info2 = SensorInfo::from_file(&data("OS-2-128-U1_v2.3.0_1024x10.json")).unwrap();
    let fmt2 = info2.profile.format(128, 16);
    let (_, b) = datagrams("OS-2-128-U1_v2.3.0_1024x10.pcap")
        .into_iter()
        .find(|(p, _)| *p == 7502)
        .unwrap();
    assert_eq!(
        LidarPacket::parse(&fmt2, &b).unwrap().crc,
        CrcStatus::Absent
    );
}

#[test]
fn a_flipped_bit_is_a_bad_crc_and_a_lost_packet() {
    let info = SensorInfo::from_file(&data("crc_test.json")).unwrap();
    let mut asm = FrameAssembler::new(&info, false);
    for (k, (_, mut b)) in datagrams("crc_test.pcap")
        .into_iter()
        .filter(|(p, _)| *p == 7502)
        .enumerate()
    {
        if k == 5 {
            b[1000] ^= 0x04; // one pixel bit of packet 5
        }
        asm.push(&b, 0);
    }
    asm.flush();
    let first = asm.next_frame().unwrap();
    assert_eq!(first.frame_id, 254);
    assert_eq!((first.packets_received, first.packets_expected), (31, 32));
    let tally = asm.take_tally();
    assert_eq!(tally.bad_crc, 1);
    assert_eq!(tally.frames_good, 33);
    // 1 lost in frame 254, 30 never sent of frame 255 (the capture stops).
    assert_eq!(tally.gaps, 31);
    assert_eq!(asm.stats().frames_partial, 2);
}

#[test]
fn low_bandwidth_capture_is_three_consecutive_complete_frames() {
    let (_, frames, health) = frames_of(
        "OS-1-128_v2.3.0_1024x10_lb_n3.pcap",
        "OS-1-128_v2.3.0_1024x10.json",
    );
    let ids: Vec<u16> = frames.iter().map(|f| f.frame_id).collect();
    assert_eq!(ids, [1795, 1796, 1797]);
    assert!(frames.iter().all(LidarFrame::is_complete));
    assert_eq!(frames[0].init_id, 7_109_750, "init id matches the metadata");
    // 1024×10: a turn is 100 ms, so consecutive frame starts are 100 ms ± 0.1 ms apart.
    for w in frames.windows(2) {
        let dt = w[1].start_time_ns().unwrap() - w[0].start_time_ns().unwrap();
        assert!(
            (dt as i64 - 100_000_000).abs() < 100_000,
            "frame period {dt} ns"
        );
        let dt_host = w[1].time_ns - w[0].time_ns;
        assert!(
            (dt_host - 100_000_000).abs() < 1_000_000,
            "host-clock period {dt_host} ns"
        );
    }
    // Per-point time: within a frame, columns are on average 100 ms / 1024 apart.
    let f = &frames[0];
    let mean = (f.col_timestamp_ns[1023] - f.col_timestamp_ns[0]) as f64 / 1023.0;
    assert!(
        (mean - 97_656.0).abs() < 200.0,
        "mean column spacing {mean} ns"
    );
    assert!(
        f.col_timestamp_ns.windows(2).all(|w| w[1] > w[0]),
        "column times increase"
    );
    assert_eq!(health.frames_good, 192);
}

#[test]
fn imu_packets_measure_gravity() {
    let imu: Vec<_> = datagrams("OS-2-128-U1_v2.3.0_1024x10.pcap")
        .into_iter()
        .filter(|(p, _)| *p == 7503)
        .collect();
    assert_eq!(imu.len(), 10);
    let samples: Vec<_> = imu.iter().map(|(_, b)| parse_imu(b).unwrap()).collect();
    for s in &samples {
        // The sensor sits on a vehicle: near 1 g, rates of a few deg/s.
        let g = s.accel_mps2.iter().map(|a| a * a).sum::<f64>().sqrt();
        assert!((g - 9.81).abs() < 0.5, "|f| = {g} m/s²");
        let w = s.gyro_radps.iter().map(|a| a * a).sum::<f64>().sqrt();
        assert!(w < 0.1, "|ω| = {w} rad/s");
        assert!(s.gyro_time_ns > s.accel_time_ns && s.accel_time_ns > s.sys_time_ns);
    }
    // 100 Hz IMU.
    for w in samples.windows(2) {
        assert_eq!(w[1].sys_time_ns - w[0].sys_time_ns, 10_000_000);
    }
}

#[test]
fn encoder_round_trips_every_capture() {
    for (pcap, json, footer) in [
        (
            "OS-2-128-U1_v2.3.0_1024x10.pcap",
            "OS-2-128-U1_v2.3.0_1024x10.json",
            Footer::Placeholder,
        ),
        (
            "OS-1-32-G_v2.1.1_1024x10.pcap",
            "OS-1-32-G_v2.1.1_1024x10.json",
            Footer::Placeholder,
        ),
        (
            "OS-1-128_v2.3.0_1024x10_lb_n3.pcap",
            "OS-1-128_v2.3.0_1024x10.json",
            Footer::Placeholder,
        ),
        ("crc_test.pcap", "crc_test.json", Footer::Crc64),
    ] {
        let (info, frames, _) = frames_of(pcap, json);
        let enc = PacketEncoder::new(&info, footer);
        let mut asm = FrameAssembler::new(&info, true);
        let mut packets = Vec::new();
        for f in &frames {
            packets.clear();
            enc.encode(f, &mut packets).unwrap();
            assert_eq!(packets.len(), info.packets_per_frame());
            for p in &packets {
                asm.push(p, f.host_time_ns);
            }
            asm.flush();
            let mut g = asm.next_frame().unwrap();
            assert_eq!(asm.take_tally().bad_crc, 0);
            g.time_ns = f.time_ns;
            // Packets of a partial frame that never came are sent with their columns invalid:
            // the counts differ, every decoded value agrees.
            g.packets_received = f.packets_received;
            assert_eq!(&g, f, "{pcap} frame {}", f.frame_id);
        }
    }
}

#[test]
fn encoder_reproduces_the_sensor_bytes() {
    // Re-encoding a decoded frame gives the sensor's own bytes except where the sensor set
    // bits the frame does not keep: header byte 12 (fw 3 alert flags, per packet; the CRC over
    // it then differs too) and, in RNG19, the top byte of the range word (flag bits ≥ 24).
    for (pcap, json, footer) in [
        ("crc_test.pcap", "crc_test.json", Footer::Crc64),
        (
            "OS-2-128-U1_v2.3.0_1024x10.pcap",
            "OS-2-128-U1_v2.3.0_1024x10.json",
            Footer::Placeholder,
        ),
    ] {
        let (info, frames, _) = frames_of(pcap, json);
        let fmt = info
            .profile
            .format(info.pixels_per_column, info.columns_per_packet);
        let enc = PacketEncoder::new(&info, footer);
        let mut packets = Vec::new();
        enc.encode(&frames[0], &mut packets).unwrap();
        let real: Vec<_> = datagrams(pcap)
            .into_iter()
            .filter(|(p, _)| *p == 7502)
            .map(|(_, b)| b)
            .collect();
        assert_eq!(packets.len(), info.packets_per_frame());
        let mut same = 0usize;
        for (ours, theirs) in packets.iter().zip(&real) {
            assert_eq!(ours.len(), theirs.len());
            let alert_differs = ours[12] != theirs[12];
            for (i, (a, b)) in ours.iter().zip(theirs).enumerate() {
                if a == b {
                    same += 1;
                    continue;
                }
                let in_footer = i >= ours.len() - 8;
                let in_pixels = i >= fmt.packet_header && i < ours.len() - 32;
                let range_top_byte = in_pixels && {
                    let in_col = (i - fmt.packet_header) % fmt.col_size;
                    in_col >= fmt.col_header && (in_col - fmt.col_header) % fmt.pixel_size == 3
                };
                let explained = i == 12
                    || (in_footer && alert_differs)
                    || (info.profile == LidarProfile::Rng19Rfl8Sig16Nir16 && range_top_byte);
                assert!(
                    explained,
                    "{pcap}: byte {i} differs: ours {a:#04x}, sensor {b:#04x}"
                );
            }
        }
        let total = packets.len() * packets[0].len();
        assert!(
            same as f64 > 0.99 * total as f64,
            "{pcap}: {same} of {total} bytes equal"
        );
    }
}

/// Payloads of the capture's lidar port, in order.
fn lidar_payloads(pcap: &str) -> Vec<Vec<u8>> {
    datagrams(pcap)
        .into_iter()
        .filter(|(p, _)| *p == 7502)
        .map(|(_, b)| b)
        .collect()
}

#[test]
fn packets_of_another_sensor_or_session_are_counted_and_dropped() {
    let json = "OS-2-128-U1_v2.3.0_1024x10.json";
    let packets = lidar_payloads("OS-2-128-U1_v2.3.0_1024x10.pcap");
    let genuine = SensorInfo::from_file(&data(json)).unwrap();
    // The genuine sensor: every packet taken.
    let mut asm = FrameAssembler::new(&genuine, false);
    for p in &packets {
        asm.push(p, 0);
    }
    assert_eq!(asm.stats().packets_foreign, 0);
    assert!(asm.next_frame().unwrap().is_complete());
    // The same bytes, but the metadata is another sensor's (serial): nothing gets through.
    let mut other_sn = genuine.clone();
    other_sn.prod_sn = "122246000293".into();
    let mut asm = FrameAssembler::new(&other_sn, false);
    for p in &packets {
        asm.push(p, 0);
    }
    asm.flush();
    assert!(asm.next_frame().is_none(), "no frame from a foreign sensor");
    assert_eq!(asm.stats().packets_foreign, packets.len() as u64);
    assert_eq!(asm.take_tally().bad_frame, packets.len() as u64);
    // Another session of the same sensor (the init id changes at every restart of the
    // sensor): adopted after ADOPT_AFTER packets, the rest of the frame gets through.
    let mut other_init = genuine.clone();
    other_init.init_id = genuine.init_id.map(|i| i ^ 1);
    let mut asm = FrameAssembler::new(&other_init, false);
    for p in &packets {
        asm.push(p, 0);
    }
    asm.flush();
    let held = u64::from(minenav_drivers::ouster::assembler::ADOPT_AFTER - 1);
    assert_eq!(asm.stats().packets_foreign, 0);
    assert_eq!((asm.stats().packets_reinit, asm.stats().reinits), (held, 1));
    let f = asm
        .next_frame()
        .expect("frames again after the re-initialisation");
    assert_eq!(f.packets_lost() as u64, held);
    // A forged packet (valid layout, wrong serial number in header bytes 7..12) among the
    // genuine ones is dropped alone; the frame still completes.
    let mut asm = FrameAssembler::new(&genuine, false);
    let mut forged = packets[3].clone();
    forged[7] ^= 0x01;
    asm.push(&forged, 0);
    for p in &packets {
        asm.push(p, 0);
    }
    assert_eq!(asm.stats().packets_foreign, 1);
    assert!(asm.next_frame().unwrap().is_complete());
}

#[test]
fn legacy_packets_carry_no_identity_to_check() {
    // LEGACY has no packet header: the metadata's serial number cannot be compared with
    // anything, and the source's sender-address check is what remains.
    let json = "OS-1-32-G_v2.1.1_1024x10.json";
    let mut info = SensorInfo::from_file(&data(json)).unwrap();
    info.prod_sn = "1".into();
    info.init_id = Some(1);
    let mut asm = FrameAssembler::new(&info, false);
    for p in &lidar_payloads("OS-1-32-G_v2.1.1_1024x10.pcap") {
        asm.push(p, 0);
    }
    assert_eq!(asm.stats().packets_foreign, 0);
    assert_eq!(asm.next_frame().unwrap().frame_id, 638);
}

#[test]
fn frames_built_for_the_sensor_pass_its_identity_check() {
    // What a simulator does: an empty frame for the sensor, some returns, encode, send.
    let info = SensorInfo::from_file(&data("OS-2-128-U1_v2.3.0_1024x10.json")).unwrap();
    let mut f = LidarFrame::for_sensor(&info, false);
    f.frame_id = 7;
    for col in 0..f.w {
        f.col_valid[col] = true;
        f.col_timestamp_ns[col] = 1_000_000 + col as u64 * 97_656;
        let i = f.index(5, col);
        f.range_mm[i] = 10_000;
    }
    let mut packets = Vec::new();
    PacketEncoder::new(&info, Footer::Crc64)
        .encode(&f, &mut packets)
        .unwrap();
    let mut asm = FrameAssembler::new(&info, false);
    for p in &packets {
        asm.push(p, 0);
    }
    assert_eq!(asm.stats().packets_foreign, 0);
    let g = asm.next_frame().unwrap();
    assert!(g.is_complete());
    assert_eq!(g.valid_pixel_count(), f.w);
    assert_eq!(g.prod_sn, info.prod_sn.parse::<u64>().unwrap());
}
