//! One vehicle's cost V^i and constraints Π^i (paper eqs. 13–25), evaluated on the state
//! predicted at the end of the horizon T_h for a decision u = [a, δ] held constant.
//!
//! V^i = k_s·V_s + k_e·V_e; V_s = ω_log·V_log + ω_lat·V_lat + V_lk + w_a·a²;
//! V_log = (max(0, v_i − v_LV)/gap)², V_lat = [(TTC_i − TTC_NV)² + ξ]⁻¹ at the selected conflict
//! point, V_lk = k_y·Δy² + k_φ·Δφ², V_e = (gap_LV / v_i)² with a virtual leader at v_max·t_p
//! when there is none. Each term has a configurable scale (the calibration knob).
//!
//! The effort term w_a·a² (`cost.effort_weight`) is our addition to the paper's V_s. Without it
//! a vehicle with no active conflict term minimises k_e·V_e alone, whose minimiser does not
//! depend on k_e: every free vehicle accelerates at the jerk limit to v_max whatever its κ, and
//! the personalisation the paper reports (Case 1: V1 faster as κ1 rises, scenario E slowest)
//! cannot appear. With it, the free acceleration balances k_e·∂V_e against k_s·w_a·a, so it
//! scales with k_e/k_s = e^{4κ}: a conservative vehicle (κ = −0.8) keeps its speed, as the
//! paper's scenario E does (a_rms 0.02 m/s²), and an aggressive one (κ = 1) accelerates hard,
//! as its scenarios C, D and F do. The weight is calibrated on the paper's cases
//! (docs/RESULTS.md).

use super::geometry::{Intersection, VehicleClass};
use super::vehicle_model::{advance, State, VehicleParams};
use crate::config::{Config, SharedCosts};

/// Another vehicle ahead on a shared lane.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Leader {
    /// Agent index of the leader.
    pub agent: usize,
    /// The leader's arc length on its own route minus the same place on the follower's route.
    pub offset_m: f64,
}

/// The conflict point selected for the lateral safety term, with its neighbour vehicle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LateralConflict {
    /// Agent index of the neighbour conflict vehicle (NV).
    pub agent: usize,
    /// Index of the conflict point in the intersection.
    pub point: usize,
    /// Arc length of the point on this agent's route and on the NV's route.
    pub s_self_m: f64,
    pub s_other_m: f64,
}

/// Everything the cost of one vehicle needs, frozen at the start of the tick.
#[derive(Debug, Clone)]
pub struct Agent {
    /// Index into the (id-sorted) snapshot.
    pub vehicle: usize,
    pub route: usize,
    pub params: VehicleParams,
    pub state: State,
    pub steer_now_rad: f64,
    pub kappa: f64,
    pub k_s: f64,
    pub k_e: f64,
    pub class: VehicleClass,
    /// Arc length and errors on the route now.
    pub s_m: f64,
    pub lateral_m: f64,
    pub heading_err_rad: f64,
    /// Previous command (for the jerk limit) and the hard boxes it implies.
    pub accel_prev_mps2: f64,
    pub accel_box: (f64, f64),
    pub steer_box: (f64, f64),
    pub leader: Option<Leader>,
    pub w_log: f64,
    pub conflict: Option<LateralConflict>,
    pub w_lat: f64,
    /// A decision that is not optimised (stale vehicles keep what they were doing).
    pub fixed: Option<[f64; 2]>,
}

/// The state predicted at the end of the horizon, in route coordinates.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Pred {
    pub s_m: f64,
    pub speed_mps: f64,
    pub lateral_m: f64,
    pub heading_err_rad: f64,
}

/// The terms of one vehicle's cost (unweighted by the gates, for reports).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct CostTerms {
    pub longitudinal: f64,
    pub lateral: f64,
    pub lane_keeping: f64,
    pub efficiency: f64,
    pub effort: f64,
    pub total: f64,
}

/// Constraint values of one vehicle (≤ 0 when satisfied).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ConstraintValues {
    /// v_i − v_LV − gap/TTC_min (eq. 20, written without a division); `None` without a leader.
    pub ttc: Option<f64>,
    /// Lateral and heading error at the end of the horizon (signed).
    pub lateral_m: f64,
    pub heading_err_rad: f64,
}

/// The cost model: configuration and geometry it evaluates against.
#[derive(Debug, Clone, Copy)]
pub struct CostModel<'a> {
    pub config: &'a Config,
    pub intersection: &'a Intersection,
}

impl<'a> CostModel<'a> {
    /// The cost model of `config`'s weights on `intersection`.
    pub fn new(config: &'a Config, intersection: &'a Intersection) -> Self {
        CostModel {
            config,
            intersection,
        }
    }

    /// Predicts the agent's state at the end of the horizon under `u`.
    ///
    /// Longitudinal and lateral prediction are decoupled. Progress along the route is the
    /// closed-form travel under `a` (the centre of gravity covers d / cos β for d of
    /// longitudinal travel), so a, which barely moves where the vehicle sits across its lane,
    /// cannot be bent to satisfy a lane-keeping limit. The lateral and heading errors come
    /// from the exact single-track prediction under δ with the previous command's
    /// acceleration (within one jerk step of any admissible a), so they depend on δ alone.
    #[inline]
    pub fn predict(&self, agent: &Agent, u: [f64; 2]) -> Pred {
        let (lateral_m, heading_err_rad) = self.lateral(agent, u[1]);
        self.predict_with_lateral(agent, u, lateral_m, heading_err_rad)
    }

