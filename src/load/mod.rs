//! `rsu load`: scripted vehicle clients against a running daemon, closed loop. N clients run
//! in one tokio process; each *is* a vehicle of a shared simulated world ([`fleet`]): it waits,
//! silent, behind its approach lane's front vehicle; as the front vehicle it reports at the
//! report rate ([`client`]) and, from the daemon's first decision on, moves with the
//! simulator's `SimVehicle` under the decisions it receives (or the expiry rule) into and
//! through the zone; it leaves at the far edge and is replaced by a new vehicle with a new id.
//! [`stats`] keeps the HDR histograms and builds the JSON summary.
//!
//! Geometry: the clients build the intersection from the configuration (the embedded default
//! or `--config`) and check it against the server's `GET /v1/intersection`, which is
//! authoritative: a difference stops the run before it starts.
//!
//! Bounds: at most [`MAX_VEHICLES`] clients, [`MAX_DURATION_S`] seconds, [`MIN_REPORT_HZ`] to
//! [`MAX_REPORT_HZ`] reports per second per vehicle; a client gives up after a few failed
//! connection attempts, and the run ends early once every client has;
//! the run stops itself at the end of its duration and waits at most [`STOP_GRACE`] for the
//! clients to say goodbye.
//!
//! Credentials and TLS ([`Security`]): a static `--token` for the whole fleet, or `--jwt-key`,
//! the fleet operator's Ed25519 private key (PEM), from which each vehicle gets its own EdDSA
//! JWT (`sub` = its id, `exp` = the end of the run plus [`JWT_MARGIN_S`]); `--ca` trusts a CA
//! (PEM) for `https://` / `wss://` URLs (rustls, `ring`).

pub(crate) mod client;
pub mod fleet;
pub mod stats;

use crate::arrivals::{ArrivalStream, RandomTraffic, DEMAND_MAX_VPH};
use crate::config::Config;
use crate::engine::vehicle_model::VehicleParams;
use crate::engine::Intersection;
use crate::traffic::{ExpiryRule, SplitMix64};
use client::{ClientTls, Ctx};
use fleet::World;
use stats::{Stats, Summary, SummaryHead, WorldCounts};
use std::path::PathBuf;
use std::sync::atomic::Ordering;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio_rustls::rustls;
use tokio_util::sync::CancellationToken;

/// How long a minted vehicle JWT outlives the run.
pub const JWT_MARGIN_S: u64 = 300;

/// What `rsu load` presents and trusts beyond [`LoadOptions::token`].
#[derive(Debug, Clone, Default)]
pub struct Security {
    /// The fleet operator's Ed25519 private key (PKCS#8 PEM): one JWT per vehicle.
    pub jwt_key: Option<PathBuf>,
    /// A CA certificate (PEM) to trust for TLS; needed for `https://` / `wss://` URLs.
    pub ca: Option<PathBuf>,
}

pub const MAX_VEHICLES: usize = 5000;
pub const MAX_DURATION_S: f64 = 3600.0;
pub const MAX_REPORT_HZ: f64 = 50.0;
/// The fewest reports per second per vehicle: a queue head that the daemon has not decided
/// for leaves after 2 s (`fleet`), so it must have reported well within that.
pub const MIN_REPORT_HZ: f64 = 1.0;
/// How long the clients have to leave once the duration is over.
pub const STOP_GRACE: Duration = Duration::from_secs(3);
/// Wall-time step of the simulated world.
const WORLD_STEP: Duration = Duration::from_millis(10);

/// Vehicle protocol of the clients.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Protocol {
    Ws,
    Http,
}

impl Protocol {
    pub fn as_str(self) -> &'static str {
        match self {
            Protocol::Ws => "ws",
            Protocol::Http => "http",
        }
    }
}

/// A load run.
#[derive(Debug, Clone)]
pub struct LoadOptions {
    /// `http://host:port` (or `ws://host:port`) of the daemon.
    pub url: String,
    pub vehicles: usize,
    pub duration_s: f64,
    pub protocol: Protocol,
    pub report_hz: f64,
    /// Demand per approach lane (veh/h); `None`: every free client takes a vehicle at once.
    pub demand_vph: Option<f64>,
    pub seed: u64,
    pub token: Option<String>,
}

/// Live numbers for the progress line.
#[derive(Debug, Clone, Copy)]
pub struct Progress {
    pub elapsed_s: f64,
    pub duration_s: f64,
    pub reports_sent: u64,
    pub decisions_received: u64,
    pub errors: u64,
    pub completed: u32,
    pub collisions: u32,
}

