//! The fixed-tick loop (docs/MODEL.md §7): every `tick.period_ms` it snapshots the latest accepted
//! reports, runs the engine on its own thread under a wall-clock [`DeadlineBudget`], and
//! publishes one decision per vehicle.
//!
//! The loop runs on `tokio::time::interval` with `MissedTickBehavior::Skip`: a late tick is
//! counted (overrun) and the instants it missed are skipped, never run in a burst to catch up,
//! and the schedule does not drift. The engine never runs on the async worker threads: it lives
//! on a dedicated thread (`rsu-engine`) that owns it, one job per tick. On shutdown the tick in
//! progress finishes and is published before the loop ends.
//!
//! After publishing, the tick's snapshot and output are moved (not copied) into the flight
//! recorder's bounded queue (`crate::recorder`, `[recorder]`); serialising and writing happen on
//! the recorder's own thread, and a full queue drops the record and counts it, so recording
//! never delays a tick.

use super::state::{now_ms, Shared};
use super::wire::MonitorFrame;
use crate::config::GameMode;
use crate::engine::{Budget, Engine, Snapshot, SnapshotError, SolveStatus, TickOutput, TickReport};
use crate::recorder::{Recorder, Source, TickEntry};
use crate::stats::TimeSummary;
use axum::extract::ws::Utf8Bytes;
use std::sync::mpsc;
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::sync::oneshot;
use tokio::time::MissedTickBehavior;
use tracing::{error, warn};

/// Stops the solver at a wall-clock instant. The clock is read here, in the server; the engine
/// only asks the budget.
#[derive(Debug, Clone, Copy)]
pub struct DeadlineBudget {
    pub deadline: Instant,
}

impl Budget for DeadlineBudget {
    fn exhausted(&mut self) -> bool {
        Instant::now() >= self.deadline
    }
    fn past_deadline(&mut self) -> bool {
        self.exhausted()
    }
}

struct Job {
    snapshot: Snapshot,
    mode: Option<GameMode>,
    budget: Duration,
    reply: oneshot::Sender<Done>,
}

struct Done {
    snapshot: Snapshot,
    output: Result<TickOutput, String>,
    mode: GameMode,
    solve: Duration,
    /// The engine was rebuilt after this job (a caught panic).
    reset: bool,
}

/// The engine's thread: one job at a time until the job channel closes. A panic inside a step
/// (a bug, never expected) is caught, reported as that tick's error, and the engine is rebuilt
/// from its configuration so the next tick starts clean.
fn engine_thread(mut engine: Engine, jobs: mpsc::Receiver<Job>) {
    let config = engine.config().clone();
    while let Ok(job) = jobs.recv() {
        if let Some(m) = job.mode {
            if let Err(e) = engine.set_mode(m) {
                tracing::warn!(error = %e, "mode change refused");
            }
        }
        let start = Instant::now();
        let mut budget = DeadlineBudget {
            deadline: start + job.budget,
        };
        let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            engine.step(&job.snapshot, &mut budget)
        }));
        let solve = start.elapsed();
        let mut reset = false;
        let output = match result {
            Ok(Ok(out)) => Ok(out),
            Ok(Err(e)) => Err(snapshot_error(&e)),
            Err(_) => {
                let mode = engine.mode();
                let mut c = config.clone();
                c.game.mode = mode;
                if let Ok(fresh) = Engine::new(c) {
                    engine = fresh;
                    reset = true;
                }
                Err("the engine panicked; its state was reset".to_string())
            }
        };
        let _ = job.reply.send(Done {
            snapshot: job.snapshot,
            output,
            mode: engine.mode(),
            solve,
            reset,
        });
    }
}

fn snapshot_error(e: &SnapshotError) -> String {
    format!("the engine refused the snapshot: {e}")
}

