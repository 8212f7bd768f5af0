//! One bad client must not take the daemon down: connection limits and timeouts (idle and
//! slowloris sockets, header size, per-peer cap, the WebSocket reserve), slow or silent
//! WebSocket peers (send timeout, ping/pong), protocol errors closed with their code, and the
//! credentials: per-vehicle JWTs (EdDSA) and TLS. Keys and certificates are made inside each
//! test; every socket is on 127.0.0.x and every wait bounded.

use super::{now_ms, Driver, TestServer, Ws, ADMIN_TOKEN, VEHICLE_TOKEN};
use futures_util::{SinkExt, StreamExt};
use intersection_manager::config::Config;
use intersection_manager::load::{self, LoadOptions, Protocol, Security};
use intersection_manager::server::{self, ServerError};
use serde_json::{json, Value};
use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::{Duration, Instant};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;
use tokio_tungstenite::tungstenite::protocol::frame::coding::{Data, OpCode};
use tokio_tungstenite::tungstenite::protocol::frame::Frame;
use tokio_tungstenite::tungstenite::Message;
use tokio_util::sync::CancellationToken;

/// Reads until the peer closes (Ok(bytes read)) or `limit` passes (Err).
async fn read_until_closed(s: &mut TcpStream, limit: Duration) -> Result<Vec<u8>, ()> {
    let mut out = Vec::new();
    let mut buf = [0u8; 4096];
    let deadline = tokio::time::Instant::now() + limit;
    loop {
        match tokio::time::timeout_at(deadline, s.read(&mut buf)).await {
            Err(_) => return Err(()),
            Ok(Ok(0)) | Ok(Err(_)) => return Ok(out),
            Ok(Ok(n)) => out.extend_from_slice(&buf[..n]),
        }
    }
}

/// Sends one header byte every 50 ms, never finishing the header, for at most 3 s: whether the
/// server hung up, and after how long.
async fn drip_until_closed(c: &mut TcpStream) -> (bool, Duration) {
    let start = Instant::now();
    let mut b = [0u8; 64];
    for _ in 0..60 {
        if c.write_all(b"X").await.is_err() {
            return (true, start.elapsed());
        }
        if let Ok(Ok(0) | Err(_)) =
            tokio::time::timeout(Duration::from_millis(50), c.read(&mut b)).await
        {
            return (true, start.elapsed());
        }
    }
    (false, start.elapsed())
}

fn healthz_client(local: Option<&str>) -> reqwest::Client {
    let mut b = reqwest::Client::builder().timeout(Duration::from_secs(1));
    if let Some(ip) = local {
        b = b.local_address(ip.parse::<std::net::IpAddr>().unwrap());
    }
    b.build().unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn idle_sockets_beyond_the_cap_do_not_block_healthz() {
    let s = TestServer::start(
        "[server]\nmax_connections = 32\nmax_connections_per_peer = 32\nreserved_connections = 4\nmax_monitors = 4\n",
    )
    .await;
    // 40 connections that never send a byte: more than the whole cap.
    let mut idle = Vec::new();
    for _ in 0..40 {
        idle.push(TcpStream::connect(s.addr).await.unwrap());
    }
    let start = Instant::now();
    let r = healthz_client(None)
        .get(s.url("/healthz"))
        .send()
        .await
        .expect("/healthz answers while idle sockets fill the cap");
    assert_eq!(r.status(), 200);
    assert!(start.elapsed() < Duration::from_secs(1));
    let m = s.metrics().await;
    assert!(
        m.contains("rsu_connections_closed_total{reason=\"evicted\"}"),
        "{m}"
    );
    drop(idle);
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_slowloris_socket_is_closed_after_the_header_read_timeout() {
    let s = TestServer::start("[server]\nheader_read_timeout_ms = 300\n").await;
    let mut c = TcpStream::connect(s.addr).await.unwrap();
    c.write_all(b"GET /healthz HTTP/1.1\r\nHost: x\r\n")
        .await
        .unwrap();
    let (closed, t) = drip_until_closed(&mut c).await;
    assert!(closed, "slowloris socket still open after {t:?}");
    assert!(
        t >= Duration::from_millis(250) && t < Duration::from_millis(1500),
        "{t:?}"
    );
    let m = s.metrics().await;
    assert!(
        m.contains("rsu_connections_closed_total{reason=\"header_timeout\"} 1"),
        "{m}"
    );
    s.stop().await;
}

/// The header read time also holds for a later request on a keep-alive connection: from its
/// first byte, not from the end of the previous request (the idle time is much longer here).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_slow_second_request_is_closed_after_the_header_read_timeout() {
    let s = TestServer::start("[server]\nheader_read_timeout_ms = 300\nidle_timeout_ms = 20000\n")
        .await;
    let mut c = TcpStream::connect(s.addr).await.unwrap();
    c.write_all(b"GET /healthz HTTP/1.1\r\nHost: x\r\n\r\n")
        .await
        .unwrap();
    let mut b = [0u8; 1024];
    let n = tokio::time::timeout(Duration::from_secs(2), c.read(&mut b))
        .await
        .unwrap()
        .unwrap();
    assert!(String::from_utf8_lossy(&b[..n]).starts_with("HTTP/1.1 200"));
    // Idle for longer than the header time: still open.
    tokio::time::sleep(Duration::from_millis(600)).await;
    c.write_all(b"GET /healthz HTTP/1.1\r\n").await.unwrap();
    let (closed, t) = drip_until_closed(&mut c).await;
    assert!(closed, "slow second request still open after {t:?}");
    assert!(
        t >= Duration::from_millis(250) && t < Duration::from_millis(1500),
        "{t:?}"
    );
    s.stop().await;
}

/// A keep-alive connection waiting for its next request is closed at `idle_timeout_ms`, not at
/// the header read time, which starts only with the next request's first byte.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_idle_keep_alive_connection_lasts_the_idle_timeout() {
    let s =
        TestServer::start("[server]\nheader_read_timeout_ms = 300\nidle_timeout_ms = 1500\n").await;
    let mut c = TcpStream::connect(s.addr).await.unwrap();
    c.write_all(b"GET /healthz HTTP/1.1\r\nHost: x\r\n\r\n")
        .await
        .unwrap();
    let mut b = [0u8; 1024];
    let n = tokio::time::timeout(Duration::from_secs(2), c.read(&mut b))
        .await
        .unwrap()
        .unwrap();
    assert!(String::from_utf8_lossy(&b[..n]).starts_with("HTTP/1.1 200"));
    let start = Instant::now();
    // Still open well past the header read time...
    let early = tokio::time::timeout(Duration::from_millis(800), c.read(&mut b)).await;
    assert!(
        early.is_err(),
        "closed after {:?}: {early:?}",
        start.elapsed()
    );
    // ...and a second request on it is served.
    c.write_all(b"GET /healthz HTTP/1.1\r\nHost: x\r\n\r\n")
        .await
        .unwrap();
    let n = tokio::time::timeout(Duration::from_secs(2), c.read(&mut b))
        .await
        .unwrap()
        .unwrap();
    assert!(String::from_utf8_lossy(&b[..n]).starts_with("HTTP/1.1 200"));
    let start = Instant::now();
    let out = read_until_closed(&mut c, Duration::from_secs(4)).await;
    let t = start.elapsed();
    assert!(out.is_ok(), "still open after {t:?}");
    assert!(
        t >= Duration::from_millis(1300) && t < Duration::from_millis(3000),
        "{t:?}"
    );
    // Counted as idle (the test client's own keep-alive connection may be too), never as a
    // header timeout.
    let m = s.metrics().await;
    assert!(
        m.contains("rsu_connections_closed_total{reason=\"idle_timeout\"}"),
        "{m}"
    );
    assert!(!m.contains("reason=\"header_timeout\""), "{m}");
    s.stop().await;
}

