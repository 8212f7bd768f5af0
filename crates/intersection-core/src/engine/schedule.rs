//! Conflict-area time slots, and the two baseline policies built on them (docs/BASELINES.md):
//!
//! - **`fcfs`**: reservations in the style of AIM (Dresner & Stone 2008). A vehicle requests
//!   once it is in the decision zone and its lane leader holds a grant (lane FIFO); requests
//!   are served in the order they were made and never reordered. Each tick a forward pass over
//!   that order gives every vehicle the earliest conflict-zone arrival at which each conflict
//!   area on its route is free of the earlier vehicles' occupancy by `safety.gap_min_s`, and
//!   a comfortable speed profile that meets it: slow early, then cross fast.
//! - **`signal`**: a fixed-time light (`engine::signal`); this module gives it the same
//!   "go" and "stop at the line" commands.
//!
//! The timing is a pure function of the agents and the request order; the order is the only
//! state ([`ScheduleState`]). The supervisor then checks every command as it does the game's:
//! the policy proposes, the supervisor disposes (it takes the policy's order as its priority).

use super::cost::{Agent, Leader};
use super::geometry::{Intersection, VehicleClass};
use super::kinematics::distance_up_to;
use super::supervisor::{
    is_committed, length_extra_m, may_give_way_in_zone, rss_gap_m, time_to_travel,
};
use crate::config::Config;
use std::cell::RefCell;
use std::collections::{BTreeMap, BTreeSet, HashMap};

pub use super::order::{game_slots, OrderObjective};

/// Comfortable rates and the speed limit, the profile's bounds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rates {
    pub accel_mps2: f64,
    pub brake_mps2: f64,
    pub v_max_mps: f64,
}

impl Rates {
    /// The schedule's comfortable rates and the speed limit of `config`.
    pub fn from_config(config: &Config) -> Rates {
        Rates {
            accel_mps2: config.schedule.comfort_accel_mps2,
            brake_mps2: config.schedule.comfort_brake_mps2,
            v_max_mps: config.limits.speed_max_mps,
        }
    }
}

/// A plan to reach the conflict-zone entry: when, how fast, and the acceleration to apply now.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Approach {
    pub arrive_s: f64,
    pub arrive_speed_mps: f64,
    pub accel_now_mps2: f64,
}

/// The profile "change speed to `v_c` at a comfortable rate, hold it, then accelerate to the
/// speed limit so as to reach the entry `d` metres on as fast as possible" from speed `v0`.
/// Arrival time falls as `v_c` rises, so [`meet`] can search it.
pub fn approach(d: f64, v0: f64, v_c: f64, r: Rates) -> Approach {
    let v0 = v0.max(0.0);
    if d <= 0.0 {
        return Approach {
            arrive_s: 0.0,
            arrive_speed_mps: v0,
            accel_now_mps2: r.accel_mps2,
        };
    }
    let rate1 = if v_c < v0 {
        -r.brake_mps2
    } else {
        r.accel_mps2
    };
    let t1 = (v_c - v0) / rate1;
    let d1 = 0.5 * (v0 + v_c) * t1;
    if d1 >= d {
        // The entry comes during the speed change: d = v0·t + ½·rate1·t².
        let disc = (v0 * v0 + 2.0 * rate1 * d).max(0.0);
        let t = 2.0 * d / (v0 + disc.sqrt()).max(1e-9);
        return Approach {
            arrive_s: t,
            arrive_speed_mps: v0 + rate1 * t,
            accel_now_mps2: rate1,
        };
    }
    let rem = d - d1;
    let d3_full = (r.v_max_mps * r.v_max_mps - v_c * v_c).max(0.0) / (2.0 * r.accel_mps2);
    let (d2, v_arr) = if d3_full <= rem {
        (rem - d3_full, r.v_max_mps)
    } else {
        (0.0, (v_c * v_c + 2.0 * r.accel_mps2 * rem).sqrt())
    };
    let t3 = (v_arr - v_c) / r.accel_mps2;
    let t2 = if d2 > 0.0 { d2 / v_c.max(1e-9) } else { 0.0 };
    let accel_now = if t1 > 1e-3 {
        rate1
    } else if d2 > 1e-3 {
        0.0
    } else {
        r.accel_mps2
    };
    Approach {
        arrive_s: t1 + t2 + t3,
        arrive_speed_mps: v_arr,
        accel_now_mps2: accel_now,
    }
}

/// The slowest held speed the profile uses; a vehicle that would have to go slower stops at
/// its stop line and waits instead.
const CREEP_MPS: f64 = 0.5;

/// How a vehicle meets an arrival time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Meet {
    /// A profile that arrives at the time asked (or as early as it can, if that is later).
    Drive(Approach),
    /// Too early even at a creep: stop at the stop line and start when the time comes.
    Stop { arrive_speed_mps: f64 },
}

/// How closely [`meet`] finds the held speed (17 halvings of the speed range).
const MEET_TOLERANCE_MPS: f64 = 1e-4;

