//! The pose graph the backend owns: nodes and factors added one at a time, refused when bad,
//! optimised in batch (`optimize`, Levenberg-Marquardt to convergence) or incrementally
//! (`update`, iSAM2-class: see `incremental.rs`). Factors can be removed (a loop found false
//! later); loops under a Geman-McClure kernel run under graduated non-convexity.

use super::connectivity::Components;
use super::factor::{Factor, NodeId, Pose, Refusal, is_finite_pose, is_unit_quaternion};
use super::incremental::Incremental;
use super::linear::BlockSystem;
use super::robust::Kernel;
use super::solver::{self, SolveReport, SolverParams, Termination, Variables};
use nalgebra::Matrix6;
use std::borrow::Cow;

use super::incremental::IncrementalReport;

/// Counts of refused nodes and factors, by reason.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct RefusalCounts {
    pub non_finite: u64,
    pub not_unit_quaternion: u64,
    pub not_positive_definite: u64,
    pub missing_node: u64,
    pub self_edge: u64,
    pub bad_kernel: u64,
}

impl RefusalCounts {
    fn count(&mut self, r: Refusal) {
        let c = match r {
            Refusal::NonFinite => &mut self.non_finite,
            Refusal::NotUnitQuaternion => &mut self.not_unit_quaternion,
            Refusal::NotPositiveDefinite => &mut self.not_positive_definite,
            Refusal::MissingNode => &mut self.missing_node,
            Refusal::SelfEdge => &mut self.self_edge,
            Refusal::BadKernel => &mut self.bad_kernel,
        };
        *c += 1;
    }

    /// All refusals.
    pub fn total(&self) -> u64 {
        self.non_finite
            + self.not_unit_quaternion
            + self.not_positive_definite
            + self.missing_node
            + self.self_edge
            + self.bad_kernel
    }
}

/// What [`PoseGraph::update`] did.
// One per update, returned and read, never stored in bulk: the size difference does not matter.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Debug)]
pub enum Update {
    /// No new factor, no removal and no work left over since the last update.
    Nothing,
    /// An incremental step (see [`IncrementalReport`]).
    Incremental(IncrementalReport),
}

struct Cached {
    /// (nodes, factors, fix generation, removal generation) when the pattern was built.
    key: (usize, usize, u64, u64),
    vars: Variables,
    system: BlockSystem,
}

/// GNC's continuation factor per step (Yang et al. 2020, §V: μ ← μ / 1.4 for Geman-McClure).
pub const GNC_FACTOR: f64 = 1.4;

/// SE(3) pose graph of nodes `T_G_I`.
#[derive(Default)]
pub struct PoseGraph {
    pub(super) poses: Vec<Pose>,
    pub(super) fixed: Vec<bool>,
    pub(super) factors: Vec<Factor>,
    pub(super) removed: Vec<bool>,
    /// GNC's μ per factor (1 for every factor but a Geman-McClure one still in continuation).
    pub(super) gnc_mu: Vec<f64>,
    pub(super) components: Components,
    refused: RefusalCounts,
    rejected: u64,
    fix_generation: u64,
    removal_generation: u64,
    cache: Option<Cached>,
    pub(super) inc: Incremental,
}

impl PoseGraph {
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds a node at its initial guess `T_G_I`; refuses (and counts) a non-finite pose or a
    /// rotation that is not a unit quaternion.
    pub fn add_node(&mut self, t_g_i: Pose) -> Result<NodeId, Refusal> {
        let check = if !is_finite_pose(&t_g_i) {
            Err(Refusal::NonFinite)
        } else if !is_unit_quaternion(&t_g_i) {
            Err(Refusal::NotUnitQuaternion)
        } else {
            Ok(())
        };
        if let Err(r) = check {
            self.refused.count(r);
            return Err(r);
        }
        self.poses.push(t_g_i);
        self.fixed.push(false);
        self.components.resize(self.poses.len());
        Ok(NodeId(self.poses.len() - 1))
    }

