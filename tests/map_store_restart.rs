//! The map on disk across a crash (issue 18), at the backend's seam: the short corridor with
//! its LiDAR gives the backend's inputs (keyframes, tags); a crash is simulated after k of
//! them were committed, with the (k+1)-th cut part-way through its write (what `kill -9` or a
//! power cut leaves). The restarted backend, restored from the store, has every committed
//! keyframe, the same graph poses and correction as the uninterrupted backend had after k
//! inputs, bit for bit, and after the rest of the drive the same final poses: the same frame.
//! (The daemon process itself is not killed here: see the closing note of issue 18.)

use minenav::backend::{Backend, BackendInput};
use minenav::config::Config;
use minenav::estimator::Estimator;
use minenav::runtime::backend::{MapOdomCell, backend_of};
use minenav::runtime::map_store::{MapStore, restore};
use rand::{RngExt, SeedableRng};
use std::path::Path;
use std::process::Command;
use std::sync::{Arc, Mutex};

const BIN: &str = env!("CARGO_BIN_EXE_minenav");

/// The backend's inputs of the short corridor with its LiDAR (3 s static start, 30 m).
fn inputs(dir: &Path) -> (Config, Vec<BackendInput>) {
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
    let cfg = Config::load(&sim.join("config.toml")).unwrap();
    let mut est = Estimator::new(&cfg).unwrap();
    let got = Arc::new(Mutex::new(Vec::new()));
    let sink = Arc::clone(&got);
    est.set_backend_sink(Box::new(move |i| sink.lock().unwrap().push(i)));
    let reader = minenav::log::LogReader::open(&sim.join("sensors.mcap")).unwrap();
    let mut merge = minenav::merge::ReorderBuffer::with_capacity(1 << 16);
    for m in reader.messages().unwrap() {
        let m = m.unwrap().measurement;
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