/// The profile that reaches the entry `d` metres on at `target_s` (or at its earliest).
pub fn meet(d: f64, v0: f64, target_s: f64, r: Rates) -> Meet {
    let fastest = approach(d, v0, r.v_max_mps, r);
    if target_s <= fastest.arrive_s {
        return Meet::Drive(fastest);
    }
    let slowest = approach(d, v0, CREEP_MPS, r);
    if target_s > slowest.arrive_s {
        // Leaving the stop line from (almost) standstill.
        return Meet::Stop {
            arrive_speed_mps: CREEP_MPS,
        };
    }
    let (mut lo, mut hi) = (CREEP_MPS, r.v_max_mps);
    while hi - lo > MEET_TOLERANCE_MPS {
        let mid = 0.5 * (lo + hi);
        if approach(d, v0, mid, r).arrive_s > target_s {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    Meet::Drive(approach(d, v0, hi, r))
}

/// Room at the stop line within which a standing vehicle counts as there and holds.
const AT_LINE_M: f64 = 0.5;

/// The acceleration that brings a vehicle at speed `v` to a stop within `room` metres, or
/// `go` while it need not brake harder than most of the comfortable rate yet. A vehicle that
/// stands short of the line (it stopped behind a leader that has since gone) moves up to it:
/// the head of a queue waits at the line, not a car length back.
///
/// Never harder than `most_mps2` (b_safe): one that can no longer stop at its line so (a late
/// or lost report or decision, a slot that moved) stops a little past it, as a rule within the
/// stop margin before the zone, and only the supervisor brakes harder, where the zone needs
/// it. Before, this asked for whatever the line needed, and on lossy links most hard brakes
/// were this profile finishing a stop the supervisor had begun at b_safe (docs/RESULTS.md,
/// "The planner stops at b_safe").
pub fn stop_at_line(v: f64, room: f64, go: f64, r: Rates, hold_mps2: f64, most_mps2: f64) -> f64 {
    if v < 0.05 && room < AT_LINE_M {
        return hold_mps2;
    }
    let need = v * v / (2.0 * room.max(0.05));
    if need >= 0.8 * r.brake_mps2 {
        -need.min(most_mps2)
    } else {
        go
    }
}

/// The acceleration of a vehicle with nothing to wait for: up to the speed limit comfortably.
pub fn go(v: f64, r: Rates) -> f64 {
    if v < r.v_max_mps - 0.05 {
        r.accel_mps2
    } else {
        0.0
    }
}

/// One vehicle's occupancy of one conflict area (times from now).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Slot {
    point: usize,
    in_s: f64,
    out_s: f64,
}

/// The request order, the policies' only memory.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ScheduleState {
    pub granted: Vec<Request>,
}

/// One vehicle's place in the request order.
#[derive(Debug, Clone, PartialEq)]
pub struct Request {
    pub id: String,
    /// Its route (an index into `Intersection::routes`).
    pub route: usize,
    /// Vehicles that requested after it, on a route that conflicts with its own, and have
    /// already left the zone before it: how often it has been passed so far (the order
    /// planner's starvation bound counts them, docs/MODEL.md §8.8 item 5).
    pub passed_by: u32,
}

impl ScheduleState {
    /// Per agent of `cx`, [`Request::passed_by`] (0 for a vehicle that has not requested);
    /// `requests` is what [`update_requests`] returned this tick, which lists the agents of
    /// `granted` in its order.
    pub(super) fn passed_by(&self, cx: &Context, requests: &[usize]) -> Vec<u32> {
        let mut passed = vec![0; cx.agents.len()];
        for (&i, r) in requests.iter().zip(&self.granted) {
            debug_assert_eq!(cx.ids[i], r.id, "requests follow the grants");
            passed[i] = r.passed_by;
        }
        passed
    }
}

/// Counts, for every request still present, the later requests on a conflicting route that
/// are gone (their vehicles have left the zone before it), and drops the gone ones.
fn count_departures(x: &Intersection, granted: &mut Vec<Request>, present: impl Fn(&str) -> bool) {
    let mut gone: Vec<usize> = Vec::new();
    for r in granted.iter_mut().rev() {
        if present(&r.id) {
            let passers = gone
                .iter()
                .filter(|&&g| x.routes_conflict(r.route, g))
                .count();
            r.passed_by = r.passed_by.saturating_add(passers as u32);
        } else {
            gone.push(r.route);
        }
    }
    granted.retain(|r| present(&r.id));
}

/// What a policy proposes for a tick: one acceleration per agent and the priority order the
/// supervisor is to keep (agent indices, first goes first).
#[derive(Debug, Clone, PartialEq)]
pub struct Proposal {
    pub accel_mps2: Vec<f64>,
    pub order: Vec<usize>,
    /// Planned conflict-zone arrival per agent (s from now), where the policy planned one.
    pub planned_arrival_s: Vec<Option<f64>>,
    /// Per agent, the least acceleration it must keep because a later vehicle's slot is timed
    /// on it: one inside the zone (or committed to it) clears at the comfortable rate, one
    /// whose slot is now keeps its fastest profile. None where nobody waits for it, or where
    /// it has time in hand.
    pub floor_mps2: Vec<Option<f64>>,
}

/// Facts the policies need about each agent besides its state.
pub struct Context<'a> {
    pub config: &'a Config,
    pub x: &'a Intersection,
    pub agents: &'a [Agent],
    pub ids: &'a [&'a str],
    /// Held vehicles (stale, over capacity): not planned for, they get safe commands.
    pub held: &'a [bool],
    pub in_zone: &'a [bool],
    /// Per (agent, target arrival), the arrival speed of the profile that meets it: a memo of
    /// [`meet`], a pure function of the agent's distance and speed and the rates (all fixed
    /// for the tick) and the target. The order planner times the same vehicle for the same
    /// target many times over (about four in five searches repeat one already made, in dense
    /// traffic).
    arrival_speeds: RefCell<HashMap<(usize, u64), f64, foldhash::fast::FixedState>>,
    /// Per agent, where its slot begins ([`Context::entry_m`]) and whether it is approaching
    /// ([`Context::approaching`]): fixed for the tick, asked for at every timing.
    entry_m: Vec<f64>,
    /// Per agent, where a slot begins for one not giving way inside the zone: the zone entry
    /// or the route's first conflict area, if earlier ([`Intersection::first_edge_m`]).
    first_edge_m: Vec<f64>,
    approaching: Vec<bool>,
    /// Per agent, the conflict areas on its route it has not left: (point, start, end), grown
    /// by half its length beyond the nominal one.
    areas: Vec<Vec<(usize, f64, f64)>>,
    /// Per agent, whether it is committed but may still be planned to give way inside the
    /// zone (`schedule.give_way_in_zone`): it is then approaching its next conflict area, its
    /// slot begins there, and it never holds a speed below the in-zone floor.
    gives_way: Vec<bool>,
    /// Per agent giving way inside the zone, the one that gives way before it (committed
    /// vehicles keep their order among themselves): it is placed only after that one.
    follows: Vec<Option<usize>>,
    /// Per agent, the latest arrival a slot may ask of it: that holding the in-zone floor for
    /// one that gives way inside the zone, unbounded for the others.
    latest_arrival_s: Vec<f64>,
    /// Per agent, whether it is *firm* ([`Context::keep_firm_order`]), and its rank in last
    /// tick's order.
    firm: Vec<bool>,
    previous_rank: Vec<Option<usize>>,
}

