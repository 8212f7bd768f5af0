//! Simulated vehicles: how a vehicle moves under the decisions it receives, and the report it
//! sends. The one copy of vehicle behaviour that the benchmark, the simulator and the load
//! generator share.

use crate::engine::geometry::footprint::Footprint;
use crate::engine::geometry::Vec2;
use crate::engine::safe_command::lane_keeping;
use crate::engine::vehicle_model::{advance, State, VehicleParams};
use crate::engine::{Decision, Intersection, VehicleReport};

/// One simulated vehicle.
#[derive(Debug, Clone, PartialEq)]
pub struct SimVehicle {
    pub id: String,
    pub route: usize,
    pub params: VehicleParams,
    pub state: State,
    pub kappa: f64,
    /// The command being applied.
    pub accel_mps2: f64,
    pub steer_rad: f64,
    /// The expiry rule's choice, made once when the decision ran out: stop before the
    /// conflict zone (`true`) or keep the speed and leave; cleared by the next valid decision.
    pub expiry_stops: Option<bool>,
}

impl SimVehicle {
    /// A vehicle on the centreline of `route` at arc length `s_m`, heading along the route.
    pub fn on_route(
        id: String,
        x: &Intersection,
        route: usize,
        s_m: f64,
        speed_mps: f64,
        kappa: f64,
        params: VehicleParams,
    ) -> SimVehicle {
        let path = &x.routes[route].path;
        let p = path.point_at(s_m);
        SimVehicle {
            id,
            route,
            params,
            state: State {
                x_m: p.x,
                y_m: p.y,
                heading_rad: path.heading_at(s_m),
                speed_mps,
            },
            kappa,
            accel_mps2: 0.0,
            steer_rad: 0.0,
            expiry_stops: None,
        }
    }

    /// Takes a new decision as the command to apply.
    pub fn apply(&mut self, d: &Decision) {
        self.accel_mps2 = d.accel_mps2;
        self.steer_rad = d.steer_rad;
    }

    /// Moves the vehicle by `dt` under its current command (exact for a constant command).
    pub fn advance(&mut self, dt_s: f64, speed_max_mps: f64) {
        self.state = advance(
            &self.params,
            &self.state,
            self.accel_mps2,
            self.steer_rad,
            dt_s,
            speed_max_mps,
        );
    }

    /// The centre of gravity.
    pub fn position(&self) -> Vec2 {
        self.state.position()
    }

    /// Its footprint where it is: the rectangle the collision checks and the body-based PET
    /// test against each other's.
    pub fn footprint(&self) -> Footprint {
        (
            self.position(),
            self.state.heading_rad,
            self.params.length_m,
            self.params.width_m,
        )
    }

    /// Arc length along the vehicle's route.
    pub fn route_s_m(&self, x: &Intersection) -> f64 {
        x.routes[self.route].path.project(self.position()).s_m
    }

    /// The report the vehicle would send now.
    pub fn report(&self, x: &Intersection, report_age_ms: f64) -> VehicleReport {
        VehicleReport {
            id: self.id.clone(),
            route: x.routes[self.route].id.clone(),
            x_m: self.state.x_m,
            y_m: self.state.y_m,
            heading_rad: self.state.heading_rad,
            speed_mps: self.state.speed_mps,
            accel_mps2: self.accel_mps2,
            steer_rad: self.steer_rad,
            kappa: self.kappa,
            length_m: Some(self.params.length_m),
            width_m: Some(self.params.width_m),
            report_age_ms,
            ghost: false,
        }
    }
}

/// A small deterministic pseudo-random generator (SplitMix64) for seeded traffic.
#[derive(Debug, Clone)]
pub struct SplitMix64(u64);

impl SplitMix64 {
    /// A generator started from `seed`.
    pub fn new(seed: u64) -> Self {
        SplitMix64(seed)
    }
    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in [lo, hi).
    pub fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        let unit = (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
        lo + (hi - lo) * unit
    }
}

/// A decision as a vehicle holds it: the command and until when it may be applied.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HeldDecision {
    pub accel_mps2: f64,
    pub steer_rad: f64,
    /// Time (s, on the vehicle's clock) after which the decision has expired.
    pub valid_until_s: f64,
}

/// How hard the expiry rule may brake, and the margin it stops before the conflict zone.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExpiryRule {
    pub brake_max_mps2: f64,
    pub stop_margin_m: f64,
}

impl SimVehicle {
    /// A steering angle that follows the route (the vehicle's own lane keeping, used when it
    /// has no valid decision): the engine's law (`engine::safe_command::lane_keeping`) on the
    /// vehicle's true state, within its own steering stop.
    pub fn lane_keeping_steer(&self, x: &Intersection) -> f64 {
        let path = &x.routes[self.route].path;
        let pr = path.project(self.position());
        let yaw_err = pr.yaw_error_rad(self.state.heading_rad, self.params.rear_axle_m);
        lane_keeping(&self.params, path, pr.s_m, pr.lateral_m, yaw_err).clamp(-0.5, 0.5)
    }

    /// The command the vehicle applies at `now_s`: its decision while valid, otherwise the rule
    /// every client follows (docs/MODEL.md §8.6): brake to stop before the conflict zone, or, if
    /// already inside it (or too close to stop), keep speed and leave. The choice is made once,
    /// when the decision runs out: a vehicle that chose to stop keeps braking to its stop line
    /// (harder than `brake_max_mps2` if rounding asks for it), rather than giving up short of
    /// the line and rolling into the zone.
    pub fn control(
        &mut self,
        now_s: f64,
        held: Option<&HeldDecision>,
        x: &Intersection,
        rule: &ExpiryRule,
    ) {
        match held {
            Some(d) if now_s <= d.valid_until_s => {
                self.accel_mps2 = d.accel_mps2;
                self.steer_rad = d.steer_rad;
                self.expiry_stops = None;
            }
            _ => {
                self.steer_rad = self.lane_keeping_steer(x);
                let route = &x.routes[self.route];
                let s = self.route_s_m(x);
                let room = route.cz_entry_s_m - rule.stop_margin_m - s;
                let v = self.state.speed_mps;
                let stops = *self
                    .expiry_stops
                    .get_or_insert(room > 0.0 && v * v / (2.0 * room) <= rule.brake_max_mps2);
                self.accel_mps2 = if stops && v > 0.0 {
                    if room > 0.01 {
                        -(v * v / (2.0 * room)).max(0.5)
                    } else {
                        -2.0 * rule.brake_max_mps2
                    }
                } else {
                    0.0
                };
            }
        }
    }
}
