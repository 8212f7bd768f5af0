//! Reports checked against their route and against physics at acceptance (map matching,
//! speed jumps, overlapping footprints, clocks going back), sessions that restart a vehicle's
//! sequence, the wire format's integer and duplicate-key rules, and silent vehicles that never
//! moved plausibly, which do not stay as long-lived ghosts.

use super::{now_ms, TestServer};
use serde_json::{json, Value};
use std::time::Duration;

fn report(seq: u64, x: f64, y: f64, heading: f64, speed: f64, route: &str) -> Value {
    json!({
        "seq": seq, "sent_at_ms": now_ms(), "x_m": x, "y_m": y, "heading_rad": heading,
        "speed_mps": speed, "accel_mps2": 0.0, "steer_rad": 0.0, "route": route,
    })
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn reports_must_match_their_route() {
    let s = TestServer::start("").await;
    let r1 = "M1-inside-left";
    let refused: Vec<(&str, Value, &str)> = vec![
        (
            "far away",
            report(1, 3000.0, 3000.0, 0.0, 5.0, r1),
            "off_route",
        ),
        (
            "beside the lane",
            report(1, -30.0, -32.0, 0.0, 5.0, r1),
            "off_route",
        ),
        (
            "opposite approach",
            report(1, 30.0, 2.0, std::f64::consts::PI, 5.0, r1),
            "off_route",
        ),
        (
            "heading 90° off",
            report(1, -30.0, -2.0, std::f64::consts::FRAC_PI_2, 5.0, r1),
            "wrong_heading",
        ),
    ];
    let mut checked = 0;
    for (what, body, code) in &refused {
        let r = s.post_state("P1", body, false, None).await;
        assert_eq!(r.status, 422, "{what}: {}", r.body);
        assert_eq!(r.body["code"], *code, "{what}: {}", r.body);
        checked += 1;
    }
    // On its lane: accepted. Then a route from another approach while still before the zone.
    let r = s
        .post_state("P1", &report(1, -30.0, -2.0, 0.0, 5.0, r1), false, None)
        .await;
    assert_eq!(r.status, 200, "{}", r.body);
    let arm = |id: &str| {
        s.intersection
            .routes
            .iter()
            .find(|r| r.id == id)
            .unwrap()
            .entry_arm
    };
    let other = s
        .intersection
        .routes
        .iter()
        .find(|r| r.entry_arm != arm(r1))
        .unwrap();
    let p = other.path.point_at(20.0);
    let h = other.path.heading_at(20.0);
    let body = report(2, p.x, p.y, h, 5.0, &other.id);
    let r = s.post_state("P1", &body, false, None).await;
    assert_eq!(r.status, 422, "{}", r.body);
    assert_eq!(r.body["code"], "route_changed", "{}", r.body);
    checked += 1;
    // A clock that goes back while seq rises.
    let mut body = report(3, -29.5, -2.0, 0.0, 5.0, r1);
    body["sent_at_ms"] = json!(now_ms() - 500);
    let r = s.post_state("P1", &body, false, None).await;
    assert_eq!(r.status, 422, "{}", r.body);
    assert_eq!(r.body["code"], "time_went_back", "{}", r.body);
    checked += 1;
    assert_eq!(checked, 6);
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn impossible_motion_and_overlaps_are_flagged_implausible() {
    let s = TestServer::start("").await;
    let r1 = "M1-inside-left";
    let ok = s
        .post_state("J1", &report(1, -40.0, -2.0, 0.0, 0.0, r1), false, None)
        .await;
    assert_eq!(ok.body["implausible"], false, "{}", ok.body);
    tokio::time::sleep(Duration::from_millis(100)).await;
    // 0 → 70 m/s in 0.1 s at the same place.
    let r = s
        .post_state("J1", &report(2, -40.0, -2.0, 0.0, 70.0, r1), false, None)
        .await;
    assert_eq!(r.status, 200, "{}", r.body);
    assert_eq!(r.body["implausible"], true, "speed jump: {}", r.body);
    // A second vehicle at the identical position of a third.
    let a = s
        .post_state(
            "K1",
            &report(1, -20.0, -6.0, 0.0, 3.0, "M1-outside-straight"),
            false,
            None,
        )
        .await;
    assert_eq!(a.body["implausible"], false, "{}", a.body);
    let b = s
        .post_state(
            "K2",
            &report(1, -20.0, -6.0, 0.0, 3.0, "M1-outside-straight"),
            false,
            None,
        )
        .await;
    assert_eq!(b.status, 200, "{}", b.body);
    assert_eq!(b.body["implausible"], true, "overlap: {}", b.body);
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_new_session_restarts_the_sequence_and_integers_may_be_written_as_floats() {
    let s = TestServer::start("").await;
    let r1 = "M1-inside-left";
    let mut body = report(u64::MAX, -40.0, -2.0, 0.0, 5.0, r1);
    body["session"] = json!(1);
    assert_eq!(s.post_state("S1", &body, false, None).await.status, 200);
    // Locked out within the session…
    let mut next = report(5, -39.5, -2.0, 0.0, 5.0, r1);
    next["session"] = json!(1);
    let r = s.post_state("S1", &next, false, None).await;
    assert_eq!(r.status, 409, "{}", r.body);
    // …until the vehicle starts a new one.
    next["session"] = json!(2);
    let r = s.post_state("S1", &next, false, None).await;
    assert_eq!(r.status, 200, "{}", r.body);
    // 6.0 is the integer 6 (JSON Schema counts it as one); 6.5 is not.
    let mut float_seq = report(6, -39.0, -2.0, 0.0, 5.0, r1);
    float_seq["session"] = json!(2);
    float_seq["seq"] = json!(6.0);
    let r = s.post_state("S1", &float_seq, false, None).await;
    assert_eq!(r.status, 200, "{}", r.body);
    float_seq["seq"] = json!(7.5);
    let r = s.post_state("S1", &float_seq, false, None).await;
    assert_eq!(r.status, 400, "{}", r.body);
    // A key written twice is refused, not read as whichever came last.
    let dup = format!(
        "{{\"seq\":8,\"seq\":9,\"sent_at_ms\":{},\"x_m\":-38,\"y_m\":-2,\"heading_rad\":0,\
         \"speed_mps\":5,\"accel_mps2\":0,\"steer_rad\":0,\"route\":\"{r1}\"}}",
        now_ms()
    );
    let r = s
        .call_raw(
            "POST",
            "/v1/vehicles/{id}/state",
            "/v1/vehicles/S1/state",
            None,
            Some(dup),
            "application/json",
        )
        .await;
    assert_eq!(r.status, 400, "{}", r.body);
    assert!(r.body["detail"].to_string().contains("twice"), "{}", r.body);
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn vehicles_that_never_moved_do_not_stay_as_ghosts() {
    let s = TestServer::start(
        "[tick]\nstale_after_ms = 100\ndrop_after_ms = 200\nghost_keep_ms = 60000\n\
         [server]\nunproven_ghost_keep_ms = 300\nmax_report_age_ms = 200\n",
    )
    .await;
    // 20 standing reports sent in bulk, each vehicle reporting once.
    for k in 0..20 {
        let y = -6.0;
        let body = report(
            1,
            -45.0 + 2.0 * f64::from(k),
            y,
            0.0,
            0.0,
            "M1-outside-straight",
        );
        let r = s.post_state(&format!("B{k}"), &body, false, None).await;
        assert_eq!(r.status, 200, "{}", r.body);
    }
    // One vehicle that drove 5 m on its lane, then stood and went silent.
    for k in 0..6u64 {
        let x = -30.0 + f64::from(k as u32);
        let v = if k == 5 { 0.0 } else { 1.0 };
        let r = s
            .post_state(
                "MOVED",
                &report(k + 1, x, -2.0, 0.0, v, "M1-inside-left"),
                false,
                None,
            )
            .await;
        assert_eq!(r.status, 200, "{}", r.body);
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    tokio::time::sleep(Duration::from_millis(1500)).await;
    let vs = s.get("/v1/vehicles", "/v1/vehicles").await.body;
    let ids: Vec<&str> = vs["vehicles"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v["vehicle_id"].as_str().unwrap())
        .collect();
    assert_eq!(
        ids,
        vec!["MOVED"],
        "only the vehicle that moved stays as a ghost: {vs}"
    );
    s.stop().await;
}
