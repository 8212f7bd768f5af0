//! The safety supervisor (docs/MODEL.md §8): after the game, every tick, it checks each decision and
//! overrides it where needed. The game proposes, the supervisor disposes.
//!
//! Invariants it keeps:
//! - **Conflict areas are mutually exclusive.** Of two vehicles at a conflict area, the one
//!   earlier in the priority order leads. The follower keeps the ability to stop before its stop
//!   line (the conflict-zone entry, or the area's start if that comes first) with response time
//!   ρ and braking b_safe, until the leader has left the area, unless the leader is committed
//!   (cannot stop before the conflict zone any more) and will leave at least `gap_min_s` before
//!   the follower could possibly arrive.
//! - **Following distance** on shared lanes respects the RSS safe longitudinal distance.
//! - **No circular waiting.** One priority order over all vehicles: committed vehicles first
//!   (in the order they had), then the rest first come, first served, where two neighbours that
//!   can both still stop swap when the game plans the later one to arrive clearly earlier (a
//!   bounded number of times, never within a lane). A vehicle only waits for vehicles before it,
//!   so the first always moves. The one exception is an obstacle (a stale or non-compliant
//!   vehicle, which could be anywhere from the least it can have travelled on, and cannot be
//!   trusted to yield): vehicles that can still stop yield to it wherever it stands in the
//!   order, while a silent vehicle may still be passing through the zone (`engine::retention`;
//!   a ghost standing before its stop line blocks only its own lane) or while the vehicle keeps
//!   ignoring its decisions. A stale leader on a lane counts as standing.
//! - **No stop inside the conflict zone** except as a counted emergency: committed vehicles are
//!   never told to yield; when two committed vehicles meet, the later one adjusts its speed
//!   (with a floor inside the zone) so the gap holds, and if no braking within b_max can repair
//!   it, that is an emergency.
//! - Every override says why, and braking harder than the jerk limit allows is counted.
//!
//! It does not read the risk gate: the gate only switches cost terms of the game.

use super::cost::Agent;
use super::geometry::{Intersection, VehicleClass};
use crate::config::Config;
use serde::Serialize;
use std::collections::BTreeMap;

/// What the supervisor remembers about a vehicle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Supervised {
    /// When the game's latest proposal would bring the vehicle to the conflict zone (s, on
    /// the engine's tick clock).
    pub key_s: f64,
    /// Consecutive ticks whose compliance disagrees with the flag (mismatches while
    /// compliant, matches while non-compliant).
    pub strikes: u32,
    /// The vehicle does not follow its decisions.
    pub noncompliant: bool,
    /// How often a later vehicle has swapped ahead of it (bounded, so nobody starves).
    pub overtaken: u32,
    /// The last two commands sent (newest first).
    pub commands: [Option<f64>; 2],
}

/// The supervisor's state across ticks.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SupervisorState {
    pub vehicles: BTreeMap<String, Supervised>,
    /// The priority order, first to last.
    pub order: Vec<String>,
}

/// Why a decision was overridden.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "rule", rename_all = "snake_case")]
pub enum OverrideReason {
    /// Keep the ability to stop before the stop line: another vehicle leads at a conflict area.
    Yield { other: String, point: [f64; 2] },
    /// Committed behind a committed leader: slow down so the time gap at the area holds.
    Gap { other: String, point: [f64; 2] },
    /// RSS safe distance to the vehicle ahead on the lane.
    Following { other: String },
    /// The vehicle does not follow its decisions: told to stop, everyone yields to it.
    NonCompliant,
    /// Brake as hard as allowed: no adjustment keeps the invariant.
    Emergency { other: String },
}

