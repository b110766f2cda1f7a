//! The daemon's recording (`[record]`, issue 18):
//! - a drive run through `minenav run` (its replay feed at 8×, everything downstream live) is
//!   recorded; `minenav replay` of the recording gives every pose the daemon published, equal
//!   in every printed digit (TUM's 1 ns / 1 nm / 1e-9);
//! - files rotate by size and by time, the oldest go first to stay within the budget, and
//!   every message written is in a file, in order;
//! - a disk that fails with ENOSPC part-way: the file ends readable up to its last complete
//!   message, the failure is counted, a new file is tried 10 s (measurement time) later;
//! - a recording cut at random offsets (a power loss) reads up to its last complete message;
//! - with `MINENAV_TMPFS_TEST=1` as root: the daemon recording into a small tmpfs that fills
//!   during the drive publishes every pose and exits 0.

mod live_support;

use live_support::*;
use minenav::log::LogReader;
use minenav::runtime::payload::PosePayload;
use minenav::runtime::published::status;
use minenav::runtime::publisher::{node_builder, open_pose_subscriber};
use minenav::runtime::recorder::files::{Disk, Files, Storage};
use minenav::runtime::recorder::{RecordConfig, recorder};
use minenav::sensors::{ImuSample, LidarPoint, LidarScan, Measurement, WheelTicks};
use nalgebra::Vector3;
use std::io;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// IMU at 100 Hz from `t0`, wheel ticks at 20 Hz, a LiDAR scan of `points` points at 10 Hz.
fn drive(t0: i64, seconds: i64, points: usize) -> Vec<Measurement> {
    let mut out = Vec::new();
    for k in 0..seconds * 100 {
        let t = t0 + k * 10_000_000;
        let x = k as f64 * 1e-3;
        out.push(Measurement::Imu(ImuSample {
            t,
            gyro: Vector3::new(x, -x, 0.5 * x),
            accel: Vector3::new(0.1, 0.2, 9.8 + x),
        }));
        if k % 5 == 0 {
            out.push(Measurement::Wheel(WheelTicks {
                t,
                left: k,
                right: k + 1,
            }));
        }
        if k % 10 == 0 {
            out.push(Measurement::Lidar(LidarScan {
                t,
                sensor: "front".into(),
                points: (0..points)
                    .map(|i| LidarPoint {
                        x: i as f32 * 0.01,
                        y: 1.0,
                        z: -0.5,
                        intensity: (i % 200) as f32,
                        t_offset_ns: i as u32 * 1000,
                        ring: (i % 64) as u16,
                    })
                    .collect(),
            }));
        }
    }
    out
}

/// Offers `ms` to a recorder into `dir` through `storage`, pacing so the ring never fills;
/// returns its counters.
fn record(
    cfg: &RecordConfig,
    dir: &Path,
    storage: Box<dyn Storage>,
    ms: &[Measurement],
) -> minenav::runtime::recorder::RecorderStatsOwned {
    let (tap, body) = recorder(cfg, dir.to_path_buf(), storage);
    let t = std::thread::spawn(body);
    for (i, m) in ms.iter().enumerate() {
        tap.offer(m.clone());
        if i % 500 == 499 {
            std::thread::sleep(Duration::from_millis(30));
        }
    }
    drop(tap);
    t.join().unwrap()
}

fn read_all(path: &Path) -> (Vec<Measurement>, Option<String>) {
    let r = LogReader::open(path).unwrap();
    let mut got = Vec::new();
    for m in r.messages().unwrap() {
        match m {
            Ok(m) => got.push(m.measurement),
            Err(e) => return (got, Some(format!("{e:#}"))),
        }
    }
    (got, None)
}

fn recordings(dir: &Path) -> Vec<PathBuf> {
    minenav::runtime::recorder::files::list(dir)
        .unwrap()
        .into_iter()
        .map(|f| f.0)
        .collect()
}

