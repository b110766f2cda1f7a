//! The LiDAR frontend end to end on the simulated short corridor (one OS1-64 × 512): the
//! sweeps are registered, the outputs written, the LiDAR holds the position when the wheels
//! are off, and bad scans — empty, all-NaN, far outside the range, stamped backwards, from an
//! unknown LiDAR, a LiDAR silent for 5 s — are counted and skipped while the filter carries on
//! and takes the LiDAR back.

mod common;
use minenav::config::Config;
use minenav::estimator::{Estimator, status};
use minenav::sensors::{LidarPoint, Measurement};
use minenav::sim::{Scenario, SimOptions, simulate};
use std::path::Path;

fn simulate_with_lidar(dir: &Path) {
    let scenario = Scenario::load("short-corridor").unwrap();
    simulate(
        &scenario,
        dir,
        &SimOptions {
            no_lidar: false,
            progress: false,
        },
    )
    .expect("simulation runs");
}

#[test]
fn lidar_frontend_on_the_short_corridor() {
    let dir = tempfile::tempdir().unwrap();
    simulate_with_lidar(dir.path());
    let truth = common::truth(dir.path());

    let full = common::eval(&truth, &common::replay(dir.path(), "full", &[]));
    let s = common::summary(dir.path(), "full");
    let lidar = &s["counters"]["lidar"];
    println!(
        "short corridor, LiDAR + wheels: APE {:.3} m, RPE/1 m {:.4} m, yaw {:.3}°; {lidar}",
        full.ape_stats.rmse,
        full.rpe[0].1.as_ref().map_or(f64::NAN, |r| r.rmse),
        full.yaw_stats.rmse
    );
    let sweeps = lidar["sweeps"].as_u64().unwrap();
    assert!(sweeps > 200, "{sweeps}");
    assert!(lidar["updates"].as_u64().unwrap() + 2 >= sweeps, "{lidar}");
    assert_eq!(s["counters"]["filter_resets"], 0);
    assert!(full.ape_stats.rmse < 0.2, "APE {}", full.ape_stats.rmse);
    let out = dir.path().join("full");
    let lines = std::fs::read_to_string(out.join("degeneracy.jsonl")).unwrap();
    assert_eq!(lines.lines().count() as u64, sweeps);
    let first: serde_json::Value = serde_json::from_str(lines.lines().last().unwrap()).unwrap();
    assert!(first["matched"].as_u64().unwrap() > 500, "{first}");
    let timing: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("timing.json")).unwrap()).unwrap();
    assert_eq!(timing["scan"]["count"].as_u64().unwrap(), sweeps);
    assert!(out.join("frontend.tum").exists() && out.join("keyframes.tum").exists());
    let keyframes = std::fs::read_to_string(out.join("keyframes.tum")).unwrap();
    assert!(keyframes.lines().count() > 20);

    // All cores give the same trajectory bit for bit as one thread.
    let mut cfg = Config::load(&dir.path().join("config.toml")).unwrap();
    cfg.lidar_odometry.threads = 0;
    let threaded = dir.path().join("threads.toml");
    std::fs::write(&threaded, cfg.to_toml_string().unwrap()).unwrap();
    minenav::replay::run(&minenav::replay::ReplayArgs {
        log: dir.path().join("sensors.mcap"),
        config: threaded,
        output: dir.path().join("threads"),
        disable: vec![],
        quiet: true,
        localize: None,
        view: Default::default(),
    })
    .unwrap();
    let read = |d: &str| std::fs::read(dir.path().join(d).join("frontend.tum")).unwrap();
    assert!(
        read("threads") == read("full"),
        "threads = 0 changed the trajectory"
    );

    // Without wheels the LiDAR holds the position far better than the INS + ZUPT alone.
    let no_wheels = common::eval(&truth, &common::replay(dir.path(), "nw", &["wheels"]));
    let ins_only = common::eval(
        &truth,
        &common::replay(dir.path(), "ins", &["wheels", "lidar"]),
    );
    println!(
        "without wheels: LiDAR APE {:.3} m; INS + ZUPT alone {:.3} m",
        no_wheels.ape_stats.rmse, ins_only.ape_stats.rmse
    );
    assert!(no_wheels.ape_stats.rmse < 0.5 * ins_only.ape_stats.rmse);
    assert!(no_wheels.ape_stats.rmse < 0.3);

    bad_scans(dir.path());
    clock_offset(dir.path());
    refused_sweeps(dir.path());
}

