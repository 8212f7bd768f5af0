//! The decision engine as a specification: game properties on the paper's snapshots, limits on
//! random snapshots, determinism, and invalid input as error values.

use intersection_manager::config::{Config, GameMode, SharedCosts};
use intersection_manager::engine::vehicle_model::{advance, State, VehicleParams};
use intersection_manager::engine::{
    BestResponseBudget, Engine, Fallback, Intersection, RecordedBudget, Snapshot, SnapshotError,
    SolveStatus, TickOutput, Unlimited, VehicleReport,
};
use intersection_manager::scenarios::{paper_case, paper_case_names};
use proptest::prelude::*;

fn engine(mode: GameMode) -> Engine {
    let mut c = Config::default();
    c.game.mode = mode;
    Engine::new(c).unwrap()
}

/// The game alone: the properties of its solutions are about what it proposes, before the
/// safety supervisor disposes.
fn game_only(mode: GameMode) -> Engine {
    let mut c = Config::default();
    c.game.mode = mode;
    // The game alone: no supervisor and no order planner capping its accelerations.
    c.safety.enabled = false;
    c.schedule.game_slots = false;
    Engine::new(c).unwrap()
}

fn case(name: &str, e: &Engine) -> Snapshot {
    paper_case(name).unwrap().snapshot(e.intersection())
}

/// Moves every vehicle of `snap` by one tick under the decisions, as an ideal vehicle would.
fn drive(e: &Engine, snap: &Snapshot, out: &TickOutput) -> Snapshot {
    let c = e.config();
    let p = VehicleParams::from_config(&c.vehicle);
    let mut next = snap.clone();
    next.tick += 1;
    for v in &mut next.vehicles {
        let d = out.decisions.iter().find(|d| d.vehicle_id == v.id).unwrap();
        let s = State {
            x_m: v.x_m,
            y_m: v.y_m,
            heading_rad: v.heading_rad,
            speed_mps: v.speed_mps,
        };
        let n = advance(
            &p,
            &s,
            d.accel_mps2,
            d.steer_rad,
            c.tick.period_s(),
            c.limits.speed_max_mps,
        );
        v.x_m = n.x_m;
        v.y_m = n.y_m;
        v.heading_rad = n.heading_rad;
        v.speed_mps = n.speed_mps;
        v.accel_mps2 = d.accel_mps2;
        v.steer_rad = d.steer_rad;
    }
    next
}

/// The snapshots of a scenario over its first `ticks` ticks in `mode`, with the engine state
/// before each.
fn trajectory(name: &str, mode: GameMode, ticks: usize) -> Vec<(Engine, Snapshot, TickOutput)> {
    trajectory_of(engine(mode), name, ticks)
}

fn trajectory_of(mut e: Engine, name: &str, ticks: usize) -> Vec<(Engine, Snapshot, TickOutput)> {
    let mut snap = case(name, &e);
    let mut out = Vec::new();
    for _ in 0..ticks {
        let before = e.clone();
        let o = e.step(&snap, &mut Unlimited).unwrap();
        let next = drive(&e, &snap, &o);
        out.push((before, snap, o));
        snap = next;
    }
    out
}

/// The reported speed of vehicle `id` in `snap`.
fn speed_of(snap: &Snapshot, id: &str) -> f64 {
    snap.vehicles
        .iter()
        .find(|v| v.id == id)
        .expect("the decision's vehicle is in the snapshot")
        .speed_mps
}

fn limits_hold(e: &Engine, snap: &Snapshot, prev_accel: &dyn Fn(&str) -> f64, out: &TickOutput) {
    let c = e.config();
    let steer_lim = c.limits.steer_limit_rad(&c.vehicle);
    let jerk_step = c.limits.jerk_max_mps3 * c.tick.period_s();
    assert_eq!(out.decisions.len(), snap.vehicles.len());
    for d in &out.decisions {
        assert!(d.accel_mps2.is_finite() && d.steer_rad.is_finite(), "{d:?}");
        assert!(
            d.accel_mps2.abs() <= c.limits.accel_max_mps2 + 1e-12,
            "{d:?}"
        );
        assert!(d.steer_rad.abs() <= steer_lim + 1e-12, "{d:?}");
        // The game's decisions keep the jerk limit, measured from the acceleration the vehicle
        // can actually have (none when standing still, or at the speed limit); the supervisor
        // may brake harder (comfort yields to safety), and then says why, but it only ever
        // lowers a decision: an overridden one never gains acceleration faster than the limit.
        let v = speed_of(snap, &d.vehicle_id);
        let mut a_prev =
            prev_accel(&d.vehicle_id).clamp(-c.limits.accel_max_mps2, c.limits.accel_max_mps2);
        if v < 0.05 {
            a_prev = a_prev.max(0.0);
        } else if v > c.limits.speed_max_mps - 0.05 {
            a_prev = a_prev.min(0.0);
        }
        if d.overridden() {
            assert!(
                d.accel_mps2 <= a_prev + jerk_step + 1e-9,
                "overridden upwards: {} after {a_prev}",
                d.accel_mps2
            );
        } else {
            assert!(
                (d.accel_mps2 - a_prev).abs() <= jerk_step + 1e-9,
                "jerk: {} after {a_prev}",
                d.accel_mps2
            );
        }
        // Side slip |β| ≤ atan(0.02·μ·g).
        let beta = (c.vehicle.rear_axle_m / (c.vehicle.front_axle_m + c.vehicle.rear_axle_m)
            * d.steer_rad.tan())
        .atan();
        assert!(beta.abs() <= (0.02 * c.vehicle.tyre_road_mu * 9.81f64).atan() + 1e-12);
    }
}

#[test]
fn every_paper_case_runs_in_every_mode_within_the_limits() {
    for name in paper_case_names() {
        for mode in GameMode::ALL {
            let traj = trajectory(&name, mode, 40);
            for (k, (_, snap, out)) in traj.iter().enumerate() {
                let prev = |id: &str| {
                    if k == 0 {
                        0.0
                    } else {
                        traj[k - 1]
                            .2
                            .decisions
                            .iter()
                            .find(|d| d.vehicle_id == id)
                            .unwrap()
                            .accel_mps2
                    }
                };
                limits_hold(&traj[0].0, snap, &prev, out);
                assert_ne!(out.report.status, SolveStatus::Failed);
            }
        }
    }
}

