//! `rsu compare`: every control mode on identical seeded demand, side by side, so that a
//! difference in throughput, delay or safety is the control's and not the traffic's. The
//! arrival stream depends only on (seed, demand) (`ArrivalStream` draws nothing from the mode),
//! and so do the drawn adversaries (`adversary::drawn`). Rows give the mean over seeds with its
//! standard error where the seeds' spread matters (throughput, mean delay) and pooled figures
//! where a run-by-run mean would hide the tail (delay p95, conflicts per 1000 vehicles, min PET).
//!
//! Because every mode meets the same traffic seed by seed, a difference between two modes is
//! judged best on the pairs: `paired` holds, for each mode against a reference mode, the mean of
//! the per-seed differences and its standard error. The seeds' own spread (a busy seed is slow
//! in every mode) drops out of that error: in random traffic it is about half of the two rows'
//! standard errors combined (docs/RESULTS.md, "Mode against mode, seed by seed").

use super::campaign::{run_job, seed_range};
use super::measures::level_of_service;
use super::pool::run_jobs;
use super::{SimOptions, SimResult};
use crate::config::{Config, ConfigError, GameMode};
use crate::engine::{efficiency_weight, Intersection};
use crate::stats::{mean_and_standard_error, Sorted};
use serde::Serialize;
use std::path::Path;

/// One comparison's set-up.
#[derive(Debug, Clone, PartialEq)]
pub struct CompareSpec {
    /// The scenario of every run (random traffic unless told).
    pub scenario: String,
    pub modes: Vec<GameMode>,
    pub demands_vph: Vec<f64>,
    /// Seeds per mode and demand: `first_seed`, `first_seed + 1`, … (`rsu compare
    /// --first-seed`), so a longer comparison can extend a shorter one on new seeds.
    pub seeds: u64,
    pub first_seed: u64,
    pub duration_s: f64,
    /// Every run over the lossy, late, noisy link (`SimOptions::with_lossy_link`).
    pub lossy: bool,
    pub threads: usize,
    /// Warm-up, adversary rate and link of every run (its mode is replaced by each of `modes`).
    pub base: SimOptions,
    /// The mode the others are paired against (`CompareSummary::paired`); none: noncooperative
    /// if it is compared, else the first of `modes`.
    pub reference: Option<GameMode>,
}

impl CompareSpec {
    /// The mode the others are paired against.
    pub fn reference_mode(&self) -> Option<GameMode> {
        self.reference.or_else(|| {
            if self.modes.contains(&GameMode::Noncooperative) {
                Some(GameMode::Noncooperative)
            } else {
                self.modes.first().copied()
            }
        })
    }
}

/// Mean delay with its standard error over seeds, and the pooled 95th percentile.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
/// None where no seed measured a delay (not a placeholder 0).
pub struct DelayRow {
    pub mean: Option<f64>,
    pub mean_se: Option<f64>,
    pub p95: Option<f64>,
    /// The longest delay of all seeds pooled (the worst-off vehicle that was measured).
    pub max: Option<f64>,
}

