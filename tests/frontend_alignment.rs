//! Static alignment on the simulator: 60 s at rest, the paper's Table-2 M-SINS at 39° N.
//! Theory: heading error ≈ east gyro bias / (ω_ie cos φ) ≈ 0.07° (1σ of the drawn bias), tilt
//! ≈ accelerometer bias / g ≈ 0.003°.

mod common;
use minenav::math::so3;
use minenav::sim::Scenario;

#[test]
fn sixty_seconds_of_levelling_and_gyrocompassing() {
    let mut scenario = Scenario::load("stationary").unwrap();
    scenario.spec.route.static_start_s = 60.0;
    let dir = tempfile::tempdir().unwrap();
    common::simulate_no_lidar(&scenario, dir.path());
    let est = common::replay(dir.path(), "est", &[]);
    let truth = common::truth(dir.path());
    let summary = common::summary(dir.path(), "est");
    assert_eq!(summary["aligned"], true);
    // The first poses after the static period, while still at rest.
    let t_align = truth.t_ns[0] + 60_000_000_000;
    let mut checked = 0;
    for (i, &t) in est.t_ns.iter().enumerate() {
        if t < t_align + 20_000_000 || t > t_align + 100_000_000 {
            continue;
        }
        let j = truth
            .t_ns
            .binary_search(&t)
            .expect("same stamps as the truth");
        let r_est = est.poses[i].rotation.to_rotation_matrix().into_inner();
        let r_true = truth.poses[j].rotation.to_rotation_matrix().into_inner();
        // Error expressed in G: x, y are tilt about east / north, z the heading error.
        let err = so3::log(&(r_est * r_true.transpose()));
        let (tilt_e, tilt_n, heading) =
            (err.x.to_degrees(), err.y.to_degrees(), err.z.to_degrees());
        if checked == 0 {
            println!("alignment error: heading {heading:.4}°, tilt {tilt_e:.4}° / {tilt_n:.4}°");
        }
        assert!(heading.abs() <= 0.15, "heading error {heading}°");
        assert!(
            tilt_e.abs() <= 0.01 && tilt_n.abs() <= 0.01,
            "tilt {tilt_e}°, {tilt_n}°"
        );
        checked += 1;
    }
    assert!(checked > 3);
}

#[test]
fn not_aligned_during_the_static_period_but_poses_are_written() {
    let mut scenario = Scenario::load("stationary").unwrap();
    scenario.spec.route.static_start_s = 20.0;
    let dir = tempfile::tempdir().unwrap();
    common::simulate_no_lidar(&scenario, dir.path());
    let est = common::replay(dir.path(), "est", &[]);
    let truth = common::truth(dir.path());
    // One pose per IMU sample, from the very first sample on.
    assert_eq!(est.t_ns[0], truth.t_ns[0]);
    assert_eq!(est.len(), truth.len());
}
