//! `rsu bench`: decision-engine timing on dense synthetic traffic and on the paper's cases.
//!
//! Traffic is closed-loop: every tick the vehicles move under the decisions they got, so the
//! engine sees the warm starts and changing roles of real operation. In the dense traffic a
//! vehicle that has left the conflict zone is put back at the end of its lane's queue, which
//! keeps the number of players near the requested count. The clock is read here, around
//! `Engine::step`, never inside the engine.

use crate::config::{Config, ConfigError, GameMode};
use crate::engine::vehicle_model::VehicleParams;
use crate::engine::{Engine, FallbackCounts, Intersection, Snapshot, Unlimited};
use crate::scenarios::PaperCase;
use crate::stats::TimeSummary;
use crate::traffic::{SimVehicle, SplitMix64};
use serde::Serialize;
use std::time::Instant;

/// The result for one configuration.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BenchResult {
    /// Vehicles in the traffic (or the scenario's name for a paper case).
    pub vehicles: usize,
    pub scenario: String,
    pub mode: GameMode,
    pub ticks: usize,
    pub gate: bool,
    pub solve_ms: TimeSummary,
    /// Gauss–Seidel sweeps per tick, over all games of the tick.
    pub iterations_mean: f64,
    pub best_responses_mean: f64,
    pub qp_solves_mean: f64,
    /// The dense QP method's active-set iterations per subproblem it solved itself (the ones
    /// handed on to Clarabel count in neither).
    pub qp_iterations_per_solve: f64,
    /// Subproblems the dense method could not settle, which Clarabel then solved, over all ticks.
    pub qp_reference_solves: u64,
    pub players_mean: f64,
    /// Decisions that were not the mode's own solution, over all ticks.
    pub fallbacks: u64,
    /// The same decisions by the fallback step that produced them (MODEL.md §6.5).
    pub fallbacks_by_kind: FallbackTotals,
}

/// Decisions per fallback step over a whole run (`FallbackCounts` summed over ticks).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct FallbackTotals {
    pub p_zero: u64,
    pub noncooperative: u64,
    pub safe_stop: u64,
}

impl FallbackTotals {
    fn add(&mut self, c: &FallbackCounts) {
        self.p_zero += u64::from(c.p_zero);
        self.noncooperative += u64::from(c.noncooperative);
        self.safe_stop += u64::from(c.safe_stop);
    }

    fn merge(&mut self, other: &FallbackTotals) {
        self.p_zero += other.p_zero;
        self.noncooperative += other.noncooperative;
        self.safe_stop += other.safe_stop;
    }

    /// Every decision that was not the mode's own solution.
    pub fn total(&self) -> u64 {
        self.p_zero + self.noncooperative + self.safe_stop
    }
}

/// Per-tick observations, folded into a [`BenchResult`].
#[derive(Default)]
struct Samples {
    ms: Vec<f64>,
    sweeps: u64,
    best_responses: u64,
    qp_solves: u64,
    qp_iterations: u64,
    qp_reference_solves: u64,
    players: u64,
    fallbacks: FallbackTotals,
}

impl Samples {
    /// Adds another run's observations to these.
    fn merge(&mut self, s: Samples) {
        self.ms.extend(s.ms);
        self.sweeps += s.sweeps;
        self.best_responses += s.best_responses;
        self.qp_solves += s.qp_solves;
        self.qp_iterations += s.qp_iterations;
        self.qp_reference_solves += s.qp_reference_solves;
        self.players += s.players;
        self.fallbacks.merge(&s.fallbacks);
    }

    fn finish(self, vehicles: usize, scenario: String, mode: GameMode, gate: bool) -> BenchResult {
        let t = self.ms.len().max(1) as f64;
        BenchResult {
            vehicles,
            scenario,
            mode,
            ticks: self.ms.len(),
            gate,
            solve_ms: TimeSummary::of(&self.ms),
            iterations_mean: self.sweeps as f64 / t,
            best_responses_mean: self.best_responses as f64 / t,
            qp_solves_mean: self.qp_solves as f64 / t,
            qp_iterations_per_solve: self.qp_iterations as f64
                / (self.qp_solves - self.qp_reference_solves).max(1) as f64,
            qp_reference_solves: self.qp_reference_solves,
            players_mean: self.players as f64 / t,
            fallbacks: self.fallbacks.total(),
            fallbacks_by_kind: self.fallbacks,
        }
    }
}

