//! The error-state Kalman filter (iESKF) of the frontend: nominal state and its error state,
//! propagation by the INS, and the generic iterated update that every measurement model
//! (wheels, zero velocity, target sightings, the LiDAR) plugs into.

pub mod alignment;
pub mod eskf;
pub mod state;
pub mod target;
pub mod wheel;
pub mod zupt;

pub use eskf::{
    Eskf, Gate, MeasurementModel, NormalEquations, ProcessNoise, UpdateOutcome, interpolate_sample,
    map_coupling,
};
pub use state::{Cov, ErrorVec, MapFrame, N, State, idx};
