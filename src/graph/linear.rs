//! The normal equations `H δ = −g` of a block-sparse least-squares problem, on faer's sparse
//! Cholesky.
//!
//! `H` is stored as its lower triangle in compressed columns, with a fixed pattern made once from
//! the block pairs the factors couple. The fill-reducing ordering (AMD on the block graph, expanded
//! to scalars so each block stays contiguous) and the symbolic factorisation (elimination tree,
//! supernodes) are computed once with the pattern; every numeric refactorisation while the pattern
//! is unchanged reuses them and the same buffers.

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::cholesky::llt::factor::LltRegularization;
use faer::perm::PermRef;
use faer::sparse::linalg::amd;
use faer::sparse::linalg::cholesky::{
    CholeskySymbolicParams, LltRef, SymbolicCholesky, SymmetricOrdering,
    factorize_symbolic_cholesky,
};
use faer::sparse::{SparseColMatRef, SymbolicSparseColMatRef};
use faer::{Conj, MatMut, Par, Side};
use std::ops::Index;

/// The matrix was not positive definite (numerically), so no step could be solved.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct NotPositiveDefinite;

/// faer could not order or analyse the pattern (an index overflow or no memory).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("sparse {stage} failed: {detail}")]
pub struct SymbolicError {
    pub stage: &'static str,
    pub detail: String,
}

/// `H` (lower triangle), its Cholesky factor and the right-hand side buffers.
pub struct BlockSystem {
    b: usize,
    n_blocks: usize,
    /// For each block column, the block rows below the diagonal that are coupled, sorted.
    below: Vec<Vec<u32>>,
    col_ptr: Vec<u32>,
    row_idx: Vec<u32>,
    values: Vec<f64>,
    symbolic: SymbolicCholesky<u32>,
    factor: Vec<f64>,
    factor_stack: MemBuffer,
    solve_stack: MemBuffer,
    factorized: bool,
}

impl BlockSystem {
    /// The pattern of `n_blocks` blocks of size `b` coupled by `pairs` (block indices, either
    /// order; the diagonal is always present).
    pub fn new(
        b: usize,
        n_blocks: usize,
        pairs: impl IntoIterator<Item = (usize, usize)>,
    ) -> Result<Self, SymbolicError> {
        let below = lower_pattern(n_blocks, pairs);
        let n = b * n_blocks;
        let mut col_ptr = Vec::with_capacity(n + 1);
        let mut row_idx = Vec::new();
        col_ptr.push(0u32);
        for (c, rows) in below.iter().enumerate() {
            for k in 0..b {
                row_idx.extend((c * b + k..c * b + b).map(|r| r as u32));
                for &r in rows {
                    row_idx.extend((r as usize * b..r as usize * b + b).map(|r| r as u32));
                }
                col_ptr.push(row_idx.len() as u32);
            }
        }
        let perm = block_amd_ordering(b, &below)?;
        let (fwd, inv) = perm;
        let symbolic = factorize_symbolic_cholesky(
            SymbolicSparseColMatRef::new_checked(n, n, &col_ptr, None, &row_idx),
            Side::Lower,
            SymmetricOrdering::Custom(PermRef::new_checked(&fwd, &inv, n)),
            CholeskySymbolicParams::default(),
        )
        .map_err(|e| SymbolicError {
            stage: "symbolic Cholesky",
            detail: format!("{e:?}"),
        })?;
        let factor = vec![0.0; symbolic.len_val()];
        let factor_stack = MemBuffer::new(
            symbolic.factorize_numeric_llt_scratch::<f64>(Par::Seq, Default::default()),
        );
        let solve_stack = MemBuffer::new(symbolic.solve_in_place_scratch::<f64>(1, Par::Seq));
        let values = vec![0.0; row_idx.len()];
        Ok(Self {
            b,
            n_blocks,
            below,
            col_ptr,
            row_idx,
            values,
            symbolic,
            factor,
            factor_stack,
            solve_stack,
            factorized: false,
        })
    }

    /// Number of scalar unknowns.
    pub fn dim(&self) -> usize {
        self.b * self.n_blocks
    }

