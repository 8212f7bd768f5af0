//! The order planner of the game's modes (docs/MODEL.md §8.3, docs/BASELINES.md): who passes the
//! conflict zone before whom, chosen by each mode's objective over the plans that realise the
//! order, then turned into conflict-area time slots and speed profiles by the same forward pass
//! as `fcfs` (`engine::schedule`).
//!
//! Why: the game's own horizon is one second, and a conflict two or three seconds ahead is
//! invisible to it, so the order cannot come out of the continuous game. Instead each candidate
//! order is timed (every vehicle's earliest slot in that order) and every vehicle's plan cost in
//! it is evaluated over the time to reach the zone, with the game's aggressiveness weights:
//! J_i = k_e(κ_i)·(T_i − T_i^min) + k_s(κ_i)·(v_i − v_i^arr)⁺² / (2·b_c), the time it gives up
//! and the speed it must shed to meet its slot.
//!
//! - **noncooperative**: the claim order, list scheduling: one place at a time, the vehicle that
//!   can reach the zone first given the slots already claimed. Nobody gives way of its own
//!   accord and each takes the earliest slot still open to it, so no vehicle can move ahead by
//!   changing its own plan: the claim order is the equilibrium among orders.
//! - **grand**: a rollout over the claim order: each of the first places goes to the vehicle
//!   whose choice there, with the rest completed the claim's way, gives the least Σ J_i.
//! - **fuzzy**: the same, each choice kept only if it is individually rational in the fuzzy
//!   sense: no vehicle loses more against its claim-order cost than its participation's share
//!   of the coalition's gains, J_i − J_i^claim ≤ p_i·G⁺ with G⁺ = Σ_j max(0, J_j^claim − J_j).
//!   So p ≡ 0 keeps the claim order and p ≡ 1 is the grand coalition's.
//!
//! The order is total (a list), lane order is never changed, committed vehicles come first, and
//! no vehicle is passed more than `safety.max_overtaken` times over its time in the zone (by
//! vehicles that requested after it on a conflicting route, gone or planned before it), so
//! nobody starves.

use super::game::Budget;
use super::schedule::Timing;
use super::schedule::{approach, commands, commands_timed, time_slots, update_requests};
use super::schedule::{Context, Pass, Proposal};
use super::schedule::{Rates, ScheduleState};
use crate::config::OrderTimeWeight;

/// How a mode chooses among passing orders.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum OrderObjective {
    /// Each vehicle claims the earliest slot still open to it (noncooperative).
    Claim,
    /// A look-ahead over the claim order that lowers Σ J_i, within each vehicle's
    /// participation-bounded concession (fuzzy; grand with p ≡ 1).
    Coalition,
}

/// Improvements smaller than this (s) or than 2 % of the cost never reorder (no chattering).
const REORDER_EPS: f64 = 0.05;

/// The game's modes with planned slots: the order the mode's objective prefers (see the module
/// doc), then the same slot timing and profiles as `fcfs`. Also whether the coalition's
/// look-ahead was cut short by a wall-clock budget (`Budget::past_deadline`; the places it did
/// not choose then follow the claim's way).
///
/// A committed vehicle the context lets give way inside the zone (`Context::gives_way`) is
/// placed like an approaching one. Where the order would ask it to arrive later than it can
/// without going below the in-zone floor, it is firmed up (placed first, as committed vehicles
/// are) and the order is chosen again; at most `FIRM_UP_ROUNDS` times, then every such vehicle
/// is firmed up, which is the order without giving way in the zone.
pub fn game_slots(
    mut cx: Context,
    state: &mut ScheduleState,
    objective: OrderObjective,
    participation: &[f64],
    budget: &mut dyn Budget,
) -> (Proposal, bool) {
    let r = Rates::from_config(cx.config);
    let requests = update_requests(&cx, state);
    let passed_by = state.passed_by(&cx, &requests);
    for round in 0.. {
        let (order, cut) = choose_order(
            &cx,
            r,
            objective,
            &requests,
            &passed_by,
            participation,
            budget,
        );
        if !cx.any_gives_way() {
            return (commands(&cx, order), cut);
        }
        let timings = time_slots(&cx, &order, r);
        let late: Vec<usize> = order
            .iter()
            .zip(&timings)
            .filter(|&(&i, t)| cx.gives_way(i) && (round >= FIRM_UP_ROUNDS || cx.too_late(i, t)))
            .map(|(&i, _)| i)
            .collect();
        if late.is_empty() {
            return (commands_timed(&cx, order, timings), cut);
        }
        cx.firm_up(&late);
    }
    unreachable!("the rounds end once nobody gives way inside the zone")
}

