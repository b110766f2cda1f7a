//! Logs and clouds from other producers: PointCloud2 layouts of other drivers, unknown
//! topics, wrong types and undecodable messages are read or rejected with counts, never panics.

use std::collections::BTreeMap;
use std::path::PathBuf;

use minenav::log::cdr::CdrWriter;
use minenav::log::msgs::write_header;
use minenav::log::pointcloud::{datatype, read_point_cloud};
use minenav::log::{LogReader, schema};
use minenav::sensors::Measurement;

const STAMP: i64 = 1_714_000_000_500_000_000;

struct FieldSpec {
    name: &'static str,
    offset: u32,
    datatype: u8,
}

/// A PointCloud2 as another driver would write it: `points` are pre-encoded records of
/// `point_step` bytes laid out in `height` rows of `row_step` bytes.
fn cloud(
    fields: &[FieldSpec],
    big_endian: bool,
    point_step: u32,
    height: u32,
    width: u32,
    row_step: u32,
    data: &[u8],
) -> Vec<u8> {
    let mut buf = Vec::new();
    let mut w = CdrWriter::new(&mut buf);
    write_header(&mut w, STAMP, "os_sensor").unwrap();
    w.u32(height);
    w.u32(width);
    w.u32(fields.len() as u32);
    for f in fields {
        w.string(f.name).unwrap();
        w.u32(f.offset);
        w.u8(f.datatype);
        w.u32(1);
    }
    w.bool(big_endian);
    w.u32(point_step);
    w.u32(row_step);
    w.byte_sequence_start(data.len())
        .unwrap()
        .extend_from_slice(data);
    w.bool(false);
    buf
}

/// Hesai-like: big-endian, FLOAT64 xyz, UINT16 intensity, FLOAT64 `timestamp` in absolute
/// seconds, point_step 40 with padding, 2 rows with 8 bytes of row padding, one NaN point.
#[test]
fn float64_big_endian_absolute_seconds_with_padding() {
    let fields = [
        FieldSpec {
            name: "x",
            offset: 0,
            datatype: datatype::FLOAT64,
        },
        FieldSpec {
            name: "y",
            offset: 8,
            datatype: datatype::FLOAT64,
        },
        FieldSpec {
            name: "z",
            offset: 16,
            datatype: datatype::FLOAT64,
        },
        FieldSpec {
            name: "intensity",
            offset: 24,
            datatype: datatype::UINT16,
        },
        FieldSpec {
            name: "timestamp",
            offset: 28,
            datatype: datatype::FLOAT64,
        },
    ];
    let (point_step, width, height, row_step) = (40usize, 2usize, 2usize, 88usize);
    let mut data = vec![0xAAu8; row_step * height];
    let stamp_s = STAMP as f64 * 1e-9;
    // (x, y, z, intensity, time after stamp in s)
    let pts = [
        (1.0, 2.0, 3.0, 100u16, 0.0),
        (f64::NAN, 0.0, 0.0, 5, 0.01),
        (-4.5, 0.25, 8.0, 65535, 0.02),
        (7.0, -7.0, 0.5, 0, 0.03),
    ];
    for (i, &(x, y, z, intensity, dt)) in pts.iter().enumerate() {
        let base = (i / width) * row_step + (i % width) * point_step;
        let p = &mut data[base..base + point_step];
        p[0..8].copy_from_slice(&f64::to_be_bytes(x));
        p[8..16].copy_from_slice(&f64::to_be_bytes(y));
        p[16..24].copy_from_slice(&f64::to_be_bytes(z));
        p[24..26].copy_from_slice(&intensity.to_be_bytes());
        p[28..36].copy_from_slice(&(stamp_s + dt).to_be_bytes());
    }
    let msg = cloud(&fields, true, 40, 2, 2, 88, &data);
    let (scan, rejected) = read_point_cloud(&msg, "front").unwrap();
    assert_eq!(rejected.non_finite, 1);
    assert_eq!(scan.sensor, "front");
    assert_eq!(scan.points.len(), 3);
    let p = scan.points[1];
    assert_eq!(
        (p.x, p.y, p.z, p.intensity, p.ring),
        (-4.5, 0.25, 8.0, 65535.0, 0)
    );
    // Absolute f64 seconds near 1.7e9 s carry ~0.24 µs resolution: compare absolute times.
    for (p, dt_ms) in scan.points.iter().zip([0i64, 20, 30]) {
        let err = scan.t + p.t_offset_ns as i64 - (STAMP + dt_ms * 1_000_000);
        assert!(err.abs() < 300, "{err} ns off at {dt_ms} ms");
    }
    assert!((scan.t - STAMP).abs() < 300);
}

