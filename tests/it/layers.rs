//! The layering the compiler does not check by itself. The sans-IO core
//! (`crates/intersection-core`) must not reach an async runtime, HTTP, sockets or TLS through
//! any dependency, however indirect (read from `Cargo.lock`, so a new transitive dependency
//! fails here), and its sources must use no clock, file, thread, process or environment API:
//! it reads neither the time nor the disk, so every driver gets the same answer for the same
//! input (ARCHITECTURE.md, "Invariants").

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

const CORE: &str = "intersection-core";

/// Crates that do IO or run tasks; none may be under the core.
const FORBIDDEN_CRATES: [&str; 12] = [
    "tokio",
    "tokio-util",
    "tokio-rustls",
    "tokio-tungstenite",
    "tungstenite",
    "axum",
    "hyper",
    "hyper-util",
    "reqwest",
    "mio",
    "socket2",
    "rustls",
];

/// Standard-library paths the core's sources must not name.
const FORBIDDEN_APIS: [&str; 10] = [
    "std::fs",
    "std::time",
    "std::thread",
    "std::env",
    "std::process",
    "std::net::Tcp",
    "std::net::Udp",
    "Instant",
    "SystemTime",
    "std::io::stdin",
];

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// Every package in Cargo.lock by name, with the names it depends on (all versions merged,
/// which can only over-approximate the graph).
fn lock_graph() -> BTreeMap<String, BTreeSet<String>> {
    let text = std::fs::read_to_string(root().join("Cargo.lock")).unwrap();
    let lock: toml::Table = text.parse().unwrap();
    let mut graph: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for p in lock["package"].as_array().unwrap() {
        let name = p["name"].as_str().unwrap().to_string();
        let deps = graph.entry(name).or_default();
        for d in p
            .get("dependencies")
            .and_then(|d| d.as_array())
            .into_iter()
            .flatten()
        {
            // "name" or "name version" when several versions are locked.
            let d = d.as_str().unwrap();
            deps.insert(d.split(' ').next().unwrap().to_string());
        }
    }
    graph
}

#[test]
fn the_core_reaches_no_runtime_http_or_socket_crate() {
    let graph = lock_graph();
    assert!(graph.contains_key(CORE), "{CORE} is not in Cargo.lock");
    let mut seen = BTreeSet::new();
    let mut todo = vec![CORE.to_string()];
    while let Some(p) = todo.pop() {
        if seen.insert(p.clone()) {
            todo.extend(graph.get(&p).into_iter().flatten().cloned());
        }
    }
    let bad: Vec<&&str> = FORBIDDEN_CRATES
        .iter()
        .filter(|c| seen.contains(**c))
        .collect();
    assert!(bad.is_empty(), "{CORE} depends on {bad:?}");
    // The check saw the core's real graph (clarabel, serde, toml and what they pull in), and
    // the same walk from the shell does find the forbidden crates.
    assert!(
        seen.len() >= 10,
        "only {} packages under {CORE}",
        seen.len()
    );
    assert!(graph["intersection-manager"].contains("tokio"));
    assert!(graph["intersection-manager"].contains(CORE));
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            rust_files(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

#[test]
fn the_cores_sources_read_no_clock_file_or_environment() {
    let mut files = Vec::new();
    rust_files(&root().join("crates/intersection-core/src"), &mut files);
    assert!(files.len() >= 30, "only {} source files found", files.len());
    let mut found = Vec::new();
    for f in &files {
        let text = std::fs::read_to_string(f).unwrap();
        for api in FORBIDDEN_APIS {
            if text.contains(api) {
                found.push(format!("{}: {api}", f.display()));
            }
        }
    }
    assert!(found.is_empty(), "{found:#?}");
}

/// Keywords that start a public item (fields are named with their units; the configuration's
/// keys are documented in `config/default.toml`, the outputs' fields in `docs/OUTPUTS.md`).
const ITEM_KEYWORDS: [&str; 9] = [
    "fn ",
    "const fn ",
    "struct ",
    "enum ",
    "trait ",
    "const ",
    "static ",
    "type ",
    "mod ",
];

/// Whether the item on line `i` has a doc comment above it (past its attributes).
fn documented(lines: &[&str], i: usize) -> bool {
    let mut j = i;
    let mut in_attribute = false;
    while j > 0 {
        j -= 1;
        let l = lines[j].trim();
        if l.starts_with("///") {
            return true;
        }
        if l.starts_with("#[") {
            in_attribute = false;
            continue;
        }
        // The inside of an attribute written over several lines, read from its end up.
        if l.ends_with(")]") || (in_attribute && !l.is_empty()) {
            in_attribute = true;
            continue;
        }
        return false;
    }
    false
}

/// The core's public API is documented: every public function, type, trait, constant and
/// module of `crates/intersection-core` has a doc comment (a module file opens with `//!`).
#[test]
fn every_public_item_of_the_core_is_documented() {
    let mut files = Vec::new();
    rust_files(&root().join("crates/intersection-core/src"), &mut files);
    let (mut checked, mut missing) = (0, Vec::new());
    for f in &files {
        let text = std::fs::read_to_string(f).unwrap();
        if !text.trim_start().starts_with("//!") {
            missing.push(format!("{}: no module doc", f.display()));
        }
        let lines: Vec<&str> = text.lines().collect();
        for (i, line) in lines.iter().enumerate() {
            let Some(rest) = line.trim_start().strip_prefix("pub ") else {
                continue;
            };
            // `pub mod x;` is documented by its file's `//!`, checked above.
            let declares_file = rest.starts_with("mod ") && rest.trim_end().ends_with(';');
            if !ITEM_KEYWORDS.iter().any(|k| rest.starts_with(k)) || declares_file {
                continue;
            }
            checked += 1;
            if !documented(&lines, i) {
                missing.push(format!("{}:{}: {}", f.display(), i + 1, line.trim()));
            }
        }
    }
    assert!(checked > 300, "only {checked} public items found");
    assert!(missing.is_empty(), "undocumented: {missing:#?}");
}

/// The supervisor does not read the risk gate (ARCHITECTURE.md): no line of its code, comments
/// aside, names the gate's weights, switch, counts or field. The gate must never be what keeps
/// vehicles apart.
#[test]
fn the_supervisor_does_not_read_the_risk_gate() {
    const GATE: [&str; 8] = [
        "w_log",
        "w_lat",
        "gate_enabled",
        "above_gate",
        "risk_field",
        "GateCounts",
        ".gates",
        "weight_on",
    ];
    let path = root().join("crates/intersection-core/src/engine/supervisor.rs");
    let text = std::fs::read_to_string(&path).unwrap();
    let mut code_lines = 0;
    let mut found = Vec::new();
    for (k, line) in text.lines().enumerate() {
        let code = line.split("//").next().unwrap_or("");
        if code.trim().is_empty() {
            continue;
        }
        code_lines += 1;
        for g in GATE {
            if code.contains(g) {
                found.push(format!("supervisor.rs:{}: {g}", k + 1));
            }
        }
    }
    assert!(code_lines > 500, "only {code_lines} lines of code read");
    assert!(found.is_empty(), "{found:#?}");
}
