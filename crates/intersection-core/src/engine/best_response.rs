//! One player's best response: minimise its objective J_i(u_i; u_−i) over u_i = [a_i, δ_i]
//! subject to its constraints, by sequential quadratic programming.
//!
//! Each iteration builds a quadratic model from finite differences (six evaluations of the
//! objective, which is cheap because prediction is closed-form), linearises the nonlinear
//! constraints, and solves the elastic QP
//!
//! ```text
//! min ½dᵀHd + gᵀd + M·Σs + ½ε·Σs²
//! s.t. box ∩ trust region on u + d,  c_k + ∇c_k·d − s_group(k) ≤ 0,  s ≥ 0
//! ```
//!
//! which always has a solution (d = 0 with large enough slack is feasible). A backtracking line
//! search on the merit J + M·violation accepts the step. The hard boxes (acceleration, jerk,
//! steering including the side-slip bound) hold exactly for every iterate.

use super::cost::{Agent, CostModel, Pred};
use super::qp::{self, Qp, QpStatus};
use crate::config::Config;

/// The objective of a player: `self_weight·V^i + Σ weight_k·V^k` over its dependents, each
/// V^k as `game.shared_costs` counts it (`CostModel::shared_cost`).
#[derive(Debug, Clone, Default)]
pub struct Objective {
    pub self_weight: f64,
    pub dependents: Vec<(usize, f64)>,
}

/// Constraint violations of one agent, by group, in each constraint's unit.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Violation {
    /// Speed outside [0, v_max] at the end of the horizon (m/s, linear in a).
    pub speed: f64,
    /// The TTC constraint to the leader (m/s).
    pub ttc: f64,
    /// Lateral error beyond its bound (m).
    pub lateral: f64,
    /// Heading error beyond its bound (rad).
    pub heading: f64,
}

impl Violation {
    /// The total violation over the four kinds.
    pub fn sum(&self) -> f64 {
        self.speed + self.ttc + self.lateral + self.heading
    }
    /// Violation of the safety constraint (TTC); tracking limits are reported separately.
    pub fn safety(&self) -> f64 {
        self.ttc
    }
    /// Violation of the tracking limits (speed box, lateral and heading error).
    pub fn tracking(&self) -> f64 {
        self.speed.max(self.lateral).max(self.heading)
    }
}

/// Counters of one best response.
#[derive(Debug, Clone, Copy, Default)]
pub struct BestResponseStats {
    pub sqp_iterations: u32,
    pub qp_solves: u32,
    /// Active-set iterations over those solves (the dense method's; Clarabel's are not
    /// counted).
    pub qp_iterations: u32,
    pub qp_failures: u32,
    /// QPs the dense method handed to Clarabel.
    pub qp_reference_solves: u32,
    pub evaluations: u32,
}

const STEP_A: f64 = 1e-3;
const STEP_D: f64 = 1e-4;
const SLACK_EPS: f64 = 1.0;
/// Total violation (in the constraints' units) below which an iterate counts as feasible.
const FEASIBLE_TOL: f64 = 1e-9;

/// Evaluates objective and constraint values at `u` for agent `i`, leaving `preds[i]` set to
/// the prediction for `u`.
struct Evaluator<'m, 'a> {
    model: &'m CostModel<'a>,
    agents: &'m [Agent],
    objective: &'m Objective,
    i: usize,
    /// The lateral prediction depends on δ only: the last one computed, keyed by δ's bits.
    lateral_cache: std::cell::Cell<(u64, f64, f64)>,
}

#[derive(Debug, Clone, Copy)]
struct Point {
    j: f64,
    /// ttc (0 without a leader), lateral, heading (signed values, not violations).
    c: [f64; 3],
}

impl Evaluator<'_, '_> {
    fn eval(&self, preds: &mut [Pred], u: [f64; 2]) -> Point {
        let agent = &self.agents[self.i];
        let (key, mut lat, mut head) = self.lateral_cache.get();
        if key != u[1].to_bits() {
            (lat, head) = self.model.lateral(agent, u[1]);
            self.lateral_cache.set((u[1].to_bits(), lat, head));
        }
        preds[self.i] = self.model.predict_with_lateral(agent, u, lat, head);
        let mut j = self.objective.self_weight * self.model.cost(self.agents, preds, self.i);
        for &(k, w) in &self.objective.dependents {
            j += w * self.model.shared_cost(self.agents, preds, k);
        }
        let cv = self.model.constraints(self.agents, preds, self.i);
        Point {
            j,
            c: [cv.ttc.unwrap_or(0.0), cv.lateral_m, cv.heading_err_rad],
        }
    }
}

