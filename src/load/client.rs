//! One client: it drives the vehicles of its slot one after another, over WebSocket
//! (`/v1/ws`, one socket per vehicle, `bye` at the far edge) or HTTP (`POST
//! .../state?wait=next`, `DELETE` at the far edge). Reports go out on a fixed schedule (the
//! report rate, with a per-client phase); each report's intended send time is kept so the
//! latency of the first decision computed from it is measured from when it *should* have been
//! sent.

use super::fleet::{Next, Outgoing, World};
use super::stats::{DecisionTiming, Stats};
use super::LoadError;
use crate::traffic::HeldDecision;
use futures_util::{SinkExt, StreamExt};
use serde_json::{json, Value};
use std::collections::VecDeque;
use std::sync::{Arc, Mutex};
use std::time::{Duration, SystemTime, UNIX_EPOCH};
use tokio::io::{AsyncRead, AsyncWrite};
use tokio::time::{Instant, MissedTickBehavior};
use tokio_rustls::rustls::pki_types::ServerName;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::WebSocketStream;
use tokio_util::sync::CancellationToken;

/// Connection attempts per vehicle before the client gives up for the rest of the run.
pub const MAX_CONNECT_ATTEMPTS: u32 = 3;
/// Consecutive failed sessions (connect or unexpected close) before the client gives up.
const MAX_FAILED_SESSIONS: u32 = 5;
const CONNECT_TIMEOUT: Duration = Duration::from_secs(5);
/// How long a leaving client waits for the server to close after its `bye`.
const BYE_TIMEOUT: Duration = Duration::from_secs(1);
/// Reports kept waiting for their first decision (older ones count as superseded).
const PENDING_MAX: usize = 64;

/// Unix time in milliseconds, as f64 (the server and the clients share this machine's clock).
pub fn unix_ms() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64() * 1000.0)
}

