//! The equilibrium of the fuzzy coalitional game (eqs. 26–32) by Gauss–Seidel best responses.
//!
//! Player i's objective is J_i = p_i·V^{S_g} + (1 − p_i)·V^i with V^{S_g} = Σ_j p_j·V^j
//! (docs/MODEL.md §6). Dropping the terms u_i cannot move, that is
//! J_i = (p_i² + 1 − p_i)·V^i + Σ_{k ∈ dep(i)} p_i·p_k·V^k, where dep(i) are the players whose
//! cost reads i's prediction (i is their leader, or their selected NV). p ≡ 0 gives the
//! noncooperative game (31), p ≡ 1 block-coordinate descent on Σ V^i (32), and the same code
//! serves all three modes. Vehicles that are not players (outside vehicles, vehicles beyond the
//! decision zone) are optimised alongside with their own cost only; stale vehicles are held.

use super::best_response::{best_response, current_violation, Objective, Violation};
use super::cost::{Agent, CostModel, Pred};
use serde::Serialize;

/// Lets the caller stop the solver (for example at a wall-clock deadline) without the engine
/// reading a clock itself. Checked before every best response.
pub trait Budget {
    /// True when the solver must stop and return its best iterate.
    fn exhausted(&mut self) -> bool;
    /// True when a wall-clock budget's deadline has passed, so that work after the game (the
    /// order planner's look-ahead) stops too. Counting budgets never say so, and asking does
    /// not spend them: a run under [`Unlimited`] or [`BestResponseBudget`] is unchanged.
    fn past_deadline(&mut self) -> bool {
        false
    }
}

/// No budget beyond the configured iteration caps.
#[derive(Debug, Clone, Copy, Default)]
pub struct Unlimited;

impl Budget for Unlimited {
    fn exhausted(&mut self) -> bool {
        false
    }
}

/// A budget of a fixed number of best responses (deterministic, for tests and replay).
#[derive(Debug, Clone, Copy)]
pub struct BestResponseBudget(pub u64);

impl Budget for BestResponseBudget {
    fn exhausted(&mut self) -> bool {
        if self.0 == 0 {
            return true;
        }
        self.0 -= 1;
        false
    }
}

/// A budget that counts its deadline checks and remembers the first that said the deadline had
/// passed: where a wall-clock deadline cut the order planner's look-ahead
/// (`TickReport::lookahead_cut_at`), so that a recording can be replayed to the same cut
/// ([`RecordedBudget`]).
pub(crate) struct DeadlineChecks<'b> {
    inner: &'b mut dyn Budget,
    asked: u32,
    pub(crate) cut_at: Option<u32>,
}

impl<'b> DeadlineChecks<'b> {
    pub(crate) fn new(inner: &'b mut dyn Budget) -> Self {
        DeadlineChecks {
            inner,
            asked: 0,
            cut_at: None,
        }
    }
}

impl Budget for DeadlineChecks<'_> {
    fn exhausted(&mut self) -> bool {
        self.inner.exhausted()
    }

    fn past_deadline(&mut self) -> bool {
        self.asked += 1;
        let past = self.inner.past_deadline();
        if past && self.cut_at.is_none() {
            self.cut_at = Some(self.asked);
        }
        past
    }
}

/// The budget a recorded tick ran under, for replay: its best responses
/// (`stats.best_responses`), and the deadline check, counted from 1, from which its wall-clock
/// deadline had passed for the order planner (`lookahead_cut_at`; None: it never had).
#[derive(Debug, Clone, Copy)]
pub struct RecordedBudget {
    best_responses: BestResponseBudget,
    cut_at: Option<u32>,
    asked: u32,
}

impl RecordedBudget {
    /// The budget of a tick that did `best_responses` best responses and whose look-ahead was
    /// cut at check `lookahead_cut_at` (its `TickReport` fields).
    pub fn new(best_responses: u64, lookahead_cut_at: Option<u32>) -> RecordedBudget {
        RecordedBudget {
            best_responses: BestResponseBudget(best_responses),
            cut_at: lookahead_cut_at,
            asked: 0,
        }
    }
}

impl Budget for RecordedBudget {
    fn exhausted(&mut self) -> bool {
        self.best_responses.exhausted()
    }

    fn past_deadline(&mut self) -> bool {
        self.asked += 1;
        self.cut_at.is_some_and(|k| self.asked >= k)
    }
}

