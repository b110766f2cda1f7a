//! `PoseGraph::update`: incremental smoothing in the class of iSAM2 (Kaess et al. 2012) on the
//! elimination tree of `bayes_tree.rs`. Each update, as the paper's Algorithm 6:
//!
//! 1. New factors whose component has an anchor (a fixed node or a unary factor) enter; their
//!    new variables start at the caller's guess, linearisation point θ, step Δ = 0.
//! 2. Fluid relinearisation (§4.2): every `relinearize_skip` updates, each variable whose step has
//!    grown to `|Δ|∞ ≥ relinearize_threshold` moves θ ← θ ⊕ Δ, Δ ← 0, and its factors are
//!    linearised again. Geman-McClure loops advance their GNC continuation (a new weight).
//! 3. The variables those factors touch, and every ancestor of them, are removed from the tree
//!    (the "top"); the subtrees hanging from it (orphans) keep their conditionals and hand in
//!    their cached factors. Only the top is re-ordered (AMD, the variables of the new factors
//!    last, so the newest pose is the root) and re-eliminated. A full re-ordering only when the
//!    fill has grown `reorder_fill_ratio`-fold since the last one.
//! 4. Partial back-substitution ("wildfire", §4.3): the top is solved, and a subtree only if a
//!    variable of its separator moved more than `wildfire_threshold`.
//!
//! A time budget bounds the optional work: relinearisation and back-substitution beyond it are
//! left for the next update (the report says `deferred`); the new factors always enter.

use super::bayes_tree::{Conditional, HessianFactor, NotPositiveDefiniteAt};
use super::factor::{Factor, Measurement, NodeId, Pose};
use super::linear;
use super::pose_graph::{PoseGraph, Update};
use super::robust::Kernel;
use crate::math::se3;
use nalgebra::{DMatrix, DVector, Matrix6, Vector6};
use std::collections::{HashMap, HashSet};
use std::time::{Duration, Instant};

pub use super::bayes_tree::BayesTree;

/// Passes an update may spend on GNC's continuation: from μ₀ = 2 s / c² down by 1.4 per pass,
/// 100 passes cover μ₀ up to 1.4¹⁰⁰ (a residual 10⁷ σ off).
const MAX_GNC_PASSES: usize = 100;

/// Knobs of the incremental solver; the defaults are GTSAM's `ISAM2Params` where it has one.
#[derive(Clone, Debug)]
pub struct IncrementalParams {
    /// Relinearise a variable when `|Δ|∞` reaches this (rad or m; GTSAM: 0.1).
    pub relinearize_threshold: f64,
    /// Check for relinearisation every this many updates (GTSAM: 10).
    pub relinearize_skip: usize,
    /// Back-substitute into a subtree only when a separator variable has moved more than this
    /// (`|Δ|∞`, rad or m) since the subtree was last solved. GTSAM's `wildfireThreshold` is
    /// 0.001, checked per clique: a clique holds a run of a chain's variables and all of it is
    /// solved when any of them moved. This tree has one variable per node, so the same value
    /// stops the back-substitution sooner and leaves more of the graph at stale steps; 1e-4
    /// (0.1 mm, 0.1 mrad, an order below what a keyframe's pose is known to) keeps the final
    /// error at the batch optimum's (`python3 benches/isam2_vs_gtsam.py` prints both).
    pub wildfire_threshold: f64,
    /// After a GNC continuation the update keeps relinearising down to this `|Δ|∞` (rad or m):
    /// the continuation moves the graph by more than one linearisation can follow. Ours (GTSAM
    /// has no GNC): 0.001, GTSAM's wildfire threshold.
    pub gnc_relinearize_threshold: f64,
    /// Relinearise-and-solve passes per update (GTSAM: 1, one Gauss-Newton step). More passes
    /// stop early once no variable reaches the relinearisation threshold.
    pub iterations: usize,
    /// Work beyond the new factors stops once an update has taken this long (`None`: no bound).
    pub time_budget: Option<Duration>,
    /// Re-order the whole tree when the fill per variable has grown by this factor since the
    /// last full ordering. A choice, not from the literature: a full ordering costs one batch
    /// elimination, so it waits until the fill has doubled.
    pub reorder_fill_ratio: f64,
    /// Compute the marginal covariance of the newest pose after each update (the published
    /// pose's).
    pub newest_marginal: bool,
}

