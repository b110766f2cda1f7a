//! The backend on a synthetic drive: keyframes along an L-shaped roadway and back, the frontend's
//! poses off by the kind of error it makes (a heading offset from the start, turning the whole
//! drive about the start point), spheres seen at the surveyed targets and their tags heard.
//! Faults: a decoy sphere, a tag broadcasting a wrong position, a silent tag, a duplicate id.

use minenav::backend::survey::Survey;
use minenav::backend::tangent::carry_frontend;
use minenav::backend::{Backend, BackendConfig, BackendInput, CorrectionTrack};
use minenav::estimator::Keyframe;
use minenav::targets::start::Sighting;
use nalgebra::{
    Isometry3, Matrix3, Matrix6, Point3, Translation3, UnitQuaternion, Vector3, Vector6,
};

const S: i64 = 1_000_000_000;

/// The true path: 0 → (120, 0) → (120, 60), then back the same way; a keyframe per metre.
fn truth_path() -> Vec<Isometry3<f64>> {
    let mut out = Vec::new();
    let leg = |out: &mut Vec<Isometry3<f64>>, from: Vector3<f64>, to: Vector3<f64>| {
        let d = to - from;
        let n = d.norm().round() as usize;
        let yaw = d.y.atan2(d.x);
        for k in 0..n {
            let p = from + d * (k as f64 / n as f64);
            out.push(Isometry3::from_parts(
                Translation3::from(p),
                UnitQuaternion::from_euler_angles(0.0, 0.0, yaw),
            ));
        }
    };
    let a = Vector3::zeros();
    let b = Vector3::new(120.0, 0.0, 0.0);
    let c = Vector3::new(120.0, 60.0, 0.0);
    leg(&mut out, a, b);
    leg(&mut out, b, c);
    leg(&mut out, c, b);
    leg(&mut out, b, a);
    out
}

struct Drive {
    inputs: Vec<BackendInput>,
    truth: Vec<(i64, Isometry3<f64>)>,
    frontend: Vec<(i64, Isometry3<f64>)>,
}

#[derive(Clone, Copy, Default)]
struct Faults {
    decoy: bool,
    wrong_broadcast: bool,
    silent_tag: bool,
}

const TARGETS: [(u32, [f64; 3]); 4] = [
    (1, [30.0, -2.0, 1.8]),
    (2, [122.0, -2.0, 1.8]),
    (3, [122.0, 62.0, 1.8]),
    (4, [60.0, 2.0, 1.8]),
];

fn survey() -> Survey {
    let mut s = Survey::default();
    for (id, p) in TARGETS {
        s.insert(id, Vector3::from(p), "test").unwrap();
    }
    s
}

/// The frontend's start covariance: 5 cm, 0.02° tilt, 0.3° heading (δp in G, δθ in I).
fn start_covariance() -> Matrix6<f64> {
    Matrix6::from_diagonal(&Vector6::new(
        0.05f64.powi(2),
        0.05f64.powi(2),
        0.05f64.powi(2),
        0.02f64.to_radians().powi(2),
        0.02f64.to_radians().powi(2),
        0.3f64.to_radians().powi(2),
    ))
}

/// Each keyframe's own share of its covariance (1 mm, 0.002°).
fn own_covariance() -> Matrix6<f64> {
    Matrix6::from_diagonal(&Vector6::new(1e-6, 1e-6, 1e-6, 1e-9, 1e-9, 1e-9))
}

