//! Conflict points and shared lane segments, computed from the route geometry.
//!
//! Cross points are transversal intersections of two centrelines (line–line, line–arc,
//! arc–arc, solved exactly), and places where two centrelines that do not cross pass so close
//! that the vehicles on them would touch (opposing left turns do on the default layout: their
//! bodies, yawed by the side slip, overlap by 0.1 m at the closest point). Confluence points
//! are where two routes from different lanes begin to share an outgoing lane. Shared segments
//! (the same lane before a diverge or after a merge) carry the leading-vehicle relation.
//!
//! Footprints are drawn as the body of a vehicle whose centre of gravity follows the path
//! exactly (`Path::body_pose`): on an arc its yaw is the tangent less the side-slip angle.

use super::footprint::{rects_overlap, Body};
use super::layout::Route;
use super::path::{wrap_angle, Path, Segment, Vec2};
use crate::config::Config;
use serde::Serialize;

/// What kind of conflict two routes have at a point.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum ConflictKind {
    /// The centrelines cross.
    Cross,
    /// The routes join the same outgoing lane.
    Confluence,
}

/// A conflict point between routes `route_a` < `route_b`.
#[derive(Debug, Clone, Serialize)]
pub struct ConflictPoint {
    pub kind: ConflictKind,
    pub route_a: usize,
    pub route_b: usize,
    pub point: Vec2,
    /// Arc length of the point on each route.
    pub s_a_m: f64,
    pub s_b_m: f64,
    /// Angle between the two headings at the point (0 for a confluence).
    pub angle_rad: f64,
    /// Conflict area on each route: the arc-length interval in which a nominal vehicle could
    /// overlap a nominal vehicle of the other route near the point.
    pub area_a_m: (f64, f64),
    pub area_b_m: (f64, f64),
}

impl ConflictPoint {
    /// Arc length of the point on `route`, which must be one of the pair.
    pub fn s_on(&self, route: usize) -> f64 {
        if route == self.route_a {
            self.s_a_m
        } else {
            self.s_b_m
        }
    }
    /// Conflict area on `route`.
    pub fn area_on(&self, route: usize) -> (f64, f64) {
        if route == self.route_a {
            self.area_a_m
        } else {
            self.area_b_m
        }
    }
    /// The other route of the pair.
    pub fn other(&self, route: usize) -> usize {
        if route == self.route_a {
            self.route_b
        } else {
            self.route_a
        }
    }
}

/// Two routes share a lane over `[from_m, to_m]` of `route`; on `other` the same place is at
/// `s + offset_m`.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct SharedSegment {
    pub route: usize,
    pub other: usize,
    pub from_m: f64,
    pub to_m: f64,
    pub offset_m: f64,
    /// Where, past `to_m`, the two centrelines are at least a vehicle width (plus the conflict
    /// margin) apart: until then two vehicles on them can still touch after a diverge.
    pub separate_at_m: f64,
}

const EPS: f64 = 1e-9;
/// Intersections at a smaller angle than this are tangencies (merges), not crossings.
const MIN_CROSS_SIN: f64 = 0.05;

/// Arc-length parameters (on a, on b) of the transversal intersections of two segments.
fn segment_intersections(a: &Segment, b: &Segment) -> Vec<(f64, f64)> {
    let mut out = Vec::new();
    match (a, b) {
        (
            Segment::Line {
                start: p,
                heading_rad: ha,
                length_m: la,
            },
            Segment::Line {
                start: q,
                heading_rad: hb,
                length_m: lb,
            },
        ) => {
            let (da, db) = (Vec2::from_heading(*ha), Vec2::from_heading(*hb));
            let den = da.cross(db);
            if den.abs() > EPS {
                let t = q.minus(*p).cross(db) / den;
                let u = q.minus(*p).cross(da) / den;
                if (-EPS..=la + EPS).contains(&t) && (-EPS..=lb + EPS).contains(&u) {
                    out.push((t, u));
                }
            }
        }
        (Segment::Line { .. }, Segment::Arc { .. }) => {
            for (u, t) in line_arc(b, a) {
                out.push((t, u));
            }
        }
        (Segment::Arc { .. }, Segment::Line { .. }) => out = line_arc(a, b),
        (
            Segment::Arc {
                centre: c1,
                radius_m: r1,
                ..
            },
            Segment::Arc {
                centre: c2,
                radius_m: r2,
                ..
            },
        ) => {
            let d = c2.minus(*c1);
            let dn = d.norm();
            if dn > EPS && dn < r1 + r2 - EPS && dn > (r1 - r2).abs() + EPS {
                let x = (dn * dn + r1 * r1 - r2 * r2) / (2.0 * dn);
                let h = (r1 * r1 - x * x).max(0.0).sqrt();
                let base = c1.plus(d.scale(x / dn));
                let perp = d.scale(1.0 / dn).left();
                for sgn in [1.0, -1.0] {
                    let p = base.plus(perp.scale(sgn * h));
                    if let (Some(t), Some(u)) = (arc_param(a, p), arc_param(b, p)) {
                        out.push((t, u));
                    }
                }
            }
        }
    }
    out
}