/// `u` clamped into the agent's hard boxes.
fn clamp_to_boxes(agent: &Agent, u: [f64; 2]) -> [f64; 2] {
    [
        u[0].clamp(agent.accel_box.0, agent.accel_box.1),
        u[1].clamp(agent.steer_box.0, agent.steer_box.1),
    ]
}

/// The merit function the line search decreases: objective plus penalised violation.
fn merit_of(config: &Config, agent: &Agent, p: &Point, u: [f64; 2]) -> f64 {
    p.j + config.game.slack_penalty * violation(config, agent, u, p.c).sum()
}

/// Violations of agent `i` at decision `u` with constraint values `c`.
fn violation(config: &Config, agent: &Agent, u: [f64; 2], c: [f64; 3]) -> Violation {
    let l = &config.limits;
    let t = config.cost.horizon_s;
    let v_end = agent.state.speed_mps + u[0] * t;
    Violation {
        speed: (v_end - l.speed_max_mps).max(-v_end).max(0.0),
        ttc: if agent.leader.is_some() {
            c[0].max(0.0)
        } else {
            0.0
        },
        lateral: (c[1].abs() - l.lateral_error_max_m).max(0.0),
        heading: (c[2].abs() - l.heading_error_max_deg.to_radians()).max(0.0),
    }
}

/// Computes agent `i`'s best response from `u0`. `preds` holds every agent's prediction at the
/// current decisions; on return `preds[i]` matches the returned decision.
pub fn best_response(
    model: &CostModel,
    agents: &[Agent],
    preds: &mut [Pred],
    objective: &Objective,
    i: usize,
    u0: [f64; 2],
    probe: bool,
) -> ([f64; 2], Violation, BestResponseStats) {
    let config = model.config;
    let agent = &agents[i];
    let ev = Evaluator {
        model,
        agents,
        objective,
        i,
        lateral_cache: std::cell::Cell::new((f64::NAN.to_bits() ^ 1, 0.0, 0.0)),
    };
    let clamp = |u: [f64; 2]| clamp_to_boxes(agent, u);
    let merit = |p: &Point, u: [f64; 2]| merit_of(config, agent, p, u);
    let mut stats = BestResponseStats::default();
    let (mut u, here) = sqp(&ev, preds, clamp(u0), &mut stats);
    // The lateral safety term is a bump, so the objective can have a second basin within the
    // (narrow, jerk-limited) acceleration box: when asked, probe the box's ends and middle
    // and, if one is better, run the SQP again from there.
    let m_here = merit(&here, u);
    let corners = [
        agent.accel_box.0,
        0.5 * (agent.accel_box.0 + agent.accel_box.1),
        agent.accel_box.1,
    ];
    let probes: &[f64] = if probe { &corners } else { &[] };
    let mut best_probe: Option<([f64; 2], f64)> = None;
    for &a in probes {
        let cand = [a, u[1]];
        let pt = ev.eval(preds, cand);
        stats.evaluations += 1;
        let m = merit(&pt, cand);
        if m < m_here - 1e-9 * (1.0 + m_here.abs()) && best_probe.is_none_or(|(_, b)| m < b) {
            best_probe = Some((cand, m));
        }
    }
    if let Some((cand, _)) = best_probe {
        let (u2, here2) = sqp(&ev, preds, cand, &mut stats);
        if merit(&here2, u2) < m_here {
            u = u2;
        }
    }
    // Leave the prediction consistent with the returned decision.
    preds[i] = model.predict(agent, u);
    let c = model.constraints(agents, preds, i);
    let viol = violation(
        config,
        agent,
        u,
        [c.ttc.unwrap_or(0.0), c.lateral_m, c.heading_err_rad],
    );
    (u, viol, stats)
}