/// Feeds `ms` (stable-sorted by stamp, as the replay merges them) and returns the counters and
/// the poses.
fn run_on(
    cfg: &Config,
    mut ms: Vec<Measurement>,
) -> (
    minenav::estimator::Counters,
    Vec<minenav::estimator::PoseEstimate>,
) {
    ms.sort_by_key(|m| m.time());
    let mut est = Estimator::new(cfg).unwrap();
    let mut poses = Vec::new();
    for m in &ms {
        est.handle(m, &mut |p| poses.push(*p));
    }
    (est.counters().clone(), poses)
}

/// Issue 20's failure: with the LiDAR's stamps a few ms off the IMU's grid, a sweep ordered by
/// its stamp closes before the IMU has passed the previous one's end. One waiting slot dropped
/// every sweep (0 updates); the queue registers them all.
fn clock_offset(dir: &Path) {
    let cfg = Config::load(&dir.join("config.toml")).unwrap();
    let shifted: Vec<Measurement> = common::measurements(dir)
        .into_iter()
        .map(|m| match m {
            Measurement::Lidar(mut scan) => {
                scan.t += 3_000_000;
                Measurement::Lidar(scan)
            }
            m => m,
        })
        .collect();
    let (c, poses) = run_on(&cfg, shifted);
    println!("LiDAR clock 3 ms ahead: {:?}", c.lidar);
    assert_eq!(c.lidar.sweeps_dropped, 0);
    assert!(c.lidar.updates + 3 >= c.lidar.sweeps, "{:?}", c.lidar);
    let truth = common::truth(dir);
    let last = poses.last().unwrap();
    let j = truth.t_ns.binary_search(&last.t).unwrap();
    let err = (last.pose.translation.vector - truth.poses[j].translation.vector).norm();
    assert!(
        err < 0.2,
        "end error {err} m with a 3 ms LiDAR clock offset"
    );
}

/// Sweeps that arrive but do not fit (for 4 s the LiDAR returns points scattered through a
/// 40 m box, as a failed or misconfigured sensor): refused and counted, never inserted,
/// DEGRADED raised while they last, the map started again after `reseed_after_s`, the pose
/// finite throughout and the LiDAR taken back after. (A LiDAR shifted by a translation is not
/// such a test: in a straight roadway the registration finds the shift along a degenerate
/// direction and projects it out.)
fn refused_sweeps(dir: &Path) {
    let cfg = Config::load(&dir.join("config.toml")).unwrap();
    let clean = common::measurements(dir);
    let t0 = clean[0].time();
    let (from, to) = (t0 + 25_000_000_000, t0 + 29_000_000_000);
    let mut seed = 0x2545_f491_4f6c_dd1du64;
    let mut uniform = move |lo: f32, hi: f32| {
        seed ^= seed << 13;
        seed ^= seed >> 7;
        seed ^= seed << 17;
        lo + (hi - lo) * (seed >> 40) as f32 / (1u64 << 24) as f32
    };
    let knocked: Vec<Measurement> = clean
        .into_iter()
        .map(|m| match m {
            Measurement::Lidar(mut scan) if scan.t >= from && scan.t < to => {
                for p in &mut scan.points {
                    (p.x, p.y, p.z) = (
                        uniform(-20.0, 20.0),
                        uniform(-20.0, 20.0),
                        uniform(-2.0, 5.0),
                    );
                }
                Measurement::Lidar(scan)
            }
            m => m,
        })
        .collect();
    let (c, poses) = run_on(&cfg, knocked);
    println!("garbage LiDAR: {:?}", c.lidar);
    assert!(c.lidar.refused.total() >= 15, "{:?}", c.lidar.refused);
    assert!(c.lidar.map_reseeds >= 1);
    assert_eq!(c.filter_resets, 0);
    let degraded = |a: i64, b: i64| {
        poses
            .iter()
            .filter(|p| p.t >= a && p.t < b)
            .any(|p| p.status & status::DEGRADED != 0)
    };
    assert!(degraded(from + 1_200_000_000, to));
    assert!(!degraded(from - 5_000_000_000, from));
    assert!(
        poses
            .iter()
            .all(|p| p.pose.translation.vector.iter().all(|v| v.is_finite()))
    );
    assert!(
        !degraded(to + 3_000_000_000, i64::MAX),
        "the LiDAR was not taken back"
    );
}

