//! Configuration: one typed tree for every tunable of the engine (and, later, the daemon), with
//! `config/default.toml` compiled in as the single source of defaults.
//!
//! A user's file is merged key by key over the embedded default, so it only needs the keys it
//! changes. Unknown keys, wrong types and out-of-range values are errors that name the key.

use serde::{Deserialize, Serialize};
use std::fmt;

/// The embedded default configuration, `config/default.toml`.
pub const DEFAULT_TOML: &str = include_str!("../../../config/default.toml");

/// Why a configuration was refused.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The text is not valid TOML.
    #[error("invalid TOML: {0}")]
    Syntax(String),
    /// A key that the configuration does not have.
    #[error("unknown key `{key}`")]
    UnknownKey { key: String },
    /// A key whose value has the wrong type.
    #[error("key `{key}`: expected {expected}, found {found}")]
    WrongType {
        key: String,
        expected: &'static str,
        found: &'static str,
    },
    /// A value the typed tree cannot take (for example an unknown mode name), with the key
    /// where it can be found.
    #[error("{0}")]
    Invalid(String),
    /// A value outside its allowed range.
    #[error("key `{key}` = {value}: {expected}")]
    OutOfRange {
        key: &'static str,
        value: String,
        expected: String,
    },
    /// The geometry the configuration describes cannot be driven within the limits.
    #[error("geometry: {0}")]
    Geometry(String),
    /// An `RSU_…` environment variable that names no key or cannot take its key's type.
    #[error("environment variable {var}: {reason}")]
    Env { var: String, reason: String },
}

/// The whole configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    pub intersection: IntersectionConfig,
    pub vehicle: VehicleConfig,
    pub limits: LimitsConfig,
    pub risk: RiskConfig,
    pub cost: CostConfig,
    pub game: GameConfig,
    pub safety: SafetyConfig,
    pub schedule: ScheduleConfig,
    pub signal: SignalConfig,
    pub tick: TickConfig,
    pub server: ServerConfig,
    pub recorder: RecorderConfig,
}

/// Speed profiles that meet conflict-area time slots (`engine::schedule`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScheduleConfig {
    pub comfort_accel_mps2: f64,
    pub comfort_brake_mps2: f64,
    pub game_slots: bool,
    pub give_way_in_zone: bool,
    /// The most places, from the front of the order, the coalition's look-ahead chooses
    /// (`engine::order`); the rest follow the claim's way. 0: the claim order in every mode.
    pub lookahead_places: u32,
    /// Slot timings the coalition's look-ahead may evaluate in one tick: a deterministic solver
    /// budget (no clock in the engine). When the next place would exceed it, the look-ahead
    /// stops and the rest of the order is the claim's.
    pub lookahead_budget: u32,
    /// How the coalition's look-ahead weighs each vehicle's lost time in its plan cost.
    pub order_time_weight: OrderTimeWeight,
}

/// The weight of a vehicle's lost time in the order planner's plan cost
/// (`schedule.order_time_weight`; docs/MODEL.md §8.8).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum OrderTimeWeight {
    /// Its efficiency weight k_e(κ), the game's own (the default): at κ = 0.8 a vehicle's
    /// second counts five times one at κ = −0.8.
    Efficiency,
    /// ½ = k_e(0) for every vehicle: every vehicle's second counts alike (an analysis setting).
    Equal,
}

/// The fixed-time traffic light of mode `signal` (`engine::signal`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SignalConfig {
    pub design_demand_vph: f64,
    pub saturation_flow_vph: f64,
    pub startup_lost_s: f64,
    pub yellow_s: f64,
    pub yellow_used_s: f64,
    pub all_red_s: f64,
    pub min_green_s: f64,
    pub min_cycle_s: f64,
    pub max_cycle_s: f64,
}

/// Layout of the intersection (docs/MODEL.md §2).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IntersectionConfig {
    pub lanes_per_arm: u32,
    pub lane_width_m: f64,
    pub decision_zone_radius_m: f64,
    pub turn_radius_margin_m: f64,
    pub conflict_area_margin_m: f64,
    pub movements: Vec<Vec<Movement>>,
}

/// A movement through the intersection.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Movement {
    /// A left turn (crosses the opposing straight traffic).
    Left,
    /// Straight through.
    Straight,
    /// A right turn.
    Right,
}

impl Movement {
    /// The name used in route ids.
    pub fn as_str(self) -> &'static str {
        match self {
            Movement::Left => "left",
            Movement::Straight => "straight",
            Movement::Right => "right",
        }
    }
}

/// Default vehicle parameters (docs/MODEL.md §3).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VehicleConfig {
    pub front_axle_m: f64,
    pub rear_axle_m: f64,
    pub length_m: f64,
    pub width_m: f64,
    pub tyre_road_mu: f64,
}

/// Constraint bounds (Table I).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LimitsConfig {
    pub ttc_min_s: f64,
    pub lateral_error_max_m: f64,
    pub heading_error_max_deg: f64,
    pub speed_max_mps: f64,
    pub jerk_max_mps3: f64,
    pub accel_max_mps2: f64,
    pub steer_max_deg: f64,
}

/// Gravity used by the side-slip bound.
pub const GRAVITY_MPS2: f64 = 9.81;

impl LimitsConfig {
    /// The largest steering angle allowed by both the steering limit and the side-slip bound
    /// |β| ≤ atan(0.02·μ·g) with β = atan(l_r/l · tan δ).
    pub fn steer_limit_rad(&self, vehicle: &VehicleConfig) -> f64 {
        let beta_max = (0.02 * vehicle.tyre_road_mu * GRAVITY_MPS2).atan();
        let wheelbase = vehicle.front_axle_m + vehicle.rear_axle_m;
        let slip_steer = (beta_max.tan() * wheelbase / vehicle.rear_axle_m).atan();
        self.steer_max_deg.to_radians().min(slip_steer)
    }

    /// Checks the constraints every decision keeps.
    fn validate(&self) -> Result<(), ConfigError> {
        check_f("limits.ttc_min_s", self.ttc_min_s, 0.1, 10.0)?;
        check_f(
            "limits.lateral_error_max_m",
            self.lateral_error_max_m,
            0.01,
            2.0,
        )?;
        check_f(
            "limits.heading_error_max_deg",
            self.heading_error_max_deg,
            0.1,
            30.0,
        )?;
        check_f("limits.speed_max_mps", self.speed_max_mps, 1.0, 40.0)?;
        check_f("limits.jerk_max_mps3", self.jerk_max_mps3, 0.1, 50.0)?;
        check_f("limits.accel_max_mps2", self.accel_max_mps2, 0.5, 15.0)?;
        check_f("limits.steer_max_deg", self.steer_max_deg, 1.0, 45.0)?;
        Ok(())
    }
}

