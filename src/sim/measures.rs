//! The measures of model.md §9, accumulated while a simulation runs: per vehicle (speed,
//! acceleration and jerk, max and RMS; travel time and delay), per conflicting pair (minimum
//! distance, minimum TTC, post-encroachment time), collisions and deadlocks.

use crate::engine::geometry::{ConflictKind, Vec2};
use crate::engine::Intersection;
use serde::Serialize;

/// One vehicle's measures over its time in the decision zone.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct VehicleSummary {
    pub id: String,
    pub kappa: f64,
    pub route: String,
    pub v_max_mps: f64,
    pub v_rms_mps: f64,
    pub a_max_mps2: f64,
    pub a_rms_mps2: f64,
    pub jerk_max_mps3: f64,
    pub jerk_rms_mps3: f64,
    pub travel_time_s: f64,
    pub delay_s: f64,
    /// When it left the decision zone, if it did.
    pub exit_time_s: Option<f64>,
    pub compliant: bool,
}

/// One conflicting pair's measures.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PairSummary {
    pub a: String,
    pub b: String,
    /// `cross`, `confluence` or `following`.
    pub kind: &'static str,
    pub min_distance_m: f64,
    /// Following: gap / closing speed; crossing and merging: |TTC_a − TTC_b| at the shared
    /// point while both are before it. None if never defined.
    pub min_ttc_s: Option<f64>,
    /// Post-encroachment time at the shared point, if both passed it.
    pub pet_s: Option<f64>,
}

/// A collision: two footprints overlapped.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Collision {
    pub a: String,
    pub b: String,
    pub time_s: f64,
    /// Whether both vehicles were compliant.
    pub among_compliant: bool,
}

/// Accumulates one vehicle's samples.
#[derive(Debug, Clone)]
pub struct VehicleTrack {
    pub id: String,
    pub kappa: f64,
    pub route: usize,
    pub compliant: bool,
    pub enter_s: f64,
    pub s_enter_m: f64,
    pub exit_s: Option<f64>,
    pub s_last_m: f64,
    n: u64,
    v_max: f64,
    v_sq: f64,
    a_max: f64,
    a_sq: f64,
    j_max: f64,
    j_sq: f64,
    j_n: u64,
    last_accel: Option<f64>,
    pub stopped_since_s: Option<f64>,
    pub longest_stop_s: f64,
    /// The same for stops spent waiting on an adversary (directly or through a chain of
    /// waiting vehicles): not a deadlock, the vehicle is held behind an obstacle.
    blocked_since_s: Option<f64>,
    pub longest_blocked_stop_s: f64,
}

impl VehicleTrack {
    pub fn new(id: String, kappa: f64, route: usize, compliant: bool, t: f64, s: f64) -> Self {
        VehicleTrack {
            id,
            kappa,
            route,
            compliant,
            enter_s: t,
            s_enter_m: s,
            exit_s: None,
            s_last_m: s,
            n: 0,
            v_max: 0.0,
            v_sq: 0.0,
            a_max: 0.0,
            a_sq: 0.0,
            j_max: 0.0,
            j_sq: 0.0,
            j_n: 0,
            last_accel: None,
            stopped_since_s: None,
            longest_stop_s: 0.0,
            blocked_since_s: None,
            longest_blocked_stop_s: 0.0,
        }
    }

    /// A sample at a tick: speed, the acceleration being applied, and whether the vehicle is
    /// waiting on an adversary.
    pub fn sample(&mut self, t: f64, s: f64, v: f64, a: f64, period_s: f64, blocked: bool) {
        self.n += 1;
        self.s_last_m = s;
        self.v_max = self.v_max.max(v);
        self.v_sq += v * v;
        self.a_max = self.a_max.max(a.abs());
        self.a_sq += a * a;
        if let Some(prev) = self.last_accel {
            let j = (a - prev) / period_s;
            self.j_max = self.j_max.max(j.abs());
            self.j_sq += j * j;
            self.j_n += 1;
        }
        self.last_accel = Some(a);
        if v < 0.05 && blocked {
            self.stopped_since_s = None;
            let since = *self.blocked_since_s.get_or_insert(t);
            self.longest_blocked_stop_s = self.longest_blocked_stop_s.max(t - since);
        } else if v < 0.05 {
            self.blocked_since_s = None;
            let since = *self.stopped_since_s.get_or_insert(t);
            self.longest_stop_s = self.longest_stop_s.max(t - since);
        } else {
            self.stopped_since_s = None;
            self.blocked_since_s = None;
        }
    }

    pub fn summary(&self, x: &Intersection, now_s: f64, v_max_mps: f64) -> VehicleSummary {
        let n = self.n.max(1) as f64;
        let end = self.exit_s.unwrap_or(now_s);
        let travel = end - self.enter_s;
        let free = (self.s_last_m - self.s_enter_m).max(0.0) / v_max_mps;
        VehicleSummary {
            id: self.id.clone(),
            kappa: self.kappa,
            route: x.routes[self.route].id.clone(),
            v_max_mps: self.v_max,
            v_rms_mps: (self.v_sq / n).sqrt(),
            a_max_mps2: self.a_max,
            a_rms_mps2: (self.a_sq / n).sqrt(),
            jerk_max_mps3: self.j_max,
            jerk_rms_mps3: (self.j_sq / self.j_n.max(1) as f64).sqrt(),
            travel_time_s: travel,
            delay_s: (travel - free).max(0.0),
            exit_time_s: self.exit_s,
            compliant: self.compliant,
        }
    }
}

