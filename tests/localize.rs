//! Localization on a saved map (`[mode] kind = "localize"`, `minenav replay --localize`): the
//! short corridor is mapped, then driven again the other way round — from the side roadway,
//! slower, the start position from the target there — on the saved map, frozen. The pose is
//! `MAP_LOCKED` from the first sweeps and on the truth; the map is not grown. The same second
//! drive through 20 m of relined roadway (new walls inside both ribs, a lowered roof) loses the
//! lock there, says so, goes on on INS and wheels, and locks again past it. The saved map may
//! be a daemon's state directory (its backend inputs) as well as a replay's output.
//!
//! Map update: a later mapping drive through the relined stretch (`minenav map update`)
//! replaces the old ribs there with the new walls, keeps the end of the side roadway it did
//! not drive to, and a drive on the updated map no longer loses the lock there.

mod common;

use minenav::replay::{ReplayArgs, run};
use minenav::sim::{Scenario, SimOptions, simulate};
use std::path::Path;

const SECOND_DRIVE: &str = r#"waypoints = [[40.0, 18.0, 0.0], [40.0, 0.0, 0.0], [0.0, 0.0, 0.0]]
speed_mps = 2.0"#;

/// 20 m of the main roadway relined: walls 0.5-1.5 m inside both ribs, the roof lowered.
const RELINED: &str = r#"
[[network.clutter.boxes]]
base_centre = [20.0, 2.0, 0.0]
size_m = [20.0, 1.0, 4.5]
[[network.clutter.boxes]]
base_centre = [20.0, -2.0, 0.0]
size_m = [20.0, 1.0, 4.5]
[[network.clutter.boxes]]
base_centre = [20.0, 0.0, 3.0]
size_m = [20.0, 5.0, 1.5]
"#;

fn short_corridor_text() -> String {
    std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/scenarios/short-corridor.toml"
    ))
    .expect("scenario file")
}

/// The short corridor driven from the side roadway back to the start, 2 m/s, its own noise.
fn second_drive(seed: u64, extra: &str) -> Scenario {
    drive(seed, 1, SECOND_DRIVE, extra)
}

/// The short corridor with its own noise `seed`, on day `day` (1: the first drive's), along
/// `route`, with `extra` in the world.
fn drive(seed: u64, day: u32, route: &str, extra: &str) -> Scenario {
    let text = short_corridor_text()
        .replace("seed = 7", &format!("seed = {seed}"))
        .replace(
            "start_time = 2026-01-01T00:00:00Z",
            &format!("start_time = 2026-01-{day:02}T00:00:00Z"),
        )
        .replace(
            "waypoints = [[0.0, 0.0, 0.0], [40.0, 0.0, 0.0], [40.0, 21.5, 0.0]]\nspeed_mps = 3.0",
            route,
        )
        + extra;
    assert!(text.contains(route), "the route was replaced");
    Scenario::from_toml(&text, "second-drive").expect("valid scenario")
}

fn sim(scenario: &Scenario, dir: &Path) {
    simulate(
        scenario,
        dir,
        &SimOptions {
            no_lidar: false,
            progress: false,
        },
    )
    .expect("simulation runs");
}

/// Replays `dir`'s log into `dir/name`, localizing on `map` when given; the start position
/// from the targets (not the simulator's true start).
fn replay(dir: &Path, name: &str, map: Option<&Path>) -> serde_json::Value {
    let text = std::fs::read_to_string(dir.join("config.toml")).expect("config");
    let text = text.replace(
        "position_source = \"configured\"",
        "position_source = \"target\"",
    );
    replay_with(dir, name, map, "config-target.toml", &text, &[])
}

/// Replays `dir`'s log into `dir/name` with the config `text` (written to `dir/file`),
/// localizing on `map` when given, the inputs `disable`d.
fn replay_with(
    dir: &Path,
    name: &str,
    map: Option<&Path>,
    file: &str,
    text: &str,
    disable: &[&str],
) -> serde_json::Value {
    let config = dir.join(file);
    std::fs::write(&config, text).expect("write config");
    run(&ReplayArgs {
        log: dir.join("sensors.mcap"),
        config,
        output: dir.join(name),
        disable: disable.iter().map(|d| d.to_string()).collect(),
        quiet: true,
        localize: map.map(Path::to_path_buf),
        view: Default::default(),
    })
    .expect("replay runs");
    common::summary(dir, name)
}

