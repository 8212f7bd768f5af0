//! `rsu`: the roadside unit's one binary.

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand, ValueEnum};
use intersection_manager::bench::{run_case, run_dense, BenchResult};
use intersection_manager::config::{Config, GameMode, QpBackend};
use intersection_manager::engine::Intersection;
use intersection_manager::scenarios::paper_case;
use std::io::{IsTerminal, Write};
use std::path::PathBuf;

#[derive(Parser)]
#[command(
    name = "rsu",
    version,
    about = "Roadside unit for connected automated vehicles at an unsignalised intersection"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Clone, Copy, ValueEnum, PartialEq, Eq)]
enum Format {
    Table,
    Json,
}

#[derive(Clone, Copy, ValueEnum, PartialEq, Eq)]
enum Gate {
    On,
    Off,
    Both,
}

#[derive(Subcommand)]
enum Command {
    /// Run the roadside daemon: vehicles over WebSocket and HTTP, a fixed-tick decision loop,
    /// REST status and Prometheus metrics. Stops cleanly on SIGINT or SIGTERM.
    Serve {
        /// A configuration file merged over the embedded default (RSU_… variables override it).
        #[arg(long, env = "RSU_CONFIG")]
        config: Option<PathBuf>,
        /// Address to listen on (overrides server.listen), e.g. 127.0.0.1:8080; port 0 picks one.
        #[arg(long)]
        listen: Option<String>,
        /// Allow a non-loopback address without vehicle and admin tokens.
        #[arg(long)]
        insecure: bool,
    },
    /// Ask a running daemon whether it is alive (/healthz) or ready (--ready, /readyz); exit 0
    /// only on 200. For container health checks.
    Healthcheck {
        /// host:port of the daemon; default: server.listen of the configuration.
        #[arg(long)]
        addr: Option<String>,
        #[arg(long, env = "RSU_CONFIG")]
        config: Option<PathBuf>,
        /// Check readiness (tick loop running and on time) instead of liveness.
        #[arg(long)]
        ready: bool,
        #[arg(long, default_value_t = 2000)]
        timeout_ms: u64,
    },
    /// Validate a configuration file and print the derived geometry (routes, conflict points).
    CheckConfig {
        /// The TOML file (merged over the embedded default).
        file: PathBuf,
        #[arg(long, value_enum, default_value = "table")]
        format: Format,
    },
    /// Time the decision engine on dense synthetic traffic, per vehicle count.
    Bench {
        /// Vehicle counts, comma separated.
        #[arg(long, value_delimiter = ',', default_value = "4,8,16,32,64")]
        vehicles: Vec<usize>,
        /// Ticks per configuration.
        #[arg(long, default_value_t = 300)]
        ticks: usize,
        /// Risk gate on, off, or both (for the ratio).
        #[arg(long, value_enum, default_value = "on")]
        gate: Gate,
        /// Game mode.
        #[arg(long, default_value = "fuzzy")]
        mode: GameMode,
        /// Bench a paper scenario closed-loop instead of synthetic traffic (e.g. paper-case3).
        #[arg(long)]
        scenario: Option<String>,
        /// QP solver of the subproblems.
        #[arg(long, value_parser = parse_backend)]
        qp_backend: Option<QpBackend>,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// A configuration file merged over the embedded default.
        #[arg(long)]
        config: Option<PathBuf>,
        #[arg(long, value_enum, default_value = "table")]
        format: Format,
    },
}

fn parse_backend(s: &str) -> Result<QpBackend, String> {
    match s {
        "dense" => Ok(QpBackend::Dense),
        "clarabel" => Ok(QpBackend::Clarabel),
        _ => Err(format!("unknown QP backend `{s}` (dense or clarabel)")),
    }
}

fn load_config(path: &Option<PathBuf>) -> Result<Config> {
    match path {
        Some(p) => Config::from_file(p).with_context(|| format!("config {}", p.display())),
        None => Ok(Config::default()),
    }
}