/// Rounds of [`game_slots`] that firm up only the vehicles asked to be too late.
const FIRM_UP_ROUNDS: usize = 2;

/// The order the mode's objective prefers among the `requests`, bounded in how often one
/// vehicle is passed (`passed_by`: per agent, how often it has been already); and whether the
/// look-ahead was cut short.
fn choose_order(
    cx: &Context,
    r: Rates,
    objective: OrderObjective,
    requests: &[usize],
    passed_by: &[u32],
    participation: &[f64],
    budget: &mut dyn Budget,
) -> (Vec<usize>, bool) {
    let claim = Plan::claim(cx, r, requests.to_vec());
    let (mut order, cut) = match objective {
        OrderObjective::Claim => (claim.order, false),
        OrderObjective::Coalition => {
            let claim_costs = claim.costs(cx, r);
            rollout(
                cx,
                r,
                requests.to_vec(),
                participation,
                &claim_costs,
                budget,
            )
        }
    };
    bound_passing(cx, &mut order, requests, passed_by);
    (order, cut)
}

/// An order under construction: the forward pass so far, the order it holds and the vehicles
/// still to place.
#[derive(Clone)]
struct Plan<'c> {
    pass: Pass<'c>,
    order: Vec<usize>,
    rest: Vec<usize>,
    /// Per agent: still in `rest`.
    to_place: Vec<bool>,
    /// Per agent, the timing it would get if placed next, while no placement since has
    /// touched it (a memo: it is what `Pass::time_next` would return).
    next: Vec<Option<Timing>>,
}

impl<'c> Plan<'c> {
    /// Committed vehicles placed first (in request order); the rest still to place.
    fn start(cx: &'c Context<'c>, r: Rates, granted: Vec<usize>) -> Self {
        let (first, rest): (Vec<usize>, Vec<usize>) =
            granted.into_iter().partition(|&i| !cx.approaching(i));
        let mut to_place = vec![false; cx.agents.len()];
        for &i in &rest {
            to_place[i] = true;
        }
        let mut plan = Plan {
            pass: Pass::new(cx, r),
            order: Vec::new(),
            rest,
            to_place,
            next: vec![None; cx.agents.len()],
        };
        for i in first {
            let t = plan.pass.time_next(i);
            plan.place(cx, i, t);
        }
        plan
    }

    /// The claim order (noncooperative): committed vehicles first; then, one at a time, the
    /// vehicle that can reach the zone first given the slots already claimed (ties: larger k_e,
    /// then id), among those whose lane leader has claimed. This is list scheduling: a follower
    /// that can cross right behind its leader claims before a cross-stream vehicle that would
    /// have to wait for the leader to clear, so platoons form where the traffic allows, and the
    /// zone is never left idle while someone could use it.
    fn claim(cx: &'c Context<'c>, r: Rates, granted: Vec<usize>) -> Self {
        let mut plan = Plan::start(cx, r, granted);
        plan.complete(cx);
        plan
    }

    /// The vehicles that may go next: those whose lane leader is not still to place, nor
    /// the committed vehicle giving way before them (`Context::follows`), nor a firm vehicle
    /// that went before them last tick (`Context::keep_firm_order`).
    fn free(&self, cx: &Context) -> Vec<usize> {
        let waiting = |l: usize| self.to_place[l];
        let firm = cx.firm_gate(&self.rest);
        let free: Vec<usize> = self
            .rest
            .iter()
            .copied()
            .filter(|&i| cx.agents[i].leader.is_none_or(|l| !waiting(l.agent)))
            .filter(|&i| cx.follows(i).is_none_or(|k| !waiting(k)))
            .filter(|&i| !firm.blocks(cx, i))
            .collect();
        // A leader is always still to place before its follower, so one is free; the
        // fallback only keeps the planner total.
        if free.is_empty() {
            self.rest.first().copied().into_iter().collect()
        } else {
            free
        }
    }

