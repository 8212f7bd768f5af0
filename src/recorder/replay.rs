//! Reading recordings back, and `rsu replay --verify`: rebuild the engine from the recorded
//! configuration, feed it the recorded snapshots (and mode changes and resets) in order, and
//! check that every decision and tick report is bit-identical to the recorded one.
//!
//! The daemon's engine runs under a wall-clock budget, which a replay cannot reproduce. It
//! does not need to: the budget is asked once before every best response and, once exhausted,
//! stays exhausted, so a tick that did `n` best responses (`TickReport.stats.best_responses`)
//! is reproduced exactly by a budget of `n` best responses, whether its deadline struck or
//! not. The order planner's look-ahead asks the deadline between places; the tick records the
//! check at which it had passed (`TickReport.lookahead_cut_at`), and the replay's budget says
//! so from the same check on (`engine::RecordedBudget`). Ticks whose budget was exhausted are
//! therefore verified like the others, and counted.
//!
//! What cannot be verified is said so, as an error: a run whose first segment is missing (the
//! engine's state at the start of a later segment is not recorded), or a gap in the ticks (a
//! record dropped on a full queue). A truncated last line (the process was killed while
//! writing) ends the recording; a bad line anywhere else is corruption.

use super::writer::is_segment_name;
use super::{config_hash, Header, SCHEMA_VERSION};
use crate::config::GameMode;
use crate::engine::{Engine, RecordedBudget, Snapshot, SolveStatus, TickOutput};
use serde::{Deserialize, Serialize};
use serde_json::Value;
use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};

/// Why a recording could not be read or did not verify.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    #[error("cannot read {path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: no segment files (rsu-*.jsonl) in this directory")]
    Empty { path: PathBuf },
    #[error("{path}:{line}: {reason}")]
    Corrupt {
        path: PathBuf,
        line: usize,
        reason: String,
    },
    #[error("{path}: schema {found} is newer than this program's ({SCHEMA_VERSION})")]
    Schema { path: PathBuf, found: u32 },
    #[error("{path}: the header's config_hash does not match its configuration")]
    ConfigHash { path: PathBuf },
    #[error("{path}: the recorded configuration does not build an engine: {reason}")]
    Engine { path: PathBuf, reason: String },
    #[error(
        "run {run_id}: starts at segment {segment} (tick {first_tick}); the earlier segments \
         are missing, so the engine's state there is unknown: not verifiable"
    )]
    NotFromStart {
        run_id: String,
        segment: u32,
        first_tick: u64,
    },
    #[error(
        "run {run_id}: ticks {after} to {next} are not contiguous (records dropped or a \
         segment missing): not verifiable from tick {next} on"
    )]
    Gap {
        run_id: String,
        after: u64,
        next: u64,
    },
    #[error("mismatch at tick {tick}{}: {field}: recorded {recorded}, replayed {replayed}",
        vehicle.as_ref().map(|v| format!(", vehicle {v}")).unwrap_or_default())]
    Mismatch {
        tick: u64,
        vehicle: Option<String>,
        field: String,
        recorded: String,
        replayed: String,
    },
}

/// A tick as read back.
#[derive(Debug, Clone, Deserialize)]
pub struct TickRecord {
    pub tick: u64,
    pub at_ms: u64,
    pub mode_request: Option<GameMode>,
    pub mode: GameMode,
    pub solve_ms: f64,
    pub engine_reset: bool,
    pub snapshot: Snapshot,
    /// The decisions as recorded (the engine's `Decision` is written, not read, by the
    /// library; JSON values keep every field for comparison and export).
    pub decisions: Vec<Value>,
    pub report: Option<Value>,
    pub error: Option<String>,
}

/// One line of a segment.
#[derive(Debug, Clone)]
pub enum Line {
    Tick(Box<TickRecord>),
    Event(Value),
}

