//! Simulated LiDAR scans: ranges against analytic geometry, per-column timing under motion,
//! target brightness, self-occlusion, the HAP pattern, determinism.

use minenav::sensors::LidarScan;
use minenav::sim::lidar::spec::LidarSpec;
use minenav::sim::lidar::{Lidar, ScanOptions};
use minenav::sim::world::World;
use minenav::sim::world::spec::NetworkSpec;
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};

/// 200 m straight rectangular roadway along East, 5 m wide, 4 m high, no relief: the free
/// space is the box [0, 200] × [−2.5, 2.5] × [0, 4].
const BOX: &str = r#"
[[roadways]]
name = "main"
points = [[0, 0, 0], [200, 0, 0]]
section = { shape = "rectangle", width_m = 5.0, height_m = 4.0 }
relief = { amplitude_m = 0.0 }
"#;
const BOX_MIN: [f64; 3] = [0.0, -2.5, 0.0];
const BOX_MAX: [f64; 3] = [200.0, 2.5, 4.0];

fn world(extra: &str) -> World {
    let spec: NetworkSpec = toml::from_str(&format!("{BOX}\n{extra}")).unwrap();
    World::build(&spec, 3).unwrap()
}

fn lidar(extra: &str) -> Lidar {
    let columns = if extra.contains("columns") {
        ""
    } else {
        "columns = 512\n"
    };
    let spec: LidarSpec = toml::from_str(&format!(
        "name = \"front\"\nmodel = \"os1-32\"\n{columns}translation_m = [0.5, 0.0, 1.0]\n{extra}"
    ))
    .unwrap();
    Lidar::new(&spec, "sensors.lidars[0]").unwrap()
}

/// Distance from o (inside the box) along unit d to the box's boundary.
fn box_exit(o: &Vector3<f64>, d: &Vector3<f64>) -> f64 {
    (0..3)
        .filter(|&k| d[k].abs() > 1e-12)
        .map(|k| {
            let wall = if d[k] > 0.0 { BOX_MAX[k] } else { BOX_MIN[k] };
            (wall - o[k]) / d[k]
        })
        .fold(f64::INFINITY, f64::min)
}

/// T_G_I moving along East at `speed` m/s, yawed by `yaw` rad, from x0.
fn moving(x0: f64, speed: f64, yaw: f64) -> impl Fn(i64) -> Isometry3<f64> + Sync {
    move |t| {
        Isometry3::from_parts(
            Translation3::new(x0 + speed * t as f64 * 1e-9, 0.3, 0.5),
            UnitQuaternion::from_euler_angles(0.0, 0.0, yaw),
        )
    }
}

/// Largest distance between a point (moved into G with the pose at its own time) and the
/// analytic box, over the scan.
fn max_wall_error(scan: &LidarScan, l: &Lidar, pose_at: &dyn Fn(i64) -> Isometry3<f64>) -> f64 {
    let t_i_l = l.spec().t_i_l();
    scan.points
        .iter()
        .map(|p| {
            let t_g_l = pose_at(scan.t + p.t_offset_ns as i64) * t_i_l;
            let p_l = Vector3::new(p.x as f64, p.y as f64, p.z as f64);
            let o = t_g_l.translation.vector;
            let d = t_g_l.rotation * p_l.normalize();
            (box_exit(&o, &d) - p_l.norm()).abs()
        })
        .fold(0.0, f64::max)
}

#[test]
fn noise_free_os1_scan_matches_the_analytic_box_and_rebases_its_stamp() {
    let w = world("");
    let l = lidar("range_noise_m = 0.0");
    let pose = moving(50.0, 0.0, 0.3);
    let scan = l.scan(&w, 1_000_000_000, &pose, 9, ScanOptions::default());
    assert_eq!(scan.sensor, "front");
    // All 32 × 512 rays hit something inside 100 m except those along the roadway (≥ 50 m
    // to the ends, the near end at 50 m is inside max range).
    assert!(
        scan.points.len() > 32 * 512 * 9 / 10,
        "{}",
        scan.points.len()
    );
    let err = max_wall_error(&scan, &l, &pose);
    assert!(err < 2e-3, "max range error {err} m");
    assert_eq!(scan.points.iter().map(|p| p.t_offset_ns).min(), Some(0));
    assert!(scan.t >= 1_000_000_000);
    // Column-major: offsets never decrease, span one period.
    assert!(
        scan.points
            .windows(2)
            .all(|w| w[0].t_offset_ns <= w[1].t_offset_ns)
    );
    let last = scan.points.last().unwrap().t_offset_ns as i64;
    assert!(last > 99_000_000 && last < 100_000_000, "{last}");
    assert!(scan.points.iter().all(|p| p.ring < 32));
}

