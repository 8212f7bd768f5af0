//! The server's shared state: the vehicle table (the core's sans-IO
//! [`VehicleTable`](crate::table::VehicleTable), with one decision channel per vehicle), tick
//! status and the mode request.
//!
//! Every check that decides whether a report is accepted lives in the table's `accept`, which
//! [`Shared::accept`] (the one place both transports call) wraps with what the daemon adds:
//! the decision channel, counting, recording. The table is behind one
//! `std::sync::Mutex` held only for short, non-async sections; decisions reach readers through
//! one `tokio::sync::watch` per vehicle, so a slow reader only ever misses older decisions
//! (newest wins) and never holds up the tick.

use super::metrics::Metrics;
use super::problem::Rejection;
use super::wire::{DecisionMsg, ReportRef, ReportedState, StateReport, VehicleView};
use crate::config::{Config, GameMode};
use crate::engine::{Decision, Intersection, Snapshot};
use crate::recorder::Recorder;
use crate::table::{EntryView, Holder, Owner, Refusal, TickInput, VehicleTable};
use axum::extract::ws::Utf8Bytes;
use std::collections::VecDeque;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Instant, SystemTime, UNIX_EPOCH};
use tokio::sync::{broadcast, watch, Semaphore};
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;

/// The server clock: Unix time in milliseconds.
pub fn now_ms() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as u64)
}

/// The decisions of one vehicle, newest only.
pub type DecisionRx = watch::Receiver<Option<Arc<DecisionMsg>>>;

/// A vehicle's decision channel, the table's slot for it.
type Outbox = watch::Sender<Option<Arc<DecisionMsg>>>;

/// A report that was accepted.
#[derive(Debug)]
pub struct Accepted {
    pub seq: u64,
    pub implausible: bool,
    pub decisions: DecisionRx,
}

/// Tick counters and recent timings, for `/v1/status` and `/readyz`.
#[derive(Debug, Clone, Default)]
pub struct TickStatus {
    pub ticks_run: u64,
    pub overruns: u64,
    pub skipped: u64,
    pub errors: u64,
    /// Ticks in a row that the engine refused (reset by the next tick that decides).
    pub failing_ticks: u64,
    /// Vehicle-ticks the engine left out because their data was unusable.
    pub isolated: u64,
    pub budget_exhausted: u64,
    pub last_tick_done: Option<Instant>,
    pub solve_ms: VecDeque<f64>,
    pub tick_ms: VecDeque<f64>,
    pub fallbacks_p_zero: u64,
    pub fallbacks_noncooperative: u64,
    pub fallbacks_safe_stop: u64,
    pub class_counts: [u32; 3],
    pub stale: u32,
}

/// Everything the handlers and the tick loop share.
pub struct Shared {
    pub config: Arc<Config>,
    pub intersection: Arc<Intersection>,
    /// `GET /v1/intersection`, serialised once.
    pub intersection_json: String,
    pub metrics: Metrics,
    pub started: Instant,
    pub shutdown: CancellationToken,
    pub monitor_tx: broadcast::Sender<Utf8Bytes>,
    pub monitors: Arc<Semaphore>,
    /// Every open WebSocket's task, so shutdown can wait for their close frames.
    pub sockets: TaskTracker,
    table: Mutex<VehicleTable<Outbox>>,
    status: Mutex<TickStatus>,
    mode: Mutex<(GameMode, Option<GameMode>)>,
    next_conn: AtomicU64,
    /// The flight recorder's handle while the tick loop runs one (reports, connections).
    recorder: Mutex<Option<Recorder>>,
}

/// Locks a mutex; a poisoned one (a panic elsewhere while holding it) is still usable, as every
/// critical section leaves the data consistent before anything that could panic.
fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