    /// The free vehicle that can reach the zone first (the claim's choice).
    fn earliest(&mut self, cx: &Context) -> Option<(usize, Timing)> {
        let free = self.free(cx);
        for &i in &free {
            if self.next[i].is_none() {
                self.next[i] = Some(self.pass.time_next(i));
            }
        }
        free.into_iter()
            .filter_map(|i| Some((i, self.next[i].as_ref()?)))
            .min_by(|(a, ta), (b, tb)| {
                arrival_of(ta)
                    .total_cmp(&arrival_of(tb))
                    .then(cx.agents[*b].k_e.total_cmp(&cx.agents[*a].k_e))
                    .then(cx.ids[*a].cmp(cx.ids[*b]))
            })
            .map(|(i, t)| (i, t.clone()))
    }

    /// Places `i` next with `timing`. The memo of every vehicle whose timing `i` can change
    /// (its lane follower, and those on routes that cross, merge with or diverge from `i`'s)
    /// is dropped.
    fn place(&mut self, cx: &Context, i: usize, timing: Timing) {
        if let Some(k) = self.rest.iter().position(|&j| j == i) {
            self.rest.remove(k);
        }
        self.to_place[i] = false;
        self.pass.place(i, timing);
        self.order.push(i);
        self.next[i] = None;
        let route = cx.agents[i].route;
        for j in 0..self.next.len() {
            if self.next[j].is_some()
                && (cx.agents[j].leader.is_some_and(|l| l.agent == i)
                    || cx.x.routes_conflict(route, cx.agents[j].route))
            {
                self.next[j] = None;
            }
        }
    }

    /// Places everyone left the claim's way.
    fn complete(&mut self, cx: &Context) {
        while let Some((i, t)) = self.earliest(cx) {
            self.place(cx, i, t);
        }
    }

    /// Every vehicle's plan cost J_i (indexed by agent; 0 for those not placed).
    fn costs(&self, cx: &Context, r: Rates) -> Vec<f64> {
        let mut c = vec![0.0; cx.agents.len()];
        for (&i, t) in self.order.iter().zip(self.pass.timings()) {
            c[i] = plan_cost(cx, r, i, t);
        }
        c
    }
}

/// A planned arrival (s from now), 0 for a vehicle already past its slot's start.
fn arrival_of(t: &Timing) -> f64 {
    t.arrival.map_or(0.0, |(at, _)| at)
}

/// The lost-time weight of every vehicle under `schedule.order_time_weight = "equal"`: k_e(0),
/// the efficiency weight of a neutral vehicle (`aggressiveness::efficiency_weight`).
const EQUAL_TIME_WEIGHT: f64 = 0.5;

/// The plan cost of vehicle `i` under `timing` (see the module doc; with
/// `schedule.order_time_weight = "equal"` the lost time is weighted ½ for everyone).
fn plan_cost(cx: &Context, r: Rates, i: usize, timing: &Timing) -> f64 {
    let Some((target, v_arr)) = timing.arrival else {
        return 0.0;
    };
    let a = &cx.agents[i];
    let v = a.state.speed_mps;
    let earliest = approach(cx.to_entry_m(i), v, r.v_max_mps, r).arrive_s;
    let shed = (v - v_arr).max(0.0);
    let time_weight = match cx.config.schedule.order_time_weight {
        OrderTimeWeight::Efficiency => a.k_e,
        OrderTimeWeight::Equal => EQUAL_TIME_WEIGHT,
    };
    time_weight * (target - earliest).max(0.0) + a.k_s * shed * shed / (2.0 * r.brake_mps2)
}

