//! `rsu campaign`: many seeded simulations (demands × seeds × link qualities) summarised as
//! the safety record: collisions, gridlocks, long stops, emergency stops, conflicts and the
//! distribution of minimum TTC and post-encroachment time, steady-state throughput and delay.
//! Runs are spread over the machine's cores (`pool`).

use super::measures::PairSummary;
use super::pool::run_jobs;
use super::scenario::build;
use super::{run, SimOptions, SimResult};
use crate::config::{Config, ConfigError};
use crate::engine::Intersection;
use crate::stats::{LowQuantiles, Spread};
use serde::Serialize;
use std::collections::BTreeSet;

/// One campaign's set-up.
#[derive(Debug, Clone, PartialEq)]
pub struct CampaignSpec {
    pub scenario: String,
    pub demands_vph: Vec<f64>,
    /// Seeds per demand: `first_seed`, `first_seed + 1`, … (`rsu campaign --first-seed`).
    pub seeds: u64,
    pub first_seed: u64,
    pub duration_s: f64,
    /// Run every (demand, seed) once on perfect links and once on lossy ones.
    pub lossy: bool,
    pub threads: usize,
    /// Mode, warm-up, adversary rate and link of every run.
    pub base: SimOptions,
}

/// The seeds `first`, `first + 1`, … of a run of `n` (`--first-seed`, `--seeds`).
pub(crate) fn seed_range(first: u64, n: u64) -> std::ops::Range<u64> {
    first..first.saturating_add(n)
}

/// The summary of a campaign.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CampaignSummary {
    pub scenario: String,
    pub runs: usize,
    pub warmup_s: f64,
    pub simulated_s: f64,
    pub vehicles: usize,
    pub completed: usize,
    pub collisions: u32,
    pub collisions_with_adversaries: u32,
    pub gridlocks: u32,
    /// Of `gridlocks`, circular waits; and the ticks of any run at which compliant vehicles
    /// waited on each other round a cycle with no obstacle on it
    /// (`SimResult::wait_cycle_ticks`).
    pub circular_waits: u32,
    pub wait_cycle_ticks: u32,
    pub long_stops: u32,
    pub longest_wait_s: f64,
    pub emergency_stops: u32,
    pub comfort_exceedances: u32,
    pub emergency_stops_per_vehicle: f64,
    /// Compliant vehicles that braked harder than b_safe, whoever commanded it
    /// (`SimResult::hard_brakes`), and per vehicle.
    pub hard_brakes: u32,
    pub hard_brakes_per_vehicle: f64,
    /// Compliant vehicles off their path by more than the conflict-area margin
    /// (`SimResult::off_path`), and the farthest any strayed (m).
    pub off_path: u32,
    pub max_offpath_m: f64,
    pub conflicts: u32,
    pub conflicts_per_1000_vehicles: f64,
    pub throughput_vph_mean: f64,
    /// Delay of every vehicle of every run that arrived after the warm-up and left.
    pub delay_s: Spread,
    /// Per conflicting pair of compliant vehicles (an adversary's pairs are left out, as its
    /// collisions are): its minimum TTC, and its post-encroachment time.
    pub min_ttc_s: Option<LowQuantiles>,
    pub pet_s: Option<LowQuantiles>,
    /// And its body-based post-encroachment time (`PairSummary::pet_body_s`).
    pub pet_body_s: Option<LowQuantiles>,
    pub solve_ms_p99_max: f64,
    /// Simulated seconds per wall second of one run, over all runs (per worker thread).
    pub sim_speed_x: f64,
    /// (demand, seed, lossy) of runs with a collision among compliant vehicles or a gridlock.
    pub failures: Vec<(f64, u64, bool)>,
    /// The run that holds each extreme of the record, to replay it with `rsu sim`.
    pub worst: WorstRuns,
}

/// For each extreme of a campaign's record, the run it came from (the first in job order
/// where runs tie). None where no run had the measure.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct WorstRuns {
    /// The compliant vehicle farthest off its path (m).
    pub farthest_off_path: Option<WorstRun>,
    /// The lowest minimum TTC of a compliant pair (s).
    pub lowest_ttc: Option<WorstRun>,
    /// The lowest post-encroachment time of a compliant pair (s).
    pub lowest_pet: Option<WorstRun>,
    /// The lowest body-based post-encroachment time of a compliant pair (s).
    pub lowest_pet_body: Option<WorstRun>,
    /// The most emergency stops in one run.
    pub most_emergency_stops: Option<WorstRun>,
    /// The longest stop of a compliant vehicle not waiting on an adversary (s).
    pub longest_wait: Option<WorstRun>,
    /// The most ticks with a wait cycle in one run.
    pub most_wait_cycle_ticks: Option<WorstRun>,
}

