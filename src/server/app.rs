//! The router (every route of `api/openapi.yaml`) and the accept loop that admits connections.
//!
//! Admission (README "Operations"), every bound a `[server]` key:
//! - at most `max_connections_per_peer` connections from one IP address: at the cap, that
//!   peer's connection idle the longest is closed to admit its new one; with none of its own
//!   idle, the new one is closed at once (`rsu_connections_refused_total{reason="per_peer"}`);
//! - at most `max_connections` in all: when full, the connection idle the longest (no request
//!   in progress, not a WebSocket) is closed to admit the new one
//!   (`rsu_connections_closed_total{reason="evicted"}`); with none idle, the new one is closed at
//!   once (`reason="full"`);
//! - WebSockets may hold at most `max_connections - reserved_connections` of them (an upgrade
//!   beyond is 503 `over_capacity`), so short requests (`/healthz`, `/readyz`, `/metrics`,
//!   REST) always find a connection that is idle or free;
//! - each connection must send a request's whole header within `header_read_timeout_ms`, at
//!   most `max_header_bytes` of it (431 otherwise), and is closed after `idle_timeout_ms`
//!   without a request in progress; a TLS handshake must finish within the header timeout.
//!
//! HTTP/1.1 only (hyper's connection builder, with upgrades for WebSockets), over TCP or TLS
//! (`tls_cert_file`, `tls_key_file`; rustls with the `ring` provider).

use super::http::{self, AppState};
use super::problem::ProblemCode;
use super::ws;
use crate::config::ServerConfig;
use axum::body::Body;
use axum::extract::State;
use axum::http::{Request, Response, StatusCode};
use axum::routing::{get, post, put};
use axum::Router;
use hyper::body::Incoming;
use hyper_util::rt::{TokioIo, TokioTimer};
use std::collections::HashMap;
use std::convert::Infallible;
use std::io;
use std::net::IpAddr;
use std::pin::Pin;
use std::sync::{Arc, Mutex};
use std::task::{Context, Poll};
use std::time::{Duration, Instant};
use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{OwnedSemaphorePermit, Semaphore};
use tokio_rustls::rustls;
use tokio_rustls::TlsAcceptor;
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;
use tower::ServiceExt;
use tracing::{debug, warn};

/// The whole HTTP surface. A plain function of the state, so tests can drive it too.
pub fn router(state: AppState) -> Router {
    Router::new()
        .route("/v1/vehicles/{id}/state", post(http::post_state))
        .route("/v1/vehicles", get(http::list_vehicles))
        .route(
            "/v1/vehicles/{id}",
            get(http::get_vehicle).delete(http::delete_vehicle),
        )
        .route("/v1/status", get(http::status))
        .route("/v1/intersection", get(http::intersection))
        .route("/v1/mode", put(http::put_mode))
        .route("/v1/ws", get(ws::vehicle_socket))
        .route("/v1/ws/monitor", get(ws::monitor_socket))
        .route("/", get(http::dashboard))
        .route("/metrics", get(http::metrics))
        .route("/healthz", get(http::healthz))
        .route("/readyz", get(http::readyz))
        .fallback(http::not_found)
        .method_not_allowed_fallback(http::method_not_allowed)
        .layer(axum::middleware::map_response_with_state(
            state.clone(),
            count_refusal,
        ))
        .with_state(state)
}

/// Counts every refusal answered over HTTP by its code (`rsu_http_refusals_total{code}`),
/// whatever the route: a limit reached, bad input, missing credentials.
async fn count_refusal(
    State(shared): State<AppState>,
    response: axum::response::Response,
) -> axum::response::Response {
    if let Some(&ProblemCode(code)) = response.extensions().get::<ProblemCode>() {
        shared
            .metrics
            .count_labelled("rsu_http_refusals_total", "code", code);
    }
    response
}

