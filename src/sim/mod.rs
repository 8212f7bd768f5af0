//! The closed-loop simulator: vehicles drive with the single-track model at a fine sub-step,
//! report to the engine every tick (optionally late, lost or noisy), receive its decisions
//! (optionally late or lost) and follow the expiry rule when a decision runs out. The engine is
//! the same `Engine` the daemon runs; the simulator plays the daemon's part of building
//! snapshots (dead-reckoning each report to the tick instant).

pub mod campaign;
pub mod measures;
pub mod output;
pub mod scenario;

use crate::bench::TimeSummary;
use crate::config::{Config, ConfigError, GameMode};
use crate::engine::geometry::rect_overlaps_square;
use crate::engine::vehicle_model::State;
use crate::engine::{
    reckoning_horizon_s, retention, Decision, Engine, Fallback, Retention, Snapshot, Unlimited,
    VehicleReport,
};
use crate::traffic::{ExpiryRule, HeldDecision, SimVehicle, SplitMix64};
use measures::{
    rects_overlap, relations, Collision, PairSummary, PairTrack, VehicleSummary, VehicleTrack,
};
use scenario::{Arrival, ArrivalStream, Behaviour, Scenario};
use serde::Serialize;
use std::collections::{BTreeMap, VecDeque};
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
    /// Keep one row per vehicle per tick for `trajectories.csv` and the plots.
    pub record: bool,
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
            record: false,
        }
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

/// The result of a run (the JSON of interfaces.md, plus more).
#[derive(Debug, Clone, Serialize)]
pub struct SimResult {
    pub scenario: String,
    pub mode: GameMode,
    pub seed: u64,
    pub duration_s: f64,
    pub ticks: u64,
    /// Collisions among compliant vehicles (the number the exit status gates on).
    pub collisions: u32,
    /// Collisions that involve a vehicle that does not behave.
    pub collisions_with_adversaries: u32,
    pub collision_list: Vec<Collision>,
    /// Compliant vehicles stopped for more than 30 s.
    pub deadlocks: u32,
    /// Compliant vehicles stopped for longer than the deadlock threshold while waiting on an
    /// adversary (an obstacle the supervisor keeps them behind): counted apart from deadlocks.
    pub blocked_by_adversaries: u32,
    pub completed: u32,
    pub emergency_stops: u32,
    pub comfort_exceedances: u32,
    pub system_v_rms_mps: f64,
    pub throughput_vph: f64,
    /// Vehicles that arrived but were still waiting to enter at the end.
    pub waiting_to_enter: u32,
    pub vehicles: Vec<VehicleSummary>,
    pub pairs: Vec<PairSummary>,
    pub solve_ms: TimeSummary,
    pub fallbacks: u64,
    pub overrides: u64,
    #[serde(skip)]
    pub trajectory: Vec<TrajectoryRow>,
}