    /// Holds a node where it is (the gauge: e.g. the first pose). Fixing a node the incremental
    /// solver already estimates makes its next update a full re-elimination.
    pub fn fix(&mut self, node: NodeId) -> Result<(), Refusal> {
        let f = self.fixed.get_mut(node.0).ok_or(Refusal::MissingNode)?;
        if !*f {
            *f = true;
            self.fix_generation += 1;
            self.components.anchor(node.0);
            if self.inc.is_variable(node.0) {
                self.inc.request_rebuild();
            }
        }
        Ok(())
    }

    /// Adds a factor; a bad one (non-finite, not PD, unknown node, self-edge, bad kernel) is
    /// refused and counted, and the graph is unchanged. Returns the factor's index.
    pub fn add_factor(&mut self, factor: Factor) -> Result<usize, Refusal> {
        let check = factor.validate().and_then(|()| {
            let (a, b) = factor.nodes();
            let n = self.poses.len();
            if a.0 >= n || b.is_some_and(|b| b.0 >= n) {
                Err(Refusal::MissingNode)
            } else {
                Ok(())
            }
        });
        if let Err(r) = check {
            self.refused.count(r);
            return Err(r);
        }
        self.components.add_factor(&factor, true);
        self.gnc_mu.push(1.0);
        self.factors.push(factor);
        self.removed.push(false);
        Ok(self.factors.len() - 1)
    }

    /// Takes a factor out of the graph (a loop found false later). Its index stays taken; it no
    /// longer counts in [`PoseGraph::error`], `optimize` or `update`. Returns false when there
    /// is no such factor or it was removed already.
    pub fn remove_factor(&mut self, index: usize) -> bool {
        if self.removed.get(index).is_none_or(|&r| r) {
            return false;
        }
        self.removed[index] = true;
        self.removal_generation += 1;
        // Removal may split a component from its anchor: rebuild the search.
        let mut components = Components::of(self.poses.len(), &self.fixed, &[], true);
        for (f, _) in self.active_factors() {
            components.add_factor(f, true);
        }
        self.components = components;
        self.inc
            .factor_removed(index, &self.factors[index], &self.fixed);
        true
    }

    /// Takes out a factor the incremental solver could not eliminate, and counts it.
    pub(super) fn reject_factor(&mut self, index: usize) {
        self.removed[index] = true;
        self.removal_generation += 1;
        self.rejected += 1;
    }

    /// Factors the incremental solver took out because their elimination failed.
    pub fn rejected(&self) -> u64 {
        self.rejected
    }

    pub fn is_removed(&self, index: usize) -> bool {
        self.removed.get(index).copied().unwrap_or(false)
    }

    pub fn len(&self) -> usize {
        self.poses.len()
    }

    pub fn is_empty(&self) -> bool {
        self.poses.is_empty()
    }

    /// Every factor added, removed ones included (see [`PoseGraph::is_removed`]), by index.
    pub fn factors(&self) -> &[Factor] {
        &self.factors
    }

    /// The factors still in the graph, with their indices.
    pub fn active_factors(&self) -> impl Iterator<Item = (&Factor, usize)> {
        self.factors
            .iter()
            .enumerate()
            .filter(|(i, _)| !self.removed[*i])
            .map(|(i, f)| (f, i))
    }

    pub fn poses(&self) -> &[Pose] {
        &self.poses
    }

    pub fn is_fixed(&self, node: NodeId) -> bool {
        self.fixed.get(node.0).copied().unwrap_or(false)
    }

    /// The current estimate of a node.
    pub fn pose(&self, node: NodeId) -> Option<Pose> {
        self.poses.get(node.0).copied()
    }

    /// Replaces every pose (an initialisation); `poses.len()` must equal the node count. The
    /// next incremental update re-linearises and re-eliminates everything from them.
    pub fn set_poses(&mut self, poses: &[Pose]) {
        assert_eq!(poses.len(), self.poses.len(), "one pose per node");
        self.poses.copy_from_slice(poses);
        self.inc.request_rebuild();
    }

    pub fn refusals(&self) -> RefusalCounts {
        self.refused
    }

    /// The kernel a factor is solved under now (GNC's continuation applied).
    pub(super) fn effective_kernel(&self, index: usize) -> Kernel {
        self.factors[index].kernel.scaled(self.gnc_mu[index])
    }

