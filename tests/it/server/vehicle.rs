//! One vehicle drives through the intersection as a real client, over WebSocket and over HTTP:
//! a welcome, then one decision per tick with increasing seq, computed from its reports, and
//! its class going RV → PV → OV.

use super::{class_sequence, Driver, TestServer, Ws};
use std::time::{Duration, Instant};

const ROUTE: &str = "M1-outside-straight";

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ws_vehicle_gets_a_decision_every_tick_through_rv_pv_ov() {
    let s = TestServer::start("").await;
    let v_max = s.config.limits.speed_max_mps;
    let mut ws = Ws::connect(&s, "/v1/ws", None).await.unwrap();
    let w = ws.recv().await;
    assert_eq!(w["type"], "welcome");
    assert_eq!(w["channel"], "vehicle");
    assert_eq!(w["tick_period_ms"], 20);
    let mut d = Driver::new(&s, "W1", ROUTE, 3.0, 6.0);
    ws.send(&d.state()).await;
    let mut decisions = Vec::new();
    let start = Instant::now();
    while start.elapsed() < Duration::from_secs(20) {
        let m = ws.recv().await;
        assert_eq!(m["type"], "decision", "{m}");
        assert_eq!(m["vehicle_id"], "W1");
        d.apply(&m, v_max);
        ws.send(&d.state()).await;
        decisions.push(m);
        if decisions.last().unwrap()["class"] == "OV" && decisions.len() > 10 {
            break;
        }
    }
    let classes: Vec<String> = decisions
        .iter()
        .map(|m| m["class"].as_str().unwrap().to_string())
        .collect();
    assert_eq!(class_sequence(&classes), ["RV", "PV", "OV"], "{classes:?}");
    check_ticks_and_seqs(&decisions, 20);
    // Each decision was computed from a report this client had sent by then.
    for m in &decisions {
        assert!(m["report_seq"].as_u64().unwrap() >= 1);
        let issued = m["issued_at_ms"].as_u64().unwrap();
        assert_eq!(m["valid_until_ms"].as_u64().unwrap(), issued + 3 * 20);
    }
    ws.send(&serde_json::json!({"type": "bye"})).await;
    assert_eq!(ws.closed().await, Some(1000));
    let r = s.get("/v1/vehicles/{id}", "/v1/vehicles/W1").await;
    assert_eq!(r.status, 404, "bye removes the vehicle");
    s.stop().await;
}

/// seq strictly increasing, one tick apart almost always (newest-wins may drop one under load,
/// never reorder), ticks strictly increasing.
fn check_ticks_and_seqs(decisions: &[serde_json::Value], period_ms: u64) {
    assert!(decisions.len() > 10);
    let seqs: Vec<u64> = decisions
        .iter()
        .map(|m| m["seq"].as_u64().unwrap())
        .collect();
    let ticks: Vec<u64> = decisions
        .iter()
        .map(|m| m["tick"].as_u64().unwrap())
        .collect();
    assert!(seqs.windows(2).all(|w| w[1] > w[0]), "{seqs:?}");
    assert!(ticks.windows(2).all(|w| w[1] > w[0]), "{ticks:?}");
    let consecutive = seqs.windows(2).filter(|w| w[1] == w[0] + 1).count();
    assert!(
        consecutive * 10 >= (seqs.len() - 1) * 9,
        "fewer than 90 % of decisions one tick apart: {seqs:?}"
    );
    let issued: Vec<u64> = decisions
        .iter()
        .map(|m| m["issued_at_ms"].as_u64().unwrap())
        .collect();
    let span = issued.last().unwrap() - issued[0];
    let ticks_span = ticks.last().unwrap() - ticks[0];
    // The schedule does not drift: ticks are period_ms apart on average (±50 %).
    let mean = span as f64 / ticks_span as f64;
    assert!(
        (mean - period_ms as f64).abs() < period_ms as f64 * 0.5,
        "mean tick spacing {mean} ms"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn http_vehicle_plain_and_wait_next_through_rv_pv_ov() {
    let s = TestServer::start("").await;
    let v_max = s.config.limits.speed_max_mps;
    let mut d = Driver::new(&s, "H1", ROUTE, 3.0, 6.0);
    // Plain: accepted, answered at once with the latest decision (none yet for a new vehicle).
    let r = s.post_state("H1", &d.state(), false, None).await;
    assert_eq!(r.status, 200);
    assert_eq!(r.body["report_seq"], 1);
    assert!(r.body["decision"].is_null(), "{}", r.body);
    let mut decisions = Vec::new();
    let start = Instant::now();
    let mut i = 0;
    while start.elapsed() < Duration::from_secs(20) {
        i += 1;
        let wait = i % 3 != 0;
        let st = d.state();
        let seq = st["seq"].as_u64().unwrap();
        let r = s.post_state("H1", &st, wait, None).await;
        assert_eq!(r.status, 200, "{}", r.body);
        let m = r.body["decision"].clone();
        if wait {
            // The long poll answers with the first decision computed from this report.
            assert_eq!(m["report_seq"].as_u64().unwrap(), seq, "{m}");
        } else {
            // A plain report is answered at once; pace them like a vehicle at the tick rate.
            tokio::time::sleep(Duration::from_millis(20)).await;
            if m.is_null() {
                continue;
            }
        }
        d.apply(&m, v_max);
        if decisions
            .last()
            .is_none_or(|l: &serde_json::Value| l["seq"] != m["seq"])
        {
            decisions.push(m.clone());
        }
        if m["class"] == "OV" && decisions.len() > 10 {
            break;
        }
    }
    let classes: Vec<String> = decisions
        .iter()
        .map(|m| m["class"].as_str().unwrap().to_string())
        .collect();
    assert_eq!(class_sequence(&classes), ["RV", "PV", "OV"], "{classes:?}");
    let seqs: Vec<u64> = decisions
        .iter()
        .map(|m| m["seq"].as_u64().unwrap())
        .collect();
    assert!(seqs.windows(2).all(|w| w[1] > w[0]), "{seqs:?}");
    let r = s.get("/v1/vehicles/{id}", "/v1/vehicles/H1").await;
    assert_eq!(r.status, 200);
    assert_eq!(r.body["connected"], false);
    assert_eq!(r.body["class"], "OV");
    let r = s
        .call("DELETE", "/v1/vehicles/{id}", "/v1/vehicles/H1", None, None)
        .await;
    assert_eq!(r.status, 204);
    s.stop().await;
}
