//! The commands the engine falls back on when the game offers none it can use (docs/MODEL.md §6,
//! last step of the fallback chain): stop before the conflict zone if that is still possible,
//! otherwise keep speed and leave; brake when the leader is too close. Steering keeps the lane.
//!
//! These commands respect the same hard boxes as the game's decisions (acceleration, jerk,
//! steering with the side-slip bound). The safety supervisor of docs/MODEL.md §8 is a separate layer.

use super::best_response::Violation;
use super::cost::Agent;
use super::geometry::{Intersection, Path, VehicleClass};
use super::vehicle_model::VehicleParams;
use crate::config::Config;

/// A steering angle that follows the route: the path's curvature at the foot point as
/// feed-forward, plus feedback on the lateral and yaw error (docs/MODEL.md §6.5). The yaw error
/// is against the yaw of a vehicle that tracks the path exactly (`Projection::yaw_error_rad`),
/// so the feed-forward alone holds an arc. The one copy of the law: the engine's safe commands
/// use it, and so does a simulated vehicle steering itself when it has no valid decision
/// (`traffic::SimVehicle`). Unclamped.
pub fn lane_keeping(
    params: &VehicleParams,
    path: &Path,
    s_m: f64,
    lateral_m: f64,
    yaw_err_rad: f64,
) -> f64 {
    const LATERAL_GAIN_PER_M: f64 = 0.15;
    const HEADING_GAIN: f64 = 1.0;
    let ff = params.steer_for_curvature(path.curvature_at(s_m));
    ff - LATERAL_GAIN_PER_M * lateral_m - HEADING_GAIN * yaw_err_rad
}

/// The lane-keeping steer of agent `a`, within its steering box.
pub fn lane_keeping_steer(x: &Intersection, a: &Agent) -> f64 {
    lane_keeping_steer_ahead(x, a, 0.0)
}

/// The lane-keeping steer of agent `a` as if it had gone `ahead_m` further along its path,
/// keeping its lateral and yaw error: for a vehicle whose report is stale, and so not
/// dead-reckoned, the steer for where it has most likely got to. A vehicle that went stale
/// at the start of a turn is steered onto the arc, not along the straight it last reported
/// from. Within its steering box.
pub fn lane_keeping_steer_ahead(x: &Intersection, a: &Agent, ahead_m: f64) -> f64 {
    let path = &x.routes[a.route].path;
    let s_m = a.s_m + ahead_m.max(0.0);
    let steer = lane_keeping(&a.params, path, s_m, a.lateral_m, a.heading_err_rad);
    steer.clamp(a.steer_box.0, a.steer_box.1)
}

/// The acceleration of a safe command for agent `i`.
pub fn safe_accel(
    config: &Config,
    x: &Intersection,
    agents: &[Agent],
    i: usize,
    violation: &Violation,
) -> f64 {
    let a = &agents[i];
    let v = a.state.speed_mps;
    let brake = config.safety.brake_mps2;
    let mut desired = 0.0;
    if a.class == VehicleClass::RV {
        let route = &x.routes[a.route];
        let room = route.cz_entry_s_m - config.safety.stop_margin_m - a.s_m;
        if room > 0.0 {
            let needed = v * v / (2.0 * room);
            // Stop if the hardest braking allowed can still do it; otherwise go through.
            if needed <= config.limits.accel_max_mps2 {
                desired = -needed;
            }
        }
    }
    if violation.ttc > 0.0 {
        desired = desired.min(-brake);
    }
    desired.clamp(a.accel_box.0, a.accel_box.1)
}