/// One run of a campaign and its value of a measure.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct WorstRun {
    pub demand_vph: f64,
    pub seed: u64,
    pub lossy: bool,
    pub value: f64,
}

impl WorstRuns {
    /// Keeps `job` where its `value` is beyond the one held (`higher`: larger is worse).
    fn offer(slot: &mut Option<WorstRun>, job: Job, value: Option<f64>, higher: bool) {
        let Some(value) = value else { return };
        let beyond = slot.is_none_or(|w| {
            if higher {
                value > w.value
            } else {
                value < w.value
            }
        });
        if beyond {
            let (demand_vph, seed, lossy) = job;
            *slot = Some(WorstRun {
                demand_vph,
                seed,
                lossy,
                value,
            });
        }
    }
}

/// One run of a campaign: (demand, seed, lossy).
type Job = (f64, u64, bool);

/// Runs one job of a scenario: the seeded demand, on a perfect or a lossy link.
pub(crate) fn run_job(
    config: &Config,
    x: &Intersection,
    scenario: &str,
    base: &SimOptions,
    duration_s: f64,
    (demand, seed, lossy): Job,
) -> Result<Option<SimResult>, ConfigError> {
    let Some(sc) = build(scenario, x, Some(demand), seed) else {
        return Ok(None);
    };
    let options = SimOptions {
        seed,
        duration_s: Some(duration_s),
        ..base.clone()
    };
    let options = if lossy {
        options.with_lossy_link()
    } else {
        options
    };
    run(config, &sc, &options, &mut |_, _, _| {}).map(Some)
}

