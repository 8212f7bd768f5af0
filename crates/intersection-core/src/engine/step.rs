//! [`Engine::step`]: one decision round (docs/MODEL.md §7, steps 2–4) as a pure function of the
//! snapshot, the engine's persistent state (warm starts and previous commands) and the
//! configuration.
//!
//! A tick runs in stages, one rule each, in this order: `prepare` (agents in vehicle-id order,
//! players, decisions fixed before the game) → `propose` (a baseline's commands, or the
//! noncooperative equilibrium and with it every vehicle's standalone cost) → `coalition` (the
//! mode's game, the fuzzy Shapley allocation, its verification and the fallbacks) →
//! `safe_commands` (the safety layer's own command where there is no solution to use) →
//! `plan_slots` (the order planner, `schedule.game_slots`) → `supervise_stage` → `decisions` →
//! `remember` (previous commands and warm starts) → `tick_report`. The order is part of the
//! behaviour: the stages share one solve budget, and the schedule's, the supervisor's and the
//! memory's state change in it.

use super::aggressiveness::participation_in;
use super::allocation::{fuzzy_shapley, verify, Verification};
use super::best_response::Violation;
use super::cost::{Agent, CostModel, Pred};
use super::decision::{
    ConflictRef, Decision, Fallback, FallbackCounts, Isolated, TickOutput, TickReport,
};
use super::game::{
    objectives, solve_game, Budget, DeadlineChecks, GameSolution, SolveStats, SolveStatus,
};
use super::geometry::Intersection;
use super::roles::{assign_roles, is_player_class, make_agent, GateCounts};
use super::safe_command::{lane_keeping_steer, lane_keeping_steer_ahead, safe_accel};
use super::schedule::{fcfs, game_slots, Context, OrderObjective, Proposal, ScheduleState};
use super::signal::{signal_commands, SignalPlan};
use super::snapshot::{Snapshot, SnapshotError, VehicleReport};
use super::supervisor::{
    distance_during, previous_ranks, supervise, Supervision, SupervisorInput, SupervisorReport,
    SupervisorState,
};
use super::vehicle_model::{State, VehicleParams};
use crate::config::{Config, ConfigError, GameMode};
use std::borrow::Cow;
use std::collections::{BTreeMap, BTreeSet};

/// What the engine remembers about a vehicle between ticks.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Memory {
    /// The command sent last tick (the jerk limit's reference).
    accel_mps2: f64,
    /// Warm starts: the last solution of the configured mode's game and of the noncooperative
    /// game.
    u_mode: [f64; 2],
    u_noncooperative: [f64; 2],
}

/// The agents of one tick with their frozen roles.
struct Prepared {
    agents: Vec<Agent>,
    is_player: Vec<bool>,
    players: Vec<usize>,
    stale: Vec<bool>,
    /// The least arc length each vehicle can be at (stale ones: braking at b_max since
    /// their report; the others: where they are).
    s_least: Vec<f64>,
    over_capacity: Vec<bool>,
    in_zone: Vec<bool>,
    gates: GateCounts,
}

/// A vehicle's own cost under a unilateral change of its decision.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UnilateralCost {
    pub cost: f64,
    /// Sum of its constraint violations (0 when every constraint holds).
    pub violation: f64,
    /// The hard boxes of its decision this tick.
    pub accel_box: (f64, f64),
    pub steer_box: (f64, f64),
}

/// The decision engine.
#[derive(Debug, Clone)]
pub struct Engine {
    config: Config,
    intersection: Intersection,
    memory: BTreeMap<String, Memory>,
    supervisor: SupervisorState,
    /// The request order of `fcfs` and of the game modes' order planner, with how often
    /// each vehicle has been passed (docs/MODEL.md §8.8 item 5).
    schedule: ScheduleState,
    /// The `signal` baseline's timing (None when the layout cannot be split-phased).
    signal: Option<SignalPlan>,
}

impl Engine {
    /// An engine for a validated configuration.
    pub fn new(config: Config) -> Result<Engine, ConfigError> {
        config.validate()?;
        let intersection = Intersection::from_config(&config)?;
        let signal = match SignalPlan::new(&config, &intersection) {
            Ok(plan) => Some(plan),
            Err(e) if config.game.mode == GameMode::Signal => return Err(e),
            Err(_) => None,
        };
        Ok(Engine {
            config,
            intersection,
            memory: BTreeMap::new(),
            supervisor: SupervisorState::default(),
            schedule: ScheduleState::default(),
            signal,
        })
    }

    /// The `signal` baseline's timing plan, if the layout can be split-phased.
    pub fn signal_plan(&self) -> Option<&SignalPlan> {
        self.signal.as_ref()
    }

    /// The configuration the engine was built from (with the mode in force).
    pub fn config(&self) -> &Config {
        &self.config
    }

    /// The layout it decides for: routes, conflict areas, zones.
    pub fn intersection(&self) -> &Intersection {
        &self.intersection
    }

    /// The configured game mode.
    pub fn mode(&self) -> GameMode {
        self.config.game.mode
    }

    /// Changes the mode from the next tick on. `signal` needs a layout it can split-phase.
    pub fn set_mode(&mut self, mode: GameMode) -> Result<(), ConfigError> {
        if mode == GameMode::Signal && self.signal.is_none() {
            return Err(ConfigError::Geometry(
                "this layout has conflicting movements from one approach: no signal plan".into(),
            ));
        }
        if mode != self.config.game.mode {
            self.config.game.mode = mode;
            for m in self.memory.values_mut() {
                m.u_mode = m.u_noncooperative;
            }
        }
        Ok(())
    }