#[test]
fn points_carry_the_motion_during_the_sweep() {
    let w = world("");
    let l = lidar("range_noise_m = 0.0");
    // 10 m/s: the sensor moves 1 m during the 0.1 s sweep.
    let pose = moving(50.0, 10.0, 0.0);
    let scan = l.scan(&w, 0, &pose, 1, ScanOptions::default());
    let own_time = max_wall_error(&scan, &l, &pose);
    assert!(own_time < 2e-3, "with per-column poses: {own_time}");
    // Undone with the start pose only, the scan is smeared by up to the 1 m travelled.
    let start = pose(scan.t);
    let frozen = max_wall_error(&scan, &l, &move |_| start);
    assert!(frozen > 0.5, "without: {frozen}");
}

#[test]
fn range_noise_has_the_configured_sigma() {
    let w = world("");
    let l = lidar("range_noise_m = 0.02");
    let pose = moving(60.0, 0.0, 0.0);
    let scan = l.scan(&w, 0, &pose, 5, ScanOptions::default());
    let t_i_l = l.spec().t_i_l();
    let errs: Vec<f64> = scan
        .points
        .iter()
        .map(|p| {
            let t_g_l = pose(0) * t_i_l;
            let p_l = Vector3::new(p.x as f64, p.y as f64, p.z as f64);
            box_exit(
                &t_g_l.translation.vector,
                &(t_g_l.rotation * p_l.normalize()),
            ) - p_l.norm()
        })
        .collect();
    let n = errs.len() as f64;
    let mean = errs.iter().sum::<f64>() / n;
    let sd = (errs.iter().map(|e| (e - mean).powi(2)).sum::<f64>() / n).sqrt();
    assert!(mean.abs() < 1e-3, "unbiased: {mean}");
    assert!((sd - 0.02).abs() < 1e-3, "σ = {sd}");
}

#[test]
fn targets_are_much_brighter_than_rock() {
    let w = world("[[targets]]\nid = 3\ncentre = [58.0, 0.5, 1.5]\n");
    let l = lidar("columns = 2048");
    let pose = moving(50.0, 0.0, 0.0);
    let scan = l.scan(&w, 0, &pose, 2, ScanOptions::default());
    let t_g_l = pose(0) * l.spec().t_i_l();
    let centre = Point3::new(58.0, 0.5, 1.5);
    let (mut target, mut rock) = (Vec::new(), Vec::new());
    for p in &scan.points {
        let g = t_g_l * Point3::new(p.x as f64, p.y as f64, p.z as f64);
        if (g - centre).norm() < 0.15 + 0.1 {
            target.push(p.intensity);
        } else {
            rock.push(p.intensity);
        }
    }
    assert!(
        target.len() >= 10,
        "the sphere is resolved at 7.5 m: {} points",
        target.len()
    );
    let dimmest_target = target.iter().cloned().fold(f32::INFINITY, f32::min);
    let brightest_rock = rock.iter().cloned().fold(0.0, f32::max);
    assert!(dimmest_target > 80.0, "{dimmest_target}");
    assert!(brightest_rock <= 20.0 + 1e-3, "{brightest_rock}");
}

#[test]
fn scans_are_deterministic_per_seed() {
    let w = world("[[targets]]\nid = 3\ncentre = [58.0, 0.5, 1.5]\n");
    let l = lidar("dropout_probability = 0.05");
    let pose = moving(50.0, 3.0, 0.1);
    let a = l.scan(&w, 0, &pose, 77, ScanOptions::default());
    let b = l.scan(&w, 0, &pose, 77, ScanOptions::default());
    let c = l.scan(&w, 0, &pose, 78, ScanOptions::default());
    assert_eq!(a, b);
    assert_ne!(a.points, c.points);
    // Dropout removes about its share.
    let kept = a.points.len() as f64 / (32.0 * 512.0);
    assert!(kept > 0.9 && kept < 0.97, "{kept}");
}