/// Velodyne-like: FLOAT32 `time` relative seconds, negative (stamp = end of sweep), UINT8
/// intensity, `ring` UINT16; the scan time moves to its earliest point.
#[test]
fn relative_negative_times_rebase_the_scan() {
    let fields = [
        FieldSpec {
            name: "x",
            offset: 0,
            datatype: datatype::FLOAT32,
        },
        FieldSpec {
            name: "y",
            offset: 4,
            datatype: datatype::FLOAT32,
        },
        FieldSpec {
            name: "z",
            offset: 8,
            datatype: datatype::FLOAT32,
        },
        FieldSpec {
            name: "intensity",
            offset: 12,
            datatype: datatype::UINT8,
        },
        FieldSpec {
            name: "ring",
            offset: 14,
            datatype: datatype::UINT16,
        },
        FieldSpec {
            name: "time",
            offset: 16,
            datatype: datatype::FLOAT32,
        },
    ];
    let mut data = Vec::new();
    for (i, time) in [-0.1f32, -0.05, 0.0].iter().enumerate() {
        let mut p = [0u8; 20];
        p[0..4].copy_from_slice(&(1.0f32 + i as f32).to_le_bytes());
        p[12] = 200;
        p[14..16].copy_from_slice(&(i as u16 + 3).to_le_bytes());
        p[16..20].copy_from_slice(&time.to_le_bytes());
        data.extend_from_slice(&p);
    }
    data.extend_from_slice(&[0u8; 20]); // an Ouster-style "no return" at the origin
    let msg = cloud(&fields, false, 20, 1, 4, 80, &data);
    let (scan, rejected) = read_point_cloud(&msg, "v").unwrap();
    assert_eq!(rejected.no_return, 1);
    // f32 −0.1 s is −100000001.49 ns.
    assert_eq!(scan.t, STAMP - 100_000_001);
    let offsets: Vec<u32> = scan.points.iter().map(|p| p.t_offset_ns).collect();
    assert_eq!(offsets, vec![0, 50_000_000, 100_000_001]);
    assert_eq!(scan.points[2].ring, 5);
    assert_eq!(scan.points[0].intensity, 200.0);
}

#[test]
fn clouds_that_lie_about_their_size_are_errors() {
    let fields = [
        FieldSpec {
            name: "x",
            offset: 0,
            datatype: datatype::FLOAT32,
        },
        FieldSpec {
            name: "y",
            offset: 4,
            datatype: datatype::FLOAT32,
        },
        FieldSpec {
            name: "z",
            offset: 8,
            datatype: datatype::FLOAT32,
        },
    ];
    // 10 points claimed, 2 present.
    let msg = cloud(&fields, false, 12, 1, 10, 120, &[0u8; 24]);
    let err = read_point_cloud(&msg, "a").unwrap_err().to_string();
    assert!(err.contains("need 120 bytes"), "{err}");
    // A field beyond point_step.
    let msg = cloud(&fields, false, 8, 1, 1, 8, &[0u8; 8]);
    assert!(
        read_point_cloud(&msg, "a")
            .unwrap_err()
            .to_string()
            .contains("overruns")
    );
    // No z.
    let msg = cloud(&fields[..2], false, 12, 1, 1, 12, &[0u8; 12]);
    assert!(
        read_point_cloud(&msg, "a")
            .unwrap_err()
            .to_string()
            .contains("`z`")
    );
    // Rows without points but with a huge row_step: empty, not an out-of-bounds slice.
    let msg = cloud(&fields, false, 12, 5, 0, 1_000_000, &[]);
    assert!(read_point_cloud(&msg, "a").unwrap().0.points.is_empty());
    // x as INT32.
    let bad = [FieldSpec {
        name: "x",
        offset: 0,
        datatype: datatype::INT32,
    }];
    let msg = cloud(&bad, false, 12, 1, 1, 12, &[0u8; 12]);
    assert!(
        read_point_cloud(&msg, "a")
            .unwrap_err()
            .to_string()
            .contains("datatype 5")
    );
}