    /// [`CostModel::predict`] with the lateral part already known (it depends on δ only).
    #[inline]
    pub fn predict_with_lateral(
        &self,
        agent: &Agent,
        u: [f64; 2],
        lateral_m: f64,
        heading_err_rad: f64,
    ) -> Pred {
        let c = self.config;
        // Unclipped kinematics: on the feasible set (speed within [0, v_max] at the end of
        // the horizon, a constraint of the problem) this equals the clipped model exactly, and
        // it stays smooth where the clipped one has a kink the solver would stall on.
        let t = c.cost.horizon_s;
        let v0 = agent.state.speed_mps;
        let dist = v0 * t + 0.5 * u[0] * t * t;
        let speed = v0 + u[0] * t;
        let beta = agent.params.slip_angle(u[1]);
        Pred {
            s_m: agent.s_m + dist / beta.cos(),
            speed_mps: speed,
            lateral_m,
            heading_err_rad,
        }
    }

    /// Lateral and heading error to the route at the end of the horizon under steering `steer`.
    pub fn lateral(&self, agent: &Agent, steer: f64) -> (f64, f64) {
        let c = self.config;
        let end = advance(
            &agent.params,
            &agent.state,
            agent.accel_prev_mps2,
            steer,
            c.cost.lane_keeping_horizon_s,
            c.limits.speed_max_mps,
        );
        let pr = self.intersection.routes[agent.route]
            .path
            .project(end.position());
        (
            pr.lateral_m,
            pr.yaw_error_rad(end.heading_rad, agent.params.rear_axle_m),
        )
    }

    /// Bumper-to-bumper gap from agent `j` to its leader, at predicted states.
    #[inline]
    fn gap(&self, agents: &[Agent], preds: &[Pred], j: usize, leader: &Leader) -> f64 {
        let a = &agents[j];
        let l = &agents[leader.agent];
        preds[leader.agent].s_m
            - leader.offset_m
            - preds[j].s_m
            - 0.5 * (a.params.length_m + l.params.length_m)
    }

    /// The cost terms of agent `j` at predicted states `preds`.
    pub fn terms(&self, agents: &[Agent], preds: &[Pred], j: usize) -> CostTerms {
        let c = self.config;
        let a = &agents[j];
        let me = preds[j];
        let floor = c.cost.speed_floor_mps;
        let v = me.speed_mps.max(floor);
        let reach = c.limits.speed_max_mps * c.risk.prediction_time_s;
        let (longitudinal, gap_eff) = match &a.leader {
            Some(l) => {
                let gap = self.gap(agents, preds, j, l);
                let closing = (me.speed_mps - preds[l.agent].speed_mps).max(0.0);
                let g = gap.max(0.1);
                ((closing / g).powi(2), gap.clamp(0.0, reach))
            }
            None => (0.0, reach),
        };
        let lateral = match &a.conflict {
            Some(cf) => {
                let other = preds[cf.agent];
                let t_me = (cf.s_self_m - me.s_m) / v;
                let t_nv = (cf.s_other_m - other.s_m) / other.speed_mps.max(floor);
                1.0 / ((t_me - t_nv).powi(2) + c.cost.lateral_xi_s2)
            }
            None => 0.0,
        };
        let lane_keeping = c.cost.lane_keeping_lateral_weight * me.lateral_m.powi(2)
            + c.cost.lane_keeping_heading_weight * me.heading_err_rad.powi(2);
        let efficiency = (gap_eff / v).powi(2);
        // The acceleration held over the horizon (the prediction is exact kinematics).
        let accel = (me.speed_mps - a.state.speed_mps) / c.cost.horizon_s;
        let effort = accel * accel;
        let safety = a.w_log * c.cost.longitudinal_scale * longitudinal
            + a.w_lat * c.cost.lateral_scale * lateral
            + c.cost.lane_keeping_scale * lane_keeping
            + c.cost.effort_weight * effort;
        let total = a.k_s * safety + a.k_e * c.cost.efficiency_scale * efficiency;
        CostTerms {
            longitudinal,
            lateral,
            lane_keeping,
            efficiency,
            effort,
            total,
        }
    }

    /// V^j at predicted states `preds`.
    #[inline]
    pub fn cost(&self, agents: &[Agent], preds: &[Pred], j: usize) -> f64 {
        self.terms(agents, preds, j).total
    }

    /// What another player's objective counts of V^j (`game.shared_costs`): all of it, or all
    /// but its efficiency term.
    pub fn shared_cost(&self, agents: &[Agent], preds: &[Pred], j: usize) -> f64 {
        let t = self.terms(agents, preds, j);
        match self.config.game.shared_costs {
            SharedCosts::All => t.total,
            SharedCosts::Safety => {
                t.total - agents[j].k_e * self.config.cost.efficiency_scale * t.efficiency
            }
        }
    }

    /// The nonlinear constraints of agent `j` at predicted states.
    pub fn constraints(&self, agents: &[Agent], preds: &[Pred], j: usize) -> ConstraintValues {
        let me = preds[j];
        let ttc = agents[j].leader.map(|l| {
            let gap = self.gap(agents, preds, j, &l);
            me.speed_mps - preds[l.agent].speed_mps - gap / self.config.limits.ttc_min_s
        });
        ConstraintValues {
            ttc,
            lateral_m: me.lateral_m,
            heading_err_rad: me.heading_err_rad,
        }
    }
}