    /// Forgets every vehicle (warm starts and previous commands).
    pub fn reset(&mut self) {
        self.memory.clear();
        self.supervisor = SupervisorState::default();
        self.schedule = ScheduleState::default();
    }

    /// Checks a snapshot without changing any state; returns the vehicles' route indices in
    /// snapshot order. Any unusable vehicle is an error here; [`Engine::step`] instead isolates
    /// such vehicles ([`Engine::split_unusable`]) and decides for the others.
    pub fn validate(&self, snapshot: &Snapshot) -> Result<Vec<usize>, SnapshotError> {
        self.check_snapshot_bounds(snapshot)?;
        snapshot
            .vehicles
            .iter()
            .map(|v| self.check_vehicle(v))
            .collect()
    }

    /// The rules about the snapshot as a whole: its size and unique ids. Breaking them is the
    /// caller's error (the daemon's table cannot produce either), so the tick is refused.
    fn check_snapshot_bounds(&self, snapshot: &Snapshot) -> Result<(), SnapshotError> {
        let max = self.config.tick.max_vehicles as usize;
        if snapshot.vehicles.len() > max {
            return Err(SnapshotError::TooManyVehicles {
                count: snapshot.vehicles.len(),
                max,
            });
        }
        let mut seen = BTreeSet::new();
        for v in &snapshot.vehicles {
            if !seen.insert(v.id.as_str()) {
                return Err(SnapshotError::DuplicateId { id: v.id.clone() });
            }
        }
        Ok(())
    }

    /// The rules about one vehicle: its fields' ranges and its route; its route index.
    fn check_vehicle(&self, v: &VehicleReport) -> Result<usize, SnapshotError> {
        v.validate()?;
        self.intersection
            .route_index(&v.route)
            .ok_or_else(|| SnapshotError::UnknownRoute {
                id: v.id.clone(),
                route: v.route.clone(),
            })
    }