/// The frontend's error: its start heading off by `yaw_err` (and 3 cm east), so every pose is
/// turned about the start — what a gyrocompass error does to an odometry that is right otherwise.
fn drive(yaw_err: f64, faults: Faults) -> Drive {
    let path = truth_path();
    let err = Isometry3::from_parts(
        Translation3::new(0.03, 0.0, 0.0),
        UnitQuaternion::from_euler_angles(0.0, 0.0, yaw_err),
    );
    let (start_cov, own) = (start_covariance(), own_covariance());
    let mut d = Drive {
        inputs: Vec::new(),
        truth: Vec::new(),
        frontend: Vec::new(),
    };
    let start_front = err * path[0];
    for (k, x) in path.iter().enumerate() {
        let t = (60 + k as i64) * S / 2; // 2 m/s
        let front = err * x;
        // Tags in range (15 m) are heard once per keyframe.
        for (id, p) in TARGETS {
            let p = Vector3::from(p);
            if (p - x.translation.vector).norm() > 15.0 || (faults.silent_tag && id == 3) {
                continue;
            }
            let broadcast = if faults.wrong_broadcast && id == 2 {
                p + Vector3::new(3.0, 0.0, 0.0)
            } else {
                p
            };
            d.inputs.push(BackendInput::Beacon {
                t: t - S / 4,
                id,
                position_g: broadcast,
            });
        }
        // Spheres within 10 m, seen as they are (in I from the truth), 5 mm noise-free.
        let mut spheres = Vec::new();
        let mut seen = |p: Vector3<f64>| {
            if (p - x.translation.vector).norm() < 10.0 {
                spheres.push(Sighting {
                    centre: x.inverse_transform_point(&Point3::from(p)).coords,
                    covariance: Matrix3::identity() * 0.005f64.powi(2),
                    scans: 10,
                });
            }
        };
        for (_, p) in TARGETS {
            seen(Vector3::from(p));
        }
        if faults.decoy {
            seen(Vector3::new(34.0, 2.2, 1.0)); // an untagged bright sphere 4 m from target 1
        }
        let covariance = own + carry_frontend(&start_front, &front, &start_cov);
        d.inputs.push(BackendInput::Keyframe(Keyframe {
            t,
            t_odom_body: front,
            covariance,
            points: Vec::new(),
            intensities: Vec::new(),
            spheres,
        }));
        d.truth.push((t, *x));
        d.frontend.push((t, front));
    }
    d
}

fn run(d: &Drive, survey: Survey) -> (Backend, Vec<(i64, Isometry3<f64>, Isometry3<f64>)>) {
    run_with(d, survey, &BackendConfig::default())
}

fn run_with(
    d: &Drive,
    survey: Survey,
    cfg: &BackendConfig,
) -> (Backend, Vec<(i64, Isometry3<f64>, Isometry3<f64>)>) {
    let mut b = Backend::new(cfg, survey, 0.02, true, true, true);
    for i in &d.inputs {
        b.handle(i);
    }
    b.finish();
    let kf = b.keyframe_poses();
    (b, kf)
}

fn rmse(est: &[(i64, Isometry3<f64>, Isometry3<f64>)], truth: &[(i64, Isometry3<f64>)]) -> f64 {
    assert_eq!(est.len(), truth.len());
    let s: f64 = est
        .iter()
        .zip(truth)
        .map(|((_, x, _), (_, t))| (x.translation.vector - t.translation.vector).norm_squared())
        .sum();
    (s / est.len() as f64).sqrt()
}

fn frontend_rmse(d: &Drive) -> f64 {
    let s: f64 = d
        .frontend
        .iter()
        .zip(&d.truth)
        .map(|((_, f), (_, t))| (f.translation.vector - t.translation.vector).norm_squared())
        .sum();
    (s / d.truth.len() as f64).sqrt()
}

#[test]
fn targets_remove_the_frontends_heading_offset() {
    let d = drive(0.15f64.to_radians(), Faults::default());
    let before = frontend_rmse(&d);
    let (b, kf) = run(&d, survey());
    let after = rmse(&kf, &d.truth);
    let c = b.counters();
    eprintln!("frontend {before:.3} m → backend {after:.4} m; {c:?}");
    assert!(before > 0.15, "the frontend is off: {before}");
    assert!(after < 0.01, "targets correct it: {after} m");
    assert_eq!(
        c.spheres_untagged + c.spheres_disagreeing + c.spheres_ambiguous,
        0
    );
    assert!(c.target_factors >= 6, "a factor per visit: {c:?}");
    // Every target's estimate lands on its survey.
    for t in b.target_reports() {
        assert!(t.error_m.unwrap() < 0.01, "{t:?}");
    }
    // The trajectory under the final corrections matches at the keyframes.
    let track = CorrectionTrack::new(&kf);
    for (k, (t, f)) in d.frontend.iter().enumerate() {
        let x = track.at(*t) * f;
        assert!((x.translation.vector - kf[k].1.translation.vector).norm() < 1e-9);
    }
}

