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
//! - **Time to collision.** A vehicle does not close in on one ahead of it in the order at a
//!   crossing or merge faster than keeps their path-based TTC (the simulator's measure) at
//!   `safety.ttc_min_s` a tick and a response time on, wherever braking within b_safe (and
//!   above the in-zone floor) can. The area rules keep the two apart; this one keeps a follower
//!   from aiming at the leader's path while the leader is still on it.
//! - **No circular waiting.** One priority order over all vehicles: the order planner's or a
//!   baseline's (`SupervisorInput::order`) with committed vehicles first, or else its own:
//!   committed vehicles first (in the order they had), then the rest first come, first served, where two neighbours that
//!   can both still stop swap when the game plans the later one to arrive clearly earlier (a
//!   bounded number of times, never within a lane). A vehicle only waits for vehicles before it,
//!   so the first always moves. The one exception is an obstacle (a stale or non-compliant
//!   vehicle, which could be anywhere from the least it can have travelled on, and cannot be
//!   trusted to yield): vehicles that can still stop yield to it wherever it stands in the
//!   order, while a silent vehicle may still be passing through the zone (`engine::retention`;
//!   a ghost standing before its stop line blocks only its own lane) or while the vehicle keeps
//!   ignoring its decisions. A stale leader on a lane counts as standing.
//! - **No stop inside the conflict zone** except as a counted emergency: when two committed
//!   vehicles meet, the later one adjusts its speed (with a floor inside the zone) so the gap
//!   holds; where no speed above the floor does, it yields inside the zone, keeping the ability
//!   to stop before the contested area with b_safe (stop-ability is judged at the area, not at
//!   the zone entry), and every tick that takes it below the floor counts as an emergency; if
//!   even that is lost, it brakes at b_max (an emergency).
//! - Every override says why, and braking harder than the jerk limit allows is counted.
//!
//! It does not read the risk gate: the gate only switches cost terms of the game.

