//! The measures of docs/MODEL.md §9, accumulated while a simulation runs: per vehicle (speed,
//! acceleration and jerk, max and RMS; travel time and delay), per conflicting pair (minimum
//! distance, SSAM's path-based time to collision, post-encroachment time), collisions,
//! gridlocks and long stops.
//!
//! Each measure means what its name says, because the comparison of control modes rests on
//! them: a TTC is a time until two footprints would touch (not a difference of arrival times,
//! which is kept apart as `min_dttc_s`), a gridlock is the whole zone standing still (not one
//! long queue at oversaturation), and every rate says what it is per.

use crate::config::GameMode;
use crate::engine::geometry::footprint::{rects_overlap, Footprint};
pub use crate::engine::geometry::ttc::{path_ttc_s, Mover, TTC_HORIZON_S, TTC_STEP_S};
use crate::engine::geometry::{ConflictKind, Vec2};
use crate::engine::Intersection;
use serde::Serialize;
use std::collections::BTreeMap;

/// SSAM's default threshold: a pair whose minimum TTC falls below it is a conflict.
pub const CONFLICT_TTC_S: f64 = 1.5;
/// A gridlock is a period this long in which nobody in the zone moves.
pub const GRIDLOCK_S: f64 = 30.0;
/// "Moves" for the gridlock detector: more than this far since the period began.
pub const GRIDLOCK_MOVE_M: f64 = 1.0;
/// A compliant vehicle stopped longer than this has a long stop.
pub const LONG_STOP_S: f64 = 30.0;
/// Below this speed a vehicle is stopped.
pub const STOPPED_MPS: f64 = 0.05;
/// Below this speed a vehicle before its conflict-zone entry stands in a queue.
pub const QUEUE_SPEED_MPS: f64 = 2.0;
/// Less mean delay than each bound (s) is level A, B, … E; more than the last is F. Highway
/// Capacity Manual, signalised intersections.
pub const LOS_SIGNALISED_S: [f64; 5] = [10.0, 20.0, 35.0, 55.0, 80.0];
/// The same for unsignalised (two-way and all-way stop) intersections.
pub const LOS_UNSIGNALISED_S: [f64; 5] = [10.0, 15.0, 25.0, 35.0, 50.0];
/// More than this share of the demand left unserved (1 − throughput / arrival rate) is v/c > 1:
/// level F.
pub const LOS_F_WAITING_SHARE: f64 = 0.05;

/// The HCM level of service ("A" … "F") of a mean control delay: the signalised table for the
/// fixed-time signal, the unsignalised one for every other mode; "F" whatever the delay when
/// more than 5 % of the arrivals could not even enter (demand above capacity).
pub fn level_of_service(mode: GameMode, mean_delay_s: f64, waiting_share: f64) -> &'static str {
    const LEVELS: [&str; 6] = ["A", "B", "C", "D", "E", "F"];
    if waiting_share > LOS_F_WAITING_SHARE {
        return "F";
    }
    let bounds = if mode == GameMode::Signal {
        &LOS_SIGNALISED_S
    } else {
        &LOS_UNSIGNALISED_S
    };
    LEVELS[bounds.iter().take_while(|&&b| mean_delay_s > b).count()]
}

/// One vehicle's measures over its time in the decision zone.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct VehicleSummary {
    pub id: String,
    pub kappa: f64,
    pub route: String,
    pub v_max_mps: f64,
    pub v_rms_mps: f64,
    pub a_max_mps2: f64,
    /// The hardest braking it applied (m/s², positive; 0 if it never braked).
    pub brake_max_mps2: f64,
    /// The farthest its centre strayed from its route's path, either side (m).
    pub offpath_max_m: f64,
    pub a_rms_mps2: f64,
    pub jerk_max_mps3: f64,
    pub jerk_rms_mps3: f64,
    /// When it arrived at the decision-zone edge (before any wait to enter).
    pub arrival_time_s: f64,
    /// When it entered the zone.
    pub enter_time_s: f64,
    /// Time in the zone: exit (or the end of the run) − entry.
    pub travel_time_s: f64,
    /// (exit − arrival) − the free-flow time over the distance it drove, at the speed limit:
    /// the wait to enter counts.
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
    /// The least SSAM time to collision over the pair's samples: the time until the two
    /// footprints would first overlap if both kept their speed along their routes (None if
    /// they never would within `TTC_HORIZON_S`).
    pub min_ttc_s: Option<f64>,
    /// The TTC at the pair's first sample.
    pub start_ttc_s: Option<f64>,
    /// Crossing and merging pairs: the least |t_a − t_b| of the two arrival times at the
    /// shared point while both are before it (an arrival-time gap, not a TTC).
    pub min_dttc_s: Option<f64>,
    /// Post-encroachment time at the shared point, if both passed it: the time between the
    /// two *centres* passing it.
    pub pet_s: Option<f64>,
    /// SSAM's post-encroachment time, on the bodies: the least time between one vehicle's
    /// footprint covering some ground and the other's covering any of it, over the pair's
    /// conflict areas (None if the two footprints never covered common ground there).
    pub pet_body_s: Option<f64>,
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
    /// When it arrived at the zone edge; it may have waited to enter until `enter_s`.
    pub arrive_s: f64,
    pub enter_s: f64,
    pub s_enter_m: f64,
    pub exit_s: Option<f64>,
    pub s_last_m: f64,
    n: u64,
    v_max: f64,
    v_sq: f64,
    a_max: f64,
    brake_max: f64,
    offpath_max: f64,
    a_sq: f64,
    j_max: f64,
    j_sq: f64,
    j_n: u64,
    last_accel: Option<f64>,
    pub stopped_since_s: Option<f64>,
    pub longest_stop_s: f64,
    /// The same for stops spent waiting on an adversary (directly or through a chain of
    /// waiting vehicles): not a long stop, the vehicle is held behind an obstacle.
    blocked_since_s: Option<f64>,
    pub longest_blocked_stop_s: f64,
    /// The conflict points on its route, when it passed each and where its body was while
    /// in each one's area. Kept per vehicle, not per pair, so a post-encroachment time is
    /// still measured when the first vehicle of a pair has left the zone before the second
    /// reaches the point.
    points: Vec<Watched>,
}

/// One conflict point on a vehicle's route, as its track watches it.
#[derive(Debug, Clone)]
struct Watched {
    /// Index in `Intersection::conflict_points`.
    point: usize,
    /// Its arc length on the vehicle's route.
    s_m: f64,
    /// Its conflict area on the route: where a body on the route can overlap one on the other.
    area_m: (f64, f64),
    /// When the vehicle's centre reached `s_m`.
    passed_s: Option<f64>,
    /// The vehicle's footprints, with their times, at the samples at which its centre was in
    /// `area_m`.
    inside: Vec<(f64, Footprint)>,
}