/// Times `ticks` closed-loop ticks over `vehicles`, calling `respawn` after each move.
fn run_loop(
    config: &Config,
    mut vehicles: Vec<SimVehicle>,
    ticks: usize,
    mut respawn: impl FnMut(&Engine, &mut [SimVehicle]),
    stop_when_no_players: bool,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<Samples, ConfigError> {
    let mut engine = Engine::new(config.clone())?;
    let dt = config.tick.period_s();
    let v_max = config.limits.speed_max_mps;
    let mut samples = Samples::default();
    for tick in 0..ticks {
        let x = engine.intersection();
        let snapshot = Snapshot {
            tick: tick as u64,
            vehicles: vehicles.iter().map(|v| v.report(x, 0.0)).collect(),
        };
        let start = Instant::now();
        let out = engine
            .step(&snapshot, &mut Unlimited)
            .expect("synthetic snapshots are valid");
        samples.ms.push(start.elapsed().as_secs_f64() * 1e3);
        let r = &out.report;
        samples.sweeps += u64::from(r.stats.sweeps);
        samples.best_responses += u64::from(r.stats.best_responses);
        samples.qp_solves += u64::from(r.stats.qp_solves);
        samples.qp_iterations += u64::from(r.stats.qp_iterations);
        samples.qp_reference_solves += u64::from(r.stats.qp_reference_solves);
        samples.players += u64::from(r.players);
        samples.fallbacks.add(&r.fallbacks);
        for (v, d) in vehicles.iter_mut().zip(&out.decisions) {
            debug_assert_eq!(v.id, d.vehicle_id);
            v.apply(d);
            v.advance(dt, v_max);
        }
        respawn(&engine, &mut vehicles);
        progress(tick + 1, ticks);
        if stop_when_no_players && r.players == 0 {
            break;
        }
    }
    Ok(samples)
}

/// Dense synthetic traffic: `n` vehicles queued on the eight incoming lanes, every route used.
pub fn run_dense(
    config: &Config,
    n: usize,
    ticks: usize,
    seed: u64,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<BenchResult, ConfigError> {
    let engine = Engine::new(config.clone())?;
    let x = engine.intersection().clone();
    let p = VehicleParams::from_config(&config.vehicle);
    let queues = Queues::of(&x, n, p);
    let vehicles = queues.start(&x, n, &mut SplitMix64::new(seed));
    let respawn =
        |engine: &Engine, vs: &mut [SimVehicle]| queues.respawn(engine.intersection(), vs);
    let samples = run_loop(config, vehicles, ticks, respawn, false, progress)?;
    Ok(samples.finish(
        n,
        "dense".into(),
        config.game.mode,
        config.risk.gate_enabled,
    ))
}

/// The dense benchmark's queues: the incoming lanes, the routes that start on each, and how
/// far apart a lane's vehicles start.
struct Queues {
    lanes: Vec<Vec<usize>>,
    lane_of_route: Vec<usize>,
    per_lane: usize,
    params: VehicleParams,
}

impl Queues {
    fn of(x: &Intersection, n: usize, params: VehicleParams) -> Self {
        let mut lanes: Vec<Vec<usize>> = Vec::new();
        let mut lane_of_route = vec![0usize; x.routes.len()];
        for (ri, r) in x.routes.iter().enumerate() {
            let key = (r.entry_arm, r.lane);
            let idx = match x
                .routes
                .iter()
                .take(ri)
                .position(|o| (o.entry_arm, o.lane) == key)
            {
                Some(first) => lane_of_route[first],
                None => {
                    lanes.push(Vec::new());
                    lanes.len() - 1
                }
            };
            lanes[idx].push(ri);
            lane_of_route[ri] = idx;
        }
        let per_lane = n.div_ceil(lanes.len()).max(1);
        Self {
            lanes,
            lane_of_route,
            per_lane,
            params,
        }
    }

    /// The gap between queued vehicles on a route whose zone entry is at `entry` (m): room for
    /// the queue, at least a body and a metre, at most 12 m unless the bodies are longer.
    fn spacing(&self, entry: f64) -> f64 {
        let least = self.params.length_m + 1.0;
        ((entry - 2.0) / self.per_lane as f64).clamp(least, 12.0f64.max(least))
    }

    /// `n` vehicles queued round-robin over the lanes, each not much faster than the one ahead
    /// of it (speeds a queue can hold).
    fn start(&self, x: &Intersection, n: usize, rng: &mut SplitMix64) -> Vec<SimVehicle> {
        let mut vehicles = Vec::with_capacity(n);
        let mut lane_speed = vec![f64::INFINITY; self.lanes.len()];
        for k in 0..n {
            let lane = k % self.lanes.len();
            let j = k / self.lanes.len();
            let route = self.lanes[lane][j % self.lanes[lane].len()];
            let entry = x.routes[route].cz_entry_s_m;
            let s = (entry - 2.0 - j as f64 * self.spacing(entry)).max(0.5);
            let speed = rng.uniform(3.0, 7.0).min(lane_speed[lane] + 0.3);
            lane_speed[lane] = speed;
            vehicles.push(SimVehicle::on_route(
                format!("B{k:03}"),
                x,
                route,
                s,
                speed,
                rng.uniform(-1.0, 1.0),
                self.params,
            ));
        }
        vehicles
    }

    /// Every vehicle past the zone's exit goes back to the end of its lane's queue.
    fn respawn(&self, x: &Intersection, vs: &mut [SimVehicle]) {
        for k in 0..vs.len() {
            let route = vs[k].route;
            let s = vs[k].route_s_m(x);
            if s <= x.routes[route].cz_exit_s_m {
                continue;
            }
            let lane = self.lane_of_route[route];
            let entry = x.routes[route].cz_entry_s_m;
            let (last_s, last_v) = vs
                .iter()
                .enumerate()
                .filter(|(o, v)| *o != k && self.lane_of_route[v.route] == lane)
                .map(|(_, v)| (v.route_s_m(x), v.state.speed_mps))
                .filter(|&(so, _)| so < entry)
                .fold((entry, f64::INFINITY), |a, b| if b.0 < a.0 { b } else { a });
            let s_new = (last_s - self.spacing(entry)).max(0.5);
            let id = std::mem::take(&mut vs[k].id);
            let (speed, kappa) = ((4.0 + (k % 4) as f64).min(last_v + 0.3), vs[k].kappa);
            vs[k] = SimVehicle::on_route(id, x, route, s_new, speed, kappa, self.params);
        }
    }
}

/// A paper case, run from its start until no player is left and repeated from a fresh engine
/// until `ticks` ticks have been timed.
pub fn run_case(
    config: &Config,
    case: &PaperCase,
    ticks: usize,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<BenchResult, ConfigError> {
    let engine = Engine::new(config.clone())?;
    let x = engine.intersection().clone();
    let p = VehicleParams::from_config(&config.vehicle);
    let vehicles: Vec<SimVehicle> = case
        .vehicles
        .iter()
        .map(|v| {
            let (route, s) = v.on_route(&x);
            SimVehicle::on_route(v.id.to_string(), &x, route, s, v.speed_mps, v.kappa, p)
        })
        .collect();
    let n = vehicles.len();
    let mut all = Samples::default();
    while all.ms.len() < ticks {
        let done = all.ms.len();
        let mut inner = |k: usize, _: usize| progress((done + k).min(ticks), ticks);
        let s = run_loop(
            config,
            vehicles.clone(),
            ticks - done,
            |_, _| {},
            true,
            &mut inner,
        )?;
        all.merge(s);
    }
    Ok(all.finish(
        n,
        case.name.into(),
        config.game.mode,
        config.risk.gate_enabled,
    ))
}
