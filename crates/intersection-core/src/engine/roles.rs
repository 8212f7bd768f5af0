//! Step 2 of a tick (docs/MODEL.md §7): from validated reports to agents with frozen roles.
//!
//! Classifies each vehicle RV/PV/OV, finds its leading vehicle (LV) on a shared lane and its
//! neighbour conflict vehicles (NV) at conflict points neither has passed, evaluates the risk
//! gates of eq. 19 and selects the one conflict point whose lateral term is largest. All of it
//! is frozen for the tick so the cost stays smooth inside the solver.

use super::aggressiveness::{efficiency_weight, safety_weight};
use super::cost::{Agent, LateralConflict, Leader};
use super::geometry::{Intersection, Vec2, VehicleClass};
use super::risk_field::RiskField;
use super::vehicle_model::{State, VehicleParams};
use crate::config::Config;
use std::cell::OnceCell;

/// Counts of the gate decisions of one tick.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct GateCounts {
    /// Leader relations, and how many of them have ω_log switched on.
    pub leaders: u32,
    pub leaders_on: u32,
    /// (vehicle, NV, conflict point) candidates; gate evaluations made to select among them
    /// (largest term first, so usually far fewer than the candidates); vehicles whose lateral
    /// term is switched on.
    pub lateral_candidates: u32,
    pub lateral_evaluated: u32,
    pub lateral_on: u32,
}

/// The positions `agent` is predicted to occupy over t_p, moving along its route at its
/// current speed, one per sample period (the points a risk gate samples).
fn predicted_positions(config: &Config, x: &Intersection, agent: &Agent) -> Vec<Vec2> {
    let r = &config.risk;
    let path = &x.routes[agent.route].path;
    let n = (r.prediction_time_s / r.sample_period_s).round() as usize;
    (0..=n)
        .map(|k| {
            let t = k as f64 * r.sample_period_s;
            path.point_at(agent.s_m + agent.state.speed_mps * t)
        })
        .collect()
}

/// Fills in leaders, conflicts and gates for `agents`; `is_player[k]` says which agents are in
/// the game (only players are neighbour conflict vehicles, and only players have them).
pub fn assign_roles(
    config: &Config,
    x: &Intersection,
    agents: &mut [Agent],
    is_player: &[bool],
) -> GateCounts {
    let mut counts = GateCounts::default();
    let fields: Vec<RiskField> = agents
        .iter()
        .map(|a| RiskField::new(&config.risk, &a.params, &a.state, a.steer_now_rad, a.kappa))
        .collect();
    let mut candidates: Vec<(f64, LateralConflict)> = Vec::new();
    let mut on_route: Vec<Vec<usize>> = vec![Vec::new(); x.routes.len()];
    for (k, a) in agents.iter().enumerate() {
        on_route[a.route].push(k);
    }
    let predicted: Vec<OnceCell<Vec<Vec2>>> = agents.iter().map(|_| OnceCell::new()).collect();
    let roles = Roles {
        config,
        x,
        fields: &fields,
        predicted: &predicted,
        on_route: &on_route,
    };
    for j in 0..agents.len() {
        agents[j].leader = roles.leader(agents, j);
        agents[j].w_log = roles.leader_weight(agents, j, &mut counts);
        agents[j].conflict = None;
        agents[j].w_lat = 0.0;
        if !is_player[j] {
            continue;
        }
        roles.lateral_candidates(agents, is_player, j, &mut candidates);
        counts.lateral_candidates += candidates.len() as u32;
        if let Some(cf) = roles.select_conflict(agents, j, &candidates, &mut counts) {
            counts.lateral_on += 1;
            agents[j].conflict = Some(cf);
            agents[j].w_lat = config.risk.weight_on;
        }
    }
    counts
}

