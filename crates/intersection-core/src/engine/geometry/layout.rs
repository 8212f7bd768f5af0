//! The four-arm intersection of the paper, built from configuration: lanes, routes (line/arc/line
//! chains from decision-zone edge to decision-zone edge) and each route's conflict-zone interval.

use super::path::{Path, Segment, Vec2};
use crate::config::{Config, ConfigError, Movement};
use serde::Serialize;
use std::f64::consts::PI;

/// One route through the intersection: an entry lane, a movement and the lane it ends in.
#[derive(Debug, Clone, Serialize)]
pub struct Route {
    /// `M{arm}-{lane}-{movement}`, e.g. `M1-inside-left`.
    pub id: String,
    /// Arm the route enters from (1 west, 2 south, 3 east, 4 north).
    pub entry_arm: u8,
    /// Arm the route leaves by.
    pub exit_arm: u8,
    /// Lane index on entry and on exit (0 = inside).
    pub lane: u32,
    pub movement: Movement,
    pub path: Path,
    /// Radius of the turn arc, if the route turns.
    pub turn_radius_m: Option<f64>,
    /// Arc length interval in which a nominal vehicle's footprint overlaps the conflict zone.
    pub cz_entry_s_m: f64,
    pub cz_exit_s_m: f64,
}

impl Route {
    /// Middle of the conflict-zone interval: before it a vehicle outside the CZ is ready (RV),
    /// after it the vehicle has left (OV).
    pub fn cz_mid_s_m(&self) -> f64 {
        0.5 * (self.cz_entry_s_m + self.cz_exit_s_m)
    }
}

/// The name of lane `index` out of `lanes`.
pub fn lane_name(index: u32, lanes: u32) -> String {
    if index == 0 {
        "inside".to_string()
    } else if index + 1 == lanes {
        "outside".to_string()
    } else {
        format!("middle{index}")
    }
}

/// The lane index of a lane name.
pub fn lane_index(name: &str, lanes: u32) -> Option<u32> {
    (0..lanes).find(|&i| lane_name(i, lanes) == name)
}

/// Heading of traffic entering from `arm` (towards the centre).
pub fn incoming_heading(arm: u8) -> f64 {
    f64::from(arm - 1) * PI / 2.0
}

/// Heading of traffic leaving by `arm` (away from the centre).
pub fn outgoing_heading(arm: u8) -> f64 {
    incoming_heading(arm) + PI
}

fn right_normal(heading: f64) -> Vec2 {
    let (s, c) = heading.sin_cos();
    Vec2::new(s, -c)
}

/// The arm a movement from `entry` leaves by.
pub fn exit_arm(entry: u8, movement: Movement) -> u8 {
    let idx = entry - 1;
    let out = match movement {
        Movement::Straight => (idx + 2) % 4,
        Movement::Left => (idx + 3) % 4,
        Movement::Right => (idx + 1) % 4,
    };
    out + 1
}

/// Whether a rectangle (centre, heading, half length, half width) overlaps the axis-aligned square
/// |x|, |y| ≤ `half` (separating-axis test).
pub fn rect_overlaps_square(
    centre: Vec2,
    heading: f64,
    half_len: f64,
    half_wid: f64,
    half: f64,
) -> bool {
    let u = Vec2::from_heading(heading);
    let v = u.left();
    // Extent of the rectangle on the x and y axes.
    let ex = half_len * u.x.abs() + half_wid * v.x.abs();
    let ey = half_len * u.y.abs() + half_wid * v.y.abs();
    if centre.x.abs() > half + ex || centre.y.abs() > half + ey {
        return false;
    }
    // Extent of the square on the rectangle's axes.
    for (axis, h) in [(u, half_len), (v, half_wid)] {
        let sq = half * (axis.x.abs() + axis.y.abs());
        if centre.dot(axis).abs() > sq + h {
            return false;
        }
    }
    true
}

