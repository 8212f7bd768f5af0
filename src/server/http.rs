//! The REST handlers (`api/openapi.yaml`): vehicle state reports with optional long-poll, the
//! vehicle table, status, geometry, mode changes, metrics, liveness and readiness.
//!
//! Bodies are read here within the configured byte limit and time (413 and 408 as problem JSON,
//! not a bare status) and parsed by [`super::wire`]; every refusal is a [`Rejection`].

use super::app::ConnCtx;
use super::auth;
use super::problem::Rejection;
use super::state::{now_ms, Shared};
use super::tick::summary;
use super::wire::{self, StateAnswer};
use crate::table::Owner;
use axum::body::Body;
use axum::extract::{FromRequestParts, Path, RawQuery, State};
use axum::http::request::Parts;
use axum::http::{header, HeaderMap, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::{Extension, Json};
use serde_json::Value;
use std::sync::Arc;
use std::time::Duration;

pub type AppState = Arc<Shared>;

/// The `{id}` of a vehicle route as text. An id that is not UTF-8 once percent-decoded is 400
/// `invalid_vehicle_id` as problem JSON (axum's own rejection is plain text); what the text
/// may hold is `wire::check_id`'s rule, which the handlers apply after authentication.
pub struct VehicleId(pub String);

impl<S: Send + Sync> FromRequestParts<S> for VehicleId {
    type Rejection = Rejection;

    async fn from_request_parts(parts: &mut Parts, state: &S) -> Result<Self, Rejection> {
        match Path::<String>::from_request_parts(parts, state).await {
            Ok(Path(id)) => Ok(VehicleId(id)),
            Err(e) => Err(Rejection::new(
                StatusCode::BAD_REQUEST,
                "invalid_vehicle_id",
                format!("the vehicle id in the path is unusable: {}", e.body_text()),
            )
            .with_field("vehicle_id")),
        }
    }
}

/// Reads a JSON body within `max_body_bytes` and `body_read_timeout_ms`.
async fn read_json(shared: &Shared, headers: &HeaderMap, body: Body) -> Result<Value, Rejection> {
    let ct = headers
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .unwrap_or("");
    let mime = ct.split(';').next().unwrap_or("").trim();
    if !(mime.eq_ignore_ascii_case("application/json") || mime.ends_with("+json")) {
        return Err(Rejection::new(
            StatusCode::UNSUPPORTED_MEDIA_TYPE,
            "unsupported_media_type",
            "the body must be JSON (Content-Type: application/json)",
        ));
    }
    let limit = shared.config.server.max_body_bytes as usize;
    let too_large = || {
        Rejection::new(
            StatusCode::PAYLOAD_TOO_LARGE,
            "body_too_large",
            format!("the body is larger than {limit} bytes (server.max_body_bytes)"),
        )
    };
    if let Some(len) = headers
        .get(header::CONTENT_LENGTH)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.parse::<u64>().ok())
    {
        if len > limit as u64 {
            return Err(too_large());
        }
    }
    let wait_ms = shared.config.server.body_read_timeout_ms;
    let read = axum::body::to_bytes(body, limit);
    let bytes = tokio::time::timeout(Duration::from_millis(u64::from(wait_ms)), read)
        .await
        .map_err(|_| {
            Rejection::new(
                StatusCode::REQUEST_TIMEOUT,
                "body_timeout",
                format!(
                    "the body did not arrive within {wait_ms} ms (server.body_read_timeout_ms)"
                ),
            )
        })?
        .map_err(|_| too_large())?;
    wire::parse_json(&bytes)
}

fn wait_next(query: Option<&str>) -> Result<bool, Rejection> {
    let mut wait = false;
    for pair in query.unwrap_or("").split('&').filter(|p| !p.is_empty()) {
        match pair.split_once('=') {
            Some(("wait", "next")) => wait = true,
            Some(("wait", _)) | None if pair.starts_with("wait") => {
                return Err(Rejection::field("wait", "the only value is `next`"))
            }
            _ => {
                return Err(Rejection::field(
                    pair.split('=').next().unwrap_or(pair),
                    "unknown query parameter",
                ))
            }
        }
    }
    Ok(wait)
}

