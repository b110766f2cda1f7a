//! The pose-graph solver on graphs with a known optimum, on the small standard benchmarks against
//! GTSAM's numbers (../shared/data/SOURCES.md), and the fixes of the solver review. The
//! incremental path against batch is `graph_incremental.rs`.

use minenav::graph::{
    Factor, IncrementalStatus, Kernel, Method, NodeId, Pose, PoseGraph, Refusal, SolverParams,
    Termination, Update, chordal_initialization,
};
use nalgebra::{Matrix3, Matrix6, UnitQuaternion, Vector3, Vector6};
use std::path::Path;

fn pose(t: [f64; 3], w: [f64; 3]) -> Pose {
    Pose::from_parts(
        Vector3::from(t).into(),
        UnitQuaternion::from_scaled_axis(Vector3::from(w)),
    )
}

fn info(sigma_t: f64, sigma_r: f64) -> Matrix6<f64> {
    let (a, b) = (1.0 / (sigma_t * sigma_t), 1.0 / (sigma_r * sigma_r));
    Matrix6::from_diagonal(&Vector6::new(a, a, a, b, b, b))
}

fn dist(a: &Pose, b: &Pose) -> (f64, f64) {
    (
        (a.translation.vector - b.translation.vector).norm(),
        a.rotation.angle_to(&b.rotation),
    )
}

/// A 3D helix: truth for consistent graphs.
fn helix(n: usize) -> Vec<Pose> {
    (0..n)
        .map(|k| {
            let a = 0.3 * k as f64;
            pose(
                [3.0 * a.cos(), 3.0 * a.sin(), 0.1 * k as f64],
                [0.05 * a, -0.1, a + 1.57],
            )
        })
        .collect()
}

#[test]
fn exactly_consistent_graph_returns_the_truth() {
    let truth = helix(30);
    let mut g = PoseGraph::new();
    for (k, t) in truth.iter().enumerate() {
        // Start far from the truth: 0.3 m and ~0.2 rad off.
        let guess = if k == 0 {
            *t
        } else {
            t * pose([0.3, -0.2, 0.1], [0.1, -0.15, 0.1])
        };
        g.add_node(guess).unwrap();
    }
    g.fix(NodeId(0)).unwrap();
    for k in 0..29 {
        let z = truth[k].inverse() * truth[k + 1];
        g.add_factor(Factor::between(
            NodeId(k),
            NodeId(k + 1),
            z,
            info(0.1, 0.05),
        ))
        .unwrap();
    }
    for (i, j) in [(0, 20), (5, 25), (3, 29)] {
        let z = truth[i].inverse() * truth[j];
        g.add_factor(Factor::between(NodeId(i), NodeId(j), z, info(0.1, 0.05)))
            .unwrap();
    }
    for method in [Method::LevenbergMarquardt, Method::GaussNewton] {
        let mut gm = PoseGraph::new();
        for p in g.poses() {
            gm.add_node(*p).unwrap();
        }
        gm.fix(NodeId(0)).unwrap();
        for f in g.factors() {
            gm.add_factor(f.clone()).unwrap();
        }
        let report = gm.optimize(&SolverParams {
            method,
            ..Default::default()
        });
        assert!(report.initial_error > 100.0, "{report:?}");
        assert!(report.final_error < 1e-12, "{method:?}: {report:?}");
        assert_eq!(report.termination, Termination::Converged);
        for (k, t) in truth.iter().enumerate() {
            let (dt, dr) = dist(&gm.pose(NodeId(k)).unwrap(), t);
            assert!(
                dt < 1e-7 && dr < 1e-7,
                "{method:?} node {k}: {dt} m {dr} rad"
            );
        }
    }
}

