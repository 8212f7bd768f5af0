//! What the load measures: HDR histograms of report-to-decision latency (from each report's
//! *intended* send time, so a client that falls behind shows up as latency rather than as fewer
//! samples) and of tick-to-delivery, counters of decisions missed, late, stale and of reports
//! superseded, reports rejected by reason and errors by kind; and the summary of
//! `rsu load --format json` (its fields are in docs/OUTPUTS.md).

use crate::stats::histogram_quantile;
use hdrhistogram::Histogram;
use serde::Serialize;
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;

/// Largest latency a histogram holds (µs); longer ones are recorded as this.
const HIST_MAX_US: u64 = 60_000_000;

fn histogram() -> Histogram<u64> {
    Histogram::new_with_bounds(1, HIST_MAX_US, 3).expect("static histogram bounds are valid")
}

/// Counters and histograms shared by every client of a run.
pub struct Stats {
    pub reports_sent: AtomicU64,
    /// Report times at which a vehicle sent nothing: it waited behind its lane's front vehicle.
    pub reports_withheld: AtomicU64,
    pub decisions_received: AtomicU64,
    inner: Mutex<Inner>,
}

struct Inner {
    latency_us: Histogram<u64>,
    tick_to_delivery_us: Histogram<u64>,
    stale_decisions: u64,
    late_decisions: u64,
    missed_decisions: u64,
    superseded_reports: u64,
    rejected: BTreeMap<String, u64>,
    errors: BTreeMap<String, u64>,
    vehicles_served: u64,
    vehicles_without_decision: u64,
}

/// What one decision told the client about its timing.
#[derive(Debug, Clone, Copy)]
pub struct DecisionTiming {
    /// From the intended send time of the report it was the first decision from (None if it
    /// was not the first from any report this client still waited on).
    pub latency_us: Option<u64>,
    pub tick_to_delivery_us: u64,
    /// Per-vehicle decision seqs skipped since the previous decision this client received.
    pub missed: u64,
    /// Received after its `valid_until_ms`.
    pub late: bool,
    /// The server marked it `stale` (the report it had was too old).
    pub stale: bool,
    /// Reports that were overtaken by a newer one before any decision was computed from them.
    pub superseded: u64,
}

impl Default for Stats {
    fn default() -> Self {
        Stats {
            reports_sent: AtomicU64::new(0),
            reports_withheld: AtomicU64::new(0),
            decisions_received: AtomicU64::new(0),
            inner: Mutex::new(Inner {
                latency_us: histogram(),
                tick_to_delivery_us: histogram(),
                stale_decisions: 0,
                late_decisions: 0,
                missed_decisions: 0,
                superseded_reports: 0,
                rejected: BTreeMap::new(),
                errors: BTreeMap::new(),
                vehicles_served: 0,
                vehicles_without_decision: 0,
            }),
        }
    }
}

