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

/// Distance covered in `t` from speed `v` accelerating at `a` ≥ 0, the speed capped at
/// `v_max`.
pub fn distance_up_to(v: f64, a: f64, v_max: f64, t: f64) -> f64 {
    let t_up = if a > 0.0 {
        ((v_max - v) / a).clamp(0.0, t)
    } else {
        0.0
    };
    v * t_up + 0.5 * a * t_up * t_up + (v + a * t_up).min(v_max) * (t - t_up)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn distance_up_to_is_the_inverse_of_time_to_travel() {
        // From 4 m/s at 2 m/s²: 12 m to reach 8 m/s in 2 s, then 8 m in the third second.
        assert!((distance_up_to(4.0, 2.0, 8.0, 3.0) - 20.0).abs() < 1e-12);
        let mut checked = 0;
        for v in [0.0, 3.0, 8.0] {
            for a in [0.0, 1.0, 2.0] {
                for t in [0.5, 2.0, 6.0] {
                    let d = distance_up_to(v, a, 8.0, t);
                    if d > 0.0 {
                        let back = time_to_travel(d, v, a, 8.0, 0.0);
                        assert!((back - t).abs() < 1e-9, "v {v} a {a} t {t}: {back}");
                        checked += 1;
                    }
                }
            }
        }
        assert_eq!(checked, 24);
    }
}