impl Default for IncrementalParams {
    fn default() -> Self {
        Self {
            relinearize_threshold: 0.1,
            relinearize_skip: 10,
            wildfire_threshold: 1e-4,
            gnc_relinearize_threshold: 0.001,
            iterations: 1,
            time_budget: None,
            reorder_fill_ratio: 2.0,
            newest_marginal: false,
        }
    }
}

/// How an update ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum IncrementalStatus {
    Ok,
    /// Eliminating this node met a Hessian block that is not positive definite (a direction no
    /// factor constrains): nothing changed, the new factors wait for the next update.
    NotPositiveDefinite(NodeId),
    /// faer's ordering failed (an index overflow or no memory): nothing changed.
    OrderingFailed,
}

/// What one [`PoseGraph::update`] did.
#[derive(Clone, Debug)]
pub struct IncrementalReport {
    pub status: IncrementalStatus,
    /// Factors that entered the estimate.
    pub factors_added: usize,
    /// Factors waiting for their component to get an anchor.
    pub factors_pending: usize,
    pub relinearized: usize,
    /// Variables removed from the tree and eliminated again.
    pub reeliminated: usize,
    /// Variables whose step was solved again.
    pub backsubstituted: usize,
    pub full_reorder: bool,
    /// The time budget stopped relinearisation or back-substitution: the rest is done next time.
    pub deferred: bool,
    /// New factors the solver could not take (see [`PoseGraph::rejected`]): they are out of the
    /// graph as if removed.
    pub rejected: Vec<usize>,
    /// The newest estimated node and its marginal covariance (`newest_marginal`).
    pub newest_marginal: Option<(NodeId, Matrix6<f64>)>,
}

/// The incremental solver's state inside a [`PoseGraph`].
#[derive(Default)]
pub struct Incremental {
    pub tree: BayesTree,
    theta: Vec<Pose>,
    delta: Vec<Vector6<f64>>,
    /// Per variable: its step when its children were last solved (the value their
    /// back-substitution used). Wildfire compares a new step with this, not with the previous
    /// one, so changes below the threshold add up until they reach it.
    delta_sent: Vec<Vector6<f64>>,
    is_var: Vec<bool>,
    /// Per factor: its Hessian factor at θ (over its variable nodes) once incorporated.
    lin: Vec<Option<HessianFactor>>,
    incorporated: Vec<bool>,
    var_factors: Vec<Vec<u32>>,
    next_factor: usize,
    pending: Vec<u32>,
    /// Nodes to re-eliminate at the next update (a factor of theirs was removed).
    dirty: Vec<u32>,
    /// Nodes whose back-substitution the time budget cut off.
    stale: Vec<u32>,
    /// Geman-McClure factors still in GNC continuation.
    gnc_live: Vec<u32>,
    relin_left: bool,
    removals: bool,
    updates: u64,
    rebuild: bool,
    fill_per_var_at_reorder: f64,
    /// Seconds per re-eliminated variable, a running mean (to budget relinearisation).
    cost_per_var: f64,
}

impl Incremental {
    pub fn is_variable(&self, node: usize) -> bool {
        self.is_var.get(node).copied().unwrap_or(false)
    }

    /// The linearisation point θ of a variable (`None` for any other node).
    pub fn linearization_point(&self, node: usize) -> Option<Pose> {
        self.is_variable(node).then(|| self.theta[node])
    }

    pub fn request_rebuild(&mut self) {
        self.rebuild = true;
    }

