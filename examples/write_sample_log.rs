//! Writes a small sensor log with every topic and known values, for tests in other languages
//! (tests/python/test_mcap_ros2.py decodes it with mcap-ros2-support and checks the values).
//!
//! Usage: cargo run --example write_sample_log -- PATH

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use minenav::log::LogWriter;
use minenav::sensors::{
    GnssFix, ImuSample, LidarPoint, LidarScan, Measurement, TargetBeacon, TruthPose, WheelTicks,
};
use nalgebra::{Quaternion, UnitQuaternion, Vector3};

/// 2024-04-25T00:00:00.5Z.
const T0: i64 = 1_714_003_200_500_000_000;
const MS: i64 = 1_000_000;

fn main() -> Result<()> {
    let mut args = std::env::args_os().skip(1);
    let (Some(path), None) = (args.next(), args.next()) else {
        bail!("usage: write_sample_log PATH");
    };
    let path = PathBuf::from(path);
    let mut log = LogWriter::create(&path)?;
    for m in sample() {
        log.write(&m)?;
    }
    log.finish()
        .with_context(|| format!("cannot finish {}", path.display()))?;
    Ok(())
}

/// The values the Python test expects; keep them in step with it.
fn sample() -> Vec<Measurement> {
    let mut out = Vec::new();
    for i in 0..3i64 {
        out.push(Measurement::Imu(ImuSample {
            t: T0 + 10 * MS * i,
            gyro: Vector3::new(0.001 * i as f64, -0.002, 7.292115e-5),
            accel: Vector3::new(0.01, 0.02 * i as f64, 9.80665),
        }));
    }
    out.push(Measurement::Wheel(WheelTicks {
        t: T0 + 50 * MS,
        left: 1024,
        right: -3,
    }));
    out.push(Measurement::Lidar(LidarScan {
        t: T0 + 60 * MS,
        sensor: "front".into(),
        points: (0..4)
            .map(|i| LidarPoint {
                x: 1.5 + i as f32,
                y: -0.25 * i as f32,
                z: 2.0,
                intensity: 100.0 + i as f32,
                t_offset_ns: 25_000 * i as u32,
                ring: 10 + i as u16,
            })
            .collect(),
    }));
    out.push(Measurement::Beacon(TargetBeacon {
        t: T0 + 70 * MS,
        id: 42,
        latitude_deg: 39.123456789,
        longitude_deg: 116.987654321,
        height_m: -250.5,
        rssi_dbm: -68.5,
    }));
    out.push(Measurement::Gnss(GnssFix {
        t: T0 + 80 * MS,
        status: 2,
        latitude_deg: 39.5,
        longitude_deg: 116.25,
        altitude_m: 48.75,
        position_covariance: [0.0004, 0.0, 0.0, 0.0, 0.0004, 0.0, 0.0, 0.0, 0.0025],
        position_covariance_type: 2,
    }));
    out.push(Measurement::Truth(TruthPose {
        t: T0 + 90 * MS,
        p_g_i: Vector3::new(10.0, -20.0, -300.5),
        // 90° about z: (w, x, y, z) = (√½, 0, 0, √½).
        q_g_i: UnitQuaternion::new_normalize(Quaternion::new(1.0, 0.0, 0.0, 1.0)),
    }));
    out
}
