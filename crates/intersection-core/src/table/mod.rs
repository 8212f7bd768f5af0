//! The vehicle table: the latest accepted report of every vehicle the roadside unit knows, the
//! rules that decide whether a report is accepted, and a tick's first and last steps on it (the
//! snapshot the engine decides on; numbering the decisions it returns).
//!
//! Why here and not in the daemon: acceptance and expiry are the system's behaviour, not its
//! transport's. The table reads no clock (every call takes `now_ms`), holds no channel (each
//! entry keeps the caller's `D`: the daemon's decision channel) and knows no status code (a
//! refused report is a [`Refusal`]). The daemon keeps one behind a mutex and maps refusals to
//! HTTP statuses and WebSocket errors; unit tests drive it directly. The rules are in
//! `docs/MODEL.md` §7 (a tick) and the README's "Operations" (what each limit does).

mod refusal;

pub use refusal::{Refusal, RefusalKind};

use crate::config::Config;
use crate::engine::geometry::footprint::rects_overlap;
use crate::engine::geometry::{wrap_angle, Vec2};
use crate::engine::snapshot::ranges::SPEED_MAX_MPS;
use crate::engine::{
    retention, tick_view, Decision, Intersection, Retention, Snapshot, TickView, VehicleReport,
};
use std::collections::BTreeMap;
use std::net::IpAddr;
use std::sync::Arc;

/// A vehicle's state report, checked for types and ranges and with its route resolved: what
/// the transports parse a message into and the table stores.
#[derive(Debug, Clone, PartialEq)]
pub struct StateReport {
    pub vehicle_id: String,
    /// The vehicle's session (a restart, a new trip): a new session restarts `seq`.
    pub session: Option<u64>,
    pub seq: u64,
    pub sent_at_ms: u64,
    /// The engine's view of the state at `sent_at_ms` (`report_age_ms` 0).
    pub report: VehicleReport,
}

/// How a report arrived.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Owner {
    /// A request that carries one report (HTTP).
    Request,
    /// A vehicle socket, by connection number: the vehicle is bound to it while it is open.
    Socket(u64),
}

/// Who holds a vehicle in the table, for `server.max_vehicles_per_peer`: a vehicle credential
/// holds its own id (it can speak for no other, so it never holds more than one); any other
/// caller is held to account by the peer address it reports from. `Peer(None)`: no address is
/// known (a transport driven without its accept loop).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Holder {
    /// A vehicle credential, by the vehicle id it names.
    Credential(String),
    /// Any other caller, by its peer address.
    Peer(Option<IpAddr>),
}

/// A report that was accepted.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Accepted {
    pub seq: u64,
    /// The report jumped further than the vehicle could have moved, or its footprint overlaps
    /// another vehicle's: it is kept, and held as an obstacle for `server.implausible_hold_ms`.
    pub implausible: bool,
}

/// What the tick knew about the report a decision was computed from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReportRef {
    pub seq: u64,
    pub sent_at_ms: u64,
    pub implausible: bool,
}

/// A tick's input as the table gives it: the snapshot, the report each vehicle in it came
/// from (in the snapshot's order), and how many vehicles expired on the way.
#[derive(Debug, Clone, PartialEq)]
pub struct TickInput {
    pub snapshot: Snapshot,
    pub refs: Vec<ReportRef>,
    pub expired: usize,
}

/// One vehicle as the table knows it, for status answers.
#[derive(Debug)]
pub struct EntryView<'a, D> {
    pub latest: &'a StateReport,
    /// Bound to an open socket.
    pub connected: bool,
    /// Its latest report is older than `tick.stale_after_ms`.
    pub stale: bool,
    /// Silent past `tick.drop_after_ms` and kept as a standing obstacle (`engine::retention`).
    pub ghost: bool,
    pub implausible: bool,
    pub report_age_ms: u64,
    pub reports_accepted: u64,
    /// The caller's data for this vehicle.
    pub slot: &'a D,
}

/// A token bucket on the caller's clock: `per_s` tokens a second, at most `burst` saved up.
/// One copy for every rate limit of the daemon (reports per vehicle, messages per socket).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TokenBucket {
    tokens: f64,
    at_ms: u64,
}

impl TokenBucket {
    /// A full bucket at `now_ms`.
    pub fn full(burst: f64, now_ms: u64) -> TokenBucket {
        TokenBucket {
            tokens: burst,
            at_ms: now_ms,
        }
    }

