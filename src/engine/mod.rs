//! The decision engine: a pure, deterministic library (no IO, clocks, threads or randomness).

pub mod geometry;
