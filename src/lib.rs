//! intersection-manager: a roadside unit that coordinates connected automated vehicles through
//! an unsignalised intersection with a fuzzy coalitional game (Hang et al.).
//!
//! The decision engine is a pure library: give it a snapshot, get one decision per vehicle.
//!
//! ```
//! use intersection_manager::config::Config;
//! use intersection_manager::engine::{Engine, Fallback, Unlimited};
//! use intersection_manager::scenarios::paper_case;
//!
//! let mut engine = Engine::new(Config::default()).unwrap();
//! let snapshot = paper_case("paper-case3").unwrap().snapshot(engine.intersection());
//! let out = engine.step(&snapshot, &mut Unlimited).unwrap();
//! assert_eq!(out.decisions.len(), 8);
//! assert!(out.decisions.iter().all(|d| d.fallback == Fallback::None));
//! ```

pub mod arrivals;
pub mod bench;
pub mod config;
pub mod engine;
pub mod load;
pub mod recorder;
pub mod scenarios;
pub mod server;
pub mod sim;
pub mod stats;
pub mod traffic;