    pub fn factor_removed(&mut self, index: usize, factor: &Factor, fixed: &[bool]) {
        self.removals = true;
        if self.incorporated.get(index).copied().unwrap_or(false) {
            self.incorporated[index] = false;
            self.lin[index] = None;
            for n in var_nodes(factor, fixed) {
                self.var_factors[n as usize].retain(|&f| f as usize != index);
                self.dirty.push(n);
            }
        } else {
            self.pending.retain(|&f| f as usize != index);
        }
        self.gnc_live.retain(|&f| f as usize != index);
    }

    /// Room for new nodes and factors; a new node's θ is its pose (a fixed node's for good).
    fn grow(&mut self, poses: &[Pose], n_factors: usize) {
        let n_nodes = poses.len();
        self.tree.resize(n_nodes);
        let old = self.theta.len();
        self.theta.extend_from_slice(&poses[old..]);
        self.delta.resize(n_nodes, Vector6::zeros());
        self.delta_sent.resize(n_nodes, Vector6::zeros());
        self.is_var.resize(n_nodes, false);
        self.var_factors.resize_with(n_nodes, Vec::new);
        self.lin.resize_with(n_factors, || None);
        self.incorporated.resize(n_factors, false);
    }

    /// Forgets the tree: every active factor enters again at the next step, linearised at the
    /// current poses.
    fn reset(&mut self, g: &PoseGraph) {
        self.tree.clear();
        self.theta.copy_from_slice(&g.poses);
        self.delta.iter_mut().for_each(|d| *d = Vector6::zeros());
        self.delta_sent
            .iter_mut()
            .for_each(|d| *d = Vector6::zeros());
        self.is_var.iter_mut().for_each(|v| *v = false);
        self.lin.iter_mut().for_each(|l| *l = None);
        self.incorporated.iter_mut().for_each(|v| *v = false);
        self.var_factors.iter_mut().for_each(Vec::clear);
        self.pending = g.active_factors().map(|(_, i)| i as u32).collect();
        self.next_factor = g.factors.len();
        self.dirty.clear();
        self.stale.clear();
        self.gnc_live.clear();
        self.relin_left = false;
        self.removals = false;
        self.rebuild = false;
        self.fill_per_var_at_reorder = 0.0;
    }
}

/// The non-fixed nodes of a factor.
fn var_nodes<'a>(f: &'a Factor, fixed: &'a [bool]) -> impl Iterator<Item = u32> + 'a {
    let (a, b) = f.nodes();
    std::iter::once(a)
        .chain(b)
        .filter(|n| !fixed[n.0])
        .map(|n| n.0 as u32)
}

/// `½ w JᵀΩJ`-form Hessian factor of `f` at `theta` over its non-fixed nodes (IRLS weight of the
/// kernel at θ); `None` when both ends are fixed.
fn hessian(f: &Factor, kernel: Kernel, theta: &[Pose], fixed: &[bool]) -> Option<HessianFactor> {
    let lin = f.linearize(theta);
    let s = lin.r.dot(&(f.information * lin.r));
    let wo = f.information * kernel.weight(s);
    let (a, b) = f.nodes();
    let mut vars = Vec::with_capacity(2);
    let mut jac = Vec::with_capacity(2);
    for (k, n) in std::iter::once(a).chain(b).enumerate() {
        if !fixed[n.0] {
            vars.push(n.0 as u32);
            jac.push(lin.j[k]);
        }
    }
    if vars.is_empty() {
        return None;
    }
    let m = 6 * vars.len();
    let mut h = DMatrix::zeros(m, m);
    let mut g = DVector::zeros(m);
    for (p, ja) in jac.iter().enumerate() {
        let jt: Matrix6<f64> = ja.transpose() * wo;
        g.rows_mut(6 * p, 6).copy_from(&(jt * lin.r));
        for (q, jb) in jac.iter().enumerate() {
            h.view_mut((6 * p, 6 * q), (6, 6)).copy_from(&(jt * jb));
        }
    }
    Some(HessianFactor {
        vars,
        h: std::sync::Arc::new(h),
        g,
    })
}

