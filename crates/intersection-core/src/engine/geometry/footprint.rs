//! Vehicle footprints: oriented rectangles and their overlap tests, shared by the conflict-area
//! computation, the classification, the path-based time to collision and the simulator's
//! collision check; and the one way a nominal body is drawn on a path ([`Body`]), so the
//! conflict areas and the TTC agree on where a vehicle that tracks its route is.

use super::path::{Path, Vec2};

/// An oriented rectangle: centre, yaw (rad), length and width (m).
pub type Footprint = (Vec2, f64, f64, f64);

/// A vehicle's body as the geometry sees it: its footprint, and where its centre of gravity
/// sits between the axles, which sets its yaw on an arc (`Path::body_pose`). The conflict
/// areas and the path-based time to collision draw bodies with it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Body {
    pub length_m: f64,
    pub width_m: f64,
    /// Centre of gravity to rear axle, l_r.
    pub rear_axle_m: f64,
}

impl Body {
    /// Its centre and yaw with the centre of gravity at arc length `s` of `path`, tracking the
    /// path exactly (`Path::body_pose`); past the path's end it goes on straight along the
    /// last heading (it has left the zone, it has not vanished).
    pub fn pose_on(&self, path: &Path, s: f64) -> (Vec2, f64) {
        if s <= path.length_m {
            return path.body_pose(s, self.rear_axle_m);
        }
        let (end, yaw) = path.body_pose(path.length_m, self.rear_axle_m);
        let ahead = Vec2::from_heading(path.heading_at(path.length_m)).scale(s - path.length_m);
        (end.plus(ahead), yaw)
    }

    /// Its footprint at arc length `s` of `path` ([`Body::pose_on`]), `widen_m` wider on each
    /// side, as [`rects_overlap`] takes it.
    pub fn rect_on(&self, path: &Path, s: f64, widen_m: f64) -> Footprint {
        let (centre, yaw) = self.pose_on(path, s);
        (centre, yaw, self.length_m, self.width_m + 2.0 * widen_m)
    }
}

/// Whether two oriented rectangles overlap (separating-axis test).
pub fn rects_overlap((ca, ha, la, wa): Footprint, (cb, hb, lb, wb): Footprint) -> bool {
    let ua = Vec2::from_heading(ha);
    let ub = Vec2::from_heading(hb);
    let axes = [ua, ua.left(), ub, ub.left()];
    let d = cb.minus(ca);
    for axis in axes {
        let ra = 0.5 * la * ua.dot(axis).abs() + 0.5 * wa * ua.left().dot(axis).abs();
        let rb = 0.5 * lb * ub.dot(axis).abs() + 0.5 * wb * ub.left().dot(axis).abs();
        if d.dot(axis).abs() > ra + rb {
            return false;
        }
    }
    true
}