pub async fn post_state(
    State(shared): State<AppState>,
    VehicleId(id): VehicleId,
    RawQuery(query): RawQuery,
    conn: Option<Extension<ConnCtx>>,
    headers: HeaderMap,
    body: Body,
) -> Result<Response, Rejection> {
    let counted = |e: Rejection| {
        shared.reject_counted(&e);
        e
    };
    let credential = auth::credential(&shared.config.server, &headers)?;
    wire::check_id(&id).map_err(counted)?;
    credential.may_report_for(&id).map_err(counted)?;
    let wait = wait_next(query.as_deref()).map_err(counted)?;
    let v = read_json(&shared, &headers, body).await.map_err(counted)?;
    let report = wire::parse_state(&v, Some(&id), &shared.intersection).map_err(counted)?;
    let holder = credential.holder(conn.map(|c| c.0.peer()));
    let accepted = shared.accept(report, Owner::Request, &holder, now_ms())?;
    let mut rx = accepted.decisions;
    let decision = if wait {
        let timeout = Duration::from_millis(u64::from(shared.config.server.long_poll_timeout_ms));
        let seq = accepted.seq;
        let next = async {
            loop {
                if rx.changed().await.is_err() {
                    return Err(Rejection::not_found(format!(
                        "vehicle {id} was removed while waiting"
                    )));
                }
                let d = rx.borrow_and_update().as_deref().cloned();
                if let Some(d) = d.filter(|d| d.report_seq >= seq) {
                    return Ok(d);
                }
            }
        };
        tokio::select! {
            r = next => Some(r?),
            _ = tokio::time::sleep(timeout) => return Err(Rejection::new(
                StatusCode::GATEWAY_TIMEOUT,
                "no_decision_in_time",
                format!("no decision from this report within {} ms", timeout.as_millis()),
            )),
            _ = shared.shutdown.cancelled() => return Err(shutting_down()),
        }
    } else {
        rx.borrow().as_deref().cloned()
    };
    if decision.is_some() {
        shared
            .metrics
            .count_labelled("rsu_decisions_sent_total", "transport", "http");
    }
    let now = now_ms();
    Ok(Json(StateAnswer {
        vehicle_id: id,
        report_seq: accepted.seq,
        implausible: accepted.implausible,
        decision: decision.map(|d| d.sent_at(now)),
    })
    .into_response())
}

fn shutting_down() -> Rejection {
    Rejection::new(
        StatusCode::SERVICE_UNAVAILABLE,
        "shutting_down",
        "the server is shutting down",
    )
}

/// `GET /v1/vehicles`.
pub async fn list_vehicles(
    State(shared): State<AppState>,
    headers: HeaderMap,
) -> Result<Response, Rejection> {
    auth::vehicle(&shared.config.server, &headers)?;
    let vehicles = shared.vehicles();
    Ok(Json(wire::VehicleList {
        server_time_ms: now_ms(),
        vehicles,
    })
    .into_response())
}

/// `GET /v1/vehicles/{id}`.
pub async fn get_vehicle(
    State(shared): State<AppState>,
    VehicleId(id): VehicleId,
    headers: HeaderMap,
) -> Result<Response, Rejection> {
    auth::vehicle(&shared.config.server, &headers)?;
    wire::check_id(&id)?;
    match shared.vehicle(&id) {
        Some(v) => Ok(Json(v).into_response()),
        None => Err(Rejection::not_found(format!("no vehicle {id}"))),
    }
}

/// `DELETE /v1/vehicles/{id}`: the operator, or a vehicle token for a vehicle that is not bound
/// to an open WebSocket (a vehicle on a socket leaves with `bye`).
pub async fn delete_vehicle(
    State(shared): State<AppState>,
    VehicleId(id): VehicleId,
    headers: HeaderMap,
) -> Result<Response, Rejection> {
    let credential = auth::credential(&shared.config.server, &headers)?;
    let caller = credential.caller();
    wire::check_id(&id)?;
    credential.may_report_for(&id)?;
    match shared.socket_of(&id) {
        None => return Err(Rejection::not_found(format!("no vehicle {id}"))),
        Some(Some(_)) if caller == auth::Caller::Vehicle => {
            return Err(Rejection::forbidden(
                "the vehicle is bound to an open WebSocket: it leaves with `bye`, or the operator removes it",
            ))
        }
        Some(_) => {}
    }
    if shared.remove(&id, "deleted") {
        tracing::info!(vehicle = %id, "vehicle removed");
        Ok(StatusCode::NO_CONTENT.into_response())
    } else {
        Err(Rejection::not_found(format!("no vehicle {id}")))
    }
}