    /// Separates the vehicles the engine cannot use (a field out of range, for instance after
    /// dead reckoning carried a report past the engine's bounds, or an unknown route) from the
    /// rest: one vehicle's data must never stop the decisions of the others. The usable
    /// vehicles come back as a snapshot (borrowed when all are usable), the others with why.
    pub fn split_unusable<'s>(
        &self,
        snapshot: &'s Snapshot,
    ) -> Result<(Cow<'s, Snapshot>, Vec<Isolated>), SnapshotError> {
        self.check_snapshot_bounds(snapshot)?;
        let isolated: Vec<Isolated> = snapshot
            .vehicles
            .iter()
            .filter_map(|v| {
                self.check_vehicle(v).err().map(|error| Isolated {
                    vehicle_id: v.id.clone(),
                    error,
                })
            })
            .collect();
        if isolated.is_empty() {
            return Ok((Cow::Borrowed(snapshot), isolated));
        }
        let usable = Snapshot {
            tick: snapshot.tick,
            vehicles: snapshot
                .vehicles
                .iter()
                .filter(|v| !isolated.iter().any(|i| i.vehicle_id == v.id))
                .cloned()
                .collect(),
        };
        Ok((Cow::Owned(usable), isolated))
    }

    /// Step 2 of a tick: agents in vehicle-id order with classes, roles and gates.
    fn prepare(&self, snapshot: &Snapshot) -> Result<Prepared, SnapshotError> {
        let routes = self.validate(snapshot)?;
        let config = &self.config;
        let x = &self.intersection;
        // Agents in vehicle-id order, so the answer never depends on the snapshot's order.
        let mut order: Vec<usize> = (0..snapshot.vehicles.len()).collect();
        order.sort_by(|&a, &b| snapshot.vehicles[a].id.cmp(&snapshot.vehicles[b].id));
        let mut agents: Vec<Agent> = Vec::with_capacity(order.len());
        let mut stale = Vec::with_capacity(order.len());
        let mut s_least: Vec<f64> = Vec::with_capacity(order.len());
        let mut in_zone = Vec::with_capacity(order.len());
        for &vi in &order {
            let r = &snapshot.vehicles[vi];
            // A stale vehicle comes as it was reported (`reckoning_horizon_s`), and stays
            // there for roles and its own (safe) command. The supervisor bounds the rest: for
            // everyone else it is at least where braking at b_max since the report would have
            // put it (`s_least`); for its own following distance, as far on as it can be.
            let state = State {
                x_m: r.x_m,
                y_m: r.y_m,
                heading_rad: r.heading_rad,
                speed_mps: r.speed_mps.min(config.limits.speed_max_mps),
            };
            let is_stale = r.report_age_ms > f64::from(config.tick.stale_after_ms);
            let agent = self.agent_of(r, vi, routes[vi], state);
            s_least.push(if is_stale {
                agent.s_m
                    + distance_during(
                        state.speed_mps,
                        -config.safety.rss_brake_max_mps2,
                        r.report_age_ms / 1000.0,
                    )
            } else {
                agent.s_m
            });
            stale.push(is_stale);
            in_zone.push(x.in_decision_zone(state.position()));
            agents.push(agent);
        }
        let (is_player, over_capacity) = self.choose_players(&agents, &stale, &in_zone);
        self.fix_before_game(snapshot, &mut agents, &stale, &over_capacity, &in_zone);
        let gates = assign_roles(config, x, &mut agents, &is_player);
        let players = (0..agents.len()).filter(|&i| is_player[i]).collect();
        Ok(Prepared {
            agents,
            is_player,
            players,
            stale,
            s_least,
            over_capacity,
            in_zone,
            gates,
        })
    }

    /// The agent (without roles) of report `r`, snapshot index `vi`, at `state`: its own
    /// dimensions where it reports them, and last tick's command as the jerk limit's
    /// reference (its reported acceleration when the engine has not commanded it yet).
    fn agent_of(&self, r: &VehicleReport, vi: usize, route: usize, state: State) -> Agent {
        let config = &self.config;
        let params = VehicleParams::from_config(&config.vehicle).with_size(r.length_m, r.width_m);
        let a_prev = self
            .memory
            .get(&r.id)
            .map_or(r.accel_mps2, |m| m.accel_mps2);
        make_agent(
            config,
            &self.intersection,
            vi,
            route,
            params,
            state,
            r.steer_rad,
            r.kappa,
            a_prev,
        )
    }

    /// Players: RVs and PVs in the decision zone with fresh reports, nearest the conflict
    /// zone first when there are more than the game may hold; the rest of those are over
    /// capacity. Returns (is_player, over_capacity), one per agent.
    fn choose_players(
        &self,
        agents: &[Agent],
        stale: &[bool],
        in_zone: &[bool],
    ) -> (Vec<bool>, Vec<bool>) {
        let x = &self.intersection;
        let n = agents.len();
        let mut candidates: Vec<usize> = (0..n)
            .filter(|&i| in_zone[i] && !stale[i] && is_player_class(agents[i].class))
            .collect();
        let to_cz = |a: &Agent| (x.routes[a.route].cz_entry_s_m - a.s_m).max(0.0);
        candidates.sort_by(|&a, &b| {
            to_cz(&agents[a])
                .total_cmp(&to_cz(&agents[b]))
                .then(a.cmp(&b))
        });
        let max_players = self.config.game.max_players as usize;
        let over: Vec<usize> = candidates.split_off(candidates.len().min(max_players));
        let mut is_player = vec![false; n];
        for &i in &candidates {
            is_player[i] = true;
        }
        let mut over_capacity = vec![false; n];
        for &i in &over {
            over_capacity[i] = true;
        }
        (is_player, over_capacity)
    }

    /// The decisions fixed before the game (`Agent::fixed`): held vehicles (stale, over
    /// capacity) and those outside the decision zone.
    fn fix_before_game(
        &self,
        snapshot: &Snapshot,
        agents: &mut [Agent],
        stale: &[bool],
        over_capacity: &[bool],
        in_zone: &[bool],
    ) {
        for i in 0..agents.len() {
            if stale[i] || over_capacity[i] {
                // Held vehicles are predicted doing what they report; they get safe commands.
                let r = &snapshot.vehicles[agents[i].vehicle];
                agents[i].fixed = Some([r.accel_mps2, r.steer_rad]);
            } else if !in_zone[i] {
                agents[i].fixed = Some(self.cruise(&agents[i]));
            }
        }
    }

    /// Outside the decision zone a vehicle is no player and has nobody to negotiate with: it
    /// cruises (towards the speed limit within the jerk limit, keeping its lane) and the
    /// supervisor keeps its following distance. Solving it in the game would cost a best
    /// response per sweep for nothing.
    fn cruise(&self, a: &Agent) -> [f64; 2] {
        let config = &self.config;
        let accel = if a.state.speed_mps < config.limits.speed_max_mps - 0.05 {
            a.accel_box
                .1
                .min(config.safety.rss_accel_max_mps2)
                .max(a.accel_box.0)
        } else {
            0.0f64.clamp(a.accel_box.0, a.accel_box.1)
        };
        [accel, lane_keeping_steer(&self.intersection, a)]
    }

    /// A vehicle's own cost V^i and constraint violation if it alone changed its decision to
    /// `u`, everyone else keeping `decided` (one decision per vehicle, in vehicle-id order).
    /// Evaluated against the engine's state *before* the tick that produced `decided`: call it
    /// on a clone taken before [`Engine::step`]. For equilibrium checks and diagnostics.
    pub fn unilateral_cost(
        &self,
        snapshot: &Snapshot,
        decided: &[[f64; 2]],
        vehicle_id: &str,
        u: [f64; 2],
    ) -> Result<Option<UnilateralCost>, SnapshotError> {
        let prep = self.prepare(snapshot)?;
        let model = CostModel::new(&self.config, &self.intersection);
        let agents = &prep.agents;
        let Some(i) =
            (0..agents.len()).find(|&i| snapshot.vehicles[agents[i].vehicle].id == vehicle_id)
        else {
            return Ok(None);
        };
        let mut preds: Vec<Pred> = (0..agents.len())
            .map(|k| model.predict(&agents[k], decided[k]))
            .collect();
        preds[i] = model.predict(&agents[i], u);
        let v = super::best_response::current_violation(&model, agents, &preds, i, u);
        Ok(Some(UnilateralCost {
            cost: model.cost(agents, &preds, i),
            violation: v.sum(),
            accel_box: agents[i].accel_box,
            steer_box: agents[i].steer_box,
        }))
    }

    /// Runs one tick. A vehicle whose data the engine cannot use is isolated: it is told to
    /// brake (`Decision::isolated`, counted in `TickReport::isolated`) and left out of everyone
    /// else's decisions. Only a snapshot that breaks the rules about the whole (size, unique
    /// ids) is refused; then nothing changes.
    pub fn step(
        &mut self,
        snapshot: &Snapshot,
        budget: &mut dyn Budget,
    ) -> Result<TickOutput, SnapshotError> {
        let (usable, isolated) = self.split_unusable(snapshot)?;
        let mut out = self.step_usable(&usable, budget)?;
        if !isolated.is_empty() {
            out.report.isolated = isolated.len() as u32;
            let brake = -self.config.safety.brake_mps2;
            out.decisions
                .extend(isolated.into_iter().map(|i| Decision::isolated(i, brake)));
            out.decisions
                .sort_by(|a, b| a.vehicle_id.cmp(&b.vehicle_id));
        }
        Ok(out)
    }

    /// [`Engine::step`] on a snapshot whose every vehicle is usable: the stages in order (see
    /// the module's documentation).
    fn step_usable(
        &mut self,
        snapshot: &Snapshot,
        budget: &mut dyn Budget,
    ) -> Result<TickOutput, SnapshotError> {
        let t = Tick::new(
            &self.config,
            &self.intersection,
            snapshot,
            self.prepare(snapshot)?,
        );
        // A baseline policy proposes instead of the game; nobody plays (`Tick::new`).
        let policy = (!t.mode.is_game())
            .then(|| propose_by_policy(&t, &mut self.schedule, self.signal.as_ref()));
        let start_nc = warm_starts(&self.memory, &t, |m| m.u_noncooperative);
        let start_mode = warm_starts(&self.memory, &t, |m| m.u_mode);
        let mut solver = Solver::new(budget);
        let nc = propose(&t, &mut solver, policy.as_ref(), &start_nc);
        let v_s = t.costs(&nc.preds);
        let mut settled = coalition(&t, &mut solver, &nc, &v_s, &start_mode);
        let mut u = safe_commands(&t, &mut settled);
        let mut deadline = DeadlineChecks::new(&mut *solver.budget);
        let planned = plan_slots(
            &t,
            &mut self.schedule,
            &self.supervisor,
            &settled.p,
            &mut deadline,
        );
        let lookahead_cut_at = deadline.cut_at;
        let planned = planned.map(|(plan, cut)| {
            if cut {
                // The tick's work was cut at the wall-clock budget, as a game cut there is.
                settled.status = SolveStatus::BudgetExhausted;
            }
            plan
        });
        if let Some(plan) = &planned {
            hold_to_slots(&t, plan, &settled.fallback, &mut u);
        }
        let order = policy
            .as_ref()
            .or(planned.as_ref())
            .map(|pr| pr.order.as_slice());
        // Only the order planner's order may put a committed vehicle after others.
        let give_way = policy.is_none() && t.config.schedule.give_way_in_zone;
        let (supervision, safety) = supervise_stage(
            &t,
            &mut self.supervisor,
            &settled.p,
            order,
            give_way,
            &mut u,
        );
        // The decisions sent, with their predictions and constraint values.
        let sent = solution_at(&t.model, &t.agents, u);
        let decisions = decisions(&t, &sent, &settled, &v_s, supervision.as_deref());
        remember(&mut self.memory, &t, &sent.u, &settled, &nc);
        let mut report = tick_report(&t, settled, &solver, &sent.violations, safety);
        report.lookahead_cut_at = lookahead_cut_at;
        Ok(TickOutput { decisions, report })
    }
}

