//! The square-root information of the linearised graph as an elimination tree of 6-blocks (a
//! Bayes tree with one frontal variable per clique), the data structure of iSAM2 (Kaess et al.,
//! "iSAM2: Incremental smoothing and mapping using the Bayes tree", IJRR 2012).
//!
//! Eliminating variable j from the Hessian factors that involve it (Cholesky form, as GTSAM's
//! `EliminateCholesky`) leaves the conditional `R_jj Δ_j + R_js Δ_s = d_j` on its separator s,
//! and passes up the Schur complement `H_ss − R_jsᵀ R_js`, `g_s + R_jsᵀ d_j` as a new factor on s.
//! Each variable keeps that passed-up factor: when the part of the tree above it must be redone
//! (a new factor, a relinearisation), the subtree below is not eliminated again, its cached factor
//! stands for it (iSAM2 §4, Algorithm 4, the "orphans"). The parent of j is the first eliminated
//! variable of its separator; every separator lies on the path to the root, so a variable's
//! solution needs only its ancestors', and a new factor on variables V changes only the paths
//! from V to the root.

use nalgebra::{DMatrix, DVector, Matrix6, Vector6};
use std::sync::Arc;

/// One variable's conditional and the factor its elimination passed up.
#[derive(Clone, Debug)]
pub struct Conditional {
    /// Position in the elimination order (larger = eliminated later, nearer the root).
    pub order: u64,
    /// Separator nodes (any order; `parent` is the one eliminated first).
    pub sep: Vec<u32>,
    pub parent: Option<u32>,
    /// Upper triangular.
    pub r_jj: Matrix6<f64>,
    /// `6 × 6|sep|`, one 6-column block per separator node, in `sep`'s order.
    pub r_js: DMatrix<f64>,
    pub d: Vector6<f64>,
    /// The passed-up Hessian factor on `sep` (blocks in `sep`'s order), shared with the factor
    /// handed to the parent: over a wide separator it is the largest matrix here.
    pub cached_h: Arc<DMatrix<f64>>,
    pub cached_g: DVector<f64>,
}

/// A Hessian factor `½ δᵀHδ + gᵀδ` over a few nodes (6 rows each, in `vars`' order).
#[derive(Clone, Debug)]
pub struct HessianFactor {
    pub vars: Vec<u32>,
    pub h: Arc<DMatrix<f64>>,
    pub g: DVector<f64>,
}

/// The block of a node whose eliminated Hessian was not positive definite.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct NotPositiveDefiniteAt(pub u32);

/// The elimination tree over the nodes of a pose graph (indexed by node; `None` = not a variable).
#[derive(Default)]
pub struct BayesTree {
    pub cond: Vec<Option<Conditional>>,
    pub children: Vec<Vec<u32>>,
    pub next_order: u64,
    /// `Σ |sep|` over the conditionals: the fill of the factor, in blocks.
    pub fill: usize,
}

impl BayesTree {
    pub fn resize(&mut self, n: usize) {
        self.cond.resize_with(n.max(self.cond.len()), || None);
        self.children
            .resize_with(n.max(self.children.len()), Vec::new);
    }

    pub fn clear(&mut self) {
        self.cond.iter_mut().for_each(|c| *c = None);
        self.children.iter_mut().for_each(Vec::clear);
        self.next_order = 0;
        self.fill = 0;
    }

    pub fn parent(&self, v: u32) -> Option<u32> {
        self.cond[v as usize].as_ref().and_then(|c| c.parent)
    }

