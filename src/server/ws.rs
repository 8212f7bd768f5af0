//! The WebSocket channels (`api/asyncapi.yaml`).
//!
//! `GET /v1/ws` carries one vehicle: the first accepted `state` binds the socket to its
//! `vehicle_id`; from then on the socket receives that vehicle's `decision` every tick, and a
//! `state` for any other id is refused with an `error` (`vehicle_mismatch`) and changes nothing.
//! A socket opened with a vehicle JWT may only report for the token's `sub` (`error`
//! `wrong_vehicle`, 403), and only until the token's `exp` (`error` 401, then close 1008).
//! The socket's only queue towards the vehicle is the vehicle's `watch` channel: a reader that
//! falls behind gets the newest decision, never a backlog.
//!
//! `GET /v1/ws/monitor` streams one frame per tick (the snapshot the engine saw and every
//! decision), through a bounded broadcast queue: a monitor that falls more than
//! `monitor_queue_frames` behind skips to the newest and is told how many it missed.
//!
//! Every send is bounded by `ws_send_timeout_ms`: a peer that does not read is dropped (a monitor
//! is told `lagged` first, as far as its buffers take it). Every socket is pinged each
//! `ws_ping_interval_ms`; one that sends nothing for `ws_pong_timeout_ms` after a ping is closed.
//!
//! Close codes: 1000 after `bye`, 1001 on server shutdown, 1002 for a protocol violation
//! (unmasked frame, reserved opcode or bits, bad fragmentation), 1007 for a text message that is
//! not UTF-8, 1008 after `max_consecutive_errors` invalid messages in a row, more messages than
//! `ws_max_messages_per_s` allows (with `ws_message_burst`), an unanswered ping or an expired
//! token, 1009 for a message over `max_frame_bytes`, 4000 when the vehicle was
//! removed (operator, or expiry). After a close frame the server reads on (at most
//! `ws_send_timeout_ms`) until the peer's close, so the frame is not lost to a TCP reset.

use super::app::ConnCtx;
use super::auth::{self, Credential};
use super::http::AppState;
use super::problem::Rejection;
use super::state::{now_ms, DecisionRx, Shared};
use super::wire::{self, ClientMessage, ErrorMsg, Welcome};
use crate::table::{Holder, Owner, TokenBucket};
use axum::extract::ws::rejection::WebSocketUpgradeRejection;
use axum::extract::ws::{CloseFrame, Message, Utf8Bytes, WebSocket, WebSocketUpgrade};
use axum::extract::State;
use axum::http::{HeaderMap, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::Extension;
use serde_json::Value;
use std::ops::ControlFlow;
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::broadcast::error::RecvError;
use tokio::sync::OwnedSemaphorePermit;
use tokio::time::Instant;
use tokio_tungstenite::tungstenite;
use tracing::debug;

pub const CLOSE_NORMAL: u16 = 1000;
pub const CLOSE_GOING_AWAY: u16 = 1001;
pub const CLOSE_PROTOCOL: u16 = 1002;
pub const CLOSE_INVALID_DATA: u16 = 1007;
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
    Message::Text(Utf8Bytes::from(wire::text(&w)))
}

fn error_message(r: &Rejection, seq: Option<u64>) -> Message {
    Message::Text(Utf8Bytes::from(wire::text(&ErrorMsg::of(r, seq))))
}

fn limits(upgrade: WebSocketUpgrade, shared: &Shared) -> WebSocketUpgrade {
    let max = shared.config.server.max_frame_bytes as usize;
    upgrade.max_message_size(max).max_frame_size(max)
}

