//! INS + wheels (LiDAR off) on the built-in roadway-500m, the Earth-rate ablation, and a slip
//! burst that the χ² gate must reject.

mod common;
use minenav::sim::Scenario;
use minenav::sim::scenario::{WheelSide, WheelSlipFault};

#[test]
fn ins_and_wheels_on_roadway_500m_and_the_earth_rate_ablation() {
    let scenario = Scenario::load("roadway-500m").unwrap();
    let dir = tempfile::tempdir().unwrap();
    common::simulate_no_lidar(&scenario, dir.path());
    let truth = common::truth(dir.path());
    let full = common::eval(&truth, &common::replay(dir.path(), "full", &[]));
    let no_earth = common::eval(
        &truth,
        &common::replay(dir.path(), "no-earth", &["earth-rate"]),
    );
    println!(
        "roadway-500m, INS + wheels: APE RMSE {:.3} m (max {:.3}), start-to-end {:.3} m, yaw RMSE {:.3}°; \
         Earth-rate compensation off: APE RMSE {:.3} m (max {:.3}), start-to-end {:.3} m, yaw RMSE {:.3}°",
        full.ape_stats.rmse,
        full.ape_stats.max,
        full.start_end_m,
        full.yaw_stats.rmse,
        no_earth.ape_stats.rmse,
        no_earth.ape_stats.max,
        no_earth.start_end_m,
        no_earth.yaw_stats.rmse
    );
    assert!(full.ape_stats.rmse < 2.0, "APE {}", full.ape_stats.rmse);
    assert!(
        no_earth.ape_stats.rmse > 1.5 * full.ape_stats.rmse,
        "disabling the Earth-rate compensation must be measurably worse: {} vs {}",
        no_earth.ape_stats.rmse,
        full.ape_stats.rmse
    );
    let s = common::summary(dir.path(), "full");
    assert_eq!(s["counters"]["filter_resets"], 0);
    assert_eq!(s["counters"]["wheel_gate_recoveries"], 0);
    // Without the compensation the filter grows overconfident, the gate rejects the wheels for
    // seconds at a time, and the lock-out recovery has to step in.
    let s = common::summary(dir.path(), "no-earth");
    assert!(s["counters"]["wheel_gate_recoveries"].as_u64().unwrap() >= 1);
    assert!(s["counters"]["wheel_updates"].as_u64().unwrap() > 1000);
}

#[test]
fn a_slip_burst_is_rejected_and_counted() {
    let clean = Scenario::load("short-corridor").unwrap();
    let mut slipping = clean.clone();
    let motion = clean.motion().unwrap();
    // Two seconds of the left wheel spinning half a revolution per second too fast, mid-route.
    let start = clean.spec.route.static_start_s
        + 0.5 * (motion.duration_s() - clean.spec.route.static_start_s);
    slipping.spec.faults.wheel_slip = vec![WheelSlipFault {
        start_s: start,
        duration_s: 2.0,
        wheel: WheelSide::Left,
        extra_rev: 1.0,
    }];
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    common::simulate_no_lidar(&clean, a.path());
    common::simulate_no_lidar(&slipping, b.path());
    let ape_clean = common::eval(
        &common::truth(a.path()),
        &common::replay(a.path(), "est", &[]),
    )
    .ape_stats
    .rmse;
    let ape_slip = common::eval(
        &common::truth(b.path()),
        &common::replay(b.path(), "est", &[]),
    )
    .ape_stats
    .rmse;
    let rejected = common::summary(b.path(), "est")["counters"]["wheel_rejected_gate"]
        .as_u64()
        .unwrap();
    let rejected_clean = common::summary(a.path(), "est")["counters"]["wheel_rejected_gate"]
        .as_u64()
        .unwrap();
    println!(
        "slip burst: {rejected} wheel intervals rejected (clean run: {rejected_clean}); APE {ape_clean:.4} m clean, {ape_slip:.4} m with slip"
    );
    assert!(
        rejected >= 20,
        "the burst covers 40 intervals; only {rejected} rejected"
    );
    assert!(
        ape_slip < ape_clean + 0.05,
        "APE moved from {ape_clean} to {ape_slip}"
    );
}