/// Why the TLS configuration could not be used (at start).
#[derive(Debug, thiserror::Error)]
pub enum TlsError {
    #[error("{key} {path}: {reason}")]
    File {
        key: &'static str,
        path: String,
        reason: String,
    },
    #[error("TLS certificate and key: {0}")]
    Rustls(#[from] rustls::Error),
}

/// Makes rustls' `ring` provider the process default (once; later calls do nothing), for the
/// HTTP client (reqwest is built without a provider of its own) and anything else that asks
/// rustls for the default.
pub fn install_crypto_provider() {
    let _ = crypto_provider().install_default();
}

/// rustls' `ring` provider: pure Rust plus a little C, no cmake. Deprecated upstream for having
/// no post-quantum key exchange (aws-lc-rs has one, but its C build is far heavier); the
/// classical suites it offers are rustls' defaults.
#[allow(deprecated)]
pub fn crypto_provider() -> rustls::crypto::CryptoProvider {
    rustls::crypto::ring::default_provider()
}

/// The TLS acceptor for `tls_cert_file` / `tls_key_file`, or `None` when TLS is off.
pub fn tls_acceptor(cfg: &ServerConfig) -> Result<Option<TlsAcceptor>, TlsError> {
    use rustls::pki_types::pem::PemObject;
    use rustls::pki_types::{CertificateDer, PrivateKeyDer};
    if !cfg.tls() {
        return Ok(None);
    }
    let file = |key: &'static str, path: &str, reason: String| TlsError::File {
        key,
        path: path.to_string(),
        reason,
    };
    let certs: Vec<CertificateDer<'static>> = CertificateDer::pem_file_iter(&cfg.tls_cert_file)
        .map_err(|e| file("server.tls_cert_file", &cfg.tls_cert_file, e.to_string()))?
        .collect::<Result<_, _>>()
        .map_err(|e| file("server.tls_cert_file", &cfg.tls_cert_file, e.to_string()))?;
    if certs.is_empty() {
        return Err(file(
            "server.tls_cert_file",
            &cfg.tls_cert_file,
            "no certificate in the file".into(),
        ));
    }
    let key = PrivateKeyDer::from_pem_file(&cfg.tls_key_file)
        .map_err(|e| file("server.tls_key_file", &cfg.tls_key_file, e.to_string()))?;
    let provider = Arc::new(crypto_provider());
    let mut config = rustls::ServerConfig::builder_with_provider(provider)
        .with_safe_default_protocol_versions()?
        .with_no_client_auth()
        .with_single_cert(certs, key)?;
    config.alpn_protocols = vec![b"http/1.1".to_vec()];
    Ok(Some(TlsAcceptor::from(Arc::new(config))))
}

/// Why a connection was not admitted.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Refused {
    PerPeer,
    Full,
}

struct Entry {
    peer: IpAddr,
    /// Requests in progress.
    busy: u32,
    upgraded: bool,
    idle_since: Instant,
    /// When the first byte of a request header still incomplete came (the connection's start
    /// for its first request); None while no request is on its way.
    header_since: Option<Instant>,
    kill: CancellationToken,
}

#[derive(Default)]
struct Table {
    next: u64,
    conns: HashMap<u64, Entry>,
    peers: HashMap<IpAddr, u32>,
}

impl Table {
    fn remove(&mut self, id: u64) -> Option<Entry> {
        let e = self.conns.remove(&id)?;
        if let Some(n) = self.peers.get_mut(&e.peer) {
            *n -= 1;
            if *n == 0 {
                self.peers.remove(&e.peer);
            }
        }
        Some(e)
    }
}

/// Every open connection and what it is doing: the admission rules of this module.
pub struct Admission {
    max: usize,
    per_peer: u32,
    table: Mutex<Table>,
    websockets: Arc<Semaphore>,
}

impl Admission {
    pub fn new(cfg: &ServerConfig) -> Arc<Admission> {
        let ws = cfg.max_connections.saturating_sub(cfg.reserved_connections) as usize;
        Arc::new(Admission {
            max: cfg.max_connections as usize,
            per_peer: cfg.max_connections_per_peer,
            table: Mutex::new(Table::default()),
            websockets: Arc::new(Semaphore::new(ws)),
        })
    }

    fn table(&self) -> std::sync::MutexGuard<'_, Table> {
        self.table.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Admits a connection from `peer`, closing the longest-idle one if that is needed to
    /// make room; returns whether one was evicted.
    fn admit(self: &Arc<Self>, peer: IpAddr) -> Result<(Slot, CancellationToken, bool), Refused> {
        let mut t = self.table();
        // The longest-idle connection (no request in progress, not upgraded), of `peer` only
        // when `of_peer`.
        let victim = |t: &Table, of_peer: bool| {
            t.conns
                .iter()
                .filter(|(_, e)| e.busy == 0 && !e.upgraded && (!of_peer || e.peer == peer))
                .min_by_key(|(_, e)| e.idle_since)
                .map(|(id, _)| *id)
        };
        let mut evicted = false;
        if t.peers.get(&peer).copied().unwrap_or(0) >= self.per_peer {
            let id = victim(&t, true).ok_or(Refused::PerPeer)?;
            if let Some(e) = t.remove(id) {
                e.kill.cancel();
            }
            evicted = true;
        }
        if t.conns.len() >= self.max {
            let id = victim(&t, false).ok_or(Refused::Full)?;
            if let Some(e) = t.remove(id) {
                e.kill.cancel();
            }
            evicted = true;
        }
        t.next += 1;
        let id = t.next;
        let kill = CancellationToken::new();
        t.conns.insert(
            id,
            Entry {
                peer,
                busy: 0,
                upgraded: false,
                idle_since: Instant::now(),
                header_since: Some(Instant::now()),
                kill: kill.clone(),
            },
        );
        *t.peers.entry(peer).or_insert(0) += 1;
        Ok((
            Slot {
                adm: self.clone(),
                id,
                header_started: Arc::new(tokio::sync::Notify::new()),
            },
            kill,
            evicted,
        ))
    }