impl<'a> Context<'a> {
    /// The facts of one tick, with an empty memo. With `give_way` (each agent's rank in last
    /// tick's priority order), committed vehicles that may still give way inside the zone are
    /// planned as approaching ([`Context::let_give_way`]).
    pub fn new(
        config: &'a Config,
        x: &'a Intersection,
        agents: &'a [Agent],
        ids: &'a [&'a str],
        held: &'a [bool],
        in_zone: &'a [bool],
        give_way: Option<&[Option<usize>]>,
    ) -> Self {
        let extra: Vec<f64> = agents
            .iter()
            .map(|a| length_extra_m(config, a.params.length_m))
            .collect();
        let first_edge_m: Vec<f64> = agents
            .iter()
            .zip(&extra)
            .map(|(a, &extra)| x.first_edge_m(a.route, extra))
            .collect();
        let entry_m = first_edge_m.clone();
        let committed: Vec<bool> = agents.iter().map(|a| is_committed(config, x, a)).collect();
        let approaching: Vec<bool> = agents
            .iter()
            .zip(&entry_m)
            .zip(&committed)
            .map(|((a, &entry), &c)| a.class == VehicleClass::RV && entry - a.s_m > 0.0 && !c)
            .collect();
        let areas = agents
            .iter()
            .zip(&extra)
            .map(|(a, &extra)| {
                x.conflicts_of_route[a.route]
                    .iter()
                    .filter_map(|&k| {
                        let (start, end) = x.conflict_points[k].area_on(a.route);
                        let (start, end) = (start - extra, end + extra);
                        (a.s_m <= end).then_some((k, start, end))
                    })
                    .collect()
            })
            .collect();
        let mut cx = Context {
            config,
            x,
            agents,
            ids,
            held,
            in_zone,
            arrival_speeds: RefCell::new(HashMap::default()),
            entry_m,
            first_edge_m,
            approaching,
            areas,
            gives_way: vec![false; agents.len()],
            follows: vec![None; agents.len()],
            latest_arrival_s: vec![f64::INFINITY; agents.len()],
            firm: vec![false; agents.len()],
            previous_rank: vec![None; agents.len()],
        };
        if let Some(before) = give_way {
            cx.let_give_way(&committed, before);
        }
        cx
    }

    /// Marks the *firm* vehicles: approaching ones, not held, that could no longer stop before
    /// their stop line at the comfortable rate (v² > 2·b_c·room), whose lane leader, if it is
    /// approaching too, is firm. A firm vehicle keeps its precedence over every vehicle it
    /// went before in last tick's order (`before`, each agent's rank in it; a vehicle without
    /// one counts as after): the order planner places none of them before it
    /// (docs/MODEL.md §8.8 item 2). So a plan never turns round on a vehicle that could only
    /// give way by braking harder than b_c. Before, a vehicle stayed open to reordering until
    /// it could not stop at b_max, and near-ties that flipped from one tick to the next (a
    /// late or lost report, a few centimetres of noise) made vehicles brake hard at their line.
    pub fn keep_firm_order(mut self, before: &[Option<usize>]) -> Self {
        let b_c = self.config.schedule.comfort_brake_mps2;
        let past_comfort: Vec<bool> = (0..self.agents.len())
            .map(|i| {
                let v = self.agents[i].state.speed_mps;
                // Only a vehicle that had a place can keep one.
                self.approaching[i]
                    && !self.held[i]
                    && before[i].is_some()
                    && v * v > 2.0 * b_c * self.to_stop_line_m(i).max(0.0)
            })
            .collect();
        let mut firm = past_comfort;
        // A follower is firm only behind a firm leader (it could not go before it): drop the
        // others until nothing changes, at most once per vehicle.
        for _ in 0..self.agents.len() {
            let mut changed = false;
            for i in 0..self.agents.len() {
                let leader = self.agents[i].leader.map(|l| l.agent);
                if firm[i] && leader.is_some_and(|l| self.approaching[l] && !firm[l]) {
                    firm[i] = false;
                    changed = true;
                }
            }
            if !changed {
                break;
            }
        }
        self.firm = firm;
        self.previous_rank = before.to_vec();
        self
    }

    /// Whether `i` is firm ([`Context::keep_firm_order`]).
    pub(super) fn is_firm(&self, i: usize) -> bool {
        self.firm[i]
    }

    /// Which of `rest` a firm vehicle in `rest` went before last tick, so that they may not be
    /// placed before it: `gate.blocks(cx, i)` is whether some firm `f ≠ i` of `rest` had a
    /// rank last tick and `i` had a later one or none. One pass over `rest`, not one per
    /// vehicle asked about.
    pub(super) fn firm_gate(&self, rest: &[usize]) -> FirmGate {
        FirmGate::new(&self.firm, &self.previous_rank, rest)
    }

    /// Plans the committed vehicles that may still give way inside the zone at the
    /// comfortable rate ([`may_give_way_in_zone`], with `before` their ranks in last tick's
    /// priority order) as approaching their next contested area, in the order they had.
    fn let_give_way(&mut self, committed: &[bool], before: &[Option<usize>]) {
        let (config, x, agents) = (self.config, self.x, self.agents);
        let brake = config.schedule.comfort_brake_mps2;
        let may = may_give_way_in_zone(config, x, agents, committed, self.held, before, brake);
        for w in may.order.windows(2) {
            self.follows[w[1]] = Some(w[0]);
        }
        let r = Rates::from_config(config);
        let sc = &config.safety;
        for (i, line) in may.line_m.iter().enumerate() {
            let Some(line) = line else { continue };
            let a = &agents[i];
            self.entry_m[i] = line + sc.stop_margin_m + sc.in_zone_stop_margin_m;
            self.approaching[i] = true;
            self.gives_way[i] = true;
            let d = self.entry_m[i] - a.s_m;
            self.latest_arrival_s[i] =
                approach(d, a.state.speed_mps, sc.cz_min_speed_mps, r).arrive_s;
        }
    }

    /// The speed at the entry of the profile that meets `target` for agent `j` (a creep for
    /// one that stops first).
    fn arrival_speed(&self, j: usize, target: f64, r: Rates) -> f64 {
        let key = (j, target.to_bits());
        if let Some(&v) = self.arrival_speeds.borrow().get(&key) {
            return v;
        }
        let v = match meet(
            self.to_entry_m(j),
            self.agents[j].state.speed_mps,
            target,
            r,
        ) {
            Meet::Drive(p) => p.arrive_speed_mps,
            Meet::Stop { arrive_speed_mps } => arrive_speed_mps,
        };
        self.arrival_speeds.borrow_mut().insert(key, v);
        v
    }
    /// Where the vehicle's slot begins: the conflict-zone entry, or the start of the first
    /// conflict area on its route if that comes earlier (an area around a crossing near the
    /// zone's edge, or a merge, can begin before the zone). Slots, stop lines and arrival times
    /// are all measured from here, as the supervisor's yield rule measures its stop line.
    fn entry_m(&self, i: usize) -> f64 {
        self.entry_m[i]
    }
    /// Distance to where the vehicle's slot begins (negative once past it).
    pub fn to_entry_m(&self, i: usize) -> f64 {
        self.entry_m(i) - self.agents[i].s_m
    }
    /// Room to the stop line (where the slot begins, less the stop margin, and less
    /// `in_zone_stop_margin_m` as well for one that gives way inside the zone).
    pub fn to_stop_line_m(&self, i: usize) -> f64 {
        let sc = &self.config.safety;
        let in_zone = if self.gives_way[i] {
            sc.in_zone_stop_margin_m
        } else {
            0.0
        };
        self.to_entry_m(i) - sc.stop_margin_m - in_zone
    }
    /// A full stop within a tick for a vehicle all but standing.
    pub fn hold_mps2(&self, i: usize) -> f64 {
        -(self.agents[i].state.speed_mps / self.config.tick.period_s())
            .min(self.config.safety.rss_brake_max_mps2)
    }
    /// Before the zone and still able to stop before it, or giving way inside it (so it can
    /// be given a slot).
    pub(super) fn approaching(&self, i: usize) -> bool {
        self.approaching[i]
    }
    /// Committed, but planned as approaching its next conflict area (see `gives_way`).
    pub(super) fn gives_way(&self, i: usize) -> bool {
        self.gives_way[i]
    }
    /// The vehicle that must be placed before `i`, which gives way inside the zone after it.
    pub(super) fn follows(&self, i: usize) -> Option<usize> {
        self.follows[i].filter(|&k| self.gives_way[k])
    }
    /// Whether any vehicle gives way inside the zone.
    pub(super) fn any_gives_way(&self) -> bool {
        self.gives_way.contains(&true)
    }
    /// Whether `timing` asks more of vehicle `i` than it may give: an arrival later than it
    /// can make without going below the in-zone floor.
    pub(super) fn too_late(&self, i: usize, timing: &Timing) -> bool {
        timing
            .arrival
            .is_some_and(|(t, _)| t > self.latest_arrival_s[i] + 1e-6)
    }
    /// The same facts with the vehicles of `firm` no longer giving way inside the zone: they
    /// pass first, as committed vehicles do (the memo is emptied: their entries changed).
    /// Their lane leaders, which they could not wait behind, and those that give way before
    /// them in the committed vehicles' order are firmed up with them.
    pub(super) fn firm_up(&mut self, firm: &[usize]) {
        let mut firm = firm.to_vec();
        let mut k = 0;
        while k < firm.len() {
            let i = firm[k];
            let ahead = [self.agents[i].leader.map(|l| l.agent), self.follows[i]];
            for j in ahead.into_iter().flatten() {
                if self.gives_way[j] && !firm.contains(&j) {
                    firm.push(j);
                }
            }
            k += 1;
        }
        for &i in &firm {
            self.entry_m[i] = self.first_edge_m[i];
            self.approaching[i] = false;
            self.gives_way[i] = false;
            self.latest_arrival_s[i] = f64::INFINITY;
        }
        self.arrival_speeds.borrow_mut().clear();
    }
}

