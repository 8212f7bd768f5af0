//! `rsu load` against a server in this process (127.0.0.1:0, 20 ms ticks unless said): a
//! short, bounded run of tens of vehicle clients over WebSocket and over HTTP must see no
//! errors, decisions for every vehicle and no collisions; an unreachable server and
//! out-of-bounds options are refused before anything runs. No timing is asserted.
//!
//! The load world's vehicles must do what they are told: a vehicle that reports while it does
//! something else is flagged non-compliant by the daemon, and everyone yields to it. That is how
//! the saturated soak's traffic stalled (docs/PERFORMANCE.md, "Soak"): the world held decided
//! vehicles in a queue outside the zone. One test drives the world alone against a scripted
//! daemon (exact, no sockets); one runs saturated traffic against the real daemon and watches
//! `/v1/vehicles` for the flag.

use crate::server::TestServer;
use intersection_manager::config::Config;
use intersection_manager::engine::Intersection;
use intersection_manager::load::fleet::Next;
use intersection_manager::load::stats::Summary;
use intersection_manager::load::{self, LoadError, LoadOptions, Protocol};
use intersection_manager::traffic::HeldDecision;
use std::collections::{BTreeMap, BTreeSet};

fn options(s: &TestServer, protocol: Protocol, vehicles: usize, duration_s: f64) -> LoadOptions {
    LoadOptions {
        url: format!("http://{}", s.addr),
        vehicles,
        duration_s,
        protocol,
        report_hz: 10.0,
        demand_vph: None,
        seed: 7,
        token: None,
    }
}