/// A segment file opened for reading: its header, then its lines one at a time.
pub struct SegmentReader {
    pub path: PathBuf,
    pub header: Header,
    reader: BufReader<File>,
    line_no: usize,
    /// Bytes of a truncated last line, once reached.
    pub truncated_bytes: Option<usize>,
}

/// The next line with its newline, if it has one; None at the end of the file.
fn read_line(reader: &mut BufReader<File>) -> std::io::Result<Option<String>> {
    let mut line = String::new();
    Ok((reader.read_line(&mut line)? > 0).then_some(line))
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> ReplayError + '_ {
    move |source| ReplayError::Io {
        path: path.to_path_buf(),
        source,
    }
}

impl SegmentReader {
    pub fn open(path: &Path) -> Result<SegmentReader, ReplayError> {
        let f = File::open(path).map_err(io(path))?;
        let mut reader = BufReader::with_capacity(1 << 16, f);
        let corrupt = |reason: String| ReplayError::Corrupt {
            path: path.to_path_buf(),
            line: 1,
            reason,
        };
        let first = read_line(&mut reader)
            .map_err(io(path))?
            .ok_or_else(|| corrupt("empty file, no header".into()))?;
        let header: Header =
            serde_json::from_str(&first).map_err(|e| corrupt(format!("bad header: {e}")))?;
        if header.type_ != "header" {
            return Err(corrupt("the first line is not a header".into()));
        }
        if header.schema > SCHEMA_VERSION {
            return Err(ReplayError::Schema {
                path: path.to_path_buf(),
                found: header.schema,
            });
        }
        if config_hash(&header.config) != header.config_hash {
            return Err(ReplayError::ConfigHash {
                path: path.to_path_buf(),
            });
        }
        Ok(SegmentReader {
            path: path.to_path_buf(),
            header,
            reader,
            line_no: 1,
            truncated_bytes: None,
        })
    }

    /// The next line; None at the end. A last line without its newline that does not parse
    /// ends the segment (a write cut short: the writer ends every record with one); any other
    /// line that does not parse, the last one included, is corruption.
    pub fn next_line(&mut self) -> Result<Option<Line>, ReplayError> {
        let Some(raw) = read_line(&mut self.reader).map_err(io(&self.path))? else {
            return Ok(None);
        };
        let complete = raw.ends_with('\n');
        let text = raw.trim_end_matches(['\n', '\r']);
        self.line_no += 1;
        let parsed = serde_json::from_str::<Value>(text)
            .map_err(|e| e.to_string())
            .and_then(|v| match v.get("type").and_then(Value::as_str) {
                Some("tick") => serde_json::from_value::<TickRecord>(v)
                    .map(|t| Line::Tick(Box::new(t)))
                    .map_err(|e| format!("bad tick record: {e}")),
                Some("event") => Ok(Line::Event(v)),
                Some("header") => Err("a header in the middle of a segment".into()),
                _ => Err("a line without a known `type`".into()),
            });
        match parsed {
            Ok(l) => Ok(Some(l)),
            Err(reason) => {
                if !complete {
                    self.truncated_bytes = Some(text.len());
                    Ok(None)
                } else {
                    Err(ReplayError::Corrupt {
                        path: self.path.clone(),
                        line: self.line_no,
                        reason,
                    })
                }
            }
        }
    }
}

