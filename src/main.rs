//! `rsu`: the roadside unit's one binary.

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand, ValueEnum};
use intersection_manager::arrivals::Behaviour;
use intersection_manager::bench::{run_case, run_dense, BenchResult};
use intersection_manager::config::{Config, GameMode, QpBackend};
use intersection_manager::engine::Intersection;
use intersection_manager::scenarios::paper_case;
use intersection_manager::sim::adversary::parse_adversary;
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
enum LoadProtocol {
    Ws,
    Http,
}

#[derive(Clone, Copy, ValueEnum, PartialEq, Eq)]
enum Gate {
    On,
    Off,
    Both,
}

#[derive(Subcommand)]
enum Command {
    /// List the built-in scenarios.
    Scenarios,
    /// Many seeded simulations summarised as a safety record.
    Campaign(CampaignArgs),
    /// Every control mode (or --modes) on identical seeded demand, side by side: throughput,
    /// delay and level of service, conflicts, safety, solve time.
    Compare(CompareArgs),
    /// Closed-loop simulation with the engine in-process; prints the paper-style tables.
    Sim(SimArgs),
    /// Read a flight recording (a segment file or a directory of them); with --verify, re-run
    /// the engine on it and check every decision is bit-identical (non-zero exit on the first
    /// mismatch, gap or unreadable line).
    Replay {
        path: PathBuf,
        #[arg(long)]
        verify: bool,
        #[arg(long, value_enum, default_value = "table")]
        format: Format,
    },
    /// Export a flight recording to CSV: one row per vehicle per tick (SUMO FCD column names
    /// where they mean the same).
    Export {
        path: PathBuf,
        #[arg(long, value_name = "OUT")]
        csv: PathBuf,
    },
    /// Run the roadside daemon: vehicles over WebSocket and HTTP, a fixed-tick decision loop,
    /// REST status and Prometheus metrics. Stops cleanly on SIGINT or SIGTERM.
    Serve {
        /// A configuration file merged over the embedded default (RSU_… variables override it).
        #[arg(long, env = "RSU_CONFIG")]
        config: Option<PathBuf>,
        /// Address to listen on (overrides server.listen), e.g. 127.0.0.1:8080; port 0 picks one.
        #[arg(long)]
        listen: Option<String>,
        /// Allow a non-loopback address without TLS and authentication.
        #[arg(long)]
        insecure: bool,
    },
    /// Ask a running daemon whether it is alive (/healthz) or ready (--ready, /readyz); exit 0
    /// only on 200. For container health checks. With TLS in the configuration it speaks TLS,
    /// trusting exactly the daemon's certificate (server.tls_cert_file).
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
    /// Scripted vehicle clients against a running daemon, closed loop: each client is a
    /// simulated vehicle that reports, applies its decisions, leaves and is replaced.
    Load(LoadArgs),
    /// Validate a configuration file and print the derived geometry (routes, conflict points).
    CheckConfig {
        /// The TOML file (merged over the embedded default).
        file: PathBuf,
        #[arg(long, value_enum, default_value = "table")]
        format: Format,
    },
    /// Time the decision engine on dense synthetic traffic, per vehicle count.
    Bench(BenchArgs),
}

// The arguments of `rsu campaign` (a plain comment: the variant's doc is the command's help).
#[derive(clap::Args)]
struct CampaignArgs {
    #[arg(long, default_value = "random")]
    scenario: String,
    /// Demands per approach lane (veh/h), comma separated.
    #[arg(long, value_delimiter = ',', default_value = "150,300,600")]
    demands_vph: Vec<f64>,
    /// Seeds per demand.
    #[arg(long, default_value_t = 100)]
    seeds: u64,
    /// The first seed: the runs use seeds N, N+1, … (extend an earlier campaign on new seeds).
    #[arg(long, default_value_t = 0)]
    first_seed: u64,
    #[arg(long, default_value_t = 60.0)]
    duration_s: f64,
    /// Also run every seed over a lossy, late, noisy link.
    #[arg(long)]
    lossy: bool,
    #[arg(long, default_value = "fuzzy")]
    mode: GameMode,
    #[command(flatten)]
    steady: SteadyArgs,
    /// Worker threads (default: the machine's cores).
    #[arg(long)]
    threads: Option<usize>,
    #[arg(long)]
    config: Option<PathBuf>,
    #[arg(long, value_enum, default_value = "table")]
    format: Format,
}

