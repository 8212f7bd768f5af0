//! The WebSocket channels (`api/asyncapi.yaml`).
//!
//! `GET /v1/ws` carries one vehicle: the first accepted `state` binds the socket to its
//! `vehicle_id`; from then on the socket receives that vehicle's `decision` every tick, and a
//! `state` for any other id is refused with an `error` (`vehicle_mismatch`) and changes nothing.
//! The socket's only queue towards the vehicle is the vehicle's `watch` channel: a reader that
//! falls behind gets the newest decision, never a backlog.
//!
//! `GET /v1/ws/monitor` streams one frame per tick (the snapshot the engine saw and every
//! decision), through a bounded broadcast queue: a monitor that falls more than
//! `monitor_queue_frames` behind skips to the newest and is told how many it missed.
//!
//! Close codes: 1000 after `bye`, 1001 on server shutdown, 1008 after
//! `max_consecutive_errors` invalid messages in a row, 1009 for a message over
//! `max_frame_bytes`, 4000 when the vehicle was removed (operator, or expiry).

use super::auth;
use super::http::AppState;
use super::problem::Rejection;
use super::state::{now_ms, DecisionRx, Owner, Shared};
use super::wire::{self, ClientMessage, ErrorMsg, Welcome};
use axum::extract::ws::{CloseFrame, Message, Utf8Bytes, WebSocket, WebSocketUpgrade};
use axum::extract::State;
use axum::http::{HeaderMap, StatusCode};
use axum::response::{IntoResponse, Response};
use serde_json::Value;
use std::sync::Arc;
use tokio::sync::broadcast::error::RecvError;
use tracing::debug;

pub const CLOSE_NORMAL: u16 = 1000;
pub const CLOSE_GOING_AWAY: u16 = 1001;
pub const CLOSE_POLICY: u16 = 1008;
pub const CLOSE_TOO_BIG: u16 = 1009;
pub const CLOSE_VEHICLE_REMOVED: u16 = 4000;

fn welcome(shared: &Shared, channel: &'static str) -> Message {
    let cfg = &shared.config;
    let w = Welcome {
        type_: "welcome",
        protocol: wire::PROTOCOL,
        channel,
        server_time_ms: now_ms(),
        tick_period_ms: cfg.tick.period_ms,
        decision_validity_ticks: cfg.tick.decision_validity_ticks,
        mode: shared.mode().0,
        max_frame_bytes: cfg.server.max_frame_bytes,
    };
    Message::Text(Utf8Bytes::from(
        serde_json::to_string(&w).unwrap_or_default(),
    ))
}

fn close(code: u16, reason: &'static str) -> Message {
    Message::Close(Some(CloseFrame {
        code,
        reason: Utf8Bytes::from_static(reason),
    }))
}

fn error_message(r: &Rejection, seq: Option<u64>) -> Message {
    Message::Text(Utf8Bytes::from(
        serde_json::to_string(&ErrorMsg::of(r, seq)).unwrap_or_default(),
    ))
}

fn limits(upgrade: WebSocketUpgrade, shared: &Shared) -> WebSocketUpgrade {
    let max = shared.config.server.max_frame_bytes as usize;
    upgrade.max_message_size(max).max_frame_size(max)
}

/// `GET /v1/ws`.
pub async fn vehicle_socket(
    State(shared): State<AppState>,
    headers: HeaderMap,
    upgrade: WebSocketUpgrade,
) -> Result<Response, Rejection> {
    auth::vehicle(&shared.config.server, &headers)?;
    if shared.shutdown.is_cancelled() {
        return Err(Rejection::new(
            StatusCode::SERVICE_UNAVAILABLE,
            "shutting_down",
            "the server is shutting down",
        ));
    }
    let conn = shared.next_conn_id();
    Ok(limits(upgrade, &shared)
        .on_upgrade(move |socket| {
            let tracker = shared.sockets.clone();
            tracker.track_future(vehicle_loop(shared, socket, conn))
        })
        .into_response())
}

/// Waits for the next decision; pending forever while the socket has no vehicle yet.
async fn next_decision(rx: &mut Option<DecisionRx>) -> Result<(), ()> {
    match rx {
        Some(rx) => rx.changed().await.map_err(|_| ()),
        None => std::future::pending().await,
    }
}

