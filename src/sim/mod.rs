//! The closed-loop simulator: vehicles drive with the single-track model at a fine sub-step,
//! report to the engine every tick (optionally late, lost or noisy), receive its decisions
//! (optionally late or lost) and follow the expiry rule when a decision runs out. The engine is
//! the same `Engine` the daemon runs, and the reports go through the same vehicle table
//! (`table::VehicleTable`): the daemon's acceptance rules, expiry and snapshot, on the
//! simulated clock in whole milliseconds.

pub mod adversary;
pub mod campaign;
pub mod compare;
pub use intersection_core::measures;
pub mod output;
mod pool;
pub mod scenario;
pub mod steady;

use crate::arrivals::{incoming_lanes, Arrival, ArrivalStream, Behaviour, RandomTraffic};
use crate::config::{Config, ConfigError, GameMode};
use crate::engine::geometry::footprint::rects_overlap;
use crate::engine::geometry::{rect_overlaps_square, Path, Projection, Segment};
use crate::engine::vehicle_model::{State, VehicleParams};
use crate::engine::{Decision, Engine, Fallback, Intersection, TickReport, Unlimited};
use crate::stats::{Spread, TimeSummary};
use crate::table::{Holder, Owner, StateReport, TickInput, VehicleTable};
use crate::traffic::{ExpiryRule, HeldDecision, SimVehicle, SplitMix64};
use measures::{
    longest_queue_veh, path_ttc_s, relations, Collision, GridlockDetector, Mover, PairSummary,
    PairTrack, VehicleSummary, VehicleTrack, ZoneSample, LONG_STOP_S,
};
use scenario::Scenario;
use serde::Serialize;
use std::collections::{BTreeMap, VecDeque};
use std::sync::Arc;
use std::time::Instant;

/// How a run is set up beyond its scenario.
#[derive(Debug, Clone, PartialEq)]
pub struct SimOptions {
    pub mode: GameMode,
    pub seed: u64,
    /// Overrides the scenario's duration.
    pub duration_s: Option<f64>,
    /// Integration step of the vehicles (the engine runs every tick period).
    pub substep_s: f64,
    /// Age of a report when the engine first sees it.
    pub report_latency_s: f64,
    /// Delay from a decision's tick to the vehicle applying it.
    pub decision_latency_s: f64,
    /// Probability that a report, or a decision, is lost.
    pub report_loss: f64,
    pub decision_loss: f64,
    /// Standard deviation of the position noise in reports.
    pub position_noise_m: f64,
    /// Vehicles (by id) that do not behave.
    pub adversaries: Vec<(String, Behaviour)>,
    /// Each random arrival misbehaves with this probability (`adversary::drawn`).
    pub adversary_rate: f64,
    /// Throughput, delay, queues and conflicts count only after this time (s).
    pub warmup_s: f64,
    /// Keep one row per vehicle per tick for `trajectories.csv` and the plots...
    pub record: bool,
    /// ...at most this many ([`MAX_TRAJECTORY_ROWS`] by default).
    pub max_trajectory_rows: usize,
}

impl Default for SimOptions {
    fn default() -> Self {
        SimOptions {
            mode: GameMode::Fuzzy,
            seed: 0,
            duration_s: None,
            substep_s: 0.01,
            report_latency_s: 0.0,
            decision_latency_s: 0.0,
            report_loss: 0.0,
            decision_loss: 0.0,
            position_noise_m: 0.0,
            adversaries: Vec::new(),
            adversary_rate: 0.0,
            warmup_s: 0.0,
            record: false,
            max_trajectory_rows: MAX_TRAJECTORY_ROWS,
        }
    }
}

impl SimOptions {
    /// The same run over a lossy, late, noisy link (at least 50 ms report and 30 ms decision
    /// latency, 10 % loss each way, 5 cm position noise): the campaign's and compare's `--lossy`.
    pub fn with_lossy_link(mut self) -> SimOptions {
        self.report_latency_s = self.report_latency_s.max(0.05);
        self.decision_latency_s = self.decision_latency_s.max(0.03);
        self.report_loss = self.report_loss.max(0.1);
        self.decision_loss = self.decision_loss.max(0.1);
        self.position_noise_m = self.position_noise_m.max(0.05);
        self
    }
}

/// One row of `trajectories.csv`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TrajectoryRow {
    pub time_s: f64,
    pub id: String,
    pub x_m: f64,
    pub y_m: f64,
    pub heading_rad: f64,
    pub speed_mps: f64,
    pub accel_mps2: f64,
    pub steer_rad: f64,
    pub route_s_m: f64,
    pub class: &'static str,
    pub participation: f64,
    pub fallback: &'static str,
    pub overridden: bool,
    pub priority: Option<u32>,
    /// The supervisor's reasons, `rule:other` separated by `;`.
    pub reasons: String,
}

