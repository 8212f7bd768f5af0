//! Criterion benches of the decision engine: one tick of the paper's Case 3 (cold and warm,
//! risk gate on and off), a dense 64-vehicle tick, and one QP subproblem on both solvers.
//!
//! Run with `cargo bench --bench engine`; numbers go to docs/PERFORMANCE.md.

use criterion::{criterion_group, criterion_main, BatchSize, Criterion};
use intersection_manager::config::{Config, GameMode, QpBackend};
use intersection_manager::engine::qp::{self, Qp};
use intersection_manager::engine::vehicle_model::VehicleParams;
use intersection_manager::engine::{Engine, Snapshot, Unlimited};
use intersection_manager::scenarios::paper_case;
use intersection_manager::traffic::SimVehicle;
use std::hint::black_box;

/// The engine and snapshot of Case 3 after `ticks` closed-loop ticks.
fn case3_at(config: &Config, ticks: usize) -> (Engine, Snapshot) {
    let mut engine = Engine::new(config.clone()).unwrap();
    let x = engine.intersection().clone();
    let p = VehicleParams::from_config(&config.vehicle);
    let case = paper_case("paper-case3").unwrap();
    let mut vehicles: Vec<SimVehicle> = case
        .vehicles
        .iter()
        .map(|v| {
            let r = x.route_index(v.route).unwrap();
            let s = x.routes[r]
                .path
                .project(intersection_manager::engine::geometry::Vec2::new(
                    v.x_m, v.y_m,
                ))
                .s_m;
            SimVehicle::on_route(v.id.into(), &x, r, s, v.speed_mps, v.kappa, p)
        })
        .collect();
    let snap = |vs: &[SimVehicle], t: u64| Snapshot {
        tick: t,
        vehicles: vs.iter().map(|v| v.report(&x, 0.0)).collect(),
    };
    for t in 0..ticks {
        let out = engine
            .step(&snap(&vehicles, t as u64), &mut Unlimited)
            .unwrap();
        for (v, d) in vehicles.iter_mut().zip(&out.decisions) {
            v.apply(d);
            v.advance(config.tick.period_s(), config.limits.speed_max_mps);
        }
    }
    let s = snap(&vehicles, ticks as u64);
    (engine, s)
}

fn ticks(c: &mut Criterion) {
    for (label, gate, warm) in [
        ("case3_fuzzy_cold_tick", true, 0),
        ("case3_fuzzy_warm_tick", true, 20),
        ("case3_fuzzy_warm_tick_gate_off", false, 20),
    ] {
        let mut config = Config::default();
        config.game.mode = GameMode::Fuzzy;
        config.risk.gate_enabled = gate;
        let (engine, snap) = case3_at(&config, warm);
        c.bench_function(label, |b| {
            b.iter_batched(
                || engine.clone(),
                |mut e| black_box(e.step(&snap, &mut Unlimited).unwrap()),
                BatchSize::SmallInput,
            )
        });
    }
}

/// An elastic subproblem shaped like a best response's: 2 decisions, 4 slacks, 15 rows.
fn subproblem() -> (Qp, [f64; 6]) {
    let mut p = Qp::new(6);
    p.g[0][0] = 40.0;
    p.g[0][1] = 1.5;
    p.g[1][0] = 1.5;
    p.g[1][1] = 600.0;
    p.c[0] = -12.0;
    p.c[1] = 3.0;
    for s in 2..6 {
        p.g[s][s] = 1.0;
        p.c[s] = 1e4;
    }
    p.push_row(&[1.0], 0.2);
    p.push_row(&[-1.0], 0.2);
    p.push_row(&[0.0, 1.0], 0.1);
    p.push_row(&[0.0, -1.0], 0.1);
    for s in 2..6 {
        let mut row = [0.0; 6];
        row[s] = -1.0;
        p.push_row(&row, 0.0);
    }
    p.push_row(&[1.0, 0.0, -1.0], 0.3);
    p.push_row(&[-1.0, 0.0, -1.0], 5.0);
    p.push_row(&[0.9, 0.02, 0.0, -1.0], 0.05);
    p.push_row(&[0.01, 4.6, 0.0, 0.0, -1.0], 0.15);
    p.push_row(&[-0.01, -4.6, 0.0, 0.0, -1.0], 0.25);
    p.push_row(&[0.0, 1.85, 0.0, 0.0, 0.0, -1.0], 0.03);
    p.push_row(&[0.0, -1.85, 0.0, 0.0, 0.0, -1.0], 0.04);
    (p, [0.0; 6])
}

fn qps(c: &mut Criterion) {
    let (p, start) = subproblem();
    c.bench_function("qp_dense", |b| {
        b.iter(|| black_box(qp::solve(&p, &start, QpBackend::Dense)))
    });
    c.bench_function("qp_clarabel", |b| {
        b.iter(|| black_box(qp::solve(&p, &start, QpBackend::Clarabel)))
    });
}

criterion_group!(benches, ticks, qps);
criterion_main!(benches);
