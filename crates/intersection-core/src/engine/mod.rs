//! The decision engine: a pure, deterministic library. It has no IO, clock, thread or random
//! number inside; the simulator, the server, the benchmark and replay drive the same code and
//! get the same answer for the same input.
//!
//! A tick: [`snapshot`] (validated input) → `roles` (classes, leaders, conflicts, risk gates)
//! → `game` (equilibrium by `best_response`s over `cost`, QPs in [`qp`]) → `allocation`
//! (fuzzy Shapley, verification) → fallbacks (`safe_command`) → `order` and `schedule` (the
//! passing order and its slots) → `supervisor` → `decision`.
//!
//! The public API is what is re-exported here ([`Engine`], its input and output types, the
//! budgets) and the modules a caller builds input or reads geometry with ([`geometry`],
//! [`snapshot`], [`vehicle_model`], [`qp`]); the stages themselves are
//! `pub(crate)`.

pub(crate) mod aggressiveness;
pub(crate) mod allocation;
pub(crate) mod best_response;
pub(crate) mod cost;
pub(crate) mod decision;
pub(crate) mod game;
pub mod geometry;
pub(crate) mod kinematics;
pub(crate) mod order;
pub mod qp;
pub(crate) mod risk_field;
pub(crate) mod roles;
pub(crate) mod safe_command;
pub(crate) mod schedule;
pub(crate) mod signal;
pub mod snapshot;
pub(crate) mod step;
pub(crate) mod supervisor;
pub mod vehicle_model;

pub use aggressiveness::efficiency_weight;
pub use decision::{Decision, Fallback, FallbackCounts, Isolated, TickOutput, TickReport};
pub use game::{BestResponseBudget, Budget, RecordedBudget, SolveStatus, Unlimited};
pub use geometry::{Intersection, VehicleClass};
pub use signal::{Aspect, SignalPlan};
pub use snapshot::{
    reckoning_horizon_s, retention, tick_view, Retention, Silent, Snapshot, SnapshotError,
    TickView, VehicleReport,
};
pub use step::Engine;
