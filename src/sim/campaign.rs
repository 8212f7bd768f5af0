//! `rsu campaign`: many seeded simulations (demands × seeds × link qualities) summarised as
//! the safety record: collisions, deadlocks, emergency stops, the distribution of minimum TTC
//! and post-encroachment time, throughput. Runs are spread over the machine's cores.

use super::scenario::build;
use super::{run, SimOptions, SimResult};
use crate::config::{Config, ConfigError};
use crate::engine::Intersection;
use serde::Serialize;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

/// One campaign's set-up.
#[derive(Debug, Clone, PartialEq)]
pub struct CampaignSpec {
    pub scenario: String,
    pub demands_vph: Vec<f64>,
    pub seeds: u64,
    pub duration_s: f64,
    /// Run every (demand, seed) once on perfect links and once on lossy ones.
    pub lossy: bool,
    pub threads: usize,
    pub base: SimOptions,
}

/// Quantiles of a sample.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Quantiles {
    pub min: f64,
    pub p01: f64,
    pub p05: f64,
    pub p50: f64,
    pub count: usize,
}

impl Quantiles {
    fn of(mut v: Vec<f64>) -> Option<Quantiles> {
        if v.is_empty() {
            return None;
        }
        v.sort_by(f64::total_cmp);
        let q = |p: f64| v[((p * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1];
        Some(Quantiles {
            min: v[0],
            p01: q(0.01),
            p05: q(0.05),
            p50: q(0.5),
            count: v.len(),
        })
    }
}

/// The summary of a campaign.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CampaignSummary {
    pub scenario: String,
    pub runs: usize,
    pub simulated_s: f64,
    pub vehicles: usize,
    pub completed: usize,
    pub collisions: u32,
    pub collisions_with_adversaries: u32,
    pub deadlocks: u32,
    pub emergency_stops: u32,
    pub comfort_exceedances: u32,
    pub throughput_vph_mean: f64,
    pub delay_s_mean: f64,
    /// Per conflicting pair: its minimum TTC, and its post-encroachment time.
    pub min_ttc_s: Option<Quantiles>,
    pub pet_s: Option<Quantiles>,
    pub solve_ms_p99_max: f64,
    /// (demand, seed, lossy) of runs with a collision or deadlock among compliant vehicles.
    pub failures: Vec<(f64, u64, bool)>,
}

/// One run of a campaign: (demand, seed, lossy).
type Job = (f64, u64, bool);

/// Runs a campaign; `progress(done, total)` after each run.
pub fn campaign(
    config: &Config,
    spec: &CampaignSpec,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<CampaignSummary, ConfigError> {
    let x = Intersection::from_config(config)?;
    let mut jobs: Vec<Job> = Vec::new();
    for &d in &spec.demands_vph {
        for seed in 0..spec.seeds {
            jobs.push((d, seed, false));
            if spec.lossy {
                jobs.push((d, seed, true));
            }
        }
    }
    let next = AtomicUsize::new(0);
    let done = AtomicUsize::new(0);
    let results: Mutex<Vec<(Job, SimResult)>> = Mutex::new(Vec::new());
    let error: Mutex<Option<ConfigError>> = Mutex::new(None);
    std::thread::scope(|s| {
        for _ in 0..spec.threads.max(1) {
            s.spawn(|| loop {
                let k = next.fetch_add(1, Ordering::SeqCst);
                let Some(&(demand, seed, lossy)) = jobs.get(k) else {
                    break;
                };
                let Some(sc) = build(&spec.scenario, &x, Some(demand), seed) else {
                    break;
                };
                let mut options = SimOptions {
                    seed,
                    duration_s: Some(spec.duration_s),
                    ..spec.base.clone()
                };
                if lossy {
                    options.report_latency_s = options.report_latency_s.max(0.05);
                    options.decision_latency_s = options.decision_latency_s.max(0.03);
                    options.report_loss = options.report_loss.max(0.1);
                    options.decision_loss = options.decision_loss.max(0.1);
                    options.position_noise_m = options.position_noise_m.max(0.05);
                }
                match run(config, &sc, &options, &mut |_, _, _| {}) {
                    Ok(r) => results
                        .lock()
                        .expect("no poisoned lock")
                        .push(((demand, seed, lossy), r)),
                    Err(e) => {
                        *error.lock().expect("no poisoned lock") = Some(e);
                        break;
                    }
                }
                progress(done.fetch_add(1, Ordering::SeqCst) + 1, jobs.len());
            });
        }
    });
    if let Some(e) = error.into_inner().expect("no poisoned lock") {
        return Err(e);
    }
    let mut results = results.into_inner().expect("no poisoned lock");
    results.sort_by(|a, b| {
        a.0 .0
            .total_cmp(&b.0 .0)
            .then(a.0 .1.cmp(&b.0 .1))
            .then(a.0 .2.cmp(&b.0 .2))
    });
    let mut ttc = Vec::new();
    let mut pet = Vec::new();
    let mut delays = Vec::new();
    let mut sum = CampaignSummary {
        scenario: spec.scenario.clone(),
        runs: results.len(),
        simulated_s: 0.0,
        vehicles: 0,
        completed: 0,
        collisions: 0,
        collisions_with_adversaries: 0,
        deadlocks: 0,
        emergency_stops: 0,
        comfort_exceedances: 0,
        throughput_vph_mean: 0.0,
        delay_s_mean: 0.0,
        min_ttc_s: None,
        pet_s: None,
        solve_ms_p99_max: 0.0,
        failures: Vec::new(),
    };
    for (job, r) in &results {
        sum.simulated_s += r.duration_s;
        sum.vehicles += r.vehicles.len();
        sum.completed += r.completed as usize;
        sum.collisions += r.collisions;
        sum.collisions_with_adversaries += r.collisions_with_adversaries;
        sum.deadlocks += r.deadlocks;
        sum.emergency_stops += r.emergency_stops;
        sum.comfort_exceedances += r.comfort_exceedances;
        sum.throughput_vph_mean += r.throughput_vph;
        sum.solve_ms_p99_max = sum.solve_ms_p99_max.max(r.solve_ms.p99);
        if r.collisions > 0 || r.deadlocks > 0 {
            sum.failures.push(*job);
        }
        ttc.extend(r.pairs.iter().filter_map(|p| p.min_ttc_s));
        pet.extend(r.pairs.iter().filter_map(|p| p.pet_s));
        delays.extend(
            r.vehicles
                .iter()
                .filter(|v| v.exit_time_s.is_some())
                .map(|v| v.delay_s),
        );
    }
    if !results.is_empty() {
        sum.throughput_vph_mean /= results.len() as f64;
    }
    if !delays.is_empty() {
        sum.delay_s_mean = delays.iter().sum::<f64>() / delays.len() as f64;
    }
    sum.min_ttc_s = Quantiles::of(ttc);
    sum.pet_s = Quantiles::of(pet);
    Ok(sum)
}