/// The result of a run (every field in docs/OUTPUTS.md).
#[derive(Debug, Clone, Serialize)]
pub struct SimResult {
    pub scenario: String,
    pub mode: GameMode,
    pub seed: u64,
    pub duration_s: f64,
    pub warmup_s: f64,
    pub ticks: u64,
    /// Collisions among compliant vehicles (the exit status gates on them).
    pub collisions: u32,
    /// Collisions that involve a vehicle that does not behave.
    pub collisions_with_adversaries: u32,
    pub collision_list: Vec<Collision>,
    /// Periods of 30 s in which the whole zone stood still while a compliant vehicle waited,
    /// or stopped compliant vehicles waited on each other round a cycle, with no adversary
    /// involved (the exit status gates on them).
    pub gridlocks: u32,
    /// Of `gridlocks`, those found as a circular wait.
    pub circular_waits: u32,
    /// Ticks at which compliant vehicles, moving or not, waited on each other round a cycle
    /// with no obstacle on it (only an obstacle allows one: docs/MODEL.md §8.2).
    pub wait_cycle_ticks: u32,
    /// Compliant vehicles stopped for more than 30 s (queues at oversaturation do this).
    pub long_stops: u32,
    /// The longest stop of a compliant vehicle not held by an adversary (s).
    pub longest_wait_s: f64,
    /// Compliant vehicles stopped for more than 30 s while waiting on an adversary (an
    /// obstacle the supervisor keeps them behind): counted apart from long stops.
    pub blocked_by_adversaries: u32,
    pub completed: u32,
    pub emergency_stops: u32,
    pub comfort_exceedances: u32,
    /// Per vehicle that was in the run.
    pub emergency_stops_per_vehicle: f64,
    pub comfort_exceedances_per_vehicle: f64,
    /// Compliant vehicles that braked harder than b_safe (`safety.brake_mps2`) at least once,
    /// whoever commanded it: the supervisor (an emergency stop is one), the plan's stop at
    /// the line, or the game. Emergency stops count supervisor overrides only.
    pub hard_brakes: u32,
    /// Per vehicle that was in the run.
    pub hard_brakes_per_vehicle: f64,
    /// Compliant vehicles whose centre strayed from their path by more than the margin their
    /// conflict areas allow (`intersection.conflict_area_margin_m`): the supervisor reasons
    /// along paths and does not see such a drift.
    pub off_path: u32,
    /// The farthest any compliant vehicle's centre strayed from its path (m).
    pub max_offpath_m: f64,
    pub system_v_rms_mps: f64,
    /// Vehicles that left the zone after the warm-up, per hour of measured time.
    pub throughput_vph: f64,
    /// Delay of the vehicles that arrived after the warm-up and left (s).
    pub delay_s: Spread,
    /// HCM level of service of the mean delay.
    pub los: Option<&'static str>,
    pub queue_length_p95_veh: f64,
    /// Vehicles that arrived but were still waiting to enter at the end.
    pub waiting_to_enter: u32,
    /// Vehicles that arrived after the warm-up (entered or still waiting), and of those the
    /// ones still waiting to enter at the end.
    pub arrived_after_warmup: u32,
    pub waiting_after_warmup: u32,
    /// Vehicles that were in the zone at or after the warm-up.
    pub vehicles_after_warmup: u32,
    /// Pairs whose TTC after the warm-up fell below 1.5 s, and per 1000 vehicles of the above.
    pub conflicts: u32,
    pub conflicts_per_1000_vehicles: f64,
    pub vehicles: Vec<VehicleSummary>,
    pub pairs: Vec<PairSummary>,
    pub solve_ms: TimeSummary,
    pub fallbacks: u64,
    pub overrides: u64,
    /// Vehicle-ticks of committed vehicles giving way inside the zone
    /// (`SupervisorReport::giving_way`).
    pub giving_way: u64,
    /// Reports the vehicle table accepted and refused (the daemon's acceptance rules), and of
    /// the accepted those it flagged implausible (held as obstacles for
    /// `server.implausible_hold_ms`).
    pub reports_accepted: u64,
    pub reports_refused: u64,
    pub reports_implausible: u64,
    /// Wall-clock time of the run (s), and simulated seconds per wall second.
    pub wall_s: f64,
    pub sim_speed_x: f64,
    #[serde(skip)]
    pub trajectory: Vec<TrajectoryRow>,
    /// The trajectory stopped at `SimOptions::max_trajectory_rows` (a long run with `--out`).
    #[serde(skip)]
    pub trajectory_truncated: bool,
}

/// The most rows of a run's trajectory kept in memory for `--out` (a row per vehicle per
/// tick, so a day of busy traffic would hold tens of millions; the memory per row was not
/// measured): beyond them the trajectory stops, and the run says so.
pub const MAX_TRAJECTORY_ROWS: usize = 5_000_000;

impl SimResult {
    /// Smallest min-TTC over all pairs.
    pub fn min_ttc_s(&self) -> Option<f64> {
        self.pairs
            .iter()
            .filter_map(|p| p.min_ttc_s)
            .reduce(f64::min)
    }

    /// Smallest post-encroachment time over all pairs.
    pub fn min_pet_s(&self) -> Option<f64> {
        self.pairs.iter().filter_map(|p| p.pet_s).reduce(f64::min)
    }

    /// Smallest body-based post-encroachment time over all pairs.
    pub fn min_pet_body_s(&self) -> Option<f64> {
        self.pairs
            .iter()
            .filter_map(|p| p.pet_body_s)
            .reduce(f64::min)
    }
}

/// A vehicle in the world.
struct Live {
    sim: SimVehicle,
    behaviour: Behaviour,
    track: usize,
    held: Option<HeldDecision>,
    pending: VecDeque<(f64, HeldDecision)>,
    /// Recent (time, state, accel, steer), for reports with latency.
    history: VecDeque<(f64, State, f64, f64)>,
    /// The sequence number of its latest report.
    seq: u64,
    stopped_until_s: Option<f64>,
    last_decision: Option<Decision>,
}

/// What a run counts as it goes, beyond the vehicles' and pairs' own tracks.
#[derive(Default)]
struct Tally {
    ticks: u64,
    solve_ms: Vec<f64>,
    fallbacks: u64,
    overrides: u64,
    giving_way: u64,
    accepted: u64,
    refused: u64,
    implausible: u64,
    emergencies: u32,
    comfort: u32,
    collisions: Vec<Collision>,
    collided: std::collections::BTreeSet<(usize, usize)>,
    gridlock: GridlockDetector,
    /// The longest queue at each tick after the warm-up.
    queue_veh: Vec<f64>,
}