impl Stats {
    fn lock(&self) -> std::sync::MutexGuard<'_, Inner> {
        self.inner.lock().unwrap_or_else(|p| p.into_inner())
    }

    pub fn report_sent(&self) {
        self.reports_sent.fetch_add(1, Ordering::Relaxed);
    }

    pub fn report_withheld(&self) {
        self.reports_withheld.fetch_add(1, Ordering::Relaxed);
    }

    pub fn decision(&self, t: DecisionTiming) {
        self.decisions_received.fetch_add(1, Ordering::Relaxed);
        let mut s = self.lock();
        if let Some(l) = t.latency_us {
            s.latency_us.saturating_record(l.max(1));
        }
        s.tick_to_delivery_us
            .saturating_record(t.tick_to_delivery_us.max(1));
        s.missed_decisions += t.missed;
        s.late_decisions += u64::from(t.late);
        s.stale_decisions += u64::from(t.stale);
        s.superseded_reports += t.superseded;
    }

    /// A report the server refused, by its problem `code`.
    pub fn rejected(&self, code: &str) {
        *self.lock().rejected.entry(code.to_string()).or_default() += 1;
    }

    /// A client-side failure: `connect`, `closed`, `timeout`, `http`, `protocol`.
    pub fn error(&self, kind: &str) {
        *self.lock().errors.entry(kind.to_string()).or_default() += 1;
    }

    /// A vehicle's client session ended; `reports` and `decisions` are its own counts.
    pub fn vehicle_done(&self, reports: u64, decisions: u64) {
        let mut s = self.lock();
        s.vehicles_served += 1;
        // Three reports span three report periods: enough for a decision at any tick rate the
        // report rate keeps up with.
        if reports >= 3 && decisions == 0 {
            s.vehicles_without_decision += 1;
        }
    }

    /// Errors of every kind, rejected reports included.
    pub fn errors_total(&self) -> u64 {
        let s = self.lock();
        s.errors.values().sum::<u64>() + s.rejected.values().sum::<u64>()
    }

    pub fn summary(&self, head: SummaryHead, world: WorldCounts) -> Summary {
        let s = self.lock();
        let ms = |h: &Histogram<u64>, q: f64| histogram_quantile(h, q) as f64 / 1000.0;
        let max = |h: &Histogram<u64>| h.max() as f64 / 1000.0;
        let reports_sent = self.reports_sent.load(Ordering::Relaxed);
        let errors = s.errors.values().sum::<u64>() + s.rejected.values().sum::<u64>();
        let d = head.duration_s.max(1e-9);
        Summary {
            protocol: head.protocol,
            vehicles: head.vehicles,
            duration_s: head.duration_s,
            reports_sent,
            decisions_received: self.decisions_received.load(Ordering::Relaxed),
            errors,
            stale_decisions: s.stale_decisions,
            latency_ms: Quantiles {
                p50: ms(&s.latency_us, 0.5),
                p90: ms(&s.latency_us, 0.9),
                p99: ms(&s.latency_us, 0.99),
                p999: ms(&s.latency_us, 0.999),
                max: max(&s.latency_us),
            },
            tick_to_delivery_ms: Short {
                p50: ms(&s.tick_to_delivery_us, 0.5),
                p99: ms(&s.tick_to_delivery_us, 0.99),
                max: max(&s.tick_to_delivery_us),
            },
            collisions: world.collisions,
            completed: world.completed,
            report_hz: head.report_hz,
            reports_per_s_requested: head.vehicles as f64 * head.report_hz,
            reports_per_s_achieved: reports_sent as f64 / d,
            reports_withheld: self.reports_withheld.load(Ordering::Relaxed),
            demand_vph: head.demand_vph,
            completed_per_h: world.completed as f64 * 3600.0 / d,
            late_decisions: s.late_decisions,
            missed_decisions: s.missed_decisions,
            superseded_reports: s.superseded_reports,
            latency_samples: s.latency_us.len(),
            expiry_rule_applied: world.expiry_rule_applied,
            rejected: s.rejected.clone(),
            errors_by_kind: s.errors.clone(),
            vehicles_entered: world.entered,
            vehicles_served: s.vehicles_served,
            vehicles_without_decision: s.vehicles_without_decision,
            arrivals_unserved: world.arrivals_unserved,
            vehicles_left_unadmitted: world.left_unadmitted,
            clients_gave_up: world.clients_gave_up,
            seed: head.seed,
        }
    }
}

/// The run's parameters as the summary states them.
#[derive(Debug, Clone)]
pub struct SummaryHead {
    pub protocol: &'static str,
    pub vehicles: usize,
    pub duration_s: f64,
    pub report_hz: f64,
    pub demand_vph: Option<f64>,
    pub seed: u64,
}

/// What the simulated world counted.
#[derive(Debug, Clone, Copy, Default)]
pub struct WorldCounts {
    pub collisions: u32,
    pub completed: u32,
    pub entered: u32,
    pub expiry_rule_applied: u64,
    pub arrivals_unserved: u64,
    pub left_unadmitted: u64,
    pub clients_gave_up: usize,
}

#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
pub struct Quantiles {
    pub p50: f64,
    pub p90: f64,
    pub p99: f64,
    pub p999: f64,
    pub max: f64,
}

#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
pub struct Short {
    pub p50: f64,
    pub p99: f64,
    pub max: f64,
}

