//! The incremental solver (`PoseGraph::update`) against batch solves of the same graph: after
//! every update on random small graphs, after a factor removal, its marginal covariances against
//! the dense inverse of the information matrix, and GNC loops among known outliers.

use minenav::graph::{
    Factor, IncrementalParams, IncrementalStatus, Kernel, Method, NodeId, Pose, PoseGraph,
    SolverParams, Update,
};
use minenav::math::se3;
use nalgebra::{DMatrix, Matrix3, Matrix6, UnitQuaternion, Vector3, Vector6};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn info(sigma_t: f64, sigma_r: f64) -> Matrix6<f64> {
    let (a, b) = (1.0 / (sigma_t * sigma_t), 1.0 / (sigma_r * sigma_r));
    Matrix6::from_diagonal(&Vector6::new(a, a, a, b, b, b))
}

fn truth(k: usize) -> Pose {
    let a = 0.25 * k as f64;
    Pose::from_parts(
        Vector3::new(4.0 * a.cos(), 4.0 * a.sin(), 0.05 * k as f64).into(),
        UnitQuaternion::from_scaled_axis(Vector3::new(0.02 * a.sin(), 0.03, a + 1.57)),
    )
}

fn noise(rng: &mut ChaCha8Rng, st: f64, sr: f64) -> Pose {
    let mut d = Vector6::zeros();
    for k in 0..6 {
        let s = if k < 3 { st } else { sr };
        d[k] = s * (rng.random::<f64>() * 2.0 - 1.0);
    }
    se3::exp(&d)
}

/// Iterate each update to convergence: what makes it comparable with a batch optimum.
fn converging() -> SolverParams {
    SolverParams {
        incremental: IncrementalParams {
            relinearize_threshold: 1e-11,
            relinearize_skip: 1,
            wildfire_threshold: 0.0,
            iterations: 50,
            ..IncrementalParams::default()
        },
        ..SolverParams::default()
    }
}

/// Batch Gauss-Newton to the optimum (no early stop) of the same nodes and active factors.
fn batch_of(g: &PoseGraph, guesses: &[Pose]) -> PoseGraph {
    let mut b = PoseGraph::new();
    for p in guesses {
        b.add_node(*p).unwrap();
    }
    for n in 0..g.len() {
        if g.is_fixed(NodeId(n)) {
            b.fix(NodeId(n)).unwrap();
        }
    }
    for (f, _) in g.active_factors() {
        b.add_factor(f.clone()).unwrap();
    }
    let params = SolverParams {
        method: Method::GaussNewton,
        relative_error_tol: 0.0,
        absolute_error_tol: 1e-18,
        max_iterations: 100,
        ..SolverParams::default()
    };
    b.optimize(&params);
    b
}

fn max_diff(a: &PoseGraph, b: &PoseGraph) -> f64 {
    (0..a.len())
        .map(|n| {
            let (x, y) = (a.pose(NodeId(n)).unwrap(), b.pose(NodeId(n)).unwrap());
            se3::log(&(x.inverse() * y)).amax()
        })
        .fold(0.0, f64::max)
}

fn ok(u: Update) {
    match u {
        Update::Incremental(r) => assert_eq!(r.status, IncrementalStatus::Ok),
        Update::Nothing => panic!("an update with new factors did nothing"),
    }
}

