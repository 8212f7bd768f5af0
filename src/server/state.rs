//! The server's shared state: the vehicle table (latest accepted report per vehicle, its
//! decision channel, its rate limiter and plausibility flag), tick status and the mode request.
//!
//! Every check that decides whether a report is accepted lives in [`Shared::accept`], the one
//! place both transports call. The table is behind one `std::sync::Mutex` held only for short,
//! non-async sections; decisions reach readers through one `tokio::sync::watch` per vehicle, so
//! a slow reader only ever misses older decisions (newest wins) and never holds up the tick.

use super::auth::Credential;
use super::metrics::Metrics;
use super::problem::Rejection;
use super::refusal::Refusal;
use super::wire::{DecisionMsg, ReportRef, ReportedState, StateReport, VehicleView};
use crate::config::{Config, GameMode};
use crate::engine::geometry::footprint::rects_overlap;
use crate::engine::geometry::{wrap_angle, Vec2};
use crate::engine::snapshot::ranges::SPEED_MAX_MPS;
use crate::engine::{retention, tick_view, Decision, Intersection, Retention, Snapshot, TickView};
use crate::recorder::Recorder;
use axum::extract::ws::Utf8Bytes;
use std::collections::{BTreeMap, VecDeque};
use std::net::IpAddr;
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

/// Who sent a report.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Owner {
    Http,
    /// A vehicle WebSocket, by connection number.
    Ws(u64),
}

/// Who holds a vehicle in the table, for `server.max_vehicles_per_peer`: a vehicle JWT holds
/// its own `sub` (it can speak for no other id, so it never holds more than one); any other
/// caller (no credentials configured, a fleet token, the admin token) is held to account by the
/// peer address it reports from. `Peer(None)`: the router was driven without the accept loop.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Holder {
    Credential(String),
    Peer(Option<IpAddr>),
}

impl Holder {
    /// The holder of what `credential`, connected from `peer`, reports.
    pub fn of(credential: &Credential, peer: Option<IpAddr>) -> Holder {
        match credential {
            Credential::Vehicle { id, .. } => Holder::Credential(id.clone()),
            Credential::Open | Credential::Fleet | Credential::Admin => Holder::Peer(peer),
        }
    }
}

/// The decisions of one vehicle, newest only.
pub type DecisionRx = watch::Receiver<Option<Arc<DecisionMsg>>>;

