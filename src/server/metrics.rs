//! Prometheus metrics of one server instance (`GET /metrics`).
//!
//! Each [`Metrics`] owns its own recorder (no process-global one), so several servers in one
//! process, as in the tests, keep separate counts. Labels are small fixed sets (class, reason
//! code, fallback kind, channel): never a vehicle id.

use metrics::{counter, gauge, histogram, Recorder};
use metrics_exporter_prometheus::{
    Matcher, PrometheusBuilder, PrometheusHandle, PrometheusRecorder,
};

/// Bucket bounds of the tick-duration histogram, in seconds.
const TICK_BUCKETS_S: [f64; 14] = [
    0.0001, 0.00025, 0.0005, 0.001, 0.0025, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0,
];

/// The metrics of one server.
pub struct Metrics {
    recorder: PrometheusRecorder,
    handle: PrometheusHandle,
}

impl std::fmt::Debug for Metrics {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Metrics")
    }
}

impl Default for Metrics {
    fn default() -> Self {
        Metrics::new()
    }
}

/// What a metric is, for its `# TYPE` line.
#[derive(Clone, Copy)]
enum Kind {
    Counter,
    Gauge,
    /// A histogram in seconds.
    Seconds,
}

/// Every metric the server exports, with its `# HELP` text.
const DESCRIBED: &[(Kind, &str, &str)] = &[
    (Kind::Seconds, "rsu_tick_duration_seconds", "wall time of one tick: snapshot, engine step and publishing"),
    (Kind::Seconds, "rsu_solve_duration_seconds", "wall time of the engine's step alone"),
    (Kind::Counter, "rsu_ticks_total", "ticks run"),
    (Kind::Counter, "rsu_tick_overruns_total", "ticks that took longer than the tick period"),
    (Kind::Counter, "rsu_ticks_skipped_total", "tick instants skipped because the loop was late"),
    (Kind::Counter, "rsu_tick_errors_total", "ticks whose snapshot the engine refused"),
    (Kind::Gauge, "rsu_vehicles", "known vehicles by class (RV, PV, OV) at the last tick"),
    (Kind::Gauge, "rsu_vehicles_stale", "stale or held vehicles at the last tick"),
    (Kind::Counter, "rsu_reports_accepted_total", "state reports accepted"),
    (Kind::Counter, "rsu_reports_rejected_total", "state reports refused, by reason code"),
    (Kind::Counter, "rsu_http_refusals_total", "HTTP requests answered with a problem (RFC 9457), by code: limits reached (too_many_monitors, over_capacity, body_timeout, ...), bad input, credentials"),
    (Kind::Counter, "rsu_reports_implausible_total", "accepted reports with a physically implausible jump"),
    (Kind::Counter, "rsu_decisions_sent_total", "decisions delivered, by transport"),
    (Kind::Counter, "rsu_decisions_total", "decisions computed"),
    (Kind::Counter, "rsu_solver_sweeps_total", "Gauss-Seidel sweeps"),
    (Kind::Counter, "rsu_solver_best_responses_total", "best responses"),
    (Kind::Counter, "rsu_solver_qp_solves_total", "QP subproblems solved"),
    (Kind::Counter, "rsu_solver_qp_iterations_total", "active-set iterations of the dense QP method"),
    (Kind::Counter, "rsu_solver_qp_reference_solves_total", "QP subproblems the dense method could not settle, solved by Clarabel instead"),
    (Kind::Counter, "rsu_overrides_total", "safety supervisor overrides by rule (yield, yield_in_zone, gap, ttc, following, non_compliant, emergency)"),
    (Kind::Counter, "rsu_overridden_decisions_total", "decisions the safety supervisor changed"),
    (Kind::Counter, "rsu_giving_way_in_zone_total", "vehicle-ticks of committed vehicles the priority order puts after one that can still stop (giving way inside the zone)"),
    (Kind::Counter, "rsu_comfort_exceedances_total", "overrides braking harder than the jerk limit allows"),
    (Kind::Counter, "rsu_solver_budget_exhausted_total", "ticks whose solve hit the wall-clock budget"),
    (Kind::Counter, "rsu_fallbacks_total", "decisions from the fallback chain, by kind"),
    (Kind::Gauge, "rsu_ws_connections", "open WebSockets by channel (vehicle, monitor)"),
    (Kind::Counter, "rsu_connections_refused_total", "TCP connections closed at once, by reason (per_peer: max_connections_per_peer; full: max_connections with none idle)"),
    (Kind::Counter, "rsu_connections_closed_total", "connections the server closed, by reason (evicted: idle, to admit a new one at max_connections; idle_timeout; header_timeout; header_too_large: answered 431; malformed_http: answered 400 without a body; tls_handshake)"),
    (Kind::Counter, "rsu_ws_closed_total", "WebSockets the server closed for a fault of the peer, by reason (send_timeout, pong_timeout, protocol, utf8, too_big, message_rate)"),
    (Kind::Counter, "rsu_vehicles_removed_total", "vehicles removed, by reason (expired, bye, deleted)"),
    (Kind::Counter, "rsu_monitor_frames_skipped_total", "monitor frames a slow monitor socket skipped"),
];

impl Metrics {
    pub fn new() -> Metrics {
        let recorder = PrometheusBuilder::new()
            .set_buckets_for_metric(Matcher::Suffix("_duration_seconds".into()), &TICK_BUCKETS_S)
            .expect("the bucket list is not empty")
            .build_recorder();
        let handle = recorder.handle();
        let m = Metrics { recorder, handle };
        m.with(|| {
            use metrics::{describe_counter, describe_gauge, describe_histogram, Unit};
            for &(kind, name, help) in DESCRIBED {
                match kind {
                    Kind::Counter => describe_counter!(name, help),
                    Kind::Gauge => describe_gauge!(name, help),
                    Kind::Seconds => describe_histogram!(name, Unit::Seconds, help),
                }
            }
        });
        m
    }

    /// Runs `f` with this server's recorder as the recorder of the `metrics` macros. `f` must
    /// not await (the recorder is bound to the current thread for the duration of the call).
    pub fn with<T>(&self, f: impl FnOnce() -> T) -> T {
        metrics::with_local_recorder(&self.recorder as &dyn Recorder, f)
    }

    /// The Prometheus text exposition.
    pub fn render(&self) -> String {
        self.handle.run_upkeep();
        self.handle.render()
    }

    pub fn count(&self, name: &'static str, n: u64) {
        self.with(|| counter!(name).increment(n));
    }

    pub fn count_labelled(&self, name: &'static str, label: &'static str, value: &'static str) {
        self.with(|| counter!(name, label => value).increment(1));
    }

    pub fn gauge_add(&self, name: &'static str, label: &'static str, value: &'static str, d: f64) {
        self.with(|| gauge!(name, label => value).increment(d));
    }

    pub fn seconds(&self, name: &'static str, s: f64) {
        self.with(|| histogram!(name).record(s));
    }
}
