//! SSAM's path-based time to collision: when two vehicles' footprints would first touch if
//! each kept its speed along its route. One copy, for two readers: the simulator's measures
//! (`measures`, every pair at every step) and the supervisor's TTC rule (`engine::supervisor`,
//! which keeps the measured TTC of a crossing pair above `safety.ttc_min_s`).

use super::footprint::{rects_overlap, Body, Footprint};
use super::Intersection;

/// How far ahead the time to collision looks (s): pairs that would not touch within it have
/// none.
pub const TTC_HORIZON_S: f64 = 10.0;
/// The coarse sampling step of the TTC search (s), refined by bisection at the first overlap.
pub const TTC_STEP_S: f64 = 0.1;

/// A vehicle as the TTC sees it: where it is on its route, how fast it goes, and its body.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Mover {
    pub route: usize,
    pub s_m: f64,
    pub speed_mps: f64,
    pub body: Body,
}

impl Mover {
    /// Its footprint `tau` seconds ahead at its current speed ([`Body::rect_on`]).
    fn rect_after(&self, x: &Intersection, tau: f64) -> Footprint {
        let path = &x.routes[self.route].path;
        self.body
            .rect_on(path, self.s_m + self.speed_mps * tau, 0.0)
    }
}

/// SSAM's time to collision, along the routes: the first τ ∈ [0, `TTC_HORIZON_S`] at which the
/// two footprints would overlap if both vehicles kept their current speed along their routes;
/// None if they would not. Each footprint is its own body's, centred on its route and turned
/// as a body that tracks the route is ([`Body::pose_on`]: on an arc, the tangent less the
/// side-slip angle; drawn along the tangent, opposite left turns on the default layout would
/// never touch, while their bodies do).
///
/// The search advances conservatively: two centres farther apart than a footprint diagonal
/// cannot touch before they have closed that distance at the sum of their speeds, so far-apart
/// pairs cost a few samples; closer ones are sampled every `TTC_STEP_S` and the first overlap
/// is refined by bisection.
pub fn path_ttc_s(x: &Intersection, a: Mover, b: Mover) -> Option<f64> {
    first_touch(x, a, b, TTC_HORIZON_S, 30)
}

/// Whether the footprints would touch within `horizon_s` (the TTC is below it), without
/// refining when: a rule that asks only that looks no further than its bound, which costs a
/// few samples for most pairs.
pub fn touch_within(x: &Intersection, a: Mover, b: Mover, horizon_s: f64) -> bool {
    first_touch(x, a, b, horizon_s, 0).is_some()
}

/// The search of [`path_ttc_s`]: the first sample with overlapping footprints, refined by
/// `refine` bisections between it and the last clear sample.
fn first_touch(x: &Intersection, a: Mover, b: Mover, horizon_s: f64, refine: u32) -> Option<f64> {
    let at = |tau: f64| (a.rect_after(x, tau), b.rect_after(x, tau));
    let touch = |(ra, rb)| rects_overlap(ra, rb);
    // Two centres farther apart than half of each diagonal cannot have touching footprints.
    let half_diagonal = |b: Body| 0.5 * b.length_m.hypot(b.width_m);
    let reach_m = half_diagonal(a.body) + half_diagonal(b.body);
    let closing_max_mps = a.speed_mps.max(0.0) + b.speed_mps.max(0.0);
    let mut tau = 0.0;
    let mut clear = 0.0;
    loop {
        let poses = at(tau);
        if touch(poses) {
            if tau == 0.0 {
                return Some(0.0);
            }
            let (mut lo, mut hi) = (clear, tau);
            for _ in 0..refine {
                let mid = 0.5 * (lo + hi);
                if touch(at(mid)) {
                    hi = mid;
                } else {
                    lo = mid;
                }
            }
            return Some(hi);
        }
        let gap_m = poses.0 .0.dist(poses.1 .0) - reach_m;
        if tau >= horizon_s
            || closing_max_mps <= 1e-9
            || gap_m > closing_max_mps * (horizon_s - tau)
        {
            return None;
        }
        clear = tau;
        tau = (tau + (gap_m / closing_max_mps).max(TTC_STEP_S)).min(horizon_s);
    }
}