/// TLS for `wss://` URLs, with the name the server's certificate must carry.
pub type ClientTls = (tokio_rustls::TlsConnector, ServerName<'static>);

/// What every client of a run shares.
pub struct Ctx {
    pub world: Mutex<World>,
    pub stats: Stats,
    pub stop: CancellationToken,
    pub http_base: String,
    pub ws_url: String,
    /// `host:port` of the WebSocket's TCP connection.
    pub ws_host: String,
    /// TLS for `wss://` (and the name the certificate must carry).
    pub tls: Option<ClientTls>,
    /// Mints each vehicle's JWT; `None`: [`Ctx::token`] (or nothing) for every vehicle.
    pub jwt: Option<Minter>,
    pub token: Option<String>,
    pub http: reqwest::Client,
    pub report_period: Duration,
    /// HTTP request timeout (long poll plus a margin).
    pub request_timeout: Duration,
}

impl Ctx {
    pub fn world(&self) -> std::sync::MutexGuard<'_, World> {
        self.world.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// What the vehicle `id` of `slot` does at this report time ([`World::report`]), over
    /// either protocol; a report withheld (the vehicle waits behind its lane's front one) is
    /// counted here.
    fn next_report(&self, slot: usize, id: &str) -> Next {
        let next = self.world().report(slot, id);
        if matches!(next, Next::Wait) {
            self.stats.report_withheld();
        }
        next
    }

    /// The bearer token vehicle `id` presents: its own JWT, or the fleet token.
    pub fn bearer(&self, id: &str) -> Option<String> {
        match &self.jwt {
            Some(m) => match m.token(id) {
                Ok(t) => Some(t),
                Err(e) => {
                    tracing::warn!(error = %e, "cannot mint a vehicle token");
                    None
                }
            },
            None => self.token.clone(),
        }
    }

    /// Opens a WebSocket to the server (over TLS for `wss://`).
    async fn connect_ws(
        &self,
        req: tokio_tungstenite::tungstenite::handshake::client::Request,
    ) -> Result<WebSocketStream<Box<dyn Io>>, String> {
        let tcp = tokio::net::TcpStream::connect(&self.ws_host)
            .await
            .map_err(|e| e.to_string())?;
        let _ = tcp.set_nodelay(true);
        let io: Box<dyn Io> = match &self.tls {
            None => Box::new(tcp),
            Some((connector, name)) => Box::new(
                connector
                    .connect(name.clone(), tcp)
                    .await
                    .map_err(|e| e.to_string())?,
            ),
        };
        let (ws, _) = tokio_tungstenite::client_async(req, io)
            .await
            .map_err(|e| e.to_string())?;
        Ok(ws)
    }
}

/// A byte stream a WebSocket can run over (TCP or TLS).
pub trait Io: AsyncRead + AsyncWrite + Unpin + Send {}
impl<T: AsyncRead + AsyncWrite + Unpin + Send> Io for T {}

/// Signs per-vehicle JWTs (EdDSA) with the fleet operator's key.
pub struct Minter {
    key: jsonwebtoken::EncodingKey,
    exp: u64,
    /// The `aud` claim, when the server checks one (`server.vehicle_jwt_audience`).
    aud: Option<String>,
}

impl Minter {
    /// From a PKCS#8 PEM Ed25519 private key; every token expires at `exp` (seconds) and is
    /// for the audience `aud`, if one is given.
    pub fn from_file(
        path: &std::path::Path,
        exp: u64,
        aud: Option<&str>,
    ) -> Result<Minter, LoadError> {
        let bad = |reason: String| LoadError::File {
            what: "--jwt-key",
            path: path.display().to_string(),
            reason,
        };
        let pem = std::fs::read(path).map_err(|e| bad(e.to_string()))?;
        let key = jsonwebtoken::EncodingKey::from_ed_pem(&pem).map_err(|e| bad(e.to_string()))?;
        Ok(Minter {
            key,
            exp,
            aud: aud.map(str::to_string),
        })
    }

    pub fn token(&self, id: &str) -> Result<String, LoadError> {
        let mut claims = json!({ "sub": id, "exp": self.exp, "iat": unix_ms() as u64 / 1000 });
        if let Some(aud) = &self.aud {
            claims["aud"] = json!(aud);
        }
        jsonwebtoken::encode(
            &jsonwebtoken::Header::new(jsonwebtoken::Algorithm::EdDSA),
            &claims,
            &self.key,
        )
        .map_err(|e| LoadError::Options(format!("--jwt-key: cannot sign: {e}")))
    }
}

enum End {
    /// The vehicle left the zone, or the run ended.
    Done,
    /// The connection failed; try again with the same vehicle.
    Failed,
}

/// Runs slot `slot` until the run stops. `phase` offsets its report schedule.
pub async fn run_slot(ctx: Arc<Ctx>, slot: usize, ws: bool, phase: Duration) {
    let mut failures = 0u32;
    // The vehicle's reports and decisions over its sessions so far (a failed session is
    // tried again with the same vehicle).
    let mut so_far: Option<(String, u64, u64)> = None;
    while !ctx.stop.is_cancelled() {
        let Some(id) = ctx.world().vehicle_of(slot) else {
            tokio::select! {
                _ = ctx.stop.cancelled() => break,
                _ = tokio::time::sleep(Duration::from_millis(20)) => continue,
            }
        };
        let mut session = Session::new(id.clone());
        let end = if ws {
            ws_vehicle(&ctx, slot, &mut session, phase).await
        } else {
            http_vehicle(&ctx, slot, &mut session, phase).await
        };
        let (reports, decisions) = match so_far.take() {
            Some((v, r, d)) if v == id => (r + session.reports, d + session.decisions),
            _ => (session.reports, session.decisions),
        };
        match end {
            End::Done => {
                failures = 0;
                ctx.stats.vehicle_done(reports, decisions);
                ctx.world().release(slot, &id);
            }
            End::Failed => {
                failures += 1;
                so_far = Some((id.clone(), reports, decisions));
                if failures >= MAX_FAILED_SESSIONS {
                    tracing::warn!(slot, "client gives up after {failures} failed sessions");
                    ctx.stats.vehicle_done(reports, decisions);
                    ctx.world().retire(slot);
                    break;
                }
                tokio::select! {
                    _ = ctx.stop.cancelled() => break,
                    _ = tokio::time::sleep(Duration::from_millis(100 * u64::from(failures))) => {}
                }
            }
        }
    }
}

/// One vehicle's exchange with the server.
struct Session {
    id: String,
    /// (seq, intended send time) of reports without a decision yet.
    pending: VecDeque<(u64, Instant)>,
    last_decision_seq: u64,
    last_report_seq: u64,
    reports: u64,
    decisions: u64,
}

impl Session {
    fn new(id: String) -> Session {
        Session {
            id,
            pending: VecDeque::new(),
            last_decision_seq: 0,
            last_report_seq: 0,
            reports: 0,
            decisions: 0,
        }
    }

    fn sent(&mut self, seq: u64, intended: Instant) {
        self.reports += 1;
        self.pending.push_back((seq, intended));
        while self.pending.len() > PENDING_MAX {
            self.pending.pop_front();
        }
    }

    /// Takes a decision message: measures it and hands the command to the world.
    fn decision(&mut self, ctx: &Ctx, slot: usize, d: &Value) -> Result<(), &'static str> {
        let now = Instant::now();
        let recv_ms = unix_ms();
        let num = |k: &str| d.get(k).and_then(Value::as_f64).ok_or("protocol");
        let int = |k: &str| d.get(k).and_then(Value::as_u64).ok_or("protocol");
        let (issued, valid_until) = (num("issued_at_ms")?, num("valid_until_ms")?);
        let (seq, report_seq) = (int("seq")?, int("report_seq")?);
        let (accel, steer) = (num("accel_mps2")?, num("steer_rad")?);
        let mut latency_us = None;
        let mut superseded = 0;
        if report_seq > self.last_report_seq {
            while let Some(&(s, intended)) = self.pending.front() {
                if s > report_seq {
                    break;
                }
                self.pending.pop_front();
                if s == report_seq {
                    latency_us = Some(now.saturating_duration_since(intended).as_micros() as u64);
                } else {
                    superseded += 1;
                }
            }
            self.last_report_seq = report_seq;
        }
        let missed = if self.last_decision_seq > 0 && seq > self.last_decision_seq + 1 {
            seq - self.last_decision_seq - 1
        } else {
            0
        };
        self.last_decision_seq = self.last_decision_seq.max(seq);
        self.decisions += 1;
        ctx.stats.decision(DecisionTiming {
            latency_us,
            tick_to_delivery_us: ((recv_ms - issued).max(0.0) * 1000.0) as u64,
            missed,
            late: recv_ms > valid_until,
            stale: d.get("stale").and_then(Value::as_bool).unwrap_or(false),
            superseded,
        });
        ctx.world().apply(
            slot,
            &self.id,
            HeldDecision {
                accel_mps2: accel,
                steer_rad: steer,
                valid_until_s: valid_until / 1000.0,
            },
        );
        Ok(())
    }
}