/// One mode at one demand, over its seeds.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CompareRow {
    pub mode: GameMode,
    pub demand_vph: f64,
    /// Runs (seeds) behind the row.
    pub seeds: usize,
    pub duration_s: f64,
    pub warmup_s: f64,
    pub lossy: bool,
    pub throughput_vph: f64,
    /// Standard error of the mean over seeds; none with a single seed.
    pub throughput_vph_se: Option<f64>,
    pub delay_s: DelayRow,
    /// Pooled mean delay of the aggressive vehicles (κ > `AGGRESSIVE_KAPPA`) that arrived after
    /// the warm-up and left; none if there were none.
    pub aggressive_delay_s: Option<f64>,
    /// The same for the conservative vehicles (κ < −`AGGRESSIVE_KAPPA`).
    pub conservative_delay_s: Option<f64>,
    /// Mean over seeds of each run's efficiency-weighted delay, the mean of k_e(κ)·delay over
    /// the vehicles `delay_s` counts: the lost time as the coalitions' order weighs it
    /// (docs/MODEL.md §8.8), where `delay_s` weighs every vehicle alike.
    pub weighted_delay_s: Option<f64>,
    /// Its standard error over seeds; none with fewer than two.
    pub weighted_delay_se_s: Option<f64>,
    pub los: Option<&'static str>,
    pub conflicts_per_1000_vehicles: f64,
    pub min_ttc_s: Option<f64>,
    pub min_pet_s: Option<f64>,
    /// The least body-based post-encroachment time (`PairSummary::pet_body_s`).
    pub min_pet_body_s: Option<f64>,
    pub emergency_stops_per_vehicle: f64,
    pub comfort_exceedances_per_vehicle: f64,
    /// Compliant vehicles that braked harder than b_safe, whoever commanded it
    /// (`SimResult::hard_brakes`), per vehicle.
    pub hard_brakes_per_vehicle: f64,
    /// Compliant vehicles off their path by more than the conflict-area margin
    /// (`SimResult::off_path`), per vehicle, and the farthest any strayed (m).
    pub off_path_per_vehicle: f64,
    pub max_offpath_m: f64,
    pub collisions: u32,
    pub collisions_with_adversaries: u32,
    pub gridlocks: u32,
    pub long_stops: u32,
    /// The longest stop of a compliant vehicle over the row's runs (s).
    pub longest_wait_s: f64,
    /// Mean over seeds of the vehicles still waiting to enter at the end.
    pub waiting_to_enter: f64,
    pub queue_length_p95_veh: f64,
    /// The worst run's 99th percentile of solve time per tick.
    pub solve_ms_p99: f64,
    /// Simulated seconds per wall second of one run, over the row's runs.
    pub sim_speed_x: f64,
}

/// One mode against the reference mode at one demand, seed by seed on identical traffic.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PairedRow {
    pub mode: GameMode,
    pub reference: GameMode,
    pub demand_vph: f64,
    /// Seeds on which both runs have a mean delay (vehicles that arrived after the warm-up and
    /// left).
    pub seeds: usize,
    /// Mean over those seeds of (the mode's mean delay − the reference's), s; negative: the mode
    /// waits less. None without such a seed.
    pub delay_diff_s: Option<f64>,
    /// Standard error of that mean; none with fewer than two seeds.
    pub delay_diff_se_s: Option<f64>,
    /// The difference as a share of the reference's mean delay over the same seeds (%).
    pub delay_diff_pct: Option<f64>,
    /// The same difference in the efficiency-weighted delay (`CompareRow::weighted_delay_s`),
    /// over the same seeds, and its standard error.
    pub weighted_delay_diff_s: Option<f64>,
    pub weighted_delay_diff_se_s: Option<f64>,
    /// Mean over every seed of (the mode's throughput − the reference's), veh/h, and its
    /// standard error.
    pub throughput_diff_vph: f64,
    pub throughput_diff_se_vph: Option<f64>,
}

/// One run of the comparison: what its row averages, seed by seed. Two comparisons of
/// different builds on the same seeds can be paired from these (docs/OUTPUTS.md).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SeedRun {
    pub mode: GameMode,
    pub demand_vph: f64,
    pub seed: u64,
    pub throughput_vph: f64,
    /// The run's mean delay of the vehicles that arrived after the warm-up and left; none if
    /// nobody did.
    pub delay_mean_s: Option<f64>,
    /// The same for the aggressive vehicles (κ > `AGGRESSIVE_KAPPA`).
    pub aggressive_delay_mean_s: Option<f64>,
    /// The same for the conservative vehicles (κ < −`AGGRESSIVE_KAPPA`).
    pub conservative_delay_mean_s: Option<f64>,
    /// The run's mean of k_e(κ)·delay over the vehicles `delay_mean_s` counts.
    pub weighted_delay_mean_s: Option<f64>,
    /// The run's longest delay of the vehicles `delay_mean_s` counts.
    pub delay_max_s: Option<f64>,
    /// Vehicles of the run (every vehicle, warm-up included, as the per-vehicle rates count).
    pub vehicles: usize,
    pub emergency_stops: u32,
    pub hard_brakes: u32,
    pub collisions: u32,
    pub gridlocks: u32,
    pub long_stops: u32,
    pub longest_wait_s: f64,
    pub min_ttc_s: Option<f64>,
    pub min_pet_s: Option<f64>,
    pub min_pet_body_s: Option<f64>,
}