#[test]
fn files_rotate_by_size_and_time_within_the_budget() {
    let dir = tempfile::tempdir().unwrap();
    let ms = drive(1_700_000_000_000_000_000, 30, 500);
    // By size: 0.2 MB files (a scan is ~11 kB), the budget 5 of them.
    let cfg = RecordConfig {
        enabled: true,
        max_file_mb: 0.2,
        max_file_s: 600.0,
        disk_budget_mb: 1.0,
        ..RecordConfig::default()
    };
    let stats = record(&cfg, dir.path(), Box::new(Files), &ms);
    assert_eq!(stats.written, ms.len() as u64, "{stats:?}");
    assert_eq!(stats.disk_errors + stats.queue_full, 0, "{stats:?}");
    let files = recordings(dir.path());
    let used: u64 = files.iter().map(|f| f.metadata().unwrap().len()).sum();
    eprintln!("{stats:?}; {} files, {used} bytes", files.len());
    assert!(stats.files_removed > 0, "the budget removed old files");
    assert_eq!(stats.files_opened, files.len() as u64 + stats.files_removed);
    assert!(used <= cfg.budget_bytes() + cfg.max_file_bytes() / 10);
    // What is left is the newest files, complete, and together the end of the input.
    let mut kept = Vec::new();
    for f in &files {
        let (got, err) = read_all(f);
        assert_eq!(err, None, "{} is a finished file", f.display());
        assert!(f.metadata().unwrap().len() <= cfg.max_file_bytes() + 20_000);
        kept.extend(got);
    }
    assert_eq!(kept[..], ms[ms.len() - kept.len()..]);

    // By time: 4 s files over 30 s of measurements, the budget roomy.
    let dir = tempfile::tempdir().unwrap();
    let cfg = RecordConfig {
        enabled: true,
        max_file_s: 4.0,
        ..RecordConfig::default()
    };
    let stats = record(&cfg, dir.path(), Box::new(Files), &ms);
    let files = recordings(dir.path());
    assert_eq!(files.len(), 8, "30 s in 4 s files: {stats:?}");
    let mut all = Vec::new();
    for f in &files {
        let (got, err) = read_all(f);
        assert_eq!(err, None);
        let span = got.last().unwrap().time() - got[0].time();
        assert!(span < 4_000_000_000, "{} spans {span} ns", f.display());
        all.extend(got);
    }
    assert_eq!(all, ms, "every message, in order");
}

/// A disk that takes `room` bytes, then fails every write with ENOSPC; with `refill`, room
/// for another `room` bytes comes back for the next file.
struct FillingDisk {
    room: std::sync::Arc<std::sync::Mutex<u64>>,
    file: std::fs::File,
}
impl io::Write for FillingDisk {
    fn write(&mut self, b: &[u8]) -> io::Result<usize> {
        let mut room = self.room.lock().unwrap();
        if *room == 0 {
            return Err(io::Error::from_raw_os_error(libc::ENOSPC));
        }
        let n = (b.len() as u64).min(*room) as usize;
        *room -= n as u64;
        self.file.write(&b[..n])
    }
    fn flush(&mut self) -> io::Result<()> {
        Ok(())
    }
}
impl Disk for FillingDisk {
    fn sync(&mut self) -> io::Result<()> {
        Ok(())
    }
}
struct FillingStorage {
    room: std::sync::Arc<std::sync::Mutex<u64>>,
    per_file: u64,
}
impl Storage for FillingStorage {
    fn create(&mut self, path: &Path) -> io::Result<Box<dyn Disk>> {
        *self.room.lock().unwrap() = self.per_file;
        Ok(Box::new(FillingDisk {
            room: self.room.clone(),
            file: std::fs::File::create(path)?,
        }))
    }
}

