//! The point-to-plane iterated update on synthetic geometry with a known answer: a box room
//! seen from a pose the prior gets wrong by decimetres and a degree is registered to the truth;
//! in a featureless corridor the update does not move the state along the axis.

use minenav::earth::{EnuFrame, Geodetic};
use minenav::filter::{Cov, Eskf, ProcessNoise, State, UpdateOutcome, idx};
use minenav::ins::Mechanization;
use minenav::lidar::{OdometryConfig, Plane, PointToPlane, SweepPoint, VoxelMap};
use minenav::math::so3;
use nalgebra::{Matrix3, Vector3};

/// Points on the inside of an axis-aligned box, every `step` metres.
fn box_points(min: Vector3<f64>, max: Vector3<f64>, step: f64) -> Vec<Vector3<f64>> {
    let mut pts = Vec::new();
    let grid = |a: f64, b: f64| {
        let n = ((b - a) / step).floor() as usize;
        (0..=n).map(move |i| a + i as f64 * step)
    };
    for x in grid(min.x, max.x) {
        for y in grid(min.y, max.y) {
            pts.push(Vector3::new(x, y, min.z));
            pts.push(Vector3::new(x, y, max.z));
        }
    }
    for x in grid(min.x, max.x) {
        for z in grid(min.z, max.z) {
            pts.push(Vector3::new(x, min.y, z));
            pts.push(Vector3::new(x, max.y, z));
        }
    }
    for y in grid(min.y, max.y) {
        for z in grid(min.z, max.z) {
            pts.push(Vector3::new(min.x, y, z));
            pts.push(Vector3::new(max.x, y, z));
        }
    }
    pts
}

fn filter_at(p: Vector3<f64>, r: Matrix3<f64>, sigma_p: f64, sigma_th: f64) -> Eskf {
    let frame = EnuFrame::new(Geodetic::from_degrees(39.0, 110.0, 1200.0));
    let mut cov = Cov::identity() * 1e-6;
    for i in 0..3 {
        cov[(idx::P + i, idx::P + i)] = sigma_p * sigma_p;
        cov[(idx::TH + i, idx::TH + i)] = sigma_th * sigma_th;
    }
    Eskf::new(
        State::new(p, r, Vector3::zeros()),
        cov,
        Mechanization::new(frame, true),
        ProcessNoise {
            gyro: 1e-6,
            accel: 1e-4,
            gyro_bias_rw: 1e-10,
            accel_bias_rw: 1e-6,
            scale_rw: 1e-5,
            map_rotation_rw: 1e-5,
            map_translation_rw: 1e-3,
        },
    )
}

/// The scan of `world` points seen from the true pose, in I.
fn scan_from(world: &[Vector3<f64>], p: &Vector3<f64>, r: &Matrix3<f64>) -> Vec<SweepPoint> {
    world
        .iter()
        .map(|w| SweepPoint {
            p: r.transpose() * (w - p),
            t: 0,
            intensity: 0.0,
            returns: 1,
        })
        .collect()
}

fn register(
    f: &mut Eskf,
    map: &VoxelMap,
    scan: &[SweepPoint],
    cfg: &OdometryConfig,
) -> (UpdateOutcome, minenav::lidar::RegistrationStats) {
    let mut planes = vec![Plane::default(); scan.len()];
    let mut model = PointToPlane::new(scan, map, cfg, &mut planes, 1);
    let outcome = f.update(&mut model, 10, None);
    (outcome, model.stats)
}