fn main() {
    if let Err(e) = run(Cli::parse()) {
        eprintln!("rsu: {e:#}");
        std::process::exit(1);
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Serve {
            config,
            listen,
            insecure,
        } => serve(config, listen, insecure),
        Command::Healthcheck {
            addr,
            config,
            ready,
            timeout_ms,
        } => {
            let addr = match addr {
                Some(a) => a,
                None => Config::from_file_with_env(config.as_deref(), std::env::vars())?
                    .server
                    .listen
                    .clone(),
            };
            let path = if ready { "/readyz" } else { "/healthz" };
            intersection_manager::server::healthcheck::check(
                &addr,
                path,
                std::time::Duration::from_millis(timeout_ms),
            )?;
            Ok(())
        }
        Command::CheckConfig { file, format } => check_config(&file, format),
        Command::Bench {
            vehicles,
            ticks,
            gate,
            mode,
            scenario,
            qp_backend,
            seed,
            config,
            format,
        } => {
            let mut cfg = load_config(&config)?;
            cfg.game.mode = mode;
            if let Some(b) = qp_backend {
                cfg.game.qp_backend = b;
            }
            let gates: &[bool] = match gate {
                Gate::On => &[true],
                Gate::Off => &[false],
                Gate::Both => &[true, false],
            };
            if ticks == 0 {
                bail!("--ticks must be at least 1");
            }
            let case = match &scenario {
                Some(name) => Some(
                    paper_case(name)
                        .with_context(|| format!("unknown scenario `{name}` (paper-case1-a … paper-case1-f, paper-case2, paper-case3)"))?,
                ),
                None => None,
            };
            let tty = std::io::stderr().is_terminal();
            let mut results = Vec::new();
            let counts: Vec<usize> = if case.is_some() { vec![0] } else { vehicles };
            for &n in &counts {
                for &g in gates {
                    cfg.risk.gate_enabled = g;
                    let label = match &case {
                        Some(c) => c.name.to_string(),
                        None => format!("{n} vehicles"),
                    };
                    let gate_s = if g { "on" } else { "off" };
                    let mut progress = |done: usize, total: usize| {
                        if tty && (done % 10 == 0 || done == total) {
                            eprint!("\rbench: {label}, gate {gate_s}: {done}/{total} ticks");
                            let _ = std::io::stderr().flush();
                        }
                    };
                    let r = match &case {
                        Some(c) => run_case(&cfg, c, ticks, &mut progress)?,
                        None => run_dense(&cfg, n, ticks, seed, &mut progress)?,
                    };
                    if tty {
                        eprintln!();
                    } else {
                        eprintln!("bench: {label}, gate {gate_s}: {} ticks done", r.ticks);
                    }
                    results.push(r);
                }
            }
            print_bench(&results, format)
        }
    }
}

fn serve(config: Option<PathBuf>, listen: Option<String>, insecure: bool) -> Result<()> {
    use intersection_manager::server;
    let mut cfg =
        Config::from_file_with_env(config.as_deref(), std::env::vars()).with_context(|| {
            match &config {
                Some(p) => format!("config {}", p.display()),
                None => "config".to_string(),
            }
        })?;
    if let Some(l) = listen {
        cfg.server.listen = l;
        cfg.validate().context("--listen")?;
    }
    let filter = tracing_subscriber::EnvFilter::try_from_env("RSU_LOG")
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal())
        .init();
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .thread_name("rsu-io")
        .build()
        .context("cannot start the async runtime")?;
    runtime.block_on(async move {
        let listener = server::bind(&cfg, insecure).await?;
        let shutdown = tokio_util::sync::CancellationToken::new();
        let signals = shutdown.clone();
        tokio::spawn(async move {
            wait_for_signal().await;
            tracing::info!("signal received: shutting down");
            signals.cancel();
        });
        server::serve(cfg, listener, shutdown).await?;
        Ok(())
    })
}