    /// Sets `H` to zero.
    pub fn clear(&mut self) {
        self.values.fill(0.0);
        self.factorized = false;
    }

    /// `H[block r, block c] += m` (and, implicitly, its transpose at `[c, r]`).
    pub fn add_block<M: Index<(usize, usize), Output = f64>>(&mut self, r: usize, c: usize, m: &M) {
        let b = self.b;
        if r == c {
            for k in 0..b {
                let start = self.col_ptr[c * b + k] as usize;
                for a in k..b {
                    self.values[start + a - k] += m[(a, k)];
                }
            }
            return;
        }
        // Only the lower triangle is stored: block (r, c) with r < c is stored transposed.
        let (row, col, transposed) = if r > c { (r, c, false) } else { (c, r, true) };
        let pos = self.below[col]
            .binary_search(&(row as u32))
            .expect("block pair outside the pattern");
        for k in 0..b {
            let start = self.col_ptr[col * b + k] as usize + (b - k) + b * pos;
            for a in 0..b {
                self.values[start + a] += if transposed { m[(k, a)] } else { m[(a, k)] };
            }
        }
    }

    /// Copies the values of `H` out (to restore them after damping).
    pub fn save_values(&self, out: &mut Vec<f64>) {
        out.clear();
        out.extend_from_slice(&self.values);
    }

    /// Sets the values of `H` back to a saved copy.
    pub fn restore_values(&mut self, saved: &[f64]) {
        self.values.copy_from_slice(saved);
        self.factorized = false;
    }

    /// `H += λ I`.
    pub fn add_to_diagonal(&mut self, lambda: f64) {
        for j in 0..self.dim() {
            self.values[self.col_ptr[j] as usize] += lambda;
        }
    }

    /// The diagonal of `H`.
    pub fn diagonal(&self, out: &mut [f64]) {
        for (j, d) in out.iter_mut().enumerate() {
            *d = self.values[self.col_ptr[j] as usize];
        }
    }

    /// Numeric Cholesky factorisation of the current `H`, reusing the symbolic one.
    pub fn factorize(&mut self) -> Result<(), NotPositiveDefinite> {
        let n = self.dim();
        let h = SparseColMatRef::new(
            SymbolicSparseColMatRef::new_checked(n, n, &self.col_ptr, None, &self.row_idx),
            &self.values,
        );
        let ok = self
            .symbolic
            .factorize_numeric_llt::<f64>(
                &mut self.factor,
                h,
                Side::Lower,
                LltRegularization::default(),
                Par::Seq,
                MemStack::new(&mut self.factor_stack),
                Default::default(),
            )
            .is_ok();
        self.factorized = ok;
        if ok { Ok(()) } else { Err(NotPositiveDefinite) }
    }

    /// Solves `H x = rhs` in place with the last factorisation.
    pub fn solve_in_place(&mut self, rhs: &mut [f64]) {
        assert!(self.factorized, "solve before a successful factorize");
        let n = self.dim();
        LltRef::new(&self.symbolic, &self.factor).solve_in_place_with_conj(
            Conj::No,
            MatMut::from_column_major_slice_mut(rhs, n, 1),
            Par::Seq,
            MemStack::new(&mut self.solve_stack),
        );
    }
}

/// AMD order of `n` nodes coupled by `pairs`: `order[i]` is the node eliminated i-th.
pub fn amd_order(
    n: usize,
    pairs: impl IntoIterator<Item = (usize, usize)>,
) -> Result<Vec<u32>, SymbolicError> {
    Ok(block_amd_ordering(1, &lower_pattern(n, pairs))?.0)
}

/// Per node, the sorted distinct nodes after it coupled to it by `pairs` (either order; a
/// self-pair is the diagonal, always present, and left out).
fn lower_pattern(n: usize, pairs: impl IntoIterator<Item = (usize, usize)>) -> Vec<Vec<u32>> {
    let mut below = vec![Vec::<u32>::new(); n];
    for (i, j) in pairs {
        if i != j {
            let (r, c) = if i > j { (i, j) } else { (j, i) };
            below[c].push(r as u32);
        }
    }
    for rows in &mut below {
        rows.sort_unstable();
        rows.dedup();
    }
    below
}

