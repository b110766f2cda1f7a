//! Start position from targets (alignment.position_source = "target"): the spheres seen by the
//! standing vehicle, identified by the tags heard, give the position of I in G; when they do not
//! (one tag, two spheres), the configured position is used and the summary says why.

mod common;

use minenav::config::{Config, PositionSource};
use minenav::sim::Scenario;
use minenav::sim::SimOptions;
use nalgebra::Vector3;
use std::path::Path;

/// A 70 m arched roadway; the vehicle stands 8 s at the origin facing east, then drives 8 m.
/// Target 1 is 4.4 m behind it on the right, target 2 7.4 m ahead on the left.
fn scenario(uwb_range_m: f64, faults: &str) -> Scenario {
    let text = format!(
        r#"
description = "target start test"
seed = 11
[origin]
lat_deg = 39.0
lon_deg = 110.3
height_m = 1200.0
[network]
mesh_step_m = 0.5
[[network.roadways]]
name = "main"
points = [[-20.0, 0.0, 0.0], [50.0, 0.0, 0.0]]
section = {{ shape = "arch", width_m = 5.0, height_m = 4.0 }}
[[network.targets]]
id = 1
centre = [-4.0, -1.8, 1.5]
[[network.targets]]
id = 2
centre = [7.0, 1.8, 1.6]
[route]
waypoints = [[0.0, 0.0, 0.0], [8.0, 0.0, 0.0]]
speed_mps = 2.0
max_yaw_rate_radps = 0.5
turn_radius_m = 4.0
static_start_s = 8.0
end_still_s = 0.5
[sensors.imu]
rate_hz = 100.0
[sensors.wheels]
nominal_radius_m = 0.35
true_radius_m = 0.35
track_m = 1.6
[[sensors.lidars]]
name = "top"
model = "os1-64"
columns = 512
rate_hz = 10.0
translation_m = [0.3, 0.0, 1.0]
[sensors.uwb]
range_m = {uwb_range_m}
rate_hz = 2.0
{faults}
"#
    );
    Scenario::from_toml(&text, "target-start").expect("test scenario is valid")
}

/// Simulates with LiDAR, then replays with the start position from targets and a configured
/// position 1 km off (what a fallback would give).
fn run(s: &Scenario, dir: &Path) -> serde_json::Value {
    minenav::sim::simulate(
        s,
        dir,
        &SimOptions {
            no_lidar: false,
            progress: false,
        },
    )
    .expect("simulation runs");
    let path = dir.join("config.toml");
    let mut cfg = Config::load(&path).unwrap();
    cfg.alignment.position_source = PositionSource::Target;
    cfg.alignment.static_duration_s = 7.0;
    cfg.alignment.position_m = [1000.0, 0.0, 0.0];
    std::fs::write(&path, cfg.to_toml_string().unwrap()).unwrap();
    common::replay(dir, "out", &[]);
    common::summary(dir, "out")
}

fn start_of(summary: &serde_json::Value) -> Vector3<f64> {
    let p = &summary["start_position"]["position_m"];
    Vector3::new(
        p[0].as_f64().unwrap(),
        p[1].as_f64().unwrap(),
        p[2].as_f64().unwrap(),
    )
}

#[test]
fn two_tags_heard_give_the_start_and_a_wrong_broadcast_is_overruled_by_the_survey() {
    let dir = tempfile::tempdir().unwrap();
    // Tag 2 broadcasts a position 3 m off; config.toml keeps the true survey.
    let s = scenario(
        15.0,
        "[[faults.wrong_tag]]\nid = 2\noffset_m = [3.0, 0.0, 0.0]",
    );
    let summary = run(&s, dir.path());
    let start = &summary["start_position"];
    assert_eq!(start["source"], "target", "{summary:#}");
    assert_eq!(
        start["target_ids"],
        serde_json::json!([1, 2]),
        "{summary:#}"
    );
    let truth = common::truth(dir.path());
    let err = (start_of(&summary) - truth.poses[0].translation.vector).norm();
    eprintln!(
        "start from targets: error {:.4} m, σ {:?}, detections {}",
        err, start["sigma_m"], summary["counters"]["target_detections"]
    );
    assert!(err < 0.05, "start position error {err} m");
    let sigma: Vec<f64> = start["sigma_m"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    assert!(sigma.iter().all(|s| *s > 0.0 && *s < 0.1), "{sigma:?}");
    let c = &summary["counters"];
    assert!(c["beacon_survey_mismatch"].as_u64().unwrap() > 0, "{c:#}");
    // Both spheres in (nearly) every scan of the static period.
    assert!(c["target_detections"].as_u64().unwrap() >= 2 * 60, "{c:#}");
    // Navigation starts there (during alignment the poses are provisional, at the configured
    // position): the drive after it stays near the truth.
    let est = minenav::eval::read_tum(dir.path().join("out/trajectory.tum")).unwrap();
    let ev = common::eval(&truth, &est);
    let tail = &ev.ape[ev.ape.len() - 500..];
    let worst = tail.iter().fold(0.0f64, |a, &b| a.max(b));
    assert!(worst < 0.1, "APE over the last 5 s: max {worst} m");
}

#[test]
fn one_tag_and_two_spheres_is_ambiguous_and_falls_back_to_the_configured_position() {
    let dir = tempfile::tempdir().unwrap();
    // Only tag 1 (4.4 m away) is in range, but both spheres are in view.
    let summary = run(&scenario(5.5, ""), dir.path());
    let start = &summary["start_position"];
    assert_eq!(start["source"], "configured", "{summary:#}");
    let why = start["fallback"].as_str().unwrap();
    assert!(why.contains("ambiguous"), "{why}");
    assert!((start_of(&summary) - Vector3::new(1000.0, 0.0, 0.0)).norm() < 1e-9);
}
