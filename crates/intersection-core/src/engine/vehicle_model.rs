//! The single-track kinematic model of the paper (eq. 1), used both to predict states inside the
//! engine and to move vehicles in the simulator and the load generator.
//!
//! State x = [v, φ, X, Y] (X, Y the centre of gravity), control u = [a, δ];
//! β = atan(l_r/(l_f + l_r)·tan δ), v̇ = a, φ̇ = v·tan β / l_r, Ẋ = v·cos(φ+β)/cos β,
//! Ẏ = v·sin(φ+β)/cos β. With u held constant the model integrates in closed form: the centre
//! of gravity moves on a circle of curvature sin β / l_r, and the heading turns by
//! tan β / l_r per metre of longitudinal travel. Speed is clipped to [0, v_max].

use super::geometry::footprint::Body;
use super::geometry::path::path_slip_rad;
use super::geometry::Vec2;
use crate::config::VehicleConfig;
use serde::{Deserialize, Serialize};

/// Geometry of one vehicle.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct VehicleParams {
    /// Centre of gravity to front axle, l_f.
    pub front_axle_m: f64,
    /// Centre of gravity to rear axle, l_r.
    pub rear_axle_m: f64,
    pub length_m: f64,
    pub width_m: f64,
}

impl VehicleParams {
    /// The configured vehicle (`[vehicle]`): the one way every layer makes a vehicle's
    /// geometry from the configuration.
    pub fn from_config(config: &VehicleConfig) -> VehicleParams {
        VehicleParams {
            front_axle_m: config.front_axle_m,
            rear_axle_m: config.rear_axle_m,
            length_m: config.length_m,
            width_m: config.width_m,
        }
    }

    /// The same vehicle with the length and width a report gives, where it gives them.
    pub fn with_size(self, length_m: Option<f64>, width_m: Option<f64>) -> VehicleParams {
        VehicleParams {
            length_m: length_m.unwrap_or(self.length_m),
            width_m: width_m.unwrap_or(self.width_m),
            ..self
        }
    }

    /// Its body as the geometry draws it (footprint and centre of gravity).
    pub fn body(&self) -> Body {
        Body {
            length_m: self.length_m,
            width_m: self.width_m,
            rear_axle_m: self.rear_axle_m,
        }
    }

    /// The distance between the axles (l_f + l_r).
    pub fn wheelbase_m(&self) -> f64 {
        self.front_axle_m + self.rear_axle_m
    }

    /// Side-slip angle β at the centre of gravity for a steering angle.
    pub fn slip_angle(&self, steer_rad: f64) -> f64 {
        (self.rear_axle_m / self.wheelbase_m() * steer_rad.tan()).atan()
    }

    /// The steering angle whose steady path curvature (at the centre of gravity) is `curvature`.
    pub fn steer_for_curvature(&self, curvature_per_m: f64) -> f64 {
        let beta = path_slip_rad(curvature_per_m, self.rear_axle_m);
        (beta.tan() * self.wheelbase_m() / self.rear_axle_m).atan()
    }
}

/// Kinematic state of one vehicle.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct State {
    pub x_m: f64,
    pub y_m: f64,
    pub heading_rad: f64,
    pub speed_mps: f64,
}

impl State {
    /// The centre of gravity.
    pub fn position(&self) -> Vec2 {
        Vec2::new(self.x_m, self.y_m)
    }
}

/// The time derivative of eq. 1 (for reference and tests; prediction uses [`advance`]).
pub fn derivative(p: &VehicleParams, s: &State, accel_mps2: f64, steer_rad: f64) -> [f64; 4] {
    let beta = p.slip_angle(steer_rad);
    let v = s.speed_mps;
    [
        accel_mps2,
        v * beta.tan() / p.rear_axle_m,
        v * (s.heading_rad + beta).cos() / beta.cos(),
        v * (s.heading_rad + beta).sin() / beta.cos(),
    ]
}

/// Longitudinal distance travelled in `dt` from speed `v0` at constant `accel`, with the speed
/// clipped to [0, v_max]; returns (distance, final speed).
pub fn travel(v0: f64, accel: f64, dt: f64, v_max: f64) -> (f64, f64) {
    let v0 = v0.clamp(0.0, v_max);
    if accel > 0.0 {
        let t_sat = (v_max - v0) / accel;
        if t_sat >= dt {
            (v0 * dt + 0.5 * accel * dt * dt, v0 + accel * dt)
        } else {
            (
                v0 * t_sat + 0.5 * accel * t_sat * t_sat + v_max * (dt - t_sat),
                v_max,
            )
        }
    } else if accel < 0.0 {
        let t_stop = v0 / -accel;
        if t_stop >= dt {
            (v0 * dt + 0.5 * accel * dt * dt, v0 + accel * dt)
        } else {
            (v0 * v0 / (-2.0 * accel), 0.0)
        }
    } else {
        (v0 * dt, v0)
    }
}

