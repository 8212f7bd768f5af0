//! Planar paths made of line and circular-arc segments, parameterised by arc length.
//!
//! Routes through the intersection are such chains; this module knows points, headings,
//! curvature and projection, nothing about lanes or vehicles.

use serde::Serialize;
use std::f64::consts::PI;

/// A point or vector in the intersection frame (metres; x east, y north).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct Vec2 {
    pub x: f64,
    pub y: f64,
}

impl Vec2 {
    /// The point (or vector) (x, y), in metres.
    pub const fn new(x: f64, y: f64) -> Vec2 {
        Vec2 { x, y }
    }
    /// The unit vector at a heading (radians counter-clockwise from +x).
    pub fn from_heading(h: f64) -> Vec2 {
        let (s, c) = h.sin_cos();
        Vec2 { x: c, y: s }
    }
    /// `self + o`.
    pub fn plus(self, o: Vec2) -> Vec2 {
        Vec2::new(self.x + o.x, self.y + o.y)
    }
    /// `self − o`.
    pub fn minus(self, o: Vec2) -> Vec2 {
        Vec2::new(self.x - o.x, self.y - o.y)
    }
    /// `k · self`.
    pub fn scale(self, k: f64) -> Vec2 {
        Vec2::new(self.x * k, self.y * k)
    }
    /// The dot product.
    pub fn dot(self, o: Vec2) -> f64 {
        self.x * o.x + self.y * o.y
    }
    /// The z component of the cross product: positive when `o` is to the left of `self`.
    pub fn cross(self, o: Vec2) -> f64 {
        self.x * o.y - self.y * o.x
    }
    /// The length.
    pub fn norm(self) -> f64 {
        self.x.hypot(self.y)
    }
    /// The distance to `o`.
    pub fn dist(self, o: Vec2) -> f64 {
        self.minus(o).norm()
    }
    /// Rotated a quarter turn counter-clockwise (the left normal of a direction).
    pub fn left(self) -> Vec2 {
        Vec2::new(-self.y, self.x)
    }
    /// The direction (rad, from +x, counter-clockwise).
    pub fn angle(self) -> f64 {
        self.y.atan2(self.x)
    }
}

/// Wraps an angle into (−π, π].
pub fn wrap_angle(a: f64) -> f64 {
    let mut r = (a + PI).rem_euclid(2.0 * PI) - PI;
    if r <= -PI {
        r += 2.0 * PI;
    }
    r
}

/// One piece of a path.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "lowercase")]
pub enum Segment {
    /// A straight piece from `start` along `heading_rad` for `length_m`.
    Line {
        start: Vec2,
        heading_rad: f64,
        length_m: f64,
    },
    /// A circular arc around `centre`; `start_angle_rad` is the polar angle of its start point
    /// seen from the centre, `sweep_rad` is signed (positive counter-clockwise, a left turn).
    Arc {
        centre: Vec2,
        radius_m: f64,
        start_angle_rad: f64,
        sweep_rad: f64,
    },
}

/// Where a point projects onto a segment or path.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Projection {
    /// Arc length of the foot point.
    pub s_m: f64,
    /// Signed lateral offset of the point, positive to the left of the path.
    pub lateral_m: f64,
    /// Heading of the path at the foot point.
    pub heading_rad: f64,
    /// Curvature of the path at the foot point (positive for left turns).
    pub curvature_per_m: f64,
    /// Distance from the point to the foot point.
    pub distance_m: f64,
}

impl Projection {
    /// The yaw error of a vehicle with yaw `heading_rad` at this foot point: its yaw less the
    /// yaw of a vehicle whose centre of gravity follows the path here (the tangent less the
    /// path's side-slip angle, [`path_slip_rad`]). Measured against the tangent alone, exact
    /// tracking of an arc would be an error of β (0.14 rad on the default left turns).
    pub fn yaw_error_rad(&self, heading_rad: f64, rear_axle_m: f64) -> f64 {
        let target = self.heading_rad - path_slip_rad(self.curvature_per_m, rear_axle_m);
        wrap_angle(heading_rad - target)
    }
}

/// The side-slip angle of a vehicle whose centre of gravity follows a path of curvature
/// `curvature_per_m`: sin β = κ·l_r (`rear_axle_m`, the kinematic single-track model of
/// docs/MODEL.md §3). Its body points this much to the outside of the path's tangent.
pub fn path_slip_rad(curvature_per_m: f64, rear_axle_m: f64) -> f64 {
    (curvature_per_m * rear_axle_m).clamp(-0.99, 0.99).asin()
}

impl Segment {
    /// The segment's length along the path.
    pub fn length_m(&self) -> f64 {
        match *self {
            Segment::Line { length_m, .. } => length_m,
            Segment::Arc {
                radius_m,
                sweep_rad,
                ..
            } => radius_m * sweep_rad.abs(),
        }
    }