impl SimResult {
    /// Smallest min-TTC over all pairs.
    pub fn min_ttc_s(&self) -> Option<f64> {
        self.pairs
            .iter()
            .filter_map(|p| p.min_ttc_s)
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
    /// The latest report the engine has: (time it describes, report).
    last_report: Option<(f64, VehicleReport)>,
    stopped_until_s: Option<f64>,
    last_decision: Option<Decision>,
}

const DEADLOCK_S: f64 = 30.0;

/// Runs a scenario.
pub fn run(
    config: &Config,
    scenario: &Scenario,
    options: &SimOptions,
    progress: &mut dyn FnMut(f64, f64, usize),
) -> Result<SimResult, ConfigError> {
    let mut cfg = config.clone();
    cfg.game.mode = options.mode;
    // The signal is timed for the demand it serves.
    if let Some(r) = &scenario.random {
        cfg.signal.design_demand_vph = r.demand_vph;
    }
    let mut engine = Engine::new(cfg.clone())?;
    let x = engine.intersection().clone();
    let params = scenario::default_params(&cfg);
    let period = cfg.tick.period_s();
    let dt = options.substep_s.clamp(1e-3, period);
    let steps_per_tick = (period / dt).round().max(1.0) as u64;
    let dt = period / steps_per_tick as f64;
    let duration = options.duration_s.unwrap_or(scenario.duration_s);
    let v_max = cfg.limits.speed_max_mps;
    let rule = ExpiryRule {
        brake_max_mps2: cfg.safety.brake_mps2,
        stop_margin_m: cfg.safety.stop_margin_m,
    };
    let validity_s = f64::from(cfg.tick.decision_validity_ticks) * period;
    let mut rng = SplitMix64::new(options.seed ^ 0xC0FF_EE00);
    let gauss = |rng: &mut SplitMix64| {
        let u1 = rng.uniform(1e-12, 1.0);
        let u2 = rng.uniform(0.0, 1.0);
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    };

    let mut fixed: VecDeque<Arrival> = scenario.arrivals.iter().cloned().collect();
    let mut stream = scenario.random.map(|r| {
        ArrivalStream::new(
            &x,
            scenario::RandomTraffic {
                seed: options.seed,
                ..r
            },
        )
    });
    let mut live: Vec<Live> = Vec::new();
    let mut tracks: Vec<VehicleTrack> = Vec::new();
    let mut pairs: BTreeMap<(usize, usize), PairTrack> = BTreeMap::new();
    let mut collisions: Vec<Collision> = Vec::new();
    let mut collided: std::collections::BTreeSet<(usize, usize)> = Default::default();
    let mut solve_ms = Vec::new();
    let (mut fallbacks, mut overrides, mut emergencies, mut comfort) = (0u64, 0u64, 0u32, 0u32);
    let mut trajectory = Vec::new();
    let mut ticks = 0u64;
    let behaviour_of = |id: &str| {
        options
            .adversaries
            .iter()
            .find(|(a, _)| a == id)
            .map_or(Behaviour::Compliant, |(_, b)| *b)
    };
    let spawn = |a: Arrival, t: f64, live: &mut Vec<Live>, tracks: &mut Vec<VehicleTrack>| {
        let behaviour = match a.behaviour {
            Behaviour::Compliant => behaviour_of(&a.id),
            b => b,
        };
        let sim = SimVehicle::on_route(
            a.id.clone(),
            &x,
            a.route,
            a.s_m,
            a.speed_mps,
            a.kappa,
            params,
        );
        tracks.push(VehicleTrack::new(
            a.id.clone(),
            a.kappa,
            a.route,
            behaviour == Behaviour::Compliant,
            t,
            a.s_m,
        ));
        live.push(Live {
            history: VecDeque::from([(t, sim.state, 0.0, 0.0)]),
            sim,
            behaviour,
            track: tracks.len() - 1,
            held: None,
            pending: VecDeque::new(),
            last_report: None,
            stopped_until_s: None,
            last_decision: None,
        });
    };

    let mut step: u64 = 0;
    let t_end_steps = (duration / dt).round() as u64;
    while step <= t_end_steps {
        let t = step as f64 * dt;
        if step % steps_per_tick == 0 {
            // Arrivals.
            while fixed.front().is_some_and(|a| a.time_s <= t) {
                let a = fixed.pop_front().expect("checked");
                spawn(a, t, &mut live, &mut tracks);
            }
            if let Some(stream) = stream.as_mut() {
                stream.arrive(t);
                for lane in 0..stream.waiting.len() {
                    let Some(first) = stream.waiting[lane].first().cloned() else {
                        continue;
                    };
                    // The entry is clear when the last vehicle on this lane is far enough in.
                    let last = live
                        .iter()
                        .filter(|l| stream.lane_of(l.sim.route) == lane)
                        .map(|l| (l.sim.route_s_m(&x), l.sim.state.speed_mps))
                        .min_by(|a, b| a.0.total_cmp(&b.0));
                    let clear = last
                        .is_none_or(|(s, _)| s >= params.length_m + 1.5 * first.speed_mps + 2.0);
                    if clear {
                        let mut a = stream.waiting[lane].remove(0);
                        if let Some((_, v)) = last {
                            a.speed_mps = a.speed_mps.min(v + 1.0);
                        }
                        spawn(a, t, &mut live, &mut tracks);
                    }
                }
            }

            // Reports (with latency, loss and noise) and the snapshot, dead-reckoned to t.
            for l in live.iter_mut() {
                let silent = matches!(l.behaviour, Behaviour::SilentAt(ts) if t >= ts);
                if silent || rng.uniform(0.0, 1.0) < options.report_loss {
                    continue;
                }
                let want = t - options.report_latency_s;
                let &(ts, st, acc, steer) = l
                    .history
                    .iter()
                    .rev()
                    .find(|h| h.0 <= want + 1e-9)
                    .unwrap_or(l.history.front().expect("history is never empty"));
                let mut r = l.sim.report(&x, 0.0);
                r.x_m = st.x_m + options.position_noise_m * gauss(&mut rng);
                r.y_m = st.y_m + options.position_noise_m * gauss(&mut rng);
                r.heading_rad = st.heading_rad;
                r.speed_mps = st.speed_mps;
                r.accel_mps2 = acc;
                r.steer_rad = steer;
                l.last_report = Some((ts, r));
            }
            let vehicles: Vec<VehicleReport> = live
                .iter()
                .filter_map(|l| {
                    let (ts, r) = l.last_report.as_ref()?;
                    let age = (t - ts).max(0.0);
                    // Like the daemon: a vehicle silent too long is forgotten, or kept as a
                    // ghost where the expiry rule leaves it.
                    match retention(r, age * 1000.0, &x, &cfg) {
                        Retention::Report => {}
                        Retention::Ghost(g) => return Some(g),
                        Retention::Remove => return None,
                    }
                    let horizon_s = reckoning_horizon_s(age * 1000.0, cfg.tick.stale_after_ms);
                    let s = r.dead_reckoned(&cfg.vehicle, horizon_s, v_max);
                    Some(VehicleReport {
                        x_m: s.x_m,
                        y_m: s.y_m,
                        heading_rad: s.heading_rad,
                        speed_mps: s.speed_mps,
                        report_age_ms: age * 1000.0,
                        ..r.clone()
                    })
                })
                .collect();
            let snapshot = Snapshot {
                tick: ticks,
                vehicles,
            };
            let start = Instant::now();
            let out = engine
                .step(&snapshot, &mut Unlimited)
                .expect("the simulator builds valid snapshots");
            solve_ms.push(start.elapsed().as_secs_f64() * 1e3);
            ticks += 1;
            let r = &out.report;
            fallbacks +=
                u64::from(r.fallbacks.p_zero + r.fallbacks.noncooperative + r.fallbacks.safe_stop);
            overrides += u64::from(r.safety.overrides);
            emergencies += r.safety.emergencies;
            comfort += r.safety.comfort_exceedances;
            for d in out.decisions {
                let Some(l) = live.iter_mut().find(|l| l.sim.id == d.vehicle_id) else {
                    continue;
                };
                let silent = matches!(l.behaviour, Behaviour::SilentAt(ts) if t >= ts);
                if !silent && rng.uniform(0.0, 1.0) >= options.decision_loss {
                    l.pending.push_back((
                        t + options.decision_latency_s,
                        HeldDecision {
                            accel_mps2: d.accel_mps2,
                            steer_rad: d.steer_rad,
                            valid_until_s: t + validity_s,
                        },
                    ));
                }
                l.last_decision = Some(d);
            }
        }

        // Vehicles apply what they have and move.
        for l in live.iter_mut() {
            while l.pending.front().is_some_and(|p| p.0 <= t + 1e-9) {
                l.held = l.pending.pop_front().map(|p| p.1);
            }
            l.sim.control(t, l.held.as_ref(), &x, &rule);
            match l.behaviour {
                Behaviour::IgnoresDecisions => {
                    l.sim.accel_mps2 = 0.0;
                    l.sim.steer_rad = l.sim.lane_keeping_steer(&x);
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
                        l.sim.accel_mps2 = -cfg.safety.rss_brake_max_mps2;
                    }
                }
                _ => {}
            }
            l.sim.advance(dt, v_max);
            l.history
                .push_back((t + dt, l.sim.state, l.sim.accel_mps2, l.sim.steer_rad));
            while l.history.len() > 2 + (options.report_latency_s / dt) as usize + 2 {
                l.history.pop_front();
            }
        }
        let t_next = t + dt;

        // Measures: footprints every sub-step; the rest at ticks.
        for i in 0..live.len() {
            for j in i + 1..live.len() {
                let (a, b) = (&live[i], &live[j]);
                let fa = (
                    a.sim.position(),
                    a.sim.state.heading_rad,
                    params.length_m,
                    params.width_m,
                );
                let fb = (
                    b.sim.position(),
                    b.sim.state.heading_rad,
                    params.length_m,
                    params.width_m,
                );
                let key = (a.track.min(b.track), a.track.max(b.track));
                if a.sim.position().dist(b.sim.position()) < params.length_m + 0.5
                    && rects_overlap(fa, fb)
                    && collided.insert(key)
                {
                    collisions.push(Collision {
                        a: a.sim.id.clone(),
                        b: b.sim.id.clone(),
                        time_s: t_next,
                        among_compliant: a.behaviour == Behaviour::Compliant
                            && b.behaviour == Behaviour::Compliant,
                    });
                }
            }
        }
        if step % steps_per_tick == 0 {
            let s_now: Vec<f64> = live.iter().map(|l| l.sim.route_s_m(&x)).collect();
            // Pairs first: they compare with the positions of the previous tick.
            for i in 0..live.len() {
                for j in i + 1..live.len() {
                    let (a, b) = (&live[i], &live[j]);
                    let (ta, tb) = (a.track.min(b.track), a.track.max(b.track));
                    let (la, lb) = if a.track < b.track { (a, b) } else { (b, a) };
                    let (sa, sb) = if a.track < b.track {
                        (s_now[i], s_now[j])
                    } else {
                        (s_now[j], s_now[i])
                    };
                    let entry = pairs.entry((ta, tb)).or_insert_with(|| {
                        PairTrack::new(ta, tb, relations(&x, la.sim.route, lb.sim.route))
                    });
                    if entry.relations.is_empty() {
                        continue;
                    }
                    let prev = (tracks[ta].s_last_m, tracks[tb].s_last_m);
                    entry.sample(
                        t_next,
                        (
                            sa,
                            la.sim.state.speed_mps,
                            params.length_m,
                            la.sim.position(),
                        ),
                        (
                            sb,
                            lb.sim.state.speed_mps,
                            params.length_m,
                            lb.sim.position(),
                        ),
                        Some(prev),
                    );
                }
            }
            let blocked = waiting_on_adversaries(&live);
            for (k, l) in live.iter().enumerate() {
                tracks[l.track].sample(
                    t_next,
                    s_now[k],
                    l.sim.state.speed_mps,
                    l.sim.accel_mps2,
                    period,
                    blocked.contains(l.sim.id.as_str()),
                );
                if options.record {
                    let d = l.last_decision.as_ref();
                    trajectory.push(TrajectoryRow {
                        time_s: t_next,
                        id: l.sim.id.clone(),
                        x_m: l.sim.state.x_m,
                        y_m: l.sim.state.y_m,
                        heading_rad: l.sim.state.heading_rad,
                        speed_mps: l.sim.state.speed_mps,
                        accel_mps2: l.sim.accel_mps2,
                        steer_rad: l.sim.steer_rad,
                        route_s_m: s_now[k],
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
                    });
                }
            }
            progress(t_next, duration, live.len());
        }

        // Vehicles that left the decision zone.
        live.retain(|l| {
            let s = l.sim.route_s_m(&x);
            let gone = s >= x.routes[l.sim.route].path.length_m;
            if gone {
                tracks[l.track].exit_s = Some(t_next);
            }
            !gone
        });
        step += 1;
        if scenario.end_when_empty && live.is_empty() && fixed.is_empty() && step > 1 {
            break;
        }
    }
    let end_s = step as f64 * dt;