    /// Takes one token if there is one (refilled up to `now_ms` either way).
    pub fn take(&mut self, now_ms: u64, per_s: f64, burst: f64) -> bool {
        let elapsed_s = now_ms.saturating_sub(self.at_ms) as f64 / 1000.0;
        self.tokens = (self.tokens + elapsed_s * per_s).min(burst);
        self.at_ms = self.at_ms.max(now_ms);
        if self.tokens < 1.0 {
            return false;
        }
        self.tokens -= 1.0;
        true
    }
}

struct Entry<D> {
    latest: StateReport,
    received_at_ms: u64,
    reports_accepted: u64,
    /// The report rate limit.
    bucket: TokenBucket,
    implausible_until_ms: u64,
    /// Where its first report put it, and whether a plausible report has since shown it
    /// at least `PROVEN_MOVE_M` away (only then may it be kept as a long-lived ghost).
    origin: (f64, f64),
    proven: bool,
    /// The socket this vehicle is bound to, while it is open.
    socket: Option<u64>,
    /// Who sent its latest accepted report (`server.max_vehicles_per_peer`).
    holder: Holder,
    /// Decisions published to it so far (the per-vehicle decision seq).
    decision_seq: u64,
    slot: D,
}

/// The table: one entry per known vehicle, in id order. `D` is what the caller keeps per
/// vehicle (the daemon: the channel its decisions go out on).
pub struct VehicleTable<D> {
    config: Arc<Config>,
    intersection: Arc<Intersection>,
    entries: BTreeMap<String, Entry<D>>,
}

/// How far a vehicle must have been seen to move before it may become a long-lived ghost.
const PROVEN_MOVE_M: f64 = 1.0;
/// Speed change beyond `limits.accel_max_mps2 × dt` that still counts as measurement noise.
const SPEED_TOLERANCE_MPS: f64 = 1.0;
/// Footprints are shrunk by this factor for the overlap check, so that queued vehicles whose
/// reports carry a little noise are not flagged.
const OVERLAP_SHRINK: f64 = 0.8;

impl<D> VehicleTable<D> {
    /// An empty table for `intersection`, with the limits of `config`.
    pub fn new(config: Arc<Config>, intersection: Arc<Intersection>) -> VehicleTable<D> {
        VehicleTable {
            config,
            intersection,
            entries: BTreeMap::new(),
        }
    }

    /// How many vehicles it knows.
    pub fn len(&self) -> usize {
        self.entries.len()
    }

    /// It knows no vehicle.
    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// Checks a report against time, sequence and session, route, rate, capacity (in all and
    /// per holder) and ownership, and stores it; a new vehicle gets `new_slot()`. On refusal
    /// nothing changes but a known vehicle's rate bucket (its refill up to now).
    pub fn accept(
        &mut self,
        r: StateReport,
        owner: Owner,
        holder: &Holder,
        now_ms: u64,
        new_slot: impl FnOnce() -> D,
    ) -> Result<Accepted, Refusal> {
        self.check_time(&r, now_ms)?;
        self.map_match(&r)?;
        let fresh = !self.entries.contains_key(&r.vehicle_id);
        if fresh {
            self.check_capacity(holder)?;
        }
        let burst = f64::from(self.config.server.report_burst);
        self.entries
            .entry(r.vehicle_id.clone())
            .or_insert_with(|| Entry {
                latest: r.clone(),
                received_at_ms: now_ms,
                reports_accepted: 0,
                bucket: TokenBucket::full(burst, now_ms),
                implausible_until_ms: 0,
                origin: (r.report.x_m, r.report.y_m),
                proven: false,
                socket: None,
                holder: holder.clone(),
                decision_seq: 0,
                slot: new_slot(),
            });
        // A report after the vehicle's first, in the same session, is compared with the last.
        let continues = !fresh && !starts_session(&r, &self.entries[&r.vehicle_id].latest);
        if let Err(refusal) = self.check_continuity(&r, owner, continues, now_ms) {
            if fresh {
                self.entries.remove(&r.vehicle_id);
            }
            return Err(refusal);
        }
        Ok(self.store(r, owner, holder, continues, now_ms))
    }

    /// The report's send time against the clock: not from the future beyond the skew
    /// tolerance, not older than `server.max_report_age_ms`.
    fn check_time(&self, r: &StateReport, now_ms: u64) -> Result<(), Refusal> {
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
        Ok(())
    }