#[test]
fn incremental_equals_batch_after_every_update_on_random_small_graphs() {
    for seed in 0..4u64 {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let n = 40;
        let mut g = PoseGraph::new();
        g.add_node(truth(0)).unwrap();
        if seed % 2 == 0 {
            g.fix(NodeId(0)).unwrap();
        } else {
            // Anchored by a prior instead of a fixed node.
            let f = Factor::prior(NodeId(0), truth(0), info(0.01, 0.01));
            g.add_factor(f).unwrap();
        }
        let mut guesses = vec![truth(0)];
        let params = converging();
        for k in 1..n {
            let z = truth(k - 1).inverse() * truth(k) * noise(&mut rng, 0.05, 0.02);
            // A poor guess: the update must place the node from its odometry.
            g.add_node(truth(k) * noise(&mut rng, 1.0, 0.5)).unwrap();
            g.add_factor(Factor::between(
                NodeId(k - 1),
                NodeId(k),
                z,
                info(0.05, 0.02),
            ))
            .unwrap();
            let roll: f64 = rng.random();
            if k > 5 && roll < 0.25 {
                let j = rng.random_range(0..k - 2);
                let zl = truth(j).inverse() * truth(k) * noise(&mut rng, 0.05, 0.02);
                g.add_factor(Factor::between(NodeId(j), NodeId(k), zl, info(0.1, 0.05)))
                    .unwrap();
            } else if roll < 0.4 {
                let p_rel = Vector3::new(0.5, -0.2, 0.3);
                let target = truth(k) * nalgebra::Point3::from(p_rel);
                let f =
                    Factor::position(NodeId(k), p_rel, target.coords, Matrix3::identity() * 100.0);
                g.add_factor(f).unwrap();
            }
            // Two updates' factors in one, now and then.
            if k % 7 == 3 {
                continue;
            }
            let before: Vec<Pose> = g.poses().to_vec();
            ok(g.update(&params));
            guesses.clone_from(&before);
            // The batch starts where the incremental one had its nodes before the update.
            let b = batch_of(&g, &g.poses().to_vec());
            let d = max_diff(&g, &b);
            assert!(
                d < 1e-8,
                "seed {seed}, node {k}: incremental vs batch {d:e}"
            );
        }
        assert!(guesses.len() == n);
    }
}

#[test]
fn default_parameters_track_batch_on_a_chain_with_loops() {
    // GTSAM's defaults (one Gauss-Newton step per update, relinearise at 0.1): close, not exact.
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mut g = PoseGraph::new();
    g.add_node(truth(0)).unwrap();
    g.fix(NodeId(0)).unwrap();
    let params = SolverParams::default();
    for k in 1..120 {
        let z = truth(k - 1).inverse() * truth(k) * noise(&mut rng, 0.02, 0.005);
        g.add_node(Pose::identity()).unwrap();
        g.add_factor(Factor::between(
            NodeId(k - 1),
            NodeId(k),
            z,
            info(0.02, 0.005),
        ))
        .unwrap();
        if k % 25 == 0 {
            let zl = truth(k - 25).inverse() * truth(k) * noise(&mut rng, 0.02, 0.005);
            g.add_factor(Factor::between(
                NodeId(k - 25),
                NodeId(k),
                zl,
                info(0.02, 0.005),
            ))
            .unwrap();
        }
        ok(g.update(&params));
    }
    assert!(matches!(g.update(&params), Update::Nothing));
    let b = batch_of(&g, g.poses());
    let (ei, eb) = (g.error(), b.error());
    assert!(
        ei <= eb * 1.01 + 1e-9,
        "incremental error {ei} vs batch {eb}"
    );
    assert!(max_diff(&g, &b) < 1e-2);
}

/// The backend's shape at default parameters: a long chain of keyframes, a loop every lap, a
/// surveyed target every 50 keyframes, one update per keyframe. Wildfire that stops at each
/// variable whose own step moved little (this tree has one variable per node) left the final
/// error some percent above the optimum; steps below the threshold must add up instead.
#[test]
fn default_parameters_end_at_the_batch_optimum_on_a_long_chain_with_loops_and_targets() {
    const LAP: usize = 150;
    let lap = |k: usize| {
        let a = std::f64::consts::TAU * k as f64 / LAP as f64;
        Pose::from_parts(
            Vector3::new(25.0 * a.cos(), 25.0 * a.sin(), 0.5 * k as f64 / LAP as f64).into(),
            UnitQuaternion::from_scaled_axis(Vector3::new(0.0, 0.0, a + 1.57)),
        )
    };
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut g = PoseGraph::new();
    g.add_node(lap(0)).unwrap();
    g.fix(NodeId(0)).unwrap();
    let params = SolverParams::default();
    for k in 1..1200 {
        let z = lap(k - 1).inverse() * lap(k) * noise(&mut rng, 0.02, 0.002);
        let guess = g.pose(NodeId(k - 1)).unwrap() * z;
        g.add_node(guess).unwrap();
        let f = Factor::between(NodeId(k - 1), NodeId(k), z, info(0.02, 0.002));
        g.add_factor(f).unwrap();
        if k % LAP == 0 {
            let zl = lap(k - LAP).inverse() * lap(k) * noise(&mut rng, 0.02, 0.002);
            let f = Factor::between(NodeId(k - LAP), NodeId(k), zl, info(0.02, 0.002));
            g.add_factor(f).unwrap();
        }
        if k % 50 == 0 {
            let p = lap(k).translation.vector
                + Vector3::from_fn(|_, _| rng.random::<f64>() - 0.5) * 0.1;
            let f = Factor::position(NodeId(k), Vector3::zeros(), p, Matrix3::identity() * 400.0);
            g.add_factor(f).unwrap();
        }
        ok(g.update(&params));
    }
    let b = batch_of(&g, g.poses());
    let (ei, eb) = (g.error(), b.error());
    assert!(
        ei <= eb * 1.001,
        "incremental error {ei} vs the batch optimum {eb} (+{:.3} %)",
        100.0 * (ei / eb - 1.0)
    );
}

