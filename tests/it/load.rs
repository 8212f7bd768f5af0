//! `rsu load` against a server in this process (127.0.0.1:0, 20 ms ticks): a short, bounded
//! run of tens of vehicle clients over WebSocket and over HTTP must see no errors, decisions
//! for every vehicle and no collisions; an unreachable server and out-of-bounds options are
//! refused before anything runs. No timing is asserted.

use crate::server::TestServer;
use intersection_manager::load::stats::Summary;
use intersection_manager::load::{self, LoadError, LoadOptions, Protocol};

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
    // Every client was a vehicle that reported and was answered.
    assert!(r.vehicles_served >= vehicles as u64, "{r:#?}");
    assert!(r.reports_sent >= vehicles as u64 * 10, "{r:#?}");
    assert!(r.decisions_received >= vehicles as u64 * 10, "{r:#?}");
    assert!(r.latency_samples > 0 && r.latency_ms.p50 > 0.0, "{r:#?}");
    assert!(r.latency_ms.p50 <= r.latency_ms.p99 && r.latency_ms.p99 <= r.latency_ms.max);
    // More clients than the entries can take at once: some queued, some entered.
    assert!(
        r.vehicles_entered > 0 && (r.vehicles_entered as usize) < vehicles,
        "{r:#?}"
    );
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
    let s = TestServer::start("").await;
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
