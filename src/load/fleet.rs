//! The shared world of a load run: one slot per client, each holding the vehicle that client
//! currently is. Vehicles come from `arrivals::ArrivalStream`, as in the simulator (Poisson per approach lane
//! with `--demand-vph`, otherwise drawn as soon as a client is free) and wait on their approach
//! lane, first come first served, as the simulator's arrivals do.
//!
//! Every vehicle that reports follows its decisions. The daemon checks each report against its
//! last commands; one that stands while told to drive is flagged non-compliant, told to stop,
//! and every other vehicle yields to it (`engine::supervisor`). The world used to hold every
//! waiting vehicle, reporting, in a queue outside the zone until its lane's entry was clear: the
//! daemon, deciding for them too, told them to drive, flagged them, and vehicles in the zone
//! yielded to them while they waited for the zone to clear, so the traffic stalled
//! (docs/PERFORMANCE.md, "Soak"). Nor can the waiting vehicles simply drive under their
//! decisions: the daemon takes a vehicle on another route of the same lane as a leader only
//! near the zone's edge, so it drove a queue several cars long into itself.
//!
//! So, per lane, only the *front* vehicle is in the world before the edge: placed standing at
//! the hold line `QUEUE_HEAD_M` before the edge (or a car's spacing behind the last vehicle that
//! entered from its lane), it reports; until its first decision the world creeps it up (at most
//! `QUEUE_CREEP_MPS`, so its reports never jump), never past the hold line; from its first
//! decision on it drives under its decisions (`SimVehicle`, with the expiry rule when they run
//! out, and before the edge a stop at the hold line if it can brake there). The vehicles behind
//! it wait unplaced and silent (their clients connected, sending nothing), like the simulator's
//! waiting arrivals, and the next is placed when the front has entered. A front vehicle the
//! daemon refuses (a full table, say) therefore never drives into the zone undecided: it leaves
//! after `UNADMITTED_LEAVE_S` at the hold line and the next takes its place.
//!
//! One task steps the whole world every few milliseconds of wall time, so collisions
//! (footprint overlap, `rects_overlap`) are checked among all placed vehicles at one instant.

use crate::arrivals::{Arrival, ArrivalStream};
use crate::engine::geometry::footprint::rects_overlap;
use crate::engine::vehicle_model::VehicleParams;
use crate::engine::{Intersection, VehicleReport};
use crate::traffic::{ExpiryRule, HeldDecision, SimVehicle};
use std::collections::{BTreeSet, VecDeque};

/// Gap kept behind the last vehicle that entered when the next is placed (m).
const QUEUE_GAP_M: f64 = 1.5;
/// Distance of the hold line behind the decision-zone edge (m): a vehicle without a valid
/// decision does not go past it on its own.
const QUEUE_HEAD_M: f64 = 1.0;
/// How fast a front vehicle without a decision gathers speed as it creeps up (m/s²).
const QUEUE_ACCEL_MPS2: f64 = 2.0;
/// How long a front vehicle waits at the hold line for the daemon's first decision before it
/// leaves (s).
const UNADMITTED_LEAVE_S: f64 = 2.0;
/// Fastest a front vehicle without a decision creeps up (m/s).
const QUEUE_CREEP_MPS: f64 = 3.0;
/// The gentlest braking of a stop at the hold line (m/s²), as in the expiry rule.
const STOP_BRAKE_MIN_MPS2: f64 = 0.5;

/// Where a vehicle of the run is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stage {
    /// Behind its lane's front vehicle: not placed, not reporting.
    Waiting,
    /// Its lane's front vehicle, placed and reporting, not yet decided for: moved by the world
    /// up to the hold line.
    Front,
    /// Decided for at least once: drives under its decisions.
    Driving,
}

/// One vehicle of the run.
#[derive(Debug, Clone)]
pub struct Car {
    pub sim: SimVehicle,
    pub lane: usize,
    pub stage: Stage,
    /// Past the decision-zone edge.
    pub entered: bool,
    pub held: Option<HeldDecision>,
    /// Seq of the last report built.
    pub seq: u64,
    /// Past the far edge (or left unadmitted): the client says goodbye and frees the slot.
    pub done: bool,
    expired: bool,
    /// Since when it has stood at the hold line without a decision.
    waiting_at_head_since_s: Option<f64>,
}

/// What a slot's client does at its next report time.
#[derive(Debug, Clone)]
pub enum Next {
    /// Send this report.
    Report(Outgoing),
    /// Send nothing: the vehicle waits behind its lane's front vehicle.
    Wait,
    /// The vehicle is done (or the slot is not `id` any more): say goodbye.
    Done,
}

/// A report to send: the state and its seq.
#[derive(Debug, Clone)]
pub struct Outgoing {
    pub seq: u64,
    pub report: VehicleReport,
}