/// Replays `dir` into `dir/name` on the saved map `map`: the lock is never lost, no sweep
/// mismatches, and the APE stays under `ape_m`. Returns the summary.
fn localized_throughout(dir: &Path, name: &str, map: &Path, ape_m: f64) -> serde_json::Value {
    let s = replay(dir, name, Some(map));
    let l = &s["counters"]["localize"];
    eprintln!("{name} on {}: {l}", map.display());
    assert_eq!(l["unlocks"], 0, "{l}");
    assert_eq!(l["sweeps_mismatch"], 0, "{l}");
    let ape = ape_max(dir, name);
    assert!(ape < ape_m, "APE max {ape:.4} m on {}", map.display());
    s
}

fn ape_max(dir: &Path, name: &str) -> f64 {
    ape_after(dir, name, f64::INFINITY).0
}

/// The APE of `dir/name` against the truth: its max over the whole drive, and the number and
/// the max of the poses after `t_s` (s).
fn ape_after(dir: &Path, name: &str, t_s: f64) -> (f64, usize, f64) {
    let est = minenav::eval::read_tum(dir.join(name).join("trajectory.tum")).expect("trajectory");
    let e = common::eval(&common::truth(dir), &est);
    let after: Vec<f64> = e
        .truth
        .t_ns
        .iter()
        .zip(&e.ape)
        .filter(|(t, _)| **t as f64 * 1e-9 > t_s)
        .map(|(_, a)| *a)
        .collect();
    let after_max = after.iter().cloned().fold(0.0, f64::max);
    (e.ape_stats.max, after.len(), after_max)
}

/// Published statuses (`published.tum` has none): the degeneracy log's outcomes per sweep.
fn outcomes(dir: &Path, name: &str) -> Vec<(f64, String, f64)> {
    std::fs::read_to_string(dir.join(name).join("degeneracy.jsonl"))
        .expect("degeneracy log")
        .lines()
        .map(|l| {
            let r: serde_json::Value = serde_json::from_str(l).expect("json line");
            let points = r["points"].as_f64().unwrap_or(0.0).max(1.0);
            (
                r["t"].as_f64().expect("t"),
                r["outcome"].as_str().unwrap_or("").to_string(),
                r["matched"].as_f64().unwrap_or(0.0) / points,
            )
        })
        .collect()
}

