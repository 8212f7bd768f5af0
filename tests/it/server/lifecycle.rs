//! Lifecycle: stale vehicles are held and then expire, implausible jumps are flagged, the mode
//! changes from the next tick, metrics carry no vehicle ids, non-loopback addresses need
//! tokens, and SIGTERM closes sockets with 1001 and exits 0.

use super::{now_ms, Driver, TestServer, Ws};
use serde_json::json;
use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_silent_vehicle_is_held_then_expires() {
    let s = TestServer::start(
        "[tick]\nstale_after_ms = 100\ndrop_after_ms = 400\nghost_keep_ms = 0\n[server]\nmax_report_age_ms = 300\n",
    )
    .await;
    let mut ws = Ws::connect(&s, "/v1/ws", None).await.unwrap();
    ws.recv().await;
    let mut d = Driver::new(&s, "S1", "M2-inside-left", 20.0, 4.0);
    ws.send(&d.state()).await;
    let first = ws.recv_type("decision").await;
    assert_eq!(first["stale"], false);
    assert_eq!(first["fallback"], "none");
    // No more reports: within the stale time the decisions turn to the held safe command.
    let start = Instant::now();
    let stale = loop {
        let m = ws.recv_type("decision").await;
        if m["stale"] == true {
            break m;
        }
        assert!(start.elapsed() < Duration::from_secs(2), "never stale");
    };
    assert_eq!(stale["fallback"], "safe_stop", "{stale}");
    assert_eq!(stale["player"], false);
    assert!(stale["report_seq"] == 1);
    // After drop_after_ms the vehicle is removed and its socket closed with 4000.
    assert_eq!(ws.closed().await, Some(4000));
    assert!(start.elapsed() >= Duration::from_millis(200));
    let r = s.get("/v1/vehicles/{id}", "/v1/vehicles/S1").await;
    assert_eq!(r.status, 404);
    assert!(s
        .metrics()
        .await
        .contains("rsu_vehicles_removed_total{reason=\"expired\"} 1"));
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_silent_vehicle_that_can_stop_is_kept_as_a_ghost_then_expires() {
    let s = TestServer::start(
        "[tick]\nstale_after_ms = 100\ndrop_after_ms = 300\nghost_keep_ms = 1500\n[server]\nmax_report_age_ms = 300\n",
    )
    .await;
    // 20 m along its route at 4 m/s: far enough from the conflict zone to stop before it.
    let mut d = Driver::new(&s, "G1", "M2-inside-left", 20.0, 4.0);
    let r = s.post_state("G1", &d.state(), true, None).await;
    assert_eq!(r.status, 200, "{}", r.body);
    let start = Instant::now();
    // Past drop_after_ms it is still known, as a ghost.
    tokio::time::sleep(Duration::from_millis(700)).await;
    let r = s.get("/v1/vehicles/{id}", "/v1/vehicles/G1").await;
    assert_eq!(r.status, 200, "a ghost is kept");
    assert_eq!(r.body["ghost"], true, "{}", r.body);
    assert_eq!(r.body["stale"], true);
    // After ghost_keep_ms since its report it is forgotten.
    loop {
        let r = s.get("/v1/vehicles/{id}", "/v1/vehicles/G1").await;
        if r.status == 404 {
            break;
        }
        assert!(
            start.elapsed() < Duration::from_secs(5),
            "the ghost never expires"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    assert!(start.elapsed() >= Duration::from_millis(1400));
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_implausible_jump_flags_the_vehicle_and_holds_it() {
    let s = TestServer::start("[server]\nimplausible_hold_ms = 300\n").await;
    let mut d = Driver::new(&s, "J1", "M1-inside-left", 30.0, 4.0);
    let r = s.post_state("J1", &d.state(), true, None).await;
    assert_eq!(r.body["implausible"], false);
    assert_eq!(r.body["decision"]["implausible"], false);
    let mut jump = d.state();
    jump["x_m"] = json!(jump["x_m"].as_f64().unwrap() + 20.0);
    let r = s.post_state("J1", &jump, true, None).await;
    assert_eq!(
        r.status, 200,
        "an implausible report is accepted, and flagged"
    );
    assert_eq!(r.body["implausible"], true);
    let m = &r.body["decision"];
    assert_eq!(m["implausible"], true, "{m}");
    assert_eq!(m["player"], false);
    assert_eq!(m["fallback"], "safe_stop");
    assert!(m["reasons"]
        .as_array()
        .unwrap()
        .iter()
        .any(|r| r.as_str().unwrap().contains("implausible")));
    // The flag clears after implausible_hold_ms of consistent reports.
    tokio::time::sleep(Duration::from_millis(350)).await;
    let mut next = d.state();
    next["x_m"] = json!(jump["x_m"].as_f64().unwrap() + 4.0 * 0.4);
    let r = s.post_state("J1", &next, true, None).await;
    assert_eq!(r.body["implausible"], false, "{}", r.body);
    assert_eq!(r.body["decision"]["implausible"], false);
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn mode_change_applies_from_the_next_tick_and_status_reports_it() {
    let s = TestServer::start("").await;
    let mut d = Driver::new(&s, "M1", "M1-inside-left", 20.0, 4.0);
    let r = s.post_state("M1", &d.state(), true, None).await;
    assert_eq!(r.body["decision"]["mode"], "fuzzy");
    let r = s
        .call(
            "PUT",
            "/v1/mode",
            "/v1/mode",
            None,
            Some(&json!({"mode": "noncooperative"})),
        )
        .await;
    assert_eq!(r.status, 200);
    assert_eq!(r.body["previous"], "fuzzy");
    let r = s
        .call(
            "PUT",
            "/v1/mode",
            "/v1/mode",
            None,
            Some(&json!({"mode": "chaos"})),
        )
        .await;
    assert_eq!((r.status, r.body["field"].as_str()), (400, Some("mode")));
    let mut seen = false;
    for _ in 0..20 {
        let r = s.post_state("M1", &d.state(), true, None).await;
        if r.body["decision"]["mode"] == "noncooperative" {
            assert_eq!(r.body["decision"]["participation"], 0.0);
            seen = true;
            break;
        }
    }
    assert!(seen, "mode change not applied");
    let st = s.get("/v1/status", "/v1/status").await;
    assert_eq!(st.body["mode"], "noncooperative");
    assert!(st.body["ticks_run"].as_u64().unwrap() > 0);
    assert_eq!(st.body["vehicles"], 1);
    let metrics = s.metrics().await;
    for name in [
        "rsu_tick_duration_seconds_bucket",
        "rsu_ticks_total",
        "rsu_reports_accepted_total",
        "rsu_decisions_sent_total{transport=\"http\"}",
        "rsu_solver_sweeps_total",
        "rsu_solver_qp_iterations_total",
        "rsu_solver_qp_reference_solves_total",
        "rsu_fallbacks_total",
        "rsu_vehicles{class=\"RV\"}",
    ] {
        assert!(metrics.contains(name), "{name} missing:\n{metrics}");
    }
    assert!(!metrics.contains("\"M1\""));
    s.stop().await;
}

fn rsu() -> Command {
    Command::new(env!("CARGO_BIN_EXE_rsu"))
}

#[test]
fn non_loopback_listen_needs_tokens_or_insecure() {
    let out = rsu()
        .args(["serve", "--listen", "0.0.0.0:0"])
        .env("RSU_LOG", "error")
        .output()
        .unwrap();
    assert_ne!(out.status.code(), Some(0));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("non-loopback") && err.contains("--insecure"),
        "{err}"
    );
    let out = rsu()
        .args(["serve", "--listen", "127.0.0.1:0"])
        .env("RSU_TICK_PERIOD", "20")
        .output()
        .unwrap();
    assert_ne!(out.status.code(), Some(0));
    assert!(String::from_utf8_lossy(&out.stderr).contains("RSU_TICK_PERIOD"));
}

/// The binary: starts on port 0 with env overrides, reports healthy, then on SIGTERM closes its
/// vehicle socket with 1001 and exits 0.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sigterm_closes_sockets_with_1001_and_exits_cleanly() {
    let mut child = rsu()
        .args(["serve", "--listen", "127.0.0.1:0"])
        .env("RSU_TICK_PERIOD_MS", "20")
        .env("RSU_LOG", "info")
        .stderr(Stdio::piped())
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    let stderr = child.stderr.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel::<String>();
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            let _ = tx.send(line);
        }
    });
    let mut log = Vec::new();
    let addr = loop {
        let line = rx
            .recv_timeout(Duration::from_secs(10))
            .expect("a listening line");
        log.push(line.clone());
        if let Some(rest) = line.split("addr=").nth(1) {
            break rest.split_whitespace().next().unwrap().to_string();
        }
    };
    let hc = rsu()
        .args(["healthcheck", "--addr", &addr])
        .status()
        .unwrap();
    assert!(hc.success());
    let url = format!("ws://{addr}/v1/ws");
    let (mut ws, _) = tokio_tungstenite::connect_async(url).await.unwrap();
    use futures_util::{SinkExt, StreamExt};
    let _welcome = ws.next().await.unwrap().unwrap();
    let state = json!({
        "type": "state", "vehicle_id": "T1", "seq": 1, "sent_at_ms": now_ms(),
        "x_m": -30.0, "y_m": -2.0, "heading_rad": 0.0, "speed_mps": 5.0,
        "accel_mps2": 0.0, "steer_rad": 0.0, "route": "M1-inside-left"
    });
    ws.send(tokio_tungstenite::tungstenite::Message::Text(
        state.to_string().into(),
    ))
    .await
    .unwrap();
    let _decision = ws.next().await.unwrap().unwrap();
    let kill = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(kill.success());
    let mut close_code = None;
    let deadline = Instant::now() + Duration::from_secs(5);
    while Instant::now() < deadline {
        match tokio::time::timeout(Duration::from_secs(5), ws.next()).await {
            Ok(Some(Ok(tokio_tungstenite::tungstenite::Message::Close(f)))) => {
                close_code = f.map(|f| u16::from(f.code));
                break;
            }
            Ok(Some(Ok(_))) => continue,
            _ => break,
        }
    }
    assert_eq!(close_code, Some(1001));
    let start = Instant::now();
    let status = loop {
        if let Some(st) = child.try_wait().unwrap() {
            break st;
        }
        assert!(start.elapsed() < Duration::from_secs(10), "did not exit");
        std::thread::sleep(Duration::from_millis(20));
    };
    assert!(status.success(), "exit {status:?}");
    while let Ok(l) = rx.recv_timeout(Duration::from_millis(500)) {
        log.push(l);
    }
    let log = log.join("\n");
    assert!(log.contains("shut down"), "{log}");
    assert!(!log.contains("panicked"), "{log}");
}
