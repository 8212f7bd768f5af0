//! The integration tests: one binary, one module per area.

mod cli;
mod engine;
mod load;
mod server;
mod sim;
