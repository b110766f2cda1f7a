//! Levenberg-Marquardt and Gauss-Newton over the nodes of a pose graph.
//!
//! The schedule and the stopping rules are GTSAM's (`LevenbergMarquardtOptimizer` with its default
//! parameters), so iteration counts and final errors compare: damping `H + λI`, λ divided by 10
//! after a step whose model fidelity (actual / predicted decrease) exceeds 1e-3, multiplied by 10
//! otherwise, up to 1e5; stop when the error falls by less than 1e-5 relative or 1e-5 absolute, or
//! after 100 iterations.

use super::factor::{Factor, Pose};
use super::linear::{BlockSystem, SymbolicError};
use crate::math::se3;
use nalgebra::{Matrix6, Vector6};

/// The nonlinear least-squares method.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Method {
    LevenbergMarquardt,
    GaussNewton,
}

/// Solver parameters; the defaults are GTSAM's.
#[derive(Clone, Debug)]
pub struct SolverParams {
    pub method: Method,
    pub max_iterations: usize,
    pub relative_error_tol: f64,
    pub absolute_error_tol: f64,
    pub lambda_initial: f64,
    pub lambda_factor: f64,
    pub lambda_upper_bound: f64,
    pub lambda_lower_bound: f64,
    pub min_model_fidelity: f64,
    /// The incremental solver's knobs (`PoseGraph::update`).
    pub incremental: super::incremental::IncrementalParams,
}

impl Default for SolverParams {
    fn default() -> Self {
        Self {
            method: Method::LevenbergMarquardt,
            max_iterations: 100,
            relative_error_tol: 1e-5,
            absolute_error_tol: 1e-5,
            lambda_initial: 1e-5,
            lambda_factor: 10.0,
            lambda_upper_bound: 1e5,
            lambda_lower_bound: 0.0,
            min_model_fidelity: 1e-3,
            incremental: Default::default(),
        }
    }
}

/// Why the solver stopped.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Termination {
    /// The error decrease fell below the tolerances.
    Converged,
    /// `max_iterations` reached.
    MaxIterations,
    /// Levenberg-Marquardt: λ reached its upper bound without an acceptable step.
    LambdaUpperBound,
    /// Gauss-Newton: `H` was not positive definite (an unconstrained direction).
    NotPositiveDefinite,
    /// Gauss-Newton: the step raised the error (or made it non-finite); the estimate is the one
    /// before that step.
    StepRejected,
    /// Some variable is in a component of the factor graph with no fixed node and no unary
    /// factor (its gauge is free); nothing was changed.
    NotConnected,
    /// faer could not order or analyse the sparsity pattern; nothing was changed.
    SymbolicFailed,
    /// Nothing to optimise (every node fixed or unconstrained).
    NoVariables,
}

/// What one optimisation did.
#[derive(Clone, Copy, Debug, serde::Serialize)]
pub struct SolveReport {
    pub initial_error: f64,
    pub final_error: f64,
    pub iterations: usize,
    pub termination: Termination,
}

/// `Σ ½ ρ(rᵀΩr)` over the factors.
pub fn total_error(poses: &[Pose], factors: &[Factor]) -> f64 {
    factors.iter().map(|f| f.error(poses)).sum()
}

/// The unknowns of one optimisation: which node is which 6-block of δ.
pub struct Variables {
    /// `var_of[node]` is the block of the node, `None` when it is fixed or unconstrained.
    pub var_of: Vec<Option<u32>>,
    pub nodes: Vec<usize>,
}

impl Variables {
    /// Every node that is not fixed and appears in a factor.
    pub fn new(n_nodes: usize, fixed: &[bool], factors: &[Factor]) -> Self {
        let mut used = vec![false; n_nodes];
        for f in factors {
            let (a, b) = f.nodes();
            used[a.0] = true;
            if let Some(b) = b {
                used[b.0] = true;
            }
        }
        let mut var_of = vec![None; n_nodes];
        let mut nodes = Vec::new();
        for n in 0..n_nodes {
            if used[n] && !fixed[n] {
                var_of[n] = Some(nodes.len() as u32);
                nodes.push(n);
            }
        }
        Self { var_of, nodes }
    }

    /// The pattern of `H`: a block per variable, a coupling per between factor of two variables.
    pub fn system(&self, factors: &[Factor]) -> Result<BlockSystem, SymbolicError> {
        let pairs = factors.iter().filter_map(|f| match f.nodes() {
            (a, Some(b)) => Some((self.var_of[a.0]?, self.var_of[b.0]?)),
            _ => None,
        });
        BlockSystem::new(
            6,
            self.nodes.len(),
            pairs.map(|(a, b)| (a as usize, b as usize)),
        )
    }
}

/// Builds `H = Σ w JᵀΩJ` and `g = Σ w JᵀΩr` at `poses`; returns the linearised error at δ = 0.
pub(super) fn linearize(
    poses: &[Pose],
    factors: &[Factor],
    vars: &Variables,
    sys: &mut BlockSystem,
    g: &mut [f64],
) -> f64 {
    sys.clear();
    g.fill(0.0);
    let mut error0 = 0.0;
    for f in factors {
        let lin = f.linearize(poses);
        let (a, b) = f.nodes();
        let s = lin.r.dot(&(f.information * lin.r));
        let w = f.kernel.weight(s);
        error0 += 0.5 * w * s;
        let wo = f.information * w;
        let va = vars.var_of[a.0];
        let vb = b.and_then(|b| vars.var_of[b.0]);
        let jt_a: Matrix6<f64> = lin.j[0].transpose() * wo;
        if let Some(va) = va {
            accumulate_gradient(g, va, &(jt_a * lin.r));
            sys.add_block(va as usize, va as usize, &(jt_a * lin.j[0]));
        }
        if let Some(vb) = vb {
            let jt_b: Matrix6<f64> = lin.j[1].transpose() * wo;
            accumulate_gradient(g, vb, &(jt_b * lin.r));
            sys.add_block(vb as usize, vb as usize, &(jt_b * lin.j[1]));
            if let Some(va) = va {
                sys.add_block(va as usize, vb as usize, &(jt_a * lin.j[1]));
            }
        }
    }
    error0
}