/// Intersections of arc `arc` with line `line`: (parameter on arc, parameter on line).
fn line_arc(arc: &Segment, line: &Segment) -> Vec<(f64, f64)> {
    let mut out = Vec::new();
    let (
        Segment::Arc {
            centre, radius_m, ..
        },
        Segment::Line {
            start,
            heading_rad,
            length_m,
        },
    ) = (arc, line)
    else {
        return out;
    };
    let d = Vec2::from_heading(*heading_rad);
    let m = start.minus(*centre);
    let b = m.dot(d);
    let c = m.dot(m) - radius_m * radius_m;
    let disc = b * b - c;
    if disc <= EPS {
        return out; // misses, or touches tangentially
    }
    for t in [-b - disc.sqrt(), -b + disc.sqrt()] {
        if (-EPS..=length_m + EPS).contains(&t) {
            let p = start.plus(d.scale(t));
            if let Some(u) = arc_param(arc, p) {
                out.push((u, t));
            }
        }
    }
    out
}

/// The arc-length parameter of a point lying on an arc's circle, if it is within the arc.
fn arc_param(arc: &Segment, p: Vec2) -> Option<f64> {
    let Segment::Arc {
        centre,
        radius_m,
        start_angle_rad,
        sweep_rad,
    } = *arc
    else {
        return None;
    };
    let travelled = wrap_angle(sweep_rad.signum() * (p.minus(centre).angle() - start_angle_rad));
    let t = travelled * radius_m;
    (-1e-7..=arc.length_m() + 1e-7)
        .contains(&t)
        .then_some(t.max(0.0))
}

/// All transversal crossings of two paths as (s on a, s on b, point, angle).
fn path_crossings(a: &Path, b: &Path) -> Vec<(f64, f64, Vec2, f64)> {
    let mut out: Vec<(f64, f64, Vec2, f64)> = Vec::new();
    for (i, sa) in a.segments.iter().enumerate() {
        for (j, sb) in b.segments.iter().enumerate() {
            for (t, u) in segment_intersections(sa, sb) {
                let s_a = a.offsets_m[i] + t;
                let s_b = b.offsets_m[j] + u;
                let p = a.point_at(s_a);
                let angle = wrap_angle(b.heading_at(s_b) - a.heading_at(s_a)).abs();
                if angle.sin() < MIN_CROSS_SIN {
                    continue;
                }
                if out.iter().any(|o| o.2.dist(p) < 1e-6) {
                    continue; // found again at a segment joint
                }
                out.push((s_a, s_b, p, angle));
            }
        }
    }
    out
}

/// Collinear overlaps of line segments of two paths: (from on a, to on a, offset to b).
fn path_overlaps(a: &Path, b: &Path) -> Vec<(f64, f64, f64)> {
    let mut out = Vec::new();
    for (i, sa) in a.segments.iter().enumerate() {
        for (j, sb) in b.segments.iter().enumerate() {
            let (
                Segment::Line {
                    start: p,
                    heading_rad: ha,
                    length_m: la,
                },
                Segment::Line {
                    start: q,
                    heading_rad: hb,
                    length_m: lb,
                },
            ) = (sa, sb)
            else {
                continue;
            };
            let da = Vec2::from_heading(*ha);
            let db = Vec2::from_heading(*hb);
            if da.cross(db).abs() > 1e-9 || da.dot(db) < 0.0 {
                continue;
            }
            if da.cross(q.minus(*p)).abs() > 1e-6 {
                continue; // parallel but not on the same line
            }
            let u0 = q.minus(*p).dot(da);
            let from = u0.max(0.0);
            let to = (u0 + lb).min(*la);
            if to - from > 1e-6 {
                let s_from = a.offsets_m[i] + from;
                let s_b_from = b.offsets_m[j] + (from - u0);
                out.push((s_from, a.offsets_m[i] + to, s_b_from - s_from));
            }
        }
    }
    out
}

