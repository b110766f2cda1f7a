//! `minenav graph solve IN.g2o [-o OUT.g2o] [--init odometry|chordal] [--method lm|gn]
//! [--incremental] [--repair-information nearest|isotropic] [--json]`: optimise a g2o pose graph
//! and print the initial and final error (GTSAM's 0.5 Σ rᵀΩr, first pose fixed), the iterations
//! and the wall time of the whole command, file reading included. `--incremental` feeds the
//! file to the incremental solver the way the backend does: one vertex at a time with its edges
//! to earlier vertices, an update after each, the newest pose read after each update.

use crate::g2o;
use crate::graph::{
    Factor, Method, NodeId, PoseGraph, SolverParams, Update, chordal_initialization,
};
use anyhow::Result;
use std::path::PathBuf;
use std::time::Instant;

/// Arguments of `minenav graph`.
#[derive(clap::Args, Debug)]
pub struct GraphArgs {
    #[command(subcommand)]
    pub command: GraphCommand,
}

#[derive(clap::Subcommand, Debug)]
pub enum GraphCommand {
    /// Optimise a g2o pose graph (VERTEX_SE3:QUAT, EDGE_SE3:QUAT, FIX).
    Solve(SolveArgs),
}

#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum Init {
    /// The poses the file carries (its odometry chain; what GTSAM starts from).
    Odometry,
    /// Chordal relaxation: rotations by linear least squares projected to SO(3), then positions.
    Chordal,
}

#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum MethodArg {
    /// Levenberg-Marquardt (GTSAM's schedule).
    Lm,
    /// Gauss-Newton.
    Gn,
}

#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum RepairArg {
    /// The nearest positive-definite matrix (eigenvalues floored at 1e-6 of the largest).
    Nearest,
    /// Isotropic translation and rotation weights, 3 / tr(block⁻¹), as SE-Sync reads g2o.
    Isotropic,
}

/// Arguments of `minenav graph solve`.
#[derive(clap::Args, Debug)]
pub struct SolveArgs {
    /// The g2o file.
    pub input: PathBuf,
    /// Write the optimised graph here (g2o).
    #[arg(short, long)]
    pub output: Option<PathBuf>,
    /// Initial estimate.
    #[arg(long, value_enum, default_value = "odometry")]
    pub init: Init,
    /// Nonlinear least-squares method.
    #[arg(long, value_enum, default_value = "lm")]
    pub method: MethodArg,
    /// Maximum iterations.
    #[arg(long, default_value_t = 100)]
    pub max_iterations: usize,
    /// Incremental: vertices one at a time (their edges to earlier vertices), an update after
    /// each; prints the time per update and the final error. `--init` and `--method` do not apply.
    #[arg(long)]
    pub incremental: bool,
    /// Replace an information matrix that is not positive definite instead of refusing the file.
    #[arg(long, value_enum)]
    pub repair_information: Option<RepairArg>,
    /// Print one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
}

/// Runs `minenav graph ...`.
pub fn run(args: &GraphArgs) -> Result<()> {
    match &args.command {
        GraphCommand::Solve(a) => solve(a),
    }
}

fn solve(args: &SolveArgs) -> Result<()> {
    let start = Instant::now();
    let repair = match args.repair_information {
        None => g2o::Repair::Refuse,
        Some(RepairArg::Nearest) => g2o::Repair::Nearest,
        Some(RepairArg::Isotropic) => g2o::Repair::Isotropic,
    };
    let mut file = g2o::read_with(&args.input, repair)?;
    if args.incremental {
        return solve_incremental(args, &mut file, start);
    }
    let file_error = file.graph.error();
    if args.init == Init::Chordal {
        let g = &file.graph;
        let fixed: Vec<bool> = (0..g.len())
            .map(|n| g.is_fixed(crate::graph::NodeId(n)))
            .collect();
        let poses = chordal_initialization(g.poses(), &fixed, g.factors()).map_err(|e| {
            anyhow::anyhow!("{}: chordal initialisation: {e}", args.input.display())
        })?;
        file.graph.set_poses(&poses);
    }
    let params = SolverParams {
        method: match args.method {
            MethodArg::Lm => Method::LevenbergMarquardt,
            MethodArg::Gn => Method::GaussNewton,
        },
        max_iterations: args.max_iterations,
        ..SolverParams::default()
    };
    let report = file.graph.optimize(&params);
    if let Some(out) = &args.output {
        g2o::write(&file, out)?;
    }
    let seconds = start.elapsed().as_secs_f64();
    let summary = serde_json::json!({
        "file": args.input.display().to_string(),
        "nodes": file.graph.len(),
        "edges": file.edges.len(),
        "init": format!("{:?}", args.init).to_lowercase(),
        "method": format!("{:?}", args.method).to_lowercase(),
        "file_error": file_error,
        "initial_error": report.initial_error,
        "final_error": report.final_error,
        "iterations": report.iterations,
        "termination": report.termination,
        "seconds": seconds,
    });
    if args.json {
        println!("{summary}");
    } else {
        println!(
            "{}: {} nodes, {} edges, init {:?}",
            args.input.display(),
            file.graph.len(),
            file.edges.len(),
            args.init
        );
        println!("initial error  {:.6}", report.initial_error);
        println!("final error    {:.6}", report.final_error);
        println!(
            "iterations     {} ({:?})",
            report.iterations, report.termination
        );
        println!("seconds        {seconds:.4}");
    }
    Ok(())
}

