//! The engine's output: one decision per vehicle and a report on the tick.

use super::allocation::Verification;
use super::game::{SolveStats, SolveStatus};
use super::geometry::{Vec2, VehicleClass};
use super::roles::GateCounts;
use super::supervisor::{OverrideReason, SupervisorReport};
use crate::config::GameMode;
use serde::Serialize;

/// Which step of the fallback chain (Algorithm 1 and docs/MODEL.md §6) produced a decision.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Fallback {
    /// The game's solution in the configured mode passed verification.
    None,
    /// The vehicle failed verification and was re-solved with p_i = 0.
    PZero,
    /// The tick fell back to the noncooperative equilibrium.
    Noncooperative,
    /// The safety layer's own command (no usable solution, stale vehicle, or over capacity).
    SafeStop,
}

impl Fallback {
    /// The name on the wire and in the outputs.
    pub fn as_str(self) -> &'static str {
        match self {
            Fallback::None => "none",
            Fallback::PZero => "p_zero",
            Fallback::Noncooperative => "noncooperative",
            Fallback::SafeStop => "safe_stop",
        }
    }
}

/// Another vehicle this one interacts with through a conflict point.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ConflictRef {
    pub vehicle_id: String,
    pub point: Vec2,
}

/// The decision for one vehicle.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Decision {
    pub vehicle_id: String,
    pub accel_mps2: f64,
    pub steer_rad: f64,
    pub class: VehicleClass,
    /// Whether the vehicle was a player of this tick's game.
    pub player: bool,
    /// Participation in the grand coalition actually used (after any p_i = 0 fallback).
    pub participation: f64,
    pub fallback: Fallback,
    /// Why a fallback or safe command was used, when it was.
    pub reason: Option<String>,
    /// V^i at the returned decisions.
    pub cost: f64,
    /// H_i, the fuzzy Shapley allocation, and V_i^S, the cost at the noncooperative
    /// equilibrium (players only).
    pub allocated_cost: Option<f64>,
    pub standalone_cost: Option<f64>,
    pub leader: Option<String>,
    pub conflict: Option<ConflictRef>,
    pub route_s_m: f64,
    pub lateral_error_m: f64,
    pub stale: bool,
    /// Position in the supervisor's priority order (0 goes first); None with the supervisor off.
    pub priority: Option<u32>,
    /// The vehicle can no longer stop before the conflict zone (or is inside it).
    pub committed: bool,
    /// The supervisor holds it for an obstacle (stale, or not following its decisions):
    /// vehicles that can still stop yield to it wherever it stands in the order
    /// (docs/MODEL.md §8.4). False with the supervisor off.
    pub obstacle: bool,
    /// Why the supervisor changed the game's acceleration; empty when it did not.
    pub overrides: Vec<OverrideReason>,
    /// The engine could not use this vehicle's data (`reason` says why): it is told to brake
    /// and nobody else's decision took it into account.
    pub isolated: bool,
}

/// A vehicle the engine left out of a tick because it could not use its data.
#[derive(Debug, Clone, PartialEq)]
pub struct Isolated {
    pub vehicle_id: String,
    pub error: super::snapshot::SnapshotError,
}

impl Decision {
    /// The decision for an isolated vehicle: brake at `brake_mps2` (negative), wheels straight.
    pub fn isolated(i: Isolated, brake_mps2: f64) -> Decision {
        Decision {
            vehicle_id: i.vehicle_id,
            accel_mps2: brake_mps2,
            steer_rad: 0.0,
            class: VehicleClass::OV,
            player: false,
            participation: 0.0,
            fallback: Fallback::SafeStop,
            reason: Some(format!("unusable state, left out of the tick: {}", i.error)),
            cost: 0.0,
            allocated_cost: None,
            standalone_cost: None,
            leader: None,
            conflict: None,
            route_s_m: 0.0,
            lateral_error_m: 0.0,
            stale: false,
            priority: None,
            committed: false,
            obstacle: false,
            overrides: Vec::new(),
            isolated: true,
        }
    }

    /// Whether the supervisor overrode the game's command.
    pub fn overridden(&self) -> bool {
        !self.overrides.is_empty()
    }
}

/// Counts of decisions by fallback.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct FallbackCounts {
    pub p_zero: u32,
    pub noncooperative: u32,
    pub safe_stop: u32,
}

/// What happened in one tick, for logs, metrics and the benchmark. Wall time is measured by
/// the caller; the engine has no clock.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TickReport {
    pub tick: u64,
    pub mode: GameMode,
    pub vehicles: u32,
    pub players: u32,
    /// Status of the game in the configured mode (or of the noncooperative game in that mode).
    pub status: SolveStatus,
    pub residual: f64,
    /// Work over every game solved this tick (mode, noncooperative, re-solves).
    pub stats: SolveStats,
    /// Games solved this tick.
    pub games: u32,
    /// Largest violation of a safety constraint (TTC to the leader) and of a tracking limit
    /// (speed box, lateral and heading error) among the returned decisions.
    pub max_safety_violation: f64,
    pub max_tracking_violation: f64,
    pub fallbacks: FallbackCounts,
    /// Vehicles left out of the tick because their data was unusable (`Decision::isolated`).
    pub isolated: u32,
    /// What the safety supervisor did.
    pub safety: SupervisorReport,
    pub gates: GateCounts,
    /// The verification of the first allocation (None in noncooperative mode or without
    /// players).
    pub verification: Option<Verification>,
    /// The budget's deadline check, counted from 1, at which a wall-clock deadline cut the
    /// order planner's look-ahead; None when it did not. Replay cuts at the same check
    /// (`RecordedBudget`).
    pub lookahead_cut_at: Option<u32>,
}

/// Everything one tick produces.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TickOutput {
    /// One decision per vehicle of the snapshot, in vehicle-id order.
    pub decisions: Vec<Decision>,
    pub report: TickReport,
}
