//! The pose graph and its solver (no I/O): SE(3) nodes `T_G_I`; between, position and prior
//! factors with robust kernels; batch Levenberg-Marquardt / Gauss-Newton on faer's sparse
//! Cholesky; iSAM2-class incremental smoothing on an elimination tree (`incremental`,
//! `bayes_tree`) with marginal covariances, factor removal and GNC for loops; odometry-chain and
//! chordal initialisation. The g2o reader and writer live in `crate::g2o`.

pub mod bayes_tree;
pub mod chordal;
pub mod connectivity;
pub mod factor;
pub mod incremental;
pub mod linear;
pub mod pose_graph;
pub mod robust;
pub mod solver;

pub use chordal::{ChordalError, chordal_initialization};
pub use factor::{Factor, Measurement, NodeId, Pose, Refusal};
pub use incremental::{IncrementalParams, IncrementalReport, IncrementalStatus};
pub use pose_graph::{PoseGraph, RefusalCounts, Update};
pub use robust::Kernel;
pub use solver::{Method, SolveReport, SolverParams, Termination};
