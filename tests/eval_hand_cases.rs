//! `minenav::eval` on trajectories whose errors are known by hand.

use minenav::eval::{Trajectory, evaluate, read_tum, write_tum};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

const T0: i64 = 1_700_000_000_000_000_000;

/// A loop of roadway: 40 m east, 30 m north, back west, 100 Hz at 2 m/s, heading along the path,
/// with a gentle grade so the points are not coplanar with z.
fn roadway() -> Trajectory {
    let corners = [
        Vector3::new(0.0, 0.0, 0.0),
        Vector3::new(40.0, 0.0, 1.0),
        Vector3::new(40.0, 30.0, 0.5),
        Vector3::new(0.0, 30.0, 2.0),
    ];
    let mut t = Trajectory::default();
    let mut k = 0i64;
    for leg in 0..3 {
        let (a, b) = (corners[leg], corners[leg + 1]);
        let d = b - a;
        let yaw = f64::atan2(d.y, d.x);
        let steps = (d.norm() / 0.02).round() as usize;
        for s in 0..steps {
            let p = a + d * (s as f64 / steps as f64);
            t.push(
                T0 + k * 10_000_000,
                Isometry3::from_parts(
                    Translation3::from(p),
                    UnitQuaternion::from_euler_angles(0.0, 0.0, yaw),
                ),
            );
            k += 1;
        }
    }
    t
}

fn map(traj: &Trajectory, f: impl Fn(&Isometry3<f64>) -> Isometry3<f64>) -> Trajectory {
    Trajectory {
        t_ns: traj.t_ns.clone(),
        poses: traj.poses.iter().map(f).collect(),
    }
}

#[test]
fn identity_gives_zero_everywhere() {
    let truth = roadway();
    let ev = evaluate(&truth, &truth, 0.01).unwrap();
    assert_eq!(ev.association.len(), truth.len());
    assert_eq!(ev.ape_stats.max, 0.0);
    assert!(ev.ape_aligned_stats.unwrap().max < 1e-9);
    for (_, s) in &ev.rpe {
        assert!(s.unwrap().max < 1e-12);
    }
    assert_eq!(ev.start_end_m, 0.0);
    assert_eq!(ev.yaw_stats.rmse, 0.0);
    assert!(
        (ev.distance_travelled_m() - 110.0).abs() < 0.1,
        "{}",
        ev.distance_travelled_m()
    );
}

#[test]
fn pure_offset_is_the_ape_and_alignment_removes_it() {
    let truth = roadway();
    let offset = Vector3::new(0.3, -0.4, 1.2); // |offset| = 1.3 m
    let est = map(&truth, |p| Translation3::from(offset) * p);
    let ev = evaluate(&truth, &est, 0.01).unwrap();
    for e in &ev.ape {
        assert!((e - 1.3).abs() < 1e-12, "{e}");
    }
    assert!((ev.ape_stats.rmse - 1.3).abs() < 1e-12);
    assert!(ev.ape_aligned_stats.unwrap().rmse < 1e-9);
    assert!(ev.start_end_m < 1e-12);
    assert!(ev.rpe.iter().all(|(_, s)| s.unwrap().max < 1e-12));
    assert!(ev.yaw_stats.rmse.abs() < 1e-12);
}

#[test]
fn known_rotation_about_the_origin() {
    // The whole estimate turned 10° about G's up axis: each pose is off by 2 |p_xy| sin 5°,
    // its heading by 10°, its relative motions not at all.
    let truth = roadway();
    let rot = UnitQuaternion::from_euler_angles(0.0, 0.0, 10f64.to_radians());
    let est = map(&truth, |p| {
        Isometry3::from_parts(Translation3::identity(), rot) * p
    });
    let ev = evaluate(&truth, &est, 0.01).unwrap();
    let chord = 2.0 * 5f64.to_radians().sin();
    for (k, e) in ev.ape.iter().enumerate() {
        let p = truth.position(k);
        assert!((e - chord * p.xy().norm()).abs() < 1e-9, "pose {k}: {e}");
    }
    for e in &ev.yaw_err_deg {
        assert!((e - 10.0).abs() < 1e-9, "{e}");
    }
    assert!(ev.ape_aligned_stats.unwrap().max < 1e-8);
    let aligned = ev.alignment.as_ref().unwrap();
    assert!((aligned.rotation.angle() - 10f64.to_radians()).abs() < 1e-9);
    assert!(ev.rpe.iter().all(|(_, s)| s.unwrap().max < 1e-9));
    // End minus start ≈ (0, 30) m, turned by 10° about up: off by the chord of its xy part.
    let end = truth.position(truth.len() - 1) - truth.position(0);
    assert!((end.xy().norm() - 30.0).abs() < 0.05, "{end}");
    assert!(
        (ev.start_end_m - chord * end.xy().norm()).abs() < 1e-9,
        "{}",
        ev.start_end_m
    );
}

#[test]
fn sparser_estimate_is_associated_and_survives_a_file_round_trip() {
    let truth = roadway();
    // Estimate at 25 Hz, 3 ms late, 2 % long in travel (scale error): RPE per 10 m ≈ 0.2 m.
    let mut est = Trajectory::default();
    for k in (0..truth.len()).step_by(4) {
        let p = truth.poses[k];
        let scaled =
            Isometry3::from_parts(Translation3::from(p.translation.vector * 1.02), p.rotation);
        est.push(truth.t_ns[k] + 3_000_000, scaled);
    }
    let dir = tempfile::tempdir().unwrap();
    let (tp, ep) = (dir.path().join("truth.tum"), dir.path().join("est.tum"));
    write_tum(&tp, &truth).unwrap();
    write_tum(&ep, &est).unwrap();
    let (truth2, est2) = (read_tum(&tp).unwrap(), read_tum(&ep).unwrap());
    assert_eq!(truth2.t_ns, truth.t_ns);
    let ev = evaluate(&truth2, &est2, 0.01).unwrap();
    assert_eq!(ev.association.len(), est.len());
    assert_eq!(ev.association.truth_idx[1], 4);
    // Along each straight leg a scaled estimate moves 2 % further: per 10 m of estimate path
    // (≈ 9.8 m of truth) the error is 10 m − 10 m / 1.02 ≈ 0.196 m, more where a pair spans a corner.
    let rpe10 = ev.rpe[1].1.unwrap();
    assert!((rpe10.median - 0.196).abs() < 0.01, "{rpe10:?}");
    let rpe1 = ev.rpe[0].1.unwrap();
    assert!((rpe1.median - 0.0196).abs() < 0.002, "{rpe1:?}");
}