/// Runs ticks until `shared.shutdown` is cancelled; returns after the last tick is published
/// and the engine thread has ended.
pub async fn run(shared: Arc<Shared>, engine: Engine) {
    let (jobs_tx, jobs_rx) = mpsc::sync_channel::<Job>(1);
    let thread = match std::thread::Builder::new()
        .name("rsu-engine".into())
        .spawn(move || engine_thread(engine, jobs_rx))
    {
        Ok(t) => t,
        Err(e) => {
            error!(error = %e, "cannot start the engine thread");
            shared.shutdown.cancel();
            return;
        }
    };
    let cfg = shared.config.clone();
    let pace = Pace {
        period: Duration::from_millis(u64::from(cfg.tick.period_ms)),
        budget: Duration::from_millis(u64::from(cfg.server.tick_budget_ms(&cfg.tick))),
        window: cfg.server.status_window_ticks as usize,
    };
    let mut interval = tokio::time::interval(pace.period);
    interval.set_missed_tick_behavior(MissedTickBehavior::Skip);
    let mut last_at: Option<tokio::time::Instant> = None;
    let mut tick = 0u64;
    let recorder = start_recorder(&shared);
    shared.set_recorder(recorder.clone());
    loop {
        let at = tokio::select! {
            biased;
            _ = shared.shutdown.cancelled() => break,
            at = interval.tick() => at,
        };
        if let Some(prev) = last_at {
            count_skipped(&shared, at - prev, pace.period);
        }
        last_at = Some(at);
        tick += 1;
        if !one_tick(&shared, &jobs_tx, recorder.as_ref(), tick, pace).await {
            shared.shutdown.cancel();
            break;
        }
    }
    drop(jobs_tx);
    // The shared handle goes first: the writer ends when the last handle is dropped.
    shared.set_recorder(None);
    if let Some(r) = recorder {
        close_recorder(r).await;
    }
    let _ = tokio::task::spawn_blocking(move || thread.join()).await;
}

/// The loop's timing: its period, the engine's wall-clock budget per tick, and the window of
/// ticks the status's percentiles cover.
#[derive(Debug, Clone, Copy)]
struct Pace {
    period: Duration,
    budget: Duration,
    window: usize,
}

/// One tick: snapshot, solve on the engine's thread, publish, report to the monitors, count,
/// and hand to the recorder. False when the engine's thread is gone (the loop stops).
async fn one_tick(
    shared: &Shared,
    jobs: &mpsc::SyncSender<Job>,
    recorder: Option<&Recorder>,
    tick: u64,
    pace: Pace,
) -> bool {
    let started = Instant::now();
    let (snapshot, refs) = shared.take_snapshot(tick, now_ms());
    let mode_request = shared.take_mode_request();
    let Some(done) = solve_on_engine(jobs, snapshot, mode_request, pace.budget).await else {
        return false;
    };
    let Done {
        snapshot,
        output,
        mode,
        solve,
        reset,
    } = done;
    shared.set_mode_in_force(mode);
    let issued_at_ms = now_ms();
    let msgs = match &output {
        Ok(out) => shared.publish(tick, issued_at_ms, mode, &out.decisions, &snapshot, &refs),
        Err(e) => {
            count_failed_tick(shared, tick, e);
            Vec::new()
        }
    };
    broadcast_frame(
        shared,
        tick,
        issued_at_ms,
        mode,
        solve,
        &snapshot,
        &msgs,
        &output,
    );
    if let Ok(out) = &output {
        let facts = TickFacts::of(out, solve, started.elapsed(), pace.period);
        record_status(shared, out, &facts, pace.window);
        record_metrics(shared, out, &facts, msgs.len());
    }
    let entry = TickEntry {
        tick,
        at_ms: issued_at_ms,
        mode_request,
        mode,
        solve_ms: solve.as_secs_f64() * 1e3,
        engine_reset: reset,
        snapshot,
        result: output,
    };
    record_tick(shared, recorder, entry);
    true
}

/// Counts the ticks the interval skipped between two ticks `since` apart.
fn count_skipped(shared: &Shared, since: Duration, period: Duration) {
    let missed = (since.as_nanos() / period.as_nanos()).saturating_sub(1) as u64;
    if missed > 0 {
        shared.metrics.count("rsu_ticks_skipped_total", missed);
        shared.update_status(|s| s.skipped += missed);
    }
}

/// Hands one tick to the engine's thread and waits for its answer; None (logged) when the
/// thread is gone, which stops the tick loop.
async fn solve_on_engine(
    jobs: &mpsc::SyncSender<Job>,
    snapshot: Snapshot,
    mode: Option<GameMode>,
    budget: Duration,
) -> Option<Done> {
    let (reply, answer) = oneshot::channel();
    let job = Job {
        snapshot,
        mode,
        budget,
        reply,
    };
    // The previous job has always been answered, so the channel has room.
    if jobs.try_send(job).is_err() {
        error!("the engine thread is gone; stopping the tick loop");
        return None;
    }
    // Not raced against shutdown: the tick in progress is finished and published.
    match answer.await {
        Ok(done) => Some(done),
        Err(_) => {
            error!("the engine thread ended during a tick; stopping the tick loop");
            None
        }
    }
}

/// A tick whose step failed: no decisions, counted and logged.
fn count_failed_tick(shared: &Shared, tick: u64, e: &str) {
    warn!(tick, error = %e, "tick without decisions");
    shared.metrics.count("rsu_tick_errors_total", 1);
    shared.update_status(|s| {
        s.errors += 1;
        s.failing_ticks += 1;
        s.last_tick_done = Some(Instant::now());
    });
}