#[test]
fn an_overconfident_frontend_still_finds_its_targets() {
    // Heading off by 2° while the covariance claims 0.3° (an uncalibrated LiDAR, a bad
    // alignment): metres off at the targets, many of its σ.
    let d = drive(2.0f64.to_radians(), Faults::default());
    let before = frontend_rmse(&d);
    let strict = BackendConfig {
        target_gate_drift_fraction: 0.0,
        ..BackendConfig::default()
    };
    let (b0, kf0) = run_with(&d, survey(), &strict);
    let (b, kf) = run(&d, survey());
    let (c0, c) = (b0.counters(), b.counters());
    let (after0, after) = (rmse(&kf0, &d.truth), rmse(&kf, &d.truth));
    eprintln!(
        "frontend {before:.3} m; gate on its covariance alone {after0:.3} m ({c0:?}); with the drift allowance {after:.4} m ({c:?})"
    );
    assert!(before > 1.0, "the frontend is off: {before}");
    // On the frontend's covariance alone the sightings disagree and the error stays.
    assert!(
        c0.spheres_disagreeing > 0 && after0 > 0.5,
        "{after0} {c0:?}"
    );
    // With the allowance every target is found and the trajectory lands on them.
    assert_eq!(c.spheres_disagreeing + c.spheres_ambiguous, 0, "{c:?}");
    assert!(c.target_factors >= 6, "{c:?}");
    assert!(after < 0.05, "{after} m");
}

#[test]
fn without_targets_the_backend_changes_nothing() {
    let d = drive(0.15f64.to_radians(), Faults::default());
    let mut b = Backend::new(
        &BackendConfig::default(),
        survey(),
        0.02,
        false,
        false,
        true,
    );
    for i in &d.inputs {
        b.handle(i);
    }
    b.finish();
    let kf = b.keyframe_poses();
    let (e, f) = (rmse(&kf, &d.truth), frontend_rmse(&d));
    assert!((e - f).abs() < 1e-6, "{e} vs {f}");
}

/// Each fault: the trajectory within 1 cm of the clean run's, and the fault counted and named.
#[test]
fn faults_are_counted_and_do_not_bend_the_graph() {
    let yaw = 0.15f64.to_radians();
    let (_, clean) = run(&drive(yaw, Faults::default()), survey());
    let diff = |kf: &[(i64, Isometry3<f64>, Isometry3<f64>)]| {
        kf.iter()
            .zip(&clean)
            .map(|(a, b)| (a.1.translation.vector - b.1.translation.vector).norm())
            .fold(0.0, f64::max)
    };
    // A bright untagged sphere 4 m from target 1.
    let (b, kf) = run(
        &drive(
            yaw,
            Faults {
                decoy: true,
                ..Default::default()
            },
        ),
        survey(),
    );
    assert!(diff(&kf) < 0.01, "decoy: {}", diff(&kf));
    assert!(b.counters().spheres_disagreeing > 0, "{:?}", b.counters());
    // Tag 2 broadcasts a position 3 m off, and no survey has it: it is not used.
    let mut partial = Survey::default();
    for (id, p) in TARGETS.iter().filter(|(id, _)| *id != 2) {
        partial.insert(*id, Vector3::from(*p), "test").unwrap();
    }
    let (b, kf) = run(
        &drive(
            yaw,
            Faults {
                wrong_broadcast: true,
                ..Default::default()
            },
        ),
        partial,
    );
    assert!(diff(&kf) < 0.01, "wrong broadcast: {}", diff(&kf));
    let t2 = b.target_reports().into_iter().find(|t| t.id == 2).unwrap();
    assert_eq!(t2.factors, 0, "{t2:?}");
    assert!(t2.disagreements > 0 && !t2.flags.is_empty(), "{t2:?}");
    // The same tag with the survey: the survey is used and the mismatch counted.
    let (b, kf) = run(
        &drive(
            yaw,
            Faults {
                wrong_broadcast: true,
                ..Default::default()
            },
        ),
        survey(),
    );
    assert!(diff(&kf) < 1e-6);
    assert!(b.counters().beacon_survey_mismatch > 0);
    // Target 3's tag is silent: its sphere is counted as untagged.
    let (b, kf) = run(
        &drive(
            yaw,
            Faults {
                silent_tag: true,
                ..Default::default()
            },
        ),
        survey(),
    );
    assert!(diff(&kf) < 0.01, "silent tag: {}", diff(&kf));
    assert!(b.counters().spheres_untagged > 0);
}

