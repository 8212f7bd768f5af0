//! Geometry checks against the paper's cases (docs/MODEL.md §2, docs/MODEL.md Appendix A).

use super::path::path_slip_rad;
use super::*;
use crate::config::Config;

fn x() -> Intersection {
    Intersection::from_config(&Config::default()).unwrap()
}

fn cps<'a>(x: &'a Intersection, a: &str, b: &str) -> Vec<&'a ConflictPoint> {
    let ia = x.route_index(a).unwrap();
    let ib = x.route_index(b).unwrap();
    x.conflicts_between(ia, ib).map(|(_, cp)| cp).collect()
}

fn close(p: Vec2, x0: f64, y0: f64) -> bool {
    (p.x - x0).abs() < 1e-6 && (p.y - y0).abs() < 1e-6
}

#[test]
fn sixteen_routes_by_default() {
    let x = x();
    assert_eq!(x.routes.len(), 16);
    assert!(x.route_index("M1-inside-left").is_some());
    assert!(x.route_index("M1-inside-right").is_none());
}

#[test]
fn left_turn_arc_is_the_papers() {
    let x = x();
    let r = &x.routes[x.route_index("M1-inside-left").unwrap()];
    assert_eq!(r.turn_radius_m, Some(10.0));
    match r.path.segments[1] {
        Segment::Arc { centre, .. } => assert!(close(centre, -8.0, 8.0), "{centre:?}"),
        _ => panic!("second segment is not an arc"),
    }
}

#[test]
fn right_turn_uses_the_smallest_feasible_radius() {
    let c = Config::default();
    let x = x();
    let r = &x.routes[x.route_index("M1-outside-right").unwrap()];
    let rmin = layout::min_turn_radius_m(&c);
    assert!((rmin - 8.2).abs() < 0.1, "{rmin}");
    let radius = r.turn_radius_m.unwrap();
    assert!((radius - (rmin + c.intersection.turn_radius_margin_m)).abs() < 1e-9);
    // The arc starts before the CZ edge (x = -8).
    let start = r.path.segments[1].point_at(0.0);
    assert!(start.x < -8.0, "{start:?}");
}

#[test]
fn case1_conflict_points() {
    let x = x();
    let a = cps(&x, "M1-inside-left", "M2-inside-left");
    assert_eq!(a.len(), 1);
    assert_eq!(a[0].kind, ConflictKind::Cross);
    assert!(close(a[0].point, -2.0, 0.0), "{:?}", a[0].point);
    let b = cps(&x, "M1-inside-left", "M3-outside-straight");
    assert_eq!(b.len(), 1);
    assert!(
        close(b[0].point, -8.0 + 96f64.sqrt(), 6.0),
        "{:?}",
        b[0].point
    );
    assert!(cps(&x, "M2-inside-left", "M3-outside-straight").is_empty());
}

#[test]
fn case2_conflict_points() {
    let x = x();
    let a = cps(&x, "M1-outside-straight", "M4-outside-straight");
    assert_eq!(a.len(), 1);
    assert!(close(a[0].point, -6.0, -6.0), "{:?}", a[0].point);
    let b = cps(&x, "M1-outside-straight", "M3-inside-left");
    assert_eq!(b.len(), 1);
    assert!(
        close(b[0].point, 8.0 - 96f64.sqrt(), -6.0),
        "{:?}",
        b[0].point
    );
    let c = cps(&x, "M1-outside-straight", "M2-outside-right");
    assert_eq!(c.len(), 1);
    assert_eq!(c[0].kind, ConflictKind::Confluence);
    // The merge is where the right turn's arc meets y = -6.
    assert!((c[0].point.y + 6.0).abs() < 1e-9);
    let radius = x.routes[x.route_index("M2-outside-right").unwrap()]
        .turn_radius_m
        .unwrap();
    assert!(
        (c[0].point.x - (6.0 + radius)).abs() < 1e-9,
        "{:?}",
        c[0].point
    );
}

/// The paper says Case 3 has ten conflicts among eight vehicles. We count the pairs of the
/// eight routes that have at least one conflict point (cross or confluence), and list them: the
/// paper's ten, and the two pairs of opposing left turns, whose paths do not cross but whose
/// vehicles would touch (docs/MODEL.md §2).
#[test]
fn case3_conflicting_pairs() {
    let x = x();
    let routes = [
        "M1-inside-left",
        "M1-outside-straight",
        "M2-inside-left",
        "M2-outside-right",
        "M3-inside-left",
        "M3-outside-straight",
        "M4-inside-left",
        "M4-outside-right",
    ];
    let mut pairs = Vec::new();
    let mut points = 0;
    for i in 0..8 {
        for j in i + 1..8 {
            let c = cps(&x, routes[i], routes[j]);
            if !c.is_empty() {
                pairs.push((i + 1, j + 1, c.len()));
                points += c.len();
            }
        }
    }
    // The paper's ten pairs, one point each: eight crossings (the left turns V1, V3, V5, V7
    // cross their neighbours' left turns and the straights V2, V6) and two confluences (V4
    // merges behind V2 into M̂3-outside, V8 behind V6 into M̂1-outside). And two more: the
    // opposite left turns V1–V5 and V3–V7 pass each other without crossing, too close to
    // pass at once.
    assert_eq!(
        pairs,
        vec![
            (1, 3, 1),
            (1, 5, 1),
            (1, 6, 1),
            (1, 7, 1),
            (2, 3, 1),
            (2, 4, 1),
            (2, 5, 1),
            (3, 5, 1),
            (3, 7, 1),
            (5, 7, 1),
            (6, 7, 1),
            (6, 8, 1)
        ]
    );
    assert_eq!(points, 12);
    let confluences = [(2, 4), (6, 8)];
    for (i, j) in confluences {
        let c = cps(&x, routes[i - 1], routes[j - 1]);
        assert_eq!(c[0].kind, ConflictKind::Confluence);
    }
}

