//! A vehicle passing on the short corridor (issue 20, item 7): the points it returns are not
//! explained by the map, so they wait for confirmation, and most never enter it, and the pose
//! stays within 1 cm of the same run without it. With confirmation off (FAST-LIO's
//! insert-everything) the whole ghost is there: the count can fail. What is left is the box's
//! side face: moving along itself it stays in the same voxels for length / speed (1.6 s), longer
//! than `confirm_s`.

mod common;
use minenav::config::Config;
use minenav::estimator::Estimator;
use minenav::sim::{Scenario, SimOptions, simulate};
use std::path::Path;

/// A 4 m × 1.2 m × 1.8 m vehicle driving west along the corridor's north side (y = 1.7 m)
/// while ours drives east: they pass at about x = 27 m, 12 s after the start.
const MOVER: &str = r#"
[[reality.movers]]
path = [[58.0, 1.7, 0.0], [-8.0, 1.7, 0.0]]
size_m = [4.0, 1.2, 1.8]
speed_mps = 2.5
start_s = 10.0
"#;

fn sim(dir: &Path, extra: &str) {
    let text = minenav::sim::scenario::BUILTINS
        .iter()
        .find(|(n, _)| *n == "short-corridor")
        .unwrap()
        .1
        .to_string()
        + extra;
    let scenario = Scenario::from_toml(&text, "short-corridor+mover").unwrap();
    simulate(&scenario, dir, &SimOptions::default()).unwrap();
}

/// Runs the estimator; returns the map points in the box the mover drove through (its side
/// and top faces: y 1.2…2.2 m, z 0.2…1.7 m above the floor, x along its path) and the end
/// position error.
fn run(dir: &Path, confirm_s: f64) -> (usize, f64) {
    let mut cfg = Config::load(&dir.join("config.toml")).unwrap();
    cfg.lidar_odometry.confirm_s = confirm_s;
    let mut est = Estimator::new(&cfg).unwrap();
    let mut last = None;
    for m in common::measurements(dir) {
        est.handle(&m, &mut |p| last = Some(*p));
    }
    let ghost = est
        .lidar_map()
        .unwrap()
        .points()
        .filter(|q| (-8.0..58.0).contains(&q.x) && (1.2..2.2).contains(&q.y))
        .filter(|q| (0.2..1.7).contains(&q.z))
        .count();
    let truth = common::truth(dir);
    let last = last.unwrap();
    let j = truth.t_ns.binary_search(&last.t).unwrap();
    let err = (last.pose.translation.vector - truth.poses[j].translation.vector).norm();
    (ghost, err)
}

#[test]
fn a_passing_vehicle_leaves_no_ghost_and_does_not_pull_the_pose() {
    let with = tempfile::tempdir().unwrap();
    let without = tempfile::tempdir().unwrap();
    sim(with.path(), MOVER);
    sim(without.path(), "");
    let (ghost, err) = run(with.path(), 1.0);
    let (ghost_fastlio, _) = run(with.path(), 0.0);
    let (ghost_clean, err_clean) = run(without.path(), 1.0);
    println!(
        "map points where the vehicle drove: {ghost} (confirmation off: {ghost_fastlio}, no \
         vehicle: {ghost_clean}); end error {err:.4} m (no vehicle: {err_clean:.4} m)"
    );
    assert!(
        ghost_fastlio > 50,
        "the vehicle was not seen: {ghost_fastlio}"
    );
    assert!(
        ghost_clean <= 5,
        "{ghost_clean} points where no vehicle drove"
    );
    assert!(
        ghost * 3 < ghost_fastlio,
        "{ghost} ghost points of {ghost_fastlio}"
    );
    assert!((err - err_clean).abs() < 0.01, "{err} vs {err_clean}");
}