impl VehicleTrack {
    /// A vehicle that arrived at `arrive_s` and entered at `t`, at arc length `s`.
    pub fn new(
        id: String,
        kappa: f64,
        route: usize,
        compliant: bool,
        arrive_s: f64,
        t: f64,
        s: f64,
    ) -> Self {
        VehicleTrack {
            id,
            kappa,
            route,
            compliant,
            arrive_s: arrive_s.min(t),
            enter_s: t,
            s_enter_m: s,
            exit_s: None,
            s_last_m: s,
            n: 0,
            v_max: 0.0,
            v_sq: 0.0,
            a_max: 0.0,
            brake_max: 0.0,
            offpath_max: 0.0,
            a_sq: 0.0,
            j_max: 0.0,
            j_sq: 0.0,
            j_n: 0,
            last_accel: None,
            stopped_since_s: None,
            longest_stop_s: 0.0,
            blocked_since_s: None,
            longest_blocked_stop_s: 0.0,
            points: Vec::new(),
        }
    }

    /// The track, watching for when the vehicle passes each conflict point on its route.
    pub fn watching(mut self, x: &Intersection) -> Self {
        self.points = x.conflicts_of_route[self.route]
            .iter()
            .map(|&k| Watched {
                point: k,
                s_m: x.conflict_points[k].s_on(self.route),
                area_m: x.conflict_points[k].area_on(self.route),
                passed_s: None,
                inside: Vec::new(),
            })
            .collect();
        self
    }

    /// When the vehicle passed conflict point `point` (its centre reached the point's arc
    /// length), if it has.
    pub fn passed_s(&self, point: usize) -> Option<f64> {
        self.watched(point).and_then(|w| w.passed_s)
    }

    fn watched(&self, point: usize) -> Option<&Watched> {
        self.points.iter().find(|w| w.point == point)
    }

    /// Where its body is at time `t`, its centre at arc length `s`: kept for each conflict
    /// area the centre is in, for the body-based post-encroachment time.
    pub fn occupy(&mut self, t: f64, s: f64, footprint: Footprint) {
        for w in &mut self.points {
            if (w.area_m.0..=w.area_m.1).contains(&s) {
                w.inside.push((t, footprint));
            }
        }
    }

    /// A sample at a tick: speed, the acceleration being applied, and whether the vehicle is
    /// waiting on an adversary.
    pub fn sample(&mut self, t: f64, s: f64, v: f64, a: f64, period_s: f64, blocked: bool) {
        self.n += 1;
        for w in self.points.iter_mut().filter(|w| w.passed_s.is_none()) {
            if self.s_last_m < w.s_m && s >= w.s_m {
                w.passed_s = Some(t);
            }
        }
        self.s_last_m = s;
        self.v_max = self.v_max.max(v);
        self.v_sq += v * v;
        self.a_max = self.a_max.max(a.abs());
        self.brake_max = self.brake_max.max(-a);
        self.a_sq += a * a;
        if let Some(prev) = self.last_accel {
            let j = (a - prev) / period_s;
            self.j_max = self.j_max.max(j.abs());
            self.j_sq += j * j;
            self.j_n += 1;
        }
        self.last_accel = Some(a);
        if v < STOPPED_MPS && blocked {
            self.stopped_since_s = None;
            let since = *self.blocked_since_s.get_or_insert(t);
            self.longest_blocked_stop_s = self.longest_blocked_stop_s.max(t - since);
        } else if v < STOPPED_MPS {
            self.blocked_since_s = None;
            let since = *self.stopped_since_s.get_or_insert(t);
            self.longest_stop_s = self.longest_stop_s.max(t - since);
        } else {
            self.stopped_since_s = None;
            self.blocked_since_s = None;
        }
    }

    /// The hardest braking it has applied so far (m/s², positive; 0 if it never braked).
    pub fn brake_max_mps2(&self) -> f64 {
        self.brake_max
    }

    /// Its centre's signed offset from its route's path at a tick (m, left positive).
    pub fn off_path(&mut self, lateral_m: f64) {
        self.offpath_max = self.offpath_max.max(lateral_m.abs());
    }

    /// The farthest its centre has strayed from its path so far (m).
    pub fn offpath_max_m(&self) -> f64 {
        self.offpath_max
    }

    /// Whether the vehicle was in the run at or after `t_s` (it had not left before).
    pub fn present_after(&self, t_s: f64) -> bool {
        self.exit_s.is_none_or(|e| e >= t_s)
    }

