//! [`Engine::step`]: one decision round (docs/MODEL.md §7, steps 2–4) as a pure function of the
//! snapshot, the engine's persistent state (warm starts and previous commands) and the
//! configuration.

use super::aggressiveness::participation_in;
use super::allocation::{fuzzy_shapley, verify};
use super::best_response::Violation;
use super::cost::{Agent, CostModel, Pred};
use super::decision::{
    ConflictRef, Decision, Fallback, FallbackCounts, Isolated, TickOutput, TickReport,
};
use super::game::{objectives, solve_game, Budget, GameSolution, SolveStats, SolveStatus};
use super::geometry::Intersection;
use super::roles::{assign_roles, is_player_class, make_agent};
use super::safe_command::{lane_keeping_steer, safe_accel};
use super::schedule::{fcfs, game_slots, Context, OrderObjective, Proposal, ScheduleState};
use super::signal::{signal_commands, SignalPlan};
use super::snapshot::{Snapshot, SnapshotError, VehicleReport};
use super::supervisor::{
    distance_during, supervise, SupervisorInput, SupervisorReport, SupervisorState,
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
    gates: super::roles::GateCounts,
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
    /// The `fcfs` baseline's request order.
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

    pub fn config(&self) -> &Config {
        &self.config
    }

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
            let params = VehicleParams {
                front_axle_m: config.vehicle.front_axle_m,
                rear_axle_m: config.vehicle.rear_axle_m,
                length_m: r.length_m.unwrap_or(config.vehicle.length_m),
                width_m: r.width_m.unwrap_or(config.vehicle.width_m),
            };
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
            let a_prev = self
                .memory
                .get(&r.id)
                .map_or(r.accel_mps2, |m| m.accel_mps2);
            let agent = make_agent(
                config,
                x,
                vi,
                routes[vi],
                params,
                state,
                r.steer_rad,
                r.kappa,
                a_prev,
            );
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
        let n = agents.len();

        // Players: RVs and PVs in the decision zone with fresh reports, nearest the conflict
        // zone first when there are more than the game may hold.
        let mut candidates: Vec<usize> = (0..n)
            .filter(|&i| in_zone[i] && !stale[i] && is_player_class(agents[i].class))
            .collect();
        let to_cz = |a: &Agent| (x.routes[a.route].cz_entry_s_m - a.s_m).max(0.0);
        candidates.sort_by(|&a, &b| {
            to_cz(&agents[a])
                .total_cmp(&to_cz(&agents[b]))
                .then(a.cmp(&b))
        });
        let max_players = config.game.max_players as usize;
        let over: Vec<usize> = candidates.split_off(candidates.len().min(max_players));
        let mut is_player = vec![false; n];
        for &i in &candidates {
            is_player[i] = true;
        }
        let mut over_capacity = vec![false; n];
        for &i in &over {
            over_capacity[i] = true;
        }
        for i in 0..n {
            if stale[i] || over_capacity[i] {
                // Held vehicles are predicted doing what they report; they get safe commands.
                let r = &snapshot.vehicles[agents[i].vehicle];
                agents[i].fixed = Some([r.accel_mps2, r.steer_rad]);
            } else if !in_zone[i] {
                // Outside the decision zone a vehicle is no player and has nobody to negotiate
                // with: it cruises (towards the speed limit within the jerk limit, keeping its
                // lane) and the supervisor keeps its following distance. Solving it in the game
                // would cost a best response per sweep for nothing.
                let a = &agents[i];
                let accel = if a.state.speed_mps < config.limits.speed_max_mps - 0.05 {
                    a.accel_box
                        .1
                        .min(config.safety.rss_accel_max_mps2)
                        .max(a.accel_box.0)
                } else {
                    0.0f64.clamp(a.accel_box.0, a.accel_box.1)
                };
                agents[i].fixed = Some([accel, lane_keeping_steer(x, a)]);
            }
        }
        let gates = assign_roles(config, x, &mut agents, &is_player);
        let players = (0..n).filter(|&i| is_player[i]).collect();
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

    /// [`Engine::step`] on a snapshot whose every vehicle is usable.
    fn step_usable(
        &mut self,
        snapshot: &Snapshot,
        budget: &mut dyn Budget,
    ) -> Result<TickOutput, SnapshotError> {
        let Prepared {
            agents,
            is_player,
            players,
            stale,
            s_least,
            over_capacity,
            in_zone,
            gates,
        } = self.prepare(snapshot)?;
        let held: Vec<bool> = (0..agents.len())
            .map(|i| agents[i].fixed.is_some())
            .collect();
        // A baseline policy proposes instead of the game; nobody plays.
        let policy = (!self.config.game.mode.is_game())
            .then(|| self.propose_by_policy(snapshot, &agents, &held, &in_zone));
        let (is_player, players) = if policy.is_some() {
            (vec![false; agents.len()], Vec::new())
        } else {
            (is_player, players)
        };
        let config = &self.config;
        let x = &self.intersection;
        let model = CostModel::new(config, x);
        let mode = config.game.mode;
        let n = agents.len();

        // Warm starts.
        let default_u = |a: &Agent| {
            [
                a.accel_prev_mps2.clamp(a.accel_box.0, a.accel_box.1),
                lane_keeping_steer(x, a),
            ]
        };
        let id_of = |i: usize| snapshot.vehicles[agents[i].vehicle].id.as_str();
        let start_nc: Vec<[f64; 2]> = (0..n)
            .map(|i| {
                self.memory
                    .get(id_of(i))
                    .map_or_else(|| default_u(&agents[i]), |m| m.u_noncooperative)
            })
            .collect();
        let start_mode: Vec<[f64; 2]> = (0..n)
            .map(|i| {
                self.memory
                    .get(id_of(i))
                    .map_or_else(|| default_u(&agents[i]), |m| m.u_mode)
            })
            .collect();

        let mut stats = SolveStats::default();
        let mut games = 0u32;
        let mut solve = |p: &[f64], start: &[[f64; 2]]| {
            let sol = solve_game(
                &model,
                &agents,
                &objectives(&agents, &is_player, p),
                start,
                budget,
            );
            games += 1;
            stats.add(&sol.stats);
            sol
        };
        let nc = match &policy {
            Some(proposal) => {
                let u: Vec<[f64; 2]> = (0..n)
                    .map(|i| {
                        let a = &agents[i];
                        let accel = proposal.accel_mps2[i].clamp(a.accel_box.0, a.accel_box.1);
                        [accel, lane_keeping_steer(x, a)]
                    })
                    .collect();
                solution_at(&model, &agents, u)
            }
            None => solve(&vec![0.0; n], &start_nc),
        };
        let tol = config.game.feasibility_tolerance;
        let costs =
            |s: &[Pred]| -> Vec<f64> { (0..n).map(|i| model.cost(&agents, s, i)).collect() };
        let v_s = costs(&nc.preds);

        let mut p: Vec<f64> = (0..n)
            .map(|i| {
                if is_player[i] {
                    participation_in(mode, agents[i].kappa)
                } else {
                    0.0
                }
            })
            .collect();
        let mut fallback = vec![Fallback::None; n];
        let mut reason: Vec<Option<String>> = vec![None; n];
        let mut verification = None;
        let mut allocated: Vec<Option<f64>> = vec![None; n];
        for &i in &players {
            allocated[i] = Some(v_s[i]);
        }
        let mut chosen = nc.clone();
        let mut mode_warm: Option<Vec<[f64; 2]>> = None;
        let mut status = nc.status;
        let mut residual = nc.residual;
        if mode.is_game() && mode != GameMode::Noncooperative && !players.is_empty() {
            // Allocation, verification and the vehicles that fail them (Algorithm 1, step 21).
            // A vehicle fails when its allocation breaks individual rationality or when the
            // coalition's solution leaves it less safe than the noncooperative one (a TTC
            // violation both share is physics, not a failure of the coalition). Everyone fails
            // when the solve failed or the coalition as a whole is not superadditive.
            let assess = |sol: &GameSolution, p: &[f64]| {
                let v_g = costs(&sol.preds);
                let pp: Vec<f64> = players.iter().map(|&i| p[i]).collect();
                let vg: Vec<f64> = players.iter().map(|&i| v_g[i]).collect();
                let vs: Vec<f64> = players.iter().map(|&i| v_s[i]).collect();
                let h = fuzzy_shapley(&pp, &vg, &vs);
                let ver = verify(&pp, &vg, &vs, &h, config.game.verification_tolerance);
                let (failing, why): (Vec<usize>, &str) = if sol.status == SolveStatus::Failed {
                    (players.clone(), "the game's solve failed")
                } else if !ver.superadditive || !ver.collective_ok {
                    (players.clone(), "the coalition is not superadditive")
                } else {
                    let mut f: Vec<usize> = ver
                        .individual_failures
                        .iter()
                        .map(|&k| players[k])
                        .collect();
                    let less_safe: Vec<usize> = players
                        .iter()
                        .copied()
                        .filter(|&i| sol.violations[i].safety() > nc.violations[i].safety() + tol)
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
                };
                (h, ver, failing, why)
            };
            let game = solve(&p, &start_mode);
            mode_warm = Some(game.u.clone());
            status = game.status;
            residual = game.residual;
            let (h, ver, failing, why) = assess(&game, &p);
            verification = Some(ver);
            if failing.is_empty() {
                for (k, &i) in players.iter().enumerate() {
                    allocated[i] = Some(h[k]);
                }
                chosen = game;
            } else {
                // The failing vehicles get p_i = 0 and the game is solved again; if that
                // still fails, everyone falls back to the noncooperative equilibrium.
                let mut retried = None;
                if failing.len() < players.len() {
                    let mut p2 = p.clone();
                    for &i in &failing {
                        p2[i] = 0.0;
                    }
                    let again = solve(&p2, &game.u);
                    let (h2, _, failing2, _) = assess(&again, &p2);
                    if failing2.is_empty() {
                        retried = Some((again, h2, p2));
                    }
                }
                match retried {
                    Some((again, h2, p2)) => {
                        for (k, &i) in players.iter().enumerate() {
                            allocated[i] = Some(h2[k]);
                        }
                        for &i in &failing {
                            fallback[i] = Fallback::PZero;
                            reason[i] = Some(why.to_string());
                        }
                        status = again.status;
                        residual = again.residual;
                        p = p2;
                        chosen = again;
                    }
                    None => {
                        for &i in &players {
                            p[i] = 0.0;
                            fallback[i] = Fallback::Noncooperative;
                            reason[i] = Some(why.to_string());
                        }
                    }
                }
            }
        }

        // The safety layer's own command where there is no solution to use: held vehicles
        // (stale, over capacity) and every vehicle when even the noncooperative solve failed.
        let mut u = chosen.u.clone();
        let mut counts = FallbackCounts::default();
        let failed = chosen.status == SolveStatus::Failed;
        for i in 0..n {
            let why = if stale[i] {
                Some("stale report")
            } else if over_capacity[i] {
                Some("more players than game.max_players")
            } else if failed {
                Some("the solver failed")
            } else {
                None
            };
            if let Some(why) = why {
                fallback[i] = Fallback::SafeStop;
                reason[i] = Some(why.to_string());
                let steer = if held[i] || failed || !u[i][1].is_finite() {
                    lane_keeping_steer(x, &agents[i])
                } else {
                    u[i][1]
                };
                u[i] = [
                    safe_accel(config, x, &agents, i, &chosen.violations[i]),
                    steer,
                ];
            }
            match fallback[i] {
                Fallback::None => {}
                Fallback::PZero => counts.p_zero += 1,
                Fallback::Noncooperative => counts.noncooperative += 1,
                Fallback::SafeStop => counts.safe_stop += 1,
            }
        }

        // Experiment (`schedule.game_slots`): the game's modes plan conflict-area slots in an
        // order their objective prefers; a vehicle that must wait is held to its slot's profile
        // and the supervisor keeps that order.
        let planned = (mode.is_game() && config.schedule.game_slots).then(|| {
            let objective = if mode == GameMode::Noncooperative {
                OrderObjective::Claim
            } else {
                OrderObjective::Weighted
            };
            let ids: Vec<&str> = (0..n).map(id_of).collect();
            let cx = Context {
                config,
                x,
                agents: &agents,
                ids: &ids,
                held: &held,
                in_zone: &in_zone,
            };
            game_slots(&cx, &mut self.schedule, objective, &p)
        });
        if let Some(plan) = &planned {
            for i in 0..n {
                if plan.planned_arrival_s[i].is_some() && fallback[i] != Fallback::SafeStop {
                    let a = &agents[i];
                    let slot = plan.accel_mps2[i].clamp(a.accel_box.0, a.accel_box.1);
                    u[i][0] = u[i][0].min(slot);
                }
            }
        }
        let policy_order = policy
            .as_ref()
            .or(planned.as_ref())
            .map(|pr| pr.order.as_slice());

        // The safety supervisor disposes of what the game proposed.
        let mut supervision = None;
        let mut safety = SupervisorReport::default();
        if config.safety.enabled {
            let ids: Vec<&str> = (0..n).map(id_of).collect();
            let ages: Vec<f64> = (0..n)
                .map(|i| snapshot.vehicles[agents[i].vehicle].report_age_ms / 1000.0)
                .collect();
            let reported: Vec<f64> = (0..n)
                .map(|i| snapshot.vehicles[agents[i].vehicle].accel_mps2)
                .collect();
            let accel: Vec<f64> = u.iter().map(|v| v[0]).collect();
            let ghost: Vec<bool> = (0..n)
                .map(|i| snapshot.vehicles[agents[i].vehicle].ghost)
                .collect();
            let input = SupervisorInput {
                agents: &agents,
                ids: &ids,
                stale: &stale,
                s_least_m: &s_least,
                ghost: &ghost,
                report_age_s: &ages,
                reported_accel_mps2: &reported,
                now_s: snapshot.tick as f64 * config.tick.period_s(),
                participation: &p,
                order: policy_order,
            };
            let (sup, rep) = supervise(config, x, &input, &accel, &mut self.supervisor);
            for i in 0..n {
                u[i][0] = sup[i].accel_mps2;
            }
            safety = rep;
            supervision = Some(sup);
        }

        // The decisions and their costs at the decisions actually sent.
        let preds: Vec<Pred> = (0..n).map(|i| model.predict(&agents[i], u[i])).collect();
        let final_cost = costs(&preds);
        let violations: Vec<Violation> = (0..n)
            .map(|i| super::best_response::current_violation(&model, &agents, &preds, i, u[i]))
            .collect();
        let decisions: Vec<Decision> = (0..n)
            .map(|i| {
                let a = &agents[i];
                Decision {
                    vehicle_id: id_of(i).to_string(),
                    accel_mps2: u[i][0],
                    steer_rad: u[i][1],
                    class: a.class,
                    player: is_player[i],
                    participation: p[i],
                    fallback: fallback[i],
                    reason: reason[i].clone(),
                    cost: final_cost[i],
                    allocated_cost: allocated[i],
                    standalone_cost: is_player[i].then_some(v_s[i]),
                    leader: a.leader.map(|l| id_of(l.agent).to_string()),
                    conflict: a.conflict.map(|c| ConflictRef {
                        vehicle_id: id_of(c.agent).to_string(),
                        point: x.conflict_points[c.point].point,
                    }),
                    route_s_m: a.s_m,
                    lateral_error_m: a.lateral_m,
                    stale: stale[i],
                    priority: supervision.as_ref().map(|s| s[i].priority),
                    committed: supervision.as_ref().is_some_and(|s| s[i].committed),
                    overrides: supervision
                        .as_ref()
                        .map_or_else(Vec::new, |s| s[i].reasons.clone()),
                    isolated: false,
                }
            })
            .collect();

        // Persistent state: previous commands and warm starts (the mode's own solution, even
        // when a fallback was sent, so the next tick starts where this one's game ended).
        let present: BTreeSet<&str> = (0..n).map(id_of).collect();
        self.memory.retain(|id, _| present.contains(id.as_str()));
        let mode_u = mode_warm.unwrap_or_else(|| nc.u.clone());
        for i in 0..n {
            self.memory.insert(
                id_of(i).to_string(),
                Memory {
                    accel_mps2: u[i][0],
                    u_mode: mode_u[i],
                    u_noncooperative: nc.u[i],
                },
            );
        }

        let report = TickReport {
            tick: snapshot.tick,
            mode,
            vehicles: n as u32,
            players: players.len() as u32,
            status,
            residual,
            stats,
            games,
            max_safety_violation: players
                .iter()
                .map(|&i| violations[i].safety())
                .fold(0.0, f64::max),
            max_tracking_violation: violations
                .iter()
                .map(Violation::tracking)
                .fold(0.0, f64::max),
            fallbacks: counts,
            isolated: 0,
            safety,
            gates,
            verification,
        };
        Ok(TickOutput { decisions, report })
    }

    /// The baseline's proposal: `fcfs` slots or the `signal`'s go and stop commands.
    fn propose_by_policy(
        &mut self,
        snapshot: &Snapshot,
        agents: &[Agent],
        held: &[bool],
        in_zone: &[bool],
    ) -> Proposal {
        let ids: Vec<&str> = agents
            .iter()
            .map(|a| snapshot.vehicles[a.vehicle].id.as_str())
            .collect();
        let cx = Context {
            config: &self.config,
            x: &self.intersection,
            agents,
            ids: &ids,
            held,
            in_zone,
        };
        match (self.config.game.mode, self.signal.as_ref()) {
            (GameMode::Signal, Some(plan)) => {
                let now_s = snapshot.tick as f64 * self.config.tick.period_s();
                signal_commands(&cx, plan, now_s)
            }
            _ => fcfs(&cx, &mut self.schedule),
        }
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
