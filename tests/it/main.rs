//! The integration tests: one binary, one module per area.

mod cli;
mod engine;
mod server;
mod sim;