#[test]
fn a_duplicate_id_is_never_used() {
    let d = drive(0.15f64.to_radians(), Faults::default());
    let mut inputs = d.inputs.clone();
    // A second tag with id 1, 40 m away from the first, heard at the start.
    inputs.insert(
        0,
        BackendInput::Beacon {
            t: 10 * S,
            id: 1,
            position_g: Vector3::new(70.0, -2.0, 1.8),
        },
    );
    let mut no_survey = Survey::default();
    for (id, p) in TARGETS.iter().filter(|(id, _)| *id != 1) {
        no_survey.insert(*id, Vector3::from(*p), "t").unwrap();
    }
    let mut b = Backend::new(&BackendConfig::default(), no_survey, 0.02, true, true, true);
    for i in &inputs {
        b.handle(i);
    }
    b.finish();
    let t1 = b.target_reports().into_iter().find(|t| t.id == 1).unwrap();
    assert!(t1.duplicate_id && t1.factors == 0, "{t1:?}");
    assert!(b.counters().beacon_duplicate_id > 0);
}

#[test]
fn bad_inputs_are_counted_not_used() {
    let d = drive(0.0, Faults::default());
    let mut b = Backend::new(&BackendConfig::default(), survey(), 0.02, true, true, true);
    b.handle(&BackendInput::Beacon {
        t: 0,
        id: 9,
        position_g: Vector3::new(f64::NAN, 0.0, 0.0),
    });
    let mut bad = match &d
        .inputs
        .iter()
        .find(|i| matches!(i, BackendInput::Keyframe(_)))
    {
        Some(BackendInput::Keyframe(k)) => k.clone(),
        _ => unreachable!(),
    };
    bad.t_odom_body.translation.vector.x = f64::NAN;
    assert!(b.handle(&BackendInput::Keyframe(bad)).is_none());
    let c = b.counters();
    assert_eq!((c.beacons_invalid, c.keyframes_refused), (1, 1));
    for i in &d.inputs {
        b.handle(i);
    }
    assert!(b.finish().is_some());
}

// ---------------------------------------------------------------------------------------------
// Two cross-cuts that look alike: a straight roadway along x with a cross-cut to +y at A
// (x = 40) and, in the fault, an identical one at B (x = 80), each with its tagged target on the
// opposite wall. Keyframes carry the points a LiDAR would see (surfaces within 12 m, in I). The
// frontend slides back 40 m at the far end (a degenerate stretch it does not know about), so on
// the way back its estimate at B lies at A: the radius search proposes A, and B's scan fits A's
// submap. Only the tags tell the places apart (tag range 12 m: no tag is heard at both).

const ALIKE_A: f64 = 40.0;
const ALIKE_B: f64 = 80.0;
const ALIKE_SLIDE: f64 = 40.0;
const ALIKE_TAG_RANGE: f64 = 12.0;

fn alike_targets() -> [(u32, Vector3<f64>); 2] {
    [
        (1, Vector3::new(ALIKE_A, -2.2, 1.0)),
        (2, Vector3::new(ALIKE_B, -2.2, 1.0)),
    ]
}

