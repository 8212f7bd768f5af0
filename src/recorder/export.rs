//! `rsu export FILE --csv OUT`: one row per vehicle per tick, so a field run and a simulated run
//! go into the same plotting and analysis tools.
//!
//! Columns that mean the same as SUMO's floating car data (FCD) output carry its names:
//! `time` (s), `id`, `x`, `y` (m), `angle` (degrees, SUMO's convention: 0 = north, clockwise;
//! ours is the mathematical heading, 0 = east, counter-clockwise), `speed` (m/s). Ours follow
//! with units in their names. Positions are the ones the engine decided on (the report dead
//! reckoned to the tick), not raw reports.

use super::replay::{runs, Line, ReplayError, SegmentReader};
use serde::Serialize;
use serde_json::Value;
use std::path::{Path, PathBuf};

/// Why an export failed.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    #[error(transparent)]
    Read(#[from] ReplayError),
    #[error("cannot write {path}: {source}")]
    Write {
        path: PathBuf,
        #[source]
        source: csv::Error,
    },
    #[error("{path} is a segment of the recording it would be exported from")]
    OverInput { path: PathBuf },
}

/// One CSV row.
#[derive(Debug, Serialize)]
struct Row<'a> {
    time: f64,
    id: &'a str,
    x: f64,
    y: f64,
    angle: f64,
    speed: f64,
    tick: u64,
    route: &'a str,
    class: &'a str,
    accel_cmd_mps2: f64,
    steer_cmd_rad: f64,
    priority: Option<u64>,
    participation: f64,
    fallback: &'a str,
    /// The supervisor's override rules, `;`-separated (empty when it did not override).
    override_rule: String,
    stale: bool,
    ghost: bool,
}

/// What an export wrote.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct ExportSummary {
    pub ticks: u64,
    pub rows: u64,
    /// Ticks the engine refused (no decisions, no rows).
    pub refused_ticks: u64,
}

/// SUMO's angle (degrees, 0 = north, clockwise, in [0, 360)) of a mathematical heading.
pub fn sumo_angle_deg(heading_rad: f64) -> f64 {
    let a = (90.0 - heading_rad.to_degrees()).rem_euclid(360.0);
    if a >= 360.0 {
        0.0
    } else {
        a
    }
}

/// Exports every run of `input` (a segment file or a directory) to one CSV file. `time` is
/// seconds since the first tick of each run. The CSV is written beside `out` and moved there
/// only once complete, so a failed export leaves no partial file (and an old `out` as it
/// was); an `out` that is one of the recording's segments is refused.
pub fn export_csv(input: &Path, out: &Path) -> Result<ExportSummary, ExportError> {
    let runs = runs(input)?;
    let out_real = out.canonicalize().ok();
    if runs
        .iter()
        .flatten()
        .any(|f| out_real.is_some() && f.canonicalize().ok() == out_real)
    {
        return Err(ExportError::OverInput {
            path: out.to_path_buf(),
        });
    }
    let name = out
        .file_name()
        .map_or_else(|| "export".into(), |n| n.to_string_lossy().into_owned());
    let partial = out.with_file_name(format!(".{name}.partial"));
    let written = write_rows(runs, &partial);
    let moved = written.and_then(|sum| {
        std::fs::rename(&partial, out).map_err(|e| ExportError::Write {
            path: out.to_path_buf(),
            source: e.into(),
        })?;
        Ok(sum)
    });
    if moved.is_err() {
        let _ = std::fs::remove_file(&partial);
    }
    moved
}

/// Writes the rows of `runs` to `out`.
fn write_rows(runs: Vec<Vec<PathBuf>>, out: &Path) -> Result<ExportSummary, ExportError> {
    let werr = |source: csv::Error| ExportError::Write {
        path: out.to_path_buf(),
        source,
    };
    let mut w = csv::Writer::from_path(out).map_err(werr)?;
    let mut sum = ExportSummary::default();
    for run in runs {
        let mut t0: Option<u64> = None;
        for f in run {
            let mut r = SegmentReader::open(&f)?;
            while let Some(line) = r.next_line()? {
                let Line::Tick(t) = line else { continue };
                sum.ticks += 1;
                if t.error.is_some() {
                    sum.refused_ticks += 1;
                    continue;
                }
                let start = *t0.get_or_insert(t.at_ms);
                let time = t.at_ms.saturating_sub(start) as f64 / 1000.0;
                for d in &t.decisions {
                    let s = |k: &str| d.get(k).and_then(Value::as_str).unwrap_or("");
                    let f = |k: &str| d.get(k).and_then(Value::as_f64).unwrap_or(f64::NAN);
                    let id = s("vehicle_id");
                    let Some(v) = t.snapshot.vehicles.iter().find(|v| v.id == id) else {
                        continue;
                    };
                    let rules: Vec<&str> = d
                        .get("overrides")
                        .and_then(Value::as_array)
                        .map(|a| {
                            a.iter()
                                .filter_map(|o| o.get("rule").and_then(Value::as_str))
                                .collect()
                        })
                        .unwrap_or_default();
                    w.serialize(Row {
                        time,
                        id,
                        x: v.x_m,
                        y: v.y_m,
                        angle: sumo_angle_deg(v.heading_rad),
                        speed: v.speed_mps,
                        tick: t.tick,
                        route: &v.route,
                        class: s("class"),
                        accel_cmd_mps2: f("accel_mps2"),
                        steer_cmd_rad: f("steer_rad"),
                        priority: d.get("priority").and_then(Value::as_u64),
                        participation: f("participation"),
                        fallback: s("fallback"),
                        override_rule: rules.join(";"),
                        stale: d.get("stale").and_then(Value::as_bool).unwrap_or(false),
                        ghost: v.ghost,
                    })
                    .map_err(werr)?;
                    sum.rows += 1;
                }
            }
        }
    }
    w.flush().map_err(|e| werr(e.into()))?;
    Ok(sum)
}

#[cfg(test)]
mod tests {
    use super::sumo_angle_deg;
    use std::f64::consts::{FRAC_PI_2, PI};

    #[test]
    fn sumo_angle_is_north_clockwise() {
        assert_eq!(sumo_angle_deg(FRAC_PI_2), 0.0); // north
        assert_eq!(sumo_angle_deg(0.0), 90.0); // east
        assert_eq!(sumo_angle_deg(PI), 270.0); // west
        assert!((sumo_angle_deg(-FRAC_PI_2) - 180.0).abs() < 1e-12); // south
    }
}
