//! Longitudinal kinematics at constant acceleration: stopping distance after a response time,
//! time to cover a distance within speed bounds, distance covered in a time. Free functions of
//! numbers, below every stage of the tick: the snapshot rules (stage 1), the slots (stage 5)
//! and the supervisor (stage 6) all use them, so they live under none of those stages.

/// Distance to stand still from speed `v` when `a` is applied for `rho` seconds and then the
/// vehicle brakes at `b`.
pub fn stop_distance(v: f64, a: f64, rho: f64, b: f64) -> f64 {
    let v = v.max(0.0);
    let v_end = v + a * rho;
    if v_end <= 0.0 {
        // Stands still within the response time.
        if a < 0.0 {
            v * v / (-2.0 * a)
        } else {
            0.0
        }
    } else {
        v * rho + 0.5 * a * rho * rho + v_end * v_end / (2.0 * b)
    }
}

/// Time to cover `d` metres from speed `v` at constant `a`, with the speed kept in
/// [`floor`, `v_max`]; infinite if the vehicle stops first.
pub fn time_to_travel(d: f64, v: f64, a: f64, v_max: f64, floor: f64) -> f64 {
    if d <= 0.0 {
        return 0.0;
    }
    let v = v.clamp(0.0, v_max);
    // Phase 1: accelerate or brake towards the bound the acceleration points at.
    let bound = if a > 0.0 { v_max } else { floor.min(v) };
    if a == 0.0 || (a > 0.0 && v >= v_max) || (a < 0.0 && v <= bound) {
        return if v > 0.0 { d / v } else { f64::INFINITY };
    }
    let t_b = (bound - v) / a;
    let d_b = v * t_b + 0.5 * a * t_b * t_b;
    if d_b >= d {
        // Reached within phase 1: solve ½at² + vt − d = 0.
        let disc = v * v + 2.0 * a * d;
        if disc < 0.0 {
            return f64::INFINITY;
        }
        return (-v + disc.sqrt()) / a;
    }
    if bound <= 0.0 {
        return f64::INFINITY;
    }
    t_b + (d - d_b) / bound
}

/// Distance covered in `t` from speed `v` at constant `a`, stopping at zero speed.
pub fn distance_during(v: f64, a: f64, t: f64) -> f64 {
    let v = v.max(0.0);
    if a < 0.0 && v + a * t < 0.0 {
        v * v / (-2.0 * a)
    } else {
        v * t + 0.5 * a * t * t
    }
}
