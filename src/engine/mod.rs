//! The decision engine: a pure, deterministic library (no IO, clocks, threads or randomness).

pub mod geometry;
pub mod qp;
pub mod aggressiveness;
pub mod risk_field;
pub mod vehicle_model;
