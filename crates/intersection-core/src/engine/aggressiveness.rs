//! What a vehicle's aggressiveness κ ∈ [−1, 1] controls: its participation in the grand
//! coalition (eq. 12) and the weights of safety and efficiency in its cost (eq. 13b).

use crate::config::GameMode;

/// Participation p(κ) = exp(−π κ²) in the grand coalition (eq. 12 with μ̂ = 0, σ̂ = 1/√(2π)).
pub fn participation(kappa: f64) -> f64 {
    (-std::f64::consts::PI * kappa * kappa).exp()
}

/// Participation under a mode: fuzzy uses p(κ), noncooperative 0, grand 1; the baselines play
/// no game (0).
pub fn participation_in(mode: GameMode, kappa: f64) -> f64 {
    match mode {
        GameMode::Fuzzy => participation(kappa),
        GameMode::Noncooperative | GameMode::Fcfs | GameMode::Signal => 0.0,
        GameMode::Grand => 1.0,
    }
}

/// Safety weight k_s = e^{1−κ}/(e^{1−κ} + e^{1+κ}) = 1/(1 + e^{2κ}).
pub fn safety_weight(kappa: f64) -> f64 {
    1.0 / (1.0 + (2.0 * kappa).exp())
}

/// Efficiency weight k_e = 1/(1 + e^{−2κ}) = 1 − k_s.
pub fn efficiency_weight(kappa: f64) -> f64 {
    1.0 / (1.0 + (-2.0 * kappa).exp())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn participation_values() {
        assert_eq!(participation(0.0), 1.0);
        assert!((participation(0.5) - 0.4559).abs() < 1e-4);
        assert!((participation(-0.5) - 0.4559).abs() < 1e-4);
        assert!((participation(1.0) - 0.0432).abs() < 1e-4);
        assert!((participation(0.8) - 0.1339).abs() < 1e-4);
    }

    #[test]
    fn weights_match_the_papers_form() {
        for k in [-1.0f64, -0.8, -0.2, 0.0, 0.3, 1.0] {
            let ks_paper = (1.0 - k).exp() / ((1.0 - k).exp() + (1.0 + k).exp());
            assert!((safety_weight(k) - ks_paper).abs() < 1e-12);
            assert!((safety_weight(k) + efficiency_weight(k) - 1.0).abs() < 1e-12);
        }
        assert_eq!(safety_weight(0.0), 0.5);
        assert!((safety_weight(1.0) - 0.1192).abs() < 1e-4);
        assert!((efficiency_weight(-0.8) - 0.1680).abs() < 1e-4);
    }
}