/// The conflict points and shared segments of a set of routes.
pub fn find_conflicts(
    routes: &[Route],
    config: &Config,
) -> (Vec<ConflictPoint>, Vec<SharedSegment>) {
    let body = Body {
        length_m: config.vehicle.length_m,
        width_m: config.vehicle.width_m,
        rear_axle_m: config.vehicle.rear_axle_m,
    };
    let margin = config.intersection.conflict_area_margin_m;
    let mut points = Vec::new();
    let mut shared = Vec::new();
    for a in 0..routes.len() {
        for b in 0..routes.len() {
            if a == b {
                continue;
            }
            let (pa, pb) = (&routes[a].path, &routes[b].path);
            let overlaps = path_overlaps(pa, pb);
            let shares_lane = !overlaps.is_empty();
            for (from, to, offset) in overlaps {
                shared.push(SharedSegment {
                    route: a,
                    other: b,
                    from_m: from,
                    to_m: to,
                    offset_m: offset,
                    separate_at_m: separation_after(pa, pb, to, body.width_m + margin),
                });
                // A shared lane that does not start at both routes' beginnings is a merge.
                if a < b && (from > 1e-6 || from + offset > 1e-6) {
                    points.push(confluence((a, pa), (b, pb), from, offset, &body, margin));
                }
            }
            if a < b {
                let crossings = path_crossings(pa, pb);
                if crossings.is_empty() && !shares_lane {
                    points.extend(passing(
                        a,
                        b,
                        pa,
                        pb,
                        &body,
                        margin,
                        (routes[a].cz_entry_s_m, routes[a].cz_exit_s_m),
                        (routes[b].cz_entry_s_m, routes[b].cz_exit_s_m),
                    ));
                }
                for crossing in crossings {
                    points.push(cross((a, pa), (b, pb), crossing, &body, margin));
                }
            }
        }
    }
    (points, shared)
}

/// The merge where route `b` joins route `a`'s lane at `from` on `a` (`from + offset` on `b`):
/// each route's area runs from where the two footprints, one body width and the margin apart,
/// begin to approach, to half a body and the margin past the merge.
fn confluence(
    (a, pa): (usize, &Path),
    (b, pb): (usize, &Path),
    from: f64,
    offset: f64,
    body: &Body,
    margin: f64,
) -> ConflictPoint {
    let (length, width) = (body.length_m, body.width_m);
    let s_b = from + offset;
    ConflictPoint {
        kind: ConflictKind::Confluence,
        route_a: a,
        route_b: b,
        point: pa.point_at(from),
        s_a_m: from,
        s_b_m: s_b,
        angle_rad: 0.0,
        area_a_m: (
            approach_start(pa, pb, from, width + margin) - length / 2.0,
            from + length / 2.0 + margin,
        ),
        area_b_m: (
            approach_start(pb, pa, s_b, width + margin) - length / 2.0,
            s_b + length / 2.0 + margin,
        ),
    }
}

/// The crossing of routes `a` and `b` at `(s_a, s_b, point, angle)`: each area is half a body
/// plus the width's extent across the other path at that angle, plus the margin, on either
/// side. The formula assumes straight paths through the point; where a turn curves along the
/// other path the footprints overlap over a longer stretch, so the area is widened to where
/// nominal footprints actually can touch.
fn cross(
    (a, pa): (usize, &Path),
    (b, pb): (usize, &Path),
    (s_a, s_b, point, angle): (f64, f64, Vec2, f64),
    body: &Body,
    margin: f64,
) -> ConflictPoint {
    let half = body.length_m / 2.0 + body.width_m / (2.0 * angle.sin().max(0.3)) + margin;
    let (oa, ob) = footprint_overlap(pa, s_a, pb, s_b, body);
    ConflictPoint {
        kind: ConflictKind::Cross,
        route_a: a,
        route_b: b,
        point,
        s_a_m: s_a,
        s_b_m: s_b,
        angle_rad: angle,
        area_a_m: (
            (s_a - half).min(oa.0 - margin),
            (s_a + half).max(oa.1 + margin),
        ),
        area_b_m: (
            (s_b - half).min(ob.0 - margin),
            (s_b + half).max(ob.1 + margin),
        ),
    }
}

/// Arc-length sampling step of the footprint searches (m).
const FOOTPRINT_STEP_M: f64 = 0.25;