/// AMD on the block graph, expanded to a scalar permutation that keeps each block's unknowns
/// together: a sixth of the work of AMD on the scalars, and the supernodes follow the blocks.
fn block_amd_ordering(b: usize, below: &[Vec<u32>]) -> Result<(Vec<u32>, Vec<u32>), SymbolicError> {
    let nb = below.len();
    let mut col_ptr = Vec::with_capacity(nb + 1);
    let mut row_idx = Vec::new();
    col_ptr.push(0u32);
    for (c, rows) in below.iter().enumerate() {
        row_idx.push(c as u32);
        row_idx.extend_from_slice(rows);
        col_ptr.push(row_idx.len() as u32);
    }
    let mut bperm = vec![0u32; nb];
    let mut bperm_inv = vec![0u32; nb];
    let mut mem = MemBuffer::new(amd::order_maybe_unsorted_scratch::<u32>(nb, row_idx.len()));
    amd::order_maybe_unsorted(
        &mut bperm,
        &mut bperm_inv,
        SymbolicSparseColMatRef::new_checked(nb, nb, &col_ptr, None, &row_idx),
        amd::Control::default(),
        MemStack::new(&mut mem),
    )
    .map_err(|e| SymbolicError {
        stage: "AMD ordering",
        detail: format!("{e:?}"),
    })?;
    let mut fwd = Vec::with_capacity(nb * b);
    for &blk in &bperm {
        fwd.extend((0..b).map(|k| blk * b as u32 + k as u32));
    }
    let mut inv = vec![0u32; fwd.len()];
    for (i, &f) in fwd.iter().enumerate() {
        inv[f as usize] = i as u32;
    }
    Ok((fwd, inv))
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{DMatrix, DVector, Matrix3};

    #[test]
    fn solves_a_block_tridiagonal_system_like_a_dense_solver() {
        // Blocks 0-1-2-3 in a chain plus a "loop" 0-3, each block 3×3.
        let pairs = [(0, 1), (1, 2), (2, 3), (3, 0)];
        let mut sys = BlockSystem::new(3, 4, pairs).unwrap();
        let mut dense = DMatrix::<f64>::zeros(12, 12);
        let d = Matrix3::new(6.0, 1.0, 0.5, 1.0, 5.0, 0.2, 0.5, 0.2, 7.0);
        for i in 0..4 {
            sys.add_block(i, i, &d);
            dense.view_mut((3 * i, 3 * i), (3, 3)).copy_from(&d);
        }
        for (n, &(i, j)) in pairs.iter().enumerate() {
            let m =
                Matrix3::from_fn(|r, c| 0.1 * (r as f64 + 1.0) - 0.2 * c as f64 + 0.05 * n as f64);
            sys.add_block(i, j, &m);
            dense.view_mut((3 * i, 3 * j), (3, 3)).copy_from(&m);
            dense
                .view_mut((3 * j, 3 * i), (3, 3))
                .copy_from(&m.transpose());
        }
        sys.add_to_diagonal(0.5);
        dense += DMatrix::identity(12, 12) * 0.5;
        sys.factorize().unwrap();
        let rhs: Vec<f64> = (0..12).map(|i| (i as f64).sin()).collect();
        let mut x = rhs.clone();
        sys.solve_in_place(&mut x);
        let want = dense.cholesky().unwrap().solve(&DVector::from_vec(rhs));
        assert!((DVector::from_vec(x) - want).norm() < 1e-12);
    }

    #[test]
    fn indefinite_matrix_is_reported_not_solved() {
        let mut sys = BlockSystem::new(3, 2, [(0, 1)]).unwrap();
        sys.add_block(0, 0, &Matrix3::identity());
        sys.add_block(1, 1, &(-Matrix3::identity()));
        assert_eq!(sys.factorize(), Err(NotPositiveDefinite));
    }
}