/// The coalition's order (grand, fuzzy): list scheduling with a look-ahead. For each of the
/// first `schedule.lookahead_places` places, every free vehicle is tried, the rest completed
/// the claim's way, and the one whose completed order has the least Σ J_i goes there, if that
/// order is individually rational in the fuzzy sense (no vehicle loses more against its claim
/// cost than p_i·G⁺) and beats the claim's own choice by more than max(`REORDER_EPS`, 2 %). So
/// the coalition's order is never costlier than the claim's, p ≡ 0 keeps the claim order, and a
/// platoon may go before a lone vehicle that could have been first (the smallest total wait).
/// The look-ahead stops before a place whose estimated slot timings would exceed what is left
/// of `schedule.lookahead_budget` (a deterministic budget: with the default 8,000 and 64
/// vehicles in the zone it chooses one or two places, with 20 all 12), and a wall-clock
/// deadline ends it between places (true in the result).
fn rollout<'c>(
    cx: &'c Context<'c>,
    r: Rates,
    granted: Vec<usize>,
    p: &[f64],
    claim: &[f64],
    deadline: &mut dyn Budget,
) -> (Vec<usize>, bool) {
    let rational = |c: &[f64]| {
        let gains: f64 = claim.iter().zip(c).map(|(k, c)| (k - c).max(0.0)).sum();
        c.iter()
            .zip(claim)
            .zip(p)
            .all(|((c, k), p)| c - k <= p * gains + 1e-9)
    };
    let total = |plan: &Plan<'c>| -> f64 { plan.costs(cx, r).iter().sum() };
    let completed = |plan: &Plan<'c>, i: usize, t: Timing| -> Plan<'c> {
        let mut done = plan.clone();
        done.place(cx, i, t);
        done.complete(cx);
        done
    };
    let mut plan = Plan::start(cx, r, granted);
    let sc = &cx.config.schedule;
    let mut budget = sc.lookahead_budget as usize;
    let mut cut = false;
    for _ in 0..sc.lookahead_places {
        if plan.rest.is_empty() {
            break;
        }
        if deadline.past_deadline() {
            cut = true;
            break;
        }
        // Each candidate's completion times about every free vehicle at every remaining place.
        let free = plan.free(cx).len();
        let cost = free * free * plan.rest.len();
        if cost > budget {
            break;
        }
        budget -= cost;
        let Some((g, tg)) = plan.earliest(cx) else {
            break;
        };
        let mut best = total(&completed(&plan, g, tg.clone()));
        let mut choice = (g, tg);
        let bar = best - REORDER_EPS.max(0.02 * best);
        for i in plan.free(cx).into_iter().filter(|&i| i != g) {
            // `earliest` has just timed every free vehicle.
            let t = plan.next[i]
                .clone()
                .unwrap_or_else(|| plan.pass.time_next(i));
            let done = completed(&plan, i, t.clone());
            let w = total(&done);
            if w < bar && w < best && rational(&done.costs(cx, r)) {
                best = w;
                choice = (i, t);
            }
        }
        plan.place(cx, choice.0, choice.1);
    }
    plan.complete(cx);
    (plan.order, cut)
}

/// Moves every follower after its lane leader (a stable fix-up of an order).
fn lane_fifo(cx: &Context, order: &mut Vec<usize>) {
    let mut k = 0;
    while k < order.len() {
        let i = order[k];
        let leader_after = cx.agents[i]
            .leader
            .and_then(|l| order[k + 1..].iter().position(|&j| j == l.agent));
        if let Some(off) = leader_after {
            let l = order.remove(k + 1 + off);
            order.insert(k, l);
        } else {
            k += 1;
        }
    }
}

/// Starvation bound: a vehicle is passed by each vehicle that requested after it, on a route
/// that conflicts with its own, and goes before it. One passed more than `safety.max_overtaken`
/// times, counting those already gone (`passed_by`) and those planned before it now, moves
/// forward until it is not, or until no such vehicle is planned before it (never ahead of a
/// committed or firm vehicle; lane order is restored after).
fn bound_passing(cx: &Context, order: &mut Vec<usize>, requests: &[usize], passed_by: &[u32]) {
    let limit = cx.config.safety.max_overtaken as usize;
    let route = |i: usize| cx.agents[i].route;
    bound_passing_in(
        order,
        requests,
        limit,
        |i| passed_by[i] as usize,
        |a, b| cx.x.routes_conflict(route(a), route(b)),
        |i| cx.approaching(i) && !cx.is_firm(i),
    );
    lane_fifo(cx, order);
}

