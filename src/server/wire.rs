//! The JSON wire format, and its conversion to and from the engine's domain types. Only this
//! module knows the field names of the protocol (`api/openapi.yaml`, `api/asyncapi.yaml`).
//!
//! Incoming messages are parsed by hand from a `serde_json::Value`, so that every refusal names
//! the field at fault (missing, wrong type, unknown, out of range) rather than quoting a serde
//! position. Range rules are the engine's own (`VehicleReport::validate`), not a second copy.

use super::problem::Rejection;
use crate::config::{GameMode, Movement};
use crate::engine::snapshot::{check_vehicle_id, SnapshotError};
use crate::engine::{Decision, Intersection, Snapshot, TickReport, VehicleReport};
use crate::stats::TimeSummary;
use serde::Serialize;
use serde_json::{Map, Value};

/// Version of the vehicle protocol, sent in `welcome`.
pub const PROTOCOL: &str = "rsu-v1";

/// Fields a `state` message may have.
const STATE_FIELDS: [&str; 15] = [
    "type",
    "session",
    "vehicle_id",
    "seq",
    "sent_at_ms",
    "x_m",
    "y_m",
    "heading_rad",
    "speed_mps",
    "accel_mps2",
    "steer_rad",
    "route",
    "kappa",
    "length_m",
    "width_m",
];

/// What a report message is parsed into, and what a decision message refers back to: the
/// vehicle table's types (`crate::table`), named here because the wire produces them.
pub use crate::table::{ReportRef, StateReport};

/// A message from a vehicle socket.
#[derive(Debug, Clone, PartialEq)]
pub enum ClientMessage {
    State(Box<StateReport>),
    Bye,
}

/// Parses JSON text (malformed JSON is its own rejection). An object with the same key twice
/// is refused: parsers disagree on which one wins, so such a message means different things to
/// different readers (`"type":"bye","type":"state"`).
pub fn parse_json(bytes: &[u8]) -> Result<Value, Rejection> {
    let v: Value = serde_json::from_slice(bytes)
        .map_err(|e| Rejection::malformed(format!("not valid JSON: {e}")))?;
    let mut de = serde_json::Deserializer::from_slice(bytes);
    serde::de::Deserializer::deserialize_any(&mut de, NoDuplicateKeys)
        .map_err(|e| Rejection::malformed(format!("{e}")))?;
    Ok(v)
}

/// Walks a JSON document and fails on the first object that repeats a key.
struct NoDuplicateKeys;

impl<'de> serde::de::Visitor<'de> for NoDuplicateKeys {
    type Value = ();
    fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        f.write_str("any JSON value")
    }
    fn visit_bool<E>(self, _: bool) -> Result<(), E> {
        Ok(())
    }
    fn visit_i64<E>(self, _: i64) -> Result<(), E> {
        Ok(())
    }
    fn visit_u64<E>(self, _: u64) -> Result<(), E> {
        Ok(())
    }
    fn visit_f64<E>(self, _: f64) -> Result<(), E> {
        Ok(())
    }
    fn visit_str<E>(self, _: &str) -> Result<(), E> {
        Ok(())
    }
    fn visit_unit<E>(self) -> Result<(), E> {
        Ok(())
    }
    fn visit_seq<A: serde::de::SeqAccess<'de>>(self, mut seq: A) -> Result<(), A::Error> {
        while seq.next_element_seed(NoDuplicateKeys)?.is_some() {}
        Ok(())
    }
    fn visit_map<A: serde::de::MapAccess<'de>>(self, mut map: A) -> Result<(), A::Error> {
        let mut seen = std::collections::BTreeSet::new();
        while let Some(k) = map.next_key::<String>()? {
            if !seen.insert(k.clone()) {
                return Err(serde::de::Error::custom(format!(
                    "key {:?} appears twice in one object",
                    short(&k)
                )));
            }
            map.next_value_seed(NoDuplicateKeys)?;
        }
        Ok(())
    }
}