// The arguments of `rsu compare`.
#[derive(clap::Args)]
struct CompareArgs {
    /// Modes, comma separated (default: fuzzy, noncooperative, grand, fcfs, signal).
    #[arg(long, value_delimiter = ',')]
    modes: Option<Vec<GameMode>>,
    /// Demands per approach lane (veh/h), comma separated.
    #[arg(long, value_delimiter = ',', default_value = "150,300,600")]
    demands_vph: Vec<f64>,
    /// Seeds per mode and demand.
    #[arg(long, default_value_t = 10)]
    seeds: u64,
    /// The first seed: the runs use seeds N, N+1, … (extend an earlier comparison on new seeds).
    #[arg(long, default_value_t = 0)]
    first_seed: u64,
    /// Simulated time of each run, warm-up included.
    #[arg(long, default_value_t = 900.0)]
    duration_s: f64,
    /// Every run over a lossy, late, noisy link.
    #[arg(long)]
    lossy: bool,
    /// Pair every other mode with this one seed by seed (default: noncooperative if compared,
    /// else the first mode).
    #[arg(long)]
    reference: Option<GameMode>,
    #[command(flatten)]
    steady: SteadyArgs,
    /// Worker threads (default: the machine's cores).
    #[arg(long)]
    threads: Option<usize>,
    #[arg(long)]
    config: Option<PathBuf>,
    #[arg(long, value_enum, default_value = "table")]
    format: Format,
    /// Write compare.json, runs.csv, delay.svg and throughput.svg here.
    #[arg(long)]
    out: Option<PathBuf>,
}

// The arguments of `rsu sim`.
#[derive(clap::Args)]
struct SimArgs {
    /// A built-in scenario (see `rsu scenarios`).
    #[arg(long)]
    scenario: String,
    #[arg(long, default_value = "fuzzy")]
    mode: GameMode,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Demand per approach lane for the random scenarios (veh/h).
    #[arg(long)]
    demand_vph: Option<f64>,
    /// Simulated time, at most a day (paper cases end when every vehicle has left).
    #[arg(long, value_parser = parse_sim_duration_s)]
    duration_s: Option<f64>,
    /// Age of each report when the engine sees it (ms).
    #[arg(long, default_value_t = 0.0, value_parser = parse_non_negative)]
    report_latency_ms: f64,
    /// Delay of each decision to its vehicle (ms).
    #[arg(long, default_value_t = 0.0, value_parser = parse_non_negative)]
    decision_latency_ms: f64,
    /// Probability a report is lost.
    #[arg(long, default_value_t = 0.0, value_parser = parse_probability)]
    report_loss: f64,
    /// Probability a decision is lost.
    #[arg(long, default_value_t = 0.0, value_parser = parse_probability)]
    decision_loss: f64,
    /// Standard deviation of position noise in reports (m).
    #[arg(long, default_value_t = 0.0, value_parser = parse_non_negative)]
    position_noise_m: f64,
    /// The lossy, late, noisy link of `rsu campaign --lossy` and `rsu compare --lossy`: at
    /// least 50 ms report and 30 ms decision latency, 10 % loss each way, 5 cm noise.
    #[arg(long)]
    lossy: bool,
    #[command(flatten)]
    steady: SteadyArgs,
    /// Write trajectories.csv and SVG plots here.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Write every tick to FILE in the flight recorder's format (`rsu replay`, `rsu export`).
    #[arg(long, value_name = "FILE")]
    record: Option<PathBuf>,
    /// A configuration file merged over the embedded default.
    #[arg(long)]
    config: Option<PathBuf>,
    #[arg(long, value_enum, default_value = "table")]
    format: Format,
}

// The arguments of `rsu load`.
#[derive(clap::Args)]
struct LoadArgs {
    /// The daemon, http://HOST:PORT (ws://HOST:PORT also accepted).
    #[arg(long)]
    url: String,
    /// Concurrent vehicle clients.
    #[arg(long, default_value_t = 50)]
    vehicles: usize,
    #[arg(long, default_value_t = 60.0)]
    duration_s: f64,
    #[arg(long, value_enum, default_value = "ws")]
    protocol: LoadProtocol,
    /// State reports per second per vehicle.
    #[arg(long, default_value_t = 10.0)]
    report_hz: f64,
    /// Poisson demand per approach lane (veh/h); without it every free client takes a new
    /// vehicle at once (saturated approaches).
    #[arg(long)]
    demand_vph: Option<f64>,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Vehicle bearer token, if the server wants one.
    #[arg(long, env = "RSU_LOAD_TOKEN")]
    token: Option<String>,
    /// The fleet operator's Ed25519 private key (PKCS#8 PEM): each vehicle presents its own
    /// JWT (sub = its id, exp = end of the run + 5 min) instead of --token.
    #[arg(long)]
    jwt_key: Option<PathBuf>,
    /// A CA certificate (PEM) to trust for an https:// or wss:// --url.
    #[arg(long)]
    ca: Option<PathBuf>,
    /// Exit non-zero when more errors than this occur (any collision always fails).
    #[arg(long, default_value_t = 5)]
    max_errors: u64,
    /// The server's configuration, if not the embedded default (the geometry is checked
    /// against the server's GET /v1/intersection).
    #[arg(long)]
    config: Option<PathBuf>,
    #[arg(long, value_enum, default_value = "table")]
    format: Format,
}