/// Runs a campaign; `progress(done, total)` after each run.
pub fn campaign(
    config: &Config,
    spec: &CampaignSpec,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<CampaignSummary, ConfigError> {
    let x = Intersection::from_config(config)?;
    let mut jobs: Vec<Job> = Vec::new();
    for &d in &spec.demands_vph {
        for seed in seed_range(spec.first_seed, spec.seeds) {
            jobs.push((d, seed, false));
            if spec.lossy {
                jobs.push((d, seed, true));
            }
        }
    }
    let work = |&job: &Job| {
        run_job(config, &x, &spec.scenario, &spec.base, spec.duration_s, job)
            .map(|r| r.map(|r| (job, r)))
    };
    let results: Vec<(Job, SimResult)> = run_jobs(&jobs, spec.threads, work, progress)?
        .into_iter()
        .flatten()
        .collect();
    Ok(summarise(spec, &results))
}

/// The campaign's record from its runs (in job order).
fn summarise(spec: &CampaignSpec, results: &[(Job, SimResult)]) -> CampaignSummary {
    let mut ttc = Vec::new();
    let mut pet = Vec::new();
    let mut pet_body = Vec::new();
    let mut delays = Vec::new();
    let mut sum = empty_summary(spec, results.len());
    let (mut wall_s, mut present) = (0.0, 0u32);
    for (job, r) in results {
        add_totals(&mut sum, r);
        wall_s += r.wall_s;
        present += r.vehicles_after_warmup;
        if r.collisions > 0 || r.gridlocks > 0 {
            sum.failures.push(*job);
        }
        let compliant = compliant_pairs(r);
        offer_extremes(&mut sum.worst, *job, r, &compliant);
        ttc.extend(compliant.iter().filter_map(|p| p.min_ttc_s));
        pet.extend(compliant.iter().filter_map(|p| p.pet_s));
        pet_body.extend(compliant.iter().filter_map(|p| p.pet_body_s));
        delays.extend(
            r.vehicles
                .iter()
                .filter(|v| v.exit_time_s.is_some() && v.arrival_time_s >= r.warmup_s)
                .map(|v| v.delay_s),
        );
    }
    if !results.is_empty() {
        sum.throughput_vph_mean /= results.len() as f64;
    }
    sum.emergency_stops_per_vehicle = f64::from(sum.emergency_stops) / (sum.vehicles.max(1) as f64);
    sum.hard_brakes_per_vehicle = f64::from(sum.hard_brakes) / (sum.vehicles.max(1) as f64);
    if present > 0 {
        sum.conflicts_per_1000_vehicles = 1000.0 * f64::from(sum.conflicts) / f64::from(present);
    }
    sum.sim_speed_x = sum.simulated_s / f64::max(wall_s, 1e-9);
    sum.delay_s = Spread::of(delays);
    sum.min_ttc_s = LowQuantiles::of(ttc);
    sum.pet_s = LowQuantiles::of(pet);
    sum.pet_body_s = LowQuantiles::of(pet_body);
    sum
}

/// A summary of `runs` runs before any is added.
fn empty_summary(spec: &CampaignSpec, runs: usize) -> CampaignSummary {
    CampaignSummary {
        scenario: spec.scenario.clone(),
        runs,
        warmup_s: spec.base.warmup_s,
        simulated_s: 0.0,
        vehicles: 0,
        completed: 0,
        collisions: 0,
        collisions_with_adversaries: 0,
        gridlocks: 0,
        circular_waits: 0,
        wait_cycle_ticks: 0,
        long_stops: 0,
        longest_wait_s: 0.0,
        emergency_stops: 0,
        comfort_exceedances: 0,
        emergency_stops_per_vehicle: 0.0,
        hard_brakes: 0,
        hard_brakes_per_vehicle: 0.0,
        off_path: 0,
        max_offpath_m: 0.0,
        conflicts: 0,
        conflicts_per_1000_vehicles: 0.0,
        throughput_vph_mean: 0.0,
        delay_s: Spread::of(Vec::new()),
        min_ttc_s: None,
        pet_s: None,
        pet_body_s: None,
        solve_ms_p99_max: 0.0,
        sim_speed_x: 0.0,
        failures: Vec::new(),
        worst: WorstRuns::default(),
    }
}

/// Adds one run's counts, sums and maxima (the rates are taken once every run is in).
fn add_totals(sum: &mut CampaignSummary, r: &SimResult) {
    sum.simulated_s += r.duration_s;
    sum.vehicles += r.vehicles.len();
    sum.completed += r.completed as usize;
    sum.collisions += r.collisions;
    sum.collisions_with_adversaries += r.collisions_with_adversaries;
    sum.gridlocks += r.gridlocks;
    sum.circular_waits += r.circular_waits;
    sum.wait_cycle_ticks += r.wait_cycle_ticks;
    sum.long_stops += r.long_stops;
    sum.longest_wait_s = sum.longest_wait_s.max(r.longest_wait_s);
    sum.emergency_stops += r.emergency_stops;
    sum.comfort_exceedances += r.comfort_exceedances;
    sum.hard_brakes += r.hard_brakes;
    sum.off_path += r.off_path;
    sum.max_offpath_m = sum.max_offpath_m.max(r.max_offpath_m);
    sum.conflicts += r.conflicts;
    sum.throughput_vph_mean += r.throughput_vph;
    sum.solve_ms_p99_max = sum.solve_ms_p99_max.max(r.solve_ms.p99);
}

/// Offers run `job`'s extremes to the campaign's worst runs.
fn offer_extremes(worst: &mut WorstRuns, job: Job, r: &SimResult, compliant: &[&PairSummary]) {
    let lowest =
        |f: fn(&PairSummary) -> Option<f64>| compliant.iter().filter_map(|p| f(p)).reduce(f64::min);
    let off = (r.max_offpath_m > 0.0).then_some(r.max_offpath_m);
    WorstRuns::offer(&mut worst.farthest_off_path, job, off, true);
    WorstRuns::offer(&mut worst.lowest_ttc, job, lowest(|p| p.min_ttc_s), false);
    WorstRuns::offer(&mut worst.lowest_pet, job, lowest(|p| p.pet_s), false);
    let pet_body = lowest(|p| p.pet_body_s);
    WorstRuns::offer(&mut worst.lowest_pet_body, job, pet_body, false);
    let stops = (r.emergency_stops > 0).then_some(f64::from(r.emergency_stops));
    WorstRuns::offer(&mut worst.most_emergency_stops, job, stops, true);
    let wait = (r.longest_wait_s > 0.0).then_some(r.longest_wait_s);
    WorstRuns::offer(&mut worst.longest_wait, job, wait, true);
    let cycles = (r.wait_cycle_ticks > 0).then_some(f64::from(r.wait_cycle_ticks));
    WorstRuns::offer(&mut worst.most_wait_cycle_ticks, job, cycles, true);
}

/// The pairs of `r` in which both vehicles are compliant: the safety record is about them, as
/// its collision count is (an adversary that ignores its decisions can drive into anyone).
fn compliant_pairs(r: &SimResult) -> Vec<&PairSummary> {
    let adversaries: BTreeSet<&str> = r
        .vehicles
        .iter()
        .filter(|v| !v.compliant)
        .map(|v| v.id.as_str())
        .collect();
    r.pairs
        .iter()
        .filter(|p| !adversaries.contains(p.a.as_str()) && !adversaries.contains(p.b.as_str()))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::arrivals::Behaviour;

    #[test]
    fn an_adversarys_pairs_are_left_out_of_the_safety_record() {
        let cfg = Config::default();
        let x = Intersection::from_config(&cfg).unwrap();
        let sc = build("paper-case3", &x, None, 0).unwrap();
        let options = SimOptions {
            adversaries: vec![("V1".to_string(), Behaviour::IgnoresDecisions)],
            ..Default::default()
        };
        let r = run(&cfg, &sc, &options, &mut |_, _, _| {}).unwrap();
        let with_v1 = r
            .pairs
            .iter()
            .filter(|p| p.a == "V1" || p.b == "V1")
            .count();
        assert!(with_v1 > 0, "V1 has conflicting pairs");
        let kept = compliant_pairs(&r);
        assert!(kept.iter().all(|p| p.a != "V1" && p.b != "V1"));
        assert_eq!(kept.len() + with_v1, r.pairs.len());
    }

    /// The worst runs a campaign names hold its extremes, and replaying one alone gives the
    /// same value (so a user can reproduce it with `rsu sim`).
    #[test]
    fn the_worst_runs_hold_the_extremes_and_replay_alone() {
        let cfg = Config::default();
        let spec = CampaignSpec {
            scenario: "random".into(),
            demands_vph: vec![300.0],
            seeds: 2,
            first_seed: 0,
            duration_s: 15.0,
            lossy: true,
            threads: 1,
            base: SimOptions::default(),
        };
        let sum = campaign(&cfg, &spec, &|_, _| {}).unwrap();
        assert_eq!(sum.runs, 4);
        let pet = sum.worst.lowest_pet.expect("conflicting pairs in 4 runs");
        assert_eq!(Some(pet.value), sum.pet_s.map(|q| q.min));
        let ttc = sum.worst.lowest_ttc.expect("pairs with a TTC in 4 runs");
        assert_eq!(Some(ttc.value), sum.min_ttc_s.map(|q| q.min));
        let body = sum
            .worst
            .lowest_pet_body
            .expect("overlapping bodies in 4 runs");
        assert_eq!(Some(body.value), sum.pet_body_s.map(|q| q.min));
        let off = sum
            .worst
            .farthest_off_path
            .expect("vehicles deviate a little");
        assert_eq!(off.value, sum.max_offpath_m);
        // (In runs this short nobody may stop: then no run holds it, and the record is 0.)
        let wait = sum.worst.longest_wait.map_or(0.0, |w| w.value);
        assert_eq!(wait, sum.longest_wait_s);
        let x = Intersection::from_config(&cfg).unwrap();
        let replay = |w: &WorstRun| {
            run_job(
                &cfg,
                &x,
                "random",
                &spec.base,
                spec.duration_s,
                (w.demand_vph, w.seed, w.lossy),
            )
            .unwrap()
            .unwrap()
        };
        let lowest = |r: &SimResult, f: fn(&PairSummary) -> Option<f64>| {
            compliant_pairs(r)
                .iter()
                .filter_map(|p| f(p))
                .reduce(f64::min)
        };
        assert_eq!(lowest(&replay(&pet), |p| p.pet_s), Some(pet.value));
        assert_eq!(lowest(&replay(&body), |p| p.pet_body_s), Some(body.value));
        // A campaign of that seed alone (`first_seed`) names the same run.
        let alone = CampaignSpec {
            seeds: 1,
            first_seed: pet.seed,
            ..spec.clone()
        };
        let sum = campaign(&cfg, &alone, &|_, _| {}).unwrap();
        assert_eq!(sum.runs, 2);
        assert_eq!(sum.worst.lowest_pet, Some(pet));
    }
}
