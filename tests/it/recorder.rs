//! The flight recorder end to end: a daemon under `rsu load` records into a temporary
//! directory, `rsu replay --verify` re-runs the engine on it bit for bit, `rsu export --csv`
//! gives one row per vehicle per tick; a one-bit change or a missing tick fails verification;
//! a daemon killed with SIGKILL loses at most its last tick.

use crate::server::TestServer;
use intersection_manager::load::{self, LoadOptions, Protocol};
use intersection_manager::recorder::replay::{runs, Line, SegmentReader, TickRecord};
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn rsu() -> Command {
    Command::new(env!("CARGO_BIN_EXE_rsu"))
}

/// A fresh directory under the system temp dir, removed when dropped.
struct TempDir(PathBuf);

impl TempDir {
    fn new(name: &str) -> TempDir {
        let p = std::env::temp_dir().join(format!("rsu-it-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&p);
        std::fs::create_dir_all(&p).unwrap();
        TempDir(p)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn load_options(url: String, vehicles: usize, duration_s: f64) -> LoadOptions {
    LoadOptions {
        url,
        vehicles,
        duration_s,
        protocol: Protocol::Ws,
        report_hz: 10.0,
        demand_vph: None,
        seed: 11,
        token: None,
    }
}

/// `rsu sim --scenario paper-case1-a --record path`: a small recording, made in well under a
/// second.
fn record_case(path: &Path) {
    let out = rsu()
        .args(["sim", "--scenario", "paper-case1-a", "--record"])
        .arg(path)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// `rsu replay --verify path`.
fn replay_verify(path: &Path) -> std::process::Output {
    rsu()
        .args(["replay", "--verify"])
        .arg(path)
        .output()
        .unwrap()
}

/// A tick record of an empty snapshot that the engine refused (the writer's tests need only
/// records, not decisions).
fn refused_tick(tick: u64, at_ms: u64) -> intersection_manager::recorder::TickEntry {
    intersection_manager::recorder::TickEntry {
        tick,
        at_ms,
        mode_request: None,
        mode: intersection_manager::config::GameMode::Fuzzy,
        solve_ms: 0.1,
        engine_reset: false,
        snapshot: intersection_manager::engine::Snapshot {
            tick,
            vehicles: Vec::new(),
        },
        result: Err("refused for the test".into()),
    }
}

/// Every tick record of a recording (file or directory), in order.
fn ticks(path: &Path) -> (Vec<TickRecord>, usize) {
    let mut out = Vec::new();
    let mut truncated = 0;
    for run in runs(path).expect("readable recording") {
        for f in run {
            let mut r = SegmentReader::open(&f).unwrap();
            while let Some(l) = r.next_line().unwrap() {
                if let Line::Tick(t) = l {
                    out.push(*t);
                }
            }
            truncated += r.truncated_bytes.unwrap_or(0);
        }
    }
    (out, truncated)
}

fn only_segment(dir: &Path) -> PathBuf {
    let files: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    assert_eq!(files.len(), 1, "{files:?}");
    files[0].clone()
}

/// Records a short loaded run with a mode change in the middle.
async fn record_run(dir: &Path) {
    let extra = format!(
        "[recorder]\ndir = {:?}\n[tick]\ndrop_after_ms = 60000\n",
        dir.display().to_string()
    );
    let s = TestServer::start(&extra).await;
    let url = format!("http://{}", s.addr);
    let opts = load_options(url, 30, 2.5);
    let cfg = s.config.clone();
    let run = tokio::spawn(async move { load::run(&cfg, &opts, &|_| {}).await });
    tokio::time::sleep(Duration::from_millis(1200)).await;
    let r = s
        .call(
            "PUT",
            "/v1/mode",
            "/v1/mode",
            None,
            Some(&serde_json::json!({"mode": "grand"})),
        )
        .await;
    assert_eq!(r.status, 200, "{}", r.body);
    let summary = run.await.unwrap().expect("load runs");
    assert_eq!(summary.errors, 0, "{summary:#?}");
    let metrics = s.metrics().await;
    assert!(
        metrics.contains("rsu_recorder_active 1"),
        "recorder not active:\n{metrics}"
    );
    assert!(metrics.contains("rsu_recorder_dropped_records_total 0"));
    s.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn loaded_run_replays_bit_for_bit_and_exports_one_row_per_vehicle_tick() {
    let tmp = TempDir::new("replay");
    let dir = tmp.0.join("rec");
    record_run(&dir).await;

    let (recorded, truncated) = ticks(&dir);
    assert_eq!(truncated, 0, "a clean stop leaves no partial line");
    assert!(recorded.len() > 50, "{} ticks", recorded.len());
    for w in recorded.windows(2) {
        assert_eq!(w[1].tick, w[0].tick + 1, "ticks are contiguous");
    }
    let vehicle_ticks: usize = recorded.iter().map(|t| t.decisions.len()).sum();
    assert!(vehicle_ticks > 200, "{vehicle_ticks} vehicle-ticks");
    for t in &recorded {
        assert_eq!(
            t.decisions.len(),
            t.snapshot.vehicles.len(),
            "tick {}",
            t.tick
        );
    }
    let modes: Vec<_> = recorded.iter().filter_map(|t| t.mode_request).collect();
    assert_eq!(modes.len(), 1, "one mode request recorded: {modes:?}");

    let out = rsu()
        .args(["replay", "--verify", "--format", "json"])
        .arg(&dir)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "verify failed: {stderr}");
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["ticks_verified"], recorded.len() as u64);
    assert_eq!(v["decisions_verified"], vehicle_ticks as u64);

    let csv_path = tmp.0.join("out.csv");
    let out = rsu()
        .arg("export")
        .arg(&dir)
        .arg("--csv")
        .arg(&csv_path)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let mut rd = csv::Reader::from_path(&csv_path).unwrap();
    let headers: Vec<String> = rd.headers().unwrap().iter().map(str::to_string).collect();
    for h in [
        "time",
        "id",
        "x",
        "y",
        "angle",
        "speed",
        "class",
        "accel_cmd_mps2",
        "steer_cmd_rad",
        "priority",
        "participation",
        "fallback",
        "override_rule",
    ] {
        assert!(
            headers.iter().any(|x| x == h),
            "column {h} missing: {headers:?}"
        );
    }
    let col = |name: &str| headers.iter().position(|h| h == name).unwrap();
    let (tick_c, id_c, angle_c) = (col("tick"), col("id"), col("angle"));
    let mut rows = 0usize;
    let mut per_tick: std::collections::BTreeMap<u64, usize> = Default::default();
    for rec in rd.records() {
        let rec = rec.unwrap();
        rows += 1;
        *per_tick.entry(rec[tick_c].parse().unwrap()).or_default() += 1;
        assert!(!rec[id_c].is_empty());
        let a: f64 = rec[angle_c].parse().unwrap();
        assert!((0.0..360.0).contains(&a), "angle {a}");
    }
    assert_eq!(rows, vehicle_ticks, "one row per vehicle per tick");
    for t in &recorded {
        let n = per_tick.get(&t.tick).copied().unwrap_or(0);
        assert_eq!(n, t.decisions.len(), "rows of tick {}", t.tick);
    }
}

/// Flips the lowest bit of the first fraction digit of a vehicle's `x_m` in the middle tick
/// that has vehicles (a digit stays a digit, so the line still parses).
fn flip_one_bit(text: &mut [u8]) -> u64 {
    let s = String::from_utf8_lossy(text).into_owned();
    let mut offset = 0;
    let lines: Vec<&str> = s.split_inclusive('\n').collect();
    let candidates: Vec<usize> = lines
        .iter()
        .enumerate()
        .filter(|(_, l)| l.starts_with("{\"type\":\"tick\"") && l.contains("\"x_m\":"))
        .map(|(i, _)| i)
        .collect();
    assert!(!candidates.is_empty());
    let target = candidates[candidates.len() / 2];
    for l in &lines[..target] {
        offset += l.len();
    }
    let line = lines[target];
    let tick: serde_json::Value = serde_json::from_str(line).unwrap();
    let at = line.find("\"x_m\":").unwrap() + "\"x_m\":".len();
    let dot = at + line[at..].find('.').unwrap();
    let i = offset + dot + 1;
    assert!(text[i].is_ascii_digit());
    text[i] ^= 1;
    assert!(text[i].is_ascii_digit());
    tick["tick"].as_u64().unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn one_flipped_bit_or_a_missing_tick_fails_verification() {
    let tmp = TempDir::new("flip");
    let dir = tmp.0.join("rec");
    record_run(&dir).await;
    let seg = only_segment(&dir);
    let original = std::fs::read(&seg).unwrap();

    let mut flipped = original.clone();
    let tick = flip_one_bit(&mut flipped);
    let bad = tmp.0.join("flipped.jsonl");
    std::fs::write(&bad, &flipped).unwrap();
    let out = replay_verify(&bad);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_ne!(out.status.code(), Some(0), "a flipped bit verified");
    assert!(
        err.contains(&format!("mismatch at tick {tick}")) && err.contains("vehicle"),
        "names tick {tick} and a vehicle: {err}"
    );

    // Drop one tick line from the middle.
    let text = String::from_utf8(original.clone()).unwrap();
    let lines: Vec<&str> = text.split_inclusive('\n').collect();
    // Reports and connections are recorded between the ticks: take the middle tick line.
    let ticks: Vec<usize> = (0..lines.len())
        .filter(|&i| lines[i].starts_with("{\"type\":\"tick\""))
        .collect();
    let mid = ticks[ticks.len() / 2];
    let reports = lines
        .iter()
        .filter(|l| l.contains("\"kind\":\"report\"") && l.contains("\"accepted\":true"))
        .count();
    assert!(reports > 0, "accepted reports are recorded");
    let gap: String = lines
        .iter()
        .enumerate()
        .filter(|(i, _)| *i != mid)
        .map(|(_, l)| *l)
        .collect();
    let gapped = tmp.0.join("gap.jsonl");
    std::fs::write(&gapped, gap).unwrap();
    let out = replay_verify(&gapped);
    assert_ne!(out.status.code(), Some(0), "a missing tick verified");
    assert!(String::from_utf8_lossy(&out.stderr).contains("not contiguous"));

    // And the untouched copy still verifies (the failures above are the edits').
    let out = replay_verify(&seg);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sigkill_under_load_loses_at_most_the_last_tick() {
    let tmp = TempDir::new("kill");
    let dir = tmp.0.join("rec");
    let mut child = rsu()
        .args(["serve", "--listen", "127.0.0.1:0"])
        .env("RSU_TICK_PERIOD_MS", "20")
        .env("RSU_RECORDER_DIR", &dir)
        .env("RSU_LOG", "info")
        .stderr(Stdio::piped())
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    let stderr = child.stderr.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel::<String>();
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            let _ = tx.send(line);
        }
    });
    let addr = loop {
        let line = rx
            .recv_timeout(Duration::from_secs(10))
            .expect("a listening line");
        if let Some(rest) = line.split("addr=").nth(1) {
            break rest.split_whitespace().next().unwrap().to_string();
        }
    };
    let cfg = intersection_manager::config::Config::from_toml_str(
        "[tick]\nperiod_ms = 20\n[server]\nlisten = \"127.0.0.1:0\"\n",
    )
    .unwrap();
    let opts = load_options(format!("http://{addr}"), 40, 4.0);
    let load = tokio::spawn(async move { load::run(&cfg, &opts, &|_| {}).await });
    tokio::time::sleep(Duration::from_millis(1500)).await;
    let http = reqwest::Client::new();
    let status: serde_json::Value = http
        .get(format!("http://{addr}/v1/status"))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    let ticks_before_kill = status["ticks_run"].as_u64().unwrap();
    assert!(ticks_before_kill > 20, "{status}");
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    let _ = load.await; // the clients see the server vanish; errors are expected

    let started = Instant::now();
    let (recorded, _truncated) = ticks(&dir);
    assert!(started.elapsed() < Duration::from_secs(10));
    let last = recorded.last().expect("some ticks recorded").tick;
    assert!(
        last + 1 >= ticks_before_kill,
        "recorded up to tick {last}, but {ticks_before_kill} ticks had run before the kill"
    );
    for w in recorded.windows(2) {
        assert_eq!(w[1].tick, w[0].tick + 1);
    }
    assert!(recorded.iter().any(|t| !t.decisions.is_empty()));
    // What was written is a valid recording up to its last complete line.
    let out = rsu()
        .args(["replay", "--verify", "--format", "json"])
        .arg(&dir)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["ticks_verified"], recorded.len() as u64);
}

/// Rotation: a directory recorder closes a segment before the tick that would take it past
/// `recorder.segment_bytes`, starts the next with a header naming its first tick, and keeps
/// only the newest `recorder.keep_segments` files. Every tick the kept files hold follows the
/// one before it, and the counts add up.
#[test]
fn a_recording_rotates_its_segments_and_keeps_the_newest() {
    use intersection_manager::recorder::{Recorder, Source};
    let dir = TempDir::new("rotate");
    let mut config = intersection_manager::config::Config::default();
    config.recorder.dir = dir.0.display().to_string();
    config.recorder.segment_bytes = 65_536;
    config.recorder.keep_segments = 3;
    config.recorder.queue_records = 100_000;
    let rec = Recorder::to_dir(&config.recorder, &config, Source::Sim, None).unwrap();
    let n_ticks = 3_000u64;
    for tick in 1..=n_ticks {
        let queued = rec.tick(refused_tick(tick, tick * 100));
        assert!(queued, "tick {tick} dropped");
        if tick % 10 == 0 {
            rec.connect(tick, tick * 100);
        }
    }
    let stats = rec.finish().expect("no write error");
    assert_eq!(stats.dropped, 0);
    assert_eq!(stats.write_errors, 0);
    assert_eq!(stats.records, n_ticks + n_ticks / 10, "ticks and events");
    assert!(stats.segments >= 5, "{} segments", stats.segments);
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir.0)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    files.sort();
    assert_eq!(files.len(), 3, "kept segments: {files:?}");
    let mut last: Option<u64> = None;
    let mut checked = 0;
    for f in &files {
        let size = std::fs::metadata(f).unwrap().len();
        let mut r = SegmentReader::open(f).unwrap();
        let first_tick = r.header.first_tick;
        let mut first = None;
        while let Some(l) = r.next_line().unwrap() {
            if let Line::Tick(t) = l {
                first.get_or_insert(t.tick);
                if let Some(prev) = last {
                    assert_eq!(t.tick, prev + 1, "{}", f.display());
                }
                last = Some(t.tick);
                checked += 1;
            }
        }
        assert_eq!(
            first,
            Some(first_tick),
            "{}: header's first tick",
            f.display()
        );
        // At most one tick record and the events after it beyond the limit.
        assert!(size <= 65_536 + 4_096, "{}: {size} bytes", f.display());
        assert_eq!(r.truncated_bytes, None);
    }
    assert_eq!(last, Some(n_ticks));
    assert!(checked > 100 && checked < n_ticks, "{checked} ticks kept");
}

/// An export never harms what it reads or leaves half a file: a CSV path that is the
/// recording's own segment is refused (the segment still verifies), and an export that fails
/// half-way (a corrupt line in the middle) leaves no CSV behind, nor an old one changed.
#[test]
fn an_export_never_overwrites_its_recording_nor_leaves_a_partial_csv() {
    let dir = TempDir::new("export-safety");
    let rec = dir.0.join("case.jsonl");
    record_case(&rec);
    let before = std::fs::read(&rec).unwrap();
    let out = rsu()
        .arg("export")
        .arg(&rec)
        .arg("--csv")
        .arg(&rec)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(err.contains("is a segment of the recording"), "{err}");
    assert_eq!(
        std::fs::read(&rec).unwrap(),
        before,
        "the recording was changed"
    );
    let out = replay_verify(&rec);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // A corrupt line in the middle: the export fails, and the CSV is not there.
    let text = String::from_utf8(before).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert!(lines.len() > 20, "{} lines", lines.len());
    let mut broken = lines.clone();
    broken[lines.len() / 2] = "{\"type\": \"tick\", garbage";
    let bad = dir.0.join("bad.jsonl");
    std::fs::write(&bad, broken.join("\n") + "\n").unwrap();
    let csv = dir.0.join("out.csv");
    let mut checked = 0;
    for old in [None, Some("an old export\n")] {
        if let Some(o) = old {
            std::fs::write(&csv, o).unwrap();
        }
        let out = rsu()
            .arg("export")
            .arg(&bad)
            .arg("--csv")
            .arg(&csv)
            .output()
            .unwrap();
        assert!(!out.status.success());
        match old {
            None => assert!(!csv.exists(), "a partial CSV was left"),
            Some(o) => assert_eq!(std::fs::read_to_string(&csv).unwrap(), o),
        }
        checked += 1;
    }
    assert_eq!(checked, 2);
    let leftovers: Vec<_> = std::fs::read_dir(&dir.0)
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().ends_with(".partial"))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
}

