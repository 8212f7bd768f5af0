//! The daemon over real sockets on 127.0.0.1:0: every test starts its own server (short tick
//! period through config), talks to it as clients do, checks every response against
//! `api/openapi.yaml` / `api/asyncapi.yaml`, and stops it. All waits are bounded.

mod bad_input;
mod case1;
mod contract;
mod hardening;
mod isolation;
mod lifecycle;
mod plausibility;
mod vehicle;

use contract::{check_http, check_ws};
use futures_util::{SinkExt, StreamExt};
use intersection_manager::config::Config;
use intersection_manager::engine::vehicle_model::VehicleParams;
use intersection_manager::engine::Intersection;
use intersection_manager::server::{self, ServerError};
use intersection_manager::traffic::SimVehicle;
use serde_json::{json, Value};
use std::net::SocketAddr;
use std::time::{Duration, SystemTime, UNIX_EPOCH};
use tokio::net::TcpStream;
use tokio::task::JoinHandle;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::{MaybeTlsStream, WebSocketStream};
use tokio_util::sync::CancellationToken;

pub const VEHICLE_TOKEN: &str = "vehicle-token-0123456789";
pub const ADMIN_TOKEN: &str = "admin-token-0123456789ab";

pub fn now_ms() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .unwrap()
        .as_millis() as u64
}

/// A server running in this process.
pub struct TestServer {
    pub addr: SocketAddr,
    pub config: Config,
    pub intersection: Intersection,
    shutdown: CancellationToken,
    handle: JoinHandle<Result<(), ServerError>>,
    http: reqwest::Client,
}

/// A response, already checked against the OpenAPI document.
pub struct Resp {
    pub status: u16,
    pub body: Value,
}

