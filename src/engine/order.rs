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
//! - **noncooperative**: each vehicle claims by its own earliest arrival (ties: the more
//!   efficiency-minded, then the id). Nobody gives way of its own accord: no vehicle can move
//!   ahead by changing its own plan, so the claim order is the equilibrium among orders.
//! - **grand**: adjacent swaps of the claim order that lower the sum Σ J_i.
//! - **fuzzy**: the same swaps, each kept only if it is individually rational in the fuzzy
//!   sense: no vehicle loses more against its claim-order cost than its participation's share
//!   of the coalition's gains, J_i − J_i^claim ≤ p_i·G⁺ with G⁺ = Σ_j max(0, J_j^claim − J_j).
//!   So p ≡ 0 keeps the claim order and p ≡ 1 is the grand coalition's.
//!
//! The order is total (a list), lane order is never changed, committed vehicles come first, and
//! no vehicle has more than `safety.max_overtaken` vehicles that requested after it planned
//! before it, so nobody starves.

use super::schedule::Timing;
use super::schedule::{approach, commands, time_slots, update_requests, Context, Pass, Proposal};
use super::schedule::{Rates, ScheduleState};

/// How a mode chooses among passing orders.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum OrderObjective {
    /// Each vehicle claims by its own earliest arrival (noncooperative).
    Claim,
    /// Swaps that lower Σ J_i, within each vehicle's participation-bounded concession (fuzzy;
    /// grand with p ≡ 1).
    Coalition,
}

/// Improvements smaller than this (s) or than 2 % of the cost never reorder (no chattering).
const REORDER_EPS: f64 = 0.05;
/// The uncommitted vehicles, from the front, whose order the search may change.
const REORDER_WINDOW: usize = 12;
/// Passes of adjacent swaps over the window (a deterministic budget: no clock in the engine).
const REORDER_PASSES: usize = 3;

/// The game's modes with planned slots: the order the mode's objective prefers (see the module
/// doc), then the same slot timing and profiles as `fcfs`.
pub fn game_slots(
    cx: &Context,
    state: &mut ScheduleState,
    objective: OrderObjective,
    participation: &[f64],
) -> Proposal {
    let r = Rates::from_config(cx.config);
    let requests = update_requests(cx, state);
    let mut order = claim_order(cx, requests.clone(), r);
    if objective == OrderObjective::Coalition {
        improve_order(cx, &mut order, r, participation);
    }
    bound_passing(cx, &mut order, &requests);
    commands(cx, order)
}

/// Committed vehicles first (in request order); then, one at a time, the vehicle that can
/// reach the zone first given the slots already claimed (ties: larger k_e, then id), among
/// those whose lane leader has claimed. This is list scheduling: a follower that can cross
/// right behind its leader claims before a cross-stream vehicle that would have to wait for
/// the leader to clear, so platoons form where the traffic allows, and the zone is never left
/// idle while someone could use it.
fn claim_order(cx: &Context, granted: Vec<usize>, r: Rates) -> Vec<usize> {
    let (first, mut rest): (Vec<usize>, Vec<usize>) =
        granted.into_iter().partition(|&i| !cx.approaching(i));
    let mut pass = Pass::new(cx, r);
    for &i in &first {
        let t = pass.time_next(i);
        pass.place(i, t);
    }
    let mut order = first;
    while !rest.is_empty() {
        let free = |i: usize| cx.agents[i].leader.is_none_or(|l| !rest.contains(&l.agent));
        let best = rest
            .iter()
            .enumerate()
            .filter(|&(_, &i)| free(i))
            .map(|(k, &i)| (k, i, pass.time_next(i)))
            .min_by(|(_, a, ta), (_, b, tb)| {
                arrival_of(ta)
                    .total_cmp(&arrival_of(tb))
                    .then(cx.agents[*b].k_e.total_cmp(&cx.agents[*a].k_e))
                    .then(cx.ids[*a].cmp(cx.ids[*b]))
            });
        // A leader is always in `rest` before its follower, so a free one exists; the
        // fallback only keeps the loop total.
        let (k, i, t) = best.unwrap_or_else(|| (0, rest[0], pass.time_next(rest[0])));
        rest.remove(k);
        pass.place(i, t);
        order.push(i);
    }
    order
}

