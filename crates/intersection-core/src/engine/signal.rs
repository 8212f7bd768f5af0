//! The `signal` baseline: a fixed-time traffic light on the same intersection
//! (docs/BASELINES.md).
//!
//! **Phase plan: split phasing**, one approach at a time, in arm order. The inside lane carries
//! both the left turn and the straight movement, so a protected left beside the opposing
//! through traffic would need its own lane; with one approach at a time no two conflicting
//! movements ever have green together (checked against the computed conflict points at
//! start-up, [`SignalPlan::new`]).
//!
//! **Timing: Webster (1958).** With per-lane design demand q and saturation flow s, every
//! phase's critical flow ratio is y = q/s; Y = Σy; the lost time per phase is the start-up
//! loss plus yellow and all-red less the part of the yellow that is used; the cycle is
//! C₀ = (1.5·L + 5)/(1 − Y), clamped to `[min_cycle_s, max_cycle_s]` (the maximum when Y ≥ 1),
//! and the effective green C − L is shared in proportion to y.
//!
//! The light is a pure function of the tick clock (t = tick × period), so the engine stays
//! deterministic: phase 0 turns green at t = 0.

use super::geometry::{Intersection, VehicleClass};
use super::schedule::{go, stop_at_line, Context, Proposal, Rates};
use crate::config::{Config, ConfigError, SignalConfig};

/// What an approach's light shows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Aspect {
    /// Go.
    Green,
    /// Stop if the stop line can still be reached at the comfortable braking rate; go otherwise.
    Yellow,
    /// Stop at the line.
    Red,
}

/// One phase: the arm that has green, and its displayed green.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Phase {
    pub arm: u8,
    pub green_s: f64,
}

/// The timing plan.
#[derive(Debug, Clone, PartialEq)]
pub struct SignalPlan {
    pub phases: Vec<Phase>,
    pub yellow_s: f64,
    pub all_red_s: f64,
    pub cycle_s: f64,
    /// Total lost time per cycle L, and the flow ratio Y it was timed for.
    pub lost_s: f64,
    pub flow_ratio: f64,
    /// Webster's capacity of the plan: Σ lanes × s × g/C (veh/h).
    pub capacity_vph: f64,
}

impl SignalPlan {
    /// The Webster plan for the configuration's design demand.
    pub fn new(config: &Config, x: &Intersection) -> Result<SignalPlan, ConfigError> {
        let sc = &config.signal;
        let arms: Vec<u8> = {
            let mut a: Vec<u8> = x.routes.iter().map(|r| r.entry_arm).collect();
            a.sort_unstable();
            a.dedup();
            a
        };
        check_no_conflict_within_a_phase(x)?;
        let plan = webster(sc, &arms, x.lanes_per_arm);
        Ok(plan)
    }

    /// Where in the cycle `t_s` falls: the phase index and the seconds since it began.
    fn locate(&self, t_s: f64) -> (usize, f64) {
        let mut t = t_s.rem_euclid(self.cycle_s);
        for (k, p) in self.phases.iter().enumerate() {
            let len = p.green_s + self.yellow_s + self.all_red_s;
            if t < len {
                return (k, t);
            }
            t -= len;
        }
        (self.phases.len() - 1, 0.0)
    }

    /// The aspect an arm sees at time `t_s`.
    pub fn aspect(&self, arm: u8, t_s: f64) -> Aspect {
        let (k, since) = self.locate(t_s);
        let p = &self.phases[k];
        if p.arm != arm {
            Aspect::Red
        } else if since < p.green_s {
            Aspect::Green
        } else if since < p.green_s + self.yellow_s {
            Aspect::Yellow
        } else {
            Aspect::Red
        }
    }
}

/// Webster's cycle and greens for equal per-lane demand on `arms`, one phase per arm.
pub fn webster(sc: &SignalConfig, arms: &[u8], lanes_per_arm: u32) -> SignalPlan {
    let n = arms.len() as f64;
    let lost_per_phase =
        (sc.startup_lost_s + sc.yellow_s + sc.all_red_s - sc.yellow_used_s).max(0.0);
    let lost = n * lost_per_phase;
    let y = sc.design_demand_vph / sc.saturation_flow_vph;
    let flow_ratio = n * y;
    let cycle = if flow_ratio < 1.0 {
        ((1.5 * lost + 5.0) / (1.0 - flow_ratio)).clamp(sc.min_cycle_s, sc.max_cycle_s)
    } else {
        sc.max_cycle_s
    };
    // Equal flow ratios share the effective green equally.
    let effective = ((cycle - lost) / n).max(sc.min_green_s);
    let green = (effective + sc.startup_lost_s - sc.yellow_used_s).max(sc.min_green_s);
    let cycle = n * (green + sc.yellow_s + sc.all_red_s);
    let effective = green - sc.startup_lost_s + sc.yellow_used_s;
    let capacity = n * f64::from(lanes_per_arm) * sc.saturation_flow_vph * effective / cycle;
    SignalPlan {
        phases: arms
            .iter()
            .map(|&arm| Phase {
                arm,
                green_s: green,
            })
            .collect(),
        yellow_s: sc.yellow_s,
        all_red_s: sc.all_red_s,
        cycle_s: cycle,
        lost_s: lost,
        flow_ratio,
        capacity_vph: capacity,
    }
}