    /// The vehicle's row of the result at `now_s` (its delay against free flow at `v_max_mps`).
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
            brake_max_mps2: self.brake_max,
            offpath_max_m: self.offpath_max,
            a_rms_mps2: (self.a_sq / n).sqrt(),
            jerk_max_mps3: self.j_max,
            jerk_rms_mps3: (self.j_sq / self.j_n.max(1) as f64).sqrt(),
            arrival_time_s: self.arrive_s,
            enter_time_s: self.enter_s,
            travel_time_s: travel,
            delay_s: (end - self.arrive_s - free).max(0.0),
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
        /// Index of the conflict point (`Intersection::conflict_points`).
        point: usize,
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
        .map(|(point, cp)| Relation::Point {
            kind: cp.kind,
            point,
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
    /// The least TTC over samples after the warm-up (what makes a conflict).
    pub min_ttc_measured_s: Option<f64>,
    pub start_ttc_s: Option<f64>,
    pub min_dttc_s: Option<f64>,
    sampled: bool,
}

/// The smaller of a running minimum and a new value, if any.
fn min_opt(m: Option<f64>, v: Option<f64>) -> Option<f64> {
    match (m, v) {
        (Some(m), Some(v)) => Some(m.min(v)),
        (m, v) => m.or(v),
    }
}

impl PairTrack {
    /// The track of vehicles `a` and `b` (their track indices), related by `relations`.
    pub fn new(a: usize, b: usize, relations: Vec<Relation>) -> Self {
        PairTrack {
            a,
            b,
            relations,
            min_distance_m: f64::INFINITY,
            min_ttc_s: None,
            min_ttc_measured_s: None,
            start_ttc_s: None,
            min_dttc_s: None,
            sampled: false,
        }
    }

    /// How the pair relates, for the outputs: `cross`, `confluence` or `following`.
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

    /// A sample: each vehicle's arc length, speed and centre, the pair's TTC now
    /// (`path_ttc_s`), and whether it is after the warm-up.
    pub fn sample(
        &mut self,
        (sa, va, pa): (f64, f64, Vec2),
        (sb, vb, pb): (f64, f64, Vec2),
        ttc_s: Option<f64>,
        measured: bool,
    ) {
        self.min_distance_m = self.min_distance_m.min(pa.dist(pb));
        if !self.sampled {
            self.sampled = true;
            self.start_ttc_s = ttc_s;
        }
        self.min_ttc_s = min_opt(self.min_ttc_s, ttc_s);
        if measured {
            self.min_ttc_measured_s = min_opt(self.min_ttc_measured_s, ttc_s);
        }
        for r in &self.relations {
            let Relation::Point { s_a, s_b, .. } = *r else {
                continue;
            };
            if sa < s_a && sb < s_b && va > 0.1 && vb > 0.1 {
                let dttc = ((s_a - sa) / va - (s_b - sb) / vb).abs();
                self.min_dttc_s = min_opt(self.min_dttc_s, Some(dttc));
            }
        }
    }

    /// Whether the pair was a conflict after the warm-up (min TTC below `CONFLICT_TTC_S`).
    pub fn is_conflict(&self) -> bool {
        self.min_ttc_measured_s.is_some_and(|t| t < CONFLICT_TTC_S)
    }

    /// The smallest post-encroachment time over the pair's conflict points, once both have
    /// passed one: `a` and `b` are the two vehicles' tracks (`self.a`, `self.b`).
    pub fn pet_s(&self, a: &VehicleTrack, b: &VehicleTrack) -> Option<f64> {
        self.relations
            .iter()
            .filter_map(|r| match *r {
                Relation::Point { point, .. } => {
                    Some((a.passed_s(point)? - b.passed_s(point)?).abs())
                }
                Relation::Lane { .. } => None,
            })
            .reduce(f64::min)
    }

    /// SSAM's post-encroachment time on the bodies: over the pair's conflict points, the
    /// least |t_a − t_b| of two samples at which `a`'s and `b`'s footprints, each recorded
    /// while its centre was in the point's conflict area, overlap. A following pair has none
    /// (its headway is not an encroachment).
    pub fn pet_body_s(&self, a: &VehicleTrack, b: &VehicleTrack) -> Option<f64> {
        self.relations
            .iter()
            .filter_map(|r| match *r {
                Relation::Point { point, .. } => {
                    body_pet_s(&a.watched(point)?.inside, &b.watched(point)?.inside)
                }
                Relation::Lane { .. } => None,
            })
            .reduce(f64::min)
    }
}

/// The least |t_a − t_b| over samples whose footprints overlap (None if none do). Samples
/// are in time order; for each of `b`'s, `a`'s are searched outwards in time from it, on
/// either side, to the first overlap or to the best gap so far.
fn body_pet_s(a: &[(f64, Footprint)], b: &[(f64, Footprint)]) -> Option<f64> {
    let mut best: Option<f64> = None;
    for &(tb, fb) in b {
        let (before, after) = a.split_at(a.partition_point(|&(ta, _)| ta < tb));
        let sides = [
            nearest_overlap(before.iter().rev(), (tb, fb), best),
            nearest_overlap(after.iter(), (tb, fb), best),
        ];
        for gap in sides.into_iter().flatten() {
            best = Some(best.map_or(gap, |m| m.min(gap)));
        }
    }
    best
}

/// Along `side` (samples ever farther in time from `tb`), the time gap to the first footprint
/// that overlaps `fb`; None if there is none nearer than `best`.
fn nearest_overlap<'a>(
    side: impl Iterator<Item = &'a (f64, Footprint)>,
    (tb, fb): (f64, Footprint),
    best: Option<f64>,
) -> Option<f64> {
    for &(ta, fa) in side {
        let gap = (ta - tb).abs();
        if best.is_some_and(|m| gap >= m) {
            return None;
        }
        if rects_overlap(fa, fb) {
            return Some(gap);
        }
    }
    None
}

/// One vehicle in the decision zone at a tick, as the gridlock detector sees it.
#[derive(Debug, Clone, PartialEq)]
pub struct ZoneSample {
    /// A stable identity (the vehicle's track index).
    pub track: usize,
    pub position: Vec2,
    pub speed_mps: f64,
    pub compliant: bool,
    /// Waiting on an adversary, directly or through a chain of waiting vehicles.
    pub waiting_on_adversary: bool,
    /// Standing before its stop line while its light (mode `signal`) is not green: waiting on
    /// the controller, not on another vehicle.
    pub held_by_signal: bool,
    /// The vehicles (tracks) it waits on: those its decision names (the supervisor's
    /// overrides, its leader on the lane).
    pub waits_on: Vec<usize>,
    /// The supervisor held it for an obstacle (stale or not following its decisions).
    pub obstacle: bool,
}

impl ZoneSample {
    /// A compliant vehicle stopped with nothing but other vehicles to wait on: not an
    /// adversary, nor a red light. Both halves of [`GridlockDetector`] look for these.
    fn stands_waiting(&self) -> bool {
        self.compliant
            && self.speed_mps < STOPPED_MPS
            && !self.waiting_on_adversary
            && !self.held_by_signal
    }
}

/// Finds gridlocks of two kinds, each lasting `GRIDLOCK_S`:
///
/// - **the zone standing still**: no vehicle in the decision zone moves more than
///   `GRIDLOCK_MOVE_M` while a compliant vehicle waits (is stopped), with no adversary
///   involved (none in the zone, and the waiting vehicle not waiting on one);
/// - **a circular wait**: stopped compliant vehicles, none waiting on an adversary or a red
///   light, each waiting on the next of them ([`ZoneSample::waits_on`]) round a cycle, none
///   moving more than `GRIDLOCK_MOVE_M`, however much traffic flows elsewhere.
///
/// Each episode counts once, however long it lasts, and a circular wait that then brings the
/// whole zone to a stand is one episode. A long queue that keeps creeping, or crossing traffic
/// that flows while a queue waits for it, is not a gridlock.
#[derive(Debug, Clone, Default)]
pub struct GridlockDetector {
    /// Since when the zone has stood still, and where each vehicle stood then.
    since_s: Option<f64>,
    anchor: BTreeMap<usize, Vec2>,
    counted: bool,
    circular: CircularWait,
    pub episodes: u32,
    /// Of `episodes`, those found as a circular wait.
    pub circular_waits: u32,
    /// Ticks at which compliant vehicles, moving or not, waited on each other round a cycle
    /// with no obstacle on it. The supervisor's one priority order allows a cycle only
    /// through an obstacle (a stale or non-compliant vehicle, which whoever can stop yields to
    /// wherever it stands in the order: docs/MODEL.md §8.4), so this stays 0.
    pub wait_cycle_ticks: u32,
}

/// The circular-wait half of [`GridlockDetector`].
#[derive(Debug, Clone, Default)]
struct CircularWait {
    /// Per vehicle on a cycle of stopped vehicles: since when it has been on one without
    /// moving, and where it stood then.
    since: BTreeMap<usize, (f64, Vec2)>,
    /// Vehicles on a cycle already counted as an episode (until they leave it).
    counted: std::collections::BTreeSet<usize>,
}

impl CircularWait {
    /// The zone at tick `t`; whether a new episode begins.
    fn observe(&mut self, t: f64, zone: &[ZoneSample]) -> bool {
        let standing: BTreeMap<usize, &ZoneSample> = zone
            .iter()
            .filter(|v| v.stands_waiting())
            .map(|v| (v.track, v))
            .collect();
        let cycles = if has_wait_cycle(&standing) {
            wait_cycles(&standing)
        } else {
            Vec::new()
        };
        // A vehicle that has left every cycle, or moved, ends its wait; one that moved ends
        // its whole cycle's episode (the cycle made progress).
        let on_cycle = |k: &usize| cycles.iter().any(|c| c.contains(k));
        let ended: Vec<usize> = self
            .since
            .iter()
            .filter(|(k, (_, at))| {
                !on_cycle(k) || standing[*k].position.dist(*at) > GRIDLOCK_MOVE_M
            })
            .map(|(k, _)| *k)
            .collect();
        let progressed = cycles
            .iter()
            .filter(|c| c.iter().any(|k| ended.contains(k)))
            .flatten();
        for k in ended.iter().chain(progressed) {
            self.since.remove(k);
            self.counted.remove(k);
        }
        let mut new = false;
        for cycle in &cycles {
            for k in cycle {
                self.since.entry(*k).or_insert((t, standing[k].position));
            }
            let longest_s = cycle
                .iter()
                .map(|k| t - self.since[k].0)
                .fold(0.0, f64::max);
            if longest_s >= GRIDLOCK_S && !cycle.iter().any(|k| self.counted.contains(k)) {
                self.counted.extend(cycle.iter().copied());
                new = true;
            }
        }
        new
    }
}

/// Whether the graph "waits on", restricted to `among`, has a cycle: Kahn's peeling, linear
/// in the vehicles and their waits (the simulator asks at every tick).
fn has_wait_cycle(among: &BTreeMap<usize, &ZoneSample>) -> bool {
    let index: BTreeMap<usize, usize> = among.keys().enumerate().map(|(i, &k)| (k, i)).collect();
    let mut waits = vec![0usize; index.len()];
    let mut waited_on_by: Vec<Vec<usize>> = vec![Vec::new(); index.len()];
    for (i, v) in among.values().enumerate() {
        for n in v.waits_on.iter().filter_map(|n| index.get(n)) {
            waits[i] += 1;
            waited_on_by[*n].push(i);
        }
    }
    let mut free: Vec<usize> = (0..waits.len()).filter(|&i| waits[i] == 0).collect();
    let mut peeled = 0;
    while let Some(i) = free.pop() {
        peeled += 1;
        for &w in &waited_on_by[i] {
            waits[w] -= 1;
            if waits[w] == 0 {
                free.push(w);
            }
        }
    }
    peeled < waits.len()
}

/// The strongly connected components with more than one vehicle of the graph "waits on",
/// restricted to `standing`: each is a set of vehicles that wait on each other round a cycle.
/// (A vehicle never waits on itself.) Quadratic in the vehicles, which are a few dozen.
fn wait_cycles(standing: &BTreeMap<usize, &ZoneSample>) -> Vec<Vec<usize>> {
    let reach = |from: usize| {
        let mut seen = std::collections::BTreeSet::new();
        let mut todo = vec![from];
        while let Some(k) = todo.pop() {
            for &n in &standing[&k].waits_on {
                if standing.contains_key(&n) && seen.insert(n) {
                    todo.push(n);
                }
            }
        }
        seen
    };
    let reaches: BTreeMap<usize, _> = standing.keys().map(|&k| (k, reach(k))).collect();
    let mut cycles: Vec<Vec<usize>> = Vec::new();
    for (&k, r) in &reaches {
        if !r.contains(&k) || cycles.iter().any(|c| c.contains(&k)) {
            continue;
        }
        cycles.push(
            r.iter()
                .copied()
                .filter(|n| reaches[n].contains(&k))
                .collect(),
        );
    }
    cycles
}

impl GridlockDetector {
    /// The zone at tick `t`.
    pub fn observe(&mut self, t: f64, zone: &[ZoneSample]) {
        let trusted: BTreeMap<usize, &ZoneSample> = zone
            .iter()
            .filter(|v| v.compliant && !v.obstacle)
            .map(|v| (v.track, v))
            .collect();
        if has_wait_cycle(&trusted) {
            self.wait_cycle_ticks += 1;
        }
        if self.circular.observe(t, zone) {
            self.episodes += 1;
            self.circular_waits += 1;
            // A standstill of the whole zone under way now is this episode.
            self.counted |= self.since_s.is_some();
        }
        self.observe_zone(t, zone);
    }

