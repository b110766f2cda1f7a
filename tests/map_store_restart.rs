//! The map on disk across a crash (issue 18), at the backend's seam: the short corridor with
//! its LiDAR gives the backend's inputs (keyframes, tags); a crash is simulated after k of
//! them were committed, with the (k+1)-th cut part-way through its write (what `kill -9` or a
//! power cut leaves). The restarted backend, restored from the store, has every committed
//! keyframe, the same graph poses and correction as the uninterrupted backend had after k
//! inputs, bit for bit, and after the rest of the drive the same final poses: the same frame.
//! And the daemon itself: `minenav run --replay` killed with SIGKILL at random moments,
//! restarted on the rest of the drive, resumes with every keyframe it had committed.

mod common;

use minenav::backend::{Backend, BackendInput};
use minenav::config::Config;
use minenav::runtime::backend::{MapOdomCell, backend_of};
use minenav::runtime::map_store::{MapStore, restore};
use minenav::runtime::payload::PosePayload;
use minenav::runtime::published::status;
use rand::{RngExt, SeedableRng};
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const BIN: &str = env!("CARGO_BIN_EXE_minenav");

/// The short corridor with its LiDAR (3 s static start, 30 m), simulated into `dir/sim`.
fn lidar_sim(dir: &Path) -> std::path::PathBuf {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let scenario = dir.join("scenario.toml");
    std::fs::write(
        &scenario,
        std::fs::read_to_string(root.join("scenarios/short-corridor.toml"))
            .unwrap()
            .replace("static_start_s = 10.0", "static_start_s = 3.0")
            .replace("[40.0, 0.0, 0.0], [40.0, 21.5, 0.0]", "[30.0, 0.0, 0.0]"),
    )
    .unwrap();
    let sim = dir.join("sim");
    assert!(
        Command::new(BIN)
            .args(["sim", scenario.to_str().unwrap(), "-q", "-o"])
            .arg(&sim)
            .status()
            .unwrap()
            .success()
    );
    sim
}

/// The backend's inputs of [`lidar_sim`].
fn inputs(dir: &Path) -> (Config, Vec<BackendInput>) {
    common::backend_inputs(&lidar_sim(dir))
}

fn poses(b: &Backend) -> Vec<String> {
    b.keyframe_poses()
        .iter()
        .map(|p| format!("{p:?}"))
        .collect()
}

#[test]
fn a_crash_loses_no_committed_keyframe_and_keeps_the_frame() {
    let t0 = std::time::Instant::now();
    let dir = tempfile::tempdir().unwrap();
    let (cfg, all) = inputs(dir.path());
    let keyframes = all
        .iter()
        .filter(|i| matches!(i, BackendInput::Keyframe(_)))
        .count();
    assert!(keyframes >= 15, "{keyframes} keyframes");
    let origin = [
        cfg.origin.latitude_deg,
        cfg.origin.longitude_deg,
        cfg.origin.height_m,
    ];
    // The uninterrupted backend: its poses and correction after each input, and at the end.
    let mut b0 = backend_of(&cfg).unwrap();
    let mut after = Vec::new();
    let mut correction = None;
    for i in &all {
        correction = b0.handle(i).or(correction);
        after.push((
            poses(&b0),
            correction.map(|c| format!("{:?}", c.t_map_odom)),
        ));
    }
    let final_poses = poses(&b0);

    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(18);
    for trial in 0..4 {
        let k = rng.random_range(1..all.len() - 1);
        let map = dir.path().join(format!("state{trial}")).join("map");
        let (mut store, _, _) = MapStore::open(&map, origin).unwrap();
        for i in &all[..k] {
            store.append(i).unwrap();
        }
        // The next record's write cut part-way: append it, then cut the file inside it.
        let seg = map.join("seg-000001.log");
        let before = std::fs::metadata(&seg).unwrap().len();
        store.append(&all[k]).unwrap();
        drop(store);
        let full = std::fs::metadata(&seg).unwrap().len();
        let cut = rng.random_range(before + 1..full);
        std::fs::OpenOptions::new()
            .write(true)
            .open(&seg)
            .unwrap()
            .set_len(cut)
            .unwrap();

        let mut b1 = backend_of(&cfg).unwrap();
        let cell = MapOdomCell::default();
        let (mut store, rec) = restore::open(&map, origin, true, &mut b1, &cell).unwrap();
        let committed = all[..k]
            .iter()
            .filter(|i| matches!(i, BackendInput::Keyframe(_)))
            .count() as u64;
        eprintln!(
            "trial {trial}: crash after {k} of {} inputs ({committed} keyframes committed), \
             {} bytes of the next cut; restored {} keyframes, dropped {} bytes",
            all.len(),
            cut - before,
            rec.keyframes,
            rec.torn_bytes
        );
        assert_eq!(rec.records, k as u64);
        assert_eq!(rec.keyframes, committed);
        assert_eq!(rec.torn_bytes, cut - before);
        assert_eq!(poses(&b1), after[k - 1].0, "the graph as it was");
        if let Some(c) = &after[k - 1].1 {
            assert_eq!(&format!("{:?}", cell.get()), c, "the correction as it was");
        }
        // The drive goes on: the same frame, the same final poses.
        for i in &all[k..] {
            b1.handle(i);
            store.append(i).unwrap();
        }
        assert_eq!(poses(&b1), final_poses);
        // And the store now holds the whole drive.
        drop(store);
        let (_, back, rec) = MapStore::open(&map, origin).unwrap();
        assert_eq!((back.len(), rec.torn_bytes), (all.len(), 0));
    }
    eprintln!("took {:.1} s", t0.elapsed().as_secs_f64());
}

