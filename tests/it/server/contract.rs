//! The contract: `api/openapi.yaml` and `api/asyncapi.yaml`. Every response and message the
//! server tests see is validated here against the schema documented for it (an undocumented
//! route, status or message type fails the test), and one test calls every documented route.

use super::{TestServer, Ws};
use serde_json::{json, Value};
use std::sync::OnceLock;

struct Contract {
    openapi: Value,
    asyncapi: Value,
}

fn load(name: &str) -> Value {
    let path = format!("{}/api/{name}", env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
    serde_norway::from_str(&text).unwrap_or_else(|e| panic!("{path}: {e}"))
}

fn contract() -> &'static Contract {
    static C: OnceLock<Contract> = OnceLock::new();
    C.get_or_init(|| Contract {
        openapi: load("openapi.yaml"),
        asyncapi: load("asyncapi.yaml"),
    })
}

/// Validates `instance` against `schema`, resolving `#/components/...` in `components_root`.
fn validate(schema: &Value, root: &Value, instance: &Value, what: &str) {
    let mut s = json!({ "allOf": [schema] });
    for (k, v) in root.as_object().unwrap() {
        s[k] = v.clone();
    }
    let validator = jsonschema::validator_for(&s)
        .unwrap_or_else(|e| panic!("schema for {what} does not compile: {e}"));
    let errors: Vec<String> = validator
        .iter_errors(instance)
        .map(|e| format!("{} at {}", e, e.instance_path()))
        .collect();
    assert!(
        errors.is_empty(),
        "{what}: response does not match the contract:\n{}\n{instance}",
        errors.join("\n")
    );
}

fn resolve<'a>(doc: &'a Value, v: &'a Value) -> &'a Value {
    match v.get("$ref").and_then(Value::as_str) {
        Some(r) => doc
            .pointer(r.trim_start_matches('#'))
            .unwrap_or_else(|| panic!("dangling $ref {r}")),
        None => v,
    }
}

/// Checks one HTTP response; returns its body as JSON (or a string for non-JSON bodies).
pub fn check_http(
    method: &str,
    template: &str,
    status: u16,
    content_type: &str,
    body: &str,
) -> Value {
    let doc = &contract().openapi;
    let what = format!("{method} {template} -> {status}");
    let op = doc["paths"][template]
        .get(method.to_ascii_lowercase())
        .unwrap_or_else(|| panic!("{method} {template} is not in openapi.yaml"));
    let resp = op["responses"]
        .get(status.to_string())
        .unwrap_or_else(|| panic!("{what}: status not documented; body: {body}"));
    let resp = resolve(doc, resp);
    let Some(content) = resp.get("content") else {
        assert!(
            body.is_empty(),
            "{what}: documented without a body, got {body}"
        );
        return Value::Null;
    };
    let mime = content_type.split(';').next().unwrap_or("").trim();
    let media = content
        .get(mime)
        .unwrap_or_else(|| panic!("{what}: content type {mime:?} not documented"));
    if mime.ends_with("json") {
        let v: Value =
            serde_json::from_str(body).unwrap_or_else(|e| panic!("{what}: not JSON: {e}: {body}"));
        let root = json!({ "components": doc["components"] });
        validate(&media["schema"], &root, &v, &what);
        v
    } else {
        Value::String(body.to_string())
    }
}

/// Checks one WebSocket message of `channel` against its message schema.
pub fn check_ws(channel: &str, msg: &Value) {
    let c = contract();
    let ty = msg["type"]
        .as_str()
        .unwrap_or_else(|| panic!("message without type: {msg}"));
    let ch = &c.asyncapi["channels"][channel];
    assert!(
        ch["messages"].get(ty).is_some(),
        "message type {ty:?} is not documented on channel {channel}: {msg}"
    );
    let message = resolve(&c.asyncapi, &ch["messages"][ty]);
    // The AsyncAPI document references openapi.yaml's schemas; embed that document and point
    // the references at the embedded copy.
    let openapi_text = c
        .openapi
        .to_string()
        .replace("\"#/components/", "\"#/x-openapi/components/");
    let payload_text = message["payload"]
        .to_string()
        .replace("\"openapi.yaml#/", "\"#/x-openapi/");
    let payload: Value = serde_json::from_str(&payload_text).unwrap();
    let root = json!({
        "components": c.asyncapi["components"],
        "x-openapi": serde_json::from_str::<Value>(&openapi_text).unwrap(),
    });
    validate(&payload, &root, msg, &format!("{channel} message {ty}"));
}

/// Every route of openapi.yaml answers (WebSocket routes upgrade), and every answer matches
/// the contract.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_documented_route_exists() {
    let s = TestServer::start("").await;
    let mut d = super::Driver::new(&s, "C1", "M1-inside-left", 20.0, 5.0);
    let paths = contract().openapi["paths"].as_object().unwrap().clone();
    let mut called = 0;
    for (template, ops) in &paths {
        for method in ops.as_object().unwrap().keys() {
            let m = method.to_ascii_uppercase();
            let path = template.replace("{id}", "C1");
            if template.starts_with("/v1/ws") {
                let mut ws = Ws::connect(&s, template, None).await.expect("upgrade");
                let w = ws.recv().await;
                assert_eq!(w["type"], "welcome");
                called += 1;
                continue;
            }
            let body = match (m.as_str(), template.as_str()) {
                ("POST", _) => Some(d.state()),
                ("PUT", "/v1/mode") => Some(json!({"mode": "grand"})),
                _ => None,
            };
            if m == "GET" || m == "DELETE" {
                // Make sure the vehicle exists for the routes that name it.
                let r = s.post_state("C1", &d.state(), false, None).await;
                assert_eq!(r.status, 200);
            }
            let r = s.call(&m, template, &path, None, body.as_ref()).await;
            assert!(r.status < 300, "{m} {template}: {} {}", r.status, r.body);
            called += 1;
        }
    }
    assert!(called >= 12, "only {called} routes documented");
    // An undocumented path is a problem-JSON 404 (checked against no route: by hand).
    let r = reqwest::get(s.url("/v1/nothing")).await.unwrap();
    assert_eq!(r.status(), 404);
    assert_eq!(
        r.headers()["content-type"].to_str().unwrap(),
        "application/problem+json"
    );
    s.stop().await;
}

/// `GET /` is the dashboard: an HTML page that needs nothing from elsewhere and reads only
/// routes the contract documents.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_dashboard_is_a_self_contained_page_over_documented_routes() {
    let s = TestServer::start("").await;
    let r = reqwest::get(s.url("/")).await.unwrap();
    assert_eq!(r.status(), 200);
    assert_eq!(
        r.headers()["content-type"].to_str().unwrap(),
        "text/html; charset=utf-8"
    );
    let page = r.text().await.unwrap();
    assert!(page.contains("<canvas"), "draws the intersection");
    assert!(
        !page.contains("http://") && !page.contains("https://"),
        "loads nothing from elsewhere"
    );
    let paths = contract().openapi["paths"].as_object().unwrap();
    for api in ["/v1/intersection", "/v1/vehicles", "/v1/status"] {
        assert!(page.contains(&format!("\"{api}\"")), "reads {api}");
        assert!(paths.contains_key(api), "{api} is documented");
    }
    s.stop().await;
}