fn inf_norm(v: &Vector6<f64>) -> f64 {
    v.iter().fold(0.0, |m, x| m.max(x.abs()))
}

/// One `PoseGraph::update`.
pub fn update(g: &mut PoseGraph, p: &IncrementalParams) -> Update {
    let t0 = Instant::now();
    let n_nodes = g.poses.len();
    g.inc.grow(&g.poses, g.factors.len());
    if g.inc.rebuild {
        let mut inc = std::mem::take(&mut g.inc);
        inc.reset(g);
        g.inc = inc;
    }
    if g.inc.removals {
        // A removal may have cut variables from their anchor: start again from what is anchored.
        g.inc.removals = false;
        let cut = (0..n_nodes).any(|n| g.inc.is_var[n] && !g.components.is_anchored(n));
        if cut {
            let mut inc = std::mem::take(&mut g.inc);
            inc.reset(g);
            g.inc = inc;
        }
    }
    let mut candidates = std::mem::take(&mut g.inc.pending);
    candidates.extend(g.inc.next_factor as u32..g.factors.len() as u32);
    g.inc.next_factor = g.factors.len();
    let mut new = Vec::new();
    for f in candidates {
        let fi = f as usize;
        if g.removed[fi] {
            continue;
        }
        if g.components.is_anchored(g.factors[fi].nodes().0.0) {
            new.push(f);
        } else {
            g.inc.pending.push(f);
        }
    }
    let inc = &g.inc;
    if new.is_empty()
        && inc.dirty.is_empty()
        && inc.stale.is_empty()
        && inc.gnc_live.is_empty()
        && !inc.relin_left
    {
        return Update::Nothing;
    }
    let mut report = IncrementalReport {
        status: IncrementalStatus::Ok,
        factors_added: 0,
        factors_pending: g.inc.pending.len(),
        relinearized: 0,
        reeliminated: 0,
        backsubstituted: 0,
        full_reorder: false,
        deferred: false,
        rejected: Vec::new(),
        newest_marginal: None,
    };
    let mut pass = 0;
    let had_gnc = !g.inc.gnc_live.is_empty() || new_gm(g, &new);
    let mut ran_gnc = false;
    loop {
        let first = pass == 0;
        let factors = if first {
            std::mem::take(&mut new)
        } else {
            Vec::new()
        };
        let threshold = if ran_gnc {
            p.gnc_relinearize_threshold
        } else {
            p.relinearize_threshold
        };
        let more = match step(g, p, t0, factors.clone(), first, threshold, &mut report) {
            Ok(more) => more,
            Err(()) if first && !factors.is_empty() => {
                // The solver cannot take some new factor (e.g. so strong and so far off that its
                // block is numerically indefinite): add them one at a time and reject the ones
                // that fail, so one bad factor does not hold back the rest.
                let failed = report.status;
                g.inc.pending.retain(|f| !factors.contains(f));
                for &f in &factors {
                    if step(g, p, t0, vec![f], true, threshold, &mut report).is_err() {
                        g.inc.pending.retain(|&x| x != f);
                        g.reject_factor(f as usize);
                        report.rejected.push(f as usize);
                    }
                }
                report.status = if report.rejected.is_empty() {
                    failed
                } else {
                    IncrementalStatus::Ok
                };
                false
            }
            Err(()) => break,
        };
        pass += 1;
        // GNC's continuation runs to its end inside the update that brought the loop, and the
        // update then relinearises until no step reaches the threshold (the continuation moves
        // the graph far from where its loops were first linearised).
        let gnc = !g.inc.gnc_live.is_empty();
        ran_gnc |= gnc || had_gnc;
        let limit = if ran_gnc {
            MAX_GNC_PASSES
        } else {
            p.iterations.max(1)
        };
        let again = (more || gnc) && pass < limit;
        if !again || p.time_budget.is_some_and(|b| t0.elapsed() >= b) {
            break;
        }
    }
    g.inc.updates += 1;
    let newest = (0..n_nodes).rev().find(|&n| g.inc.is_var[n]);
    if let Some(n) = newest.filter(|_| p.newest_marginal) {
        report.newest_marginal = g.marginal_covariance(NodeId(n)).map(|m| (NodeId(n), m));
    }
    Update::Incremental(report)
}