/// A planned arrival (s from now), 0 for a vehicle already past its slot's start.
fn arrival_of(t: &Timing) -> f64 {
    t.arrival.map_or(0.0, |(at, _)| at)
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

/// Starvation bound: a vehicle with more than `safety.max_overtaken` vehicles ahead of it that
/// requested after it moves forward until it has that many (never ahead of a committed
/// vehicle; lane order is restored after).
fn bound_passing(cx: &Context, order: &mut Vec<usize>, requests: &[usize]) {
    let limit = cx.config.safety.max_overtaken as usize;
    bound_passing_in(order, requests, limit, |i| cx.approaching(i));
    lane_fifo(cx, order);
}

/// [`bound_passing`] on plain indices: `requests` in request order; only `movable` vehicles are
/// passed on the way forward.
fn bound_passing_in(
    order: &mut [usize],
    requests: &[usize],
    limit: usize,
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
        let later = |i: usize| requested[i] > rank;
        let mut passed = order[..at].iter().filter(|&&i| later(i)).count();
        while passed > limit && at > 0 && movable(order[at - 1]) {
            if later(order[at - 1]) {
                passed -= 1;
            }
            order.swap(at - 1, at);
            at -= 1;
        }
    }
}

/// The plan cost of every vehicle in `order` (see the module doc).
fn plan_costs(cx: &Context, order: &[usize], r: Rates) -> Vec<f64> {
    time_slots(cx, order, r)
        .iter()
        .zip(order)
        .map(|(t, &i)| {
            let a = &cx.agents[i];
            let Some((target, v_arr)) = t.arrival else {
                return 0.0;
            };
            let v = a.state.speed_mps;
            let earliest = approach(cx.to_entry_m(i), v, r.v_max_mps, r).arrive_s;
            let shed = (v - v_arr).max(0.0);
            a.k_e * (target - earliest).max(0.0) + a.k_s * shed * shed / (2.0 * r.brake_mps2)
        })
        .collect()
}

/// Adjacent swaps in the window that lower Σ J_i, each kept only if it is individually
/// rational in the fuzzy sense (see the module doc).
fn improve_order(cx: &Context, order: &mut [usize], r: Rates, p: &[f64]) {
    let n = cx.agents.len();
    let per_agent = |o: &[usize]| -> Vec<f64> {
        let mut c = vec![0.0; n];
        for (cost, &i) in plan_costs(cx, o, r).iter().zip(o) {
            c[i] = *cost;
        }
        c
    };
    let claim = per_agent(order);
    let rational = |c: &[f64]| {
        let gains: f64 = (0..n).map(|j| (claim[j] - c[j]).max(0.0)).sum();
        (0..n).all(|i| c[i] - claim[i] <= p[i] * gains + 1e-9)
    };
    let total = |c: &[f64]| -> f64 { c.iter().sum() };
    let start = order
        .iter()
        .position(|&i| cx.approaching(i))
        .unwrap_or(order.len());
    let end = (start + REORDER_WINDOW).min(order.len());
    let mut best = total(&claim);
    for _ in 0..REORDER_PASSES {
        let mut improved = false;
        for k in start..end.saturating_sub(1) {
            let (a, b) = (order[k], order[k + 1]);
            if cx.agents[b].leader.is_some_and(|l| l.agent == a) {
                continue; // lane order is fixed
            }
            order.swap(k, k + 1);
            let c = per_agent(order);
            let w = total(&c);
            if w < best - REORDER_EPS.max(0.02 * best) && rational(&c) {
                best = w;
                improved = true;
            } else {
                order.swap(k, k + 1);
            }
        }
        if !improved {
            break;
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
            bound_passing_in(&mut order, &requests, 3, |_| true);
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
        bound_passing_in(&mut order, &[0, 4, 5, 6, 7], 1, |i| i != 7);
        assert_eq!(order[0], 7);
    }
}