#[test]
fn a_full_disk_ends_the_file_readable_and_is_counted() {
    let dir = tempfile::tempdir().unwrap();
    let ms = drive(1_700_000_000_000_000_000, 30, 500);
    let cfg = RecordConfig {
        enabled: true,
        ..RecordConfig::default()
    };
    // 300 kB per file: the first fills ~3 s in, the next is tried 10 s later, and so on.
    let storage = FillingStorage {
        room: Default::default(),
        per_file: 300_000,
    };
    let stats = record(&cfg, dir.path(), Box::new(storage), &ms);
    eprintln!("{stats:?}");
    let files = recordings(dir.path());
    assert!(
        files.len() >= 2,
        "a new file 10 s after each failure: {files:?}"
    );
    assert!(stats.disk_errors >= 2, "{stats:?}");
    assert_eq!(stats.files_opened, files.len() as u64);
    assert!(stats.dropped_disk > 0);
    assert_eq!(
        stats.written + stats.dropped_disk + stats.not_encodable,
        ms.len() as u64,
        "each message written or counted: {stats:?}"
    );
    let (mut read, mut cut) = (0, 0);
    for f in &files {
        let (got, err) = read_all(f);
        // A file the disk filled is cut at the disk's size and reads up to the cut; the
        // others are finished.
        if err.is_some() {
            assert_eq!(f.metadata().unwrap().len(), 300_000);
            cut += 1;
        }
        // Every message read is the input's, in order, from where the file started.
        let start = ms.iter().position(|m| *m == got[0]).unwrap();
        assert_eq!(got[..], ms[start..start + got.len()]);
        read += got.len() as u64;
    }
    assert_eq!(cut, stats.disk_errors);
    // Lost: what the sink held (≤ 256 KiB, ~300 messages here) when its disk filled.
    assert!(
        read + 300 * stats.disk_errors >= stats.written,
        "{read} read of {}",
        stats.written
    );
}

/// Ends of the message records (opcode 0x05) of an unchunked MCAP file.
fn message_ends(bytes: &[u8]) -> Vec<usize> {
    let mut ends = Vec::new();
    let mut at = 8; // magic
    while at + 9 <= bytes.len() {
        let op = bytes[at];
        let len = u64::from_le_bytes(bytes[at + 1..at + 9].try_into().unwrap()) as usize;
        let end = at + 9 + len;
        if op == 0x05 {
            ends.push(end);
        }
        if op == 0x0f {
            break; // data end: the summary follows
        }
        at = end;
    }
    ends
}

#[test]
fn a_recording_cut_anywhere_reads_up_to_its_last_complete_message() {
    use rand::{RngExt, SeedableRng};
    let dir = tempfile::tempdir().unwrap();
    let ms = drive(1_700_000_000_000_000_000, 5, 300);
    let cfg = RecordConfig {
        enabled: true,
        ..RecordConfig::default()
    };
    record(&cfg, dir.path(), Box::new(Files), &ms);
    let file = recordings(dir.path()).remove(0);
    let bytes = std::fs::read(&file).unwrap();
    let ends = message_ends(&bytes);
    assert_eq!(ends.len(), ms.len());
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(18);
    let cut = dir.path().join("cut.mcap");
    for _ in 0..60 {
        let at = rng.random_range(8..bytes.len());
        std::fs::write(&cut, &bytes[..at]).unwrap();
        let (got, _) = read_all(&cut);
        let complete = ends.iter().filter(|&&e| e <= at).count();
        assert_eq!(got.len(), complete, "cut at {at} of {}", bytes.len());
        assert_eq!(got[..], ms[..complete]);
    }
}

fn prefix(name: &str) -> String {
    format!("minenav-rec-{name}-{}", std::process::id())
}

/// `minenav run --replay LOG --speed 8` with `extra` config; its published poses and stderr.
fn run_daemon(sim: &Path, prefix: &str, extra: &str, dir: &Path) -> (Vec<PosePayload>, String) {
    let cfg = dir.join(format!("{prefix}.toml"));
    let base = std::fs::read_to_string(sim.join("config.toml")).unwrap();
    std::fs::write(
        &cfg,
        format!("{base}\n[daemon]\nservice_prefix = \"{prefix}\"\n{extra}"),
    )
    .unwrap();
    let node = node_builder(None)
        .unwrap()
        .create::<iceoryx2::prelude::ipc::Service>()
        .unwrap();
    let mut daemon = Command::new(BIN)
        .args(["run", "--config"])
        .arg(&cfg)
        .arg("--replay")
        .arg(sim.join("sensors.mcap"))
        .args(["--speed", "8"])
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(20);
    let sub = loop {
        match open_pose_subscriber(&node, prefix) {
            Ok(s) => break s,
            Err(e) => {
                if daemon.try_wait().unwrap().is_some() {
                    let out = daemon.wait_with_output().unwrap();
                    panic!("daemon ended: {}", String::from_utf8_lossy(&out.stderr));
                }
                assert!(Instant::now() < deadline, "no pose service: {e:#}");
                std::thread::sleep(Duration::from_millis(2));
            }
        }
    };
    let mut got = Vec::new();
    while daemon.try_wait().unwrap().is_none() {
        while let Some(p) = sub.receive().unwrap() {
            got.push(*p);
        }
        std::thread::sleep(Duration::from_millis(3));
    }
    while let Some(p) = sub.receive().unwrap() {
        got.push(*p);
    }
    let out = daemon.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(out.status.success(), "daemon: {err}");
    (got, err)
}