struct Entry {
    latest: StateReport,
    received_at_ms: u64,
    reports_accepted: u64,
    /// Token bucket of the report rate limit.
    tokens: f64,
    tokens_at_ms: u64,
    implausible_until_ms: u64,
    /// Where its first report put it, and whether a plausible report has since shown it
    /// at least `PROVEN_MOVE_M` away (only then may it be kept as a long-lived ghost).
    origin: (f64, f64),
    proven: bool,
    /// The vehicle WebSocket this vehicle is bound to, while it is open.
    socket: Option<u64>,
    /// Who sent its latest accepted report (`server.max_vehicles_per_peer`).
    holder: Holder,
    decisions: watch::Sender<Option<Arc<DecisionMsg>>>,
    decision_seq: u64,
}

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
    table: Mutex<BTreeMap<String, Entry>>,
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
        let intersection_json = serde_json::to_string(&intersection).unwrap_or_default();
        let (monitor_tx, _) =
            broadcast::channel(config.server.monitor_queue_frames.max(1) as usize);
        let monitors = Arc::new(Semaphore::new(config.server.max_monitors as usize));
        let mode = config.game.mode;
        Arc::new(Shared {
            config: Arc::new(config),
            intersection: Arc::new(intersection),
            intersection_json,
            metrics: Metrics::new(),
            started: Instant::now(),
            shutdown,
            monitor_tx,
            monitors,
            sockets: TaskTracker::new(),
            table: Mutex::new(BTreeMap::new()),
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

    /// Checks a parsed report against time, sequence, route, rate, capacity (in all and per
    /// holder) and ownership, and stores it. On refusal nothing changes (and the refusal is
    /// counted by its code); the transports map the [`Refusal`] to their status.
    pub fn accept(
        &self,
        r: StateReport,
        owner: Owner,
        holder: &Holder,
        now_ms: u64,
    ) -> Result<Accepted, Refusal> {
        let id = r.vehicle_id.clone();
        let out = self.accept_inner(r, owner, holder, now_ms);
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

    fn accept_inner(
        &self,
        r: StateReport,
        owner: Owner,
        holder: &Holder,
        now_ms: u64,
    ) -> Result<Accepted, Refusal> {
        let s = &self.config.server;
        if r.sent_at_ms > now_ms + u64::from(s.clock_skew_tolerance_ms) {
            return Err(Refusal::FromFuture {
                ahead_ms: r.sent_at_ms - now_ms,
                tolerance_ms: s.clock_skew_tolerance_ms,
            });
        }
        let age_ms = now_ms.saturating_sub(r.sent_at_ms);
        if age_ms > u64::from(s.max_report_age_ms) {
            return Err(Refusal::TooOld {
                age_ms,
                max_ms: s.max_report_age_ms,
            });
        }
        self.map_match(&r)?;
        let mut table = lock(&self.table);
        if !table.contains_key(&r.vehicle_id) {
            // One holder may not fill the table: counted over the table (at most
            // tick.max_vehicles entries) only when a new vehicle would enter it.
            let per_peer = s.max_vehicles_per_peer as usize;
            if table.values().filter(|e| e.holder == *holder).count() >= per_peer {
                return Err(Refusal::TooManyFromHolder {
                    per_holder: per_peer,
                    credential: matches!(holder, Holder::Credential(_)),
                });
            }
            let max_vehicles = self.config.tick.max_vehicles as usize;
            if table.len() >= max_vehicles {
                return Err(Refusal::TooManyVehicles { max: max_vehicles });
            }
        }
        let burst = f64::from(s.report_burst);
        let entry = table.entry(r.vehicle_id.clone());
        let e = match entry {
            std::collections::btree_map::Entry::Occupied(o) => o.into_mut(),
            std::collections::btree_map::Entry::Vacant(v) => {
                // A new vehicle: nothing to compare with yet.
                let (tx, _) = watch::channel(None);
                v.insert(Entry {
                    latest: r.clone(),
                    received_at_ms: now_ms,
                    reports_accepted: 0,
                    tokens: burst,
                    tokens_at_ms: now_ms,
                    implausible_until_ms: 0,
                    origin: (r.report.x_m, r.report.y_m),
                    proven: false,
                    socket: None,
                    holder: holder.clone(),
                    decisions: tx,
                    decision_seq: 0,
                })
            }
        };
        let fresh = e.reports_accepted == 0;
        match (owner, e.socket) {
            (Owner::Ws(c), Some(b)) if c != b => return Err(taken(&r.vehicle_id)),
            (Owner::Http, Some(_)) => return Err(taken(&r.vehicle_id)),
            _ => {}
        }
        // A new session (a restart, a new trip) starts its sequence anew.
        let new_session = r.session.is_some() && r.session != e.latest.session;
        if !fresh && !new_session && r.seq <= e.latest.seq {
            return Err(Refusal::StaleSeq {
                seq: r.seq,
                last: e.latest.seq,
            });
        }
        if !fresh && !new_session && r.sent_at_ms < e.latest.sent_at_ms {
            return Err(Refusal::TimeWentBack {
                sent_at_ms: r.sent_at_ms,
                previous_ms: e.latest.sent_at_ms,
            });
        }
        if !fresh && !new_session && self.changed_approach(&e.latest, &r) {
            return Err(Refusal::RouteChanged {
                route: r.report.route.clone(),
                previous: e.latest.report.route.clone(),
            });
        }
        let elapsed_s = now_ms.saturating_sub(e.tokens_at_ms) as f64 / 1000.0;
        let tokens = (e.tokens + elapsed_s * s.max_reports_per_s).min(burst);
        if tokens < 1.0 {
            e.tokens = tokens;
            e.tokens_at_ms = now_ms;
            if fresh {
                table.remove(&r.vehicle_id);
            }
            return Err(Refusal::RateLimited {
                per_s: s.max_reports_per_s,
                burst: s.report_burst,
            });
        }
        e.tokens = tokens - 1.0;
        e.tokens_at_ms = now_ms;
        let implausible = !fresh && !new_session && self.jump(&e.latest, &r);
        let implausible = implausible || overlaps_another(&table, &r, &self.config);
        // `table` is borrowed again for the entry (the overlap check read the others).
        let e = table.get_mut(&r.vehicle_id).expect("inserted above");
        if !implausible
            && (r.report.x_m - e.origin.0).hypot(r.report.y_m - e.origin.1) >= PROVEN_MOVE_M
        {
            e.proven = true;
        }
        if implausible {
            e.implausible_until_ms = now_ms + u64::from(s.implausible_hold_ms);
        }
        let seq = r.seq;
        e.latest = r;
        e.received_at_ms = now_ms;
        e.reports_accepted += 1;
        if let Owner::Ws(c) = owner {
            e.socket = Some(c);
        }
        if e.holder != *holder {
            e.holder = holder.clone();
        }
        Ok(Accepted {
            seq,
            implausible,
            decisions: e.decisions.subscribe(),
        })
    }

    /// Whether `next` is further from where `prev` puts the vehicle at `next`'s send time than
    /// the vehicle could have got by itself.
    fn jump(&self, prev: &StateReport, next: &StateReport) -> bool {
        let dt_s = next.sent_at_ms.saturating_sub(prev.sent_at_ms) as f64 / 1000.0;
        let predicted = prev
            .report
            .dead_reckoned(&self.config.vehicle, dt_s, SPEED_MAX_MPS);
        let d = ((next.report.x_m - predicted.x_m).powi(2)
            + (next.report.y_m - predicted.y_m).powi(2))
        .sqrt();
        let a = self.config.limits.accel_max_mps2;
        let speed_jump =
            (next.report.speed_mps - prev.report.speed_mps).abs() > a * dt_s + SPEED_TOLERANCE_MPS;
        speed_jump || d > self.config.server.implausible_jump_m + 0.5 * a * dt_s * dt_s
    }

    /// Map matching: the report must lie on its declared route (sideways within
    /// `server.max_lateral_offset_m`, heading within `server.max_heading_error_deg`, along it
    /// within `server.max_route_distance_m` of either end).
    fn map_match(&self, r: &StateReport) -> Result<(), Refusal> {
        let s = &self.config.server;
        let x = &self.intersection;
        let Some(route) = x.route_index(&r.report.route).map(|i| &x.routes[i]) else {
            return Ok(()); // parsing resolved the route; nothing to match against otherwise
        };
        // The projection extends the route's first and last lines, so a vehicle queued far
        // back on its approach (or driving away after it) still matches; what is beside the
        // route, anywhere, does not.
        let p = route.path.project(Vec2::new(r.report.x_m, r.report.y_m));
        let reach = s.max_route_distance_m;
        if p.lateral_m.abs() > s.max_lateral_offset_m
            || p.s_m < -reach
            || p.s_m > route.path.length_m + reach
        {
            return Err(Refusal::OffRoute {
                route: route.id.to_string(),
                lateral_m: p.lateral_m.abs(),
                along_m: p.s_m,
                max_lateral_m: s.max_lateral_offset_m,
                reach_m: reach,
            });
        }
        let err_deg = wrap_angle(r.report.heading_rad - p.heading_rad)
            .abs()
            .to_degrees();
        if err_deg > s.max_heading_error_deg {
            return Err(Refusal::WrongHeading {
                route: route.id.to_string(),
                error_deg: err_deg,
                max_deg: s.max_heading_error_deg,
            });
        }
        Ok(())
    }

    /// Whether `next` declares a route from another approach while `prev` was still before
    /// the conflict zone on its own.
    fn changed_approach(&self, prev: &StateReport, next: &StateReport) -> bool {
        let x = &self.intersection;
        let (Some(a), Some(b)) = (
            x.route_index(&prev.report.route),
            x.route_index(&next.report.route),
        ) else {
            return false;
        };
        let (ra, rb) = (&x.routes[a], &x.routes[b]);
        let before_zone = ra
            .path
            .project(Vec2::new(prev.report.x_m, prev.report.y_m))
            .s_m
            < ra.cz_entry_s_m;
        ra.entry_arm != rb.entry_arm && before_zone
    }

    /// Unbinds a vehicle from a closing socket (the vehicle stays until it expires).
    pub fn release_socket(&self, id: &str, conn: u64) {
        if let Some(e) = lock(&self.table).get_mut(id) {
            if e.socket == Some(conn) {
                e.socket = None;
            }
        }
    }

    /// The socket a vehicle is bound to: `None` if unknown, `Some(None)` if unbound.
    pub fn socket_of(&self, id: &str) -> Option<Option<u64>> {
        lock(&self.table).get(id).map(|e| e.socket)
    }

    /// Removes a vehicle; its decision channel closes. False if it was not known.
    pub fn remove(&self, id: &str, reason: &'static str) -> bool {
        let removed = lock(&self.table).remove(id).is_some();
        if removed {
            self.metrics
                .count_labelled("rsu_vehicles_removed_total", "reason", reason);
        }
        removed
    }

    /// The latest decision channel of a known vehicle.
    pub fn subscribe(&self, id: &str) -> Option<DecisionRx> {
        lock(&self.table).get(id).map(|e| e.decisions.subscribe())
    }

    fn view(&self, e: &Entry, now_ms: u64) -> VehicleView {
        let r = &e.latest.report;
        let age = report_age_ms(e, now_ms);
        let decision = e.decisions.borrow().as_deref().cloned();
        VehicleView {
            vehicle_id: e.latest.vehicle_id.clone(),
            route: r.route.clone(),
            class: decision.as_ref().map(|d| d.class),
            connected: e.socket.is_some(),
            stale: age > u64::from(self.config.tick.stale_after_ms),
            ghost: matches!(
                retention(
                    r,
                    now_ms.saturating_sub(e.received_at_ms) as f64,
                    &self.intersection,
                    &self.config
                ),
                Retention::Ghost(_)
            ),
            implausible: e.implausible_until_ms > now_ms,
            report_seq: e.latest.seq,
            report_sent_at_ms: e.latest.sent_at_ms,
            report_age_ms: age,
            reports_accepted: e.reports_accepted,
            state: ReportedState {
                x_m: r.x_m,
                y_m: r.y_m,
                heading_rad: r.heading_rad,
                speed_mps: r.speed_mps,
                accel_mps2: r.accel_mps2,
                steer_rad: r.steer_rad,
                kappa: r.kappa,
                length_m: r.length_m,
                width_m: r.width_m,
            },
            decision,
        }
    }

    pub fn vehicle(&self, id: &str) -> Option<VehicleView> {
        let now = now_ms();
        lock(&self.table).get(id).map(|e| self.view(e, now))
    }

    pub fn vehicles(&self) -> Vec<VehicleView> {
        let now = now_ms();
        lock(&self.table)
            .values()
            .map(|e| self.view(e, now))
            .collect()
    }

    pub fn vehicle_count(&self) -> usize {
        lock(&self.table).len()
    }

    /// Step 1 of a tick (docs/MODEL.md §7): forgets vehicles silent for `tick.drop_after_ms` unless
    /// the expiry rule leaves them standing (kept as ghosts, `tick.ghost_keep_ms`) or passing
    /// through the zone (`engine::retention`), then dead-reckons every latest report to
    /// `now_ms`. A vehicle flagged implausible is passed as stale (the engine then holds it:
    /// safe command, never a player).
    pub fn take_snapshot(&self, tick: u64, now_ms: u64) -> (Snapshot, Vec<ReportRef>) {
        let t = &self.config.tick;
        let mut table = lock(&self.table);
        let before = table.len();
        let mut vehicles = Vec::with_capacity(before);
        let mut refs = Vec::with_capacity(before);
        // One pass in id order: forget, keep as a ghost, or dead-reckon the latest report.
        table.retain(|_, e| {
            let silent_ms = now_ms.saturating_sub(e.received_at_ms) as f64;
            let report_ref = |implausible| ReportRef {
                seq: e.latest.seq,
                sent_at_ms: e.latest.sent_at_ms,
                implausible,
            };
            let age_ms = report_age_ms(e, now_ms) as f64;
            let view = tick_view(
                &e.latest.report,
                silent_ms,
                age_ms,
                &self.intersection,
                &self.config,
                SPEED_MAX_MPS,
            );
            match view {
                TickView::Remove => false,
                TickView::Ghost(_)
                    if !e.proven
                        && silent_ms
                            > f64::from(t.drop_after_ms)
                                + f64::from(self.config.server.unproven_ghost_keep_ms) =>
                {
                    false
                }
                TickView::Ghost(g) => {
                    vehicles.push(g);
                    refs.push(report_ref(false));
                    true
                }
                TickView::Live(mut v) => {
                    // An implausible report is used as stale (its age past the stale limit).
                    let implausible = e.implausible_until_ms > now_ms;
                    if implausible {
                        v.report_age_ms = age_ms.max(f64::from(t.stale_after_ms) + 1.0);
                    }
                    vehicles.push(v);
                    refs.push(report_ref(implausible));
                    true
                }
            }
        });
        let expired = before - table.len();
        drop(table);
        if expired > 0 {
            self.metrics.with(|| {
                metrics::counter!("rsu_vehicles_removed_total", "reason" => "expired")
                    .increment(expired as u64)
            });
        }
        (Snapshot { tick, vehicles }, refs)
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
        let from: BTreeMap<&str, ReportRef> = snapshot
            .vehicles
            .iter()
            .zip(refs)
            .map(|(v, r)| (v.id.as_str(), *r))
            .collect();
        let mut table = lock(&self.table);
        let mut out = Vec::with_capacity(decisions.len());
        for d in decisions {
            let (Some(e), Some(r)) = (
                table.get_mut(&d.vehicle_id),
                from.get(d.vehicle_id.as_str()),
            ) else {
                continue; // removed while the engine ran
            };
            e.decision_seq += 1;
            let msg = DecisionMsg::from_decision(
                d,
                tick,
                e.decision_seq,
                issued_at_ms,
                issued_at_ms + validity_ms,
                mode,
                *r,
            );
            e.decisions.send_replace(Some(Arc::new(msg.clone())));
            out.push(msg);
        }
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

/// How far a vehicle must have been seen to move before it may become a long-lived ghost.
const PROVEN_MOVE_M: f64 = 1.0;
/// Speed change beyond `limits.accel_max_mps2 × dt` that still counts as measurement noise.
const SPEED_TOLERANCE_MPS: f64 = 1.0;
/// Footprints are shrunk by this factor for the overlap check, so that queued vehicles whose
/// reports carry a little noise are not flagged.
const OVERLAP_SHRINK: f64 = 0.8;

/// Whether `r`'s footprint overlaps another vehicle's latest report sent at about the same
/// time (two vehicles cannot stand in one place: at least one report is false).
fn overlaps_another(table: &BTreeMap<String, Entry>, r: &StateReport, config: &Config) -> bool {
    let v = &config.vehicle;
    let footprint = |s: &StateReport| {
        (
            Vec2::new(s.report.x_m, s.report.y_m),
            s.report.heading_rad,
            OVERLAP_SHRINK * s.report.length_m.unwrap_or(v.length_m),
            OVERLAP_SHRINK * s.report.width_m.unwrap_or(v.width_m),
        )
    };
    let mine = footprint(r);
    let window_ms = u64::from(config.tick.stale_after_ms);
    table.values().any(|e| {
        e.latest.vehicle_id != r.vehicle_id
            && e.latest.sent_at_ms.abs_diff(r.sent_at_ms) <= window_ms
            && mine.0.dist(footprint(&e.latest).0) < 15.0
            && rects_overlap(mine, footprint(&e.latest))
    })
}

fn taken(id: &str) -> Refusal {
    Refusal::Taken {
        vehicle_id: id.to_string(),
    }
}

/// Age of an entry's latest report: from the earlier of its send time and its arrival, so a
/// vehicle clock ahead of the server's never makes a report look fresher than its arrival.
fn report_age_ms(e: &Entry, now_ms: u64) -> u64 {
    now_ms.saturating_sub(e.latest.sent_at_ms.min(e.received_at_ms))
}
