//! The shared world of a load run: one slot per client, each holding the vehicle that client
//! currently is. Vehicles come from the simulator's `ArrivalStream` (Poisson per approach lane
//! with `--demand-vph`, otherwise drawn as soon as a client is free), wait on their approach
//! lane until the entry is clear (the simulator's rule), then drive with `SimVehicle` under the
//! decisions their client received (or the expiry rule), and are done at the far edge.
//!
//! A queued vehicle stands stopped behind the decision-zone edge, one car length and a gap per
//! place in the queue, along the entry's heading; when the queue moves up it creeps forward at
//! most `QUEUE_CREEP_MPS`, so its reports never jump. One task steps the whole world every few
//! milliseconds of wall time, so collisions (footprint overlap, `rects_overlap`) are checked
//! among all vehicles at one instant.

use crate::engine::geometry::Vec2;
use crate::engine::vehicle_model::VehicleParams;
use crate::engine::{Intersection, VehicleReport};
use crate::sim::measures::rects_overlap;
use crate::sim::scenario::{Arrival, ArrivalStream};
use crate::traffic::{ExpiryRule, HeldDecision, SimVehicle};
use std::collections::{BTreeSet, VecDeque};

/// Gap between queued vehicles (m).
const QUEUE_GAP_M: f64 = 1.5;
/// Distance of the head of a queue behind the decision-zone edge (m).
const QUEUE_HEAD_M: f64 = 1.0;
/// How fast a queued car gathers speed as the queue moves up (m/s²).
const QUEUE_ACCEL_MPS2: f64 = 2.0;
/// How long a queue head waits for the daemon's first decision before it leaves (s).
const UNADMITTED_LEAVE_S: f64 = 2.0;
/// Fastest a queued vehicle moves up (m/s).
const QUEUE_CREEP_MPS: f64 = 3.0;

/// One vehicle of the run.
#[derive(Debug, Clone)]
pub struct Car {
    pub sim: SimVehicle,
    pub lane: usize,
    /// Distance behind the entry while queued; `None` once in the decision zone.
    pub queued_behind_m: Option<f64>,
    pub held: Option<HeldDecision>,
    /// Seq of the last report built.
    pub seq: u64,
    /// Past the far edge: the client says goodbye and frees the slot.
    pub done: bool,
    expired: bool,
    /// Since when it has stood at the head of its queue without a decision.
    waiting_at_head_since_s: Option<f64>,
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
    /// Per lane, the queued slots, head first.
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