/// `fcfs`: updates the request order, times every granted vehicle and proposes the
/// accelerations that meet the times.
pub fn fcfs(cx: &Context, state: &mut ScheduleState) -> Proposal {
    let order = committed_first(cx, update_requests(cx, state));
    commands(cx, order)
}

/// The accelerations that meet the forward pass's times for `order`, with the vehicles not in
/// it after (nearest the zone first).
pub(super) fn commands(cx: &Context, order: Vec<usize>) -> Proposal {
    let slots = time_slots(cx, &order, Rates::from_config(cx.config));
    commands_timed(cx, order, slots)
}

/// [`commands`] with the forward pass's timings for `order` already made.
pub(super) fn commands_timed(cx: &Context, order: Vec<usize>, slots: Vec<Timing>) -> Proposal {
    let n = cx.agents.len();
    let r = Rates::from_config(cx.config);
    let b_safe = cx.config.safety.brake_mps2;
    let mut accel: Vec<f64> = cx.agents.iter().map(|a| go(a.state.speed_mps, r)).collect();
    let mut planned = vec![None; n];
    let awaited = awaited(cx, &order, &slots, r);
    let mut floor = vec![None; n];
    for (&i, plan) in order.iter().zip(&slots) {
        let v = cx.agents[i].state.speed_mps;
        let Some((target, _)) = plan.arrival else {
            // Already committed: go on and clear it.
            floor[i] = awaited[i].then_some(accel[i]);
            continue;
        };
        planned[i] = Some(target);
        accel[i] = match meet(cx.to_entry_m(i), v, target, r) {
            Meet::Drive(a) => {
                let released = target <= a.arrive_s + 1e-6;
                floor[i] = (awaited[i] && released).then_some(a.accel_now_mps2);
                a.accel_now_mps2
            }
            Meet::Stop { .. } => stop_at_line(
                v,
                cx.to_stop_line_m(i),
                r.accel_mps2,
                r,
                cx.hold_mps2(i),
                b_safe,
            ),
        };
    }
    let rest = ungranted(cx, &order);
    // A vehicle past the zone (so not in the order) that a slot depends on keeps the
    // comfortable pace as well.
    for &k in rest.iter().filter(|&&k| awaited[k]) {
        floor[k] = Some(go(cx.agents[k].state.speed_mps, r));
    }
    let mut full = order;
    full.extend(rest);
    Proposal {
        accel_mps2: accel,
        order: full,
        planned_arrival_s: planned,
        floor_mps2: floor,
    }
}

