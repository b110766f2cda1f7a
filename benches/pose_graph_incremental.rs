//! The backend's use of the pose graph: a helix chain (laps of 300 nodes, node k closes a loop on
//! node k − 300 below it) built one node at a time, a unary position factor (a surveyed target)
//! every 50 nodes, an update after each node, the newest pose read after each update.
//! Prints one JSON object: median, p99 and max time per update without and with a loop or
//! unary factor, the final error (GTSAM's 0.5 Σ rᵀΩr over every factor), the peak resident
//! memory, and with `--marginal` the time with the newest pose's marginal on and its largest
//! relative difference from the batch inverse.
//!
//! `cargo bench --bench pose_graph_incremental -- [--nodes N] [--wrong-loops F] [--marginal]
//!  [--budget-ms MS] [--events FILE]`
//!
//! `--wrong-loops F` replaces that fraction of the loops by wrong ones (random pairs, a few metres
//! and tenths of a radian off) and puts every loop under Geman-McClure with GNC; the JSON then
//! carries the APE against the truth, the APE of the same run with the wrong loops left out
//! (same measurements, same kernel) and the largest weight of a wrong loop. `--budget-ms MS`
//! sets the solver's time budget per update (GNC's continuation then runs over several
//! updates). `--events FILE` writes the run (nodes with the guess given, factors, updates, the
//! truth and the final estimate) for `benches/isam2_vs_gtsam.py` to replay in GTSAM's ISAM2.

use minenav::graph::{Factor, Kernel, NodeId, Pose, PoseGraph, SolverParams, Update};
use nalgebra::{Matrix3, Matrix6, UnitQuaternion, Vector3, Vector6};
use rand::{RngExt, SeedableRng};
use rand_distr::{Distribution, Normal};
use std::fmt::Write as _;
use std::time::Instant;

const LAP: usize = 300;
const TARGET_EVERY: usize = 50;
/// Odometry between keyframes and loop closures: 2 cm, 0.002 rad (1σ per axis).
const SIGMA_T: f64 = 0.02;
const SIGMA_R: f64 = 0.002;
/// A surveyed target's position, 5 cm.
const SIGMA_P: f64 = 0.05;