/// Corrupts the LiDAR stream of the clean log and feeds the estimator directly.
fn bad_scans(dir: &Path) {
    let cfg = Config::load(&dir.join("config.toml")).unwrap();
    let clean = common::measurements(dir);
    let t0 = clean[0].time();
    let static_s = 10.0;
    let at = |m: &Measurement| (m.time() - t0) as f64 * 1e-9 - static_s;
    let mut bad = Vec::new();
    let (mut empty, mut nan, mut far, mut backwards, mut unknown, mut silenced) =
        (0, 0, 0, 0, 0, 0);
    let mut previous = None;
    for m in &clean {
        let Measurement::Lidar(scan) = m else {
            bad.push(m.clone());
            continue;
        };
        let s = at(m);
        let mut scan = scan.clone();
        let k = (s * 10.0).round() as i64;
        if (8.0..13.0).contains(&s) {
            silenced += 1; // the LiDAR stops for 5 s
            continue;
        }
        if s > 2.0 && k % 37 == 0 {
            scan.points.clear();
            empty += 1;
        } else if s > 2.0 && k % 41 == 0 {
            for p in &mut scan.points {
                p.x = f32::NAN;
            }
            nan += 1;
        } else if s > 2.0 && k % 43 == 0 {
            for p in &mut scan.points {
                p.x *= 1e5;
                p.y *= 1e5;
            }
            far += 1;
        } else if s > 2.0 && k % 47 == 0 {
            let mut other = scan.clone();
            other.sensor = "stranger".into();
            other.points.push(LidarPoint::default());
            bad.push(Measurement::Lidar(other));
            unknown += 1;
        }
        bad.push(Measurement::Lidar(scan.clone()));
        if s > 2.0
            && k % 53 == 0
            && let Some(p) = previous.take()
        {
            bad.push(Measurement::Lidar(p)); // an old scan again, after a newer one
            backwards += 1;
        }
        previous = Some(scan);
    }
    let mut est = Estimator::new(&cfg).unwrap();
    let mut poses = Vec::new();
    let mut updates_during_gap = None;
    let gap_end = t0 + ((static_s + 13.0) * 1e9) as i64;
    for m in &bad {
        if updates_during_gap.is_none() && m.time() >= gap_end {
            updates_during_gap = Some(est.counters().lidar.updates);
        }
        est.handle(m, &mut |p| poses.push(*p));
    }
    let c = est.counters();
    println!("bad scans: {:?}", c.lidar);
    assert!(silenced > 40 && empty > 0 && nan > 0 && far > 0 && unknown > 0 && backwards > 0);
    assert_eq!(c.lidar_unknown_sensor, unknown);
    assert_eq!(c.lidar.scans_stamp_backwards, backwards);
    assert_eq!(c.lidar.scans_empty, empty + nan + far);
    assert!(c.lidar.points.non_finite > 0 && c.lidar.points.beyond_range > 0);
    assert_eq!(c.filter_resets, 0);
    // The LiDAR was taken back after its silence, and the silence was flagged.
    assert!(c.lidar.updates > updates_during_gap.unwrap() + 50);
    assert!(poses.iter().any(|p| p.status & status::DEGRADED != 0));
    assert!(
        poses
            .iter()
            .all(|p| p.pose.translation.vector.iter().all(|v| v.is_finite()))
    );
    let truth = common::truth(dir);
    let last = poses.last().unwrap();
    let j = truth.t_ns.binary_search(&last.t).unwrap();
    let err = (last.pose.translation.vector - truth.poses[j].translation.vector).norm();
    println!("end error with bad scans: {err:.3} m");
    assert!(err < 0.3, "{err}");
}