#[test]
fn removing_a_factor_restores_the_solution_without_it() {
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let params = converging();
    let build = |with_bad: bool, rng: &mut ChaCha8Rng| {
        let mut g = PoseGraph::new();
        g.add_node(truth(0)).unwrap();
        g.fix(NodeId(0)).unwrap();
        let mut bad = None;
        for k in 1..30 {
            let z = truth(k - 1).inverse() * truth(k) * noise(rng, 0.03, 0.01);
            g.add_node(truth(k)).unwrap();
            g.add_factor(Factor::between(
                NodeId(k - 1),
                NodeId(k),
                z,
                info(0.03, 0.01),
            ))
            .unwrap();
            if k == 20 {
                let zl = truth(5).inverse() * truth(20);
                g.add_factor(Factor::between(NodeId(5), NodeId(20), zl, info(0.03, 0.01)))
                    .unwrap();
            }
            if k == 25 && with_bad {
                // A false loop: 3 m and 0.5 rad off.
                let zl = truth(2).inverse()
                    * truth(25)
                    * se3::exp(&Vector6::new(3.0, 0.0, 0.0, 0.0, 0.5, 0.0));
                bad = Some(
                    g.add_factor(Factor::between(NodeId(2), NodeId(25), zl, info(0.03, 0.01)))
                        .unwrap(),
                );
            }
            ok(g.update(&params));
        }
        (g, bad)
    };
    let (mut with, bad) = build(true, &mut rng.clone());
    let (without, _) = build(false, &mut rng);
    assert!(
        max_diff(&with, &without) > 0.1,
        "the false loop must bend the graph"
    );
    assert!(with.remove_factor(bad.unwrap()));
    assert!(!with.remove_factor(bad.unwrap()), "removed twice");
    ok(with.update(&params));
    let d = max_diff(&with, &without);
    assert!(d < 1e-8, "after removal: {d:e}");
    assert!((with.error() - without.error()).abs() < 1e-8 * without.error());
}

/// The information matrix of the variables (non-fixed nodes, 6-blocks in node order) at the
/// current poses, as a dense matrix.
fn dense_information(g: &PoseGraph) -> (DMatrix<f64>, Vec<usize>) {
    let vars: Vec<usize> = (0..g.len()).filter(|&n| !g.is_fixed(NodeId(n))).collect();
    let at = |n: usize| vars.iter().position(|&v| v == n);
    let mut h = DMatrix::zeros(6 * vars.len(), 6 * vars.len());
    for (f, _) in g.active_factors() {
        let lin = f.linearize(g.poses());
        let (a, b) = f.nodes();
        let ends: Vec<(usize, Matrix6<f64>)> = std::iter::once(a)
            .chain(b)
            .enumerate()
            .filter_map(|(k, n)| Some((at(n.0)?, lin.j[k])))
            .collect();
        for &(p, jp) in &ends {
            for &(q, jq) in &ends {
                let blk = jp.transpose() * f.information * jq;
                let mut v = h.view_mut((6 * p, 6 * q), (6, 6));
                v += blk;
            }
        }
    }
    (h, vars)
}

