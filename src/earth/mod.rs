//! earth (being built).