/// Whether any of the new factors is a Geman-McClure one (GNC will run).
fn new_gm(g: &PoseGraph, new: &[u32]) -> bool {
    new.iter()
        .any(|&f| matches!(g.factors[f as usize].kernel, Kernel::GemanMcClure(_)))
}

/// One relinearise-eliminate-solve pass; `Ok(true)` when another pass could still move the
/// estimate (a step solved in this pass reaches the relinearisation threshold).
fn step(
    g: &mut PoseGraph,
    p: &IncrementalParams,
    t0: Instant,
    new: Vec<u32>,
    first: bool,
    threshold: f64,
    report: &mut IncrementalReport,
) -> Result<bool, ()> {
    let over_budget = |t: Instant| p.time_budget.is_some_and(|b| t.elapsed() >= b);
    let mut marked: HashSet<u32> = HashSet::new();
    let mut new_vars = Vec::new();
    for &f in &new {
        // A new node reached by a between factor from a placed one starts at the composition
        // `X_from · Z` (the odometry's prediction), any other at the caller's guess.
        let factor = &g.factors[f as usize];
        let placed = |n: NodeId| g.fixed[n.0] || g.inc.is_var[n.0];
        let guess = match factor.measurement {
            Measurement::Between {
                from,
                to,
                t_from_to,
            } if placed(from) && !placed(to) => Some((to, g.poses[from.0] * t_from_to)),
            Measurement::Between {
                from,
                to,
                t_from_to,
            } if placed(to) && !placed(from) => Some((from, g.poses[to.0] * t_from_to.inverse())),
            _ => None,
        };
        if let Some((n, x)) = guess {
            g.poses[n.0] = x;
        }
        for n in var_nodes(&g.factors[f as usize], &g.fixed) {
            let u = n as usize;
            if !g.inc.is_var[u] {
                g.inc.is_var[u] = true;
                g.inc.theta[u] = g.poses[u];
                g.inc.delta[u] = Vector6::zeros();
                g.inc.delta_sent[u] = Vector6::zeros();
                new_vars.push(n);
            }
            marked.insert(n);
        }
    }
    let mut relin_factors: HashSet<u32> = new.iter().copied().collect();
    let mut forced_relin: HashSet<u32> = HashSet::new();
    if first {
        for &n in &g.inc.dirty {
            if g.inc.is_var[n as usize] {
                marked.insert(n);
            }
        }
    }
    // GNC: each pass is one step of the continuation for every loop still in it, its weight
    // taken at the current estimate (its variables relinearised).
    let mut live = std::mem::take(&mut g.inc.gnc_live);
    live.retain(|&f| {
        let m = &mut g.gnc_mu[f as usize];
        *m = (*m / super::pose_graph::GNC_FACTOR).max(1.0);
        relin_factors.insert(f);
        for n in var_nodes(&g.factors[f as usize], &g.fixed) {
            marked.insert(n);
            forced_relin.insert(n);
        }
        *m > 1.0
    });
    g.inc.gnc_live = live;
    // Fluid relinearisation, largest steps first while the budget lasts.
    let mut relin: Vec<(u32, Pose, Vector6<f64>)> = Vec::new();
    let due = !first
        || g.inc.relin_left
        || !forced_relin.is_empty()
        || g.inc
            .updates
            .is_multiple_of(p.relinearize_skip.max(1) as u64);
    if due {
        g.inc.relin_left = false;
        let mut cands: Vec<(f64, u32)> = (0..g.poses.len())
            .filter(|&n| g.inc.is_var[n])
            .map(|n| (inf_norm(&g.inc.delta[n]), n as u32))
            .filter(|&(d, n)| (d >= threshold || forced_relin.contains(&n)) && d > 0.0)
            .collect();
        cands.sort_by(|a, b| b.0.total_cmp(&a.0));
        let mut estimate: HashSet<u32> = HashSet::new();
        for (_, v) in cands {
            if let Some(b) = p.time_budget {
                for q in g.inc.tree.path(v) {
                    estimate.insert(q);
                }
                let cost = estimate.len() as f64 * g.inc.cost_per_var;
                if !relin.is_empty() && t0.elapsed().as_secs_f64() + cost > b.as_secs_f64() {
                    g.inc.relin_left = true;
                    report.deferred = true;
                    break;
                }
            }
            let u = v as usize;
            relin.push((v, g.inc.theta[u], g.inc.delta[u]));
            g.inc.theta[u] *= se3::exp(&g.inc.delta[u]);
            // The step the children last saw, in the new linearisation point's coordinates (to
            // first order).
            let d = g.inc.delta[u];
            g.inc.delta_sent[u] -= d;
            g.inc.delta[u] = Vector6::zeros();
            for &f in &g.inc.var_factors[u] {
                relin_factors.insert(f);
                marked.extend(var_nodes(&g.factors[f as usize], &g.fixed));
            }
        }
    }
    if marked.is_empty() && g.inc.stale.is_empty() {
        return Ok(false);
    }
    // The top: marked variables and their ancestors.
    let n_vars = g.inc.is_var.iter().filter(|&&v| v).count();
    let fill_per_var = g.inc.tree.fill as f64 / n_vars.max(1) as f64;
    let reorder_cost = n_vars as f64 * g.inc.cost_per_var;
    let full = g.inc.fill_per_var_at_reorder > 0.0
        && fill_per_var > p.reorder_fill_ratio * g.inc.fill_per_var_at_reorder
        && p.time_budget.is_none_or(|b| reorder_cost < b.as_secs_f64());
    let mut top: HashSet<u32> = HashSet::new();
    if full {
        top.extend((0..g.poses.len() as u32).filter(|&n| g.inc.is_var[n as usize]));
    } else {
        for &v in &marked {
            let mut at = Some(v);
            while let Some(q) = at {
                if !top.insert(q) {
                    break;
                }
                at = g.inc.tree.parent(q);
            }
        }
    }
    let t_elim = Instant::now();
    let mut included: Vec<u32> = Vec::new();
    {
        let mut seen: HashSet<u32> = HashSet::new();
        for &v in &top {
            for &f in &g.inc.var_factors[v as usize] {
                if seen.insert(f) {
                    included.push(f);
                }
            }
        }
        for &f in &new {
            if seen.insert(f) {
                included.push(f);
            }
        }
        included.retain(|&f| var_nodes(&g.factors[f as usize], &g.fixed).all(|n| top.contains(&n)));
    }
    let mut fresh: HashMap<u32, Option<HessianFactor>> = HashMap::new();
    let mut hessians = Vec::with_capacity(included.len());
    for &f in &included {
        let fi = f as usize;
        let h = if relin_factors.contains(&f) || g.inc.lin[fi].is_none() {
            if first && new.contains(&f) {
                g.gnc_mu[fi] = g.gnc_start(fi);
            }
            let kernel = g.effective_kernel(fi);
            let h = hessian(&g.factors[fi], kernel, &g.inc.theta, &g.fixed);
            fresh.insert(f, h.clone());
            h
        } else {
            g.inc.lin[fi].clone()
        };
        hessians.extend(h);
    }
    let mut orphans = Vec::new();
    for &v in &top {
        for &c in &g.inc.tree.children[v as usize] {
            if !top.contains(&c) {
                let cond = g.inc.tree.cond[c as usize]
                    .as_ref()
                    .expect("a child is a variable");
                hessians.push(HessianFactor {
                    vars: cond.sep.clone(),
                    h: std::sync::Arc::clone(&cond.cached_h),
                    g: cond.cached_g.clone(),
                });
                orphans.push(c);
            }
        }
    }
    let last: HashSet<u32> = new
        .iter()
        .flat_map(|&f| var_nodes(&g.factors[f as usize], &g.fixed))
        .collect();
    let order = match constrained_order(&top, &last, &hessians) {
        Ok(o) => o,
        Err(_) => {
            rollback(g, &new, &new_vars, &relin);
            report.status = IncrementalStatus::OrderingFailed;
            return Err(());
        }
    };
    let conds = match g.inc.tree.eliminate(&order, hessians) {
        Ok(c) => c,
        Err(NotPositiveDefiniteAt(n)) => {
            rollback(g, &new, &new_vars, &relin);
            report.status = IncrementalStatus::NotPositiveDefinite(NodeId(n as usize));
            return Err(());
        }
    };
    commit(g, &top, conds, &orphans);
    if first {
        g.inc.dirty.clear();
    }
    for (f, h) in fresh {
        g.inc.lin[f as usize] = h;
    }
    for &f in &new {
        let fi = f as usize;
        g.inc.incorporated[fi] = true;
        for n in var_nodes(&g.factors[fi], &g.fixed).collect::<Vec<_>>() {
            g.inc.var_factors[n as usize].push(f);
        }
        if g.gnc_mu[fi] > 1.0 {
            g.inc.gnc_live.push(f);
        }
    }
    let per_var = t_elim.elapsed().as_secs_f64() / order.len().max(1) as f64;
    g.inc.cost_per_var = if g.inc.cost_per_var == 0.0 {
        per_var
    } else {
        0.9 * g.inc.cost_per_var + 0.1 * per_var
    };
    if full || g.inc.fill_per_var_at_reorder == 0.0 {
        g.inc.fill_per_var_at_reorder =
            g.inc.tree.fill as f64 / g.inc.is_var.iter().filter(|&&v| v).count().max(1) as f64;
        report.full_reorder |= full;
    }
    report.factors_added += new.len();
    report.relinearized += relin.len();
    report.reeliminated += order.len();
    report.factors_pending = g.inc.pending.len();
    // Back-substitution: the top in reverse elimination order, then wildfire into the subtrees.
    let mut changed: HashSet<u32> = HashSet::new();
    let mut solved = 0;
    for &v in order.iter().rev() {
        solve(g, v, p.wildfire_threshold, &mut changed);
        solved += 1;
    }
    let forced: HashSet<u32> = std::mem::take(&mut g.inc.stale).into_iter().collect();
    let mut stack: Vec<u32> = orphans.clone();
    stack.extend(forced.iter().copied().filter(|v| g.inc.is_var[*v as usize]));
    let mut visited: HashSet<u32> = HashSet::new();
    while let Some(v) = stack.pop() {
        if !visited.insert(v) || top.contains(&v) {
            continue;
        }
        if solved % 64 == 0 && over_budget(t0) {
            g.inc.stale.push(v);
            g.inc.stale.append(&mut stack);
            report.deferred = true;
            break;
        }
        let cond = g.inc.tree.cond[v as usize].as_ref().expect("a variable");
        let needed = forced.contains(&v) || cond.sep.iter().any(|s| changed.contains(s));
        if !needed {
            continue;
        }
        solve(g, v, p.wildfire_threshold, &mut changed);
        solved += 1;
        stack.extend(g.inc.tree.children[v as usize].iter().copied());
    }
    report.backsubstituted += solved;
    // Another pass moves the estimate only if some step still reaches the threshold.
    Ok(changed
        .iter()
        .any(|&v| inf_norm(&g.inc.delta[v as usize]) >= threshold))
}