#[test]
fn a_second_drive_localizes_on_the_saved_map_and_a_relined_roadway_unlocks_it() {
    let tmp = tempfile::tempdir().expect("tmp");
    let first = tmp.path().join("first");
    sim(&Scenario::load("short-corridor").expect("builtin"), &first);
    replay(&first, "out", None);
    let saved = first.join("out");
    let saved_map = std::fs::metadata(saved.join("map.json")).expect("map saved");

    // The second drive, the roadway as mapped.
    let second = tmp.path().join("second");
    sim(&second_drive(8, ""), &second);
    let s = localized_throughout(&second, "loc", &saved, 0.03);
    let l = &s["counters"]["localize"];
    assert_eq!(
        s["start_position"]["source"], "target",
        "{}",
        s["start_position"]
    );
    // Locked with the first sweep after the alignment (the static period is 10 s).
    let first_lock = l["first_lock_s"].as_f64().expect("locked");
    let t0 = outcomes(&second, "loc")[0].0;
    assert!(
        first_lock - t0 < 0.5,
        "locked {:.2} s after the first sweep",
        first_lock - t0
    );
    // Nothing added: no keyframe, no map written, the saved map untouched.
    assert_eq!(s["map"]["keyframes"], 0);
    assert!(!second.join("loc/map.pcd").exists());
    let after = std::fs::metadata(saved.join("map.json")).expect("map still there");
    assert_eq!(saved_map.modified().ok(), after.modified().ok());

    // The daemon on the same drive (`minenav run --replay`, [mode] in its config): its
    // consumers see MAP_LOCKED once it navigates, never MAP_CORRECTED (no backend).
    let prefix = format!("minenav-test-localize-{}", std::process::id());
    let cfg = second.join("config-daemon.toml");
    let base = std::fs::read_to_string(second.join("config-target.toml")).expect("config");
    std::fs::write(
        &cfg,
        format!(
            "{base}\n[daemon]\nservice_prefix = \"{prefix}\"\n[mode]\nkind = \"localize\"\nmap = \"{}\"\n",
            saved.display()
        ),
    )
    .expect("write config");
    let mut daemon = std::process::Command::new(env!("CARGO_BIN_EXE_minenav"))
        .args(["run", "--config"])
        .arg(&cfg)
        .arg("--replay")
        .arg(second.join("sensors.mcap"))
        .args(["--speed", "4"])
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("daemon starts");
    let poses = common::watch(&mut daemon, &prefix, None);
    let out = daemon.wait_with_output().expect("daemon ends");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    use minenav::runtime::published::status;
    let navigating: Vec<_> = poses
        .iter()
        .filter(|p| p.status & status::NAVIGATING != 0)
        .collect();
    let locked = navigating
        .iter()
        .filter(|p| p.status & status::MAP_LOCKED != 0)
        .count();
    eprintln!(
        "daemon: {} poses, {} navigating, {locked} MAP_LOCKED",
        poses.len(),
        navigating.len()
    );
    assert!(navigating.len() > 1000 && locked * 100 >= navigating.len() * 95);
    assert!(poses.iter().all(|p| p.status & status::MAP_CORRECTED == 0));

    // The same map saved the daemon's way: the first drive's backend inputs in a state
    // directory's map store.
    let state = tmp.path().join("state");
    let (cfg, inputs) = common::backend_inputs(&first);
    let o = &cfg.origin;
    let origin = [o.latitude_deg, o.longitude_deg, o.height_m];
    let (mut store, ..) =
        minenav::runtime::map_store::MapStore::open(&state.join("map"), origin).expect("store");
    for i in &inputs {
        store.append(i).expect("append");
    }
    drop(store);
    localized_throughout(&second, "loc-state", &state, 0.03);

    // The same drive through 20 m of relined roadway.
    let changed = tmp.path().join("changed");
    sim(&second_drive(9, RELINED), &changed);
    let s = replay(&changed, "loc", Some(&saved));
    let l = &s["counters"]["localize"];
    eprintln!("relined roadway: {l}");
    assert!(l["sweeps_mismatch"].as_u64().unwrap() >= 5, "{l}");
    assert_eq!(
        s["counters"]["lidar"]["refused"]["map_mismatch"],
        l["sweeps_mismatch"]
    );
    assert_eq!(
        (&l["unlocks"], &l["relocks"]),
        (&1.into(), &1.into()),
        "{l}"
    );
    // The refusals lie inside the relined stretch (x 10..30 m, driven towards -x at 2 m/s:
    // after the first 18 m of route and the static period), and sweeps past it lock again.
    let out = outcomes(&changed, "loc");
    let refused: Vec<f64> = out
        .iter()
        .filter(|o| o.1 == "refused")
        .map(|o| o.0)
        .collect();
    let last_refused = refused.iter().cloned().fold(f64::MIN, f64::max);
    let updated_after = out
        .iter()
        .filter(|o| o.0 > last_refused && o.1 == "updated")
        .count();
    assert!(
        updated_after >= 20,
        "{updated_after} sweeps updated after the relined stretch"
    );
    // On INS and wheels through it (the wheels' scale error is the simulator's 0.4 %: 8 cm
    // over the 20 m), then held to the map again: back on the truth past it.
    let (ape, past, past_max) = ape_after(&changed, "loc", last_refused + 3.0);
    assert!(ape < 0.1, "APE max {ape:.4} m through the relined roadway");
    eprintln!("relined: APE max {ape:.4} m; {past} poses past it, max {past_max:.4} m");
    assert!(
        past > 100 && past_max < 0.03,
        "APE max {past_max:.4} m past the relined stretch"
    );
}

/// Points of the map in `dir` (a replay's output or an updated map) inside the box `lo`..`hi`,
/// and how many of them the first day's drive measured.
fn points_in(dir: &Path, lo: [f64; 3], hi: [f64; 3]) -> (usize, usize) {
    let r = minenav::map_files::MapInputs::load(dir).expect("map inputs");
    let map = minenav::map::GlobalMap::build(r.clouds, &r.poses, r.inputs.voxel_m).expect("map");
    let day_2 = 1_767_312_000_000_000_000; // 2026-01-02T00:00:00Z
    let inside: Vec<_> = map
        .points()
        .iter()
        .filter(|q| (0..3).all(|k| (lo[k]..hi[k]).contains(&(q.p[k] as f64))))
        .collect();
    let first = inside.iter().filter(|q| map.time_of(q) < day_2).count();
    (inside.len(), first)
}

