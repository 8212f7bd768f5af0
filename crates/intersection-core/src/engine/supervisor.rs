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
//!   baseline's (`SupervisorInput::order`) with committed vehicles first (with
//!   `schedule.give_way_in_zone`, except the tail of their order that may still give way inside
//!   the zone, [`may_give_way_in_zone`]; the order among committed vehicles never changes), or
//!   else its own:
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
use super::geometry::footprint::Body;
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
    /// Decisions capped because the vehicle does not follow its decisions (`NonCompliant`).
    pub non_compliant_caps: u32,
    /// Committed vehicles the priority order puts after a vehicle that can still stop before
    /// the zone: they give way inside it (`schedule.give_way_in_zone`).
    pub giving_way: u32,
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
    /// The policy's order may put a committed vehicle after others where it can still give
    /// way inside the zone ([`may_give_way_in_zone`] at b_safe): the order planner's, with
    /// `schedule.give_way_in_zone`. Such a vehicle keeps the policy's place; every other
    /// committed vehicle still comes first.
    pub give_way_in_zone: bool,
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

/// Where vehicle `j` would stop if it gave way inside the conflict zone: before the first
/// contested conflict area ahead of it on its route (one whose other route carries a vehicle
/// that has not left it), its start grown by `j`'s extra length, less `stop_margin_m` and
/// `in_zone_stop_margin_m`. None while `j` is inside a contested area, or has none ahead.
/// `on_route` lists the agents by route.
fn in_zone_stop_line_m(
    config: &Config,
    x: &Intersection,
    agents: &[Agent],
    on_route: &[Vec<usize>],
    j: usize,
) -> Option<f64> {
    let sc = &config.safety;
    let a = &agents[j];
    let extra = length_extra_m(config, a.params.length_m);
    let mut next: Option<f64> = None;
    for &k in &x.conflicts_of_route[a.route] {
        let cp = &x.conflict_points[k];
        let (start, end) = cp.area_on(a.route);
        let (start, end) = (start - extra, end + extra);
        let other = cp.other(a.route);
        let (_, end_other) = cp.area_on(other);
        let contested = on_route[other].iter().any(|&i| {
            i != j && agents[i].s_m <= end_other + length_extra_m(config, agents[i].params.length_m)
        });
        if a.s_m > end || !contested {
            continue; // left it, or nobody else will be there
        }
        if a.s_m >= start {
            return None; // inside it
        }
        next = Some(next.map_or(start, |n: f64| n.min(start)));
    }
    next.map(|start| start - sc.stop_margin_m - sc.in_zone_stop_margin_m)
}

/// The committed vehicles that may still give way inside the conflict zone, and where each
/// would stop (see [`may_give_way_in_zone`]).
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct GiveWay {
    /// Per agent, its in-zone stop line where it may give way.
    pub(crate) line_m: Vec<Option<f64>>,
    /// Those vehicles in the order they had among the committed ones: they keep it.
    pub(crate) order: Vec<usize>,
}

