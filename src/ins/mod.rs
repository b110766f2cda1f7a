//! ins (being built).
