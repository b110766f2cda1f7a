//! Central finite differences: the one helper every analytic Jacobian in minenav is checked with.

use nalgebra::{DMatrix, Matrix3};

/// Jacobian of `f` at `x` by central differences with step `eps`, row-major
/// (`rows = f(x).len()`, `cols = x.len()`), returned flat.
pub fn numerical_jacobian(f: &dyn Fn(&[f64]) -> Vec<f64>, x: &[f64], eps: f64) -> Vec<f64> {
    let m = f(x).len();
    let n = x.len();
    let mut j = vec![0.0; m * n];
    let mut xp = x.to_vec();
    for c in 0..n {
        xp[c] = x[c] + eps;
        let fp = f(&xp);
        xp[c] = x[c] - eps;
        let fm = f(&xp);
        xp[c] = x[c];
        for r in 0..m {
            j[r * n + c] = (fp[r] - fm[r]) / (2.0 * eps);
        }
    }
    j
}

/// The same as a dynamic matrix.
pub fn numerical_jacobian_matrix(
    f: &dyn Fn(&[f64]) -> Vec<f64>,
    x: &[f64],
    eps: f64,
) -> DMatrix<f64> {
    let m = f(x).len();
    DMatrix::from_row_slice(m, x.len(), &numerical_jacobian(f, x, eps))
}

/// Panics with a readable diff when `a` and `b` differ by more than `tol` (max abs) — for tests.
pub fn assert_dmatrix_close(a: &DMatrix<f64>, b: &DMatrix<f64>, tol: f64, what: &str) {
    assert_eq!(a.shape(), b.shape(), "{what}: shapes differ");
    let diff = (a - b).abs().max();
    assert!(
        diff <= tol,
        "{what}: max |difference| {diff:e} > {tol:e}\nanalytic {a:.6}\nnumeric {b:.6}"
    );
}

/// 3×3 version of [`assert_dmatrix_close`].
pub fn assert_matrix_close(a: &Matrix3<f64>, b: &Matrix3<f64>, tol: f64, what: &str) {
    let diff = (a - b).abs().max();
    assert!(
        diff <= tol,
        "{what}: max |difference| {diff:e} > {tol:e}\nanalytic {a:.9}\nnumeric {b:.9}"
    );
}