/// A recording directory removed under a running recorder is made again and the recorder
/// writes on into a new segment, reporting the error (not writing into a deleted file); and
/// old segments are pruned in the order they were written, past segment 99999 too.
#[test]
fn a_removed_directory_is_made_again_and_pruning_follows_the_segment_numbers() {
    use intersection_manager::recorder::{Recorder, Source};
    let dir = TempDir::new("vanish");
    let rec_dir = dir.0.join("rec");
    let mut config = intersection_manager::config::Config::default();
    config.recorder.dir = rec_dir.display().to_string();
    config.recorder.queue_records = 100_000;
    let rec = Recorder::to_dir(&config.recorder, &config, Source::Sim, None).unwrap();
    let entry = |tick: u64| refused_tick(tick, tick * 100);
    let wait_for = |n: u64| {
        for _ in 0..200 {
            if rec.stats().records >= n {
                return;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        panic!("the recorder did not write {n} records");
    };
    for tick in 1..=5 {
        assert!(rec.tick(entry(tick)));
    }
    wait_for(5);
    assert!(rec.stats().writing);
    std::fs::remove_dir_all(&rec_dir).unwrap();
    for tick in 6..=10 {
        assert!(rec.tick(entry(tick)));
    }
    wait_for(10);
    let files: Vec<PathBuf> = std::fs::read_dir(&rec_dir)
        .expect("the directory was made again")
        .map(|e| e.unwrap().path())
        .collect();
    assert_eq!(files.len(), 1, "{files:?}");
    let (t, _) = ticks(&files[0]);
    assert_eq!(
        t.first().map(|t| t.tick),
        Some(6),
        "the new segment starts at tick 6"
    );
    assert_eq!(t.len(), 5);
    let stats = rec.stats();
    assert_eq!((stats.write_errors, stats.dropped), (1, 0), "{stats:?}");
    assert!(stats.writing, "writing again: {stats:?}");
    assert!(
        rec.finish().is_err(),
        "the removal is the run's first error"
    );

    // Pruning: segments 99998 … 100001 of one run, keep 3: the oldest goes, not the newest.
    let prune_dir = dir.0.join("prune");
    std::fs::create_dir_all(&prune_dir).unwrap();
    for seg in [99_998u32, 99_999, 100_000, 100_001] {
        std::fs::write(
            prune_dir.join(format!("rsu-1000000000000-1-0-{seg:05}.jsonl")),
            "",
        )
        .unwrap();
    }
    config.recorder.dir = prune_dir.display().to_string();
    config.recorder.keep_segments = 3;
    let rec = Recorder::to_dir(&config.recorder, &config, Source::Sim, None).unwrap();
    assert!(rec.tick(entry(1)));
    rec.finish().unwrap();
    let mut names: Vec<String> = std::fs::read_dir(&prune_dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(names.len(), 3, "{names:?}");
    assert!(
        !names.iter().any(|n| n.ends_with("-99998.jsonl")),
        "the oldest was kept: {names:?}"
    );
    for kept in ["-100000.jsonl", "-100001.jsonl"] {
        assert!(
            names.iter().any(|n| n.ends_with(kept)),
            "{kept} deleted: {names:?}"
        );
    }
}

/// The last line of a segment that is complete (it ends with its newline) and does not parse
/// is corruption, not a write cut short; without the newline it is a cut-short write and is
/// ignored. An empty segment file in a directory (a writer killed before its header) does
/// not make the rest of the directory unreadable.
#[test]
fn a_corrupt_last_record_fails_and_an_empty_segment_is_skipped() {
    let dir = TempDir::new("last-line");
    let rec = dir.0.join("rsu-1-2-3-00000.jsonl");
    record_case(&rec);
    let text = std::fs::read_to_string(&rec).unwrap();
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    let last = lines.last_mut().unwrap();
    *last = last.replacen("\"snapshot\":{", "\"snapshot\":\"x\",\"was\":{", 1);
    let mut checked = 0;
    for (newline, verifies) in [(true, false), (false, true)] {
        let body = lines.join("\n") + if newline { "\n" } else { "" };
        let f = dir.0.join("one.jsonl");
        std::fs::write(&f, body).unwrap();
        let out = replay_verify(&f);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.success(), verifies, "newline {newline}: {err}");
        if !verifies {
            assert!(err.contains("bad tick record"), "{err}");
        }
        checked += 1;
    }
    assert_eq!(checked, 2);
    std::fs::write(dir.0.join("rsu-1-2-3-00001.jsonl"), "").unwrap();
    std::fs::remove_file(dir.0.join("one.jsonl")).unwrap();
    let out = replay_verify(&dir.0);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// The recorder never delays a tick (ARCHITECTURE.md): with a queue of one record, ticks sent
/// faster than the writer writes are dropped at once, never waited for, and every one is
/// accounted for: written or counted as dropped.
#[test]
fn a_full_queue_drops_the_record_and_counts_it() {
    use intersection_manager::recorder::{Recorder, Source};
    let dir = TempDir::new("full-queue");
    let mut config = intersection_manager::config::Config::default();
    config.recorder.dir = dir.0.display().to_string();
    config.recorder.queue_records = 1;
    let rec = Recorder::to_dir(&config.recorder, &config, Source::Sim, None).unwrap();
    let n = 20_000u64;
    let started = Instant::now();
    let mut refused = 0u64;
    for tick in 1..=n {
        let queued = rec.tick(refused_tick(tick, tick));
        refused += u64::from(!queued);
    }
    let sending = started.elapsed();
    let stats = rec.finish().expect("no write error");
    assert!(refused > 0, "no record was dropped: the test shows nothing");
    assert_eq!(stats.dropped, refused, "{stats:?}");
    assert_eq!(stats.records + stats.dropped, n, "{stats:?}");
    // Dropping is immediate: 20,000 sends take far less than the writes would.
    assert!(sending < Duration::from_secs(5), "{sending:?}");
    // What was written is in order, with the gaps where records were dropped.
    let (written, _) = ticks(&dir.0);
    assert_eq!(written.len() as u64, stats.records);
    assert!(written.windows(2).all(|w| w[1].tick > w[0].tick));
    assert!(written.windows(2).any(|w| w[1].tick > w[0].tick + 1) || written.len() < 2);
}