/// Smallest radius a vehicle's centre of gravity can follow within the steering and side-slip
/// limits of the kinematic model: curvature = sin β / l_r with β = atan(l_r/l · tan δ).
pub fn min_turn_radius_m(config: &Config) -> f64 {
    let v = &config.vehicle;
    let delta = config.limits.steer_limit_rad(v);
    let wheelbase = v.front_axle_m + v.rear_axle_m;
    let beta = (v.rear_axle_m / wheelbase * delta.tan()).atan();
    v.rear_axle_m / beta.sin()
}

/// Builds every route the configuration allows.
pub fn build_routes(config: &Config) -> Result<Vec<Route>, ConfigError> {
    let ic = &config.intersection;
    let half = f64::from(ic.lanes_per_arm) * ic.lane_width_m;
    let zone = ic.decision_zone_radius_m;
    if zone <= half * std::f64::consts::SQRT_2 + config.vehicle.length_m {
        return Err(ConfigError::Geometry(format!(
            "decision zone radius {zone} m does not reach beyond the conflict zone's corners"
        )));
    }
    let r_min = min_turn_radius_m(config);
    let mut routes = Vec::new();
    for arm in 1..=4u8 {
        for lane in 0..ic.lanes_per_arm {
            for &movement in &ic.movements[lane as usize] {
                routes.push(build_route(config, (half, r_min), arm, lane, movement)?);
            }
        }
    }
    Ok(routes)
}

/// The route from `lane` of `arm` making `movement`: a line from the decision-zone edge, for a
/// turn an arc and a second line, to the decision-zone edge on the exit arm. `half` is the
/// conflict zone's half width, `r_min` the smallest radius the steering limits allow.
fn build_route(
    config: &Config,
    (half, r_min): (f64, f64),
    arm: u8,
    lane: u32,
    movement: Movement,
) -> Result<Route, ConfigError> {
    let ic = &config.intersection;
    let exit = exit_arm(arm, movement);
    let name = format!(
        "M{arm}-{}-{}",
        lane_name(lane, ic.lanes_per_arm),
        movement.as_str()
    );
    let lines = Centrelines::new(config, arm, exit, lane);
    let (segments, turn_radius_m) = if movement == Movement::Straight {
        let straight = Segment::Line {
            start: lines.start,
            heading_rad: lines.h_in,
            length_m: 2.0 * lines.t_edge,
        };
        (vec![straight], None)
    } else {
        let radius = turn_radius(config, &lines, half, r_min);
        let segments =
            turn_segments(&lines, radius, movement == Movement::Left).ok_or_else(|| {
                ConfigError::Geometry(format!(
                    "route {name}: a turn of radius {radius:.2} m does not fit inside \
                     the decision zone"
                ))
            })?;
        (segments, Some(radius))
    };
    if let Some(r) = turn_radius_m.filter(|&r| r < r_min - 1e-9) {
        return Err(ConfigError::Geometry(format!(
            "route {name}: radius {r:.2} m is below the smallest radius \
             {r_min:.2} m the steering and side-slip limits allow"
        )));
    }
    let path = Path::new(segments);
    let (cz_entry_s_m, cz_exit_s_m) = cz_interval(&path, config, half);
    Ok(Route {
        id: name,
        entry_arm: arm,
        exit_arm: exit,
        lane,
        movement,
        path,
        turn_radius_m,
        cz_entry_s_m,
        cz_exit_s_m,
    })
}

/// A route's incoming and outgoing lane centrelines, p = o + t·d, and where they cross the
/// decision-zone circle.
struct Centrelines {
    h_in: f64,
    h_out: f64,
    o_in: Vec2,
    o_out: Vec2,
    d_in: Vec2,
    d_out: Vec2,
    /// The lines cross the zone circle at t = ±`t_edge`.
    t_edge: f64,
    /// Where the route enters the decision zone.
    start: Vec2,
}