    /// Eliminates the nodes of `order` in that order from `factors` (whose variables must all be
    /// in `order`). Returns the conditionals, in order, without touching the tree.
    pub fn eliminate(
        &mut self,
        order: &[u32],
        factors: Vec<HessianFactor>,
    ) -> Result<Vec<(u32, Conditional)>, NotPositiveDefiniteAt> {
        let pos: std::collections::HashMap<u32, usize> =
            order.iter().enumerate().map(|(i, &v)| (v, i)).collect();
        let first = |f: &HessianFactor| f.vars.iter().map(|v| pos[v]).min();
        // Bucket elimination: a factor waits at its first eliminated variable.
        let mut bucket: Vec<Vec<HessianFactor>> = vec![Vec::new(); order.len()];
        for f in factors {
            if let Some(p) = first(&f) {
                bucket[p].push(f);
            }
        }
        let mut out = Vec::with_capacity(order.len());
        for (i, &j) in order.iter().enumerate() {
            let here = std::mem::take(&mut bucket[i]);
            let mut sep: Vec<u32> = here
                .iter()
                .flat_map(|f| f.vars.iter().copied())
                .filter(|&v| v != j)
                .collect();
            sep.sort_unstable_by_key(|v| pos[v]);
            sep.dedup();
            let k = 6 * (1 + sep.len());
            let mut h = DMatrix::<f64>::zeros(k, k);
            let mut g = DVector::<f64>::zeros(k);
            // Each node's row in h: j first, then the separator (a passed-up factor can span
            // hundreds of nodes, so no linear search per node).
            let slot: std::collections::HashMap<u32, usize> = std::iter::once(j)
                .chain(sep.iter().copied())
                .enumerate()
                .map(|(i, v)| (v, 6 * i))
                .collect();
            for f in &here {
                let at: Vec<usize> = f.vars.iter().map(|v| slot[v]).collect();
                for (a, &pa) in at.iter().enumerate() {
                    let mut gv = g.rows_mut(pa, 6);
                    gv += f.g.rows(6 * a, 6);
                }
                // Column by column on the column-major storage: 6-element runs, no strides.
                let m = f.h.nrows();
                let (src, dst) = (f.h.as_slice(), h.as_mut_slice());
                for (b, &pb) in at.iter().enumerate() {
                    for c in 0..6 {
                        let (sc, dc) = ((6 * b + c) * m, (pb + c) * k);
                        for (a, &pa) in at.iter().enumerate() {
                            let from = &src[sc + 6 * a..sc + 6 * a + 6];
                            let to = &mut dst[dc + pa..dc + pa + 6];
                            to.iter_mut().zip(from).for_each(|(t, f)| *t += f);
                        }
                    }
                }
            }
            let h_jj: Matrix6<f64> = h.fixed_view::<6, 6>(0, 0).into_owned();
            let l = h_jj.cholesky().ok_or(NotPositiveDefiniteAt(j))?.l();
            let s = k - 6;
            let h_js = h.view((0, 6), (6, s)).into_owned();
            let r_js = l
                .solve_lower_triangular(&h_js)
                .ok_or(NotPositiveDefiniteAt(j))?;
            let g_j = Vector6::from_iterator(g.rows(0, 6).iter().copied());
            let d = -l
                .solve_lower_triangular(&g_j)
                .ok_or(NotPositiveDefiniteAt(j))?;
            // H_ss − R_jsᵀ R_js: the columns of H_ss copied out whole, then one GEMM in place.
            let mut hss = Vec::with_capacity(s * s);
            for c in 0..s {
                let at = (6 + c) * k + 6;
                hss.extend_from_slice(&h.as_slice()[at..at + s]);
            }
            let mut cached_h = DMatrix::from_vec(s, s, hss);
            cached_h.gemm(-1.0, &r_js.transpose(), &r_js, 1.0);
            let cached_h = Arc::new(cached_h);
            let cached_g =
                g.rows(6, s) + r_js.transpose() * DVector::from_column_slice(d.as_slice());
            if !sep.is_empty() {
                let f = HessianFactor {
                    vars: sep.clone(),
                    h: Arc::clone(&cached_h),
                    g: cached_g.clone(),
                };
                bucket[pos[&sep[0]]].push(f);
            }
            let parent = sep.first().copied();
            out.push((
                j,
                Conditional {
                    order: self.next_order + i as u64,
                    sep,
                    parent,
                    r_jj: l.transpose(),
                    r_js,
                    d,
                    cached_h,
                    cached_g,
                },
            ));
        }
        self.next_order += order.len() as u64;
        Ok(out)
    }

    /// `Δ_j = R_jj⁻¹ (d_j − R_js Δ_s)` with the separator's current `delta`.
    pub fn solve_one(&self, j: u32, delta: &[Vector6<f64>]) -> Vector6<f64> {
        let c = self.cond[j as usize].as_ref().expect("a variable");
        let mut rhs = c.d;
        for (k, &s) in c.sep.iter().enumerate() {
            rhs -= c.r_js.fixed_view::<6, 6>(0, 6 * k) * delta[s as usize];
        }
        c.r_jj
            .solve_upper_triangular(&rhs)
            .expect("R_jj has a positive diagonal")
    }

    /// The nodes from `v` to its root, in elimination order.
    pub fn path(&self, v: u32) -> Vec<u32> {
        let mut p = vec![v];
        let mut at = v;
        while let Some(q) = self.parent(at) {
            p.push(q);
            at = q;
        }
        p
    }