/// A pose as `minenav replay` prints it in a TUM line.
fn tum_line(p: &PosePayload) -> String {
    let (s, ns) = (p.t_ns / 1_000_000_000, p.t_ns % 1_000_000_000);
    let q = p.quaternion_xyzw;
    let x = p.position_m;
    format!(
        "{s}.{ns:09} {:.9} {:.9} {:.9} {:.9} {:.9} {:.9} {:.9}",
        x[0], x[1], x[2], q[0], q[1], q[2], q[3]
    )
}

#[test]
fn a_recorded_drive_replays_to_the_published_trajectory() {
    let dir = tempfile::tempdir().unwrap();
    let sim = short_drive_log(dir.path());
    let rec = dir.path().join("rec");
    let (poses, err) = run_daemon(
        &sim,
        &prefix("replay"),
        &format!(
            "[record]\nenabled = true\ndirectory = \"{}\"\n",
            rec.display()
        ),
        dir.path(),
    );
    let files = recordings(&rec);
    assert_eq!(files.len(), 1, "{err}");
    let out = dir.path().join("offline");
    let st = Command::new(BIN)
        .arg("replay")
        .arg(&files[0])
        .arg("--config")
        .arg(sim.join("config.toml"))
        .arg("-o")
        .arg(&out)
        .arg("--quiet")
        .output()
        .unwrap();
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    let published = std::fs::read_to_string(out.join("published.tum")).unwrap();
    let offline: std::collections::HashMap<&str, &str> = published
        .lines()
        .filter(|l| !l.starts_with('#'))
        .filter_map(|l| l.split_once(' '))
        .collect();
    let navigating: Vec<_> = poses
        .iter()
        .filter(|p| p.status & status::NAVIGATING != 0)
        .collect();
    assert!(
        navigating.len() > 1000,
        "{} poses navigating",
        navigating.len()
    );
    let mut differ = 0;
    for p in &navigating {
        let line = tum_line(p);
        let (t, rest) = line.split_once(' ').unwrap();
        match offline.get(t) {
            Some(r) if *r == rest => {}
            other => {
                if differ < 3 {
                    eprintln!("live    {line}\nreplay  {t} {other:?}");
                }
                differ += 1;
            }
        }
    }
    eprintln!(
        "{} poses published, {} navigating; the replay of the recording differs in {differ}",
        poses.len(),
        navigating.len()
    );
    assert_eq!(differ, 0);
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["consumed_order"], true);
}