impl<'de> serde::de::DeserializeSeed<'de> for NoDuplicateKeys {
    type Value = ();
    fn deserialize<D: serde::Deserializer<'de>>(self, d: D) -> Result<(), D::Error> {
        d.deserialize_any(self)
    }
}

fn object(v: &Value) -> Result<&Map<String, Value>, Rejection> {
    v.as_object()
        .ok_or_else(|| Rejection::malformed("the message must be a JSON object"))
}

/// Parses a vehicle-socket message (`{"type": "state", ...}` or `{"type": "bye"}`).
pub fn parse_client_message(v: &Value, x: &Intersection) -> Result<ClientMessage, Rejection> {
    let m = object(v)?;
    match m.get("type") {
        Some(Value::String(t)) if t == "state" => {
            Ok(ClientMessage::State(Box::new(parse_state(v, None, x)?)))
        }
        Some(Value::String(t)) if t == "bye" => match m.keys().find(|k| *k != "type") {
            Some(k) => Err(Rejection::field(k, "unknown field (a bye has only `type`)")),
            None => Ok(ClientMessage::Bye),
        },
        Some(Value::String(t)) => Err(Rejection::field(
            "type",
            format!(
                "unknown message type {:?} (expected state or bye)",
                short(t)
            ),
        )),
        Some(_) => Err(Rejection::field("type", "must be a string")),
        None => Err(Rejection::field("type", "missing (expected state or bye)")),
    }
}

/// Parses a `state` body. `path_id` is the vehicle id of the URL (HTTP), which the body's
/// `vehicle_id` must then match if present; without it (WS) `vehicle_id` is required.
pub fn parse_state(
    v: &Value,
    path_id: Option<&str>,
    x: &Intersection,
) -> Result<StateReport, Rejection> {
    let m = object(v)?;
    if let Some(k) = m.keys().find(|k| !STATE_FIELDS.contains(&k.as_str())) {
        return Err(Rejection::field(k, "unknown field"));
    }
    match m.get("type") {
        None => {}
        Some(Value::String(t)) if t == "state" => {}
        Some(_) => return Err(Rejection::field("type", "must be \"state\" if present")),
    }
    let body_id = match m.get("vehicle_id") {
        None | Some(Value::Null) => None,
        Some(Value::String(s)) => Some(s.as_str()),
        Some(_) => return Err(Rejection::field("vehicle_id", "must be a string")),
    };
    let vehicle_id = match (path_id, body_id) {
        (Some(p), Some(b)) if p != b => {
            return Err(Rejection::new(
                axum::http::StatusCode::BAD_REQUEST,
                "vehicle_mismatch",
                "the body's vehicle_id is not the vehicle of the URL",
            )
            .with_field("vehicle_id"))
        }
        (Some(p), _) => p,
        (None, Some(b)) => b,
        (None, None) => return Err(Rejection::field("vehicle_id", "missing")),
    };
    check_id(vehicle_id)?;
    let session = opt_uint(m, "session")?;
    let seq = uint(m, "seq")?;
    let sent_at_ms = uint(m, "sent_at_ms")?;
    let route = route(m, x)?;
    let report = VehicleReport {
        id: vehicle_id.to_string(),
        route,
        x_m: num(m, "x_m")?,
        y_m: num(m, "y_m")?,
        heading_rad: num(m, "heading_rad")?,
        speed_mps: num(m, "speed_mps")?,
        accel_mps2: num(m, "accel_mps2")?,
        steer_rad: num(m, "steer_rad")?,
        kappa: opt_num(m, "kappa")?.unwrap_or(0.0),
        length_m: opt_num(m, "length_m")?,
        width_m: opt_num(m, "width_m")?,
        report_age_ms: 0.0,
        ghost: false,
    };
    report.validate().map_err(snapshot_rejection)?;
    Ok(StateReport {
        vehicle_id: vehicle_id.to_string(),
        session,
        seq,
        sent_at_ms,
        report,
    })
}