impl OverrideReason {
    /// A short human-readable line.
    pub fn describe(&self) -> String {
        match self {
            OverrideReason::Yield { other, point } => format!(
                "yield to {other} at conflict point ({:.2}, {:.2})",
                point[0], point[1]
            ),
            OverrideReason::Gap { other, point } => format!(
                "keep the time gap behind {other} at ({:.2}, {:.2})",
                point[0], point[1]
            ),
            OverrideReason::Following { other } => format!("safe distance to {other}"),
            OverrideReason::NonCompliant => "vehicle does not follow its decisions".into(),
            OverrideReason::Emergency { other } => format!("emergency braking for {other}"),
        }
    }
    /// The vehicle the rule is about, if any.
    pub fn other(&self) -> Option<&str> {
        match self {
            OverrideReason::Yield { other, .. }
            | OverrideReason::Gap { other, .. }
            | OverrideReason::Following { other }
            | OverrideReason::Emergency { other } => Some(other),
            OverrideReason::NonCompliant => None,
        }
    }
    /// The rule's name, for metrics.
    pub fn rule(&self) -> &'static str {
        match self {
            OverrideReason::Yield { .. } => "yield",
            OverrideReason::Gap { .. } => "gap",
            OverrideReason::Following { .. } => "following",
            OverrideReason::NonCompliant => "non_compliant",
            OverrideReason::Emergency { .. } => "emergency",
        }
    }
}

/// Counters of one tick.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct SupervisorReport {
    pub overrides: u32,
    pub yields: u32,
    pub gaps: u32,
    pub following: u32,
    pub emergencies: u32,
    /// Overrides that brake harder than the jerk limit allows.
    pub comfort_exceedances: u32,
    pub noncompliant: u32,
    pub obstacles: u32,
}

/// What the supervisor decided for one vehicle.
#[derive(Debug, Clone, PartialEq)]
pub struct Supervision {
    pub accel_mps2: f64,
    pub reasons: Vec<OverrideReason>,
    /// Position in the priority order (0 goes first).
    pub priority: u32,
    pub committed: bool,
    pub obstacle: bool,
}

/// Per-vehicle facts the supervisor needs besides the agents.
pub struct SupervisorInput<'a> {
    pub agents: &'a [Agent],
    pub ids: &'a [&'a str],
    pub stale: &'a [bool],
    /// The least arc length each vehicle can be at: for a stale one, where braking at b_max
    /// since its report would have put it (its state is its report as sent, `report_age_s`
    /// old).
    pub s_least_m: &'a [f64],
    /// Ghosts: silent vehicles known to stand still where they are (`VehicleReport::ghost`).
    pub ghost: &'a [bool],
    pub report_age_s: &'a [f64],
    pub reported_accel_mps2: &'a [f64],
    /// Seconds on the engine's tick clock (tick × period).
    pub now_s: f64,
    /// Each vehicle's participation in the grand coalition this tick (0 for non-players).
    pub participation: &'a [f64],
    /// A baseline policy's priority order (agent indices, first goes first). Committed
    /// vehicles still come first in the order they had; the rest keep the policy's order.
    /// None: the supervisor's own order (first come, first served, with the game's swaps).
    pub order: Option<&'a [usize]>,
}

/// Whether a vehicle is committed to the conflict zone: inside or past it, or moving and unable
/// to stop before its stop line even braking at b_max after the response time. A vehicle that
/// stands still before the zone is never committed, wherever it stopped.
pub fn is_committed(config: &Config, x: &Intersection, a: &Agent) -> bool {
    let sc = &config.safety;
    let b_max = sc.rss_brake_max_mps2;
    let stop_line = x.routes[a.route].cz_entry_s_m - sc.stop_margin_m;
    let v = a.state.speed_mps;
    a.class != VehicleClass::RV
        || (v >= STANDING_MPS
            && stop_distance(v, -b_max, sc.response_time_s, b_max) > stop_line - a.s_m)
}

/// Below this speed a vehicle counts as standing.
const STANDING_MPS: f64 = 0.05;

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