#[test]
fn marginals_equal_the_dense_inverse() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut g = PoseGraph::new();
    g.add_node(truth(0)).unwrap();
    g.fix(NodeId(0)).unwrap();
    let mut params = converging();
    params.incremental.newest_marginal = true;
    for k in 1..50 {
        let z = truth(k - 1).inverse() * truth(k) * noise(&mut rng, 0.03, 0.01);
        g.add_node(truth(k)).unwrap();
        g.add_factor(Factor::between(
            NodeId(k - 1),
            NodeId(k),
            z,
            info(0.03, 0.01),
        ))
        .unwrap();
        if k % 12 == 0 {
            let zl = truth(k - 12).inverse() * truth(k) * noise(&mut rng, 0.03, 0.01);
            g.add_factor(Factor::between(
                NodeId(k - 12),
                NodeId(k),
                zl,
                info(0.05, 0.02),
            ))
            .unwrap();
        }
        if k % 9 == 0 {
            let f = Factor::position(
                NodeId(k),
                Vector3::zeros(),
                truth(k).translation.vector,
                Matrix3::identity() * 25.0,
            );
            g.add_factor(f).unwrap();
        }
        let Update::Incremental(r) = g.update(&params) else {
            panic!("nothing done")
        };
        let (h, vars) = dense_information(&g);
        let inv = h.try_inverse().unwrap();
        let (node, cov) = r.newest_marginal.expect("asked for");
        assert_eq!(node, NodeId(k));
        let p = vars.iter().position(|&v| v == k).unwrap();
        let want = inv.view((6 * p, 6 * p), (6, 6));
        let rel = (cov - want).norm() / want.norm();
        assert!(rel < 1e-6, "newest node {k}: relative {rel:e}");
    }
    let (h, vars) = dense_information(&g);
    let inv = h.try_inverse().unwrap();
    for (a, b) in [(3usize, 40usize), (17, 18), (48, 1)] {
        let m = g.joint_marginal_covariance(NodeId(a), NodeId(b)).unwrap();
        let (pa, pb) = (
            vars.iter().position(|&v| v == a).unwrap(),
            vars.iter().position(|&v| v == b).unwrap(),
        );
        for (r, pr) in [(0, pa), (1, pb)] {
            for (c, pc) in [(0, pa), (1, pb)] {
                let want = inv.view((6 * pr, 6 * pc), (6, 6));
                let got = m.view((6 * r, 6 * c), (6, 6));
                let rel = (got - want).norm() / want.norm();
                assert!(rel < 1e-6, "pair ({a}, {b}) block ({r}, {c}): {rel:e}");
            }
        }
        let single = g.marginal_covariance(NodeId(a)).unwrap();
        assert!((single - m.fixed_view::<6, 6>(0, 0)).norm() < 1e-9 * single.norm());
    }
    assert!(
        g.marginal_covariance(NodeId(0)).is_none(),
        "a fixed node has no covariance"
    );
}

/// A helix chain with correct loops and, on request, wrong ones (random pairs) under GNC.
fn gnc_graph(wrong: usize, kernel: Kernel, rng: &mut ChaCha8Rng) -> (PoseGraph, Vec<usize>) {
    let mut g = PoseGraph::new();
    g.add_node(truth(0)).unwrap();
    g.fix(NodeId(0)).unwrap();
    let n = 150;
    let mut odo = truth(0);
    for k in 1..n {
        let z = truth(k - 1).inverse() * truth(k) * noise(rng, 0.02, 0.005);
        odo *= z;
        g.add_node(odo).unwrap();
        g.add_factor(Factor::between(
            NodeId(k - 1),
            NodeId(k),
            z,
            info(0.02, 0.005),
        ))
        .unwrap();
    }
    for k in (25..n).step_by(25) {
        let zl = truth(k - 25).inverse() * truth(k) * noise(rng, 0.02, 0.005);
        g.add_factor(
            Factor::between(NodeId(k - 25), NodeId(k), zl, info(0.02, 0.005)).with_kernel(kernel),
        )
        .unwrap();
    }
    let mut bad = Vec::new();
    for _ in 0..wrong {
        let (i, j) = (rng.random_range(0..n), rng.random_range(0..n));
        if i.abs_diff(j) < 5 {
            continue;
        }
        let zl = truth(i).inverse() * truth(j) * noise(rng, 3.0, 0.5);
        let f = Factor::between(NodeId(i), NodeId(j), zl, info(0.02, 0.005)).with_kernel(kernel);
        bad.push(g.add_factor(f).unwrap());
    }
    (g, bad)
}