    /// When connection `id` is to be closed if nothing changes, and why: `idle` after its last
    /// request, or `header` after the first byte of a request header that is still not
    /// complete, whichever comes first; `None` while a request is in progress or it is upgraded.
    fn deadline(
        &self,
        id: u64,
        idle: Duration,
        header: Duration,
    ) -> Option<(Instant, &'static str)> {
        let t = self.table();
        let e = t.conns.get(&id)?;
        if e.busy > 0 || e.upgraded {
            return None;
        }
        let idle = (e.idle_since + idle, "idle_timeout");
        Some(match e.header_since {
            Some(since) if since + header < idle.0 => (since + header, "header_timeout"),
            _ => idle,
        })
    }

    /// Bytes came in on connection `id`: between requests, the start of the next header
    /// (true when this is that start).
    fn note_read(&self, id: u64) -> bool {
        let mut t = self.table();
        let Some(e) = t.conns.get_mut(&id) else {
            return false;
        };
        let starts = e.busy == 0 && !e.upgraded && e.header_since.is_none();
        if starts {
            e.header_since = Some(Instant::now());
        }
        starts
    }

    fn is_busy(&self, id: u64) -> bool {
        self.table()
            .conns
            .get(&id)
            .is_some_and(|e| e.busy > 0 || e.upgraded)
    }

    /// Open connections (for tests and the log).
    pub fn open(&self) -> usize {
        self.table().conns.len()
    }
}

/// A connection's place in the [`Admission`] table, released when the connection's stream is
/// dropped (after an upgrade, when the WebSocket ends).
pub struct Slot {
    adm: Arc<Admission>,
    id: u64,
    /// Told when the first byte of a request header comes between requests, so the
    /// connection's loop moves its deadline to the header read time.
    header_started: Arc<tokio::sync::Notify>,
}

impl Drop for Slot {
    fn drop(&mut self) {
        self.adm.table().remove(self.id);
    }
}

/// What a handler may learn about its connection (a request extension).
#[derive(Clone)]
pub struct ConnCtx {
    adm: Arc<Admission>,
    id: u64,
    peer: IpAddr,
}

impl ConnCtx {
    /// The peer's IP address (what `server.max_connections_per_peer` and, for callers without
    /// a vehicle JWT, `server.max_vehicles_per_peer` count by).
    pub fn peer(&self) -> IpAddr {
        self.peer
    }

    /// A place for one more WebSocket, or `None` when `max_connections - reserved_connections`
    /// are open.
    pub fn websocket_permit(&self) -> Option<OwnedSemaphorePermit> {
        self.adm.websockets.clone().try_acquire_owned().ok()
    }

    fn begin(&self) -> Busy {
        if let Some(e) = self.adm.table().conns.get_mut(&self.id) {
            e.busy += 1;
            e.header_since = None;
        }
        Busy(self.clone())
    }

    fn upgraded(&self) {
        if let Some(e) = self.adm.table().conns.get_mut(&self.id) {
            e.upgraded = true;
        }
    }
}

/// A request in progress on a connection.
struct Busy(ConnCtx);

impl Drop for Busy {
    fn drop(&mut self) {
        if let Some(e) = self.0.adm.table().conns.get_mut(&self.0.id) {
            e.busy = e.busy.saturating_sub(1);
            e.idle_since = Instant::now();
        }
    }
}