/// Root only, with `MINENAV_TMPFS_TEST=1`: a 256 kB tmpfs fills during the drive.
#[test]
fn a_filling_tmpfs_never_stops_the_navigation() {
    if std::env::var_os("MINENAV_TMPFS_TEST").is_none() {
        eprintln!("skipped: set MINENAV_TMPFS_TEST=1 (as root) to mount a small tmpfs");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let sim = short_drive_log(dir.path());
    let mnt = dir.path().join("small");
    std::fs::create_dir(&mnt).unwrap();
    let ok = Command::new("mount")
        .args(["-t", "tmpfs", "-o", "size=256k", "tmpfs"])
        .arg(&mnt)
        .status()
        .unwrap();
    assert!(ok.success(), "mount needs root");
    struct Unmount(PathBuf);
    impl Drop for Unmount {
        fn drop(&mut self) {
            let _ = Command::new("umount").arg(&self.0).status();
        }
    }
    let _guard = Unmount(mnt.clone());
    let (plain, _) = run_daemon(&sim, &prefix("plain"), "", dir.path());
    let (poses, err) = run_daemon(
        &sim,
        &prefix("tmpfs"),
        &format!(
            "[record]\nenabled = true\ndirectory = \"{}\"\nmax_file_mb = 10.0\ndisk_budget_mb = 100.0\n",
            mnt.display()
        ),
        dir.path(),
    );
    assert!(err.contains("closed, recording again"), "{err}");
    assert_eq!(poses.len(), plain.len(), "every pose published");
    let files = recordings(&mnt);
    let (got, damage) = read_all(&files[0]);
    eprintln!(
        "{} poses; {} files on the tmpfs, the first {} messages ({damage:?})",
        poses.len(),
        files.len(),
        got.len()
    );
    assert!(got.len() > 100);
}

/// SIGTERM part-way through a drive: the daemon finishes its work — the recording closed with
/// its summary (every message the estimator consumed in it) — tells systemd STOPPING=1, and
/// exits 0.
#[test]
fn sigterm_closes_the_recording_notifies_stopping_and_exits_0() {
    use std::os::linux::net::SocketAddrExt;
    use std::os::unix::net::{SocketAddr, UnixDatagram};
    let dir = tempfile::tempdir().unwrap();
    let sim = short_drive_log(dir.path());
    let prefix = prefix("sigterm");
    let rec = dir.path().join("rec");
    let cfg = dir.path().join("c.toml");
    let base = std::fs::read_to_string(sim.join("config.toml")).unwrap();
    std::fs::write(
        &cfg,
        format!(
            "{base}\n[daemon]\nservice_prefix = \"{prefix}\"\n[record]\nenabled = true\n\
             directory = \"{}\"\n",
            rec.display()
        ),
    )
    .unwrap();
    let name = format!("minenav-rec-notify-{}", std::process::id());
    let sock =
        UnixDatagram::bind_addr(&SocketAddr::from_abstract_name(name.as_bytes()).unwrap()).unwrap();
    sock.set_read_timeout(Some(Duration::from_millis(100)))
        .unwrap();
    let daemon = Command::new(BIN)
        .args(["run", "--config"])
        .arg(&cfg)
        .arg("--replay")
        .arg(sim.join("sensors.mcap"))
        .args(["--speed", "2"])
        .env("NOTIFY_SOCKET", format!("@{name}"))
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut msgs = Vec::new();
    let mut buf = [0u8; 512];
    let mut termed = None;
    let start = Instant::now();
    while start.elapsed() < Duration::from_secs(30) {
        if let Ok(n) = sock.recv(&mut buf) {
            msgs.push(String::from_utf8_lossy(&buf[..n]).to_string());
        }
        if termed.is_none() && msgs.iter().any(|m| m.starts_with("STATUS=navigating")) {
            let _ = Command::new("kill").arg(daemon.id().to_string()).status();
            termed = Some(Instant::now());
        }
        if msgs.iter().any(|m| m.contains("STOPPING=1")) {
            break;
        }
    }
    let out = daemon.wait_with_output().unwrap();
    let took = termed.expect("navigating before the SIGTERM").elapsed();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "exit 0 on SIGTERM: {err}");
    assert!(msgs.iter().any(|m| m.contains("STOPPING=1")), "{msgs:?}");
    let files = recordings(&rec);
    assert_eq!(files.len(), 1, "{err}");
    let (got, damage) = read_all(&files[0]);
    assert_eq!(damage, None, "the recording is finished, summary and all");
    let summary = LogReader::open(&files[0]).unwrap().summary().unwrap();
    assert!(summary.from_index, "its summary section is there");
    assert_eq!(summary.message_count, got.len() as u64);
    eprintln!(
        "stopped {:.2} s after SIGTERM; {} messages recorded (of the drive's {})",
        took.as_secs_f64(),
        got.len(),
        read_all(&sim.join("sensors.mcap")).0.len()
    );
    // Stopped part-way: the drive was not over.
    assert!(got.len() < read_all(&sim.join("sensors.mcap")).0.len());
}