/// Largest `a` in [lo, hi] with `ok(a)`, for `ok` monotone (true below some threshold).
fn largest(lo: f64, hi: f64, ok: impl Fn(f64) -> bool) -> Option<f64> {
    if ok(hi) {
        return Some(hi);
    }
    if !ok(lo) {
        return None;
    }
    let (mut a, mut b) = (lo, hi);
    for _ in 0..48 {
        let m = 0.5 * (a + b);
        if ok(m) {
            a = m;
        } else {
            b = m;
        }
    }
    Some(a)
}

/// Runs the supervisor over the decided accelerations `accel` (one per agent).
pub fn supervise(
    config: &Config,
    x: &Intersection,
    input: &SupervisorInput,
    accel: &[f64],
    state: &mut SupervisorState,
) -> (Vec<Supervision>, SupervisorReport) {
    let sc = &config.safety;
    let agents = input.agents;
    let n = agents.len();
    let rho = sc.response_time_s;
    let b_safe = sc.brake_mps2;
    let b_max = sc.rss_brake_max_mps2;
    let v_max = config.limits.speed_max_mps;
    let period = config.tick.period_s();
    let nominal_len = config.vehicle.length_m;
    let mut report = SupervisorReport::default();

    // Persistent facts: planned arrival and compliance.
    let present: std::collections::BTreeSet<&str> = input.ids.iter().copied().collect();
    state.vehicles.retain(|id, _| present.contains(id.as_str()));
    // Arrival at the middle of the route's stretch through the conflict zone, as the game's
    // proposal plans it (held constant; a vehicle the game stops first arrives never). The
    // middle rather than the entry, because the conflict points lie inside: a fast vehicle
    // further out can reach them before a slow one that enters sooner.
    //
    // A vehicle's own aggressiveness moves its key by up to `aggressiveness_priority_s`, in
    // proportion to the share of itself it keeps out of the grand coalition (1 − p): selfish
    // aggressive vehicles claim precedence, the grand coalition orders by arrival alone.
    let planned = |i: usize| {
        let a = &agents[i];
        let d = (x.routes[a.route].cz_mid_s_m() - a.s_m).max(0.0);
        let bias = (1.0 - input.participation[i]) * a.kappa * sc.aggressiveness_priority_s;
        input.now_s + time_to_travel(d, a.state.speed_mps, accel[i], v_max, 0.0).min(1e6) - bias
    };
    for i in 0..n {
        let e = state
            .vehicles
            .entry(input.ids[i].to_string())
            .or_insert(Supervised {
                key_s: planned(i),
                strikes: 0,
                noncompliant: false,
                overtaken: 0,
                commands: [None, None],
            });
        e.key_s = planned(i);
        if let [Some(c1), Some(c2)] = e.commands {
            let rep = input.reported_accel_mps2[i];
            let tol = sc.noncompliance_tolerance_mps2;
            // Flagged after `noncompliance_ticks` mismatches in a row; cleared after as many
            // matching ticks in a row.
            let mismatch = !input.stale[i] && (rep - c1).abs() > tol && (rep - c2).abs() > tol;
            if mismatch == e.noncompliant {
                e.strikes = 0;
            } else {
                e.strikes += 1;
                if e.strikes >= sc.noncompliance_ticks {
                    e.noncompliant = mismatch;
                    e.strikes = 0;
                }
            }
        }
    }

    // Status this tick.
    let len_extra = |i: usize| 0.5 * (agents[i].params.length_m - nominal_len).max(0.0);
    let cz_stop = |i: usize| x.routes[agents[i].route].cz_entry_s_m - sc.stop_margin_m;
    let noncompliant: Vec<bool> = (0..n)
        .map(|i| state.vehicles[input.ids[i]].noncompliant)
        .collect();
    let obstacle: Vec<bool> = (0..n).map(|i| input.stale[i] || noncompliant[i]).collect();
    let committed: Vec<bool> = agents.iter().map(|a| is_committed(config, x, a)).collect();
    let tier = |i: usize| if committed[i] { 1 } else { 2 };
    // The priority order persists between ticks (`own_order`), or is the baseline policy's
    // with the committed vehicles first (`policy_order`).
    let lane = |i: usize| {
        let r = &x.routes[agents[i].route];
        (r.entry_arm, r.lane)
    };
    let order = match input.order {
        Some(policy) => policy_order(input, state, policy, &committed),
        None => {
            let keys: Vec<f64> = (0..n).map(|i| state.vehicles[input.ids[i]].key_s).collect();
            own_order(input, state, &keys, &tier, &lane, sc)
        }
    };
    state.order = order.iter().map(|&i| input.ids[i].to_string()).collect();
    let mut rank = vec![0u32; n];
    for (r, &i) in order.iter().enumerate() {
        rank[i] = r as u32;
    }

    // Vehicles by route, for the pairs at each conflict point.
    let mut on_route: Vec<Vec<usize>> = vec![Vec::new(); x.routes.len()];
    for (i, a) in agents.iter().enumerate() {
        on_route[a.route].push(i);
    }

    let mut final_accel: Vec<f64> = accel.to_vec();
    let mut out: Vec<Supervision> = (0..n)
        .map(|i| Supervision {
            accel_mps2: accel[i],
            reasons: Vec::new(),
            priority: rank[i],
            committed: committed[i],
            obstacle: obstacle[i],
        })
        .collect();
    let floor_of = |i: usize| {
        if committed[i] {
            sc.cz_min_speed_mps
        } else {
            0.0
        }
    };

    for &j in &order {
        let aj = &agents[j];
        let vj = aj.state.speed_mps;
        // "Hold" for a vehicle that is all but standing: come to a full stop within a tick (a
        // zero acceleration would let a creep of a few cm/s go on until it touches).
        let hold = -(vj / period).min(b_max);
        // Every rule that limits j's acceleration, with its limit.
        let mut caps: Vec<(f64, OverrideReason)> = Vec::new();
        // A non-compliant vehicle before the conflict zone is told to stop before it; one
        // inside or past it is told nothing new (it is never told to stop there).
        if noncompliant[j] && aj.class == VehicleClass::RV {
            let room = cz_stop(j) - aj.s_m;
            let a = if room > 0.0 {
                -(vj * vj / (2.0 * room)).clamp(0.5, b_max)
            } else {
                -b_safe
            };
            caps.push((a, OverrideReason::NonCompliant));
        }
        // Conflict areas. A vehicle outside the decision zone that could still stop before
        // every one of them after a response time at full acceleration needs no check this
        // tick: it keeps the ability to stop whatever the others do, and it is checked again
        // every tick as it comes closer. (Inside the zone the checks run, so that a follower's
        // approach is shaped early rather than braked late.)
        let first_line = x.conflicts_of_route[aj.route]
            .iter()
            .map(|&k| x.conflict_points[k].area_on(aj.route).0 - len_extra(j))
            .fold(cz_stop(j) + sc.stop_margin_m, f64::min)
            - sc.stop_margin_m;
        let far = aj.class == VehicleClass::RV
            && !x.in_decision_zone(aj.state.position())
            && stop_distance(vj, config.limits.accel_max_mps2, rho, b_safe) <= first_line - aj.s_m;
        let conflicts: &[usize] = if far {
            &[]
        } else {
            &x.conflicts_of_route[aj.route]
        };
        for &cp_idx in conflicts {
            let cp = &x.conflict_points[cp_idx];
            let (start_j, end_j) = cp.area_on(aj.route);
            let (start_j, end_j) = (start_j - len_extra(j), end_j + len_extra(j));
            if aj.s_m > end_j {
                continue; // j has left this area
            }
            // j's stop line for this area, and whether it can still stop before it.
            let room = cz_stop(j).min(start_j - sc.stop_margin_m) - aj.s_m;
            let can_stop =
                aj.class == VehicleClass::RV && stop_distance(vj, -b_max, rho, b_max) <= room;
            let other_route = cp.other(aj.route);
            for &i in &on_route[other_route] {
                if i == j {
                    continue;
                }
                let ai = &agents[i];
                let (_, end_i) = cp.area_on(other_route);
                let end_i = end_i + len_extra(i);
                // A stale vehicle may be anywhere from the least it can have travelled on.
                let s_i_min = input.s_least_m[i];
                if s_i_min > end_i {
                    continue; // i has left it
                }
                let (start_i, _) = cp.area_on(other_route);
                if input.ghost[i] && s_i_min <= cz_stop(i) && cz_stop(i) < start_i - len_extra(i) {
                    continue; // i stands still before its stop line
                }
                // Who leads: the earlier in the priority order. The order is total, so nobody
                // waits in a circle; committed vehicles keep the relative order they had (by
                // planned arrival when they joined), and the later one adjusts its speed.
                // An obstacle (stale or non-compliant) cannot be trusted to yield: a vehicle
                // ahead of it in the order that can still stop yields to it as well, while a
                // committed one goes on and clears the area.
                let i_leads = rank[i] < rank[j];
                let yields_to_obstacle = obstacle[i] && !obstacle[j] && can_stop;
                if !(i_leads || yields_to_obstacle) {
                    continue;
                }
                let point = [cp.point.x, cp.point.y];
                let other = input.ids[i].to_string();
                // Leader's latest exit (obstacles: unknown unless it has left).
                let t_exit_i = if obstacle[i] {
                    f64::INFINITY
                } else {
                    // Not counting on the leader speeding up: its acceleration may be capped
                    // later by vehicles ahead of it.
                    time_to_travel(
                        end_i - ai.s_m,
                        ai.state.speed_mps,
                        final_accel[i].min(0.0),
                        v_max,
                        floor_of(i),
                    )
                };
                if can_stop && committed[i] && !obstacle[i] {
                    // The leader is committed to go through: j may approach as long as it
                    // arrives no earlier than the leader's exit plus the gap.
                    let need = t_exit_i + sc.gap_min_s;
                    let ok = |a: f64| time_to_travel(start_j - aj.s_m, vj, a, v_max, 0.0) >= need;
                    let a = largest(-b_max, config.limits.accel_max_mps2, ok).unwrap_or(-b_max);
                    caps.push((a, OverrideReason::Gap { other, point }));
                } else if can_stop {
                    // Keep the ability to stop before the stop line until the leader has left.
                    let a = largest(-b_max, config.limits.accel_max_mps2, |a| {
                        stop_distance(vj, a, rho, b_safe) <= room
                    })
                    .unwrap_or(-b_max);
                    caps.push((a, OverrideReason::Yield { other, point }));
                } else {
                    // j cannot stop before this area: arrive no earlier than the leader's exit
                    // plus the gap, without stopping inside the conflict zone.
                    let need = t_exit_i + sc.gap_min_s;
                    let floor = floor_of(j);
                    let ok = |a: f64| time_to_travel(start_j - aj.s_m, vj, a, v_max, floor) >= need;
                    caps.push(match largest(-b_max, config.limits.accel_max_mps2, ok) {
                        Some(a) => (a, OverrideReason::Gap { other, point }),
                        None if vj < 0.05 => (hold, OverrideReason::Gap { other, point }),
                        None => (-b_max, OverrideReason::Emergency { other }),
                    });
                }
            }
        }
        // Following distance (RSS) to the vehicle ahead on the lane.
        if let Some(l) = aj.leader {
            let al = &agents[l.agent];
            // A stale leader may have stopped at any moment since its report: it counts as
            // standing at the least it can have travelled.
            let (s_l, vf) = if input.stale[l.agent] {
                (input.s_least_m[l.agent], 0.0)
            } else {
                (al.s_m, al.state.speed_mps)
            };
            // A stale follower is as far on as it can be: its report moved on for its whole
            // age without braking.
            let (s_j, vj) = if input.stale[j] {
                let age = input.report_age_s[j];
                let a = input.reported_accel_mps2[j].max(0.0);
                (
                    aj.s_m + distance_during(vj, a, age),
                    (vj + a * age).min(v_max),
                )
            } else {
                (aj.s_m, vj)
            };
            let gap = s_l - l.offset_m - s_j - 0.5 * (aj.params.length_m + al.params.length_m);
            let a_acc = sc.rss_accel_max_mps2;
            let b_min = sc.rss_brake_min_mps2;
            let dmin = |vr: f64, vf: f64| {
                let vr_end = vr + rho * a_acc;
                (vr * rho + 0.5 * a_acc * rho * rho + vr_end * vr_end / (2.0 * b_min)
                    - vf * vf / (2.0 * b_max))
                    .max(0.0)
                    + sc.standstill_gap_m
            };
            // After one response time with j at `a` and the leader braking at b_max, the RSS
            // distance must still hold.
            let safe_after = |a: f64| {
                let vr1 = (vj + a * rho).max(0.0);
                let vf1 = (vf - b_max * rho).max(0.0);
                gap + distance_during(vf, -b_max, rho) - distance_during(vj, a, rho)
                    >= dmin(vr1, vf1)
            };
            let other = input.ids[l.agent].to_string();
            let a_hi = config.limits.accel_max_mps2.min(a_acc);
            caps.push(match largest(-b_max, a_hi, safe_after) {
                Some(a) => (a, OverrideReason::Following { other }),
                // Standing still too close behind a vehicle that stands too: hold, which is all
                // braking could do; not an emergency.
                None if vj < 0.05 => (hold, OverrideReason::Following { other }),
                None => (-b_max, OverrideReason::Emergency { other }),
            });
        }

        let decided = accel[j];
        let cap = caps.iter().map(|c| c.0).fold(f64::INFINITY, f64::min);
        let a = decided.min(cap).max(-b_max);
        let binding: Vec<OverrideReason> = caps
            .into_iter()
            .filter(|(c, _)| *c < decided - 1e-9)
            .map(|(_, r)| r)
            .collect();
        if !binding.is_empty() {
            report.overrides += 1;
            for r in &binding {
                match r {
                    OverrideReason::Yield { .. } => report.yields += 1,
                    OverrideReason::Gap { .. } => report.gaps += 1,
                    OverrideReason::Following { .. } => report.following += 1,
                    OverrideReason::Emergency { .. } => {}
                    OverrideReason::NonCompliant => {}
                }
            }
            if binding
                .iter()
                .any(|r| matches!(r, OverrideReason::Emergency { .. }))
                && !obstacle[j]
            {
                report.emergencies += 1;
            }
            let jerk_floor = agents[j].accel_prev_mps2 - config.limits.jerk_max_mps3 * period;
            if a < jerk_floor - 1e-9 {
                report.comfort_exceedances += 1;
            }
        }
        final_accel[j] = a;
        out[j].accel_mps2 = a;
        out[j].reasons = binding;
    }
    for i in 0..n {
        if obstacle[i] {
            report.obstacles += 1;
        }
        if noncompliant[i] {
            report.noncompliant += 1;
        }
        let e = state.vehicles.get_mut(input.ids[i]).expect("entered above");
        e.commands = [Some(final_accel[i]), e.commands[0]];
    }
    (out, report)
}