/// What the role rules read: the configuration, the layout, every agent's risk field and
/// predicted positions (each computed when a gate first needs it: the roles do not move the
/// agents), and the agents by route.
struct Roles<'a> {
    config: &'a Config,
    x: &'a Intersection,
    fields: &'a [RiskField],
    predicted: &'a [OnceCell<Vec<Vec2>>],
    on_route: &'a [Vec<usize>],
}

impl Roles<'_> {
    /// The gate's test (eq. 19): whether the risk field of `j` exceeds γ_0 at any position `k`
    /// is predicted to occupy over t_p.
    fn reaches(&self, agents: &[Agent], j: usize, k: usize) -> bool {
        let positions =
            self.predicted[k].get_or_init(|| predicted_positions(self.config, self.x, &agents[k]));
        positions.iter().any(|&p| self.fields[j].above_gate(p))
    }

    /// The leader of `j`: the nearest vehicle ahead on a lane its route shares (its own route
    /// included).
    fn leader(&self, agents: &[Agent], j: usize) -> Option<Leader> {
        let x = self.x;
        let route = agents[j].route;
        let mut best: Option<(f64, Leader)> = None;
        // Candidates: vehicles on this route (the whole route shared), then on each route that
        // shares a stretch of lane with it.
        let same = std::iter::once((route, f64::NEG_INFINITY, f64::INFINITY, 0.0));
        // A lane shared from both routes' beginnings is shared before them too: the incoming
        // lane goes on upstream, and a vehicle queued there behind one bound elsewhere must
        // still see it as its leader.
        let shared = x.shared_of_route[route].iter().map(|&s| {
            let s = &x.shared_segments[s];
            let from_start = s.from_m <= 1e-6 && s.from_m + s.offset_m <= 1e-6;
            let from = if from_start {
                f64::NEG_INFINITY
            } else {
                s.from_m
            };
            (s.other, from, s.separate_at_m, s.offset_m)
        });
        for (other, from, to, offset) in same.chain(shared) {
            for &k in &self.on_route[other] {
                if k == j {
                    continue;
                }
                let s_on_mine = agents[k].s_m - offset;
                let ahead = s_on_mine - agents[j].s_m;
                // The leader must be on the shared stretch, which lasts until the paths are a
                // vehicle width apart (with a body length of slack).
                let slack = agents[k].params.length_m;
                if ahead > 0.0
                    && s_on_mine >= from - slack
                    && s_on_mine <= to + slack
                    && best.is_none_or(|(d, l)| (ahead, k) < (d, l.agent))
                {
                    best = Some((
                        ahead,
                        Leader {
                            agent: k,
                            offset_m: offset,
                        },
                    ));
                }
            }
        }
        best.map(|(_, l)| l)
    }

    /// ω_log of `j`: on when it has a leader whose predicted positions its risk field reaches
    /// above γ_0 (always, with the gate off).
    fn leader_weight(&self, agents: &[Agent], j: usize, counts: &mut GateCounts) -> f64 {
        let Some(l) = agents[j].leader else {
            return 0.0;
        };
        counts.leaders += 1;
        let r = &self.config.risk;
        let hot = !r.gate_enabled || self.reaches(agents, j, l.agent);
        if !hot {
            return 0.0;
        }
        counts.leaders_on += 1;
        r.weight_on
    }

    /// The lateral candidates of player `j`: every player on a crossing route with a conflict
    /// point neither has passed, with its lateral term at the start of the tick, largest first.
    fn lateral_candidates(
        &self,
        agents: &[Agent],
        is_player: &[bool],
        j: usize,
        candidates: &mut Vec<(f64, LateralConflict)>,
    ) {
        let x = self.x;
        let route = agents[j].route;
        let floor = self.config.cost.speed_floor_mps;
        let xi = self.config.cost.lateral_xi_s2;
        candidates.clear();
        for &cp_idx in &x.conflicts_of_route[route] {
            let cp = &x.conflict_points[cp_idx];
            let s_self = cp.s_on(route);
            if agents[j].s_m >= s_self {
                continue; // already passed
            }
            let other_route = cp.other(route);
            let s_other = cp.s_on(other_route);
            for &k in &self.on_route[other_route] {
                if k == j || !is_player[k] {
                    continue;
                }
                if agents[k].s_m >= s_other {
                    continue;
                }
                let t_j = (s_self - agents[j].s_m) / agents[j].state.speed_mps.max(floor);
                let t_k = (s_other - agents[k].s_m) / agents[k].state.speed_mps.max(floor);
                let term = 1.0 / ((t_j - t_k).powi(2) + xi);
                candidates.push((
                    term,
                    LateralConflict {
                        agent: k,
                        point: cp_idx,
                        s_self_m: s_self,
                        s_other_m: s_other,
                    },
                ));
            }
        }
        candidates.sort_by(|a, b| {
            b.0.total_cmp(&a.0)
                .then(a.1.agent.cmp(&b.1.agent))
                .then(a.1.point.cmp(&b.1.point))
        });
    }

    /// The conflict `j`'s lateral term is on for: the first candidate (largest term first)
    /// that the gate passes, the field of either vehicle reaching the other's predicted
    /// positions above γ_0. The gate is evaluated lazily, so usually on few candidates.
    fn select_conflict(
        &self,
        agents: &[Agent],
        j: usize,
        candidates: &[(f64, LateralConflict)],
        counts: &mut GateCounts,
    ) -> Option<LateralConflict> {
        let r = &self.config.risk;
        if !r.gate_enabled {
            return candidates.first().map(|c| c.1);
        }
        candidates.iter().map(|c| c.1).find(|cf| {
            counts.lateral_evaluated += 1;
            self.reaches(agents, j, cf.agent) || self.reaches(agents, cf.agent, j)
        })
    }
}