impl TestServer {
    /// Starts a server on the default configuration with a 20 ms tick, plus `extra` TOML.
    pub async fn start(extra: &str) -> TestServer {
        // reqwest is built without a rustls provider of its own.
        server::app::install_crypto_provider();
        let base = "[tick]\nperiod_ms = 20\n[server]\nlisten = \"127.0.0.1:0\"\n";
        let config = Config::from_toml_str(&merge_toml(base, extra)).expect("test config");
        let listener = server::bind(&config, false).await.expect("bind");
        let addr = listener.local_addr().unwrap();
        let shutdown = CancellationToken::new();
        let handle = tokio::spawn(server::serve(config.clone(), listener, shutdown.clone()));
        let intersection = Intersection::from_config(&config).unwrap();
        let s = TestServer {
            addr,
            config,
            intersection,
            shutdown,
            handle,
            http: reqwest::Client::new(),
        };
        // Ready once the first tick has run.
        for _ in 0..200 {
            if let Ok(r) = s.http.get(s.url("/readyz")).send().await {
                if r.status() == 200 {
                    return s;
                }
            }
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        panic!("server not ready within 2 s");
    }

    pub fn url(&self, path: &str) -> String {
        format!("http://{}{}", self.addr, path)
    }

    /// Sends a request and checks the answer against the route `template` of the contract.
    pub async fn call(
        &self,
        method: &str,
        template: &str,
        path: &str,
        token: Option<&str>,
        body: Option<&Value>,
    ) -> Resp {
        self.call_raw(
            method,
            template,
            path,
            token,
            body.map(|b| b.to_string()),
            "application/json",
        )
        .await
    }

    pub async fn call_raw(
        &self,
        method: &str,
        template: &str,
        path: &str,
        token: Option<&str>,
        body: Option<String>,
        content_type: &str,
    ) -> Resp {
        let m = reqwest::Method::from_bytes(method.as_bytes()).unwrap();
        let mut req = self
            .http
            .request(m, self.url(path))
            .timeout(Duration::from_secs(10));
        if let Some(t) = token {
            req = req.header("authorization", format!("Bearer {t}"));
        }
        if let Some(b) = body {
            req = req.header("content-type", content_type).body(b);
        }
        let r = req.send().await.expect("request");
        let status = r.status().as_u16();
        let ct = r
            .headers()
            .get("content-type")
            .map(|v| v.to_str().unwrap().to_string())
            .unwrap_or_default();
        let text = r.text().await.unwrap();
        let body = check_http(method, template, status, &ct, &text);
        Resp { status, body }
    }

    pub async fn get(&self, template: &str, path: &str) -> Resp {
        self.call("GET", template, path, None, None).await
    }

    /// Posts a state report for `id`.
    pub async fn post_state(
        &self,
        id: &str,
        body: &Value,
        wait: bool,
        token: Option<&str>,
    ) -> Resp {
        let path = format!(
            "/v1/vehicles/{id}/state{}",
            if wait { "?wait=next" } else { "" }
        );
        self.call("POST", "/v1/vehicles/{id}/state", &path, token, Some(body))
            .await
    }

    pub async fn metrics(&self) -> String {
        self.http
            .get(self.url("/metrics"))
            .send()
            .await
            .unwrap()
            .text()
            .await
            .unwrap()
    }

    /// Stops the server and checks that it shut down cleanly within 5 s.
    pub async fn stop(self) {
        self.shutdown.cancel();
        let r = tokio::time::timeout(Duration::from_secs(5), self.handle)
            .await
            .expect("server stops within 5 s")
            .expect("server task did not panic");
        r.expect("server ended without error");
    }
}

/// Concatenates two TOML texts, merging tables of the same name.
fn merge_toml(a: &str, b: &str) -> String {
    let mut t: toml::Table = a.parse().unwrap();
    let u: toml::Table = b.parse().unwrap();
    for (k, v) in u {
        match (t.get_mut(&k), v) {
            (Some(toml::Value::Table(x)), toml::Value::Table(y)) => x.extend(y),
            (_, v) => {
                t.insert(k, v);
            }
        }
    }
    toml::to_string(&t).unwrap()
}

/// A WebSocket client that checks every message it receives against the AsyncAPI document.
pub struct Ws {
    stream: WebSocketStream<MaybeTlsStream<TcpStream>>,
    channel: &'static str,
}

/// What a socket read gave.
#[derive(Debug)]
pub enum Got {
    Msg(Value),
    Closed(Option<u16>),
    Timeout,
}

impl Ws {
    pub async fn connect(s: &TestServer, path: &str, token: Option<&str>) -> Result<Ws, String> {
        let mut req = format!("ws://{}{}", s.addr, path)
            .into_client_request()
            .unwrap();
        if let Some(t) = token {
            req.headers_mut()
                .insert("authorization", format!("Bearer {t}").parse().unwrap());
        }
        let (stream, _) = tokio_tungstenite::connect_async(req)
            .await
            .map_err(|e| e.to_string())?;
        let channel = if path.ends_with("monitor") {
            "monitor"
        } else {
            "vehicle"
        };
        Ok(Ws { stream, channel })
    }

    pub async fn send(&mut self, v: &Value) {
        self.send_text(v.to_string()).await;
    }

    pub async fn send_text(&mut self, t: String) {
        self.stream
            .send(Message::Text(t.into()))
            .await
            .expect("ws send");
    }

    pub async fn send_binary(&mut self, b: Vec<u8>) {
        self.stream
            .send(Message::Binary(b.into()))
            .await
            .expect("ws send");
    }

    pub async fn next(&mut self, timeout: Duration) -> Got {
        loop {
            match tokio::time::timeout(timeout, self.stream.next()).await {
                Err(_) => return Got::Timeout,
                Ok(None) | Ok(Some(Err(_))) => return Got::Closed(None),
                Ok(Some(Ok(Message::Text(t)))) => {
                    let v: Value = serde_json::from_str(&t).expect("server sends JSON");
                    check_ws(self.channel, &v);
                    return Got::Msg(v);
                }
                Ok(Some(Ok(Message::Close(f)))) => {
                    return Got::Closed(f.map(|f| u16::from(f.code)))
                }
                Ok(Some(Ok(_))) => continue,
            }
        }
    }

    /// The next message, which must come within 2 s.
    pub async fn recv(&mut self) -> Value {
        match self.next(Duration::from_secs(2)).await {
            Got::Msg(v) => v,
            other => panic!("expected a message, got {other:?}"),
        }
    }