/// One tick's fixed facts, read by every stage: the agents with their frozen roles and the
/// models to evaluate them. A stage that changes the engine's state (schedule, supervisor,
/// memory) is given that part of it besides.
struct Tick<'a> {
    config: &'a Config,
    x: &'a Intersection,
    model: CostModel<'a>,
    mode: GameMode,
    snapshot: &'a Snapshot,
    agents: Vec<Agent>,
    is_player: Vec<bool>,
    players: Vec<usize>,
    stale: Vec<bool>,
    s_least: Vec<f64>,
    over_capacity: Vec<bool>,
    in_zone: Vec<bool>,
    /// Decisions fixed before the game: held vehicles (stale, over capacity) and those
    /// cruising outside the decision zone.
    held: Vec<bool>,
    gates: GateCounts,
}

impl<'a> Tick<'a> {
    /// The tick of `prepared`. In a baseline mode (`fcfs`, `signal`) nobody plays: the policy
    /// proposes instead of the game.
    fn new(
        config: &'a Config,
        x: &'a Intersection,
        snapshot: &'a Snapshot,
        prepared: Prepared,
    ) -> Self {
        let Prepared {
            agents,
            is_player,
            players,
            stale,
            s_least,
            over_capacity,
            in_zone,
            gates,
        } = prepared;
        let held = agents.iter().map(|a| a.fixed.is_some()).collect();
        let (is_player, players) = if !config.game.mode.is_game() {
            (vec![false; agents.len()], Vec::new())
        } else {
            (is_player, players)
        };
        Tick {
            config,
            x,
            model: CostModel::new(config, x),
            mode: config.game.mode,
            snapshot,
            agents,
            is_player,
            players,
            stale,
            s_least,
            over_capacity,
            in_zone,
            held,
            gates,
        }
    }

    fn n(&self) -> usize {
        self.agents.len()
    }

