//! The same log gives the same trajectory, bit for bit.

mod common;
use minenav::sim::Scenario;

#[test]
fn replay_is_deterministic() {
    let scenario = Scenario::load("short-corridor").unwrap();
    let dir = tempfile::tempdir().unwrap();
    common::simulate_no_lidar(&scenario, dir.path());
    common::replay(dir.path(), "a", &[]);
    common::replay(dir.path(), "b", &[]);
    let a = std::fs::read(dir.path().join("a/trajectory.tum")).unwrap();
    let b = std::fs::read(dir.path().join("b/trajectory.tum")).unwrap();
    assert!(!a.is_empty());
    assert!(a == b, "two replays of one log differ");
}
