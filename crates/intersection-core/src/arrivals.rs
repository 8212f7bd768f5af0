//! Vehicles that arrive: when, on which route, how fast, with which κ, and how each treats its
//! decisions; seeded Poisson arrivals per approach lane (`ArrivalStream`). The demand the
//! simulator and the load generator both drive (the same seed gives both the same vehicles),
//! kept at the crate root so that neither imports the other.

use crate::engine::Intersection;
use crate::traffic::SplitMix64;

/// How a simulated vehicle treats its decisions (the adversarial cases).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Behaviour {
    /// Applies its decisions and the expiry rule.
    Compliant,
    /// Drives on at constant speed whatever it is told (reports truthfully).
    IgnoresDecisions,
    /// Stops reporting and receiving at this time (s) and follows the expiry rule.
    SilentAt(f64),
    /// Once inside the conflict zone, brakes to a stop and stays for this long (s).
    StopsInConflictZone(f64),
}

/// A vehicle that enters the simulation.
#[derive(Debug, Clone, PartialEq)]
pub struct Arrival {
    pub time_s: f64,
    pub id: String,
    pub route: usize,
    /// Arc length at which it appears (0 = the decision-zone edge).
    pub s_m: f64,
    pub speed_mps: f64,
    pub kappa: f64,
    pub behaviour: Behaviour,
}

/// Parameters of random traffic.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RandomTraffic {
    /// Demand per approach lane (vehicles per hour).
    pub demand_vph: f64,
    pub seed: u64,
    /// κ is drawn uniformly from [−spread, spread].
    pub kappa_spread: f64,
    /// Entry speed.
    pub entry_speed_mps: f64,
}

/// The incoming lane of each route (by route index): lanes are (entry arm, lane) pairs,
/// numbered in the order the routes first name them, the numbering `ArrivalStream` uses.
pub fn incoming_lanes(x: &Intersection) -> Vec<usize> {
    let mut lanes: Vec<(u8, u32)> = Vec::new();
    x.routes
        .iter()
        .map(|r| {
            let key = (r.entry_arm, r.lane);
            lanes.iter().position(|k| *k == key).unwrap_or_else(|| {
                lanes.push(key);
                lanes.len() - 1
            })
        })
        .collect()
}

/// Poisson arrival times per incoming lane and the routes the arrivals take.
pub struct ArrivalStream {
    rng: SplitMix64,
    /// Per incoming lane: the routes starting on it and the next arrival time.
    lanes: Vec<(Vec<usize>, f64)>,
    /// Vehicles that arrived but could not enter yet (the entry was not clear), per lane.
    pub waiting: Vec<Vec<Arrival>>,
    traffic: RandomTraffic,
    count: u64,
}

impl ArrivalStream {
    /// The stream of `traffic`'s seeded arrivals on every incoming lane of `x`, none arrived yet.
    pub fn new(x: &Intersection, traffic: RandomTraffic) -> ArrivalStream {
        let lane_of = incoming_lanes(x);
        let n = lane_of.iter().max().map_or(0, |m| m + 1);
        let mut routes: Vec<Vec<usize>> = vec![Vec::new(); n];
        for (i, &l) in lane_of.iter().enumerate() {
            routes[l].push(i);
        }
        let mut rng = SplitMix64::new(traffic.seed ^ 0x0005_EED0_FA11);
        let mean = 3600.0 / traffic.demand_vph.max(1e-9);
        let lanes: Vec<(Vec<usize>, f64)> = routes
            .into_iter()
            .map(|r| {
                let t = -mean * (1.0 - rng.uniform(0.0, 1.0)).ln();
                (r, t)
            })
            .collect();
        let n = lanes.len();
        ArrivalStream {
            rng,
            lanes,
            waiting: vec![Vec::new(); n],
            traffic,
            count: 0,
        }
    }

    /// The vehicles that arrive in (.., now_s], appended to each lane's waiting list.
    pub fn arrive(&mut self, now_s: f64) {
        let mean = 3600.0 / self.traffic.demand_vph.max(1e-9);
        for lane in 0..self.lanes.len() {
            while self.lanes[lane].1 <= now_s {
                let a = self.draw(lane, self.lanes[lane].1);
                self.waiting[lane].push(a);
                self.lanes[lane].1 += -mean * (1.0 - self.rng.uniform(0.0, 1.0)).ln();
            }
        }
    }

    /// One vehicle arriving on `lane` at `time_s`: its route (one of the lane's, at random), κ
    /// and entry speed. `arrive` draws every Poisson arrival with it; the load generator also
    /// draws from it directly when it runs saturated (no `--demand-vph`).
    pub fn draw(&mut self, lane: usize, time_s: f64) -> Arrival {
        let routes = &self.lanes[lane].0;
        let route = routes[(self.rng.next_u64() % routes.len() as u64) as usize];
        let spread = self.traffic.kappa_spread;
        let kappa = self.rng.uniform(-spread, spread);
        self.count += 1;
        Arrival {
            time_s,
            id: random_id(self.count),
            route,
            s_m: 0.0,
            speed_mps: self.traffic.entry_speed_mps,
            kappa,
            behaviour: Behaviour::Compliant,
        }
    }

    /// Number of incoming lanes.
    pub fn lanes(&self) -> usize {
        self.lanes.len()
    }

    /// The speed at which arrivals enter.
    pub fn entry_speed_mps(&self) -> f64 {
        self.traffic.entry_speed_mps
    }

    /// Incoming lane index of a route.
    pub fn lane_of(&self, route: usize) -> usize {
        self.lanes
            .iter()
            .position(|(r, _)| r.contains(&route))
            .expect("every route starts on a lane")
    }
}

/// The most demand per approach lane (veh/h) that random traffic, the signal's design demand
/// and the load generator take.
pub const DEMAND_MAX_VPH: f64 = 10_000.0;

/// The name of the `count`-th vehicle of random traffic.
fn random_id(count: u64) -> String {
    format!("R{count:05}")
}

/// Whether `id` is a name random traffic gives its vehicles (`R00001`, `R00002`, …): what
/// `random_id` writes, for some count from 1 on.
pub fn is_random_id(id: &str) -> bool {
    id.strip_prefix('R').is_some_and(|n| {
        n.len() >= 5
            && n.bytes().all(|b| b.is_ascii_digit())
            && n.parse::<u64>().is_ok_and(|k| k >= 1 && random_id(k) == id)
    })
}