/// The SQP iterations of a best response from `u` (inside the boxes): each builds a local
/// model ([`local_model`]), solves its elastic QP ([`elastic_qp`]) and takes a step along its
/// solution by backtracking on the merit ([`line_search`]); a step that finds no decrease
/// shrinks the trust region.
fn sqp(
    ev: &Evaluator,
    preds: &mut [Pred],
    mut u: [f64; 2],
    stats: &mut BestResponseStats,
) -> ([f64; 2], Point) {
    let config = ev.model.config;
    let g = &config.game;
    let agent = &ev.agents[ev.i];
    let mut here = ev.eval(preds, u);
    stats.evaluations += 1;
    let mut trust = [(agent.accel_box.1 - agent.accel_box.0).max(1e-3), 0.1f64];
    for _ in 0..g.max_sqp_iterations {
        stats.sqp_iterations += 1;
        let Some(local) = local_model(ev, preds, u, &here, stats) else {
            break;
        };
        let p = elastic_qp(config, agent, u, trust, &here, &local);
        // Feasible start: d = 0 with each slack at its group's violation.
        let here_viol = violation(config, agent, u, here.c);
        let start = [
            0.0,
            0.0,
            here_viol.speed,
            here_viol.ttc,
            here_viol.lateral,
            here_viol.heading,
        ];
        let sol = qp::solve(&p, &start, g.qp_backend);
        stats.qp_solves += 1;
        if !sol.used_reference {
            stats.qp_iterations += sol.iterations;
        }
        stats.qp_reference_solves += u32::from(sol.used_reference);
        if sol.status == QpStatus::Failed {
            stats.qp_failures += 1;
            break;
        }
        let d = [sol.z[0], sol.z[1]];
        let step_size = d[0].abs().max(d[1].abs());
        // A tiny step ends the iterations, unless the iterate violates a constraint that the
        // QP's step would repair (its slack is zero): the penalty makes even a small violation
        // worth more than the objective's change, so the SQP takes that step. A violation the
        // linearisation cannot repair (slack left) ends it as before.
        let slack_left: f64 = sol.z[2..6].iter().sum();
        let settled = here_viol.sum() <= FEASIBLE_TOL || slack_left > FEASIBLE_TOL;
        if step_size < g.tolerance * 0.1 && settled {
            break;
        }
        match line_search(ev, preds, u, &here, &local, &sol.z, stats) {
            Some((alpha, next_u, next)) => {
                u = next_u;
                here = next;
                if alpha * step_size < g.tolerance * 0.1
                    && (violation(config, agent, u, here.c).sum() <= FEASIBLE_TOL
                        || slack_left > FEASIBLE_TOL)
                {
                    break;
                }
            }
            None => {
                trust[0] *= 0.25;
                trust[1] *= 0.25;
                if trust[0] < 1e-6 && trust[1] < 1e-7 {
                    break;
                }
            }
        }
    }
    (u, here)
}

/// The SQP's local model at `u`: the finite-difference gradient and (regularised) Hessian of
/// J, and the Jacobian of the constraints. None when it is not finite.
struct LocalModel {
    grad: [f64; 2],
    h: [f64; 3],
    jac: [[f64; 2]; 3],
}

/// Builds the [`LocalModel`] at `u` from five more evaluations around `here`.
fn local_model(
    ev: &Evaluator,
    preds: &mut [Pred],
    u: [f64; 2],
    here: &Point,
    stats: &mut BestResponseStats,
) -> Option<LocalModel> {
    let pa = ev.eval(preds, [u[0] + STEP_A, u[1]]);
    let ma = ev.eval(preds, [u[0] - STEP_A, u[1]]);
    let pd = ev.eval(preds, [u[0], u[1] + STEP_D]);
    let md = ev.eval(preds, [u[0], u[1] - STEP_D]);
    let pp = ev.eval(preds, [u[0] + STEP_A, u[1] + STEP_D]);
    stats.evaluations += 5;
    let grad = [
        (pa.j - ma.j) / (2.0 * STEP_A),
        (pd.j - md.j) / (2.0 * STEP_D),
    ];
    let mut h = [
        (pa.j - 2.0 * here.j + ma.j) / (STEP_A * STEP_A),
        (pp.j - pa.j - pd.j + here.j) / (STEP_A * STEP_D),
        (pd.j - 2.0 * here.j + md.j) / (STEP_D * STEP_D),
    ];
    regularise(&mut h);
    let jac: [[f64; 2]; 3] = std::array::from_fn(|k| {
        [
            (pa.c[k] - ma.c[k]) / (2.0 * STEP_A),
            (pd.c[k] - md.c[k]) / (2.0 * STEP_D),
        ]
    });
    grad.iter()
        .chain(h.iter())
        .all(|v| v.is_finite())
        .then_some(LocalModel { grad, h, jac })
}

