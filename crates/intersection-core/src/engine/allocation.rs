//! Cost allocation of the fuzzy coalition (fuzzy Shapley value, Tsurumi et al. 2001, Choquet
//! form) and the feasibility verification of Algorithm 1, step 21 (eqs. 8–10 in cost form).
//!
//! With distinct participation levels h_1 < … < h_q and level sets T_l = {j : p_j ≥ h_l},
//! f_i = Σ_{l: i∈T_l} (h_l − h_{l−1})·φ_i(T_l) and H_i = f_i + (1 − p_i)·V_i^S, where
//! φ_i(T) = V_i^S + (1/|T|)·Σ_{j∈T}(V_j^G − V_j^S) splits the coalition's gain equally. A
//! coalition of one has nothing to share: φ_i({i}) = V_i^S. (The spec's formula read literally
//! would give a singleton V_i^G; its worked example, H = (9.088, 11.088), needs V_i^S, and so
//! does the meaning of "running separately".)

use serde::Serialize;

/// The value φ_i(T) of player `i` in coalition `members`.
fn shapley_in(i: usize, members: &[usize], v_g: &[f64], v_s: &[f64]) -> f64 {
    if members.len() < 2 {
        return v_s[i];
    }
    let gain: f64 = members.iter().map(|&j| v_g[j] - v_s[j]).sum();
    v_s[i] + gain / members.len() as f64
}

/// Distinct positive participation levels, ascending.
fn levels(p: &[f64]) -> Vec<f64> {
    let mut h: Vec<f64> = p.iter().copied().filter(|&x| x > 0.0).collect();
    h.sort_by(f64::total_cmp);
    h.dedup();
    h
}

/// Allocated costs H_i for participation `p`, costs at the game's solution `v_g` and costs at the
/// noncooperative solution `v_s`.
pub fn fuzzy_shapley(p: &[f64], v_g: &[f64], v_s: &[f64]) -> Vec<f64> {
    let n = p.len();
    let mut h = vec![0.0; n];
    let mut prev = 0.0;
    for level in levels(p) {
        let members: Vec<usize> = (0..n).filter(|&j| p[j] >= level).collect();
        for &i in &members {
            h[i] += (level - prev) * shapley_in(i, &members, v_g, v_s);
        }
        prev = level;
    }
    for i in 0..n {
        h[i] += (1.0 - p[i]) * v_s[i];
    }
    h
}

/// The coalition values V(p) that collective rationality compares Σ H with: the Choquet sum
/// of the level sets' values plus the singleton coalitions' (1 − p_i)·V_i^S.
pub fn coalition_value(p: &[f64], v_g: &[f64], v_s: &[f64]) -> f64 {
    let n = p.len();
    let mut total: f64 = (0..n).map(|i| (1.0 - p[i]) * v_s[i]).sum();
    let mut prev = 0.0;
    for level in levels(p) {
        let members: Vec<usize> = (0..n).filter(|&j| p[j] >= level).collect();
        let value: f64 = if members.len() < 2 {
            members.iter().map(|&j| v_s[j]).sum()
        } else {
            members.iter().map(|&j| v_g[j]).sum()
        };
        total += (level - prev) * value;
        prev = level;
    }
    total
}

/// Outcome of the verification of eqs. 8–10.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Verification {
    /// Players (by position in the input) whose allocation exceeds their separate cost.
    pub individual_failures: Vec<usize>,
    /// |Σ H − V(p)|, which must be rounding only.
    pub collective_gap: f64,
    pub collective_ok: bool,
    /// Σ p_j·V_j^G ≤ Σ p_j·V_j^S.
    pub superadditive: bool,
}

impl Verification {
    /// Every check held: individual and collective rationality and superadditivity.
    pub fn passed(&self) -> bool {
        self.individual_failures.is_empty() && self.collective_ok && self.superadditive
    }
}

/// Checks individual rationality, collective rationality and superadditivity with a relative
/// tolerance.
pub fn verify(p: &[f64], v_g: &[f64], v_s: &[f64], h: &[f64], tol: f64) -> Verification {
    let n = p.len();
    let individual_failures = (0..n)
        .filter(|&i| h[i].is_nan() || h[i] > v_s[i] + tol * (1.0 + v_s[i].abs()))
        .collect();
    let value = coalition_value(p, v_g, v_s);
    let sum_h: f64 = h.iter().sum();
    let collective_gap = (sum_h - value).abs();
    let scale = 1.0 + value.abs();
    let pg: f64 = (0..n).map(|j| p[j] * v_g[j]).sum();
    let ps: f64 = (0..n).map(|j| p[j] * v_s[j]).sum();
    Verification {
        individual_failures,
        collective_gap,
        collective_ok: collective_gap <= 1e-9 * scale && collective_gap.is_finite(),
        superadditive: pg <= ps + tol * (1.0 + ps.abs()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn worked_example_of_the_spec() {
        let h = fuzzy_shapley(&[1.0, 0.456], &[9.0, 9.0], &[10.0, 12.0]);
        assert!((h[0] - 9.088).abs() < 1e-12, "{h:?}");
        assert!((h[1] - 11.088).abs() < 1e-12, "{h:?}");
        let v = verify(&[1.0, 0.456], &[9.0, 9.0], &[10.0, 12.0], &h, 1e-9);
        assert!(v.passed(), "{v:?}");
    }

    #[test]
    fn noncooperative_allocation_is_the_separate_cost() {
        let h = fuzzy_shapley(&[0.0, 0.0, 0.0], &[1.0, 2.0, 3.0], &[4.0, 5.0, 6.0]);
        assert_eq!(h, vec![4.0, 5.0, 6.0]);
    }

    #[test]
    fn grand_coalition_splits_the_gain_equally() {
        let h = fuzzy_shapley(&[1.0, 1.0, 1.0], &[8.0, 9.0, 10.0], &[10.0, 10.0, 10.0]);
        // Gain −3 shared: each gets V^S − 1.
        assert_eq!(h, vec![9.0, 9.0, 9.0]);
    }

    #[test]
    fn a_cooperation_that_hurts_fails_verification() {
        let p = [1.0, 1.0];
        let (vg, vs) = ([12.0, 12.0], [10.0, 10.0]);
        let h = fuzzy_shapley(&p, &vg, &vs);
        let v = verify(&p, &vg, &vs, &h, 1e-9);
        assert!(!v.superadditive);
        assert_eq!(v.individual_failures, vec![0, 1]);
        assert!(v.collective_ok);
    }

    #[test]
    fn only_the_player_who_loses_fails_individual_rationality() {
        // Players 0 and 1 gain 3 each at U*; player 2 loses 7. The pair {0, 1} (level 1) keeps
        // its gain, while the level-0.2 coalition of all three has a net loss that player 2
        // shares without any gain of its own.
        let p = [1.0, 1.0, 0.2];
        let (vg, vs) = ([7.0, 7.0, 17.0], [10.0, 10.0, 10.0]);
        let h = fuzzy_shapley(&p, &vg, &vs);
        let v = verify(&p, &vg, &vs, &h, 1e-9);
        assert_eq!(v.individual_failures, vec![2], "{h:?}");
        assert!(v.collective_ok);
    }
}