/// The `--incremental` run (module comment).
fn solve_incremental(args: &SolveArgs, file: &mut g2o::G2oGraph, start: Instant) -> Result<()> {
    let n = file.graph.len();
    // The edges of each vertex to earlier ones, its odometry edge (from the previous vertex)
    // first so that the update places it by composition with that one.
    let mut arriving: Vec<Vec<usize>> = vec![Vec::new(); n];
    for (k, e) in file.edges.iter().enumerate() {
        arriving[e.from.0.max(e.to.0)].push(k);
    }
    for (v, list) in arriving.iter_mut().enumerate() {
        list.sort_by_key(|&k| {
            let e = &file.edges[k];
            !(v > 0 && e.from.0.min(e.to.0) == v - 1)
        });
    }
    let params = SolverParams::default();
    let mut g = PoseGraph::new();
    let mut times = Vec::with_capacity(n);
    let mut problems = 0usize;
    for (v, edges) in arriving.iter().enumerate() {
        let t0 = Instant::now();
        let node = g
            .add_node(file.graph.pose(NodeId(v)).expect("one pose per vertex"))
            .map_err(|r| {
                anyhow::anyhow!(
                    "{}: vertex {}: {r}",
                    args.input.display(),
                    file.vertex_ids[v]
                )
            })?;
        if file.graph.is_fixed(node) {
            g.fix(node).expect("just added");
        }
        for &k in edges {
            let e = &file.edges[k];
            g.add_factor(Factor::between(e.from, e.to, e.t_from_to, e.information))
                .map_err(|r| anyhow::anyhow!("{}: edge {k}: {r}", args.input.display()))?;
        }
        let u = g.update(&params);
        std::hint::black_box(g.pose(node));
        times.push(t0.elapsed().as_secs_f64() * 1e3);
        if matches!(u, Update::Incremental(r) if r.status != crate::graph::IncrementalStatus::Ok) {
            problems += 1;
        }
    }
    let final_error = g.error();
    file.graph.set_poses(g.poses());
    if let Some(out) = &args.output {
        g2o::write(file, out)?;
    }
    let seconds = start.elapsed().as_secs_f64();
    let mut sorted = times.clone();
    sorted.sort_by(f64::total_cmp);
    let pct = |p: f64| sorted[((sorted.len() - 1) as f64 * p).round() as usize];
    let summary = serde_json::json!({
        "file": args.input.display().to_string(),
        "nodes": n,
        "edges": file.edges.len(),
        "updates": times.len(),
        "failed_updates": problems,
        "median_update_ms": pct(0.5),
        "p99_update_ms": pct(0.99),
        "max_update_ms": pct(1.0),
        "final_error": final_error,
        "seconds": seconds,
    });
    if args.json {
        println!("{summary}");
    } else {
        println!(
            "{}: {n} nodes, {} edges, incremental",
            args.input.display(),
            file.edges.len()
        );
        println!(
            "update ms      median {:.4}  p99 {:.4}  max {:.4}",
            pct(0.5),
            pct(0.99),
            pct(1.0)
        );
        println!("final error    {final_error:.6}");
        if problems > 0 {
            println!("failed updates {problems}");
        }
        println!("seconds        {seconds:.4}");
    }
    Ok(())
}