/// Which vehicles may still give way inside the conflict zone (docs/MODEL.md §8.8, item 8),
/// and where they would stop: committed ones (`committed`), not `excluded`, at the in-zone
/// floor speed or above, outside every contested conflict area, that braking at `brake_mps2`
/// from now on would stand still before their in-zone stop line ([`in_zone_stop_line_m`]).
///
/// Committed vehicles keep the order they had among themselves (`before`: each one's rank in
/// last tick's priority order; those without one come after, by index), and none may be put after
/// one that can still stop unless all the committed vehicles after it may too: so only the
/// tail of that order may give way, and the order among committed vehicles never changes.
/// Where a committed vehicle cannot, none of the vehicles ahead of it on its lane may either:
/// it could not wait behind one that waits. The order planner asks this at the comfortable
/// rate (whom it may plan to give way); the supervisor at b_safe (whom it lets keep the
/// planner's place).
pub(crate) fn may_give_way_in_zone(
    config: &Config,
    x: &Intersection,
    agents: &[Agent],
    committed: &[bool],
    excluded: &[bool],
    before: &[Option<usize>],
    brake_mps2: f64,
) -> GiveWay {
    let sc = &config.safety;
    let n = agents.len();
    let mut on_route: Vec<Vec<usize>> = vec![Vec::new(); x.routes.len()];
    for (i, a) in agents.iter().enumerate() {
        on_route[a.route].push(i);
    }
    let line = |i: usize| {
        let a = &agents[i];
        let v = a.state.speed_mps;
        if !(committed[i] && !excluded[i] && a.class != VehicleClass::OV) || v < sc.cz_min_speed_mps
        {
            return None;
        }
        in_zone_stop_line_m(config, x, agents, &on_route, i)
            .filter(|line| v * v / (2.0 * brake_mps2) <= line - a.s_m)
    };
    let mut line_m: Vec<Option<f64>> = (0..n).map(line).collect();
    let mut order: Vec<usize> = (0..n).filter(|&i| committed[i]).collect();
    order.sort_by_key(|&i| (before[i].unwrap_or(usize::MAX), i));
    // Each pass only takes vehicles out, so this ends within n passes.
    for _ in 0..=n {
        let mut changed = false;
        // The lane leaders of a committed vehicle that cannot give way cannot either.
        for i in 0..n {
            if committed[i] && line_m[i].is_none() {
                let mut leader = agents[i].leader;
                for _ in 0..n {
                    let Some(l) = leader else { break };
                    changed |= line_m[l.agent].take().is_some();
                    leader = agents[l.agent].leader;
                }
            }
        }
        // Only the tail of the committed order may give way.
        if let Some(last) = order.iter().rposition(|&i| line_m[i].is_none()) {
            for &i in &order[..last] {
                changed |= line_m[i].take().is_some();
            }
        }
        if !changed {
            break;
        }
    }
    order.retain(|&i| line_m[i].is_some());
    GiveWay { line_m, order }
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
    let obstacle: Vec<bool> = (0..n).map(|i| input.stale[i] || noncompliant[i]).collect();
    let (first, gives_way) = firm(config, x, input, state, &committed, &obstacle);
    let order = priority_order(config, x, input, state, &first, &gives_way);
    state.order = order.iter().map(|&i| input.ids[i].to_string()).collect();
    let mut rank = vec![0u32; n];
    for (r, &i) in order.iter().enumerate() {
        rank[i] = r as u32;
    }
    let mut on_route: Vec<Vec<usize>> = vec![Vec::new(); x.routes.len()];
    for (i, a) in input.agents.iter().enumerate() {
        on_route[a.route].push(i);
    }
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

    let mut report = SupervisorReport {
        giving_way: giving_way(&order, &committed),
        ..SupervisorReport::default()
    };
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
        let (a, binding) = rules.supervise_one(j, accel[j], &mut decided, &mut report);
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

/// The vehicles the priority order puts first: the committed ones, except, where the policy's
/// order may ask it (`SupervisorInput::give_way_in_zone`), those that can still give way
/// inside the zone braking at b_safe (obstacles never: they are not trusted to).
fn firm(
    config: &Config,
    x: &Intersection,
    input: &SupervisorInput,
    state: &SupervisorState,
    committed: &[bool],
    obstacle: &[bool],
) -> (Vec<bool>, Vec<usize>) {
    if !(input.give_way_in_zone && input.order.is_some()) {
        return (committed.to_vec(), Vec::new());
    }
    let before = previous_ranks(input.ids, &state.order);
    let may = may_give_way_in_zone(
        config,
        x,
        input.agents,
        committed,
        obstacle,
        &before,
        config.safety.brake_mps2,
    );
    let firm = committed
        .iter()
        .zip(&may.line_m)
        .map(|(&c, m)| c && m.is_none())
        .collect();
    (firm, may.order)
}

/// Each vehicle's place in a previous priority order (`order`, by id), if it had one.
pub(crate) fn previous_ranks(ids: &[&str], order: &[String]) -> Vec<Option<usize>> {
    let rank: BTreeMap<&str, usize> = order
        .iter()
        .enumerate()
        .map(|(k, id)| (id.as_str(), k))
        .collect();
    ids.iter().map(|id| rank.get(id).copied()).collect()
}

/// How many committed vehicles `order` puts after one that is not committed.
fn giving_way(order: &[usize], committed: &[bool]) -> u32 {
    let first_free = order.iter().position(|&i| !committed[i]);
    first_free.map_or(0, |k| {
        order[k..].iter().filter(|&&i| committed[i]).count() as u32
    })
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

/// The one priority order over all vehicles: a policy's, with the `firm` vehicles (the
/// committed ones but those `giving_way`, [`firm`]) first (`policy_order`), or the
/// supervisor's own, kept between ticks (`own_order`, where `firm` is `committed`).
fn priority_order(
    config: &Config,
    x: &Intersection,
    input: &SupervisorInput,
    state: &mut SupervisorState,
    firm: &[bool],
    giving_way: &[usize],
) -> Vec<usize> {
    match input.order {
        Some(policy) => policy_order(input, state, policy, firm, giving_way),
        None => own_order(config, x, input, state, firm),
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
                    clears: self.committed[i] && !self.obstacle[i] && decided.floor_mps[i] > 0.0,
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
        // Both footprints are the larger of the two vehicles' (each turned on an arc by its own
        // side slip): the rule errs on the side of a longer body.
        let larger = |a: &Agent| Body {
            length_m: ai.params.length_m.max(aj.params.length_m),
            width_m: ai.params.width_m.max(aj.params.width_m),
            ..a.params.body()
        };
        let ahead = |a: &Agent, accel: f64, dt: f64| Mover {
            route: a.route,
            s_m: a.s_m + distance_during(a.state.speed_mps, accel, dt),
            speed_mps: (a.state.speed_mps + accel * dt).max(0.0),
            body: larger(a),
        };
        // A decision is applied from the next tick on, and for as long as the response time
        // if the next ones are lost: the TTC must hold at both ends.
        let ends = [self.config.tick.period_s(), self.sc.response_time_s];
        let a_i = decided.accel_mps2[i];
        let horizon_s = bound + TTC_MARGIN_S;
        let ok = |a: f64| {
            ends.iter().all(|&dt| {
                let (lead, me) = (ahead(ai, a_i, dt), ahead(aj, a, dt));
                !touch_within(self.x, lead, me, horizon_s)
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
        // Who leads: one already inside the area before one that has not entered its own
        // stretch (the order may disagree: a vehicle made to yield late, or stale for a tick,
        // can come to rest inside it); otherwise the earlier in the priority order, which is
        // total, so nobody waits in a circle at one area (docs/MODEL.md §8.3). An obstacle
        // cannot be trusted to yield: a vehicle ahead of it in the order that can still stop
        // yields to it as well, while a committed one goes on and clears the area.
        let i_inside = s_i_min >= start_i - self.len_extra(i);
        let j_inside = self.agent(j).s_m >= start_j;
        let i_leads = if i_inside != j_inside {
            i_inside
        } else {
            self.rank[i] < self.rank[j]
        };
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
    /// - `j` can still stop and `i` will clear the area (`AreaLeader::clears`): approach so as
    ///   to arrive no earlier than `i`'s exit plus the gap (`Gap`);
    /// - `j` can still stop otherwise: keep that ability with b_safe until `i` has left
    ///   (`Yield`);
    /// - `j` cannot stop before the zone and `i` will clear the area: arrive no earlier than
    ///   the exit plus the gap without going below the in-zone floor (`Gap`);
    /// - where no such speed exists, or `i` may yet stop (it can still stop before the zone,
    ///   or gives way inside it: `j` gives way inside the zone behind it), slow down so as to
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
        if can_stop && leader.clears {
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
        if leader.clears {
            let floor = self.floor(j);
            let ok = |a: f64| time_to_travel(d_area, vj, a, v_max, floor) >= need;
            if let Some(a) = largest(-b_max, self.accel_max(), ok) {
                return (a, OverrideReason::Gap { other, point });
            }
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

    /// One vehicle, after every vehicle before it in the priority order: the caps of each rule
    /// (non-compliance, conflict-area exclusion, time to collision, following distance), of
    /// which the tightest binds; the result joins `decided` for the vehicles after it.
    fn supervise_one(
        &self,
        j: usize,
        accel: f64,
        decided: &mut Decided,
        report: &mut SupervisorReport,
    ) -> (f64, Vec<OverrideReason>) {
        let mut caps: Vec<(f64, OverrideReason)> = Vec::new();
        caps.extend(self.noncompliance(j));
        let leaders = self.area_leaders(j, decided);
        caps.extend(leaders.iter().map(|l| self.area_cap(j, l)));
        caps.extend(self.time_to_collision(j, &leaders, decided));
        caps.extend(self.following(j));
        let (a, binding) = self.resolve(j, accel, caps, report);
        decided.accel_mps2[j] = a;
        if binding
            .iter()
            .any(|r| matches!(r, OverrideReason::YieldInZone { .. }))
        {
            decided.floor_mps[j] = 0.0; // it may stop: nobody counts on its floor
        }
        (a, binding)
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
                OverrideReason::NonCompliant => report.non_compliant_caps += 1,
                OverrideReason::Emergency { .. } => {}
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
    /// The leader is committed, trusted and keeps its in-zone floor: it will go on and clear
    /// the area. Only then may a follower time its arrival on the exit instead of keeping the
    /// ability to stop before the area.
    clears: bool,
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

/// A policy's order with the `firm` vehicles (those that cannot wait for anyone) first, in
/// the order they had; then the rest in the policy's order, except that the committed
/// vehicles `giving_way` keep theirs among themselves (a merge of the two by the policy's
/// places).
fn policy_order(
    input: &SupervisorInput,
    state: &SupervisorState,
    policy: &[usize],
    firm: &[bool],
    giving_way: &[usize],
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
    let mut first: Vec<usize> = (0..n).filter(|&i| firm[i]).collect();
    first.sort_by_key(|&i| {
        (
            before.get(input.ids[i]).copied().unwrap_or(usize::MAX),
            place[i],
            i,
        )
    });
    let mut free: Vec<usize> = (0..n)
        .filter(|&i| !firm[i] && !giving_way.contains(&i))
        .collect();
    free.sort_by_key(|&i| (place[i], i));
    first.extend(merge_by(&free, giving_way, |i| (place[i], i)));
    first
}

/// The two sequences interleaved, each in its own order: at every step the head with the
/// smaller key goes first.
fn merge_by<K: Ord>(a: &[usize], b: &[usize], key: impl Fn(usize) -> K) -> Vec<usize> {
    let (mut i, mut j) = (0, 0);
    let mut out = Vec::with_capacity(a.len() + b.len());
    while i < a.len() || j < b.len() {
        let take_a = j >= b.len() || (i < a.len() && key(a[i]) <= key(b[j]));
        if take_a {
            out.push(a[i]);
            i += 1;
        } else {
            out.push(b[j]);
            j += 1;
        }
    }
    out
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

#[cfg(test)]
mod give_way_tests {
    use super::*;
    use crate::engine::roles::make_agent;
    use crate::engine::vehicle_model::{State, VehicleParams};

    /// A vehicle on `route` at arc length `s_m` and `speed_mps`.
    fn on(c: &Config, x: &Intersection, vehicle: usize, route: usize, s_m: f64, v: f64) -> Agent {
        let path = &x.routes[route].path;
        let p = path.point_at(s_m);
        let state = State {
            x_m: p.x,
            y_m: p.y,
            heading_rad: path.heading_at(s_m),
            speed_mps: v,
        };
        let params = VehicleParams::from_config(&c.vehicle);
        make_agent(c, x, vehicle, route, params, state, 0.0, 0.0, 0.0)
    }

    /// Which of `agents` may give way, at b_safe, nobody excluded.
    fn may(c: &Config, x: &Intersection, agents: &[Agent]) -> Vec<Option<f64>> {
        let committed: Vec<bool> = agents.iter().map(|a| is_committed(c, x, a)).collect();
        let excluded = vec![false; agents.len()];
        let before: Vec<Option<usize>> = (0..agents.len()).map(Some).collect();
        let brake = c.safety.brake_mps2;
        may_give_way_in_zone(c, x, agents, &committed, &excluded, &before, brake).line_m
    }

    /// Stop-ability is judged at the contested area: a committed vehicle inside the zone, short
    /// of the one area another vehicle will cross, may give way there while braking at the
    /// rate asked would stop it before that area's in-zone stop line; not once it is inside
    /// the area, too fast, or with nobody to give way to; and not ahead of a committed lane
    /// follower that could not.
    #[test]
    fn who_may_give_way_inside_the_zone() {
        let c = Config::default();
        let x = Intersection::from_config(&c).unwrap();
        let sc = &c.safety;
        let margins = sc.stop_margin_m + sc.in_zone_stop_margin_m;
        // A crossing whose area on route `a` begins at least 8 m into the zone, with no other
        // area of route `a` on route `b`.
        let (a, b, start) = x
            .conflict_points
            .iter()
            .filter_map(|cp| {
                let (a, b) = (cp.route_a, cp.route_b);
                let start = cp.area_on(a).0;
                let once = x.conflicts_of_route[a]
                    .iter()
                    .filter(|&&k| x.conflict_points[k].other(a) == b)
                    .count()
                    == 1;
                (a != b && once && start - x.routes[a].cz_entry_s_m >= 8.0).then_some((a, b, start))
            })
            .next()
            .expect("a crossing well inside the zone");
        let entry = x.routes[a].cz_entry_s_m;
        let s_j = entry + 0.5;
        let line = start - margins;
        assert!(line - s_j > 2.0, "room to stop: {}", line - s_j);
        let v_slow = (2.0 * sc.brake_mps2 * (line - s_j - 0.5))
            .sqrt()
            .max(sc.cz_min_speed_mps);
        let other = on(&c, &x, 1, b, x.routes[b].cz_entry_s_m - 15.0, 5.0);
        let mut checked = 0;

        let got = may(&c, &x, &[on(&c, &x, 0, a, s_j, v_slow), other.clone()]);
        assert!(is_committed(&c, &x, &on(&c, &x, 0, a, s_j, v_slow)));
        assert_eq!(got[0], Some(line), "slow, short of the contested area");
        assert_eq!(got[1], None, "not committed");
        checked += 2;

        let fast = (2.0 * sc.brake_mps2 * (line - s_j) + 1.0).sqrt();
        let got = may(&c, &x, &[on(&c, &x, 0, a, s_j, fast), other.clone()]);
        assert_eq!(
            got[0], None,
            "too fast to stop before the line at {fast} m/s"
        );
        checked += 1;

        let got = may(
            &c,
            &x,
            &[on(&c, &x, 0, a, start + 0.5, v_slow), other.clone()],
        );
        assert_eq!(got[0], None, "inside the contested area");
        checked += 1;

        let got = may(&c, &x, &[on(&c, &x, 0, a, s_j, v_slow)]);
        assert_eq!(got[0], None, "nobody to give way to");
        checked += 1;

        let got = may(
            &c,
            &x,
            &[
                on(&c, &x, 0, a, s_j, sc.cz_min_speed_mps * 0.5),
                other.clone(),
            ],
        );
        assert_eq!(got[0], None, "below the in-zone floor");
        checked += 1;

        // A committed follower just behind, too fast to stop before the line: its leader may
        // not give way either (the follower could not wait behind it).
        let mut leader = on(&c, &x, 0, a, s_j, v_slow);
        leader.leader = None;
        let mut follower = on(&c, &x, 2, a, entry - 1.0, 8.0);
        follower.leader = Some(super::super::cost::Leader {
            agent: 0,
            offset_m: 0.0,
        });
        assert!(is_committed(&c, &x, &follower));
        let got = may(&c, &x, &[leader, other, follower]);
        assert_eq!(got, vec![None, None, None]);
        checked += 1;
        assert_eq!(checked, 7);
    }

    /// Only the tail of last tick's committed order may give way: a committed vehicle that
    /// cannot takes every one before it in that order with it, so the order among committed
    /// vehicles never changes.
    #[test]
    fn only_the_tail_of_the_committed_order_gives_way() {
        let c = Config::default();
        let x = Intersection::from_config(&c).unwrap();
        let brake = c.safety.brake_mps2;
        // Two committed vehicles on crossing routes, each short of the area they share.
        let cp = x
            .conflict_points
            .iter()
            .find(|cp| {
                cp.route_a != cp.route_b
                    && [cp.route_a, cp.route_b]
                        .iter()
                        .all(|&r| cp.area_on(r).0 - x.routes[r].cz_entry_s_m >= 8.0)
            })
            .expect("a crossing well inside the zone on both routes");
        let (a, b) = (cp.route_a, cp.route_b);
        let slow = 1.5;
        let fast = 8.0;
        let ja = on(&c, &x, 0, a, x.routes[a].cz_entry_s_m + 0.5, slow);
        let jb = on(&c, &x, 1, b, x.routes[b].cz_entry_s_m + 0.5, fast);
        let agents = [ja, jb];
        let committed = [true, true];
        assert!(agents.iter().all(|v| is_committed(&c, &x, v)));
        let none = [false, false];
        let may = |before: [Option<usize>; 2]| {
            may_give_way_in_zone(&c, &x, &agents, &committed, &none, &before, brake)
        };
        // The slow one last: it may give way (the fast one cannot stop in time).
        let tail = may([Some(1), Some(0)]);
        assert!(
            tail.line_m[0].is_some() && tail.line_m[1].is_none(),
            "{tail:?}"
        );
        assert_eq!(tail.order, vec![0]);
        // The slow one first: the fast one after it cannot wait, so neither may.
        let head = may([Some(0), Some(1)]);
        assert_eq!(head.line_m, vec![None, None]);
        assert!(head.order.is_empty());
    }

    /// Merging keeps each sequence's own order and takes the smaller key first.
    #[test]
    fn merge_keeps_both_orders() {
        let place = [5usize, 1, 3, 0, 4];
        // `b` is out of key order (4 before 2): it stays so.
        let merged = merge_by(&[3, 1, 0], &[4, 2], |i| place[i]);
        assert_eq!(merged, vec![3, 1, 4, 2, 0]);
        let merged = merge_by(&[1, 0], &[3, 2], |i| place[i]);
        assert_eq!(merged, vec![3, 1, 2, 0]);
    }

    /// The count of committed vehicles ordered after one that is not.
    #[test]
    fn giving_way_counts_committed_vehicles_after_a_free_one() {
        let committed = [true, false, true, true];
        assert_eq!(giving_way(&[0, 2, 1, 3], &committed), 1);
        assert_eq!(giving_way(&[1, 0, 2, 3], &committed), 3);
        assert_eq!(giving_way(&[0, 2, 3, 1], &committed), 0);
    }
}
