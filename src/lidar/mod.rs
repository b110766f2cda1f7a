//! LiDAR odometry core (no I/O): what turns a sweep of points into a point-to-plane update of
//! the error-state filter (docs/architecture.md "The estimator", FAST-LIO2's method).
//!
//! - [`preprocess`]: range, blind-zone and body-box filters, the LiDAR's extrinsic, and a voxel
//!   downsampling that keeps one real point (with its own time) per voxel; several LiDARs merge
//!   into one sweep.
//! - [`deskew`]: the INS's relative poses at IMU rate over the last seconds; every point is moved
//!   to the sweep's end with them.
//! - [`voxel_map`]: the local map, an incremental hashed voxel map (iVox-like) with bounded points
//!   per voxel, k nearest neighbours from neighbouring voxels, eviction beyond a radius.
//! - [`plane`]: a plane through k neighbours and its planarity check.
//! - [`registration`]: the point-to-plane measurement model (6 non-zeros per row), re-associating
//!   while the iterated update converges.
//! - [`degeneracy`]: eigen-analysis of the LiDAR information; weak directions are projected out.

pub mod config;
pub mod confirm;
pub mod degeneracy;
pub mod deskew;
pub mod plane;
pub mod preprocess;
pub mod registration;
pub mod voxel_map;

pub use config::OdometryConfig;
pub use confirm::Confirmer;
pub use degeneracy::{Degeneracy, WeakDirection};
pub use deskew::PoseHistory;
pub use preprocess::{PointRejections, Preprocessor, SweepPoint};
pub use registration::{MIN_MATCHED, Plane, PointToPlane, RegistrationStats};
pub use voxel_map::VoxelMap;

/// Packs integer voxel coordinates (21 bits each: ±1 048 576 voxels, ±524 km at 0.5 m) into one
/// hash key.
#[inline]
pub(crate) fn voxel_key(ix: i64, iy: i64, iz: i64) -> u64 {
    const MASK: u64 = (1 << 21) - 1;
    ((ix as u64) & MASK) << 42 | ((iy as u64) & MASK) << 21 | ((iz as u64) & MASK)
}

/// Integer voxel coordinates of a point for voxels of `1 / inv_size` metres.
#[inline]
pub(crate) fn voxel_coords(p: &[f64; 3], inv_size: f64) -> [i64; 3] {
    [
        (p[0] * inv_size).floor() as i64,
        (p[1] * inv_size).floor() as i64,
        (p[2] * inv_size).floor() as i64,
    ]
}