/// Opposing left turns do not cross, but bodies that track them exactly overlap where they
/// pass (their yaw is the tangent less the side slip), so the pair has a conflict, kept as a
/// crossing at the closest approach with areas on both arcs; drawn along the tangents, the
/// bodies would have missed each other, and no other pair of routes that neither crosses nor
/// shares a lane comes that close.
#[test]
fn opposing_left_turns_conflict_where_their_bodies_would_touch() {
    let c = Config::default();
    let x = x();
    let (l, w, lr) = (c.vehicle.length_m, c.vehicle.width_m, c.vehicle.rear_axle_m);
    let mut checked = 0;
    for (a, b) in [
        ("M1-inside-left", "M3-inside-left"),
        ("M2-inside-left", "M4-inside-left"),
    ] {
        let got = cps(&x, a, b);
        assert_eq!(got.len(), 1, "{a} {b}");
        let cp = got[0];
        assert_eq!(cp.kind, ConflictKind::Cross);
        let (pa, pb) = (
            &x.routes[x.route_index(a).unwrap()].path,
            &x.routes[x.route_index(b).unwrap()].path,
        );
        let body = |p: &Path, s: f64| {
            let (centre, yaw) = p.body_pose(s, lr);
            (centre, yaw, l, w)
        };
        let tangent = |p: &Path, s: f64| (p.point_at(s), p.heading_at(s), l, w);
        let steps = |(from, to): (f64, f64)| {
            (0..=((to - from) / 0.1) as usize).map(move |k| from + 0.1 * k as f64)
        };
        let (mut bodies, mut tangents) = (0, 0);
        for sa in steps(cp.area_a_m) {
            for sb in steps(cp.area_b_m) {
                bodies += usize::from(footprint::rects_overlap(body(pa, sa), body(pb, sb)));
                tangents += usize::from(footprint::rects_overlap(tangent(pa, sa), tangent(pb, sb)));
            }
        }
        assert!(bodies > 0, "{a} {b}: the bodies touch");
        assert_eq!(tangents, 0, "{a} {b}: drawn along the tangents they do not");
        for (area, s) in [(cp.area_a_m, cp.s_a_m), (cp.area_b_m, cp.s_b_m)] {
            assert!(
                area.0 < s && s < area.1 && area.1 - area.0 > 4.0,
                "{area:?} {s}"
            );
        }
        checked += 1;
    }
    assert_eq!(checked, 2);
    let crossing_free: Vec<_> = x
        .conflict_points
        .iter()
        .filter(|cp| cp.kind == ConflictKind::Cross && cp.angle_rad.sin() < 0.05)
        .collect();
    assert_eq!(
        crossing_free.len(),
        2,
        "only the opposing left turns pass that close"
    );
}

/// On an arc the body of a vehicle that tracks the path exactly points outside the tangent by
/// the side-slip angle, and that is no yaw error.
#[test]
fn exact_tracking_of_an_arc_has_no_yaw_error() {
    let c = Config::default();
    let x = x();
    let lr = c.vehicle.rear_axle_m;
    let mut checked = 0;
    for id in ["M1-inside-left", "M2-outside-right", "M3-inside-straight"] {
        let path = &x.routes[x.route_index(id).unwrap()].path;
        for s in [30.0, 45.0, 50.0, 55.0] {
            let (centre, yaw) = path.body_pose(s, lr);
            let pr = path.project(centre);
            assert!(pr.yaw_error_rad(yaw, lr).abs() < 1e-9, "{id} at {s}");
            let slip = path_slip_rad(path.curvature_at(s), lr);
            assert!((pr.yaw_error_rad(pr.heading_rad, lr) - slip).abs() < 1e-9);
            checked += 1;
        }
    }
    assert_eq!(checked, 12);
}

#[test]
fn classification_by_footprint() {
    let c = Config::default();
    let x = x();
    let r = x.route_index("M1-inside-left").unwrap();
    let (l, w) = (c.vehicle.length_m, c.vehicle.width_m);
    let at = |px: f64| {
        let p = Vec2::new(px, -2.0);
        let s = x.routes[r].path.project(p).s_m;
        x.classify(r, s, p, 0.0, l, w)
    };
    assert_eq!(at(-20.0), VehicleClass::RV);
    assert_eq!(at(-10.3), VehicleClass::RV);
    assert_eq!(at(-10.1), VehicleClass::PV);
    let out = Vec2::new(2.0, 20.0);
    let s = x.routes[r].path.project(out).s_m;
    assert_eq!(
        x.classify(r, s, out, std::f64::consts::FRAC_PI_2, l, w),
        VehicleClass::OV
    );
}