// The arguments of `rsu bench`.
#[derive(clap::Args)]
struct BenchArgs {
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
}

/// The warm-up and the adversaries, shared by `sim`, `campaign` and `compare`.
#[derive(clap::Args)]
struct SteadyArgs {
    /// Count throughput, delay, queues and conflicts only after this much simulated time (s).
    #[arg(long, default_value_t = 0.0)]
    warmup_s: f64,
    /// A vehicle that does not behave: ID:ignore, ID:silent@T (silent from time T, s) or
    /// ID:stop@T (once in the conflict zone, stop for T s). Repeatable.
    #[arg(long = "adversary", value_name = "ID:KIND", value_parser = parse_adversary_arg)]
    adversaries: Vec<(String, Behaviour)>,
    /// Each random arrival misbehaves with this probability (one of the three kinds, drawn
    /// from the seed).
    #[arg(long, default_value_t = 0.0, value_parser = parse_probability)]
    adversary_rate: f64,
}

impl SteadyArgs {
    /// Every `--adversary` names a vehicle the scenario can have: one of its fixed arrivals,
    /// or a name of its random traffic (R00001, …).
    fn check_adversaries(&self, sc: &intersection_manager::sim::scenario::Scenario) -> Result<()> {
        for (id, _) in &self.adversaries {
            let fixed = sc.arrivals.iter().any(|a| a.id == *id);
            let random = sc.random.is_some() && intersection_manager::arrivals::is_random_id(id);
            if !(fixed || random) {
                let names: Vec<&str> = sc.arrivals.iter().map(|a| a.id.as_str()).collect();
                let hint = if sc.random.is_some() {
                    "random traffic names its vehicles R00001, R00002, …".to_string()
                } else {
                    format!("its vehicles are {}", names.join(", "))
                };
                bail!(
                    "--adversary {id}: scenario `{}` has no such vehicle ({hint})",
                    sc.name
                );
            }
        }
        Ok(())
    }

    /// The options of every run, checked against its duration.
    fn options(
        &self,
        mode: GameMode,
        duration_s: Option<f64>,
    ) -> Result<intersection_manager::sim::SimOptions> {
        if !(self.warmup_s.is_finite() && self.warmup_s >= 0.0) {
            bail!("--warmup-s must be a non-negative number");
        }
        if duration_s.is_some_and(|d| self.warmup_s >= d) {
            bail!("--warmup-s must be shorter than the run");
        }
        Ok(intersection_manager::sim::SimOptions {
            mode,
            warmup_s: self.warmup_s,
            adversaries: self.adversaries.clone(),
            adversary_rate: self.adversary_rate,
            ..Default::default()
        })
    }
}

fn parse_adversary_arg(s: &str) -> Result<(String, Behaviour), String> {
    parse_adversary(s).map_err(|e| e.to_string())
}

fn parse_probability(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(p) if (0.0..=1.0).contains(&p) => Ok(p),
        _ => Err(format!("`{s}` is not a probability in [0, 1]")),
    }
}

/// The exit status of a simulation command: an error when compliant vehicles collided or the
/// intersection locked up in any run.
fn unsafe_runs_fail(collisions: u32, gridlocks: u32) -> Result<()> {
    if collisions > 0 || gridlocks > 0 {
        bail!("{collisions} collision(s) among compliant vehicles and {gridlocks} gridlock(s)");
    }
    Ok(())
}

fn parse_non_negative(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() && v >= 0.0 => Ok(v),
        _ => Err(format!("`{s}` is not a non-negative number")),
    }
}

fn parse_sim_duration_s(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(d) if d.is_finite() && d > 0.0 && d <= 86_400.0 => Ok(d),
        _ => Err(format!("`{s}` is not a duration in (0, 86400] s")),
    }
}

/// A progress bar over runs on stderr, drawn only when stderr is a terminal (indicatif hides
/// it otherwise), so stdout stays clean for JSON.
fn runs_bar(what: &'static str) -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::new(0);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{prefix} [{bar:32}] {pos}/{len} runs  {elapsed_precise} (eta {eta})",
        )
        .expect("a valid template")
        .progress_chars("=> "),
    );
    bar.set_prefix(what);
    bar
}

/// Moves `bar` to `done` of `total` runs.
fn runs_progress(bar: &indicatif::ProgressBar) -> impl Fn(usize, usize) + '_ {
    move |done, total| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
    }
}

fn threads_or_cores(threads: Option<usize>) -> usize {
    threads.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
}

