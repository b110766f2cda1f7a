//! Sensor log: every measurement type survives LogWriter → file → LogReader bit for bit; the
//! reader's orders, summary and rejection counters report what is in the file.

use std::collections::BTreeMap;
use std::io::Cursor;
use std::path::PathBuf;

use minenav::log::{LogReader, LogWriter, topic};
use minenav::sensors::{
    GnssFix, ImuSample, LidarPoint, LidarScan, Measurement, TargetBeacon, TruthPose, WheelTicks,
};
use nalgebra::{UnitQuaternion, Vector3};

const T0: i64 = 1_714_000_000_123_456_789;

fn temp_path(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("minenav-{}-{name}.mcap", std::process::id()))
}

fn scan(sensor: &str, t: i64, n: usize) -> LidarScan {
    let points = (0..n)
        .map(|i| LidarPoint {
            x: 1.0 + i as f32 * 0.25,
            y: -2.0 - i as f32 * 0.5,
            z: 0.125 * i as f32,
            intensity: 10.0 * i as f32,
            t_offset_ns: 1_000 * i as u32,
            ring: (i % 128) as u16,
        })
        .collect();
    LidarScan {
        t,
        sensor: sensor.to_string(),
        points,
    }
}

/// One of every type, in time order; the scan's receive time (its last point) is later than
/// the IMU sample written after it.
fn sample_measurements() -> Vec<Measurement> {
    vec![
        Measurement::Imu(ImuSample {
            t: T0,
            gyro: Vector3::new(1e-5, -2.5e-5, 7.292115e-5),
            accel: Vector3::new(0.01, -0.02, 9.79),
        }),
        Measurement::Lidar(scan("front", T0 + 1_000, 50)),
        Measurement::Imu(ImuSample {
            t: T0 + 10_000,
            gyro: Vector3::new(0.1, 0.2, 0.3),
            accel: Vector3::new(-1.0, 2.0, 9.8),
        }),
        Measurement::Wheel(WheelTicks {
            t: T0 + 20_000,
            left: -5_000_000_000,
            right: 123_456,
        }),
        Measurement::Beacon(TargetBeacon {
            t: T0 + 30_000,
            id: 7,
            latitude_deg: 39.912_345_678_9,
            longitude_deg: 116.398_765_432_1,
            height_m: -312.25,
            rssi_dbm: -71.5,
        }),
        Measurement::Gnss(GnssFix {
            t: T0 + 40_000,
            status: 2,
            latitude_deg: 39.9,
            longitude_deg: 116.4,
            altitude_m: 55.5,
            position_covariance: [0.01, 0.0, 0.0, 0.0, 0.02, 0.0, 0.0, 0.0, 0.09],
            position_covariance_type: 2,
        }),
        Measurement::Truth(TruthPose {
            t: T0 + 50_000,
            p_g_i: Vector3::new(12.5, -3.25, -300.0),
            q_g_i: UnitQuaternion::from_euler_angles(0.1, -0.2, 2.9),
        }),
        Measurement::Lidar(scan("rear", T0 + 60_000, 3)),
    ]
}

fn write_log(name: &str, ms: &[Measurement]) -> PathBuf {
    let path = temp_path(name);
    let mut w = LogWriter::create(&path).unwrap();
    for m in ms {
        w.write(m).unwrap();
    }
    w.finish().unwrap();
    path
}

#[test]
fn every_type_round_trips_in_file_order() {
    let written = sample_measurements();
    let path = write_log("roundtrip", &written);
    let reader = LogReader::open(&path).unwrap();
    let mut messages = reader.messages().unwrap();
    let read: Vec<_> = messages.by_ref().map(|m| m.unwrap()).collect();
    assert_eq!(read.len(), written.len());
    for (r, w) in read.iter().zip(&written) {
        match (&r.measurement, w) {
            // The quaternion is renormalised on reading: equal to the last ulp or two.
            (Measurement::Truth(a), Measurement::Truth(b)) => {
                assert_eq!((a.t, a.p_g_i), (b.t, b.p_g_i));
                assert!(a.q_g_i.angle_to(&b.q_g_i) < 1e-15);
            }
            _ => assert_eq!(&r.measurement, w),
        }
    }
    // log_time: measurement time, except a scan: its last point (49 µs after its start).
    assert_eq!(read[0].log_time, T0);
    assert_eq!(read[1].log_time, T0 + 1_000 + 49_000);
    assert_eq!(read[7].log_time, T0 + 60_000 + 2_000);
    let stats = messages.stats();
    assert_eq!(stats.topics[topic::IMU].decoded, 2);
    assert_eq!(stats.topics["/lidar/front/points"].decoded, 1);
    assert!(
        stats
            .topics
            .values()
            .all(|t| t.failed == 0 && t.skipped == 0)
    );
    // Point (0,0,0) (i = 0 has x = 1, so none here) — nothing dropped.
    assert_eq!(stats.points, Default::default());
    std::fs::remove_file(path).unwrap();
}

#[test]
fn by_log_time_sorts_what_file_order_does_not() {
    let written = sample_measurements();
    let path = write_log("sorted", &written);
    let reader = LogReader::open(&path).unwrap();
    let file_order: Vec<i64> = reader
        .messages()
        .unwrap()
        .map(|m| m.unwrap().log_time)
        .collect();
    let sorted: Vec<_> = reader
        .messages_by_log_time()
        .unwrap()
        .map(|m| m.unwrap())
        .collect();
    let times: Vec<i64> = sorted.iter().map(|m| m.log_time).collect();
    assert!(
        file_order.windows(2).any(|w| w[0] > w[1]),
        "test needs disorder"
    );
    assert!(times.windows(2).all(|w| w[0] <= w[1]));
    let mut expected = file_order.clone();
    expected.sort();
    assert_eq!(times, expected);
    // The scan of "front" (received at T0+50 µs) now follows the wheel, beacon, GNSS fixes.
    assert!(matches!(sorted[1].measurement, Measurement::Imu(_)));
    assert!(matches!(sorted[5].measurement, Measurement::Lidar(_)));
    std::fs::remove_file(path).unwrap();
}

