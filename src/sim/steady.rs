//! Steady-state measures of a run: what the intersection does once the warm-up has filled it,
//! so that runs of different lengths and control modes compare. Throughput counts the vehicles
//! that left the decision zone after the warm-up, per hour of the measured time; delay is
//! counted from a vehicle's arrival at the zone edge, so the time it waited to enter (the
//! virtual queue of `ArrivalStream::waiting`) is part of it, for vehicles that arrived after the
//! warm-up and left; the level of service grades the mean delay by the HCM's tables.

use super::measures::{level_of_service, VehicleSummary};
use crate::config::GameMode;
use crate::stats::{Sorted, Spread};
use serde::Serialize;

/// A run's steady-state figures.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SteadyState {
    /// Vehicles that left the decision zone in [warm-up, end], per hour of (end − warm-up).
    pub throughput_vph: f64,
    /// Delays of the vehicles that arrived after the warm-up and left the zone.
    pub delay_s: Spread,
    /// HCM level of service of the mean delay ("A" … "F"); none when nothing was measured.
    pub los: Option<&'static str>,
    /// 95th percentile over the ticks after the warm-up of the longest queue on any lane.
    pub queue_length_p95_veh: f64,
    /// Vehicles that arrived after the warm-up (entered or still waiting to).
    pub arrived_after_warmup: u32,
    /// Of those, still waiting to enter at the end.
    pub waiting_after_warmup: u32,
}

/// The steady state of a run that ended at `end_s`: its vehicles, the arrival times of those
/// still waiting to enter, and the longest queue at each tick after the warm-up.
pub(crate) fn steady_state(
    mode: GameMode,
    warmup_s: f64,
    end_s: f64,
    vehicles: &[VehicleSummary],
    waiting_arrivals_s: &[f64],
    queue_veh: Vec<f64>,
) -> SteadyState {
    let measured_h = (end_s - warmup_s) / 3600.0;
    let left = vehicles
        .iter()
        .filter(|v| v.exit_time_s.is_some_and(|e| e >= warmup_s))
        .count();
    let throughput_vph = if measured_h > 0.0 {
        left as f64 / measured_h
    } else {
        0.0
    };
    let delay_s = Spread::of(
        vehicles
            .iter()
            .filter(|v| v.exit_time_s.is_some() && v.arrival_time_s >= warmup_s)
            .map(|v| v.delay_s)
            .collect(),
    );
    let waiting = waiting_arrivals_s
        .iter()
        .filter(|&&t| t >= warmup_s)
        .count();
    let arrived = waiting
        + vehicles
            .iter()
            .filter(|v| v.arrival_time_s >= warmup_s)
            .count();
    // The share of the vehicles that arrived after the warm-up and could not even enter by the
    // end: the queue has backed up past the approach. Above LOS_F_WAITING_SHARE the demand
    // exceeds capacity (v/c > 1), which is level F. (Vehicles still on their way through the
    // zone at the end are not unserved: in a short run they are many.)
    let waiting_share = if arrived > 0 {
        waiting as f64 / arrived as f64
    } else {
        0.0
    };
    let los = if delay_s.count > 0 {
        Some(level_of_service(mode, delay_s.mean, waiting_share))
    } else if waiting > 0 {
        Some(level_of_service(mode, f64::INFINITY, waiting_share))
    } else {
        None
    };
    SteadyState {
        throughput_vph,
        delay_s,
        los,
        queue_length_p95_veh: Sorted::new(queue_veh).quantile(0.95).unwrap_or(0.0),
        arrived_after_warmup: arrived as u32,
        waiting_after_warmup: waiting as u32,
    }
}