/// A demand per lane the simulator takes: in (0, 10000] veh/h.
fn check_demand(flag: &str, d: f64) -> Result<()> {
    use intersection_manager::arrivals::DEMAND_MAX_VPH;
    if !(d.is_finite() && d > 0.0 && d <= DEMAND_MAX_VPH) {
        bail!("{flag}: {d} is not a demand in (0, {DEMAND_MAX_VPH}] veh/h per lane");
    }
    Ok(())
}

/// The seeds `first_seed`, …, `first_seed + seeds − 1`, the demands (each once) and the run
/// length of a campaign or comparison.
fn check_runs(seeds: u64, first_seed: u64, demands_vph: &[f64], duration_s: f64) -> Result<()> {
    if seeds == 0 {
        bail!("--seeds must be positive");
    }
    if first_seed.checked_add(seeds - 1).is_none() {
        bail!("--first-seed {first_seed} with --seeds {seeds} runs past the last seed (2^64 - 1)");
    }
    if demands_vph.is_empty() {
        bail!("--demands-vph must name at least one demand");
    }
    for (k, &d) in demands_vph.iter().enumerate() {
        check_demand("--demands-vph", d)?;
        if demands_vph[..k].contains(&d) {
            bail!("--demands-vph: {d} is given twice (each demand is one point of the sample)");
        }
    }
    if !(duration_s.is_finite() && duration_s > 0.0 && duration_s <= 86_400.0) {
        bail!("--duration-s must be in (0, 86400]");
    }
    Ok(())
}

/// A paper case can be placed only on a layout that has its routes (the default's).
fn check_case_fits(scenario: &str, x: &Intersection) -> Result<()> {
    let missing = paper_case(scenario).and_then(|c| c.missing_route(x));
    if let Some(route) = missing {
        bail!(
            "scenario `{scenario}` needs route {route}, which this configuration's layout \
             (intersection.movements, intersection.lanes_per_arm) does not have"
        );
    }
    Ok(())
}

/// Makes the `--out` directory and checks that files can be written in it, before any run: a
/// long comparison must not be lost to a path it cannot write at the end.
fn prepare_out(out: &Option<PathBuf>) -> Result<()> {
    let Some(dir) = out else {
        return Ok(());
    };
    std::fs::create_dir_all(dir).with_context(|| format!("--out {}", dir.display()))?;
    let probe = dir.join(".rsu-write-check");
    std::fs::write(&probe, b"")
        .with_context(|| format!("--out {}: cannot write in it", dir.display()))?;
    let _ = std::fs::remove_file(&probe);
    Ok(())
}

fn parse_backend(s: &str) -> Result<QpBackend, String> {
    match s {
        "dense" => Ok(QpBackend::Dense),
        "clarabel" => Ok(QpBackend::Clarabel),
        _ => Err(format!("unknown QP backend `{s}` (dense or clarabel)")),
    }
}

/// The configuration a command runs with: the embedded default, the file merged over it, and the
/// `RSU_…` environment overrides over both, for every command alike (so `check-config` judges
/// what `serve` would run).
/// The file is read here: the configuration parser in the core crate takes text, never a path.
fn load_config(path: &Option<PathBuf>) -> Result<Config> {
    let text = match path {
        Some(p) => {
            std::fs::read_to_string(p).with_context(|| format!("cannot read {}", p.display()))?
        }
        None => String::new(),
    };
    Config::from_toml_str_with_env(&text, std::env::vars()).with_context(|| match path {
        Some(p) => format!("config {}", p.display()),
        None => "the embedded configuration with RSU_… overrides".to_string(),
    })
}

fn main() {
    let cli = Cli::parse();
    let opens_sockets = matches!(
        cli.command,
        Command::Serve { .. } | Command::Load(_) | Command::Healthcheck { .. }
    );
    if !opens_sockets {
        quit_when_the_reader_goes();
    }
    if let Err(e) = run(cli) {
        eprintln!("rsu: {}", one_line(&e));
        std::process::exit(1);
    }
}

/// The error and its causes on one line, `outer: cause: …`, each cause once: an error whose
/// message already ends in its cause's text (`cannot read X: No such file…`) does not repeat it.
fn one_line(e: &anyhow::Error) -> String {
    let mut line = String::new();
    for cause in e.chain() {
        let text = cause.to_string();
        if line.ends_with(&text) {
            continue;
        }
        if !line.is_empty() {
            line.push_str(": ");
        }
        line.push_str(&text);
    }
    line
}

