//! The map's files from a synthetic run: every format is written, the kept inputs read back to
//! the same map (so `minenav map export` rebuilds what the replay wrote), and the LAS, PCD and
//! PNG headers say what docs/formats.md says.

use minenav::earth::Geodetic;
use minenav::eval::TumWriter;
use minenav::map::{GlobalMap, KeyframeCloud, MapConfig, MapTarget, TargetSource};
use minenav::map_files::{self, MapInputs};
use nalgebra::{Isometry3, Translation3, UnitQuaternion};

/// A 20 m roadway's walls seen from keyframes every metre.
fn run(dir: &std::path::Path) -> (Vec<KeyframeCloud>, Vec<Isometry3<f64>>) {
    let t0 = 1_767_225_600_000_000_000i64;
    let mut clouds = Vec::new();
    let mut poses = Vec::new();
    let mut tum = TumWriter::create(dir.join("trajectory.tum")).unwrap();
    for k in 0..20 {
        let pose = Isometry3::from_parts(
            Translation3::new(k as f64, 0.0, 0.0),
            UnitQuaternion::from_euler_angles(0.0, 0.0, 0.01 * k as f64),
        );
        let mut pts = Vec::new();
        for i in -30..30 {
            for h in 0..8 {
                for side in [-2.5f32, 2.5] {
                    pts.push([i as f32 * 0.1, side, h as f32 * 0.4]);
                }
            }
        }
        let ints: Vec<f32> = (0..pts.len()).map(|i| (i % 100) as f32).collect();
        let t = t0 + k * 300_000_000;
        clouds.push(KeyframeCloud::new(t, &pts, &ints).0);
        poses.push(pose);
        tum.write(t, &pose).unwrap();
    }
    tum.finish().unwrap();
    (clouds, poses)
}

#[test]
fn every_format_is_written_and_the_kept_inputs_rebuild_the_same_map() {
    let dir = tempfile::tempdir().unwrap();
    let (clouds, poses) = run(dir.path());
    let origin = Geodetic::from_degrees(39.0, 110.3, 1200.0);
    let targets = [MapTarget {
        id: 4,
        p_g: [10.0, 2.0, 1.8],
        source: TargetSource::Surveyed,
    }];
    let mut cfg = MapConfig::default();
    cfg.formats.push(minenav::map::MapFormat::Laz);
    let reference = GlobalMap::build(clouds.clone(), &poses, cfg.voxel_m).unwrap();
    let written =
        map_files::write_run(dir.path(), clouds, &poses, &targets, &origin, &cfg).unwrap();
    for name in [
        "map.pcd",
        "map.las",
        "map.laz",
        "map.ply",
        "trajectory.geojson",
        "targets.geojson",
        "map.png",
        "map.svg",
        "keyframes.ply",
        "map.json",
    ] {
        let p = dir.path().join(name);
        assert!(p.metadata().is_ok_and(|m| m.len() > 0), "{name}");
    }
    assert_eq!(written.summary.unwrap().points, reference.points().len());

    let r = MapInputs::load(dir.path()).unwrap();
    let (inputs, clouds, poses2, trajectory) = (r.inputs, r.clouds, r.poses, r.trajectory);
    assert_eq!(inputs.targets, targets);
    assert_eq!(trajectory.len(), 20);
    let again = GlobalMap::build(clouds, &poses2, inputs.voxel_m).unwrap();
    assert_eq!(again.points().len(), reference.points().len());
    for (a, b) in again.points().iter().zip(reference.points()) {
        assert_eq!((a.keyframe, a.intensity), (b.keyframe, b.intensity));
        assert!((0..3).all(|k| (a.p[k] - b.p[k]).abs() < 1e-4));
    }

    // LAS: 1.4, format 6, the count, a WKT CRS, the keyframe ids in the extra bytes.
    let mut las = las::Reader::from_path(dir.path().join("map.las")).unwrap();
    let h = las.header().clone();
    assert_eq!(h.version(), las::Version::new(1, 4));
    assert_eq!(h.point_format().to_u8().unwrap(), 6);
    assert_eq!(h.number_of_points() as usize, reference.points().len());
    let wkt = String::from_utf8(h.get_wkt_crs_bytes().unwrap().to_vec()).unwrap();
    assert!(wkt.contains("Geographic/topocentric conversions") && wkt.contains("110.3"));
    let all = las.read_all().unwrap();
    assert_eq!(all.len(), reference.points().len());
    let first = all.points().next().unwrap().unwrap();
    let q = reference.points()[0];
    assert!((first.x - f64::from(q.p[0])).abs() < 1e-3);
    assert_eq!(first.extra_bytes, q.keyframe.to_le_bytes().to_vec());
    let mut laz = las::Reader::from_path(dir.path().join("map.laz")).unwrap();
    assert_eq!(laz.read_all().unwrap().len(), reference.points().len());

    // PCD: a binary PCD 0.7 header with the fields in order.
    let pcd = std::fs::read(dir.path().join("map.pcd")).unwrap();
    let head = String::from_utf8_lossy(&pcd[..300]);
    assert!(
        head.contains("FIELDS x y z intensity keyframe time"),
        "{head}"
    );
    assert!(head.contains(&format!("POINTS {}", reference.points().len())));
    assert!(head.contains("DATA binary"));

    // PNG: decodes, RGB, the longest side as configured (± the footer band).
    let dec = png::Decoder::new(std::io::BufReader::new(
        std::fs::File::open(dir.path().join("map.png")).unwrap(),
    ));
    let r = dec.read_info().unwrap();
    let info = r.info();
    assert_eq!(info.color_type, png::ColorType::Rgb);
    assert!(info.width.max(info.height) >= cfg.picture_px - 1);
    assert!(info.width.max(info.height) <= cfg.picture_px + 61);
}

#[test]
fn a_run_dir_without_a_map_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let Err(err) = MapInputs::load(dir.path()) else {
        panic!("an empty directory has no map");
    };
    assert!(format!("{err:#}").contains("map.json"), "{err:#}");
}