/// The pairs of arc lengths (on a over `range_a`, on b over `range_b`, every
/// `FOOTPRINT_STEP_M`) at which footprints widened by `widen_m` on each side overlap.
fn overlapping_samples(
    a: &Path,
    range_a: (f64, f64),
    b: &Path,
    range_b: (f64, f64),
    body: &Body,
    widen_m: f64,
) -> Vec<(f64, f64)> {
    let samples = |(from, to): (f64, f64)| {
        let n = ((to - from) / FOOTPRINT_STEP_M).max(0.0) as usize;
        (0..=n).map(move |i| from + i as f64 * FOOTPRINT_STEP_M)
    };
    let reach = body.length_m + body.width_m + 2.0 * widen_m;
    let mut out = Vec::new();
    for sa in samples(range_a) {
        let ra = body.rect_on(a, sa, widen_m);
        for sb in samples(range_b) {
            if ra.0.dist(b.point_at(sb)) > reach {
                continue;
            }
            if rects_overlap(ra, body.rect_on(b, sb, widen_m)) {
                out.push((sa, sb));
            }
        }
    }
    out
}

/// The arc-length intervals covered by `samples` on each path, one sampling step of slack on
/// each side; (`at_a`, `at_b`) when there are none.
fn spans(samples: &[(f64, f64)], (at_a, at_b): (f64, f64)) -> ((f64, f64), (f64, f64)) {
    let mut ia = (at_a, at_a);
    let mut ib = (at_b, at_b);
    for &(sa, sb) in samples {
        ia = (ia.0.min(sa), ia.1.max(sa));
        ib = (ib.0.min(sb), ib.1.max(sb));
    }
    (
        (ia.0 - FOOTPRINT_STEP_M, ia.1 + FOOTPRINT_STEP_M),
        (ib.0 - FOOTPRINT_STEP_M, ib.1 + FOOTPRINT_STEP_M),
    )
}

/// The arc-length intervals near a crossing at (`s_a`, `s_b`) in which a nominal footprint on
/// one path overlaps a nominal footprint somewhere near the crossing on the other.
fn footprint_overlap(
    a: &Path,
    s_a: f64,
    b: &Path,
    s_b: f64,
    body: &Body,
) -> ((f64, f64), (f64, f64)) {
    const REACH_M: f64 = 12.0;
    let near = |s: f64| (s - REACH_M, s + REACH_M);
    let hits = overlapping_samples(a, near(s_a), b, near(s_b), body, 0.0);
    spans(&hits, (s_a, s_b))
}

/// A conflict between two routes whose centrelines neither cross nor share a lane, but on which
/// nominal bodies widened by the area margin on each side (the drift from its path a vehicle is
/// allowed, docs/MODEL.md §2) would overlap somewhere in the conflict zone (`cz_a`, `cz_b`, arc
/// lengths). It is a crossing at the closest such approach: the conflict areas are where the
/// widened bodies overlap, so the two vehicles are never in them together.
#[allow(clippy::too_many_arguments)]
fn passing(
    a: usize,
    b: usize,
    pa: &Path,
    pb: &Path,
    body: &Body,
    margin_m: f64,
    cz_a: (f64, f64),
    cz_b: (f64, f64),
) -> Option<ConflictPoint> {
    let around = |(from, to): (f64, f64)| (from - body.length_m, to + body.length_m);
    let hits = overlapping_samples(pa, around(cz_a), pb, around(cz_b), body, margin_m);
    let &(s_a, s_b) = hits.iter().min_by(|x, y| {
        let d = |&(sa, sb): &(f64, f64)| pa.point_at(sa).dist(pb.point_at(sb));
        d(x).total_cmp(&d(y))
    })?;
    let (area_a, area_b) = spans(&hits, (s_a, s_b));
    let (qa, qb) = (pa.point_at(s_a), pb.point_at(s_b));
    Some(ConflictPoint {
        kind: ConflictKind::Cross,
        route_a: a,
        route_b: b,
        point: qa.plus(qb).scale(0.5),
        s_a_m: s_a,
        s_b_m: s_b,
        angle_rad: wrap_angle(pb.heading_at(s_b) - pa.heading_at(s_a)).abs(),
        area_a_m: area_a,
        area_b_m: area_b,
    })
}

/// Walking on from `s_end` on `a`, the first arc length at which `a` is at least `clear_m`
/// from `b`'s centreline (the end of `a` if it never is).
fn separation_after(a: &Path, b: &Path, s_end: f64, clear_m: f64) -> f64 {
    let step = 0.05;
    let mut s = s_end;
    while s < a.length_m {
        if b.project(a.point_at(s)).distance_m >= clear_m {
            return s;
        }
        s += step;
    }
    a.length_m
}

/// Walking back from `s_merge` on `a`, the first arc length at which `a` is at least `clear_m`
/// from `b`'s centreline.
fn approach_start(a: &Path, b: &Path, s_merge: f64, clear_m: f64) -> f64 {
    let step = 0.05;
    let mut s = s_merge;
    while s > 0.0 {
        if b.project(a.point_at(s)).distance_m >= clear_m {
            return s;
        }
        s -= step;
    }
    0.0
}