impl Tally {
    /// Counts one tick's report.
    fn count(&mut self, r: &TickReport) {
        self.ticks += 1;
        self.fallbacks +=
            u64::from(r.fallbacks.p_zero + r.fallbacks.noncooperative + r.fallbacks.safe_stop);
        self.overrides += u64::from(r.safety.overrides);
        self.giving_way += u64::from(r.safety.giving_way);
        self.emergencies += r.safety.emergencies;
        self.comfort += r.safety.comfort_exceedances;
    }
}

/// Runs a scenario.
pub fn run(
    config: &Config,
    scenario: &Scenario,
    options: &SimOptions,
    progress: &mut dyn FnMut(f64, f64, usize),
) -> Result<SimResult, ConfigError> {
    run_recorded(config, scenario, options, progress, None)
}

/// The configuration the engine of a run is built from: the mode of `options`, and the signal
/// timed for the scenario's demand.
pub fn effective_config(config: &Config, scenario: &Scenario, options: &SimOptions) -> Config {
    let mut cfg = config.clone();
    cfg.game.mode = options.mode;
    if let Some(r) = &scenario.random {
        cfg.signal.design_demand_vph = r.demand_vph;
    }
    cfg
}

/// [`run`], also writing every tick to a flight recorder (`rsu sim --record`), which must have
/// been started on [`effective_config`]: the same format as the daemon's, so `rsu replay` and
/// `rsu export` read both.
///
/// The loop is the order in which a deployment sees things happen: at each tick vehicles
/// arrive, report, the engine decides and its decisions are delivered; at every sub-step the
/// vehicles advance, are measured, and those past their route's end leave.
pub fn run_recorded(
    config: &Config,
    scenario: &Scenario,
    options: &SimOptions,
    progress: &mut dyn FnMut(f64, f64, usize),
    recorder: Option<&crate::recorder::Recorder>,
) -> Result<SimResult, ConfigError> {
    let wall = Instant::now();
    let mut w = World::new(config, scenario, options)?;
    let mut step: u64 = 0;
    // Each step advances the world from t to t + dt, so the run of `end_steps` steps ends at
    // its duration exactly.
    while step < w.clock.end_steps {
        let t = step as f64 * w.clock.dt_s;
        let tick = step.is_multiple_of(w.clock.steps_per_tick);
        if tick {
            w.arrive(t);
            w.report(t);
            let decisions = w.decide(t, recorder);
            w.deliver(t, decisions);
        }
        w.advance(t);
        let t_next = t + w.clock.dt_s;
        w.measure(t, t_next, tick, progress);
        w.leave(t_next);
        step += 1;
        if w.emptied(step) {
            break;
        }
    }
    let end_s = step as f64 * w.clock.dt_s;
    let mut r = w.into_result(end_s);
    r.wall_s = wall.elapsed().as_secs_f64();
    r.sim_speed_x = r.duration_s / r.wall_s.max(1e-9);
    Ok(r)
}

/// A run's timing: the engine's tick and the vehicles' sub-step.
struct Clock {
    period_s: f64,
    /// The sub-step, a whole fraction of the tick.
    dt_s: f64,
    steps_per_tick: u64,
    /// The run's sub-steps (it ends at `end_steps`·dt = its duration), and its duration.
    end_steps: u64,
    duration_s: f64,
    /// How long a decision stays valid after its tick.
    validity_s: f64,
}

/// One run: the engine, the vehicles in the world and those still to arrive, and what is
/// measured of them. Each step of the loop in [`run_recorded`] is one method.
struct World<'a> {
    scenario: &'a Scenario,
    options: &'a SimOptions,
    cfg: Config,
    engine: Engine,
    x: Intersection,
    /// Every report the engine sees goes through the daemon's table.
    table: VehicleTable<()>,
    params: VehicleParams,
    clock: Clock,
    v_max: f64,
    rule: ExpiryRule,
    lane_of_route: Vec<usize>,
    /// Report and decision loss and position noise, seeded from the run's seed.
    rng: SplitMix64,
    fixed: VecDeque<Arrival>,
    stream: Option<ArrivalStream>,
    live: Vec<Live>,
    tracks: Vec<VehicleTrack>,
    pairs: BTreeMap<(usize, usize), PairTrack>,
    tally: Tally,
    trajectory: Vec<TrajectoryRow>,
}