#[test]
fn grand_coalition_costs_no_more_in_total_than_the_noncooperative_game() {
    let (mut checked, mut ticks) = (0, 0);
    for name in paper_case_names() {
        for (_, _, out) in trajectory_of(game_only(GameMode::Grand), &name, 30) {
            ticks += 1;
            let players: Vec<_> = out.decisions.iter().filter(|d| d.player).collect();
            if players.is_empty() || players.iter().any(|d| d.fallback != Fallback::None) {
                continue;
            }
            checked += 1;
            let grand: f64 = players.iter().map(|d| d.cost).sum();
            let nc: f64 = players.iter().map(|d| d.standalone_cost.unwrap()).sum();
            assert!(
                grand <= nc + 1e-6 * (1.0 + nc.abs()),
                "{name} tick {}: grand {grand} > noncooperative {nc}",
                out.report.tick
            );
        }
    }
    // Ticks with a fallback are skipped; most must still be checked.
    assert!(
        checked * 2 >= ticks,
        "only {checked} of {ticks} ticks were checked"
    );
}

/// In the noncooperative equilibrium no vehicle can lower its own cost (with its constraint
/// penalty) by changing only its own decision within its limits.
#[test]
fn noncooperative_solution_is_an_equilibrium() {
    let penalty = Config::default().game.slack_penalty;
    let (mut checked, mut decisions) = (0, 0);
    for name in ["paper-case1-b", "paper-case2", "paper-case3"] {
        for (before, snap, out) in trajectory_of(game_only(GameMode::Noncooperative), name, 25)
            .into_iter()
            .step_by(4)
        {
            let decided: Vec<[f64; 2]> = out
                .decisions
                .iter()
                .map(|d| [d.accel_mps2, d.steer_rad])
                .collect();
            for (k, d) in out.decisions.iter().enumerate() {
                decisions += 1;
                if d.fallback != Fallback::None {
                    continue;
                }
                checked += 1;
                let at = |u: [f64; 2]| {
                    let c = before
                        .unilateral_cost(&snap, &decided, &d.vehicle_id, u)
                        .unwrap()
                        .unwrap();
                    (c.cost + penalty * c.violation, c)
                };
                let (here, c0) = at(decided[k]);
                let (a0, a1) = c0.accel_box;
                let (s0, s1) = c0.steer_box;
                let mut best = f64::INFINITY;
                for ia in 0..=20 {
                    for is in 0..=40 {
                        let u = [
                            a0 + (a1 - a0) * ia as f64 / 20.0,
                            s0 + (s1 - s0) * is as f64 / 40.0,
                        ];
                        best = best.min(at(u).0);
                    }
                }
                let tol = 1e-3 * (1.0 + here.abs());
                assert!(
                    best >= here - tol,
                    "{name} tick {} {}: own cost {here} but a unilateral change reaches {best}",
                    out.report.tick,
                    d.vehicle_id
                );
            }
        }
    }
    // Decisions with a fallback are not the equilibrium's; most must still be checked.
    assert!(
        checked * 2 >= decisions,
        "only {checked} of {decisions} decisions were checked"
    );
}

#[test]
fn fuzzy_allocation_passes_verification_on_the_paper_cases() {
    for name in paper_case_names() {
        let (_, _, out) = trajectory_of(game_only(GameMode::Fuzzy), &name, 1).remove(0);
        let v = out.report.verification.expect("fuzzy mode verifies");
        assert!(v.passed(), "{name}: {v:?}");
        for d in out.decisions.iter().filter(|d| d.player) {
            let h = d.allocated_cost.unwrap();
            assert!(
                h <= d.standalone_cost.unwrap() * (1.0 + 1e-6) + 1e-6,
                "{d:?}"
            );
        }
    }
}

#[test]
fn same_input_gives_bit_identical_decisions() {
    for mode in GameMode::ALL {
        let a = trajectory("paper-case3", mode, 15);
        let b = trajectory("paper-case3", mode, 15);
        for ((_, _, x), (_, _, y)) in a.iter().zip(&b) {
            for (p, q) in x.decisions.iter().zip(&y.decisions) {
                assert_eq!(p.accel_mps2.to_bits(), q.accel_mps2.to_bits());
                assert_eq!(p.steer_rad.to_bits(), q.steer_rad.to_bits());
            }
            assert_eq!(x.report, y.report);
        }
    }
}

#[test]
fn snapshot_order_does_not_matter() {
    let mut e1 = engine(GameMode::Fuzzy);
    let mut e2 = engine(GameMode::Fuzzy);
    let snap = case("paper-case3", &e1);
    let mut rev = snap.clone();
    rev.vehicles.reverse();
    let a = e1.step(&snap, &mut Unlimited).unwrap();
    let b = e2.step(&rev, &mut Unlimited).unwrap();
    assert_eq!(a, b);
}

fn report(id: &str) -> VehicleReport {
    VehicleReport {
        id: id.to_string(),
        route: "M1-inside-left".into(),
        x_m: -20.0,
        y_m: -2.0,
        heading_rad: 0.0,
        speed_mps: 5.0,
        accel_mps2: 0.0,
        steer_rad: 0.0,
        kappa: 0.0,
        length_m: None,
        width_m: None,
        report_age_ms: 0.0,
        ghost: false,
    }
}

/// Two vehicles queued on the same incoming lane before the decision zone, bound for different
/// movements: the rear one has the front one as its leader (the lane goes on upstream of the
/// routes' start). Before, only a car within a body length of the start counted, and a load
/// test's queued cars drove into each other.
#[test]
fn a_lane_is_shared_before_its_routes_begin() {
    let mut e = engine(GameMode::Fuzzy);
    let mut checked = 0;
    for (front_route, rear_route) in [
        ("M1-inside-straight", "M1-inside-left"),
        ("M1-inside-left", "M1-inside-straight"),
        ("M1-outside-right", "M1-outside-straight"),
    ] {
        let mut front = report("front");
        front.route = front_route.into();
        front.y_m = if front_route.contains("outside") {
            -6.0
        } else {
            -2.0
        };
        front.x_m = -70.0;
        front.speed_mps = 0.0;
        let mut rear = front.clone();
        rear.id = "rear".into();
        rear.route = rear_route.into();
        rear.x_m = -77.0;
        rear.speed_mps = 3.0;
        let snap = Snapshot {
            tick: 1,
            vehicles: vec![front, rear],
        };
        let out = e.step(&snap, &mut Unlimited).unwrap();
        let d = out
            .decisions
            .iter()
            .find(|d| d.vehicle_id == "rear")
            .unwrap();
        assert_eq!(
            d.leader.as_deref(),
            Some("front"),
            "{front_route} ahead of {rear_route}"
        );
        assert!(d.accel_mps2 < 0.0, "closing on a standing leader: {d:?}");
        checked += 1;
        e.reset();
    }
    assert_eq!(checked, 3);
}