/// World points on the roadway's surfaces (0.25 m grid) within `range` of `centre`: walls at
/// y = ±2.5, floor z = −1.5, roof z = 2.5, and a 5 m wide, 12 m long cross-cut to +y at each of
/// `cuts` (its side walls, end wall, floor and roof; the +y wall open there).
fn roadway_points(centre: &Vector3<f64>, cuts: &[f64], range: f64) -> Vec<Vector3<f64>> {
    let g = 0.25;
    let steps = |a: f64, b: f64| {
        let n = ((b - a) / g).round() as i64;
        (0..=n).map(move |k| a + k as f64 * g)
    };
    let in_cut = |x: f64| cuts.iter().any(|c| (x - c).abs() < 2.5);
    let (x0, x1) = ((centre.x - range).floor(), (centre.x + range).ceil());
    let mut out = Vec::new();
    for x in steps(x0, x1) {
        for z in steps(-1.5, 2.5) {
            out.push(Vector3::new(x, -2.5, z));
            if !in_cut(x) {
                out.push(Vector3::new(x, 2.5, z));
            }
        }
        for y in steps(-2.5, 2.5) {
            out.push(Vector3::new(x, y, -1.5));
            out.push(Vector3::new(x, y, 2.5));
        }
    }
    for &c in cuts {
        for y in steps(2.5, 14.5) {
            for z in steps(-1.5, 2.5) {
                out.push(Vector3::new(c - 2.5, y, z));
                out.push(Vector3::new(c + 2.5, y, z));
            }
            for x in steps(c - 2.5, c + 2.5) {
                out.push(Vector3::new(x, y, -1.5));
                out.push(Vector3::new(x, y, 2.5));
            }
        }
        for x in steps(c - 2.5, c + 2.5) {
            for z in steps(-1.5, 2.5) {
                out.push(Vector3::new(x, 14.5, z));
            }
        }
    }
    out.retain(|p| (p - centre).norm() <= range);
    out
}

/// Out 0 → 120 m and back at 2 m/s, a keyframe per metre; `look_alike`: B has A's cross-cut;
/// `slide`: the frontend's return leg is 40 m short.
fn alike_drive(look_alike: bool, slide: bool) -> Drive {
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(21);
    let noise = Normal::new(0.0, 0.01).unwrap();
    let cuts: Vec<f64> = if look_alike {
        vec![ALIKE_A, ALIKE_B]
    } else {
        vec![ALIKE_A]
    };
    let mut path = Vec::new();
    for k in 0..=120 {
        path.push((k as f64, 0.0));
    }
    for k in (0..120).rev() {
        path.push((k as f64, std::f64::consts::PI));
    }
    let (start_cov, own) = (start_covariance(), own_covariance());
    let mut d = Drive {
        inputs: Vec::new(),
        truth: Vec::new(),
        frontend: Vec::new(),
    };
    for (k, &(x, yaw)) in path.iter().enumerate() {
        let t = (60 + k as i64) * S / 2;
        let truth = Isometry3::from_parts(
            Translation3::new(x, 0.0, 0.0),
            UnitQuaternion::from_euler_angles(0.0, 0.0, yaw),
        );
        let returning = k > 120;
        let front = if slide && returning {
            Translation3::new(-ALIKE_SLIDE, 0.0, 0.0) * truth
        } else {
            truth
        };
        for (id, p) in alike_targets() {
            if (p - truth.translation.vector).norm() <= ALIKE_TAG_RANGE {
                d.inputs.push(BackendInput::Beacon {
                    t: t - S / 4,
                    id,
                    position_g: p,
                });
            }
        }
        let spheres = alike_targets()
            .iter()
            .filter(|(_, p)| (p - truth.translation.vector).norm() < 10.0)
            .map(|(_, p)| Sighting {
                centre: truth.inverse_transform_point(&Point3::from(*p)).coords,
                covariance: Matrix3::identity() * 0.005f64.powi(2),
                scans: 10,
            })
            .collect();
        let points = roadway_points(&truth.translation.vector, &cuts, 12.0)
            .into_iter()
            .map(|p| {
                let q = truth.inverse_transform_point(&Point3::from(p)).coords;
                [
                    (q.x + noise.sample(&mut rng)) as f32,
                    (q.y + noise.sample(&mut rng)) as f32,
                    (q.z + noise.sample(&mut rng)) as f32,
                ]
            })
            .collect::<Vec<_>>();
        // The frontend knows it lost the axis (the weak direction of a featureless stretch):
        // 20 m 1σ along x from the slide on, so the targets on the way back can correct it.
        let mut covariance = own + carry_frontend(&Isometry3::identity(), &front, &start_cov);
        if slide && returning {
            covariance[(0, 0)] += (ALIKE_SLIDE / 2.0).powi(2);
        }
        d.inputs.push(BackendInput::Keyframe(Keyframe {
            t,
            t_odom_body: front,
            covariance,
            intensities: vec![0.0; points.len()],
            points,
            spheres,
        }));
        d.truth.push((t, truth));
        d.frontend.push((t, front));
    }
    d
}

