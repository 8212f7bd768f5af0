//! The engine's input: every vehicle's latest state at the tick instant, and its validation.
//!
//! The caller (server, simulator, benchmark) has already dead-reckoned each report to the tick
//! instant and says how old the underlying report is. Anything out of physical range is an
//! error value naming the vehicle and the field, never a panic.

use super::geometry::{Intersection, Vec2};
use super::kinematics::stop_distance;
use super::vehicle_model::{advance, State, VehicleParams};
use crate::config::{Config, VehicleConfig};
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
    /// Set by the caller, never by a vehicle: the vehicle has been silent for longer than
    /// `tick.drop_after_ms` and stands still where this report puts it
    /// ([`VehicleReport::ghost`]). The supervisor treats it as a stationary obstacle.
    #[serde(default)]
    pub ghost: bool,
}

/// What becomes of a vehicle that has been silent for longer than `tick.drop_after_ms`.
#[derive(Debug, Clone, PartialEq)]
pub enum Silent {
    /// By the protocol's expiry rule it stands still: the report to keep for it (a ghost).
    Standing(VehicleReport),
    /// It may be passing through the conflict zone at its speed: keep it as a stale vehicle
    /// until it would have cleared the zone, this long after its report; then, if it was
    /// before the zone, it either has left or stands before it, so keep `then` (a ghost).
    Passing {
        clear_after_s: f64,
        then: Option<VehicleReport>,
    },
    /// Nothing to keep.
    Gone,
}

/// What a caller (the daemon, the simulator) keeps of a vehicle whose last report is
/// `age_ms` old: the one rule for forgetting silent vehicles.
#[derive(Debug, Clone, PartialEq)]
pub enum Retention {
    /// Keep it as usual: its report, dead-reckoned (stale once old enough).
    Report,
    /// Keep this ghost in its place (its `report_age_ms` set to the age).
    Ghost(VehicleReport),
    /// Forget it.
    Remove,
}

/// Decides what to keep of a vehicle whose latest report `last` is `age_ms` old.
pub fn retention(
    last: &VehicleReport,
    age_ms: f64,
    x: &Intersection,
    config: &Config,
) -> Retention {
    let t = &config.tick;
    if age_ms <= f64::from(t.drop_after_ms) {
        return Retention::Report;
    }
    if t.ghost_keep_ms == 0 || age_ms > f64::from(t.ghost_keep_ms) {
        return Retention::Remove;
    }
    let ghost = |g: VehicleReport| {
        Retention::Ghost(VehicleReport {
            report_age_ms: age_ms,
            ..g
        })
    };
    match last.after_silence(x, config) {
        Silent::Standing(g) => ghost(g),
        Silent::Passing { clear_after_s, .. } if age_ms <= clear_after_s * 1000.0 => {
            Retention::Report
        }
        Silent::Passing { then: Some(g), .. } => ghost(g),
        _ => Retention::Remove,
    }
}

/// Below this reported speed a vehicle counts as standing.
const STANDING_MPS: f64 = 0.1;

/// How far a caller dead-reckons a report `age_ms` old to the tick instant (s): all the way
/// while it is fresh; not at all once it is stale (older than `stale_after_ms`), because then
/// nobody knows what the vehicle did since. The engine bounds that itself from the report as
/// sent and its age: it is at least where braking as hard as any vehicle may (b_max) from its
/// report would have put it, and anywhere ahead of that.
pub fn reckoning_horizon_s(age_ms: f64, stale_after_ms: u32) -> f64 {
    if age_ms > f64::from(stale_after_ms) {
        0.0
    } else {
        age_ms.max(0.0) / 1000.0
    }
}

/// What a tick makes of a vehicle's latest report.
#[derive(Debug, Clone, PartialEq)]
pub enum TickView {
    /// Forgotten ([`Retention::Remove`]).
    Remove,
    /// A standing ghost ([`Retention::Ghost`]).
    Ghost(VehicleReport),
    /// The report dead-reckoned to now, with its age.
    Live(VehicleReport),
}

