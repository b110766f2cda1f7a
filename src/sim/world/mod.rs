//! The simulated mine: roadway geometry, ray casting, free-space queries.

pub mod spec;