/// Solves one variable's step and updates its pose; notes it in `changed` (its children are to
/// be solved again) when it has moved more than the wildfire threshold since they last were.
fn solve(g: &mut PoseGraph, v: u32, wildfire: f64, changed: &mut HashSet<u32>) {
    let u = v as usize;
    let d = g.inc.tree.solve_one(v, &g.inc.delta);
    if inf_norm(&(d - g.inc.delta_sent[u])) > wildfire || wildfire == 0.0 {
        changed.insert(v);
        g.inc.delta_sent[u] = d;
    }
    g.inc.delta[u] = d;
    g.poses[u] = g.inc.theta[u] * se3::exp(&d);
}

/// Undoes a failed step's tentative changes: the new factors wait again.
fn rollback(g: &mut PoseGraph, new: &[u32], new_vars: &[u32], relin: &[(u32, Pose, Vector6<f64>)]) {
    for &n in new_vars {
        g.inc.is_var[n as usize] = false;
    }
    for &(v, theta, delta) in relin {
        g.inc.theta[v as usize] = theta;
        g.inc.delta[v as usize] = delta;
        g.inc.delta_sent[v as usize] += delta;
    }
    g.inc.relin_left = g.inc.relin_left || !relin.is_empty();
    g.inc.pending.extend_from_slice(new);
}