/// Risk field and weight gates (docs/MODEL.md §4).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RiskConfig {
    pub height_coefficient: f64,
    pub prediction_time_s: f64,
    pub widening_slope: f64,
    pub widening_steer_gain_per_rad: f64,
    pub gamma_safe: f64,
    pub weight_on: f64,
    pub sample_period_s: f64,
    pub gate_enabled: bool,
}

/// Cost terms (docs/MODEL.md §5).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CostConfig {
    pub horizon_s: f64,
    /// How far ahead the lane-keeping term and limits predict the lateral and yaw error under
    /// the decision's steering (docs/MODEL.md §5): shorter than `horizon_s`, or the best
    /// constant steer matches the path's heading a second ahead and cuts every turn.
    pub lane_keeping_horizon_s: f64,
    pub lateral_xi_s2: f64,
    pub lane_keeping_lateral_weight: f64,
    pub lane_keeping_heading_weight: f64,
    pub longitudinal_scale: f64,
    pub lateral_scale: f64,
    pub lane_keeping_scale: f64,
    pub efficiency_scale: f64,
    pub effort_weight: f64,
    pub speed_floor_mps: f64,
}

/// Control mode: one of the game's three modes (docs/MODEL.md §6), or a baseline policy that shares
/// the vehicle model, the geometry, the protocol and the supervisor with them
/// (docs/BASELINES.md).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum GameMode {
    /// Participation from aggressiveness, p = exp(−π κ²).
    Fuzzy,
    /// Every vehicle for itself, p ≡ 0.
    Noncooperative,
    /// The grand coalition, p ≡ 1.
    Grand,
    /// Baseline: first-come-first-served reservations of conflict-area time slots (AIM style).
    Fcfs,
    /// Baseline: a fixed-time traffic light (split phasing, Webster-timed, `[signal]`).
    Signal,
}

impl GameMode {
    /// The game's modes, in the order the paper's tables list them.
    pub const ALL: [GameMode; 3] = [GameMode::Noncooperative, GameMode::Fuzzy, GameMode::Grand];
    /// Every control mode: the game's three and the two baselines (`rsu compare`).
    pub const CONTROLS: [GameMode; 5] = [
        GameMode::Fuzzy,
        GameMode::Noncooperative,
        GameMode::Grand,
        GameMode::Fcfs,
        GameMode::Signal,
    ];

    /// Whether the mode solves the coalitional game (the baselines do not).
    pub fn is_game(self) -> bool {
        matches!(
            self,
            GameMode::Fuzzy | GameMode::Noncooperative | GameMode::Grand
        )
    }

    /// The mode's name as written in config and on the wire.
    pub fn as_str(self) -> &'static str {
        match self {
            GameMode::Fuzzy => "fuzzy",
            GameMode::Noncooperative => "noncooperative",
            GameMode::Grand => "grand",
            GameMode::Fcfs => "fcfs",
            GameMode::Signal => "signal",
        }
    }
}

impl fmt::Display for GameMode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::str::FromStr for GameMode {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "fuzzy" => Ok(GameMode::Fuzzy),
            "noncooperative" => Ok(GameMode::Noncooperative),
            "grand" => Ok(GameMode::Grand),
            "fcfs" => Ok(GameMode::Fcfs),
            "signal" => Ok(GameMode::Signal),
            other => Err(format!(
                "unknown mode `{other}` (expected fuzzy, noncooperative, grand, fcfs or signal)"
            )),
        }
    }
}

/// What of another coalition member's cost a player's objective counts (`game.shared_costs`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SharedCosts {
    /// Its whole cost V^k, as in the paper.
    All,
    /// V^k without its efficiency term k_e·V_e (the default): a follower's V_e = (gap / v)²
    /// falls when its leader slows down, so counting it pays a coalition's leaders to hold
    /// their followers back (docs/MODEL.md §6.2, D35).
    Safety,
}

/// Which solver handles the QP subproblems.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum QpBackend {
    /// The exact dense active-set method of `engine::qp::dense`.
    Dense,
    /// Clarabel's interior-point method.
    Clarabel,
}

/// Solver settings of the game.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GameConfig {
    pub mode: GameMode,
    pub max_players: u32,
    pub max_sweeps: u32,
    pub tolerance: f64,
    pub max_sqp_iterations: u32,
    pub slack_penalty: f64,
    pub qp_backend: QpBackend,
    pub shared_costs: SharedCosts,
    pub feasibility_tolerance: f64,
    /// The share of a player's noncooperative safety violation that a coalition's solution may
    /// add before it counts as less safe for that player (on top of `feasibility_tolerance`;
    /// docs/MODEL.md §6.5).
    pub less_safe_relative_tolerance: f64,
    pub verification_tolerance: f64,
}

/// The safety layer's own commands (docs/MODEL.md §8).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SafetyConfig {
    pub enabled: bool,
    pub brake_mps2: f64,
    pub stop_margin_m: f64,
    pub response_time_s: f64,
    pub gap_min_s: f64,
    pub reorder_hysteresis_s: f64,
    pub aggressiveness_priority_s: f64,
    pub max_overtaken: u32,
    pub cz_min_speed_mps: f64,
    pub in_zone_stop_margin_m: f64,
    pub rss_accel_max_mps2: f64,
    pub rss_brake_min_mps2: f64,
    pub rss_brake_max_mps2: f64,
    pub noncompliance_tolerance_mps2: f64,
    pub noncompliance_ticks: u32,
    pub standstill_gap_m: f64,
    pub ttc_min_s: f64,
}

/// Tick timing (docs/MODEL.md §7).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TickConfig {
    pub max_vehicles: u32,
    pub period_ms: u32,
    pub stale_after_ms: u32,
    pub drop_after_ms: u32,
    pub ghost_keep_ms: u32,
    pub decision_validity_ticks: u32,
}

impl TickConfig {
    /// The tick period in seconds.
    pub fn period_s(&self) -> f64 {
        f64::from(self.period_ms) / 1000.0
    }