/// A start that aligns afresh (no saved navigation state) keeps the old map aside and begins
/// a new one: nothing is removed.
#[test]
fn a_fresh_alignment_keeps_the_old_map_aside() {
    let dir = tempfile::tempdir().unwrap();
    let origin = [39.0, 110.0, 1200.0];
    let map = dir.path().join("map");
    let (mut s, _, _) = MapStore::open(&map, origin).unwrap();
    s.append(&BackendInput::Beacon {
        t: 1,
        id: 3,
        position_g: nalgebra::Vector3::new(1.0, 2.0, 3.0),
    })
    .unwrap();
    drop(s);
    let cfg = Config::from_toml_str(
        "[origin]\nlatitude_deg = 39.0\nlongitude_deg = 110.0\nheight_m = 1200.0\n",
        "t",
    )
    .unwrap();
    let mut b = backend_of(&cfg).unwrap();
    let (_, rec) = restore::open(&map, origin, false, &mut b, &MapOdomCell::default()).unwrap();
    assert_eq!(rec.records, 0, "a new map");
    let aside: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .filter(|n| n.starts_with("map."))
        .collect();
    assert_eq!(aside.len(), 1, "{aside:?}");
    let (_, back, _) = MapStore::open(&dir.path().join(&aside[0]), origin).unwrap();
    assert_eq!(back.len(), 1);
}