fn accumulate_gradient(g: &mut [f64], var: u32, v: &Vector6<f64>) {
    let s = var as usize * 6;
    for k in 0..6 {
        g[s + k] += v[k];
    }
}

/// `out[n] = poses[n] · Exp(δ_n)` for every variable.
fn retract(poses: &[Pose], vars: &Variables, delta: &[f64], out: &mut [Pose]) {
    out.copy_from_slice(poses);
    for (v, &n) in vars.nodes.iter().enumerate() {
        let d = Vector6::from_column_slice(&delta[v * 6..v * 6 + 6]);
        out[n] = poses[n] * se3::exp(&d);
    }
}

/// GTSAM's `checkConvergence`.
fn converged(params: &SolverParams, before: f64, after: f64) -> bool {
    let decrease = before - after;
    decrease <= params.absolute_error_tol || decrease / before <= params.relative_error_tol
}

/// Optimises `poses` in place. `sys` must be `vars.system(factors)` (it may be reused across
/// calls while the structure is unchanged: only the numeric factorisation is redone).
pub fn optimize(
    poses: &mut [Pose],
    factors: &[Factor],
    vars: &Variables,
    sys: &mut BlockSystem,
    params: &SolverParams,
) -> SolveReport {
    let initial_error = total_error(poses, factors);
    let mut report = SolveReport {
        initial_error,
        final_error: initial_error,
        iterations: 0,
        termination: Termination::NoVariables,
    };
    let n = vars.nodes.len() * 6;
    if n == 0 {
        return report;
    }
    let mut error = initial_error;
    let mut lambda = params.lambda_initial;
    let mut g = vec![0.0; n];
    let mut delta = vec![0.0; n];
    let mut trial = poses.to_vec();
    let mut undamped = Vec::new();
    loop {
        let error0 = linearize(poses, factors, vars, sys, &mut g);
        let before = error;
        let mut stop = None;
        match params.method {
            Method::GaussNewton => {
                if sys.factorize().is_err() {
                    report.termination = Termination::NotPositiveDefinite;
                    break;
                }
                solve_step(sys, &g, &mut delta);
                retract(poses, vars, &delta, &mut trial);
                let e = total_error(&trial, factors);
                // GTSAM's Gauss-Newton iterates count every step, taken or not.
                report.iterations += 1;
                if e.is_finite() && e <= error {
                    poses.copy_from_slice(&trial);
                    error = e;
                } else {
                    stop = Some(Termination::StepRejected);
                }
            }
            Method::LevenbergMarquardt => {
                sys.save_values(&mut undamped);
                loop {
                    sys.restore_values(&undamped);
                    sys.add_to_diagonal(lambda);
                    let mut accepted = false;
                    let mut no_change = false;
                    if sys.factorize().is_ok() {
                        solve_step(sys, &g, &mut delta);
                        // δ solves (H + λI) δ = −g, so the model's decrease −(gᵀδ + ½ δᵀHδ)
                        // is ½ (−gᵀδ + λ|δ|²) with no product by H.
                        let gd: f64 = g.iter().zip(&delta).map(|(a, b)| a * b).sum();
                        let dd: f64 = delta.iter().map(|d| d * d).sum();
                        let model_decrease = 0.5 * (-gd + lambda * dd);
                        if model_decrease >= 0.0 {
                            retract(poses, vars, &delta, &mut trial);
                            let e = total_error(&trial, factors);
                            if e.is_finite() {
                                let decrease = error - e;
                                // With no predicted decrease the fidelity is meaningless: the step
                                // is taken only if the error does not rise.
                                accepted = if model_decrease > f64::EPSILON * error0 {
                                    decrease / model_decrease > params.min_model_fidelity
                                } else {
                                    decrease >= 0.0
                                };
                                no_change = decrease.abs() < params.relative_error_tol * error;
                                if accepted {
                                    poses.copy_from_slice(&trial);
                                    error = e;
                                }
                            }
                        }
                    }
                    if accepted {
                        lambda = (lambda / params.lambda_factor).max(params.lambda_lower_bound);
                        // GTSAM's LM counts an iteration per step taken (`decreaseLambda`), not
                        // per linearisation: a last search that finds no step adds none.
                        report.iterations += 1;
                        break;
                    }
                    if no_change {
                        break;
                    }
                    lambda *= params.lambda_factor;
                    if lambda >= params.lambda_upper_bound {
                        stop = Some(Termination::LambdaUpperBound);
                        break;
                    }
                }
            }
        }
        if let Some(t) = stop {
            report.termination = t;
            break;
        }
        if converged(params, before, error) {
            report.termination = Termination::Converged;
            break;
        }
        if report.iterations >= params.max_iterations {
            report.termination = Termination::MaxIterations;
            break;
        }
    }
    report.final_error = error;
    report
}

fn solve_step(sys: &mut BlockSystem, g: &[f64], delta: &mut [f64]) {
    for (d, gi) in delta.iter_mut().zip(g) {
        *d = -gi;
    }
    sys.solve_in_place(delta);
}
