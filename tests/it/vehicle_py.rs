//! `examples/vehicle.py` (Python, `websockets` only) against a server in this process: it must
//! cross the conflict zone on the daemon's decisions. Needs `python3` with `websockets`. The
//! README's test command needs only the Rust toolchain, so where they are missing the test says
//! so on stderr and checks nothing, unless `IM_REQUIRE_PYTHON=1` is set: then it fails.
//! `.ci/run` installs `websockets` and sets it, so CI always runs the script.

use crate::server::TestServer;
use std::process::Command;
use std::time::Duration;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn python_vehicle_crosses_the_zone_on_the_daemons_decisions() {
    if !python_with_websockets() {
        assert!(
            std::env::var("IM_REQUIRE_PYTHON").as_deref() != Ok("1"),
            "IM_REQUIRE_PYTHON=1 but `python3 -c 'import websockets'` fails \
             (install python3 and `pip install websockets`)"
        );
        eprintln!(
            "vehicle_py: skipped, `python3 -c 'import websockets'` fails \
             (set IM_REQUIRE_PYTHON=1 to make this a failure)"
        );
        return;
    }
    let dir = std::env::temp_dir().join(format!("rsu-it-{}-vehicle-py", std::process::id()));
    let s = TestServer::start(&format!(
        "[recorder]\ndir = {:?}\n",
        dir.display().to_string()
    ))
    .await;
    let url = format!("http://{}", s.addr);
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/examples/vehicle.py");
    let out = tokio::task::spawn_blocking(move || {
        Command::new("python3")
            .args([script, "--url", &url, "--id", "PY1", "--timeout-s", "40"])
            .output()
    })
    .await
    .unwrap()
    .expect("python3 runs (install python3 and `pip install websockets`)");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success(),
        "vehicle.py failed:\n{stdout}\n{stderr}"
    );
    let last = stdout.lines().last().expect("a final JSON line");
    let v: serde_json::Value = serde_json::from_str(last).expect("final line is JSON");
    let applied = v["decisions_applied"].as_u64().unwrap();
    assert!(applied > 20, "only {applied} decisions applied: {v}");
    assert!(v["distinct_decisions"].as_u64().unwrap() > 20, "{v}");
    assert_eq!(v["passed_zone"], true, "{v}");
    assert!(
        v["route_s_m"].as_f64().unwrap() > v["cz_exit_s_m"].as_f64().unwrap(),
        "{v}"
    );
    // The daemon saw it and, after its bye, forgets it.
    let mut gone = false;
    for _ in 0..50 {
        let r = s.get("/v1/vehicles", "/v1/vehicles").await;
        if r.body["vehicles"].as_array().is_some_and(Vec::is_empty) {
            gone = true;
            break;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    assert!(gone, "the vehicle's bye did not remove it");
    s.stop().await;
    let _ = std::fs::remove_dir_all(&dir);
}

/// Whether `python3` runs and has `websockets`.
fn python_with_websockets() -> bool {
    Command::new("python3")
        .args(["-c", "import websockets"])
        .output()
        .is_ok_and(|o| o.status.success())
}
