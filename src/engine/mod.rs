//! The decision engine: a pure, deterministic library. It has no IO, clock, thread or random
//! number inside; the simulator, the server, the benchmark and replay drive the same code and
//! get the same answer for the same input.
//!
//! A tick: [`snapshot`] (validated input) → [`roles`] (classes, leaders, conflicts, risk
//! gates) → [`game`] (equilibrium by [`best_response`]s over [`cost`], QPs in [`qp`]) →
//! [`allocation`] (fuzzy Shapley, verification) → fallbacks ([`safe_command`]) → [`decision`].

pub mod aggressiveness;
pub mod allocation;
pub mod best_response;
pub mod cost;
pub mod decision;
pub mod game;
pub mod geometry;
pub mod kinematics;
pub mod order;
pub mod qp;
pub mod risk_field;
pub mod roles;
pub mod safe_command;
pub mod schedule;
pub mod signal;
pub mod snapshot;
pub mod step;
pub mod supervisor;
pub mod vehicle_model;

pub use decision::{Decision, Fallback, Isolated, TickOutput, TickReport};
pub use game::{BestResponseBudget, Budget, SolveStatus, Unlimited};
pub use geometry::{Intersection, VehicleClass};
pub use snapshot::{
    reckoning_horizon_s, retention, tick_view, Retention, Silent, Snapshot, SnapshotError,
    TickView, VehicleReport,
};
pub use step::Engine;
