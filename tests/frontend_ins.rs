//! Closed-form checks of the strapdown mechanization (the INS must not create motion out of the
//! Earth rate, gravity or Coriolis), and a noise-free moving case from the simulator.

use minenav::earth::{EnuFrame, Geodetic};
use minenav::ins::{ImuIncrement, Mechanization, NavState};
use minenav::math::so3;
use minenav::sim::{Scenario, imu::true_imu};
use nalgebra::{Matrix3, Rotation3, Vector3};

fn frame() -> EnuFrame {
    EnuFrame::new(Geodetic::from_degrees(39.0, 110.3, 1200.0))
}

fn step(
    mech: &Mechanization,
    s: &NavState,
    dt: f64,
    w0: Vector3<f64>,
    w1: Vector3<f64>,
    f0: Vector3<f64>,
    f1: Vector3<f64>,
) -> NavState {
    mech.propagate(s, &ImuIncrement { dt, w0, w1, f0, f1 })
}

#[test]
fn standing_still_for_an_hour_does_not_move() {
    let frame = frame();
    let mech = Mechanization::new(frame.clone(), true);
    // Away from the origin, so gravity is tilted by the curvature and the start is not special.
    let p0 = Vector3::new(1500.0, -800.0, -350.0);
    let r0 = Rotation3::from_euler_angles(-0.02, 0.03, 1.1).into_inner();
    let gyro = r0.transpose() * frame.earth_rate();
    let accel = r0.transpose() * -frame.gravity(&p0);
    let mut s = NavState {
        p: p0,
        r: r0,
        v: Vector3::zeros(),
    };
    let dt = 0.01;
    for _ in 0..360_000 {
        s = step(&mech, &s, dt, gyro, gyro, accel, accel);
    }
    let dp = (s.p - p0).norm();
    let dtheta = so3::log(&(r0.transpose() * s.r)).norm();
    println!(
        "1 h stationary: position drift {dp:.3e} m, attitude drift {dtheta:.3e} rad, |v| {:.3e} m/s",
        s.v.norm()
    );
    assert!(dp < 0.01, "position drift {dp} m");
    assert!(dtheta < 1e-6, "attitude drift {dtheta} rad");
}

#[test]
fn turning_in_place_keeps_position_and_integrates_heading_exactly() {
    let frame = frame();
    let mech = Mechanization::new(frame.clone(), true);
    let p0 = Vector3::new(-200.0, 300.0, -50.0);
    let rate = 0.5; // rad/s about the local vertical of G (z)
    let r_at = |t: f64| Rotation3::from_axis_angle(&Vector3::z_axis(), 0.4 + rate * t).into_inner();
    let g = frame.gravity(&p0);
    let imu_at = |t: f64| {
        let r = r_at(t);
        (
            Vector3::new(0.0, 0.0, rate) + r.transpose() * frame.earth_rate(),
            r.transpose() * -g,
        )
    };
    let mut s = NavState {
        p: p0,
        r: r_at(0.0),
        v: Vector3::zeros(),
    };
    let dt = 0.01;
    let n = 60_000; // 10 minutes, 477 turns
    for k in 0..n {
        let (w0, f0) = imu_at(k as f64 * dt);
        let (w1, f1) = imu_at((k + 1) as f64 * dt);
        s = step(&mech, &s, dt, w0, w1, f0, f1);
    }
    let dp = (s.p - p0).norm();
    let dtheta = so3::log(&(r_at(n as f64 * dt).transpose() * s.r)).norm();
    println!(
        "10 min turning at 0.5 rad/s: position drift {dp:.3e} m, attitude error {dtheta:.3e} rad"
    );
    // Rates sampled at instants and taken linear in between leave a third-order coning residual
    // here (the Earth rate turns in body axes at 0.5 rad/s): ≈ ω² |ω_ie,h| dt³ / 12 per step,
    // 1.2e-10 rad/s — 600× below the M-SINS gyro bias — which tilts gravity into ≈ 4 cm after
    // 10 minutes of uninterrupted spinning. The bounds hold that residual to its analytic size.
    assert!(dtheta < 1e-7, "attitude error {dtheta} rad");
    assert!(dp < 0.06, "position drift {dp} m");
}

#[test]
fn moving_in_the_simulated_roadway_closes_within_centimetres() {
    // The whole roadway-500m route (turns, slopes, stops), noise-free IMU, exact initial state.
    let scenario = Scenario::load("roadway-500m").unwrap();
    let motion = scenario.motion().unwrap();
    let frame = EnuFrame::new(scenario.origin());
    let mech = Mechanization::new(frame.clone(), true);
    let rate = scenario.spec.sensors.imu.rate_hz;
    let dt = 1.0 / rate;
    let n = (motion.duration_s() * rate) as usize;
    let s0 = motion.state_at(0.0);
    let mut s = NavState {
        p: s0.p,
        r: s0.rot,
        v: s0.v,
    };
    let (mut w0, mut f0) = true_imu(&motion, &frame, 0.0);
    let mut worst: f64 = 0.0;
    for k in 1..=n {
        let t = k as f64 * dt;
        let (w1, f1) = true_imu(&motion, &frame, t);
        s = step(&mech, &s, dt, w0, w1, f0, f1);
        (w0, f0) = (w1, f1);
        worst = worst.max((s.p - motion.state_at(t).p).norm());
    }
    let truth = motion.state_at(n as f64 * dt);
    let dp = (s.p - truth.p).norm();
    let dtheta = so3::log(&(truth.rot.transpose() * s.r)).norm();
    let travelled = motion.route().length();
    println!(
        "noise-free INS over {:.0} s, {travelled:.0} m: end error {dp:.4} m, worst {worst:.4} m, attitude {dtheta:.2e} rad",
        motion.duration_s()
    );
    assert!(dp < 0.05 && worst < 0.05, "end {dp} m, worst {worst} m");
    assert!(dtheta < 1e-5, "attitude {dtheta}");
    let _ = Matrix3::<f64>::identity();
}