fn truth(k: usize) -> Pose {
    let a = std::f64::consts::TAU * k as f64 / LAP as f64;
    let r = 50.0;
    Pose::from_parts(
        Vector3::new(r * a.cos(), r * a.sin(), 0.5 * k as f64 / LAP as f64).into(),
        UnitQuaternion::from_scaled_axis(Vector3::new(0.0, 0.0, a + std::f64::consts::FRAC_PI_2)),
    )
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

fn stats(v: &mut [f64]) -> serde_json::Value {
    v.sort_by(f64::total_cmp);
    serde_json::json!({
        "n": v.len(),
        "median_ms": percentile(v, 0.5),
        "p99_ms": percentile(v, 0.99),
        "max_ms": v.last().copied().unwrap_or(f64::NAN),
    })
}

fn push_pose(out: &mut String, p: &Pose) {
    let t = p.translation.vector;
    let q = p.rotation.coords;
    write!(
        out,
        " {} {} {} {} {} {} {}",
        t.x, t.y, t.z, q.x, q.y, q.z, q.w
    )
    .unwrap();
}

/// Peak resident set of this process (Linux `VmHWM`), MiB.
fn peak_rss_mib() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

struct Args {
    nodes: usize,
    wrong: f64,
    marginal: bool,
    budget_ms: Option<f64>,
    events: Option<std::path::PathBuf>,
}

fn args() -> Args {
    let mut a = Args {
        nodes: 3000,
        wrong: 0.0,
        marginal: false,
        budget_ms: None,
        events: None,
    };
    let mut it = std::env::args().skip(1);
    while let Some(s) = it.next() {
        match s.as_str() {
            "--nodes" => a.nodes = it.next().and_then(|v| v.parse().ok()).expect("--nodes N"),
            "--wrong-loops" => {
                a.wrong = it
                    .next()
                    .and_then(|v| v.parse().ok())
                    .expect("--wrong-loops F")
            }
            "--marginal" => a.marginal = true,
            "--budget-ms" => {
                a.budget_ms = Some(
                    it.next()
                        .and_then(|v| v.parse().ok())
                        .expect("--budget-ms MS"),
                )
            }
            "--events" => a.events = Some(it.next().expect("--events FILE").into()),
            _ => {} // cargo bench's own flags (--bench)
        }
    }
    a
}

fn main() {
    let a = args();
    let info = Matrix6::from_diagonal(&Vector6::new(
        1.0 / (SIGMA_T * SIGMA_T),
        1.0 / (SIGMA_T * SIGMA_T),
        1.0 / (SIGMA_T * SIGMA_T),
        1.0 / (SIGMA_R * SIGMA_R),
        1.0 / (SIGMA_R * SIGMA_R),
        1.0 / (SIGMA_R * SIGMA_R),
    ));
    let info_p = Matrix3::identity() / (SIGMA_P * SIGMA_P);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    let nt = Normal::new(0.0, SIGMA_T).unwrap();
    let nr = Normal::new(0.0, SIGMA_R).unwrap();
    let np = Normal::new(0.0, SIGMA_P).unwrap();
    let noise = |rng: &mut rand_chacha::ChaCha8Rng| {
        let d = Vector6::new(
            nt.sample(rng),
            nt.sample(rng),
            nt.sample(rng),
            nr.sample(rng),
            nr.sample(rng),
            nr.sample(rng),
        );
        minenav::math::se3::exp(&d)
    };
    // χ² of 6 degrees of freedom at 99.9 %: 22.46 (a loop farther than that is an outlier).
    let loop_kernel = if a.wrong > 0.0 {
        Kernel::GemanMcClure(22.46f64.sqrt())
    } else {
        Kernel::None
    };
    let mut params = SolverParams::default();
    params.incremental.newest_marginal = a.marginal;
    params.incremental.time_budget = a
        .budget_ms
        .map(|ms| std::time::Duration::from_secs_f64(ms * 1e-3));
    let mut ev = String::new();
    let mut g = PoseGraph::new();
    g.add_node(truth(0)).unwrap();
    g.fix(NodeId(0)).unwrap();
    ev.push_str("NODE 0");
    push_pose(&mut ev, &truth(0));
    ev.push_str("\nFIX 0\n");
    let (mut plain, mut events) = (Vec::new(), Vec::new());
    let mut wrong_loops = Vec::new();
    // Per node: its odometry and extra factors, each marked wrong or not (the reference run).
    let mut steps: Vec<(Pose, Vec<(Factor, bool)>)> = Vec::new();
    let mut worst_marginal: f64 = 0.0;
    let t_run = Instant::now();
    for k in 1..a.nodes {
        let z = truth(k - 1).inverse() * truth(k) * noise(&mut rng);
        // The guess both solvers get: the previous estimate composed with the odometry.
        let guess = g.pose(NodeId(k - 1)).unwrap() * z;
        let mut lines = format!("NODE {k}");
        push_pose(&mut lines, &guess);
        write!(lines, "\nBETWEEN {} {k}", k - 1).unwrap();
        push_pose(&mut lines, &z);
        writeln!(lines, " {SIGMA_T} {SIGMA_R}").unwrap();
        let mut loop_or_unary = false;
        let mut extra: Vec<(Factor, bool)> = Vec::new();
        if k % LAP == 0 {
            let (i, zl, wrong) = if rng.random::<f64>() < a.wrong {
                // A wrong loop (a false place recognition): the measurement a true loop would
                // have, attached to a random earlier node.
                let i = rng.random_range(0..k - 10);
                let zl = truth(k - LAP).inverse() * truth(k) * noise(&mut rng);
                wrong_loops.push(g.factors().len() + 1);
                (i, zl, true)
            } else {
                (
                    k - LAP,
                    truth(k - LAP).inverse() * truth(k) * noise(&mut rng),
                    false,
                )
            };
            write!(lines, "LOOP {i} {k}").unwrap();
            push_pose(&mut lines, &zl);
            writeln!(lines, " {SIGMA_T} {SIGMA_R}").unwrap();
            let f = Factor::between(NodeId(i), NodeId(k), zl, info).with_kernel(loop_kernel);
            extra.push((f, wrong));
            loop_or_unary = true;
        }
        if k % TARGET_EVERY == 0 {
            let p = truth(k).translation.vector
                + Vector3::new(
                    np.sample(&mut rng),
                    np.sample(&mut rng),
                    np.sample(&mut rng),
                );
            writeln!(lines, "POSITION {k} {} {} {} {SIGMA_P}", p.x, p.y, p.z).unwrap();
            extra.push((
                Factor::position(NodeId(k), Vector3::zeros(), p, info_p),
                false,
            ));
            loop_or_unary = true;
        }
        lines.push_str("UPDATE\n");
        let t0 = Instant::now();
        let n = g.add_node(guess).unwrap();
        g.add_factor(Factor::between(NodeId(k - 1), n, z, info))
            .unwrap();
        for (f, _) in &extra {
            g.add_factor(f.clone()).unwrap();
        }
        if a.wrong > 0.0 {
            steps.push((z, extra));
        }
        let u = g.update(&params);
        std::hint::black_box(g.pose(n));
        let dt = t0.elapsed().as_secs_f64() * 1e3;
        if loop_or_unary {
            &mut events
        } else {
            &mut plain
        }
        .push(dt);
        ev.push_str(&lines);
        if a.marginal && (k % 1000 == 0 || k == a.nodes - 1) {
            if let Update::Incremental(r) = &u {
                let (node, cov) = r.newest_marginal.expect("asked for");
                let batch = g.batch_marginal_covariance(node).expect("a variable");
                worst_marginal = worst_marginal.max((cov - batch).norm() / batch.norm());
            }
        }
    }
    let seconds = t_run.elapsed().as_secs_f64();
    let ape_of = |g: &PoseGraph| {
        ((0..a.nodes)
            .map(|k| {
                (g.pose(NodeId(k)).unwrap().translation.vector - truth(k).translation.vector)
                    .norm_squared()
            })
            .sum::<f64>()
            / a.nodes as f64)
            .sqrt()
    };
    let ape = ape_of(&g);
    let mut out = serde_json::json!({
        "nodes": a.nodes,
        "no_loop_or_unary": stats(&mut plain),
        "loop_or_unary": stats(&mut events),
        "final_error": g.error(),
        "ape_m": ape,
        "seconds": seconds,
        "peak_rss_mib": peak_rss_mib(),
    });
    if a.marginal {
        out["marginal_max_relative_difference"] = worst_marginal.into();
    }
    if a.wrong > 0.0 {
        let w = wrong_loops
            .iter()
            .filter_map(|&f| g.weight(f))
            .fold(0.0, f64::max);
        out["wrong_loops"] = wrong_loops.len().into();
        out["max_wrong_loop_weight"] = w.into();
        let good = g
            .robust_weights()
            .into_iter()
            .filter(|(i, _)| !wrong_loops.contains(i))
            .map(|(_, w)| w)
            .fold(1.0, f64::min);
        out["min_correct_loop_weight"] = good.into();
        // The reference: the same measurements and kernel with the wrong loops left out.
        let mut r = PoseGraph::new();
        r.add_node(truth(0)).unwrap();
        r.fix(NodeId(0)).unwrap();
        for (k, (z, extra)) in steps.iter().enumerate().map(|(i, s)| (i + 1, s)) {
            let n = r.add_node(r.pose(NodeId(k - 1)).unwrap() * z).unwrap();
            r.add_factor(Factor::between(NodeId(k - 1), n, *z, info))
                .unwrap();
            for (f, _) in extra.iter().filter(|(_, wrong)| !wrong) {
                r.add_factor(f.clone()).unwrap();
            }
            r.update(&params);
        }
        let ape_ref = ape_of(&r);
        out["ape_without_wrong_loops_m"] = ape_ref.into();
        out["ape_relative_to_without"] = (ape / ape_ref - 1.0).into();
    }
    if let Some(path) = &a.events {
        for k in 0..a.nodes {
            write!(ev, "TRUTH {k}").unwrap();
            push_pose(&mut ev, &truth(k));
            write!(ev, "\nESTIMATE {k}").unwrap();
            push_pose(&mut ev, &g.pose(NodeId(k)).unwrap());
            ev.push('\n');
        }
        std::fs::write(path, ev).expect("writing the events file");
    }
    println!("{out}");
}
