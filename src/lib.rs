//! intersection-manager: a roadside unit that coordinates connected automated vehicles through
//! an unsignalised intersection with a fuzzy coalitional game (Hang et al.).

pub mod bench;
pub mod config;
pub mod engine;
pub mod scenarios;
pub mod traffic;