impl<'a> World<'a> {
    fn new(
        config: &Config,
        scenario: &'a Scenario,
        options: &'a SimOptions,
    ) -> Result<World<'a>, ConfigError> {
        let cfg = effective_config(config, scenario, options);
        let engine = Engine::new(cfg.clone())?;
        let x = engine.intersection().clone();
        let period_s = cfg.tick.period_s();
        let steps_per_tick = (period_s / options.substep_s.clamp(1e-3, period_s))
            .round()
            .max(1.0) as u64;
        let dt_s = period_s / steps_per_tick as f64;
        let duration_s = options.duration_s.unwrap_or(scenario.duration_s);
        let clock = Clock {
            period_s,
            dt_s,
            steps_per_tick,
            end_steps: (duration_s / dt_s).round() as u64,
            duration_s,
            validity_s: f64::from(cfg.tick.decision_validity_ticks) * period_s,
        };
        let stream = scenario.random.map(|r| {
            ArrivalStream::new(
                &x,
                RandomTraffic {
                    seed: options.seed,
                    ..r
                },
            )
        });
        let table = VehicleTable::new(Arc::new(cfg.clone()), Arc::new(x.clone()));
        Ok(World {
            scenario,
            options,
            table,
            params: VehicleParams::from_config(&cfg.vehicle),
            clock,
            v_max: cfg.limits.speed_max_mps,
            rule: ExpiryRule {
                brake_max_mps2: cfg.safety.brake_mps2,
                stop_margin_m: cfg.safety.stop_margin_m,
            },
            lane_of_route: incoming_lanes(&x),
            rng: SplitMix64::new(options.seed ^ 0xC0FF_EE00),
            fixed: scenario.arrivals.iter().cloned().collect(),
            stream,
            live: Vec::new(),
            tracks: Vec::new(),
            pairs: BTreeMap::new(),
            tally: Tally::default(),
            trajectory: Vec::new(),
            cfg,
            engine,
            x,
        })
    }

    /// Puts an arrival into the world at time `t`, with the behaviour the options name for it
    /// (or its own), and starts its track.
    fn spawn(&mut self, a: Arrival, t: f64) {
        let behaviour = self
            .options
            .adversaries
            .iter()
            .find(|(id, _)| *id == a.id)
            .map_or(a.behaviour, |(_, b)| *b);
        let sim = SimVehicle::on_route(
            a.id.clone(),
            &self.x,
            a.route,
            a.s_m,
            a.speed_mps,
            a.kappa,
            self.params,
        );
        self.tracks.push(
            VehicleTrack::new(
                a.id.clone(),
                a.kappa,
                a.route,
                behaviour == Behaviour::Compliant,
                a.time_s,
                t,
                a.s_m,
            )
            .watching(&self.x),
        );
        self.live.push(Live {
            history: VecDeque::from([(t, sim.state, 0.0, 0.0)]),
            sim,
            behaviour,
            track: self.tracks.len() - 1,
            held: None,
            pending: VecDeque::new(),
            seq: 0,
            stopped_until_s: None,
            last_decision: None,
        });
    }

    /// Arrivals: the scenario's fixed ones that are due, then from the random stream at most
    /// one per lane a tick, once the last vehicle in from that lane is far enough along.
    fn arrive(&mut self, t: f64) {
        while self.fixed.front().is_some_and(|a| a.time_s <= t) {
            let a = self.fixed.pop_front().expect("checked");
            self.spawn(a, t);
        }
        let Some(mut stream) = self.stream.take() else {
            return;
        };
        stream.arrive(t);
        // Each lane admits at most one vehicle a tick, so one look at the vehicles already in
        // serves every lane.
        let entered: Vec<(usize, f64, f64)> = self
            .live
            .iter()
            .map(|l| {
                let lane = self.lane_of_route[l.sim.route];
                (lane, l.sim.route_s_m(&self.x), l.sim.state.speed_mps)
            })
            .collect();
        for lane in 0..stream.waiting.len() {
            let Some(first) = stream.waiting[lane].first().cloned() else {
                continue;
            };
            // The entry is clear when the last vehicle on this lane is far enough in.
            let last = entered
                .iter()
                .filter(|e| e.0 == lane)
                .map(|e| (e.1, e.2))
                .min_by(|a, b| a.0.total_cmp(&b.0));
            let clear =
                last.is_none_or(|(s, _)| s >= self.params.length_m + 1.5 * first.speed_mps + 2.0);
            if clear {
                let mut a = stream.waiting[lane].remove(0);
                if let Some((_, v)) = last {
                    a.speed_mps = a.speed_mps.min(v + 1.0);
                }
                a.behaviour = adversary::drawn(self.options.seed, &a, self.options.adversary_rate);
                self.spawn(a, t);
            }
        }
        self.stream = Some(stream);
    }

    /// Reports: every vehicle that is not silent, and whose report is not lost, reports the
    /// state it had `report_latency_s` ago, its position with noise, to the vehicle table as a
    /// vehicle with its own credential would (refusals and implausible reports are counted).
    fn report(&mut self, t: f64) {
        let o = self.options;
        let now_ms = sim_ms(t);
        for l in self.live.iter_mut() {
            let silent = matches!(l.behaviour, Behaviour::SilentAt(ts) if t >= ts);
            if silent || self.rng.uniform(0.0, 1.0) < o.report_loss {
                continue;
            }
            let want = t - o.report_latency_s;
            let &(ts, st, acc, steer) = l
                .history
                .iter()
                .rev()
                .find(|h| h.0 <= want + 1e-9)
                .unwrap_or(l.history.front().expect("history is never empty"));
            let mut r = l.sim.report(&self.x, 0.0);
            r.x_m = st.x_m + o.position_noise_m * gauss(&mut self.rng);
            r.y_m = st.y_m + o.position_noise_m * gauss(&mut self.rng);
            r.heading_rad = st.heading_rad;
            r.speed_mps = st.speed_mps;
            r.accel_mps2 = acc;
            r.steer_rad = steer;
            l.seq += 1;
            let report = StateReport {
                vehicle_id: l.sim.id.clone(),
                session: None,
                seq: l.seq,
                sent_at_ms: sim_ms(ts),
                report: r,
            };
            let holder = Holder::Credential(l.sim.id.clone());
            match self
                .table
                .accept(report, Owner::Request, &holder, now_ms, || ())
            {
                Ok(a) => {
                    self.tally.accepted += 1;
                    self.tally.implausible += u64::from(a.implausible);
                }
                Err(_) => self.tally.refused += 1,
            }
        }
    }

    /// The engine's tick on the table's snapshot at `t` (the daemon's rule: each vehicle
    /// forgotten, kept as a ghost, or dead-reckoned), recorded if a recorder is given, its
    /// counts tallied. Returns the decisions the table publishes (those of vehicles it still
    /// knows).
    fn decide(&mut self, t: f64, recorder: Option<&crate::recorder::Recorder>) -> Vec<Decision> {
        let TickInput { snapshot, refs, .. } = self.table.snapshot(self.tally.ticks, sim_ms(t));
        let start = Instant::now();
        let out = self
            .engine
            .step(&snapshot, &mut Unlimited)
            .expect("the vehicle table builds valid snapshots");
        self.tally
            .solve_ms
            .push(start.elapsed().as_secs_f64() * 1e3);
        if let Some(rec) = recorder {
            rec.tick(crate::recorder::TickEntry {
                tick: snapshot.tick,
                at_ms: sim_ms(t),
                mode_request: None,
                mode: self.engine.mode(),
                solve_ms: start.elapsed().as_secs_f64() * 1e3,
                engine_reset: false,
                snapshot: snapshot.clone(),
                result: Ok(out.clone()),
            });
        }
        self.tally.count(&out.report);
        let mut published = Vec::with_capacity(out.decisions.len());
        self.table
            .publish(&out.decisions, &snapshot, &refs, |d, _, _, _| {
                published.push(d.clone())
            });
        published
    }

    /// Decisions reach their vehicles `decision_latency_s` after the tick unless lost or the
    /// vehicle is silent; each vehicle's latest decision is kept for the measures either way.
    fn deliver(&mut self, t: f64, decisions: Vec<Decision>) {
        let o = self.options;
        for d in decisions {
            let Some(l) = self.live.iter_mut().find(|l| l.sim.id == d.vehicle_id) else {
                continue;
            };
            let silent = matches!(l.behaviour, Behaviour::SilentAt(ts) if t >= ts);
            if !silent && self.rng.uniform(0.0, 1.0) >= o.decision_loss {
                l.pending.push_back((
                    t + o.decision_latency_s,
                    HeldDecision {
                        accel_mps2: d.accel_mps2,
                        steer_rad: d.steer_rad,
                        valid_until_s: t + self.clock.validity_s,
                    },
                ));
            }
            l.last_decision = Some(d);
        }
    }

    /// One sub-step: each vehicle takes the newest decision that has reached it, drives by it
    /// (or by the expiry rule), plays its behaviour, and moves.
    fn advance(&mut self, t: f64) {
        let dt = self.clock.dt_s;
        let history_len = 2 + (self.options.report_latency_s / dt) as usize + 2;
        for l in self.live.iter_mut() {
            while l.pending.front().is_some_and(|p| p.0 <= t + 1e-9) {
                l.held = l.pending.pop_front().map(|p| p.1);
            }
            l.sim.control(t, l.held.as_ref(), &self.x, &self.rule);
            play_behaviour(
                l,
                t,
                &self.x,
                self.params,
                self.cfg.safety.rss_brake_max_mps2,
            );
            l.sim.advance(dt, self.v_max);
            l.history
                .push_back((t + dt, l.sim.state, l.sim.accel_mps2, l.sim.steer_rad));
            while l.history.len() > history_len {
                l.history.pop_front();
            }
        }
    }

    /// Measures: footprint collisions every sub-step; at ticks the pairs (against the
    /// previous tick's positions), gridlock, the longest queue after the warm-up, every
    /// vehicle's track and, if asked, the trajectory.
    fn measure(
        &mut self,
        t: f64,
        t_next: f64,
        tick: bool,
        progress: &mut dyn FnMut(f64, f64, usize),
    ) {
        footprint_collisions(&self.live, self.params, t_next, &mut self.tally);
        if !tick {
            return;
        }
        let x = &self.x;
        let projections: Vec<Projection> = self
            .live
            .iter()
            .map(|l| x.routes[l.sim.route].path.project(l.sim.position()))
            .collect();
        let s_now: Vec<f64> = projections.iter().map(|p| p.s_m).collect();
        let measured = t_next >= self.options.warmup_s;
        sample_pairs(
            x,
            &self.live,
            &s_now,
            &mut self.pairs,
            self.params,
            measured,
        );
        let waits: Vec<Vec<&str>> = self.live.iter().map(waits_on).collect();
        let blocked = waiting_on_adversaries(&self.live, &waits);
        let track_of: BTreeMap<&str, usize> = self
            .live
            .iter()
            .map(|l| (l.sim.id.as_str(), l.track))
            .collect();
        let zone: Vec<ZoneSample> = self
            .live
            .iter()
            .zip(&waits)
            .map(|(l, on)| ZoneSample {
                waits_on: on
                    .iter()
                    .filter_map(|id| track_of.get(id).copied())
                    .collect(),
                obstacle: l.last_decision.as_ref().is_some_and(|d| d.obstacle),
                track: l.track,
                position: l.sim.position(),
                speed_mps: l.sim.state.speed_mps,
                compliant: l.behaviour == Behaviour::Compliant,
                waiting_on_adversary: blocked.contains(l.sim.id.as_str()),
                held_by_signal: held_by_signal(&self.engine, x, l, t),
            })
            .collect();
        self.tally.gridlock.observe(t_next, &zone);
        if measured {
            let q = self.longest_queue(&s_now);
            self.tally.queue_veh.push(q as f64);
        }
        for (k, l) in self.live.iter().enumerate() {
            self.tracks[l.track].sample(
                t_next,
                s_now[k],
                l.sim.state.speed_mps,
                l.sim.accel_mps2,
                self.clock.period_s,
                blocked.contains(l.sim.id.as_str()),
            );
            self.tracks[l.track].off_path(projections[k].lateral_m);
            self.tracks[l.track].occupy(t_next, s_now[k], l.sim.footprint());
            if self.options.record && self.trajectory.len() < self.options.max_trajectory_rows {
                self.trajectory.push(trajectory_row(t_next, l, s_now[k]));
            }
        }
        progress(t_next, self.clock.duration_s, self.live.len());
    }

    /// The longest queue on any approach lane, those still waiting to enter included.
    fn longest_queue(&self, s_now: &[f64]) -> usize {
        let waiting: Vec<usize> = self
            .stream
            .as_ref()
            .map_or(Vec::new(), |s| s.waiting.iter().map(Vec::len).collect());
        let on_lanes = self
            .live
            .iter()
            .zip(s_now)
            .map(|(l, &s)| (l.sim.route, s, l.sim.state.speed_mps));
        longest_queue_veh(&self.x, &self.lane_of_route, on_lanes, &waiting)
    }

    /// Vehicles past the end of their route leave the world and the table (as a vehicle
    /// that says `bye`); their tracks keep the time.
    fn leave(&mut self, t_next: f64) {
        let (x, tracks, table) = (&self.x, &mut self.tracks, &mut self.table);
        self.live.retain(|l| {
            let gone = past_route_end(&x.routes[l.sim.route].path, l.sim.position());
            if gone {
                tracks[l.track].exit_s = Some(t_next);
                table.remove(&l.sim.id);
            }
            !gone
        });
    }

    /// Whether a scenario that ends when empty is over: every vehicle has left and none is
    /// still due.
    fn emptied(&self, step: u64) -> bool {
        self.scenario.end_when_empty && self.live.is_empty() && self.fixed.is_empty() && step > 1
    }

    /// The run's result at `end_s`.
    fn into_result(self, end_s: f64) -> SimResult {
        let waiting_arrivals_s: Vec<f64> = self.stream.as_ref().map_or(Vec::new(), |s| {
            s.waiting.iter().flatten().map(|a| a.time_s).collect()
        });
        let mut r = finish(
            self.scenario,
            self.options,
            Bounds {
                b_safe_mps2: self.cfg.safety.brake_mps2,
                off_path_m: self.cfg.intersection.conflict_area_margin_m,
            },
            &self.x,
            self.v_max,
            end_s,
            &self.tracks,
            &self.pairs,
            &waiting_arrivals_s,
            self.tally,
        );
        r.trajectory_truncated = self.trajectory.len() >= self.options.max_trajectory_rows;
        r.trajectory = self.trajectory;
        r
    }
}