    /// The joint marginal covariance of `nodes` (6-blocks in their order), from `Σ = (RᵀR)⁻¹`
    /// column by column: `Rᵀ y = e` is non-zero only on the paths from the nodes to the root,
    /// and `x = R⁻¹ y` at the nodes needs only those paths; nothing else is touched.
    pub fn marginal(&self, nodes: &[u32]) -> Option<DMatrix<f64>> {
        if nodes
            .iter()
            .any(|&v| self.cond.get(v as usize).is_none_or(|c| c.is_none()))
        {
            return None;
        }
        let mut set: Vec<u32> = nodes.iter().flat_map(|&v| self.path(v)).collect();
        set.sort_unstable();
        set.dedup();
        set.sort_unstable_by_key(|&v| self.cond[v as usize].as_ref().map(|c| c.order));
        // Nodes in different trees (components) get zero cross terms from the same solves.
        let idx: std::collections::HashMap<u32, usize> =
            set.iter().enumerate().map(|(i, &v)| (v, i)).collect();
        let m = 6 * nodes.len();
        // y (then x) for every node of the set, 6 × m each.
        let mut y: Vec<DMatrix<f64>> = vec![DMatrix::zeros(6, m); set.len()];
        for (c, &v) in nodes.iter().enumerate() {
            for k in 0..6 {
                y[idx[&v]][(k, 6 * c + k)] = 1.0;
            }
        }
        // Forward: Rᵀ y = e in elimination order; y_j = R_jj⁻ᵀ rhs_j, then push to the separator.
        for (i, &v) in set.iter().enumerate() {
            let c = self.cond[v as usize].as_ref().expect("a variable");
            let lt = c.r_jj.transpose();
            let yj = lt.solve_lower_triangular(&y[i]).expect("positive diagonal");
            for (k, &s) in c.sep.iter().enumerate() {
                let blk = c.r_js.fixed_view::<6, 6>(0, 6 * k);
                let t = blk.transpose() * &yj;
                y[idx[&s]] -= t;
            }
            y[i] = yj;
        }
        // Backward: R x = y from the root down.
        for i in (0..set.len()).rev() {
            let v = set[i];
            let c = self.cond[v as usize].as_ref().expect("a variable");
            let mut rhs = y[i].clone();
            for (k, &s) in c.sep.iter().enumerate() {
                let blk = c.r_js.fixed_view::<6, 6>(0, 6 * k);
                rhs -= blk * &y[idx[&s]];
            }
            y[i] = c
                .r_jj
                .solve_upper_triangular(&rhs)
                .expect("positive diagonal");
        }
        let mut out = DMatrix::zeros(m, m);
        for (r, &v) in nodes.iter().enumerate() {
            out.view_mut((6 * r, 0), (6, m)).copy_from(&y[idx[&v]]);
        }
        // Symmetric by construction up to rounding; make it exactly so.
        Some((&out + out.transpose()) * 0.5)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A random SPD Hessian over 5 nodes in a loop, split into pair factors.
    fn loop_factors() -> (Vec<HessianFactor>, DMatrix<f64>, DVector<f64>) {
        let n = 5;
        let mut dense = DMatrix::<f64>::zeros(6 * n, 6 * n);
        let mut gd = DVector::<f64>::zeros(6 * n);
        let mut factors = Vec::new();
        let mut seed = 1.0f64;
        let mut rnd = || {
            seed = (seed * 16807.0) % 2147483647.0;
            seed / 2147483647.0 - 0.5
        };
        for (a, b) in [(0u32, 1u32), (1, 2), (2, 3), (3, 4), (4, 0), (1, 3)] {
            let j = DMatrix::<f64>::from_fn(6, 12, |_, _| rnd());
            let h = j.transpose() * &j + DMatrix::identity(12, 12) * 0.5;
            let g = DVector::<f64>::from_fn(12, |_, _| rnd());
            for (p, &va) in [a, b].iter().enumerate() {
                let mut gv = gd.rows_mut(6 * va as usize, 6);
                gv += g.rows(6 * p, 6);
                for (q, &vb) in [a, b].iter().enumerate() {
                    let mut d = dense.view_mut((6 * va as usize, 6 * vb as usize), (6, 6));
                    d += h.view((6 * p, 6 * q), (6, 6));
                }
            }
            factors.push(HessianFactor {
                vars: vec![a, b],
                h: Arc::new(h),
                g,
            });
        }
        (factors, dense, gd)
    }

    #[test]
    fn elimination_solves_and_marginalises_like_the_dense_matrix() {
        let (factors, dense, g) = loop_factors();
        let mut tree = BayesTree::default();
        tree.resize(5);
        let order = [2u32, 0, 4, 1, 3];
        let conds = tree.eliminate(&order, factors).unwrap();
        for (v, c) in conds {
            tree.cond[v as usize] = Some(c);
        }
        let mut delta = vec![Vector6::zeros(); 5];
        for &v in order.iter().rev() {
            delta[v as usize] = tree.solve_one(v, &delta);
        }
        let want = dense.clone().cholesky().unwrap().solve(&(-g));
        for (v, dv) in delta.iter().enumerate() {
            let d = (dv - want.rows(6 * v, 6)).norm();
            assert!(d < 1e-10, "node {v}: {d}");
        }
        let inv = dense.try_inverse().unwrap();
        for nodes in [vec![3u32], vec![2], vec![0, 4], vec![2, 1]] {
            let m = tree.marginal(&nodes).unwrap();
            for (r, &a) in nodes.iter().enumerate() {
                for (c, &b) in nodes.iter().enumerate() {
                    let want = inv.view((6 * a as usize, 6 * b as usize), (6, 6));
                    let got = m.view((6 * r, 6 * c), (6, 6));
                    assert!((got - want).norm() < 1e-10 * want.norm(), "{nodes:?}");
                }
            }
        }
    }

    #[test]
    fn an_indefinite_block_is_reported_with_its_node() {
        let f = HessianFactor {
            vars: vec![7],
            h: Arc::new(-DMatrix::identity(6, 6)),
            g: DVector::zeros(6),
        };
        let mut tree = BayesTree::default();
        tree.resize(8);
        assert_eq!(
            tree.eliminate(&[7], vec![f]).unwrap_err(),
            NotPositiveDefiniteAt(7)
        );
    }
}
