//! Helpers shared by the frontend tests: simulate a scenario without LiDAR, replay it, evaluate.
#![allow(dead_code)]

use minenav::eval::{Evaluation, Trajectory, evaluate, read_tum};
use minenav::replay::{ReplayArgs, run};
use minenav::sim::{Scenario, SimOptions, simulate};
use std::path::Path;

/// Simulates `scenario` (IMU, wheels, UWB, GNSS, truth; no LiDAR) into `dir`.
pub fn simulate_no_lidar(scenario: &Scenario, dir: &Path) {
    simulate(
        scenario,
        dir,
        &SimOptions {
            no_lidar: true,
            progress: false,
        },
    )
    .expect("simulation runs");
}

/// Replays `dir/sensors.mcap` with `dir/config.toml` into `dir/<name>`, disabling `disable`.
pub fn replay(dir: &Path, name: &str, disable: &[&str]) -> Trajectory {
    let out = dir.join(name);
    run(&ReplayArgs {
        log: dir.join("sensors.mcap"),
        config: dir.join("config.toml"),
        output: out.clone(),
        disable: disable.iter().map(|s| s.to_string()).collect(),
        quiet: true,
        localize: None,
        view: Default::default(),
    })
    .expect("replay runs");
    read_tum(out.join("trajectory.tum")).expect("trajectory readable")
}

pub fn truth(dir: &Path) -> Trajectory {
    read_tum(dir.join("truth.tum")).expect("truth readable")
}

pub fn eval(truth: &Trajectory, est: &Trajectory) -> Evaluation {
    evaluate(truth, est, 0.005).expect("evaluation")
}

pub fn summary(dir: &Path, name: &str) -> serde_json::Value {
    let text = std::fs::read_to_string(dir.join(name).join("summary.json")).expect("summary");
    serde_json::from_str(&text).expect("summary json")
}

/// Every measurement of `dir/sensors.mcap`, sorted by measurement time.
pub fn measurements(dir: &Path) -> Vec<minenav::sensors::Measurement> {
    let reader = minenav::log::LogReader::open(&dir.join("sensors.mcap")).expect("log");
    let mut all: Vec<_> = reader
        .messages()
        .expect("messages")
        .map(|m| m.expect("message").measurement)
        .collect();
    all.sort_by_key(|m| m.time());
    all
}

/// The backend's inputs (keyframes, tags, fixes) of `dir/sensors.mcap` under
/// `dir/config.toml`, in the order the estimator hands them on.
pub fn backend_inputs(
    dir: &Path,
) -> (minenav::config::Config, Vec<minenav::backend::BackendInput>) {
    use std::sync::{Arc, Mutex};
    let cfg = minenav::config::Config::load(&dir.join("config.toml")).expect("config");
    let mut est = minenav::estimator::Estimator::new(&cfg).expect("estimator");
    let got = Arc::new(Mutex::new(Vec::new()));
    let sink = Arc::clone(&got);
    est.set_backend_sink(Box::new(move |i| sink.lock().unwrap().push(i)));
    let reader = minenav::log::LogReader::open(&dir.join("sensors.mcap")).expect("log");
    let mut merge = minenav::merge::ReorderBuffer::with_capacity(1 << 16);
    for m in reader.messages().expect("messages") {
        let m = m.expect("message").measurement;
        if let Some(e) = merge.push(m) {
            est.handle(&e, &mut |_| {});
        }
        while let Some(x) = merge.pop_until(merge.newest().saturating_sub(500_000_000)) {
            est.handle(&x, &mut |_| {});
        }
    }
    while let Some(x) = merge.pop_any() {
        est.handle(&x, &mut |_| {});
    }
    let v = std::mem::take(&mut *got.lock().unwrap());
    (cfg, v)
}

/// Poses published on `prefix` until `child` ends (or is killed by `kill_after`).
pub fn watch(
    child: &mut std::process::Child,
    prefix: &str,
    kill_after: Option<std::time::Duration>,
) -> Vec<minenav::runtime::payload::PosePayload> {
    let node = minenav::runtime::publisher::node_builder(None)
        .unwrap()
        .create::<iceoryx2::prelude::ipc::Service>()
        .unwrap();
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(30);
    let sub = loop {
        match minenav::runtime::publisher::open_pose_subscriber(&node, prefix) {
            Ok(s) => break s,
            Err(e) => {
                assert!(child.try_wait().unwrap().is_none(), "daemon ended");
                assert!(
                    std::time::Instant::now() < deadline,
                    "no pose service: {e:#}"
                );
                std::thread::sleep(std::time::Duration::from_millis(2));
            }
        }
    };
    let mut got: Vec<minenav::runtime::payload::PosePayload> = Vec::new();
    let mut navigating_at = None;
    while child.try_wait().unwrap().is_none() {
        while let Some(p) = sub.receive().unwrap() {
            got.push(*p);
        }
        if navigating_at.is_none()
            && got
                .iter()
                .any(|p| p.status & minenav::runtime::published::status::NAVIGATING != 0)
        {
            navigating_at = Some(std::time::Instant::now());
        }
        if let (Some(t), Some(d)) = (navigating_at, kill_after)
            && t.elapsed() >= d
        {
            child.kill().unwrap(); // SIGKILL
            let _ = child.wait();
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(3));
    }
    while let Some(p) = sub.receive().unwrap() {
        got.push(*p);
    }
    got
}