use super::cost::Agent;
use super::geometry::ttc::{touch_within, Mover};
use super::geometry::{Intersection, VehicleClass};
pub use super::kinematics::{distance_during, stop_distance, time_to_travel};
use crate::config::{Config, SafetyConfig};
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
    /// Inside the conflict zone (committed), where no speed above the in-zone floor keeps the
    /// time gap: slow down so as to keep the ability to stop before the contested area with
    /// b_safe. Counted as an emergency once it takes the speed below the floor (a stop inside
    /// the zone).
    YieldInZone { other: String, point: [f64; 2] },
    /// Committed behind a committed leader: slow down so the time gap at the area holds.
    Gap { other: String, point: [f64; 2] },
    /// RSS safe distance to the vehicle ahead on the lane.
    Following { other: String },
    /// Keep the time to collision with a vehicle ahead in the order, at a crossing or merge,
    /// at least `safety.ttc_min_s` a tick and a response time on.
    Ttc { other: String },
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
            OverrideReason::YieldInZone { other, point } => format!(
                "yield to {other} inside the conflict zone, before ({:.2}, {:.2})",
                point[0], point[1]
            ),
            OverrideReason::Gap { other, point } => format!(
                "keep the time gap behind {other} at ({:.2}, {:.2})",
                point[0], point[1]
            ),
            OverrideReason::Following { other } => format!("safe distance to {other}"),
            OverrideReason::Ttc { other } => format!("keep the time to collision with {other}"),
            OverrideReason::NonCompliant => "vehicle does not follow its decisions".into(),
            OverrideReason::Emergency { other } => format!("emergency braking for {other}"),
        }
    }
    /// The vehicle the rule is about, if any.
    pub fn other(&self) -> Option<&str> {
        match self {
            OverrideReason::Yield { other, .. }
            | OverrideReason::YieldInZone { other, .. }
            | OverrideReason::Gap { other, .. }
            | OverrideReason::Following { other }
            | OverrideReason::Ttc { other }
            | OverrideReason::Emergency { other } => Some(other),
            OverrideReason::NonCompliant => None,
        }
    }
    /// The rule's name, for metrics.
    pub fn rule(&self) -> &'static str {
        match self {
            OverrideReason::Yield { .. } => "yield",
            OverrideReason::YieldInZone { .. } => "yield_in_zone",
            OverrideReason::Gap { .. } => "gap",
            OverrideReason::Following { .. } => "following",
            OverrideReason::Ttc { .. } => "ttc",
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
    /// Committed vehicles slowing inside the conflict zone to keep the ability to stop before
    /// a contested area (`YieldInZone`).
    pub in_zone_yields: u32,
    pub gaps: u32,
    pub following: u32,
    /// Decisions capped to keep the time to collision (`Ttc`).
    pub ttc: u32,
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
/// to stop before the zone's edge even braking at b_max after the response time. A vehicle that
/// stands still before the zone is never committed, wherever it stopped. (The stop line, a
/// margin before the edge, is where planned stops aim; a vehicle that has crept past it can
/// still stop before the zone and is not committed.)
pub fn is_committed(config: &Config, x: &Intersection, a: &Agent) -> bool {
    let sc = &config.safety;
    let b_max = sc.rss_brake_max_mps2;
    let edge = x.routes[a.route].cz_entry_s_m;
    let v = a.state.speed_mps;
    a.class != VehicleClass::RV
        || (v >= STANDING_MPS && stop_distance(v, -b_max, sc.response_time_s, b_max) > edge - a.s_m)
}

/// The RSS safe distance (bumper to bumper) of a rear vehicle at `vr` behind a front one at
/// `vf`, plus the standstill gap: the rear may accelerate for the response time, then brakes
/// at least at the minimum rate, while the front brakes at most at the maximum.
pub(crate) fn rss_gap_m(sc: &SafetyConfig, vr: f64, vf: f64) -> f64 {
    let rho = sc.response_time_s;
    let a_acc = sc.rss_accel_max_mps2;
    let vr_end = vr + rho * a_acc;
    (vr * rho + 0.5 * a_acc * rho * rho + vr_end * vr_end / (2.0 * sc.rss_brake_min_mps2)
        - vf * vf / (2.0 * sc.rss_brake_max_mps2))
        .max(0.0)
        + sc.standstill_gap_m
}

/// Half the length a vehicle of `length_m` has beyond the configuration's nominal one: its
/// conflict areas, computed for the nominal footprint, grow by this at each end.
pub(crate) fn length_extra_m(config: &Config, length_m: f64) -> f64 {
    0.5 * (length_m - config.vehicle.length_m).max(0.0)
}

/// Below this speed a vehicle counts as standing.
const STANDING_MPS: f64 = 0.05;

/// Largest `a` in [lo, hi] with `ok(a)`, for `ok` monotone (true below some threshold).
fn largest(lo: f64, hi: f64, ok: impl Fn(f64) -> bool) -> Option<f64> {
    largest_in(lo, hi, 48, ok)
}

/// [`largest`] with `bisections` halvings of the interval (the result always satisfies `ok`).
fn largest_in(lo: f64, hi: f64, bisections: u32, ok: impl Fn(f64) -> bool) -> Option<f64> {
    if ok(hi) {
        return Some(hi);
    }
    if !ok(lo) {
        return None;
    }
    let (mut a, mut b) = (lo, hi);
    for _ in 0..bisections {
        let m = 0.5 * (a + b);
        if ok(m) {
            a = m;
        } else {
            b = m;
        }
    }
    Some(a)
}

/// Runs the supervisor over the decided accelerations `accel` (one per agent): the compliance
/// record, the priority order, then for each vehicle in that order the caps of every rule
/// (non-compliance, conflict-area exclusion, time to collision, following distance), of which
/// the tightest binds ([`resolve`]).
pub fn supervise(
    config: &Config,
    x: &Intersection,
    input: &SupervisorInput,
    accel: &[f64],
    state: &mut SupervisorState,
) -> (Vec<Supervision>, SupervisorReport) {
    let n = input.agents.len();
    update_record(config, x, input, accel, state);
    let noncompliant: Vec<bool> = (0..n)
        .map(|i| state.vehicles[input.ids[i]].noncompliant)
        .collect();
    let committed: Vec<bool> = input
        .agents
        .iter()
        .map(|a| is_committed(config, x, a))
        .collect();
    let order = priority_order(config, x, input, state, &committed);
    state.order = order.iter().map(|&i| input.ids[i].to_string()).collect();
    let mut rank = vec![0u32; n];
    for (r, &i) in order.iter().enumerate() {
        rank[i] = r as u32;
    }
    let mut on_route: Vec<Vec<usize>> = vec![Vec::new(); x.routes.len()];
    for (i, a) in input.agents.iter().enumerate() {
        on_route[a.route].push(i);
    }
    let obstacle: Vec<bool> = (0..n).map(|i| input.stale[i] || noncompliant[i]).collect();
    let rules = Rules {
        config,
        sc: &config.safety,
        x,
        input,
        noncompliant: &noncompliant,
        obstacle: &obstacle,
        committed: &committed,
        rank: &rank,
        on_route: &on_route,
    };

    let mut report = SupervisorReport::default();
    let mut decided = Decided {
        accel_mps2: accel.to_vec(),
        floor_mps: (0..n).map(|i| rules.floor(i)).collect(),
    };
    let mut out: Vec<Supervision> = (0..n)
        .map(|i| Supervision {
            accel_mps2: accel[i],
            reasons: Vec::new(),
            priority: rank[i],
            committed: committed[i],
            obstacle: obstacle[i],
        })
        .collect();
    for &j in &order {
        let mut caps: Vec<(f64, OverrideReason)> = Vec::new();
        caps.extend(rules.noncompliance(j));
        let leaders = rules.area_leaders(j, &decided);
        caps.extend(leaders.iter().map(|l| rules.area_cap(j, l)));
        caps.extend(rules.time_to_collision(j, &leaders, &decided));
        caps.extend(rules.following(j));
        let (a, binding) = rules.resolve(j, accel[j], caps, &mut report);
        decided.accel_mps2[j] = a;
        if binding
            .iter()
            .any(|r| matches!(r, OverrideReason::YieldInZone { .. }))
        {
            decided.floor_mps[j] = 0.0; // it may stop: nobody counts on its floor
        }
        out[j].accel_mps2 = a;
        out[j].reasons = binding;
    }
    for i in 0..n {
        report.obstacles += u32::from(obstacle[i]);
        report.noncompliant += u32::from(noncompliant[i]);
        let e = state.vehicles.get_mut(input.ids[i]).expect("entered above");
        e.commands = [Some(decided.accel_mps2[i]), e.commands[0]];
    }
    (out, report)
}

/// The persistent record of each vehicle: its planned arrival (the key of the supervisor's own
/// order) and its compliance.
///
/// The key is the arrival at the middle of the route's stretch through the conflict zone, as
/// the proposal plans it (held constant; a vehicle the proposal stops first arrives never). The
/// middle rather than the entry, because the conflict points lie inside: a fast vehicle further
/// out can reach them before a slow one that enters sooner. A vehicle's own aggressiveness moves
/// its key by up to `aggressiveness_priority_s`, in proportion to the share of itself it keeps
/// out of the grand coalition (1 − p).
///
/// A vehicle is flagged non-compliant after `noncompliance_ticks` reports in a row whose
/// acceleration is far from both of its last two commands, and cleared after as many matching
/// reports in a row.
fn update_record(
    config: &Config,
    x: &Intersection,
    input: &SupervisorInput,
    accel: &[f64],
    state: &mut SupervisorState,
) {
    let sc = &config.safety;
    let agents = input.agents;
    let v_max = config.limits.speed_max_mps;
    let present: std::collections::BTreeSet<&str> = input.ids.iter().copied().collect();
    state.vehicles.retain(|id, _| present.contains(id.as_str()));
    let planned = |i: usize| {
        let a = &agents[i];
        let d = (x.routes[a.route].cz_mid_s_m() - a.s_m).max(0.0);
        let bias = (1.0 - input.participation[i]) * a.kappa * sc.aggressiveness_priority_s;
        input.now_s + time_to_travel(d, a.state.speed_mps, accel[i], v_max, 0.0).min(1e6) - bias
    };
    for i in 0..agents.len() {
        let key_s = planned(i);
        let e = state
            .vehicles
            .entry(input.ids[i].to_string())
            .or_insert(Supervised {
                key_s,
                strikes: 0,
                noncompliant: false,
                overtaken: 0,
                commands: [None, None],
            });
        e.key_s = key_s;
        if let [Some(c1), Some(c2)] = e.commands {
            let rep = input.reported_accel_mps2[i];
            let tol = sc.noncompliance_tolerance_mps2;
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
}

/// The one priority order over all vehicles: a policy's, with the committed vehicles first
/// (`policy_order`), or the supervisor's own, kept between ticks (`own_order`).
fn priority_order(
    config: &Config,
    x: &Intersection,
    input: &SupervisorInput,
    state: &mut SupervisorState,
    committed: &[bool],
) -> Vec<usize> {
    match input.order {
        Some(policy) => policy_order(input, state, policy, committed),
        None => own_order(config, x, input, state, committed),
    }
}

/// What every rule reads: the tick's facts about the vehicles.
struct Rules<'a> {
    config: &'a Config,
    sc: &'a crate::config::SafetyConfig,
    x: &'a Intersection,
    input: &'a SupervisorInput<'a>,
    noncompliant: &'a [bool],
    /// Stale or non-compliant: cannot be trusted to yield.
    obstacle: &'a [bool],
    committed: &'a [bool],
    rank: &'a [u32],
    /// Vehicles by route, for the pairs at each conflict point.
    on_route: &'a [Vec<usize>],
}

impl Rules<'_> {
    fn agent(&self, i: usize) -> &Agent {
        &self.input.agents[i]
    }
    /// Half the length a vehicle has beyond the nominal one (its areas grow by it).
    fn len_extra(&self, i: usize) -> f64 {
        length_extra_m(self.config, self.agent(i).params.length_m)
    }
    /// Arc length of the vehicle's stop line before the conflict zone.
    fn cz_stop(&self, i: usize) -> f64 {
        self.x.routes[self.agent(i).route].cz_entry_s_m - self.sc.stop_margin_m
    }
    /// "Hold" for a vehicle that is all but standing: come to a full stop within a tick (a zero
    /// acceleration would let a creep of a few cm/s go on until it touches).
    fn hold(&self, j: usize) -> f64 {
        -(self.agent(j).state.speed_mps / self.config.tick.period_s())
            .min(self.sc.rss_brake_max_mps2)
    }
    /// The least speed a vehicle keeps while it adjusts: committed ones never stop in the zone.
    fn floor(&self, i: usize) -> f64 {
        if self.committed[i] {
            self.sc.cz_min_speed_mps
        } else {
            0.0
        }
    }
    fn accel_max(&self) -> f64 {
        self.config.limits.accel_max_mps2
    }

    /// Non-compliance: a non-compliant vehicle before the conflict zone is told to stop before
    /// it; one inside or past it is told nothing new (it is never told to stop there).
    fn noncompliance(&self, j: usize) -> Option<(f64, OverrideReason)> {
        let aj = self.agent(j);
        if !(self.noncompliant[j] && aj.class == VehicleClass::RV) {
            return None;
        }
        let vj = aj.state.speed_mps;
        let room = self.cz_stop(j) - aj.s_m;
        let a = if room > 0.0 {
            -(vj * vj / (2.0 * room)).clamp(0.5, self.sc.rss_brake_max_mps2)
        } else {
            -self.sc.brake_mps2
        };
        Some((a, OverrideReason::NonCompliant))
    }

    /// Whether `j` needs no conflict check this tick: outside the decision zone and able to
    /// stop before every one of its conflict areas after a response time at full acceleration,
    /// it keeps the ability to stop whatever the others do, and it is checked again every tick
    /// as it comes closer. (Inside the zone the checks run, so that a follower's approach is
    /// shaped early rather than braked late.)
    fn far(&self, j: usize) -> bool {
        let aj = self.agent(j);
        let sc = self.sc;
        let first_line = self.x.first_edge_m(aj.route, self.len_extra(j)) - sc.stop_margin_m;
        aj.class == VehicleClass::RV
            && !self.x.in_decision_zone(aj.state.position())
            && stop_distance(
                aj.state.speed_mps,
                self.accel_max(),
                sc.response_time_s,
                sc.brake_mps2,
            ) <= first_line - aj.s_m
    }

    /// The leaders of `j` at the conflict areas on its route that it has not left: every
    /// vehicle `i` on the crossing route that leads there (earlier in the order, or an
    /// obstacle `j` can still stop for) and has not left the area, with when it will have left
    /// it. None for a vehicle that is [`Rules::far`].
    fn area_leaders(&self, j: usize, decided: &Decided) -> Vec<AreaLeader> {
        let mut leaders = Vec::new();
        if self.far(j) {
            return leaders;
        }
        let x = self.x;
        let aj = self.agent(j);
        for &cp_idx in &x.conflicts_of_route[aj.route] {
            let cp = &x.conflict_points[cp_idx];
            let (start_j, end_j) = cp.area_on(aj.route);
            let (start_j, end_j) = (start_j - self.len_extra(j), end_j + self.len_extra(j));
            if aj.s_m > end_j {
                continue; // j has left this area
            }
            let other_route = cp.other(aj.route);
            for &i in &self.on_route[other_route] {
                if i == j {
                    continue;
                }
                let (start_i, end_i) = cp.area_on(other_route);
                let Some(t_exit_s) = self.leader_exit(j, i, start_i, end_i, start_j, decided)
                else {
                    continue;
                };
                leaders.push(AreaLeader {
                    i,
                    area: Area {
                        start_j,
                        point: [cp.point.x, cp.point.y],
                    },
                    t_exit_s,
                });
            }
        }
        leaders
    }

    /// Time to collision: for each vehicle ahead of `j` at a conflict area (an obstacle
    /// excepted: the area rule keeps `j` out of its way wherever it may be), the largest
    /// acceleration that keeps their path-based TTC at least `safety.ttc_min_s` (plus
    /// `TTC_MARGIN_S`) a tick and a response time on, with the leader at its decided
    /// acceleration. Only where braking within b_safe, without
    /// going below the in-zone floor, can do so: this rule shapes an approach, it never brakes
    /// hard (the area rules keep the vehicles apart).
    fn time_to_collision(
        &self,
        j: usize,
        leaders: &[AreaLeader],
        decided: &Decided,
    ) -> Vec<(f64, OverrideReason)> {
        let bound = self.sc.ttc_min_s;
        let mut caps = Vec::new();
        if bound <= 0.0 {
            return caps;
        }
        let mut seen: Vec<usize> = Vec::new();
        for l in leaders {
            if self.obstacle[l.i] || seen.contains(&l.i) {
                continue;
            }
            seen.push(l.i);
            caps.extend(self.ttc_cap(j, l.i, decided, bound));
        }
        caps
    }

    /// The cap of [`Rules::time_to_collision`] on `j` for one leader `i`.
    fn ttc_cap(
        &self,
        j: usize,
        i: usize,
        decided: &Decided,
        bound: f64,
    ) -> Option<(f64, OverrideReason)> {
        let (ai, aj) = (self.agent(i), self.agent(j));
        let length_m = ai.params.length_m.max(aj.params.length_m);
        let width_m = ai.params.width_m.max(aj.params.width_m);
        let ahead = |a: &Agent, accel: f64, dt: f64| Mover {
            route: a.route,
            s_m: a.s_m + distance_during(a.state.speed_mps, accel, dt),
            speed_mps: (a.state.speed_mps + accel * dt).max(0.0),
        };
        // A decision is applied from the next tick on, and for as long as the response time
        // if the next ones are lost: the TTC must hold at both ends.
        let ends = [self.config.tick.period_s(), self.sc.response_time_s];
        let a_i = decided.accel_mps2[i];
        let horizon_s = bound + TTC_MARGIN_S;
        let ok = |a: f64| {
            ends.iter().all(|&dt| {
                let (lead, me) = (ahead(ai, a_i, dt), ahead(aj, a, dt));
                !touch_within(self.x, lead, me, length_m, width_m, horizon_s)
            })
        };
        let hi = self.accel_max();
        let vj = aj.state.speed_mps;
        let period = self.config.tick.period_s();
        let lo = (-self.sc.brake_mps2)
            .max((self.floor(j) - vj) / period)
            .min(hi);
        // `largest_in` asks `ok(hi)` first: the common case, nothing to cap, costs one check.
        let a = largest_in(lo, hi, TTC_BISECTIONS, ok)?;
        if a >= hi {
            return None;
        }
        let other = self.input.ids[i].to_string();
        Some((a, OverrideReason::Ttc { other }))
    }

    /// Whether `i` leads `j` at an area (`i`'s stretch `start_i..end_i`, `j`'s starting at
    /// `start_j`) it has not left, and if so when it will have left it (infinite for an
    /// obstacle). None: `i` does not constrain `j` there.
    fn leader_exit(
        &self,
        j: usize,
        i: usize,
        start_i: f64,
        end_i: f64,
        start_j: f64,
        decided: &Decided,
    ) -> Option<f64> {
        let input = self.input;
        let ai = self.agent(i);
        let end_i = end_i + self.len_extra(i);
        // A stale vehicle may be anywhere from the least it can have travelled on.
        let s_i_min = input.s_least_m[i];
        if s_i_min > end_i {
            return None; // i has left it
        }
        if input.ghost[i]
            && s_i_min <= self.cz_stop(i)
            && self.cz_stop(i) < start_i - self.len_extra(i)
        {
            return None; // i stands still before its stop line
        }
        // Who leads: the earlier in the priority order. The order is total, so nobody waits in
        // a circle. An obstacle cannot be trusted to yield: a vehicle ahead of it in the order
        // that can still stop yields to it as well, while a committed one goes on and clears
        // the area.
        let i_leads = self.rank[i] < self.rank[j];
        let yields_to_obstacle =
            self.obstacle[i] && !self.obstacle[j] && self.can_stop_before(j, start_j);
        if !(i_leads || yields_to_obstacle) {
            return None;
        }
        if self.obstacle[i] {
            return Some(f64::INFINITY);
        }
        // Not counting on the leader speeding up: its acceleration may be capped later by
        // vehicles ahead of it.
        Some(time_to_travel(
            end_i - ai.s_m,
            ai.state.speed_mps,
            decided.accel_mps2[i].min(0.0),
            self.config.limits.speed_max_mps,
            decided.floor_mps[i],
        ))
    }

    /// Room from `j` to its stop line for an area starting at `start_j`: the conflict-zone
    /// entry less the margin, or the area's start less it if that comes first.
    fn room_to_line(&self, j: usize, start_j: f64) -> f64 {
        self.cz_stop(j).min(start_j - self.sc.stop_margin_m) - self.agent(j).s_m
    }

    /// Room from `j` to the edge itself: the conflict-zone entry or the area's start.
    fn room_to_edge(&self, j: usize, start_j: f64) -> f64 {
        let entry = self.x.routes[self.agent(j).route].cz_entry_s_m;
        entry.min(start_j) - self.agent(j).s_m
    }

    /// Whether `j` can still stop before that edge braking at b_max after the response time.
    fn can_stop_before(&self, j: usize, start_j: f64) -> bool {
        let aj = self.agent(j);
        let b_max = self.sc.rss_brake_max_mps2;
        aj.class == VehicleClass::RV
            && stop_distance(aj.state.speed_mps, -b_max, self.sc.response_time_s, b_max)
                <= self.room_to_edge(j, start_j)
    }

    /// The cap on `j` at one area where `i` leads and leaves at `t_exit_i` (s from now):
    /// - `j` can still stop and `i` is committed (and trusted): approach so as to arrive no
    ///   earlier than `i`'s exit plus the gap (`Gap`);
    /// - `j` can still stop otherwise: keep that ability with b_safe until `i` has left
    ///   (`Yield`);
    /// - `j` cannot stop before the zone: arrive no earlier than the exit plus the gap without
    ///   going below the in-zone floor (`Gap`); where no such speed exists, slow down so as to
    ///   keep the ability to stop before the contested area itself with b_safe
    ///   (`YieldInZone`: stop-ability is judged at the area, not at the zone entry); and only
    ///   when even that is lost, brake at b_max (`Emergency`).
    fn area_cap(&self, j: usize, leader: &AreaLeader) -> (f64, OverrideReason) {
        let (i, area, t_exit_i) = (leader.i, &leader.area, leader.t_exit_s);
        let sc = self.sc;
        let aj = self.agent(j);
        let vj = aj.state.speed_mps;
        let b_max = sc.rss_brake_max_mps2;
        let v_max = self.config.limits.speed_max_mps;
        let other = self.input.ids[i].to_string();
        let point = area.point;
        let need = t_exit_i + sc.gap_min_s;
        let d_area = area.start_j - aj.s_m;
        let can_stop = self.can_stop_before(j, area.start_j);
        if can_stop && self.committed[i] && !self.obstacle[i] {
            let ok = |a: f64| time_to_travel(d_area, vj, a, v_max, 0.0) >= need;
            let a = largest(-b_max, self.accel_max(), ok).unwrap_or(-b_max);
            return (a, OverrideReason::Gap { other, point });
        }
        if can_stop {
            // Stop at the line if b_safe still can, else (it crept past) before the edge.
            let line = self.room_to_line(j, area.start_j);
            let safe_stop = stop_distance(vj, -sc.brake_mps2, sc.response_time_s, sc.brake_mps2);
            let room = if safe_stop <= line {
                line
            } else {
                self.room_to_edge(j, area.start_j)
            };
            let a = largest(-b_max, self.accel_max(), |a| {
                stop_distance(vj, a, sc.response_time_s, sc.brake_mps2) <= room
            })
            .unwrap_or(-b_max);
            return (a, OverrideReason::Yield { other, point });
        }
        let floor = self.floor(j);
        let ok = |a: f64| time_to_travel(d_area, vj, a, v_max, floor) >= need;
        if let Some(a) = largest(-b_max, self.accel_max(), ok) {
            return (a, OverrideReason::Gap { other, point });
        }
        if vj < 0.05 {
            return (self.hold(j), OverrideReason::Gap { other, point });
        }
        let room = area.start_j - sc.stop_margin_m - sc.in_zone_stop_margin_m - aj.s_m;
        let keeps_stop = |a: f64| stop_distance(vj, a, sc.response_time_s, sc.brake_mps2) <= room;
        match largest(-sc.brake_mps2, self.accel_max(), keeps_stop) {
            Some(a) => (a, OverrideReason::YieldInZone { other, point }),
            None => (-b_max, OverrideReason::Emergency { other }),
        }
    }

    /// Following distance: after one response time with `j` at the cap and its lane leader
    /// braking at b_max, the RSS safe distance (plus the standstill gap) must still hold. A
    /// stale leader may have stopped at any moment since its report: it counts as standing at
    /// the least it can have travelled; a stale follower is as far on as it can be.
    fn following(&self, j: usize) -> Option<(f64, OverrideReason)> {
        let sc = self.sc;
        let input = self.input;
        let aj = self.agent(j);
        let l = aj.leader?;
        let al = self.agent(l.agent);
        let rho = sc.response_time_s;
        let b_max = sc.rss_brake_max_mps2;
        let v_max = self.config.limits.speed_max_mps;
        let (s_l, vf) = if input.stale[l.agent] {
            (input.s_least_m[l.agent], 0.0)
        } else {
            (al.s_m, al.state.speed_mps)
        };
        let (s_j, vj) = if input.stale[j] {
            let age = input.report_age_s[j];
            let a = input.reported_accel_mps2[j].max(0.0);
            let vj = aj.state.speed_mps;
            (
                aj.s_m + distance_during(vj, a, age),
                (vj + a * age).min(v_max),
            )
        } else {
            (aj.s_m, aj.state.speed_mps)
        };
        let gap = s_l - l.offset_m - s_j - 0.5 * (aj.params.length_m + al.params.length_m);
        let a_acc = sc.rss_accel_max_mps2;
        let dmin = |vr: f64, vf: f64| rss_gap_m(sc, vr, vf);
        let safe_after = |a: f64| {
            let vr1 = (vj + a * rho).max(0.0);
            let vf1 = (vf - b_max * rho).max(0.0);
            gap + distance_during(vf, -b_max, rho) - distance_during(vj, a, rho) >= dmin(vr1, vf1)
        };
        let other = input.ids[l.agent].to_string();
        let a_hi = self.accel_max().min(a_acc);
        Some(match largest(-b_max, a_hi, safe_after) {
            Some(a) => (a, OverrideReason::Following { other }),
            // All but standing (it stops within a tick at b_safe) too close behind its leader:
            // hold, which stops it within millimetres, as braking at b_max would; not an
            // emergency. (A queue creeping at a few cm/s on a noisy link used to count one
            // emergency stop per tick here.)
            None if vj <= sc.brake_mps2 * self.config.tick.period_s() => {
                (self.hold(j), OverrideReason::Following { other })
            }
            None => (-b_max, OverrideReason::Emergency { other }),
        })
    }

    /// The tightest cap binds (never below −b_max); the caps below the decision are its
    /// reasons, counted in the report: an emergency (unless `j` is an obstacle itself), and a
    /// comfort exceedance when the result brakes harder than the jerk limit allows.
    fn resolve(
        &self,
        j: usize,
        decided: f64,
        caps: Vec<(f64, OverrideReason)>,
        report: &mut SupervisorReport,
    ) -> (f64, Vec<OverrideReason>) {
        let b_max = self.sc.rss_brake_max_mps2;
        let cap = caps.iter().map(|c| c.0).fold(f64::INFINITY, f64::min);
        let a = decided.min(cap).max(-b_max);
        let binding: Vec<OverrideReason> = caps
            .into_iter()
            .filter(|(c, _)| *c < decided - 1e-9)
            .map(|(_, r)| r)
            .collect();
        if binding.is_empty() {
            return (a, binding);
        }
        report.overrides += 1;
        for r in &binding {
            match r {
                OverrideReason::Yield { .. } => report.yields += 1,
                OverrideReason::YieldInZone { .. } => report.in_zone_yields += 1,
                OverrideReason::Gap { .. } => report.gaps += 1,
                OverrideReason::Following { .. } => report.following += 1,
                OverrideReason::Ttc { .. } => report.ttc += 1,
                OverrideReason::Emergency { .. } | OverrideReason::NonCompliant => {}
            }
        }
        let period = self.config.tick.period_s();
        let below_floor = self.agent(j).state.speed_mps + a * period < self.sc.cz_min_speed_mps;
        let emergency = binding.iter().any(|r| match r {
            OverrideReason::Emergency { .. } => true,
            OverrideReason::YieldInZone { .. } => below_floor,
            _ => false,
        });
        if emergency && !self.obstacle[j] {
            report.emergencies += 1;
        }
        let jerk_floor = self.agent(j).accel_prev_mps2 - self.config.limits.jerk_max_mps3 * period;
        if a < jerk_floor - 1e-9 {
            report.comfort_exceedances += 1;
        }
        (a, binding)
    }
}

/// The commands decided so far this tick (in priority order), and the least speed each
/// vehicle is counted on to keep.
struct Decided {
    accel_mps2: Vec<f64>,
    floor_mps: Vec<f64>,
}

/// One conflict area as `j` sees it: where its stretch starts on `j`'s route, and the point.
struct Area {
    start_j: f64,
    point: [f64; 2],
}

/// A vehicle `i` that leads `j` at a conflict area, and when it will have left it (s from now;
/// infinite for an obstacle).
struct AreaLeader {
    i: usize,
    area: Area,
    t_exit_s: f64,
}

/// Kept above `safety.ttc_min_s` by the TTC rule (s): a vehicle reaches a new acceleration
/// at the jerk limit, not at once, and the measure samples every 10 ms between ticks (our
/// choice; without it Case 3's V1–V3 ended 3 ms below the bound).
const TTC_MARGIN_S: f64 = 0.05;

/// Bisections of the TTC rule's search (each a TTC search): the cap to within 2⁻¹² of the
/// acceleration range, about 2 mm/s².
const TTC_BISECTIONS: u32 = 12;

/// The supervisor's own priority order, kept between ticks: vehicles join at its end in the
/// order they are first seen (first come, first served, so nobody starves); committed vehicles
/// come first; two neighbours that can both still stop swap when the game plans the later one
/// to arrive more than the hysteresis earlier (one swap per position per tick), unless they
/// share a lane or the earlier one has been overtaken `max_overtaken` times.
fn own_order(
    config: &Config,
    x: &Intersection,
    input: &SupervisorInput,
    state: &mut SupervisorState,
    committed: &[bool],
) -> Vec<usize> {
    let sc = &config.safety;
    let n = input.agents.len();
    let tier = |i: usize| if committed[i] { 1u8 } else { 2 };
    let lane = |i: usize| {
        let r = &x.routes[input.agents[i].route];
        (r.entry_arm, r.lane)
    };
    let index_of: BTreeMap<&str, usize> = (0..n).map(|i| (input.ids[i], i)).collect();
    let mut order: Vec<usize> = state
        .order
        .iter()
        .filter_map(|id| index_of.get(id.as_str()).copied())
        .collect();
    let keys: Vec<f64> = (0..n).map(|i| state.vehicles[input.ids[i]].key_s).collect();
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
