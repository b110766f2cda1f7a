//! `minenav run --replay`: the daemon publishes over iceoryx2 to consumers in other processes.
//! - every pose the Rust consumer example (its own process) prints is the offline replay's pose
//!   of the same instant, and their APE against the truth agrees;
//! - a second daemon on the same services is refused, the first goes on;
//! - bad configs: every error with its key and line, no panic.

use minenav::eval::{Trajectory, evaluate, read_tum};
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::LazyLock;
use std::time::{Duration, Instant};

const BIN: &str = env!("CARGO_BIN_EXE_minenav");

/// The Rust consumer example, built by `cargo test` next to the binaries.
fn consumer_example() -> PathBuf {
    let p = Path::new(BIN)
        .parent()
        .expect("bin dir")
        .join("examples")
        .join("pose_consumer");
    assert!(
        p.exists(),
        "{} missing: `cargo test` builds the examples (run `cargo build --examples`)",
        p.display()
    );
    p
}

struct Sim {
    dir: tempfile::TempDir,
}

impl Sim {
    fn log(&self) -> PathBuf {
        self.dir.path().join("sensors.mcap")
    }
    /// The simulator's config with its own iceoryx2 prefix (tests run in parallel).
    fn config(&self, prefix: &str) -> PathBuf {
        let base = std::fs::read_to_string(self.dir.path().join("config.toml")).expect("config");
        let path = self.dir.path().join(format!("{prefix}.toml"));
        std::fs::write(
            &path,
            format!("{base}\n[daemon]\nservice_prefix = \"{prefix}\"\n"),
        )
        .expect("write config");
        path
    }
}

/// short-corridor cut down to a 3 s static start and 30 m (≈ 16 s), without LiDAR.
static SIM: LazyLock<Sim> = LazyLock::new(|| {
    let dir = tempfile::tempdir().expect("tempdir");
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(root.join("scenarios/short-corridor.toml"))
        .expect("scenario")
        .replace("static_start_s = 10.0", "static_start_s = 3.0")
        .replace("[40.0, 0.0, 0.0], [40.0, 21.5, 0.0]", "[30.0, 0.0, 0.0]");
    let scenario = dir.path().join("scenario.toml");
    std::fs::write(&scenario, text).expect("write scenario");
    let ok = Command::new(BIN)
        .args(["sim", scenario.to_str().unwrap(), "--no-lidar", "-q", "-o"])
        .arg(dir.path())
        .status()
        .expect("sim runs");
    assert!(ok.success());
    Sim { dir }
});

fn prefix(name: &str) -> String {
    format!("minenav-test-{name}-{}", std::process::id())
}

fn pose_of(line: &serde_json::Value) -> (i64, Isometry3<f64>) {
    let p = &line["position_m"];
    let q = &line["quaternion_xyzw"];
    let f = |v: &serde_json::Value| v.as_f64().expect("number");
    (
        line["t_ns"].as_i64().expect("t_ns"),
        Isometry3::from_parts(
            Translation3::new(f(&p[0]), f(&p[1]), f(&p[2])),
            UnitQuaternion::from_quaternion(Quaternion::new(
                f(&q[3]),
                f(&q[0]),
                f(&q[1]),
                f(&q[2]),
            )),
        ),
    )
}