/// The world of one run.
pub struct World {
    x: Intersection,
    params: VehicleParams,
    speed_max_mps: f64,
    rule: ExpiryRule,
    stream: ArrivalStream,
    /// Without a demand every free client takes a new vehicle at once.
    saturated: bool,
    id_prefix: String,
    slots: Vec<Option<Car>>,
    /// Slots whose client gave up (no more vehicles for them).
    retired: Vec<bool>,
    /// Per lane, the waiting slots, first come first.
    queues: Vec<VecDeque<usize>>,
    next_lane: usize,
    collided: BTreeSet<(String, String)>,
    pub collisions: u32,
    pub completed: u32,
    pub entered: u32,
    left_unadmitted: u64,
    pub expiry_rule_applied: u64,
    /// Seconds since the run started at the last step.
    t_s: f64,
}

impl World {
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        x: Intersection,
        params: VehicleParams,
        speed_max_mps: f64,
        rule: ExpiryRule,
        stream: ArrivalStream,
        saturated: bool,
        slots: usize,
        id_prefix: String,
    ) -> World {
        let lanes = stream.lanes();
        World {
            x,
            params,
            speed_max_mps,
            rule,
            stream,
            saturated,
            id_prefix,
            slots: vec![None; slots],
            retired: vec![false; slots],
            queues: vec![VecDeque::new(); lanes],
            next_lane: 0,
            collided: BTreeSet::new(),
            collisions: 0,
            completed: 0,
            entered: 0,
            left_unadmitted: 0,
            expiry_rule_applied: 0,
            t_s: 0.0,
        }
    }

    pub fn intersection(&self) -> &Intersection {
        &self.x
    }

    /// The id of the vehicle slot `slot` currently is, if any.
    pub fn vehicle_of(&self, slot: usize) -> Option<String> {
        self.slots[slot].as_ref().map(|c| c.sim.id.clone())
    }

    pub fn car(&self, slot: usize) -> Option<&Car> {
        self.slots[slot].as_ref()
    }

    /// What the slot's vehicle `id` sends now: its next report, nothing while it waits, or
    /// its goodbye once done (or when the slot is no longer `id`).
    pub fn report(&mut self, slot: usize, id: &str) -> Next {
        let Some(c) = self.slots[slot].as_mut().filter(|c| c.sim.id == id) else {
            return Next::Done;
        };
        if c.done {
            return Next::Done;
        }
        if c.stage == Stage::Waiting {
            return Next::Wait;
        }
        c.seq += 1;
        Next::Report(Outgoing {
            seq: c.seq,
            report: c.sim.report(&self.x, 0.0),
        })
    }

    /// A decision for the slot's vehicle `id`.
    pub fn apply(&mut self, slot: usize, id: &str, d: HeldDecision) {
        if let Some(c) = self.slots[slot].as_mut().filter(|c| c.sim.id == id) {
            c.held = Some(d);
        }
    }

    /// The client of `slot` has said goodbye for `id`: a new vehicle may take the slot.
    pub fn release(&mut self, slot: usize, id: &str) {
        if self.slots[slot].as_ref().is_some_and(|c| c.sim.id == id) {
            self.slots[slot] = None;
            for q in &mut self.queues {
                q.retain(|&s| s != slot);
            }
        }
    }

    /// The client of `slot` gives up for the rest of the run.
    pub fn retire(&mut self, slot: usize) {
        if let Some(id) = self.vehicle_of(slot) {
            self.release(slot, &id);
        }
        self.retired[slot] = true;
    }

    /// How many clients have given up.
    pub fn retired(&self) -> usize {
        self.retired.iter().filter(|&&r| r).count()
    }

    /// Arrivals that came but found no free client.
    pub fn arrivals_unserved(&self) -> u64 {
        self.stream.waiting.iter().map(|w| w.len() as u64).sum()
    }

    /// Vehicles waiting, unplaced, behind their lanes' front vehicles.
    pub fn waiting(&self) -> usize {
        self.queues.iter().map(VecDeque::len).sum()
    }

    /// A new vehicle at the back of its lane's queue.
    fn new_car(&mut self, slot: usize, a: Arrival, lane: usize) {
        let id = format!("{}{}", self.id_prefix, a.id);
        let sim = SimVehicle::on_route(id, &self.x, a.route, 0.0, 0.0, a.kappa, self.params);
        self.queues[lane].push_back(slot);
        self.slots[slot] = Some(Car {
            sim,
            lane,
            stage: Stage::Waiting,
            entered: false,
            held: None,
            seq: 0,
            done: false,
            expired: false,
            waiting_at_head_since_s: None,
        });
    }

    fn spacing_m(&self) -> f64 {
        self.params.length_m + QUEUE_GAP_M
    }

    /// Moves the world to `t_s` (seconds since the start); `now_s` is the same instant on the
    /// Unix clock the decisions' validity is written in.
    pub fn step(&mut self, t_s: f64, now_s: f64) {
        let dt = (t_s - self.t_s).clamp(0.0, 0.1);
        self.t_s = t_s;
        self.assign(t_s);
        self.place_fronts();
        self.start_decided();
        self.creep_fronts(dt);
        self.leave_unadmitted(t_s);
        self.drive(dt, now_s);
        self.check_collisions();
    }

    /// Gives every free slot a vehicle: the earliest waiting arrival, or with no demand one
    /// drawn now on the lane with the shortest queue.
    fn assign(&mut self, t_s: f64) {
        if !self.saturated {
            self.stream.arrive(t_s);
        }
        for slot in 0..self.slots.len() {
            if self.slots[slot].is_some() || self.retired[slot] {
                continue;
            }
            let pick = if self.saturated {
                let n = self.queues.len();
                let lane = (0..n)
                    .map(|k| (self.next_lane + k) % n)
                    .min_by_key(|&l| self.queues[l].len())
                    .unwrap_or(0);
                self.next_lane = (lane + 1) % n;
                Some((lane, self.stream.draw(lane, t_s)))
            } else {
                let lane = (0..self.stream.waiting.len())
                    .filter(|&l| !self.stream.waiting[l].is_empty())
                    .min_by(|&a, &b| {
                        self.stream.waiting[a][0]
                            .time_s
                            .total_cmp(&self.stream.waiting[b][0].time_s)
                    });
                lane.map(|l| (l, self.stream.waiting[l].remove(0)))
            };
            match pick {
                Some((lane, a)) => self.new_car(slot, a, lane),
                None => break,
            }
        }
    }

    /// A lane whose vehicles have all entered the zone (or left) takes the first waiting one
    /// as its front: placed standing at the hold line, or a car's spacing behind the last
    /// vehicle that entered from the lane if that one is not far enough in yet.
    fn place_fronts(&mut self) {
        for lane in 0..self.queues.len() {
            let on_lane = || {
                self.slots
                    .iter()
                    .flatten()
                    .filter(move |c| c.lane == lane && c.stage != Stage::Waiting && !c.done)
            };
            if on_lane().any(|c| !c.entered) {
                continue;
            }
            let last_in_s = on_lane()
                .map(|c| c.sim.route_s_m(&self.x))
                .fold(f64::INFINITY, f64::min);
            let Some(slot) = self.queues[lane].pop_front() else {
                continue;
            };
            let behind = QUEUE_HEAD_M.max(self.spacing_m() - last_in_s);
            let Some(c) = self.slots[slot].as_mut() else {
                continue;
            };
            let path = &self.x.routes[c.sim.route].path;
            let h = path.heading_at(0.0);
            let p = path.point_at(-behind);
            c.sim.state.x_m = p.x;
            c.sim.state.y_m = p.y;
            c.sim.state.heading_rad = h;
            c.sim.state.speed_mps = 0.0;
            c.stage = Stage::Front;
        }
    }

    /// A front vehicle the daemon has decided for drives from here on, from where it stands
    /// and at the speed it creeps (a report may not jump).
    fn start_decided(&mut self) {
        for c in self.slots.iter_mut().flatten() {
            if c.stage == Stage::Front && c.held.is_some() {
                c.stage = Stage::Driving;
                c.waiting_at_head_since_s = None;
            }
        }
    }

    /// A front vehicle not yet decided for creeps up to the hold line, or to a car's spacing
    /// behind the last vehicle that entered from its lane (it may still be crawling just inside
    /// the edge): it never goes past the hold line on its own.
    fn creep_fronts(&mut self, dt_s: f64) {
        let spacing = self.spacing_m();
        for slot in 0..self.slots.len() {
            let Some(c) = self.slots[slot].as_ref() else {
                continue;
            };
            if c.stage != Stage::Front || c.done {
                continue;
            }
            let lane = c.lane;
            let last_in_s = self
                .slots
                .iter()
                .flatten()
                .filter(|o| o.lane == lane && o.stage == Stage::Driving && !o.done)
                .map(|o| o.sim.route_s_m(&self.x))
                .fold(f64::INFINITY, f64::min);
            let target = QUEUE_HEAD_M.max(spacing - last_in_s);
            let x = &self.x;
            let Some(c) = self.slots[slot].as_mut() else {
                continue;
            };
            let behind = -c.sim.route_s_m(x);
            // Speeds change as a car's can (the daemon checks reports against physics):
            // gather speed at QUEUE_ACCEL_MPS2 and brake as hard to stop at the place.
            let room = (behind - target).max(0.0);
            let v = QUEUE_CREEP_MPS
                .min(c.sim.state.speed_mps + QUEUE_ACCEL_MPS2 * dt_s)
                .min((2.0 * QUEUE_ACCEL_MPS2 * room).sqrt());
            let moved = (v * dt_s).min(room);
            let p = x.routes[c.sim.route].path.point_at(moved - behind);
            c.sim.state.x_m = p.x;
            c.sim.state.y_m = p.y;
            c.sim.state.speed_mps = if dt_s > 0.0 { moved / dt_s } else { 0.0 };
        }
    }

    /// A front vehicle at the hold line that the daemon has not decided for within
    /// `UNADMITTED_LEAVE_S` (it refuses the vehicle: a full table, say) leaves instead of
    /// blocking its lane for ever: the client says goodbye and the slot takes the next arrival.
    fn leave_unadmitted(&mut self, t_s: f64) {
        let x = &self.x;
        for c in self.slots.iter_mut().flatten() {
            if c.stage != Stage::Front || c.done {
                continue;
            }
            if -c.sim.route_s_m(x) > QUEUE_HEAD_M + 1e-6 {
                c.waiting_at_head_since_s = None;
                continue;
            }
            let since = *c.waiting_at_head_since_s.get_or_insert(t_s);
            if t_s - since >= UNADMITTED_LEAVE_S {
                c.done = true;
                self.left_unadmitted += 1;
            }
        }
    }

    /// Front vehicles that left because the daemon never decided for them.
    pub fn left_unadmitted(&self) -> u64 {
        self.left_unadmitted
    }

    /// The driving vehicles apply their decisions, or the expiry rule (before the edge: a stop
    /// at the hold line if they can brake there), move, enter and finish.
    fn drive(&mut self, dt_s: f64, now_s: f64) {
        let (x, rule, v_max) = (&self.x, self.rule, self.speed_max_mps);
        for c in self.slots.iter_mut().flatten() {
            if c.stage != Stage::Driving || c.done {
                continue;
            }
            let valid = c.held.as_ref().is_some_and(|d| now_s <= d.valid_until_s);
            if !valid && !c.expired {
                self.expiry_rule_applied += 1;
            }
            c.expired = !valid;
            let hold = if valid || c.entered {
                None
            } else {
                let room = -QUEUE_HEAD_M - c.sim.route_s_m(x);
                hold_accel_mps2(c.sim.state.speed_mps, room, rule.brake_max_mps2)
            };
            match hold {
                Some(a) => {
                    c.sim.accel_mps2 = a;
                    c.sim.steer_rad = c.sim.lane_keeping_steer(x);
                }
                None => c.sim.control(now_s, c.held.as_ref(), x, &rule),
            }
            c.sim.advance(dt_s, v_max);
            let s = c.sim.route_s_m(x);
            if !c.entered && s >= 0.0 {
                c.entered = true;
                self.entered += 1;
            }
            if s >= x.routes[c.sim.route].path.length_m {
                c.done = true;
                self.completed += 1;
            }
        }
    }

    fn check_collisions(&mut self) {
        let placed: Vec<&Car> = self
            .slots
            .iter()
            .flatten()
            .filter(|c| c.stage != Stage::Waiting && !c.done)
            .collect();
        let (len, wid) = (self.params.length_m, self.params.width_m);
        let mut hits = Vec::new();
        for i in 0..placed.len() {
            for j in i + 1..placed.len() {
                let (a, b) = (&placed[i].sim, &placed[j].sim);
                if a.position().dist(b.position()) >= len + wid {
                    continue;
                }
                if rects_overlap(a.footprint(), b.footprint()) {
                    let key = if a.id < b.id {
                        (a.id.clone(), b.id.clone())
                    } else {
                        (b.id.clone(), a.id.clone())
                    };
                    hits.push(key);
                }
            }
        }
        for key in hits {
            if self.collided.insert(key.clone()) {
                tracing::warn!(a = %key.0, b = %key.1, t_s = self.t_s, "collision between simulated vehicles");
                self.collisions += 1;
            }
        }
    }
}

/// Before the edge without a valid decision: the braking that stops a vehicle at `speed_mps`
/// within `room_m` (to the hold line), if it needs at most `brake_mps2`; otherwise `None`, and
/// the protocol's expiry rule applies as inside the zone. Standing, it stays.
fn hold_accel_mps2(speed_mps: f64, room_m: f64, brake_mps2: f64) -> Option<f64> {
    if speed_mps <= 0.0 {
        return Some(0.0);
    }
    if room_m <= 0.01 {
        return None;
    }
    let need = speed_mps * speed_mps / (2.0 * room_m);
    (need <= brake_mps2).then_some(-need.max(STOP_BRAKE_MIN_MPS2))
}
