//! Vehicles that do not behave: named on the command line (`ID:ignore`, `ID:silent@T`,
//! `ID:stop@T`), or drawn among random arrivals with a probability. A drawn adversary depends
//! only on (seed, vehicle id), never on the order in which vehicles happen to enter, so every
//! control mode meets the same adversaries in the same demand.

use crate::arrivals::{Arrival, Behaviour};
use crate::traffic::SplitMix64;

/// The latest a drawn `silent` adversary falls silent after its arrival (s).
pub const DRAWN_SILENT_AFTER_MAX_S: f64 = 10.0;
/// The range of a drawn `stop` adversary's stay in the conflict zone (s).
pub const DRAWN_STOP_S: (f64, f64) = (2.0, 10.0);

/// Why an adversary on the command line cannot be read.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum AdversaryError {
    #[error("adversary `{0}`: expected ID:ignore, ID:silent@T or ID:stop@T (T in seconds)")]
    Form(String),
    #[error("adversary `{0}`: the time must be a non-negative number of seconds")]
    Time(String),
}

/// Reads `ID:ignore`, `ID:silent@T` (silent from simulated time T) or `ID:stop@T` (once in
/// the conflict zone, stop and stay T seconds).
pub fn parse_adversary(spec: &str) -> Result<(String, Behaviour), AdversaryError> {
    let form = || AdversaryError::Form(spec.to_string());
    let (id, kind) = spec.split_once(':').ok_or_else(form)?;
    if id.is_empty() {
        return Err(form());
    }
    let time = |t: &str| match t.parse::<f64>() {
        Ok(v) if v.is_finite() && v >= 0.0 => Ok(v),
        _ => Err(AdversaryError::Time(spec.to_string())),
    };
    let behaviour = match kind.split_once('@') {
        None if kind == "ignore" => Behaviour::IgnoresDecisions,
        Some(("silent", t)) => Behaviour::SilentAt(time(t)?),
        Some(("stop", t)) => Behaviour::StopsInConflictZone(time(t)?),
        _ => return Err(form()),
    };
    Ok((id.to_string(), behaviour))
}

/// FNV-1a of a vehicle id: a stable per-vehicle salt.
fn fnv1a(s: &str) -> u64 {
    s.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
    })
}

/// Whether a random arrival misbehaves, with probability `rate`, and how: one of the three
/// kinds, uniformly, its times drawn relative to its arrival at the zone edge.
pub(crate) fn drawn(seed: u64, arrival: &Arrival, rate: f64) -> Behaviour {
    if rate <= 0.0 {
        return Behaviour::Compliant;
    }
    let mut rng = SplitMix64::new(seed ^ 0xAD5E_A5A1_0000_0000 ^ fnv1a(&arrival.id));
    if rng.uniform(0.0, 1.0) >= rate {
        return Behaviour::Compliant;
    }
    match rng.next_u64() % 3 {
        0 => Behaviour::IgnoresDecisions,
        1 => Behaviour::SilentAt(arrival.time_s + rng.uniform(0.0, DRAWN_SILENT_AFTER_MAX_S)),
        _ => Behaviour::StopsInConflictZone(rng.uniform(DRAWN_STOP_S.0, DRAWN_STOP_S.1)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_the_three_kinds_and_refuses_the_rest() {
        let good = [
            ("R00010:ignore", Behaviour::IgnoresDecisions),
            ("V3:silent@1.5", Behaviour::SilentAt(1.5)),
            ("V7:stop@6", Behaviour::StopsInConflictZone(6.0)),
        ];
        for (s, b) in good {
            assert_eq!(
                parse_adversary(s),
                Ok((s.split(':').next().unwrap().into(), b))
            );
        }
        let bad = [
            "V1",
            ":ignore",
            "V1:jump",
            "V1:silent",
            "V1:stop@-1",
            "V1:stop@x",
        ];
        for s in bad {
            assert!(parse_adversary(s).is_err(), "{s}");
        }
        assert_eq!(good.len() + bad.len(), 9);
    }

    #[test]
    fn a_drawn_adversary_depends_on_seed_and_id_only() {
        let arrival = |id: &str| Arrival {
            time_s: 12.0,
            id: id.to_string(),
            route: 0,
            s_m: 0.0,
            speed_mps: 6.0,
            kappa: 0.0,
            behaviour: Behaviour::Compliant,
        };
        let ids: Vec<String> = (1..=2000).map(|k| format!("R{k:05}")).collect();
        let kinds: Vec<Behaviour> = ids.iter().map(|id| drawn(3, &arrival(id), 0.2)).collect();
        let again: Vec<Behaviour> = ids.iter().map(|id| drawn(3, &arrival(id), 0.2)).collect();
        assert_eq!(kinds, again);
        let bad = kinds.iter().filter(|b| **b != Behaviour::Compliant).count();
        assert!((300..500).contains(&bad), "about 20 % of 2000: {bad}");
        for b in &kinds {
            match *b {
                Behaviour::SilentAt(t) => assert!((12.0..22.0).contains(&t)),
                Behaviour::StopsInConflictZone(h) => assert!((2.0..10.0).contains(&h)),
                _ => {}
            }
        }
        assert!(ids
            .iter()
            .all(|id| drawn(3, &arrival(id), 0.0) == Behaviour::Compliant));
    }
}