/// Per agent, whether a planned timing in `slots` depends on it keeping its pace: those the
/// forward pass recorded a slot as waiting for, and a lane leader inside or past the zone
/// that would hold back a follower with a slot ([`held_back_by`]). The forward pass times such
/// a follower as if that leader were out of its way: through its conflict areas it
/// accelerates at the comfortable rate. That holds only while the leader ahead of it does not
/// dawdle.
fn awaited(cx: &Context, order: &[usize], slots: &[Timing], r: Rates) -> Vec<bool> {
    let mut awaited = vec![false; cx.agents.len()];
    for &k in slots.iter().flat_map(|t| &t.waits_for) {
        awaited[k] = true;
    }
    for (&j, timing) in order.iter().zip(slots) {
        let (Some(arrival), Some(l)) = (timing.arrival, cx.agents[j].leader) else {
            continue;
        };
        if !cx.approaching(l.agent) && held_back_by(cx, j, l, arrival, r) {
            awaited[l.agent] = true;
        }
    }
    awaited
}

/// Whether follower `j`, arriving at its slot's start at `t0` (s from now) with speed `v0` and
/// accelerating on at the comfortable rate until it has left its last conflict area, would
/// come within the RSS safe distance of its lane `leader` if that one went on at the speed it
/// has now. Sampled every [`HELD_BACK_STEP_S`].
fn held_back_by(cx: &Context, j: usize, leader: Leader, (t0, v0): (f64, f64), r: Rates) -> bool {
    let sc = &cx.config.safety;
    let (follower, lead) = (&cx.agents[j], &cx.agents[leader.agent]);
    let lengths_m = 0.5 * (follower.params.length_m + lead.params.length_m);
    let entry_m = cx.entry_m(j);
    let last_m = cx.areas[j]
        .iter()
        .map(|&(_, _, end)| end)
        .fold(entry_m, f64::max);
    let lead_m = lead.s_m - leader.offset_m;
    let v_l = lead.state.speed_mps;
    let mut dt = 0.0;
    loop {
        let s_f = entry_m + distance_up_to(v0, r.accel_mps2, r.v_max_mps, dt);
        if s_f > last_m || dt > HELD_BACK_HORIZON_S {
            return false;
        }
        let v_f = (v0 + r.accel_mps2 * dt).min(r.v_max_mps);
        let s_l = lead_m + v_l * (t0 + dt);
        if s_l - s_f - lengths_m < rss_gap_m(sc, v_f, v_l) {
            return true;
        }
        dt += HELD_BACK_STEP_S;
    }
}

/// Step (s) at which [`held_back_by`] samples the follower's way through its areas.
const HELD_BACK_STEP_S: f64 = 0.25;
/// How long (s) after its arrival [`held_back_by`] follows a follower at most.
const HELD_BACK_HORIZON_S: f64 = 30.0;

/// The order the supervisor will keep: committed vehicles cannot wait for anyone, so they
/// come first (in their grant order), then the rest of the grants.
fn committed_first(cx: &Context, order: Vec<usize>) -> Vec<usize> {
    let (mut first, rest): (Vec<usize>, Vec<usize>) =
        order.into_iter().partition(|&i| !cx.approaching(i));
    first.extend(rest);
    first
}

/// The vehicles not in `order`, nearest the conflict zone first (then by id).
pub fn ungranted(cx: &Context, order: &[usize]) -> Vec<usize> {
    let listed: BTreeSet<usize> = order.iter().copied().collect();
    let mut rest: Vec<usize> = (0..cx.agents.len())
        .filter(|i| !listed.contains(i))
        .collect();
    rest.sort_by(|&a, &b| {
        cx.to_entry_m(a)
            .total_cmp(&cx.to_entry_m(b))
            .then(cx.ids[a].cmp(cx.ids[b]))
    });
    rest
}

/// Keeps the grants of vehicles still here, in their order, and appends this tick's requests:
/// vehicles in the decision zone whose lane leader holds a grant (or who have none), nearest
/// the conflict zone first. A vehicle that is held for a while (a stale report) keeps its
/// grant: were it to request again it would come after its own followers, and a follower
/// planned before the leader it stands behind would wait for ever.
pub(super) fn update_requests(cx: &Context, state: &mut ScheduleState) -> Vec<usize> {
    let index: BTreeMap<&str, usize> = cx.ids.iter().enumerate().map(|(i, id)| (*id, i)).collect();
    count_departures(cx.x, &mut state.granted, |id| index.contains_key(id));
    let mut order: Vec<usize> = state
        .granted
        .iter()
        .filter_map(|r| index.get(r.id.as_str()).copied())
        .collect();
    let mut granted: BTreeSet<usize> = order.iter().copied().collect();
    loop {
        let mut new: Vec<usize> = (0..cx.agents.len())
            .filter(|&i| !granted.contains(&i) && !cx.held[i] && cx.in_zone[i])
            .filter(|&i| {
                cx.agents[i]
                    .leader
                    .is_none_or(|l| granted.contains(&l.agent) || !cx.in_zone[l.agent])
            })
            .collect();
        if new.is_empty() {
            break;
        }
        new.sort_by(|&a, &b| {
            cx.to_entry_m(a)
                .total_cmp(&cx.to_entry_m(b))
                .then(cx.ids[a].cmp(cx.ids[b]))
        });
        granted.extend(new.iter().copied());
        state.granted.extend(new.iter().map(|&i| Request {
            id: cx.ids[i].to_string(),
            route: cx.agents[i].route,
            passed_by: 0,
        }));
        order.extend(new);
    }
    order
}

