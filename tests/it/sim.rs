//! The safety campaign and the simulator's contract: every paper case in every mode, random
//! traffic over many seeds at two demands, and adversarial vehicles, with zero collisions among
//! compliant vehicles and zero gridlocks (long stops in queues are not failures).

use intersection_manager::arrivals::Behaviour;
use intersection_manager::config::{Config, GameMode, OrderTimeWeight};
use intersection_manager::engine::Intersection;
use intersection_manager::scenarios::paper_case_names;
use intersection_manager::sim::scenario::build;
use intersection_manager::sim::{run, SimOptions, SimResult};

fn sim(
    name: &str,
    mode: GameMode,
    seed: u64,
    demand: Option<f64>,
    duration_s: Option<f64>,
    adversaries: Vec<(String, Behaviour)>,
) -> SimResult {
    let options = SimOptions {
        mode,
        seed,
        duration_s,
        adversaries,
        ..Default::default()
    };
    sim_of(&Config::default(), name, demand, &options)
}

/// [`sim`] of a paper case with a configuration of its own.
fn sim_with(cfg: &Config, name: &str, mode: GameMode) -> SimResult {
    let options = SimOptions {
        mode,
        ..Default::default()
    };
    sim_of(cfg, name, None, &options)
}

/// Builds the scenario on `cfg`'s layout and runs it.
fn sim_of(cfg: &Config, name: &str, demand: Option<f64>, options: &SimOptions) -> SimResult {
    let x = Intersection::from_config(cfg).unwrap();
    let sc = build(name, &x, demand, options.seed).unwrap();
    run(cfg, &sc, options, &mut |_, _, _| {}).unwrap()
}

/// No collision among compliant vehicles, no gridlock, and waiting never circular but through
/// an obstacle (ARCHITECTURE.md, "Waiting is never circular").
fn assert_safe(r: &SimResult, what: &str) {
    assert_eq!(
        r.collisions, 0,
        "{what}: collisions among compliant vehicles {:?}",
        r.collision_list
    );
    assert_eq!(r.gridlocks, 0, "{what}: gridlocks");
    assert_eq!(r.wait_cycle_ticks, 0, "{what}: ticks with a wait cycle");
}

#[test]
fn every_paper_case_in_every_mode_is_safe_and_completes() {
    let mut checked = 0;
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
            // Occupancy of each conflict point is exclusive in time, and every crossing or
            // merging pair has its post-encroachment time (every vehicle left, so each
            // passed its points), even where the first had left the zone before the second
            // came.
            for p in r.pairs.iter().filter(|p| p.kind != "following") {
                let pet = p
                    .pet_s
                    .unwrap_or_else(|| panic!("{what}: {}–{} has no PET", p.a, p.b));
                assert!(pet >= 1.0, "{what}: {}–{} PET {pet}", p.a, p.b);
                checked += 1;
            }
        }
    }
    assert!(checked >= 70, "only {checked} PETs checked");
}

/// The paper's Case 1 behaviour (docs/MODEL.md, Appendix A), with the supervisor on: the system velocity
/// ranks F > D > C > B > A > E, V1 gets faster as κ1 rises (A < B < C), and every system
/// velocity lies within ±25 % of the paper's.
#[test]
fn case1_orders_as_the_paper_with_the_supervisor() {
    let paper = [
        ("a", 4.89),
        ("b", 5.28),
        ("c", 5.46),
        ("d", 5.68),
        ("e", 4.42),
        ("f", 6.37),
    ];
    let runs: Vec<(&str, SimResult)> = paper
        .iter()
        .map(|(s, _)| {
            let r = sim(
                &format!("paper-case1-{s}"),
                GameMode::Fuzzy,
                0,
                None,
                None,
                vec![],
            );
            (*s, r)
        })
        .collect();
    let system = |s: &str| runs.iter().find(|r| r.0 == s).unwrap().1.system_v_rms_mps;
    let v1 = |s: &str| {
        let r = &runs.iter().find(|r| r.0 == s).unwrap().1;
        r.vehicles.iter().find(|v| v.id == "V1").unwrap().v_rms_mps
    };
    let ranking = ["f", "d", "c", "b", "a", "e"];
    for w in ranking.windows(2) {
        assert!(
            system(w[0]) > system(w[1]),
            "system v_rms {} {} is not above {} {}",
            w[0],
            system(w[0]),
            w[1],
            system(w[1])
        );
    }
    assert!(
        v1("a") < v1("b") && v1("b") < v1("c"),
        "V1 v_rms A {} B {} C {}",
        v1("a"),
        v1("b"),
        v1("c")
    );
    for (s, p) in paper {
        let ours = system(s);
        assert!(
            (ours / p - 1.0).abs() <= 0.25,
            "case 1 {s}: system v_rms {ours} against the paper's {p}"
        );
    }
}