#[test]
fn a_later_drive_through_the_relined_stretch_updates_the_map() {
    let tmp = tempfile::tempdir().expect("tmp");
    let first = tmp.path().join("first");
    sim(&Scenario::load("short-corridor").expect("builtin"), &first);
    replay(&first, "out", None);
    // The next day, mapping again: the second drive's route (from the side roadway 18 m in,
    // past both targets: they tie the drive to the survey, heading too), through the relined
    // stretch (x 10..30 m).
    let later = tmp.path().join("later");
    sim(&drive(11, 2, SECOND_DRIVE, RELINED), &later);
    let s = replay(&later, "out", None);
    assert_eq!(
        s["start_position"]["source"], "target",
        "{}",
        s["start_position"]
    );
    let updated = tmp.path().join("updated");
    let bin = env!("CARGO_BIN_EXE_minenav");
    let out = std::process::Command::new(bin)
        .args(["map", "update"])
        .arg(first.join("out"))
        .arg(later.join("out"))
        .arg("-o")
        .arg(&updated)
        .output()
        .expect("minenav map update runs");
    let said = String::from_utf8_lossy(&out.stderr);
    eprintln!("{said}");
    assert!(out.status.success(), "{said}");
    // The later drive the wrong way round in time is refused.
    let back = std::process::Command::new(bin)
        .args(["map", "update"])
        .arg(later.join("out"))
        .arg(first.join("out"))
        .arg("-o")
        .arg(tmp.path().join("backwards"))
        .output()
        .expect("runs");
    assert!(!back.status.success());
    assert!(String::from_utf8_lossy(&back.stderr).contains("must be the later drive"));

    // The old ribs of the relined stretch (|y| 2.2..2.6 m, below the arch's spring) are gone,
    // the new walls' faces (|y| 1.4..1.6 m) are there; nothing of the new walls was mapped
    // before.
    let (x0, x1) = (12.0, 28.0);
    let ribs = |dir: &Path| {
        points_in(dir, [x0, 2.2, 0.3], [x1, 2.6, 2.5]).0
            + points_in(dir, [x0, -2.6, 0.3], [x1, -2.2, 2.5]).0
    };
    let walls = |dir: &Path| {
        points_in(dir, [x0, 1.4, 0.3], [x1, 1.6, 2.5]).0
            + points_in(dir, [x0, -1.6, 0.3], [x1, -1.4, 2.5]).0
    };
    let (ribs_before, ribs_after) = (ribs(&first.join("out")), ribs(&updated));
    let (walls_before, walls_after) = (walls(&first.join("out")), walls(&updated));
    eprintln!(
        "relined stretch: old ribs {ribs_before} -> {ribs_after} points, new walls \
         {walls_before} -> {walls_after}"
    );
    assert!(
        ribs_before > 1000 && ribs_after * 100 < ribs_before,
        "{ribs_before} -> {ribs_after}"
    );
    assert!(
        walls_before < 50 && walls_after > 1000,
        "{walls_before} -> {walls_after}"
    );
    // The side roadway's end, where the later drive did not come (it started 18 m in; the
    // first drive stopped at 21.5 m), keeps the first drive's map.
    let (before, _) = points_in(&first.join("out"), [37.0, 30.0, -1.0], [43.0, 45.0, 5.0]);
    let (after, of_first) = points_in(&updated, [37.0, 30.0, -1.0], [43.0, 45.0, 5.0]);
    eprintln!("side roadway's end: {before} -> {after} points, {of_first} of the first drive");
    // The first drive's points are kept there (it saw the end from closer), beside the later
    // drive's (a voxel shows the copy nearer its centre): a rule replacing whatever the later
    // drive could see would leave none of them.
    assert!(
        of_first * 4 > before && after * 3 > before * 2,
        "{before} -> {after} ({of_first} of the first drive)"
    );

    // A third drive through the relined world, on the updated map: locked all the way.
    let third = tmp.path().join("third");
    sim(&drive(12, 3, SECOND_DRIVE, RELINED), &third);
    localized_throughout(&third, "loc", &updated, 0.04);
}