/// The elastic QP of one SQP iteration in z = [da, dδ, s_speed, s_ttc, s_lat, s_head]: the
/// local model's quadratic, the boxes within the trust region, and the linearised speed,
/// following, lateral-error and heading-error constraints, each with its slack at
/// `game.slack_penalty`.
fn elastic_qp(
    config: &Config,
    agent: &Agent,
    u: [f64; 2],
    trust: [f64; 2],
    here: &Point,
    local: &LocalModel,
) -> Qp {
    let (h, grad, jac) = (&local.h, &local.grad, &local.jac);
    let t_h = config.cost.horizon_s;
    let l = &config.limits;
    let mut p = Qp::new(6);
    p.g[0][0] = h[0];
    p.g[0][1] = h[1];
    p.g[1][0] = h[1];
    p.g[1][1] = h[2];
    p.c[0] = grad[0];
    p.c[1] = grad[1];
    for s in 2..6 {
        p.g[s][s] = SLACK_EPS;
        p.c[s] = config.game.slack_penalty;
    }
    let a_hi = agent.accel_box.1.min(u[0] + trust[0]);
    let a_lo = agent.accel_box.0.max(u[0] - trust[0]);
    let d_hi = agent.steer_box.1.min(u[1] + trust[1]);
    let d_lo = agent.steer_box.0.max(u[1] - trust[1]);
    p.push_row(&[1.0], a_hi - u[0]);
    p.push_row(&[-1.0], u[0] - a_lo);
    p.push_row(&[0.0, 1.0], d_hi - u[1]);
    p.push_row(&[0.0, -1.0], u[1] - d_lo);
    for s in 2..6 {
        let mut row = [0.0; 6];
        row[s] = -1.0;
        p.push_row(&row, 0.0);
    }
    let v_end = agent.state.speed_mps + u[0] * t_h;
    p.push_row(&[t_h, 0.0, -1.0], l.speed_max_mps - v_end);
    p.push_row(&[-t_h, 0.0, -1.0], v_end);
    if agent.leader.is_some() {
        p.push_row(&[jac[0][0], jac[0][1], 0.0, -1.0], -here.c[0]);
    }
    let y_max = l.lateral_error_max_m;
    p.push_row(&[jac[1][0], jac[1][1], 0.0, 0.0, -1.0], y_max - here.c[1]);
    p.push_row(&[-jac[1][0], -jac[1][1], 0.0, 0.0, -1.0], y_max + here.c[1]);
    let phi_max = l.heading_error_max_deg.to_radians();
    p.push_row(
        &[jac[2][0], jac[2][1], 0.0, 0.0, 0.0, -1.0],
        phi_max - here.c[2],
    );
    p.push_row(
        &[-jac[2][0], -jac[2][1], 0.0, 0.0, 0.0, -1.0],
        phi_max + here.c[2],
    );
    p
}