/// The state after `dt` seconds of constant control, exactly.
pub fn advance(
    p: &VehicleParams,
    s: &State,
    accel_mps2: f64,
    steer_rad: f64,
    dt: f64,
    v_max: f64,
) -> State {
    let (dist, v1) = travel(s.speed_mps, accel_mps2, dt, v_max);
    let beta = p.slip_angle(steer_rad);
    let turn = dist * beta.tan() / p.rear_axle_m;
    let theta0 = s.heading_rad + beta;
    let (dx, dy) = if turn.abs() < 1e-9 {
        let arc = dist / beta.cos();
        (arc * theta0.cos(), arc * theta0.sin())
    } else {
        let k = beta.sin() / p.rear_axle_m;
        (
            ((theta0 + turn).sin() - theta0.sin()) / k,
            (theta0.cos() - (theta0 + turn).cos()) / k,
        )
    };
    State {
        x_m: s.x_m + dx,
        y_m: s.y_m + dy,
        heading_rad: s.heading_rad + turn,
        speed_mps: v1,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn car() -> VehicleParams {
        VehicleParams {
            front_axle_m: 1.35,
            rear_axle_m: 1.35,
            length_m: 4.5,
            width_m: 1.8,
        }
    }

    fn rk4(p: &VehicleParams, s: State, a: f64, d: f64, dt: f64, steps: usize) -> State {
        let h = dt / steps as f64;
        let mut x = [s.speed_mps, s.heading_rad, s.x_m, s.y_m];
        let f = |x: &[f64; 4]| {
            derivative(
                p,
                &State {
                    x_m: x[2],
                    y_m: x[3],
                    heading_rad: x[1],
                    speed_mps: x[0],
                },
                a,
                d,
            )
        };
        for _ in 0..steps {
            let k1 = f(&x);
            let x2 = std::array::from_fn(|i| x[i] + 0.5 * h * k1[i]);
            let k2 = f(&x2);
            let x3 = std::array::from_fn(|i| x[i] + 0.5 * h * k2[i]);
            let k3 = f(&x3);
            let x4 = std::array::from_fn(|i| x[i] + h * k3[i]);
            let k4 = f(&x4);
            for i in 0..4 {
                x[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
            }
        }
        State {
            x_m: x[2],
            y_m: x[3],
            heading_rad: x[1],
            speed_mps: x[0],
        }
    }

    #[test]
    fn closed_form_matches_integration() {
        let p = car();
        let s = State {
            x_m: -10.0,
            y_m: -2.0,
            heading_rad: 0.3,
            speed_mps: 5.0,
        };
        for (a, d) in [(0.5, 0.2), (-1.0, -0.25), (0.0, 0.0), (1.5, 0.05)] {
            let e = advance(&p, &s, a, d, 1.0, 100.0);
            let r = rk4(&p, s, a, d, 1.0, 2000);
            assert!(
                (e.x_m - r.x_m).abs() < 1e-8,
                "x {a} {d}: {} vs {}",
                e.x_m,
                r.x_m
            );
            assert!((e.y_m - r.y_m).abs() < 1e-8);
            assert!((e.heading_rad - r.heading_rad).abs() < 1e-9);
            assert!((e.speed_mps - r.speed_mps).abs() < 1e-9);
        }
    }

    #[test]
    fn speed_is_clipped() {
        assert_eq!(
            travel(7.5, 2.0, 1.0, 8.0),
            (7.5 * 0.25 + 0.0625 + 8.0 * 0.75, 8.0)
        );
        let (d, v) = travel(1.0, -4.0, 1.0, 8.0);
        assert_eq!(v, 0.0);
        assert!((d - 0.125).abs() < 1e-12);
    }

    #[test]
    fn steer_for_curvature_inverts_the_model() {
        let p = car();
        let d = p.steer_for_curvature(0.1);
        let s = State {
            x_m: 0.0,
            y_m: 0.0,
            heading_rad: 0.0,
            speed_mps: 1.0,
        };
        // After a quarter circle of radius 10 the heading has turned by π/2.
        let arc_len = 10.0 * std::f64::consts::FRAC_PI_2;
        let beta = p.slip_angle(d);
        let e = advance(&p, &s, 0.0, d, arc_len * beta.cos(), 100.0);
        assert!((e.heading_rad - std::f64::consts::FRAC_PI_2).abs() < 1e-9);
    }
}