    /// Checks the tick and the vehicle table's timeouts.
    fn validate(&self) -> Result<(), ConfigError> {
        check_u("tick.max_vehicles", self.max_vehicles, 1, 100_000)?;
        check_u("tick.period_ms", self.period_ms, 10, 2000)?;
        check_u("tick.stale_after_ms", self.stale_after_ms, 10, 60_000)?;
        check_u("tick.drop_after_ms", self.drop_after_ms, 10, 600_000)?;
        check_u("tick.ghost_keep_ms", self.ghost_keep_ms, 0, 86_400_000)?;
        check_u(
            "tick.decision_validity_ticks",
            self.decision_validity_ticks,
            1,
            100,
        )?;
        if self.drop_after_ms < self.stale_after_ms {
            return Err(ConfigError::OutOfRange {
                key: "tick.drop_after_ms",
                value: self.drop_after_ms.to_string(),
                expected: format!("at least tick.stale_after_ms ({})", self.stale_after_ms),
            });
        }
        Ok(())
    }
}

impl Default for Config {
    fn default() -> Self {
        Config::from_toml_str("").expect("the embedded default configuration is valid")
    }
}

impl Config {
    /// Parses a configuration text, merged over the embedded default, and validates it.
    pub fn from_toml_str(text: &str) -> Result<Config, ConfigError> {
        let mut base: toml::Table = DEFAULT_TOML
            .parse()
            .map_err(|e: toml::de::Error| ConfigError::Syntax(format!("embedded default: {e}")))?;
        let user: toml::Table = text
            .parse()
            .map_err(|e: toml::de::Error| syntax_error(text, &e))?;
        merge(&mut base, user.clone(), "")?;
        let config: Config =
            toml::Value::Table(base)
                .try_into()
                .map_err(|e: toml::de::Error| {
                    let message = e.message().trim();
                    ConfigError::Invalid(match culprit(&user) {
                        Some(key) => format!("key '{key}': {message}"),
                        None => format!("invalid value: {message}"),
                    })
                })?;
        config.validate()?;
        Ok(config)
    }

    /// Checks every range; the first key out of range is the error.
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.intersection.validate()?;
        self.vehicle.validate()?;
        self.limits.validate()?;
        self.risk.validate()?;
        self.cost.validate()?;
        self.game.validate()?;
        self.safety.validate(&self.limits)?;
        self.schedule.validate()?;
        self.signal.validate()?;
        self.tick.validate()?;
        self.server.validate(&self.tick)?;
        self.recorder.validate()?;
        Ok(())
    }
}

impl IntersectionConfig {
    /// Checks the layout: lanes, widths, radii and the movements each lane allows.
    fn validate(&self) -> Result<(), ConfigError> {
        check_u("intersection.lanes_per_arm", self.lanes_per_arm, 1, 6)?;
        check_f("intersection.lane_width_m", self.lane_width_m, 2.0, 6.0)?;
        check_f(
            "intersection.decision_zone_radius_m",
            self.decision_zone_radius_m,
            10.0,
            500.0,
        )?;
        check_f(
            "intersection.turn_radius_margin_m",
            self.turn_radius_margin_m,
            0.0,
            20.0,
        )?;
        check_f(
            "intersection.conflict_area_margin_m",
            self.conflict_area_margin_m,
            0.0,
            10.0,
        )?;
        if self.movements.len() != self.lanes_per_arm as usize {
            return Err(ConfigError::OutOfRange {
                key: "intersection.movements",
                value: format!("{} lists", self.movements.len()),
                expected: format!(
                    "one list of movements per lane ({} lanes)",
                    self.lanes_per_arm
                ),
            });
        }
        if self.movements.iter().all(|m| m.is_empty()) {
            return Err(ConfigError::OutOfRange {
                key: "intersection.movements",
                value: "no movement".into(),
                expected: "at least one movement on some lane".into(),
            });
        }
        Ok(())
    }
}

impl VehicleConfig {
    /// Checks the body and the tyres.
    fn validate(&self) -> Result<(), ConfigError> {
        check_f("vehicle.front_axle_m", self.front_axle_m, 0.3, 5.0)?;
        check_f("vehicle.rear_axle_m", self.rear_axle_m, 0.3, 5.0)?;
        check_f("vehicle.length_m", self.length_m, 1.0, 20.0)?;
        check_f("vehicle.width_m", self.width_m, 0.5, 3.5)?;
        check_f("vehicle.tyre_road_mu", self.tyre_road_mu, 0.05, 1.5)?;
        Ok(())
    }
}

impl RiskConfig {
    /// Checks the risk field and its gate.
    fn validate(&self) -> Result<(), ConfigError> {
        check_f(
            "risk.height_coefficient",
            self.height_coefficient,
            1e-6,
            10.0,
        )?;
        check_f("risk.prediction_time_s", self.prediction_time_s, 0.5, 10.0)?;
        check_f("risk.widening_slope", self.widening_slope, 0.0, 1.0)?;
        check_f(
            "risk.widening_steer_gain_per_rad",
            self.widening_steer_gain_per_rad,
            0.0,
            20.0,
        )?;
        check_f("risk.gamma_safe", self.gamma_safe, 0.0, 1e3)?;
        check_f("risk.weight_on", self.weight_on, 0.0, 1e4)?;
        check_f("risk.sample_period_s", self.sample_period_s, 0.01, 2.0)?;
        Ok(())
    }
}

impl CostConfig {
    /// Checks the cost terms and their scales.
    fn validate(&self) -> Result<(), ConfigError> {
        check_f("cost.horizon_s", self.horizon_s, 0.1, 5.0)?;
        check_f(
            "cost.lane_keeping_horizon_s",
            self.lane_keeping_horizon_s,
            0.05,
            self.horizon_s,
        )?;
        check_f("cost.lateral_xi_s2", self.lateral_xi_s2, 1e-6, 10.0)?;
        check_f(
            "cost.lane_keeping_lateral_weight",
            self.lane_keeping_lateral_weight,
            0.0,
            1e4,
        )?;
        check_f(
            "cost.lane_keeping_heading_weight",
            self.lane_keeping_heading_weight,
            0.0,
            1e5,
        )?;
        check_f("cost.longitudinal_scale", self.longitudinal_scale, 0.0, 1e4)?;
        check_f("cost.lateral_scale", self.lateral_scale, 0.0, 1e4)?;
        check_f("cost.lane_keeping_scale", self.lane_keeping_scale, 0.0, 1e4)?;
        check_f("cost.efficiency_scale", self.efficiency_scale, 0.0, 1e4)?;
        check_f("cost.effort_weight", self.effort_weight, 0.0, 1e4)?;
        check_f("cost.speed_floor_mps", self.speed_floor_mps, 1e-3, 2.0)?;
        Ok(())
    }
}