#[test]
fn invalid_snapshots_are_error_values() {
    let mut e = engine(GameMode::Fuzzy);
    type Edit = fn(&mut VehicleReport);
    let cases: Vec<(&str, Edit, &str)> = vec![
        ("nan x", |r| r.x_m = f64::NAN, "x_m"),
        ("infinite y", |r| r.y_m = f64::INFINITY, "y_m"),
        ("negative speed", |r| r.speed_mps = -1.0, "speed_mps"),
        ("absurd speed", |r| r.speed_mps = 1e6, "speed_mps"),
        ("nan heading", |r| r.heading_rad = f64::NAN, "heading_rad"),
        ("accel", |r| r.accel_mps2 = 100.0, "accel_mps2"),
        ("steer", |r| r.steer_rad = 3.0, "steer_rad"),
        ("kappa", |r| r.kappa = 1.5, "kappa"),
        ("length", |r| r.length_m = Some(0.0), "length_m"),
        ("width", |r| r.width_m = Some(f64::NAN), "width_m"),
        ("age", |r| r.report_age_ms = -5.0, "report_age_ms"),
        ("route", |r| r.route = "M9-inside-left".into(), "route"),
        ("id", |r| r.id = "bad id!".into(), "id"),
        ("long id", |r| r.id = "x".repeat(10_000), "id"),
        ("empty id", |r| r.id = String::new(), "id"),
    ];
    for (what, edit, field) in cases {
        let mut r = report("V1");
        edit(&mut r);
        let snap = Snapshot {
            tick: 1,
            vehicles: vec![report("V0"), r],
        };
        let err = e.validate(&snap).unwrap_err();
        let msg = err.to_string();
        match &err {
            SnapshotError::InvalidField { field: f, .. } => assert_eq!(*f, field, "{what}"),
            SnapshotError::UnknownRoute { .. } => assert_eq!(field, "route", "{what}"),
            SnapshotError::InvalidId { .. } => assert_eq!(field, "id", "{what}"),
            other => panic!("{what}: unexpected {other:?}"),
        }
        assert!(msg.len() < 300, "{what}: error message too long: {msg}");
        // A tick isolates the unusable vehicle and decides for the other.
        let out = e.step(&snap, &mut Unlimited).unwrap();
        assert_eq!(out.decisions.len(), 2, "{what}");
        assert_eq!(out.report.isolated, 1, "{what}");
        let bad = out.decisions.iter().find(|d| d.isolated).unwrap();
        assert!(
            bad.accel_mps2 < 0.0 && bad.fallback == Fallback::SafeStop,
            "{what}"
        );
        assert!(bad.reason.as_deref().unwrap().contains(&msg), "{what}");
        let v0 = out.decisions.iter().find(|d| d.vehicle_id == "V0").unwrap();
        assert!(!v0.isolated && v0.player, "{what}: V0 is decided as usual");
    }
    let dup = Snapshot {
        tick: 1,
        vehicles: vec![report("V1"), report("V1")],
    };
    assert!(matches!(
        e.step(&dup, &mut Unlimited),
        Err(SnapshotError::DuplicateId { .. })
    ));
    // After all that the engine still works.
    let ok = Snapshot {
        tick: 2,
        vehicles: vec![report("V1")],
    };
    assert_eq!(e.step(&ok, &mut Unlimited).unwrap().decisions.len(), 1);
}

/// The published ranges of a report's fields (what the daemon's acceptance lets through).
fn arb_in_range_report() -> impl Strategy<Value = VehicleReport> {
    use intersection_manager::engine::snapshot::ranges::*;
    let p = POSITION_ABS_MAX_M;
    (
        (-p..p, -p..p, -HEADING_ABS_MAX_RAD..HEADING_ABS_MAX_RAD),
        (0.0..SPEED_MAX_MPS, -ACCEL_ABS_MAX_MPS2..ACCEL_ABS_MAX_MPS2),
        (-STEER_ABS_MAX_RAD..STEER_ABS_MAX_RAD, -1.0..1.0f64),
        (0usize..16, 0.0..3000.0f64),
    )
        .prop_map(|((x, y, h), (v, a), (st, kappa), (ri, age))| {
            let mut r = report("ZZ-BAD");
            r.route = Intersection::from_config(&Config::default())
                .unwrap()
                .routes[ri]
                .id
                .clone();
            (r.x_m, r.y_m, r.heading_rad) = (x, y, h);
            (r.speed_mps, r.accel_mps2, r.steer_rad, r.kappa) = (v, a, st, kappa);
            r.report_age_ms = age;
            r
        })
}

proptest! {
    // Fixed seeds here and below: CI runs the same cases every time.
    #![proptest_config(ProptestConfig {
        cases: 48,
        rng_seed: proptest::test_runner::RngSeed::Fixed(0x1501a7e),
        ..ProptestConfig::default()
    })]
    /// Any report within the published ranges, moved on as a caller's dead reckoning would
    /// (up to 3 s at its own speed and steering), added to a valid snapshot: every other
    /// vehicle still gets its decision, exactly as without it or with it taken into account.
    #[test]
    fn one_vehicles_data_never_stops_the_others(
        r in arb_in_range_report(),
        reckon_s in 0.0..3.0f64,
    ) {
        let mut e = engine(GameMode::Fuzzy);
        let mut snap = case("paper-case3", &e);
        let others: Vec<String> = snap.vehicles.iter().map(|v| v.id.clone()).collect();
        let cfg = e.config().clone();
        let s = r.dead_reckoned(&cfg.vehicle, reckon_s, 70.0);
        let mut moved = r.clone();
        (moved.x_m, moved.y_m, moved.heading_rad, moved.speed_mps) =
            (s.x_m, s.y_m, s.heading_rad, s.speed_mps);
        snap.vehicles.push(moved);
        let out = e.step(&snap, &mut Unlimited).unwrap();
        prop_assert_eq!(out.decisions.len(), others.len() + 1);
        for id in &others {
            let d = out.decisions.iter().find(|d| &d.vehicle_id == id).unwrap();
            prop_assert!(!d.isolated && d.accel_mps2.is_finite() && d.steer_rad.is_finite());
        }
    }
}

/// A snapshot the engine refuses leaves its state unchanged (ARCHITECTURE.md): mid-run in paper
/// Case 3, after a refused snapshot (duplicate ids, too many vehicles) the engine decides the
/// next tick bit for bit as a copy that never saw it.
#[test]
fn a_refused_snapshot_leaves_the_engines_state_unchanged() {
    let mut c = Config::default();
    c.tick.max_vehicles = 8;
    let mut e = Engine::new(c).unwrap();
    let mut snap = case("paper-case3", &e);
    for _ in 0..15 {
        let out = e.step(&snap, &mut Unlimited).unwrap();
        snap = drive(&e, &snap, &out);
    }
    let mut refused = 0;
    let mut dup = snap.clone();
    dup.vehicles[1].id = dup.vehicles[0].id.clone();
    let mut crowd = snap.clone();
    for k in 0..2 {
        let mut extra = crowd.vehicles[0].clone();
        extra.id = format!("X{k}");
        crowd.vehicles.push(extra);
    }
    for bad in [dup, crowd] {
        let untouched = e.clone();
        assert!(e.step(&bad, &mut Unlimited).is_err());
        let after = e.clone().step(&snap, &mut Unlimited).unwrap();
        let never = untouched.clone().step(&snap, &mut Unlimited).unwrap();
        assert_eq!(after, never, "the refused snapshot changed the engine");
        refused += 1;
    }
    assert_eq!(refused, 2);
}