/// A command whose output is piped into a reader that stops early (`rsu check-config | head`)
/// ends quietly, as other command-line tools do. Rust ignores SIGPIPE, so `println!` would
/// panic on the closed pipe instead. Not for the commands that open sockets (`serve`, `load`,
/// `healthcheck`): a vectored write (`writev`) to a socket the peer has reset raises SIGPIPE
/// too, and there it must stay an error the command handles, not the end of the process.
fn quit_when_the_reader_goes() {
    #[cfg(unix)]
    // SAFETY: called first in `main`, before any thread is started; SIG_DFL is a valid
    // disposition for SIGPIPE.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Campaign(args) => run_campaign(args),
        Command::Compare(args) => run_compare(args),
        Command::Scenarios => {
            for (name, description) in intersection_manager::sim::scenario::builtin() {
                println!("{name:<16} {description}");
            }
            Ok(())
        }
        Command::Sim(args) => run_sim(args),
        Command::Serve {
            config,
            listen,
            insecure,
        } => serve(config, listen, insecure),
        Command::Replay {
            path,
            verify,
            format,
        } => replay(&path, verify, format),
        Command::Export { path, csv } => {
            let s = intersection_manager::recorder::export::export_csv(&path, &csv)?;
            eprintln!(
                "export: {} rows from {} ticks ({} refused ticks) to {}",
                s.rows,
                s.ticks,
                s.refused_ticks,
                csv.display()
            );
            Ok(())
        }
        Command::Healthcheck {
            addr,
            config,
            ready,
            timeout_ms,
        } => {
            use intersection_manager::server::healthcheck::{check, Transport};
            let cfg = load_config(&config)?;
            let addr = addr.unwrap_or_else(|| cfg.server.listen.clone());
            let transport = Transport::of(&cfg.server)?;
            let path = if ready { "/readyz" } else { "/healthz" };
            check(
                &addr,
                path,
                std::time::Duration::from_millis(timeout_ms),
                &transport,
            )?;
            Ok(())
        }
        Command::CheckConfig { file, format } => check_config(&file, format),
        Command::Load(args) => run_load(args),
        Command::Bench(args) => run_bench(args),
    }
}

/// `rsu campaign`.
fn run_campaign(args: CampaignArgs) -> Result<()> {
    let CampaignArgs {
        scenario,
        demands_vph,
        seeds,
        first_seed,
        duration_s,
        lossy,
        mode,
        steady,
        threads,
        config,
        format,
    } = args;
    let cfg = load_config(&config)?;
    let x = Intersection::from_config(&cfg)?;
    check_case_fits(&scenario, &x)?;
    let Some(sc) = intersection_manager::sim::scenario::build(&scenario, &x, None, 0) else {
        bail!("unknown scenario `{scenario}` (see `rsu scenarios`)");
    };
    steady.check_adversaries(&sc)?;
    check_runs(seeds, first_seed, &demands_vph, duration_s)?;
    let spec = intersection_manager::sim::campaign::CampaignSpec {
        scenario,
        demands_vph,
        seeds,
        first_seed,
        duration_s,
        lossy,
        threads: threads_or_cores(threads),
        base: steady.options(mode, Some(duration_s))?,
    };
    let bar = runs_bar("campaign");
    let progress = runs_progress(&bar);
    let s = intersection_manager::sim::campaign::campaign(&cfg, &spec, &progress)?;
    bar.finish_and_clear();
    if format == Format::Json {
        println!("{}", serde_json::to_string_pretty(&s)?);
    } else {
        print_campaign(&s);
    }
    unsafe_runs_fail(s.collisions, s.gridlocks)
}

/// `rsu compare`.
fn run_compare(args: CompareArgs) -> Result<()> {
    let CompareArgs {
        modes,
        demands_vph,
        seeds,
        first_seed,
        duration_s,
        lossy,
        reference,
        steady,
        threads,
        config,
        format,
        out,
    } = args;
    let cfg = load_config(&config)?;
    check_runs(seeds, first_seed, &demands_vph, duration_s)?;
    let modes = modes.unwrap_or_else(|| GameMode::CONTROLS.to_vec());
    if modes.is_empty() {
        bail!("--modes must name at least one mode");
    }
    if let Some((k, m)) = modes
        .iter()
        .enumerate()
        .find(|(k, m)| modes[..*k].contains(m))
    {
        bail!("--modes: {} is given twice (at {})", m.as_str(), k + 1);
    }
    let x = Intersection::from_config(&cfg)?;
    let random = intersection_manager::sim::scenario::build("random", &x, None, 0)
        .expect("random traffic is a built-in scenario");
    steady.check_adversaries(&random)?;
    prepare_out(&out)?;
    if let Some(r) = reference.filter(|r| !modes.contains(r)) {
        bail!("--reference {} is not among the compared modes", r.as_str());
    }
    let spec = intersection_manager::sim::compare::CompareSpec {
        scenario: "random".to_string(),
        modes,
        demands_vph,
        seeds,
        first_seed,
        duration_s,
        lossy,
        threads: threads_or_cores(threads),
        base: steady.options(GameMode::Fuzzy, Some(duration_s))?,
        reference,
    };
    let bar = runs_bar("compare");
    let progress = runs_progress(&bar);
    let started = std::time::Instant::now();
    let s = intersection_manager::sim::compare::compare(&cfg, &spec, &progress)?;
    bar.finish_and_clear();
    match format {
        Format::Json => println!("{}", serde_json::to_string_pretty(&s)?),
        Format::Table => {
            print!("{}", intersection_manager::sim::output::compare_table(&s));
            println!(
                "{} runs of {duration_s:.0} s (warm-up {:.0} s) in {:.0} s wall",
                s.results.iter().map(|r| r.seeds).sum::<usize>(),
                spec.base.warmup_s,
                started.elapsed().as_secs_f64()
            );
        }
    }
    // After the result is out, so a late write error does not lose it.
    if let Some(dir) = &out {
        intersection_manager::sim::compare::write_outputs(dir, &s)
            .with_context(|| format!("writing {}", dir.display()))?;
    }
    let (collisions, gridlocks) = s.failures();
    unsafe_runs_fail(collisions, gridlocks)
}