impl GameConfig {
    /// Checks the game and its solver budget.
    fn validate(&self) -> Result<(), ConfigError> {
        check_u("game.max_players", self.max_players, 1, 256)?;
        check_u("game.max_sweeps", self.max_sweeps, 1, 1000)?;
        check_f("game.tolerance", self.tolerance, 1e-9, 1.0)?;
        check_u("game.max_sqp_iterations", self.max_sqp_iterations, 1, 100)?;
        check_f("game.slack_penalty", self.slack_penalty, 1.0, 1e8)?;
        check_f(
            "game.feasibility_tolerance",
            self.feasibility_tolerance,
            1e-9,
            1.0,
        )?;
        check_f(
            "game.less_safe_relative_tolerance",
            self.less_safe_relative_tolerance,
            0.0,
            1.0,
        )?;
        check_f(
            "game.verification_tolerance",
            self.verification_tolerance,
            0.0,
            1.0,
        )?;
        Ok(())
    }
}

impl SafetyConfig {
    /// Checks the supervisor; its hardest braking must stay within `limits`.
    fn validate(&self, limits: &LimitsConfig) -> Result<(), ConfigError> {
        check_f("safety.brake_mps2", self.brake_mps2, 0.5, 15.0)?;
        check_f("safety.stop_margin_m", self.stop_margin_m, 0.0, 20.0)?;
        check_f("safety.response_time_s", self.response_time_s, 0.0, 5.0)?;
        check_f("safety.gap_min_s", self.gap_min_s, 0.0, 10.0)?;
        check_u("safety.max_overtaken", self.max_overtaken, 0, 100)?;
        check_f(
            "safety.aggressiveness_priority_s",
            self.aggressiveness_priority_s,
            0.0,
            10.0,
        )?;
        check_f(
            "safety.reorder_hysteresis_s",
            self.reorder_hysteresis_s,
            0.0,
            10.0,
        )?;
        check_f("safety.cz_min_speed_mps", self.cz_min_speed_mps, 0.1, 10.0)?;
        check_f("safety.ttc_min_s", self.ttc_min_s, 0.0, 5.0)?;
        check_f(
            "safety.in_zone_stop_margin_m",
            self.in_zone_stop_margin_m,
            0.0,
            20.0,
        )?;
        check_f(
            "safety.rss_accel_max_mps2",
            self.rss_accel_max_mps2,
            0.0,
            15.0,
        )?;
        check_f(
            "safety.rss_brake_min_mps2",
            self.rss_brake_min_mps2,
            0.5,
            15.0,
        )?;
        check_f(
            "safety.rss_brake_max_mps2",
            self.rss_brake_max_mps2,
            0.5,
            15.0,
        )?;
        check_f(
            "safety.noncompliance_tolerance_mps2",
            self.noncompliance_tolerance_mps2,
            0.01,
            20.0,
        )?;
        check_u(
            "safety.noncompliance_ticks",
            self.noncompliance_ticks,
            1,
            1000,
        )?;
        if self.rss_brake_max_mps2 < self.rss_brake_min_mps2
            || self.rss_brake_max_mps2 < self.brake_mps2
        {
            return Err(ConfigError::OutOfRange {
                key: "safety.rss_brake_max_mps2",
                value: self.rss_brake_max_mps2.to_string(),
                expected: "at least safety.rss_brake_min_mps2 and safety.brake_mps2".into(),
            });
        }
        // The supervisor's hardest braking is a command like any other: it must stay within
        // the commanded-acceleration limit every decision promises (ARCHITECTURE.md).
        if self.rss_brake_max_mps2 > limits.accel_max_mps2 {
            return Err(ConfigError::OutOfRange {
                key: "safety.rss_brake_max_mps2",
                value: self.rss_brake_max_mps2.to_string(),
                expected: "at most limits.accel_max_mps2".into(),
            });
        }
        check_f("safety.standstill_gap_m", self.standstill_gap_m, 0.0, 10.0)?;
        Ok(())
    }
}

impl ScheduleConfig {
    /// Checks the order planner's comfort limits and look-ahead bounds.
    fn validate(&self) -> Result<(), ConfigError> {
        check_f(
            "schedule.comfort_accel_mps2",
            self.comfort_accel_mps2,
            0.2,
            8.0,
        )?;
        check_f(
            "schedule.comfort_brake_mps2",
            self.comfort_brake_mps2,
            0.2,
            8.0,
        )?;
        check_u("schedule.lookahead_places", self.lookahead_places, 0, 64)?;
        check_u(
            "schedule.lookahead_budget",
            self.lookahead_budget,
            0,
            10_000_000,
        )?;
        Ok(())
    }
}

impl SignalConfig {
    /// Checks the fixed-time signal baseline.
    fn validate(&self) -> Result<(), ConfigError> {
        check_f(
            "signal.design_demand_vph",
            self.design_demand_vph,
            0.0,
            crate::arrivals::DEMAND_MAX_VPH,
        )?;
        check_f(
            "signal.saturation_flow_vph",
            self.saturation_flow_vph,
            100.0,
            10_000.0,
        )?;
        check_f("signal.startup_lost_s", self.startup_lost_s, 0.0, 10.0)?;
        check_f("signal.yellow_s", self.yellow_s, 1.0, 10.0)?;
        check_f(
            "signal.yellow_used_s",
            self.yellow_used_s,
            0.0,
            self.yellow_s,
        )?;
        check_f("signal.all_red_s", self.all_red_s, 0.0, 10.0)?;
        check_f("signal.min_green_s", self.min_green_s, 1.0, 60.0)?;
        check_f("signal.min_cycle_s", self.min_cycle_s, 10.0, 300.0)?;
        check_f(
            "signal.max_cycle_s",
            self.max_cycle_s,
            self.min_cycle_s,
            300.0,
        )?;
        Ok(())
    }
}