#[test]
fn too_many_vehicles_is_refused_and_too_many_players_are_held() {
    let mut c = Config::default();
    c.tick.max_vehicles = 3;
    let mut e = Engine::new(c.clone()).unwrap();
    let snap = Snapshot {
        tick: 0,
        vehicles: (0..4)
            .map(|k| {
                let mut r = report(&format!("V{k}"));
                r.x_m = -20.0 - 8.0 * k as f64;
                r
            })
            .collect(),
    };
    assert!(matches!(
        e.step(&snap, &mut Unlimited),
        Err(SnapshotError::TooManyVehicles { count: 4, max: 3 })
    ));
    c.tick.max_vehicles = 10;
    c.game.max_players = 2;
    let mut e = Engine::new(c).unwrap();
    let out = e.step(&snap, &mut Unlimited).unwrap();
    let players: Vec<_> = out
        .decisions
        .iter()
        .filter(|d| d.player)
        .map(|d| d.vehicle_id.as_str())
        .collect();
    assert_eq!(
        players,
        vec!["V0", "V1"],
        "the two nearest the conflict zone play"
    );
    for d in out.decisions.iter().filter(|d| !d.player) {
        assert_eq!(d.fallback, Fallback::SafeStop);
        assert!(d.reason.as_deref().unwrap().contains("max_players"));
    }
}

#[test]
fn stale_vehicles_are_held_and_get_safe_commands() {
    let mut e = engine(GameMode::Fuzzy);
    let mut snap = case("paper-case1-b", &e);
    snap.vehicles[1].report_age_ms = 1000.0;
    let out = e.step(&snap, &mut Unlimited).unwrap();
    let d = out.decisions.iter().find(|d| d.vehicle_id == "V2").unwrap();
    assert!(d.stale && !d.player);
    assert_eq!(d.fallback, Fallback::SafeStop);
    assert!(d.accel_mps2 < 0.0, "a stale RV is told to brake: {d:?}");
}

/// Nobody is asked to trust a stale vehicle's estimate (ARCHITECTURE.md): behind a leader whose
/// report is 2 s old (6 m/s then), a follower is held exactly as behind a leader standing where
/// braking at b_max since that report would have stopped it, 6²/(2·8) = 2.25 m on, not where
/// the report put it, nor as far on as it could have driven (12 m).
#[test]
fn a_stale_leader_counts_as_standing_where_it_can_have_stopped() {
    let follower = |x_m: f64| {
        let mut r = report("F");
        r.x_m = x_m;
        r.speed_mps = 6.0;
        r
    };
    let leader = |x_m: f64, speed_mps: f64, age_ms: f64| {
        let mut r = report("L");
        r.x_m = x_m;
        r.speed_mps = speed_mps;
        r.report_age_ms = age_ms;
        r
    };
    let command = |l: VehicleReport, f_x_m: f64| {
        let mut e = engine(GameMode::Fuzzy);
        let snap = Snapshot {
            tick: 0,
            vehicles: vec![l, follower(f_x_m)],
        };
        let out = e.step(&snap, &mut Unlimited).unwrap();
        let d = out
            .decisions
            .iter()
            .find(|d| d.vehicle_id == "F")
            .unwrap()
            .clone();
        d
    };
    let mut checked = 0;
    for f_x_m in [-34.0, -32.0, -30.0] {
        let stale = command(leader(-20.0, 6.0, 2000.0), f_x_m);
        let standing = command(leader(-20.0 + 2.25, 0.0, 0.0), f_x_m);
        assert_eq!(stale.leader.as_deref(), Some("L"));
        assert!(
            stale.overrides.iter().any(|r| r.rule() == "following"),
            "{f_x_m}: {stale:?}"
        );
        assert!(
            (stale.accel_mps2 - standing.accel_mps2).abs() < 1e-9,
            "{f_x_m}: {} behind the stale leader, {} behind the standing one",
            stale.accel_mps2,
            standing.accel_mps2
        );
        // Not where the report put it (standing there is closer: harder braking)...
        let at_report = command(leader(-20.0, 0.0, 0.0), f_x_m);
        assert!(at_report.accel_mps2 < stale.accel_mps2 - 1e-6, "{f_x_m}");
        // ...nor as far on as it could have got.
        let far_on = command(leader(-20.0 + 12.0, 0.0, 0.0), f_x_m);
        assert!(far_on.accel_mps2 > stale.accel_mps2 + 1e-6, "{f_x_m}");
        checked += 1;
    }
    assert_eq!(checked, 3);
}

fn arb_report(k: usize) -> impl Strategy<Value = (usize, f64, f64, f64, f64, f64, f64, f64, f64)> {
    (
        0usize..16,
        0.0..100.0f64,
        -0.5..0.5f64,
        -0.1..0.1f64,
        0.0..9.0f64,
        -3.0..3.0f64,
        -0.3..0.3f64,
        -1.0..1.0f64,
        0.0..500.0f64,
    )
        .prop_map(move |t| {
            let _ = k;
            t
        })
}

proptest! {
    #![proptest_config(ProptestConfig {
        cases: 64,
        rng_seed: proptest::test_runner::RngSeed::Fixed(0x11a175),
        ..ProptestConfig::default()
    })]
    #[test]
    fn decisions_on_random_snapshots_respect_the_limits(
        vs in prop::collection::vec(arb_report(0), 1..14),
        mode in prop::sample::select(GameMode::ALL.to_vec()),
    ) {
        let mut e = engine(mode);
        let x = e.intersection().clone();
        let vehicles: Vec<VehicleReport> = vs.iter().enumerate().map(|(k, &(ri, s, lat, dh, v, a, st, kappa, age))| {
            let route = &x.routes[ri % x.routes.len()];
            let p = route.path.point_at(s);
            let h = route.path.heading_at(s);
            let n = intersection_manager::engine::geometry::Vec2::from_heading(h).left();
            VehicleReport {
                id: format!("R{k}"),
                route: route.id.clone(),
                x_m: p.x + n.x * lat,
                y_m: p.y + n.y * lat,
                heading_rad: h + dh,
                speed_mps: v,
                accel_mps2: a,
                steer_rad: st,
                kappa,
                length_m: None,
                width_m: None,
                report_age_ms: age,
                ghost: false,
            }
        }).collect();
        let snap = Snapshot { tick: 0, vehicles };
        let out = e.step(&snap, &mut Unlimited).unwrap();
        let prev = |id: &str| snap.vehicles.iter().find(|v| v.id == id).unwrap().accel_mps2;
        limits_hold(&e, &snap, &prev, &out);
    }
}