/// The segment files of `path` (a file, or every `rsu-*.jsonl` of a directory), grouped by
/// run and ordered by segment number.
pub fn runs(path: &Path) -> Result<Vec<Vec<PathBuf>>, ReplayError> {
    let files: Vec<PathBuf> = if path.is_dir() {
        let mut v: Vec<PathBuf> = std::fs::read_dir(path)
            .map_err(io(path))?
            .filter_map(Result::ok)
            .map(|e| e.path())
            .filter(|p| is_segment_name(p))
            // An empty file holds nothing (a writer killed before its header reached the
            // disk); it does not make the rest unreadable.
            .filter(|p| std::fs::metadata(p).map_or(true, |m| m.len() > 0))
            .collect();
        v.sort();
        if v.is_empty() {
            return Err(ReplayError::Empty {
                path: path.to_path_buf(),
            });
        }
        v
    } else {
        vec![path.to_path_buf()]
    };
    let mut by_run: BTreeMap<(u64, String), Vec<(u32, PathBuf)>> = BTreeMap::new();
    for f in files {
        let h = SegmentReader::open(&f)?.header;
        by_run
            .entry((h.started_at_ms, h.run_id))
            .or_default()
            .push((h.segment, f));
    }
    Ok(by_run
        .into_values()
        .map(|mut v| {
            v.sort();
            v.into_iter().map(|(_, p)| p).collect()
        })
        .collect())
}

/// What a recording holds (`rsu replay` without --verify): read, not replayed.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct RecordingSummary {
    pub runs: usize,
    pub segments: usize,
    pub ticks: u64,
    pub first_tick: Option<u64>,
    pub last_tick: Option<u64>,
    /// Decisions over all ticks (a vehicle decided in a tick counts once).
    pub vehicle_ticks: u64,
    /// Ticks the engine refused.
    pub refused_ticks: u64,
    /// Ticks that carried a mode request.
    pub mode_changes: u64,
    pub events: u64,
    /// Bytes of a truncated last line that were ignored (a killed writer).
    pub truncated_bytes: usize,
}

/// Counts what every run of `path` holds; the first unreadable line is the error.
pub fn summarise(path: &Path) -> Result<RecordingSummary, ReplayError> {
    let mut s = RecordingSummary::default();
    for run in runs(path)? {
        s.runs += 1;
        for f in run {
            s.segments += 1;
            let mut r = SegmentReader::open(&f)?;
            while let Some(line) = r.next_line()? {
                match line {
                    Line::Event(_) => s.events += 1,
                    Line::Tick(t) => {
                        s.ticks += 1;
                        s.first_tick.get_or_insert(t.tick);
                        s.last_tick = Some(t.tick);
                        s.vehicle_ticks += t.decisions.len() as u64;
                        s.refused_ticks += u64::from(t.error.is_some());
                        s.mode_changes += u64::from(t.mode_request.is_some());
                    }
                }
            }
            s.truncated_bytes += r.truncated_bytes.unwrap_or(0);
        }
    }
    Ok(s)
}

/// What a verification covered.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct VerifySummary {
    pub runs: usize,
    pub segments: usize,
    /// Ticks replayed and found bit-identical (decisions and tick report).
    pub ticks_verified: u64,
    /// Of those, ticks whose solve had exhausted the daemon's wall-clock budget (replayed with
    /// the recorded number of best responses and the check at which the look-ahead was cut).
    pub budget_exhausted_verified: u64,
    /// Of those, ticks the engine refused (the same refusal reproduced).
    pub refused_verified: u64,
    pub decisions_verified: u64,
    pub events: u64,
    /// Bytes of a truncated last line that were ignored (a killed writer).
    pub truncated_bytes: usize,
}

/// Verifies every run of `path`; the first mismatch, gap or unreadable line is the error.
pub fn verify(path: &Path) -> Result<VerifySummary, ReplayError> {
    let mut sum = VerifySummary::default();
    for run in runs(path)? {
        sum.runs += 1;
        verify_run(&run, &mut sum)?;
    }
    Ok(sum)
}