/// The supervisor's own priority order, kept between ticks: vehicles join at its end in the
/// order they are first seen (first come, first served, so nobody starves); committed vehicles
/// come first; two neighbours that can both still stop swap when the game plans the later one
/// to arrive more than the hysteresis earlier (one swap per position per tick), unless they
/// share a lane or the earlier one has been overtaken `max_overtaken` times.
fn own_order(
    input: &SupervisorInput,
    state: &mut SupervisorState,
    keys: &[f64],
    tier: &dyn Fn(usize) -> u8,
    lane: &dyn Fn(usize) -> (u8, u32),
    sc: &crate::config::SafetyConfig,
) -> Vec<usize> {
    let n = input.agents.len();
    let index_of: BTreeMap<&str, usize> = (0..n).map(|i| (input.ids[i], i)).collect();
    let mut order: Vec<usize> = state
        .order
        .iter()
        .filter_map(|id| index_of.get(id.as_str()).copied())
        .collect();
    let key = |i: usize| keys[i];
    let mut listed = vec![false; n];
    for &i in &order {
        listed[i] = true;
    }
    let mut newcomers: Vec<usize> = (0..n).filter(|&i| !listed[i]).collect();
    newcomers.sort_by(|&a, &b| key(a).total_cmp(&key(b)).then(a.cmp(&b)));
    order.extend(newcomers);
    order.sort_by_key(|&i| tier(i));
    for k in 0..order.len().saturating_sub(1) {
        let (a, b) = (order[k], order[k + 1]);
        if tier(a) == 2
            && tier(b) == 2
            && lane(a) != lane(b)
            && key(b) < key(a) - sc.reorder_hysteresis_s
            && state.vehicles[input.ids[a]].overtaken < sc.max_overtaken
        {
            order.swap(k, k + 1);
            if let Some(e) = state.vehicles.get_mut(input.ids[a]) {
                e.overtaken += 1;
            }
        }
    }
    order
}