/// Serves `app` on `listener` until `shutdown` is cancelled, then lets each connection finish
/// its request in progress (idle ones are closed at once) and returns when all have, or after
/// `grace`. Upgraded connections (WebSockets) are not waited for here.
pub async fn run(
    listener: TcpListener,
    app: Router,
    shared: AppState,
    tls: Option<TlsAcceptor>,
    shutdown: CancellationToken,
    grace: Duration,
) {
    let cfg = &shared.config.server;
    let admission = Admission::new(cfg);
    let builder = Arc::new(http1_builder(cfg));
    let header_timeout = Duration::from_millis(u64::from(cfg.header_read_timeout_ms));
    let idle_timeout = Duration::from_millis(u64::from(cfg.idle_timeout_ms));
    let conns = TaskTracker::new();
    while let Some((stream, addr)) = accept(&listener, &shutdown).await {
        let Some((slot, kill)) = admit(&admission, &shared, addr.ip()) else {
            drop(stream);
            continue;
        };
        let _ = stream.set_nodelay(true);
        let conn = Connection {
            app: app.clone(),
            builder: builder.clone(),
            shared: shared.clone(),
            ctx: ConnCtx {
                adm: admission.clone(),
                id: slot.id,
                peer: addr.ip(),
            },
            kill,
            shutdown: shutdown.clone(),
            idle_timeout,
            header_timeout,
            header_started: slot.header_started.clone(),
        };
        let io = Io { stream, slot };
        match tls.clone() {
            None => conns.spawn(conn.serve(io)),
            Some(acceptor) => conns.spawn(conn.serve_tls(acceptor, io, header_timeout)),
        };
    }
    drop(listener);
    conns.close();
    if tokio::time::timeout(grace, conns.wait()).await.is_err() {
        warn!(
            grace_ms = grace.as_millis() as u64,
            open = admission.open(),
            "connections still open after the shutdown grace; closing"
        );
    }
}

/// HTTP/1.1 with keep-alive, within the configured header size. The header read time is
/// [`Connection::serve`]'s: hyper's own timer would also run while a keep-alive connection
/// waits for its next request, and so cut `idle_timeout_ms` short.
fn http1_builder(cfg: &ServerConfig) -> hyper::server::conn::http1::Builder {
    let mut builder = hyper::server::conn::http1::Builder::new();
    builder
        .timer(TokioTimer::new())
        .keep_alive(true)
        .header_read_timeout(None)
        .max_header_size(cfg.max_header_bytes as usize)
        .max_buf_size((cfg.max_header_bytes as usize).max(8192) + 8192);
    builder
}

/// The next TCP connection, or None once `shutdown` is cancelled. A failed accept (out of
/// descriptors and similar) waits a little instead of spinning.
async fn accept(
    listener: &TcpListener,
    shutdown: &CancellationToken,
) -> Option<(TcpStream, std::net::SocketAddr)> {
    loop {
        tokio::select! {
            _ = shutdown.cancelled() => return None,
            r = listener.accept() => match r {
                Ok(c) => return Some(c),
                Err(e) => {
                    warn!(error = %e, "accept failed");
                    tokio::time::sleep(Duration::from_millis(50)).await;
                }
            },
        }
    }
}

/// A connection's slot in the admission table, counting a refusal
/// (`rsu_connections_refused_total`) or an eviction it caused (`rsu_connections_closed_total`).
fn admit(
    admission: &Arc<Admission>,
    shared: &AppState,
    peer: IpAddr,
) -> Option<(Slot, CancellationToken)> {
    match admission.admit(peer) {
        Ok((slot, kill, evicted)) => {
            if evicted {
                shared
                    .metrics
                    .count_labelled("rsu_connections_closed_total", "reason", "evicted");
            }
            Some((slot, kill))
        }
        Err(why) => {
            let reason = match why {
                Refused::PerPeer => "per_peer",
                Refused::Full => "full",
            };
            shared
                .metrics
                .count_labelled("rsu_connections_refused_total", "reason", reason);
            debug!(%peer, reason, "connection refused");
            None
        }
    }
}

/// One admitted connection's serving task.
struct Connection {
    app: Router,
    builder: Arc<hyper::server::conn::http1::Builder>,
    shared: AppState,
    ctx: ConnCtx,
    kill: CancellationToken,
    shutdown: CancellationToken,
    idle_timeout: Duration,
    header_timeout: Duration,
    header_started: Arc<tokio::sync::Notify>,
}

