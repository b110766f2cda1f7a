//! `minenav run` as deployed (issue 17), through real interfaces on this machine:
//! - SIGTERM while a foreign host floods the LiDAR port: exit 0 within 1 s;
//! - stopped and started again while the vehicle drives: the restarted daemon resumes from its
//!   saved state (RESUMED, a new instance id, seq from 0) and its poses stay within 0.1 m of
//!   where the same drive without a restart puts them (the offline replay);
//! - a consumer running as another Unix user, in the daemon's group, reads the pose through
//!   the shipped iceoryx2 config (setpriv; root only, skipped otherwise);
//! - `minenav status --json` prints the live daemon's health (its instance id, poses so far);
//! - `check-config` refuses configs that parse but cannot work, naming key and line.

mod live_support;

use live_support::*;
use minenav::runtime::payload::PosePayload;
use minenav::runtime::published::status;
use minenav::runtime::publisher::{node_builder, open_pose_subscriber};
use minenav_drivers::kvh::KvhEncoder;
use std::net::UdpSocket;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

fn ouster(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data/ouster")
        .join(name)
}

/// Sends SIGTERM and waits at most `limit` for the exit; the time it took and the output.
fn terminate(mut child: std::process::Child, limit: Duration) -> (Duration, bool, String) {
    let t = Instant::now();
    let _ = Command::new("kill").arg(child.id().to_string()).status();
    loop {
        if let Some(st) = child.try_wait().unwrap() {
            let mut err = String::new();
            if let Some(mut e) = child.stderr.take() {
                use std::io::Read;
                let _ = e.read_to_string(&mut err);
            }
            return (t.elapsed(), st.success(), err);
        }
        if t.elapsed() > limit {
            let _ = child.kill();
            let _ = child.wait();
            return (t.elapsed(), false, "killed: it did not stop".into());
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

#[test]
fn sigterm_ends_the_daemon_within_a_second_under_a_foreign_flood() {
    let dir = tempfile::tempdir().unwrap();
    let imu = SerialDevice::new(dir.path().join("imu"));
    let port = UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let prefix = format!("minenav-flood-{}", std::process::id());
    let cfg = dir.path().join("live.toml");
    std::fs::write(
        &cfg,
        device_config(
            &imu.link,
            &prefix,
            &format!(
                "[[lidar]]\nname = \"front\"\nmodel = \"os1-128\"\n\
                 address = \"127.0.0.1:{port}\"\nsensor_address = \"127.0.0.1\"\n\
                 metadata = \"{}\"\n",
                ouster("OS-1-128_v2.3.0_1024x10.json").display()
            ),
        ),
    )
    .unwrap();
    let daemon = Command::new(BIN)
        .args(["run", "--config"])
        .arg(&cfg)
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // A laptop on the LiDAR network sends valid-looking packets as fast as it can.
    let stop = Arc::new(AtomicBool::new(false));
    let flood = {
        let stop = Arc::clone(&stop);
        std::thread::spawn(move || {
            let s = UdpSocket::bind("127.0.0.2:0").unwrap();
            let payload = vec![0u8; 8448];
            while !stop.load(Ordering::Relaxed) {
                let _ = s.send_to(&payload, ("127.0.0.1", port));
            }
        })
    };
    std::thread::sleep(Duration::from_millis(2500));
    let (took, ok, err) = terminate(daemon, Duration::from_secs(15));
    stop.store(true, Ordering::Relaxed);
    flood.join().unwrap();
    assert!(ok, "daemon: {err}");
    assert!(
        took <= Duration::from_secs(1),
        "SIGTERM took {took:?} under the flood; {err}"
    );
}

/// A simulated drive fed to the daemon in real time; it is stopped at `stop_at` s into the
/// drive and started again (same config, same state file), the IMU stream going on.
#[test]
fn a_restart_while_driving_resumes_from_the_saved_state() {
    let dir = tempfile::tempdir().unwrap();
    let sim = short_drive_log(dir.path());
    let rec = read_log(&sim.join("sensors.mcap"));
    let truth = minenav::eval::read_tum(sim.join("truth.tum")).unwrap();
    let t0_sim = rec.imu[0].t;
    let t0_host = now_ns() + 1_500_000_000;
    let shift = t0_host - t0_sim;
    // Restart 7 s in: 4 s after the vehicle set off.
    let restart_sim = t0_sim + 7_000_000_000;
    let mut imu = SerialDevice::new(dir.path().join("imu"));
    // The wheels as two recordings: the first daemon's, up to the stop, and the second's.
    let (before, after): (Vec<_>, Vec<_>) = rec.wheel.iter().partition(|w| w.t < restart_sim);
    let (c1, c2) = (dir.path().join("w1.log"), dir.path().join("w2.log"));
    write_candump(&c1, &before, shift);
    write_candump(&c2, &after, shift);
    let prefix = format!("minenav-resume-{}", std::process::id());
    let sim_cfg = std::fs::read_to_string(sim.join("config.toml")).unwrap();
    let state = dir.path().join("state").join("nav-state.json");
    std::fs::create_dir_all(state.parent().unwrap()).unwrap();
    let write_cfg = |candump: &Path, name: &str| {
        let text = live_config(&sim_cfg, &imu.link, None, candump, None, &prefix).replacen(
            "[daemon]\n",
            &format!("[daemon]\nstate_file = \"{}\"\n", state.display()),
            1,
        );
        let p = dir.path().join(name);
        std::fs::write(&p, text).unwrap();
        p
    };
    let (cfg1, cfg2) = (write_cfg(&c1, "one.toml"), write_cfg(&c2, "two.toml"));
    let first = Daemon::start(&cfg1);

    let node = node_builder(None)
        .unwrap()
        .create::<iceoryx2::prelude::ipc::Service>()
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(20);
    let poses = loop {
        match open_pose_subscriber(&node, &prefix) {
            Ok(p) => break p,
            Err(e) => {
                assert!(Instant::now() < deadline, "no pose service: {e:#}");
                std::thread::sleep(Duration::from_millis(20));
            }
        }
    };
    let restart_host = restart_sim + shift;
    let stop_feeding = restart_sim + 6_000_000_000;
    let samples: Vec<_> = rec
        .imu
        .iter()
        .copied()
        .filter(|s| s.t < stop_feeding)
        .collect();
    let feeder = std::thread::spawn(move || {
        let mut enc = KvhEncoder::new(kvh_config()).unwrap();
        for s in &samples {
            sleep_until_ns(s.t + shift);
            imu.write(&kvh_bytes(&mut enc, s));
        }
        imu
    });
    let mut got: Vec<PosePayload> = Vec::new();
    let drain = |got: &mut Vec<PosePayload>| {
        while let Some(s) = poses.receive().unwrap() {
            got.push(*s);
        }
    };
    // Once poses flow, `minenav status` reads the live daemon's health (it waits for the next
    // 1 Hz report).
    let mut status_cmd = None;
    while now_ns() < restart_host {
        drain(&mut got);
        if status_cmd.is_none() && !got.is_empty() {
            let cfg = cfg1.clone();
            status_cmd = Some(std::thread::spawn(move || {
                Command::new(BIN)
                    .args(["status", "--json", "--config"])
                    .arg(cfg)
                    .output()
                    .unwrap()
            }));
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let err1 = first.stop();
    let out = status_cmd
        .expect("no pose before the restart")
        .join()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let health: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(health["poses"].as_u64().unwrap() > 0, "{health}");
    let first_id = got.last().map(|p| format!("{:016x}", p.instance_id));
    assert_eq!(
        health["instance_id"].as_str(),
        first_id.as_deref(),
        "{health}"
    );
    assert!(state.exists(), "no state saved on stop: {err1}");
    let second = Daemon::start(&cfg2);
    while !feeder.is_finished() {
        drain(&mut got);
        std::thread::sleep(Duration::from_millis(5));
    }
    let _imu = feeder.join().unwrap();
    std::thread::sleep(Duration::from_millis(200));
    drain(&mut got);
    let err2 = second.stop();

    let ids: Vec<u64> = {
        let mut v: Vec<u64> = got.iter().map(|p| p.instance_id).collect();
        v.dedup();
        v
    };
    assert_eq!(ids.len(), 2, "two daemon instances seen: {ids:?}\n{err2}");
    let resumed: Vec<_> = got.iter().filter(|p| p.instance_id == ids[1]).collect();
    assert!(
        resumed.len() > 300,
        "{} poses after the restart\n{err2}",
        resumed.len()
    );
    assert_eq!(resumed[0].seq, 0, "seq starts again with the new instance");
    let error = |p: &PosePayload| {
        let t = p.t_ns - shift;
        let j = truth
            .t_ns
            .binary_search(&t)
            .unwrap_or_else(|j| j.min(truth.len() - 1));
        let d = truth.poses[j].translation.vector;
        ((p.position_m[0] - d.x).powi(2) + (p.position_m[1] - d.y).powi(2)).sqrt()
    };
    // The first daemon's own error over its last second: what the restart starts from.
    let before = got
        .iter()
        .filter(|p| p.instance_id == ids[0] && p.t_ns > restart_host - 1_000_000_000)
        .map(error)
        .fold(0.0f64, f64::max);
    // The same drive without a restart (the offline replay of the log): the estimator's own
    // drift over the window, which the restart must not add more than 0.1 m to.
    let offline = dir.path().join("offline");
    assert!(
        Command::new(BIN)
            .arg("replay")
            .arg(sim.join("sensors.mcap"))
            .args(["--config"])
            .arg(sim.join("config.toml"))
            .arg("-o")
            .arg(&offline)
            .arg("--quiet")
            .status()
            .unwrap()
            .success()
    );
    let uninterrupted = minenav::eval::read_tum(offline.join("trajectory.tum")).unwrap();
    let drift = |p: &PosePayload| {
        let t = p.t_ns - shift;
        let k = uninterrupted
            .t_ns
            .binary_search(&t)
            .unwrap_or_else(|k| k.min(uninterrupted.len() - 1));
        let j = truth
            .t_ns
            .binary_search(&t)
            .unwrap_or_else(|j| j.min(truth.len() - 1));
        let (e, d) = (
            uninterrupted.poses[k].translation.vector,
            truth.poses[j].translation.vector,
        );
        ((e.x - d.x).powi(2) + (e.y - d.y).powi(2)).sqrt()
    };
    let added = resumed
        .iter()
        .map(|p| error(p) - drift(p))
        .fold(f64::MIN, f64::max);
    let mut worst = 0.0f64;
    for p in &resumed {
        assert!(
            p.status & status::RESUMED != 0 && p.status & status::NAVIGATING != 0,
            "a pose after the restart not flagged RESUMED + NAVIGATING: {:#x}\n{err2}",
            p.status
        );
        worst = worst.max(error(p));
    }
    eprintln!(
        "before the restart (last 1 s): worst horizontal error {before:.3} m; after it: {} \
         poses, all RESUMED, first {:.3} m, worst {worst:.3} m; the uninterrupted run's \
         worst over the same window {:.3} m; added by the restart at most {added:.3} m",
        resumed.len(),
        error(resumed[0]),
        resumed.iter().map(|p| drift(p)).fold(0.0f64, f64::max),
    );
    assert!(
        added <= 0.1,
        "the restart added {added:.3} m to the error ({worst:.3} m off the truth)\n{err2}"
    );
}

/// `check-config` on `text`: its exit status and what it said.
fn check_config(text: &str) -> (bool, String) {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("c.toml");
    std::fs::write(&p, text).unwrap();
    let out = Command::new(BIN)
        .arg("check-config")
        .arg(&p)
        .output()
        .unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn check_config_refuses_what_cannot_work_naming_key_and_line() {
    let base = "[origin]\nlatitude_deg = 39.0\nlongitude_deg = 110.0\nheight_m = 1200.0\n\
                [imu]\ndevice = \"/dev/ttyUSB0\"\nrate_hz = 100.0\n";
    let cases = [
        (
            format!("{base}[imu.kvh]\nrate_hz = 1000.0\n"),
            "`imu.kvh.rate_hz`",
            ":9:",
        ),
        (format!("{base}baud = 0\n"), "`imu.baud`", ":8:"),
        (
            format!("{base}[daemon]\nservice_prefix = \"{}\"\n", "p".repeat(300)),
            "`daemon.service_prefix`",
            ":9:",
        ),
        (
            format!(
                "{base}[[lidar]]\nname = \"a\"\nmodel = \"hap\"\naddress = \"0.0.0.0:57000\"\n\
                 sensor_address = \"192.168.1.10\"\n\
                 [[lidar]]\nname = \"b\"\nmodel = \"hap\"\naddress = \"192.168.1.2:57000\"\n\
                 sensor_address = \"192.168.1.11\"\n"
            ),
            "`lidar[1].address`",
            ":16:",
        ),
    ];
    for (text, key, line) in &cases {
        let (ok, err) = check_config(text);
        assert!(!ok, "accepted:\n{text}");
        assert!(
            err.contains(key) && err.contains(line),
            "error should name {key} at {line}: {err}"
        );
        assert!(!err.contains("panicked"), "{err}");
    }
}

#[test]
fn a_replay_of_a_missing_or_foreign_file_fails() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("c.toml");
    std::fs::write(
        &cfg,
        format!(
            "[origin]\nlatitude_deg = 39.0\nlongitude_deg = 110.0\nheight_m = 1200.0\n\
             [daemon]\nservice_prefix = \"minenav-badreplay-{}\"\n",
            std::process::id()
        ),
    )
    .unwrap();
    let foreign = dir.path().join("notes.mcap");
    std::fs::write(&foreign, "this is not a sensor log\n").unwrap();
    for log in [dir.path().join("missing.mcap"), foreign] {
        let out = Command::new(BIN)
            .args(["run", "--config"])
            .arg(&cfg)
            .arg("--replay")
            .arg(&log)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{}: exit 0; {err}", log.display());
        assert!(
            err.contains(&log.display().to_string()),
            "names the file: {err}"
        );
    }
}

/// Another Unix user, sharing only the group, reads the pose (root can switch users; others
/// cannot run this and skip it). Both sides use one iceoryx2 config whose root path is in a
/// directory of that group, as the shipped unit sets up.
#[test]
fn a_consumer_of_another_user_reads_the_pose() {
    if unsafe { libc::geteuid() } != 0 {
        eprintln!("skipped: switching users needs root");
        return;
    }
    let (daemon_uid, consumer_uid, group) = (64_901u32, 64_902u32, 64_900u32);
    let dir = tempfile::tempdir().unwrap();
    let share = dir.path().join("run-minenav");
    std::fs::create_dir_all(share.join("iceoryx2")).unwrap();
    let chown = |p: &Path, mode: u32| {
        use std::os::unix::fs::PermissionsExt;
        std::os::unix::fs::chown(p, Some(daemon_uid), Some(group)).unwrap();
        std::fs::set_permissions(p, std::fs::Permissions::from_mode(mode)).unwrap();
    };
    // As systemd/minenav.tmpfiles lays it out; the temp dir itself must be traversable.
    chown(dir.path(), 0o755);
    chown(&share, 0o750);
    chown(&share.join("iceoryx2"), 0o770);
    let iox = share.join("iceoryx2.toml");
    std::fs::write(
        &iox,
        std::fs::read_to_string(
            Path::new(env!("CARGO_MANIFEST_DIR")).join("systemd/iceoryx2.toml"),
        )
        .unwrap()
        .replace(
            "/run/minenav/iceoryx2/",
            &format!("{}/", share.join("iceoryx2").display()),
        ),
    )
    .unwrap();
    chown(&iox, 0o644);
    // The replay of a small simulated drive stands in for the devices.
    let sim = dir.path().join("sim");
    assert!(
        Command::new(BIN)
            .args(["sim", "stationary", "--no-lidar", "-q", "-o"])
            .arg(&sim)
            .status()
            .unwrap()
            .success()
    );
    let prefix = format!("minenav-users-{}", std::process::id());
    let cfg = dir.path().join("run.toml");
    std::fs::write(
        &cfg,
        format!(
            "{}\n[daemon]\nservice_prefix = \"{prefix}\"\niceoryx2_config = \"{}\"\n",
            std::fs::read_to_string(sim.join("config.toml")).unwrap(),
            iox.display()
        ),
    )
    .unwrap();
    for p in [
        &sim,
        &sim.join("sensors.mcap"),
        &sim.join("config.toml"),
        &cfg,
    ] {
        chown(p, 0o755);
    }
    let as_user = |uid: u32| {
        let mut c = Command::new("setpriv");
        c.arg(format!("--reuid={uid}"))
            .arg(format!("--regid={group}"))
            .arg("--clear-groups")
            .arg("--");
        c
    };
    let consumer_bin = Path::new(BIN)
        .parent()
        .unwrap()
        .join("examples")
        .join("pose_consumer");
    assert!(consumer_bin.exists(), "{} missing", consumer_bin.display());
    let consumer = as_user(consumer_uid)
        .arg(&consumer_bin)
        .args(["--prefix", &prefix, "--count", "50", "--timeout-s", "60"])
        .arg("--iceoryx2-config")
        .arg(&iox)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let daemon = as_user(daemon_uid)
        .arg(BIN)
        .args(["run", "--config"])
        .arg(&cfg)
        .arg("--replay")
        .arg(sim.join("sensors.mcap"))
        .args(["--speed", "4"])
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let out = consumer.wait_with_output().unwrap();
    let d = daemon.wait_with_output().unwrap();
    let (cout, cerr, derr) = (
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr),
        String::from_utf8_lossy(&d.stderr),
    );
    assert!(d.status.success(), "daemon (uid {daemon_uid}): {derr}");
    assert!(
        out.status.success(),
        "consumer (uid {consumer_uid}): {cerr}\ndaemon: {derr}"
    );
    assert_eq!(cout.lines().count(), 50, "{cout}");
}
