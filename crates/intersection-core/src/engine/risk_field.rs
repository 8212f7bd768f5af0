//! The driving risk field (paper eqs. 2–6, after Kolekar et al. 2020) and the weight gates of
//! eq. 19 built on it.
//!
//! The field of a vehicle lies along its predicted path: the circle through the rear axle G_r
//! with curvature ρ = tan δ / l (a line when ρ is tiny). At a point P at distance `dist` from the
//! path and arc length `s` along it, Γ = Λ·exp(−dist²/(2σ²)), Λ = a·(s − v·t_p)² for
//! 0 ≤ s ≤ v·t_p (else 0), a = a0·e^κ, σ = (b + c·|δ|)·s + W/4.
//!
//! Sign convention: headings and steering are counter-clockwise positive, so a positive ρ puts
//! the turning centre on the vehicle's left (the paper's eq. 3b draws it on the right, with the
//! opposite sign of δ).

use super::geometry::Vec2;
use super::vehicle_model::{State, VehicleParams};
use crate::config::RiskConfig;

/// One vehicle's risk field, frozen at a state. The path's frame (direction, and for a turn
/// its centre and the angle of G_r around it) is computed once here, not at every point: the
/// gates evaluate the field at some thousands of points a tick.
#[derive(Debug, Clone, Copy)]
pub struct RiskField {
    rear_axle: Vec2,
    dir: Vec2,
    curvature: f64,
    /// The turning circle, when the path is not a line.
    arc: Option<Arc>,
    reach_m: f64,
    height: f64,
    sigma_slope: f64,
    sigma0: f64,
    /// γ_0, and the distance from G_r beyond which Γ ≤ γ_0 everywhere (None: nowhere above).
    gamma_safe: f64,
    gate_radius_m: Option<f64>,
}

/// The turning circle of a field whose path curves.
#[derive(Debug, Clone, Copy)]
struct Arc {
    centre: Vec2,
    radius_m: f64,
    /// The angle of G_r seen from the centre.
    start_rad: f64,
}

impl RiskField {
    /// The field of a vehicle in `state` with steering `steer_rad` and aggressiveness `kappa`.
    pub fn new(
        cfg: &RiskConfig,
        params: &VehicleParams,
        state: &State,
        steer_rad: f64,
        kappa: f64,
    ) -> RiskField {
        let dir = Vec2::from_heading(state.heading_rad);
        let rear_axle = state.position().minus(dir.scale(params.rear_axle_m));
        let curvature = steer_rad.tan() / params.wheelbase_m();
        let arc = (curvature.abs() >= 1e-6).then(|| {
            let r = 1.0 / curvature; // signed: positive to the left
            let centre = rear_axle.plus(dir.left().scale(r));
            Arc {
                centre,
                radius_m: r.abs(),
                start_rad: rear_axle.minus(centre).angle(),
            }
        });
        let mut field = RiskField {
            rear_axle,
            dir,
            curvature,
            arc,
            reach_m: state.speed_mps * cfg.prediction_time_s,
            height: cfg.height_coefficient * kappa.exp(),
            sigma_slope: cfg.widening_slope + cfg.widening_steer_gain_per_rad * steer_rad.abs(),
            sigma0: params.width_m / 4.0,
            gamma_safe: cfg.gamma_safe,
            gate_radius_m: None,
        };
        field.gate_radius_m = field.radius_above(cfg.gamma_safe);
        field
    }

    /// A distance from G_r beyond which Γ ≤ `gamma` at every point, or None if Γ ≤ `gamma`
    /// everywhere. Γ is at most Λ_max·exp(−dist²/(2σ_max²)), with Λ_max = a·(v·t_p)² and
    /// σ_max the larger |σ| of the two ends of the reach, so above `gamma` needs dist < D =
    /// σ_max·√(2·ln(Λ_max/γ)); and a point at arc length s ≤ v·t_p and dist from the path
    /// lies within s + dist of G_r. The bound is widened a little for rounding.
    fn radius_above(&self, gamma: f64) -> Option<f64> {
        let lambda_max = self.height * self.reach_m * self.reach_m;
        if gamma <= 0.0 || !lambda_max.is_finite() {
            return Some(f64::INFINITY);
        }
        if lambda_max <= gamma {
            return None;
        }
        let sigma_max = self
            .sigma0
            .abs()
            .max((self.sigma_slope * self.reach_m + self.sigma0).abs());
        let lateral = sigma_max * (2.0 * (lambda_max / gamma).ln()).sqrt();
        Some((self.reach_m + lateral) * (1.0 + 1e-9) + 1e-6)
    }

    /// Whether Γ at `p` exceeds γ_0 (the gate's test, eq. 19). The same answer as
    /// `at(p) > γ_0`, without evaluating the field at points too far from it to reach γ_0.
    pub fn above_gate(&self, p: Vec2) -> bool {
        let Some(radius) = self.gate_radius_m else {
            return false;
        };
        let rel = p.minus(self.rear_axle);
        if rel.dot(rel) > radius * radius {
            return false;
        }
        self.at(p) > self.gamma_safe
    }