#[test]
fn a_box_room_is_registered_from_a_wrong_prior() {
    let cfg = OdometryConfig {
        point_noise_m: 0.01,
        ..OdometryConfig::default()
    };
    let (lo, hi) = (Vector3::new(-6.0, -4.0, -1.5), Vector3::new(8.0, 3.0, 2.5));
    let mut map = VoxelMap::new(&cfg);
    for p in box_points(lo, hi, 0.1) {
        map.insert(&p);
    }
    // A sparser set of wall points (a different sampling than the map's) is the scan.
    let p_true = Vector3::new(0.7, -0.4, 0.2);
    let r_true = so3::exp(&Vector3::new(0.01, -0.02, 0.6));
    let scan = scan_from(&box_points(lo, hi, 0.37), &p_true, &r_true);
    // The prior: 0.15 m and 1.5° off, with a covariance that knows it is that uncertain.
    let p0 = p_true + Vector3::new(0.12, -0.08, 0.05);
    let r0 = r_true * so3::exp(&Vector3::new(0.0, 0.0, 1.5f64.to_radians()));
    let mut f = filter_at(p0, r0, 0.3, 0.05);
    let (outcome, stats) = register(&mut f, &map, &scan, &cfg);
    assert!(
        matches!(outcome, UpdateOutcome::Accepted { .. }),
        "{outcome:?}"
    );
    let dp = (f.x.nav.p - p_true).norm();
    let dth = so3::log(&(r_true.transpose() * f.x.nav.r)).norm();
    println!(
        "box room: {stats:?}; error {dp:.2e} m, {:.2e}°",
        dth.to_degrees()
    );
    assert!(dp < 5e-3, "position error {dp}");
    assert!(dth < 6e-4, "attitude error {dth}");
    assert!(stats.searches >= 2, "re-associated while iterating");
    assert!(
        !stats.degeneracy.unwrap().is_degenerate(),
        "a room constrains all six"
    );
    // The posterior is confident where the room constrains it.
    assert!(f.p[(idx::P, idx::P)] < 1e-4);
}

#[test]
fn a_featureless_corridor_does_not_move_the_state_along_its_axis() {
    let cfg = OdometryConfig {
        point_noise_m: 0.01,
        ..OdometryConfig::default()
    };
    // 200 m of a 5 × 4 m corridor along x, no ends in sight.
    let (lo, hi) = (
        Vector3::new(-100.0, -2.5, -1.0),
        Vector3::new(100.0, 2.5, 3.0),
    );
    let mut map = VoxelMap::new(&OdometryConfig {
        map_radius_m: 1000.0,
        ..cfg.clone()
    });
    for p in box_points(lo, hi, 0.1)
        .into_iter()
        .filter(|p| p.x.abs() < 99.0)
    {
        map.insert(&p);
    }
    let p_true = Vector3::new(3.0, 0.3, 0.5);
    let r_true = so3::exp(&Vector3::new(0.0, 0.0, 0.02));
    let world: Vec<_> = box_points(lo, hi, 0.33)
        .into_iter()
        .filter(|p| (p.x - p_true.x).abs() < 40.0)
        .collect();
    let scan = scan_from(&world, &p_true, &r_true);
    // The prior is 0.5 m off along the axis and 0.1 m across it.
    let p0 = p_true + Vector3::new(0.5, 0.1, 0.0);
    let mut f = filter_at(p0, r_true, 1.0, 0.01);
    let (outcome, stats) = register(&mut f, &map, &scan, &cfg);
    assert!(matches!(outcome, UpdateOutcome::Accepted { .. }));
    let deg = stats.degeneracy.unwrap();
    println!(
        "corridor: weak {:?}, eigenvalues {:?}",
        deg.weak, deg.eigenvalues
    );
    assert_eq!(deg.weak.len(), 1, "{:?}", deg.weak);
    assert_eq!(deg.weak[0].kind, "translation");
    assert!(
        deg.weak[0].axis[0] > 0.999,
        "the corridor's axis: {:?}",
        deg.weak[0].axis
    );
    // Across the axis the LiDAR corrects; along it, the state stays where the prior put it
    // (but for the weak axis's tilt of a few mrad times the 0.1 m lateral correction).
    assert!((f.x.nav.p.y - p_true.y).abs() < 5e-3, "{}", f.x.nav.p);
    assert!(
        (f.x.nav.p.x - p0.x).abs() < 1e-3,
        "moved along the axis: {}",
        f.x.nav.p.x - p0.x
    );
    // … and its variance along the axis is the prior's.
    assert!((f.p[(idx::P, idx::P)] - 1.0).abs() < 1e-3);
}