/// A budget that runs out mid-solve still gives every vehicle a decision within its limits,
/// and says the solve was cut short.
#[test]
fn an_exhausted_budget_returns_the_best_iterate_so_far() {
    for n in [0u64, 3, 11] {
        let mut e = engine(GameMode::Fuzzy);
        let snap = case("paper-case3", &e);
        let out = e.step(&snap, &mut BestResponseBudget(n)).unwrap();
        assert_eq!(
            out.report.status,
            SolveStatus::BudgetExhausted,
            "budget {n}"
        );
        assert_eq!(out.decisions.len(), 8);
        limits_hold(&e, &snap, &|_| 0.0, &out);
    }
    // With room to finish, the same tick converges.
    let mut e = engine(GameMode::Fuzzy);
    let snap = case("paper-case3", &e);
    let out = e.step(&snap, &mut BestResponseBudget(10_000)).unwrap();
    assert_ne!(out.report.status, SolveStatus::BudgetExhausted);
}

/// A wall-clock budget whose deadline has passed (the game itself left to finish): the
/// coalition's look-ahead over the order stops there too, the tick says it was cut short, and
/// every vehicle is still decided within its limits. A counting budget never stops it.
#[test]
fn a_passed_deadline_cuts_the_order_planners_look_ahead() {
    struct PastDeadline;
    impl intersection_manager::engine::Budget for PastDeadline {
        fn exhausted(&mut self) -> bool {
            false
        }
        fn past_deadline(&mut self) -> bool {
            true
        }
    }
    let mut checked = 0;
    for name in ["paper-case1-a", "paper-case2"] {
        for mode in [GameMode::Grand, GameMode::Fuzzy] {
            let mut e = engine(mode);
            let snap = case(name, &e);
            let out = e.step(&snap, &mut PastDeadline).unwrap();
            assert_eq!(
                out.report.status,
                SolveStatus::BudgetExhausted,
                "{name} {mode:?}"
            );
            assert_eq!(out.decisions.len(), snap.vehicles.len());
            limits_hold(&e, &snap, &|_| 0.0, &out);
            let mut e = engine(mode);
            let out = e.step(&snap, &mut Unlimited).unwrap();
            assert_ne!(out.report.status, SolveStatus::BudgetExhausted, "{name}");
            let out = engine(mode)
                .step(&snap, &mut BestResponseBudget(10_000))
                .unwrap();
            assert_ne!(out.report.status, SolveStatus::BudgetExhausted, "{name}");
            checked += 1;
        }
    }
    // Noncooperative has no look-ahead to cut.
    let mut e = engine(GameMode::Noncooperative);
    let snap = case("paper-case1-a", &e);
    let out = e.step(&snap, &mut PastDeadline).unwrap();
    assert_ne!(out.report.status, SolveStatus::BudgetExhausted);
    assert_eq!(checked, 4);
}

/// A tick whose wall-clock deadline passed in the middle of the order planner's look-ahead
/// says at which check (`lookahead_cut_at`), and a [`RecordedBudget`] of its best responses and
/// that check gives the same tick again, bit for bit: what `rsu replay --verify` relies on.
/// Replayed without the check, a cut tick comes out otherwise.
#[test]
fn a_recorded_budget_replays_a_tick_cut_in_its_look_ahead() {
    /// Past its deadline from the `from`-th check on.
    struct PastFrom {
        from: u32,
        asked: u32,
    }
    impl intersection_manager::engine::Budget for PastFrom {
        fn exhausted(&mut self) -> bool {
            false
        }
        fn past_deadline(&mut self) -> bool {
            self.asked += 1;
            self.asked >= self.from
        }
    }
    let mut e = engine(GameMode::Grand);
    let mut snap = case("paper-case3", &e);
    let mut replayed = 0;
    let mut outputs = Vec::new();
    for _ in 0..10 {
        for from in [1, 2, 3, 1000] {
            let before = e.clone();
            let out = e
                .clone()
                .step(&snap, &mut PastFrom { from, asked: 0 })
                .unwrap();
            let cut = out.report.lookahead_cut_at;
            assert!(cut.is_none_or(|k| k == from), "{cut:?} {from}");
            assert_eq!(
                cut.is_some(),
                out.report.status == SolveStatus::BudgetExhausted
            );
            let budget = u64::from(out.report.stats.best_responses);
            let again = before
                .clone()
                .step(&snap, &mut RecordedBudget::new(budget, cut))
                .unwrap();
            assert_eq!(again, out, "tick {} cut at {from}", snap.tick);
            if cut.is_some() {
                // Without the check the replay runs the look-ahead to its end: another tick.
                let uncut = before
                    .clone()
                    .step(&snap, &mut RecordedBudget::new(budget, None))
                    .unwrap();
                assert_ne!(uncut, out, "tick {} cut at {from}", snap.tick);
            }
            outputs.push(out);
            replayed += 1;
        }
        let out = e.step(&snap, &mut Unlimited).unwrap();
        snap = drive(&e, &snap, &out);
    }
    assert_eq!(replayed, 40);
    let cut_early = outputs
        .iter()
        .filter(|o| o.report.lookahead_cut_at == Some(1))
        .count();
    assert!(cut_early > 0, "no tick was cut at its first check");
}

/// Stop-ability is judged at the contested conflict area (docs/MODEL.md §8.3): in paper Case 3
/// the left-turners start at the zone's edge, too close to stop before it, and where no speed
/// above the in-zone floor keeps the time gap the later one yields inside the zone by slowing
/// down; it never brakes harder than b_safe doing so (unless a rule that may brake up to b_max
/// also acts on it: an emergency, or the time gap to a leader it can still stop for, as V5 has
/// to V1 at the start since opposite left turns conflict), and the supervisor counts the ticks
/// that take it below the floor as emergencies.
#[test]
fn committed_vehicles_yield_inside_the_zone_at_the_contested_area() {
    let c = Config::default();
    let (b_safe, floor) = (c.safety.brake_mps2, c.safety.cz_min_speed_mps);
    let period = c.tick.period_s();
    let mut yields = 0;
    for (_, snap, out) in trajectory_of(Engine::new(c).unwrap(), "paper-case3", 40) {
        let mut below_floor = 0;
        for d in &out.decisions {
            let in_zone = d.overrides.iter().any(|r| r.rule() == "yield_in_zone");
            if !in_zone {
                continue;
            }
            yields += 1;
            assert!(d.committed, "{d:?}");
            let v = speed_of(&snap, &d.vehicle_id);
            let up_to_b_max = d
                .overrides
                .iter()
                .any(|r| matches!(r.rule(), "emergency" | "gap"));
            if !up_to_b_max {
                assert!(d.accel_mps2 >= -b_safe - 1e-9, "{d:?}");
            }
            if v + d.accel_mps2 * period < floor {
                below_floor += 1;
            }
        }
        assert!(
            out.report.safety.emergencies >= below_floor,
            "tick {}: {} emergencies, {below_floor} in-zone yields below the floor",
            out.report.tick,
            out.report.safety.emergencies
        );
    }
    assert!(yields > 0, "no vehicle yielded inside the zone");
}

