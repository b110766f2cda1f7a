//! A daemon restarted while the vehicle drives (issue 17, failure 2): the estimator starts on
//! measurements of a moving vehicle, its IMU first and the wheels a few seconds later (the CAN
//! interface comes up after the serial port). No pose it calls NAVIGATING may be off the truth
//! by more than 0.1 m: it must refuse to align without standstill, not average the motion and
//! start at the configured position.

mod common;
use minenav::config::Config;
use minenav::estimator::{Estimator, status};
use minenav::sensors::Measurement;
use minenav::sim::Scenario;

#[test]
fn a_restart_while_driving_never_navigates_from_the_configured_start() {
    let mut scenario = Scenario::load("short-corridor").unwrap();
    scenario.spec.route.static_start_s = 3.0;
    let dir = tempfile::tempdir().unwrap();
    common::simulate_no_lidar(&scenario, dir.path());
    // The daemon's config: the simulator's, with live wheels on the CAN bus.
    let text = std::fs::read_to_string(dir.path().join("config.toml")).unwrap()
        + "\n[wheel.can]\ninterface = \"can0\"\n\
           left = { id = 0x123, byte_offset = 0, bit_length = 32, byte_order = \"big\" }\n\
           right = { id = 0x123, byte_offset = 4, bit_length = 32, byte_order = \"big\" }\n";
    let cfg = Config::from_toml_str(&text, "live").unwrap();
    let truth = common::truth(dir.path());
    let all = common::measurements(dir.path());
    let t0 = truth.t_ns[0];
    // The restart: 6 s in (3 s after the vehicle set off), the wheels 3 s after the IMU —
    // longer than a quarter of the static period, after which a wheel interval with motion
    // used to end the alignment "on the shorter period".
    let restart = t0 + 6_000_000_000;
    let wheels_from = restart + 3_000_000_000;
    let horizon = restart + 15_000_000_000;
    let mut est = Estimator::new(&cfg).unwrap();
    let (mut navigating, mut worst) = (0usize, 0.0f64);
    for m in all
        .iter()
        .filter(|m| m.time() >= restart && m.time() < horizon)
    {
        if matches!(m, Measurement::Wheel(_)) && m.time() < wheels_from {
            continue;
        }
        let mut poses = Vec::new();
        est.handle(m, &mut |e| poses.push(*e));
        for e in poses {
            if e.status & status::NAVIGATING == 0 {
                continue;
            }
            navigating += 1;
            let j = truth
                .t_ns
                .binary_search(&e.t)
                .unwrap_or_else(|j| j.min(truth.len() - 1));
            let err = (e.pose.translation.vector - truth.poses[j].translation.vector).norm();
            worst = worst.max(err);
        }
    }
    // Not by never aligning: the same config started at rest aligns and navigates.
    let mut est = Estimator::new(&cfg).unwrap();
    let mut aligned = 0usize;
    for m in all.iter().filter(|m| m.time() < horizon) {
        est.handle(m, &mut |e| {
            aligned += usize::from(e.status & status::NAVIGATING != 0)
        });
    }
    assert!(aligned > 1000, "a start at rest navigates: {aligned} poses");
    assert!(
        worst <= 0.1,
        "{navigating} poses flagged NAVIGATING after a restart while driving, up to {worst:.2} m \
         off the truth"
    );
}