    /// The factors as the solver sees them: active ones, GNC's scale applied.
    fn solver_factors(&self) -> Cow<'_, [Factor]> {
        let plain = !self.removed.iter().any(|&r| r) && self.gnc_mu.iter().all(|&m| m == 1.0);
        if plain {
            return Cow::Borrowed(&self.factors);
        }
        Cow::Owned(
            self.active_factors()
                .map(|(f, i)| f.clone().with_kernel(self.effective_kernel(i)))
                .collect(),
        )
    }

    /// `Σ ½ ρ(rᵀΩr)` over the active factors at the current estimate, each under its own kernel
    /// (GNC's final one, not its continuation).
    pub fn error(&self) -> f64 {
        self.active_factors()
            .map(|(f, _)| f.error(&self.poses))
            .sum()
    }

    /// The robust weight `ρ'(rᵀΩr)` of a factor at the current estimate (1 for plain least
    /// squares; a loop under Geman-McClure near 0 has been switched off). `None` for no such or a
    /// removed factor.
    pub fn weight(&self, index: usize) -> Option<f64> {
        if self.removed.get(index).is_none_or(|&r| r) {
            return None;
        }
        let f = &self.factors[index];
        let r = f.residual(&self.poses);
        Some(
            self.effective_kernel(index)
                .weight(r.dot(&(f.information * r))),
        )
    }

    /// `(index, weight)` of every active factor that has a robust kernel.
    pub fn robust_weights(&self) -> Vec<(usize, f64)> {
        self.active_factors()
            .filter(|(f, _)| f.kernel != Kernel::None)
            .filter_map(|(_, i)| Some((i, self.weight(i)?)))
            .collect()
    }

    /// Batch optimisation of every node from the current estimate. Geman-McClure factors run
    /// under GNC: LM at each μ of the continuation, from μ₀ = 2 max(s) / c² (Yang et al.) down
    /// to 1, μ divided by 1.4 each time; `iterations` sums the LM iterations of all of them.
    pub fn optimize(&mut self, params: &SolverParams) -> SolveReport {
        let initial_error = self.error();
        let mut report = SolveReport {
            initial_error,
            final_error: initial_error,
            iterations: 0,
            termination: Termination::NoVariables,
        };
        let active: Vec<Factor> = self.active_factors().map(|(f, _)| f.clone()).collect();
        let mut comps = Components::of(self.poses.len(), &self.fixed, &active, true);
        let vars = Variables::new(self.poses.len(), &self.fixed, &active);
        if vars.nodes.iter().any(|&n| !comps.is_anchored(n)) {
            report.termination = Termination::NotConnected;
            return report;
        }
        // Yang et al.'s μ₀ = 2 max(s) / c², one μ for every Geman-McClure factor.
        let mu0 = (0..self.factors.len())
            .map(|i| self.gnc_start(i))
            .fold(1.0, f64::max);
        for i in 0..self.factors.len() {
            let gm = matches!(self.factors[i].kernel, Kernel::GemanMcClure(_));
            self.gnc_mu[i] = if gm { mu0 } else { 1.0 };
        }
        loop {
            let r = self.optimize_once(params);
            report.iterations += r.iterations;
            report.termination = r.termination;
            let mut more = false;
            for m in self.gnc_mu.iter_mut() {
                if *m > 1.0 {
                    *m = (*m / GNC_FACTOR).max(1.0);
                    more = true;
                }
            }
            let failed = matches!(
                r.termination,
                Termination::NotPositiveDefinite
                    | Termination::SymbolicFailed
                    | Termination::NotConnected
                    | Termination::NoVariables
            );
            if !more || failed {
                break;
            }
        }
        report.final_error = self.error();
        self.inc.request_rebuild();
        report
    }

    /// GNC's μ₀ for a Geman-McClure factor at the current estimate (1 for any other).
    pub(super) fn gnc_start(&self, index: usize) -> f64 {
        let f = &self.factors[index];
        match f.kernel {
            Kernel::GemanMcClure(c) if !self.removed[index] => {
                let r = f.residual(&self.poses);
                (2.0 * r.dot(&(f.information * r)) / (c * c)).max(1.0)
            }
            _ => 1.0,
        }
    }

    fn optimize_once(&mut self, params: &SolverParams) -> SolveReport {
        let key = (
            self.poses.len(),
            self.factors.len(),
            self.fix_generation,
            self.removal_generation,
        );
        let factors = self.solver_factors().into_owned();
        if self.cache.as_ref().is_none_or(|c| c.key != key) {
            let vars = Variables::new(self.poses.len(), &self.fixed, &factors);
            let system = match vars.system(&factors) {
                Ok(s) => s,
                Err(_) => {
                    let e = self.error();
                    return SolveReport {
                        initial_error: e,
                        final_error: e,
                        iterations: 0,
                        termination: Termination::SymbolicFailed,
                    };
                }
            };
            self.cache = Some(Cached { key, vars, system });
        }
        let cache = self.cache.as_mut().expect("built above");
        solver::optimize(
            &mut self.poses,
            &factors,
            &cache.vars,
            &mut cache.system,
            params,
        )
    }

    /// Brings the estimate up to date with the factors added or removed since the last update:
    /// iSAM2-class incremental smoothing (see `incremental.rs`) under
    /// `params.incremental`.
    pub fn update(&mut self, params: &SolverParams) -> Update {
        super::incremental::update(self, &params.incremental)
    }

    /// Marginal covariance of a node's pose in its tangent (translation first, as the factors'
    /// information), as of the last [`PoseGraph::update`]; `None` for a fixed node or one the
    /// incremental solver does not estimate (yet).
    pub fn marginal_covariance(&self, node: NodeId) -> Option<Matrix6<f64>> {
        let m = self.inc.tree.marginal(&[u32::try_from(node.0).ok()?])?;
        Some(m.fixed_view::<6, 6>(0, 0).into_owned())
    }

    /// The same marginal as [`PoseGraph::marginal_covariance`] by the batch route: the whole
    /// information matrix at the incremental solver's linearisation points, factorised sparse,
    /// six columns of its inverse solved. O(graph) per call: a reference, not for every update.
    pub fn batch_marginal_covariance(&self, node: NodeId) -> Option<Matrix6<f64>> {
        if !self.inc.is_variable(node.0) {
            return None;
        }
        let theta: Vec<Pose> = (0..self.poses.len())
            .map(|n| self.inc.linearization_point(n).unwrap_or(self.poses[n]))
            .collect();
        let factors: Vec<Factor> = self
            .active_factors()
            .map(|(f, i)| f.clone().with_kernel(self.effective_kernel(i)))
            .filter(|f| {
                let (a, b) = f.nodes();
                std::iter::once(a)
                    .chain(b)
                    .all(|n| self.fixed[n.0] || self.inc.is_variable(n.0))
            })
            .collect();
        let vars = Variables::new(self.poses.len(), &self.fixed, &factors);
        let mut sys = vars.system(&factors).ok()?;
        let mut g = vec![0.0; vars.nodes.len() * 6];
        solver::linearize(&theta, &factors, &vars, &mut sys, &mut g);
        sys.factorize().ok()?;
        let v = vars.var_of[node.0]? as usize;
        let mut out = Matrix6::zeros();
        for k in 0..6 {
            let mut col = vec![0.0; g.len()];
            col[6 * v + k] = 1.0;
            sys.solve_in_place(&mut col);
            for r in 0..6 {
                out[(r, k)] = col[6 * v + r];
            }
        }
        Some((out + out.transpose()) * 0.5)
    }

    /// Joint marginal covariance of two nodes (12×12: `a`'s block first), as of the last update.
    pub fn joint_marginal_covariance(
        &self,
        a: NodeId,
        b: NodeId,
    ) -> Option<nalgebra::SMatrix<f64, 12, 12>> {
        let nodes = [u32::try_from(a.0).ok()?, u32::try_from(b.0).ok()?];
        if a == b {
            return None;
        }
        let m = self.inc.tree.marginal(&nodes)?;
        Some(m.fixed_view::<12, 12>(0, 0).into_owned())
    }
}
