//! Latency of the daemon: last byte of an M-SINS frame written into the serial line (a pty) →
//! the pose of that sample visible to a subscriber in another process (this one; the daemon is
//! `minenav run`). The subscriber polls the pose service; p50, p99 and max over N samples.
//!
//! `cargo bench --bench pose_latency` (N = 3000 samples at 200 Hz, ≈ 15 s). The daemon
//! measured is `$MINENAV_BIN` if set (e.g. the static release binary), else the bench's own.
//! `MINENAV_CHURN=1`: meanwhile a second subscriber (its own node, its own thread) connects
//! and leaves every second, as consumers that restart do.
//! `MINENAV_VIEW_CLIENTS=N`: the daemon serves the live view (`[view] enabled`) and N Foxglove
//! clients (`benches/view_load.py client`: the published protocol in Python) subscribe to every
//! channel and read while the latency is measured (N = 0: the view on, nobody connected).

#[path = "../tests/live_support/mod.rs"]
mod live_support;

use live_support::*;
use minenav::runtime::publisher::open_pose_subscriber;
use minenav_drivers::kvh::KvhEncoder;
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

const N: usize = 3000;
const RATE_HZ: f64 = 200.0;

fn main() {
    let dir = tempfile::tempdir().unwrap();
    let mut imu = SerialDevice::new(dir.path().join("imu"));
    let prefix = format!("minenav-latency-{}", std::process::id());
    let kvh = KVH_TOML.replace("rate_hz = 100.0", &format!("rate_hz = {RATE_HZ}"));
    let view_clients: Option<usize> = std::env::var("MINENAV_VIEW_CLIENTS")
        .ok()
        .map(|v| v.parse().expect("MINENAV_VIEW_CLIENTS: a number"));
    let view_port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let view_toml = match view_clients {
        Some(_) => format!("[view]\nenabled = true\nport = {view_port}\n"),
        None => String::new(),
    };
    let cfg = dir.path().join("latency.toml");
    std::fs::write(
        &cfg,
        format!(
            "[origin]\nlatitude_deg = 39.0\nlongitude_deg = 110.0\nheight_m = 1200.0\n\
             [imu]\nrate_hz = {RATE_HZ}\ndevice = \"{}\"\n{kvh}\n\
             [alignment]\nstatic_duration_s = 2.0\n[daemon]\nservice_prefix = \"{prefix}\"\n{view_toml}",
            imu.link.display()
        ),
    )
    .unwrap();
    let bin = std::env::var("MINENAV_BIN").unwrap_or_else(|_| BIN.to_string());
    let mut daemon = Command::new(&bin)
        .arg("run")
        .arg("--config")
        .arg(&cfg)
        .env("RUST_LOG", "warn")
        .stderr(Stdio::inherit())
        .spawn()
        .expect("daemon");
    let node = iceoryx2::prelude::NodeBuilder::new()
        .create::<iceoryx2::prelude::ipc::Service>()
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(20);
    let subscriber = loop {
        if let Ok(s) = open_pose_subscriber(&node, &prefix) {
            break s;
        }
        assert!(Instant::now() < deadline, "daemon did not start");
        std::thread::sleep(Duration::from_millis(10));
    };
    let mut cfg_kvh = kvh_config();
    cfg_kvh.rate_hz = RATE_HZ;
    let mut enc = KvhEncoder::new(cfg_kvh).unwrap();
    let sample = minenav::sensors::ImuSample {
        t: 0,
        gyro: nalgebra::Vector3::new(0.0, 5.6e-5, 4.6e-5),
        accel: nalgebra::Vector3::new(0.0, 0.0, 9.80),
    };
    // Warm-up: frames until the daemon has the port open and publishes, then drain, so that
    // the measured frames map one to one onto the poses after `last_seq`.
    let mut last_seq = None;
    let warm_until = Instant::now() + Duration::from_secs(20);
    let mut warm_poses = 0;
    while warm_poses < 40 {
        assert!(Instant::now() < warm_until, "no poses from the daemon");
        imu.write(&kvh_bytes(&mut enc, &sample));
        std::thread::sleep(Duration::from_secs_f64(1.0 / RATE_HZ));
        while let Some(s) = subscriber.receive().unwrap() {
            last_seq = Some(s.seq);
            warm_poses += 1;
        }
    }
    std::thread::sleep(Duration::from_millis(100));
    while let Some(s) = subscriber.receive().unwrap() {
        last_seq = Some(s.seq);
    }
    let first_seq = last_seq.unwrap() + 1;
    let root = env!("CARGO_MANIFEST_DIR");
    let mut clients: Vec<std::process::Child> = (0..view_clients.unwrap_or(0))
        .map(|_| {
            Command::new("python3")
                .arg(format!("{root}/benches/view_load.py"))
                .args(["client", "--url", &format!("ws://127.0.0.1:{view_port}")])
                .args(["--seconds", &format!("{}", N as f64 / RATE_HZ + 10.0)])
                .stdout(Stdio::piped())
                .spawn()
                .expect("python3 benches/view_load.py client")
        })
        .collect();
    if !clients.is_empty() {
        // Connected and subscribed before the measured frames (the poses flow meanwhile).
        for _ in 0..400 {
            imu.write(&kvh_bytes(&mut enc, &sample));
            std::thread::sleep(Duration::from_secs_f64(1.0 / RATE_HZ));
        }
        std::thread::sleep(Duration::from_millis(100));
        while let Some(s) = subscriber.receive().unwrap() {
            last_seq = Some(s.seq);
        }
    }
    let first_seq = if clients.is_empty() {
        first_seq
    } else {
        last_seq.unwrap() + 1
    };
    let churn_stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let churn = std::env::var_os("MINENAV_CHURN").map(|_| {
        let (stop, prefix) = (Arc::clone(&churn_stop), prefix.clone());
        std::thread::spawn(move || {
            let mut cycles = 0u32;
            while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                let node = iceoryx2::prelude::NodeBuilder::new()
                    .create::<iceoryx2::prelude::ipc::Service>()
                    .unwrap();
                let sub = open_pose_subscriber(&node, &prefix).unwrap();
                std::thread::sleep(Duration::from_millis(500));
                while sub.receive().unwrap().is_some() {}
                drop(sub);
                drop(node);
                cycles += 1;
                std::thread::sleep(Duration::from_millis(500));
            }
            cycles
        })
    });
    let written: Arc<Mutex<Vec<Instant>>> = Arc::new(Mutex::new(Vec::with_capacity(N)));
    let writer = {
        let written = Arc::clone(&written);
        std::thread::spawn(move || {
            let start = Instant::now();
            for k in 0..N {
                let due = start + Duration::from_secs_f64(k as f64 / RATE_HZ);
                if let Some(d) = due.checked_duration_since(Instant::now()) {
                    std::thread::sleep(d);
                }
                let bytes = kvh_bytes(&mut enc, &sample);
                imu.write(&bytes);
                written.lock().unwrap().push(Instant::now());
            }
            imu
        })
    };
    // Poll: a pose is "visible" when receive() returns it.
    let mut seen: Vec<Instant> = Vec::with_capacity(N);
    let end = Instant::now() + Duration::from_secs_f64(N as f64 / RATE_HZ + 10.0);
    while seen.len() < N && Instant::now() < end {
        match subscriber.receive().unwrap() {
            Some(s) => {
                let t = Instant::now();
                assert_eq!(s.seq - first_seq, seen.len() as u64, "pose lost");
                seen.push(t);
            }
            // Yield rather than spin: on a small machine the daemon needs the core.
            None => std::thread::yield_now(),
        }
    }
    let _imu = writer.join().unwrap();
    churn_stop.store(true, std::sync::atomic::Ordering::Relaxed);
    let churned = churn.map(|t| t.join().unwrap());
    let _ = Command::new("kill").arg(daemon.id().to_string()).status();
    let _ = daemon.wait();
    // Each client prints what it received (per channel).
    let received: Vec<String> = clients
        .iter_mut()
        .map(|c| {
            let _ = c.wait();
            let mut s = String::new();
            if let Some(out) = c.stdout.as_mut() {
                let _ = std::io::Read::read_to_string(out, &mut s);
            }
            s.trim().to_string()
        })
        .collect();
    let written = written.lock().unwrap();
    let mut lat: Vec<f64> = seen
        .iter()
        .zip(written.iter())
        .map(|(s, w)| s.saturating_duration_since(*w).as_secs_f64() * 1e6)
        .collect();
    assert_eq!(lat.len(), N, "{} poses for {N} frames", seen.len());
    lat.sort_by(f64::total_cmp);
    let q = |p: f64| lat[((lat.len() - 1) as f64 * p).round() as usize];
    println!(
        "pose latency, last byte written → pose received (N = {N} at {RATE_HZ} Hz{}{}): \
         p50 {:.0} µs, p90 {:.0} µs, p99 {:.0} µs, max {:.0} µs",
        churned.map_or(String::new(), |c| format!(
            ", a second subscriber connected and left {c} times"
        )),
        view_clients.map_or(String::new(), |n| format!(
            ", the view on with {n} clients; they received {received:?}"
        )),
        q(0.5),
        q(0.9),
        q(0.99),
        q(1.0)
    );
}