    /// The report agent `i` was made from.
    fn report_of(&self, i: usize) -> &'a VehicleReport {
        &self.snapshot.vehicles[self.agents[i].vehicle]
    }

    fn id_of(&self, i: usize) -> &'a str {
        self.report_of(i).id.as_str()
    }

    /// Every agent's id, in agent order.
    fn ids(&self) -> Vec<&'a str> {
        (0..self.n()).map(|i| self.id_of(i)).collect()
    }

    /// Every vehicle's own cost V^i at the predictions `preds`.
    fn costs(&self, preds: &[Pred]) -> Vec<f64> {
        (0..self.n())
            .map(|i| self.model.cost(&self.agents, preds, i))
            .collect()
    }

    /// Seconds on the engine's tick clock (tick × period).
    fn now_s(&self) -> f64 {
        self.snapshot.tick as f64 * self.config.tick.period_s()
    }
}

/// The baseline's proposal: `fcfs` slots or the `signal`'s go and stop commands.
fn propose_by_policy(
    t: &Tick,
    schedule: &mut ScheduleState,
    signal: Option<&SignalPlan>,
) -> Proposal {
    let ids = t.ids();
    let cx = Context::new(t.config, t.x, &t.agents, &ids, &t.held, &t.in_zone, None);
    match (t.mode, signal) {
        (GameMode::Signal, Some(plan)) => signal_commands(&cx, plan, t.now_s()),
        _ => fcfs(&cx, schedule),
    }
}

/// Warm starts from the engine's memory (`pick` chooses which game's); a vehicle it does not
/// remember starts from its previous acceleration in its box, keeping its lane.
fn warm_starts(
    memory: &BTreeMap<String, Memory>,
    t: &Tick,
    pick: impl Fn(&Memory) -> [f64; 2],
) -> Vec<[f64; 2]> {
    let default_u = |a: &Agent| {
        [
            a.accel_prev_mps2.clamp(a.accel_box.0, a.accel_box.1),
            lane_keeping_steer(t.x, a),
        ]
    };
    (0..t.n())
        .map(|i| {
            memory
                .get(t.id_of(i))
                .map_or_else(|| default_u(&t.agents[i]), &pick)
        })
        .collect()
}

/// Solves the tick's games on one budget and adds up their work for the report.
struct Solver<'b> {
    budget: &'b mut dyn Budget,
    stats: SolveStats,
    games: u32,
}

impl<'b> Solver<'b> {
    fn new(budget: &'b mut dyn Budget) -> Self {
        Solver {
            budget,
            stats: SolveStats::default(),
            games: 0,
        }
    }

    /// The game with participation `p` (one per agent; only the players' count) from `start`.
    fn solve(&mut self, t: &Tick, p: &[f64], start: &[[f64; 2]]) -> GameSolution {
        let sol = solve_game(
            &t.model,
            &t.agents,
            &objectives(&t.agents, &t.is_player, p),
            start,
            self.budget,
        );
        self.games += 1;
        self.stats.add(&sol.stats);
        sol
    }
}

/// What every mode starts from: a baseline's commands as a solution (in their boxes, keeping
/// the lane), or the noncooperative equilibrium (p ≡ 0), whose costs are every vehicle's
/// standalone cost V_i^S.
fn propose(
    t: &Tick,
    solver: &mut Solver,
    policy: Option<&Proposal>,
    start_nc: &[[f64; 2]],
) -> GameSolution {
    match policy {
        Some(proposal) => {
            let u: Vec<[f64; 2]> = (0..t.n())
                .map(|i| {
                    let a = &t.agents[i];
                    let accel = proposal.accel_mps2[i].clamp(a.accel_box.0, a.accel_box.1);
                    [accel, lane_keeping_steer(t.x, a)]
                })
                .collect();
            solution_at(&t.model, &t.agents, u)
        }
        None => solver.solve(t, &vec![0.0; t.n()], start_nc),
    }
}

/// What the allocation settled for each vehicle, and the solution the safety layer starts from.
struct Settled {
    /// Participation actually used (0 after a p_i = 0 or noncooperative fallback).
    p: Vec<f64>,
    fallback: Vec<Fallback>,
    reason: Vec<Option<String>>,
    /// H_i for the players: V_i^S unless an allocation passed verification.
    allocated: Vec<Option<f64>>,
    /// The verification of the first allocation.
    verification: Option<Verification>,
    /// The solution whose decisions go on to the safety layer.
    chosen: GameSolution,
    /// The mode's own game's solution (None when none was solved): the next tick's warm start,
    /// even when a fallback was sent.
    mode_warm: Option<Vec<[f64; 2]>>,
    /// Status and residual of the mode's game (of the proposal when the mode solved none).
    status: SolveStatus,
    residual: f64,
}

impl Settled {
    /// The players' allocated costs `h` (one per player, in `players` order).
    fn allocate(&mut self, players: &[usize], h: &[f64]) {
        for (k, &i) in players.iter().enumerate() {
            self.allocated[i] = Some(h[k]);
        }
    }
}