/// Why a load run could not start.
#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    #[error("{0}")]
    Options(String),
    #[error("server {url} unreachable: {reason}")]
    Unreachable { url: String, reason: String },
    #[error("server {url}: {reason}")]
    Server { url: String, reason: String },
    #[error("the server's intersection (GET /v1/intersection) differs from the one the configuration builds; pass the server's configuration with --config")]
    GeometryMismatch,
    #[error("configuration: {0}")]
    Config(#[from] crate::config::ConfigError),
    #[error("{what} {path}: {reason}")]
    File {
        what: &'static str,
        path: String,
        reason: String,
    },
}

/// The URLs of a run.
struct Target {
    http_base: String,
    ws_url: String,
    /// `host:port`, for the TCP connection of a WebSocket.
    host: String,
    tls: bool,
}

impl LoadOptions {
    /// Checks the bounds and the URL.
    fn check(&self) -> Result<Target, LoadError> {
        let bad = |m: String| Err(LoadError::Options(m));
        if self.vehicles == 0 || self.vehicles > MAX_VEHICLES {
            return bad(format!("--vehicles must be in [1, {MAX_VEHICLES}]"));
        }
        if !(self.duration_s.is_finite()
            && self.duration_s > 0.0
            && self.duration_s <= MAX_DURATION_S)
        {
            return bad(format!("--duration-s must be in (0, {MAX_DURATION_S}]"));
        }
        if !(self.report_hz.is_finite()
            && (MIN_REPORT_HZ..=MAX_REPORT_HZ).contains(&self.report_hz))
        {
            return bad(format!(
                "--report-hz must be in [{MIN_REPORT_HZ}, {MAX_REPORT_HZ}]"
            ));
        }
        if let Some(d) = self.demand_vph {
            if !(d.is_finite() && d > 0.0 && d <= DEMAND_MAX_VPH) {
                return bad(format!("--demand-vph must be in (0, {DEMAND_MAX_VPH}]"));
            }
        }
        let url = self.url.trim_end_matches('/');
        let (host, tls) = if let Some(h) = url.strip_prefix("http://") {
            (h, false)
        } else if let Some(h) = url.strip_prefix("ws://") {
            (h, false)
        } else if let Some(h) = url.strip_prefix("https://") {
            (h, true)
        } else if let Some(h) = url.strip_prefix("wss://") {
            (h, true)
        } else {
            return bad(format!(
                "--url {url:?}: expected http(s)://HOST:PORT or ws(s)://HOST:PORT"
            ));
        };
        if host.is_empty() || host.contains('/') {
            return bad(format!("--url {url:?}: expected http://HOST:PORT, no path"));
        }
        let (h, w) = if tls {
            ("https", "wss")
        } else {
            ("http", "ws")
        };
        Ok(Target {
            http_base: format!("{h}://{host}"),
            ws_url: format!("{w}://{host}/v1/ws"),
            host: host.to_string(),
            tls,
        })
    }
}

/// The TLS client configuration trusting the CA in `path` (rustls with `ring`).
pub fn tls_client_config(path: &std::path::Path) -> Result<rustls::ClientConfig, LoadError> {
    use rustls::pki_types::pem::PemObject;
    use rustls::pki_types::CertificateDer;
    let bad = |reason: String| LoadError::File {
        what: "--ca",
        path: path.display().to_string(),
        reason,
    };
    let mut roots = rustls::RootCertStore::empty();
    for cert in CertificateDer::pem_file_iter(path).map_err(|e| bad(e.to_string()))? {
        roots
            .add(cert.map_err(|e| bad(e.to_string()))?)
            .map_err(|e| bad(e.to_string()))?;
    }
    if roots.is_empty() {
        return Err(bad("no certificate in the file".into()));
    }
    let provider = Arc::new(crate::server::app::crypto_provider());
    Ok(rustls::ClientConfig::builder_with_provider(provider)
        .with_safe_default_protocol_versions()
        .map_err(|e| bad(e.to_string()))?
        .with_root_certificates(roots)
        .with_no_client_auth())
}

/// Runs the load with a static token or none, over plain TCP; `progress` is called about once
/// a second.
pub async fn run(
    config: &Config,
    opts: &LoadOptions,
    progress: &(dyn Fn(&Progress) + Sync),
) -> Result<Summary, LoadError> {
    run_secure(config, opts, &Security::default(), progress).await
}