fn check_f(key: &'static str, value: f64, lo: f64, hi: f64) -> Result<(), ConfigError> {
    if value.is_finite() && (lo..=hi).contains(&value) {
        Ok(())
    } else {
        Err(ConfigError::OutOfRange {
            key,
            value: value.to_string(),
            expected: format!("must be in [{lo}, {hi}]"),
        })
    }
}

fn check_u(key: &'static str, value: u32, lo: u32, hi: u32) -> Result<(), ConfigError> {
    if (lo..=hi).contains(&value) {
        Ok(())
    } else {
        Err(ConfigError::OutOfRange {
            key,
            value: value.to_string(),
            expected: format!("must be in [{lo}, {hi}]"),
        })
    }
}

fn type_name(v: &toml::Value) -> &'static str {
    match v {
        toml::Value::String(_) => "a string",
        toml::Value::Integer(_) => "an integer",
        toml::Value::Float(_) => "a float",
        toml::Value::Boolean(_) => "a boolean",
        toml::Value::Datetime(_) => "a datetime",
        toml::Value::Array(_) => "an array",
        toml::Value::Table(_) => "a table",
    }
}

/// Merges `user` over `base`; every user key must exist in `base` with a compatible type.
fn merge(base: &mut toml::Table, user: toml::Table, prefix: &str) -> Result<(), ConfigError> {
    for (k, v) in user {
        let key = if prefix.is_empty() {
            k.clone()
        } else {
            format!("{prefix}.{k}")
        };
        let Some(slot) = base.get_mut(&k) else {
            return Err(ConfigError::UnknownKey { key });
        };
        match (slot, v) {
            (toml::Value::Table(b), toml::Value::Table(u)) => merge(b, u, &key)?,
            (slot @ toml::Value::Float(_), toml::Value::Integer(n)) => {
                *slot = toml::Value::Float(n as f64)
            }
            (slot, v) if std::mem::discriminant(slot) == std::mem::discriminant(&v) => *slot = v,
            (slot, v) => {
                return Err(ConfigError::WrongType {
                    key,
                    expected: type_name(slot),
                    found: type_name(&v),
                })
            }
        }
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// The daemon's section, `[server]` (`rsu serve`), and environment overrides.

/// A credential: serialised as its text, but never shown by `Debug` (so it cannot reach a log).
#[derive(Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(transparent)]
pub struct Secret(pub String);

impl Secret {
    /// No credential is set.
    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }
    /// The credential's text, for the one place that checks it.
    pub fn expose(&self) -> &str {
        &self.0
    }
}

impl fmt::Debug for Secret {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.0.is_empty() {
            f.write_str("Secret(<empty>)")
        } else {
            f.write_str("Secret(<redacted>)")
        }
    }
}

/// Shortest token accepted in `server.vehicle_tokens` and `server.admin_token`.
pub const TOKEN_MIN_LEN: usize = 16;

/// The roadside daemon (`rsu serve`): address, credentials and every bound of its queues.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ServerConfig {
    pub listen: String,
    pub vehicle_tokens: Vec<Secret>,
    pub admin_token: Secret,
    pub max_body_bytes: u32,
    pub max_frame_bytes: u32,
    pub max_connections: u32,
    pub max_monitors: u32,
    pub max_reports_per_s: f64,
    pub report_burst: u32,
    pub ws_max_messages_per_s: f64,
    pub ws_message_burst: u32,
    pub clock_skew_tolerance_ms: u32,
    pub max_report_age_ms: u32,
    pub tick_budget_ms: u32,
    pub implausible_jump_m: f64,
    pub implausible_hold_ms: u32,
    pub max_lateral_offset_m: f64,
    pub max_heading_error_deg: f64,
    pub max_route_distance_m: f64,
    pub unproven_ghost_keep_ms: u32,
    pub long_poll_timeout_ms: u32,
    pub monitor_queue_frames: u32,
    pub max_consecutive_errors: u32,
    pub status_window_ticks: u32,
    pub ready_late_ticks: u32,
    pub shutdown_grace_ms: u32,
    // Connection hardening and credentials (`server::app`, `server::ws`, `server::auth`).
    pub max_connections_per_peer: u32,
    pub max_vehicles_per_peer: u32,
    pub reserved_connections: u32,
    pub header_read_timeout_ms: u32,
    pub body_read_timeout_ms: u32,
    pub idle_timeout_ms: u32,
    pub max_header_bytes: u32,
    pub ws_send_timeout_ms: u32,
    pub ws_ping_interval_ms: u32,
    pub ws_pong_timeout_ms: u32,
    pub vehicle_jwt_public_key_file: String,
    pub vehicle_jwt_audience: String,
    pub tls_cert_file: String,
    pub tls_key_file: String,
}

impl ServerConfig {
    /// The engine's wall-clock budget per tick: `tick_budget_ms`, at most one tick period.
    pub fn tick_budget_ms(&self, tick: &TickConfig) -> u32 {
        self.tick_budget_ms.min(tick.period_ms)
    }

    /// `server.listen` as a socket address (a key error if it is not one).
    pub fn listen_addr(&self) -> Result<std::net::SocketAddr, ConfigError> {
        self.listen.parse().map_err(|_| ConfigError::OutOfRange {
            key: "server.listen",
            value: format!("{:?}", self.listen),
            expected: "an IP address and port, e.g. 127.0.0.1:8080 or [::1]:8080".into(),
        })
    }

    fn validate(&self, tick: &TickConfig) -> Result<(), ConfigError> {
        self.listen_addr()?;
        self.validate_tokens()?;
        self.validate_input_bounds(tick)?;
        self.validate_service_bounds(tick)?;
        self.validate_hardening()
    }

    /// Static tokens: long enough, none empty, and the admin's not also a vehicle's.
    fn validate_tokens(&self) -> Result<(), ConfigError> {
        for t in self.vehicle_tokens.iter().chain([&self.admin_token]) {
            if !t.is_empty() && t.0.chars().count() < TOKEN_MIN_LEN {
                return Err(ConfigError::OutOfRange {
                    key: if std::ptr::eq(t, &self.admin_token) {
                        "server.admin_token"
                    } else {
                        "server.vehicle_tokens"
                    },
                    value: "<redacted>".into(),
                    expected: format!("a token of at least {TOKEN_MIN_LEN} characters"),
                });
            }
        }
        if self.vehicle_tokens.iter().any(|t| t.is_empty()) {
            return Err(ConfigError::OutOfRange {
                key: "server.vehicle_tokens",
                value: "\"\"".into(),
                expected: "no empty token".into(),
            });
        }
        if !self.admin_token.is_empty() && self.vehicle_tokens.contains(&self.admin_token) {
            return Err(ConfigError::OutOfRange {
                key: "server.admin_token",
                value: "<redacted>".into(),
                expected: "a token that is not also a vehicle token".into(),
            });
        }
        Ok(())
    }