/// The mode's participation p(κ) for the players and their standalone costs as allocation,
/// without fallbacks, on the proposal `nc`; then, in the cooperative modes with players, the
/// coalition (`cooperate`).
fn coalition(
    t: &Tick,
    solver: &mut Solver,
    nc: &GameSolution,
    v_s: &[f64],
    start_mode: &[[f64; 2]],
) -> Settled {
    let n = t.n();
    let p: Vec<f64> = (0..n)
        .map(|i| {
            if t.is_player[i] {
                participation_in(t.mode, t.agents[i].kappa)
            } else {
                0.0
            }
        })
        .collect();
    let mut allocated: Vec<Option<f64>> = vec![None; n];
    for &i in &t.players {
        allocated[i] = Some(v_s[i]);
    }
    let mut settled = Settled {
        p,
        fallback: vec![Fallback::None; n],
        reason: vec![None; n],
        allocated,
        verification: None,
        chosen: nc.clone(),
        mode_warm: None,
        status: nc.status,
        residual: nc.residual,
    };
    if t.mode.is_game() && t.mode != GameMode::Noncooperative && !t.players.is_empty() {
        cooperate(t, solver, nc, v_s, start_mode, &mut settled);
    }
    settled
}

/// The mode's game and its allocation (Algorithm 1, steps 20–22). When vehicles fail the
/// verification they get p_i = 0 and the game is solved again (`retry_p_zero`); if that still
/// fails, everyone falls back to the noncooperative equilibrium `nc`.
fn cooperate(
    t: &Tick,
    solver: &mut Solver,
    nc: &GameSolution,
    v_s: &[f64],
    start_mode: &[[f64; 2]],
    s: &mut Settled,
) {
    let game = solver.solve(t, &s.p, start_mode);
    s.mode_warm = Some(game.u.clone());
    s.status = game.status;
    s.residual = game.residual;
    let first = assess(t, nc, v_s, &game, &s.p);
    s.verification = Some(first.verification);
    if first.failing.is_empty() {
        s.allocate(&t.players, &first.h);
        s.chosen = game;
        return;
    }
    match retry_p_zero(t, solver, nc, v_s, &game, &s.p, &first.failing) {
        Some(retry) => {
            s.allocate(&t.players, &retry.h);
            for &i in &first.failing {
                s.fallback[i] = Fallback::PZero;
                s.reason[i] = Some(first.why.to_string());
            }
            s.status = retry.solution.status;
            s.residual = retry.solution.residual;
            s.p = retry.p;
            s.chosen = retry.solution;
        }
        None => {
            for &i in &t.players {
                s.p[i] = 0.0;
                s.fallback[i] = Fallback::Noncooperative;
                s.reason[i] = Some(first.why.to_string());
            }
        }
    }
}

/// One solution's allocation: the fuzzy Shapley costs H (one per player), their verification,
/// and the players that fail it with why.
struct Assessment {
    h: Vec<f64>,
    verification: Verification,
    failing: Vec<usize>,
    why: &'static str,
}

/// Allocates the coalition's costs at `sol` (participation `p`) against the standalone costs
/// `v_s` and verifies the allocation.
fn assess(t: &Tick, nc: &GameSolution, v_s: &[f64], sol: &GameSolution, p: &[f64]) -> Assessment {
    let v_g = t.costs(&sol.preds);
    let pp: Vec<f64> = t.players.iter().map(|&i| p[i]).collect();
    let vg: Vec<f64> = t.players.iter().map(|&i| v_g[i]).collect();
    let vs: Vec<f64> = t.players.iter().map(|&i| v_s[i]).collect();
    let h = fuzzy_shapley(&pp, &vg, &vs);
    let verification = verify(&pp, &vg, &vs, &h, t.config.game.verification_tolerance);
    let (failing, why) = failing(t, nc, sol, &verification);
    Assessment {
        h,
        verification,
        failing,
        why,
    }
}

/// The vehicles that fail an allocation (Algorithm 1, step 21), with why. A vehicle fails when
/// its allocation breaks individual rationality or when the coalition's solution leaves it
/// less safe than the noncooperative one (a TTC violation both share is physics, not a failure
/// of the coalition). Everyone fails when the solve failed or the coalition as a whole is not
/// superadditive.
fn failing(
    t: &Tick,
    nc: &GameSolution,
    sol: &GameSolution,
    ver: &Verification,
) -> (Vec<usize>, &'static str) {
    if sol.status == SolveStatus::Failed {
        return (t.players.clone(), "the game's solve failed");
    }
    if !ver.superadditive || !ver.collective_ok {
        return (t.players.clone(), "the coalition is not superadditive");
    }
    let tol = t.config.game.feasibility_tolerance;
    let share = t.config.game.less_safe_relative_tolerance;
    let mut f: Vec<usize> = ver
        .individual_failures
        .iter()
        .map(|&k| t.players[k])
        .collect();
    let less_safe: Vec<usize> = t
        .players
        .iter()
        .copied()
        .filter(|&i| {
            let alone = nc.violations[i].safety();
            sol.violations[i].safety() > alone + tol + share * alone
        })
        .collect();
    let why = if f.is_empty() && !less_safe.is_empty() {
        "the coalition's solution is less safe for this vehicle"
    } else {
        "individual rationality failed"
    };
    f.extend(less_safe);
    f.sort_unstable();
    f.dedup();
    (f, why)
}

/// A re-solve with the failing vehicles at p_i = 0 that every player passes.
struct Retry {
    solution: GameSolution,
    h: Vec<f64>,
    p: Vec<f64>,
}

/// The `failing` vehicles get p_i = 0 and the game is solved again from where `game` ended;
/// the result counts only if every player then passes. Not tried when everyone failed.
fn retry_p_zero(
    t: &Tick,
    solver: &mut Solver,
    nc: &GameSolution,
    v_s: &[f64],
    game: &GameSolution,
    p: &[f64],
    failing: &[usize],
) -> Option<Retry> {
    if failing.len() >= t.players.len() {
        return None;
    }
    let mut p2 = p.to_vec();
    for &i in failing {
        p2[i] = 0.0;
    }
    let again = solver.solve(t, &p2, &game.u);
    let second = assess(t, nc, v_s, &again, &p2);
    second.failing.is_empty().then_some(Retry {
        solution: again,
        h: second.h,
        p: p2,
    })
}

