//! The roadside daemon, `rsu serve`: the engine behind a fixed-tick loop, the vehicle protocol
//! over WebSocket and HTTP, REST status, Prometheus metrics, and graceful shutdown.
//!
//! A thin layer: [`state`] keeps the latest accepted report of each vehicle, [`tick`] turns them
//! into a snapshot every period and runs the engine on its own thread, [`ws`] and [`http`] move
//! messages, [`wire`] is the only place that knows JSON, and [`problem`] renders every refusal
//! with its status. The vehicle table's rules and the engine live in the sans-IO core
//! (`crate::table`, `crate::engine`), which reads no clock: the clock is read here, passed to
//! the table as `now_ms` and to the engine as a [`tick::DeadlineBudget`].
//!
//! [`serve`] takes an already-bound listener and a shutdown token, so the binary and the tests
//! start it the same way.

pub mod app;
pub mod auth;
pub mod healthcheck;
pub(crate) mod http;
pub(crate) mod metrics;
pub(crate) mod problem;
pub(crate) mod state;
pub(crate) mod tick;
pub(crate) mod wire;
pub(crate) mod ws;

use crate::config::{Config, ConfigError};
use crate::engine::Engine;
use state::Shared;
use std::time::Duration;
use tokio::net::TcpListener;
use tokio_util::sync::CancellationToken;
use tracing::{info, warn};

/// Why the server could not run.
#[derive(Debug, thiserror::Error)]
pub enum ServerError {
    #[error("configuration: {0}")]
    Config(#[from] ConfigError),
    #[error("{0}")]
    Exposure(String),
    #[error("cannot listen on {addr}: {source}")]
    Bind {
        addr: String,
        #[source]
        source: std::io::Error,
    },
    #[error("server: {0}")]
    Io(#[from] std::io::Error),
    #[error("{0}")]
    Auth(#[from] auth::AuthError),
    #[error("{0}")]
    Tls(#[from] app::TlsError),
}

/// Binds the configured address (`server.listen`), refusing a non-loopback one without TLS and
/// authentication unless `insecure`.
pub async fn bind(config: &Config, insecure: bool) -> Result<TcpListener, ServerError> {
    auth::check_exposure(&config.server, insecure).map_err(ServerError::Exposure)?;
    let addr = config.server.listen_addr()?;
    TcpListener::bind(addr)
        .await
        .map_err(|source| ServerError::Bind {
            addr: addr.to_string(),
            source,
        })
}

/// Runs the daemon on `listener` until `shutdown` is cancelled, then: stops accepting, closes
/// every WebSocket with code 1001, finishes and publishes the tick in progress, and waits up to
/// `server.shutdown_grace_ms` for open requests.
pub async fn serve(
    config: Config,
    listener: TcpListener,
    shutdown: CancellationToken,
) -> Result<(), ServerError> {
    let engine = Engine::new(config.clone())?;
    let intersection = engine.intersection().clone();
    let grace = Duration::from_millis(u64::from(config.server.shutdown_grace_ms));
    // Bad key or certificate files stop the server here, before it listens.
    auth::load(&config.server)?;
    app::install_crypto_provider();
    let tls = app::tls_acceptor(&config.server)?;
    let shared = Shared::new(config, intersection, shutdown.clone());
    let addr = listener.local_addr()?;
    if !auth::vehicles_authenticate(&shared.config.server) {
        warn!("no vehicle credentials (server.vehicle_tokens, server.vehicle_jwt_public_key_file): anyone who can reach {addr} may report as any vehicle");
    }
    info!(
        %addr,
        tick_period_ms = shared.config.tick.period_ms,
        mode = %shared.config.game.mode,
        tls = tls.is_some(),
        "listening"
    );
    let ticks = tokio::spawn(tick::run(shared.clone(), engine));
    let app = app::router(shared.clone());
    // Returns after the cancellation, once open requests are done (at most `grace`).
    app::run(listener, app, shared.clone(), tls, shutdown.clone(), grace).await;
    // The tick loop saw the cancellation too; it returns once the tick in progress is out.
    if tokio::time::timeout(grace.max(Duration::from_secs(1)), ticks)
        .await
        .is_err()
    {
        warn!("the tick loop did not finish within the shutdown grace");
    }
    // Upgraded WebSockets are not tracked by the HTTP server; they are by `shared.sockets`,
    // and each sends its close frame as soon as it sees the cancellation.
    shared.sockets.close();
    if tokio::time::timeout(grace, shared.sockets.wait())
        .await
        .is_err()
    {
        warn!("WebSockets still open after the shutdown grace");
    }
    info!("shut down");
    Ok(())
}