impl Shared {
    pub fn new(
        config: Config,
        intersection: Intersection,
        shutdown: CancellationToken,
    ) -> Arc<Shared> {
        let intersection_json = super::wire::intersection_json(&intersection);
        let (config, intersection) = (Arc::new(config), Arc::new(intersection));
        let (monitor_tx, _) =
            broadcast::channel(config.server.monitor_queue_frames.max(1) as usize);
        let monitors = Arc::new(Semaphore::new(config.server.max_monitors as usize));
        let mode = config.game.mode;
        Arc::new(Shared {
            table: Mutex::new(VehicleTable::new(config.clone(), intersection.clone())),
            config,
            intersection,
            intersection_json,
            metrics: Metrics::new(),
            started: Instant::now(),
            shutdown,
            monitor_tx,
            monitors,
            sockets: TaskTracker::new(),
            status: Mutex::new(TickStatus::default()),
            mode: Mutex::new((mode, None)),
            next_conn: AtomicU64::new(1),
            recorder: Mutex::new(None),
        })
    }

    /// Installs (or, with None, removes) the recorder that reports and connections go to.
    pub fn set_recorder(&self, r: Option<Recorder>) {
        *lock(&self.recorder) = r;
    }

    /// The recorder, if one runs.
    pub fn recorder(&self) -> Option<Recorder> {
        lock(&self.recorder).clone()
    }

    pub fn next_conn_id(&self) -> u64 {
        self.next_conn.fetch_add(1, Ordering::Relaxed)
    }

    /// Checks a parsed report by the table's rules (time, sequence, route, rate, capacity in
    /// all and per holder, ownership, plausibility) and stores it. On refusal nothing changes
    /// (and the refusal is counted by its code); the transports map the [`Refusal`] to their
    /// status.
    pub fn accept(
        &self,
        r: StateReport,
        owner: Owner,
        holder: &Holder,
        now_ms: u64,
    ) -> Result<Accepted, Refusal> {
        let id = r.vehicle_id.clone();
        let out = {
            let mut table = lock(&self.table);
            table
                .accept(r, owner, holder, now_ms, || watch::channel(None).0)
                .map(|a| Accepted {
                    seq: a.seq,
                    implausible: a.implausible,
                    decisions: table.slot(&id).expect("just accepted").subscribe(),
                })
        };
        if let Some(rec) = lock(&self.recorder).as_ref() {
            let code = out.as_ref().err().map(Refusal::code);
            rec.report(&id, code.is_none(), code, now_ms);
        }
        match &out {
            Ok(a) => {
                self.metrics.count("rsu_reports_accepted_total", 1);
                if a.implausible {
                    self.metrics.count("rsu_reports_implausible_total", 1);
                }
            }
            Err(e) => self.count_rejected(e.code()),
        }
        out
    }

    /// Counts a refused report by its code.
    pub fn reject_counted(&self, e: &Rejection) {
        self.count_rejected(e.code);
    }

    fn count_rejected(&self, code: &'static str) {
        self.metrics
            .count_labelled("rsu_reports_rejected_total", "reason", code);
    }

    /// Unbinds a vehicle from a closing socket (the vehicle stays until it expires).
    pub fn release_socket(&self, id: &str, conn: u64) {
        lock(&self.table).release_socket(id, conn);
    }

    /// The socket a vehicle is bound to: `None` if unknown, `Some(None)` if unbound.
    pub fn socket_of(&self, id: &str) -> Option<Option<u64>> {
        lock(&self.table).socket_of(id)
    }

    /// Removes a vehicle; its decision channel closes. False if it was not known.
    pub fn remove(&self, id: &str, reason: &'static str) -> bool {
        let removed = lock(&self.table).remove(id);
        if removed {
            self.metrics
                .count_labelled("rsu_vehicles_removed_total", "reason", reason);
        }
        removed
    }

    /// The latest decision channel of a known vehicle.
    pub fn subscribe(&self, id: &str) -> Option<DecisionRx> {
        lock(&self.table).slot(id).map(|tx| tx.subscribe())
    }

    pub fn vehicle(&self, id: &str) -> Option<VehicleView> {
        let now = now_ms();
        lock(&self.table).view(id, now).map(vehicle_view)
    }

    pub fn vehicles(&self) -> Vec<VehicleView> {
        let now = now_ms();
        lock(&self.table).views(now).map(vehicle_view).collect()
    }

    pub fn vehicle_count(&self) -> usize {
        lock(&self.table).len()
    }