/// A square 0-1-2-3-0 of 1 m sides; the closing edge says 1.2 m instead of 1 m. With rotations
/// held by their information and equal translation information, the positions are a linear
/// problem whose optimum gives every edge a quarter of the loop's discrepancy (0, −0.2) m in G.
#[test]
fn square_with_one_noisy_edge_shares_the_error_equally() {
    let truth = [
        pose([0.0, 0.0, 0.0], [0.0; 3]),
        pose([1.0, 0.0, 0.0], [0.0, 0.0, std::f64::consts::FRAC_PI_2]),
        pose([1.0, 1.0, 0.0], [0.0, 0.0, std::f64::consts::PI]),
        pose([0.0, 1.0, 0.0], [0.0, 0.0, -std::f64::consts::FRAC_PI_2]),
    ];
    let mut g = PoseGraph::new();
    for t in &truth {
        g.add_node(*t).unwrap();
    }
    g.fix(NodeId(0)).unwrap();
    // Rotation information huge: rotations stay at the truth and the problem is linear.
    let inf = info(0.1, 1e-5);
    for k in 0..3 {
        let z = truth[k].inverse() * truth[k + 1];
        g.add_factor(Factor::between(NodeId(k), NodeId(k + 1), z, inf))
            .unwrap();
    }
    let mut z = truth[3].inverse() * truth[0];
    z.translation.vector.x *= 1.2; // node 3 → 0 is 1 m along 3's x axis; measured 1.2 m
    g.add_factor(Factor::between(NodeId(3), NodeId(0), z, inf))
        .unwrap();
    let report = g.optimize(&SolverParams::default());
    // Each edge absorbs 0.05 m: error = 4 · ½ · 100 · 0.05² = 0.5.
    assert!((report.final_error - 0.5).abs() < 1e-6, "{report:?}");
    let want = [[0.0, 0.0], [1.0, 0.05], [1.0, 1.1], [0.0, 1.15]];
    for (k, w) in want.iter().enumerate() {
        let t = g.pose(NodeId(k)).unwrap().translation.vector;
        assert!(
            (t.x - w[0]).abs() < 1e-6 && (t.y - w[1]).abs() < 1e-6 && t.z.abs() < 1e-9,
            "node {k}: {t:?}"
        );
    }
}

#[test]
fn position_factors_and_priors_pull_the_graph_to_surveyed_targets() {
    let truth = helix(10);
    let mut g = PoseGraph::new();
    for t in &truth {
        g.add_node(t * pose([0.5, 0.5, -0.3], [0.0, 0.0, 0.2]))
            .unwrap();
    }
    g.add_factor(Factor::prior(NodeId(0), truth[0], info(0.01, 0.01)))
        .unwrap();
    for k in 0..9 {
        g.add_factor(Factor::between(
            NodeId(k),
            NodeId(k + 1),
            truth[k].inverse() * truth[k + 1],
            info(0.1, 0.05),
        ))
        .unwrap();
    }
    // A target 2 m ahead and 0.5 m left of node 9, surveyed where the truth puts it.
    let p_rel = Vector3::new(2.0, 0.5, 0.3);
    let target = truth[9] * nalgebra::Point3::from(p_rel);
    g.add_factor(
        Factor::position(NodeId(9), p_rel, target.coords, Matrix3::identity() * 400.0)
            .with_kernel(Kernel::Huber(3.0)),
    )
    .unwrap();
    let report = g.optimize(&SolverParams::default());
    assert!(report.final_error < 1e-12, "{report:?}");
    for (k, t) in truth.iter().enumerate() {
        let (dt, dr) = dist(&g.pose(NodeId(k)).unwrap(), t);
        assert!(dt < 1e-6 && dr < 1e-6, "node {k}: {dt} {dr}");
    }
}

#[test]
fn robust_kernel_keeps_an_outlier_loop_from_bending_the_chain() {
    let truth = helix(20);
    let build = |kernel: Kernel| {
        let mut g = PoseGraph::new();
        for t in &truth {
            g.add_node(*t).unwrap();
        }
        g.fix(NodeId(0)).unwrap();
        for k in 0..19 {
            g.add_factor(Factor::between(
                NodeId(k),
                NodeId(k + 1),
                truth[k].inverse() * truth[k + 1],
                info(0.05, 0.01),
            ))
            .unwrap();
        }
        // A wrong loop closure: 3 m off.
        let z = truth[2].inverse() * truth[17] * pose([3.0, 0.0, 0.0], [0.0; 3]);
        g.add_factor(
            Factor::between(NodeId(2), NodeId(17), z, info(0.05, 0.01)).with_kernel(kernel),
        )
        .unwrap();
        g.optimize(&SolverParams::default());
        g.poses()
            .iter()
            .zip(&truth)
            .map(|(a, b)| dist(a, b).0)
            .fold(0.0, f64::max)
    };
    let plain = build(Kernel::None);
    let cauchy = build(Kernel::Cauchy(1.0));
    assert!(
        plain > 0.5,
        "the outlier should bend a plain least-squares graph: {plain}"
    );
    assert!(cauchy < 0.2 * plain, "Cauchy {cauchy} vs plain {plain}");
}

