//! Intersection geometry: the one type, [`Intersection`], that owns the layout, the routes and
//! their conflict points, so other layouts (MAP-like JSON, SUMO junctions) can later be loaded
//! behind the same interface.

pub mod conflicts;
pub mod footprint;
pub mod layout;
pub mod path;
pub mod ttc;

pub use conflicts::{ConflictKind, ConflictPoint, SharedSegment};
pub use layout::{rect_overlaps_square, Route};
pub use path::{wrap_angle, Path, Projection, Segment, Vec2};

use crate::config::{Config, ConfigError, Movement};
use serde::Serialize;
use std::collections::BTreeMap;

/// Position of a vehicle relative to the conflict zone (paper §II-A).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
pub enum VehicleClass {
    /// Ready vehicle: before the conflict zone.
    RV,
    /// Passing vehicle: some part of it is inside the conflict zone.
    PV,
    /// Outside vehicle: it has left the conflict zone.
    OV,
}

impl VehicleClass {
    /// The name on the wire and in the outputs (`RV`, `PV`, `OV`).
    pub fn as_str(self) -> &'static str {
        match self {
            VehicleClass::RV => "RV",
            VehicleClass::PV => "PV",
            VehicleClass::OV => "OV",
        }
    }
}

/// The intersection: routes, conflict points, shared lanes and zones.
#[derive(Debug, Clone, Serialize)]
pub struct Intersection {
    /// Half the side of the square conflict zone.
    pub cz_half_m: f64,
    pub decision_zone_radius_m: f64,
    pub lane_width_m: f64,
    pub lanes_per_arm: u32,
    pub routes: Vec<Route>,
    pub conflict_points: Vec<ConflictPoint>,
    pub shared_segments: Vec<SharedSegment>,
    /// For each route, the indices of its conflict points.
    #[serde(skip)]
    pub conflicts_of_route: Vec<Vec<usize>>,
    /// For each route, its shared segments (with itself as `route`).
    #[serde(skip)]
    pub shared_of_route: Vec<Vec<usize>>,
    /// For each pair of routes, whether they have a conflict point.
    #[serde(skip)]
    routes_conflict: Vec<Vec<bool>>,
    #[serde(skip)]
    route_ids: BTreeMap<String, usize>,
}

impl Intersection {
    /// Builds the intersection the configuration describes.
    pub fn from_config(config: &Config) -> Result<Intersection, ConfigError> {
        let routes = layout::build_routes(config)?;
        let (conflict_points, shared_segments) = conflicts::find_conflicts(&routes, config);
        let mut conflicts_of_route = vec![Vec::new(); routes.len()];
        for (k, cp) in conflict_points.iter().enumerate() {
            conflicts_of_route[cp.route_a].push(k);
            conflicts_of_route[cp.route_b].push(k);
        }
        let mut shared_of_route = vec![Vec::new(); routes.len()];
        for (k, sh) in shared_segments.iter().enumerate() {
            shared_of_route[sh.route].push(k);
        }
        let mut routes_conflict = vec![vec![false; routes.len()]; routes.len()];
        for cp in &conflict_points {
            routes_conflict[cp.route_a][cp.route_b] = true;
            routes_conflict[cp.route_b][cp.route_a] = true;
        }
        let route_ids = routes
            .iter()
            .enumerate()
            .map(|(i, r)| (r.id.clone(), i))
            .collect();
        Ok(Intersection {
            cz_half_m: f64::from(config.intersection.lanes_per_arm)
                * config.intersection.lane_width_m,
            decision_zone_radius_m: config.intersection.decision_zone_radius_m,
            lane_width_m: config.intersection.lane_width_m,
            lanes_per_arm: config.intersection.lanes_per_arm,
            routes,
            conflict_points,
            shared_segments,
            conflicts_of_route,
            shared_of_route,
            routes_conflict,
            route_ids,
        })
    }

    /// Whether routes `a` and `b` have a conflict point (a crossing, merge or divergence).
    pub fn routes_conflict(&self, a: usize, b: usize) -> bool {
        self.routes_conflict[a][b]
    }

    /// The index of a route by id (`M1-inside-left`).
    pub fn route_index(&self, id: &str) -> Option<usize> {
        self.route_ids.get(id).copied()
    }

    /// The index of a route by its parts (`M1`, `inside`, `left`).
    pub fn route_by_parts(&self, entry: &str, lane: &str, movement: Movement) -> Option<usize> {
        self.route_index(&format!("{entry}-{lane}-{}", movement.as_str()))
    }

    /// The conflict points between two routes, each with its index in `conflict_points`.
    pub fn conflicts_between(
        &self,
        a: usize,
        b: usize,
    ) -> impl Iterator<Item = (usize, &ConflictPoint)> {
        self.conflicts_of_route[a]
            .iter()
            .map(|&k| (k, &self.conflict_points[k]))
            .filter(move |(_, cp)| cp.other(a) == b)
    }

    /// Classifies a vehicle by its footprint and its arc length on its route.
    pub fn classify(
        &self,
        route: usize,
        s_m: f64,
        centre: Vec2,
        heading_rad: f64,
        length_m: f64,
        width_m: f64,
    ) -> VehicleClass {
        if rect_overlaps_square(
            centre,
            heading_rad,
            length_m / 2.0,
            width_m / 2.0,
            self.cz_half_m,
        ) {
            VehicleClass::PV
        } else if s_m < self.routes[route].cz_mid_s_m() {
            VehicleClass::RV
        } else {
            VehicleClass::OV
        }
    }

    /// Whether a point is inside the decision zone.
    pub fn in_decision_zone(&self, p: Vec2) -> bool {
        p.norm() <= self.decision_zone_radius_m
    }

    /// The first place on `route` a vehicle may not enter uninvited: the conflict-zone entry,
    /// or the start of the route's first conflict area if that comes earlier, with each area
    /// grown by `extra_m` (half the length a vehicle has beyond the nominal one).
    pub fn first_edge_m(&self, route: usize, extra_m: f64) -> f64 {
        self.conflicts_of_route[route]
            .iter()
            .map(|&k| self.conflict_points[k].area_on(route).0 - extra_m)
            .fold(self.routes[route].cz_entry_s_m, f64::min)
    }
}

#[cfg(test)]
mod tests;