    /// The whole-zone half.
    fn observe_zone(&mut self, t: f64, zone: &[ZoneSample]) {
        let adversary = zone.iter().any(|v| !v.compliant);
        let waiting = zone.iter().any(ZoneSample::stands_waiting);
        if adversary || !waiting {
            self.since_s = None;
            return;
        }
        let known = zone
            .iter()
            .filter(|v| self.anchor.contains_key(&v.track))
            .count();
        let left = known < self.anchor.len();
        let moved = zone.iter().any(|v| {
            self.anchor
                .get(&v.track)
                .is_some_and(|p| p.dist(v.position) > GRIDLOCK_MOVE_M)
        });
        let Some(since) = self.since_s.filter(|_| !left && !moved) else {
            self.since_s = Some(t);
            self.counted = false;
            self.anchor = zone.iter().map(|v| (v.track, v.position)).collect();
            return;
        };
        for v in zone {
            self.anchor.entry(v.track).or_insert(v.position);
        }
        if !self.counted && t - since >= GRIDLOCK_S {
            self.counted = true;
            // A circular wait counted already is this episode.
            if !zone
                .iter()
                .any(|v| self.circular.counted.contains(&v.track))
            {
                self.episodes += 1;
            }
        }
    }
}

/// The longest queue on any incoming lane: per lane, its vehicles before their conflict-zone
/// entry slower than `QUEUE_SPEED_MPS`, plus the lane's vehicles waiting to enter.
/// `lane_of_route` maps routes to incoming lanes; `vehicles` are (route, arc length, speed).
pub fn longest_queue_veh(
    x: &Intersection,
    lane_of_route: &[usize],
    vehicles: impl Iterator<Item = (usize, f64, f64)>,
    waiting_per_lane: &[usize],
) -> usize {
    let lanes = lane_of_route.iter().max().map_or(0, |m| m + 1);
    let mut queue = vec![0usize; lanes.max(waiting_per_lane.len())];
    for (k, w) in waiting_per_lane.iter().enumerate() {
        queue[k] += w;
    }
    for (route, s, v) in vehicles {
        if s < x.routes[route].cz_entry_s_m && v < QUEUE_SPEED_MPS {
            queue[lane_of_route[route]] += 1;
        }
    }
    queue.into_iter().max().unwrap_or(0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;
    use crate::engine::geometry::footprint::Body;
    use std::f64::consts::FRAC_PI_2;

    const L: f64 = 4.5;
    const W: f64 = 1.8;
    /// The default vehicle's body (`[vehicle]`).
    const BODY: Body = Body {
        length_m: L,
        width_m: W,
        rear_axle_m: 1.35,
    };

    #[test]
    fn a_track_keeps_its_hardest_braking() {
        let mut t = VehicleTrack::new("v".into(), 0.0, 0, true, 0.0, 0.0, 0.0);
        let mut checked = 0;
        for (k, (a, hardest)) in [
            (1.0, 0.0),
            (-2.5, 2.5),
            (-6.0, 6.0),
            (3.0, 6.0),
            (-1.0, 6.0),
        ]
        .into_iter()
        .enumerate()
        {
            t.sample(0.1 * k as f64, k as f64, 5.0, a, 0.1, false);
            assert_eq!(t.brake_max_mps2(), hardest, "after {a}");
            checked += 1;
        }
        assert_eq!(checked, 5);
    }

    #[test]
    fn a_track_keeps_its_farthest_offset_either_side() {
        let mut t = VehicleTrack::new("v".into(), 0.0, 0, true, 0.0, 0.0, 0.0);
        let mut checked = 0;
        for (lateral, farthest) in [(0.1, 0.1), (-0.4, 0.4), (0.3, 0.4), (0.7, 0.7), (0.0, 0.7)] {
            t.off_path(lateral);
            assert_eq!(t.offpath_max_m(), farthest, "after {lateral}");
            checked += 1;
        }
        assert_eq!(checked, 5);
    }

    fn intersection() -> Intersection {
        Intersection::from_config(&Config::default()).unwrap()
    }

    /// Whether a route runs straight over [from, to] of arc length.
    fn straight(x: &Intersection, route: usize, from: f64, to: f64) -> bool {
        let p = &x.routes[route].path;
        let h0 = p.heading_at(from.max(0.0));
        (0..=20).all(|k| {
            let s = from + (to - from) * f64::from(k) / 20.0;
            (BODY.pose_on(p, s).1 - h0).abs() < 1e-9
        })
    }

    /// Two through routes that cross at right angles, straight for 25 m before the crossing
    /// and 10 m after it: (route a, s* on a, route b, s* on b).
    fn right_angle_crossing(x: &Intersection) -> (usize, f64, usize, f64) {
        x.conflict_points
            .iter()
            .filter(|cp| cp.kind == ConflictKind::Cross)
            .map(|cp| {
                (
                    cp.route_a,
                    cp.s_on(cp.route_a),
                    cp.route_b,
                    cp.s_on(cp.route_b),
                )
            })
            .find(|&(a, sa, b, sb)| {
                let ha = x.routes[a].path.heading_at(sa);
                let hb = x.routes[b].path.heading_at(sb);
                (crate::engine::geometry::wrap_angle(ha - hb).abs() - FRAC_PI_2).abs() < 1e-9
                    && sa > 25.0
                    && sb > 25.0
                    && straight(x, a, sa - 25.0, sa + 10.0)
                    && straight(x, b, sb - 25.0, sb + 10.0)
            })
            .expect("the default layout has straight crossings at right angles")
    }

    /// On straight paths crossing at right angles, 4.5 × 1.8 footprints overlap exactly when
    /// both centres are within 2.25 + 0.9 = 3.15 m of the crossing. A passes at 8 m/s at t = 2 s
    /// (its body leaves the shared ground at 2 + 3.15/8 s), B at 8 m/s at t = 5 s (its body
    /// reaches it at 5 − 3.15/8 s): the centre PET is 3 s, the body PET 3 − 6.3/8 = 2.2125 s.
    #[test]
    fn the_body_pet_is_the_centre_pet_less_the_time_to_cover_the_bodies() {
        let x = intersection();
        let (ra, sa, rb, sb) = right_angle_crossing(&x);
        let track = |id: &str, route, s| {
            VehicleTrack::new(id.into(), 0.0, route, true, 0.0, 0.0, s).watching(&x)
        };
        let (mut a, mut b) = (track("A", ra, sa - 16.0), track("B", rb, sb - 40.0));
        let pair = PairTrack::new(0, 1, relations(&x, ra, rb));
        let step_s = 0.01;
        let mut samples = 0;
        for k in 1..=800 {
            let t = f64::from(k) * step_s;
            for (track, route, s) in [
                (&mut a, ra, sa + 8.0 * (t - 2.0)),
                (&mut b, rb, sb + 8.0 * (t - 5.0)),
            ] {
                track.sample(t, s, 8.0, 0.0, step_s, false);
                track.occupy(t, s, BODY.rect_on(&x.routes[route].path, s, 0.0));
            }
            samples += 1;
        }
        assert_eq!(samples, 800);
        let centre = pair.pet_s(&a, &b).expect("both passed");
        assert!((centre - 3.0).abs() <= step_s + 1e-9, "centre PET {centre}");
        let body = pair
            .pet_body_s(&a, &b)
            .expect("the bodies covered common ground");
        assert!(
            (body - 2.2125).abs() <= 2.0 * step_s + 1e-9,
            "body PET {body}"
        );
        assert_eq!(pair.pet_body_s(&b, &a), Some(body), "symmetric in the pair");
    }

    /// The body PET's search: the least gap over overlapping footprints, on either side in
    /// time, 0 for footprints that overlap at the same time, none for ones that never do.
    #[test]
    fn the_body_pet_search_finds_the_least_gap_of_overlapping_footprints() {
        let at = |x: f64| (Vec2::new(x, 0.0), 0.0, 4.5, 1.8);
        let a = [
            (1.0, at(0.0)),
            (2.0, at(3.0)),
            (3.0, at(20.0)),
            (9.0, at(0.0)),
        ];
        let mut checked = 0;
        for (b, want) in [
            (vec![(4.0, at(1.0))], Some(2.0)),
            (vec![(4.0, at(1.0)), (8.5, at(1.0))], Some(0.5)),
            (vec![(3.0, at(19.0))], Some(0.0)),
            (vec![(0.0, at(40.0)), (5.0, at(-30.0))], None),
            (Vec::new(), None),
        ] {
            assert_eq!(body_pet_s(&a, &b), want, "{b:?}");
            checked += 1;
        }
        assert_eq!(checked, 5);
    }

    #[test]
    fn a_pet_is_measured_after_the_first_vehicle_has_left() {
        let x = intersection();
        let (ra, sa, rb, sb) = right_angle_crossing(&x);
        let (point, _) = x
            .conflicts_between(ra, rb)
            .find(|(_, cp)| cp.s_on(ra) == sa)
            .unwrap();
        let track = |id: &str, route, s| {
            VehicleTrack::new(id.into(), 0.0, route, true, 0.0, 0.0, s).watching(&x)
        };
        let mut a = track("A", ra, sa - 10.0);
        let mut b = track("B", rb, sb - 30.0);
        let pair = PairTrack::new(0, 1, relations(&x, ra, rb));
        // A passes its point at t = 2 s and is sampled no more (it has left); B passes its
        // point at t = 5 s. No pair sample is needed for either.
        for (t, s) in [(1.0, sa - 5.0), (2.0, sa + 0.1), (3.0, sa + 8.0)] {
            a.sample(t, s, 8.0, 0.0, 0.1, false);
        }
        assert_eq!(pair.pet_s(&a, &b), None, "B has not passed");
        for (t, s) in [(4.0, sb - 2.0), (5.0, sb), (6.0, sb + 5.0)] {
            b.sample(t, s, 8.0, 0.0, 0.1, false);
        }
        assert_eq!(a.passed_s(point), Some(2.0));
        assert_eq!(b.passed_s(point), Some(5.0));
        assert_eq!(pair.pet_s(&a, &b), Some(3.0));
        // A point it started beyond is never "passed".
        let mut c = track("C", ra, sa + 1.0);
        c.sample(1.0, sa + 3.0, 8.0, 0.0, 0.1, false);
        assert_eq!(c.passed_s(point), None);
    }

    #[test]
    fn ttc_of_two_crossing_vehicles_is_the_hand_computed_one() {
        // A is 20 m before the crossing at 10 m/s, B 15 m before it at 8 m/s, on straight
        // perpendicular paths. Axis-aligned footprints 4.5 × 1.8 overlap when each centre is
        // within 4.5/2 + 1.8/2 = 3.15 m of the crossing: A from (20 − 3.15)/10 = 1.685 s to
        // 2.315 s, B from (15 − 3.15)/8 = 1.48125 s to 2.26875 s. First overlap: 1.685 s.
        let x = intersection();
        let (ra, sa, rb, sb) = right_angle_crossing(&x);
        let (a, b) = (mover(ra, sa - 20.0, 10.0), mover(rb, sb - 15.0, 8.0));
        let ttc = path_ttc_s(&x, a, b).expect("they meet");
        assert!((ttc - 1.685).abs() < 1e-3, "TTC {ttc}");
        // Symmetric in the pair.
        let rev = path_ttc_s(&x, b, a).unwrap();
        assert!((rev - ttc).abs() < 1e-6);
        // B slower (6 m/s): in [1.975, 3.025] s, so the first overlap is B's arrival.
        let slow = path_ttc_s(
            &x,
            a,
            Mover {
                speed_mps: 6.0,
                ..b
            },
        )
        .unwrap();
        assert!((slow - 1.975).abs() < 1e-3, "TTC {slow}");
    }

    fn mover(route: usize, s_m: f64, speed_mps: f64) -> Mover {
        Mover {
            route,
            s_m,
            speed_mps,
            body: BODY,
        }
    }

    /// The supervisor's question, "is the TTC below h?", agrees with the measure: a pair the
    /// measure puts more than a sampling step below h touches within h, and one said to touch
    /// within h has a measured TTC at most h.
    #[test]
    fn touch_within_agrees_with_the_measured_ttc() {
        use crate::engine::geometry::ttc::touch_within;
        let x = intersection();
        let (ra, sa, rb, sb) = right_angle_crossing(&x);
        let mut checked = 0;
        let mut both = [0, 0];
        for da in [4.0, 8.0, 12.0, 20.0] {
            for db in [3.0, 9.0, 15.0, 24.0] {
                for (va, vb) in [(8.0, 8.0), (10.0, 5.0), (4.0, 9.0), (6.0, 0.5)] {
                    let (a, b) = (mover(ra, sa - da, va), mover(rb, sb - db, vb));
                    let ttc = path_ttc_s(&x, a, b);
                    for h in [0.5, 1.5, 3.0] {
                        let touches = touch_within(&x, a, b, h);
                        if touches {
                            assert!(
                                ttc.is_some_and(|t| t <= h + 1e-9),
                                "{da} {db} {va} {vb} {h}"
                            );
                        }
                        if ttc.is_some_and(|t| t < h - TTC_STEP_S) {
                            assert!(touches, "{da} {db} {va} {vb} {h}: TTC {ttc:?}");
                        }
                        both[usize::from(touches)] += 1;
                        checked += 1;
                    }
                }
            }
        }
        assert_eq!(checked, 192);
        assert!(both[0] > 10 && both[1] > 10, "{both:?}: both answers occur");
    }

    /// Opposite left turns do not cross; bodies that track them touch only because each is
    /// turned outside the tangent by its side slip (docs/MODEL.md §2, "Bodies on a path"). The
    /// TTC draws bodies so: two such vehicles timed to reach their closest approach together
    /// have one, and the same bodies drawn along the tangent (no slip: l_r = 0) would not. The
    /// bodies touch over about 0.3 m of travel only, so the pair is slow enough for the search's
    /// 0.1 s samples to land there (faster ones can step over the touch, docs/MODEL.md §9).
    #[test]
    fn opposite_left_turns_have_a_ttc_because_bodies_slip() {
        let x = intersection();
        let route = |id: &str| x.routes.iter().position(|r| r.id == id).unwrap();
        let (ra, rb) = (route("M1-inside-left"), route("M3-inside-left"));
        let (_, cp) = x
            .conflicts_between(ra, rb)
            .next()
            .expect("a closest approach");
        let tangent = Body {
            rear_axle_m: 0.0,
            ..BODY
        };
        let mut checked = 0;
        for (lead_m, speed_mps) in [(8.0, 1.0), (10.0, 1.5), (4.0, 1.0)] {
            let (a, b) = (
                mover(ra, cp.s_on(ra) - lead_m, speed_mps),
                mover(rb, cp.s_on(rb) - lead_m, speed_mps),
            );
            let ttc = path_ttc_s(&x, a, b).expect("bodies that slip touch");
            assert!(
                ttc < lead_m / speed_mps,
                "{ttc} before the closest approach"
            );
            let (a, b) = (Mover { body: tangent, ..a }, Mover { body: tangent, ..b });
            assert_eq!(path_ttc_s(&x, a, b), None, "tangent-drawn bodies miss");
            checked += 1;
        }
        assert_eq!(checked, 3);
    }

    #[test]
    fn vehicles_that_never_meet_have_no_ttc() {
        // A 5 m before the crossing at 10 m/s is past it by (5 + 3.15)/10 = 0.815 s; B 30 m
        // before it at 10 m/s reaches it at (30 − 3.15)/10 = 2.685 s. No overlap, and none
        // later: both go on straight and apart.
        let x = intersection();
        let (ra, sa, rb, sb) = right_angle_crossing(&x);
        let mut checked = 0;
        for (da, va, db, vb) in [(5.0, 10.0, 30.0, 10.0), (5.0, 10.0, 24.0, 0.0)] {
            let (a, b) = (mover(ra, sa - da, va), mover(rb, sb - db, vb));
            assert_eq!(path_ttc_s(&x, a, b), None, "{da} {va} {db} {vb}");
            checked += 1;
        }
        // Two standing vehicles far apart: never.
        let still = |route, s_m| mover(route, s_m, 0.0);
        assert_eq!(path_ttc_s(&x, still(ra, 0.0), still(rb, 0.0)), None);
        checked += 1;
        assert_eq!(checked, 3);
    }

    #[test]
    fn a_follower_closing_on_its_leader_has_gap_over_closing_speed() {
        // Same straight lane: the follower's centre at 10 m, 10 m/s; the leader's at 30 m,
        // 5 m/s. Bumper gap 30 − 10 − 4.5 = 15.5 m, closing at 5 m/s: TTC 3.1 s.
        let x = intersection();
        let route = (0..x.routes.len())
            .find(|&r| straight(&x, r, 0.0, 50.0))
            .expect("a route straight for 50 m");
        let m = |s_m, speed_mps| mover(route, s_m, speed_mps);
        let cases = [
            (m(10.0, 10.0), m(30.0, 5.0), Some(3.1)),
            // 4 m/s faster than a leader 12.5 m ahead (8 m gap): 2 s.
            (m(10.0, 9.0), m(22.5, 5.0), Some(2.0)),
            // Not closing: never.
            (m(10.0, 5.0), m(30.0, 5.0), None),
            (m(10.0, 4.0), m(30.0, 5.0), None),
        ];
        for (f, l, want) in cases {
            let got = path_ttc_s(&x, f, l);
            match (got, want) {
                (Some(g), Some(w)) => assert!((g - w).abs() < 1e-3, "{g} against {w}"),
                (g, w) => assert_eq!(g, w),
            }
        }
        // Footprints that already overlap: a collision, TTC 0.
        assert_eq!(path_ttc_s(&x, m(10.0, 1.0), m(13.0, 1.0)), Some(0.0));
        assert_eq!(cases.len(), 4);
    }

    #[test]
    fn a_pair_keeps_its_start_and_minimum_ttc_and_counts_conflicts_after_warmup() {
        let mut p = PairTrack::new(0, 1, Vec::new());
        let at = |s| (s, 5.0, Vec2::new(s, 0.0));
        let samples = [(3.0, false), (1.2, false), (2.0, true), (1.4, true)];
        for (ttc, measured) in samples {
            p.sample(at(0.0), at(10.0), Some(ttc), measured);
        }
        p.sample(at(0.0), at(10.0), None, true);
        assert_eq!(p.start_ttc_s, Some(3.0));
        assert_eq!(p.min_ttc_s, Some(1.2));
        assert_eq!(p.min_ttc_measured_s, Some(1.4));
        assert!(p.is_conflict());
        assert_eq!(samples.len(), 4);
    }

    fn zone(
        t: f64,
        moving: &[usize],
        standing: &[usize],
        adversary: Option<usize>,
    ) -> Vec<ZoneSample> {
        let mut v = Vec::new();
        for &k in moving {
            v.push(ZoneSample {
                track: k,
                position: Vec2::new(k as f64 * 10.0 + 2.0 * t, 0.0),
                speed_mps: 2.0,
                compliant: true,
                waiting_on_adversary: false,
                held_by_signal: false,
                waits_on: Vec::new(),
                obstacle: false,
            });
        }
        for &k in standing {
            v.push(ZoneSample {
                track: k,
                position: Vec2::new(k as f64 * 10.0, 5.0),
                speed_mps: 0.0,
                compliant: adversary != Some(k),
                waiting_on_adversary: adversary.is_some(),
                held_by_signal: false,
                waits_on: Vec::new(),
                obstacle: false,
            });
        }
        v
    }

    #[test]
    fn a_circular_wait_is_one_gridlock() {
        // Four vehicles that each wait on the next, standing still for 100 s: one episode.
        let mut g = GridlockDetector::default();
        let mut ticks = 0;
        for k in 0..=1000 {
            g.observe(
                f64::from(k) * 0.1,
                &zone(f64::from(k) * 0.1, &[], &[1, 2, 3, 4], None),
            );
            ticks += 1;
        }
        assert_eq!(g.episodes, 1);
        // It clears (one moves off), and stands again for 31 s: a second episode.
        g.observe(100.1, &zone(100.1, &[], &[1, 2, 3], None));
        for k in 0..=310 {
            let t = 100.2 + f64::from(k) * 0.1;
            g.observe(t, &zone(t, &[], &[1, 2, 3], None));
            ticks += 1;
        }
        assert_eq!(g.episodes, 2);
        assert_eq!(ticks, 1312);
    }

    #[test]
    fn a_queue_that_keeps_moving_is_not_a_gridlock() {
        // Three stand for 120 s while one vehicle drives through at 2 m/s, and a new one comes
        // every 5 s: somebody always moves more than a metre.
        let mut g = GridlockDetector::default();
        let mut ticks = 0;
        for k in 0..1200 {
            let t = f64::from(k) * 0.1;
            let mover = 10 + (k / 50) as usize;
            g.observe(
                t,
                &zone(t - (k / 50) as f64 * 5.0, &[mover], &[1, 2, 3], None),
            );
            ticks += 1;
        }
        assert_eq!(g.episodes, 0);
        // A crawl: one vehicle creeps 0.05 m a tick (more than a metre every 2 s).
        let mut crawl = GridlockDetector::default();
        for k in 0..1200 {
            let t = f64::from(k) * 0.1;
            let mut z = zone(t, &[], &[1, 2, 3], None);
            z[0].position.x += 0.05 * f64::from(k);
            crawl.observe(t, &z);
            ticks += 1;
        }
        assert_eq!(crawl.episodes, 0);
        assert_eq!(ticks, 2400);
    }

    #[test]
    fn standing_behind_an_adversary_is_not_a_gridlock() {
        let mut g = GridlockDetector::default();
        for k in 0..1200 {
            let t = f64::from(k) * 0.1;
            g.observe(t, &zone(t, &[], &[1, 2, 3], Some(1)));
        }
        assert_eq!(g.episodes, 0);
        // Nobody compliant waiting (everyone parked is an adversary): not either.
        let mut h = GridlockDetector::default();
        let mut z = zone(0.0, &[], &[1], Some(1));
        z[0].waiting_on_adversary = false;
        for k in 0..1200 {
            h.observe(f64::from(k) * 0.1, &z);
        }
        assert_eq!(h.episodes, 0);
    }

    #[test]
    fn waiting_at_a_red_light_is_not_a_gridlock() {
        // Three stand at a red light for 120 s with nobody else moving; then the same three
        // standing on green (held by nobody) are a gridlock.
        let mut g = GridlockDetector::default();
        let mut z = zone(0.0, &[], &[1, 2, 3], None);
        for v in z.iter_mut() {
            v.held_by_signal = true;
        }
        for k in 0..1200 {
            g.observe(f64::from(k) * 0.1, &z);
        }
        assert_eq!(g.episodes, 0);
        for v in z.iter_mut() {
            v.held_by_signal = false;
        }
        for k in 1200..1600 {
            g.observe(f64::from(k) * 0.1, &z);
        }
        assert_eq!(g.episodes, 1);
    }

    /// `zone(t, moving, standing, None)` where the standing vehicles are those `waits` has
    /// waiting (track → the track it waits on).
    fn waiting_zone(t: f64, moving: &[usize], waits: &[(usize, usize)]) -> Vec<ZoneSample> {
        let standing: Vec<usize> = waits
            .iter()
            .map(|w| w.0)
            .collect::<std::collections::BTreeSet<_>>()
            .into_iter()
            .collect();
        let mut z = zone(t, moving, &standing, None);
        for v in z.iter_mut() {
            v.waits_on = waits
                .iter()
                .filter(|w| w.0 == v.track)
                .map(|w| w.1)
                .collect();
        }
        z
    }

    #[test]
    fn a_circular_wait_is_a_gridlock_while_traffic_flows_elsewhere() {
        // 1 → 2 → 3 → 1 stand for 60 s while a vehicle drives through the zone every 5 s: the
        // whole zone never stands still, the cycle does: one episode, found as a circular
        // wait, and every tick has a wait cycle.
        let cycle = [(1, 2), (2, 3), (3, 1)];
        let mut g = GridlockDetector::default();
        let mut ticks = 0;
        for k in 0..600 {
            let t = f64::from(k) * 0.1;
            let mover = 10 + (k / 50) as usize;
            g.observe(
                t,
                &waiting_zone(t - (k / 50) as f64 * 5.0, &[mover], &cycle),
            );
            ticks += 1;
        }
        assert_eq!(
            (g.episodes, g.circular_waits, g.wait_cycle_ticks),
            (1, 1, 600)
        );
        // The same for 29.9 s: no episode, but the wait cycle is seen.
        let mut short = GridlockDetector::default();
        for k in 0..300 {
            short.observe(f64::from(k) * 0.1, &waiting_zone(0.0, &[], &cycle));
            ticks += 1;
        }
        assert_eq!((short.episodes, short.wait_cycle_ticks), (0, 300));
        // A chain that ends at a moving vehicle (1 → 2 → 3 → 10) is a queue, not a cycle.
        let mut chain = GridlockDetector::default();
        for k in 0..600 {
            let t = f64::from(k) * 0.1;
            chain.observe(t, &waiting_zone(t, &[10], &[(1, 2), (2, 3), (3, 10)]));
            ticks += 1;
        }
        assert_eq!((chain.episodes, chain.wait_cycle_ticks), (0, 0));
        // Through an obstacle (2 is stale): the order allows that cycle, so no wait-cycle
        // tick; standing 60 s, it is a gridlock all the same.
        let mut through = GridlockDetector::default();
        for k in 0..600 {
            let mut z = waiting_zone(0.0, &[], &cycle);
            z[1].obstacle = true;
            through.observe(f64::from(k) * 0.1, &z);
            ticks += 1;
        }
        assert_eq!((through.episodes, through.wait_cycle_ticks), (1, 0));
        assert_eq!(ticks, 2100);
    }

    #[test]
    fn a_circular_wait_is_one_episode_with_the_standstill_it_causes() {
        // 1 ⇄ 2 stand while 3 drives for 10 s, then 3 stands too (waiting on 1): the cycle
        // turns 30 s old at 30 s, the whole zone at 40 s; one episode either way.
        let mut g = GridlockDetector::default();
        let mut ticks = 0;
        for k in 0..1000 {
            let t = f64::from(k) * 0.1;
            let z = if t < 10.0 {
                waiting_zone(t, &[3], &[(1, 2), (2, 1)])
            } else {
                waiting_zone(t, &[], &[(1, 2), (2, 1), (3, 1)])
            };
            g.observe(t, &z);
            ticks += 1;
        }
        assert_eq!((g.episodes, g.circular_waits), (1, 1));
        // The cycle moves on (1 creeps 2 m) and forms again: a second episode 30 s later.
        let mut z = waiting_zone(100.0, &[], &[(1, 2), (2, 1), (3, 1)]);
        z[0].position.x += 2.0;
        for k in 0..310 {
            g.observe(100.0 + f64::from(k) * 0.1, &z);
            ticks += 1;
        }
        assert_eq!((g.episodes, g.circular_waits), (2, 2));
        assert_eq!(ticks, 1310);
    }

    #[test]
    fn a_cycle_with_a_vehicle_held_by_an_adversary_or_a_light_is_not_a_circular_wait() {
        let mut ticks = 0;
        for hold in ["adversary", "light"] {
            let mut g = GridlockDetector::default();
            for k in 0..600 {
                let t = f64::from(k) * 0.1;
                let mut z = waiting_zone(t, &[10], &[(1, 2), (2, 1)]);
                match hold {
                    "adversary" => z[1].waiting_on_adversary = true,
                    _ => z[1].held_by_signal = true,
                }
                g.observe(t, &z);
                ticks += 1;
            }
            // Not a gridlock; but their decisions did name each other round a cycle.
            assert_eq!((g.episodes, g.wait_cycle_ticks), (0, 600), "{hold}");
        }
        assert_eq!(ticks, 1200);
    }

    #[test]
    fn levels_of_service_follow_the_hcm_tables() {
        let cases = [
            (GameMode::Fuzzy, 9.9, 0.0, "A"),
            (GameMode::Fuzzy, 12.0, 0.0, "B"),
            (GameMode::Fcfs, 20.0, 0.0, "C"),
            (GameMode::Grand, 30.0, 0.0, "D"),
            (GameMode::Noncooperative, 40.0, 0.0, "E"),
            (GameMode::Fuzzy, 50.1, 0.0, "F"),
            (GameMode::Signal, 12.0, 0.0, "B"),
            (GameMode::Signal, 30.0, 0.0, "C"),
            (GameMode::Signal, 50.1, 0.0, "D"),
            (GameMode::Signal, 70.0, 0.0, "E"),
            (GameMode::Signal, 80.1, 0.0, "F"),
            (GameMode::Fuzzy, 3.0, 0.06, "F"),
            (GameMode::Signal, 3.0, 0.05, "A"),
        ];
        for (mode, d, w, want) in cases {
            assert_eq!(level_of_service(mode, d, w), want, "{mode} {d} {w}");
        }
        assert_eq!(cases.len(), 13);
    }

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