/// The map is built from the filter's own pose, which is 0.1 m and 1° off in G. The LiDAR
/// measures the vehicle against that map, which carries the same error: the update puts the
/// vehicle right relative to the map, and the pose covariance it reports stays as unsure of
/// where the vehicle is in G as before (the filter's own heading σ, relative to the map, goes
/// from 2.9° to 0.005°; before the start pose's error was kept, that was what it reported).
#[test]
fn a_map_built_from_the_filters_own_pose_gives_no_fix_in_g() {
    let cfg = OdometryConfig {
        point_noise_m: 0.01,
        ..OdometryConfig::default()
    };
    let (lo, hi) = (Vector3::new(-6.0, -4.0, -1.5), Vector3::new(8.0, 3.0, 2.5));
    let world = box_points(lo, hi, 0.1);
    let (p_a, r_a) = (
        Vector3::new(0.0, 0.0, 0.2),
        so3::exp(&Vector3::new(0.0, 0.0, 0.3)),
    );
    // The filter at A: off in G, and knowing it.
    let p0 = p_a + Vector3::new(0.1, -0.05, 0.0);
    let r0 = r_a * so3::exp(&Vector3::new(0.0, 0.0, 1f64.to_radians()));
    let mut f = filter_at(p0, r0, 0.3, 0.05);
    let heading_var = f.p[(idx::TH + 2, idx::TH + 2)];
    f.start_map();
    let mut map = VoxelMap::new(&cfg);
    let (rm, tm) = f.x.map.pose_in_map(&f.x.nav.r, &f.x.nav.p);
    for q in scan_from(&world, &p_a, &r_a) {
        map.insert(&(rm * q.p + tm));
    }
    // The vehicle moves to B; the INS carries the same motion over, 3 cm and 0.3° wrong.
    let (p_b, r_b) = (
        p_a + Vector3::new(0.5, 0.2, 0.0),
        r_a * so3::exp(&Vector3::new(0.0, 0.0, 0.1)),
    );
    let rel_r = r_a.transpose() * r_b;
    let rel_p = r_a.transpose() * (p_b - p_a);
    f.x.nav.p = p0 + r0 * rel_p + Vector3::new(0.03, 0.0, 0.0);
    f.x.nav.r = r0 * rel_r * so3::exp(&Vector3::new(0.0, 0.0, 0.3f64.to_radians()));
    let scan = scan_from(&box_points(lo, hi, 0.37), &p_b, &r_b);
    let (outcome, stats) = register(&mut f, &map, &scan, &cfg);
    assert!(
        matches!(outcome, UpdateOutcome::Accepted { .. }),
        "{outcome:?}"
    );
    // In the map, the vehicle is where it truly is relative to A: the map holds A at the pose
    // it was built from.
    let (r_m, p_m) = f.x.map.pose_in_map(&f.x.nav.r, &f.x.nav.p);
    let got_r = r0.transpose() * r_m;
    let got_p = r0.transpose() * (p_m - p0);
    let (dp, dth) = (
        (got_p - rel_p).norm(),
        so3::log(&(rel_r.transpose() * got_r)).norm(),
    );
    let reported = f.pose_covariance()[(3 + 2, 3 + 2)];
    println!(
        "own map: {} matched; relative error {dp:.1e} m, {:.1e}°; heading σ {:.3}° → filter {:.3}°, reported {:.3}°",
        stats.matched,
        dth.to_degrees(),
        heading_var.sqrt().to_degrees(),
        f.p[(idx::TH + 2, idx::TH + 2)].sqrt().to_degrees(),
        reported.sqrt().to_degrees()
    );
    assert!(dp < 5e-3, "relative position error {dp}");
    assert!(dth < 1e-3, "relative attitude error {dth}");
    // The filter is sure of where it is in the map, not of where it is in G.
    assert!(f.p[(idx::TH + 2, idx::TH + 2)] < 1e-2 * heading_var);
    assert!(reported > 0.99 * heading_var);
}