/// Split phasing is conflict-free only if no two routes from the same arm cross or merge.
fn check_no_conflict_within_a_phase(x: &Intersection) -> Result<(), ConfigError> {
    for cp in &x.conflict_points {
        let (a, b) = (&x.routes[cp.route_a], &x.routes[cp.route_b]);
        if a.entry_arm == b.entry_arm {
            return Err(ConfigError::Geometry(format!(
                "the signal's split phasing needs conflict-free approaches, but {} and {} from \
                 the same arm meet",
                a.id, b.id
            )));
        }
    }
    Ok(())
}

/// The `signal` baseline's proposal at `now_s`: vehicles with green (or that can no longer stop
/// comfortably before the line on yellow or red) go; the others stop at the stop line. The
/// supervisor is asked to keep this order: vehicles allowed to go first, nearest the zone first.
pub fn signal_commands(cx: &Context, plan: &SignalPlan, now_s: f64) -> Proposal {
    let n = cx.agents.len();
    let r = Rates::from_config(cx.config);
    let b_safe = cx.config.safety.brake_mps2;
    let mut accel = vec![0.0; n];
    let mut allowed = vec![false; n];
    for i in 0..n {
        let a = &cx.agents[i];
        let v = a.state.speed_mps;
        let room = cx.to_stop_line_m(i);
        let before_line = a.class == VehicleClass::RV && room > -0.5;
        let aspect = plan.aspect(cx.x.routes[a.route].entry_arm, now_s);
        let must_go = v * v / (2.0 * room.max(0.05)) > b_safe;
        if !before_line || aspect == Aspect::Green || must_go {
            accel[i] = go(v, r);
            allowed[i] = true;
        } else {
            accel[i] = stop_at_line(v, room, go(v, r), r, cx.hold_mps2(i), b_safe);
        }
    }
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|&a, &b| {
        allowed[b]
            .cmp(&allowed[a])
            .then(cx.to_entry_m(a).total_cmp(&cx.to_entry_m(b)))
            .then(cx.ids[a].cmp(cx.ids[b]))
    });
    Proposal {
        accel_mps2: accel,
        order,
        planned_arrival_s: vec![None; n],
        floor_mps2: vec![None; n],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sc(q: f64) -> SignalConfig {
        SignalConfig {
            design_demand_vph: q,
            ..Config::default().signal
        }
    }

    #[test]
    fn webster_by_hand() {
        // s = 1800, q = 300: y = 1/6, Y = 2/3; lost 4 × (2 + 3 + 2 − 2) = 20 s;
        // C₀ = (30 + 5)/(1/3) = 105 s; effective green (105 − 20)/4 = 21.25 s.
        let mut c = sc(300.0);
        c.saturation_flow_vph = 1800.0;
        c.startup_lost_s = 2.0;
        c.yellow_s = 3.0;
        c.all_red_s = 2.0;
        c.yellow_used_s = 2.0;
        c.max_cycle_s = 150.0;
        let p = webster(&c, &[0, 1, 2, 3], 2);
        assert!((p.lost_s - 20.0).abs() < 1e-9);
        assert!((p.cycle_s - 105.0).abs() < 1e-9, "{p:?}");
        assert!((p.phases[0].green_s - 21.25).abs() < 1e-9);
        // Capacity: 4 arms × 2 lanes × 1800 × 21.25/105.
        assert!((p.capacity_vph - 8.0 * 1800.0 * 21.25 / 105.0).abs() < 1e-6);
    }

    #[test]
    fn oversaturated_demand_runs_the_longest_cycle() {
        let p = webster(&sc(900.0), &[0, 1, 2, 3], 2);
        assert!((p.cycle_s - sc(900.0).max_cycle_s).abs() < 1e-9, "{p:?}");
    }

    #[test]
    fn one_arm_green_at_a_time_and_all_red_between() {
        let p = webster(&sc(300.0), &[0, 1, 2, 3], 2);
        let mut greens_seen = 0;
        let mut t = 0.0;
        while t < 2.0 * p.cycle_s {
            let green: Vec<u8> = (0..4).filter(|&a| p.aspect(a, t) != Aspect::Red).collect();
            assert!(green.len() <= 1, "t {t}: {green:?}");
            greens_seen += green.len();
            t += 0.1;
        }
        assert!(greens_seen > 0);
        assert_eq!(p.aspect(0, 0.0), Aspect::Green);
        let end_of_yellow = p.phases[0].green_s + p.yellow_s;
        assert_eq!(p.aspect(0, end_of_yellow + 0.01), Aspect::Red);
        assert_eq!(p.aspect(1, end_of_yellow + 0.01), Aspect::Red, "all red");
        assert_eq!(
            p.aspect(1, end_of_yellow + p.all_red_s + 0.01),
            Aspect::Green
        );
    }
}