impl Connection {
    /// The TLS handshake within the header read time, then [`Connection::serve`]; a failed or
    /// late handshake is counted (`rsu_connections_closed_total{reason="tls_handshake"}`).
    async fn serve_tls(self, acceptor: TlsAcceptor, io: Io, header_timeout: Duration) {
        let handshake = tokio::time::timeout(header_timeout, acceptor.accept(io));
        tokio::select! {
            r = handshake => match r {
                Ok(Ok(tls)) => self.serve(tls).await,
                Ok(Err(e)) => {
                    debug!(error = %e, "TLS handshake failed");
                    self.count_failed_handshake();
                }
                Err(_) => self.count_failed_handshake(),
            },
            _ = self.kill.cancelled() => {}
            _ = self.shutdown.cancelled() => {}
        }
    }

    fn count_failed_handshake(&self) {
        self.shared.metrics.count_labelled(
            "rsu_connections_closed_total",
            "reason",
            "tls_handshake",
        );
    }

    async fn serve<S>(self, io: S)
    where
        S: AsyncRead + AsyncWrite + Unpin + Send + 'static,
    {
        let ctx = self.ctx.clone();
        let app = self.app.clone();
        let service = hyper::service::service_fn(move |mut req: Request<Incoming>| {
            let busy = ctx.begin();
            req.extensions_mut().insert(ctx.clone());
            let app = app.clone();
            async move {
                let resp: Response<Body> = match app.oneshot(req.map(Body::new)).await {
                    Ok(r) => r,
                    Err(e) => match e {},
                };
                if resp.status() == StatusCode::SWITCHING_PROTOCOLS {
                    busy.0.upgraded();
                }
                drop(busy);
                Ok::<_, Infallible>(resp)
            }
        });
        let conn = self
            .builder
            .serve_connection(TokioIo::new(io), service)
            .with_upgrades();
        tokio::pin!(conn);
        let mut draining = false;
        let deadline = || {
            self.ctx
                .adm
                .deadline(self.ctx.id, self.idle_timeout, self.header_timeout)
        };
        loop {
            let wake = deadline().map_or_else(|| Instant::now() + self.idle_timeout, |(at, _)| at);
            tokio::select! {
                r = conn.as_mut() => {
                    if let Err(e) = r {
                        debug!(error = %e, "connection ended with an error");
                        if let Some(reason) = closed_by_hyper(&e) {
                            self.shared.metrics.count_labelled("rsu_connections_closed_total", "reason", reason);
                        }
                    }
                    break;
                }
                _ = self.kill.cancelled() => break,
                _ = self.shutdown.cancelled(), if !draining => {
                    if !self.ctx.adm.is_busy(self.ctx.id) {
                        break;
                    }
                    conn.as_mut().graceful_shutdown();
                    draining = true;
                }
                // A request header began: its read time, not the idle time, is the deadline now.
                _ = self.header_started.notified() => {}
                _ = tokio::time::sleep_until(wake.into()) => {
                    if let Some((at, reason)) = deadline().filter(|(at, _)| *at <= Instant::now()) {
                        debug!(?at, reason, "connection closed");
                        self.shared.metrics.count_labelled("rsu_connections_closed_total", "reason", reason);
                        break;
                    }
                }
            }
        }
    }
}

/// Why hyper ended a connection with `e`, when it was the peer's fault: a header larger than
/// `max_header_bytes` (`header_too_large`, answered 431), or bytes that are not HTTP/1.1
/// (`malformed_http`, answered 400 without a body: hyper answers before any handler runs).
fn closed_by_hyper(e: &hyper::Error) -> Option<&'static str> {
    if e.is_parse_too_large() {
        Some("header_too_large")
    } else if e.is_parse() {
        Some("malformed_http")
    } else {
        None
    }
}

/// A connection's stream holding its [`Slot`] until it is dropped.
pub struct Io {
    stream: TcpStream,
    slot: Slot,
}

impl AsyncRead for Io {
    /// Reads, and tells the admission table that bytes came (the header clock's start).
    fn poll_read(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        let before = buf.filled().len();
        let r = Pin::new(&mut self.stream).poll_read(cx, buf);
        if matches!(r, Poll::Ready(Ok(()))) && buf.filled().len() > before {
            let slot = &self.slot;
            if slot.adm.note_read(slot.id) {
                slot.header_started.notify_one();
            }
        }
        r
    }
}

impl AsyncWrite for Io {
    fn poll_write(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &[u8],
    ) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.stream).poll_write(cx, buf)
    }
    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.stream).poll_flush(cx)
    }
    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.stream).poll_shutdown(cx)
    }
    fn poll_write_vectored(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        bufs: &[io::IoSlice<'_>],
    ) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.stream).poll_write_vectored(cx, bufs)
    }
    fn is_write_vectored(&self) -> bool {
        self.stream.is_write_vectored()
    }
}