/// Backtracking along the QP's step `z` from `u`: the first of eight halvings whose merit
/// falls below the QP model's prediction (Armijo, 10⁻⁴), with its step length, decision and
/// point; None if none does.
fn line_search(
    ev: &Evaluator,
    preds: &mut [Pred],
    u: [f64; 2],
    here: &Point,
    local: &LocalModel,
    z: &[f64],
    stats: &mut BestResponseStats,
) -> Option<(f64, [f64; 2], Point)> {
    let config = ev.model.config;
    let agent = &ev.agents[ev.i];
    let m_pen = config.game.slack_penalty;
    let (h, grad) = (&local.h, &local.grad);
    let d = [z[0], z[1]];
    let m0 = merit_of(config, agent, here, u);
    let quad = grad[0] * d[0]
        + grad[1] * d[1]
        + 0.5 * (h[0] * d[0] * d[0] + 2.0 * h[1] * d[0] * d[1] + h[2] * d[1] * d[1]);
    let predicted = (m0 - (here.j + quad + m_pen * z[2..6].iter().sum::<f64>())).max(0.0);
    let mut alpha = 1.0;
    for _ in 0..8 {
        let cand = clamp_to_boxes(agent, [u[0] + alpha * d[0], u[1] + alpha * d[1]]);
        let pt = ev.eval(preds, cand);
        stats.evaluations += 1;
        if merit_of(config, agent, &pt, cand) <= m0 - 1e-4 * alpha * predicted {
            return Some((alpha, cand, pt));
        }
        alpha *= 0.5;
    }
    None
}

/// Makes a symmetric 2×2 matrix [h0 h1; h1 h2] positive definite: each eigenvalue below the
/// floor (10⁻⁶ + 10⁻⁶·max|λ|) is raised to it, and the eigenvectors are kept, so the condition
/// number is at most 10⁶. Shifting the whole spectrum instead handed a negative curvature in
/// one direction (a cost kink in acceleration, up to −10⁹) to the other one as well (MODEL.md
/// §6.4). The floor still grows with |λ|: beside a kink of −10⁹ a steering curvature below
/// 10³ is raised to 10³ (see the tests). A floor from the positive eigenvalue alone avoids
/// that, but it changed nothing measurable on the dense bench and was not kept
/// (docs/PERFORMANCE.md, "An ill-conditioned Hessian").
fn regularise(h: &mut [f64; 3]) {
    let tr = h[0] + h[2];
    let det_term = ((h[0] - h[2]).powi(2) + 4.0 * h[1] * h[1]).sqrt();
    let lmin = 0.5 * (tr - det_term);
    let lmax = 0.5 * (tr + det_term);
    let floor = 1e-6 + 1e-6 * lmin.abs().max(lmax.abs());
    if lmin >= floor {
        return;
    }
    let [c, s] = major_axis(h, lmax);
    let (big, small) = (lmax.max(floor), floor);
    // H = big·v·vᵀ + small·w·wᵀ with v = (c, s) and w = (−s, c).
    h[0] = big * c * c + small * s * s;
    h[1] = (big - small) * c * s;
    h[2] = big * s * s + small * c * c;
}

/// The unit eigenvector (c, s) of [h0 h1; h1 h2] for its larger eigenvalue `lmax`.
fn major_axis(h: &[f64; 3], lmax: f64) -> [f64; 2] {
    // Of the two forms of the eigenvector, the one with the larger norm is the better
    // conditioned; both vanish only for a multiple of the identity, where any axis will do.
    let (a, b) = ([h[1], lmax - h[0]], [lmax - h[2], h[1]]);
    let norm = |v: [f64; 2]| v[0].hypot(v[1]);
    let v = if norm(a) >= norm(b) { a } else { b };
    let n = norm(v);
    if n > 0.0 {
        [v[0] / n, v[1] / n]
    } else {
        [1.0, 0.0]
    }
}

/// Violation of agent `i` at its current prediction and decision `u`.
pub fn current_violation(
    model: &CostModel,
    agents: &[Agent],
    preds: &[Pred],
    i: usize,
    u: [f64; 2],
) -> Violation {
    let c = model.constraints(agents, preds, i);
    violation(
        model.config,
        &agents[i],
        u,
        [c.ttc.unwrap_or(0.0), c.lateral_m, c.heading_err_rad],
    )
}

#[cfg(test)]
mod tests {
    use super::regularise;

    fn eigenvalues(h: &[f64; 3]) -> [f64; 2] {
        let tr = h[0] + h[2];
        let d = ((h[0] - h[2]).powi(2) + 4.0 * h[1] * h[1]).sqrt();
        [0.5 * (tr - d), 0.5 * (tr + d)]
    }