impl Centrelines {
    fn new(config: &Config, arm: u8, exit: u8, lane: u32) -> Self {
        let ic = &config.intersection;
        let zone = ic.decision_zone_radius_m;
        let h_in = incoming_heading(arm);
        let h_out = outgoing_heading(exit);
        let offset = (f64::from(lane) + 0.5) * ic.lane_width_m;
        let o_in = right_normal(h_in).scale(offset);
        let d_in = Vec2::from_heading(h_in);
        let t_edge = (zone * zone - offset * offset).sqrt();
        Centrelines {
            h_in,
            h_out,
            o_in,
            o_out: right_normal(h_out).scale(offset),
            d_in,
            d_out: Vec2::from_heading(h_out),
            t_edge,
            start: o_in.minus(d_in.scale(t_edge)),
        }
    }

    /// Along the incoming line, the corner Q where the two centrelines meet.
    fn t_corner(&self) -> f64 {
        self.o_out.minus(self.o_in).cross(self.d_out) / self.d_in.cross(self.d_out)
    }
}

/// A turn's radius: the natural one, whose tangent points lie on the conflict-zone edge (for a
/// right angle the tangent length equals the radius; the incoming line enters the CZ square at
/// t = −half), unless the steering limits cannot follow it; then the smallest they can, plus
/// `intersection.turn_radius_margin_m`.
fn turn_radius(config: &Config, lines: &Centrelines, half: f64, r_min: f64) -> f64 {
    let natural = lines.t_corner() + half;
    if natural >= r_min {
        natural
    } else {
        r_min + config.intersection.turn_radius_margin_m
    }
}

/// Line, quarter arc of `radius` and line; None if the arc does not fit inside the zone.
fn turn_segments(lines: &Centrelines, radius: f64, left: bool) -> Option<Vec<Segment>> {
    let q = lines.o_in.plus(lines.d_in.scale(lines.t_corner()));
    let t_in = q.minus(lines.d_in.scale(radius));
    let t_out = q.plus(lines.d_out.scale(radius));
    let len_in = t_in.minus(lines.start).dot(lines.d_in);
    let len_out = lines.t_edge - t_out.minus(lines.o_out).dot(lines.d_out);
    if len_in <= 0.0 || len_out <= 0.0 {
        return None;
    }
    let normal = if left {
        lines.d_in.left()
    } else {
        lines.d_in.left().scale(-1.0)
    };
    let centre = t_in.plus(normal.scale(radius));
    Some(vec![
        Segment::Line {
            start: lines.start,
            heading_rad: lines.h_in,
            length_m: len_in,
        },
        Segment::Arc {
            centre,
            radius_m: radius,
            start_angle_rad: t_in.minus(centre).angle(),
            sweep_rad: if left { PI / 2.0 } else { -PI / 2.0 },
        },
        Segment::Line {
            start: t_out,
            heading_rad: lines.h_out,
            length_m: len_out,
        },
    ])
}

/// The arc-length interval in which a nominal vehicle on the path overlaps the CZ square.
fn cz_interval(path: &Path, config: &Config, half: f64) -> (f64, f64) {
    let hl = config.vehicle.length_m / 2.0;
    let hw = config.vehicle.width_m / 2.0;
    let step = 0.01;
    let n = (path.length_m / step) as usize;
    let mut first = None;
    let mut last = None;
    for i in 0..=n {
        let s = i as f64 * step;
        if rect_overlaps_square(path.point_at(s), path.heading_at(s), hl, hw, half) {
            first.get_or_insert(s);
            last = Some(s);
        }
    }
    match (first, last) {
        (Some(a), Some(b)) => (a, b),
        // A path that never touches the CZ: a degenerate interval at its closest approach.
        _ => {
            let (s, _) = path
                .sample(step)
                .into_iter()
                .min_by(|a, b| a.1.norm().total_cmp(&b.1.norm()))
                .expect("non-empty path");
            (s, s)
        }
    }
}