/// Checks a vehicle id with the engine's rule.
pub fn check_id(id: &str) -> Result<(), Rejection> {
    check_vehicle_id(id).map_err(snapshot_rejection)
}

/// The engine's validation errors as rejections naming the field.
pub fn snapshot_rejection(e: SnapshotError) -> Rejection {
    use axum::http::StatusCode;
    match &e {
        SnapshotError::InvalidId { reason, .. } => Rejection::new(
            StatusCode::BAD_REQUEST,
            "invalid_vehicle_id",
            format!("vehicle id is invalid: {reason} (1-64 of [A-Za-z0-9_.-])"),
        )
        .with_field("vehicle_id"),
        SnapshotError::InvalidField {
            field,
            value,
            reason,
            ..
        } => Rejection::new(
            StatusCode::UNPROCESSABLE_ENTITY,
            "out_of_range",
            format!("`{field}` = {value}: {reason}"),
        )
        .with_field(*field),
        SnapshotError::UnknownRoute { route, .. } => Rejection::new(
            StatusCode::UNPROCESSABLE_ENTITY,
            "unknown_route",
            format!("no route {:?} at this intersection", short(route)),
        )
        .with_field("route"),
        other => Rejection::new(
            StatusCode::UNPROCESSABLE_ENTITY,
            "invalid_state",
            other.to_string(),
        ),
    }
}

/// At most 64 characters of client text, for echoing in a detail.
fn short(s: &str) -> String {
    s.chars().take(64).collect()
}

fn num(m: &Map<String, Value>, k: &str) -> Result<f64, Rejection> {
    opt_num(m, k)?.ok_or_else(|| Rejection::field(k, "missing"))
}

fn opt_num(m: &Map<String, Value>, k: &str) -> Result<Option<f64>, Rejection> {
    match m.get(k) {
        None | Some(Value::Null) => Ok(None),
        Some(Value::Number(n)) => n
            .as_f64()
            .filter(|v| v.is_finite())
            .map(Some)
            .ok_or_else(|| Rejection::field(k, "must be a finite number")),
        Some(_) => Err(Rejection::field(k, "must be a number")),
    }
}

/// A non-negative integer. JSON Schema counts `2.0` as the integer 2, so a number with a zero
/// fraction is taken as well, up to 2^53 (beyond it a float is no longer exact).
fn uint(m: &Map<String, Value>, k: &str) -> Result<u64, Rejection> {
    opt_uint(m, k)?.ok_or_else(|| Rejection::field(k, "missing"))
}

fn opt_uint(m: &Map<String, Value>, k: &str) -> Result<Option<u64>, Rejection> {
    const EXACT_MAX: f64 = 9_007_199_254_740_992.0;
    let bad = || Rejection::field(k, "must be a non-negative integer");
    match m.get(k) {
        None | Some(Value::Null) => Ok(None),
        Some(Value::Number(n)) => match (n.as_u64(), n.as_f64()) {
            (Some(u), _) => Ok(Some(u)),
            (None, Some(f)) if f >= 0.0 && f.fract() == 0.0 && f <= EXACT_MAX => Ok(Some(f as u64)),
            _ => Err(bad()),
        },
        Some(_) => Err(bad()),
    }
}