/// [`bound_passing`] on plain indices: `requests` in request order; `already(a)` is how often
/// `a` has been passed by vehicles now gone, `passes(a, b)` whether `b`, requesting after `a`
/// and going before it, passes it; only `movable` vehicles are passed on the way forward.
fn bound_passing_in(
    order: &mut [usize],
    requests: &[usize],
    limit: usize,
    already: impl Fn(usize) -> usize,
    passes: impl Fn(usize, usize) -> bool,
    movable: impl Fn(usize) -> bool,
) {
    let size = order.iter().chain(requests).max().map_or(0, |m| m + 1);
    let mut requested = vec![usize::MAX; size];
    for (rank, &i) in requests.iter().enumerate() {
        requested[i] = rank;
    }
    for (rank, &a) in requests.iter().enumerate() {
        let Some(mut at) = order.iter().position(|&i| i == a) else {
            continue;
        };
        let passer = |i: usize| requested[i] > rank && passes(a, i);
        let mut ahead = order[..at].iter().filter(|&&i| passer(i)).count();
        while ahead > 0 && already(a) + ahead > limit && movable(order[at - 1]) {
            if passer(order[at - 1]) {
                ahead -= 1;
            }
            order.swap(at - 1, at);
            at -= 1;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::bound_passing_in;

    /// How many vehicles that requested after `a` are ahead of it in `order`.
    fn passed(order: &[usize], requests: &[usize], a: usize) -> usize {
        let rank = |i: usize| requests.iter().position(|&r| r == i).unwrap();
        let at = order.iter().position(|&i| i == a).unwrap();
        order[..at].iter().filter(|&&i| rank(i) > rank(a)).count()
    }

    #[test]
    fn nobody_is_passed_more_than_the_limit() {
        let requests: Vec<usize> = (0..8).collect();
        let mut checked = 0;
        // Every rotation of the request order, the worst being "the first requester last".
        for k in 0..8 {
            let mut order: Vec<usize> = requests.iter().map(|&i| (i + k) % 8).collect();
            bound_passing_in(&mut order, &requests, 3, |_| 0, |_, _| true, |_| true);
            let mut sorted = order.clone();
            sorted.sort_unstable();
            assert_eq!(sorted, requests, "a permutation");
            for &a in &requests {
                assert!(passed(&order, &requests, a) <= 3, "{order:?} {a}");
                checked += 1;
            }
        }
        assert_eq!(checked, 64);
        // A vehicle that may not be passed (committed) stays ahead.
        let mut order = vec![7, 6, 5, 4, 0];
        bound_passing_in(
            &mut order,
            &[0, 4, 5, 6, 7],
            1,
            |_| 0,
            |_, _| true,
            |i| i != 7,
        );
        assert_eq!(order[0], 7);
    }

    /// The passes of vehicles already gone count against the limit, and only vehicles on a
    /// conflicting route pass.
    #[test]
    fn passes_already_made_count_and_only_conflicting_vehicles_pass() {
        let requests: Vec<usize> = (0..6).collect();
        // 0 planned last; 1, 3, 5 conflict with it, 2 and 4 do not.
        let conflicts = |a: usize, b: usize| a != 0 || b % 2 == 1;
        let mut checked = 0;
        for (already, expected) in [
            // Three planned before it: within a limit of 3 with nobody gone.
            (0, vec![1, 2, 3, 4, 5, 0]),
            // Once passed twice, it may be passed once more: it moves before 3 and 4.
            (2, vec![1, 2, 0, 3, 4, 5]),
            // Passed three times already: before every vehicle that conflicts with it.
            (3, vec![0, 1, 2, 3, 4, 5]),
            (40, vec![0, 1, 2, 3, 4, 5]),
        ] {
            let mut order = vec![1, 2, 3, 4, 5, 0];
            let gone = |i: usize| if i == 0 { already } else { 0 };
            bound_passing_in(&mut order, &requests, 3, gone, conflicts, |_| true);
            assert_eq!(order, expected, "passed {already} times already");
            let at = order.iter().position(|&i| i == 0).unwrap();
            let passers = order[..at].iter().filter(|&&i| conflicts(0, i)).count();
            assert!(already + passers <= 3 || passers == 0, "{order:?}");
            checked += 1;
        }
        assert_eq!(checked, 4);
    }
}