/// The `state` message of a report.
fn state_json(o: &Outgoing, with_type: bool) -> Value {
    let r = &o.report;
    let mut v = json!({
        "vehicle_id": r.id,
        "seq": o.seq,
        "sent_at_ms": unix_ms() as u64,
        "x_m": r.x_m, "y_m": r.y_m, "heading_rad": r.heading_rad,
        "speed_mps": r.speed_mps.max(0.0),
        "accel_mps2": r.accel_mps2, "steer_rad": r.steer_rad,
        "route": r.route,
        "kappa": r.kappa,
        "length_m": r.length_m, "width_m": r.width_m,
    });
    if with_type {
        v["type"] = json!("state");
    }
    v
}

fn schedule(period: Duration, phase: Duration) -> tokio::time::Interval {
    let mut t = tokio::time::interval_at(Instant::now() + phase, period);
    // Missed sends go out at once: each keeps its intended time, so lateness is latency.
    t.set_missed_tick_behavior(MissedTickBehavior::Burst);
    t
}

/// Says `bye` and waits (at most [`BYE_TIMEOUT`]) for the server's close frame, reading what
/// is still on the way. Dropping the socket at once would leave unread decisions in its
/// receive buffer, and the kernel answers such a close with a reset, which can reach the server
/// before it has read the `bye`: the vehicle would then stay known, as a silent one, until
/// `tick.drop_after_ms`.
async fn say_bye(ws: &mut WebSocketStream<Box<dyn Io>>) {
    if ws
        .send(Message::Text(r#"{"type":"bye"}"#.into()))
        .await
        .is_err()
    {
        return;
    }
    let _ = tokio::time::timeout(BYE_TIMEOUT, async {
        while let Some(Ok(m)) = ws.next().await {
            if matches!(m, Message::Close(_)) {
                break;
            }
        }
    })
    .await;
}

/// Opens the vehicle's socket, retrying [`MAX_CONNECT_ATTEMPTS`] times with a doubling pause;
/// the end of the vehicle if it cannot (or the run stops first).
async fn connect_vehicle_ws(
    ctx: &Ctx,
    slot: usize,
    id: &str,
) -> Result<WebSocketStream<Box<dyn Io>>, End> {
    for attempt in 0..MAX_CONNECT_ATTEMPTS {
        let Ok(mut req) = ctx.ws_url.as_str().into_client_request() else {
            ctx.stats.error("connect");
            return Err(End::Failed);
        };
        if let Some(t) = ctx.bearer(id) {
            if let Ok(h) = format!("Bearer {t}").parse() {
                req.headers_mut().insert("authorization", h);
            }
        }
        let r = tokio::select! {
            _ = ctx.stop.cancelled() => return Err(End::Done),
            r = tokio::time::timeout(CONNECT_TIMEOUT, ctx.connect_ws(req)) => r,
        };
        match r {
            Ok(Ok(ws)) => return Ok(ws),
            Ok(Err(e)) => tracing::debug!(slot, attempt, error = %e, "ws connect failed"),
            Err(_) => tracing::debug!(slot, attempt, "ws connect timed out"),
        }
        ctx.stats.error("connect");
        tokio::time::sleep(Duration::from_millis(100 << attempt)).await;
    }
    Err(End::Failed)
}

/// What the server sent on a vehicle's socket: a decision is applied, an error counted by its
/// code; the end of the vehicle if the socket closed.
fn on_ws_message(
    ctx: &Ctx,
    slot: usize,
    s: &mut Session,
    msg: Option<Result<Message, tokio_tungstenite::tungstenite::Error>>,
) -> Option<End> {
    match msg {
        Some(Ok(Message::Text(t))) => {
            let Ok(v) = serde_json::from_str::<Value>(&t) else {
                ctx.stats.error("protocol");
                return None;
            };
            match v.get("type").and_then(Value::as_str) {
                Some("decision") => {
                    if let Err(kind) = s.decision(ctx, slot, &v) {
                        ctx.stats.error(kind);
                    }
                }
                Some("error") => {
                    ctx.stats
                        .rejected(v.get("code").and_then(Value::as_str).unwrap_or("unknown"));
                }
                Some("welcome") => {}
                _ => ctx.stats.error("protocol"),
            }
            None
        }
        Some(Ok(Message::Close(f))) => {
            tracing::debug!(slot, frame = ?f, "server closed the vehicle socket");
            ctx.stats.error("closed");
            Some(End::Failed)
        }
        Some(Ok(_)) => None,
        Some(Err(_)) | None => {
            ctx.stats.error("closed");
            Some(End::Failed)
        }
    }
}

async fn ws_vehicle(ctx: &Ctx, slot: usize, s: &mut Session, phase: Duration) -> End {
    let mut ws = match connect_vehicle_ws(ctx, slot, &s.id).await {
        Ok(ws) => ws,
        Err(end) => return end,
    };
    let mut ticker = schedule(ctx.report_period, phase);
    loop {
        tokio::select! {
            _ = ctx.stop.cancelled() => {
                say_bye(&mut ws).await;
                return End::Done;
            }
            intended = ticker.tick() => {
                let out = match ctx.next_report(slot, &s.id) {
                    Next::Report(out) => out,
                    Next::Wait => continue,
                    // Past the far edge: leave.
                    Next::Done => {
                        say_bye(&mut ws).await;
                        return End::Done;
                    }
                };
                let text = state_json(&out, true).to_string();
                if ws.send(Message::Text(text.into())).await.is_err() {
                    ctx.stats.error("closed");
                    return End::Failed;
                }
                ctx.stats.report_sent();
                s.sent(out.seq, intended);
            }
            msg = ws.next() => {
                if let Some(end) = on_ws_message(ctx, slot, s, msg) {
                    return end;
                }
            }
        }
    }
}

/// The error count a failed HTTP request goes under.
fn http_error_kind(e: &reqwest::Error) -> &'static str {
    if e.is_timeout() {
        "timeout"
    } else if e.is_connect() {
        "connect"
    } else {
        "http"
    }
}

/// The answer to a report over HTTP: the decision it carries is applied; a refusal is counted
/// by its problem code.
async fn on_http_response(ctx: &Ctx, slot: usize, s: &mut Session, resp: reqwest::Response) {
    let status = resp.status();
    let Ok(body) = resp.json::<Value>().await else {
        ctx.stats.error("protocol");
        return;
    };
    if !status.is_success() {
        ctx.stats.rejected(
            body.get("code")
                .and_then(Value::as_str)
                .unwrap_or("unknown"),
        );
        return;
    }
    match body.get("decision") {
        Some(d) if d.is_object() => {
            if let Err(kind) = s.decision(ctx, slot, d) {
                ctx.stats.error(kind);
            }
        }
        _ => ctx.stats.error("protocol"),
    }
}

async fn http_vehicle(ctx: &Ctx, slot: usize, s: &mut Session, phase: Duration) -> End {
    let url = format!("{}/v1/vehicles/{}/state?wait=next", ctx.http_base, s.id);
    let bearer = ctx.bearer(&s.id);
    let mut ticker = schedule(ctx.report_period, phase);
    let mut connect_failures = 0u32;
    loop {
        let intended = tokio::select! {
            _ = ctx.stop.cancelled() => {
                leave_http(ctx, &s.id).await;
                return End::Done;
            }
            i = ticker.tick() => i,
        };
        let out = match ctx.next_report(slot, &s.id) {
            Next::Report(out) => out,
            Next::Wait => continue,
            Next::Done => {
                leave_http(ctx, &s.id).await;
                return End::Done;
            }
        };
        let mut req = ctx
            .http
            .post(&url)
            .timeout(ctx.request_timeout)
            .json(&state_json(&out, false));
        if let Some(t) = &bearer {
            req = req.bearer_auth(t);
        }
        let r = tokio::select! {
            _ = ctx.stop.cancelled() => {
                leave_http(ctx, &s.id).await;
                return End::Done;
            }
            r = req.send() => r,
        };
        match r {
            Ok(resp) => {
                // Sent: the server answered (a report that never reached it is an error).
                ctx.stats.report_sent();
                s.sent(out.seq, intended);
                connect_failures = 0;
                on_http_response(ctx, slot, s, resp).await;
            }
            Err(e) => {
                ctx.stats.error(http_error_kind(&e));
                if e.is_connect() {
                    connect_failures += 1;
                    if connect_failures >= MAX_CONNECT_ATTEMPTS {
                        return End::Failed;
                    }
                }
            }
        }
    }
}

/// An HTTP vehicle leaves: `DELETE /v1/vehicles/{id}` (best effort; the server also forgets
/// it after `tick.drop_after_ms`).
async fn leave_http(ctx: &Ctx, id: &str) {
    let mut req = ctx
        .http
        .delete(format!("{}/v1/vehicles/{id}", ctx.http_base))
        .timeout(Duration::from_secs(2));
    if let Some(t) = ctx.bearer(id) {
        req = req.bearer_auth(t);
    }
    let _ = req.send().await;
}
