//! The safety campaign and the simulator's contract: every paper case in every mode, random
//! traffic over many seeds at two demands, and adversarial vehicles, with zero collisions and
//! zero deadlocks among compliant vehicles.

use intersection_manager::config::{Config, GameMode};
use intersection_manager::engine::Intersection;
use intersection_manager::scenarios::paper_case_names;
use intersection_manager::sim::scenario::{build, Behaviour};
use intersection_manager::sim::{run, SimOptions, SimResult};

fn sim(
    name: &str,
    mode: GameMode,
    seed: u64,
    demand: Option<f64>,
    duration_s: Option<f64>,
    adversaries: Vec<(String, Behaviour)>,
) -> SimResult {
    let cfg = Config::default();
    let x = Intersection::from_config(&cfg).unwrap();
    let sc = build(name, &x, demand, seed).unwrap();
    let options = SimOptions {
        mode,
        seed,
        duration_s,
        adversaries,
        ..Default::default()
    };
    run(&cfg, &sc, &options, &mut |_, _, _| {}).unwrap()
}

fn assert_safe(r: &SimResult, what: &str) {
    assert_eq!(
        r.collisions, 0,
        "{what}: collisions among compliant vehicles {:?}",
        r.collision_list
    );
    assert_eq!(r.deadlocks, 0, "{what}: deadlocks");
}

#[test]
fn every_paper_case_in_every_mode_is_safe_and_completes() {
    for name in paper_case_names() {
        for mode in GameMode::ALL {
            let r = sim(&name, mode, 0, None, None, Vec::new());
            let what = format!("{name} {mode}");
            assert_safe(&r, &what);
            assert_eq!(
                r.completed as usize,
                r.vehicles.len(),
                "{what}: every vehicle leaves"
            );
            // Occupancy of each conflict point is exclusive in time.
            for p in &r.pairs {
                if let Some(pet) = p.pet_s {
                    assert!(pet >= 1.0, "{what}: {}–{} PET {pet}", p.a, p.b);
                }
            }
        }
    }
}

fn campaign(demand: f64, seeds: std::ops::Range<u64>) {
    let mut vehicles = 0;
    for seed in seeds {
        let r = sim(
            "random",
            GameMode::Fuzzy,
            seed,
            Some(demand),
            Some(40.0),
            Vec::new(),
        );
        assert_safe(&r, &format!("random {demand} veh/h seed {seed}"));
        vehicles += r.vehicles.len();
    }
    assert!(vehicles > 0);
}

#[test]
fn random_traffic_at_300_vph_seeds_0_to_50() {
    campaign(300.0, 0..50);
}

#[test]
fn random_traffic_at_300_vph_seeds_50_to_100() {
    campaign(300.0, 50..100);
}

#[test]
fn random_traffic_at_600_vph_seeds_0_to_50() {
    campaign(600.0, 0..50);
}

#[test]
fn random_traffic_at_600_vph_seeds_50_to_100() {
    campaign(600.0, 50..100);
}

#[test]
fn rush_traffic_is_safe() {
    for seed in 0..4 {
        let r = sim("rush", GameMode::Fuzzy, seed, None, Some(40.0), Vec::new());
        assert_safe(&r, &format!("rush seed {seed}"));
        assert!(
            r.completed > 10,
            "rush seed {seed}: traffic flows ({})",
            r.completed
        );
    }
}

#[test]
fn adversaries_do_not_make_compliant_vehicles_collide_or_deadlock() {
    let cases: Vec<(&str, &str, Behaviour)> = vec![
        ("paper-case3", "V1", Behaviour::IgnoresDecisions),
        ("paper-case3", "V5", Behaviour::IgnoresDecisions),
        ("paper-case3", "V3", Behaviour::SilentAt(1.0)),
        ("paper-case3", "V7", Behaviour::StopsInConflictZone(6.0)),
        ("random", "R00010", Behaviour::IgnoresDecisions),
        ("random", "R00010", Behaviour::SilentAt(20.0)),
        ("random", "R00010", Behaviour::StopsInConflictZone(8.0)),
    ];
    for (name, id, b) in cases {
        for seed in 0..3 {
            let r = sim(
                name,
                GameMode::Fuzzy,
                seed,
                None,
                Some(60.0),
                vec![(id.to_string(), b)],
            );
            assert_safe(&r, &format!("{name} {id} {b:?} seed {seed}"));
            let v = r.vehicles.iter().find(|v| v.id == id);
            assert!(
                v.is_some_and(|v| !v.compliant),
                "{name}: the adversary took part"
            );
        }
    }
}

#[test]
fn same_seed_same_run() {
    let a = sim("random", GameMode::Fuzzy, 7, None, Some(30.0), Vec::new());
    let b = sim("random", GameMode::Fuzzy, 7, None, Some(30.0), Vec::new());
    assert_eq!(a.vehicles, b.vehicles);
    assert_eq!(a.pairs, b.pairs);
}

#[test]
fn lossy_late_noisy_links_stay_safe() {
    let cfg = Config::default();
    let x = Intersection::from_config(&cfg).unwrap();
    for seed in 0..3 {
        let sc = build("random", &x, Some(300.0), seed).unwrap();
        let options = SimOptions {
            seed,
            duration_s: Some(40.0),
            report_latency_s: 0.05,
            decision_latency_s: 0.03,
            report_loss: 0.1,
            decision_loss: 0.1,
            position_noise_m: 0.05,
            ..Default::default()
        };
        let r = run(&cfg, &sc, &options, &mut |_, _, _| {}).unwrap();
        assert_safe(&r, &format!("lossy seed {seed}"));
    }
}
