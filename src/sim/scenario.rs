//! The built-in scenarios of the simulator: the paper's cases (fixed initial states) and seeded
//! random traffic (Poisson arrivals per approach lane, `crate::arrivals`).

use crate::arrivals::{Arrival, Behaviour, RandomTraffic};
use crate::engine::Intersection;
use crate::scenarios::{paper_case, paper_case_names, PaperCase};

/// A scenario: its name and the vehicles that arrive.
#[derive(Debug, Clone, PartialEq)]
pub struct Scenario {
    pub name: String,
    pub description: String,
    /// Fixed arrivals (paper cases) known up front.
    pub arrivals: Vec<Arrival>,
    /// Random traffic generated during the run, if any.
    pub random: Option<RandomTraffic>,
    /// Default duration (s); paper cases end early once every vehicle has left.
    pub duration_s: f64,
    /// End as soon as every vehicle has left the decision zone.
    pub end_when_empty: bool,
}

/// Names and one-line descriptions of the built-in scenarios.
pub fn builtin() -> Vec<(String, String)> {
    let mut v: Vec<(String, String)> = paper_case_names()
        .into_iter()
        .map(|n| {
            let d = paper_case(&n)
                .map(|c| c.description.to_string())
                .unwrap_or_default();
            (n, d)
        })
        .collect();
    v.push((
        "random".into(),
        "seeded Poisson arrivals on every approach lane at --demand-vph per lane (default 300)"
            .into(),
    ));
    v.push((
        "rush".into(),
        "saturated arrivals (1200 veh/h per lane): queues on every approach".into(),
    ));
    v
}

fn paper(case: &PaperCase, x: &Intersection) -> Vec<Arrival> {
    case.vehicles
        .iter()
        .map(|v| {
            let (route, s) = v.on_route(x);
            Arrival {
                time_s: 0.0,
                id: v.id.to_string(),
                route,
                s_m: s,
                speed_mps: v.speed_mps,
                kappa: v.kappa,
                behaviour: Behaviour::Compliant,
            }
        })
        .collect()
}

/// Builds a scenario by name. `demand_vph` and `seed` apply to the random ones.
pub fn build(name: &str, x: &Intersection, demand_vph: Option<f64>, seed: u64) -> Option<Scenario> {
    if let Some(case) = paper_case(name) {
        return Some(Scenario {
            name: name.to_string(),
            description: case.description.to_string(),
            arrivals: paper(&case, x),
            random: None,
            duration_s: 30.0,
            end_when_empty: true,
        });
    }
    let (demand, description) = match name {
        "random" => (demand_vph.unwrap_or(300.0), "random traffic"),
        "rush" => (demand_vph.unwrap_or(1200.0), "saturated traffic"),
        _ => return None,
    };
    Some(Scenario {
        name: name.to_string(),
        description: description.to_string(),
        arrivals: Vec::new(),
        random: Some(RandomTraffic {
            demand_vph: demand,
            seed,
            kappa_spread: 0.8,
            entry_speed_mps: 6.0,
        }),
        duration_s: 120.0,
        end_when_empty: false,
    })
}