    let summaries: Vec<VehicleSummary> =
        tracks.iter().map(|t| t.summary(&x, end_s, v_max)).collect();
    let done: Vec<&VehicleSummary> = summaries
        .iter()
        .filter(|s| s.exit_time_s.is_some())
        .collect();
    let rms_base: Vec<&VehicleSummary> = if scenario.end_when_empty {
        summaries.iter().collect()
    } else {
        done.clone()
    };
    let system_v_rms = if rms_base.is_empty() {
        0.0
    } else {
        (rms_base.iter().map(|s| s.v_rms_mps.powi(2)).sum::<f64>() / rms_base.len() as f64).sqrt()
    };
    let deadlocks = tracks
        .iter()
        .filter(|t| t.compliant && t.longest_stop_s > DEADLOCK_S)
        .count() as u32;
    let blocked_by_adversaries = tracks
        .iter()
        .filter(|t| t.compliant && t.longest_blocked_stop_s > DEADLOCK_S)
        .count() as u32;
    let pair_summaries = pairs
        .values()
        .filter(|p| !p.relations.is_empty() && p.min_distance_m.is_finite())
        .map(|p| PairSummary {
            a: tracks[p.a].id.clone(),
            b: tracks[p.b].id.clone(),
            kind: p.kind(),
            min_distance_m: p.min_distance_m,
            min_ttc_s: p.min_ttc_s,
            pet_s: p.pet_s(),
        })
        .collect();
    let waiting = stream
        .as_ref()
        .map_or(0, |s| s.waiting.iter().map(Vec::len).sum::<usize>()) as u32;
    Ok(SimResult {
        scenario: scenario.name.clone(),
        mode: options.mode,
        seed: options.seed,
        duration_s: end_s,
        ticks,
        collisions: collisions.iter().filter(|c| c.among_compliant).count() as u32,
        collisions_with_adversaries: collisions.iter().filter(|c| !c.among_compliant).count()
            as u32,
        collision_list: collisions,
        deadlocks,
        blocked_by_adversaries,
        completed: done.len() as u32,
        emergency_stops: emergencies,
        comfort_exceedances: comfort,
        system_v_rms_mps: system_v_rms,
        throughput_vph: done.len() as f64 * 3600.0 / end_s.max(1e-9),
        waiting_to_enter: waiting,
        vehicles: summaries,
        pairs: pair_summaries,
        solve_ms: TimeSummary::of(&solve_ms),
        fallbacks,
        overrides,
        trajectory,
    })
}