/// How a game solve ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum SolveStatus {
    /// No decision moved more than the tolerance in the last sweep.
    Converged,
    /// The sweep cap was reached first.
    IterationLimit,
    /// The caller's budget ran out; the best iterate so far is returned.
    BudgetExhausted,
    /// A non-finite value appeared; the solution must not be used.
    Failed,
    /// Nothing to solve (no players).
    Empty,
}

/// Work counters of a solve.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct SolveStats {
    pub sweeps: u32,
    pub best_responses: u32,
    pub sqp_iterations: u32,
    pub qp_solves: u32,
    /// The dense method's active-set iterations over those solves.
    pub qp_iterations: u32,
    pub qp_failures: u32,
    /// QPs the dense method handed to Clarabel.
    pub qp_reference_solves: u32,
    pub evaluations: u64,
}

impl SolveStats {
    /// Adds another solve's counts to these.
    pub fn add(&mut self, o: &SolveStats) {
        self.sweeps += o.sweeps;
        self.best_responses += o.best_responses;
        self.sqp_iterations += o.sqp_iterations;
        self.qp_solves += o.qp_solves;
        self.qp_iterations += o.qp_iterations;
        self.qp_failures += o.qp_failures;
        self.qp_reference_solves += o.qp_reference_solves;
        self.evaluations += o.evaluations;
    }
}

/// The result of a game solve.
#[derive(Debug, Clone)]
pub struct GameSolution {
    pub u: Vec<[f64; 2]>,
    pub preds: Vec<Pred>,
    pub violations: Vec<Violation>,
    pub status: SolveStatus,
    /// Largest change of a decision in the last sweep.
    pub residual: f64,
    pub stats: SolveStats,
}

/// The objectives of every agent for participation vector `p` (0 for non-players).
pub fn objectives(agents: &[Agent], is_player: &[bool], p: &[f64]) -> Vec<Objective> {
    let n = agents.len();
    let mut out: Vec<Objective> = (0..n)
        .map(|i| Objective {
            self_weight: if is_player[i] {
                p[i] * p[i] + 1.0 - p[i]
            } else {
                1.0
            },
            dependents: Vec::new(),
        })
        .collect();
    for k in 0..n {
        if !is_player[k] {
            continue;
        }
        let mut push = |i: usize| {
            if i != k && is_player[i] {
                let w = p[i] * p[k];
                if w > 0.0 && !out[i].dependents.iter().any(|&(d, _)| d == k) {
                    out[i].dependents.push((k, w));
                }
            }
        };
        if let Some(l) = agents[k].leader {
            push(l.agent);
        }
        if let Some(c) = agents[k].conflict {
            if agents[k].w_lat > 0.0 {
                push(c.agent);
            }
        }
    }
    out
}

/// One Gauss-Seidel sweep: a best response of each agent of `optimised` in turn (forward, or
/// from the last), each answering the decisions of those before it (`global`: the first
/// sweep searches the whole acceleration box). The largest change of a decision, and whether
/// the budget ran out before the sweep ended (the decisions made so far are kept).
#[allow(clippy::too_many_arguments)]
fn sweep_once(
    model: &CostModel,
    agents: &[Agent],
    objectives: &[Objective],
    (optimised, forward): (&[usize], bool),
    global: bool,
    (u, preds): (&mut [[f64; 2]], &mut [Pred]),
    stats: &mut SolveStats,
    budget: &mut dyn Budget,
) -> (f64, bool) {
    let mut residual = 0.0f64;
    for k in 0..optimised.len() {
        let i = if forward {
            optimised[k]
        } else {
            optimised[optimised.len() - 1 - k]
        };
        if budget.exhausted() {
            return (residual, true);
        }
        let (ui, _, s) = best_response(model, agents, preds, &objectives[i], i, u[i], global);
        stats.best_responses += 1;
        stats.sqp_iterations += s.sqp_iterations;
        stats.qp_solves += s.qp_solves;
        stats.qp_iterations += s.qp_iterations;
        stats.qp_failures += s.qp_failures;
        stats.qp_reference_solves += s.qp_reference_solves;
        stats.evaluations += u64::from(s.evaluations);
        residual = residual.max((ui[0] - u[i][0]).abs().max((ui[1] - u[i][1]).abs()));
        u[i] = ui;
    }
    (residual, false)
}

/// A snapshot of the iterate: total safety violation, decisions, predictions, violations,
/// residual.
type Iterate = (f64, Vec<[f64; 2]>, Vec<Pred>, Vec<Violation>, f64);