    /// The next message of type `ty`, skipping others (e.g. decisions while waiting for an
    /// error).
    pub async fn recv_type(&mut self, ty: &str) -> Value {
        for _ in 0..500 {
            let v = self.recv().await;
            if v["type"] == ty {
                return v;
            }
        }
        panic!("no {ty} message");
    }

    /// Waits for the close frame, skipping messages; returns its code.
    pub async fn closed(&mut self) -> Option<u16> {
        for _ in 0..1000 {
            match self.next(Duration::from_secs(3)).await {
                Got::Msg(_) => continue,
                Got::Closed(code) => return code,
                Got::Timeout => panic!("socket not closed within 3 s"),
            }
        }
        panic!("socket not closed");
    }
}

/// A simulated vehicle that reports its state (the one copy of motion in `SimVehicle`).
pub struct Driver {
    pub sim: SimVehicle,
    pub seq: u64,
    last_move: std::time::Instant,
    route: String,
}

impl Driver {
    /// A vehicle on `route`, `before_cz_m` before the conflict zone.
    pub fn new(s: &TestServer, id: &str, route: &str, before_cz_m: f64, speed_mps: f64) -> Driver {
        let x = &s.intersection;
        let r = x.route_index(route).unwrap();
        let params = VehicleParams::from_config(&s.config.vehicle);
        let s_m = x.routes[r].cz_entry_s_m - before_cz_m;
        Driver {
            sim: SimVehicle::on_route(id.into(), x, r, s_m, speed_mps, 0.0, params),
            seq: 0,
            last_move: std::time::Instant::now(),
            route: route.into(),
        }
    }

    /// From a paper scenario's initial state.
    pub fn from_report(s: &TestServer, r: &intersection_manager::engine::VehicleReport) -> Driver {
        let x = &s.intersection;
        let c = &s.config.vehicle;
        let route = x.route_index(&r.route).unwrap();
        let mut sim = SimVehicle::on_route(
            r.id.clone(),
            x,
            route,
            0.0,
            r.speed_mps,
            r.kappa,
            VehicleParams::from_config(c),
        );
        sim.state.x_m = r.x_m;
        sim.state.y_m = r.y_m;
        sim.state.heading_rad = r.heading_rad;
        Driver {
            sim,
            seq: 0,
            last_move: std::time::Instant::now(),
            route: r.route.clone(),
        }
    }

    /// Applies a decision and moves for the wall time since the last move.
    pub fn apply(&mut self, d: &Value, v_max: f64) {
        let dt = self.last_move.elapsed().as_secs_f64();
        self.sim.advance(dt, v_max);
        self.last_move = std::time::Instant::now();
        self.sim.accel_mps2 = d["accel_mps2"].as_f64().unwrap();
        self.sim.steer_rad = d["steer_rad"].as_f64().unwrap();
    }

    /// The next `state` message (seq + 1, sent now).
    pub fn state(&mut self) -> Value {
        let dt = self.last_move.elapsed().as_secs_f64();
        self.sim.advance(dt, 40.0);
        self.last_move = std::time::Instant::now();
        self.seq += 1;
        let st = &self.sim.state;
        json!({
            "type": "state",
            "vehicle_id": self.sim.id,
            "seq": self.seq,
            "sent_at_ms": now_ms(),
            "x_m": st.x_m, "y_m": st.y_m, "heading_rad": st.heading_rad,
            "speed_mps": st.speed_mps,
            "accel_mps2": self.sim.accel_mps2, "steer_rad": self.sim.steer_rad,
            "route": self.route,
            "kappa": self.sim.kappa,
            "length_m": self.sim.params.length_m, "width_m": self.sim.params.width_m,
        })
    }
}

/// Classes in order of appearance, consecutive repeats removed.
pub fn class_sequence(classes: &[String]) -> Vec<String> {
    let mut out: Vec<String> = Vec::new();
    for c in classes {
        if out.last() != Some(c) {
            out.push(c.clone());
        }
    }
    out
}