    /// Applies `h` to `v`.
    fn apply(h: &[f64; 3], v: [f64; 2]) -> [f64; 2] {
        [h[0] * v[0] + h[1] * v[1], h[1] * v[0] + h[2] * v[1]]
    }

    #[test]
    fn a_positive_definite_matrix_is_left_as_it_is() {
        let mut checked = 0;
        for h in [[2.0, 0.5, 3.0], [1e9, 0.0, 2e3], [4.0, -1.0, 4.0]] {
            let mut r = h;
            regularise(&mut r);
            assert_eq!(r, h);
            checked += 1;
        }
        assert_eq!(checked, 3);
    }

    /// The failure the spectrum shift had: a kink's curvature of −10⁹ in acceleration gave the
    /// steering direction a curvature of 10⁹. Clipping keeps the steering's own curvature when
    /// it is above the floor (10⁻⁶ of the kink's |λ|).
    #[test]
    fn a_negative_curvature_in_one_direction_leaves_the_other_alone() {
        let mut h = [-1.1e9, 0.0, 2500.0];
        regularise(&mut h);
        let floor = 1e-6 + 1e-6 * 1.1e9;
        assert!((h[0] - floor).abs() < 1e-9 * floor, "acceleration {}", h[0]);
        assert_eq!(h[1], 0.0);
        assert!((h[2] - 2500.0).abs() < 1e-9, "steering {}", h[2]);
    }

    /// The limit of the rule as it stands: a steering curvature below the floor (here 1.4
    /// beside a kink of −1.1·10⁹, the shape of the Hessians found in session 17) is raised to
    /// the floor, 1,100, where the spectrum shift gave it 1.1·10⁹.
    #[test]
    fn a_steering_curvature_below_the_floor_is_raised_to_it() {
        let mut h = [-1.1e9, 0.0, 1.4];
        regularise(&mut h);
        let floor = 1e-6 + 1e-6 * 1.1e9;
        assert!((h[0] - floor).abs() < 1e-9 * floor, "acceleration {}", h[0]);
        assert!((h[2] - floor).abs() < 1e-9 * floor, "steering {}", h[2]);
        assert_eq!(h[1], 0.0);
    }

    /// Rotated matrices: the eigenvectors are kept, the larger eigenvalue is kept when above the
    /// floor, and both end at or above the floor.
    #[test]
    fn clipping_keeps_the_eigenvectors_and_the_large_eigenvalue() {
        let mut checked = 0;
        for (lo, hi) in [
            (-1.1e9, 250.0),
            (-1.1e9, 2500.0),
            (-3.0, 7.0),
            (0.0, 1.0),
            (-5.0, -2.0),
            (-1.0, 1e-7),
        ] {
            for k in 0..12 {
                let t = f64::from(k) * std::f64::consts::PI / 12.0;
                let (c, s) = (t.cos(), t.sin());
                // Q·diag(hi, lo)·Qᵀ with Q's first column (c, s).
                let h0 = [
                    hi * c * c + lo * s * s,
                    (hi - lo) * c * s,
                    hi * s * s + lo * c * c,
                ];
                let mut h = h0;
                regularise(&mut h);
                let floor = 1e-6 + 1e-6 * lo.abs().max(hi.abs());
                let [l1, l2] = eigenvalues(&h);
                let scale = 1.0 + lo.abs().max(hi.abs());
                assert!(
                    l1 >= floor * (1.0 - 1e-6) - 1e-9 * scale,
                    "{h0:?} → {h:?}: λ {l1}"
                );
                let want_hi = hi.max(floor);
                assert!(
                    (l2 - want_hi).abs() <= 1e-9 * scale,
                    "{h0:?} → {h:?}: λ {l2}"
                );
                assert!(l2 <= 1e6 * l1 * (1.0 + 1e-6), "{h0:?} → {h:?}: condition");
                if hi > floor {
                    let v = apply(&h, [c, s]);
                    assert!((v[0] - hi * c).abs() <= 1e-9 * scale, "{h0:?} → {h:?}");
                    assert!((v[1] - hi * s).abs() <= 1e-9 * scale, "{h0:?} → {h:?}");
                }
                checked += 1;
            }
        }
        assert_eq!(checked, 72);
    }
}
