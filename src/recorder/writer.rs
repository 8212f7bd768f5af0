//! The writer: a bounded queue in front of one thread that serialises records and appends them
//! to segment files.
//!
//! The tick path only moves owned values into the queue (`try_send`); serialisation and IO
//! happen on the `rsu-recorder` thread. A full queue drops the record and counts it (the daemon
//! must never wait for a disk); the simulator uses the blocking mode instead, since it has no
//! deadline and a recording with holes cannot be verified. Every tick record is followed by a
//! flush to the OS, so a killed process loses at most the tick being written (an fsync per
//! tick would bound a power loss too, but costs a disk round trip per tick; not done).

use super::{config_hash, redacted, Header, RecorderError, PROGRAM, SCHEMA_VERSION};
use crate::config::{Config, GameMode, RecorderConfig};
use crate::engine::{Decision, Snapshot, TickOutput, TickReport};
use serde::Serialize;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{self, SyncSender, TrySendError};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use tracing::{error, info};

/// Where a recording comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Source {
    Serve,
    Sim,
}

impl Source {
    fn as_str(self) -> &'static str {
        match self {
            Source::Serve => "serve",
            Source::Sim => "sim",
        }
    }
}

/// One tick, owned, as handed to the writer.
#[derive(Debug)]
pub struct TickEntry {
    pub tick: u64,
    /// The daemon: Unix time of the decisions (ms); the simulator: simulated time (ms).
    pub at_ms: u64,
    /// The mode change applied before this tick's step, if one was requested.
    pub mode_request: Option<GameMode>,
    /// The mode in force after the step.
    pub mode: GameMode,
    pub solve_ms: f64,
    /// The engine was rebuilt from the configuration after this tick (a caught panic).
    pub engine_reset: bool,
    pub snapshot: Snapshot,
    pub result: Result<TickOutput, String>,
}

/// Something that happened between ticks, for the record; replay does not need it.
#[derive(Debug, Clone, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Event {
    /// A state report, accepted or refused with its reason code.
    Report {
        vehicle_id: String,
        accepted: bool,
        reason: Option<String>,
        at_ms: u64,
    },
    Connect {
        connection: u64,
        at_ms: u64,
    },
    Disconnect {
        connection: u64,
        vehicle_id: Option<String>,
        at_ms: u64,
    },
}

enum Msg {
    Tick(Box<TickEntry>),
    Event(Event),
}

#[derive(Debug, Default)]
struct Stats {
    dropped: AtomicU64,
    records: AtomicU64,
    bytes: AtomicU64,
    segments: AtomicU64,
    write_errors: AtomicU64,
    /// False from a failed write or segment open until a segment opens again.
    failing: std::sync::atomic::AtomicBool,
}

impl Stats {
    fn snapshot(&self) -> StatsSnapshot {
        StatsSnapshot {
            dropped: self.dropped.load(Ordering::Relaxed),
            records: self.records.load(Ordering::Relaxed),
            bytes: self.bytes.load(Ordering::Relaxed),
            segments: self.segments.load(Ordering::Relaxed),
            write_errors: self.write_errors.load(Ordering::Relaxed),
            writing: !self.failing.load(Ordering::Relaxed),
        }
    }
}

/// The recorder's counters (Prometheus `rsu_recorder_*`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct StatsSnapshot {
    /// Records dropped because the queue was full (or no segment could be opened).
    pub dropped: u64,
    pub records: u64,
    pub bytes: u64,
    pub segments: u64,
    pub write_errors: u64,
    /// Whether records are being written: no write or segment open has failed since the last
    /// segment opened.
    pub writing: bool,
}

/// The handle the tick loop (or the simulator) records through. Cloning it is cheap; the
/// writer thread ends when every clone is dropped, after writing what is queued.
#[derive(Clone)]
pub struct Recorder {
    tx: SyncSender<Msg>,
    stats: Arc<Stats>,
    blocking: bool,
    thread: Arc<Mutex<Option<JoinHandle<Option<RecorderError>>>>>,
}

impl std::fmt::Debug for Recorder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Recorder")
            .field("blocking", &self.blocking)
            .field("stats", &self.stats())
            .finish()
    }
}

