//! Bad input, each refused with its status and reason (RFC 9457 over HTTP, `error` over WS),
//! while the server stays up and a well-behaved vehicle driving alongside is unaffected.

use super::{now_ms, Driver, Got, TestServer, Ws, ADMIN_TOKEN, VEHICLE_TOKEN};
use serde_json::{json, Value};
use std::time::Duration;

/// A valid report body for vehicle `id` with the given seq.
fn good(id: &str, seq: u64) -> Value {
    json!({
        "vehicle_id": id, "seq": seq, "sent_at_ms": now_ms(),
        "x_m": -30.0, "y_m": -2.0, "heading_rad": 0.0, "speed_mps": 5.0,
        "accel_mps2": 0.0, "steer_rad": 0.0, "route": "M1-inside-left",
    })
}

fn with(mut v: Value, k: &str, x: Value) -> Value {
    v[k] = x;
    v
}

fn without(mut v: Value, k: &str) -> Value {
    v.as_object_mut().unwrap().remove(k);
    v
}

struct Case {
    name: &'static str,
    id: String,
    body: String,
    content_type: &'static str,
    status: u16,
    code: &'static str,
    field: Option<&'static str>,
}

fn case(
    name: &'static str,
    body: Value,
    status: u16,
    code: &'static str,
    field: Option<&'static str>,
) -> Case {
    Case {
        name,
        id: "B1".into(),
        body: body.to_string(),
        content_type: "application/json",
        status,
        code,
        field,
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_reports_are_refused_and_other_vehicles_unaffected() {
    let s = TestServer::start("").await;
    let v_max = s.config.limits.speed_max_mps;
    // A well-behaved vehicle on its own socket, driving throughout.
    let mut ws = Ws::connect(&s, "/v1/ws", None).await.unwrap();
    ws.recv().await;
    let mut other = Driver::new(&s, "GOOD", "M3-outside-straight", 30.0, 4.0);
    ws.send(&other.state()).await;
    let first = ws.recv_type("decision").await;
    other.apply(&first, v_max);

    // B1 exists with seq 5, so replays can be tested.
    let r = s.post_state("B1", &good("B1", 5), false, None).await;
    assert_eq!(r.status, 200);

    let g = || good("B1", 100);
    let mut cases = vec![
        Case {
            body: "{\"seq\": 1,".into(),
            ..case("malformed JSON", Value::Null, 400, "malformed_json", None)
        },
        Case {
            body: "[1, 2]".into(),
            ..case("not an object", Value::Null, 400, "malformed_json", None)
        },
        case(
            "wrong type",
            with(g(), "speed_mps", json!("fast")),
            400,
            "invalid_field",
            Some("speed_mps"),
        ),
        case(
            "seq not an integer",
            with(g(), "seq", json!(1.5)),
            400,
            "invalid_field",
            Some("seq"),
        ),
        case(
            "missing field",
            without(g(), "x_m"),
            400,
            "invalid_field",
            Some("x_m"),
        ),
        case(
            "unknown field",
            with(g(), "speeed_mps", json!(1)),
            400,
            "invalid_field",
            Some("speeed_mps"),
        ),
        case(
            "unknown route",
            with(g(), "route", json!("M9-inside-up")),
            422,
            "unknown_route",
            Some("route"),
        ),
        case(
            "route parts unknown",
            with(
                g(),
                "route",
                json!({"entry": "M1", "lane": "middle", "movement": "left"}),
            ),
            422,
            "unknown_route",
            Some("route"),
        ),
        case(
            "kappa out of range",
            with(g(), "kappa", json!(1.5)),
            422,
            "out_of_range",
            Some("kappa"),
        ),
        case(
            "speed out of range",
            with(g(), "speed_mps", json!(-1.0)),
            422,
            "out_of_range",
            Some("speed_mps"),
        ),
        case(
            "NaN as a string",
            with(g(), "x_m", json!("NaN")),
            400,
            "invalid_field",
            Some("x_m"),
        ),
        Case {
            body: g().to_string().replace("\"x_m\":-30.0", "\"x_m\":NaN"),
            ..case("NaN literal", Value::Null, 400, "malformed_json", None)
        },
        Case {
            body: g().to_string().replace("\"x_m\":-30.0", "\"x_m\":1e999"),
            ..case(
                "overflowing number",
                Value::Null,
                400,
                "malformed_json",
                None,
            )
        },
        case(
            "from the future",
            with(g(), "sent_at_ms", json!(now_ms() + 60_000)),
            422,
            "from_future",
            Some("sent_at_ms"),
        ),
        case(
            "too old",
            with(g(), "sent_at_ms", json!(now_ms() - 60_000)),
            422,
            "too_old",
            Some("sent_at_ms"),
        ),
        case("replayed seq", good("B1", 5), 409, "stale_seq", Some("seq")),
        case("older seq", good("B1", 4), 409, "stale_seq", Some("seq")),
        case(
            "body for another vehicle",
            good("GOOD", 100),
            400,
            "vehicle_mismatch",
            Some("vehicle_id"),
        ),
        case(
            "vehicle on another socket",
            good("GOOD", 100),
            409,
            "vehicle_taken",
            Some("vehicle_id"),
        ),
        Case {
            body: format!("{{\"pad\": \"{}\"}}", "x".repeat(64 * 1024)),
            ..case("64 KiB body", Value::Null, 413, "body_too_large", None)
        },
        Case {
            id: "x".repeat(10_000),
            ..case(
                "10,000-character id",
                g(),
                400,
                "invalid_vehicle_id",
                Some("vehicle_id"),
            )
        },
        Case {
            id: "bad id!".into(),
            ..case(
                "id with bad characters",
                g(),
                400,
                "invalid_vehicle_id",
                Some("vehicle_id"),
            )
        },
        Case {
            id: "%FF".into(),
            ..case(
                "id that is not UTF-8",
                g(),
                400,
                "invalid_vehicle_id",
                Some("vehicle_id"),
            )
        },
        Case {
            content_type: "text/plain",
            ..case(
                "not JSON content type",
                g(),
                415,
                "unsupported_media_type",
                None,
            )
        },
    ];
    // The socket-bound vehicle case posts to GOOD's own URL.
    cases[18].id = "GOOD".into();
    cases[18].body = without(good("GOOD", 100), "vehicle_id").to_string();
    for c in &cases {
        let path = format!("/v1/vehicles/{}/state", c.id);
        let r = s
            .call_raw(
                "POST",
                "/v1/vehicles/{id}/state",
                &path,
                None,
                Some(c.body.clone()),
                c.content_type,
            )
            .await;
        assert_eq!(r.status, c.status, "{}: {}", c.name, r.body);
        assert_eq!(r.body["code"], c.code, "{}: {}", c.name, r.body);
        assert_eq!(
            r.body["type"],
            format!("urn:intersection-manager:problem:{}", c.code),
            "{}",
            c.name
        );
        assert_eq!(r.body["field"].as_str(), c.field, "{}: {}", c.name, r.body);
        assert!(!r.body["detail"].as_str().unwrap().is_empty());
        // Between bad inputs the good vehicle keeps getting decisions from its own reports.
        let m = ws.recv_type("decision").await;
        assert_eq!(m["vehicle_id"], "GOOD");
        other.apply(&m, v_max);
        ws.send(&other.state()).await;
    }
    // An id that is not UTF-8 on the other vehicle routes: problem JSON as well.
    for method in ["GET", "DELETE"] {
        let r = s
            .call(method, "/v1/vehicles/{id}", "/v1/vehicles/%FF", None, None)
            .await;
        assert_eq!(
            (r.status, r.body["code"].as_str()),
            (400, Some("invalid_vehicle_id")),
            "{method}: {}",
            r.body
        );
    }
    // B1 still has its last good report, nothing from the refused ones.
    let b1 = s.get("/v1/vehicles/{id}", "/v1/vehicles/B1").await;
    assert_eq!(b1.status, 200);
    assert_eq!(b1.body["report_seq"], 5);
    assert_eq!(b1.body["state"]["x_m"], -30.0);
    // GOOD is on its own reports and seq.
    wait_report_seq(&mut ws, other.seq).await;
    let g = s.get("/v1/vehicles/{id}", "/v1/vehicles/GOOD").await;
    assert_eq!(g.body["report_seq"].as_u64().unwrap(), other.seq);
    assert_eq!(g.body["connected"], true);
    // The refusals were counted by reason, with no vehicle id in any label.
    let metrics = s.metrics().await;
    for code in [
        "malformed_json",
        "stale_seq",
        "from_future",
        "too_old",
        "unknown_route",
    ] {
        assert!(
            metrics.contains(&format!("rsu_reports_rejected_total{{reason=\"{code}\"}}")),
            "{code} not counted:\n{metrics}"
        );
    }
    assert!(
        !metrics.contains("GOOD") && !metrics.contains("B1"),
        "vehicle id in metrics"
    );
    s.stop().await;
}

/// Waits until a decision computed from report `seq` arrives (so the report has been taken).
async fn wait_report_seq(ws: &mut Ws, seq: u64) {
    for _ in 0..100 {
        let m = ws.recv_type("decision").await;
        if m["report_seq"].as_u64() == Some(seq) {
            return;
        }
    }
    panic!("no decision from report {seq}");
}

/// The per-vehicle report rate limit.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn report_flood_is_rate_limited() {
    let s = TestServer::start("[server]\nmax_reports_per_s = 5.0\nreport_burst = 3\n").await;
    let mut limited = 0;
    for seq in 1..=10 {
        let r = s.post_state("F1", &good("F1", seq), false, None).await;
        if r.status == 429 {
            assert_eq!(r.body["code"], "rate_limited");
            limited += 1;
        }
    }
    assert!(limited >= 5, "{limited} of 10 refused");
    s.stop().await;
}

/// Over WebSocket, with tokens: bad messages get `error` and change nothing; a `state` for
/// another vehicle's id on an authenticated, bound socket is refused; the other vehicle's own
/// socket carries on.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ws_bad_messages_get_errors_and_another_ids_report_is_refused() {
    let tokens = format!(
        "[server]\nvehicle_tokens = [\"{VEHICLE_TOKEN}\"]\nadmin_token = \"{ADMIN_TOKEN}\"\nmax_consecutive_errors = 50\n"
    );
    let s = TestServer::start(&tokens).await;
    let v_max = s.config.limits.speed_max_mps;
    // Without a token, no socket.
    let e = Ws::connect(&s, "/v1/ws", None)
        .await
        .err()
        .expect("refused");
    assert!(e.contains("401"), "{e}");
    let e = Ws::connect(&s, "/v1/ws", Some("wrong-token-0123456789"))
        .await
        .err()
        .expect("refused");
    assert!(e.contains("401"), "{e}");

    let mut a = Ws::connect(&s, "/v1/ws", Some(VEHICLE_TOKEN))
        .await
        .unwrap();
    let mut b = Ws::connect(&s, "/v1/ws", Some(VEHICLE_TOKEN))
        .await
        .unwrap();
    a.recv().await;
    b.recv().await;
    let mut va = Driver::new(&s, "A1", "M1-inside-left", 30.0, 4.0);
    let mut vb = Driver::new(&s, "B2", "M2-inside-left", 30.0, 4.0);
    a.send(&va.state()).await;
    b.send(&vb.state()).await;
    va.apply(&a.recv_type("decision").await, v_max);
    vb.apply(&b.recv_type("decision").await, v_max);

    let mut forged = vb.state();
    forged["x_m"] = json!(0.0);
    forged["y_m"] = json!(0.0);
    forged["seq"] = json!(10_000);
    let cases: Vec<(&str, String, &str, Option<&str>)> = vec![
        ("malformed", "{\"type\": ".into(), "malformed_json", None),
        (
            "no type",
            json!({"seq": 1}).to_string(),
            "invalid_field",
            Some("type"),
        ),
        (
            "unknown type",
            json!({"type": "hello"}).to_string(),
            "invalid_field",
            Some("type"),
        ),
        (
            "kappa out of range",
            {
                let mut m = va.state();
                m["kappa"] = json!(-3);
                m.to_string()
            },
            "out_of_range",
            Some("kappa"),
        ),
        (
            "replayed seq",
            {
                let mut m = va.state();
                m["seq"] = json!(1);
                m.to_string()
            },
            "stale_seq",
            Some("seq"),
        ),
        (
            "another vehicle's id",
            forged.to_string(),
            "vehicle_mismatch",
            Some("vehicle_id"),
        ),
        (
            "a bye with another field",
            json!({"type": "bye", "extra": 1}).to_string(),
            "invalid_field",
            Some("extra"),
        ),
    ];
    for (name, text, code, field) in cases {
        a.send_text(text).await;
        let e = a.recv_type("error").await;
        assert_eq!(e["code"], code, "{name}: {e}");
        assert_eq!(e["field"].as_str(), field, "{name}: {e}");
        // The status is the one the same refusal has over REST.
        if code == "vehicle_mismatch" {
            assert_eq!(e["status"], 400, "{name}: {e}");
        }
        // B2 is untouched: still its own position and seq.
        let m = b.recv_type("decision").await;
        vb.apply(&m, v_max);
        b.send(&vb.state()).await;
    }
    wait_report_seq(&mut b, vb.seq).await;
    let r = s
        .call(
            "GET",
            "/v1/vehicles/{id}",
            "/v1/vehicles/B2",
            Some(VEHICLE_TOKEN),
            None,
        )
        .await;
    assert_eq!(r.body["report_seq"].as_u64().unwrap(), vb.seq);
    assert!(r.body["state"]["x_m"].as_f64().unwrap() != 0.0);
    // A still works after its errors.
    a.send(&va.state()).await;
    let m = a.recv_type("decision").await;
    assert_eq!(m["vehicle_id"], "A1");

    // Operator actions need the admin token, not a vehicle token.
    let r = s
        .call(
            "PUT",
            "/v1/mode",
            "/v1/mode",
            Some(VEHICLE_TOKEN),
            Some(&json!({"mode": "grand"})),
        )
        .await;
    assert_eq!(
        (r.status, r.body["code"].as_str()),
        (403, Some("forbidden"))
    );
    let r = s
        .call("GET", "/v1/vehicles", "/v1/vehicles", None, None)
        .await;
    assert_eq!(r.status, 401);
    let r = s
        .call(
            "DELETE",
            "/v1/vehicles/{id}",
            "/v1/vehicles/B2",
            Some(VEHICLE_TOKEN),
            None,
        )
        .await;
    assert_eq!(
        r.status, 403,
        "a vehicle on a socket cannot be removed with a vehicle token"
    );
    let r = s
        .call(
            "DELETE",
            "/v1/vehicles/{id}",
            "/v1/vehicles/B2",
            Some(ADMIN_TOKEN),
            None,
        )
        .await;
    assert_eq!(r.status, 204);
    assert_eq!(
        b.closed().await,
        Some(4000),
        "a removed vehicle's socket is closed"
    );
    s.stop().await;
}