/// `rsu sim`'s progress line on a terminal (at most once a simulated second); nothing elsewhere.
fn sim_progress(tty: bool) -> impl FnMut(f64, f64, usize) {
    let mut last_print = -10.0;
    move |t: f64, total: f64, n: usize| {
        if tty && t - last_print >= 1.0 {
            last_print = t;
            eprint!("\rsim: {t:6.1}/{total:.0} s, {n} vehicles in the zone ");
            let _ = std::io::stderr().flush();
        }
    }
}

/// `rsu sim`.
fn run_sim(args: SimArgs) -> Result<()> {
    let SimArgs {
        scenario,
        mode,
        seed,
        demand_vph,
        duration_s,
        report_latency_ms,
        decision_latency_ms,
        report_loss,
        decision_loss,
        position_noise_m,
        lossy,
        steady,
        out,
        record,
        config,
        format,
    } = args;
    let cfg = load_config(&config)?;
    let x = Intersection::from_config(&cfg)?;
    if let Some(d) = demand_vph {
        check_demand("--demand-vph", d)?;
    }
    prepare_out(&out)?;
    check_case_fits(&scenario, &x)?;
    let sc = intersection_manager::sim::scenario::build(&scenario, &x, demand_vph, seed)
        .with_context(|| format!("unknown scenario `{scenario}` (see `rsu scenarios`)"))?;
    steady.check_adversaries(&sc)?;
    let options = intersection_manager::sim::SimOptions {
        seed,
        duration_s,
        report_latency_s: report_latency_ms / 1000.0,
        decision_latency_s: decision_latency_ms / 1000.0,
        report_loss,
        decision_loss,
        position_noise_m,
        record: out.is_some(),
        ..steady.options(mode, Some(duration_s.unwrap_or(sc.duration_s)))?
    };
    let options = if lossy {
        options.with_lossy_link()
    } else {
        options
    };
    let tty = std::io::stderr().is_terminal();
    let mut progress = sim_progress(tty);
    let recorder = match &record {
        Some(path) => Some(
            intersection_manager::recorder::Recorder::to_file(
                path,
                &intersection_manager::sim::effective_config(&cfg, &sc, &options),
                intersection_manager::recorder::Source::Sim,
                None,
            )
            .with_context(|| format!("--record {}", path.display()))?,
        ),
        None => None,
    };
    let r = intersection_manager::sim::run_recorded(
        &cfg,
        &sc,
        &options,
        &mut progress,
        recorder.as_ref(),
    )?;
    if tty {
        eprintln!();
    }
    if let Some(rec) = recorder {
        let s = rec
            .finish()
            .with_context(|| format!("--record {}", record.unwrap_or_default().display()))?;
        eprintln!("sim: recorded {} records, {} bytes", s.records, s.bytes);
    }
    match format {
        Format::Json => println!("{}", serde_json::to_string_pretty(&r)?),
        Format::Table => print!("{}", intersection_manager::sim::output::table(&r)),
    }
    // After the result is out, so a late write error does not lose it.
    if let Some(dir) = &out {
        intersection_manager::sim::output::write_outputs(dir, &r, &x)
            .with_context(|| format!("writing {}", dir.display()))?;
        if r.trajectory_truncated {
            let until = r.trajectory.last().map_or(0.0, |t| t.time_s);
            eprintln!(
                "sim: trajectories.csv and the plots stop at {until:.1} s: the run kept its first {} rows",
                r.trajectory.len()
            );
        }
    }
    unsafe_runs_fail(r.collisions, r.gridlocks)
}