enum Sink {
    /// Rotating segments `rsu-<run>-<segment>.jsonl` in a directory.
    Dir {
        dir: PathBuf,
        segment_bytes: u64,
        keep_segments: usize,
    },
    /// One file, no rotation (`rsu sim --record FILE`).
    File(PathBuf),
}

struct Segment {
    path: PathBuf,
    out: BufWriter<File>,
    bytes: u64,
}

/// Runs of this process, so two servers started in the same millisecond get distinct ids.
static RUNS: AtomicU64 = AtomicU64::new(0);

fn now_ms() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as u64)
}

impl Recorder {
    /// The daemon's recorder: segments in `rc.dir` (created if missing), at most `queue_records`
    /// waiting, dropping when full.
    pub fn to_dir(
        rc: &RecorderConfig,
        config: &Config,
        source: Source,
        tick_budget_ms: Option<u32>,
    ) -> Result<Recorder, RecorderError> {
        let dir = PathBuf::from(&rc.dir);
        std::fs::create_dir_all(&dir).map_err(|source| RecorderError::CreateDir {
            path: dir.clone(),
            source,
        })?;
        let sink = Sink::Dir {
            dir,
            segment_bytes: rc.segment_bytes,
            keep_segments: rc.keep_segments as usize,
        };
        Recorder::start(
            sink,
            config,
            source,
            tick_budget_ms,
            rc.queue_records as usize,
            false,
        )
    }

    /// One file, created (or truncated) now; blocking: nothing is ever dropped.
    pub fn to_file(
        path: &Path,
        config: &Config,
        source: Source,
        tick_budget_ms: Option<u32>,
    ) -> Result<Recorder, RecorderError> {
        File::create(path).map_err(|source| RecorderError::Write {
            path: path.to_path_buf(),
            source,
        })?;
        Recorder::start(
            Sink::File(path.to_path_buf()),
            config,
            source,
            tick_budget_ms,
            config.recorder.queue_records as usize,
            true,
        )
    }

    fn start(
        sink: Sink,
        config: &Config,
        source: Source,
        tick_budget_ms: Option<u32>,
        queue: usize,
        blocking: bool,
    ) -> Result<Recorder, RecorderError> {
        let config = redacted(config);
        let started_at_ms = now_ms();
        let header = Header {
            type_: "header".into(),
            schema: SCHEMA_VERSION,
            program: PROGRAM.into(),
            version: env!("CARGO_PKG_VERSION").into(),
            source: source.as_str().into(),
            run_id: format!(
                "{started_at_ms}-{}-{}",
                std::process::id(),
                RUNS.fetch_add(1, Ordering::Relaxed)
            ),
            segment: 0,
            first_tick: 0,
            started_at_ms,
            tick_period_ms: config.tick.period_ms,
            tick_budget_ms,
            config_hash: config_hash(&config),
            config,
        };
        let (tx, rx) = mpsc::sync_channel::<Msg>(queue.max(1));
        let stats = Arc::new(Stats::default());
        let st = stats.clone();
        let thread = std::thread::Builder::new()
            .name("rsu-recorder".into())
            .spawn(move || write_loop(rx, sink, header, &st))
            .map_err(RecorderError::Thread)?;
        Ok(Recorder {
            tx,
            stats,
            blocking,
            thread: Arc::new(Mutex::new(Some(thread))),
        })
    }

    fn send(&self, msg: Msg) -> bool {
        let ok = if self.blocking {
            self.tx.send(msg).is_ok()
        } else {
            match self.tx.try_send(msg) {
                Ok(()) => true,
                Err(TrySendError::Full(_)) | Err(TrySendError::Disconnected(_)) => false,
            }
        };
        if !ok {
            self.stats.dropped.fetch_add(1, Ordering::Relaxed);
        }
        ok
    }

    /// Queues one tick; false if it was dropped (queue full).
    pub fn tick(&self, entry: TickEntry) -> bool {
        self.send(Msg::Tick(Box::new(entry)))
    }