/// Writes what the recorder has queued (bounded by recorder.queue_records) before the
/// daemon ends.
async fn close_recorder(r: Recorder) {
    match tokio::task::spawn_blocking(move || r.finish()).await {
        Ok(Ok(s)) => tracing::info!(
            records = s.records,
            bytes = s.bytes,
            dropped = s.dropped,
            "recorder closed"
        ),
        Ok(Err(e)) => error!(error = %e, "recorder"),
        Err(e) => error!(error = %e, "recorder thread"),
    }
}

/// Sends the tick's frame to the monitor sockets (serialised once, only if someone listens):
/// the decisions sent and the solver's report, or the step's error.
#[allow(clippy::too_many_arguments)]
fn broadcast_frame(
    shared: &Shared,
    tick: u64,
    issued_at_ms: u64,
    mode: GameMode,
    solve: Duration,
    snapshot: &Snapshot,
    decisions: &[super::wire::DecisionMsg],
    output: &Result<TickOutput, String>,
) {
    if shared.monitor_tx.receiver_count() == 0 {
        return;
    }
    let frame = MonitorFrame {
        type_: "tick",
        tick,
        issued_at_ms,
        mode,
        solve_ms: solve.as_secs_f64() * 1e3,
        snapshot,
        decisions,
        report: output.as_ref().ok().map(|out| &out.report),
        error: output.as_ref().err().cloned(),
    };
    let _ = shared
        .monitor_tx
        .send(Utf8Bytes::from(super::wire::text(&frame)));
}

/// What the status and the metrics both report of a finished tick, taken once.
struct TickFacts {
    /// Vehicles per class (RV, PV, OV) among the tick's decisions.
    classes: [u32; 3],
    /// Stale vehicles among them.
    stale: u32,
    solve: Duration,
    /// The whole tick, snapshot to publication.
    took: Duration,
    /// The tick took longer than its period.
    overrun: bool,
    /// The engine ran out of its wall-clock budget.
    exhausted: bool,
}

impl TickFacts {
    fn of(out: &TickOutput, solve: Duration, took: Duration, period: Duration) -> Self {
        let mut classes = [0u32; 3];
        let mut stale = 0u32;
        for d in &out.decisions {
            classes[d.class as usize] += 1;
            stale += u32::from(d.stale);
        }
        TickFacts {
            classes,
            stale,
            solve,
            took,
            overrun: took > period,
            exhausted: out.report.status == SolveStatus::BudgetExhausted,
        }
    }
}

/// The status (`GET /v1/status`) after a finished tick; its percentiles cover the last
/// `window` ticks.
fn record_status(shared: &Shared, out: &TickOutput, f: &TickFacts, window: usize) {
    let r = &out.report;
    shared.update_status(|s| {
        s.ticks_run += 1;
        s.failing_ticks = 0;
        s.isolated += u64::from(r.isolated);
        s.overruns += u64::from(f.overrun);
        s.budget_exhausted += u64::from(f.exhausted);
        s.last_tick_done = Some(Instant::now());
        for (q, v) in [(&mut s.solve_ms, f.solve), (&mut s.tick_ms, f.took)] {
            if q.len() >= window {
                q.pop_front();
            }
            q.push_back(v.as_secs_f64() * 1e3);
        }
        s.fallbacks_p_zero += u64::from(r.fallbacks.p_zero);
        s.fallbacks_noncooperative += u64::from(r.fallbacks.noncooperative);
        s.fallbacks_safe_stop += u64::from(r.fallbacks.safe_stop);
        s.class_counts = f.classes;
        s.stale = f.stale;
    });
}

/// The Prometheus metrics (`GET /metrics`) of a finished tick that sent `sent` decisions.
fn record_metrics(shared: &Shared, out: &TickOutput, f: &TickFacts, sent: usize) {
    let r = &out.report;
    shared.metrics.with(|| {
        use metrics::{counter, gauge, histogram};
        counter!("rsu_ticks_total").increment(1);
        if r.isolated > 0 {
            counter!("rsu_isolated_vehicles_total").increment(u64::from(r.isolated));
        }
        if f.overrun {
            counter!("rsu_tick_overruns_total").increment(1);
        }
        if f.exhausted {
            counter!("rsu_solver_budget_exhausted_total").increment(1);
        }
        histogram!("rsu_tick_duration_seconds").record(f.took.as_secs_f64());
        histogram!("rsu_solve_duration_seconds").record(f.solve.as_secs_f64());
        for (k, name) in ["RV", "PV", "OV"].into_iter().enumerate() {
            gauge!("rsu_vehicles", "class" => name).set(f64::from(f.classes[k]));
        }
        gauge!("rsu_vehicles_stale").set(f64::from(f.stale));
        counter!("rsu_decisions_total").increment(sent as u64);
        record_solver_metrics(r);
    });
}