/// `rsu load`.
fn run_load(args: LoadArgs) -> Result<()> {
    let LoadArgs {
        url,
        vehicles,
        duration_s,
        protocol,
        report_hz,
        demand_vph,
        seed,
        token,
        jwt_key,
        ca,
        max_errors,
        config,
        format,
    } = args;
    use intersection_manager::load::{self, LoadOptions, Protocol};
    let cfg = load_config(&config)?;
    let opts = LoadOptions {
        url,
        vehicles,
        duration_s,
        protocol: match protocol {
            LoadProtocol::Ws => Protocol::Ws,
            LoadProtocol::Http => Protocol::Http,
        },
        report_hz,
        demand_vph,
        seed,
        token,
    };
    let filter = tracing_subscriber::EnvFilter::try_from_env("RSU_LOG")
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn"));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .init();
    let tty = std::io::stderr().is_terminal();
    let progress = |p: &load::Progress| {
        if tty {
            eprint!(
                "\rload: {:5.1}/{:.0} s  reports {}  decisions {}  errors {}  completed {}  collisions {} ",
                p.elapsed_s, p.duration_s, p.reports_sent, p.decisions_received,
                p.errors, p.completed, p.collisions
            );
            let _ = std::io::stderr().flush();
        }
    };
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .thread_name("rsu-load")
        .build()
        .context("cannot start the async runtime")?;
    let security = load::Security { jwt_key, ca };
    let s = runtime.block_on(load::run_secure(&cfg, &opts, &security, &progress))?;
    if tty {
        eprintln!();
    }
    match format {
        Format::Json => println!("{}", serde_json::to_string_pretty(&s)?),
        Format::Table => print!("{}", s.table()),
    }
    if s.clients_gave_up == s.vehicles {
        bail!(
            "every client gave up after {:.0} s, its connections failing: the server at {} went away",
            s.duration_s,
            opts.url
        );
    }
    if s.collisions > 0 {
        bail!("{} collision(s) among the simulated vehicles", s.collisions);
    }
    if s.errors > max_errors {
        bail!("{} error(s), more than --max-errors {max_errors}", s.errors);
    }
    Ok(())
}