    /// Γ at point `p`.
    pub fn at(&self, p: Vec2) -> f64 {
        let (s, dist) = match self.arc {
            None => {
                let rel = p.minus(self.rear_axle);
                (rel.dot(self.dir), self.dir.cross(rel).abs())
            }
            Some(arc) => {
                let radial = p.minus(arc.centre);
                let dist = (radial.norm() - arc.radius_m).abs();
                // Angle travelled around the centre from G_r in the direction of motion.
                let mut turned = self.curvature.signum() * (radial.angle() - arc.start_rad);
                turned = turned.rem_euclid(2.0 * std::f64::consts::PI);
                (turned * arc.radius_m, dist)
            }
        };
        if s < 0.0 || s > self.reach_m {
            return 0.0;
        }
        let lambda = self.height * (s - self.reach_m).powi(2);
        let sigma = self.sigma_slope * s + self.sigma0;
        lambda * (-(dist * dist) / (2.0 * sigma * sigma)).exp()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;

    /// The tests' vehicle: 2.7 m wheelbase, 4.5 × 1.8 m.
    const PARAMS: VehicleParams = VehicleParams {
        front_axle_m: 1.35,
        rear_axle_m: 1.35,
        length_m: 4.5,
        width_m: 1.8,
    };

    fn setup(steer: f64) -> (RiskConfig, RiskField) {
        let c = Config::default();
        let p = PARAMS;
        let s = State {
            x_m: 0.0,
            y_m: 0.0,
            heading_rad: 0.0,
            speed_mps: 5.0,
        };
        let f = RiskField::new(&c.risk, &p, &s, steer, 0.0);
        (c.risk, f)
    }

    #[test]
    fn straight_field_by_hand() {
        let (_, f) = setup(0.0);
        // Rear axle at (-1.35, 0); point 10 m ahead of it on the path: s = 10, dist = 0.
        // Λ = 0.0064 · (10 − 17.5)² = 0.36.
        let v = f.at(Vec2::new(8.65, 0.0));
        assert!((v - 0.36).abs() < 1e-12, "{v}");
        // 0.5 m to the side: σ = 0.001·10 + 0.45 = 0.46; Γ = 0.36·exp(−0.25/(2·0.2116)).
        let v = f.at(Vec2::new(8.65, 0.5));
        let want = 0.36 * (-0.25f64 / (2.0 * 0.46 * 0.46)).exp();
        assert!((v - want).abs() < 1e-12, "{v} vs {want}");
        // Behind the vehicle and beyond the reach: zero.
        assert_eq!(f.at(Vec2::new(-5.0, 0.0)), 0.0);
        assert_eq!(f.at(Vec2::new(20.0, 0.0)), 0.0);
    }

    #[test]
    fn turning_field_follows_the_arc() {
        let steer: f64 = 0.2;
        let (_, f) = setup(steer);
        let r = 2.7 / steer.tan();
        // Quarter way round the circle centred at (−1.35, r): s = r·π/4 (< reach for this r).
        let ang = std::f64::consts::FRAC_PI_4;
        let p = Vec2::new(-1.35 + r * ang.sin(), r - r * ang.cos());
        let s = r * ang;
        let want = 0.0064 * (s - 17.5).powi(2);
        assert!((f.at(p) - want).abs() < 1e-9, "{} vs {want}", f.at(p));
    }

    #[test]
    fn the_gate_test_agrees_with_the_field_and_skips_far_points() {
        let c = Config::default();
        let (mut checked, mut above, mut skipped) = (0, 0, 0);
        for (speed, steer, kappa) in [(5.0, 0.0, 0.0), (8.0, 0.2, 0.6), (3.0, -0.4, 1.0)] {
            let s = State {
                x_m: 1.0,
                y_m: -2.0,
                heading_rad: 0.7,
                speed_mps: speed,
            };
            let f = RiskField::new(&c.risk, &PARAMS, &s, steer, kappa);
            let radius = f.gate_radius_m.expect("these fields reach above γ_0");
            for ix in -60..=60 {
                for iy in -60..=60 {
                    let q = Vec2::new(0.5 * ix as f64, 0.5 * iy as f64);
                    assert_eq!(f.above_gate(q), f.at(q) > c.risk.gamma_safe, "{q:?}");
                    checked += 1;
                    above += usize::from(f.above_gate(q));
                    skipped += usize::from(q.minus(f.rear_axle).norm() > radius);
                }
            }
        }
        assert_eq!(checked, 3 * 121 * 121);
        assert!(above > 100, "{above} points above γ_0");
        assert!(skipped > checked / 4, "{skipped} of {checked} skipped");
    }

    #[test]
    fn gate_switches_on_about_three_seconds_ahead() {
        let (c, f) = setup(0.0);
        // On the path, the field exceeds Γ0 while s < v·t_p − sqrt(Γ0/a0).
        let edge = 17.5 - (c.gamma_safe / c.height_coefficient).sqrt();
        assert!(f.at(Vec2::new(-1.35 + edge - 0.01, 0.0)) > c.gamma_safe);
        assert!(f.at(Vec2::new(-1.35 + edge + 0.01, 0.0)) < c.gamma_safe);
        assert!((edge / 5.0 - 2.71).abs() < 0.01);
    }
}