/// Relocalization from targets: the second drive started with its position typed 3 m wrong
/// (along the side roadway, towards the junction) and claimed to a centimetre. The saved map
/// alone cannot tell (the side roadway's walls fit anywhere along it); the target beside the
/// start, identified by its tag, disagrees sweep after sweep, and the vehicle is put where the
/// targets say. Without targets the 3 m stay.
#[test]
fn a_start_typed_wrong_is_relocalized_by_the_targets() {
    let tmp = tempfile::tempdir().expect("tmp");
    let first = tmp.path().join("first");
    sim(&Scenario::load("short-corridor").expect("builtin"), &first);
    replay(&first, "out", None);
    let saved = first.join("out");
    let second = tmp.path().join("second");
    sim(&second_drive(8, ""), &second);
    let mut config: toml::Table = std::fs::read_to_string(second.join("config.toml"))
        .expect("config")
        .parse()
        .expect("config is TOML");
    let alignment = alignment_mut(&mut config);
    assert_eq!(alignment["position_source"].as_str(), Some("configured"));
    let p = alignment["position_m"].as_array_mut().expect("position_m");
    let y = p[1].as_float().expect("y");
    p[1] = (y - 3.0).into();
    alignment.insert("position_sigma_m".into(), 0.01.into());
    let text = config.to_string();
    let s = replay_with(
        &second,
        "wrong",
        Some(&saved),
        "config-wrong.toml",
        &text,
        &[],
    );
    let t = &s["counters"]["localize_targets"];
    let l = &s["counters"]["localize"];
    eprintln!("wrong start: targets {t}\nlock {l}");
    assert_eq!(t["relocalizations"], 1, "{t}");
    let moved = t["relocalization_max_m"].as_f64().expect("moved");
    assert!((moved - 3.0).abs() < 0.3, "relocalized by {moved:.2} m");
    assert!(t["updates"].as_u64().unwrap() > 0, "{t}");
    // Never locked at the wrong place: the disputed sweeps did not lock, the first lock
    // came with the relocalization.
    let t0 = outcomes(&second, "wrong")[0].0;
    let first_lock = l["first_lock_s"].as_f64().expect("locked") - t0;
    assert_eq!(l["unlocks"], 0, "{l}");
    assert!(l["sweeps_position_uncertain"].as_u64().unwrap() >= 4, "{l}");
    assert!(
        (0.3..2.0).contains(&first_lock),
        "first lock {first_lock:.2} s after the first sweep"
    );
    // After the relocalization (the first disagreeing sweeps and their confirmation: a
    // second) the pose is on the truth and stays there.
    let (_, after, after_max) = ape_after(&second, "wrong", t0 + 2.0);
    eprintln!("wrong start: APE max {after_max:.4} m over {after} poses after 2 s");
    assert!(after > 100 && after_max < 0.03, "APE max {after_max:.4} m");

    // The same start admitted to be rough (5 m): the first target sighting is a plain update.
    alignment_mut(&mut config).insert("position_sigma_m".into(), 5.0.into());
    let rough = config.to_string();
    let s = replay_with(
        &second,
        "rough",
        Some(&saved),
        "config-rough.toml",
        &rough,
        &[],
    );
    let t = &s["counters"]["localize_targets"];
    eprintln!(
        "rough start: targets {t}\nlock {}",
        s["counters"]["localize"]
    );
    assert_eq!(t["relocalizations"], 0, "{t}");
    assert_eq!(s["counters"]["localize"]["unlocks"], 0);
    let (_, _, late) = ape_after(&second, "rough", t0 + 2.0);
    eprintln!("rough start: APE max {late:.4} m after 2 s");
    assert!(late < 0.03, "rough start: APE max {late:.4} m after 2 s");

    // Without targets, nothing tells the filter: the error stays.
    replay_with(
        &second,
        "wrong-no-targets",
        Some(&saved),
        "config-wrong.toml",
        &text,
        &["targets"],
    );
    let ape = ape_max(&second, "wrong-no-targets");
    eprintln!("wrong start, no targets: APE max {ape:.3} m");
    assert!(ape > 2.0, "APE max {ape:.3} m without targets");
}

fn alignment_mut(config: &mut toml::Table) -> &mut toml::Table {
    config["alignment"].as_table_mut().expect("[alignment]")
}