/// One vehicle's timing: its planned arrival at the zone entry with the arrival speed
/// (None once inside), and its occupancy of the conflict areas it has not left.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct Timing {
    pub(super) arrival: Option<(f64, f64)>,
    slots: Vec<Slot>,
    /// The earlier vehicles whose occupancy (or, for a lane leader, headway) this timing is
    /// bound by: they must clear as planned, or this vehicle waits longer.
    waits_for: Vec<usize>,
}

/// Extra time added to an earlier vehicle's planned exit for tracking error (our choice).
const EXIT_MARGIN_S: f64 = 0.2;

/// The forward pass: in `order`, each vehicle's earliest arrival at which every conflict area
/// on its route is free of the earlier vehicles' occupancy by the gap, and no earlier than its
/// lane leader's arrival plus a following headway.
pub(super) fn time_slots(cx: &Context, order: &[usize], r: Rates) -> Vec<Timing> {
    let mut pass = Pass::new(cx, r);
    for &j in order {
        let mut timing = pass.time_next(j);
        timing.waits_for = pass.waits_for(j, &timing);
        pass.place(j, timing);
    }
    pass.timings
}

/// The forward pass one vehicle at a time: the timings of the vehicles placed so far, so that
/// an order can be built by asking what each candidate would get next (`engine::order`).
#[derive(Clone)]
pub(super) struct Pass<'c> {
    cx: &'c Context<'c>,
    r: Rates,
    timings: Vec<Timing>,
    /// Per agent, its place in `timings`.
    placed: Vec<Option<usize>>,
    /// Per conflict point, the placed vehicles' routes and planned exits there.
    exits: Vec<Vec<(usize, usize, f64)>>,
    /// Per conflict point, the latest planned exit of a placed vehicle on each of its two
    /// routes (`route_a`, `route_b`); what a wait depends on.
    latest_exit_s: Vec<[f64; 2]>,
}

impl<'c> Pass<'c> {
    pub(super) fn new(cx: &'c Context<'c>, r: Rates) -> Self {
        Pass {
            cx,
            r,
            timings: Vec::new(),
            placed: vec![None; cx.agents.len()],
            exits: vec![Vec::new(); cx.x.conflict_points.len()],
            latest_exit_s: vec![[f64::NEG_INFINITY; 2]; cx.x.conflict_points.len()],
        }
    }

    /// The timing vehicle `j` gets if it is placed next: the earliest free slot for one that
    /// is still approaching, its occupancy from where it is for one already committed. Its
    /// `waits_for` is left empty: only the final pass ([`time_slots`]) needs it, and the order
    /// planner times many more candidates than it places ([`Pass::waits_for`]).
    pub(super) fn time_next(&self, j: usize) -> Timing {
        let cx = self.cx;
        if cx.approaching(j) {
            self.time_approaching(j)
        } else {
            let a = &cx.agents[j];
            let floor = cx.config.safety.cz_min_speed_mps;
            Timing {
                arrival: None,
                slots: occupancy(cx, j, 0.0, a.state.speed_mps.max(floor), 0.0),
                waits_for: Vec::new(),
            }
        }
    }

    /// The placed vehicles that `timing`, the one [`Pass::time_next`] gave `j`, is bound by.
    /// A committed vehicle cannot wait at a line, but it waits all the same for an earlier
    /// vehicle whose occupancy its own (at its speed) would touch: the supervisor makes it
    /// yield inside the zone until that one has cleared. An approaching one waits for those
    /// whose occupancy its slot was pushed behind, and for its lane leader when it arrives
    /// right behind it.
    pub(super) fn waits_for(&self, j: usize, timing: &Timing) -> Vec<usize> {
        let cx = self.cx;
        let gap = cx.config.safety.gap_min_s;
        let mut waits_for = self.waited_for(j, &timing.slots, gap + BINDING_S);
        if let (Some((target, _)), Some((l, t))) = (timing.arrival, self.behind_leader(j)) {
            if target <= t + BINDING_S {
                waits_for.push(l);
            }
        }
        waits_for
    }

    /// The lane leader of approaching `j`, if placed with an arrival, and the earliest time
    /// `j` may arrive behind it: the leader's arrival plus the time the follower needs behind
    /// it.
    fn behind_leader(&self, j: usize) -> Option<(usize, f64)> {
        let (cx, r) = (self.cx, self.r);
        let l = cx.agents[j].leader?;
        let (t_l, v_l) = self.timings[self.placed[l.agent]?].arrival?;
        Some((l.agent, t_l + headway_s(cx, j, v_l, r)))
    }

    /// The timings placed so far, in order.
    pub(super) fn timings(&self) -> &[Timing] {
        &self.timings
    }

    /// Places `j` next with the timing [`Pass::time_next`] gave it.
    pub(super) fn place(&mut self, j: usize, timing: Timing) {
        let route = self.cx.agents[j].route;
        for s in &timing.slots {
            self.exits[s.point].push((j, route, s.out_s));
            let side = usize::from(self.cx.x.conflict_points[s.point].route_a != route);
            let latest = &mut self.latest_exit_s[s.point][side];
            *latest = latest.max(s.out_s);
        }
        self.placed[j] = Some(self.timings.len());
        self.timings.push(timing);
    }

    /// An approaching vehicle's earliest arrival behind its lane leader with every conflict
    /// area on its route free of the placed vehicles' occupancy by the gap.
    fn time_approaching(&self, j: usize) -> Timing {
        let (cx, r) = (self.cx, self.r);
        let gap = cx.config.safety.gap_min_s;
        let a = &cx.agents[j];
        let d = cx.to_entry_m(j);
        let v = a.state.speed_mps;
        let mut target = approach(d, v, r.v_max_mps, r).arrive_s;
        if let Some((_, t)) = self.behind_leader(j) {
            target = target.max(t);
        }
        let mut slots = Vec::with_capacity(cx.areas[j].len());
        for _ in 0..6 {
            let v_arr = cx.arrival_speed(j, target, r);
            occupancy_into(cx, j, target, v_arr, r.accel_mps2, &mut slots);
            let need = target + self.conflict_wait_s(j, &slots, gap);
            if need <= target + 1e-3 {
                break;
            }
            target = need;
        }
        Timing {
            arrival: Some((target, cx.arrival_speed(j, target, r))),
            slots,
            waits_for: Vec::new(),
        }
    }