/// The supervisor's TTC rule (`safety.ttc_min_s`, docs/MODEL.md §8): in paper Case 3, V3 keeps
/// the time gap behind V1 at their crossing while both turn inside the zone, and no pair of the
/// case ends below min(1.5 s, its start), in every mode. (With the footprints drawn along the
/// tangent, before session 28, V1–V3 fell from 1.60 s to 1.48 s without the rule; on bodies
/// turned by their side slip it keeps 1.54 s without it too, so whether the rule acts is
/// checked on the engine, `the_ttc_rule_caps_and_the_capped_pair_keeps_the_bound_a_tick_later`.)
#[test]
fn the_ttc_rule_keeps_case_3s_pairs_above_the_bound() {
    let below = |r: &SimResult| -> Vec<String> {
        r.pairs
            .iter()
            .filter_map(|p| {
                let (min, start) = (p.min_ttc_s?, p.start_ttc_s.unwrap_or(f64::INFINITY));
                (min < start.min(1.5) - 1e-9)
                    .then(|| format!("{}–{} {min:.3} (start {start:.3})", p.a, p.b))
            })
            .collect()
    };
    let mut checked = 0;
    for mode in [
        GameMode::Fuzzy,
        GameMode::Grand,
        GameMode::Noncooperative,
        GameMode::Fcfs,
    ] {
        let on = sim_with(&Config::default(), "paper-case3", mode);
        assert_safe(&on, "paper-case3 with the TTC rule");
        assert_eq!(below(&on), Vec::<String>::new(), "{mode} with the rule");
        checked += on.pairs.iter().filter(|p| p.min_ttc_s.is_some()).count();
    }
    assert!(checked >= 20, "only {checked} pairs with a TTC checked");
}

/// Paper Case 3: the four left-turners start inside the zone, committed, and whatever the
/// order one of them must yield inside the zone to another ("Why Case 3 still has emergency
/// stops" in docs/RESULTS.md). The vehicle it yields to keeps its plan's pace, as one that a
/// vehicle waits for at its line does (docs/MODEL.md §8.8 item 7). Before, only waits at a
/// line counted: the first leader, V1, cleared at the game's gentle 0.2–0.3 m/s², and every
/// game mode ended below `fcfs` (fuzzy 5.48 against 5.60 m/s).
#[test]
fn case_3s_game_modes_end_above_fcfs() {
    let fcfs = sim("paper-case3", GameMode::Fcfs, 0, None, None, vec![]);
    assert_safe(&fcfs, "paper-case3 fcfs");
    let mut checked = 0;
    for mode in [GameMode::Fuzzy, GameMode::Grand, GameMode::Noncooperative] {
        let r = sim("paper-case3", mode, 0, None, None, vec![]);
        assert_safe(&r, &format!("paper-case3 {mode}"));
        assert!(
            r.system_v_rms_mps > fcfs.system_v_rms_mps,
            "{mode}: {} against fcfs's {}",
            r.system_v_rms_mps,
            fcfs.system_v_rms_mps
        );
        checked += 1;
    }
    assert_eq!(checked, 3);
}