#[test]
fn kill_9_in_a_replayed_drive_resumes_with_every_committed_keyframe() {
    let t0 = Instant::now();
    let dir = tempfile::tempdir().unwrap();
    let sim = lidar_sim(dir.path());
    let log: Vec<_> = minenav::log::LogReader::open(&sim.join("sensors.mcap"))
        .unwrap()
        .messages()
        .unwrap()
        .map(|m| m.unwrap().measurement)
        .collect();
    let base = std::fs::read_to_string(sim.join("config.toml")).unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
    // Two by default (≈ 20 s); MINENAV_KILL_TRIALS=10 for the ten.
    let trials: usize = std::env::var("MINENAV_KILL_TRIALS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(2);
    for trial in 0..trials {
        let state = dir.path().join(format!("state{trial}"));
        std::fs::create_dir_all(&state).unwrap();
        let prefix = format!("minenav-kill-{trial}-{}", std::process::id());
        let cfg = state.join("c.toml");
        std::fs::write(
            &cfg,
            format!(
                "{base}\n[daemon]\nservice_prefix = \"{prefix}\"\nstate_file = \"{}\"\n",
                state.join("nav-state.json").display()
            ),
        )
        .unwrap();
        let run = |log: &Path| {
            Command::new(BIN)
                .args(["run", "--config"])
                .arg(&cfg)
                .arg("--replay")
                .arg(log)
                .args(["--speed", "4"])
                .stderr(Stdio::piped())
                .spawn()
                .unwrap()
        };
        let kill_after = Duration::from_millis(rng.random_range(500..3500));
        let mut first = run(&sim.join("sensors.mcap"));
        let before = common::watch(&mut first, &prefix, Some(kill_after));
        // What was committed: a copy of the map read as the restart will read it.
        let copy = dir.path().join(format!("copy{trial}"));
        std::fs::create_dir_all(&copy).unwrap();
        for e in std::fs::read_dir(state.join("map")).unwrap() {
            let e = e.unwrap();
            std::fs::copy(e.path(), copy.join(e.file_name())).unwrap();
        }
        let c = Config::load(&cfg).unwrap();
        let o = [
            c.origin.latitude_deg,
            c.origin.longitude_deg,
            c.origin.height_m,
        ];
        let (_, saved, rec) = MapStore::open(&copy, o).unwrap();
        // The rest of the drive from the saved state's time.
        let text = std::fs::read_to_string(state.join("nav-state.json")).unwrap();
        let t_state = serde_json::from_str::<serde_json::Value>(&text).unwrap()["t_ns"]
            .as_i64()
            .unwrap();
        let rest = state.join("rest.mcap");
        let mut w = minenav::log::LogWriter::create(&rest).unwrap();
        for m in log.iter().filter(|m| m.time() > t_state) {
            w.write(m).unwrap();
        }
        w.finish().unwrap();
        let mut second = run(&rest);
        let after = common::watch(&mut second, &prefix, None);
        let out = second.wait_with_output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(out.status.success(), "{err}");
        assert!(
            err.contains(&format!(
                "map: {} keyframes ({} records) restored",
                rec.keyframes, rec.records
            )),
            "{} committed keyframes said restored: {err}",
            rec.keyframes
        );
        assert!(rec.keyframes > 0 || saved.is_empty());
        // The jump: where the two daemons published the same instant.
        let by_t: std::collections::HashMap<i64, &PosePayload> =
            before.iter().map(|p| (p.t_ns, p)).collect();
        let mut jump = 0.0f64;
        let mut overlap = 0;
        for p in &after {
            if let Some(q) = by_t.get(&p.t_ns) {
                let d: f64 = (0..3)
                    .map(|k| (p.position_m[k] - q.position_m[k]).powi(2))
                    .sum();
                jump = jump.max(d.sqrt());
                overlap += 1;
            }
        }
        assert!(
            after.iter().all(|p| p.status & status::RESUMED != 0),
            "resumed from the saved state"
        );
        eprintln!(
            "trial {trial}: SIGKILL {:.1} s after navigating; {} keyframes committed ({} torn \
             bytes); restart from the state at {:.2} s before the last pose; {} poses in both, \
             largest difference {:.4} m",
            kill_after.as_secs_f64(),
            rec.keyframes,
            rec.torn_bytes,
            (before.last().unwrap().t_ns - t_state) as f64 * 1e-9,
            overlap,
            jump
        );
        assert!(overlap > 0);
        assert!(jump <= 0.02, "position jump {jump} m at the restart");
        if trial == 0 {
            // `minenav map info|export` on the state directory: the whole drive's map.
            let (_, all, _) = MapStore::open(&state.join("map"), o).unwrap();
            let keyframes = all
                .iter()
                .filter(|i| matches!(i, BackendInput::Keyframe(_)))
                .count();
            let out = Command::new(BIN)
                .args(["map", "info", "--json", "--config"])
                .arg(&cfg)
                .arg(&state)
                .output()
                .unwrap();
            assert!(
                out.status.success(),
                "{}",
                String::from_utf8_lossy(&out.stderr)
            );
            let info: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
            assert_eq!(info["keyframes"], keyframes, "{info}");
            assert!(info["points"].as_u64().unwrap() > 1000, "{info}");
            let export = state.join("export");
            let out = Command::new(BIN)
                .args(["map", "export", "--format", "pcd", "--config"])
                .arg(&cfg)
                .arg(&state)
                .arg("-o")
                .arg(&export)
                .output()
                .unwrap();
            assert!(
                out.status.success(),
                "{}",
                String::from_utf8_lossy(&out.stderr)
            );
            assert!(export.join("map.pcd").metadata().unwrap().len() > 10_000);
            eprintln!(
                "map info on the state directory: {keyframes} keyframes, {} points",
                info["points"]
            );
        }
    }
    eprintln!("took {:.1} s", t0.elapsed().as_secs_f64());
}
