//! The paper's test cases (docs/MODEL.md, Appendix A) as data: initial states of the
//! vehicles, by scenario name, and the snapshot they make at t = 0.

use crate::config::GameMode;
use crate::engine::{Intersection, Snapshot, VehicleReport};

/// One vehicle's initial state.
#[derive(Debug, Clone, PartialEq)]
pub struct InitialVehicle {
    pub id: &'static str,
    pub route: &'static str,
    pub x_m: f64,
    pub y_m: f64,
    pub speed_mps: f64,
    pub kappa: f64,
}

/// A paper scenario: its vehicles and, for Case 2, the mode the paper ran it in by default.
#[derive(Debug, Clone, PartialEq)]
pub struct PaperCase {
    pub name: &'static str,
    pub description: &'static str,
    pub vehicles: Vec<InitialVehicle>,
    pub default_mode: GameMode,
}

const fn v(
    id: &'static str,
    route: &'static str,
    x_m: f64,
    y_m: f64,
    speed_mps: f64,
    kappa: f64,
) -> InitialVehicle {
    InitialVehicle {
        id,
        route,
        x_m,
        y_m,
        speed_mps,
        kappa,
    }
}

/// κ of (V1, V2, V3) in Case 1's scenarios A–F (Table II).
const CASE1_KAPPA: [(&str, [f64; 3]); 6] = [
    ("paper-case1-a", [-0.8, 0.0, 0.0]),
    ("paper-case1-b", [0.0, 0.0, 0.0]),
    ("paper-case1-c", [1.0, 0.0, 0.0]),
    ("paper-case1-d", [1.0, 0.8, 0.0]),
    ("paper-case1-e", [-0.8, -0.8, -0.8]),
    ("paper-case1-f", [1.0, 0.8, 1.0]),
];

/// Names of the paper's scenarios.
pub fn paper_case_names() -> Vec<String> {
    let mut names: Vec<String> = CASE1_KAPPA.iter().map(|(n, _)| n.to_string()).collect();
    names.push("paper-case2".into());
    names.push("paper-case3".into());
    names
}

/// A paper scenario by name.
pub fn paper_case(name: &str) -> Option<PaperCase> {
    if let Some(&(name, k)) = CASE1_KAPPA.iter().find(|(n, _)| *n == name) {
        return Some(PaperCase {
            name,
            description: "Case 1: three vehicles, personalised decisions by aggressiveness",
            vehicles: vec![
                v("V1", "M1-inside-left", -18.0, -2.0, 5.5, k[0]),
                v("V2", "M2-inside-left", 2.0, -15.0, 4.0, k[1]),
                v("V3", "M3-outside-straight", 20.0, 6.0, 5.0, k[2]),
            ],
            default_mode: GameMode::Fuzzy,
        });
    }
    match name {
        "paper-case2" => Some(PaperCase {
            name: "paper-case2",
            description: "Case 2: four vehicles, noncooperative vs fuzzy vs grand coalition",
            vehicles: vec![
                v("V1", "M1-outside-straight", -15.0, -6.0, 5.5, 0.8),
                v("V2", "M4-outside-straight", -6.0, 5.0, 4.0, -0.1),
                v("V3", "M3-inside-left", 10.0, 2.0, 5.0, -0.2),
                v("V4", "M2-outside-right", 6.0, -20.0, 4.0, 0.0),
            ],
            default_mode: GameMode::Fuzzy,
        }),
        "paper-case3" => Some(PaperCase {
            name: "paper-case3",
            description: "Case 3: eight vehicles, ten conflicts",
            vehicles: vec![
                v("V1", "M1-inside-left", -10.0, -2.0, 5.5, -0.2),
                v("V2", "M1-outside-straight", -15.0, -6.0, 5.5, 0.8),
                v("V3", "M2-inside-left", 2.0, -10.0, 5.0, 0.0),
                v("V4", "M2-outside-right", 6.0, -15.0, 5.0, 0.3),
                v("V5", "M3-inside-left", 10.0, 2.0, 4.5, 0.2),
                v("V6", "M3-outside-straight", 15.0, 6.0, 4.5, 0.5),
                v("V7", "M4-inside-left", -2.0, 10.0, 4.0, 0.0),
                v("V8", "M4-outside-right", -6.0, 15.0, 4.0, 0.2),
            ],
            default_mode: GameMode::Fuzzy,
        }),
        _ => None,
    }
}

impl InitialVehicle {
    /// The vehicle's route index and arc length along it in `x`.
    pub fn on_route(&self, x: &Intersection) -> (usize, f64) {
        let route = x
            .route_index(self.route)
            .expect("paper routes exist in the default layout");
        let s = x.routes[route]
            .path
            .project(crate::engine::geometry::Vec2::new(self.x_m, self.y_m))
            .s_m;
        (route, s)
    }
}

impl PaperCase {
    /// The first route of the case that layout `x` does not have (a configuration whose
    /// `intersection.movements` or `lanes_per_arm` leave it out), if any: the case cannot be
    /// placed on such a layout.
    pub fn missing_route(&self, x: &Intersection) -> Option<&'static str> {
        self.vehicles
            .iter()
            .map(|v| v.route)
            .find(|r| x.route_index(r).is_none())
    }

    /// The snapshot at t = 0 (on a layout that has the case's routes: [`Self::missing_route`]): each vehicle on its lane centre, heading along its route,
    /// coasting with the wheels straight, reports fresh.
    pub fn snapshot(&self, x: &Intersection) -> Snapshot {
        Snapshot {
            tick: 0,
            vehicles: self
                .vehicles
                .iter()
                .map(|v| {
                    let (route, s) = v.on_route(x);
                    VehicleReport {
                        id: v.id.to_string(),
                        route: v.route.to_string(),
                        x_m: v.x_m,
                        y_m: v.y_m,
                        heading_rad: x.routes[route].path.heading_at(s),
                        speed_mps: v.speed_mps,
                        accel_mps2: 0.0,
                        steer_rad: 0.0,
                        kappa: v.kappa,
                        length_m: None,
                        width_m: None,
                        report_age_ms: 0.0,
                        ghost: false,
                    }
                })
                .collect(),
        }
    }
}
