//! Why the vehicle table refused a report, in the table's own terms: no status codes, no
//! transport. [`super::VehicleTable::accept`] returns a [`Refusal`]; the daemon's HTTP and
//! WebSocket layers turn it into an RFC 9457 problem or an `error` message, and their mapping
//! of each [`RefusalKind`] to a status is the one place that knows the codes.
//!
//! Why: acceptance is the vehicle table's rule set (time, sequence, route, rate, capacity,
//! ownership), the same whoever drives the table; the status codes are the protocol's.

use std::fmt;

/// What a report broke. Each carries what its message names.
#[derive(Debug, Clone, PartialEq)]
pub enum Refusal {
    /// `sent_at_ms` ahead of the server clock by more than the tolerance.
    FromFuture { ahead_ms: u64, tolerance_ms: u32 },
    /// Older than `server.max_report_age_ms`.
    TooOld { age_ms: u64, max_ms: u32 },
    /// Beside its declared route, or too far beyond either end of it.
    OffRoute {
        route: String,
        lateral_m: f64,
        along_m: f64,
        max_lateral_m: f64,
        reach_m: f64,
    },
    /// Heading too far from the route's there.
    WrongHeading {
        route: String,
        error_deg: f64,
        max_deg: f64,
    },
    /// One holder (credential or peer address) already holds its share of the table.
    TooManyFromHolder { per_holder: usize, credential: bool },
    /// The table is full (`tick.max_vehicles`).
    TooManyVehicles { max: usize },
    /// Bound to another open WebSocket.
    Taken { vehicle_id: String },
    /// `seq` not above the last accepted one.
    StaleSeq { seq: u64, last: u64 },
    /// `sent_at_ms` went back although `seq` rose.
    TimeWentBack { sent_at_ms: u64, previous_ms: u64 },
    /// A route from another approach while the vehicle is still before the zone on its own.
    RouteChanged { route: String, previous: String },
    /// Over the report rate limit.
    RateLimited { per_s: f64, burst: u32 },
}

/// The kind of limit a refusal is, for the transport's status (HTTP 422, 429, 409).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RefusalKind {
    /// The report itself is not acceptable (HTTP 422).
    Unacceptable,
    /// A limit is reached; the same report may be accepted later (HTTP 429).
    Limit,
    /// It conflicts with the table's state (HTTP 409).
    Conflict,
}

impl Refusal {
    /// The stable machine-readable code (the problem `type`'s last part, the metric label).
    pub fn code(&self) -> &'static str {
        match self {
            Refusal::FromFuture { .. } => "from_future",
            Refusal::TooOld { .. } => "too_old",
            Refusal::OffRoute { .. } => "off_route",
            Refusal::WrongHeading { .. } => "wrong_heading",
            Refusal::TooManyFromHolder { .. } => "too_many_vehicles_from_peer",
            Refusal::TooManyVehicles { .. } => "too_many_vehicles",
            Refusal::Taken { .. } => "vehicle_taken",
            Refusal::StaleSeq { .. } => "stale_seq",
            Refusal::TimeWentBack { .. } => "time_went_back",
            Refusal::RouteChanged { .. } => "route_changed",
            Refusal::RateLimited { .. } => "rate_limited",
        }
    }

    /// The report field at fault, where one is.
    pub fn field(&self) -> Option<&'static str> {
        match self {
            Refusal::FromFuture { .. } | Refusal::TooOld { .. } | Refusal::TimeWentBack { .. } => {
                Some("sent_at_ms")
            }
            Refusal::OffRoute { .. } => Some("x_m"),
            Refusal::WrongHeading { .. } => Some("heading_rad"),
            Refusal::Taken { .. } => Some("vehicle_id"),
            Refusal::StaleSeq { .. } => Some("seq"),
            Refusal::RouteChanged { .. } => Some("route"),
            Refusal::TooManyFromHolder { .. }
            | Refusal::TooManyVehicles { .. }
            | Refusal::RateLimited { .. } => None,
        }
    }

    /// What kind of refusal this is (the transports map a kind to a status).
    pub fn kind(&self) -> RefusalKind {
        match self {
            Refusal::FromFuture { .. }
            | Refusal::TooOld { .. }
            | Refusal::OffRoute { .. }
            | Refusal::WrongHeading { .. }
            | Refusal::TimeWentBack { .. }
            | Refusal::RouteChanged { .. } => RefusalKind::Unacceptable,
            Refusal::TooManyFromHolder { .. }
            | Refusal::TooManyVehicles { .. }
            | Refusal::RateLimited { .. } => RefusalKind::Limit,
            Refusal::Taken { .. } | Refusal::StaleSeq { .. } => RefusalKind::Conflict,
        }
    }
}

