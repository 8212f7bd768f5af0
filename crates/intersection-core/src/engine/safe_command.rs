//! The commands the engine falls back on when the game offers none it can use (docs/MODEL.md §6,
//! last step of the fallback chain): stop before the conflict zone if that is still possible,
//! otherwise keep speed and leave; brake when the leader is too close. Steering keeps the lane.
//!
//! These commands respect the same hard boxes as the game's decisions (acceleration, jerk,
//! steering with the side-slip bound). The safety supervisor of docs/MODEL.md §8 is a separate layer.

use super::best_response::Violation;
use super::cost::Agent;
use super::geometry::{Intersection, VehicleClass};
use crate::config::Config;

/// A steering angle that follows the route: the curvature a short distance ahead as
/// feed-forward, plus feedback on the lateral and heading error.
pub fn lane_keeping_steer(x: &Intersection, a: &Agent) -> f64 {
    const PREVIEW_S: f64 = 0.3;
    const LATERAL_GAIN_PER_M: f64 = 0.15;
    const HEADING_GAIN: f64 = 1.0;
    let path = &x.routes[a.route].path;
    let ahead = a.s_m + a.state.speed_mps * PREVIEW_S;
    let ff = a.params.steer_for_curvature(path.curvature_at(ahead));
    let steer = ff - LATERAL_GAIN_PER_M * a.lateral_m - HEADING_GAIN * a.heading_err_rad;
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