/// What the two upgrade handlers check, in this order: the credential (401), that the request
/// is a WebSocket upgrade (400, or 426 when the connection cannot be upgraded), that the server
/// is not shutting down (503), and a place for one more WebSocket (503 `over_capacity`, see
/// `server.reserved_connections`).
fn admit(
    shared: &Shared,
    headers: &HeaderMap,
    conn: Option<&ConnCtx>,
    upgrade: Result<WebSocketUpgrade, WebSocketUpgradeRejection>,
) -> Result<(Credential, WebSocketUpgrade, Option<OwnedSemaphorePermit>), Rejection> {
    let credential = auth::credential(&shared.config.server, headers)?;
    let upgrade = upgrade.map_err(|r| {
        let status = r.status();
        let code = if status == StatusCode::UPGRADE_REQUIRED {
            "upgrade_required"
        } else {
            "not_a_websocket"
        };
        Rejection::new(status, code, r.body_text())
    })?;
    if shared.shutdown.is_cancelled() {
        return Err(Rejection::new(
            StatusCode::SERVICE_UNAVAILABLE,
            "shutting_down",
            "the server is shutting down",
        ));
    }
    let permit = match conn {
        None => None,
        Some(c) => Some(c.websocket_permit().ok_or_else(|| {
            Rejection::new(
                StatusCode::SERVICE_UNAVAILABLE,
                "over_capacity",
                format!(
                    "{} WebSockets are open (server.max_connections - server.reserved_connections)",
                    shared
                        .config
                        .server
                        .max_connections
                        .saturating_sub(shared.config.server.reserved_connections)
                ),
            )
        })?),
    };
    Ok((credential, limits(upgrade, shared), permit))
}

/// A WebSocket with every send bounded by `server.ws_send_timeout_ms` and a ping/pong watch.
struct Peer {
    socket: WebSocket,
    send_timeout: Duration,
    ping_every: Duration,
    pong_timeout: Duration,
    next_ping: Instant,
    /// When the unanswered ping went out; cleared by anything the peer sends.
    awaiting: Option<Instant>,
}

/// Why a peer is given up.
#[derive(Debug, PartialEq, Eq)]
enum Gone {
    /// The send did not finish within the send timeout.
    SendTimeout,
    /// The connection failed.
    Broken,
}

impl Peer {
    fn new(socket: WebSocket, shared: &Shared) -> Peer {
        let cfg = &shared.config.server;
        let ping_every = Duration::from_millis(u64::from(cfg.ws_ping_interval_ms));
        Peer {
            socket,
            send_timeout: Duration::from_millis(u64::from(cfg.ws_send_timeout_ms)),
            ping_every,
            pong_timeout: Duration::from_millis(u64::from(cfg.ws_pong_timeout_ms)),
            next_ping: Instant::now() + ping_every,
            awaiting: None,
        }
    }

    async fn send(&mut self, msg: Message) -> Result<(), Gone> {
        match tokio::time::timeout(self.send_timeout, self.socket.send(msg)).await {
            Ok(Ok(())) => Ok(()),
            Ok(Err(_)) => Err(Gone::Broken),
            Err(_) => Err(Gone::SendTimeout),
        }
    }

    async fn recv(&mut self) -> Option<Result<Message, axum::Error>> {
        let m = self.socket.recv().await;
        self.awaiting = None;
        m
    }

    /// The next instant the ping watch must act.
    fn watch_deadline(&self) -> Instant {
        match self.awaiting {
            Some(t) => (t + self.pong_timeout).min(self.next_ping),
            None => self.next_ping,
        }
    }

    /// At [`Peer::watch_deadline`]: `false` when the peer has not answered a ping in time.
    async fn watch(&mut self) -> Result<bool, Gone> {
        let now = Instant::now();
        if let Some(t) = self.awaiting {
            if now >= t + self.pong_timeout {
                return Ok(false);
            }
        }
        if now >= self.next_ping {
            self.next_ping = now + self.ping_every;
            self.send(Message::Ping(Default::default())).await?;
            self.awaiting.get_or_insert(now);
        }
        Ok(true)
    }