/// Simulated time `t_s` on the table's millisecond clock.
fn sim_ms(t_s: f64) -> u64 {
    (t_s.max(0.0) * 1000.0).round() as u64
}

/// A standard normal draw (Box–Muller) for position noise.
fn gauss(rng: &mut SplitMix64) -> f64 {
    let u1 = rng.uniform(1e-12, 1.0);
    let u2 = rng.uniform(0.0, 1.0);
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
}

/// An adversary's behaviour over the command it was given: one that ignores decisions coasts
/// in its lane; one that stops in the conflict zone brakes there for its hold time.
fn play_behaviour(l: &mut Live, t: f64, x: &Intersection, params: VehicleParams, brake_mps2: f64) {
    match l.behaviour {
        Behaviour::IgnoresDecisions => {
            l.sim.accel_mps2 = 0.0;
            l.sim.steer_rad = l.sim.lane_keeping_steer(x);
        }
        Behaviour::StopsInConflictZone(hold) => {
            let inside = rect_overlaps_square(
                l.sim.position(),
                l.sim.state.heading_rad,
                params.length_m / 2.0,
                params.width_m / 2.0,
                x.cz_half_m,
            );
            if l.stopped_until_s.is_none() && inside {
                l.stopped_until_s = Some(t + hold);
            }
            if l.stopped_until_s.is_some_and(|u| t < u) {
                l.sim.accel_mps2 = -brake_mps2;
            }
        }
        _ => {}
    }
}