/// The human detail of the refusal.
impl fmt::Display for Refusal {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Refusal::FromFuture {
                ahead_ms,
                tolerance_ms,
            } => write!(
                f,
                "sent_at_ms is {ahead_ms} ms ahead of the server clock (tolerance {tolerance_ms} ms)"
            ),
            Refusal::TooOld { age_ms, max_ms } => {
                write!(f, "the report is {age_ms} ms old (at most {max_ms} ms)")
            }
            Refusal::OffRoute {
                route,
                lateral_m,
                along_m,
                max_lateral_m,
                reach_m,
            } => write!(
                f,
                "the position is {lateral_m:.1} m beside route {route} at {along_m:.1} m along it \
                 (at most {max_lateral_m} m beside, within {reach_m} m of its ends)"
            ),
            Refusal::WrongHeading {
                route,
                error_deg,
                max_deg,
            } => write!(
                f,
                "the heading is {error_deg:.0}° off route {route} there (at most {max_deg}°)"
            ),
            Refusal::TooManyFromHolder {
                per_holder,
                credential,
            } => write!(
                f,
                "this {} already holds {per_holder} vehicles (server.max_vehicles_per_peer); \
                 one must leave or expire first",
                if *credential {
                    "credential"
                } else {
                    "peer address"
                }
            ),
            Refusal::TooManyVehicles { max } => write!(
                f,
                "the server already tracks {max} vehicles (tick.max_vehicles)"
            ),
            Refusal::Taken { vehicle_id } => {
                write!(f, "vehicle {vehicle_id} is bound to another open WebSocket")
            }
            Refusal::StaleSeq { seq, last } => write!(
                f,
                "seq {seq} is not above the last accepted seq {last} (duplicate or out of order)"
            ),
            Refusal::TimeWentBack {
                sent_at_ms,
                previous_ms,
            } => write!(
                f,
                "sent_at_ms {sent_at_ms} is before the previous report's {previous_ms} although \
                 seq rose"
            ),
            Refusal::RouteChanged { route, previous } => write!(
                f,
                "route {route} starts on another approach than {previous}, which the vehicle is \
                 still on"
            ),
            Refusal::RateLimited { per_s, burst } => {
                write!(f, "more than {per_s} reports per second (burst {burst})")
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every refusal has a distinct code, and its detail is not empty.
    #[test]
    fn codes_are_distinct() {
        let all = [
            Refusal::FromFuture {
                ahead_ms: 1,
                tolerance_ms: 0,
            },
            Refusal::TooOld {
                age_ms: 1,
                max_ms: 0,
            },
            Refusal::OffRoute {
                route: "r".into(),
                lateral_m: 1.0,
                along_m: 0.0,
                max_lateral_m: 0.5,
                reach_m: 1.0,
            },
            Refusal::WrongHeading {
                route: "r".into(),
                error_deg: 90.0,
                max_deg: 45.0,
            },
            Refusal::TooManyFromHolder {
                per_holder: 1,
                credential: false,
            },
            Refusal::TooManyVehicles { max: 1 },
            Refusal::Taken {
                vehicle_id: "v".into(),
            },
            Refusal::StaleSeq { seq: 1, last: 1 },
            Refusal::TimeWentBack {
                sent_at_ms: 1,
                previous_ms: 2,
            },
            Refusal::RouteChanged {
                route: "a".into(),
                previous: "b".into(),
            },
            Refusal::RateLimited {
                per_s: 1.0,
                burst: 1,
            },
        ];
        let codes: std::collections::BTreeSet<&str> = all.iter().map(Refusal::code).collect();
        assert_eq!(codes.len(), all.len());
        for r in &all {
            assert!(!r.to_string().is_empty(), "{r:?}");
        }
    }
}