    /// Sends a close frame, then reads (and drops) what the peer still sends until its close
    /// or the end of the stream, at most for the send timeout, so that unread data does not
    /// turn the close into a TCP reset.
    async fn close(mut self, code: u16, reason: &'static str) {
        let frame = Message::Close(Some(CloseFrame {
            code,
            reason: Utf8Bytes::from_static(reason),
        }));
        let deadline = Instant::now() + self.send_timeout;
        if tokio::time::timeout_at(deadline, self.socket.send(frame))
            .await
            .is_err()
        {
            return;
        }
        for _ in 0..1024 {
            match tokio::time::timeout_at(deadline, self.socket.recv()).await {
                Err(_) | Ok(None) | Ok(Some(Ok(Message::Close(_)))) => break,
                Ok(Some(_)) => {}
            }
        }
    }
}

/// How a read error ends a socket, for either channel: with a close frame when the peer broke
/// the protocol (1002), sent text that is not UTF-8 (1007) or a message over `max_frame_bytes`
/// (1009), counted by reason; without one for a transport error (nothing can be sent).
fn close_for(shared: &Shared, e: axum::Error) -> Ending {
    let inner = e.into_inner();
    let (code, reason, metric) = match inner.downcast_ref::<tungstenite::Error>()? {
        tungstenite::Error::Utf8(_) => (CLOSE_INVALID_DATA, "invalid UTF-8", "utf8"),
        tungstenite::Error::Protocol(_) => (CLOSE_PROTOCOL, "protocol error", "protocol"),
        tungstenite::Error::Capacity(_) => (CLOSE_TOO_BIG, "message too big", "too_big"),
        _ => return None,
    };
    shared
        .metrics
        .count_labelled("rsu_ws_closed_total", "reason", metric);
    Some((code, reason))
}

/// The message rate of one socket (`server.ws_max_messages_per_s`, `ws_message_burst`):
/// every text or binary message takes a token, valid or not.
struct MessageRate(TokenBucket);

impl MessageRate {
    fn new(shared: &Shared) -> MessageRate {
        let burst = f64::from(shared.config.server.ws_message_burst);
        MessageRate(TokenBucket::full(burst, now_ms()))
    }

    /// Ok while the peer keeps to the rate; the ending (1008, counted) once it does not.
    fn take(&mut self, shared: &Shared) -> Result<(), Ending> {
        let s = &shared.config.server;
        let burst = f64::from(s.ws_message_burst);
        if self.0.take(now_ms(), s.ws_max_messages_per_s, burst) {
            return Ok(());
        }
        shared
            .metrics
            .count_labelled("rsu_ws_closed_total", "reason", "message_rate");
        Err(Some((CLOSE_POLICY, "too many messages")))
    }
}

/// How a socket ends, for either channel, when the peer did not answer a ping within
/// `ws_pong_timeout_ms` (counted).
fn no_pong(shared: &Shared) -> Ending {
    shared
        .metrics
        .count_labelled("rsu_ws_closed_total", "reason", "pong_timeout");
    Some((CLOSE_POLICY, "no pong"))
}

/// How a socket ends when the server shuts down.
const SHUTTING_DOWN: Ending = Some((CLOSE_GOING_AWAY, "server shutting down"));

/// The watchdog's turn on either channel: `None` while the peer keeps answering pings;
/// otherwise how the loop ends (no pong in time, or a ping that could not be sent).
async fn keep_alive(peer: &mut Peer, shared: &Shared) -> Option<Ending> {
    match peer.watch().await {
        Ok(true) => None,
        Ok(false) => Some(no_pong(shared)),
        Err(g) => {
            count_gone(shared, g);
            Some(None)
        }
    }
}

/// Counts a send that did not finish within `ws_send_timeout_ms` (a peer that stopped
/// reading); a broken connection is not counted.
fn count_gone(shared: &Shared, g: Gone) {
    if g == Gone::SendTimeout {
        shared
            .metrics
            .count_labelled("rsu_ws_closed_total", "reason", "send_timeout");
    }
}