    /// Room for a new vehicle: the table's size (`tick.max_vehicles`), then its holder's share
    /// (`server.max_vehicles_per_peer`, counted over the table only when a new vehicle would
    /// enter it; off at or above the table's size, so a full table is always
    /// `too_many_vehicles`).
    fn check_capacity(&self, holder: &Holder) -> Result<(), Refusal> {
        let max = self.config.tick.max_vehicles as usize;
        if self.entries.len() >= max {
            return Err(Refusal::TooManyVehicles { max });
        }
        let per_holder = self.config.server.max_vehicles_per_peer as usize;
        if per_holder < max
            && self
                .entries
                .values()
                .filter(|e| e.holder == *holder)
                .count()
                >= per_holder
        {
            return Err(Refusal::TooManyFromHolder {
                per_holder,
                credential: matches!(holder, Holder::Credential(_)),
            });
        }
        Ok(())
    }

    /// The report against the vehicle's entry (inserted if new): ownership of its socket,
    /// sequence and send time and no change of approach before the zone (when it `continues`
    /// the session), and the rate limit (a refusal by rate still refills the bucket up to now).
    fn check_continuity(
        &mut self,
        r: &StateReport,
        owner: Owner,
        continues: bool,
        now_ms: u64,
    ) -> Result<(), Refusal> {
        let e = &self.entries[&r.vehicle_id];
        match (owner, e.socket) {
            (Owner::Socket(c), Some(b)) if c != b => return Err(taken(&r.vehicle_id)),
            (Owner::Request, Some(_)) => return Err(taken(&r.vehicle_id)),
            _ => {}
        }
        if continues && r.seq <= e.latest.seq {
            return Err(Refusal::StaleSeq {
                seq: r.seq,
                last: e.latest.seq,
            });
        }
        if continues && r.sent_at_ms < e.latest.sent_at_ms {
            return Err(Refusal::TimeWentBack {
                sent_at_ms: r.sent_at_ms,
                previous_ms: e.latest.sent_at_ms,
            });
        }
        if continues && self.changed_approach(&e.latest, r) {
            return Err(Refusal::RouteChanged {
                route: r.report.route.clone(),
                previous: e.latest.report.route.clone(),
            });
        }
        let s = &self.config.server;
        let burst = f64::from(s.report_burst);
        let e = self
            .entries
            .get_mut(&r.vehicle_id)
            .expect("looked up above");
        if e.bucket.take(now_ms, s.max_reports_per_s, burst) {
            Ok(())
        } else {
            Err(Refusal::RateLimited {
                per_s: s.max_reports_per_s,
                burst: s.report_burst,
            })
        }
    }

    /// Stores an accepted report: plausibility (a jump the vehicle could not make, or a
    /// footprint over another's) flags it for `server.implausible_hold_ms`; a plausible move
    /// away from where it was first seen proves the vehicle real.
    fn store(
        &mut self,
        r: StateReport,
        owner: Owner,
        holder: &Holder,
        continues: bool,
        now_ms: u64,
    ) -> Accepted {
        let e = &self.entries[&r.vehicle_id];
        let implausible = continues && self.jump(&e.latest, &r);
        let implausible = implausible || self.overlaps_another(&r);
        let hold_ms = u64::from(self.config.server.implausible_hold_ms);
        let e = self
            .entries
            .get_mut(&r.vehicle_id)
            .expect("inserted by accept");
        if !implausible
            && (r.report.x_m - e.origin.0).hypot(r.report.y_m - e.origin.1) >= PROVEN_MOVE_M
        {
            e.proven = true;
        }
        if implausible {
            e.implausible_until_ms = now_ms + hold_ms;
        }
        let seq = r.seq;
        e.latest = r;
        e.received_at_ms = now_ms;
        e.reports_accepted += 1;
        if let Owner::Socket(c) = owner {
            e.socket = Some(c);
        }
        if e.holder != *holder {
            e.holder = holder.clone();
        }
        Accepted { seq, implausible }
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

    /// Whether `r`'s footprint overlaps another vehicle's latest report sent at about the same
    /// time (two vehicles cannot stand in one place: at least one report is false).
    fn overlaps_another(&self, r: &StateReport) -> bool {
        let v = &self.config.vehicle;
        let footprint = |s: &StateReport| {
            (
                Vec2::new(s.report.x_m, s.report.y_m),
                s.report.heading_rad,
                OVERLAP_SHRINK * s.report.length_m.unwrap_or(v.length_m),
                OVERLAP_SHRINK * s.report.width_m.unwrap_or(v.width_m),
            )
        };
        let mine = footprint(r);
        let window_ms = u64::from(self.config.tick.stale_after_ms);
        self.entries.values().any(|e| {
            e.latest.vehicle_id != r.vehicle_id
                && e.latest.sent_at_ms.abs_diff(r.sent_at_ms) <= window_ms
                && mine.0.dist(footprint(&e.latest).0) < 15.0
                && rects_overlap(mine, footprint(&e.latest))
        })
    }

    /// The caller's data for a known vehicle.
    pub fn slot(&self, id: &str) -> Option<&D> {
        self.entries.get(id).map(|e| &e.slot)
    }

    /// Unbinds a vehicle from a closing socket (the vehicle stays until it expires).
    pub fn release_socket(&mut self, id: &str, conn: u64) {
        if let Some(e) = self.entries.get_mut(id) {
            if e.socket == Some(conn) {
                e.socket = None;
            }
        }
    }

    /// The socket a vehicle is bound to: `None` if unknown, `Some(None)` if unbound.
    pub fn socket_of(&self, id: &str) -> Option<Option<u64>> {
        self.entries.get(id).map(|e| e.socket)
    }

    /// Forgets a vehicle. False if it was not known.
    pub fn remove(&mut self, id: &str) -> bool {
        self.entries.remove(id).is_some()
    }

    /// One known vehicle as of `now_ms`.
    pub fn view(&self, id: &str, now_ms: u64) -> Option<EntryView<'_, D>> {
        self.entries.get(id).map(|e| self.entry_view(e, now_ms))
    }

