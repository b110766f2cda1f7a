//! `minenav sim short-corridor -o DIR` end to end through the binary: the four outputs exist,
//! the log holds every topic in receive-time order, the LiDAR points land on the roadway's
//! surfaces when placed with the truth poses, and config.toml loads as an estimator config.

mod sim_support;

use minenav::config::Config;
use minenav::eval::read_tum;
use minenav::log::LogReader;
use minenav::sensors::Measurement;
use minenav::sim::Scenario;
use nalgebra::{Point3, Vector3};
use sim_support::temp_dir;
use std::process::Command;

#[test]
fn short_corridor_end_to_end() {
    let dir = temp_dir("sim-short-corridor");
    let status = Command::new(env!("CARGO_BIN_EXE_minenav"))
        .args(["sim", "short-corridor", "-q", "-o"])
        .arg(&dir)
        .status()
        .expect("run minenav");
    assert!(status.success());
    let scenario = Scenario::load("short-corridor").unwrap();
    let motion = scenario.motion().unwrap();

    let truth = read_tum(dir.join("truth.tum")).unwrap();
    let expected_imu = ((motion.end_ns() - motion.start_ns()) / 10_000_000 + 1) as usize;
    assert_eq!(truth.len(), expected_imu);

    let reader = LogReader::open(&dir.join("sensors.mcap")).unwrap();
    let summary = reader.summary().unwrap();
    let count = |topic: &str| summary.topics.get(topic).map_or(0, |t| t.messages);
    assert_eq!(count("/imu") as usize, expected_imu);
    assert_eq!(count("/truth/pose") as usize, expected_imu);
    assert_eq!(
        count("/wheel/ticks"),
        (motion.duration_s() * 20.0).floor() as u64 + 1
    );
    assert!(
        count("/uwb/beacon") > 10,
        "both tags are passed within range"
    );
    // One sweep per 100 ms that ends before the end of the run.
    let scans = count("/lidar/front/points");
    assert_eq!(scans, (motion.duration_s() * 10.0).floor() as u64);
    assert_eq!(count("/gnss/fix"), 0, "underground: no GNSS");

    // File order is receive-time order; check the LiDAR geometry on a sample of scans.
    let world = scenario.build_world(&motion).unwrap();
    let t_i_l = scenario.spec.sensors.lidars[0].t_i_l();
    let mut last = i64::MIN;
    let (mut checked, mut inside, mut near_surface) = (0usize, 0usize, 0usize);
    for (k, m) in reader.messages().unwrap().enumerate() {
        let m = m.unwrap();
        assert!(m.log_time >= last, "message {k} out of order");
        last = m.log_time;
        let Measurement::Lidar(scan) = &m.measurement else {
            continue;
        };
        assert!(
            scan.points.len() > 15_000 && scan.points.len() <= 64 * 512,
            "{}",
            scan.points.len()
        );
        assert!(
            scan.points
                .iter()
                .all(|p| p.t_offset_ns < 100_000_000 && p.ring < 64)
        );
        if k % 37 != 0 {
            continue;
        }
        for p in scan.points.iter().step_by(11) {
            // Each point with the truth pose at its own firing time.
            let t_g_l = motion.pose_at_ns(scan.t + p.t_offset_ns as i64) * t_i_l;
            let v = Vector3::new(p.x as f64, p.y as f64, p.z as f64);
            let r = v.norm();
            let before = t_g_l * Point3::from(v * (1.0 - 0.15 / r));
            let beyond = t_g_l * Point3::from(v * (1.0 + 0.15 / r));
            checked += 1;
            inside += world.is_free(&before.coords) as usize;
            near_surface += (!world.is_free(&beyond.coords)) as usize;
        }
    }
    eprintln!(
        "{checked} points checked: {inside} free 15 cm before, {near_surface} solid 15 cm beyond"
    );
    assert!(checked > 5000);
    // Range noise is 2 cm (σ): 15 cm is > 7σ. Clutter is not part of is_free, so a few points on
    // pipes and bolts are "free" beyond their surface.
    assert!(inside as f64 > 0.995 * checked as f64);
    assert!(near_surface as f64 > 0.9 * checked as f64);

    let config = Config::load(&dir.join("config.toml")).unwrap();
    assert_eq!(
        config.wheel.radius_m, 0.35,
        "the nominal radius, not the true one"
    );
    assert_eq!(config.lidars.len(), 1);
    assert_eq!(config.lidars[0].extrinsic_t, [1.5, 0.0, 0.6]);
    assert_eq!(config.targets.len(), 2);
    assert_eq!(config.alignment.static_duration_s, 10.0);
    let truth_json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("truth.json")).unwrap()).unwrap();
    assert_eq!(truth_json["wheel_true_radius_m"], 0.3514);
    assert_eq!(truth_json["counts"]["lidar_scans"], scans);
    let size = std::fs::metadata(dir.join("sensors.mcap")).unwrap().len();
    eprintln!("sensors.mcap: {:.1} MB", size as f64 / 1e6);
    assert!(size < 300_000_000);
    let _ = std::fs::remove_dir_all(&dir);
}