fn verify_run(files: &[PathBuf], sum: &mut VerifySummary) -> Result<(), ReplayError> {
    let mut engine: Option<Engine> = None;
    let mut prev_tick: Option<u64> = None;
    for (expected_segment, f) in (0u32..).zip(files) {
        let mut r = SegmentReader::open(f)?;
        sum.segments += 1;
        let h = r.header.clone();
        if h.segment != expected_segment {
            return Err(if expected_segment == 0 {
                ReplayError::NotFromStart {
                    run_id: h.run_id,
                    segment: h.segment,
                    first_tick: h.first_tick,
                }
            } else {
                ReplayError::Gap {
                    run_id: h.run_id,
                    after: prev_tick.unwrap_or(0),
                    next: h.first_tick,
                }
            });
        }
        if engine.is_none() {
            engine = Some(
                Engine::new(h.config.clone()).map_err(|e| ReplayError::Engine {
                    path: f.clone(),
                    reason: e.to_string(),
                })?,
            );
        }
        let engine = engine.as_mut().expect("built above");
        while let Some(line) = r.next_line()? {
            let t = match line {
                Line::Event(_) => {
                    sum.events += 1;
                    continue;
                }
                Line::Tick(t) => t,
            };
            if let Some(p) = prev_tick {
                if t.tick != p + 1 {
                    return Err(ReplayError::Gap {
                        run_id: h.run_id.clone(),
                        after: p,
                        next: t.tick,
                    });
                }
            }
            prev_tick = Some(t.tick);
            replay_tick(engine, &h, &t, sum)?;
        }
        if let Some(b) = r.truncated_bytes {
            sum.truncated_bytes += b;
        }
    }
    Ok(())
}

fn mismatch(tick: u64, vehicle: Option<&str>, field: &str, rec: &str, rep: &str) -> ReplayError {
    ReplayError::Mismatch {
        tick,
        vehicle: vehicle.map(str::to_string),
        field: field.to_string(),
        recorded: rec.to_string(),
        replayed: rep.to_string(),
    }
}

fn replay_tick(
    engine: &mut Engine,
    header: &Header,
    t: &TickRecord,
    sum: &mut VerifySummary,
) -> Result<(), ReplayError> {
    if let Some(m) = t.mode_request {
        // The daemon logs and ignores a refused mode change; so does the replay.
        let _ = engine.set_mode(m);
    }
    let recorded = |pointer: &str| {
        t.report
            .as_ref()
            .and_then(|r| r.pointer(pointer))
            .and_then(Value::as_u64)
    };
    // The work the tick did before its budget ran out, and where its wall-clock deadline cut
    // the order planner's look-ahead (recordings before that field: never).
    let mut budget = RecordedBudget::new(
        recorded("/stats/best_responses").unwrap_or(u64::MAX),
        recorded("/lookahead_cut_at").and_then(|k| u32::try_from(k).ok()),
    );
    let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        engine.step(&t.snapshot, &mut budget)
    }));
    if t.engine_reset {
        let mut c = header.config.clone();
        c.game.mode = engine.mode();
        *engine = Engine::new(c).map_err(|e| ReplayError::Engine {
            path: PathBuf::from(&header.run_id),
            reason: e.to_string(),
        })?;
    }
    match (&t.error, result) {
        (Some(_), Err(_)) if t.engine_reset => {}
        (Some(rec), Ok(Err(e))) => {
            let rep = format!("the engine refused the snapshot: {e}");
            if *rec != rep {
                return Err(mismatch(t.tick, None, "error", rec, &rep));
            }
            sum.refused_verified += 1;
        }
        (Some(rec), Ok(Ok(_))) => {
            return Err(mismatch(t.tick, None, "error", rec, "decisions"));
        }
        (None, Ok(Ok(out))) => compare_output(t, &out, sum)?,
        (None, Ok(Err(e))) => {
            return Err(mismatch(t.tick, None, "error", "decisions", &e.to_string()));
        }
        (rec, Err(_)) => {
            return Err(mismatch(
                t.tick,
                None,
                "error",
                rec.as_deref().unwrap_or("decisions"),
                "the engine panicked",
            ));
        }
    }
    if engine.mode() != t.mode {
        return Err(mismatch(
            t.tick,
            None,
            "mode",
            t.mode.as_str(),
            engine.mode().as_str(),
        ));
    }
    sum.ticks_verified += 1;
    Ok(())
}