    /// The next report of the slot's vehicle `id`, or `None` if it is done (or not `id`).
    pub fn report(&mut self, slot: usize, id: &str) -> Option<Outgoing> {
        let c = self.slots[slot].as_mut().filter(|c| c.sim.id == id)?;
        if c.done {
            return None;
        }
        c.seq += 1;
        Some(Outgoing {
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

    /// Arrivals that came but found no free client.
    pub fn arrivals_unserved(&self) -> u64 {
        self.stream.waiting.iter().map(|w| w.len() as u64).sum()
    }

    fn entry_pose(&self, route: usize, behind_m: f64) -> (Vec2, f64) {
        let path = &self.x.routes[route].path;
        let h = path.heading_at(0.0);
        let p = path
            .point_at(0.0)
            .minus(Vec2::from_heading(h).scale(behind_m));
        (p, h)
    }

    fn new_car(&mut self, slot: usize, a: Arrival, lane: usize) {
        let id = format!("{}{}", self.id_prefix, a.id);
        let mut sim = SimVehicle::on_route(id, &self.x, a.route, 0.0, 0.0, a.kappa, self.params);
        // At its place in the queue, or a car's spacing behind the last queued car if that one
        // has not moved up yet.
        let last_behind = self.queues[lane]
            .back()
            .and_then(|&s| self.slots[s].as_ref())
            .and_then(|c| c.queued_behind_m);
        let behind = (QUEUE_HEAD_M + self.queues[lane].len() as f64 * self.spacing_m())
            .max(last_behind.map_or(0.0, |b| b + self.spacing_m()));
        let (p, h) = self.entry_pose(a.route, behind);
        sim.state.x_m = p.x;
        sim.state.y_m = p.y;
        sim.state.heading_rad = h;
        self.queues[lane].push_back(slot);
        self.slots[slot] = Some(Car {
            sim,
            lane,
            queued_behind_m: Some(behind),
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
        self.move_queues(dt);
        self.enter(t_s);
        let (x, rule, v_max) = (&self.x, self.rule, self.speed_max_mps);
        for c in self.slots.iter_mut().flatten() {
            if c.queued_behind_m.is_some() || c.done {
                continue;
            }
            let valid = c.held.as_ref().is_some_and(|d| now_s <= d.valid_until_s);
            if !valid && c.held.is_some() && !c.expired {
                self.expiry_rule_applied += 1;
            }
            c.expired = !valid && c.held.is_some();
            c.sim.control(now_s, c.held.as_ref(), x, &rule);
            c.sim.advance(dt, v_max);
            if c.sim.route_s_m(x) >= x.routes[c.sim.route].path.length_m {
                c.done = true;
                self.completed += 1;
            }
        }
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

    fn move_queues(&mut self, dt_s: f64) {
        let spacing = self.spacing_m();
        for lane in 0..self.queues.len() {
            // The head keeps a car's spacing behind the last vehicle that entered from this
            // lane (it may still be crawling just inside the edge): two cars never overlap.
            let last_in_s = self
                .slots
                .iter()
                .flatten()
                .filter(|c| c.lane == lane && c.queued_behind_m.is_none() && !c.done)
                .map(|c| c.sim.route_s_m(&self.x))
                .fold(f64::INFINITY, f64::min);
            let head_m = QUEUE_HEAD_M.max(spacing - last_in_s);
            for (k, &slot) in self.queues[lane].iter().enumerate() {
                let target = head_m + k as f64 * spacing;
                let Some(c) = self.slots[slot].as_mut() else {
                    continue;
                };
                let Some(behind) = c.queued_behind_m else {
                    continue;
                };
                // Speeds change as a car's can (the daemon checks reports against physics):
                // gather speed at QUEUE_ACCEL_MPS2 and brake as hard to stop at the place.
                let room = (behind - target).max(0.0);
                let v = QUEUE_CREEP_MPS
                    .min(c.sim.state.speed_mps + QUEUE_ACCEL_MPS2 * dt_s)
                    .min((2.0 * QUEUE_ACCEL_MPS2 * room).sqrt());
                let moved = (v * dt_s).min(room);
                let now = behind - moved;
                let path = &self.x.routes[c.sim.route].path;
                let h = path.heading_at(0.0);
                let p = path.point_at(0.0).minus(Vec2::from_heading(h).scale(now));
                c.queued_behind_m = Some(now);
                c.sim.state.x_m = p.x;
                c.sim.state.y_m = p.y;
                c.sim.state.heading_rad = h;
                c.sim.state.speed_mps = if dt_s > 0.0 { moved / dt_s } else { 0.0 };
            }
        }
    }

    /// The head of each queue enters when the entry is clear (as in `sim::run`): the last
    /// vehicle in the zone on its lane is far enough in, and the daemon knows the head.
    fn enter(&mut self, t_s: f64) {
        for lane in 0..self.queues.len() {
            let Some(&head) = self.queues[lane].front() else {
                continue;
            };
            if self.leaves_unadmitted(head, t_s) {
                continue;
            }
            // The head enters once it is at the front and the daemon has decided for it at
            // least once: a vehicle the daemon refuses (a full table, say) waits here instead of
            // driving into the zone undecided, unseen by everyone else.
            let ready = self.slots[head].as_ref().is_some_and(|c| {
                c.held.is_some() && c.queued_behind_m.is_some_and(|b| b <= QUEUE_HEAD_M + 1e-6)
            });
            if !ready {
                continue;
            }
            let last = self
                .slots
                .iter()
                .flatten()
                .filter(|c| c.lane == lane && c.queued_behind_m.is_none() && !c.done)
                .map(|c| (c.sim.route_s_m(&self.x), c.sim.state.speed_mps))
                .min_by(|a, b| a.0.total_cmp(&b.0));
            let entry_speed = self.stream_entry_speed();
            let clear =
                last.is_none_or(|(s, _)| s >= self.params.length_m + 1.5 * entry_speed + 2.0);
            if !clear {
                continue;
            }
            self.queues[lane].pop_front();
            let Some(c) = self.slots[head].as_mut() else {
                continue;
            };
            // It goes on at the speed it had in the queue: a report may not jump in speed.
            let speed = c.sim.state.speed_mps;
            let sim = SimVehicle::on_route(
                c.sim.id.clone(),
                &self.x,
                c.sim.route,
                0.0,
                speed,
                c.sim.kappa,
                self.params,
            );
            c.sim = sim;
            c.queued_behind_m = None;
            self.entered += 1;
        }
    }

    /// A queue head the daemon has not decided for within `UNADMITTED_LEAVE_S` (it refuses the
    /// vehicle: a full table, say) leaves instead of blocking its lane for ever: the client says
    /// goodbye and the slot takes the next arrival.
    fn leaves_unadmitted(&mut self, head: usize, t_s: f64) -> bool {
        let Some(c) = self.slots[head].as_mut() else {
            return false;
        };
        let at_front = c.queued_behind_m.is_some_and(|b| b <= QUEUE_HEAD_M + 1e-6);
        if !at_front || c.held.is_some() || c.done {
            c.waiting_at_head_since_s = None;
            return false;
        }
        let since = *c.waiting_at_head_since_s.get_or_insert(t_s);
        if t_s - since < UNADMITTED_LEAVE_S {
            return false;
        }
        c.done = true;
        self.left_unadmitted += 1;
        true
    }

    /// Queue heads that left because the daemon never decided for them.
    pub fn left_unadmitted(&self) -> u64 {
        self.left_unadmitted
    }

    fn stream_entry_speed(&self) -> f64 {
        self.stream.entry_speed_mps()
    }

    fn check_collisions(&mut self) {
        let driving: Vec<&Car> = self
            .slots
            .iter()
            .flatten()
            .filter(|c| c.queued_behind_m.is_none() && !c.done)
            .collect();
        let (len, wid) = (self.params.length_m, self.params.width_m);
        let mut hits = Vec::new();
        for i in 0..driving.len() {
            for j in i + 1..driving.len() {
                let (a, b) = (&driving[i].sim, &driving[j].sim);
                if a.position().dist(b.position()) >= len + wid {
                    continue;
                }
                if rects_overlap(
                    (a.position(), a.state.heading_rad, len, wid),
                    (b.position(), b.state.heading_rad, len, wid),
                ) {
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