    /// Every known vehicle as of `now_ms`, in id order.
    pub fn views(&self, now_ms: u64) -> impl Iterator<Item = EntryView<'_, D>> {
        self.entries
            .values()
            .map(move |e| self.entry_view(e, now_ms))
    }

    fn entry_view<'a>(&'a self, e: &'a Entry<D>, now_ms: u64) -> EntryView<'a, D> {
        let age_ms = report_age_ms(e, now_ms);
        let silent_ms = now_ms.saturating_sub(e.received_at_ms) as f64;
        EntryView {
            latest: &e.latest,
            connected: e.socket.is_some(),
            stale: age_ms > u64::from(self.config.tick.stale_after_ms),
            ghost: matches!(
                retention(
                    &e.latest.report,
                    silent_ms,
                    &self.intersection,
                    &self.config
                ),
                Retention::Ghost(_)
            ),
            implausible: e.implausible_until_ms > now_ms,
            report_age_ms: age_ms,
            reports_accepted: e.reports_accepted,
            slot: &e.slot,
        }
    }

    /// Step 1 of a tick (docs/MODEL.md §7): forgets vehicles silent for `tick.drop_after_ms`
    /// unless the expiry rule leaves them standing (kept as ghosts, `tick.ghost_keep_ms`; one
    /// never seen to move plausibly only for `server.unproven_ghost_keep_ms`) or passing through
    /// the zone (`engine::retention`), then dead-reckons every latest report to `now_ms`. A
    /// vehicle flagged implausible is passed as stale (the engine then holds it: safe command,
    /// never a player).
    pub fn snapshot(&mut self, tick: u64, now_ms: u64) -> TickInput {
        let t = &self.config.tick;
        let unproven_keep_ms =
            f64::from(t.drop_after_ms) + f64::from(self.config.server.unproven_ghost_keep_ms);
        let before = self.entries.len();
        let mut vehicles = Vec::with_capacity(before);
        let mut refs = Vec::with_capacity(before);
        let (x, config) = (&self.intersection, &self.config);
        // One pass in id order: forget, keep as a ghost, or dead-reckon the latest report.
        self.entries.retain(|_, e| {
            let silent_ms = now_ms.saturating_sub(e.received_at_ms) as f64;
            let report_ref = |implausible| ReportRef {
                seq: e.latest.seq,
                sent_at_ms: e.latest.sent_at_ms,
                implausible,
            };
            let age_ms = report_age_ms(e, now_ms) as f64;
            match tick_view(
                &e.latest.report,
                silent_ms,
                age_ms,
                x,
                config,
                SPEED_MAX_MPS,
            ) {
                TickView::Remove => false,
                TickView::Ghost(_) if !e.proven && silent_ms > unproven_keep_ms => false,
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
        TickInput {
            snapshot: Snapshot { tick, vehicles },
            refs,
            expired: before - self.entries.len(),
        }
    }

    /// Step 5 of a tick: for every decision whose vehicle is still known, the next
    /// per-vehicle decision seq and the report it was computed from, handed to `send` with the
    /// vehicle's slot, in decision order. A vehicle removed while the engine ran is skipped.
    pub fn publish(
        &mut self,
        decisions: &[Decision],
        snapshot: &Snapshot,
        refs: &[ReportRef],
        mut send: impl FnMut(&Decision, u64, ReportRef, &D),
    ) {
        let from: BTreeMap<&str, ReportRef> = snapshot
            .vehicles
            .iter()
            .zip(refs)
            .map(|(v, r)| (v.id.as_str(), *r))
            .collect();
        for d in decisions {
            let (Some(e), Some(r)) = (
                self.entries.get_mut(&d.vehicle_id),
                from.get(d.vehicle_id.as_str()),
            ) else {
                continue;
            };
            e.decision_seq += 1;
            send(d, e.decision_seq, *r, &e.slot);
        }
    }
}

/// Whether `r` starts a new session of the vehicle whose latest report is `latest` (a restart,
/// a new trip): its sequence and send time start anew, and its first report is not compared
/// with the old session's.
fn starts_session(r: &StateReport, latest: &StateReport) -> bool {
    r.session.is_some() && r.session != latest.session
}

fn taken(id: &str) -> Refusal {
    Refusal::Taken {
        vehicle_id: id.to_string(),
    }
}

/// Age of an entry's latest report: from the earlier of its send time and its arrival, so a
/// vehicle clock ahead of the server's never makes a report look fresher than its arrival.
fn report_age_ms<D>(e: &Entry<D>, now_ms: u64) -> u64 {
    now_ms.saturating_sub(e.latest.sent_at_ms.min(e.received_at_ms))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenarios::paper_case;

    /// A table on the default layout and the paper's Case 3 vehicles as reports sent at 1 s.
    fn setup() -> (VehicleTable<u32>, Vec<StateReport>) {
        let config = Arc::new(Config::default());
        let x = Arc::new(Intersection::from_config(&config).unwrap());
        let snapshot = paper_case("paper-case3").unwrap().snapshot(&x);
        let reports = snapshot
            .vehicles
            .into_iter()
            .map(|report| StateReport {
                vehicle_id: report.id.clone(),
                session: None,
                seq: 1,
                sent_at_ms: 1_000,
                report,
            })
            .collect();
        (VehicleTable::new(config, x), reports)
    }

    fn peer() -> Holder {
        Holder::Peer(None)
    }

    #[test]
    fn an_accepted_report_is_in_the_next_snapshot_and_its_decisions_are_numbered() {
        let (mut table, reports) = setup();
        for (i, r) in reports.iter().enumerate() {
            let a = table
                .accept(r.clone(), Owner::Request, &peer(), 1_000, || i as u32)
                .unwrap();
            assert_eq!((a.seq, a.implausible), (1, false));
        }
        let input = table.snapshot(7, 1_050);
        assert_eq!(input.snapshot.tick, 7);
        assert_eq!(input.snapshot.vehicles.len(), reports.len());
        assert_eq!(input.refs.len(), reports.len());
        assert_eq!(input.expired, 0);
        // Dead-reckoned by 50 ms: the report's age is carried.
        assert!(input
            .snapshot
            .vehicles
            .iter()
            .all(|v| (v.report_age_ms - 50.0).abs() < 1e-9));
        let mut engine = crate::engine::Engine::new(Config::default()).unwrap();
        let decisions = engine
            .step(&input.snapshot, &mut crate::engine::Unlimited)
            .unwrap()
            .decisions;
        assert_eq!(decisions.len(), reports.len());
        let mut sent = Vec::new();
        for _ in 0..2 {
            table.publish(
                &decisions,
                &input.snapshot,
                &input.refs,
                |d, seq, r, slot| sent.push((d.vehicle_id.clone(), seq, r.seq, *slot)),
            );
        }
        assert_eq!(sent.len(), 2 * reports.len());
        let (first, second) = sent.split_at(reports.len());
        assert!(first.iter().all(|s| s.1 == 1) && second.iter().all(|s| s.1 == 2));
        // Each decision went to its own vehicle's slot.
        for (id, _, _, slot) in &sent {
            assert_eq!(reports[*slot as usize].vehicle_id, *id);
        }
    }

    #[test]
    fn a_refused_report_changes_nothing() {
        let (mut table, reports) = setup();
        let r = reports[0].clone();
        table
            .accept(r.clone(), Owner::Socket(1), &peer(), 1_000, || 0)
            .unwrap();
        let before = table.snapshot(1, 1_000);
        let refusals = [
            // Same seq again.
            (r.clone(), Owner::Socket(1), "stale_seq"),
            // Another socket, and a request, while it is bound to socket 1.
            (
                StateReport {
                    seq: 2,
                    ..r.clone()
                },
                Owner::Socket(2),
                "vehicle_taken",
            ),
            (
                StateReport {
                    seq: 2,
                    ..r.clone()
                },
                Owner::Request,
                "vehicle_taken",
            ),
            // Time went back although seq rose.
            (
                StateReport {
                    seq: 3,
                    sent_at_ms: 900,
                    ..r.clone()
                },
                Owner::Socket(1),
                "time_went_back",
            ),
        ];
        for (report, owner, code) in refusals.iter().cloned() {
            let e = table
                .accept(report, owner, &peer(), 1_000, || 9)
                .unwrap_err();
            assert_eq!(e.code(), code);
        }
        assert_eq!(table.len(), 1);
        assert_eq!(table.snapshot(1, 1_000), before);
        assert_eq!(table.slot(&r.vehicle_id), Some(&0));
    }

    #[test]
    fn a_full_table_refuses_new_vehicles_but_not_known_ones() {
        let (_, reports) = setup();
        let mut config = Config::default();
        config.tick.max_vehicles = 2;
        let config = Arc::new(config);
        let x = Arc::new(Intersection::from_config(&config).unwrap());
        let mut table: VehicleTable<()> = VehicleTable::new(config, x);
        for r in &reports[..2] {
            table
                .accept(r.clone(), Owner::Request, &peer(), 1_000, || ())
                .unwrap();
        }
        let e = table
            .accept(reports[2].clone(), Owner::Request, &peer(), 1_000, || ())
            .unwrap_err();
        assert_eq!(e, Refusal::TooManyVehicles { max: 2 });
        let next = StateReport {
            seq: 2,
            sent_at_ms: 1_100,
            ..reports[0].clone()
        };
        table
            .accept(next, Owner::Request, &peer(), 1_100, || ())
            .unwrap();
        assert_eq!(table.len(), 2);
    }

    /// The share per client is off at the table's size: a full table is `too_many_vehicles`
    /// for everyone; below it, a client's share binds first.
    #[test]
    fn the_share_per_client_is_off_at_the_tables_size() {
        let (_, reports) = setup();
        let mut checked = 0;
        for (per_peer, refused_at, expected) in [
            (2, 2, Refusal::TooManyVehicles { max: 2 }),
            (5, 2, Refusal::TooManyVehicles { max: 2 }),
            (
                1,
                1,
                Refusal::TooManyFromHolder {
                    per_holder: 1,
                    credential: false,
                },
            ),
        ] {
            let mut config = Config::default();
            config.tick.max_vehicles = 2;
            config.server.max_vehicles_per_peer = per_peer;
            let config = Arc::new(config);
            let x = Arc::new(Intersection::from_config(&config).unwrap());
            let mut table: VehicleTable<()> = VehicleTable::new(config, x);
            for r in &reports[..refused_at] {
                table
                    .accept(r.clone(), Owner::Request, &peer(), 1_000, || ())
                    .unwrap();
            }
            let e = table
                .accept(
                    reports[refused_at].clone(),
                    Owner::Request,
                    &peer(),
                    1_000,
                    || (),
                )
                .unwrap_err();
            assert_eq!(e, expected, "max_vehicles_per_peer = {per_peer}");
            checked += 1;
        }
        assert_eq!(checked, 3);
    }

    #[test]
    fn a_silent_vehicle_expires_from_the_snapshot() {
        let (mut table, reports) = setup();
        // Case 3's vehicles move: silent past the drop limit and the zone, they are forgotten.
        for r in &reports {
            table
                .accept(r.clone(), Owner::Request, &peer(), 1_000, || 0)
                .unwrap();
        }
        let later_ms = 1_000 + 600_000;
        let input = table.snapshot(2, later_ms);
        assert_eq!(input.expired, reports.len());
        assert!(input.snapshot.vehicles.is_empty() && table.is_empty());
    }
}
