//! Random bytes, as a message or as a whole file, never panic the log reader.

use minenav::log::cdr::CdrWriter;
use minenav::log::{LogReader, LogWriter, msgs, pointcloud};
use minenav::sensors::{ImuSample, LidarPoint, LidarScan, Measurement, WheelTicks};
use nalgebra::Vector3;
use proptest::prelude::*;

fn decode_all(bytes: &[u8]) {
    let _ = msgs::read_imu(bytes);
    let _ = msgs::read_wheel(bytes);
    let _ = msgs::read_beacon(bytes);
    let _ = msgs::read_gnss(bytes);
    let _ = msgs::read_truth(bytes);
    let _ = pointcloud::read_point_cloud(bytes, "x");
}

fn valid_cloud() -> Vec<u8> {
    let scan = LidarScan {
        t: 1_700_000_000_000_000_000,
        sensor: "front".into(),
        points: (0..8)
            .map(|i| LidarPoint {
                x: i as f32,
                y: 1.0,
                z: 2.0,
                intensity: 3.0,
                t_offset_ns: i * 10,
                ring: i as u16,
            })
            .collect(),
    };
    let mut buf = Vec::new();
    pointcloud::write_point_cloud(&mut CdrWriter::new(&mut buf), &scan).unwrap();
    buf
}

fn valid_imu() -> Vec<u8> {
    let mut buf = Vec::new();
    let m = ImuSample {
        t: 5,
        gyro: Vector3::new(1.0, 2.0, 3.0),
        accel: Vector3::new(4.0, 5.0, 6.0),
    };
    msgs::write_imu(&mut CdrWriter::new(&mut buf), &m, "imu").unwrap();
    buf
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]

    #[test]
    fn random_bytes_never_panic(mut bytes in proptest::collection::vec(any::<u8>(), 0..400)) {
        decode_all(&bytes);
        // Also with a valid encapsulation header, so the field decoders are reached.
        if bytes.len() >= 4 {
            bytes[..4].copy_from_slice(&[0, 1, 0, 0]);
            decode_all(&bytes);
        }
    }

    /// Valid messages with a few bytes overwritten: lengths, counts, offsets and datatypes
    /// get wild values, which is where a careless decoder indexes out of bounds.
    #[test]
    fn corrupted_valid_messages_never_panic(
        edits in proptest::collection::vec((any::<usize>(), any::<u8>()), 1..6),
        cut in any::<usize>(),
    ) {
        for mut msg in [valid_cloud(), valid_imu()] {
            for &(at, value) in &edits {
                let i = at % msg.len();
                msg[i] = value;
            }
            decode_all(&msg);
            let keep = cut % (msg.len() + 1);
            decode_all(&msg[..keep]);
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    /// A real log with bytes overwritten: the reader yields messages and at most one error.
    #[test]
    fn corrupted_log_files_never_panic(
        edits in proptest::collection::vec((any::<usize>(), any::<u8>()), 1..8),
    ) {
        let mut sink = std::io::Cursor::new(Vec::new());
        {
            let mut w = LogWriter::new(&mut sink).unwrap();
            for i in 0..20 {
                w.write(&Measurement::Wheel(WheelTicks { t: 1_000 + i, left: i, right: -i })).unwrap();
            }
            w.finish().unwrap();
        }
        let mut bytes = sink.into_inner();
        for &(at, value) in &edits {
            let i = at % bytes.len();
            bytes[i] = value;
        }
        let path = std::env::temp_dir().join(format!("minenav-{}-fuzz-{:?}.mcap",
            std::process::id(), std::thread::current().id()));
        std::fs::write(&path, &bytes).unwrap();
        if let Ok(reader) = LogReader::open(&path) {
            if let Ok(messages) = reader.messages() {
                let errors = messages.filter(|m| m.is_err()).count();
                prop_assert!(errors <= 1);
            }
            if let Ok(messages) = reader.messages_by_log_time() {
                let errors = messages.filter(|m| m.is_err()).count();
                prop_assert!(errors <= 1);
            }
            let _ = reader.summary();
        }
        std::fs::remove_file(&path).unwrap();
    }
}