/// Runs the load with per-vehicle JWTs and/or TLS ([`Security`]).
pub async fn run_secure(
    config: &Config,
    opts: &LoadOptions,
    security: &Security,
    progress: &(dyn Fn(&Progress) + Sync),
) -> Result<Summary, LoadError> {
    crate::server::app::install_crypto_provider();
    let target = opts.check()?;
    let x = Intersection::from_config(config)?;
    let (http, tls) = http_client(opts, security, &target)?;
    let jwt = match &security.jwt_key {
        None => None,
        Some(path) => Some(client::Minter::from_file(
            path,
            client::unix_ms() as u64 / 1000 + opts.duration_s.ceil() as u64 + JWT_MARGIN_S,
            Some(config.server.vehicle_jwt_audience.as_str()).filter(|a| !a.is_empty()),
        )?),
    };
    let check_token = match &jwt {
        Some(m) => Some(m.token("load-check")?),
        None => opts.token.clone(),
    };
    check_server(&http, &target.http_base, &x, check_token.as_deref()).await?;

    // Ids unique across runs against the same server (it remembers a vehicle's last seq for
    // tick.drop_after_ms): a tag from the clock, then the arrival's number.
    let tag = (client::unix_ms() as u64 / 100) % 0x10_0000;
    let world = world(config, x, opts, format!("L{tag:05x}-"));
    let period = Duration::from_secs_f64(1.0 / opts.report_hz);
    let long_poll_ms = u64::from(config.server.long_poll_timeout_ms);
    let ctx = Arc::new(Ctx {
        world: Mutex::new(world),
        stats: Stats::default(),
        stop: CancellationToken::new(),
        http_base: target.http_base,
        ws_url: target.ws_url,
        ws_host: target.host,
        tls,
        jwt,
        token: opts.token.clone(),
        http,
        report_period: period,
        request_timeout: Duration::from_millis(long_poll_ms + 1000),
    });

    let start = tokio::time::Instant::now();
    let world_task = spawn_world(ctx.clone(), start);
    let tasks = spawn_clients(&ctx, opts, period);
    report_until(&ctx, opts, start, progress).await;
    let elapsed_s = start.elapsed().as_secs_f64();
    stop(&ctx, world_task, tasks).await;
    let counts = world_counts(&ctx.world());
    Ok(ctx.stats.summary(
        SummaryHead {
            protocol: opts.protocol.as_str(),
            vehicles: opts.vehicles,
            duration_s: elapsed_s,
            report_hz: opts.report_hz,
            demand_vph: opts.demand_vph,
            seed: opts.seed,
        },
        counts,
    ))
}

/// The fleet's HTTP client and, for a TLS target, the WebSocket's connector; a TLS target
/// without `--ca` is an error.
fn http_client(
    opts: &LoadOptions,
    security: &Security,
    target: &Target,
) -> Result<(reqwest::Client, Option<ClientTls>), LoadError> {
    let mut http = reqwest::Client::builder().pool_max_idle_per_host(opts.vehicles.min(1024));
    let tls = match (&security.ca, target.tls) {
        (Some(ca), true) => {
            let cfg = tls_client_config(ca)?;
            http = http.tls_backend_preconfigured(cfg.clone());
            let name = target
                .host
                .rsplit_once(':')
                .map_or(target.host.as_str(), |(h, _)| h)
                .trim_start_matches('[')
                .trim_end_matches(']')
                .to_string();
            let name = rustls::pki_types::ServerName::try_from(name)
                .map_err(|e| LoadError::Options(format!("--url: {e}")))?;
            Some((tokio_rustls::TlsConnector::from(Arc::new(cfg)), name))
        }
        (None, true) => {
            return Err(LoadError::Options(
                "an https:// or wss:// --url needs --ca PEM (the CA to trust)".into(),
            ))
        }
        (Some(_), false) => {
            return Err(LoadError::Options(
                "--ca is for an https:// or wss:// --url; this one is plain".into(),
            ))
        }
        (None, false) => None,
    };
    let http = http
        .build()
        .map_err(|e| LoadError::Options(format!("HTTP client: {e}")))?;
    Ok((http, tls))
}

/// Steps the simulated world every [`WORLD_STEP`] of wall time until the run stops; steps it
/// once at once, so the first clients find vehicles waiting.
fn spawn_world(ctx: Arc<Ctx>, start: tokio::time::Instant) -> tokio::task::JoinHandle<()> {
    ctx.world().step(0.0, client::unix_ms() / 1000.0);
    tokio::spawn(async move {
        let mut t = tokio::time::interval(WORLD_STEP);
        t.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
        loop {
            tokio::select! {
                _ = ctx.stop.cancelled() => break,
                _ = t.tick() => {
                    let t_s = start.elapsed().as_secs_f64();
                    ctx.world().step(t_s, client::unix_ms() / 1000.0);
                }
            }
        }
    })
}

/// One client per slot, each starting at a seeded phase of the report period.
fn spawn_clients(ctx: &Arc<Ctx>, opts: &LoadOptions, period: Duration) -> tokio::task::JoinSet<()> {
    let mut rng = SplitMix64::new(opts.seed ^ 0x10AD_10AD);
    let ws = opts.protocol == Protocol::Ws;
    let mut tasks = tokio::task::JoinSet::new();
    for slot in 0..opts.vehicles {
        let phase = period.mul_f64(rng.uniform(0.0, 1.0));
        tasks.spawn(client::run_slot(ctx.clone(), slot, ws, phase));
    }
    tasks
}

