//! Helpers shared by the simulator's integration tests.
#![allow(dead_code)]

use minenav::log::{LogMessage, LogReader};
use minenav::sim::scenario::BUILTINS;
use minenav::sim::{Scenario, SimOptions, SimOutput, simulate};
use std::path::PathBuf;

/// A fresh, empty directory under the system temp dir, unique to this test and process.
pub fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("minenav-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("create temp dir");
    dir
}

/// The text of a built-in scenario.
pub fn builtin(name: &str) -> &'static str {
    BUILTINS
        .iter()
        .find(|(n, _)| *n == name)
        .map(|(_, t)| *t)
        .expect("builtin exists")
}

/// A built-in scenario with the IMU made perfect (no bias, noise or random walk).
pub fn noise_free_imu(text: &str) -> String {
    let imu = "[sensors.imu]\nrate_hz = 100.0\n";
    assert!(
        text.contains(imu),
        "scenario has no plain [sensors.imu] table"
    );
    text.replace(
        imu,
        "[sensors.imu]\nrate_hz = 100.0\ngyro_bias_deg_per_h = 0.0\naccel_bias_ug = 0.0\ngyro_noise_deg_per_sqrt_h = 0.0\naccel_noise_ug_per_sqrt_hz = 0.0\ngyro_bias_walk_deg_per_h_per_sqrt_h = 0.0\naccel_bias_walk_ug_per_sqrt_h = 0.0\n",
    )
}

/// Simulates scenario text into a temp dir named after the test.
pub fn run_text(text: &str, name: &str, no_lidar: bool) -> (Scenario, SimOutput) {
    let scenario = Scenario::from_toml(text, name).unwrap_or_else(|e| panic!("{e:#}"));
    let dir = temp_dir(name);
    let out = simulate(
        &scenario,
        &dir,
        &SimOptions {
            no_lidar,
            progress: false,
        },
    )
    .unwrap_or_else(|e| panic!("{e:#}"));
    (scenario, out)
}

/// Every message of a log, in file order.
pub fn read_log(path: &std::path::Path) -> Vec<LogMessage> {
    let reader = LogReader::open(path).expect("open log");
    reader
        .messages()
        .expect("messages")
        .map(|m| m.expect("decodes"))
        .collect()
}