/// `game.shared_costs`: in a coalition a leader counts its follower's cost. With the paper's
/// whole cost, the follower's efficiency term (gap / v)² falls when the leader slows, so the
/// leader is held back; counting only the follower's safety terms lets it go faster. Without
/// a coalition (noncooperative) the key changes nothing.
#[test]
fn shared_costs_decide_whether_a_leader_is_held_back_by_its_follower() {
    let decide = |mode: GameMode, shared: SharedCosts| {
        let mut c = Config::default();
        c.game.mode = mode;
        c.game.shared_costs = shared;
        c.safety.enabled = false;
        c.schedule.game_slots = false;
        let mut e = Engine::new(c).unwrap();
        let leader = report("leader");
        let mut follower = report("follower");
        follower.x_m = leader.x_m - 9.0;
        let mut snap = Snapshot {
            tick: 1,
            vehicles: vec![leader, follower],
        };
        // Two seconds: long enough for the accelerations to leave the jerk limit's box.
        for _ in 0..20 {
            let out = e.step(&snap, &mut Unlimited).unwrap();
            let of = |id: &str| out.decisions.iter().find(|d| d.vehicle_id == id).unwrap();
            let (l, f) = (of("leader"), of("follower"));
            assert_eq!(f.leader.as_deref(), Some("leader"));
            assert!(l.player && f.player, "{l:?} {f:?}");
            snap = drive(&e, &snap, &out);
        }
        (speed_of(&snap, "leader"), speed_of(&snap, "follower"))
    };
    let all = decide(GameMode::Grand, SharedCosts::All);
    let safety = decide(GameMode::Grand, SharedCosts::Safety);
    assert!(
        safety.0 > all.0 + 1e-3,
        "the leader's speed after 2 s: {} counting all, {} counting safety",
        all.0,
        safety.0
    );
    assert_eq!(
        decide(GameMode::Noncooperative, SharedCosts::All),
        decide(GameMode::Noncooperative, SharedCosts::Safety)
    );
}

/// The pace of a lane leader inside the zone (docs/MODEL.md §8.8 item 7). The forward pass
/// times a follower's slot as if its leader inside the zone were out of the way, so a leader
/// that would hold its follower back at the speed it has keeps the comfortable rate. Before,
/// grand's leader braked at up to 1.3 m/s² inside the zone for its follower's efficiency
/// term. A leader with nobody behind it is left to the game.
#[test]
fn a_leader_inside_the_zone_keeps_the_pace_its_followers_slot_needs() {
    let comfort = Config::default().schedule.comfort_accel_mps2;
    // The leader's accelerations over 1.5 s, with a follower `gap_m` behind it (or none).
    let run = |gap_m: Option<f64>| {
        let mut e = engine(GameMode::Grand);
        let mut leader = report("leader");
        leader.route = "M1-inside-straight".into();
        leader.x_m = -6.0;
        leader.speed_mps = 3.0;
        let mut vehicles = vec![leader.clone()];
        if let Some(gap_m) = gap_m {
            let mut follower = leader;
            follower.id = "follower".into();
            follower.x_m -= gap_m;
            follower.speed_mps = 6.0;
            vehicles.push(follower);
        }
        let mut snap = Snapshot { tick: 1, vehicles };
        let mut accel = Vec::new();
        for _ in 0..15 {
            let out = e.step(&snap, &mut Unlimited).unwrap();
            let of = |id: &str| out.decisions.iter().find(|d| d.vehicle_id == id);
            if gap_m.is_some() {
                assert_eq!(of("follower").unwrap().leader.as_deref(), Some("leader"));
            }
            accel.push(of("leader").unwrap().accel_mps2);
            snap = drive(&e, &snap, &out);
        }
        accel
    };
    // After the jerk limit's ramp (0.2 m/s² a tick) it is at the comfortable rate.
    let followed = run(Some(12.0));
    assert!(
        followed[10..].iter().all(|&a| a >= comfort - 1e-9),
        "followed 12 m behind: {followed:?}"
    );
    let alone = run(None);
    assert!(
        alone[10..].iter().all(|&a| a < comfort - 0.1),
        "alone: {alone:?}"
    );
}

/// A vehicle that could no longer stop before its line at the comfortable rate keeps its
/// precedence over those it went before last tick (docs/MODEL.md §8.8 item 2): a crossing
/// vehicle whose report now puts it standing at its own line, ready to claim the zone first,
/// waits for it, in every game mode. Without last tick's order (a fresh engine, the same
/// snapshot) the claim order puts that vehicle first, and the firm one must brake for it.
#[test]
fn a_vehicle_past_its_comfortable_stop_keeps_its_place_in_the_order() {
    let b_c = Config::default().schedule.comfort_brake_mps2;
    let firm = |x_m: f64| {
        let mut a = report("firm");
        a.route = "M1-inside-straight".into();
        a.x_m = x_m;
        a.speed_mps = 6.0;
        a
    };
    let crossing = |y_m: f64, speed_mps: f64| {
        let mut b = report("crossing");
        b.route = "M2-inside-straight".into();
        (b.x_m, b.y_m, b.heading_rad) = (2.0, y_m, std::f64::consts::FRAC_PI_2);
        b.speed_mps = speed_mps;
        b
    };
    let priorities = |out: &TickOutput| {
        let of = |id: &str| {
            let d = out.decisions.iter().find(|d| d.vehicle_id == id).unwrap();
            (d.priority.unwrap(), d.accel_mps2)
        };
        (of("firm"), of("crossing"))
    };
    // Tick 2: the firm vehicle 8.6 m before its slot at 6 m/s; the other standing 1 m
    // before its own, so it can reach the zone first.
    let now = Snapshot {
        tick: 2,
        vehicles: vec![firm(-18.9), crossing(-11.25, 0.0)],
    };
    let mut checked = 0;
    for mode in [GameMode::Noncooperative, GameMode::Grand, GameMode::Fuzzy] {
        let mut e = engine(mode);
        let before = Snapshot {
            tick: 1,
            vehicles: vec![firm(-19.5), crossing(-40.0, 8.0)],
        };
        let ((p_firm, _), (p_cross, _)) = priorities(&e.step(&before, &mut Unlimited).unwrap());
        assert!(
            p_firm < p_cross,
            "{mode}: the firm vehicle goes first at tick 1"
        );
        let ((p_firm, a_firm), (p_cross, _)) = priorities(&e.step(&now, &mut Unlimited).unwrap());
        assert!(p_firm < p_cross, "{mode}: it keeps its place");
        assert!(
            a_firm > -b_c,
            "{mode}: and does not brake for the other ({a_firm})"
        );
        checked += 1;
    }
    assert_eq!(checked, 3);
    let mut fresh = engine(GameMode::Noncooperative);
    let ((p_firm, a_firm), (p_cross, _)) = priorities(&fresh.step(&now, &mut Unlimited).unwrap());
    assert!(
        p_cross < p_firm,
        "without last tick's order the other claims first"
    );
    assert!(a_firm < 0.0, "and the firm vehicle must brake ({a_firm})");
}