/// The one rule by which the daemon and the simulator turn a vehicle's latest report into its
/// entry in the next snapshot: [`retention`] after `silent_ms` without a report, else the report
/// dead-reckoned over [`reckoning_horizon_s`] of its `age_ms` (speed capped at `speed_cap_mps`),
/// carrying that age.
pub fn tick_view(
    last: &VehicleReport,
    silent_ms: f64,
    age_ms: f64,
    x: &Intersection,
    config: &Config,
    speed_cap_mps: f64,
) -> TickView {
    match retention(last, silent_ms, x, config) {
        Retention::Remove => TickView::Remove,
        Retention::Ghost(g) => TickView::Ghost(g),
        Retention::Report => {
            let horizon_s = reckoning_horizon_s(age_ms, config.tick.stale_after_ms);
            let s = last.dead_reckoned(&config.vehicle, horizon_s, speed_cap_mps);
            TickView::Live(VehicleReport {
                x_m: s.x_m,
                y_m: s.y_m,
                heading_rad: s.heading_rad,
                speed_mps: s.speed_mps,
                report_age_ms: age_ms,
                ..last.clone()
            })
        }
    }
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
    /// An id that is empty, too long or has a character outside `[A-Za-z0-9_.-]`.
    #[error("vehicle id {id:?} is invalid: {reason}")]
    InvalidId { id: String, reason: &'static str },
    /// A number that is not finite or outside its physical range (`ranges`).
    #[error("vehicle {id}: field `{field}` = {value}: {reason}")]
    InvalidField {
        id: String,
        field: &'static str,
        value: String,
        reason: &'static str,
    },
    /// A route the layout does not have.
    #[error("vehicle {id}: unknown route `{route}`")]
    UnknownRoute { id: String, route: String },
    /// Two vehicles with one id.
    #[error("vehicle {id} appears twice")]
    DuplicateId { id: String },
    /// More vehicles than `tick.max_vehicles`.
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
    /// Headings are wrapped; beyond this the number is garbage, not an angle.
    pub const HEADING_ABS_MAX_RAD: f64 = 100.0;
    /// No road vehicle here is faster (252 km/h); the speed is never negative.
    pub const SPEED_MAX_MPS: f64 = 70.0;
    /// About 2 g, either way.
    pub const ACCEL_ABS_MAX_MPS2: f64 = 20.0;
    /// Front-wheel angle, either way (about 69°).
    pub const STEER_ABS_MAX_RAD: f64 = 1.2;
    /// Reported vehicle length: (shortest, longest).
    pub const LENGTH_M: (f64, f64) = (1.0, 30.0);
    /// Reported vehicle width: (narrowest, widest).
    pub const WIDTH_M: (f64, f64) = (0.5, 4.0);
    /// A report older than a day is not a report of now.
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
        let params = VehicleParams::from_config(defaults).with_size(self.length_m, self.width_m);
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

    /// What the roadside unit keeps of a vehicle whose last report is this one once it has
    /// been silent for longer than `tick.drop_after_ms` (docs/MODEL.md §8; our choice).
    ///
    /// A vehicle without a valid decision brakes to stop before the conflict zone if it can
    /// (at most `safety.brake_mps2`, `safety.stop_margin_m` before the zone) and otherwise
    /// keeps its speed and leaves. For a little while after its last report it may still have
    /// applied a decision, so it surely stops only if it could stop after a response time
    /// `safety.response_time_s` at its reported acceleration plus a jerk-limited rise. Such
    /// a vehicle ends up standing before its stop line for as long as it stays silent, and
    /// no nearer than braking at b_max from its report would have put it: the ghost stands
    /// there, never ahead of the vehicle, so whoever keeps its distance to the ghost keeps it
    /// to the vehicle (and nobody kept behind it while it was stale is ahead of it). A vehicle
    /// that reported standing still stays where it is (even inside the zone). One that may
    /// keep its speed is kept as it is until it would have passed the zone; if it could have
    /// stopped before the zone, it is then either gone or standing before it.
    pub fn after_silence(&self, x: &Intersection, config: &Config) -> Silent {
        let Some(route) = x.route_index(&self.route) else {
            return Silent::Gone;
        };
        let r = &x.routes[route];
        let s = r
            .path
            .project(Vec2 {
                x: self.x_m,
                y: self.y_m,
            })
            .s_m;
        let v = self.speed_mps.max(0.0);
        let sc = &config.safety;
        // It stands no nearer than braking at b_max from its report would have put it (the
        // least the engine lets others assume while it is stale).
        let d_least = v * v / (2.0 * sc.rss_brake_max_mps2);
        let standing = if d_least < 1e-6 {
            VehicleReport {
                speed_mps: 0.0,
                accel_mps2: 0.0,
                ghost: true,
                ..self.clone()
            }
        } else {
            let p = r.path.point_at(s + d_least);
            VehicleReport {
                x_m: p.x,
                y_m: p.y,
                heading_rad: r.path.heading_at(s + d_least),
                speed_mps: 0.0,
                accel_mps2: 0.0,
                steer_rad: 0.0,
                ghost: true,
                ..self.clone()
            }
        };
        let rho = sc.response_time_s;
        let a_rise = self.accel_mps2 + config.limits.jerk_max_mps3 * rho;
        let room = r.cz_entry_s_m - sc.stop_margin_m - s;
        if v < STANDING_MPS || stop_distance(v, a_rise, rho, sc.brake_mps2) <= room {
            return Silent::Standing(standing);
        }
        let length = self.length_m.unwrap_or(config.vehicle.length_m);
        let to_clear = r.cz_exit_s_m + 0.5 * (length - config.vehicle.length_m).max(0.0) - s;
        if to_clear <= 0.0 {
            return Silent::Gone;
        }
        // Its last decisions may have slowed it before it went on at a constant speed.
        let v_low = v - config.safety.rss_brake_max_mps2 * rho;
        if v_low < STANDING_MPS {
            return Silent::Standing(standing);
        }
        Silent::Passing {
            clear_after_s: to_clear / v_low,
            then: (d_least <= room).then_some(standing),
        }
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
        field(
            id,
            "heading_rad",
            self.heading_rad,
            -h,
            h,
            "must be finite and within ±100 rad",
        )?;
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

#[cfg(test)]
mod tests {
    use super::*;

    fn at(x: &Intersection, route: &str, s_m: f64, speed_mps: f64) -> VehicleReport {
        let r = &x.routes[x.route_index(route).unwrap()];
        let p = r.path.point_at(s_m);
        VehicleReport {
            id: "G".into(),
            route: route.into(),
            x_m: p.x,
            y_m: p.y,
            heading_rad: r.path.heading_at(s_m),
            speed_mps,
            accel_mps2: 0.0,
            steer_rad: 0.0,
            kappa: 0.0,
            length_m: None,
            width_m: None,
            report_age_ms: 0.0,
            ghost: false,
        }
    }

    #[test]
    fn silent_vehicles_become_ghosts_pass_or_go() {
        let c = Config::default();
        let x = Intersection::from_config(&c).unwrap();
        let route = "M1-inside-left";
        let r = &x.routes[x.route_index(route).unwrap()];
        let drop = f64::from(c.tick.drop_after_ms);
        let keep = f64::from(c.tick.ghost_keep_ms);
        // Fresh enough: kept as reported.
        let far = at(&x, route, 10.0, 6.0);
        assert_eq!(retention(&far, drop, &x, &c), Retention::Report);
        // Far from the zone: a ghost until ghost_keep_ms, standing where braking at b_max
        // from its report would have put it (6²/16 m on).
        match retention(&far, drop + 1.0, &x, &c) {
            Retention::Ghost(g) => {
                assert!(g.ghost && g.speed_mps == 0.0 && g.report_age_ms == drop + 1.0);
                let expect = at(
                    &x,
                    route,
                    10.0 + 36.0 / (2.0 * c.safety.rss_brake_max_mps2),
                    0.0,
                );
                assert!((g.x_m - expect.x_m).abs() < 1e-9 && (g.y_m - expect.y_m).abs() < 1e-9);
            }
            other => panic!("{other:?}"),
        }
        assert_eq!(retention(&far, keep + 1.0, &x, &c), Retention::Remove);
        // Too close to stop: it keeps its speed through the zone, kept until it has passed
        // it (at the slowest its last decisions could leave it), then a ghost before the zone.
        let close = at(&x, route, r.cz_entry_s_m - 3.0, 4.0);
        let Silent::Passing {
            clear_after_s,
            then,
        } = close.after_silence(&x, &c)
        else {
            panic!("{:?}", close.after_silence(&x, &c));
        };
        let v_low = 4.0 - c.safety.rss_brake_max_mps2 * c.safety.response_time_s;
        assert!((clear_after_s - (r.cz_exit_s_m - (r.cz_entry_s_m - 3.0)) / v_low).abs() < 1e-9);
        assert!(
            then.is_some(),
            "braking at b_max it could still stop before the zone"
        );
        let t = clear_after_s * 1000.0;
        assert_eq!(
            retention(&close, t.max(drop + 1.0) - 1.0, &x, &c),
            Retention::Report
        );
        assert!(matches!(
            retention(&close, t + drop + 1.0, &x, &c),
            Retention::Ghost(_)
        ));
        // Closer still at speed: even braking at b_max it could not have stopped before the
        // zone, so once it would have passed, it is forgotten.
        let closer = at(&x, route, r.cz_entry_s_m - 3.0, 6.0);
        assert!(matches!(
            closer.after_silence(&x, &c),
            Silent::Passing { then: None, .. }
        ));
        // Inside the zone and moving: kept until it has passed, then forgotten.
        let inside = at(&x, route, r.cz_entry_s_m + 2.0, 6.0);
        assert!(matches!(
            inside.after_silence(&x, &c),
            Silent::Passing { then: None, .. }
        ));
        // Standing inside the zone: a ghost where it stands.
        let stuck = at(&x, route, r.cz_entry_s_m + 2.0, 0.0);
        assert!(matches!(stuck.after_silence(&x, &c), Silent::Standing(_)));
        // Past the zone: nothing to keep.
        let gone = at(&x, route, r.cz_exit_s_m + 1.0, 6.0);
        assert_eq!(gone.after_silence(&x, &c), Silent::Gone);
        // ghost_keep_ms = 0 turns ghosts off.
        let mut off = c.clone();
        off.tick.ghost_keep_ms = 0;
        assert_eq!(retention(&far, drop + 1.0, &x, &off), Retention::Remove);
    }

    #[test]
    fn stale_reports_are_not_dead_reckoned() {
        assert_eq!(reckoning_horizon_s(250.0, 300), 0.25);
        assert_eq!(reckoning_horizon_s(301.0, 300), 0.0);
    }
}