/// The vehicles that wait on an adversary this tick: the adversaries themselves, and every
/// vehicle whose latest decision was overridden because of one of them or that follows one on
/// its lane, directly or through a chain of vehicles waiting in turn.
fn waiting_on_adversaries(live: &[Live]) -> std::collections::BTreeSet<&str> {
    let mut set: std::collections::BTreeSet<&str> = live
        .iter()
        .filter(|l| l.behaviour != Behaviour::Compliant)
        .map(|l| l.sim.id.as_str())
        .collect();
    if set.is_empty() {
        return set;
    }
    // Whom a vehicle waits on: the vehicles its overrides name, and its leader on the lane.
    let others = |l: &Live| -> Vec<String> {
        l.last_decision.as_ref().map_or(Vec::new(), |d| {
            d.overrides
                .iter()
                .filter_map(|r| r.other().map(str::to_string))
                .chain(d.leader.clone())
                .collect()
        })
    };
    let waits: Vec<(&str, Vec<String>)> = live
        .iter()
        .map(|l| (l.sim.id.as_str(), others(l)))
        .collect();
    loop {
        let before = set.len();
        for (id, on) in &waits {
            if !set.contains(id) && on.iter().any(|o| set.contains(o.as_str())) {
                set.insert(id);
            }
        }
        if set.len() == before {
            return set;
        }
    }
}