/// The modes whose vehicles the supervisor's rules below are about: the three game modes and
/// the first-come-first-served baseline.
const SUPERVISED_MODES: [GameMode; 4] = [
    GameMode::Noncooperative,
    GameMode::Grand,
    GameMode::Fuzzy,
    GameMode::Fcfs,
];

/// A vehicle already inside a conflict area goes first there (docs/MODEL.md §8.3): one that has
/// not entered its own stretch of the area yields to it, whatever the order says. A
/// right-turner stands 1 m inside its merge area with a straight-through vehicle (it had to
/// stop there after a late yield); the straight-through vehicle, committed and first in the
/// order (it requested a tick earlier), must not drive into it. Before, only the later vehicle
/// of a pair in the order yielded, and this is how the one collision among compliant vehicles
/// in a 1,000-seed lossy campaign came about (docs/RESULTS.md). Driven for 4 s as ideal
/// vehicles, in every mode: the two never touch, and the standing vehicle is the one let go.
#[test]
fn a_vehicle_standing_in_a_conflict_area_is_not_driven_into() {
    use intersection_manager::engine::geometry::footprint::rects_overlap;
    let mut checked = 0;
    for mode in SUPERVISED_MODES {
        let mut e = engine(mode);
        let c = e.config().clone();
        let x = e.intersection().clone();
        let (turner, straight) = (
            x.route_index("M1-outside-right").unwrap(),
            x.route_index("M4-outside-straight").unwrap(),
        );
        let (_, cp) = x
            .conflicts_between(turner, straight)
            .next()
            .expect("the right turn merges with the straight-through route");
        let place = |id: &str, route: usize, s_m: f64, speed_mps: f64| {
            let r = &x.routes[route];
            let (p, yaw) = r.path.body_pose(s_m, c.vehicle.rear_axle_m);
            VehicleReport {
                id: id.into(),
                route: r.id.clone(),
                x_m: p.x,
                y_m: p.y,
                heading_rad: yaw,
                speed_mps,
                ..report(id)
            }
        };
        let (in_area_m, straight_area_m) = (cp.area_on(turner).0, cp.area_on(straight).0);
        let straight_s_m = x.routes[straight].cz_entry_s_m + 0.5;
        assert!(straight_area_m - straight_s_m > 5.0, "{straight_area_m}");
        // Tick 1: the straight-through vehicle alone, committed, claims first.
        let first = Snapshot {
            tick: 1,
            vehicles: vec![place("straight", straight, straight_s_m - 0.6, 6.0)],
        };
        let out = e.step(&first, &mut Unlimited).unwrap();
        let mut snap = drive(&e, &first, &out);
        snap.tick = 2;
        snap.vehicles
            .push(place("turner", turner, in_area_m + 1.0, 0.0));
        let mut yielded = false;
        for _ in 0..40 {
            let out = e.step(&snap, &mut Unlimited).unwrap();
            let of = |id: &str| out.decisions.iter().find(|d| d.vehicle_id == id).unwrap();
            let s = of("straight");
            yielded |= s.overrides.iter().any(|r| r.other() == Some("turner"));
            snap = drive(&e, &snap, &out);
            let body = |id: &str| {
                let v = snap.vehicles.iter().find(|v| v.id == id).unwrap();
                let p = intersection_manager::engine::geometry::path::Vec2 { x: v.x_m, y: v.y_m };
                (p, v.heading_rad, c.vehicle.length_m, c.vehicle.width_m)
            };
            assert!(
                !rects_overlap(body("straight"), body("turner")),
                "{mode}: tick {}: the straight-through vehicle touched the standing one",
                snap.tick
            );
        }
        assert!(
            yielded,
            "{mode}: the straight-through vehicle never yielded to the turner"
        );
        assert!(
            speed_of(&snap, "turner") > 1.0,
            "{mode}: the vehicle in the area is let go"
        );
        checked += 1;
    }
    assert_eq!(checked, 4);
}

/// A vehicle whose report is stale gets the engine's own safe command, and that command's
/// steer follows the path where the vehicle has most likely got to (its report moved on at its
/// speed for the report's age; a stale report is not dead-reckoned), not where it last
/// reported from. A right-turner that went stale 1 m before its arc at 6 m/s is steered onto
/// the arc. (Steered for its last position, it was steered straight for as long as it stayed
/// stale, and one such right-turner left its path by 1.56 m in a lossy campaign:
/// docs/RESULTS.md.)
#[test]
fn a_stale_vehicle_is_steered_for_where_it_has_got_to() {
    let mut checked = 0;
    for mode in SUPERVISED_MODES {
        let mut e = engine(mode);
        let c = e.config().clone();
        let x = e.intersection().clone();
        let r = &x.routes[x.route_index("M1-outside-right").unwrap()];
        let arc_s_m = (0..2000)
            .map(|k| f64::from(k) * 0.05)
            .find(|&s| r.path.curvature_at(s).abs() > 1e-6)
            .expect("a right turn has an arc");
        let s_m = arc_s_m - 1.0;
        let (p, yaw) = r.path.body_pose(s_m, c.vehicle.rear_axle_m);
        let age_ms = f64::from(c.tick.stale_after_ms) + 100.0;
        let snap = Snapshot {
            tick: 1,
            vehicles: vec![VehicleReport {
                route: r.id.clone(),
                x_m: p.x,
                y_m: p.y,
                heading_rad: yaw,
                speed_mps: 6.0,
                report_age_ms: age_ms,
                ..report("turner")
            }],
        };
        let out = e.step(&snap, &mut Unlimited).unwrap();
        let d = &out.decisions[0];
        assert_eq!(
            d.fallback,
            Fallback::SafeStop,
            "{mode}: a stale vehicle is held"
        );
        let params = VehicleParams::from_config(&c.vehicle);
        let arc_steer = params.steer_for_curvature(r.path.curvature_at(arc_s_m + 1.0));
        let straight_steer = params.steer_for_curvature(r.path.curvature_at(s_m));
        assert!(arc_steer.abs() > 0.2 && straight_steer.abs() < 1e-6);
        assert!(
            d.steer_rad * arc_steer.signum() > 0.5 * arc_steer.abs(),
            "{mode}: steer {} where the arc needs {arc_steer}",
            d.steer_rad
        );
        checked += 1;
    }
    assert_eq!(checked, 4);
}

