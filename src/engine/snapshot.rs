//! The engine's input: every vehicle's latest state at the tick instant, and its validation.
//!
//! The caller (server, simulator, benchmark) has already dead-reckoned each report to the tick
//! instant and says how old the underlying report is. Anything out of physical range is an
//! error value naming the vehicle and the field, never a panic.

use super::vehicle_model::{advance, State, VehicleParams};
use crate::config::VehicleConfig;
use serde::{Deserialize, Serialize};

/// Longest vehicle id.
pub const VEHICLE_ID_MAX_LEN: usize = 64;

/// One vehicle's state as the engine sees it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VehicleReport {
    /// 1–64 characters of `[A-Za-z0-9_.-]`.
    pub id: String,
    /// Route id, e.g. `M1-inside-left`.
    pub route: String,
    /// Centre of gravity.
    pub x_m: f64,
    pub y_m: f64,
    pub heading_rad: f64,
    pub speed_mps: f64,
    /// The vehicle's current acceleration and steering (used for the risk field and, for a
    /// vehicle seen for the first time, as the previous command of the jerk limit).
    pub accel_mps2: f64,
    pub steer_rad: f64,
    /// Aggressiveness in [−1, 1].
    pub kappa: f64,
    /// The vehicle's own size, if it reported one.
    pub length_m: Option<f64>,
    pub width_m: Option<f64>,
    /// Age of the report the state was dead-reckoned from.
    pub report_age_ms: f64,
}

/// The input of one tick.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Snapshot {
    /// Tick number; the engine only uses it to label its output.
    pub tick: u64,
    pub vehicles: Vec<VehicleReport>,
}

/// Why a snapshot was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SnapshotError {
    #[error("vehicle id {id:?} is invalid: {reason}")]
    InvalidId { id: String, reason: &'static str },
    #[error("vehicle {id}: field `{field}` = {value}: {reason}")]
    InvalidField {
        id: String,
        field: &'static str,
        value: String,
        reason: &'static str,
    },
    #[error("vehicle {id}: unknown route `{route}`")]
    UnknownRoute { id: String, route: String },
    #[error("vehicle {id} appears twice")]
    DuplicateId { id: String },
    #[error("{count} vehicles in one snapshot; at most {max}")]
    TooManyVehicles { count: usize, max: usize },
}

/// Whether an id is 1–64 characters of `[A-Za-z0-9_.-]`.
pub fn check_vehicle_id(id: &str) -> Result<(), SnapshotError> {
    let bad = |reason| {
        Err(SnapshotError::InvalidId {
            id: id.chars().take(VEHICLE_ID_MAX_LEN).collect(),
            reason,
        })
    };
    if id.is_empty() {
        return bad("empty");
    }
    if id.len() > VEHICLE_ID_MAX_LEN {
        return bad("longer than 64 characters");
    }
    if !id
        .bytes()
        .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'_' | b'.' | b'-'))
    {
        return bad("only letters, digits, '_', '.' and '-' are allowed");
    }
    Ok(())
}

/// Physical ranges of every numeric field.
pub mod ranges {
    /// Positions further than this from the centre are not at this intersection.
    pub const POSITION_ABS_MAX_M: f64 = 10_000.0;
    pub const HEADING_ABS_MAX_RAD: f64 = 100.0;
    pub const SPEED_MAX_MPS: f64 = 70.0;
    pub const ACCEL_ABS_MAX_MPS2: f64 = 20.0;
    pub const STEER_ABS_MAX_RAD: f64 = 1.2;
    pub const LENGTH_M: (f64, f64) = (1.0, 30.0);
    pub const WIDTH_M: (f64, f64) = (0.5, 4.0);
    pub const AGE_MAX_MS: f64 = 86_400_000.0;
}

fn field(
    id: &str,
    name: &'static str,
    v: f64,
    lo: f64,
    hi: f64,
    reason: &'static str,
) -> Result<(), SnapshotError> {
    if v.is_finite() && v >= lo && v <= hi {
        Ok(())
    } else {
        Err(SnapshotError::InvalidField {
            id: id.to_string(),
            field: name,
            value: v.to_string(),
            reason,
        })
    }
}

impl VehicleReport {
    /// The state this report describes moved on by `dt_s` at its reported acceleration and
    /// steering (eq. 1, exact): the dead reckoning the daemon and the simulator do to bring a
    /// report to the tick instant. Vehicles without a reported size get the default one; the
    /// speed is clipped to `speed_max_mps` (the daemon allows any physical speed, the
    /// simulator its vehicles' limit).
    pub fn dead_reckoned(&self, defaults: &VehicleConfig, dt_s: f64, speed_max_mps: f64) -> State {
        let params = VehicleParams {
            front_axle_m: defaults.front_axle_m,
            rear_axle_m: defaults.rear_axle_m,
            length_m: self.length_m.unwrap_or(defaults.length_m),
            width_m: self.width_m.unwrap_or(defaults.width_m),
        };
        let s = State {
            x_m: self.x_m,
            y_m: self.y_m,
            heading_rad: self.heading_rad,
            speed_mps: self.speed_mps,
        };
        if dt_s <= 0.0 {
            return s;
        }
        advance(
            &params,
            &s,
            self.accel_mps2,
            self.steer_rad,
            dt_s,
            speed_max_mps,
        )
    }

    /// Checks every field's range (the route is checked against the intersection separately).
    pub fn validate(&self) -> Result<(), SnapshotError> {
        use ranges::*;
        check_vehicle_id(&self.id)?;
        let id = &self.id;
        let p = POSITION_ABS_MAX_M;
        field(
            id,
            "x_m",
            self.x_m,
            -p,
            p,
            "must be finite and within 10 km",
        )?;
        field(
            id,
            "y_m",
            self.y_m,
            -p,
            p,
            "must be finite and within 10 km",
        )?;
        let h = HEADING_ABS_MAX_RAD;
        field(id, "heading_rad", self.heading_rad, -h, h, "must be finite")?;
        field(
            id,
            "speed_mps",
            self.speed_mps,
            0.0,
            SPEED_MAX_MPS,
            "must be in [0, 70] m/s",
        )?;
        let a = ACCEL_ABS_MAX_MPS2;
        field(
            id,
            "accel_mps2",
            self.accel_mps2,
            -a,
            a,
            "must be in [-20, 20] m/s²",
        )?;
        let s = STEER_ABS_MAX_RAD;
        field(
            id,
            "steer_rad",
            self.steer_rad,
            -s,
            s,
            "must be in [-1.2, 1.2] rad",
        )?;
        field(id, "kappa", self.kappa, -1.0, 1.0, "must be in [-1, 1]")?;
        if let Some(l) = self.length_m {
            field(
                id,
                "length_m",
                l,
                LENGTH_M.0,
                LENGTH_M.1,
                "must be in [1, 30] m",
            )?;
        }
        if let Some(w) = self.width_m {
            field(
                id,
                "width_m",
                w,
                WIDTH_M.0,
                WIDTH_M.1,
                "must be in [0.5, 4] m",
            )?;
        }
        field(
            id,
            "report_age_ms",
            self.report_age_ms,
            0.0,
            AGE_MAX_MS,
            "must be non-negative",
        )?;
        Ok(())
    }
}