#[test]
fn replay_publishes_the_offline_poses_to_a_consumer_process() {
    let sim = &*SIM;
    let prefix = prefix("replay");
    let cfg = sim.config(&prefix);
    // The offline replay: the reference.
    let offline_dir = sim.dir.path().join("offline");
    let st = Command::new(BIN)
        .arg("replay")
        .arg(sim.log())
        .arg("--config")
        .arg(&cfg)
        .arg("-o")
        .arg(&offline_dir)
        .arg("--quiet")
        .status()
        .expect("replay runs");
    assert!(st.success());
    let offline = read_tum(offline_dir.join("trajectory.tum")).expect("offline trajectory");

    // Consumer first (it waits for the service), then the daemon at 8× real time.
    let count = 1000;
    let consumer = Command::new(consumer_example())
        .args([
            "--prefix",
            &prefix,
            "--count",
            &count.to_string(),
            "--timeout-s",
            "60",
        ])
        .stdout(Stdio::piped())
        .spawn()
        .expect("consumer starts");
    let daemon = Command::new(BIN)
        .arg("run")
        .arg("--config")
        .arg(&cfg)
        .arg("--replay")
        .arg(sim.log())
        .args(["--speed", "8"])
        .stderr(Stdio::piped())
        .spawn()
        .expect("daemon starts");
    let out = consumer.wait_with_output().expect("consumer output");
    let daemon_out = daemon.wait_with_output().expect("daemon ends");
    let daemon_err = String::from_utf8_lossy(&daemon_out.stderr);
    assert!(daemon_out.status.success(), "daemon failed: {daemon_err}");
    assert!(
        out.status.success(),
        "consumer failed; daemon said: {daemon_err}"
    );
    let lines: Vec<serde_json::Value> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).expect("JSON line"))
        .collect();
    assert_eq!(lines.len(), count);

    // Contiguous sequence numbers: nothing lost between the daemon and the consumer.
    let seq0 = lines[0]["seq"].as_u64().unwrap();
    for (i, l) in lines.iter().enumerate() {
        assert_eq!(l["seq"].as_u64().unwrap(), seq0 + i as u64);
        assert_eq!(l["version"], minenav::runtime::payload::PAYLOAD_VERSION);
    }
    // Aligning first (status bit 0), navigating (bit 1) after the static period.
    let status = |l: &serde_json::Value| l["status"].as_u64().unwrap();
    assert!(lines.iter().any(|l| status(l) & 2 != 0), "never navigating");
    assert!(
        lines.iter().all(|l| status(l) & (1 << 8) != 0),
        "IMU_OK missing"
    );

    // Each pose is the offline replay's pose of the same instant.
    let mut live = Trajectory::default();
    let mut worst = 0.0f64;
    for l in &lines {
        let (t, pose) = pose_of(l);
        let i = offline
            .t_ns
            .binary_search(&t)
            .unwrap_or_else(|_| panic!("pose at {t} is not an offline pose"));
        worst = worst.max((pose.translation.vector - offline.poses[i].translation.vector).norm());
        live.push(t, pose);
    }
    assert!(worst < 0.02, "live and offline poses differ by {worst} m");
    let truth = read_tum(sim.dir.path().join("truth.tum")).expect("truth");
    let ape_live = evaluate(&truth, &live, 0.005).expect("eval").ape_stats.rmse;
    let window = Trajectory {
        t_ns: live.t_ns.clone(),
        poses: live
            .t_ns
            .iter()
            .map(|t| offline.poses[offline.t_ns.binary_search(t).unwrap()])
            .collect(),
    };
    let ape_offline = evaluate(&truth, &window, 0.005)
        .expect("eval")
        .ape_stats
        .rmse;
    assert!(
        (ape_live - ape_offline).abs() < 0.005,
        "APE live {ape_live} m vs offline {ape_offline} m"
    );
}

#[test]
fn a_second_daemon_on_the_same_services_is_refused() {
    let sim = &*SIM;
    let prefix = prefix("second");
    let cfg = sim.config(&prefix);
    let mut first = Command::new(BIN)
        .arg("run")
        .arg("--config")
        .arg(&cfg)
        .arg("--replay")
        .arg(sim.log())
        .stderr(Stdio::null())
        .spawn()
        .expect("first daemon starts");
    // Wait until the first one publishes.
    let node = iceoryx2::prelude::NodeBuilder::new()
        .create::<iceoryx2::prelude::ipc::Service>()
        .expect("node");
    let deadline = Instant::now() + Duration::from_secs(30);
    while minenav::runtime::publisher::open_pose_subscriber(&node, &prefix).is_err() {
        assert!(Instant::now() < deadline, "first daemon never published");
        std::thread::sleep(Duration::from_millis(50));
    }
    let second = Command::new(BIN)
        .arg("run")
        .arg("--config")
        .arg(&cfg)
        .arg("--replay")
        .arg(sim.log())
        .output()
        .expect("second daemon runs");
    let err = String::from_utf8_lossy(&second.stderr);
    assert!(!second.status.success(), "second daemon was not refused");
    assert!(err.contains("exactly one publisher"), "{err}");
    // The first goes on and stops cleanly on SIGTERM.
    assert!(
        first.try_wait().expect("wait").is_none(),
        "first daemon died"
    );
    let _ = Command::new("kill").arg(first.id().to_string()).status();
    let st = first.wait().expect("first ends");
    assert!(st.success(), "first daemon did not stop cleanly: {st}");
}