/// `rsu bench`.
fn run_bench(args: BenchArgs) -> Result<()> {
    let BenchArgs {
        vehicles,
        ticks,
        gate,
        mode,
        scenario,
        qp_backend,
        seed,
        config,
        format,
    } = args;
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
    let max = cfg.tick.max_vehicles as usize;
    if let Some(&n) = vehicles.iter().find(|&&n| n == 0 || n > max) {
        bail!("--vehicles: {n} is not in [1, {max}] (tick.max_vehicles)");
    }
    let case = match &scenario {
        Some(name) => {
            let case = paper_case(name)
                .with_context(|| format!("unknown scenario `{name}` (paper-case1-a … paper-case1-f, paper-case2, paper-case3)"))?;
            check_case_fits(name, &Intersection::from_config(&cfg)?)?;
            Some(case)
        }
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
                if tty && (done.is_multiple_of(10) || done == total) {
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

fn print_campaign(s: &intersection_manager::sim::campaign::CampaignSummary) {
    let q = |q: &Option<intersection_manager::stats::LowQuantiles>| {
        q.map_or("-".to_string(), |q| {
            format!(
                "min {:.2}  p1 {:.2}  p5 {:.2}  median {:.2}  (n = {})",
                q.min, q.p01, q.p05, q.p50, q.count
            )
        })
    };
    println!(
        "scenario {}  runs {}  simulated {:.0} s ({:.1}x real time per run)  warm-up {:.0} s",
        s.scenario, s.runs, s.simulated_s, s.sim_speed_x, s.warmup_s
    );
    println!(
        "vehicles {}  completed {}  throughput {:.0} veh/h per run  delay mean {:.2} p95 {:.2} s",
        s.vehicles, s.completed, s.throughput_vph_mean, s.delay_s.mean, s.delay_s.p95
    );
    println!(
        "collisions among compliant vehicles {}  with adversaries {}  gridlocks {} (circular waits {}; ticks with a wait cycle {})  long stops {} (longest wait {:.1} s)",
        s.collisions,
        s.collisions_with_adversaries,
        s.gridlocks,
        s.circular_waits,
        s.wait_cycle_ticks,
        s.long_stops,
        s.longest_wait_s
    );
    println!(
        "emergency stops {} ({:.3} per vehicle)  hard brakes {} ({:.3})  comfort exceedances {}  conflicts {} ({:.1} per 1000 vehicles)",
        s.emergency_stops,
        s.emergency_stops_per_vehicle,
        s.hard_brakes,
        s.hard_brakes_per_vehicle,
        s.comfort_exceedances,
        s.conflicts,
        s.conflicts_per_1000_vehicles
    );
    println!(
        "off their path by more than the conflict-area margin {}  farthest {:.2} m",
        s.off_path, s.max_offpath_m
    );
    println!("min TTC per compliant pair (s): {}", q(&s.min_ttc_s));
    println!("PET per compliant pair (s):     {}", q(&s.pet_s));
    println!("body PET per compliant pair (s): {}", q(&s.pet_body_s));
    println!("solve ms, worst run p99: {:.3}", s.solve_ms_p99_max);
    let worst = |what: &str, w: &Option<intersection_manager::sim::campaign::WorstRun>| {
        if let Some(w) = w {
            let link = if w.lossy { " --lossy" } else { "" };
            println!(
                "{what:<30}{:.2}  (rsu sim --scenario {} --seed {} --demand-vph {}{link})",
                w.value, s.scenario, w.seed, w.demand_vph
            );
        }
    };
    worst("farthest off path (m):", &s.worst.farthest_off_path);
    worst("lowest min TTC (s):", &s.worst.lowest_ttc);
    worst("lowest PET (s):", &s.worst.lowest_pet);
    worst("lowest body PET (s):", &s.worst.lowest_pet_body);
    worst("most emergency stops:", &s.worst.most_emergency_stops);
    worst("longest wait (s):", &s.worst.longest_wait);
    worst(
        "most ticks with a wait cycle:",
        &s.worst.most_wait_cycle_ticks,
    );
    if !s.failures.is_empty() {
        println!("failing runs (demand, seed, lossy): {:?}", s.failures);
    }
}

fn serve(config: Option<PathBuf>, listen: Option<String>, insecure: bool) -> Result<()> {
    use intersection_manager::server;
    let mut cfg = load_config(&config)?;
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

/// `rsu replay`: a summary of the recording, or (--verify) of its verification.
fn replay(path: &std::path::Path, verify: bool, format: Format) -> Result<()> {
    if verify {
        let s = intersection_manager::recorder::replay::verify(path)?;
        match format {
            Format::Json => println!("{}", serde_json::to_string_pretty(&s)?),
            Format::Table => print_verified(&s),
        }
    } else {
        let s = intersection_manager::recorder::replay::summarise(path)?;
        match format {
            Format::Json => println!("{}", serde_json::to_string_pretty(&s)?),
            Format::Table => print_recording(&s),
        }
    }
    Ok(())
}

/// `rsu replay --verify`'s table.
fn print_verified(s: &intersection_manager::recorder::replay::VerifySummary) {
    println!(
        "verified: {} ticks ({} decisions) bit-identical in {} run(s), {} segment(s)",
        s.ticks_verified, s.decisions_verified, s.runs, s.segments
    );
    println!(
        "  of which {} had exhausted the wall-clock budget (replayed with the recorded \
         best responses and look-ahead cut), {} were refused snapshots",
        s.budget_exhausted_verified, s.refused_verified
    );
    if s.truncated_bytes > 0 {
        println!(
            "  a truncated last line ({} bytes) was ignored",
            s.truncated_bytes
        );
    }
}

/// `rsu replay`'s table of what a recording holds.
fn print_recording(s: &intersection_manager::recorder::replay::RecordingSummary) {
    let truncated = if s.truncated_bytes > 0 {
        format!(
            ", truncated last line of {} bytes ignored",
            s.truncated_bytes
        )
    } else {
        String::new()
    };
    println!(
        "{} run(s), {} segment(s), {} ticks ({:?}..{:?}), {} vehicle-ticks, {} refused, \
         {} mode requests, {} events{truncated}",
        s.runs,
        s.segments,
        s.ticks,
        s.first_tick,
        s.last_tick,
        s.vehicle_ticks,
        s.refused_ticks,
        s.mode_changes,
        s.events,
    );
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
        "{:>10} {:>8} {:>5} {:>6} {:>8} {:>8} {:>8} {:>8} {:>7} {:>8} {:>8} {:>9} {:>17}",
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
        "fallbacks",
        "p_zero/nc/safe"
    );
    for r in results {
        println!(
            "{:>10} {:>8} {:>5} {:>6} {:>8.3} {:>8.3} {:>8.3} {:>8.3} {:>7.2} {:>8.1} {:>8.1} {:>9} {:>17}",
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
            r.fallbacks,
            format!(
                "{}/{}/{}",
                r.fallbacks_by_kind.p_zero,
                r.fallbacks_by_kind.noncooperative,
                r.fallbacks_by_kind.safe_stop
            )
        );
    }
    Ok(())
}

fn check_config(file: &std::path::Path, format: Format) -> Result<()> {
    let config = load_config(&Some(file.to_path_buf()))?;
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