    /// Records a state report, accepted or refused (`reason`: the refusal's code). Meant for
    /// the one place reports are judged: `server::state::Shared::accept`, over the table's
    /// `table::VehicleTable::accept`.
    pub fn report(&self, vehicle_id: &str, accepted: bool, reason: Option<&str>, at_ms: u64) {
        self.send(Msg::Event(Event::Report {
            vehicle_id: vehicle_id.to_string(),
            accepted,
            reason: reason.map(str::to_string),
            at_ms,
        }));
    }

    /// Records a vehicle socket opening.
    pub fn connect(&self, connection: u64, at_ms: u64) {
        self.send(Msg::Event(Event::Connect { connection, at_ms }));
    }

    /// Records a vehicle socket closing (and the vehicle it was bound to, if any).
    pub fn disconnect(&self, connection: u64, vehicle_id: Option<&str>, at_ms: u64) {
        self.send(Msg::Event(Event::Disconnect {
            connection,
            vehicle_id: vehicle_id.map(str::to_string),
            at_ms,
        }));
    }

    pub fn stats(&self) -> StatsSnapshot {
        self.stats.snapshot()
    }

    /// Closes this handle and, if it is the last one, waits for the writer to write everything
    /// queued; returns the first write error, if any.
    pub fn finish(self) -> Result<StatsSnapshot, RecorderError> {
        let Recorder {
            tx, stats, thread, ..
        } = self;
        drop(tx);
        let handle = thread.lock().ok().and_then(|mut t| t.take());
        let mut first_error = None;
        if let Some(h) = handle {
            match h.join() {
                Ok(e) => first_error = e,
                Err(_) => first_error = Some(RecorderError::Panicked),
            }
        }
        let snap = stats.snapshot();
        match first_error {
            Some(e) => Err(e),
            None => Ok(snap),
        }
    }
}

/// A tick line, borrowing the entry.
#[derive(Serialize)]
struct TickLine<'a> {
    #[serde(rename = "type")]
    type_: &'static str,
    tick: u64,
    at_ms: u64,
    mode_request: Option<GameMode>,
    mode: GameMode,
    solve_ms: f64,
    engine_reset: bool,
    snapshot: &'a Snapshot,
    decisions: &'a [Decision],
    report: Option<&'a TickReport>,
    error: Option<&'a str>,
}

#[derive(Serialize)]
struct EventLine<'a> {
    #[serde(rename = "type")]
    type_: &'static str,
    #[serde(flatten)]
    event: &'a Event,
}

fn serialise(msg: &Msg, buf: &mut Vec<u8>) -> serde_json::Result<()> {
    match msg {
        Msg::Tick(t) => {
            let (decisions, report, error): (&[Decision], _, _) = match &t.result {
                Ok(out) => (&out.decisions, Some(&out.report), None),
                Err(e) => (&[], None, Some(e.as_str())),
            };
            serde_json::to_writer(
                &mut *buf,
                &TickLine {
                    type_: "tick",
                    tick: t.tick,
                    at_ms: t.at_ms,
                    mode_request: t.mode_request,
                    mode: t.mode,
                    solve_ms: t.solve_ms,
                    engine_reset: t.engine_reset,
                    snapshot: &t.snapshot,
                    decisions,
                    report,
                    error,
                },
            )
        }
        Msg::Event(e) => serde_json::to_writer(
            &mut *buf,
            &EventLine {
                type_: "event",
                event: e,
            },
        ),
    }
}

/// The writer thread. Returns the first write error (logged when it happened too).
fn write_loop(
    rx: mpsc::Receiver<Msg>,
    sink: Sink,
    header: Header,
    stats: &Stats,
) -> Option<RecorderError> {
    let mut w = SegmentWriter {
        sink,
        header,
        stats,
        segment: None,
        next_segment: 0,
        last_tick: 0,
        first_error: None,
        failing: false,
    };
    let mut buf = Vec::with_capacity(1 << 16);
    while let Ok(msg) = rx.recv() {
        buf.clear();
        if let Err(e) = serialise(&msg, &mut buf) {
            error!(error = %e, "recorder: cannot serialise a record; dropped");
            stats.dropped.fetch_add(1, Ordering::Relaxed);
            continue;
        }
        buf.push(b'\n');
        let tick = match &msg {
            Msg::Tick(t) => Some(t.tick),
            Msg::Event(_) => None,
        };
        w.write(&buf, tick);
    }
    w.finish()
}