/// `GET /v1/ws`.
pub async fn vehicle_socket(
    State(shared): State<AppState>,
    conn: Option<Extension<ConnCtx>>,
    headers: HeaderMap,
    upgrade: Result<WebSocketUpgrade, WebSocketUpgradeRejection>,
) -> Result<Response, Rejection> {
    let (credential, upgrade, permit) =
        admit(&shared, &headers, conn.as_ref().map(|c| &c.0), upgrade)?;
    let holder = credential.holder(conn.as_ref().map(|c| c.0.peer()));
    let conn = shared.next_conn_id();
    if let Some(r) = shared.recorder() {
        r.connect(conn, now_ms());
    }
    Ok(upgrade
        .on_upgrade(move |socket| {
            let tracker = shared.sockets.clone();
            tracker.track_future(async move {
                vehicle_loop(shared, socket, conn, credential, holder).await;
                drop(permit);
            })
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

/// How a socket's loop ends: with a close frame (code, reason), or without one.
type Ending = Option<(u16, &'static str)>;

async fn vehicle_loop(
    shared: Arc<Shared>,
    socket: WebSocket,
    conn: u64,
    credential: Credential,
    holder: Holder,
) {
    shared
        .metrics
        .gauge_add("rsu_ws_connections", "channel", "vehicle", 1.0);
    let mut v = VehicleSocket {
        peer: Peer::new(socket, &shared),
        shared: &shared,
        who: Speaker {
            credential: &credential,
            holder: &holder,
            conn,
        },
        bound: None,
        rx: None,
        errors: 0,
        rate: MessageRate::new(&shared),
    };
    let ending = v.run().await;
    if let Some((code, reason)) = ending {
        v.peer.close(code, reason).await;
    }
    if let Some(r) = shared.recorder() {
        r.disconnect(conn, v.bound.as_deref(), now_ms());
    }
    if let Some(id) = v.bound.take() {
        shared.release_socket(&id, conn);
    }
    shared
        .metrics
        .gauge_add("rsu_ws_connections", "channel", "vehicle", -1.0);
}

/// One vehicle socket while it runs: the vehicle it is bound to, that vehicle's decisions,
/// and how many invalid messages in a row it has sent. Each event either lets it go on
/// (`Continue`) or ends it (`Break`, with or without a close frame).
struct VehicleSocket<'a> {
    peer: Peer,
    shared: &'a Arc<Shared>,
    who: Speaker<'a>,
    bound: Option<String>,
    rx: Option<DecisionRx>,
    errors: u32,
    rate: MessageRate,
}

impl VehicleSocket<'_> {
    /// The welcome, then every event until the socket ends: shutdown, keep-alive, a new
    /// decision for the bound vehicle, a message from the vehicle.
    async fn run(&mut self) -> Ending {
        if let ControlFlow::Break(ending) = self.send(welcome(self.shared, "vehicle")).await {
            return ending;
        }
        // A JWT's socket ends when the token does, whether or not the vehicle still talks.
        let valid_for = auth::valid_for(self.who.credential);
        let expiry = tokio::time::Instant::now() + valid_for.unwrap_or(Duration::ZERO);
        loop {
            let next = tokio::select! {
                biased;
                _ = self.shared.shutdown.cancelled() => ControlFlow::Break(SHUTTING_DOWN),
                _ = tokio::time::sleep_until(self.peer.watch_deadline()) => {
                    match keep_alive(&mut self.peer, self.shared).await {
                        Some(ending) => ControlFlow::Break(ending),
                        None => ControlFlow::Continue(()),
                    }
                }
                _ = tokio::time::sleep_until(expiry), if valid_for.is_some() => {
                    self.refuse(&auth::expired(), None).await
                }
                changed = next_decision(&mut self.rx) => self.forward_decision(changed).await,
                msg = self.peer.recv() => self.on_message(msg).await,
            };
            if let ControlFlow::Break(ending) = next {
                return ending;
            }
        }
    }

    /// Sends `msg`; a peer that has gone ends the socket without a close frame.
    async fn send(&mut self, msg: Message) -> ControlFlow<Ending> {
        match self.peer.send(msg).await {
            Ok(()) => ControlFlow::Continue(()),
            Err(g) => {
                count_gone(self.shared, g);
                ControlFlow::Break(None)
            }
        }
    }

    /// The bound vehicle's latest decision, sent on; a removed vehicle (operator or expiry)
    /// ends the socket.
    async fn forward_decision(&mut self, changed: Result<(), ()>) -> ControlFlow<Ending> {
        if changed.is_err() {
            return ControlFlow::Break(Some((CLOSE_VEHICLE_REMOVED, "vehicle removed")));
        }
        let text = self.rx.as_mut().and_then(|rx| {
            rx.borrow_and_update()
                .as_deref()
                .map(|d| d.to_json(now_ms()))
        });
        if let Some(text) = text {
            self.send(Message::Text(Utf8Bytes::from(text))).await?;
            self.shared
                .metrics
                .count_labelled("rsu_decisions_sent_total", "transport", "ws");
        }
        ControlFlow::Continue(())
    }

    /// A frame from the vehicle: a text message is handled, anything else refused or left
    /// to the library.
    async fn on_message(
        &mut self,
        msg: Option<Result<Message, axum::Error>>,
    ) -> ControlFlow<Ending> {
        if let Some(Ok(Message::Text(_) | Message::Binary(_))) = &msg {
            if let Err(ending) = self.rate.take(self.shared) {
                return ControlFlow::Break(ending);
            }
        }
        let text = match msg {
            Some(Ok(Message::Text(t))) => t,
            Some(Ok(Message::Binary(_))) => {
                let r = Rejection::new(
                    StatusCode::BAD_REQUEST,
                    "unsupported_frame",
                    "send JSON text frames, not binary",
                );
                return self.refuse(&r, None).await;
            }
            // The library answers the peer's close frame itself.
            Some(Ok(Message::Close(_))) | None => return ControlFlow::Break(None),
            Some(Ok(_)) => return ControlFlow::Continue(()), // ping/pong: answered by the library
            Some(Err(e)) => {
                debug!(error = %e, "vehicle socket read error");
                return ControlFlow::Break(close_for(self.shared, e));
            }
        };
        match handle_text(self.shared, &self.who, &text, &mut self.bound, &mut self.rx) {
            Ok(Step::Continue) => {
                self.errors = 0;
                ControlFlow::Continue(())
            }
            Ok(Step::Bye) => ControlFlow::Break(Some((CLOSE_NORMAL, "bye"))),
            Err((r, seq)) => self.refuse(&r, seq).await,
        }
    }

    /// Answers an invalid message with an `error` message. An expired token ends the socket,
    /// and so does the `server.max_consecutive_errors`-th invalid message in a row.
    async fn refuse(&mut self, r: &Rejection, seq: Option<u64>) -> ControlFlow<Ending> {
        self.errors += 1;
        self.send(error_message(r, seq)).await?;
        if r.status == StatusCode::UNAUTHORIZED {
            return ControlFlow::Break(Some((CLOSE_POLICY, "token expired")));
        }
        if self.errors >= self.shared.config.server.max_consecutive_errors {
            return ControlFlow::Break(Some((CLOSE_POLICY, "too many invalid messages")));
        }
        ControlFlow::Continue(())
    }
}

enum Step {
    Continue,
    Bye,
}

/// Who speaks on a vehicle socket: its credential, the holder its vehicles count against
/// (`server.max_vehicles_per_peer`) and its connection number.
struct Speaker<'a> {
    credential: &'a Credential,
    holder: &'a Holder,
    conn: u64,
}

fn handle_text(
    shared: &Shared,
    who: &Speaker<'_>,
    text: &str,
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
                if shared.socket_of(&id) == Some(Some(who.conn)) {
                    shared.remove(&id, "bye");
                }
            }
            Ok(Step::Bye)
        }
        ClientMessage::State(report) => {
            who.credential
                .may_report_for(&report.vehicle_id)
                .map_err(|r| counted(r, seq))?;
            if let Some(id) = bound.as_deref() {
                if id != report.vehicle_id {
                    return Err(counted(
                        Rejection::new(
                            StatusCode::BAD_REQUEST,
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
                .accept(*report, Owner::Socket(who.conn), who.holder, now_ms())
                .map_err(|r| (Rejection::from(r), seq))?;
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
    conn: Option<Extension<ConnCtx>>,
    headers: HeaderMap,
    upgrade: Result<WebSocketUpgrade, WebSocketUpgradeRejection>,
) -> Result<Response, Rejection> {
    let (_, upgrade, ws_permit) = admit(&shared, &headers, conn.as_ref().map(|c| &c.0), upgrade)?;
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
    Ok(upgrade
        .on_upgrade(move |socket| {
            let tracker = shared.sockets.clone();
            tracker.track_future(async move {
                monitor_loop(shared, socket).await;
                drop(permit);
                drop(ws_permit);
            })
        })
        .into_response())
}

fn lagged(skipped: u64) -> Message {
    Message::Text(Utf8Bytes::from(format!(
        "{{\"type\":\"lagged\",\"skipped\":{skipped}}}"
    )))
}

/// A monitor that falls `monitor_queue_frames` behind skips to the newest frame and is told
/// (`lagged`); one whose send does not finish within `ws_send_timeout_ms` (it is not reading) is
/// told `lagged` (as far as its buffers take it, within the same timeout) and dropped.
async fn monitor_loop(shared: Arc<Shared>, socket: WebSocket) {
    shared
        .metrics
        .gauge_add("rsu_ws_connections", "channel", "monitor", 1.0);
    let mut frames = shared.monitor_tx.subscribe();
    let mut peer = Peer::new(socket, &shared);
    let mut rate = MessageRate::new(&shared);
    let ending: Ending = 'run: {
        if peer.send(welcome(&shared, "monitor")).await.is_err() {
            break 'run None;
        }
        loop {
            tokio::select! {
                biased;
                _ = shared.shutdown.cancelled() => break 'run SHUTTING_DOWN,
                _ = tokio::time::sleep_until(peer.watch_deadline()) => {
                    if let Some(ending) = keep_alive(&mut peer, &shared).await {
                        break 'run ending;
                    }
                }
                frame = frames.recv() => {
                    let sent = match frame {
                        Ok(text) => peer.send(Message::Text(text)).await,
                        Err(RecvError::Lagged(n)) => {
                            shared.metrics.count("rsu_monitor_frames_skipped_total", n);
                            peer.send(lagged(n)).await
                        }
                        Err(RecvError::Closed) => break 'run None,
                    };
                    match sent {
                        Ok(()) => {}
                        Err(g @ Gone::SendTimeout) => {
                            count_gone(&shared, g);
                            // The frame whose send timed out, and those queued behind it.
                            let skipped = frames.len() as u64 + 1;
                            shared.metrics.count("rsu_monitor_frames_skipped_total", skipped);
                            let _ = peer.send(lagged(skipped)).await;
                            break 'run None;
                        }
                        Err(Gone::Broken) => break 'run None,
                    }
                }
                msg = peer.recv() => match msg {
                    Some(Ok(Message::Close(_))) | None => break 'run None,
                    Some(Err(e)) => break 'run close_for(&shared, e),
                    Some(Ok(Message::Text(_) | Message::Binary(_))) => {
                        // A read-only channel: messages are ignored, within the rate.
                        if let Err(ending) = rate.take(&shared) {
                            break 'run ending;
                        }
                    }
                    Some(Ok(_)) => {} // ping/pong: answered by the library
                },
            }
        }
    };
    if let Some((code, reason)) = ending {
        peer.close(code, reason).await;
    }
    shared
        .metrics
        .gauge_add("rsu_ws_connections", "channel", "monitor", -1.0);
}