/// Why vehicle `i` gets the safety layer's own command, if it does: held vehicles (stale,
/// over capacity) and every vehicle when even the chosen solve `failed`.
fn safe_command_reason(t: &Tick, i: usize, failed: bool) -> Option<&'static str> {
    if t.stale[i] {
        Some("stale report")
    } else if t.over_capacity[i] {
        Some("more players than game.max_players")
    } else if failed {
        Some("the solver failed")
    } else {
        None
    }
}

/// The commands before supervision: the chosen solution's, with the safety layer's own command
/// (`Fallback::SafeStop`) where there is no solution to use; its steer is the solution's unless
/// the vehicle was held, the solve failed or the steer is not finite, then lane keeping.
fn safe_commands(t: &Tick, s: &mut Settled) -> Vec<[f64; 2]> {
    let mut u = s.chosen.u.clone();
    let failed = s.chosen.status == SolveStatus::Failed;
    for (i, ui) in u.iter_mut().enumerate() {
        let Some(why) = safe_command_reason(t, i, failed) else {
            continue;
        };
        s.fallback[i] = Fallback::SafeStop;
        s.reason[i] = Some(why.to_string());
        let steer = if t.held[i] || failed || !ui[1].is_finite() {
            let a = &t.agents[i];
            // A stale report is not dead-reckoned: steer for where the vehicle has got to.
            let ahead_m = if t.stale[i] {
                a.state.speed_mps * t.report_of(i).report_age_ms / 1000.0
            } else {
                0.0
            };
            lane_keeping_steer_ahead(t.x, a, ahead_m)
        } else {
            ui[1]
        };
        *ui = [
            safe_accel(t.config, t.x, &t.agents, i, &s.chosen.violations[i]),
            steer,
        ];
    }
    u
}

/// The order planner (`engine::order`, `schedule.game_slots`, on by default): the game's modes
/// plan conflict-area slots in the order their objective prefers (each vehicle's claim when
/// noncooperative; the summed plan cost within the fuzzy rationality budget in the cooperative
/// modes), and whether a wall-clock deadline cut the cooperative modes' look-ahead. None when
/// off or in a baseline mode.
fn plan_slots(
    t: &Tick,
    schedule: &mut ScheduleState,
    supervisor: &SupervisorState,
    p: &[f64],
    budget: &mut dyn Budget,
) -> Option<(Proposal, bool)> {
    if !(t.mode.is_game() && t.config.schedule.game_slots) {
        return None;
    }
    let objective = if t.mode == GameMode::Noncooperative {
        OrderObjective::Claim
    } else {
        OrderObjective::Coalition
    };
    let ids = t.ids();
    let before = previous_ranks(&ids, &supervisor.order);
    let give_way = t
        .config
        .schedule
        .give_way_in_zone
        .then_some(before.as_slice());
    let cx = Context::new(
        t.config, t.x, &t.agents, &ids, &t.held, &t.in_zone, give_way,
    )
    .keep_firm_order(&before);
    Some(game_slots(cx, schedule, objective, p, budget))
}

/// A vehicle that must wait is held to its slot's profile (in its box; never faster than the
/// game's command), and one that a later vehicle's slot is timed on, or that a committed
/// vehicle must yield to, keeps its plan's pace (`Proposal::floor_mps2`, docs/MODEL.md §8.8
/// item 7): inside the zone it clears at the comfortable rate, at its slot's
/// time it goes on its fastest profile. Elsewhere the game's command stands. The safety
/// layer's own commands are left alone; the supervisor then keeps the slots' order.
fn hold_to_slots(t: &Tick, plan: &Proposal, fallback: &[Fallback], u: &mut [[f64; 2]]) {
    for i in 0..t.n() {
        if fallback[i] == Fallback::SafeStop {
            continue;
        }
        let (lo, hi) = t.agents[i].accel_box;
        if plan.planned_arrival_s[i].is_some() {
            u[i][0] = u[i][0].min(plan.accel_mps2[i].clamp(lo, hi));
        }
        if let Some(floor) = plan.floor_mps2[i] {
            u[i][0] = u[i][0].max(floor.clamp(lo, hi));
        }
    }
}

/// The safety supervisor disposes of what the game (or the baseline) proposed: it sets every
/// acceleration in `u`, keeping `order` when a policy or the slots gave one. With
/// `safety.enabled = false` nothing is supervised and the report is empty.
fn supervise_stage(
    t: &Tick,
    state: &mut SupervisorState,
    p: &[f64],
    order: Option<&[usize]>,
    give_way_in_zone: bool,
    u: &mut [[f64; 2]],
) -> (Option<Vec<Supervision>>, SupervisorReport) {
    if !t.config.safety.enabled {
        return (None, SupervisorReport::default());
    }
    let n = t.n();
    let ids = t.ids();
    let ages: Vec<f64> = (0..n)
        .map(|i| t.report_of(i).report_age_ms / 1000.0)
        .collect();
    let reported: Vec<f64> = (0..n).map(|i| t.report_of(i).accel_mps2).collect();
    let accel: Vec<f64> = u.iter().map(|v| v[0]).collect();
    let ghost: Vec<bool> = (0..n).map(|i| t.report_of(i).ghost).collect();
    let input = SupervisorInput {
        agents: &t.agents,
        ids: &ids,
        stale: &t.stale,
        s_least_m: &t.s_least,
        ghost: &ghost,
        report_age_s: &ages,
        reported_accel_mps2: &reported,
        now_s: t.now_s(),
        participation: p,
        order,
        give_way_in_zone,
    };
    let (sup, report) = supervise(t.config, t.x, &input, &accel, state);
    for i in 0..n {
        u[i][0] = sup[i].accel_mps2;
    }
    (Some(sup), report)
}