    /// The bounds on what clients send: sizes, connections, report rates and the plausibility
    /// checks of a report.
    fn validate_input_bounds(&self, tick: &TickConfig) -> Result<(), ConfigError> {
        check_u("server.max_body_bytes", self.max_body_bytes, 512, 1 << 24)?;
        check_u("server.max_frame_bytes", self.max_frame_bytes, 512, 1 << 24)?;
        check_u("server.max_connections", self.max_connections, 1, 100_000)?;
        check_u(
            "server.max_monitors",
            self.max_monitors,
            0,
            self.max_connections,
        )?;
        check_f(
            "server.max_reports_per_s",
            self.max_reports_per_s,
            0.1,
            10_000.0,
        )?;
        check_u("server.report_burst", self.report_burst, 1, 10_000)?;
        check_f(
            "server.ws_max_messages_per_s",
            self.ws_max_messages_per_s,
            0.1,
            100_000.0,
        )?;
        check_u("server.ws_message_burst", self.ws_message_burst, 1, 100_000)?;
        check_u(
            "server.clock_skew_tolerance_ms",
            self.clock_skew_tolerance_ms,
            0,
            600_000,
        )?;
        check_u(
            "server.max_report_age_ms",
            self.max_report_age_ms,
            1,
            tick.drop_after_ms,
        )?;
        check_f(
            "server.implausible_jump_m",
            self.implausible_jump_m,
            0.1,
            1000.0,
        )?;
        check_u(
            "server.implausible_hold_ms",
            self.implausible_hold_ms,
            0,
            600_000,
        )?;
        check_f(
            "server.max_lateral_offset_m",
            self.max_lateral_offset_m,
            0.5,
            50.0,
        )?;
        check_f(
            "server.max_heading_error_deg",
            self.max_heading_error_deg,
            5.0,
            180.0,
        )?;
        check_f(
            "server.max_route_distance_m",
            self.max_route_distance_m,
            10.0,
            10_000.0,
        )?;
        check_u(
            "server.unproven_ghost_keep_ms",
            self.unproven_ghost_keep_ms,
            0,
            86_400_000,
        )?;
        Ok(())
    }

    /// The daemon's own budgets and timeouts: the engine's tick budget, long polls, monitor
    /// queues, error and readiness thresholds, the shutdown grace.
    fn validate_service_bounds(&self, tick: &TickConfig) -> Result<(), ConfigError> {
        check_u("server.tick_budget_ms", self.tick_budget_ms, 1, 60_000)?;
        check_u(
            "server.long_poll_timeout_ms",
            self.long_poll_timeout_ms,
            tick.period_ms,
            600_000,
        )?;
        check_u(
            "server.monitor_queue_frames",
            self.monitor_queue_frames,
            1,
            10_000,
        )?;
        check_u(
            "server.max_consecutive_errors",
            self.max_consecutive_errors,
            1,
            100_000,
        )?;
        check_u(
            "server.status_window_ticks",
            self.status_window_ticks,
            1,
            1_000_000,
        )?;
        check_u("server.ready_late_ticks", self.ready_late_ticks, 1, 1000)?;
        check_u(
            "server.shutdown_grace_ms",
            self.shutdown_grace_ms,
            0,
            600_000,
        )?;
        Ok(())
    }

    /// Whether the listener serves TLS (`tls_cert_file` and `tls_key_file`).
    pub fn tls(&self) -> bool {
        !self.tls_cert_file.is_empty()
    }

    fn validate_hardening(&self) -> Result<(), ConfigError> {
        let mc = self.max_connections;
        check_u(
            "server.max_connections_per_peer",
            self.max_connections_per_peer,
            1,
            mc,
        )?;
        check_u(
            "server.max_vehicles_per_peer",
            self.max_vehicles_per_peer,
            1,
            100_000,
        )?;
        check_u(
            "server.reserved_connections",
            self.reserved_connections,
            0,
            mc - 1,
        )?;
        check_u(
            "server.header_read_timeout_ms",
            self.header_read_timeout_ms,
            10,
            600_000,
        )?;
        check_u(
            "server.body_read_timeout_ms",
            self.body_read_timeout_ms,
            10,
            600_000,
        )?;
        check_u(
            "server.idle_timeout_ms",
            self.idle_timeout_ms,
            10,
            3_600_000,
        )?;
        check_u(
            "server.max_header_bytes",
            self.max_header_bytes,
            1024,
            1 << 20,
        )?;
        check_u(
            "server.ws_send_timeout_ms",
            self.ws_send_timeout_ms,
            10,
            600_000,
        )?;
        check_u(
            "server.ws_ping_interval_ms",
            self.ws_ping_interval_ms,
            10,
            600_000,
        )?;
        check_u(
            "server.ws_pong_timeout_ms",
            self.ws_pong_timeout_ms,
            10,
            600_000,
        )?;
        if self.tls_cert_file.is_empty() != self.tls_key_file.is_empty() {
            return Err(ConfigError::OutOfRange {
                key: "server.tls_key_file",
                value: format!("{:?}", self.tls_key_file),
                expected: "set together with server.tls_cert_file (both or neither)".into(),
            });
        }
        if !self.vehicle_jwt_audience.is_empty() && self.vehicle_jwt_public_key_file.is_empty() {
            return Err(ConfigError::OutOfRange {
                key: "server.vehicle_jwt_audience",
                value: format!("{:?}", self.vehicle_jwt_audience),
                expected: "empty unless server.vehicle_jwt_public_key_file is set".into(),
            });
        }
        Ok(())
    }
}

/// The daemon's flight recorder (`[recorder]`, `crate::recorder`): where segments go and the
/// bounds of its disk use and writer queue.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecorderConfig {
    pub enabled: bool,
    pub dir: String,
    pub segment_bytes: u64,
    pub keep_segments: u32,
    pub queue_records: u32,
}