#[test]
fn the_body_box_blocks_its_rays() {
    let w = world("");
    // Body 2 m long, 1.4 m wide, top 0.2 m below the sensor (which is at z_I = 1.0).
    let body = "body_box = { min_m = [-1.5, -0.7, 0.0], max_m = [0.5, 0.7, 0.8] }";
    let with = lidar(&format!("range_noise_m = 0.0\n{body}"));
    let without = lidar("range_noise_m = 0.0");
    let pose = moving(50.0, 0.0, 0.0);
    let a = with.scan(&w, 0, &pose, 1, ScanOptions::default());
    let b = without.scan(&w, 0, &pose, 1, ScanOptions::default());
    assert!(a.points.len() < b.points.len());
    // No remaining point's ray passes through the box.
    let t_i_l = with.spec().t_i_l();
    for p in &a.points {
        let d_i = t_i_l.rotation * Vector3::new(p.x as f64, p.y as f64, p.z as f64).normalize();
        let o = t_i_l.translation.vector;
        // Sample along the ray up to the box's extent.
        for k in 1..200 {
            let q = o + d_i * (k as f64 * 0.02);
            let inside =
                q.x > -1.5 && q.x < 0.5 && q.y > -0.7 && q.y < 0.7 && q.z > 0.0 && q.z < 0.8;
            assert!(!inside, "a return through the body at ring {}", p.ring);
        }
    }
}

#[test]
fn hap_frames_fill_their_field_of_view_with_per_point_times() {
    let w = world("");
    let spec: LidarSpec = toml::from_str(
        "name = \"hap_front\"\nmodel = \"hap\"\ntranslation_m = [0.8, 0.0, 1.0]\nrange_noise_m = 0.0",
    )
    .unwrap();
    let l = Lidar::new(&spec, "sensors.lidars[1]").unwrap();
    assert_eq!(l.rays_per_scan(), 45_200);
    let pose = moving(20.0, 5.0, 0.0);
    let scan = l.scan(&w, 0, &pose, 4, ScanOptions::default());
    assert!(scan.points.len() > 44_000, "{}", scan.points.len());
    assert!(
        scan.points
            .windows(2)
            .all(|w| w[0].t_offset_ns < w[1].t_offset_ns)
    );
    let span = scan.points.last().unwrap().t_offset_ns;
    assert!(span > 99_000_000 && span < 100_000_000, "{span}");
    for p in &scan.points {
        let az = (p.y as f64).atan2(p.x as f64).to_degrees();
        let el = (p.z as f64 / (p.x as f64).hypot(p.y as f64).hypot(p.z as f64))
            .asin()
            .to_degrees();
        assert!(az.abs() <= 60.01 && el.abs() <= 12.51, "{az} {el}");
        assert!(p.ring < 6);
    }
    // Moving at 5 m/s, per-point poses make every point land on the walls.
    let err = max_wall_error(&scan, &l, &pose);
    assert!(err < 3e-3, "{err}");
}

#[test]
fn invalid_lidar_specs_name_the_field() {
    let cases = [
        (
            "model = \"os1-128\"\ncolumns = 1000",
            "sensors.lidars[0].columns",
        ),
        (
            "model = \"os1-128\"\nrate_hz = 15.0",
            "sensors.lidars[0].rate_hz",
        ),
        (
            "model = \"hap\"\ncolumns = 512",
            "sensors.lidars[0].columns",
        ),
        (
            "model = \"os1-64\"\nrotation_row_major = [1, 0, 0, 0, 1, 0, 0, 0, 2]",
            "sensors.lidars[0].rotation_row_major",
        ),
        (
            "model = \"os1-64\"\nmin_range_m = 5.0\nmax_range_m = 1.0",
            "sensors.lidars[0].max_range_m",
        ),
    ];
    for (body, field) in cases {
        let spec: LidarSpec = toml::from_str(&format!("name = \"x\"\n{body}")).unwrap();
        let err = Lidar::new(&spec, "sensors.lidars[0]")
            .err()
            .expect("invalid");
        assert!(format!("{err:#}").starts_with(field), "{err:#}");
    }
    let err = toml::from_str::<LidarSpec>("name = \"x\"\nmodel = \"vlp-16\"").unwrap_err();
    assert!(err.to_string().contains("vlp-16"), "{err}");
}
