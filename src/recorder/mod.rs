//! The flight recorder: what the roadside unit saw and decided, tick by tick, in a form that can
//! be replayed bit for bit (`rsu replay --verify`) and exported (`rsu export --csv`).
//!
//! Why it exists: after an incident the question is "what did the RSU know, and why did it
//! command that?". The engine is a pure function of (snapshot, its own state, configuration),
//! so recording the configuration once and every tick's snapshot, mode change and engine reset
//! is enough to rebuild the engine's state and re-run every tick; recording the output too lets
//! a replay prove that the binary at hand reproduces the field run exactly.
//!
//! Format (schema [`SCHEMA_VERSION`]): JSON Lines, one object per line with a `type`:
//! - `header`, the first line of every segment: schema, program and version, where it comes
//!   from (`serve` or `sim`), run id, segment number, first tick, tick period and budget, the
//!   configuration (tokens removed) and its hash ([`config_hash`]);
//! - `tick`: the tick number, its time, the mode requested before it and the mode in force
//!   after it, whether the engine was rebuilt after it (a caught panic), the snapshot, the
//!   decisions (with overrides and reasons, fallbacks) and the `TickReport` (solver status and
//!   work), or the error that refused it;
//! - `event`: reports accepted or refused, connects and disconnects ([`Recorder::report`],
//!   [`Recorder::connect`], [`Recorder::disconnect`]); not needed for replay.
//!
//! Floats are written by serde_json with `float_roundtrip`, so every f64 reads back to the same
//! bits. The writer ([`Recorder`]) runs on its own thread behind a bounded queue: a tick never
//! waits for the disk; a full queue drops the record and counts it.

mod writer;

pub mod export;
pub mod replay;

pub use writer::{Event, Recorder, Source, StatsSnapshot, TickEntry};

use crate::config::{Config, Secret};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// Version of the record format; a reader refuses a newer one.
pub const SCHEMA_VERSION: u32 = 1;

/// Why the recorder could not start or write.
#[derive(Debug, thiserror::Error)]
pub enum RecorderError {
    #[error("cannot create the recording directory {path}: {source}")]
    CreateDir {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("cannot write {path}: {source}")]
    Write {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("cannot start the recorder thread: {0}")]
    Thread(#[source] std::io::Error),
    #[error("the recorder thread panicked")]
    Panicked,
}

/// The first line of every segment.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Header {
    #[serde(rename = "type")]
    pub type_: String,
    pub schema: u32,
    pub program: String,
    pub version: String,
    /// `serve` (the daemon) or `sim` (`rsu sim --record`).
    pub source: String,
    /// Identifies one run of the daemon or simulator; its segments share it.
    pub run_id: String,
    /// 0 for the run's first segment.
    pub segment: u32,
    /// The first tick this segment holds (its predecessors hold the earlier ones).
    pub first_tick: u64,
    pub started_at_ms: u64,
    pub tick_period_ms: u32,
    /// The engine's wall-clock budget per tick (the daemon's), None when unlimited (the sim).
    pub tick_budget_ms: Option<u32>,
    pub config_hash: String,
    /// The configuration the engine was built from, with every token removed.
    pub config: Config,
}

/// The configuration as recorded: tokens removed (a recording must not carry credentials), so
/// it still validates and builds the same engine (the engine never reads tokens).
pub fn redacted(config: &Config) -> Config {
    let mut c = config.clone();
    c.server.vehicle_tokens.clear();
    c.server.admin_token = Secret::default();
    c
}

/// A fingerprint of a configuration: FNV-1a (64 bit) of its JSON. It detects an edited or
/// mismatched header, it is not a security measure.
pub fn config_hash(config: &Config) -> String {
    let text = serde_json::to_vec(config).unwrap_or_default();
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in text {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    format!("fnv1a64:{h:016x}")
}

/// The program name written in headers.
pub const PROGRAM: &str = "intersection-manager";
