//! math (being built).