/// Calls `progress` once a second until the run's duration is over, or until every client has
/// given up (the server went away).
async fn report_until(
    ctx: &Ctx,
    opts: &LoadOptions,
    start: tokio::time::Instant,
    progress: &(dyn Fn(&Progress) + Sync),
) {
    let deadline = start + Duration::from_secs_f64(opts.duration_s);
    let mut tick = tokio::time::interval(Duration::from_secs(1));
    loop {
        tokio::select! {
            _ = tokio::time::sleep_until(deadline) => break,
            _ = tick.tick() => {
                let (completed, collisions, gave_up) = {
                    let w = ctx.world();
                    (w.completed, w.collisions, w.retired())
                };
                if gave_up == opts.vehicles {
                    break;
                }
                progress(&Progress {
                    elapsed_s: start.elapsed().as_secs_f64(),
                    duration_s: opts.duration_s,
                    reports_sent: ctx.stats.reports_sent.load(Ordering::Relaxed),
                    decisions_received: ctx.stats.decisions_received.load(Ordering::Relaxed),
                    errors: ctx.stats.errors_total(),
                    completed,
                    collisions,
                });
            }
        }
    }
}

/// Stops the world and the clients; a client still running after [`STOP_GRACE`] is aborted.
async fn stop(
    ctx: &Ctx,
    world_task: tokio::task::JoinHandle<()>,
    mut tasks: tokio::task::JoinSet<()>,
) {
    ctx.stop.cancel();
    let _ = world_task.await;
    if tokio::time::timeout(STOP_GRACE, async {
        while tasks.join_next().await.is_some() {}
    })
    .await
    .is_err()
    {
        tracing::warn!("clients still running after the stop grace; aborting them");
        tasks.abort_all();
    }
}

/// What the simulated world counted over the run.
fn world_counts(w: &World) -> WorldCounts {
    WorldCounts {
        collisions: w.collisions,
        completed: w.completed,
        entered: w.entered,
        expiry_rule_applied: w.expiry_rule_applied,
        arrivals_unserved: w.arrivals_unserved(),
        left_unadmitted: w.left_unadmitted(),
        clients_gave_up: w.retired(),
    }
}

/// The simulated world of a run: `opts.vehicles` slots, arrivals seeded by `opts.seed` (with
/// `opts.demand_vph` per approach lane, or saturated), vehicle ids starting with `id_prefix`.
pub fn world(config: &Config, x: Intersection, opts: &LoadOptions, id_prefix: String) -> World {
    let stream = ArrivalStream::new(
        &x,
        RandomTraffic {
            demand_vph: opts.demand_vph.unwrap_or(600.0),
            seed: opts.seed,
            kappa_spread: 0.8,
            entry_speed_mps: 6.0,
        },
    );
    World::new(
        x,
        VehicleParams::from_config(&config.vehicle),
        config.limits.speed_max_mps,
        ExpiryRule {
            brake_max_mps2: config.safety.brake_mps2,
            stop_margin_m: config.safety.stop_margin_m,
        },
        stream,
        opts.demand_vph.is_none(),
        opts.vehicles,
        id_prefix,
    )
}

/// An error and its causes, `error: cause: …` (reqwest's own message alone says only "error
/// sending request" for a refused connection or a failed TLS handshake).
fn with_causes(e: &dyn std::error::Error) -> String {
    let mut text = e.to_string();
    let mut cause = e.source();
    while let Some(c) = cause {
        let more = c.to_string();
        if !text.ends_with(&more) {
            text.push_str(": ");
            text.push_str(&more);
        }
        cause = c.source();
    }
    text
}

/// The server answers, and its intersection is the one the clients drive.
async fn check_server(
    http: &reqwest::Client,
    base: &str,
    x: &Intersection,
    token: Option<&str>,
) -> Result<(), LoadError> {
    let url = format!("{base}/v1/intersection");
    let mut req = http.get(&url).timeout(Duration::from_secs(3));
    if let Some(t) = token {
        req = req.bearer_auth(t);
    }
    let unreachable = |e: reqwest::Error| LoadError::Unreachable {
        url: base.to_string(),
        reason: with_causes(&e.without_url()),
    };
    let resp = req.send().await.map_err(unreachable)?;
    if !resp.status().is_success() {
        return Err(LoadError::Server {
            url: base.to_string(),
            reason: format!("GET /v1/intersection answered {}", resp.status()),
        });
    }
    let theirs: serde_json::Value = resp.json().await.map_err(|e| LoadError::Server {
        url: base.to_string(),
        reason: format!("GET /v1/intersection: {}", e.without_url()),
    })?;
    let ours = serde_json::to_value(x).unwrap_or_default();
    if theirs != ours {
        return Err(LoadError::GeometryMismatch);
    }
    Ok(())
}
