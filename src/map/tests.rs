use super::*;
use nalgebra::{Translation3, UnitQuaternion};

fn cloud(t: TimeNs, pts: &[[f32; 3]], intensity: f32) -> KeyframeCloud {
    let ints = vec![intensity; pts.len()];
    KeyframeCloud::new(t, pts, &ints).0
}

fn pose(x: f64, y: f64, yaw_deg: f64) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(x, y, 0.0),
        UnitQuaternion::from_euler_angles(0.0, 0.0, yaw_deg.to_radians()),
    )
}

#[test]
fn points_are_placed_under_their_keyframe_pose() {
    // A point 2 m ahead of I, the vehicle at (10, 5) facing north (yaw 90°): (10, 7) in G.
    let map = GlobalMap::build(
        vec![cloud(7, &[[2.0, 0.0, 1.5]], 42.0)],
        &[pose(10.0, 5.0, 90.0)],
        0.1,
    )
    .unwrap();
    let q = map.points()[0];
    assert!((q.p[0] - 10.0).abs() < 1e-5 && (q.p[1] - 7.0).abs() < 1e-5);
    assert!((q.p[2] - 1.5).abs() < 1e-5);
    assert_eq!((q.intensity, q.keyframe, map.time_of(&q)), (42.0, 0, 7));
}

#[test]
fn one_point_per_voxel_the_nearest_to_its_centre_whatever_the_order() {
    // Voxel [0, 0.1)³ has centre (0.05, 0.05, 0.05); keyframe 1's point is nearer.
    let far = cloud(1, &[[0.01, 0.01, 0.01]], 1.0);
    let near = cloud(2, &[[0.06, 0.05, 0.04]], 2.0);
    let id = [Isometry3::identity(), Isometry3::identity()];
    let a = GlobalMap::build(vec![far.clone(), near.clone()], &id, 0.1).unwrap();
    let b = GlobalMap::build(vec![near, far], &id, 0.1).unwrap();
    assert_eq!(a.points().len(), 1);
    assert_eq!(a.points()[0].intensity, 2.0);
    assert_eq!(b.points()[0].intensity, 2.0);
    // Two voxels apart: both kept.
    let two = cloud(3, &[[0.01, 0.0, 0.0], [0.31, 0.0, 0.0]], 1.0);
    let m = GlobalMap::build(vec![two], &[Isometry3::identity()], 0.1).unwrap();
    assert_eq!(m.points().len(), 2);
}

#[test]
fn rebuild_moves_the_points_with_new_poses_and_refuses_a_wrong_count() {
    let kf = vec![
        cloud(1, &[[1.0, 0.0, 0.0]], 0.0),
        cloud(2, &[[1.0, 0.0, 0.0]], 0.0),
    ];
    let mut map = GlobalMap::build(kf, &[pose(0.0, 0.0, 0.0), pose(5.0, 0.0, 0.0)], 0.1).unwrap();
    let x: Vec<f32> = map.points().iter().map(|q| q.p[0]).collect();
    assert_eq!(x.len(), 2);
    assert!(x.iter().any(|&v| (v - 6.0).abs() < 1e-5));
    // A loop closure moves keyframe 1 by 3 m north.
    map.rebuild(&[pose(0.0, 0.0, 0.0), pose(5.0, 3.0, 0.0)])
        .unwrap();
    assert!(
        map.points()
            .iter()
            .any(|q| (q.p[0] - 6.0).abs() < 1e-5 && (q.p[1] - 3.0).abs() < 1e-5)
    );
    assert_eq!(
        map.rebuild(&[pose(0.0, 0.0, 0.0)]),
        Err(MapError::PoseCount {
            keyframes: 2,
            poses: 1
        })
    );
    let mut bad = pose(0.0, 0.0, 0.0);
    bad.translation.x = f64::NAN;
    assert_eq!(
        map.rebuild(&[pose(0.0, 0.0, 0.0), bad]),
        Err(MapError::BadPose(1))
    );
    assert!(matches!(
        GlobalMap::build(vec![], &[], 0.0),
        Err(MapError::BadVoxel(_))
    ));
}

#[test]
fn keyframe_clouds_keep_centimetres_and_drop_what_they_cannot_hold() {
    let (c, dropped) = KeyframeCloud::new(
        0,
        &[
            [1.234, -5.678, 0.004],
            [400.0, 0.0, 0.0],
            [f32::NAN, 0.0, 0.0],
        ],
        &[1.0, 2.0, 3.0],
    );
    assert_eq!((c.len(), dropped), (1, 2));
    let p = c.point(0);
    assert!((p - Vector3::new(1.23, -5.68, 0.0)).amax() < 1e-9);
    assert_eq!(c.intensity(0), 1.0);
}

#[test]
fn a_coarser_voxel_keeps_fewer_points_and_the_same_extent_order() {
    let pts: Vec<[f32; 3]> = (0..100).map(|k| [k as f32 * 0.05, 0.0, 0.0]).collect();
    let fine = GlobalMap::build(vec![cloud(0, &pts, 0.0)], &[Isometry3::identity()], 0.05).unwrap();
    let n = fine.points().len();
    let coarse = fine.with_voxel(0.5).unwrap();
    assert_eq!(n, 100);
    assert_eq!(coarse.points().len(), 10);
    let e = coarse.extent();
    assert!(e.min.x >= 0.0 && e.max.x <= 4.95 + 1e-6);
}