    /// Signed curvature (positive counter-clockwise).
    pub fn curvature_per_m(&self) -> f64 {
        match *self {
            Segment::Line { .. } => 0.0,
            Segment::Arc {
                radius_m,
                sweep_rad,
                ..
            } => sweep_rad.signum() / radius_m,
        }
    }

    /// The point at arc length `t` from the segment start (lines extrapolate beyond their ends).
    pub fn point_at(&self, t: f64) -> Vec2 {
        match *self {
            Segment::Line {
                start, heading_rad, ..
            } => start.plus(Vec2::from_heading(heading_rad).scale(t)),
            Segment::Arc {
                centre,
                radius_m,
                start_angle_rad,
                sweep_rad,
            } => {
                let a = start_angle_rad + sweep_rad.signum() * t / radius_m;
                centre.plus(Vec2::from_heading(a).scale(radius_m))
            }
        }
    }

    /// The heading at arc length `t`.
    pub fn heading_at(&self, t: f64) -> f64 {
        match *self {
            Segment::Line { heading_rad, .. } => heading_rad,
            Segment::Arc {
                radius_m,
                start_angle_rad,
                sweep_rad,
                ..
            } => {
                let sign = sweep_rad.signum();
                wrap_angle(start_angle_rad + sign * t / radius_m + sign * PI / 2.0)
            }
        }
    }

    /// Projects `p` onto the segment. `t` is clamped to `[t_min, t_max]` (which lets a path's
    /// first and last lines extend beyond their ends).
    pub fn project(&self, p: Vec2, t_min: f64, t_max: f64) -> (f64, f64, f64) {
        match *self {
            Segment::Line {
                start, heading_rad, ..
            } => {
                let dir = Vec2::from_heading(heading_rad);
                let d = p.minus(start);
                let t = d.dot(dir).clamp(t_min, t_max);
                let foot = start.plus(dir.scale(t));
                let lateral = dir.cross(p.minus(foot));
                (t, lateral, p.dist(foot))
            }
            Segment::Arc {
                centre,
                radius_m,
                start_angle_rad,
                sweep_rad,
            } => {
                let sign = sweep_rad.signum();
                let rel = p.minus(centre);
                let r = rel.norm();
                // Angle travelled from the start, measured in the direction of travel.
                let travelled = wrap_angle(sign * (rel.angle() - start_angle_rad));
                // Points beyond the far end may wrap to negative angles; pick the nearer end.
                let len = self.length_m();
                let mut t = travelled * radius_m;
                let sweep = sweep_rad.abs();
                if travelled < 0.0 && -travelled > (2.0 * PI - sweep) / 2.0 {
                    t = (travelled + 2.0 * PI) * radius_m;
                }
                let t = t.clamp(t_min.max(0.0), t_max.min(len));
                let foot = self.point_at(t);
                // Left of the path is towards the centre for a left (counter-clockwise) arc.
                let lateral = if (t - travelled * radius_m).abs() < 1e-12 {
                    sign * (radius_m - r)
                } else {
                    let dir = Vec2::from_heading(self.heading_at(t));
                    dir.cross(p.minus(foot))
                };
                (t, lateral, p.dist(foot))
            }
        }
    }
}

/// A chain of segments with cumulative arc length.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Path {
    pub segments: Vec<Segment>,
    /// Arc length at the start of each segment.
    #[serde(skip)]
    pub offsets_m: Vec<f64>,
    pub length_m: f64,
}

impl Path {
    /// Builds a path; the caller guarantees the segments join end to start.
    pub fn new(segments: Vec<Segment>) -> Path {
        let mut offsets_m = Vec::with_capacity(segments.len());
        let mut s = 0.0;
        for seg in &segments {
            offsets_m.push(s);
            s += seg.length_m();
        }
        Path {
            segments,
            offsets_m,
            length_m: s,
        }
    }

    /// The segment index and local parameter of arc length `s` (beyond the ends the first or
    /// last segment extrapolates).
    fn locate(&self, s: f64) -> (usize, f64) {
        let n = self.segments.len();
        let mut k = 0;
        while k + 1 < n && s >= self.offsets_m[k + 1] {
            k += 1;
        }
        (k, s - self.offsets_m[k])
    }

    /// The point at arc length `s` (beyond either end, its first or last segment extrapolated).
    pub fn point_at(&self, s: f64) -> Vec2 {
        let (k, t) = self.locate(s);
        self.segments[k].point_at(t)
    }

    /// The path's heading at arc length `s` (rad).
    pub fn heading_at(&self, s: f64) -> f64 {
        let (k, t) = self.locate(s);
        self.segments[k].heading_at(t)
    }

