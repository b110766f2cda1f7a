//! Lie-group math on plain nalgebra types: SO(3) and SE(3) exponential, logarithm and Jacobians,
//! and the finite-difference helper every Jacobian in the project is checked with.
//!
//! Conventions (as manif/Sophus): tangent vectors of SE(3) are ordered translation first,
//! `ξ = [ρ; φ]`; right perturbations `X ⊕ δ = X · Exp(δ)`; Jacobians are named `J_out_in`.

pub mod numdiff;
pub mod se3;
pub mod so3;