    /// The placed vehicles `j`'s plan in `slots` touches within `gap` (their occupancy of a
    /// conflict area on its route ends less than `gap` before `j` enters it): those it waits
    /// for.
    fn waited_for(&self, j: usize, slots: &[Slot], gap: f64) -> Vec<usize> {
        let route = self.cx.agents[j].route;
        slots
            .iter()
            .flat_map(|s| {
                let other = self.cx.x.conflict_points[s.point].other(route);
                self.exits[s.point]
                    .iter()
                    .filter(move |&&(_, r_i, out_s)| {
                        r_i == other && s.in_s < out_s + EXIT_MARGIN_S + gap
                    })
                    .map(|&(i, _, _)| i)
            })
            .collect()
    }

    /// How much later than planned in `slots` vehicle `j` must be to find every conflict area
    /// on its route free of the placed vehicles' occupancy by `gap`.
    fn conflict_wait_s(&self, j: usize, slots: &[Slot], gap: f64) -> f64 {
        // Only the latest exit on the other route can bind, at each area.
        let route = self.cx.agents[j].route;
        slots.iter().fold(0.0f64, |wait, s| {
            let other = usize::from(self.cx.x.conflict_points[s.point].route_a == route);
            let clear = self.latest_exit_s[s.point][other] + EXIT_MARGIN_S + gap;
            if s.in_s < clear {
                wait.max(clear - s.in_s)
            } else {
                wait
            }
        })
    }
}

/// The firm vehicles among some still to place, summarised for [`Context::firm_gate`]'s
/// question asked of each of them: the two smallest of their previous ranks, with the vehicle
/// that holds the smallest (none if no firm vehicle had a rank).
#[derive(Debug, Clone, Copy)]
pub(super) struct FirmGate {
    first: Option<(usize, usize)>,
    second: Option<usize>,
}

impl FirmGate {
    fn new(firm: &[bool], rank: &[Option<usize>], rest: &[usize]) -> Self {
        let mut gate = FirmGate {
            first: None,
            second: None,
        };
        for &f in rest.iter().filter(|&&f| firm[f]) {
            let Some(r) = rank[f] else { continue };
            match gate.first {
                Some((_, r1)) if r1 <= r => {
                    gate.second = Some(gate.second.map_or(r, |r2| r2.min(r)));
                }
                Some((_, r1)) => {
                    gate.second = Some(r1);
                    gate.first = Some((f, r));
                }
                None => gate.first = Some((f, r)),
            }
        }
        gate
    }

    /// Whether a firm vehicle other than `i` went before `i` (of rank `rank_i` last tick).
    fn blocks_ranked(&self, i: usize, rank_i: Option<usize>) -> bool {
        // The smallest rank among the firm vehicles other than i.
        let other = match self.first {
            Some((f, r)) if f != i => Some(r),
            Some(_) => self.second,
            None => None,
        };
        match (other, rank_i) {
            (Some(rf), Some(ri)) => rf < ri,
            (Some(_), None) => true,
            (None, _) => false,
        }
    }

    /// [`FirmGate::blocks_ranked`] with `i`'s rank from the context it was made from.
    pub(super) fn blocks(&self, cx: &Context, i: usize) -> bool {
        self.blocks_ranked(i, cx.previous_rank[i])
    }
}

/// A vehicle enters this close after what binds it (s): it is waiting for that one.
const BINDING_S: f64 = 0.1;

/// Time a follower keeps behind its lane leader at the entry: the time the leader, at the
/// entry at `v_l` and accelerating at the comfortable rate, takes to get the follower's length
/// plus the RSS safe distance ahead, with the follower arriving at the leader's entry speed and
/// the leader at the speed it has by then (a fixed point, found in a few iterations). A queue
/// that starts together thus discharges at its real headway, not at the one its slow start
/// would suggest.
fn headway_s(cx: &Context, j: usize, v_l: f64, r: Rates) -> f64 {
    let sc = &cx.config.safety;
    let len = cx.agents[j].params.length_m;
    let v_l = v_l.max(CREEP_MPS);
    let mut v_f = v_l;
    let mut tau = 0.0;
    for _ in 0..4 {
        let gap = rss_gap_m(sc, v_l, v_f) + len;
        tau = time_to_travel(gap, v_l, r.accel_mps2, r.v_max_mps, 0.0);
        v_f = (v_l * v_l + 2.0 * r.accel_mps2 * gap)
            .sqrt()
            .min(r.v_max_mps);
    }
    tau
}

/// The conflict areas a vehicle has not left, with the times it occupies them when it is at
/// the zone entry (or where it is, once inside) at `t0` with speed `v0`, accelerating at `a`.
fn occupancy(cx: &Context, j: usize, t0: f64, v0: f64, a: f64) -> Vec<Slot> {
    let mut slots = Vec::with_capacity(cx.areas[j].len());
    occupancy_into(cx, j, t0, v0, a, &mut slots);
    slots
}

/// [`occupancy`] into `slots` (cleared first), so a loop that re-times one vehicle reuses its
/// buffer.
fn occupancy_into(cx: &Context, j: usize, t0: f64, v0: f64, a: f64, slots: &mut Vec<Slot>) {
    let from = cx.agents[j].s_m.max(cx.entry_m(j));
    let v_max = cx.config.limits.speed_max_mps;
    let t = |s: f64| t0 + time_to_travel((s - from).max(0.0), v0, a, v_max, 0.0);
    slots.clear();
    slots.extend(cx.areas[j].iter().map(|&(point, start, end)| Slot {
        point,
        in_s: t(start),
        out_s: t(end),
    }));
}

#[cfg(test)]
mod tests {
    use super::*;

    const R: Rates = Rates {
        accel_mps2: 2.0,
        brake_mps2: 2.0,
        v_max_mps: 8.0,
    };

