//! The `rsu` binary as users and scripts call it.

use std::process::Command;

fn rsu(args: &[&str]) -> (i32, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_rsu"))
        .args(args)
        .output()
        .expect("rsu runs");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn temp_file(name: &str, text: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("rsu-it-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

#[test]
fn check_config_prints_routes_and_conflict_points() {
    let (code, out, _) = rsu(&[
        "check-config",
        concat!(env!("CARGO_MANIFEST_DIR"), "/config/default.toml"),
    ]);
    assert_eq!(code, 0);
    assert!(out.contains("routes (16)"), "{out}");
    assert!(out.contains("conflict points (44)"), "{out}");
    assert!(out.contains("M1-inside-left"));
}

#[test]
fn check_config_json_is_the_geometry() {
    let f = temp_file(
        "one-lane.toml",
        "[intersection]\nlanes_per_arm = 1\nmovements = [[\"left\", \"straight\", \"right\"]]\n",
    );
    let (code, out, err) = rsu(&["check-config", f.to_str().unwrap(), "--format", "json"]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["routes"].as_array().unwrap().len(), 12);
    assert_eq!(v["cz_half_m"], 4.0);
    assert!(!v["conflict_points"].as_array().unwrap().is_empty());
}

#[test]
fn bad_config_fails_naming_the_key() {
    for (text, key) in [
        ("[game]\nmax_sweeps = 0\n", "game.max_sweeps"),
        ("[tick]\nperiod = 100\n", "tick.period"),
        (
            "[limits]\nspeed_max_mps = \"fast\"\n",
            "limits.speed_max_mps",
        ),
    ] {
        let f = temp_file("bad.toml", text);
        let (code, out, err) = rsu(&["check-config", f.to_str().unwrap()]);
        assert_ne!(code, 0);
        assert!(out.is_empty(), "{out}");
        assert!(err.contains(key), "{err}");
        assert_eq!(err.trim().lines().count(), 1, "one-line reason: {err}");
    }
}

#[test]
fn geometry_that_cannot_be_driven_is_refused() {
    // Steering that cannot follow even a 30 m arc makes the left turns impossible.
    let f = temp_file("stiff.toml", "[limits]\nsteer_max_deg = 1.0\n");
    let (code, _, err) = rsu(&["check-config", f.to_str().unwrap()]);
    assert_ne!(code, 0);
    assert!(err.contains("geometry") || err.contains("radius"), "{err}");
}

#[test]
fn bench_json_has_the_contract_fields() {
    let (code, out, err) = rsu(&[
        "bench",
        "--vehicles",
        "4,8",
        "--ticks",
        "5",
        "--format",
        "json",
    ]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    let r = v["results"].as_array().unwrap();
    assert_eq!(r.len(), 2);
    assert_eq!(r[0]["vehicles"], 4);
    assert_eq!(r[1]["vehicles"], 8);
    assert_eq!(r[0]["ticks"], 5);
    assert_eq!(r[0]["gate"], true);
    for k in ["p50", "p99", "max"] {
        assert!(r[0]["solve_ms"][k].as_f64().unwrap() > 0.0);
    }
    assert!(r[0]["iterations_mean"].as_f64().unwrap() >= 1.0);
}

#[test]
fn bench_of_a_paper_case_and_bad_flags() {
    let (code, out, _) = rsu(&[
        "bench",
        "--scenario",
        "paper-case3",
        "--ticks",
        "20",
        "--gate",
        "both",
    ]);
    assert_eq!(code, 0);
    assert!(out.contains("paper-case3"));
    let (code, _, err) = rsu(&["bench", "--scenario", "no-such-case"]);
    assert_ne!(code, 0);
    assert!(err.contains("no-such-case"));
    let (code, _, _) = rsu(&["bench", "--mode", "chaos"]);
    assert_ne!(code, 0);
}