/// `game.less_safe_relative_tolerance`: on the bench's dense queues (64 players, fuzzy) the
/// coalition's solution leaves some player a few mm/s less safe than the noncooperative one on a
/// violation of 1–2 m/s, and with the default (0) every player of those ticks falls back to the
/// noncooperative solution. A 1 % share lets part of them stay cooperative.
#[test]
fn a_relative_less_safe_tolerance_keeps_dense_ticks_cooperative() {
    use intersection_manager::bench::run_dense;
    let run = |share: f64| {
        let mut c = Config::default();
        c.game.less_safe_relative_tolerance = share;
        run_dense(&c, 64, 10, 1, &mut |_, _| {}).unwrap()
    };
    let strict = run(0.0);
    let relative = run(0.01);
    assert_eq!(strict.ticks, 10);
    assert_eq!(relative.ticks, 10);
    // The rule acts in this set-up: whole ticks sent to the noncooperative solution.
    assert!(
        strict.fallbacks_by_kind.noncooperative >= 64,
        "{:?}",
        strict.fallbacks_by_kind
    );
    assert!(
        relative.fallbacks_by_kind.noncooperative < strict.fallbacks_by_kind.noncooperative,
        "{:?} against {:?}",
        relative.fallbacks_by_kind,
        strict.fallbacks_by_kind
    );
}

/// A vehicle on its approach that does not do what it is told is found out after
/// `safety.noncompliance_ticks` and told to stop before the zone; those caps are counted as
/// `non_compliant` (the daemon's `rsu_overrides_total{rule="non_compliant"}`). Followed
/// faithfully, the same case has none.
#[test]
fn a_vehicle_that_ignores_its_decisions_is_capped_and_counted() {
    let mut checked = 0;
    for ignores in [false, true] {
        let mut e = engine(GameMode::Fuzzy);
        let mut snap = case("paper-case1-a", &e);
        let (mut caps, mut named) = (0, 0);
        for _ in 0..20 {
            let out = e.step(&snap, &mut Unlimited).unwrap();
            caps += out.report.safety.non_compliant_caps;
            let d = out.decisions.iter().find(|d| d.vehicle_id == "V1").unwrap();
            named += d
                .overrides
                .iter()
                .filter(|r| r.rule() == "non_compliant")
                .count() as u32;
            let mut next = drive(&e, &snap, &out);
            if ignores {
                // V1 coasts down at 1 m/s² whatever it is told, and says so.
                let v1 = next.vehicles.iter_mut().find(|v| v.id == "V1").unwrap();
                let was = snap.vehicles.iter().find(|v| v.id == "V1").unwrap();
                let p = VehicleParams::from_config(&e.config().vehicle);
                let s = State {
                    x_m: was.x_m,
                    y_m: was.y_m,
                    heading_rad: was.heading_rad,
                    speed_mps: was.speed_mps,
                };
                let n = advance(&p, &s, -1.0, d.steer_rad, e.config().tick.period_s(), 8.0);
                (v1.x_m, v1.y_m, v1.heading_rad) = (n.x_m, n.y_m, n.heading_rad);
                (v1.speed_mps, v1.accel_mps2) = (n.speed_mps, -1.0);
            }
            snap = next;
        }
        assert_eq!(caps, named, "the report counts what the decisions name");
        if ignores {
            assert!(
                caps > 0,
                "the vehicle that ignores its decisions was never capped"
            );
        } else {
            assert_eq!(caps, 0, "a compliant vehicle was capped as non-compliant");
        }
        checked += 1;
    }
    assert_eq!(checked, 2);
}

/// The supervisor's TTC rule (`safety.ttc_min_s`, docs/MODEL.md §8.3) acts in paper Case 3
/// (V3 behind V1 and V5 behind V3, at their crossings while they turn in the zone), and every
/// vehicle it caps is, one tick later, at least `ttc_min_s` from touching the vehicle it was
/// capped for (the path-based TTC of §9 on the driven snapshot). With the rule off it never
/// caps.
#[test]
fn the_ttc_rule_caps_and_the_capped_pair_keeps_the_bound_a_tick_later() {
    use intersection_manager::engine::geometry::path::Vec2;
    use intersection_manager::engine::geometry::ttc::{path_ttc_s, Mover};
    let ttc_caps = |e: Engine| -> Vec<(String, String, Option<f64>)> {
        let x = e.intersection().clone();
        let body = VehicleParams::from_config(&e.config().vehicle).body();
        let traj = trajectory_of(e, "paper-case3", 120);
        let mut caps = Vec::new();
        for w in traj.windows(2) {
            let ((_, _, out), (_, next, _)) = (&w[0], &w[1]);
            let mover = |id: &str| {
                let v = next.vehicles.iter().find(|v| v.id == id).unwrap();
                let route = x.route_index(&v.route).unwrap();
                let at = Vec2 { x: v.x_m, y: v.y_m };
                Mover {
                    route,
                    s_m: x.routes[route].path.project(at).s_m,
                    speed_mps: v.speed_mps,
                    body,
                }
            };
            for d in &out.decisions {
                for other in d.overrides.iter().filter(|r| r.rule() == "ttc") {
                    let other = other.other().expect("a TTC cap names its leader");
                    let ttc = path_ttc_s(&x, mover(other), mover(&d.vehicle_id));
                    caps.push((d.vehicle_id.clone(), other.to_string(), ttc));
                }
            }
        }
        caps
    };
    let mut checked = 0;
    for mode in SUPERVISED_MODES {
        let e = engine(mode);
        let bound = e.config().safety.ttc_min_s;
        let caps = ttc_caps(e);
        assert!(!caps.is_empty(), "{mode}: the rule never acted in Case 3");
        for (me, other, ttc) in &caps {
            assert!(
                ttc.is_none_or(|t| t >= bound),
                "{mode}: {me} capped for {other}, TTC a tick later {ttc:?}"
            );
            checked += 1;
        }
        let mut off = Config::default();
        off.game.mode = mode;
        off.safety.ttc_min_s = 0.0;
        let none = ttc_caps(Engine::new(off).unwrap());
        assert_eq!(none, Vec::new(), "{mode}: caps with the rule off");
    }
    assert!(checked >= 8, "only {checked} caps checked");
}