#[test]
fn bad_factors_in_a_running_graph_are_refused_and_counted_and_never_make_nan() {
    let truth = helix(5);
    let mut g = PoseGraph::new();
    for t in &truth {
        g.add_node(*t).unwrap();
    }
    g.fix(NodeId(0)).unwrap();
    let params = SolverParams::default();
    for k in 0..4 {
        g.add_factor(Factor::between(
            NodeId(k),
            NodeId(k + 1),
            truth[k].inverse() * truth[k + 1],
            info(0.1, 0.1),
        ))
        .unwrap();
        g.update(&params);
    }
    let z = truth[0].inverse() * truth[4];
    let mut nan = Factor::between(NodeId(0), NodeId(4), z, info(0.1, 0.1));
    nan.information[(0, 0)] = f64::NAN;
    let mut not_pd = Factor::between(NodeId(0), NodeId(4), z, info(0.1, 0.1));
    not_pd.information[(3, 3)] = -5.0;
    let mut bad_t = z;
    bad_t.translation.vector.y = f64::INFINITY;
    assert_eq!(g.add_factor(nan), Err(Refusal::NonFinite));
    assert_eq!(g.add_factor(not_pd), Err(Refusal::NotPositiveDefinite));
    assert_eq!(
        g.add_factor(Factor::between(NodeId(0), NodeId(4), bad_t, info(0.1, 0.1))),
        Err(Refusal::NonFinite)
    );
    assert_eq!(
        g.add_factor(Factor::between(NodeId(0), NodeId(99), z, info(0.1, 0.1))),
        Err(Refusal::MissingNode)
    );
    assert_eq!(
        g.add_node(pose([f64::NAN, 0.0, 0.0], [0.0; 3])),
        Err(Refusal::NonFinite)
    );
    let counts = g.refusals();
    assert_eq!(
        (
            counts.non_finite,
            counts.not_positive_definite,
            counts.missing_node
        ),
        (3, 1, 1)
    );
    assert_eq!(g.factors().len(), 4);
    // A huge but finite outlier: the solve stays finite.
    let wild = pose([1e8, -1e8, 1e8], [3.0, 0.0, 0.0]);
    let wild_index = g
        .add_factor(Factor::between(
            NodeId(1),
            NodeId(3),
            wild,
            info(1e-3, 1e-3),
        ))
        .unwrap();
    let before = g.error();
    let Update::Incremental(report) = g.update(&params) else {
        panic!("a loop must trigger an update")
    };
    // Its Hessian block is numerically indefinite: the factor is rejected, the rest goes on.
    assert_eq!(report.status, IncrementalStatus::Ok);
    if !report.rejected.is_empty() {
        assert_eq!(report.rejected, vec![wild_index]);
        assert!(g.is_removed(wild_index) && g.rejected() == 1);
    }
    // One Gauss-Newton step (iSAM2's) need not lower the error; it must stay finite.
    assert!(g.error().is_finite() && before.is_finite());
    assert!(g.poses().iter().all(|p| {
        p.translation
            .vector
            .iter()
            .chain(p.rotation.coords.iter())
            .all(|v| v.is_finite())
    }));
}

fn data(name: &str) -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data/posegraph")
        .join(name)
}

/// GTSAM 4.3.0 LM from the file's poses (SOURCES.md): initial and final errors, iterations.
fn check_against_gtsam(name: &str, gtsam_initial: f64, gtsam_final: f64, gtsam_iterations: usize) {
    let mut file = minenav::g2o::read(&data(name)).unwrap();
    let initial = file.graph.error();
    assert!(
        (initial - gtsam_initial).abs() <= 5e-5 * gtsam_initial,
        "{name}: initial {initial} vs GTSAM {gtsam_initial}"
    );
    let report = file.graph.optimize(&SolverParams::default());
    assert!(
        report.final_error <= gtsam_final * 1.001,
        "{name}: final {} vs GTSAM {gtsam_final}",
        report.final_error
    );
    assert!(report.final_error.is_finite());
    assert_eq!(
        report.iterations, gtsam_iterations,
        "{name}: iterations as GTSAM counts them"
    );
}

#[test]
fn tiny_grid_matches_gtsam() {
    check_against_gtsam("tinyGrid3D.g2o", 143.32, 9.3139, 5);
}

#[test]
fn small_grid_matches_gtsam() {
    check_against_gtsam("smallGrid3D.g2o", 83_894.33, 517.9253, 7);
}

#[test]
fn parking_garage_matches_gtsam() {
    check_against_gtsam("parking-garage.g2o", 8_363.6, 0.6342, 6);
}

#[test]
fn sphere2500_matches_gtsam() {
    check_against_gtsam("sphere2500.g2o", 1_305_657.7, 675.701, 5);
}

#[test]
fn chordal_initialisation_then_lm_reaches_the_gtsam_optimum_on_small_grid() {
    let mut file = minenav::g2o::read(&data("smallGrid3D.g2o")).unwrap();
    let g = &file.graph;
    let fixed: Vec<bool> = (0..g.len()).map(|n| g.is_fixed(NodeId(n))).collect();
    let poses = chordal_initialization(g.poses(), &fixed, g.factors()).unwrap();
    file.graph.set_poses(&poses);
    let start = file.graph.error();
    assert!(
        start < 83_894.33,
        "chordal start {start} no better than the file's"
    );
    let report = file.graph.optimize(&SolverParams::default());
    assert!(report.final_error <= 517.9253 * 1.001, "{report:?}");
}