/// The comparison: one row per (mode, demand), modes in the order asked, each mode paired with
/// the reference mode at each demand (none when only one mode is compared), and every run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CompareSummary {
    pub results: Vec<CompareRow>,
    pub reference: Option<GameMode>,
    pub paired: Vec<PairedRow>,
    /// Every run that finished, in job order (mode, then demand, then seed).
    pub runs: Vec<SeedRun>,
}

impl CompareSummary {
    /// Runs with a collision among compliant vehicles or a gridlock (the exit status).
    pub fn failures(&self) -> (u32, u32) {
        self.results
            .iter()
            .fold((0, 0), |(c, g), r| (c + r.collisions, g + r.gridlocks))
    }
}

/// What one run contributes to its row.
#[cfg_attr(test, derive(Default))]
struct Digest {
    throughput_vph: f64,
    delay_mean_s: Option<f64>,
    delay_max_s: Option<f64>,
    delays_s: Vec<f64>,
    aggressive_delays_s: Vec<f64>,
    conservative_delays_s: Vec<f64>,
    /// Mean of k_e(κ)·delay over the counted vehicles.
    weighted_delay_mean_s: Option<f64>,
    arrived: u32,
    waiting_after_warmup: u32,
    conflicts: u32,
    present: u32,
    vehicles: usize,
    min_ttc_s: Option<f64>,
    min_pet_s: Option<f64>,
    min_pet_body_s: Option<f64>,
    emergencies: u32,
    comfort: u32,
    hard_brakes: u32,
    off_path: u32,
    max_offpath_m: f64,
    collisions: u32,
    collisions_with_adversaries: u32,
    gridlocks: u32,
    long_stops: u32,
    longest_wait_s: f64,
    waiting_to_enter: u32,
    queue_p95_veh: f64,
    solve_ms_p99: f64,
    simulated_s: f64,
    wall_s: f64,
}

impl Digest {
    /// A finished run's contribution; its delays are those of the vehicles that arrived after
    /// the warm-up and left.
    fn of(r: &SimResult) -> Self {
        let counted = || {
            r.vehicles
                .iter()
                .filter(|v| v.exit_time_s.is_some() && v.arrival_time_s >= r.warmup_s)
        };
        let groups = ByKappa::of(counted().map(|v| (v.kappa, v.delay_s)));
        Digest {
            throughput_vph: r.throughput_vph,
            delay_mean_s: (r.delay_s.count > 0).then_some(r.delay_s.mean),
            delay_max_s: (r.delay_s.count > 0).then_some(r.delay_s.max),
            delays_s: counted().map(|v| v.delay_s).collect(),
            aggressive_delays_s: groups.aggressive_s,
            conservative_delays_s: groups.conservative_s,
            weighted_delay_mean_s: groups.weighted_mean_s,
            arrived: r.arrived_after_warmup,
            waiting_after_warmup: r.waiting_after_warmup,
            conflicts: r.conflicts,
            present: r.vehicles_after_warmup,
            vehicles: r.vehicles.len(),
            min_ttc_s: r.min_ttc_s(),
            min_pet_s: r.min_pet_s(),
            min_pet_body_s: r.min_pet_body_s(),
            emergencies: r.emergency_stops,
            comfort: r.comfort_exceedances,
            hard_brakes: r.hard_brakes,
            off_path: r.off_path,
            max_offpath_m: r.max_offpath_m,
            collisions: r.collisions,
            collisions_with_adversaries: r.collisions_with_adversaries,
            gridlocks: r.gridlocks,
            long_stops: r.long_stops,
            longest_wait_s: r.longest_wait_s,
            waiting_to_enter: r.waiting_to_enter,
            queue_p95_veh: r.queue_length_p95_veh,
            solve_ms_p99: r.solve_ms.p99,
            simulated_s: r.duration_s,
            wall_s: r.wall_s,
        }
    }
}

/// A run's delays by aggressiveness: those of the aggressive and of the conservative vehicles,
/// and the mean of k_e(κ)·delay over all of them.
struct ByKappa {
    aggressive_s: Vec<f64>,
    conservative_s: Vec<f64>,
    weighted_mean_s: Option<f64>,
}

