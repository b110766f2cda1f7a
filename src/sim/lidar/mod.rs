//! Simulated LiDARs: Ouster OS1 (spinning) and a Livox HAP-like solid-state sensor.

pub mod spec;