/// A route by id (`"M1-inside-left"`) or by parts (`{"entry", "lane", "movement"}`).
fn route(m: &Map<String, Value>, x: &Intersection) -> Result<String, Rejection> {
    let unknown = |r: String| {
        snapshot_rejection(SnapshotError::UnknownRoute {
            id: String::new(),
            route: r,
        })
    };
    match m.get("route") {
        None | Some(Value::Null) => Err(Rejection::field("route", "missing")),
        Some(Value::String(id)) => match x.route_index(id) {
            Some(i) => Ok(x.routes[i].id.clone()),
            None => Err(unknown(id.clone())),
        },
        Some(Value::Object(parts)) => {
            if let Some(k) = parts
                .keys()
                .find(|k| !["entry", "lane", "movement"].contains(&k.as_str()))
            {
                return Err(Rejection::field(&format!("route.{k}"), "unknown field"));
            }
            let part = |k: &str| match parts.get(k) {
                Some(Value::String(s)) => Ok(s.as_str()),
                Some(_) => Err(Rejection::field(&format!("route.{k}"), "must be a string")),
                None => Err(Rejection::field(&format!("route.{k}"), "missing")),
            };
            let (entry, lane, movement) = (part("entry")?, part("lane")?, part("movement")?);
            let movement = match movement {
                "left" => Movement::Left,
                "straight" => Movement::Straight,
                "right" => Movement::Right,
                _ => {
                    return Err(Rejection::field(
                        "route.movement",
                        "must be left, straight or right",
                    ))
                }
            };
            match x.route_by_parts(entry, lane, movement) {
                Some(i) => Ok(x.routes[i].id.clone()),
                None => Err(unknown(format!(
                    "{}-{}-{}",
                    short(entry),
                    short(lane),
                    movement.as_str()
                ))),
            }
        }
        Some(_) => Err(Rejection::field(
            "route",
            "must be a route id string or {entry, lane, movement}",
        )),
    }
}

/// One decision as sent to its vehicle (`decision` message; REST `decision` member).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DecisionMsg {
    #[serde(rename = "type")]
    pub type_: &'static str,
    pub vehicle_id: String,
    pub tick: u64,
    /// Per vehicle, increasing by one with every decision the vehicle is given.
    pub seq: u64,
    pub issued_at_ms: u64,
    pub valid_until_ms: u64,
    /// Set when the message is sent.
    pub server_time_ms: u64,
    pub accel_mps2: f64,
    pub steer_rad: f64,
    pub class: &'static str,
    pub mode: GameMode,
    pub player: bool,
    pub participation: f64,
    /// The vehicle's place in the safety supervisor's priority order (0 goes first); `null`
    /// when the supervisor is switched off.
    pub priority: Option<u32>,
    pub fallback: &'static str,
    /// Whether the safety supervisor replaced the game's command.
    pub overridden: bool,
    /// Why the decision is not the game's own solution: the fallback's reason, the held
    /// vehicle's, and each of the supervisor's overrides.
    pub reasons: Vec<String>,
    pub stale: bool,
    pub implausible: bool,
    pub leader: Option<String>,
    pub conflict_with: Option<String>,
    pub report_seq: u64,
    pub report_sent_at_ms: u64,
}

impl DecisionMsg {
    /// The message for an engine decision.
    #[allow(clippy::too_many_arguments)]
    pub fn from_decision(
        d: &Decision,
        tick: u64,
        seq: u64,
        issued_at_ms: u64,
        valid_until_ms: u64,
        mode: GameMode,
        from: ReportRef,
    ) -> DecisionMsg {
        let mut reasons: Vec<String> = d.reason.iter().cloned().collect();
        reasons.extend(d.overrides.iter().map(|r| r.describe()));
        let implausible = from.implausible || d.isolated;
        if from.implausible {
            reasons
                .push("implausible jump in the vehicle's reports: held as an obstacle".to_string());
        }
        DecisionMsg {
            type_: "decision",
            vehicle_id: d.vehicle_id.clone(),
            tick,
            seq,
            issued_at_ms,
            valid_until_ms,
            server_time_ms: issued_at_ms,
            accel_mps2: d.accel_mps2,
            steer_rad: d.steer_rad,
            class: d.class.as_str(),
            mode,
            player: d.player,
            participation: d.participation,
            priority: d.priority,
            fallback: d.fallback.as_str(),
            overridden: d.overridden(),
            reasons,
            stale: d.stale && !from.implausible,
            implausible,
            leader: d.leader.clone(),
            conflict_with: d.conflict.as_ref().map(|c| c.vehicle_id.clone()),
            report_seq: from.seq,
            report_sent_at_ms: from.sent_at_ms,
        }
    }