/// Solves the game from `start` (one decision per agent).
pub fn solve_game(
    model: &CostModel,
    agents: &[Agent],
    objectives: &[Objective],
    start: &[[f64; 2]],
    budget: &mut dyn Budget,
) -> GameSolution {
    let n = agents.len();
    let g = &model.config.game;
    let mut u: Vec<[f64; 2]> = (0..n)
        .map(|i| agents[i].fixed.unwrap_or(start[i]))
        .collect();
    let mut preds: Vec<Pred> = (0..n).map(|i| model.predict(&agents[i], u[i])).collect();
    let mut violations = vec![Violation::default(); n];
    refresh_violations(model, agents, &preds, &u, &mut violations);
    let mut stats = SolveStats::default();
    let optimised = play_order(model, agents);
    if optimised.is_empty() {
        return GameSolution {
            u,
            preds,
            violations,
            status: SolveStatus::Empty,
            residual: 0.0,
            stats,
        };
    }
    let mut best: Option<Iterate> = None;
    let mut status = SolveStatus::IterationLimit;
    let mut residual = f64::INFINITY;
    // Only the first sweep searches the whole acceleration box; later sweeps refine locally,
    // which keeps Gauss-Seidel from flipping players between basins as their neighbours move.
    for sweep in 0..g.max_sweeps {
        stats.sweeps += 1;
        // Symmetric Gauss-Seidel: forward and backward sweeps alternate, so influence travels
        // both ways along a queue (in the cooperative modes a leader's objective carries its
        // followers' costs) within two sweeps.
        let (r, exhausted) = sweep_once(
            model,
            agents,
            objectives,
            (&optimised, sweep % 2 == 0),
            sweep == 0,
            (&mut u, &mut preds),
            &mut stats,
            budget,
        );
        residual = r;
        if exhausted {
            status = SolveStatus::BudgetExhausted;
            break;
        }
        refresh_violations(model, agents, &preds, &u, &mut violations);
        keep_unless_less_safe(
            &mut best,
            g.feasibility_tolerance,
            (&u, &preds, &violations, residual),
        );
        if residual <= g.tolerance {
            status = SolveStatus::Converged;
            break;
        }
    }
    if let Some((_, bu, bp, bv, br)) = best {
        if status != SolveStatus::Converged {
            u = bu;
            preds = bp;
            violations = bv;
            residual = br;
        }
    }
    if !all_finite(&u, &preds) {
        status = SolveStatus::Failed;
    }
    GameSolution {
        u,
        preds,
        violations,
        status,
        residual,
        stats,
    }
}

/// The players whose decision is optimised, in order of progress towards and through the
/// conflict zone (vehicles that have left it first, then the nearest to it): a follower then
/// answers its leader's current decision, so a queue settles in one sweep instead of one per
/// vehicle.
fn play_order(model: &CostModel, agents: &[Agent]) -> Vec<usize> {
    let mut optimised: Vec<usize> = (0..agents.len())
        .filter(|&i| agents[i].fixed.is_none())
        .collect();
    let x = model.intersection;
    let to_cz = |i: usize| x.routes[agents[i].route].cz_entry_s_m - agents[i].s_m;
    optimised.sort_by(|&a, &b| to_cz(a).total_cmp(&to_cz(b)).then(a.cmp(&b)));
    optimised
}

/// Every agent's constraint violation at the decisions `u` and their predictions, written
/// into `out` (once per sweep, so in place).
fn refresh_violations(
    model: &CostModel,
    agents: &[Agent],
    preds: &[Pred],
    u: &[[f64; 2]],
    out: &mut [Violation],
) {
    for (i, v) in out.iter_mut().enumerate() {
        *v = current_violation(model, agents, preds, i, u[i]);
    }
}

/// The latest iterate replaces the best so far unless it is less safe (total violation) by
/// more than the feasibility tolerance: later iterates are the better converged ones.
fn keep_unless_less_safe(
    best: &mut Option<Iterate>,
    feasibility_tolerance: f64,
    (u, preds, violations, residual): (&[[f64; 2]], &[Pred], &[Violation], f64),
) {
    let safety = violations.iter().map(Violation::safety).sum::<f64>();
    if best
        .as_ref()
        .is_none_or(|b| safety <= b.0 + feasibility_tolerance)
    {
        *best = Some((
            safety,
            u.to_vec(),
            preds.to_vec(),
            violations.to_vec(),
            residual,
        ));
    }
}

/// Whether every decision and prediction is a number (a failed solve otherwise).
fn all_finite(u: &[[f64; 2]], preds: &[Pred]) -> bool {
    u.iter().all(|x| x[0].is_finite() && x[1].is_finite())
        && preds
            .iter()
            .all(|p| p.s_m.is_finite() && p.speed_mps.is_finite())
}