/// The writer thread's state: the open segment, the next one's number, and the first error
/// (kept to report when the recorder closes). While `failing`, further errors are counted
/// but not logged again.
struct SegmentWriter<'a> {
    sink: Sink,
    header: Header,
    stats: &'a Stats,
    segment: Option<Segment>,
    next_segment: u32,
    last_tick: u64,
    first_error: Option<RecorderError>,
    failing: bool,
}

impl SegmentWriter<'_> {
    /// Writes one serialised record (`tick` for a tick record, None for an event), flushing
    /// after every tick; a record that cannot be written is counted as dropped.
    fn write(&mut self, buf: &[u8], tick: Option<u64>) {
        self.rotate_if_full(buf.len(), tick);
        self.reopen_if_removed(tick);
        let Some(s) = self.open_if_closed(tick) else {
            return;
        };
        let written = s.out.write_all(buf).and_then(|()| {
            if tick.is_some() {
                s.out.flush()
            } else {
                Ok(())
            }
        });
        match written {
            Ok(()) => {
                s.bytes += buf.len() as u64;
                self.stats.records.fetch_add(1, Ordering::Relaxed);
                self.stats
                    .bytes
                    .fetch_add(buf.len() as u64, Ordering::Relaxed);
                if let Some(t) = tick {
                    self.last_tick = t;
                }
            }
            Err(source) => {
                let e = RecorderError::Write {
                    path: s.path.clone(),
                    source,
                };
                self.segment = None;
                self.fail(e, "recorder: write failed; starting a new segment");
            }
        }
    }

    /// A directory sink whose open segment file was removed (the directory deleted under the
    /// daemon) would go on writing to a file nobody can read: before a tick record, such a
    /// segment is given up, counted as a failure, and the next one opens (the directory made
    /// again). Replay then starts that run at the new segment, and says so.
    fn reopen_if_removed(&mut self, tick: Option<u64>) {
        let (Some(s), Sink::Dir { .. }, Some(_)) = (&self.segment, &self.sink, tick) else {
            return;
        };
        if s.path.exists() {
            return;
        }
        let e = RecorderError::Write {
            path: s.path.clone(),
            source: std::io::Error::new(
                std::io::ErrorKind::NotFound,
                "the segment file was removed",
            ),
        };
        self.segment = None;
        // An error, not a dropped record: the record goes to the new segment.
        self.error(
            e,
            "recorder: the open segment was removed; starting a new one",
        );
    }

    /// A directory sink closes its segment (flushed on every tick already) before a tick
    /// record that would take it past `segment_bytes`.
    fn rotate_if_full(&mut self, len: usize, tick: Option<u64>) {
        if let (Some(s), Sink::Dir { segment_bytes, .. }) = (&self.segment, &self.sink) {
            if s.bytes + len as u64 > *segment_bytes && tick.is_some() {
                self.segment = None;
            }
        }
    }

    /// The open segment, opening the next one if none is; None (the record dropped) if it
    /// cannot.
    fn open_if_closed(&mut self, tick: Option<u64>) -> Option<&mut Segment> {
        if self.segment.is_some() {
            return self.segment.as_mut();
        }
        self.header.segment = self.next_segment;
        self.header.first_tick = tick.unwrap_or(self.last_tick + 1);
        match open_segment(&self.sink, &self.header, self.stats) {
            Ok(s) => {
                self.next_segment += 1;
                if self.failing {
                    info!(path = %s.path.display(), "recorder: writing again");
                    self.failing = false;
                    self.stats.failing.store(false, Ordering::Relaxed);
                }
                self.segment = Some(s);
                self.segment.as_mut()
            }
            Err(e) => {
                self.fail(
                    e,
                    "recorder: cannot open a segment; records are dropped until one opens",
                );
                None
            }
        }
    }

    /// Counts a failed write (the record dropped), logs the first of a run of them and keeps
    /// the first error of all.
    fn fail(&mut self, e: RecorderError, what: &str) {
        self.error(e, what);
        self.stats.dropped.fetch_add(1, Ordering::Relaxed);
    }

    /// Counts a write error, logs the first of a run of them and keeps the first of all.
    fn error(&mut self, e: RecorderError, what: &str) {
        if !self.failing {
            error!(error = %e, "{what}");
            self.failing = true;
            self.stats.failing.store(true, Ordering::Relaxed);
        }
        self.stats.write_errors.fetch_add(1, Ordering::Relaxed);
        self.first_error.get_or_insert(e);
    }

    /// Flushes the open segment; the first error of the whole run, if any.
    fn finish(mut self) -> Option<RecorderError> {
        if let Some(mut s) = self.segment.take() {
            if let Err(source) = s.out.flush() {
                self.first_error.get_or_insert(RecorderError::Write {
                    path: s.path,
                    source,
                });
            }
        }
        self.first_error
    }
}