fn alike_survey() -> Survey {
    let mut s = Survey::default();
    for (id, p) in alike_targets() {
        s.insert(id, p, "test").unwrap();
    }
    s
}

#[test]
fn two_cross_cuts_that_look_alike_are_not_closed_as_a_loop() {
    let cfg = BackendConfig::default();
    let (clean, clean_kf) = run_with(&alike_drive(false, true), alike_survey(), &cfg);
    let (fault, fault_kf) = run_with(&alike_drive(true, true), alike_survey(), &cfg);
    let (c, f) = (clean.counters(), fault.counters());
    eprintln!("clean: {c:?}\nfault: {f:?}");
    let d = alike_drive(true, true);
    let (e_fault, e_clean) = (rmse(&fault_kf, &d.truth), rmse(&clean_kf, &d.truth));
    eprintln!(
        "APE: fault {e_fault:.4} m, clean {e_clean:.4} m, frontend {:.1} m",
        frontend_rmse(&d)
    );
    // B's scan fitted A's submap (the registration alone would have closed the loop) and the
    // tags named two places: refused, counted and named.
    assert!(f.geometric_loops_wrong_place >= 1, "{f:?}");
    assert_eq!(
        f.loops_refused.get("wrong_place").copied(),
        Some(f.geometric_loops_wrong_place)
    );
    let summary = serde_json::to_value(f).unwrap();
    assert!(summary["loops_refused"]["wrong_place"].as_u64().unwrap() >= 1);
    assert_eq!(c.geometric_loops_wrong_place, 0, "{c:?}");
    // Once the targets have put the return leg back, A is closed on the way back, in both.
    assert!(
        c.loop_factors >= 1 && f.loop_factors == c.loop_factors,
        "{c:?}\n{f:?}"
    );
    // The targets on the way back undo the slide (their tags name them).
    assert!(e_clean < 0.05, "{e_clean}");
    // … and the trajectory is within 1 cm of the run without the look-alike.
    let worst = fault_kf
        .iter()
        .zip(&clean_kf)
        .map(|(a, b)| (a.1.translation.vector - b.1.translation.vector).norm())
        .fold(0.0, f64::max);
    assert!(worst < 0.01, "{worst}");
}

#[test]
fn the_same_cross_cut_on_the_way_back_is_closed() {
    // No slide: the radius search proposes the right place, the tags agree, the loop is closed —
    // the look-alike test above refuses for the tags, not because these scans never register.
    let (b, _) = run_with(
        &alike_drive(true, false),
        alike_survey(),
        &BackendConfig::default(),
    );
    let c = b.counters();
    eprintln!("{c:?}");
    assert!(c.geometric_loops >= 1, "{c:?}");
    assert_eq!(c.geometric_loops_wrong_place, 0, "{c:?}");
}