#[test]
fn summary_counts_topics_and_time_range() {
    let path = write_log("summary", &sample_measurements());
    let s = LogReader::open(&path).unwrap().summary().unwrap();
    assert!(s.from_index);
    assert_eq!(s.message_count, 8);
    assert_eq!(s.start, Some(T0));
    assert_eq!(s.end, Some(T0 + 62_000));
    let counts: BTreeMap<&str, u64> = s
        .topics
        .iter()
        .map(|(k, v)| (k.as_str(), v.messages))
        .collect();
    assert_eq!(
        counts,
        BTreeMap::from([
            ("/gnss/fix", 1),
            ("/imu", 2),
            ("/lidar/front/points", 1),
            ("/lidar/rear/points", 1),
            ("/truth/pose", 1),
            ("/uwb/beacon", 1),
            ("/wheel/ticks", 1),
        ])
    );
    assert_eq!(s.topics["/imu"].schema_name, "sensor_msgs/msg/Imu");
    std::fs::remove_file(path).unwrap();
}

#[test]
fn explicit_receive_time_is_kept() {
    let path = temp_path("received");
    let mut w = LogWriter::create(&path).unwrap();
    let m = Measurement::Wheel(WheelTicks {
        t: T0,
        left: 1,
        right: 2,
    });
    w.write_received(&m, T0 + 777).unwrap();
    w.finish().unwrap();
    let read: Vec<_> = LogReader::open(&path)
        .unwrap()
        .messages()
        .unwrap()
        .map(|m| m.unwrap())
        .collect();
    assert_eq!(read[0].log_time, T0 + 777);
    assert_eq!(read[0].measurement, m);
    std::fs::remove_file(path).unwrap();
}

#[test]
fn times_mcap_cannot_hold_are_errors_not_panics() {
    let mut w = LogWriter::new(Cursor::new(Vec::new())).unwrap();
    let before_1970 = Measurement::Wheel(WheelTicks {
        t: -5,
        left: 0,
        right: 0,
    });
    let err = w.write(&before_1970).unwrap_err();
    assert!(format!("{err:#}").contains("before 1970"), "{err:#}");
    let bad_name = Measurement::Lidar(scan("a/b", T0, 1));
    assert!(w.write(&bad_name).is_err());
    let past_2038 = Measurement::Wheel(WheelTicks {
        t: (i32::MAX as i64 + 1) * 1_000_000_000,
        left: 0,
        right: 0,
    });
    assert!(w.write(&past_2038).is_err());
    w.finish().unwrap();
}

#[test]
fn truncated_files_give_errors_not_panics() {
    let path = write_log("truncated-src", &sample_measurements());
    let bytes = std::fs::read(&path).unwrap();
    let cut_path = temp_path("truncated");
    let mut failures = 0;
    for cut in (0..bytes.len()).step_by(97).chain([bytes.len() - 1]) {
        std::fs::write(&cut_path, &bytes[..cut]).unwrap();
        let Ok(reader) = LogReader::open(&cut_path) else {
            failures += 1;
            continue;
        };
        let results: Vec<_> = match reader.messages() {
            Ok(m) => m.collect(),
            Err(_) => {
                failures += 1;
                continue;
            }
        };
        // Whatever is intact comes out, then exactly one error ends the iteration.
        let errors = results.iter().filter(|r| r.is_err()).count();
        assert_eq!(errors, 1, "cut at {cut} of {}", bytes.len());
        assert!(results.last().unwrap().is_err());
        assert!(results.len() - 1 <= 8);
        let msg = format!("{:#}", results.last().unwrap().as_ref().unwrap_err());
        assert!(msg.contains("damaged"), "{msg}");
        failures += 1;
        assert!(reader.messages_by_log_time().is_err() || reader.summary().is_err());
    }
    assert_eq!(failures, bytes.len().div_ceil(97) + 1);
    std::fs::remove_file(path).unwrap();
    std::fs::remove_file(cut_path).unwrap();
}

#[test]
fn not_an_mcap_is_an_error() {
    let path = temp_path("garbage");
    std::fs::write(&path, b"this is a text file, not a log\n").unwrap();
    let err = LogReader::open(&path).err().unwrap();
    assert!(format!("{err:#}").contains("not an MCAP"));
    std::fs::remove_file(path).unwrap();
    assert!(LogReader::open(&temp_path("does-not-exist")).is_err());
}

#[test]
fn write_scan_equals_write_of_the_measurement() {
    let s = scan("left", T0, 10);
    let a = temp_path("scan-a");
    let b = temp_path("scan-b");
    let mut w = LogWriter::create(&a).unwrap();
    w.write_scan(&s).unwrap();
    w.finish().unwrap();
    let mut w = LogWriter::create(&b).unwrap();
    w.write(&Measurement::Lidar(s.clone())).unwrap();
    w.finish().unwrap();
    assert_eq!(std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());
    let read: Vec<_> = LogReader::open(&a)
        .unwrap()
        .messages()
        .unwrap()
        .map(|m| m.unwrap())
        .collect();
    assert_eq!(read[0].measurement, Measurement::Lidar(s));
    assert_eq!(read[0].log_time, T0 + 9_000);
    std::fs::remove_file(a).unwrap();
    std::fs::remove_file(b).unwrap();
}
