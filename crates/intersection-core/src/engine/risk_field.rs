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

/// One vehicle's risk field, frozen at a state.
#[derive(Debug, Clone, Copy)]
pub struct RiskField {
    rear_axle: Vec2,
    heading: f64,
    curvature: f64,
    reach_m: f64,
    height: f64,
    sigma_slope: f64,
    sigma0: f64,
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
        RiskField {
            rear_axle: state.position().minus(dir.scale(params.rear_axle_m)),
            heading: state.heading_rad,
            curvature: steer_rad.tan() / params.wheelbase_m(),
            reach_m: state.speed_mps * cfg.prediction_time_s,
            height: cfg.height_coefficient * kappa.exp(),
            sigma_slope: cfg.widening_slope + cfg.widening_steer_gain_per_rad * steer_rad.abs(),
            sigma0: params.width_m / 4.0,
        }
    }

    /// Γ at point `p`.
    pub fn at(&self, p: Vec2) -> f64 {
        let dir = Vec2::from_heading(self.heading);
        let rel = p.minus(self.rear_axle);
        let (s, dist) = if self.curvature.abs() < 1e-6 {
            (rel.dot(dir), dir.cross(rel).abs())
        } else {
            let r = 1.0 / self.curvature; // signed: positive to the left
            let centre = self.rear_axle.plus(dir.left().scale(r));
            let radial = p.minus(centre);
            let dist = (radial.norm() - r.abs()).abs();
            // Angle travelled around the centre from G_r in the direction of motion.
            let start = self.rear_axle.minus(centre).angle();
            let mut turned = self.curvature.signum() * (radial.angle() - start);
            turned = turned.rem_euclid(2.0 * std::f64::consts::PI);
            (turned * r.abs(), dist)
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

    fn setup(steer: f64) -> (RiskConfig, RiskField) {
        let c = Config::default();
        let p = VehicleParams {
            front_axle_m: 1.35,
            rear_axle_m: 1.35,
            length_m: 4.5,
            width_m: 1.8,
        };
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
    fn gate_switches_on_about_three_seconds_ahead() {
        let (c, f) = setup(0.0);
        // On the path, the field exceeds Γ0 while s < v·t_p − sqrt(Γ0/a0).
        let edge = 17.5 - (c.gamma_safe / c.height_coefficient).sqrt();
        assert!(f.at(Vec2::new(-1.35 + edge - 0.01, 0.0)) > c.gamma_safe);
        assert!(f.at(Vec2::new(-1.35 + edge + 0.01, 0.0)) < c.gamma_safe);
        assert!((edge / 5.0 - 2.71).abs() < 0.01);
    }
}