impl RecorderConfig {
    fn validate(&self) -> Result<(), ConfigError> {
        if self.enabled && self.dir.trim().is_empty() {
            return Err(ConfigError::OutOfRange {
                key: "recorder.dir",
                value: "\"\"".into(),
                expected: "a directory path".into(),
            });
        }
        if !(65_536..=1 << 40).contains(&self.segment_bytes) {
            return Err(ConfigError::OutOfRange {
                key: "recorder.segment_bytes",
                value: self.segment_bytes.to_string(),
                expected: "must be in [65536, 2^40]".into(),
            });
        }
        check_u("recorder.keep_segments", self.keep_segments, 1, 1_000_000)?;
        check_u("recorder.queue_records", self.queue_records, 1, 100_000)
    }
}

/// Environment variables that are the command line's, not config keys: the `--config` file,
/// the log filter and `rsu load --token`.
pub const ENV_RESERVED: [&str; 3] = ["RSU_CONFIG", "RSU_LOG", "RSU_LOAD_TOKEN"];

/// The key of `user` whose value the typed tree cannot take: each key is merged alone over the
/// embedded default until one fails (only after a failure, so the cost does not matter; the
/// parser's own message does not say where).
fn culprit(user: &toml::Table) -> Option<String> {
    for (section, keys) in user {
        let Some(keys) = keys.as_table() else {
            continue;
        };
        for (key, value) in keys {
            let mut base: toml::Table = DEFAULT_TOML.parse().ok()?;
            let one = toml::Table::from_iter([(key.clone(), value.clone())]);
            let single = toml::Table::from_iter([(section.clone(), toml::Value::Table(one))]);
            if merge(&mut base, single, "").is_ok()
                && toml::Value::Table(base).try_into::<Config>().is_err()
            {
                return Some(format!("{section}.{key}"));
            }
        }
    }
    None
}

/// A TOML syntax error on one line: where it is (line and column of `text`) and what is wrong,
/// without the multi-line excerpt of the parser's own message.
fn syntax_error(text: &str, e: &toml::de::Error) -> ConfigError {
    let message = e.message().trim().replace('\n', " ");
    match e.span() {
        Some(span) => {
            let before = &text[..span.start.min(text.len())];
            let line = before.matches('\n').count() + 1;
            let column = before.len() - before.rfind('\n').map_or(0, |k| k + 1) + 1;
            ConfigError::Syntax(format!("line {line}, column {column}: {message}"))
        }
        None => ConfigError::Syntax(message),
    }
}

impl Config {
    /// Parses a configuration text merged over the embedded default, then applies `RSU_…`
    /// environment overrides (`RSU_<SECTION>_<KEY>`, e.g. `RSU_TICK_PERIOD_MS=50`,
    /// `RSU_SERVER_LISTEN=0.0.0.0:8080`), then validates. Variables other than `RSU_…` are
    /// ignored; an `RSU_…` variable that names no key is an error (a typo must not pass
    /// silently), except the command line's own ([`ENV_RESERVED`]).
    pub fn from_toml_str_with_env(
        text: &str,
        env: impl IntoIterator<Item = (String, String)>,
    ) -> Result<Config, ConfigError> {
        let base: toml::Table = DEFAULT_TOML
            .parse()
            .map_err(|e: toml::de::Error| ConfigError::Syntax(format!("embedded default: {e}")))?;
        let mut user: toml::Table = text
            .parse()
            .map_err(|e: toml::de::Error| syntax_error(text, &e))?;
        let mut vars: Vec<(String, String)> = env
            .into_iter()
            .filter(|(k, _)| k.starts_with("RSU_") && !ENV_RESERVED.contains(&k.as_str()))
            .collect();
        vars.sort();
        for (var, raw) in vars {
            let (section, key, value) = env_override(&base, &var, &raw)?;
            let table = user
                .entry(section)
                .or_insert_with(|| toml::Value::Table(toml::Table::new()));
            match table {
                toml::Value::Table(t) => {
                    t.insert(key, value);
                }
                _ => {
                    return Err(ConfigError::Env {
                        var,
                        reason: "the file sets this section to a non-table".into(),
                    })
                }
            }
        }
        let text = toml::to_string(&user).map_err(|e| ConfigError::Invalid(e.to_string()))?;
        Config::from_toml_str(&text)
    }
}