/// One decision per vehicle, in vehicle-id order: the command `sent`, its cost there, its
/// participation, fallback and why, its allocated and standalone costs (players), roles, and
/// what the supervisor made of it.
fn decisions(
    t: &Tick,
    sent: &GameSolution,
    s: &Settled,
    v_s: &[f64],
    supervision: Option<&[Supervision]>,
) -> Vec<Decision> {
    let cost = t.costs(&sent.preds);
    (0..t.n())
        .map(|i| {
            let a = &t.agents[i];
            Decision {
                vehicle_id: t.id_of(i).to_string(),
                accel_mps2: sent.u[i][0],
                steer_rad: sent.u[i][1],
                class: a.class,
                player: t.is_player[i],
                participation: s.p[i],
                fallback: s.fallback[i],
                reason: s.reason[i].clone(),
                cost: cost[i],
                allocated_cost: s.allocated[i],
                standalone_cost: t.is_player[i].then_some(v_s[i]),
                leader: a.leader.map(|l| t.id_of(l.agent).to_string()),
                conflict: a.conflict.map(|c| ConflictRef {
                    vehicle_id: t.id_of(c.agent).to_string(),
                    point: t.x.conflict_points[c.point].point,
                }),
                route_s_m: a.s_m,
                lateral_error_m: a.lateral_m,
                stale: t.stale[i],
                priority: supervision.map(|sv| sv[i].priority),
                committed: supervision.is_some_and(|sv| sv[i].committed),
                obstacle: supervision.is_some_and(|sv| sv[i].obstacle),
                overrides: supervision.map_or_else(Vec::new, |sv| sv[i].reasons.clone()),
                isolated: false,
            }
        })
        .collect()
}

/// Persistent state: the commands sent `u` and the warm starts (the mode's own solution, even
/// when a fallback was sent, so the next tick starts where this one's game ended; the
/// noncooperative one where the mode solved no game of its own). Vehicles gone from the
/// snapshot are forgotten.
fn remember(
    memory: &mut BTreeMap<String, Memory>,
    t: &Tick,
    u: &[[f64; 2]],
    s: &Settled,
    nc: &GameSolution,
) {
    let present: BTreeSet<&str> = t.ids().into_iter().collect();
    memory.retain(|id, _| present.contains(id.as_str()));
    let mode_u = s.mode_warm.as_deref().unwrap_or(&nc.u);
    for i in 0..t.n() {
        memory.insert(
            t.id_of(i).to_string(),
            Memory {
                accel_mps2: u[i][0],
                u_mode: mode_u[i],
                u_noncooperative: nc.u[i],
            },
        );
    }
}

/// How many decisions came from each fallback.
fn count_fallbacks(fallback: &[Fallback]) -> FallbackCounts {
    let mut counts = FallbackCounts::default();
    for f in fallback {
        match f {
            Fallback::None => {}
            Fallback::PZero => counts.p_zero += 1,
            Fallback::Noncooperative => counts.noncooperative += 1,
            Fallback::SafeStop => counts.safe_stop += 1,
        }
    }
    counts
}

/// The tick's report: the mode's game, the solver's work, the largest violations at the
/// decisions sent (`violations`; safety among the players), fallbacks, the supervisor's
/// `safety` report, gates and the first verification.
fn tick_report(
    t: &Tick,
    s: Settled,
    solver: &Solver,
    violations: &[Violation],
    safety: SupervisorReport,
) -> TickReport {
    TickReport {
        tick: t.snapshot.tick,
        mode: t.mode,
        vehicles: t.n() as u32,
        players: t.players.len() as u32,
        status: s.status,
        residual: s.residual,
        stats: solver.stats,
        games: solver.games,
        max_safety_violation: t
            .players
            .iter()
            .map(|&i| violations[i].safety())
            .fold(0.0, f64::max),
        max_tracking_violation: violations
            .iter()
            .map(Violation::tracking)
            .fold(0.0, f64::max),
        fallbacks: count_fallbacks(&s.fallback),
        isolated: 0,
        safety,
        gates: t.gates,
        verification: s.verification,
        lookahead_cut_at: None,
    }
}

/// A fixed set of decisions as a solution (what a baseline proposes), with its predictions and
/// constraint values, so the rest of the tick treats it as the game's.
fn solution_at(model: &CostModel, agents: &[Agent], u: Vec<[f64; 2]>) -> GameSolution {
    let preds: Vec<Pred> = (0..agents.len())
        .map(|i| model.predict(&agents[i], u[i]))
        .collect();
    let violations = (0..agents.len())
        .map(|i| super::best_response::current_violation(model, agents, &preds, i, u[i]))
        .collect();
    GameSolution {
        u,
        preds,
        violations,
        status: SolveStatus::Converged,
        residual: 0.0,
        stats: SolveStats::default(),
    }
}