    /// Step 1 of a tick (docs/MODEL.md §7): the table's snapshot (expiry, ghosts, dead
    /// reckoning to `now_ms`), with expired vehicles counted.
    pub fn take_snapshot(&self, tick: u64, now_ms: u64) -> (Snapshot, Vec<ReportRef>) {
        let TickInput {
            snapshot,
            refs,
            expired,
        } = lock(&self.table).snapshot(tick, now_ms);
        if expired > 0 {
            self.metrics.with(|| {
                metrics::counter!("rsu_vehicles_removed_total", "reason" => "expired")
                    .increment(expired as u64)
            });
        }
        (snapshot, refs)
    }

    /// Step 5 of a tick: one decision message per vehicle still known, each with the next
    /// per-vehicle seq, sent on its channel. Returns the messages (for the monitor stream).
    pub fn publish(
        &self,
        tick: u64,
        issued_at_ms: u64,
        mode: GameMode,
        decisions: &[Decision],
        snapshot: &Snapshot,
        refs: &[ReportRef],
    ) -> Vec<DecisionMsg> {
        let validity_ms = u64::from(self.config.tick.decision_validity_ticks)
            * u64::from(self.config.tick.period_ms);
        let mut out = Vec::with_capacity(decisions.len());
        lock(&self.table).publish(decisions, snapshot, refs, |d, seq, from, tx| {
            let msg = DecisionMsg::from_decision(
                d,
                tick,
                seq,
                issued_at_ms,
                issued_at_ms + validity_ms,
                mode,
                from,
            );
            tx.send_replace(Some(Arc::new(msg.clone())));
            out.push(msg);
        });
        out
    }

    pub fn status(&self) -> TickStatus {
        lock(&self.status).clone()
    }

    pub fn update_status(&self, f: impl FnOnce(&mut TickStatus)) {
        f(&mut lock(&self.status));
    }

    /// The mode in force and the one requested for the next tick, if any.
    pub fn mode(&self) -> (GameMode, Option<GameMode>) {
        *lock(&self.mode)
    }

    /// Requests a mode from the next tick on.
    pub fn request_mode(&self, m: GameMode) {
        lock(&self.mode).1 = Some(m);
    }

    /// Takes the requested mode (for the tick about to run).
    pub fn take_mode_request(&self) -> Option<GameMode> {
        lock(&self.mode).1.take()
    }

    pub fn set_mode_in_force(&self, m: GameMode) {
        lock(&self.mode).0 = m;
    }

    /// Ready: a tick finished within `ready_late_ticks` periods, fewer than `ready_late_ticks`
    /// ticks in a row failed, and no shutdown has begun.
    pub fn ready(&self) -> Result<(), String> {
        if self.shutdown.is_cancelled() {
            return Err("shutting down".into());
        }
        let late_ticks = self.config.server.ready_late_ticks;
        let late = std::time::Duration::from_millis(
            u64::from(self.config.tick.period_ms) * u64::from(late_ticks),
        );
        let status = lock(&self.status);
        if status.failing_ticks >= u64::from(late_ticks) {
            return Err(format!(
                "the last {} ticks failed without decisions",
                status.failing_ticks
            ));
        }
        match status.last_tick_done {
            None => Err("no tick has run yet".into()),
            Some(t) if t.elapsed() > late => Err(format!(
                "the last tick finished {} ms ago",
                t.elapsed().as_millis()
            )),
            Some(_) => Ok(()),
        }
    }
}

/// The status answer's view of one vehicle: the table's, with its latest decision.
fn vehicle_view(e: EntryView<'_, Outbox>) -> VehicleView {
    let r = &e.latest.report;
    let decision = e.slot.borrow().as_deref().cloned();
    VehicleView {
        vehicle_id: e.latest.vehicle_id.clone(),
        route: r.route.clone(),
        class: decision.as_ref().map(|d| d.class),
        connected: e.connected,
        stale: e.stale,
        ghost: e.ghost,
        implausible: e.implausible,
        report_seq: e.latest.seq,
        report_sent_at_ms: e.latest.sent_at_ms,
        report_age_ms: e.report_age_ms,
        reports_accepted: e.reports_accepted,
        state: ReportedState::of(r),
        decision,
    }
}