    /// The message as sent at `now_ms` (`server_time_ms`).
    pub fn sent_at(mut self, now_ms: u64) -> DecisionMsg {
        self.server_time_ms = now_ms;
        self
    }

    /// The JSON text with `server_time_ms` set to `now_ms`.
    pub fn to_json(&self, now_ms: u64) -> String {
        text(&self.clone().sent_at(now_ms))
    }
}

/// `welcome`, the first message on every socket.
#[derive(Debug, Serialize)]
pub struct Welcome {
    #[serde(rename = "type")]
    pub type_: &'static str,
    pub protocol: &'static str,
    pub channel: &'static str,
    pub server_time_ms: u64,
    pub tick_period_ms: u32,
    pub decision_validity_ticks: u32,
    pub mode: GameMode,
    pub max_frame_bytes: u32,
}

/// `error` on a socket.
#[derive(Debug, Serialize)]
pub struct ErrorMsg<'a> {
    #[serde(rename = "type")]
    pub type_: &'static str,
    pub code: &'static str,
    pub status: u16,
    pub detail: &'a str,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub field: Option<&'a str>,
    /// The seq of the refused report, when it had a readable one.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub seq: Option<u64>,
}

impl<'a> ErrorMsg<'a> {
    pub fn of(r: &'a Rejection, seq: Option<u64>) -> ErrorMsg<'a> {
        ErrorMsg {
            type_: "error",
            code: r.code,
            status: r.status.as_u16(),
            detail: &r.detail,
            field: r.field.as_deref(),
            seq,
        }
    }
}

/// One frame of the monitor stream: the tick's input and output.
#[derive(Debug, Serialize)]
pub struct MonitorFrame<'a> {
    #[serde(rename = "type")]
    pub type_: &'static str,
    pub tick: u64,
    pub issued_at_ms: u64,
    pub mode: GameMode,
    /// Wall time of the engine's step.
    pub solve_ms: f64,
    /// The snapshot exactly as the engine received it (dead-reckoned to the tick instant).
    pub snapshot: &'a Snapshot,
    pub decisions: &'a [DecisionMsg],
    pub report: Option<&'a TickReport>,
    /// Set when the engine refused the snapshot (no decisions this tick).
    pub error: Option<String>,
}

/// `PUT /v1/mode` body.
pub fn parse_mode(v: &Value) -> Result<GameMode, Rejection> {
    let m = object(v)?;
    if let Some(k) = m.keys().find(|k| k.as_str() != "mode") {
        return Err(Rejection::field(k, "unknown field"));
    }
    match m.get("mode") {
        Some(Value::String(s)) => s.parse().map_err(|e: String| Rejection::field("mode", e)),
        Some(_) => Err(Rejection::field("mode", "must be a string")),
        None => Err(Rejection::field("mode", "missing")),
    }
}

/// A vehicle as `GET /v1/vehicles` shows it.
#[derive(Debug, Clone, Serialize)]
pub struct VehicleView {
    pub vehicle_id: String,
    pub route: String,
    /// From the vehicle's latest decision (none before its first tick).
    pub class: Option<&'static str>,
    pub connected: bool,
    pub stale: bool,
    /// Silent past `tick.drop_after_ms` and kept as a standing obstacle (`engine::retention`).
    pub ghost: bool,
    pub implausible: bool,
    pub report_seq: u64,
    pub report_sent_at_ms: u64,
    pub report_age_ms: u64,
    pub reports_accepted: u64,
    pub state: ReportedState,
    pub decision: Option<DecisionMsg>,
}

