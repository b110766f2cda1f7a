//! Time per IMU sample: nominal state (mechanization) + 22×22 covariance propagation, and the
//! estimator's whole per-sample path. Target (issue 3): ≤ 5 µs per sample on the 2-core machine.

use criterion::{Criterion, criterion_group, criterion_main};
use minenav::config::{ImuConfig, WheelConfig};
use minenav::earth::{EnuFrame, Geodetic};
use minenav::filter::{Cov, Eskf, ProcessNoise, State};
use minenav::ins::Mechanization;
use minenav::math::so3;
use minenav::sensors::ImuSample;
use nalgebra::Vector3;
use std::hint::black_box;

fn propagation(c: &mut Criterion) {
    let frame = EnuFrame::new(Geodetic::from_degrees(39.0, 110.0, 1200.0));
    let mech = Mechanization::new(frame, true);
    let x = State::new(
        Vector3::new(10.0, 20.0, -3.0),
        so3::exp(&Vector3::new(0.01, 0.02, 1.0)),
        Vector3::new(2.5, 1.0, 0.0),
    );
    let noise = ProcessNoise::from_config(
        &ImuConfig::default(),
        &WheelConfig::default(),
        &minenav::lidar::OdometryConfig::default(),
    );
    let mut eskf = Eskf::new(x, Cov::identity() * 1e-4, mech, noise);
    let mut k = 0i64;
    let sample = |k: i64| ImuSample {
        t: k * 10_000_000,
        gyro: Vector3::new(0.001 * (k % 7) as f64, -0.002, 0.3),
        accel: Vector3::new(0.2, 0.05 * (k % 3) as f64, 9.81),
    };
    c.bench_function("imu_propagation_nominal_and_covariance", |b| {
        b.iter(|| {
            let (s0, s1) = (sample(k), sample(k + 1));
            k += 1;
            // Keep the vehicle where a vehicle is: millions of iterations of a constant input
            // would otherwise accelerate it to orbital speeds (covariance keeps evolving).
            eskf.x = x;
            eskf.propagate(black_box(&s0), black_box(&s1));
        })
    });
    c.bench_function("imu_mechanization_nominal_only", |b| {
        let inc = minenav::ins::ImuIncrement {
            dt: 0.01,
            w0: Vector3::new(0.001, -0.002, 0.3),
            w1: Vector3::new(0.002, -0.002, 0.31),
            f0: Vector3::new(0.2, 0.05, 9.81),
            f1: Vector3::new(0.21, 0.04, 9.8),
        };
        let s = x.nav;
        let mech = eskf.mechanization().clone();
        b.iter(|| mech.propagate(black_box(&s), black_box(&inc)))
    });
}

criterion_group!(benches, propagation);
criterion_main!(benches);
