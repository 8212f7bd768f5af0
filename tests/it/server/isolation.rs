//! One vehicle's data can never stop the decisions of the others: reports that acceptance lets
//! through but that dead reckoning carries past the engine's bounds are isolated (told to brake,
//! flagged, counted) while every other vehicle is decided as usual.

use super::{now_ms, Driver, TestServer, Ws};
use serde_json::json;
use std::time::{Duration, Instant};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_out_of_bounds_vehicle_is_isolated_and_the_others_are_decided() {
    let s = TestServer::start("").await;
    let v_max = s.config.limits.speed_max_mps;
    let mut ws = Ws::connect(&s, "/v1/ws", None).await.unwrap();
    ws.recv().await;
    let mut good = Driver::new(&s, "GOOD", "M3-outside-straight", 40.0, 4.0);

    // Two reports with every field in the published range that dead-reckon out of the
    // engine's ±10 km / ±100 rad bounds (the findings of the hardening issue).
    let bad = |id: &str, seq: u64| {
        let (x, heading, steer, speed) = if id == "FAR" {
            (-9999.9, std::f64::consts::PI, 0.0, 20.0)
        } else {
            (-30.0, 99.99, 1.2, 10.0)
        };
        // Sent 50 ms ago: a report sent in the tick's own millisecond is not moved by dead
        // reckoning at all, and 99.99 rad is in bounds; 50 ms of it turns the spinning one
        // past ±100 rad whenever the tick comes.
        json!({
            "seq": seq, "sent_at_ms": now_ms() - 50, "x_m": x, "y_m": -2.0,
            "heading_rad": heading, "speed_mps": speed, "accel_mps2": 0.0,
            "steer_rad": steer, "route": "M1-inside-left",
        })
    };
    let mut decisions = 0u32;
    let mut bad_reports = 0u32;
    let started = Instant::now();
    let mut seq = 0;
    while started.elapsed() < Duration::from_millis(1500) {
        seq += 1;
        // 10 km out is refused by map matching (not on its route); the spinning one is on
        // its route, with a heading that wraps to within the limit, and is accepted.
        let r = s.post_state("FAR", &bad("FAR", seq), false, None).await;
        assert_eq!(r.status, 422, "{}", r.body);
        assert_eq!(r.body["code"], "off_route", "{}", r.body);
        let r = s.post_state("SPIN", &bad("SPIN", seq), false, None).await;
        assert_eq!(r.status, 200, "acceptance lets it through: {}", r.body);
        bad_reports += 2;
        ws.send(&good.state()).await;
        let d = ws.recv_type("decision").await;
        good.apply(&d, v_max);
        decisions += 1;
    }
    // The good vehicle was decided every tick it asked (a refused tick would have held it up
    // for the WS timeout), and no tick failed.
    assert!(decisions >= 20, "{decisions} decisions in 1.5 s");
    let status = s.get("/v1/status", "/v1/status").await.body;
    assert_eq!(status["tick_errors"], 0, "{status}");
    assert!(
        status["isolated_vehicles"].as_u64().unwrap() > 0,
        "{status}"
    );
    let ready = s.get("/readyz", "/readyz").await;
    assert_eq!(ready.status, 200, "{}", ready.body);
    // The isolated vehicle hears why.
    seq += 1;
    let r = s.post_state("SPIN", &bad("SPIN", seq), true, None).await;
    assert_eq!(r.status, 200, "{}", r.body);
    let d = &r.body["decision"];
    assert_eq!(d["implausible"], true, "{d}");
    assert!(d["accel_mps2"].as_f64().unwrap() < 0.0, "{d}");
    let reasons = d["reasons"].to_string();
    assert!(reasons.contains("unusable state"), "{reasons}");
    assert!(s.metrics().await.contains("rsu_isolated_vehicles_total"));
    eprintln!("checked {decisions} decisions beside {bad_reports} bad reports");
    s.stop().await;
}
