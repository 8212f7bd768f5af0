//! The paper's Case 1 vehicles as real WebSocket clients get exactly the decisions the engine
//! gives in-process for the same inputs: the monitor stream shows each tick's snapshot as the
//! engine received it; replaying those snapshots through a fresh in-process engine must give
//! bit-identical commands, and each client must have been sent exactly those.

use super::{Driver, TestServer, Ws};
use intersection_manager::engine::{Engine, Snapshot, Unlimited};
use intersection_manager::scenarios::paper_case;
use serde_json::Value;
use std::collections::BTreeMap;
use std::time::Duration;

const DECISIONS_PER_CLIENT: usize = 25;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn case1_clients_get_the_engines_decisions() {
    // A longer tick so that the solve never meets the wall-clock budget (a budget-cut solve is
    // not reproducible), even in a debug build on a busy machine.
    let s = TestServer::start("[tick]\nperiod_ms = 50\n").await;
    let v_max = s.config.limits.speed_max_mps;
    let mut monitor = Ws::connect(&s, "/v1/ws/monitor", None).await.unwrap();
    assert_eq!(monitor.recv().await["type"], "welcome");
    let case = paper_case("paper-case1-b").unwrap();
    let snapshot0 = case.snapshot(&s.intersection);
    let mut clients = Vec::new();
    for r in &snapshot0.vehicles {
        let mut d = Driver::from_report(&s, r);
        let mut ws = Ws::connect(&s, "/v1/ws", None).await.unwrap();
        clients.push(tokio::spawn(async move {
            assert_eq!(ws.recv().await["type"], "welcome");
            ws.send(&d.state()).await;
            let mut got: Vec<Value> = Vec::new();
            while got.len() < DECISIONS_PER_CLIENT {
                let m = ws.recv().await;
                assert_eq!(m["type"], "decision", "{m}");
                d.apply(&m, v_max);
                ws.send(&d.state()).await;
                got.push(m);
            }
            got
        }));
    }
    let mut frames: Vec<Value> = Vec::new();
    let collect = async {
        loop {
            let m = monitor.recv().await;
            assert_ne!(m["type"], "lagged", "the monitor fell behind: {m}");
            frames.push(m);
        }
    };
    let mut received: BTreeMap<String, Vec<Value>> = BTreeMap::new();
    let clients_done = async {
        for c in clients {
            let got = c.await.unwrap();
            received.insert(got[0]["vehicle_id"].as_str().unwrap().into(), got);
        }
    };
    tokio::select! {
        _ = collect => unreachable!(),
        _ = clients_done => {}
    }
    // A few more frames so every decision a client saw has its frame.
    for _ in 0..3 {
        frames.push(monitor.recv().await);
    }
    assert_eq!(received.len(), 3);

    // Replay every frame since the monitor connected through a fresh engine. Ticks before it
    // connected had no vehicles (the clients connected after it), which leaves an engine as
    // fresh as a new one.
    let mut engine = Engine::new(s.config.clone()).unwrap();
    let mut compared = 0;
    let mut sent: BTreeMap<(String, u64), &Value> = BTreeMap::new();
    for (id, ms) in &received {
        for m in ms {
            sent.insert((id.clone(), m["tick"].as_u64().unwrap()), m);
        }
    }
    for pair in frames.windows(2) {
        assert_eq!(
            pair[1]["tick"].as_u64().unwrap(),
            pair[0]["tick"].as_u64().unwrap() + 1,
            "monitor frames are consecutive"
        );
    }
    for f in &frames {
        assert_eq!(f["type"], "tick");
        assert!(f["error"].is_null(), "{}", f["error"]);
        assert_ne!(
            f["report"]["status"], "budget_exhausted",
            "tick {} hit the wall-clock budget; the comparison needs a complete solve",
            f["tick"]
        );
        let snap: Snapshot = serde_json::from_value(f["snapshot"].clone()).unwrap();
        let out = engine.step(&snap, &mut Unlimited).unwrap();
        let shown = f["decisions"].as_array().unwrap();
        assert_eq!(out.decisions.len(), shown.len(), "tick {}", f["tick"]);
        for (d, m) in out.decisions.iter().zip(shown) {
            assert_eq!(m["vehicle_id"], d.vehicle_id.as_str());
            assert_eq!(
                m["accel_mps2"].as_f64().unwrap().to_bits(),
                d.accel_mps2.to_bits(),
                "tick {} {}",
                f["tick"],
                d.vehicle_id
            );
            assert_eq!(
                m["steer_rad"].as_f64().unwrap().to_bits(),
                d.steer_rad.to_bits()
            );
            assert_eq!(m["class"], d.class.as_str());
            assert_eq!(m["fallback"], d.fallback.as_str());
            assert_eq!(
                m["participation"].as_f64().unwrap().to_bits(),
                d.participation.to_bits()
            );
            if let Some(c) = sent.get(&(d.vehicle_id.clone(), f["tick"].as_u64().unwrap())) {
                for k in [
                    "accel_mps2",
                    "steer_rad",
                    "class",
                    "fallback",
                    "seq",
                    "report_seq",
                ] {
                    assert_eq!(
                        c[k], m[k],
                        "{k} sent to {} at tick {}",
                        d.vehicle_id, f["tick"]
                    );
                }
                compared += 1;
            }
        }
    }
    assert!(
        compared >= 3 * DECISIONS_PER_CLIENT * 8 / 10,
        "only {compared} client decisions matched to frames"
    );
    let _ = Duration::ZERO;
    s.stop().await;
}