/// Installs the re-eliminated top and re-hangs the orphans under their new parents.
fn commit(g: &mut PoseGraph, top: &HashSet<u32>, conds: Vec<(u32, Conditional)>, orphans: &[u32]) {
    let tree = &mut g.inc.tree;
    for &v in top {
        tree.children[v as usize].clear();
        if let Some(c) = tree.cond[v as usize].take() {
            tree.fill -= c.sep.len();
        }
    }
    for (v, c) in conds {
        tree.fill += c.sep.len();
        if let Some(par) = c.parent {
            tree.children[par as usize].push(v);
        }
        tree.cond[v as usize] = Some(c);
    }
    for &o in orphans {
        let sep = tree.cond[o as usize]
            .as_ref()
            .expect("an orphan is a variable")
            .sep
            .clone();
        let parent = sep.iter().copied().min_by_key(|&s| {
            tree.cond[s as usize]
                .as_ref()
                .expect("separator eliminated")
                .order
        });
        tree.cond[o as usize].as_mut().expect("checked").parent = parent;
        if let Some(par) = parent {
            tree.children[par as usize].push(o);
        }
    }
}

/// An elimination order of the top: AMD over the coupling graph of the variables that no new
/// factor touches, then those (ascending node index, so the newest pose is eliminated last and
/// is the root): GTSAM's constrained ordering for iSAM2.
fn constrained_order(
    top: &HashSet<u32>,
    last: &HashSet<u32>,
    factors: &[HessianFactor],
) -> Result<Vec<u32>, linear::SymbolicError> {
    let mut rest: Vec<u32> = top.iter().copied().filter(|v| !last.contains(v)).collect();
    rest.sort_unstable();
    let mut tail: Vec<u32> = top.iter().copied().filter(|v| last.contains(v)).collect();
    tail.sort_unstable();
    if rest.len() > 2 {
        let local: HashMap<u32, usize> = rest.iter().enumerate().map(|(i, &v)| (v, i)).collect();
        let mut pairs = Vec::new();
        for f in factors {
            let vs: Vec<usize> = f
                .vars
                .iter()
                .filter_map(|v| local.get(v).copied())
                .collect();
            for a in 0..vs.len() {
                for b in a + 1..vs.len() {
                    pairs.push((vs[a], vs[b]));
                }
            }
        }
        let perm = linear::amd_order(rest.len(), pairs)?;
        rest = perm.into_iter().map(|i| rest[i as usize]).collect();
    }
    rest.extend(tail);
    Ok(rest)
}