impl ByKappa {
    /// From each counted vehicle's (κ, delay).
    fn of(counted: impl Iterator<Item = (f64, f64)>) -> Self {
        let (mut aggressive_s, mut conservative_s) = (Vec::new(), Vec::new());
        let (mut weighted_sum_s, mut n) = (0.0, 0usize);
        for (kappa, delay_s) in counted {
            if kappa > AGGRESSIVE_KAPPA {
                aggressive_s.push(delay_s);
            } else if kappa < -AGGRESSIVE_KAPPA {
                conservative_s.push(delay_s);
            }
            weighted_sum_s += efficiency_weight(kappa) * delay_s;
            n += 1;
        }
        ByKappa {
            aggressive_s,
            conservative_s,
            weighted_mean_s: (n > 0).then(|| weighted_sum_s / n as f64),
        }
    }
}

/// Vehicles above this aggressiveness count as aggressive in `CompareRow::aggressive_delay_s`,
/// and those below its negative as conservative.
pub const AGGRESSIVE_KAPPA: f64 = 0.4;

/// Runs every mode × demand × seed; `progress(done, total)` after each run.
pub fn compare(
    config: &Config,
    spec: &CompareSpec,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<CompareSummary, ConfigError> {
    let x = Intersection::from_config(config)?;
    let mut jobs: Vec<(GameMode, f64, u64)> = Vec::new();
    for &mode in &spec.modes {
        for &d in &spec.demands_vph {
            jobs.extend(seed_range(spec.first_seed, spec.seeds).map(|seed| (mode, d, seed)));
        }
    }
    let work = |&(mode, demand, seed): &(GameMode, f64, u64)| {
        let base = SimOptions {
            mode,
            ..spec.base.clone()
        };
        let job = (demand, seed, spec.lossy);
        let r = run_job(config, &x, &spec.scenario, &base, spec.duration_s, job)?;
        Ok(r.map(|r| Digest::of(&r)))
    };
    let digests = run_jobs(&jobs, spec.threads, work, progress)?;
    let runs_of = |mode: GameMode, d: f64| -> Vec<(u64, &Digest)> {
        jobs.iter()
            .zip(&digests)
            .filter(|((m, dd, _), _)| *m == mode && *dd == d)
            .filter_map(|((_, _, seed), g)| g.as_ref().map(|g| (*seed, g)))
            .collect()
    };
    let mut results = Vec::new();
    for &mode in &spec.modes {
        for &d in &spec.demands_vph {
            let runs: Vec<&Digest> = runs_of(mode, d).into_iter().map(|(_, g)| g).collect();
            results.push(row(spec, mode, d, &runs));
        }
    }
    let reference = spec.reference_mode();
    let mut paired = Vec::new();
    if let Some(reference) = reference {
        for &d in &spec.demands_vph {
            let base = runs_of(reference, d);
            for &mode in spec.modes.iter().filter(|&&m| m != reference) {
                paired.push(paired_row(mode, reference, d, &runs_of(mode, d), &base));
            }
        }
    }
    let runs = jobs
        .iter()
        .zip(&digests)
        .filter_map(|(&job, g)| g.as_ref().map(|g| seed_run(job, g)))
        .collect();
    Ok(CompareSummary {
        results,
        reference,
        paired,
        runs,
    })
}

/// One run's own figures.
fn seed_run((mode, demand_vph, seed): (GameMode, f64, u64), g: &Digest) -> SeedRun {
    SeedRun {
        mode,
        demand_vph,
        seed,
        throughput_vph: g.throughput_vph,
        delay_mean_s: g.delay_mean_s,
        aggressive_delay_mean_s: mean(&g.aggressive_delays_s),
        conservative_delay_mean_s: mean(&g.conservative_delays_s),
        weighted_delay_mean_s: g.weighted_delay_mean_s,
        delay_max_s: g.delay_max_s,
        vehicles: g.vehicles,
        emergency_stops: g.emergencies,
        hard_brakes: g.hard_brakes,
        collisions: g.collisions,
        gridlocks: g.gridlocks,
        long_stops: g.long_stops,
        longest_wait_s: g.longest_wait_s,
        min_ttc_s: g.min_ttc_s,
        min_pet_s: g.min_pet_s,
        min_pet_body_s: g.min_pet_body_s,
    }
}

/// `mode`'s runs against the reference's on the same seeds.
fn paired_row(
    mode: GameMode,
    reference: GameMode,
    demand_vph: f64,
    runs: &[(u64, &Digest)],
    base: &[(u64, &Digest)],
) -> PairedRow {
    let pairs: Vec<(&Digest, &Digest)> = runs
        .iter()
        .filter_map(|(seed, g)| base.iter().find(|(s, _)| s == seed).map(|(_, b)| (*g, *b)))
        .collect();
    let delays: Vec<(f64, f64)> = pairs
        .iter()
        .filter_map(|(g, b)| Some((g.delay_mean_s?, b.delay_mean_s?)))
        .collect();
    let diffs: Vec<f64> = delays.iter().map(|(g, b)| g - b).collect();
    let (delay_diff_s, delay_diff_se_s) = mean_and_standard_error(&diffs);
    let base_mean = delays.iter().map(|(_, b)| b).sum::<f64>() / delays.len().max(1) as f64;
    let throughput: Vec<f64> = pairs
        .iter()
        .map(|(g, b)| g.throughput_vph - b.throughput_vph)
        .collect();
    let (throughput_diff_vph, throughput_diff_se_vph) = mean_and_standard_error(&throughput);
    let weighted: Vec<f64> = pairs
        .iter()
        .filter_map(|(g, b)| Some(g.weighted_delay_mean_s? - b.weighted_delay_mean_s?))
        .collect();
    let (weighted_diff, weighted_delay_diff_se_s) = mean_and_standard_error(&weighted);
    PairedRow {
        mode,
        reference,
        demand_vph,
        seeds: delays.len(),
        delay_diff_s: (!delays.is_empty()).then_some(delay_diff_s),
        delay_diff_se_s,
        delay_diff_pct: (!delays.is_empty() && base_mean > 0.0)
            .then(|| 100.0 * delay_diff_s / base_mean),
        weighted_delay_diff_s: (!weighted.is_empty()).then_some(weighted_diff),
        weighted_delay_diff_se_s,
        throughput_diff_vph,
        throughput_diff_se_vph,
    }
}

/// The mean of `v`; none if it is empty.
fn mean(v: &[f64]) -> Option<f64> {
    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
}

/// One row from its runs.
fn row(spec: &CompareSpec, mode: GameMode, demand_vph: f64, runs: &[&Digest]) -> CompareRow {
    let sum = |f: fn(&Digest) -> u32| runs.iter().map(|g| f(g)).sum::<u32>();
    let min = |f: fn(&Digest) -> Option<f64>| runs.iter().filter_map(|g| f(g)).reduce(f64::min);
    let (throughput_vph, throughput_vph_se) =
        mean_and_standard_error(&runs.iter().map(|g| g.throughput_vph).collect::<Vec<_>>());
    let seed_means: Vec<f64> = runs.iter().filter_map(|g| g.delay_mean_s).collect();
    let (delay_mean, delay_se) = mean_and_standard_error(&seed_means);
    let pooled = Sorted::new(
        runs.iter()
            .flat_map(|g| g.delays_s.iter().copied())
            .collect(),
    );
    let aggressive: Vec<f64> = runs
        .iter()
        .flat_map(|g| g.aggressive_delays_s.iter().copied())
        .collect();
    let aggressive_delay_s = mean(&aggressive);
    let conservative: Vec<f64> = runs
        .iter()
        .flat_map(|g| g.conservative_delays_s.iter().copied())
        .collect();
    let weighted: Vec<f64> = runs
        .iter()
        .filter_map(|g| g.weighted_delay_mean_s)
        .collect();
    let (weighted_mean, weighted_delay_se_s) = mean_and_standard_error(&weighted);
    let arrived = sum(|g| g.arrived);
    let waiting = sum(|g| g.waiting_after_warmup);
    // As for one run (`steady_state`): the share of the pooled arrivals after the warm-up
    // still waiting to enter at the end.
    let share = if arrived > 0 {
        f64::from(waiting) / f64::from(arrived)
    } else {
        0.0
    };
    let los = match (seed_means.is_empty(), waiting > 0) {
        (false, _) => Some(level_of_service(mode, delay_mean, share)),
        (true, true) => Some(level_of_service(mode, f64::INFINITY, share)),
        (true, false) => None,
    };
    let vehicles = runs.iter().map(|g| g.vehicles).sum::<usize>().max(1) as f64;
    let present = sum(|g| g.present);
    let n = runs.len().max(1) as f64;
    CompareRow {
        mode,
        demand_vph,
        seeds: runs.len(),
        duration_s: spec.duration_s,
        warmup_s: spec.base.warmup_s,
        lossy: spec.lossy,
        throughput_vph,
        throughput_vph_se,
        delay_s: DelayRow {
            mean: (!seed_means.is_empty()).then_some(delay_mean),
            mean_se: delay_se,
            p95: pooled.quantile(0.95),
            max: pooled.max(),
        },
        aggressive_delay_s,
        conservative_delay_s: mean(&conservative),
        weighted_delay_s: (!weighted.is_empty()).then_some(weighted_mean),
        weighted_delay_se_s,
        los,
        conflicts_per_1000_vehicles: if present > 0 {
            1000.0 * f64::from(sum(|g| g.conflicts)) / f64::from(present)
        } else {
            0.0
        },
        min_ttc_s: min(|g| g.min_ttc_s),
        min_pet_s: min(|g| g.min_pet_s),
        min_pet_body_s: min(|g| g.min_pet_body_s),
        emergency_stops_per_vehicle: f64::from(sum(|g| g.emergencies)) / vehicles,
        comfort_exceedances_per_vehicle: f64::from(sum(|g| g.comfort)) / vehicles,
        hard_brakes_per_vehicle: f64::from(sum(|g| g.hard_brakes)) / vehicles,
        off_path_per_vehicle: f64::from(sum(|g| g.off_path)) / vehicles,
        max_offpath_m: runs.iter().map(|g| g.max_offpath_m).fold(0.0, f64::max),
        collisions: sum(|g| g.collisions),
        collisions_with_adversaries: sum(|g| g.collisions_with_adversaries),
        gridlocks: sum(|g| g.gridlocks),
        long_stops: sum(|g| g.long_stops),
        longest_wait_s: runs.iter().map(|g| g.longest_wait_s).fold(0.0, f64::max),
        waiting_to_enter: f64::from(sum(|g| g.waiting_to_enter)) / n,
        queue_length_p95_veh: runs.iter().map(|g| g.queue_p95_veh).sum::<f64>() / n,
        solve_ms_p99: runs.iter().map(|g| g.solve_ms_p99).fold(0.0, f64::max),
        sim_speed_x: runs.iter().map(|g| g.simulated_s).sum::<f64>()
            / runs.iter().map(|g| g.wall_s).sum::<f64>().max(1e-9),
    }
}

/// Why the comparison's files could not be written.
#[derive(Debug, thiserror::Error)]
pub enum CompareOutputError {
    #[error(transparent)]
    Io(#[from] std::io::Error),
    #[error("JSON: {0}")]
    Json(#[from] serde_json::Error),
    #[error("CSV: {0}")]
    Csv(#[from] csv::Error),
    #[error("plot {file}: {message}")]
    Plot { file: String, message: String },
}

/// Writes `compare.json`, `runs.csv` (one line per run), `delay.svg` (mean delay against
/// demand) and `throughput.svg` (throughput against demand), one line per mode.
pub fn write_outputs(dir: &Path, s: &CompareSummary) -> Result<(), CompareOutputError> {
    std::fs::create_dir_all(dir)?;
    std::fs::write(dir.join("compare.json"), serde_json::to_string_pretty(s)?)?;
    let mut csv = csv::Writer::from_path(dir.join("runs.csv"))?;
    for run in &s.runs {
        csv.serialize(run)?;
    }
    csv.flush()?;
    let plot = |file: &str, title: &str, ylabel: &str, f: fn(&CompareRow) -> Option<f64>| {
        let path = dir.join(file);
        plot_against_demand(&path, s, title, ylabel, f).map_err(|message| {
            CompareOutputError::Plot {
                file: path.display().to_string(),
                message,
            }
        })
    };
    plot(
        "delay.svg",
        "Mean delay against demand",
        "mean delay (s)",
        |r| r.delay_s.mean,
    )?;
    plot(
        "throughput.svg",
        "Throughput against demand",
        "throughput (veh/h)",
        |r| Some(r.throughput_vph),
    )?;
    Ok(())
}

/// One line per mode of `f` against the demand (in increasing demand; a row where `f` is
/// undefined is left out), with axis labels and a legend.
fn plot_against_demand(
    path: &Path,
    s: &CompareSummary,
    title: &str,
    ylabel: &str,
    f: fn(&CompareRow) -> Option<f64>,
) -> Result<(), String> {
    use plotters::prelude::*;
    let err = |e: &dyn std::fmt::Display| e.to_string();
    let mut modes: Vec<GameMode> = Vec::new();
    for r in &s.results {
        if !modes.contains(&r.mode) {
            modes.push(r.mode);
        }
    }
    let (x0, x1) = s
        .results
        .iter()
        .fold((f64::INFINITY, 0.0f64), |(lo, hi), r| {
            (lo.min(r.demand_vph), hi.max(r.demand_vph))
        });
    let x0 = if x0.is_finite() { x0 } else { 0.0 };
    let pad = (0.05 * (x1 - x0)).max(10.0);
    let y1 = s
        .results
        .iter()
        .filter_map(f)
        .fold(0.0f64, f64::max)
        .max(1.0)
        * 1.1;
    let root = SVGBackend::new(path, (760, 460)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 20))
        .margin(16)
        .x_label_area_size(44)
        .y_label_area_size(64)
        .build_cartesian_2d((x0 - pad)..(x1 + pad), 0.0..y1)
        .map_err(|e| err(&e))?;
    chart
        .configure_mesh()
        .x_desc("demand per approach lane (veh/h)")
        .y_desc(ylabel)
        .draw()
        .map_err(|e| err(&e))?;
    for (k, mode) in modes.iter().enumerate() {
        let colour = Palette99::pick(k).to_rgba();
        let mut points: Vec<(f64, f64)> = s
            .results
            .iter()
            .filter(|r| r.mode == *mode)
            .filter_map(|r| Some((r.demand_vph, f(r)?)))
            .collect();
        points.sort_by(|a, b| a.0.total_cmp(&b.0));
        chart
            .draw_series(LineSeries::new(points.clone(), colour.stroke_width(2)))
            .map_err(|e| err(&e))?
            .label(mode.as_str())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], colour));
        chart
            .draw_series(points.iter().map(|&p| Circle::new(p, 3, colour.filled())))
            .map_err(|e| err(&e))?;
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()
        .map_err(|e| err(&e))?;
    root.present().map_err(|e| err(&e))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn digest(throughput_vph: f64, delay_mean_s: Option<f64>) -> Digest {
        Digest {
            throughput_vph,
            delay_mean_s,
            weighted_delay_mean_s: delay_mean_s.map(|d| d / 2.0),
            ..Digest::default()
        }
    }

    #[test]
    fn delays_are_grouped_by_aggressiveness_and_weighted_by_k_e() {
        // κ = 0 has k_e = ½; ±0.4 itself belongs to neither group.
        let vehicles: [(f64, f64); 5] = [
            (0.9, 4.0),
            (0.4, 8.0),
            (0.0, 2.0),
            (-0.4, 6.0),
            (-0.7, 10.0),
        ];
        let g = ByKappa::of(vehicles.into_iter());
        assert_eq!(g.aggressive_s, vec![4.0]);
        assert_eq!(g.conservative_s, vec![10.0]);
        let expected = vehicles
            .iter()
            .map(|&(k, d): &(f64, f64)| d / (1.0 + (-2.0 * k).exp()))
            .sum::<f64>()
            / 5.0;
        let w = g.weighted_mean_s.unwrap();
        assert!((w - expected).abs() < 1e-12, "{w} against {expected}");
        // An aggressive vehicle's delay weighs more than a conservative one's of the same length.
        let a = ByKappa::of([(0.8, 5.0)].into_iter())
            .weighted_mean_s
            .unwrap();
        let c = ByKappa::of([(-0.8, 5.0)].into_iter())
            .weighted_mean_s
            .unwrap();
        assert!(a > 4.0 && c < 1.0, "{a} {c}");
        assert_eq!(ByKappa::of(std::iter::empty()).weighted_mean_s, None);
    }

    #[test]
    fn a_pair_is_matched_by_seed_and_its_error_comes_from_the_differences() {
        // The reference's seeds in another order than the mode's, one seed with no delay in the
        // mode (nobody left), and one seed the reference lacks.
        let base = [
            (2, digest(3000.0, Some(30.0))),
            (0, digest(1000.0, Some(10.0))),
            (1, digest(2000.0, Some(20.0))),
            (3, digest(4000.0, Some(40.0))),
        ];
        let runs = [
            (0, digest(1100.0, Some(9.0))),
            (1, digest(2100.0, Some(18.0))),
            (2, digest(3300.0, Some(27.0))),
            (3, digest(4000.0, None)),
            (4, digest(9999.0, Some(1.0))),
        ];
        let base: Vec<(u64, &Digest)> = base.iter().map(|(s, g)| (*s, g)).collect();
        let runs: Vec<(u64, &Digest)> = runs.iter().map(|(s, g)| (*s, g)).collect();
        let p = paired_row(
            GameMode::Grand,
            GameMode::Noncooperative,
            300.0,
            &runs,
            &base,
        );
        // Delay: seeds 0, 1, 2 (seed 3 has no delay in the mode, seed 4 no reference):
        // differences −1, −2, −3 against a reference mean of 20 s.
        assert_eq!(p.seeds, 3);
        assert!((p.delay_diff_s.unwrap() + 2.0).abs() < 1e-12, "{p:?}");
        let se = p.delay_diff_se_s.unwrap();
        assert!((se - (1.0f64 / 3.0).sqrt()).abs() < 1e-12, "{se}");
        assert!((p.delay_diff_pct.unwrap() + 10.0).abs() < 1e-9);
        // The weighted delays (half the delays here) pair on the same seeds.
        assert!(
            (p.weighted_delay_diff_s.unwrap() + 1.0).abs() < 1e-12,
            "{p:?}"
        );
        assert!((p.weighted_delay_diff_se_s.unwrap() - se / 2.0).abs() < 1e-12);
        // Throughput: every seed both have (0–3): +100, +100, +300, 0.
        assert!((p.throughput_diff_vph - 125.0).abs() < 1e-9);
        assert!(p.throughput_diff_se_vph.unwrap() > 0.0);
        // The rows' own errors would be about 5.8 s each: the pairing removes the seeds' spread.
        let (_, row_se) = mean_and_standard_error(&[10.0, 20.0, 30.0]);
        assert!(se < row_se.unwrap() / 5.0);
        // No seed with a delay on both sides: no difference, rather than a zero.
        let none = paired_row(
            GameMode::Grand,
            GameMode::Noncooperative,
            300.0,
            &runs[3..4],
            &base,
        );
        assert_eq!(
            (
                none.seeds,
                none.delay_diff_s,
                none.delay_diff_pct,
                none.weighted_delay_diff_s
            ),
            (0, None, None, None)
        );
    }

    #[test]
    fn the_reference_is_noncooperative_when_compared_else_the_first_mode() {
        let spec = |modes: Vec<GameMode>, reference| CompareSpec {
            scenario: "random".into(),
            modes,
            demands_vph: vec![150.0],
            seeds: 1,
            first_seed: 0,
            duration_s: 10.0,
            lossy: false,
            threads: 1,
            base: SimOptions::default(),
            reference,
        };
        use GameMode::*;
        assert_eq!(
            spec(vec![Fuzzy, Noncooperative, Grand], None).reference_mode(),
            Some(Noncooperative)
        );
        assert_eq!(spec(vec![Grand, Fcfs], None).reference_mode(), Some(Grand));
        assert_eq!(
            spec(vec![Grand, Fcfs], Some(Fcfs)).reference_mode(),
            Some(Fcfs)
        );
        assert_eq!(spec(vec![], None).reference_mode(), None);
    }
}