/// `rsu load --format json`: the summary fields first, then the rest.
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    pub protocol: &'static str,
    pub vehicles: usize,
    pub duration_s: f64,
    pub reports_sent: u64,
    pub decisions_received: u64,
    /// Client errors of every kind plus reports the server refused.
    pub errors: u64,
    /// Decisions the server marked `stale`.
    pub stale_decisions: u64,
    pub latency_ms: Quantiles,
    pub tick_to_delivery_ms: Short,
    pub collisions: u32,
    pub completed: u32,
    pub report_hz: f64,
    pub reports_per_s_requested: f64,
    pub reports_per_s_achieved: f64,
    /// Report times at which a vehicle sent nothing because it waited, unplaced, behind its
    /// lane's front vehicle (`fleet`): with `reports_sent` about `reports_per_s_requested` times
    /// the duration.
    pub reports_withheld: u64,
    /// Requested demand per approach lane (veh/h); `null`: saturated.
    pub demand_vph: Option<f64>,
    pub completed_per_h: f64,
    /// Decisions received after their `valid_until_ms`.
    pub late_decisions: u64,
    /// Per-vehicle decision seqs a client never received.
    pub missed_decisions: u64,
    /// Reports overtaken by a newer report before a decision was computed from them.
    pub superseded_reports: u64,
    pub latency_samples: u64,
    /// Times a driving vehicle's decision expired and it fell back to the expiry rule.
    pub expiry_rule_applied: u64,
    pub rejected: BTreeMap<String, u64>,
    pub errors_by_kind: BTreeMap<String, u64>,
    /// Vehicles that entered the decision zone.
    pub vehicles_entered: u32,
    /// Vehicle sessions the clients ran (queued, driving, or both).
    pub vehicles_served: u64,
    /// Vehicles that sent at least three reports (over all their sessions) and never received
    /// a decision.
    pub vehicles_without_decision: u64,
    /// Arrivals (`--demand-vph`) that no client was free to drive.
    pub arrivals_unserved: u64,
    /// Queue heads the daemon never decided for (it refused them: a full table, say) that left
    /// instead of entering the zone undecided.
    pub vehicles_left_unadmitted: u64,
    /// Clients that gave up after failed sessions in a row (the server gone or refusing
    /// connections); the run ends early once every client has.
    pub clients_gave_up: usize,
    pub seed: u64,
}

impl Summary {
    /// The human-readable table.
    pub fn table(&self) -> String {
        let mut o = String::new();
        let l = &self.latency_ms;
        let t = &self.tick_to_delivery_ms;
        o.push_str(&format!(
            "load: {} vehicles over {} for {:.1} s at {} Hz (seed {})\n",
            self.vehicles, self.protocol, self.duration_s, self.report_hz, self.seed
        ));
        o.push_str(&format!(
            "reports sent {}  ({:.0}/s of {:.0}/s requested)  withheld while waiting {}  \
             decisions received {}\n",
            self.reports_sent,
            self.reports_per_s_achieved,
            self.reports_per_s_requested,
            self.reports_withheld,
            self.decisions_received
        ));
        o.push_str(&format!(
            "report→decision ms  p50 {:.1}  p90 {:.1}  p99 {:.1}  p99.9 {:.1}  max {:.1}  (n = {})\n",
            l.p50, l.p90, l.p99, l.p999, l.max, self.latency_samples
        ));
        o.push_str(&format!(
            "tick→delivery ms    p50 {:.2}  p99 {:.2}  max {:.2}\n",
            t.p50, t.p99, t.max
        ));
        o.push_str(&format!(
            "decisions missed {}  late {}  stale {}  reports superseded {}  expiry rule applied {}\n",
            self.missed_decisions,
            self.late_decisions,
            self.stale_decisions,
            self.superseded_reports,
            self.expiry_rule_applied
        ));
        o.push_str(&format!(
            "vehicles entered {}  completed {} ({:.0}/h)  without a decision {}  left unadmitted {}  \
             collisions {}\n",
            self.vehicles_entered,
            self.completed,
            self.completed_per_h,
            self.vehicles_without_decision,
            self.vehicles_left_unadmitted,
            self.collisions
        ));
        o.push_str(&format!(
            "errors {}  by kind {:?}  rejected {:?}\n",
            self.errors, self.errors_by_kind, self.rejected
        ));
        o
    }
}
