//! Random and mutated bytes never panic the Ouster decoders (and never produce a frame with
//! out-of-range contents); real packets with one flipped byte are rejected or decoded, never
//! crash. The fuzz targets (drivers/fuzz) search the same space for longer.

use minenav_drivers::ouster::packet::LidarPacket;
use minenav_drivers::ouster::pcap::UdpPcapReader;
use minenav_drivers::ouster::{FrameAssembler, SensorInfo};
use proptest::prelude::*;
use std::path::PathBuf;
use std::sync::OnceLock;

fn data(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../shared/data/ouster")
        .join(name)
}

struct Fixture {
    info: SensorInfo,
    packets: Vec<Vec<u8>>,
}

fn fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        let info = SensorInfo::from_file(&data("crc_test.json")).unwrap();
        let mut r =
            UdpPcapReader::new(std::fs::File::open(data("crc_test.pcap")).unwrap()).unwrap();
        let mut buf = Vec::new();
        let mut packets = Vec::new();
        while let Some(m) = r.next_into(&mut buf).unwrap() {
            if m.dst.port() == 7502 {
                packets.push(buf.clone());
            }
        }
        Fixture { info, packets }
    })
}

fn check_frames(asm: &mut FrameAssembler) {
    asm.flush();
    while let Some(f) = asm.next_frame() {
        assert_eq!(f.range_mm.len(), f.w * f.h);
        assert!(f.packets_received <= f.packets_expected);
        assert!(f.xyz.iter().all(|p| p.iter().all(|v| v.is_finite())));
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn random_payloads_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..9000)) {
        let fx = fixture();
        let fmt = fx.info.profile.format(fx.info.pixels_per_column, fx.info.columns_per_packet);
        let _ = LidarPacket::parse(&fmt, &bytes);
        let mut asm = FrameAssembler::new(&fx.info, true);
        asm.push(&bytes, 0);
        check_frames(&mut asm);
    }

    #[test]
    fn mutated_real_packets_never_panic(
        which in 0usize..34,
        edits in proptest::collection::vec((any::<usize>(), any::<u8>()), 1..8),
        cut in proptest::option::of(any::<usize>()),
    ) {
        let fx = fixture();
        let mut p = fx.packets[which].clone();
        for (at, v) in edits {
            let n = p.len();
            p[at % n] = v;
        }
        if let Some(c) = cut {
            p.truncate(c % (p.len() + 1));
        }
        let mut asm = FrameAssembler::new(&fx.info, true);
        for q in &fx.packets[..which] {
            asm.push(q, 0);
        }
        asm.push(&p, 0);
        let tally = asm.take_tally();
        // Every packet is accounted for: decoded, or counted as bad.
        prop_assert_eq!(tally.frames_good + tally.bad_crc + tally.bad_frame + tally.late, which as u64 + 1);
        check_frames(&mut asm);
    }

    #[test]
    fn random_pcap_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..4000)) {
        if let Ok(mut r) = UdpPcapReader::new(&bytes[..]) {
            let mut buf = Vec::new();
            while let Ok(Some(_)) = r.next_into(&mut buf) {}
        }
    }

    #[test]
    fn mutated_pcap_never_panics(edits in proptest::collection::vec((any::<usize>(), any::<u8>()), 1..16)) {
        let mut bytes = std::fs::read(data("OS-1-32-G_v2.1.1_1024x10.pcap")).unwrap();
        bytes.truncate(30_000);
        for (at, v) in edits {
            let n = bytes.len();
            bytes[at % n] = v;
        }
        if let Ok(mut r) = UdpPcapReader::new(&bytes[..]) {
            let mut buf = Vec::new();
            while let Ok(Some(_)) = r.next_into(&mut buf) {}
        }
    }

    #[test]
    fn random_metadata_never_panics(text in "\\PC{0,300}") {
        let _ = SensorInfo::from_json_str(&text);
    }
}