/// The reported state, as sent: the contract's `state` object of a vehicle in `GET
/// /v1/vehicles`, the fields of the engine's [`VehicleReport`] that the vehicle itself sent (its
/// id and route are the view's own fields; the report's age and ghost flag are the table's).
#[derive(Debug, Clone, Serialize)]
pub struct ReportedState {
    pub x_m: f64,
    pub y_m: f64,
    pub heading_rad: f64,
    pub speed_mps: f64,
    pub accel_mps2: f64,
    pub steer_rad: f64,
    pub kappa: f64,
    pub length_m: Option<f64>,
    pub width_m: Option<f64>,
}

impl ReportedState {
    pub fn of(r: &VehicleReport) -> ReportedState {
        ReportedState {
            x_m: r.x_m,
            y_m: r.y_m,
            heading_rad: r.heading_rad,
            speed_mps: r.speed_mps,
            accel_mps2: r.accel_mps2,
            steer_rad: r.steer_rad,
            kappa: r.kappa,
            length_m: r.length_m,
            width_m: r.width_m,
        }
    }
}

/// The answer to `POST /v1/vehicles/{id}/state[?wait=next]`.
#[derive(Serialize)]
pub struct StateAnswer {
    pub vehicle_id: String,
    pub report_seq: u64,
    pub implausible: bool,
    pub decision: Option<DecisionMsg>,
}

/// The answer to `GET /v1/vehicles`.
#[derive(Serialize)]
pub struct VehicleList {
    pub server_time_ms: u64,
    pub vehicles: Vec<VehicleView>,
}

/// Three quantiles of a time series in `GET /v1/status` (ms).
#[derive(Serialize)]
pub struct Quantiles {
    pub p50: f64,
    pub p99: f64,
    pub max: f64,
}

impl Quantiles {
    pub fn of(s: &TimeSummary) -> Quantiles {
        Quantiles {
            p50: s.p50,
            p99: s.p99,
            max: s.max,
        }
    }
}

/// Vehicles in the last tick by class (`GET /v1/status`).
#[derive(Serialize)]
#[allow(non_snake_case)] // the contract's keys are the classes' names
pub struct PerClass {
    pub RV: u32,
    pub PV: u32,
    pub OV: u32,
}

/// Decisions that were not the mode's own solution, by fallback, since the start.
#[derive(Serialize)]
pub struct FallbackCounts {
    pub p_zero: u64,
    pub noncooperative: u64,
    pub safe_stop: u64,
}

/// The answer to `GET /v1/status`.
#[derive(Serialize)]
pub struct Status {
    pub version: &'static str,
    pub protocol: &'static str,
    pub uptime_s: f64,
    pub server_time_ms: u64,
    pub tick_period_ms: u32,
    pub tick_rate_hz: f64,
    pub ticks_run: u64,
    pub overruns: u64,
    pub ticks_skipped: u64,
    pub tick_errors: u64,
    pub isolated_vehicles: u64,
    pub budget_exhausted: u64,
    pub mode: GameMode,
    pub mode_requested: Option<GameMode>,
    pub vehicles: usize,
    pub vehicles_per_class: PerClass,
    pub vehicles_stale: u32,
    pub solve_ms: Quantiles,
    pub tick_ms: Quantiles,
    pub fallbacks: FallbackCounts,
    pub ready: bool,
}

/// The answer to `PUT /v1/mode`.
#[derive(Serialize)]
pub struct ModeAnswer {
    pub mode: GameMode,
    pub previous: GameMode,
    /// When the new mode takes effect: always `next_tick`.
    pub effective: &'static str,
}

/// The answer to `GET /healthz`.
#[derive(Serialize)]
pub struct Health {
    pub status: &'static str,
}

/// The answer to `GET /readyz`.
#[derive(Serialize)]
pub struct Readiness {
    pub ready: bool,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub reason: Option<String>,
}

/// `GET /v1/intersection`: the layout as the engine holds it, serialised once at start.
pub fn intersection_json(x: &Intersection) -> String {
    serde_json::to_string(x).unwrap_or_default()
}

/// A message's JSON text (a socket frame).
pub fn text<T: Serialize>(msg: &T) -> String {
    serde_json::to_string(msg).unwrap_or_default()
}