fn compare_output(
    t: &TickRecord,
    out: &TickOutput,
    sum: &mut VerifySummary,
) -> Result<(), ReplayError> {
    if out.decisions.len() != t.decisions.len() {
        return Err(mismatch(
            t.tick,
            None,
            "number of decisions",
            &t.decisions.len().to_string(),
            &out.decisions.len().to_string(),
        ));
    }
    for (rec, d) in t.decisions.iter().zip(&out.decisions) {
        let rep = serde_json::to_value(d).unwrap_or(Value::Null);
        let vehicle = rec
            .get("vehicle_id")
            .and_then(Value::as_str)
            .unwrap_or(&d.vehicle_id);
        if let Some((field, a, b)) = first_difference("", rec, &rep) {
            return Err(mismatch(t.tick, Some(vehicle), &field, &a, &b));
        }
    }
    let rep = serde_json::to_value(&out.report).unwrap_or(Value::Null);
    let rec = t.report.clone().unwrap_or(Value::Null);
    if let Some((field, a, b)) = first_difference("report", &rec, &rep) {
        return Err(mismatch(t.tick, None, &field, &a, &b));
    }
    if out.report.status == SolveStatus::BudgetExhausted {
        sum.budget_exhausted_verified += 1;
    }
    sum.decisions_verified += out.decisions.len() as u64;
    Ok(())
}

/// The first place two JSON values differ, with floats compared bit for bit.
fn first_difference(path: &str, a: &Value, b: &Value) -> Option<(String, String, String)> {
    let here = || Some((path.to_string(), a.to_string(), b.to_string()));
    match (a, b) {
        (Value::Number(x), Value::Number(y)) => {
            let same = match (x.as_f64(), y.as_f64()) {
                _ if x.is_f64() || y.is_f64() => {
                    x.is_f64() == y.is_f64()
                        && x.as_f64().map(f64::to_bits) == y.as_f64().map(f64::to_bits)
                }
                _ => x == y,
            };
            if same {
                None
            } else {
                here()
            }
        }
        (Value::Object(x), Value::Object(y)) => {
            for (k, va) in x {
                let p = if path.is_empty() {
                    k.clone()
                } else {
                    format!("{path}.{k}")
                };
                match y.get(k) {
                    Some(vb) => {
                        if let Some(d) = first_difference(&p, va, vb) {
                            return Some(d);
                        }
                    }
                    None => return Some((p, va.to_string(), "(missing)".into())),
                }
            }
            y.keys()
                .find(|k| !x.contains_key(*k))
                .map(|k| (format!("{path}.{k}"), "(missing)".into(), y[k].to_string()))
        }
        (Value::Array(x), Value::Array(y)) => {
            if x.len() != y.len() {
                return Some((
                    format!("{path} (length)"),
                    x.len().to_string(),
                    y.len().to_string(),
                ));
            }
            x.iter()
                .zip(y)
                .enumerate()
                .find_map(|(i, (va, vb))| first_difference(&format!("{path}[{i}]"), va, vb))
        }
        _ if a == b => None,
        _ => here(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn floats_compare_bit_for_bit() {
        let a = json!({"x": 0.1, "v": [1, 2.5]});
        assert!(first_difference("", &a, &a.clone()).is_none());
        let next = f64::from_bits(0.1f64.to_bits() + 1);
        let b = json!({"x": next, "v": [1, 2.5]});
        let (field, _, _) = first_difference("", &a, &b).unwrap();
        assert_eq!(field, "x");
        let c = json!({"x": 0.1, "v": [1, 2.5, 3]});
        assert_eq!(first_difference("", &a, &c).unwrap().0, "v (length)");
        let z = json!({"x": 0.0});
        let nz = json!({"x": -0.0});
        assert!(first_difference("", &z, &nz).is_some(), "-0.0 is not 0.0");
    }
}
