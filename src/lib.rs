//! minenav: LiDAR–inertial–wheel navigation and global mapping for underground coal mines.
//!
//! The math core (`math`, `earth`, `ins`, `filter`) is free of I/O. Around it: the sensor log
//! (`log`), the simulator (`sim`), evaluation (`eval`), replay and the CLI.
//! Conventions (frames G, I, L, O; `T_a_b`; time in i64 ns) are those of docs/conventions.md.

pub mod backend;
pub mod config;
pub mod demo;
pub mod earth;
pub mod estimator;
pub mod eval;
pub mod filter;
pub mod g2o;
pub mod graph;
pub mod graph_cmd;
pub mod ins;
pub mod install;
pub mod lidar;
pub mod localize;
pub mod log;
pub mod map;
pub mod map_cmd;
pub mod map_files;
pub mod math;
pub mod merge;
pub mod replay;
pub mod run;
pub mod runtime;
pub mod sensors;
pub mod sim;
pub mod targets;