/// A WebSocket message over max_frame_bytes closes the socket with 1009; the server carries on.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn oversized_ws_message_closes_with_1009() {
    let s = TestServer::start("").await;
    let mut ws = Ws::connect(&s, "/v1/ws", None).await.unwrap();
    ws.recv().await;
    ws.send_text(format!(
        "{{\"type\":\"state\",\"pad\":\"{}\"}}",
        "x".repeat(64 * 1024)
    ))
    .await;
    match ws.next(Duration::from_secs(3)).await {
        Got::Closed(code) => assert_eq!(code, Some(1009)),
        other => panic!("expected a close, got {other:?}"),
    }
    let r = s.get("/healthz", "/healthz").await;
    assert_eq!(r.status, 200);
    s.stop().await;
}

/// A binary frame gets an `unsupported_frame` error; a valid message resets the count of
/// invalid ones; the `server.max_consecutive_errors`-th invalid message in a row gets its
/// error and then closes the socket with 1008. Another vehicle's socket stays open.
/// A socket that sends faster than `ws_max_messages_per_s` allows (beyond its burst) is closed
/// with 1008 and counted, even when valid reports keep its errors from adding up; another
/// socket, on the same rate, is served throughout. The monitor channel has the same bound.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_socket_over_its_message_rate_is_closed_with_1008() {
    let s = TestServer::start(
        "[server]\nws_max_messages_per_s = 5.0\nws_message_burst = 8\nmax_consecutive_errors = 1000\n",
    )
    .await;
    let mut ws = Ws::connect(&s, "/v1/ws", None).await.unwrap();
    let mut other = Ws::connect(&s, "/v1/ws", None).await.unwrap();
    let mut monitor = Ws::connect(&s, "/v1/ws/monitor", None).await.unwrap();
    ws.recv().await;
    other.recv().await;
    monitor.recv().await;
    // Eight within the burst, a valid report among them; then one too many.
    for k in 0..9 {
        if k == 4 {
            ws.send(&with(good("R9", 1), "type", json!("state"))).await;
        } else {
            ws.send_text("{\"type\":".into()).await;
        }
    }
    assert_eq!(ws.closed().await, Some(1008));
    for _ in 0..9 {
        monitor.send_text("{}".into()).await;
    }
    assert_eq!(monitor.closed().await, Some(1008));
    other
        .send(&with(good("D5", 1), "type", json!("state")))
        .await;
    wait_report_seq(&mut other, 1).await;
    let m = s.metrics().await;
    assert!(
        m.contains("rsu_ws_closed_total{reason=\"message_rate\"} 2"),
        "{m}"
    );
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn consecutive_invalid_ws_messages_close_the_socket_with_1008() {
    let s = TestServer::start("[server]\nmax_consecutive_errors = 3\n").await;
    let mut ws = Ws::connect(&s, "/v1/ws", None).await.unwrap();
    let mut other = Ws::connect(&s, "/v1/ws", None).await.unwrap();
    ws.recv().await;
    other.recv().await;
    let mut errors = Vec::new();
    ws.send_binary(b"{\"type\":\"state\"}".to_vec()).await;
    errors.push(ws.recv_type("error").await);
    ws.send_text("not json".into()).await;
    errors.push(ws.recv_type("error").await);
    // A valid report: the count starts again.
    ws.send(&with(good("C3", 1), "type", json!("state"))).await;
    wait_report_seq(&mut ws, 1).await;
    for _ in 0..3 {
        ws.send_text("{\"type\":".into()).await;
        errors.push(ws.recv_type("error").await);
    }
    assert_eq!(errors[0]["code"], "unsupported_frame", "{}", errors[0]);
    assert!(
        errors[1..].iter().all(|e| e["code"] == "malformed_json"),
        "{errors:?}"
    );
    assert_eq!(errors.len(), 5);
    assert_eq!(ws.closed().await, Some(1008));
    // The other vehicle's socket is still served.
    other
        .send(&with(good("D4", 1), "type", json!("state")))
        .await;
    wait_report_seq(&mut other, 1).await;
    s.stop().await;
}