/// Cases 2 and 3 land within ±25 % of the paper's system velocity in the paper's modes.
#[test]
fn cases_2_and_3_speeds_are_within_a_quarter_of_the_paper() {
    for (name, mode, paper) in [
        ("paper-case2", GameMode::Noncooperative, 4.83),
        ("paper-case2", GameMode::Fuzzy, 4.96),
        ("paper-case2", GameMode::Grand, 5.23),
        ("paper-case3", GameMode::Fuzzy, 5.77),
    ] {
        let ours = sim(name, mode, 0, None, None, vec![]).system_v_rms_mps;
        assert!(
            (ours / paper - 1.0).abs() <= 0.25,
            "{name} {mode}: system v_rms {ours} against the paper's {paper}"
        );
    }
}

/// Random traffic on perfect links: safe ([`assert_safe`], which also holds the ticks with a
/// wait cycle at 0), over at least 400 ticks a run.
fn campaign(demand: f64, seeds: std::ops::Range<u64>) {
    let (mut vehicles, mut ticks) = (0, 0);
    for seed in seeds {
        let r = sim(
            "random",
            GameMode::Fuzzy,
            seed,
            Some(demand),
            Some(40.0),
            Vec::new(),
        );
        let what = format!("random {demand} veh/h seed {seed}");
        assert_safe(&r, &what);
        vehicles += r.vehicles.len();
        ticks += r.ticks;
    }
    assert!(vehicles > 0);
    assert!(ticks >= 50 * 400, "{ticks} ticks checked");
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
fn adversaries_do_not_make_compliant_vehicles_collide_or_gridlock() {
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

/// A vehicle that falls silent on its approach stops before the zone by the expiry rule. The
/// engine keeps it as a ghost where it last reported, so nobody behind it or across its path
/// runs into it, and the vehicles held behind it count as blocked, not as long stops.
#[test]
fn a_vehicle_silent_on_its_approach_is_kept_as_a_ghost() {
    let cfg = Config::default();
    let x = Intersection::from_config(&cfg).unwrap();
    let id = "R00005";
    let mut blocked = 0;
    for seed in 0..4 {
        let sc = build("random", &x, Some(300.0), seed).unwrap();
        let base = SimOptions {
            seed,
            duration_s: Some(60.0),
            record: true,
            ..Default::default()
        };
        let plain = run(&cfg, &sc, &base, &mut |_, _, _| {}).unwrap();
        let spawn = plain
            .trajectory
            .iter()
            .find(|r| r.id == id)
            .expect("the vehicle comes")
            .time_s;
        for after_s in [0.5, 3.5] {
            let options = SimOptions {
                seed,
                duration_s: Some(60.0),
                adversaries: vec![(id.to_string(), Behaviour::SilentAt(spawn + after_s))],
                ..Default::default()
            };
            let r = run(&cfg, &sc, &options, &mut |_, _, _| {}).unwrap();
            let what = format!("seed {seed}, silent {after_s} s after it came");
            assert_safe(&r, &what);
            assert_eq!(
                r.collisions_with_adversaries, 0,
                "{what}: {:?}",
                r.collision_list
            );
            blocked += r.blocked_by_adversaries;
        }
    }
    assert!(blocked > 0, "vehicles were held behind the ghost");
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

/// The simulator's reports go through the daemon's vehicle table: honest vehicles over a lossy,
/// late, noisy link at a demand that builds queues are never refused nor flagged implausible
/// (a false alarm would hold an honest vehicle as an obstacle).
#[test]
fn honest_vehicles_pass_the_daemons_acceptance_rules() {
    let cfg = Config::default();
    let x = Intersection::from_config(&cfg).unwrap();
    let mut accepted = 0;
    for seed in 0..3 {
        let sc = build("random", &x, Some(600.0), seed).unwrap();
        let options = SimOptions {
            seed,
            duration_s: Some(40.0),
            ..Default::default()
        }
        .with_lossy_link();
        let r = run(&cfg, &sc, &options, &mut |_, _, _| {}).unwrap();
        assert_eq!(r.reports_refused, 0, "seed {seed}: refused reports");
        assert_eq!(r.reports_implausible, 0, "seed {seed}: implausible reports");
        assert!(
            r.reports_accepted > 0,
            "seed {seed}: no report reached the table"
        );
        accepted += r.reports_accepted;
    }
    // Three runs of 400 ticks with a dozen vehicles or more in the zone.
    assert!(accepted > 5_000, "only {accepted} reports accepted");
}

/// Throughput counts only the vehicles that left after the warm-up, per hour of the measured
/// time; delays only those that arrived after it.
#[test]
fn warm_up_excludes_what_happened_before_it() {
    let cfg = Config::default();
    let x = Intersection::from_config(&cfg).unwrap();
    let (warmup_s, duration_s) = (30.0, 60.0);
    let mut checked = 0;
    for seed in 0..2 {
        let sc = build("random", &x, Some(300.0), seed).unwrap();
        let options = SimOptions {
            seed,
            duration_s: Some(duration_s),
            warmup_s,
            ..Default::default()
        };
        let r = run(&cfg, &sc, &options, &mut |_, _, _| {}).unwrap();
        let exits: Vec<f64> = r.vehicles.iter().filter_map(|v| v.exit_time_s).collect();
        let before = exits.iter().filter(|&&e| e < warmup_s).count();
        let after = exits.iter().filter(|&&e| e >= warmup_s).count();
        assert!(before > 0, "seed {seed}: vehicles left before the warm-up");
        let want = after as f64 * 3600.0 / (r.duration_s - warmup_s);
        assert!(
            (r.throughput_vph - want).abs() < 1e-9,
            "seed {seed}: {} against {want}",
            r.throughput_vph
        );
        let measured = r
            .vehicles
            .iter()
            .filter(|v| v.exit_time_s.is_some() && v.arrival_time_s >= warmup_s)
            .count();
        assert_eq!(r.delay_s.count, measured, "seed {seed}");
        assert!(measured < exits.len());
        assert!(r
            .vehicles
            .iter()
            .all(|v| v.arrival_time_s <= v.enter_time_s));
        assert!(r.los.is_some());
        checked += 1;
    }
    assert_eq!(checked, 2);
}

/// The arrival stream depends only on (seed, demand): two modes see the same vehicles arrive
/// at the same times on the same routes with the same κ (they may let them in at other times).
#[test]
fn every_mode_meets_the_same_arrivals() {
    let a = sim(
        "random",
        GameMode::Fuzzy,
        3,
        Some(600.0),
        Some(40.0),
        Vec::new(),
    );
    let b = sim(
        "random",
        GameMode::Grand,
        3,
        Some(600.0),
        Some(40.0),
        Vec::new(),
    );
    let mut common = 0;
    for va in &a.vehicles {
        if let Some(vb) = b.vehicles.iter().find(|v| v.id == va.id) {
            assert_eq!(
                (va.arrival_time_s, &va.route, va.kappa),
                (vb.arrival_time_s, &vb.route, vb.kappa),
                "{}",
                va.id
            );
            common += 1;
        }
    }
    assert!(common > 20, "{common} vehicles in both runs");
    let arrived = |r: &SimResult| r.vehicles.len() + r.waiting_to_enter as usize;
    assert_eq!(arrived(&a), arrived(&b), "the same number arrived");
}

/// Drawn adversaries depend on the seed: the same run twice has the same ones, and some.
#[test]
fn drawn_adversaries_are_seeded_and_safe() {
    let cfg = Config::default();
    let x = Intersection::from_config(&cfg).unwrap();
    let sc = build("random", &x, Some(300.0), 4).unwrap();
    let options = SimOptions {
        seed: 4,
        duration_s: Some(60.0),
        adversary_rate: 0.3,
        ..Default::default()
    };
    let r1 = run(&cfg, &sc, &options, &mut |_, _, _| {}).unwrap();
    let r2 = run(&cfg, &sc, &options, &mut |_, _, _| {}).unwrap();
    let bad = |r: &SimResult| -> Vec<String> {
        r.vehicles
            .iter()
            .filter(|v| !v.compliant)
            .map(|v| v.id.clone())
            .collect()
    };
    assert_eq!(bad(&r1), bad(&r2));
    assert!(
        !bad(&r1).is_empty(),
        "some of {} vehicles misbehave",
        r1.vehicles.len()
    );
    assert_safe(&r1, "adversary rate 0.3");
}

/// The baselines pass the safety suite the game passes: every paper case, random traffic on
/// perfect and on lossy links at two demands, and the adversarial set-ups, with zero collisions
/// and zero gridlocks among compliant vehicles.
#[test]
fn baselines_pass_the_safety_suite() {
    let cfg = Config::default();
    let x = Intersection::from_config(&cfg).unwrap();
    let mut runs = 0;
    let mut vehicles = 0;
    for mode in [GameMode::Fcfs, GameMode::Signal] {
        for name in paper_case_names() {
            let r = sim(&name, mode, 0, None, Some(200.0), Vec::new());
            assert_safe(&r, &format!("{name} {mode}"));
            assert_eq!(
                r.completed as usize,
                r.vehicles.len(),
                "{name} {mode}: all leave"
            );
            runs += 1;
            vehicles += r.vehicles.len();
        }
        for demand in [300.0, 600.0] {
            for seed in 0..8 {
                for lossy in [false, true] {
                    let r = random_minute(&cfg, &x, mode, demand, seed, lossy);
                    assert_safe(&r, &format!("{mode} {demand} seed {seed} lossy {lossy}"));
                    runs += 1;
                    vehicles += r.vehicles.len();
                }
            }
        }
        for (name, id, b) in [
            ("paper-case3", "V1", Behaviour::IgnoresDecisions),
            ("paper-case3", "V3", Behaviour::SilentAt(1.0)),
            ("random", "R00010", Behaviour::StopsInConflictZone(8.0)),
            ("random", "R00010", Behaviour::SilentAt(20.0)),
        ] {
            let r = sim(name, mode, 1, None, Some(90.0), vec![(id.to_string(), b)]);
            assert_safe(&r, &format!("{mode} {name} {id} {b:?}"));
            runs += 1;
        }
    }
    assert_eq!(runs, 2 * (paper_case_names().len() + 32 + 4));
    assert!(vehicles > 1000, "{vehicles} vehicles");
}

/// The game's modes without the order planner (`schedule.game_slots = false`, the supervisor's
/// own first-come-first-served order, kept for comparison) stay safe: random traffic on perfect
/// and lossy links and Case 3, in every game mode. (The default, with the planner, is what every
/// other test here runs.)
#[test]
fn game_without_the_order_planner_is_safe() {
    let mut cfg = Config::default();
    cfg.schedule.game_slots = false;
    let x = Intersection::from_config(&cfg).unwrap();
    let mut runs = 0;
    for mode in GameMode::ALL {
        for seed in 0..3 {
            for lossy in [false, true] {
                let r = random_minute(&cfg, &x, mode, 300.0, seed, lossy);
                assert_safe(&r, &format!("no planner {mode} seed {seed} lossy {lossy}"));
                runs += 1;
            }
        }
        let sc = build("paper-case3", &x, None, 0).unwrap();
        let options = SimOptions {
            mode,
            ..Default::default()
        };
        let r = run(&cfg, &sc, &options, &mut |_, _, _| {}).unwrap();
        assert_safe(&r, &format!("no planner {mode} paper-case3"));
        runs += 1;
    }
    assert_eq!(runs, 21);
}

/// Giving way inside the zone (`schedule.give_way_in_zone`, docs/MODEL.md §8.8): with the key
/// on, in random traffic at 600 veh/h per lane (at 300 it is rarer: 3 vehicle-ticks in these 12
/// runs) the order planner puts committed vehicles after vehicles that can still stop, and the
/// runs stay safe, on perfect and lossy links in every game mode. With the
/// key off (the default) it never happens, nor under the baselines, whose orders keep every
/// committed vehicle first.
#[test]
fn committed_vehicles_give_way_inside_the_zone_only_when_the_planner_asks() {
    let off = Config::default();
    assert!(!off.schedule.give_way_in_zone, "off by default");
    let mut on = off.clone();
    on.schedule.give_way_in_zone = true;
    let x = Intersection::from_config(&on).unwrap();
    let (mut giving_way, mut runs) = (0, 0);
    for mode in GameMode::ALL {
        for seed in 0..2 {
            for lossy in [false, true] {
                let what = format!("{mode} seed {seed} lossy {lossy}");
                let r = random_minute(&on, &x, mode, 600.0, seed, lossy);
                assert_safe(&r, &what);
                giving_way += r.giving_way;
                let r = random_minute(&off, &x, mode, 600.0, seed, lossy);
                assert_eq!(r.giving_way, 0, "{what}, key off");
                runs += 2;
            }
        }
    }
    for mode in [GameMode::Fcfs, GameMode::Signal] {
        let r = random_minute(&on, &x, mode, 600.0, 0, false);
        assert_eq!(r.giving_way, 0, "{mode}");
        runs += 1;
    }
    assert_eq!(runs, 26);
    assert!(
        giving_way > 0,
        "nobody gave way inside the zone in {runs} runs"
    );
}

/// The coalition's look-ahead over the order is bounded by two keys (docs/MODEL.md §8.8,
/// item 4): with `schedule.lookahead_places = 0` or `schedule.lookahead_budget = 0` it chooses
/// nothing, so the two give the same runs (the claim order, every vehicle the same); with the
/// defaults it reorders, so at least one of these runs differs from them. All stay safe.
#[test]
fn the_look_ahead_is_bounded_by_its_keys() {
    let default = Config::default();
    let mut no_places = default.clone();
    no_places.schedule.lookahead_places = 0;
    let mut no_budget = default.clone();
    no_budget.schedule.lookahead_budget = 0;
    let x = Intersection::from_config(&default).unwrap();
    let (mut differs, mut runs) = (0, 0);
    for mode in [GameMode::Grand, GameMode::Fuzzy] {
        for seed in 0..2 {
            let what = format!("{mode} seed {seed}");
            let [d, p, b] = [&default, &no_places, &no_budget]
                .map(|cfg| random_minute(cfg, &x, mode, 600.0, seed, false));
            for r in [&d, &p, &b] {
                assert_safe(r, &what);
                runs += 1;
            }
            assert_eq!(
                format!("{:?}", p.vehicles),
                format!("{:?}", b.vehicles),
                "{what}: no places and no budget both leave the claim order"
            );
            if format!("{:?}", d.vehicles) != format!("{:?}", p.vehicles) {
                differs += 1;
            }
        }
    }
    assert_eq!(runs, 12);
    assert!(differs > 0, "the look-ahead changed none of {runs} runs");
}

/// `schedule.order_time_weight` reaches the coalitions' plan cost and nothing else (docs/MODEL.md
/// §8.8): the noncooperative claim order does not read it, so its runs are the same under
/// either weight; in the coalitions it changes at least one of these runs. All stay safe.
#[test]
fn the_order_time_weight_reaches_only_the_coalitions_plan_cost() {
    let efficiency = Config::default();
    let mut equal = efficiency.clone();
    equal.schedule.order_time_weight = OrderTimeWeight::Equal;
    let x = Intersection::from_config(&efficiency).unwrap();
    let (mut differs, mut runs) = (0, 0);
    for mode in [GameMode::Noncooperative, GameMode::Grand, GameMode::Fuzzy] {
        for seed in 0..2 {
            let what = format!("{mode} seed {seed}");
            let [e, q] =
                [&efficiency, &equal].map(|cfg| random_minute(cfg, &x, mode, 600.0, seed, false));
            for r in [&e, &q] {
                assert_safe(r, &what);
                runs += 1;
            }
            let same = format!("{:?}", e.vehicles) == format!("{:?}", q.vehicles);
            if mode == GameMode::Noncooperative {
                assert!(same, "{what}: the claim order does not weigh lost time");
            } else if !same {
                differs += 1;
            }
        }
    }
    assert_eq!(runs, 12);
    assert!(
        differs > 0,
        "the weight changed none of the coalitions' runs"
    );
}

/// One minute of random traffic under `cfg`, on perfect or lossy links.
fn random_minute(
    cfg: &Config,
    x: &Intersection,
    mode: GameMode,
    demand: f64,
    seed: u64,
    lossy: bool,
) -> SimResult {
    let sc = build("random", x, Some(demand), seed).unwrap();
    let mut options = SimOptions {
        mode,
        seed,
        duration_s: Some(60.0),
        ..Default::default()
    };
    if lossy {
        lossy_links(&mut options);
    }
    run(cfg, &sc, &options, &mut |_, _, _| {}).unwrap()
}

/// The campaign's lossy, late, noisy links (as `rsu campaign --lossy`).
fn lossy_links(options: &mut SimOptions) {
    options.report_latency_s = 0.05;
    options.decision_latency_s = 0.03;
    options.report_loss = 0.1;
    options.decision_loss = 0.1;
    options.position_noise_m = 0.05;
}

/// On identical saturated traffic the order planner serves at least what the fixed-time light
/// serves (docs/BASELINES.md, "Game-ordered slots"): platoons, and vehicles that others wait
/// for keeping their plan's pace. Before list scheduling and the pace rule the game's modes
/// served about 1,900 veh/h here against the light's 2,900. Compared as means over six seeds,
/// as the capacity target is: over seeds 0–7, one seed's throughput under fuzzy ranged
/// from 2,790 to 3,330 veh/h (sessions 10 and 12's builds), the light's from 2,826 to 2,934,
/// so a single seed can fall below the light whatever the build (seed 3 did on session 10's).
#[test]
fn the_planner_serves_at_least_what_the_light_serves_when_saturated() {
    let cfg = Config::default();
    const SEEDS: u64 = 6;
    let mut runs = 0;
    let mut mean_served = |mode: GameMode| {
        let total: f64 = (0..SEEDS)
            .map(|seed| {
                let options = SimOptions {
                    mode,
                    seed,
                    duration_s: Some(300.0),
                    warmup_s: 100.0,
                    ..Default::default()
                };
                let r = sim_of(&cfg, "random", Some(600.0), &options);
                assert_safe(&r, &format!("{mode} seed {seed} at 600 veh/h"));
                runs += 1;
                r.throughput_vph
            })
            .sum();
        total / SEEDS as f64
    };
    let light = mean_served(GameMode::Signal);
    assert!(light > 2_000.0, "the light serves {light} veh/h");
    for mode in [GameMode::Noncooperative, GameMode::Fuzzy] {
        let planner = mean_served(mode);
        assert!(
            planner >= light,
            "{mode} serves {planner} veh/h on average, the light {light}"
        );
    }
    assert_eq!(runs, 18);
}

/// `off_path` counts the compliant vehicles whose centre strayed from their path by more than
/// the conflict-area margin, and `max_offpath_m` is the farthest of them. In the paper's cases
/// every vehicle keeps within the margin, under the game's steering and under lane keeping
/// (before the yaw error counted the side slip, turners strayed up to 0.8 m), and
/// straight-through vehicles within 0.2 m.
#[test]
fn off_path_counts_the_vehicles_that_strayed_beyond_the_area_margin() {
    let margin = Config::default().intersection.conflict_area_margin_m;
    let mut checked = 0;
    for name in ["paper-case1-a", "paper-case2", "paper-case3"] {
        for mode in [GameMode::Fuzzy, GameMode::Fcfs] {
            let r = sim(name, mode, 0, None, None, vec![]);
            let compliant: Vec<_> = r.vehicles.iter().filter(|v| v.compliant).collect();
            let off = compliant
                .iter()
                .filter(|v| v.offpath_max_m > margin)
                .count();
            assert_eq!(r.off_path as usize, off, "{name} {mode}");
            let farthest = compliant
                .iter()
                .map(|v| v.offpath_max_m)
                .fold(0.0, f64::max);
            assert_eq!(r.max_offpath_m, farthest, "{name} {mode}");
            assert_eq!(r.off_path, 0, "{name} {mode}: farthest {farthest:.2} m");
            for v in compliant.iter().filter(|v| v.route.ends_with("straight")) {
                assert!(
                    v.offpath_max_m < 0.2,
                    "{name} {mode} {}: {}",
                    v.id,
                    v.offpath_max_m
                );
                checked += 1;
            }
        }
    }
    assert_eq!(checked, 10, "straight-through vehicles checked");
}

/// `hard_brakes` counts every compliant vehicle that braked harder than b_safe, whoever
/// commanded it; emergency stops count only the supervisor's overrides at b_max. So a run with
/// an emergency stop has a hard brake, and braking beyond b_safe that no emergency commanded
/// shows up only here: on lossy links, a stop the supervisor began at b_safe that a late report
/// or a lost decision makes harder. The plan's own stop at the line never asks more than b_safe
/// (since session 23; before, paper Case 2's V1 braked at 5.2 m/s² that way), so on perfect
/// links the paper's cases have no such braking.
#[test]
fn hard_brakes_count_every_vehicle_that_braked_beyond_b_safe() {
    let cfg = Config::default();
    let b_safe = cfg.safety.brake_mps2;
    let x = Intersection::from_config(&cfg).unwrap();
    let mut checked = 0;
    let mut uncounted = 0;
    let mut check = |r: &SimResult, what: &str| {
        let hard = r
            .vehicles
            .iter()
            .filter(|v| v.compliant && v.brake_max_mps2 > b_safe + 0.01)
            .count();
        assert_eq!(r.hard_brakes as usize, hard, "{what}");
        let share = r.hard_brakes_per_vehicle * r.vehicles.len() as f64;
        assert!((share - hard as f64).abs() < 1e-9, "{what}");
        if r.emergency_stops > 0 {
            assert!(
                r.hard_brakes > 0,
                "{what}: an emergency stop brakes at b_max"
            );
        }
        checked += 1;
        r.emergency_stops == 0 && r.hard_brakes > 0
    };
    for name in ["paper-case1-a", "paper-case2", "paper-case3"] {
        for mode in [GameMode::Fuzzy, GameMode::Fcfs, GameMode::Signal] {
            let r = sim(name, mode, 0, None, None, vec![]);
            let what = format!("{name} {mode}");
            assert!(
                !check(&r, &what),
                "{what}: beyond b_safe without an emergency"
            );
        }
    }
    for seed in 0..4 {
        let r = random_minute(&cfg, &x, GameMode::Fuzzy, 600.0, seed, true);
        if check(&r, &format!("lossy seed {seed}")) {
            uncounted += 1;
        }
    }
    assert_eq!(checked, 13);
    assert!(
        uncounted > 0,
        "hard braking without an emergency stop exists (lossy links)"
    );
}

/// The trajectory a run keeps for `--out` is bounded: at the bound it stops, says so, and the
/// run's measures are those of the whole run.
#[test]
fn the_trajectory_kept_for_out_is_bounded() {
    let cfg = Config::default();
    let x = Intersection::from_config(&cfg).unwrap();
    let sc = build("paper-case3", &x, None, 0).unwrap();
    let mut checked = 0;
    for (max, truncated) in [(100usize, true), (1_000_000, false)] {
        let options = SimOptions {
            record: true,
            max_trajectory_rows: max,
            ..Default::default()
        };
        let r = run(&cfg, &sc, &options, &mut |_, _, _| {}).unwrap();
        assert_eq!(r.trajectory_truncated, truncated, "{max}");
        assert_eq!(
            r.trajectory.len() == max,
            truncated,
            "{max}: {}",
            r.trajectory.len()
        );
        assert_eq!(r.completed, 8, "the run went on to its end");
        checked += 1;
    }
    assert_eq!(checked, 2);
}