/// How two routes interact.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Relation {
    /// A conflict point with arc lengths on each route.
    Point {
        kind: ConflictKind,
        s_a: f64,
        s_b: f64,
    },
    /// A shared lane: on route b the same place is at s + offset, over [from, to] of route a.
    Lane { from: f64, to: f64, offset: f64 },
}

/// The relations between two routes (empty if they never meet).
pub fn relations(x: &Intersection, ra: usize, rb: usize) -> Vec<Relation> {
    if ra == rb {
        return vec![Relation::Lane {
            from: f64::NEG_INFINITY,
            to: f64::INFINITY,
            offset: 0.0,
        }];
    }
    let mut out: Vec<Relation> = x
        .conflicts_between(ra, rb)
        .map(|cp| Relation::Point {
            kind: cp.kind,
            s_a: cp.s_on(ra),
            s_b: cp.s_on(rb),
        })
        .collect();
    for &k in &x.shared_of_route[ra] {
        let sh = &x.shared_segments[k];
        if sh.other == rb {
            out.push(Relation::Lane {
                from: sh.from_m,
                to: sh.to_m,
                offset: sh.offset_m,
            });
        }
    }
    out
}

/// Accumulates one pair's measures.
#[derive(Debug, Clone)]
pub struct PairTrack {
    pub a: usize,
    pub b: usize,
    pub relations: Vec<Relation>,
    pub min_distance_m: f64,
    pub min_ttc_s: Option<f64>,
    /// Times each vehicle passed each point relation (by index).
    pub passed: Vec<(Option<f64>, Option<f64>)>,
}

impl PairTrack {
    pub fn new(a: usize, b: usize, relations: Vec<Relation>) -> Self {
        let n = relations.len();
        PairTrack {
            a,
            b,
            relations,
            min_distance_m: f64::INFINITY,
            min_ttc_s: None,
            passed: vec![(None, None); n],
        }
    }

    pub fn kind(&self) -> &'static str {
        match self.relations.first() {
            Some(Relation::Point {
                kind: ConflictKind::Cross,
                ..
            }) => "cross",
            Some(Relation::Point {
                kind: ConflictKind::Confluence,
                ..
            }) => "confluence",
            _ => "following",
        }
    }

    /// A sample: positions along each route, speeds, lengths, centre positions.
    #[allow(clippy::too_many_arguments)]
    pub fn sample(
        &mut self,
        t: f64,
        (sa, va, la, pa): (f64, f64, f64, Vec2),
        (sb, vb, lb, pb): (f64, f64, f64, Vec2),
        prev: Option<(f64, f64)>,
    ) {
        self.min_distance_m = self.min_distance_m.min(pa.dist(pb));
        let mut ttc = |v: f64| {
            if v.is_finite() && v >= 0.0 {
                self.min_ttc_s = Some(self.min_ttc_s.map_or(v, |m: f64| m.min(v)));
            }
        };
        for (k, r) in self.relations.iter().enumerate() {
            match *r {
                Relation::Point { s_a, s_b, .. } => {
                    if sa < s_a && sb < s_b && va > 0.1 && vb > 0.1 {
                        ttc(((s_a - sa) / va - (s_b - sb) / vb).abs());
                    }
                    if let Some((psa, psb)) = prev {
                        if psa < s_a && sa >= s_a && self.passed[k].0.is_none() {
                            self.passed[k].0 = Some(t);
                        }
                        if psb < s_b && sb >= s_b && self.passed[k].1.is_none() {
                            self.passed[k].1 = Some(t);
                        }
                    }
                }
                Relation::Lane { from, to, offset } => {
                    let sb_on_a = sb - offset;
                    let on = |s: f64| s >= from - la && s <= to + la;
                    if on(sa) && on(sb_on_a) {
                        let (gap, closing) = if sb_on_a > sa {
                            (sb_on_a - sa - 0.5 * (la + lb), va - vb)
                        } else {
                            (sa - sb_on_a - 0.5 * (la + lb), vb - va)
                        };
                        if closing > 1e-3 && gap > 0.0 {
                            ttc(gap / closing);
                        }
                    }
                }
            }
        }
    }

    pub fn pet_s(&self) -> Option<f64> {
        self.passed
            .iter()
            .filter_map(|(a, b)| Some((a.as_ref()? - b.as_ref()?).abs()))
            .reduce(f64::min)
    }
}

pub use crate::engine::geometry::footprint::rects_overlap;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rectangles() {
        let a = (Vec2::new(0.0, 0.0), 0.0, 4.5, 1.8);
        assert!(rects_overlap(a, (Vec2::new(4.0, 0.0), 0.0, 4.5, 1.8)));
        assert!(!rects_overlap(a, (Vec2::new(4.6, 0.0), 0.0, 4.5, 1.8)));
        assert!(!rects_overlap(a, (Vec2::new(0.0, 1.9), 0.0, 4.5, 1.8)));
        // Crossing at right angles near a corner.
        assert!(rects_overlap(
            a,
            (Vec2::new(2.5, 2.0), std::f64::consts::FRAC_PI_2, 4.5, 1.8)
        ));
        assert!(!rects_overlap(
            a,
            (Vec2::new(3.3, 2.5), std::f64::consts::FRAC_PI_2, 4.5, 1.8)
        ));
    }
}