/// A policy's order with the committed vehicles first, in the order they had.
fn policy_order(
    input: &SupervisorInput,
    state: &SupervisorState,
    policy: &[usize],
    committed: &[bool],
) -> Vec<usize> {
    let n = input.agents.len();
    let before: BTreeMap<&str, usize> = state
        .order
        .iter()
        .enumerate()
        .map(|(k, id)| (id.as_str(), k))
        .collect();
    let mut place = vec![usize::MAX; n];
    for (k, &i) in policy.iter().enumerate() {
        place[i] = place[i].min(k);
    }
    let mut first: Vec<usize> = (0..n).filter(|&i| committed[i]).collect();
    first.sort_by_key(|&i| {
        (
            before.get(input.ids[i]).copied().unwrap_or(usize::MAX),
            place[i],
            i,
        )
    });
    let mut rest: Vec<usize> = (0..n).filter(|&i| !committed[i]).collect();
    rest.sort_by_key(|&i| (place[i], i));
    first.extend(rest);
    first
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stop_distance_by_hand() {
        // 10 m/s, coast 0.5 s, brake at 5: 5 + 10 = 15 m.
        assert!((stop_distance(10.0, 0.0, 0.5, 5.0) - 15.0).abs() < 1e-12);
        // Braking at 4 during the response already stops a 1 m/s vehicle.
        assert!((stop_distance(1.0, -4.0, 0.5, 5.0) - 0.125).abs() < 1e-12);
    }

    #[test]
    fn travel_time_cases() {
        assert!((time_to_travel(10.0, 5.0, 0.0, 8.0, 0.0) - 2.0).abs() < 1e-12);
        // Accelerate from 0 at 2 m/s² over 4 m: t = 2 s.
        assert!((time_to_travel(4.0, 0.0, 2.0, 8.0, 0.0) - 2.0).abs() < 1e-12);
        // Braking to a stop before the distance: never arrives.
        assert!(time_to_travel(10.0, 2.0, -2.0, 8.0, 0.0).is_infinite());
        // With a floor it keeps creeping: 1 s to reach 1 m/s over 1.5 m, then 8.5 m at 1 m/s.
        assert!((time_to_travel(10.0, 2.0, -1.0, 8.0, 1.0) - 9.5).abs() < 1e-12);
        // Capped at v_max.
        assert!((time_to_travel(100.0, 8.0, 3.0, 8.0, 0.0) - 12.5).abs() < 1e-12);
    }

    #[test]
    fn largest_finds_the_threshold() {
        let a = largest(-8.0, 8.0, |a| a <= 1.25).unwrap();
        assert!((a - 1.25).abs() < 1e-9);
        assert_eq!(largest(-8.0, 8.0, |_| false), None);
        assert_eq!(largest(-8.0, 8.0, |_| true), Some(8.0));
    }
}