fn check_clean(r: &Summary, vehicles: usize) {
    assert_eq!(r.errors, 0, "{r:#?}");
    assert!(
        r.errors_by_kind.is_empty() && r.rejected.is_empty(),
        "{r:#?}"
    );
    assert_eq!(r.collisions, 0, "{r:#?}");
    assert_eq!(r.vehicles_without_decision, 0, "{r:#?}");
    // Every client was a vehicle that kept its report schedule: reporting, or waiting behind
    // its lane's front vehicle; at least each lane's front vehicle (8 lanes) reported and was
    // answered.
    assert!(r.vehicles_served >= vehicles as u64, "{r:#?}");
    assert!(
        r.reports_sent + r.reports_withheld >= vehicles as u64 * 10,
        "{r:#?}"
    );
    assert!(r.reports_sent >= 8 * 10, "{r:#?}");
    assert!(r.decisions_received >= 8 * 10, "{r:#?}");
    assert!(r.latency_samples > 0 && r.latency_ms.p50 > 0.0, "{r:#?}");
    assert!(r.latency_ms.p50 <= r.latency_ms.p99 && r.latency_ms.p99 <= r.latency_ms.max);
    // More clients than the entries can take at once: some waited, some entered.
    assert!(
        r.vehicles_entered > 0 && (r.vehicles_entered as usize) < vehicles,
        "{r:#?}"
    );
    assert!(r.reports_withheld > 0, "{r:#?}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ws_load_tens_of_vehicles_no_errors_no_collisions() {
    // Silent vehicles are kept for a minute, so only the byes can empty the server below.
    let s = TestServer::start("[tick]\ndrop_after_ms = 60000\n").await;
    let r = load::run(&s.config, &options(&s, Protocol::Ws, 40, 3.0), &|_| {})
        .await
        .expect("load runs");
    assert_eq!(r.protocol, "ws");
    check_clean(&r, 40);
    // Every client said bye: the server forgets them (the byes are asynchronous, so give a
    // loaded machine a few seconds, far short of the minute `tick.drop_after_ms` is set to).
    let mut left = None;
    for _ in 0..80 {
        let v = s.get("/v1/vehicles", "/v1/vehicles").await;
        left = v.body["vehicles"].as_array().map(Vec::len);
        if left == Some(0) {
            break;
        }
        tokio::time::sleep(std::time::Duration::from_millis(100)).await;
    }
    assert_eq!(
        left,
        Some(0),
        "vehicles still known to the server after bye"
    );
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn http_load_tens_of_vehicles_no_errors_no_collisions() {
    // One decision per long-poll every 100 ms: valid for 10 ticks of 20 ms it lasts until the
    // next (with the default 3 ticks it would lapse between reports, and a vehicle before the
    // zone whose decision has lapsed stays at the hold line).
    let s = TestServer::start("[tick]\ndecision_validity_ticks = 10\n").await;
    let r = load::run(&s.config, &options(&s, Protocol::Http, 30, 3.0), &|_| {})
        .await
        .expect("load runs");
    assert_eq!(r.protocol, "http");
    check_clean(&r, 30);
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn unreachable_server_and_bad_options_are_refused() {
    let s = TestServer::start("").await;
    // A port nothing listens on.
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let mut o = options(&s, Protocol::Ws, 5, 1.0);
    o.url = format!("http://127.0.0.1:{port}");
    let e = load::run(&s.config, &o, &|_| {}).await.unwrap_err();
    assert!(matches!(e, LoadError::Unreachable { .. }), "{e}");
    // The reason names the cause, not only "error sending request".
    assert!(e.to_string().to_lowercase().contains("refused"), "{e}");
    // A CA to trust for a plain URL is a mistake, not something to ignore.
    let security = load::Security {
        jwt_key: None,
        ca: Some("ca.pem".into()),
    };
    let e = load::run_secure(
        &s.config,
        &options(&s, Protocol::Ws, 5, 1.0),
        &security,
        &|_| {},
    )
    .await
    .unwrap_err();
    assert!(e.to_string().contains("--ca"), "{e}");
    for bad in [
        LoadOptions {
            vehicles: 0,
            ..options(&s, Protocol::Ws, 5, 1.0)
        },
        LoadOptions {
            vehicles: load::MAX_VEHICLES + 1,
            ..options(&s, Protocol::Ws, 5, 1.0)
        },
        LoadOptions {
            duration_s: 0.0,
            ..options(&s, Protocol::Ws, 5, 1.0)
        },
        LoadOptions {
            report_hz: 1000.0,
            ..options(&s, Protocol::Ws, 5, 1.0)
        },
        // Below 1 Hz a queue head would leave (after 2 s) before it had reported.
        LoadOptions {
            report_hz: 0.5,
            ..options(&s, Protocol::Ws, 5, 1.0)
        },
        LoadOptions {
            url: "ftp://127.0.0.1:1".into(),
            ..options(&s, Protocol::Ws, 5, 1.0)
        },
    ] {
        let e = load::run(&s.config, &bad, &|_| {}).await.unwrap_err();
        assert!(matches!(e, LoadError::Options(_)), "{e}");
    }
    // A server whose intersection differs from the clients' configuration.
    let mut other = s.config.clone();
    other.intersection.decision_zone_radius_m += 5.0;
    let e = load::run(&other, &options(&s, Protocol::Ws, 5, 1.0), &|_| {})
        .await
        .unwrap_err();
    assert!(matches!(e, LoadError::GeometryMismatch), "{e}");
    s.stop().await;
}

/// A daemon that stops in the middle of a run: every client gives up after its failed
/// sessions, and the run ends then (not at its duration) and says so.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_run_ends_when_every_client_has_given_up() {
    let mut checked = 0;
    for protocol in [Protocol::Ws, Protocol::Http] {
        let s = TestServer::start("").await;
        let opts = options(&s, protocol, 6, 40.0);
        let config = s.config.clone();
        let run = tokio::spawn(async move { load::run(&config, &opts, &|_| {}).await });
        tokio::time::sleep(std::time::Duration::from_millis(1500)).await;
        s.stop().await;
        let r = tokio::time::timeout(std::time::Duration::from_secs(20), run)
            .await
            .expect("the run ends well before its 40 s")
            .unwrap()
            .expect("a summary");
        assert_eq!(r.clients_gave_up, 6, "{protocol:?}: {r:#?}");
        assert!(r.duration_s < 20.0, "{protocol:?}: {}", r.duration_s);
        assert!(r.decisions_received > 0, "{protocol:?}: {r:#?}");
        // Connection attempts that failed are errors, not reports sent.
        assert!(
            r.errors_by_kind.get("connect").copied().unwrap_or(0) > 0,
            "{r:#?}"
        );
        checked += 1;
    }
    assert_eq!(checked, 2);
}

/// The world alone, saturated, 48 slots, for 30 simulated seconds against a scripted daemon that
/// answers every report at once with "accelerate at 1.5 m/s² up to 6 m/s, keep the lane",
/// valid 0.3 s, and refuses the vehicles whose arrival number ends in 3 or 7. Every report
/// after a valid decision must carry that decision's acceleration (the world used to report
/// its queued vehicles standing, 1.5 m/s² from their command, which the daemon flags
/// non-compliant); no refused vehicle may report from inside the decision zone; the refused
/// ones leave; the traffic moves. (The world that held decided vehicles in a queue failed at
/// 0.1 s: a queued vehicle reported 0 m/s² under a command of 1.5.)
#[test]
fn the_load_world_follows_its_decisions_and_keeps_refused_vehicles_out() {
    let config = Config::default();
    let x = Intersection::from_config(&config).unwrap();
    let radius_m = x.decision_zone_radius_m;
    let opts = LoadOptions {
        url: String::new(),
        vehicles: 48,
        duration_s: 30.0,
        protocol: Protocol::Ws,
        report_hz: 10.0,
        demand_vph: None,
        seed: 3,
        token: None,
    };
    let mut w = load::world(&config, x, &opts, "T-".into());
    let refused = |id: &str| id.ends_with('3') || id.ends_with('7');
    // The command each vehicle last received, and the vehicles ever decided for.
    let mut commanded: BTreeMap<String, HeldDecision> = BTreeMap::new();
    let (mut reports, mut checked, mut refused_reports) = (0u64, 0u64, 0u64);
    let step_s = 0.01;
    for k in 0..=3000u32 {
        let t_s = f64::from(k) * step_s;
        w.step(t_s, t_s);
        if k % 10 != 0 {
            continue;
        }
        for slot in 0..opts.vehicles {
            let Some(id) = w.vehicle_of(slot) else {
                continue;
            };
            let out = match w.report(slot, &id) {
                Next::Report(out) => out,
                Next::Wait => continue,
                Next::Done => {
                    w.release(slot, &id);
                    continue;
                }
            };
            reports += 1;
            let r = &out.report;
            if let Some(d) = commanded.get(&id).filter(|d| t_s <= d.valid_until_s) {
                assert!(
                    (r.accel_mps2 - d.accel_mps2).abs() < 1e-9,
                    "{id} at {t_s:.2} s reports {:.3} m/s² under a valid command of {:.3} \
                     (at {:.1}, {:.1}, {:.2} m/s)",
                    r.accel_mps2,
                    d.accel_mps2,
                    r.x_m,
                    r.y_m,
                    r.speed_mps
                );
                checked += 1;
            }
            if refused(&id) {
                refused_reports += 1;
                assert!(
                    r.x_m.hypot(r.y_m) > radius_m,
                    "{id}, refused, reports from inside the decision zone at {t_s:.2} s"
                );
                continue;
            }
            let car = w.car(slot).expect("it just reported");
            let d = HeldDecision {
                accel_mps2: if r.speed_mps < 6.0 { 1.5 } else { 0.0 },
                steer_rad: car.sim.lane_keeping_steer(w.intersection()),
                valid_until_s: t_s + 0.3,
            };
            commanded.insert(id.clone(), d);
            w.apply(slot, &id, d);
        }
    }
    let decided: BTreeSet<&String> = commanded.keys().collect();
    eprintln!(
        "{reports} reports, {checked} under a valid command, {refused_reports} from refused \
         vehicles; {} decided for, {} entered, {} completed, {} left unadmitted, {} waiting",
        decided.len(),
        w.entered,
        w.completed,
        w.left_unadmitted(),
        w.waiting()
    );
    assert!(
        checked > 1000,
        "too few reports under a command to say anything"
    );
    assert!(refused_reports > 0 && w.left_unadmitted() > 0);
    assert!(
        w.completed >= 20,
        "the traffic moves: {} completed",
        w.completed
    );
}

/// Saturated traffic against the real daemon at its production tick (100 ms; at the tests'
/// 20 ms the engine's own capacity is far lower, `rsu sim` shows the same): while the run goes
/// on, `/v1/vehicles` is read every 200 ms, and no vehicle may be flagged for not following
/// its decisions unless the load saw a decision expire (then the flag can be the daemon's
/// right answer to the expiry rule), and a quarter of the vehicles that entered must have
/// completed. The world that held decided vehicles in a queue failed both: 20 of the 24 first
/// vehicles flagged, 6 of 27 completed (this world: none flagged, 13 of 35).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn saturated_load_traffic_follows_its_decisions_and_flows() {
    let s = TestServer::start("[tick]\nperiod_ms = 100\n").await;
    let stop = tokio_util::sync::CancellationToken::new();
    let watch = {
        let (url, stop) = (s.url("/v1/vehicles"), stop.clone());
        tokio::spawn(async move {
            let http = reqwest::Client::new();
            let mut flagged: BTreeSet<String> = BTreeSet::new();
            let mut polls = 0u32;
            while !stop.is_cancelled() {
                tokio::time::sleep(std::time::Duration::from_millis(200)).await;
                let Ok(r) = http.get(&url).send().await else {
                    continue;
                };
                let Ok(v) = r.json::<serde_json::Value>().await else {
                    continue;
                };
                polls += 1;
                for veh in v["vehicles"].as_array().into_iter().flatten() {
                    let reasons = veh["decision"]["reasons"].as_array();
                    if reasons.into_iter().flatten().any(|r| {
                        r.as_str()
                            .is_some_and(|r| r.contains("does not follow its decisions"))
                    }) {
                        flagged.insert(veh["vehicle_id"].as_str().unwrap_or("?").to_string());
                    }
                }
            }
            (polls, flagged)
        })
    };
    let opts = LoadOptions {
        seed: 7,
        ..options(&s, Protocol::Ws, 24, 30.0)
    };
    let r = load::run(&s.config, &opts, &|_| {})
        .await
        .expect("load runs");
    stop.cancel();
    let (polls, flagged) = watch.await.unwrap();
    eprintln!(
        "{polls} polls; flagged non-compliant: {flagged:?}; entered {}, completed {}, expiry \
         rule applied {}, late decisions {}",
        r.vehicles_entered, r.completed, r.expiry_rule_applied, r.late_decisions
    );
    assert_eq!(r.errors, 0, "{r:#?}");
    assert_eq!(r.collisions, 0, "{r:#?}");
    assert!(polls > 50, "the daemon was read too rarely to say anything");
    if r.expiry_rule_applied == 0 {
        assert!(
            flagged.is_empty(),
            "vehicles flagged although every decision was valid: {flagged:?}"
        );
    }
    assert!(
        r.completed * 4 >= r.vehicles_entered && r.completed > 0,
        "entered {}, completed {}",
        r.vehicles_entered,
        r.completed
    );
    s.stop().await;
}