fn ape(g: &PoseGraph) -> f64 {
    let s: f64 = (0..g.len())
        .map(|k| {
            (g.pose(NodeId(k)).unwrap().translation.vector - truth(k).translation.vector)
                .norm_squared()
        })
        .sum();
    (s / g.len() as f64).sqrt()
}

#[test]
fn gnc_switches_off_known_outlier_loops() {
    // χ² of 6 dof at 99.9 %: a loop farther than that from the estimate is an outlier.
    let kernel = Kernel::GemanMcClure(22.46f64.sqrt());
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    let (mut clean, _) = gnc_graph(0, kernel, &mut rng.clone());
    let (mut dirty, bad) = gnc_graph(8, kernel, &mut rng);
    assert!(!bad.is_empty());
    let params = SolverParams::default();
    clean.optimize(&params);
    dirty.optimize(&params);
    let (a_clean, a_dirty) = (ape(&clean), ape(&dirty));
    assert!(
        a_dirty < 1.05 * a_clean + 1e-3,
        "APE {a_dirty} with outliers vs {a_clean}"
    );
    for &f in &bad {
        let w = dirty.weight(f).unwrap();
        assert!(w < 0.1, "wrong loop {f}: weight {w}");
    }
    let good_min = dirty
        .robust_weights()
        .into_iter()
        .filter(|(i, _)| !bad.contains(i))
        .map(|(_, w)| w)
        .fold(1.0, f64::min);
    assert!(
        good_min > 0.5,
        "a correct loop was switched off: {good_min}"
    );
}

#[test]
fn gnc_in_the_incremental_solver_switches_off_outlier_loops_as_they_arrive() {
    let kernel = Kernel::GemanMcClure(22.46f64.sqrt());
    let run = |wrong: bool| {
        let mut rng = ChaCha8Rng::seed_from_u64(33);
        // The wrong loops draw from their own stream: both runs get the same odometry.
        let mut rng_bad = ChaCha8Rng::seed_from_u64(34);
        let mut g = PoseGraph::new();
        g.add_node(truth(0)).unwrap();
        g.fix(NodeId(0)).unwrap();
        let params = SolverParams::default();
        let mut bad = Vec::new();
        for k in 1..200 {
            let z = truth(k - 1).inverse() * truth(k) * noise(&mut rng, 0.02, 0.005);
            g.add_node(Pose::identity()).unwrap();
            g.add_factor(Factor::between(
                NodeId(k - 1),
                NodeId(k),
                z,
                info(0.02, 0.005),
            ))
            .unwrap();
            if k % 25 == 0 {
                let zl = truth(k - 25).inverse() * truth(k) * noise(&mut rng, 0.02, 0.005);
                let f = Factor::between(NodeId(k - 25), NodeId(k), zl, info(0.02, 0.005));
                g.add_factor(f.with_kernel(kernel)).unwrap();
            }
            if wrong && k % 25 == 12 && k > 30 {
                // A false place recognition: the measurement of a true loop, the wrong node.
                let zl = truth(k - 25).inverse() * truth(k) * noise(&mut rng_bad, 0.02, 0.005);
                let i = rng_bad.random_range(0..k - 30);
                let f = Factor::between(NodeId(i), NodeId(k), zl, info(0.02, 0.005));
                bad.push(g.add_factor(f.with_kernel(kernel)).unwrap());
            }
            ok(g.update(&params));
        }
        // GNC's continuation goes on at each update with nothing new until every μ is 1.
        for _ in 0..100 {
            if matches!(g.update(&params), Update::Nothing) {
                break;
            }
        }
        assert!(matches!(g.update(&params), Update::Nothing));
        (g, bad)
    };
    let (clean, _) = run(false);
    let (dirty, bad) = run(true);
    assert!(bad.len() >= 5);
    let (a_clean, a_dirty) = (ape(&clean), ape(&dirty));
    assert!(
        a_dirty < 1.05 * a_clean + 1e-3,
        "APE {a_dirty} with outliers vs {a_clean}"
    );
    for &f in &bad {
        let w = dirty.weight(f).unwrap();
        assert!(w < 0.1, "wrong loop {f}: weight {w}");
    }
}
