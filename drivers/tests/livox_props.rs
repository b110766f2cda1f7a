//! Random and mutated bytes never panic the Livox decoders.

use minenav_drivers::livox::LivoxAssembler;
use minenav_drivers::livox::control::{self, ControlFrame};
use minenav_drivers::livox::encode::{RawPoint, SampleMeta, encode_points};
use minenav_drivers::livox::packet::{DataType, parse};
use proptest::prelude::*;

fn sample_packet() -> Vec<u8> {
    let meta = SampleMeta {
        timestamp_ns: 1_000,
        time_interval_100ns: 100,
        udp_cnt: 1,
        frame_cnt: 0,
        time_type: 0,
    };
    let pts: Vec<_> = (0..96)
        .map(|i| RawPoint {
            xyz_m: [i as f64, 1.0, 2.0],
            reflectivity: 3,
            tag: 0,
        })
        .collect();
    encode_points(&meta, DataType::CartesianHigh, &pts).unwrap()
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(512))]

    #[test]
    fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..2000)) {
        if let Ok(p) = parse(&bytes, false) {
            let _ = p.points().count();
            let _ = p.imu();
        }
        let _ = ControlFrame::decode(&bytes);
        let mut a = LivoxAssembler::new(100_000_000, false);
        a.push(&bytes, 0);
        a.flush();
        while a.next_frame().is_some() {}
    }

    #[test]
    fn mutated_packets_never_panic(edits in proptest::collection::vec((any::<usize>(), any::<u8>()), 1..8)) {
        let mut b = sample_packet();
        for (at, v) in edits {
            let n = b.len();
            b[at % n] = v;
        }
        let mut a = LivoxAssembler::new(100_000_000, true);
        a.push(&sample_packet(), 0);
        a.push(&b, 0);
        let t = a.take_tally();
        prop_assert_eq!(t.frames_good + t.bad_crc + t.bad_frame + t.late, 2);
        a.flush();
        while let Some(f) = a.next_frame() {
            prop_assert!(f.points.iter().all(|p| p.x.is_finite()));
        }
    }

    #[test]
    fn mutated_control_frames_never_panic(edits in proptest::collection::vec((any::<usize>(), any::<u8>()), 1..8)) {
        let mut b = control::configure_streaming(7, "10.0.0.2".parse().unwrap(), 57000, Some(58000), false).encode();
        for (at, v) in edits {
            let n = b.len();
            b[at % n] = v;
        }
        if let Ok(f) = ControlFrame::decode(&b) {
            let _ = control::parse_param_ack(&f);
        }
    }
}