/// Whether a vehicle at `p` has left by the end of its route: `route_s_m` ≥ the route's
/// length. Only the last segment can put a projection there, so a foot point well inside that
/// segment settles it without projecting on the whole path (the same answer, a fraction of the
/// work, at every sub-step).
fn past_route_end(path: &Path, p: crate::engine::geometry::Vec2) -> bool {
    let n = path.segments.len();
    let last = &path.segments[n - 1];
    let is_line = matches!(last, Segment::Line { .. });
    let t_min = if n == 1 && is_line {
        f64::NEG_INFINITY
    } else {
        0.0
    };
    let t_max = if is_line {
        f64::INFINITY
    } else {
        last.length_m()
    };
    let (t, _, _) = last.project(p, t_min, t_max);
    if t < last.length_m() - 1e-6 {
        return false;
    }
    path.project(p).s_m >= path.length_m
}

/// Footprints that overlap after a sub-step, each pair recorded once. Only centres closer
/// than a length and a half-metre can overlap: a sweep over the vehicles sorted by x finds
/// those candidates without looking at every pair; they are checked in the order of the full
/// double loop, so the collision list is the same.
fn footprint_collisions(
    live: &[Live],
    params: crate::engine::vehicle_model::VehicleParams,
    t_next: f64,
    tally: &mut Tally,
) {
    let reach_m = params.length_m + 0.5;
    let pos: Vec<_> = live.iter().map(|l| l.sim.position()).collect();
    let mut by_x: Vec<usize> = (0..live.len()).collect();
    by_x.sort_by(|&i, &j| pos[i].x.total_cmp(&pos[j].x));
    let mut near: Vec<(usize, usize)> = Vec::new();
    for (k, &i) in by_x.iter().enumerate() {
        for &j in &by_x[k + 1..] {
            if pos[j].x - pos[i].x >= reach_m {
                break;
            }
            if pos[i].dist(pos[j]) < reach_m {
                near.push((i.min(j), i.max(j)));
            }
        }
    }
    near.sort_unstable();
    for (i, j) in near {
        let (a, b) = (&live[i], &live[j]);
        let key = (a.track.min(b.track), a.track.max(b.track));
        if rects_overlap(a.sim.footprint(), b.sim.footprint()) && tally.collided.insert(key) {
            tally.collisions.push(Collision {
                a: a.sim.id.clone(),
                b: b.sim.id.clone(),
                time_s: t_next,
                among_compliant: a.behaviour == Behaviour::Compliant
                    && b.behaviour == Behaviour::Compliant,
            });
        }
    }
}