/// The (section, key, typed value) an `RSU_…` variable sets.
fn env_override(
    base: &toml::Table,
    var: &str,
    raw: &str,
) -> Result<(String, String, toml::Value), ConfigError> {
    let err = |reason: String| ConfigError::Env {
        var: var.to_string(),
        reason,
    };
    let name = var["RSU_".len()..].to_ascii_lowercase();
    let Some((section, key)) = base.iter().find_map(|(section, v)| {
        let key = name.strip_prefix(section.as_str())?.strip_prefix('_')?;
        match v {
            toml::Value::Table(t) if t.contains_key(key) => Some((section.clone(), key)),
            _ => None,
        }
    }) else {
        return Err(err(format!(
            "names no configuration key (expected RSU_<SECTION>_<KEY>, e.g. RSU_TICK_PERIOD_MS; \
             reserved: {})",
            ENV_RESERVED.join(", ")
        )));
    };
    let default = &base[&section][key];
    let bad = |expected: &str| err(format!("expected {expected} for `{section}.{key}`"));
    let value = match default {
        toml::Value::String(_) => toml::Value::String(raw.to_string()),
        toml::Value::Integer(_) => {
            toml::Value::Integer(raw.trim().parse().map_err(|_| bad("an integer"))?)
        }
        toml::Value::Float(_) => {
            toml::Value::Float(raw.trim().parse().map_err(|_| bad("a number"))?)
        }
        toml::Value::Boolean(_) => {
            toml::Value::Boolean(raw.trim().parse().map_err(|_| bad("true or false"))?)
        }
        toml::Value::Array(_) if raw.trim_start().starts_with('[') => {
            let t: toml::Table = format!("v = {raw}")
                .parse()
                .map_err(|_| bad("a TOML array"))?;
            t["v"].clone()
        }
        toml::Value::Array(_) => toml::Value::Array(
            raw.split(',')
                .map(str::trim)
                .filter(|s| !s.is_empty())
                .map(|s| toml::Value::String(s.to_string()))
                .collect(),
        ),
        _ => return Err(bad("a value this variable cannot set")),
    };
    Ok((section, key.to_string(), value))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn embedded_default_parses_and_validates() {
        let c = Config::default();
        assert_eq!(c.game.mode, GameMode::Fuzzy);
        assert_eq!(c.tick.period_ms, 100);
        assert_eq!(c.intersection.lanes_per_arm, 2);
    }

    #[test]
    fn every_default_key_is_commented() {
        // Each key line must be preceded by a comment line or another key line of its block.
        let mut commented = false;
        for line in DEFAULT_TOML.lines() {
            let t = line.trim();
            if t.starts_with('#') {
                commented = true;
            } else if t.is_empty() || t.starts_with('[') {
                commented = false;
            } else if t.contains('=') {
                assert!(commented, "key without a comment above it: {t}");
            }
        }
    }

    #[test]
    fn partial_file_overrides_only_its_keys() {
        let c =
            Config::from_toml_str("[game]\nmode = \"grand\"\n[tick]\nperiod_ms = 50\n").unwrap();
        assert_eq!(c.game.mode, GameMode::Grand);
        assert_eq!(c.tick.period_ms, 50);
        assert_eq!(c.limits.speed_max_mps, 8.0);
    }

    #[test]
    fn integer_accepted_for_float_key() {
        let c = Config::from_toml_str("[intersection]\nlane_width_m = 3\n").unwrap();
        assert_eq!(c.intersection.lane_width_m, 3.0);
    }

    #[test]
    fn unknown_key_names_the_key() {
        let e = Config::from_toml_str("[game]\nmaxsweeps = 3\n").unwrap_err();
        assert_eq!(e.to_string(), "unknown key `game.maxsweeps`");
        let e = Config::from_toml_str("[nonsense]\n").unwrap_err();
        assert_eq!(e.to_string(), "unknown key `nonsense`");
    }

    #[test]
    fn wrong_type_names_the_key() {
        let e = Config::from_toml_str("[tick]\nperiod_ms = \"fast\"\n").unwrap_err();
        assert!(e.to_string().contains("tick.period_ms"), "{e}");
    }

    #[test]
    fn out_of_range_names_the_key() {
        let e = Config::from_toml_str("[limits]\nspeed_max_mps = -1.0\n").unwrap_err();
        assert!(e.to_string().contains("limits.speed_max_mps"), "{e}");
        let e = Config::from_toml_str("[game]\nmax_sweeps = 0\n").unwrap_err();
        assert!(e.to_string().contains("game.max_sweeps"), "{e}");
    }

    #[test]
    fn the_hardest_braking_must_be_a_commandable_acceleration() {
        let e = Config::from_toml_str("[limits]\naccel_max_mps2 = 6.0\n").unwrap_err();
        assert!(e.to_string().contains("safety.rss_brake_max_mps2"), "{e}");
        let ok = "[limits]\naccel_max_mps2 = 6.0\n[safety]\nrss_brake_max_mps2 = 6.0\n";
        assert!(Config::from_toml_str(ok).is_ok());
    }

    #[test]
    fn unknown_mode_is_an_error() {
        let e = Config::from_toml_str("[game]\nmode = \"chaos\"\n").unwrap_err();
        assert!(e.to_string().contains("chaos"), "{e}");
    }

    #[test]
    fn steer_limit_is_the_side_slip_bound() {
        let c = Config::default();
        let d = c.limits.steer_limit_rad(&c.vehicle).to_degrees();
        assert!((d - 18.45).abs() < 0.05, "{d}");
    }

    #[test]
    fn server_section_defaults_to_loopback_without_tokens() {
        let c = Config::default();
        assert_eq!(c.server.listen, "127.0.0.1:8080");
        assert!(c.server.vehicle_tokens.is_empty());
        assert!(c.server.listen_addr().unwrap().ip().is_loopback());
    }

    #[test]
    fn env_overrides_name_their_key_and_type() {
        let env = |pairs: &[(&str, &str)]| {
            pairs
                .iter()
                .map(|(k, v)| (k.to_string(), v.to_string()))
                .collect::<Vec<_>>()
        };
        let c = Config::from_toml_str_with_env(
            "[tick]\nperiod_ms = 50\n",
            env(&[
                ("RSU_SERVER_LISTEN", "127.0.0.1:0"),
                ("RSU_TICK_PERIOD_MS", "40"),
                ("RSU_GAME_MODE", "grand"),
                (
                    "RSU_SERVER_VEHICLE_TOKENS",
                    "aaaaaaaaaaaaaaaa,bbbbbbbbbbbbbbbb",
                ),
                ("RSU_CONFIG", "ignored.toml"),
                ("HOME", "/root"),
            ]),
        )
        .unwrap();
        assert_eq!(c.server.listen, "127.0.0.1:0");
        assert_eq!(c.tick.period_ms, 40, "the environment wins over the file");
        assert_eq!(c.game.mode, GameMode::Grand);
        assert_eq!(c.server.vehicle_tokens.len(), 2);
        let e = Config::from_toml_str_with_env("", env(&[("RSU_TICK_PERIOD", "40")])).unwrap_err();
        assert!(e.to_string().contains("RSU_TICK_PERIOD"), "{e}");
        let e =
            Config::from_toml_str_with_env("", env(&[("RSU_TICK_PERIOD_MS", "fast")])).unwrap_err();
        assert!(e.to_string().contains("tick.period_ms"), "{e}");
    }

    #[test]
    fn server_limits_are_validated_and_tokens_never_shown() {
        let e = Config::from_toml_str("[server]\nlisten = \"nowhere\"\n").unwrap_err();
        assert!(e.to_string().contains("server.listen"), "{e}");
        let e = Config::from_toml_str("[server]\nmax_vehicles_per_peer = 0\n").unwrap_err();
        assert!(
            e.to_string().contains("server.max_vehicles_per_peer"),
            "{e}"
        );
        assert_eq!(Config::default().server.max_vehicles_per_peer, 64);
        let e = Config::from_toml_str("[server]\ntick_budget_ms = 0\n").unwrap_err();
        assert!(e.to_string().contains("server.tick_budget_ms"), "{e}");
        let e = Config::from_toml_str("[server]\nadmin_token = \"short\"\n").unwrap_err();
        assert!(e.to_string().contains("server.admin_token"), "{e}");
        assert!(!e.to_string().contains("short"), "{e}");
        let c =
            Config::from_toml_str("[server]\nadmin_token = \"0123456789abcdef-secret\"\n").unwrap();
        assert!(!format!("{c:?}").contains("secret"));
    }
}