/// `GET /v1/status`.
pub async fn status(State(shared): State<AppState>) -> Response {
    let s = shared.status();
    let cfg = &shared.config;
    let (mode, requested) = shared.mode();
    Json(wire::Status {
        version: env!("CARGO_PKG_VERSION"),
        protocol: wire::PROTOCOL,
        uptime_s: shared.started.elapsed().as_secs_f64(),
        server_time_ms: now_ms(),
        tick_period_ms: cfg.tick.period_ms,
        tick_rate_hz: 1000.0 / f64::from(cfg.tick.period_ms),
        ticks_run: s.ticks_run,
        overruns: s.overruns,
        ticks_skipped: s.skipped,
        tick_errors: s.errors,
        isolated_vehicles: s.isolated,
        budget_exhausted: s.budget_exhausted,
        mode,
        mode_requested: requested,
        vehicles: shared.vehicle_count(),
        vehicles_per_class: wire::PerClass {
            RV: s.class_counts[0],
            PV: s.class_counts[1],
            OV: s.class_counts[2],
        },
        vehicles_stale: s.stale,
        solve_ms: wire::Quantiles::of(&summary(&s.solve_ms)),
        tick_ms: wire::Quantiles::of(&summary(&s.tick_ms)),
        fallbacks: wire::FallbackCounts {
            p_zero: s.fallbacks_p_zero,
            noncooperative: s.fallbacks_noncooperative,
            safe_stop: s.fallbacks_safe_stop,
        },
        ready: shared.ready().is_ok(),
    })
    .into_response()
}

/// `GET /v1/intersection`.
pub async fn intersection(State(shared): State<AppState>) -> Response {
    (
        [(
            header::CONTENT_TYPE,
            HeaderValue::from_static("application/json"),
        )],
        shared.intersection_json.clone(),
    )
        .into_response()
}

/// `PUT /v1/mode`: takes effect from the next tick.
pub async fn put_mode(
    State(shared): State<AppState>,
    headers: HeaderMap,
    body: Body,
) -> Result<Response, Rejection> {
    auth::admin(&shared.config.server, &headers)?;
    let v = read_json(&shared, &headers, body).await?;
    let mode = wire::parse_mode(&v)?;
    let (previous, _) = shared.mode();
    shared.request_mode(mode);
    tracing::info!(%previous, requested = %mode, "mode change requested");
    Ok(Json(wire::ModeAnswer {
        mode,
        previous,
        effective: "next_tick",
    })
    .into_response())
}

/// `GET /metrics`.
pub async fn metrics(State(shared): State<AppState>) -> Response {
    (
        [(
            header::CONTENT_TYPE,
            HeaderValue::from_static("text/plain; version=0.0.4; charset=utf-8"),
        )],
        shared.metrics.render(),
    )
        .into_response()
}

/// `GET /`: the live dashboard, one self-contained page (no external resources) that draws the
/// intersection and its vehicles from the REST API.
pub async fn dashboard() -> Response {
    (
        [
            (
                header::CONTENT_TYPE,
                HeaderValue::from_static("text/html; charset=utf-8"),
            ),
            (header::CACHE_CONTROL, HeaderValue::from_static("no-store")),
            (
                header::X_CONTENT_TYPE_OPTIONS,
                HeaderValue::from_static("nosniff"),
            ),
        ],
        include_str!("dashboard.html"),
    )
        .into_response()
}

/// `GET /healthz`: the process answers.
pub async fn healthz() -> Response {
    Json(wire::Health { status: "ok" }).into_response()
}

/// `GET /readyz`: the tick loop runs and is on time.
pub async fn readyz(State(shared): State<AppState>) -> Response {
    match shared.ready() {
        Ok(()) => Json(wire::Readiness {
            ready: true,
            reason: None,
        })
        .into_response(),
        Err(reason) => (
            StatusCode::SERVICE_UNAVAILABLE,
            Json(wire::Readiness {
                ready: false,
                reason: Some(reason),
            }),
        )
            .into_response(),
    }
}

/// Any other path.
pub async fn not_found() -> Rejection {
    Rejection::not_found("no such resource")
}

/// A known path with another method.
pub async fn method_not_allowed() -> Rejection {
    Rejection::new(
        StatusCode::METHOD_NOT_ALLOWED,
        "method_not_allowed",
        "this resource does not take that method",
    )
}