async fn vehicle_loop(shared: Arc<Shared>, mut socket: WebSocket, conn: u64) {
    shared
        .metrics
        .gauge_add("rsu_ws_connections", "channel", "vehicle", 1.0);
    let mut bound: Option<String> = None;
    let mut rx: Option<DecisionRx> = None;
    let mut errors = 0u32;
    let max_errors = shared.config.server.max_consecutive_errors;
    let _ = socket.send(welcome(&shared, "vehicle")).await;
    loop {
        tokio::select! {
            biased;
            _ = shared.shutdown.cancelled() => {
                let _ = socket.send(close(CLOSE_GOING_AWAY, "server shutting down")).await;
                break;
            }
            changed = next_decision(&mut rx) => {
                if changed.is_err() {
                    // The vehicle was removed (operator or expiry).
                    let _ = socket.send(close(CLOSE_VEHICLE_REMOVED, "vehicle removed")).await;
                    break;
                }
                let text = rx
                    .as_mut()
                    .and_then(|rx| rx.borrow_and_update().as_deref().map(|d| d.to_json(now_ms())));
                if let Some(text) = text {
                    if socket.send(Message::Text(Utf8Bytes::from(text))).await.is_err() {
                        break;
                    }
                    shared.metrics.count_labelled("rsu_decisions_sent_total", "transport", "ws");
                }
            }
            msg = socket.recv() => {
                let text = match msg {
                    Some(Ok(Message::Text(t))) => t,
                    Some(Ok(Message::Binary(_))) => {
                        let r = Rejection::new(StatusCode::BAD_REQUEST, "unsupported_frame", "send JSON text frames, not binary");
                        errors += 1;
                        if socket.send(error_message(&r, None)).await.is_err() { break; }
                        if errors >= max_errors {
                            let _ = socket.send(close(CLOSE_POLICY, "too many invalid messages")).await;
                            break;
                        }
                        continue;
                    }
                    Some(Ok(Message::Close(_))) | None => break,
                    Some(Ok(_)) => continue, // ping/pong: answered by the library
                    Some(Err(e)) => {
                        debug!(error = %e, "vehicle socket read error");
                        // tungstenite's capacity errors: "Message too long", "Frame too long".
                        let too_big = e.to_string().contains("too long");
                        if too_big {
                            let _ = socket.send(close(CLOSE_TOO_BIG, "message too big")).await;
                        }
                        break;
                    }
                };
                match handle_text(&shared, &text, conn, &mut bound, &mut rx) {
                    Ok(Step::Continue) => errors = 0,
                    Ok(Step::Bye) => {
                        let _ = socket.send(close(CLOSE_NORMAL, "bye")).await;
                        break;
                    }
                    Err((r, seq)) => {
                        errors += 1;
                        if socket.send(error_message(&r, seq)).await.is_err() { break; }
                        if errors >= max_errors {
                            let _ = socket.send(close(CLOSE_POLICY, "too many invalid messages")).await;
                            break;
                        }
                    }
                }
            }
        }
    }
    if let Some(id) = bound {
        shared.release_socket(&id, conn);
    }
    shared
        .metrics
        .gauge_add("rsu_ws_connections", "channel", "vehicle", -1.0);
}

enum Step {
    Continue,
    Bye,
}

fn handle_text(
    shared: &Shared,
    text: &str,
    conn: u64,
    bound: &mut Option<String>,
    rx: &mut Option<DecisionRx>,
) -> Result<Step, (Rejection, Option<u64>)> {
    let counted = |r: Rejection, seq: Option<u64>| {
        shared.reject_counted(&r);
        (r, seq)
    };
    let v = wire::parse_json(text.as_bytes()).map_err(|r| counted(r, None))?;
    let seq = v.get("seq").and_then(Value::as_u64);
    match wire::parse_client_message(&v, &shared.intersection).map_err(|r| counted(r, seq))? {
        ClientMessage::Bye => {
            if let Some(id) = bound.take() {
                if shared.socket_of(&id) == Some(Some(conn)) {
                    shared.remove(&id, "bye");
                }
            }
            Ok(Step::Bye)
        }
        ClientMessage::State(report) => {
            if let Some(id) = bound.as_deref() {
                if id != report.vehicle_id {
                    return Err(counted(
                        Rejection::new(
                            StatusCode::FORBIDDEN,
                            "vehicle_mismatch",
                            format!("this socket carries vehicle {id}; open another socket for another vehicle"),
                        )
                        .with_field("vehicle_id"),
                        seq,
                    ));
                }
            }
            let id = report.vehicle_id.clone();
            let accepted = shared
                .accept(*report, Owner::Ws(conn), now_ms())
                .map_err(|r| (r, seq))?;
            if bound.is_none() || rx.is_none() {
                *bound = Some(id);
                let mut fresh = accepted.decisions;
                fresh.mark_unchanged();
                *rx = Some(fresh);
            }
            Ok(Step::Continue)
        }
    }
}

/// `GET /v1/ws/monitor`.
pub async fn monitor_socket(
    State(shared): State<AppState>,
    headers: HeaderMap,
    upgrade: WebSocketUpgrade,
) -> Result<Response, Rejection> {
    auth::vehicle(&shared.config.server, &headers)?;
    let Ok(permit) = shared.monitors.clone().try_acquire_owned() else {
        return Err(Rejection::new(
            StatusCode::SERVICE_UNAVAILABLE,
            "too_many_monitors",
            format!(
                "{} monitor sockets are open (server.max_monitors)",
                shared.config.server.max_monitors
            ),
        ));
    };
    Ok(limits(upgrade, &shared)
        .on_upgrade(move |socket| {
            let tracker = shared.sockets.clone();
            tracker.track_future(async move {
                monitor_loop(shared, socket).await;
                drop(permit);
            })
        })
        .into_response())
}

async fn monitor_loop(shared: Arc<Shared>, mut socket: WebSocket) {
    shared
        .metrics
        .gauge_add("rsu_ws_connections", "channel", "monitor", 1.0);
    let mut frames = shared.monitor_tx.subscribe();
    let _ = socket.send(welcome(&shared, "monitor")).await;
    loop {
        tokio::select! {
            biased;
            _ = shared.shutdown.cancelled() => {
                let _ = socket.send(close(CLOSE_GOING_AWAY, "server shutting down")).await;
                break;
            }
            frame = frames.recv() => match frame {
                Ok(text) => {
                    if socket.send(Message::Text(text)).await.is_err() { break; }
                }
                Err(RecvError::Lagged(n)) => {
                    shared.metrics.count("rsu_monitor_frames_skipped_total", n);
                    let note = format!("{{\"type\":\"lagged\",\"skipped\":{n}}}");
                    if socket.send(Message::Text(Utf8Bytes::from(note))).await.is_err() { break; }
                }
                Err(RecvError::Closed) => break,
            },
            msg = socket.recv() => match msg {
                Some(Ok(Message::Close(_))) | None | Some(Err(_)) => break,
                Some(Ok(_)) => {} // read-only channel: anything else is ignored
            },
        }
    }
    shared
        .metrics
        .gauge_add("rsu_ws_connections", "channel", "monitor", -1.0);
}