/// One tick's sample of every pair of vehicles whose routes relate: distance, TTC along the
/// routes, arrival-time gap. `s_now` are the vehicles' arc lengths now. (When each passed a
/// conflict point, for the post-encroachment time, is kept on its own track.)
fn sample_pairs(
    x: &Intersection,
    live: &[Live],
    s_now: &[f64],
    pairs: &mut BTreeMap<(usize, usize), PairTrack>,
    params: crate::engine::vehicle_model::VehicleParams,
    measured: bool,
) {
    for i in 0..live.len() {
        for j in i + 1..live.len() {
            let (i, j) = if live[i].track < live[j].track {
                (i, j)
            } else {
                (j, i)
            };
            let (la, lb) = (&live[i], &live[j]);
            let entry = pairs.entry((la.track, lb.track)).or_insert_with(|| {
                PairTrack::new(la.track, lb.track, relations(x, la.sim.route, lb.sim.route))
            });
            if entry.relations.is_empty() {
                continue;
            }
            let mover = |l: &Live, s: f64| Mover {
                route: l.sim.route,
                s_m: s,
                speed_mps: l.sim.state.speed_mps,
                body: params.body(),
            };
            let ttc = path_ttc_s(x, mover(la, s_now[i]), mover(lb, s_now[j]));
            entry.sample(
                (s_now[i], la.sim.state.speed_mps, la.sim.position()),
                (s_now[j], lb.sim.state.speed_mps, lb.sim.position()),
                ttc,
                measured,
            );
        }
    }
}

/// One row of `trajectories.csv`.
fn trajectory_row(t: f64, l: &Live, s_m: f64) -> TrajectoryRow {
    let d = l.last_decision.as_ref();
    TrajectoryRow {
        time_s: t,
        id: l.sim.id.clone(),
        x_m: l.sim.state.x_m,
        y_m: l.sim.state.y_m,
        heading_rad: l.sim.state.heading_rad,
        speed_mps: l.sim.state.speed_mps,
        accel_mps2: l.sim.accel_mps2,
        steer_rad: l.sim.steer_rad,
        route_s_m: s_m,
        class: d.map_or("", |d| d.class.as_str()),
        participation: d.map_or(0.0, |d| d.participation),
        fallback: d.map_or(Fallback::None, |d| d.fallback).as_str(),
        overridden: d.is_some_and(|d| d.overridden()),
        priority: d.and_then(|d| d.priority),
        reasons: d.map_or(String::new(), |d| {
            d.overrides
                .iter()
                .map(|r| r.describe())
                .collect::<Vec<_>>()
                .join(";")
        }),
    }
}

/// Braking within this much (m/s²) of b_safe is not a hard brake: a yielding vehicle's safe
/// stop brakes at b_safe itself.
const HARD_BRAKE_TOLERANCE_MPS2: f64 = 0.01;

/// What the result counts a compliant vehicle against: braking beyond b_safe
/// (`safety.brake_mps2`) and straying from its path by more than the margin its conflict areas
/// allow (`intersection.conflict_area_margin_m`).
struct Bounds {
    b_safe_mps2: f64,
    off_path_m: f64,
}

/// The result of a finished run from its tracks and tallies.
#[allow(clippy::too_many_arguments)]
fn finish(
    scenario: &Scenario,
    options: &SimOptions,
    bounds: Bounds,
    x: &Intersection,
    v_max: f64,
    end_s: f64,
    tracks: &[VehicleTrack],
    pairs: &BTreeMap<(usize, usize), PairTrack>,
    waiting_arrivals_s: &[f64],
    tally: Tally,
) -> SimResult {
    let summaries: Vec<VehicleSummary> =
        tracks.iter().map(|t| t.summary(x, end_s, v_max)).collect();
    let done: Vec<&VehicleSummary> = summaries
        .iter()
        .filter(|s| s.exit_time_s.is_some())
        .collect();
    let rms_base: Vec<&VehicleSummary> = if scenario.end_when_empty {
        summaries.iter().collect()
    } else {
        done.clone()
    };
    let system_v_rms = rms_of(&rms_base);
    let c = CompliantCounts::of(tracks, &bounds);
    let related = || {
        pairs
            .values()
            .filter(|p| !p.relations.is_empty() && p.min_distance_m.is_finite())
    };
    let pair_summaries = related().map(|p| pair_summary(p, tracks)).collect();
    let conflicts = related().filter(|p| p.is_conflict()).count() as u32;
    let present = tracks
        .iter()
        .filter(|t| t.present_after(options.warmup_s))
        .count() as u32;
    let per_vehicle = |n: u32| f64::from(n) / tracks.len().max(1) as f64;
    let steady = steady::steady_state(
        options.mode,
        options.warmup_s,
        end_s,
        &summaries,
        waiting_arrivals_s,
        tally.queue_veh,
    );
    SimResult {
        scenario: scenario.name.clone(),
        mode: options.mode,
        seed: options.seed,
        duration_s: end_s,
        warmup_s: options.warmup_s,
        ticks: tally.ticks,
        collisions: tally
            .collisions
            .iter()
            .filter(|c| c.among_compliant)
            .count() as u32,
        collisions_with_adversaries: tally
            .collisions
            .iter()
            .filter(|c| !c.among_compliant)
            .count() as u32,
        collision_list: tally.collisions,
        gridlocks: tally.gridlock.episodes,
        circular_waits: tally.gridlock.circular_waits,
        wait_cycle_ticks: tally.gridlock.wait_cycle_ticks,
        long_stops: c.long_stops,
        longest_wait_s: c.longest_wait_s,
        blocked_by_adversaries: c.blocked_by_adversaries,
        completed: done.len() as u32,
        emergency_stops: tally.emergencies,
        comfort_exceedances: tally.comfort,
        emergency_stops_per_vehicle: per_vehicle(tally.emergencies),
        comfort_exceedances_per_vehicle: per_vehicle(tally.comfort),
        hard_brakes: c.hard_brakes,
        hard_brakes_per_vehicle: per_vehicle(c.hard_brakes),
        off_path: c.off_path,
        max_offpath_m: c.max_offpath_m,
        system_v_rms_mps: system_v_rms,
        throughput_vph: steady.throughput_vph,
        delay_s: steady.delay_s,
        los: steady.los,
        queue_length_p95_veh: steady.queue_length_p95_veh,
        waiting_to_enter: waiting_arrivals_s.len() as u32,
        arrived_after_warmup: steady.arrived_after_warmup,
        waiting_after_warmup: steady.waiting_after_warmup,
        vehicles_after_warmup: present,
        conflicts,
        conflicts_per_1000_vehicles: if present > 0 {
            1000.0 * f64::from(conflicts) / f64::from(present)
        } else {
            0.0
        },
        vehicles: summaries,
        pairs: pair_summaries,
        solve_ms: TimeSummary::of(&tally.solve_ms),
        fallbacks: tally.fallbacks,
        overrides: tally.overrides,
        giving_way: tally.giving_way,
        reports_accepted: tally.accepted,
        reports_refused: tally.refused,
        reports_implausible: tally.implausible,
        wall_s: 0.0,
        sim_speed_x: 0.0,
        trajectory: Vec::new(),
        trajectory_truncated: false,
    }
}