/// A body that stops coming holds its connection only for `body_read_timeout_ms`: then a 408
/// problem, and the connection is closed, for a report as for a mode change.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_body_that_never_finishes_gets_408_and_the_connection_closed() {
    let s = TestServer::start("[server]\nbody_read_timeout_ms = 300\n").await;
    let mut checked = 0;
    for (method, path) in [("POST", "/v1/vehicles/SB1/state"), ("PUT", "/v1/mode")] {
        let mut c = TcpStream::connect(s.addr).await.unwrap();
        let head = format!(
            "{method} {path} HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n\
             Content-Length: 200\r\n\r\n{{"
        );
        c.write_all(head.as_bytes()).await.unwrap();
        let start = Instant::now();
        let out = read_until_closed(&mut c, Duration::from_secs(3)).await;
        let t = start.elapsed();
        let text = String::from_utf8_lossy(out.as_deref().unwrap_or_default()).to_string();
        assert!(
            out.is_ok(),
            "{method} {path}: still open after {t:?}: {text}"
        );
        assert!(text.starts_with("HTTP/1.1 408"), "{method} {path}: {text}");
        assert!(text.contains("application/problem+json"), "{text}");
        assert!(text.contains("\"code\":\"body_timeout\""), "{text}");
        assert!(
            t >= Duration::from_millis(250) && t < Duration::from_millis(2000),
            "{t:?}"
        );
        checked += 1;
    }
    assert_eq!(checked, 2);
    let m = s.metrics().await;
    assert!(
        m.contains("rsu_http_refusals_total{code=\"body_timeout\"} 2"),
        "{m}"
    );
    // The server still answers.
    let r = healthz_client(None)
        .get(format!("http://{}/healthz", s.addr))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_peer_at_its_connection_cap_is_refused_and_others_are_served() {
    let s = TestServer::start("[server]\nmax_connections_per_peer = 4\n").await;
    // Four WebSockets from 127.0.0.1: busy for good, so nothing of that peer can be evicted
    // (the test client's idle keep-alive connection is, on the way).
    let mut held = Vec::new();
    for _ in 0..4 {
        let mut ws = Ws::connect(&s, "/v1/ws", None).await.unwrap();
        ws.recv().await;
        held.push(ws);
    }
    let mut fifth = TcpStream::connect(s.addr).await.unwrap();
    fifth
        .write_all(b"GET /healthz HTTP/1.1\r\nHost: x\r\n\r\n")
        .await
        .ok();
    let got = read_until_closed(&mut fifth, Duration::from_secs(1))
        .await
        .expect("the fifth connection from one peer is closed at once");
    assert!(got.is_empty(), "no answer on a refused connection");
    // Another peer address (127.0.0.2 is loopback too) is served.
    let other = healthz_client(Some("127.0.0.2"));
    let r = other.get(s.url("/healthz")).send().await.unwrap();
    assert_eq!(r.status(), 200);
    let m = other
        .get(s.url("/metrics"))
        .send()
        .await
        .unwrap()
        .text()
        .await
        .unwrap();
    assert!(
        m.contains("rsu_connections_refused_total{reason=\"per_peer\"} 1"),
        "{m}"
    );
    drop(held);
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn websockets_leave_the_reserve_to_health_and_metrics() {
    let s = TestServer::start(
        "[server]\nmax_connections = 8\nmax_connections_per_peer = 8\nreserved_connections = 6\nmax_monitors = 2\n",
    )
    .await;
    let a = Ws::connect(&s, "/v1/ws", None).await.unwrap();
    let b = Ws::connect(&s, "/v1/ws/monitor", None).await.unwrap();
    let third = Ws::connect(&s, "/v1/ws", None).await;
    assert!(
        third.as_ref().is_err_and(|e| e.contains("503")),
        "{:?}",
        third.err()
    );
    // The problem itself, through the contract.
    let r = s.call("GET", "/v1/ws", "/v1/ws", None, None).await;
    assert_eq!(r.status, 400, "{}", r.body); // not an upgrade: checked before the capacity
    for path in ["/healthz", "/readyz"] {
        assert_eq!(s.get(path, path).await.status, 200);
    }
    let m = s.metrics().await;
    assert!(m.contains("rsu_ws_connections"));
    assert!(
        m.contains("rsu_http_refusals_total{code=\"over_capacity\"} 1"),
        "the refused upgrade is counted:\n{m}"
    );
    assert!(m.contains("rsu_http_refusals_total{code=\"not_a_websocket\"} 1"));
    drop((a, b));
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_100_kib_header_gets_431_and_bytes_that_are_not_http_400() {
    let s = TestServer::start("").await;
    let mut c = TcpStream::connect(s.addr).await.unwrap();
    let big = "a".repeat(100 * 1024);
    let req = format!("GET /healthz HTTP/1.1\r\nHost: x\r\nX-Big: {big}\r\n\r\n");
    // The server may answer and close before taking all of it.
    let _ = c.write_all(req.as_bytes()).await;
    let got = read_until_closed(&mut c, Duration::from_secs(3))
        .await
        .expect("closed");
    let text = String::from_utf8_lossy(&got);
    assert!(text.starts_with("HTTP/1.1 431"), "{text}");
    // Bytes that are not HTTP: hyper's bare 400, counted.
    let mut c = TcpStream::connect(s.addr).await.unwrap();
    c.write_all(b"GET /healthz HTTP/1.1\r\nContent-Length: nope\r\n\r\n")
        .await
        .unwrap();
    let got = read_until_closed(&mut c, Duration::from_secs(3))
        .await
        .expect("closed");
    let text = String::from_utf8_lossy(&got);
    assert!(text.starts_with("HTTP/1.1 400"), "{text}");
    let m = s.metrics().await;
    assert!(
        m.contains("rsu_connections_closed_total{reason=\"header_too_large\"} 1"),
        "{m}"
    );
    assert!(
        m.contains("rsu_connections_closed_total{reason=\"malformed_http\"} 1"),
        "{m}"
    );
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ws_route_checks_the_token_before_the_upgrade() {
    let s = TestServer::start(&format!(
        "[server]\nvehicle_tokens = [\"{VEHICLE_TOKEN}\"]\nadmin_token = \"{ADMIN_TOKEN}\"\n"
    ))
    .await;
    for path in ["/v1/ws", "/v1/ws/monitor"] {
        let r = s
            .call("GET", path, path, Some("wrong-token-0123456789"), None)
            .await;
        assert_eq!(r.status, 401, "{}", r.body);
        let r = s.call("GET", path, path, None, None).await;
        assert_eq!(r.status, 401, "{}", r.body);
        let r = s.call("GET", path, path, Some(VEHICLE_TOKEN), None).await;
        assert_eq!(r.status, 400, "{}", r.body);
        assert_eq!(r.body["code"], "not_a_websocket");
    }
    s.stop().await;
}

/// With only `admin_token` set, the vehicle endpoints stay open and the operator actions need
/// that token: without it they are 401, and a caller without it cannot remove a vehicle bound
/// to a socket.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_admin_token_alone_guards_only_the_operator_actions() {
    let s = TestServer::start(&format!("[server]\nadmin_token = \"{ADMIN_TOKEN}\"\n")).await;
    let mut d = Driver::new(&s, "OPEN1", "M1-inside-left", 30.0, 4.0);
    let r = s.post_state("OPEN1", &d.state(), false, None).await;
    assert_eq!(r.status, 200, "{}", r.body);
    let r = s.get("/v1/vehicles", "/v1/vehicles").await;
    assert_eq!(r.status, 200, "{}", r.body);
    let mode = json!({"mode": "grand"});
    let mut refused = 0;
    for token in [None, Some("wrong-token-0123456789"), Some(VEHICLE_TOKEN)] {
        let r = s
            .call("PUT", "/v1/mode", "/v1/mode", token, Some(&mode))
            .await;
        assert_eq!(
            (r.status, r.body["code"].as_str()),
            (401, Some("unauthorized")),
            "{token:?}"
        );
        refused += 1;
    }
    assert_eq!(refused, 3);
    // A vehicle on a socket is removed by the operator only.
    let mut ws = Ws::connect(&s, "/v1/ws", None).await.unwrap();
    ws.recv().await;
    let mut w = Driver::new(&s, "SOCK1", "M2-inside-left", 30.0, 4.0);
    ws.send(&w.state()).await;
    ws.recv_type("decision").await;
    let path = "/v1/vehicles/SOCK1";
    let r = s
        .call("DELETE", "/v1/vehicles/{id}", path, None, None)
        .await;
    assert_eq!(r.status, 403, "{}", r.body);
    let r = s
        .call("DELETE", "/v1/vehicles/{id}", path, Some(ADMIN_TOKEN), None)
        .await;
    assert_eq!(r.status, 204, "{}", r.body);
    let r = s
        .call(
            "PUT",
            "/v1/mode",
            "/v1/mode",
            Some(ADMIN_TOKEN),
            Some(&mode),
        )
        .await;
    assert_eq!(r.status, 200, "{}", r.body);
    s.stop().await;
}

/// Opens a vehicle socket and returns the raw TCP stream under it, after the welcome.
async fn raw_ws(s: &TestServer) -> tokio_tungstenite::WebSocketStream<TcpStream> {
    let tcp = TcpStream::connect(s.addr).await.unwrap();
    let (mut ws, _) = tokio_tungstenite::client_async(format!("ws://{}/v1/ws", s.addr), tcp)
        .await
        .unwrap();
    let m = tokio::time::timeout(Duration::from_secs(2), ws.next())
        .await
        .unwrap();
    assert!(matches!(m, Some(Ok(Message::Text(_)))), "welcome: {m:?}");
    ws
}

async fn close_code(ws: &mut tokio_tungstenite::WebSocketStream<TcpStream>) -> Option<u16> {
    let deadline = tokio::time::Instant::now() + Duration::from_secs(3);
    loop {
        match tokio::time::timeout_at(deadline, ws.next()).await {
            Err(_) => panic!("no close within 3 s"),
            Ok(Some(Ok(Message::Close(f)))) => return f.map(|f| u16::from(f.code)),
            Ok(Some(Ok(_))) => continue,
            Ok(Some(Err(_))) | Ok(None) => return None,
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn invalid_utf8_gets_1007_and_protocol_errors_get_1002() {
    let s = TestServer::start("").await;
    // A text frame that is not UTF-8.
    let mut ws = raw_ws(&s).await;
    let frame = Frame::message(vec![0xff, 0xfe, 0x41], OpCode::Data(Data::Text), true);
    ws.send(Message::Frame(frame)).await.unwrap();
    assert_eq!(close_code(&mut ws).await, Some(1007));
    // A reserved data opcode (0x3), and then an unmasked frame, written under the library.
    for bytes in [
        vec![0x83u8, 0x80, 1, 2, 3, 4],
        vec![0x81u8, 0x02, b'h', b'i'],
    ] {
        let mut ws = raw_ws(&s).await;
        ws.get_mut().write_all(&bytes).await.unwrap();
        assert_eq!(close_code(&mut ws).await, Some(1002), "{bytes:?}");
    }
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_peer_that_does_not_answer_pings_is_closed() {
    let s =
        TestServer::start("[server]\nws_ping_interval_ms = 100\nws_pong_timeout_ms = 200\n").await;
    // One that reads (the library answers pings) stays open.
    let mut live = raw_ws(&s).await;
    // One that does not read, so never answers.
    let mut silent = raw_ws(&s).await;
    // Reading for 700 ms (several ping rounds) the live one sees pings, and no close.
    let deadline = tokio::time::Instant::now() + Duration::from_millis(700);
    let mut pings = 0;
    while let Ok(m) = tokio::time::timeout_at(deadline, live.next()).await {
        match m {
            Some(Ok(Message::Ping(_))) => pings += 1,
            other => panic!("the live socket got {other:?}"),
        }
    }
    assert!(pings >= 3, "{pings} pings in 700 ms");
    assert_eq!(close_code(&mut silent).await, Some(1008));
    assert!(s
        .metrics()
        .await
        .contains("rsu_ws_closed_total{reason=\"pong_timeout\"} 1"));
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_monitor_that_does_not_read_is_dropped_and_shutdown_is_not_stretched() {
    let s = TestServer::start(
        "[tick]\ndrop_after_ms = 60000\nstale_after_ms = 30000\n[server]\nws_send_timeout_ms = 300\nshutdown_grace_ms = 8000\nmonitor_queue_frames = 4\nmax_report_age_ms = 30000\nws_ping_interval_ms = 600000\n",
    )
    .await;
    // Vehicles standing on every route make each frame a few kB.
    let routes: Vec<String> = s.intersection.routes.iter().map(|r| r.id.clone()).collect();
    for (i, route) in routes.iter().enumerate() {
        for k in 0..2 {
            let mut d = Driver::new(&s, &format!("M{i}-{k}"), route, 30.0 + 12.0 * k as f64, 0.0);
            let r = s
                .post_state(&d.sim.id.clone(), &d.state(), false, None)
                .await;
            assert_eq!(r.status, 200, "{}", r.body);
        }
    }
    // A monitor with a tiny receive buffer that never reads.
    let sock = tokio::net::TcpSocket::new_v4().unwrap();
    sock.set_recv_buffer_size(4096).unwrap();
    let tcp = sock.connect(s.addr).await.unwrap();
    let (stuck, _) = tokio_tungstenite::client_async(format!("ws://{}/v1/ws/monitor", s.addr), tcp)
        .await
        .unwrap();
    let start = Instant::now();
    loop {
        let m = s.metrics().await;
        if m.contains("rsu_ws_closed_total{reason=\"send_timeout\"} 1") {
            break;
        }
        assert!(
            start.elapsed() < Duration::from_secs(20),
            "the stuck monitor was never dropped: {m}"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    // Its place is free again: a reading monitor gets frames.
    let mut m = Ws::connect(&s, "/v1/ws/monitor", None).await.unwrap();
    assert_eq!(m.recv().await["type"], "welcome");
    let t = Instant::now();
    s.stop().await;
    assert!(
        t.elapsed() < Duration::from_secs(3),
        "shutdown took {:?}",
        t.elapsed()
    );
    drop(stuck);
}

// ---------------------------------------------------------------------------------------------
// Credentials and TLS.

/// A fresh directory under the system temp dir, removed by the caller's drop of the guard.
struct TempDir(PathBuf);

impl TempDir {
    fn new(tag: &str) -> TempDir {
        let p = std::env::temp_dir().join(format!(
            "rsu-hardening-{tag}-{}-{}",
            std::process::id(),
            now_ms()
        ));
        std::fs::create_dir_all(&p).unwrap();
        TempDir(p)
    }
    fn write(&self, name: &str, text: &str) -> String {
        let p = self.0.join(name);
        std::fs::write(&p, text).unwrap();
        p.display().to_string()
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// A throwaway Ed25519 key pair: (private PKCS#8 PEM, public SPKI PEM).
fn ed25519_pair() -> (String, String) {
    let kp = rcgen::KeyPair::generate_for(&rcgen::PKCS_ED25519).unwrap();
    (kp.serialize_pem(), kp.public_key_pem())
}

fn jwt(private_pem: &str, claims: Value) -> String {
    let key = jsonwebtoken::EncodingKey::from_ed_pem(private_pem.as_bytes()).unwrap();
    jsonwebtoken::encode(
        &jsonwebtoken::Header::new(jsonwebtoken::Algorithm::EdDSA),
        &claims,
        &key,
    )
    .unwrap()
}

fn now_s() -> u64 {
    now_ms() / 1000
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_vehicle_jwt_reports_only_for_its_own_id_and_expires() {
    let dir = TempDir::new("jwt");
    let (private, public) = ed25519_pair();
    let key_file = dir.write("fleet.pub.pem", &public);
    let s = TestServer::start(&format!(
        "[server]\nvehicle_jwt_public_key_file = \"{key_file}\"\nvehicle_jwt_audience = \"rsu-test\"\nadmin_token = \"{ADMIN_TOKEN}\"\n"
    ))
    .await;
    let v1 = jwt(
        &private,
        json!({"sub": "V1", "exp": now_s() + 600, "aud": "rsu-test"}),
    );
    // Over WebSocket: V1 may report for V1, not for V2.
    let mut ws = Ws::connect(&s, "/v1/ws", Some(&v1)).await.unwrap();
    ws.recv().await;
    let mut d1 = Driver::new(&s, "V1", "M2-inside-left", 25.0, 4.0);
    ws.send(&d1.state()).await;
    assert_eq!(ws.recv_type("decision").await["vehicle_id"], "V1");
    let mut d2 = Driver::new(&s, "V2", "M1-inside-left", 25.0, 4.0);
    ws.send(&d2.state()).await;
    let e = ws.recv_type("error").await;
    assert_eq!(e["code"], "wrong_vehicle", "{e}");
    assert_eq!(e["status"], 403);
    let r = s
        .call(
            "GET",
            "/v1/vehicles/{id}",
            "/v1/vehicles/V2",
            Some(ADMIN_TOKEN),
            None,
        )
        .await;
    assert_eq!(r.status, 404, "{}", r.body);
    // A fresh socket with V1's token cannot bind to V2 either.
    let mut other = Ws::connect(&s, "/v1/ws", Some(&v1)).await.unwrap();
    other.recv().await;
    other.send(&d2.state()).await;
    assert_eq!(other.recv_type("error").await["code"], "wrong_vehicle");
    // Over HTTP: V3's token reports for V3.
    let v3 = jwt(
        &private,
        json!({"sub": "V3", "exp": now_s() + 600, "aud": "rsu-test"}),
    );
    let mut d3 = Driver::new(&s, "V3", "M3-outside-straight", 25.0, 4.0);
    let r = s.post_state("V3", &d3.state(), false, Some(&v3)).await;
    assert_eq!(r.status, 200, "{}", r.body);
    // …and V1's token may not report for V3.
    let r = s.post_state("V3", &d3.state(), false, Some(&v1)).await;
    assert_eq!(r.status, 403, "{}", r.body);
    assert_eq!(r.body["code"], "wrong_vehicle");
    // Expired, wrong audience, another key, no `exp`: 401 on both transports.
    let (other_private, _) = ed25519_pair();
    for bad in [
        jwt(
            &private,
            json!({"sub": "V3", "exp": now_s() - 120, "aud": "rsu-test"}),
        ),
        jwt(
            &private,
            json!({"sub": "V3", "exp": now_s() + 600, "aud": "other"}),
        ),
        jwt(
            &other_private,
            json!({"sub": "V3", "exp": now_s() + 600, "aud": "rsu-test"}),
        ),
        jwt(&private, json!({"sub": "V3", "aud": "rsu-test"})),
    ] {
        let r = s.post_state("V3", &d3.state(), false, Some(&bad)).await;
        assert_eq!(r.status, 401, "{}", r.body);
        let e = Ws::connect(&s, "/v1/ws", Some(&bad)).await.err().unwrap();
        assert!(e.contains("401"), "{e}");
    }
    // A socket whose token runs out while its vehicle is silent: decisions stop with an
    // `error` 401 and close 1008 once `exp` has passed, without another report.
    let exp = now_s() + 1;
    let short = jwt(
        &private,
        json!({"sub": "V4", "exp": exp, "aud": "rsu-test"}),
    );
    let mut silent = Ws::connect(&s, "/v1/ws", Some(&short)).await.unwrap();
    silent.recv().await;
    let mut d4 = Driver::new(&s, "V4", "M4-inside-left", 25.0, 4.0);
    silent.send(&d4.state()).await;
    assert_eq!(silent.recv_type("decision").await["vehicle_id"], "V4");
    let e = silent.recv_type("error").await;
    assert_eq!(
        (e["status"].as_u64(), e["code"].as_str()),
        (Some(401), Some("unauthorized"))
    );
    assert!(now_ms() > (exp + 1) * 1000 - 50, "closed before exp: {e}");
    assert_eq!(silent.closed().await, Some(1008));
    drop((ws, other));
    s.stop().await;
}

/// A TLS server on 127.0.0.1:0 with a fresh self-signed certificate; returns the CA file.
struct TlsServer {
    addr: SocketAddr,
    config: Config,
    ca_file: PathBuf,
    shutdown: CancellationToken,
    handle: tokio::task::JoinHandle<Result<(), ServerError>>,
    _dir: TempDir,
}

impl TlsServer {
    async fn start(extra: &str) -> TlsServer {
        TlsServer::start_named(extra, &["127.0.0.1", "localhost"]).await
    }

    /// The same with a certificate for `names`.
    async fn start_named(extra: &str, names: &[&str]) -> TlsServer {
        server::app::install_crypto_provider();
        let dir = TempDir::new("tls");
        let names: Vec<String> = names.iter().map(|n| n.to_string()).collect();
        let ck = rcgen::generate_simple_self_signed(names).unwrap();
        let cert = dir.write("cert.pem", &ck.cert.pem());
        let key = dir.write("key.pem", &ck.signing_key.serialize_pem());
        let toml = format!(
            "[tick]\nperiod_ms = 20\n[server]\nlisten = \"127.0.0.1:0\"\ntls_cert_file = \"{cert}\"\ntls_key_file = \"{key}\"\n{extra}"
        );
        let config = Config::from_toml_str(&toml).unwrap();
        let listener = server::bind(&config, false).await.unwrap();
        let addr = listener.local_addr().unwrap();
        let shutdown = CancellationToken::new();
        let handle = tokio::spawn(server::serve(config.clone(), listener, shutdown.clone()));
        TlsServer {
            addr,
            config,
            ca_file: PathBuf::from(cert),
            shutdown,
            handle,
            _dir: dir,
        }
    }

    fn client(&self) -> reqwest::Client {
        let tls = load::tls_client_config(&self.ca_file).unwrap();
        reqwest::Client::builder()
            .tls_backend_preconfigured(tls)
            .timeout(Duration::from_secs(3))
            .build()
            .unwrap()
    }

    async fn ready(&self) {
        let c = self.client();
        for _ in 0..200 {
            if let Ok(r) = c
                .get(format!("https://127.0.0.1:{}/readyz", self.addr.port()))
                .send()
                .await
            {
                if r.status() == 200 {
                    return;
                }
            }
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        panic!("TLS server not ready within 2 s");
    }

    async fn stop(self) {
        self.shutdown.cancel();
        tokio::time::timeout(Duration::from_secs(5), self.handle)
            .await
            .expect("stops within 5 s")
            .unwrap()
            .unwrap();
    }
}

/// `rsu healthcheck` with the daemon's TLS configuration speaks TLS and trusts exactly the
/// daemon's certificate, whatever names it carries (here none that is 127.0.0.1); plain HTTP,
/// or another certificate, fails.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn healthcheck_speaks_tls_pinned_to_the_daemons_certificate() {
    let s = TlsServer::start_named("", &["rsu.example"]).await;
    let dir = s.ca_file.parent().unwrap().to_path_buf();
    let other = rcgen::generate_simple_self_signed(vec!["rsu.example".into()]).unwrap();
    let other_cert = dir.join("other.pem");
    std::fs::write(&other_cert, other.cert.pem()).unwrap();
    let addr = s.addr.to_string();
    let probe = |cert: Option<PathBuf>| {
        let addr = addr.clone();
        let key = dir.join("key.pem");
        tokio::task::spawn_blocking(move || {
            let mut c = std::process::Command::new(env!("CARGO_BIN_EXE_rsu"));
            c.args(["healthcheck", "--addr", &addr, "--timeout-ms", "3000"]);
            if let Some(cert) = cert {
                c.env("RSU_SERVER_TLS_CERT_FILE", cert)
                    .env("RSU_SERVER_TLS_KEY_FILE", key);
            }
            let out = c.output().expect("rsu runs");
            (
                out.status.success(),
                String::from_utf8_lossy(&out.stderr).to_string(),
            )
        })
    };
    let mut checked = 0;
    for (cert, healthy) in [
        (Some(s.ca_file.clone()), true),
        (None, false),
        (Some(other_cert), false),
    ] {
        let what = format!("{cert:?}");
        let (ok, err) = probe(cert).await.unwrap();
        assert_eq!(ok, healthy, "{what}: {err}");
        checked += 1;
    }
    assert_eq!(checked, 3);
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tls_serves_a_client_that_trusts_the_cert_and_refuses_plain_http() {
    let s = TlsServer::start("").await;
    s.ready().await;
    // A report over HTTPS (the body from a plain test server's driver, same default geometry).
    let helper = TestServer::start("").await;
    let mut d = Driver::new(&helper, "T1", "M2-inside-left", 25.0, 4.0);
    let body = d.state();
    helper.stop().await;
    let r = s
        .client()
        .post(format!(
            "https://127.0.0.1:{}/v1/vehicles/T1/state?wait=next",
            s.addr.port()
        ))
        .json(&body)
        .send()
        .await
        .expect("HTTPS report");
    assert_eq!(r.status(), 200);
    let v: Value = r.json().await.unwrap();
    assert_eq!(v["decision"]["vehicle_id"], "T1", "{v}");
    // Plain HTTP to the TLS port gets no HTTP answer.
    let plain = reqwest::Client::builder()
        .timeout(Duration::from_secs(2))
        .build()
        .unwrap()
        .get(format!("http://127.0.0.1:{}/healthz", s.addr.port()))
        .send()
        .await;
    assert!(plain.is_err(), "{plain:?}");
    // A client that does not trust the certificate fails the handshake.
    let other_dir = TempDir::new("other-ca");
    let other = rcgen::generate_simple_self_signed(vec!["127.0.0.1".into()]).unwrap();
    let other_ca = PathBuf::from(other_dir.write("ca.pem", &other.cert.pem()));
    let untrusting = reqwest::Client::builder()
        .tls_backend_preconfigured(load::tls_client_config(&other_ca).unwrap())
        .timeout(Duration::from_secs(2))
        .build()
        .unwrap()
        .get(format!("https://127.0.0.1:{}/healthz", s.addr.port()))
        .send()
        .await;
    assert!(untrusting.is_err(), "{untrusting:?}");
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn rsu_load_drives_a_tls_server_with_per_vehicle_jwts() {
    let dir = TempDir::new("load");
    let (private, public) = ed25519_pair();
    let pub_file = dir.write("fleet.pub.pem", &public);
    let priv_file = dir.write("fleet.pem", &private);
    // With an audience the server checks: the load's tokens carry it (its configuration's).
    let s = TlsServer::start(&format!(
        "vehicle_jwt_public_key_file = \"{pub_file}\"\nvehicle_jwt_audience = \"rsu-load-test\"\nadmin_token = \"{ADMIN_TOKEN}\"\n"
    ))
    .await;
    s.ready().await;
    for protocol in [Protocol::Ws, Protocol::Http] {
        let opts = LoadOptions {
            url: format!("https://127.0.0.1:{}", s.addr.port()),
            vehicles: 4,
            duration_s: 1.5,
            protocol,
            report_hz: 10.0,
            demand_vph: None,
            seed: 3,
            token: None,
        };
        let security = Security {
            jwt_key: Some(PathBuf::from(&priv_file)),
            ca: Some(s.ca_file.clone()),
        };
        let r = load::run_secure(&s.config, &opts, &security, &|_| {})
            .await
            .expect("load runs");
        assert_eq!(r.errors, 0, "{r:#?}");
        assert!(r.rejected.is_empty(), "{r:#?}");
        assert!(r.decisions_received >= 4, "{r:#?}");
    }
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_non_loopback_address_needs_tls_and_authentication() {
    let base = format!(
        "[server]\nlisten = \"0.0.0.0:0\"\nvehicle_tokens = [\"{VEHICLE_TOKEN}\"]\nadmin_token = \"{ADMIN_TOKEN}\"\n"
    );
    let c = Config::from_toml_str(&base).unwrap();
    match server::bind(&c, false).await {
        Err(ServerError::Exposure(e)) => assert!(e.contains("TLS"), "{e}"),
        other => panic!("tokens without TLS must be refused: {other:?}"),
    }
    let c = Config::from_toml_str(&format!(
        "{base}tls_cert_file = \"cert.pem\"\ntls_key_file = \"key.pem\"\n"
    ))
    .unwrap();
    assert!(intersection_manager::server::auth::check_exposure(&c.server, false).is_ok());
    let c = Config::from_toml_str(
        "[server]\nlisten = \"0.0.0.0:0\"\ntls_cert_file = \"c.pem\"\ntls_key_file = \"k.pem\"\n",
    )
    .unwrap();
    let e = intersection_manager::server::auth::check_exposure(&c.server, false).unwrap_err();
    assert!(e.contains("vehicle authentication"), "{e}");
    assert!(intersection_manager::server::auth::check_exposure(&c.server, true).is_ok());
}

// ---------------------------------------------------------------------------------------------
// Table exhaustion.

/// A report for `id` from `client` (its local address is the peer the server sees), checked
/// against the contract.
async fn post_from(
    client: &reqwest::Client,
    s: &TestServer,
    id: &str,
    body: &Value,
    token: &str,
) -> (u16, Value) {
    let r = client
        .post(s.url(&format!("/v1/vehicles/{id}/state")))
        .bearer_auth(token)
        .json(body)
        .send()
        .await
        .expect("report");
    let status = r.status().as_u16();
    let ct = r
        .headers()
        .get("content-type")
        .map(|v| v.to_str().unwrap().to_string())
        .unwrap_or_default();
    let text = r.text().await.unwrap();
    let v = super::check_http("POST", "/v1/vehicles/{id}/state", status, &ct, &text);
    (status, v)
}

/// One client may hold at most `server.max_vehicles_per_peer` vehicles (the issue: 256
/// standing reports from one client filled the table and a real vehicle got 429). Without a
/// per-vehicle credential (here the fleet token) the client is its peer address; 127.0.0.2 is
/// a second peer on loopback. A vehicle JWT is its own holder, so a JWT vehicle connecting
/// from the very address that is at its bound still gets in. The bound is low (4 of 16) so the
/// test is quick; the default is 64 of 256.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn one_peer_cannot_fill_the_vehicle_table() {
    let dir = TempDir::new("per-peer");
    let (private, public) = ed25519_pair();
    let key_file = dir.write("fleet.pub.pem", &public);
    let s = TestServer::start(&format!(
        "[tick]\nmax_vehicles = 16\n[server]\nmax_vehicles_per_peer = 4\n\
         vehicle_tokens = [\"{VEHICLE_TOKEN}\"]\nvehicle_jwt_public_key_file = \"{key_file}\"\n\
         admin_token = \"{ADMIN_TOKEN}\"\n"
    ))
    .await;
    let routes = [
        "M1-outside-straight",
        "M2-outside-straight",
        "M3-outside-straight",
        "M4-outside-straight",
    ];
    // Standing vehicles on the four approaches, 10 m apart.
    let standing =
        |k: usize, id: &str| Driver::new(&s, id, routes[k % 4], 20.0 + 10.0 * (k / 4) as f64, 0.0);
    let peer_a = healthz_client(Some("127.0.0.1"));
    let peer_b = healthz_client(Some("127.0.0.2"));
    let mut checked = 0u32;

    // Peer A reports standing vehicles one after another, as fast as it can.
    let (mut accepted, mut refused) = (0u32, 0u32);
    for k in 0..8 {
        let id = format!("A{k}");
        let (status, body) =
            post_from(&peer_a, &s, &id, &standing(k, &id).state(), VEHICLE_TOKEN).await;
        match status {
            200 => accepted += 1,
            429 => {
                assert_eq!(body["code"], "too_many_vehicles_from_peer", "{body}");
                assert_eq!(
                    body["type"],
                    "urn:intersection-manager:problem:too_many_vehicles_from_peer"
                );
                refused += 1;
            }
            _ => panic!("A{k}: {status} {body}"),
        }
    }
    assert_eq!((accepted, refused), (4, 4), "peer A is held to its bound");
    checked += 8;
    // Its vehicles already in the table keep reporting.
    let mut a0 = standing(0, "A0");
    a0.seq = 1;
    let (status, body) = post_from(&peer_a, &s, "A0", &a0.state(), VEHICLE_TOKEN).await;
    assert_eq!(status, 200, "{body}");
    checked += 1;
    // Over WebSocket from the same address: an `error` message (429), the socket stays open.
    let mut ws = Ws::connect(&s, "/v1/ws", Some(VEHICLE_TOKEN))
        .await
        .unwrap();
    ws.recv().await;
    ws.send(&standing(9, "A9").state()).await;
    let e = ws.recv_type("error").await;
    assert_eq!(e["code"], "too_many_vehicles_from_peer", "{e}");
    assert_eq!(e["status"], 429, "{e}");
    checked += 1;
    // Another address with the same fleet token gets in…
    let (status, body) = post_from(
        &peer_b,
        &s,
        "B0",
        &standing(10, "B0").state(),
        VEHICLE_TOKEN,
    )
    .await;
    assert_eq!(status, 200, "another peer: {body}");
    // …and so does a vehicle with its own JWT from peer A's address.
    let j1 = jwt(&private, json!({"sub": "J1", "exp": now_s() + 600}));
    let (status, body) = post_from(&peer_a, &s, "J1", &standing(11, "J1").state(), &j1).await;
    assert_eq!(
        status, 200,
        "a JWT vehicle from the full peer's address: {body}"
    );
    checked += 2;
    // The table was never full: 4 + 1 + 1 of 16.
    let list = s
        .call(
            "GET",
            "/v1/vehicles",
            "/v1/vehicles",
            Some(ADMIN_TOKEN),
            None,
        )
        .await;
    assert_eq!(
        list.body["vehicles"].as_array().unwrap().len(),
        6,
        "{}",
        list.body
    );
    // A place frees when one of peer A's vehicles leaves: then a new one gets in.
    let r = peer_a
        .delete(s.url("/v1/vehicles/A1"))
        .bearer_auth(VEHICLE_TOKEN)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 204);
    let (status, body) =
        post_from(&peer_a, &s, "A4", &standing(4, "A4").state(), VEHICLE_TOKEN).await;
    assert_eq!(status, 200, "after a place freed: {body}");
    checked += 2;
    let m = s.metrics().await;
    assert!(
        m.contains("rsu_reports_rejected_total{reason=\"too_many_vehicles_from_peer\"} 5"),
        "{m}"
    );
    eprintln!("checked {checked} admissions against the per-peer bound");
    drop(ws);
    s.stop().await;
}

/// A vehicle the daemon refuses must stay out of the zone (the issue: `rsu load --vehicles
/// 500` against a table of 256 counted 17 collisions in one run, among vehicles that drove in
/// undecided). Here 16 clients against a table of 4: the refused queue heads leave instead of
/// entering, and nobody collides.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn vehicles_the_daemon_refuses_stay_out_of_the_zone() {
    let s = TestServer::start("[tick]\nmax_vehicles = 4\n").await;
    let opts = LoadOptions {
        url: format!("http://{}", s.addr),
        vehicles: 16,
        duration_s: 6.0,
        protocol: Protocol::Ws,
        report_hz: 10.0,
        demand_vph: None,
        seed: 5,
        token: None,
    };
    let r = load::run(&s.config, &opts, &|_| {})
        .await
        .expect("load runs");
    let refused = r.rejected.get("too_many_vehicles").copied().unwrap_or(0);
    assert!(refused > 0, "the table of 4 must refuse some of 16: {r:#?}");
    assert!(
        r.vehicles_left_unadmitted > 0,
        "refused queue heads leave: {r:#?}"
    );
    assert!(r.vehicles_entered > 0, "admitted vehicles drive: {r:#?}");
    assert_eq!(r.collisions, 0, "{r:#?}");
    eprintln!(
        "{refused} refusals, {} heads left unadmitted, {} entered, 0 collisions",
        r.vehicles_left_unadmitted, r.vehicles_entered
    );
    s.stop().await;
}

/// A WebSocket message with a key written twice is refused, not read as its last value (the
/// issue: `"type":"bye","type":"state"` was taken as a state).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_ws_message_with_a_duplicate_key_is_refused() {
    let s = TestServer::start("").await;
    let mut ws = Ws::connect(&s, "/v1/ws", None).await.unwrap();
    ws.recv().await;
    let mut d = Driver::new(&s, "DUP", "M1-inside-left", 25.0, 4.0);
    let state = d.state().to_string();
    let dup = state.replacen("{", "{\"type\":\"bye\",", 1);
    assert!(dup.contains("\"type\":\"bye\"") && dup.contains("\"type\":\"state\""));
    ws.send_text(dup).await;
    let e = ws.recv_type("error").await;
    assert_eq!(e["code"], "malformed_json", "{e}");
    assert!(e["detail"].to_string().contains("twice"), "{e}");
    let r = s
        .call("GET", "/v1/vehicles/{id}", "/v1/vehicles/DUP", None, None)
        .await;
    assert_eq!(
        r.status, 404,
        "the refused message created nothing: {}",
        r.body
    );
    // The socket is still usable: the same report without the duplicate is taken.
    ws.send_text(state).await;
    assert_eq!(ws.recv_type("decision").await["vehicle_id"], "DUP");
    s.stop().await;
}