    /// A request gone before an earlier one counts as passing it only where their routes
    /// conflict; the counts add up over ticks; gone requests are dropped, the rest keep their
    /// order.
    #[test]
    fn departures_count_as_passes_where_the_routes_conflict() {
        let x = Intersection::from_config(&Config::default()).unwrap();
        let route = |id: &str| x.route_index(id).unwrap();
        let (left, straight, right, opposite_left) = (
            route("M1-inside-left"),
            route("M3-outside-straight"),
            route("M1-outside-right"),
            route("M3-inside-left"),
        );
        assert!(x.routes_conflict(left, straight) && x.routes_conflict(left, opposite_left));
        assert!(!x.routes_conflict(left, right));
        let request = |id: &str, route: usize| Request {
            id: id.into(),
            route,
            passed_by: 0,
        };
        let mut granted = vec![
            request("a", left),
            request("b", straight),
            request("c", right),
            request("d", straight),
            request("e", opposite_left),
            request("f", straight),
        ];
        // b, c and d leave before a; e and f are still here.
        count_departures(&x, &mut granted, |id| ["a", "e", "f"].contains(&id));
        let kept = |g: &[Request]| -> Vec<(String, u32)> {
            g.iter().map(|r| (r.id.clone(), r.passed_by)).collect()
        };
        let want = |v: &[(&str, u32)]| -> Vec<(String, u32)> {
            v.iter().map(|(id, n)| (id.to_string(), *n)).collect()
        };
        assert_eq!(kept(&granted), want(&[("a", 2), ("e", 0), ("f", 0)]));
        // Next tick e leaves: a is passed once more; f, requested after e, is not.
        count_departures(&x, &mut granted, |id| id != "e");
        assert_eq!(kept(&granted), want(&[("a", 3), ("f", 0)]));
    }

    #[test]
    fn the_firm_gate_answers_as_the_rule_for_each_vehicle() {
        // Every assignment of firmness and of a rank (or none) to four vehicles, with every
        // subset of them still to place: the gate against the rule, vehicle by vehicle.
        let ranks = [None, Some(0), Some(1), Some(2)];
        let mut checked = 0;
        for code in 0..(2usize * 4).pow(4) {
            let firm: Vec<bool> = (0..4).map(|i| (code >> (3 * i)) & 1 == 1).collect();
            let rank: Vec<Option<usize>> =
                (0..4).map(|i| ranks[(code >> (3 * i + 1)) & 3]).collect();
            let rule = |f: usize, i: usize| {
                f != i
                    && firm[f]
                    && match (rank[f], rank[i]) {
                        (Some(rf), Some(ri)) => rf < ri,
                        (Some(_), None) => true,
                        _ => false,
                    }
            };
            for subset in 0..16usize {
                let rest: Vec<usize> = (0..4).filter(|i| (subset >> i) & 1 == 1).collect();
                let gate = FirmGate::new(&firm, &rank, &rest);
                for &i in &rest {
                    let expected = rest.iter().any(|&f| rule(f, i));
                    assert_eq!(
                        gate.blocks_ranked(i, rank[i]),
                        expected,
                        "{firm:?} {rank:?} {rest:?} {i}"
                    );
                    checked += 1;
                }
            }
        }
        assert_eq!(checked, 4096 * 32);
    }

    #[test]
    fn the_fastest_profile_by_hand() {
        // From 4 m/s: 12 m to reach 8 m/s in 2 s, then 8 m at 8 m/s in 1 s.
        let a = approach(20.0, 4.0, 8.0, R);
        assert!((a.arrive_s - 3.0).abs() < 1e-9, "{a:?}");
        assert_eq!(a.arrive_speed_mps, 8.0);
        assert_eq!(a.accel_now_mps2, 2.0);
    }

    #[test]
    fn a_later_arrival_slows_early_and_crosses_fast() {
        let m = meet(40.0, 8.0, 8.0, R);
        let Meet::Drive(a) = m else { panic!("{m:?}") };
        // Within what the held speed's tolerance (MEET_TOLERANCE_MPS) allows: a few µs.
        assert!((a.arrive_s - 8.0).abs() < 1e-4, "{a:?}");
        assert!(a.accel_now_mps2 < 0.0, "slows first: {a:?}");
        assert!(a.arrive_speed_mps > 6.0, "crosses fast: {a:?}");
    }

    #[test]
    fn arrival_time_falls_as_the_held_speed_rises() {
        let mut checked = 0;
        for d in [5.0, 20.0, 45.0] {
            for v0 in [0.0, 3.0, 8.0] {
                let mut prev = f64::INFINITY;
                for k in 1..=16 {
                    let t = approach(d, v0, 0.5 * k as f64, R).arrive_s;
                    assert!(t <= prev + 1e-9, "d {d} v0 {v0} k {k}: {t} > {prev}");
                    prev = t;
                    checked += 1;
                }
            }
        }
        assert_eq!(checked, 144);
    }

    #[test]
    fn too_early_means_stop_and_wait() {
        assert!(matches!(meet(10.0, 2.0, 60.0, R), Meet::Stop { .. }));
        // Stop at the line: 4 m/s with 4 m of room needs 2 m/s², more than 0.8 of the rate.
        assert!((stop_at_line(4.0, 4.0, 1.0, R, -0.5, 4.0) + 2.0).abs() < 1e-12);
        // Far away it goes on.
        assert_eq!(stop_at_line(4.0, 40.0, 1.0, R, -0.5, 4.0), 1.0);
        // Standing at the line it holds; standing short of it, it moves up.
        assert_eq!(stop_at_line(0.0, 0.3, 1.0, R, -0.5, 4.0), -0.5);
        assert_eq!(stop_at_line(0.0, 5.0, 1.0, R, -0.5, 4.0), 1.0);
        // Too close to stop at the line at b_safe (6 m/s with 4 m needs 4.5 m/s²; just past
        // it, more still): it brakes at b_safe and stops a little past the line.
        assert_eq!(stop_at_line(6.0, 4.0, 1.0, R, -0.5, 4.0), -4.0);
        assert_eq!(stop_at_line(3.0, -0.2, 1.0, R, -0.5, 4.0), -4.0);
        assert!((stop_at_line(6.0, 4.0, 1.0, R, -0.5, 5.0) + 4.5).abs() < 1e-12);
    }
}