fn temp_path(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("minenav-{}-{name}.mcap", std::process::id()))
}

/// A log by "another program", written with the mcap crate directly: our topics plus an
/// unknown one, one topic with the wrong type, and a message that does not decode.
#[test]
fn foreign_log_rejections_are_counted_per_topic() {
    let path = temp_path("foreign");
    {
        let file = std::io::BufWriter::new(std::fs::File::create(&path).unwrap());
        let mut w = mcap::Writer::new(file).unwrap();
        let qos = BTreeMap::new();
        let imu_schema = w
            .add_schema(
                schema::IMU.name,
                "ros2msg",
                schema::full_definition(&schema::IMU).as_bytes(),
            )
            .unwrap();
        let imu = w.add_channel(imu_schema, "/imu", "cdr", &qos).unwrap();
        let other_schema = w
            .add_schema("std_msgs/msg/String", "ros2msg", b"string data\n")
            .unwrap();
        let chatter = w
            .add_channel(other_schema, "/chatter", "cdr", &qos)
            .unwrap();
        let wrong = w
            .add_channel(other_schema, "/wheel/ticks", "cdr", &qos)
            .unwrap();

        let mut good = Vec::new();
        minenav::log::msgs::write_imu(
            &mut CdrWriter::new(&mut good),
            &minenav::sensors::ImuSample {
                t: STAMP,
                gyro: nalgebra::Vector3::new(0.0, 0.0, 1.0),
                accel: nalgebra::Vector3::new(0.0, 0.0, 9.8),
            },
            "imu",
        )
        .unwrap();
        let send = |w: &mut mcap::Writer<_>, channel_id, t: u64, data: &[u8]| {
            let header = mcap::records::MessageHeader {
                channel_id,
                sequence: 0,
                log_time: t,
                publish_time: t,
            };
            w.write_to_known_channel(&header, data).unwrap();
        };
        let t = STAMP as u64;
        send(&mut w, imu, t, &good);
        for i in 0..3 {
            send(
                &mut w,
                chatter,
                t + i,
                &[0, 1, 0, 0, 3, 0, 0, 0, b'h', b'i', 0],
            );
        }
        send(&mut w, wrong, t + 5, &[0, 1, 0, 0]);
        send(&mut w, imu, t + 6, &good[..good.len() - 8]); // cut short: does not decode
        send(&mut w, imu, t + 7, &good);
        w.finish().unwrap();
    }
    let reader = LogReader::open(&path).unwrap();
    let mut messages = reader.messages().unwrap();
    let read: Vec<_> = messages.by_ref().map(|m| m.unwrap()).collect();
    assert_eq!(read.len(), 2);
    assert!(
        read.iter()
            .all(|m| matches!(m.measurement, Measurement::Imu(_)))
    );
    assert_eq!(read[1].log_time, STAMP + 7);
    let stats = messages.stats();
    assert_eq!(
        (stats.topics["/imu"].decoded, stats.topics["/imu"].failed),
        (2, 1)
    );
    assert_eq!(stats.topics["/chatter"].skipped, 3);
    assert_eq!(stats.topics["/wheel/ticks"].skipped, 1);
    std::fs::remove_file(path).unwrap();
}