fn open_segment(sink: &Sink, header: &Header, stats: &Stats) -> Result<Segment, RecorderError> {
    let path = match sink {
        Sink::Dir { dir, .. } => {
            dir.join(format!("rsu-{}-{:05}.jsonl", header.run_id, header.segment))
        }
        Sink::File(p) => p.clone(),
    };
    let werr = |source| RecorderError::Write {
        path: path.clone(),
        source,
    };
    if let Sink::Dir { dir, .. } = sink {
        // Made again if it was removed since the start ("created on demand").
        std::fs::create_dir_all(dir).map_err(|source| RecorderError::CreateDir {
            path: dir.clone(),
            source,
        })?;
    }
    let file = File::create(&path).map_err(werr)?;
    let mut out = BufWriter::with_capacity(1 << 16, file);
    let mut line = serde_json::to_vec(header)
        .map_err(|e| werr(std::io::Error::new(std::io::ErrorKind::InvalidData, e)))?;
    line.push(b'\n');
    if let Err(e) = out.write_all(&line).and_then(|()| out.flush()) {
        // No segment without its header (a full disk): replay would refuse the directory.
        drop(out);
        let _ = std::fs::remove_file(&path);
        return Err(werr(e));
    }
    stats.segments.fetch_add(1, Ordering::Relaxed);
    stats.bytes.fetch_add(line.len() as u64, Ordering::Relaxed);
    if let Sink::Dir {
        dir, keep_segments, ..
    } = sink
    {
        prune(dir, *keep_segments, &path);
    }
    Ok(Segment {
        path,
        out,
        bytes: line.len() as u64,
    })
}

/// Deletes the oldest segment files of `dir` (any run) beyond `keep`, never `current`.
fn prune(dir: &Path, keep: usize, current: &Path) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    let mut files: Vec<PathBuf> = entries
        .filter_map(Result::ok)
        .map(|e| e.path())
        .filter(|p| is_segment_name(p))
        .collect();
    files.sort_by_cached_key(|p| write_order(p));
    let excess = files.len().saturating_sub(keep);
    for p in files.into_iter().filter(|p| p != current).take(excess) {
        if let Err(e) = std::fs::remove_file(&p) {
            error!(path = %p.display(), error = %e, "recorder: cannot delete an old segment");
        }
    }
}

/// The order segment files were written in, from their names `rsu-{start ms}-{pid}-{n}-{segment}`
/// read as numbers (the segment is padded to five digits only, so names alone would put
/// segment 100000 before 99999); the name breaks ties.
fn write_order(p: &Path) -> (Vec<u64>, PathBuf) {
    let numbers = p
        .file_stem()
        .and_then(|s| s.to_str())
        .map(|s| {
            s.split('-')
                .skip(1)
                .map(|x| x.parse().unwrap_or(u64::MAX))
                .collect()
        })
        .unwrap_or_default();
    (numbers, p.to_path_buf())
}

/// Whether a path is named like a segment (`rsu-….jsonl`).
pub(crate) fn is_segment_name(p: &Path) -> bool {
    p.file_name()
        .and_then(|n| n.to_str())
        .is_some_and(|n| n.starts_with("rsu-") && n.ends_with(".jsonl"))
}
