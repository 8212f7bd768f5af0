//! The sans-IO core of intersection-manager: everything that decides or measures, and nothing
//! that waits. The daemon (`rsu serve`), the simulator (`rsu sim`), the load generator, the
//! benches and the flight recorder's replay all drive this crate, so the same input gives them
//! the same answer.
//!
//! What it holds:
//! - [`engine`]: the decision engine (one tick: snapshot → classification → risk → game →
//!   order and slots → supervisor → decisions) and its geometry;
//! - [`config`]: the typed configuration, parsed from text (reading the file is the caller's);
//! - [`traffic`]: `SimVehicle`, the one copy of vehicle motion and reporting;
//! - [`arrivals`]: seeded demand (Poisson arrivals per approach lane);
//! - [`measures`]: the safety and traffic measures of a run (PET, path-based TTC, gridlock,
//!   collisions);
//! - [`stats`]: the one quantile rule and the summaries built on it;
//! - [`scenarios`]: the paper's three cases as data;
//! - [`table`]: the vehicle table (acceptance rules, the tick's snapshot, numbering decisions),
//!   which the daemon keeps behind a mutex.
//!
//! What it must not hold (the crate's manifest has no such dependency, and a test in the `rsu`
//! crate checks Cargo.lock): an async runtime, sockets, HTTP, clocks or file access. A caller
//! that needs a deadline passes an [`engine::Budget`]; randomness is a seed the caller gives.
//! The model it implements, with equations and where it deviates from the paper, is
//! `docs/MODEL.md` in the repository.
//!
//! ```
//! use intersection_core::config::Config;
//! use intersection_core::engine::{Engine, Fallback, Unlimited};
//! use intersection_core::scenarios::paper_case;
//!
//! let mut engine = Engine::new(Config::default()).unwrap();
//! let snapshot = paper_case("paper-case3").unwrap().snapshot(engine.intersection());
//! let out = engine.step(&snapshot, &mut Unlimited).unwrap();
//! assert_eq!(out.decisions.len(), 8);
//! assert!(out.decisions.iter().all(|d| d.fallback == Fallback::None));
//! ```

pub mod arrivals;
pub mod config;
pub mod engine;
pub mod measures;
pub mod scenarios;
pub mod stats;
pub mod table;
pub mod traffic;