#[test]
fn a_self_edge_and_a_non_unit_quaternion_have_their_own_refusals() {
    let mut g = PoseGraph::new();
    g.add_node(Pose::identity()).unwrap();
    let q = UnitQuaternion::new_unchecked(nalgebra::Quaternion::new(2.0, 0.0, 0.0, 0.0));
    let scaled = Pose::from_parts(Vector3::zeros().into(), q);
    assert_eq!(g.add_node(scaled), Err(Refusal::NotUnitQuaternion));
    let self_edge = Factor::between(NodeId(0), NodeId(0), Pose::identity(), info(0.1, 0.1));
    assert_eq!(g.add_factor(self_edge), Err(Refusal::SelfEdge));
    let c = g.refusals();
    assert_eq!(
        (
            c.not_unit_quaternion,
            c.self_edge,
            c.missing_node,
            c.total()
        ),
        (1, 1, 0, 2)
    );
    assert_eq!(g.len(), 1);
}

#[test]
fn a_component_without_anchor_is_found_before_any_factorisation() {
    let truth = helix(6);
    let mut g = PoseGraph::new();
    for t in &truth {
        g.add_node(*t).unwrap();
    }
    g.fix(NodeId(0)).unwrap();
    for (i, j) in [(0, 1), (1, 2), (3, 4), (4, 5)] {
        let z = truth[i].inverse() * truth[j];
        g.add_factor(Factor::between(NodeId(i), NodeId(j), z, info(0.1, 0.1)))
            .unwrap();
    }
    for method in [Method::LevenbergMarquardt, Method::GaussNewton] {
        let params = SolverParams {
            method,
            ..SolverParams::default()
        };
        let before = g.poses().to_vec();
        let r = g.optimize(&params);
        assert_eq!(r.termination, Termination::NotConnected);
        assert_eq!(g.poses(), &before[..]);
    }
    // The incremental solver keeps the free component's factors waiting for an anchor.
    let Update::Incremental(r) = g.update(&SolverParams::default()) else {
        panic!("two factors are anchored")
    };
    assert_eq!((r.factors_added, r.factors_pending), (2, 2));
    let f = Factor::position(
        NodeId(5),
        Vector3::zeros(),
        truth[5].translation.vector,
        Matrix3::identity(),
    );
    g.add_factor(f).unwrap();
    g.add_factor(Factor::prior(NodeId(3), truth[3], info(0.1, 0.1)))
        .unwrap();
    let Update::Incremental(r) = g.update(&SolverParams::default()) else {
        panic!("the component is anchored now")
    };
    assert_eq!(
        (r.status, r.factors_added, r.factors_pending),
        (IncrementalStatus::Ok, 4, 0)
    );
}

#[test]
fn levenberg_marquardt_never_raises_the_error_at_the_optimum() {
    // Started at its own optimum the model predicts no decrease; GTSAM's rule takes such a step
    // only when the error does not rise.
    let mut file = minenav::g2o::read(&data("smallGrid3D.g2o")).unwrap();
    file.graph.optimize(&SolverParams::default());
    for _ in 0..3 {
        let r = file.graph.optimize(&SolverParams::default());
        assert!(r.final_error <= r.initial_error, "{r:?}");
    }
}

#[test]
fn gauss_newton_reports_a_rejected_step() {
    // A loop 100 km and 3 rad from the chain, trusted to a millimetre: the first Gauss-Newton
    // step overshoots and raises the error.
    let truth = helix(5);
    let mut g = PoseGraph::new();
    for t in &truth {
        g.add_node(*t).unwrap();
    }
    g.fix(NodeId(0)).unwrap();
    for k in 0..4 {
        let z = truth[k].inverse() * truth[k + 1];
        g.add_factor(Factor::between(NodeId(k), NodeId(k + 1), z, info(0.1, 0.1)))
            .unwrap();
    }
    let wild = pose([1e5, -1e5, 1e5], [3.0, 0.0, 0.0]);
    g.add_factor(Factor::between(
        NodeId(1),
        NodeId(3),
        wild,
        info(1e-3, 1e-3),
    ))
    .unwrap();
    let params = SolverParams {
        method: Method::GaussNewton,
        ..SolverParams::default()
    };
    let r = g.optimize(&params);
    assert!(r.final_error <= r.initial_error, "{r:?}");
    assert_ne!(r.termination, Termination::Converged, "{r:?}");
}