/// SIGINT (Ctrl-C) or, on Unix, SIGTERM.
async fn wait_for_signal() {
    let ctrl_c = async {
        if tokio::signal::ctrl_c().await.is_err() {
            std::future::pending::<()>().await;
        }
    };
    #[cfg(unix)]
    {
        use tokio::signal::unix::{signal, SignalKind};
        match signal(SignalKind::terminate()) {
            Ok(mut term) => {
                tokio::select! {
                    _ = ctrl_c => {}
                    _ = term.recv() => {}
                }
            }
            Err(_) => ctrl_c.await,
        }
    }
    #[cfg(not(unix))]
    ctrl_c.await;
}

fn print_bench(results: &[BenchResult], format: Format) -> Result<()> {
    if format == Format::Json {
        println!(
            "{}",
            serde_json::to_string_pretty(&serde_json::json!({ "results": results }))?
        );
        return Ok(());
    }
    println!(
        "{:>10} {:>8} {:>5} {:>6} {:>8} {:>8} {:>8} {:>8} {:>7} {:>8} {:>8} {:>9}",
        "scenario",
        "vehicles",
        "gate",
        "ticks",
        "mean ms",
        "p50 ms",
        "p99 ms",
        "max ms",
        "sweeps",
        "BR/tick",
        "players",
        "fallbacks"
    );
    for r in results {
        println!(
            "{:>10} {:>8} {:>5} {:>6} {:>8.3} {:>8.3} {:>8.3} {:>8.3} {:>7.2} {:>8.1} {:>8.1} {:>9}",
            r.scenario,
            r.vehicles,
            if r.gate { "on" } else { "off" },
            r.ticks,
            r.solve_ms.mean,
            r.solve_ms.p50,
            r.solve_ms.p99,
            r.solve_ms.max,
            r.iterations_mean,
            r.best_responses_mean,
            r.players_mean,
            r.fallbacks
        );
    }
    Ok(())
}

fn check_config(file: &std::path::Path, format: Format) -> Result<()> {
    let config = Config::from_file(file)?;
    let x = Intersection::from_config(&config)?;
    if format == Format::Json {
        println!("{}", serde_json::to_string_pretty(&x)?);
        return Ok(());
    }
    println!(
        "{}: valid. Conflict zone ±{:.1} m, decision zone radius {:.1} m, {} lanes per arm, mode {}.",
        file.display(),
        x.cz_half_m,
        x.decision_zone_radius_m,
        x.lanes_per_arm,
        config.game.mode
    );
    println!("\nroutes ({}):", x.routes.len());
    println!(
        "  {:<22} {:>9} {:>10} {:>13}",
        "id", "length m", "radius m", "CZ s-range m"
    );
    for r in &x.routes {
        println!(
            "  {:<22} {:>9.2} {:>10} {:>6.2}–{:<6.2}",
            r.id,
            r.path.length_m,
            r.turn_radius_m
                .map_or("-".to_string(), |v| format!("{v:.2}")),
            r.cz_entry_s_m,
            r.cz_exit_s_m
        );
    }
    println!("\nconflict points ({}):", x.conflict_points.len());
    println!(
        "  {:<22} {:<22} {:<10} {:>16} {:>8}",
        "route a", "route b", "kind", "point (x, y) m", "angle°"
    );
    for cp in &x.conflict_points {
        println!(
            "  {:<22} {:<22} {:<10} ({:>6.2}, {:>6.2}) {:>8.1}",
            x.routes[cp.route_a].id,
            x.routes[cp.route_b].id,
            match cp.kind {
                intersection_manager::engine::geometry::ConflictKind::Cross => "cross",
                intersection_manager::engine::geometry::ConflictKind::Confluence => "confluence",
            },
            cp.point.x,
            cp.point.y,
            cp.angle_rad.to_degrees()
        );
    }
    Ok(())
}