    /// Where a vehicle whose centre of gravity follows the path exactly is at arc length `s`,
    /// and its body's yaw there: the tangent less the path's side-slip angle
    /// ([`path_slip_rad`]). A footprint drawn along the tangent would put the body up to β off
    /// (0.14 rad on the default left turns): the nose points to the outside of the turn and
    /// the rear axle runs on a smaller circle.
    pub fn body_pose(&self, s: f64, rear_axle_m: f64) -> (Vec2, f64) {
        let yaw = self.heading_at(s) - path_slip_rad(self.curvature_at(s), rear_axle_m);
        (self.point_at(s), yaw)
    }

    /// The path's curvature at arc length `s` (1/m, positive counter-clockwise).
    pub fn curvature_at(&self, s: f64) -> f64 {
        let (k, _) = self.locate(s);
        self.segments[k].curvature_per_m()
    }

    /// Projects a point onto the path: the nearest foot point over all segments, with the first
    /// and last segments extended (when they are lines) so that positions before the start or
    /// after the end still have a meaningful arc length.
    pub fn project(&self, p: Vec2) -> Projection {
        let n = self.segments.len();
        let mut best: Option<Projection> = None;
        for (k, seg) in self.segments.iter().enumerate() {
            let is_line = matches!(seg, Segment::Line { .. });
            let t_min = if k == 0 && is_line {
                f64::NEG_INFINITY
            } else {
                0.0
            };
            let t_max = if k + 1 == n && is_line {
                f64::INFINITY
            } else {
                seg.length_m()
            };
            let (t, lateral, distance) = seg.project(p, t_min, t_max);
            if best.is_none_or(|b| distance < b.distance_m - 1e-12) {
                best = Some(Projection {
                    s_m: self.offsets_m[k] + t,
                    lateral_m: lateral,
                    heading_rad: seg.heading_at(t),
                    curvature_per_m: seg.curvature_per_m(),
                    distance_m: distance,
                });
            }
        }
        best.expect("a path has at least one segment")
    }

    /// Points along the path every `step_m` (both ends included), for plots and sampling.
    pub fn sample(&self, step_m: f64) -> Vec<(f64, Vec2)> {
        let n = (self.length_m / step_m).ceil().max(1.0) as usize;
        (0..=n)
            .map(|i| {
                let s = self.length_m * i as f64 / n as f64;
                (s, self.point_at(s))
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn left_turn() -> Path {
        Path::new(vec![
            Segment::Line {
                start: Vec2::new(-20.0, -2.0),
                heading_rad: 0.0,
                length_m: 12.0,
            },
            Segment::Arc {
                centre: Vec2::new(-8.0, 8.0),
                radius_m: 10.0,
                start_angle_rad: -PI / 2.0,
                sweep_rad: PI / 2.0,
            },
            Segment::Line {
                start: Vec2::new(2.0, 8.0),
                heading_rad: PI / 2.0,
                length_m: 12.0,
            },
        ])
    }

    #[test]
    fn arc_joins_lines() {
        let p = left_turn();
        let end_arc = p.point_at(12.0 + 5.0 * PI);
        assert!(end_arc.dist(Vec2::new(2.0, 8.0)) < 1e-9);
        assert!((p.heading_at(12.0 + 5.0 * PI + 0.1) - PI / 2.0).abs() < 1e-9);
        assert!((p.heading_at(12.0 + 2.5 * PI) - PI / 4.0).abs() < 1e-9);
    }

    #[test]
    fn projection_round_trips() {
        let p = left_turn();
        for i in 0..60 {
            let s = i as f64 * p.length_m / 59.0;
            let h = p.heading_at(s);
            let q = p.point_at(s).plus(Vec2::from_heading(h).left().scale(0.3));
            let pr = p.project(q);
            assert!((pr.s_m - s).abs() < 1e-9, "s {s} got {}", pr.s_m);
            assert!(
                (pr.lateral_m - 0.3).abs() < 1e-9,
                "lateral at {s}: {}",
                pr.lateral_m
            );
        }
    }

    #[test]
    fn projection_extends_end_lines() {
        let p = left_turn();
        let pr = p.project(Vec2::new(-25.0, -2.5));
        assert!((pr.s_m + 5.0).abs() < 1e-9);
        assert!((pr.lateral_m + 0.5).abs() < 1e-9);
        let pr = p.project(Vec2::new(2.0, 30.0));
        assert!((pr.s_m - (p.length_m + 10.0)).abs() < 1e-9);
    }

    #[test]
    fn wrap_angle_range() {
        for a in [-7.0, -PI, 0.0, PI, 7.0] {
            let w = wrap_angle(a);
            assert!(w > -PI - 1e-12 && w <= PI + 1e-12);
            assert!(((a - w) / (2.0 * PI)).fract().abs() < 1e-9);
        }
    }
}