/// The solver's counters, the fallbacks and the supervisor's overrides of one tick (inside the
/// metrics recorder's scope).
fn record_solver_metrics(r: &TickReport) {
    use metrics::counter;
    counter!("rsu_solver_sweeps_total").increment(u64::from(r.stats.sweeps));
    counter!("rsu_solver_best_responses_total").increment(u64::from(r.stats.best_responses));
    counter!("rsu_solver_qp_solves_total").increment(u64::from(r.stats.qp_solves));
    counter!("rsu_solver_qp_iterations_total").increment(u64::from(r.stats.qp_iterations));
    counter!("rsu_solver_qp_reference_solves_total")
        .increment(u64::from(r.stats.qp_reference_solves));
    for (kind, n) in [
        ("p_zero", r.fallbacks.p_zero),
        ("noncooperative", r.fallbacks.noncooperative),
        ("safe_stop", r.fallbacks.safe_stop),
    ] {
        counter!("rsu_fallbacks_total", "kind" => kind).increment(u64::from(n));
    }
    let sup = &r.safety;
    for (rule, n) in [
        ("yield", sup.yields),
        ("yield_in_zone", sup.in_zone_yields),
        ("gap", sup.gaps),
        ("ttc", sup.ttc),
        ("following", sup.following),
        ("non_compliant", sup.non_compliant_caps),
        ("emergency", sup.emergencies),
    ] {
        counter!("rsu_overrides_total", "rule" => rule).increment(u64::from(n));
    }
    counter!("rsu_overridden_decisions_total").increment(u64::from(sup.overrides));
    counter!("rsu_giving_way_in_zone_total").increment(u64::from(sup.giving_way));
    counter!("rsu_comfort_exceedances_total").increment(u64::from(sup.comfort_exceedances));
}

/// p50/p99/max of a window of milliseconds.
pub fn summary(samples: &std::collections::VecDeque<f64>) -> TimeSummary {
    let v: Vec<f64> = samples.iter().copied().collect();
    TimeSummary::of(&v)
}

/// Hands a tick to the recorder, if one runs (never waits: a full queue drops it, counted).
fn record_tick(shared: &Shared, recorder: Option<&Recorder>, entry: TickEntry) {
    if let Some(r) = recorder {
        r.tick(entry);
        recorder_metrics(shared, r);
    }
}

/// The daemon's recorder, or None (disabled, or its directory cannot be created: the daemon
/// then runs without recording, since vehicles need decisions more than the RSU needs a
/// record; the error is logged and `rsu_recorder_active` is 0).
fn start_recorder(shared: &Shared) -> Option<Recorder> {
    let cfg = &shared.config;
    let rc = &cfg.recorder;
    let recorder = if rc.enabled {
        let budget = cfg.server.tick_budget_ms(&cfg.tick);
        match Recorder::to_dir(rc, cfg, Source::Serve, Some(budget)) {
            Ok(r) => {
                tracing::info!(dir = %rc.dir, "recording");
                Some(r)
            }
            Err(e) => {
                error!(error = %e, "running without the flight recorder");
                None
            }
        }
    } else {
        None
    };
    shared.metrics.with(|| {
        use metrics::{describe_counter, describe_gauge, gauge};
        describe_gauge!(
            "rsu_recorder_active",
            "1 when the flight recorder is writing, 0 when disabled, it could not start, or its last write or segment open failed"
        );
        describe_counter!(
            "rsu_recorder_dropped_records_total",
            "records the flight recorder dropped (queue full, or no segment could be opened)"
        );
        describe_counter!(
            "rsu_recorder_bytes_total",
            "bytes the flight recorder wrote"
        );
        describe_counter!(
            "rsu_recorder_segments_total",
            "segment files the flight recorder opened"
        );
        describe_counter!(
            "rsu_recorder_write_errors_total",
            "failed writes or segment opens of the flight recorder"
        );
        gauge!("rsu_recorder_active").set(if recorder.is_some() { 1.0 } else { 0.0 });
    });
    recorder
}

/// The recorder's counters as Prometheus counters (absolute values: the recorder counts).
fn recorder_metrics(shared: &Shared, r: &Recorder) {
    let s = r.stats();
    shared.metrics.with(|| {
        use metrics::counter;
        counter!("rsu_recorder_dropped_records_total").absolute(s.dropped);
        counter!("rsu_recorder_bytes_total").absolute(s.bytes);
        counter!("rsu_recorder_segments_total").absolute(s.segments);
        counter!("rsu_recorder_write_errors_total").absolute(s.write_errors);
        metrics::gauge!("rsu_recorder_active").set(if s.writing { 1.0 } else { 0.0 });
    });
}
