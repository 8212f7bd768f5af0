//! intersection-manager: a roadside unit that coordinates connected automated vehicles through
//! an unsignalised intersection with a fuzzy coalitional game (Hang et al.).
//!
//! This crate is the shell around the sans-IO core `intersection_core` (engine, configuration,
//! vehicle motion, measures, statistics): the daemon ([`server`]), the simulator's loop
//! ([`sim`]), the load generator ([`load`]), the flight recorder ([`recorder`]) and `rsu bench`
//! ([`bench`]). The core's modules are re-exported under their own names, so
//! `intersection_manager::engine` is `intersection_core::engine`.
//!
//! The core's crate documentation has the engine's smallest example.

pub use intersection_core::{arrivals, config, engine, scenarios, stats, table, traffic};

pub mod bench;
pub mod load;
pub mod recorder;
pub mod server;
pub mod sim;