/// The root of the mean square of the vehicles' v_rms (0 without a vehicle).
fn rms_of(vehicles: &[&VehicleSummary]) -> f64 {
    if vehicles.is_empty() {
        return 0.0;
    }
    (vehicles.iter().map(|s| s.v_rms_mps.powi(2)).sum::<f64>() / vehicles.len() as f64).sqrt()
}

/// What the result counts over the compliant vehicles.
struct CompliantCounts {
    long_stops: u32,
    blocked_by_adversaries: u32,
    longest_wait_s: f64,
    hard_brakes: u32,
    off_path: u32,
    max_offpath_m: f64,
}

impl CompliantCounts {
    fn of(tracks: &[VehicleTrack], bounds: &Bounds) -> Self {
        let compliant = || tracks.iter().filter(|t| t.compliant);
        let count = |f: &dyn Fn(&VehicleTrack) -> bool| compliant().filter(|t| f(t)).count() as u32;
        CompliantCounts {
            long_stops: count(&|t| t.longest_stop_s > LONG_STOP_S),
            blocked_by_adversaries: count(&|t| t.longest_blocked_stop_s > LONG_STOP_S),
            longest_wait_s: compliant().map(|t| t.longest_stop_s).fold(0.0, f64::max),
            hard_brakes: count(&|t| {
                t.brake_max_mps2() > bounds.b_safe_mps2 + HARD_BRAKE_TOLERANCE_MPS2
            }),
            off_path: count(&|t| t.offpath_max_m() > bounds.off_path_m),
            max_offpath_m: compliant().map(|t| t.offpath_max_m()).fold(0.0, f64::max),
        }
    }
}

/// One related pair's entry in the result.
fn pair_summary(p: &PairTrack, tracks: &[VehicleTrack]) -> PairSummary {
    PairSummary {
        a: tracks[p.a].id.clone(),
        b: tracks[p.b].id.clone(),
        kind: p.kind(),
        min_distance_m: p.min_distance_m,
        min_ttc_s: p.min_ttc_s,
        start_ttc_s: p.start_ttc_s,
        min_dttc_s: p.min_dttc_s,
        pet_s: p.pet_s(&tracks[p.a], &tracks[p.b]),
        pet_body_s: p.pet_body_s(&tracks[p.a], &tracks[p.b]),
    }
}

/// Whether a vehicle stands before its stop line while its light is not green (mode `signal`).
fn held_by_signal(engine: &Engine, x: &crate::engine::Intersection, l: &Live, t: f64) -> bool {
    let Some(plan) = engine
        .signal_plan()
        .filter(|_| engine.mode() == GameMode::Signal)
    else {
        return false;
    };
    let route = &x.routes[l.sim.route];
    l.sim.route_s_m(x) < route.cz_entry_s_m
        && plan.aspect(route.entry_arm, t) != crate::engine::Aspect::Green
}

/// Whom a vehicle waits on, by its latest decision: the vehicles its overrides name, and its
/// leader on the lane.
fn waits_on(l: &Live) -> Vec<&str> {
    l.last_decision.as_ref().map_or(Vec::new(), |d| {
        d.overrides
            .iter()
            .filter_map(|r| r.other())
            .chain(d.leader.as_deref())
            .collect()
    })
}

/// The vehicles that wait on an adversary this tick: the adversaries themselves, and every
/// vehicle whose latest decision was overridden because of one of them or that follows one on
/// its lane, directly or through a chain of vehicles waiting in turn. `waits` is [`waits_on`]
/// of each of `live`.
fn waiting_on_adversaries<'a>(
    live: &'a [Live],
    waits: &[Vec<&'a str>],
) -> std::collections::BTreeSet<&'a str> {
    let mut set: std::collections::BTreeSet<&str> = live
        .iter()
        .filter(|l| l.behaviour != Behaviour::Compliant)
        .map(|l| l.sim.id.as_str())
        .collect();
    if set.is_empty() {
        return set;
    }
    loop {
        let before = set.len();
        for (id, on) in live.iter().map(|l| l.sim.id.as_str()).zip(waits) {
            if !set.contains(id) && on.iter().any(|o| set.contains(o)) {
                set.insert(id);
            }
        }
        if set.len() == before {
            return set;
        }
    }
}