/// Writes `text` to `path` and runs `minenav ARGS path`: (success, stderr).
fn run_on_config(args: &[&str], path: &Path, text: &str) -> (bool, String) {
    std::fs::write(path, text).unwrap();
    let out = Command::new(BIN).args(args).arg(path).output().unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn check_config_prints_every_error_with_key_and_line() {
    let dir = tempfile::tempdir().expect("tempdir");
    let bad = dir.path().join("bad.toml");
    let check = |text: &str| run_on_config(&["check-config"], &bad, text);
    let (ok, err) = check(
        "[origin]\nlatitude_deg = 95.0\nlongitude_deg = 110.0\nheight_m = 1200.0\n\
         [wheel]\nradius_m = -1.0\n[daemon]\nservice_prefix = \"minenav\"\n",
    );
    assert!(!ok);
    assert!(err.contains("bad.toml:2: `origin.latitude_deg`"), "{err}");
    assert!(err.contains("bad.toml:6: `wheel.radius_m`"), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    // A wrong key in a device section names it and its line; so does `run`.
    let device = "[origin]\nlatitude_deg = 39.0\nlongitude_deg = 110.0\nheight_m = 1200.0\n\
                  [imu]\ndevice = \"/dev/ttyUSB0\"\n[imu.kvh]\nformat = \"a\"\nbaud_rate = 5\n";
    for cmd in [&["check-config"][..], &["run", "--config"][..]] {
        let (ok, err) = run_on_config(cmd, &bad, device);
        assert!(!ok);
        assert!(
            err.contains("bad.toml:9") && err.contains("baud_rate"),
            "{cmd:?}: {err}"
        );
    }
    // The devices that speak only when spoken to: the DWM1001's settings, the HAP's address.
    let head = "[origin]\nlatitude_deg = 39.0\nlongitude_deg = 110.0\nheight_m = 1200.0\n\
                [imu]\ndevice = \"/dev/ttyUSB0\"\nrate_hz = 1000.0\n";
    let (ok, err) = check(&format!(
        "{head}[uwb]\ndevice = \"/dev/ttyUSB1\"\nprotocol = \"dwm1000\"\nrate_hz = 0.0\n"
    ));
    assert!(!ok);
    assert!(
        err.contains("bad.toml:10: `uwb.protocol`: unknown protocol \"dwm1000\""),
        "{err}"
    );
    assert!(err.contains("bad.toml:11: `uwb.rate_hz`"), "{err}");
    let (_, err) = check(&format!(
        "{head}[uwb]\ndevice = \"/dev/ttyUSB1\"\nprotocol = \"dwm1001\"\n"
    ));
    assert!(
        err.contains("bad.toml:10: `uwb.protocol`: \"dwm1001\" needs [[target]]"),
        "{err}"
    );
    let (ok, err) = check(&format!(
        "{head}[[lidar]]\nname = \"hap\"\nmodel = \"hap\"\naddress = \"[::1]:57000\"\n\
         sensor_address = \"::1\"\n"
    ));
    assert!(!ok);
    assert!(
        err.contains("`lidar[0].address`") && err.contains("IPv4"),
        "{err}"
    );
    assert!(!err.contains("panicked"), "{err}");
    // The shipped config is valid.
    let shipped = Path::new(env!("CARGO_MANIFEST_DIR")).join("config.toml");
    let out = Command::new(BIN)
        .arg("check-config")
        .arg(&shipped)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn systemd_hears_ready_status_and_watchdog_pings() {
    use std::os::linux::net::SocketAddrExt;
    use std::os::unix::net::{SocketAddr, UnixDatagram};
    let sim = &*SIM;
    let prefix = prefix("notify");
    let cfg = sim.config(&prefix);
    let name = format!("minenav-notify-{}", std::process::id());
    let sock =
        UnixDatagram::bind_addr(&SocketAddr::from_abstract_name(name.as_bytes()).unwrap()).unwrap();
    sock.set_read_timeout(Some(Duration::from_secs(20)))
        .unwrap();
    let mut daemon = Command::new(BIN)
        .arg("run")
        .arg("--config")
        .arg(&cfg)
        .arg("--replay")
        .arg(sim.log())
        .args(["--speed", "4"])
        .env("NOTIFY_SOCKET", format!("@{name}"))
        .env("WATCHDOG_USEC", "400000")
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut msgs = Vec::new();
    let mut buf = [0u8; 512];
    while let Ok(n) = sock.recv(&mut buf) {
        let m = String::from_utf8_lossy(&buf[..n]).to_string();
        let stopping = m.contains("STOPPING=1");
        msgs.push(m);
        if stopping {
            break;
        }
    }
    assert!(daemon.wait().unwrap().success());
    let ready = msgs
        .iter()
        .position(|m| m.starts_with("READY=1"))
        .expect("READY=1 sent");
    assert!(msgs[ready].contains("STATUS=aligning"), "{msgs:?}");
    assert!(
        msgs.iter().any(|m| m.starts_with("STATUS=navigating")),
        "{msgs:?}"
    );
    // ≈ 6 s of run at a 0.2 s ping period: the watchdog is fed while poses flow.
    let pings = msgs.iter().filter(|m| *m == "WATCHDOG=1").count();
    assert!(pings >= 10, "{pings} pings: {msgs:?}");
}

#[test]
fn systemd_unit_verifies_clean() {
    let unit = Path::new(env!("CARGO_MANIFEST_DIR")).join("systemd/minenav.service");
    if Command::new("systemd-analyze")
        .arg("--version")
        .output()
        .is_err()
    {
        eprintln!("SKIPPED systemd_unit_verifies_clean: systemd-analyze is not installed");
        return;
    }
    // The unit names the installed binary; verify it against this build's.
    let dir = tempfile::tempdir().unwrap();
    let copy = dir.path().join("minenav.service");
    let text = std::fs::read_to_string(&unit)
        .unwrap()
        .replace("/usr/local/bin/minenav", BIN);
    std::fs::write(&copy, text).unwrap();
    let out = Command::new("systemd-analyze")
        .arg("verify")
        .arg(&copy)
        .output()
        .unwrap();
    let said = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(out.status.success() && said.trim().is_empty(), "{said}");
}

/// The estimator thread hands its keyframes to the backend's queue: the short corridor with
/// its LiDAR (cut down like `SIM`) replayed through the runtime, the queue drained as the
/// backend thread will.
/// short-corridor with its LiDAR, cut down to a 3 s static start and 30 m.
static LIDAR_SIM: LazyLock<tempfile::TempDir> = LazyLock::new(|| {
    let dir = tempfile::tempdir().expect("tempdir");
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let scenario = dir.path().join("scenario.toml");
    std::fs::write(
        &scenario,
        std::fs::read_to_string(root.join("scenarios/short-corridor.toml"))
            .expect("scenario")
            .replace("static_start_s = 10.0", "static_start_s = 3.0")
            .replace("[40.0, 0.0, 0.0], [40.0, 21.5, 0.0]", "[30.0, 0.0, 0.0]"),
    )
    .unwrap();
    let ok = Command::new(BIN)
        .args(["sim", scenario.to_str().unwrap(), "-q", "-o"])
        .arg(dir.path())
        .status()
        .expect("sim runs");
    assert!(ok.success());
    dir
});

/// A backend that takes one input and then stalls: the estimator never waits for it — every
/// IMU sample still gives a pose, the inputs it cannot take are refused and counted.
#[test]
fn a_stalled_backend_never_stalls_the_frontend() {
    use minenav::runtime::{Input, Wiring, run_with};
    use std::sync::Arc;
    use std::sync::atomic::{AtomicBool, Ordering};
    let dir = LIDAR_SIM.path();
    let mut cfg = minenav::config::Config::load(&dir.join("config.toml")).unwrap();
    cfg.daemon.service_prefix = prefix("stalled");
    cfg.backend.enabled = false;
    let imu_samples = minenav::log::LogReader::open(&dir.join("sensors.mcap"))
        .unwrap()
        .messages()
        .unwrap()
        .filter(|m| {
            matches!(
                m.as_ref().map(|m| &m.measurement),
                Ok(minenav::sensors::Measurement::Imu(_))
            )
        })
        .count() as u64;
    let input = Input::Replay {
        log: dir.join("sensors.mcap"),
        speed: 8.0,
    };
    let mut wiring = Wiring::new(Arc::new(AtomicBool::new(false)));
    // A short ring, so that this short drive fills it.
    wiring.keyframes = minenav::runtime::backend::KeyframeQueue::new(4);
    let report = std::thread::scope(|s| {
        s.spawn(|| {
            // Takes the first input, then sleeps through the run.
            while wiring.keyframes.take().is_none() {
                std::thread::sleep(Duration::from_millis(5));
            }
            while !wiring.progress.finished.load(Ordering::Acquire) {
                std::thread::sleep(Duration::from_millis(50));
            }
        });
        run_with(&cfg, &input, &wiring).expect("the run")
    });
    eprintln!("{imu_samples} IMU samples; {report:?}");
    assert!(report.keyframes_refused > 0, "the queue filled: {report:?}");
    assert_eq!(report.keyframes, 4 + 1, "the ring's 4 and the one taken");
    assert!(
        report.poses + 2 >= imu_samples,
        "{} poses of {imu_samples}",
        report.poses
    );
}

#[test]
fn keyframes_reach_the_backend_queue() {
    use minenav::runtime::{Input, Wiring, run_with};
    use std::sync::Arc;
    use std::sync::atomic::{AtomicBool, Ordering};
    let dir = LIDAR_SIM.path();
    let mut cfg = minenav::config::Config::load(&dir.join("config.toml")).unwrap();
    assert!(!cfg.lidars.is_empty(), "the scenario has a LiDAR");
    cfg.daemon.service_prefix = prefix("keyframes");
    // This test is the backend: the daemon's own backend thread stays off.
    cfg.backend.enabled = false;
    let input = Input::Replay {
        log: dir.join("sensors.mcap"),
        speed: 4.0,
    };
    let wiring = Wiring::new(Arc::new(AtomicBool::new(false)));
    let (report, keyframes) = std::thread::scope(|s| {
        let backend = s.spawn(|| {
            let mut got = Vec::new();
            loop {
                let finished = wiring.progress.finished.load(Ordering::Acquire);
                while let Some(i) = wiring.keyframes.take() {
                    if let minenav::backend::BackendInput::Keyframe(k) = i {
                        got.push(k);
                    }
                }
                if finished {
                    return got;
                }
                std::thread::sleep(Duration::from_millis(10));
            }
        });
        let report = run_with(&cfg, &input, &wiring).expect("the run");
        (report, backend.join().expect("backend thread"))
    });
    let n = keyframes.len();
    eprintln!(
        "{n} keyframes, {} to {} points; {} poses",
        keyframes.iter().map(|k| k.points.len()).min().unwrap_or(0),
        keyframes.iter().map(|k| k.points.len()).max().unwrap_or(0),
        report.poses
    );
    // ≈ one per metre of the 30 m, or per 10° of turn.
    assert!(n >= 15, "{n} keyframes; {report:?}");
    // Keyframes, and the tags heard and GNSS fixes while navigating.
    assert!(report.keyframes >= n as u64);
    assert_eq!(report.keyframes_refused, 0);
    let lo = &cfg.lidar_odometry;
    for w in keyframes.windows(2) {
        assert!(w[1].t > w[0].t, "keyframe times increase");
        let d = w[0].t_odom_body.inverse() * w[1].t_odom_body;
        assert!(
            d.translation.vector.norm() >= lo.keyframe_distance_m
                || d.rotation.angle().to_degrees() >= lo.keyframe_angle_deg,
            "keyframes {} ns apart are not a keyframe step apart: {d}",
            w[1].t - w[0].t
        );
    }
    for k in &keyframes {
        assert!(k.points.len() > 100, "{} points", k.points.len());
        assert!(k.points.iter().all(|p| p.iter().all(|v| v.is_finite())));
        let c = &k.covariance;
        assert!((0..6).all(|i| c[(i, i)] > 0.0) && (c - c.transpose()).norm() < 1e-9);
    }
}
