//! The integration tests: one binary, one module per area.

mod cli;
mod engine;
mod layers;
mod load;
mod recorder;
mod server;
mod sim;
mod vehicle_py;
