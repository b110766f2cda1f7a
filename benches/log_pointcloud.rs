//! Sensor log throughput on its heaviest traffic: 10 PointCloud2 sweeps of 131,072 points
//! (an OS1-128 at 1024 columns), 24 bytes a point.
//!
//! `cargo bench --bench log_pointcloud`. Groups:
//! - `log_file`: LogWriter → file (CDR + zstd chunks + index) and LogReader → scans.
//! - `cdr_only`: PointCloud2 encode/decode in memory, to separate CDR from MCAP/zstd/I/O.
//!
//! Each is reported twice, as points/s and as MB/s of point data (131,072 × 24 B a scan).

use std::hint::black_box;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use minenav::log::cdr::CdrWriter;
use minenav::log::{LogReader, LogWriter, pointcloud};
use minenav::sensors::{LidarPoint, LidarScan, Measurement};

const POINTS: usize = 131_072;
const SCANS: usize = 10;
const BEAMS: usize = 128;

/// A plausible sweep in a roadway: ranges 1–6 m with wall relief, a 100 ms sweep, intensity
/// and ring like a real sensor, so that zstd sees realistic (not constant) data.
fn sweep(k: usize) -> LidarScan {
    let columns = POINTS / BEAMS;
    let mut points = Vec::with_capacity(POINTS);
    let mut seed = 0x9E37_79B9_7F4A_7C15u64 ^ k as u64;
    for c in 0..columns {
        let az = c as f32 / columns as f32 * std::f32::consts::TAU;
        for b in 0..BEAMS {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            let noise = (seed >> 40) as f32 / (1u64 << 24) as f32 - 0.5;
            let el = (b as f32 / (BEAMS - 1) as f32 - 0.5) * 45f32.to_radians();
            let range = 2.5 + 1.5 * (az * 2.0).cos().abs() + 0.02 * noise;
            points.push(LidarPoint {
                x: range * el.cos() * az.cos(),
                y: range * el.cos() * az.sin(),
                z: range * el.sin(),
                intensity: 20.0 + 30.0 * (noise + 0.5),
                t_offset_ns: (c * 100_000_000 / columns) as u32,
                ring: b as u16,
            });
        }
    }
    LidarScan {
        t: 1_714_000_000_000_000_000 + k as i64 * 100_000_000,
        sensor: "front".into(),
        points,
    }
}

fn bench(c: &mut Criterion) {
    let scans: Vec<Measurement> = (0..SCANS).map(|k| Measurement::Lidar(sweep(k))).collect();
    let path = std::env::temp_dir().join(format!("minenav-bench-{}.mcap", std::process::id()));
    let total_points = (SCANS * POINTS) as u64;
    let total_bytes = total_points * pointcloud::POINT_STEP as u64;

    let write_file = || {
        let mut w = LogWriter::create(&path).unwrap();
        for m in &scans {
            w.write(m).unwrap();
        }
        w.finish().unwrap();
    };
    let read_file = || {
        let reader = LogReader::open(&path).unwrap();
        let mut n = 0;
        for m in reader.messages().unwrap() {
            if let Measurement::Lidar(s) = m.unwrap().measurement {
                n += s.points.len();
            }
        }
        assert_eq!(n, SCANS * POINTS);
    };

    let mut encoded: Vec<Vec<u8>> = Vec::new();
    for m in &scans {
        if let Measurement::Lidar(s) = m {
            let mut buf = Vec::new();
            pointcloud::write_point_cloud(&mut CdrWriter::new(&mut buf), s).unwrap();
            encoded.push(buf);
        }
    }
    let mut buf = Vec::new();

    for (unit, throughput) in [
        ("points", Throughput::Elements(total_points)),
        ("bytes", Throughput::Bytes(total_bytes)),
    ] {
        let mut g = c.benchmark_group(format!("log_file/{unit}"));
        g.sample_size(10).throughput(throughput.clone());
        g.bench_function("write_10_scans", |b| b.iter(write_file));
        write_file();
        g.bench_function("read_10_scans", |b| b.iter(read_file));
        g.finish();

        let mut g = c.benchmark_group(format!("cdr_only/{unit}"));
        g.sample_size(20).throughput(throughput);
        g.bench_function("encode_10_scans", |b| {
            b.iter(|| {
                for m in &scans {
                    if let Measurement::Lidar(s) = m {
                        pointcloud::write_point_cloud(&mut CdrWriter::new(&mut buf), s).unwrap();
                        black_box(buf.len());
                    }
                }
            })
        });
        g.bench_function("decode_10_scans", |b| {
            b.iter(|| {
                for e in &encoded {
                    black_box(pointcloud::read_point_cloud(e, "front").unwrap());
                }
            })
        });
        g.finish();
    }
    let size = std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0);
    eprintln!(
        "log file: {size} bytes for {total_bytes} bytes of points (zstd ratio {:.2})",
        total_bytes as f64 / size.max(1) as f64
    );
    let _ = std::fs::remove_file(&path);
}

criterion_group!(benches, bench);
criterion_main!(benches);