/// Builds an agent (without roles) from a validated state.
#[allow(clippy::too_many_arguments)]
pub fn make_agent(
    config: &Config,
    x: &Intersection,
    vehicle: usize,
    route: usize,
    params: VehicleParams,
    state: State,
    steer_now_rad: f64,
    kappa: f64,
    accel_prev_mps2: f64,
) -> Agent {
    let l = &config.limits;
    let pr = x.routes[route].path.project(state.position());
    let class = x.classify(
        route,
        pr.s_m,
        state.position(),
        state.heading_rad,
        params.length_m,
        params.width_m,
    );
    let a_max = l.accel_max_mps2;
    // The jerk limit is about the acceleration the vehicle actually has: a vehicle standing
    // still under a braking command, or held at the speed limit under a driving one, has none,
    // so it may start from zero instead of ramping through the command it cannot apply.
    let mut a_prev = accel_prev_mps2.clamp(-a_max, a_max);
    if state.speed_mps < 0.05 {
        a_prev = a_prev.max(0.0);
    } else if state.speed_mps > l.speed_max_mps - 0.05 {
        a_prev = a_prev.min(0.0);
    }
    let step = l.jerk_max_mps3 * config.tick.period_s();
    let d_max = config.limits.steer_limit_rad(&config.vehicle);
    Agent {
        vehicle,
        route,
        params,
        state,
        steer_now_rad,
        kappa,
        k_s: safety_weight(kappa),
        k_e: efficiency_weight(kappa),
        class,
        s_m: pr.s_m,
        lateral_m: pr.lateral_m,
        heading_err_rad: pr.yaw_error_rad(state.heading_rad, params.rear_axle_m),
        accel_prev_mps2: a_prev,
        accel_box: ((a_prev - step).max(-a_max), (a_prev + step).min(a_max)),
        steer_box: (-d_max, d_max),
        leader: None,
        w_log: 0.0,
        conflict: None,
        w_lat: 0.0,
        fixed: None,
    }
}

/// Whether a class takes part in the game (paper: RVs and PVs are the players).
pub fn is_player_class(class: VehicleClass) -> bool {
    matches!(class, VehicleClass::RV | VehicleClass::PV)
}
