//! What a simulation shows people: the paper-style tables, `trajectories.csv`, and SVG plots
//! like the paper's figures (paths in the plane, speed over time, distance along the route over
//! time), written by hand so they need no plotting library.

use super::{SimResult, TrajectoryRow};
use crate::engine::Intersection;
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

/// The paper-style tables and a summary, as text.
pub fn table(r: &SimResult) -> String {
    let mut o = String::new();
    let _ = writeln!(
        o,
        "scenario {}  mode {}  seed {}  {:.1} s  {} ticks",
        r.scenario, r.mode, r.seed, r.duration_s, r.ticks
    );
    let many = r.vehicles.len() > MANY_VEHICLES;
    if !many {
        vehicle_rows(&mut o, r);
    }
    let _ = writeln!(o, "\nsystem velocity RMS {:.2} m/s", r.system_v_rms_mps);
    pair_rows(&mut o, r, many);
    summary_lines(&mut o, r);
    o
}

/// Above this many vehicles the table leaves out the per-vehicle rows and shows only the
/// pairs with the lowest TTC.
const MANY_VEHICLES: usize = 30;

/// One row per vehicle: its route, κ and the paper's speed, acceleration and jerk measures.
fn vehicle_rows(o: &mut String, r: &SimResult) {
    let _ = writeln!(
        o,
        "\n{:<8} {:<22} {:>5} {:>7} {:>7} {:>7} {:>7} {:>8} {:>8} {:>7} {:>7}",
        "vehicle",
        "route",
        "kappa",
        "v max",
        "v rms",
        "|a| max",
        "a rms",
        "jerk max",
        "jerk rms",
        "travel",
        "delay"
    );
    let _ = writeln!(
        o,
        "{:<8} {:<22} {:>5} {:>7} {:>7} {:>7} {:>7} {:>8} {:>8} {:>7} {:>7}",
        "", "", "", "m/s", "m/s", "m/s²", "m/s²", "m/s³", "m/s³", "s", "s"
    );
    for v in &r.vehicles {
        let _ = writeln!(
            o,
            "{:<8} {:<22} {:>5.2} {:>7.2} {:>7.2} {:>7.2} {:>7.2} {:>8.2} {:>8.2} {:>7.2} {:>7.2}{}",
            v.id,
            v.route,
            v.kappa,
            v.v_max_mps,
            v.v_rms_mps,
            v.a_max_mps2,
            v.a_rms_mps2,
            v.jerk_max_mps3,
            v.jerk_rms_mps3,
            v.travel_time_s,
            v.delay_s,
            if v.compliant { "" } else { "  (adversary)" }
        );
    }
}

/// The pairs, lowest TTC first (the ten lowest when there are many vehicles).
fn pair_rows(o: &mut String, r: &SimResult, many: bool) {
    let mut pairs: Vec<_> = r.pairs.iter().collect();
    pairs.sort_by(|a, b| {
        a.min_ttc_s
            .unwrap_or(f64::INFINITY)
            .total_cmp(&b.min_ttc_s.unwrap_or(f64::INFINITY))
    });
    let shown = if many { 10 } else { pairs.len() };
    if !pairs.is_empty() {
        let _ = writeln!(
            o,
            "\n{:<8} {:<8} {:<10} {:>10} {:>9} {:>11} {:>10} {:>7} {:>10}{}",
            "pair",
            "",
            "kind",
            "min dist m",
            "min TTC s",
            "start TTC s",
            "min dTTC s",
            "PET s",
            "body PET s",
            if many { "   (10 lowest TTC)" } else { "" }
        );
        for p in pairs.iter().take(shown) {
            let f = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.2}"));
            let _ = writeln!(
                o,
                "{:<8} {:<8} {:<10} {:>10.2} {:>9} {:>11} {:>10} {:>7} {:>10}",
                p.a,
                p.b,
                p.kind,
                p.min_distance_m,
                f(p.min_ttc_s),
                f(p.start_ttc_s),
                f(p.min_dttc_s),
                f(p.pet_s),
                f(p.pet_body_s)
            );
        }
    }
}

/// The run's safety, traffic and solver counts.
fn summary_lines(o: &mut String, r: &SimResult) {
    let _ = writeln!(
        o,
        "\ncollisions {} (with adversaries {})  gridlocks {} (circular waits {}; ticks with a wait cycle {})  long stops {} (longest wait {:.1} s; blocked by adversaries {})",
        r.collisions,
        r.collisions_with_adversaries,
        r.gridlocks,
        r.circular_waits,
        r.wait_cycle_ticks,
        r.long_stops,
        r.longest_wait_s,
        r.blocked_by_adversaries,
    );
    let _ = writeln!(
        o,
        "emergency stops {} ({:.3} per vehicle)  hard brakes {} ({:.3})  comfort exceedances {} ({:.3} per vehicle)  conflicts {} ({:.1} per 1000 vehicles)  min TTC {}",
        r.emergency_stops,
        r.emergency_stops_per_vehicle,
        r.hard_brakes,
        r.hard_brakes_per_vehicle,
        r.comfort_exceedances,
        r.comfort_exceedances_per_vehicle,
        r.conflicts,
        r.conflicts_per_1000_vehicles,
        r.min_ttc_s().map_or("-".into(), |v| format!("{v:.2} s"))
    );
    let _ = writeln!(
        o,
        "off their path by more than the conflict-area margin {}  farthest {:.2} m",
        r.off_path, r.max_offpath_m
    );
    let _ = writeln!(
        o,
        "after the {:.0} s warm-up: throughput {:.0} veh/h  delay mean {:.2} p50 {:.2} p95 {:.2} max {:.2} s (n = {})  LOS {}  queue p95 {:.0} veh",
        r.warmup_s,
        r.throughput_vph,
        r.delay_s.mean,
        r.delay_s.p50,
        r.delay_s.p95,
        r.delay_s.max,
        r.delay_s.count,
        r.los.unwrap_or("-"),
        r.queue_length_p95_veh
    );
    let _ = writeln!(
        o,
        "completed {}  waiting to enter {}  simulated {:.1}x real time",
        r.completed, r.waiting_to_enter, r.sim_speed_x
    );
    let _ = writeln!(
        o,
        "solve ms mean {:.3} p50 {:.3} p99 {:.3} max {:.3}  fallbacks {}  overrides {}  giving way {}",
        r.solve_ms.mean,
        r.solve_ms.p50,
        r.solve_ms.p99,
        r.solve_ms.max,
        r.fallbacks,
        r.overrides,
        r.giving_way
    );
}

/// Writes `trajectories.csv` and the three plots into `dir`.
pub fn write_outputs(dir: &Path, r: &SimResult, x: &Intersection) -> std::io::Result<()> {
    std::fs::create_dir_all(dir)?;
    let file = std::fs::File::create(dir.join("trajectories.csv"))?;
    write_trajectories(std::io::BufWriter::new(file), &r.trajectory)?;
    let by_id = group(&r.trajectory);
    std::fs::write(dir.join("paths.svg"), paths_svg(&by_id, x, &r.scenario))?;
    std::fs::write(
        dir.join("speed.svg"),
        series_svg(&by_id, |t| t.speed_mps, "speed (m/s)", &r.scenario),
    )?;
    std::fs::write(
        dir.join("distance.svg"),
        series_svg(
            &by_id,
            |t| t.route_s_m,
            "distance along route (m)",
            &r.scenario,
        ),
    )?;
    Ok(())
}

/// `trajectories.csv`: one row per vehicle per tick, the fields of [`TrajectoryRow`] as columns
/// (full precision; quoting by the `csv` crate, so reasons may hold commas and quotes).
pub fn write_trajectories<W: std::io::Write>(out: W, rows: &[TrajectoryRow]) -> csv::Result<()> {
    let mut w = csv::Writer::from_writer(out);
    for t in rows {
        w.serialize(t)?;
    }
    w.flush()?;
    Ok(())
}

fn group(rows: &[TrajectoryRow]) -> BTreeMap<&str, Vec<&TrajectoryRow>> {
    let mut m: BTreeMap<&str, Vec<&TrajectoryRow>> = BTreeMap::new();
    for r in rows {
        m.entry(r.id.as_str()).or_default().push(r);
    }
    m
}

const COLOURS: [&str; 10] = [
    "#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#17becf",
    "#7f7f7f", "#bcbd22",
];

/// Linear map from data to pixels.
struct Axis {
    lo: f64,
    hi: f64,
    p0: f64,
    p1: f64,
}

impl Axis {
    fn at(&self, v: f64) -> f64 {
        let span = (self.hi - self.lo).max(1e-9);
        self.p0 + (v - self.lo) / span * (self.p1 - self.p0)
    }
}

fn nice_ticks(lo: f64, hi: f64) -> Vec<f64> {
    let span = (hi - lo).max(1e-9);
    let raw = span / 6.0;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0]
        .iter()
        .map(|m| m * mag)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * mag);
    let mut v = (lo / step).ceil() * step;
    let mut out = Vec::new();
    while v <= hi + 1e-9 {
        out.push(v);
        v += step;
    }
    out
}

fn frame(o: &mut String, w: f64, h: f64, title: &str) {
    let _ = writeln!(
        o,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" viewBox="0 0 {w} {h}" font-family="sans-serif" font-size="12">"#
    );
    let _ = writeln!(o, r#"<rect width="{w}" height="{h}" fill="white"/>"#);
    let _ = writeln!(
        o,
        r#"<text x="{}" y="18" text-anchor="middle" font-size="14">{}</text>"#,
        w / 2.0,
        escape(title)
    );
}

fn escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

fn axes(o: &mut String, ax: &Axis, ay: &Axis, xlabel: &str, ylabel: &str) {
    let (x0, x1, y0, y1) = (ax.p0, ax.p1, ay.p0, ay.p1);
    let _ = writeln!(
        o,
        r#"<rect x="{x0}" y="{y1}" width="{}" height="{}" fill="none" stroke="black"/>"#,
        x1 - x0,
        y0 - y1
    );
    for t in nice_ticks(ax.lo, ax.hi) {
        let px = ax.at(t);
        let _ = writeln!(
            o,
            "<line x1=\"{px:.1}\" y1=\"{y0}\" x2=\"{px:.1}\" y2=\"{y1}\" stroke=\"#ddd\"/><text x=\"{px:.1}\" y=\"{}\" text-anchor=\"middle\">{}</text>",
            y0 + 16.0,
            fmt_tick(t)
        );
    }
    for t in nice_ticks(ay.lo, ay.hi) {
        let py = ay.at(t);
        let _ = writeln!(
            o,
            "<line x1=\"{x0}\" y1=\"{py:.1}\" x2=\"{x1}\" y2=\"{py:.1}\" stroke=\"#ddd\"/><text x=\"{}\" y=\"{:.1}\" text-anchor=\"end\">{}</text>",
            x0 - 6.0,
            py + 4.0,
            fmt_tick(t)
        );
    }
    let _ = writeln!(
        o,
        r#"<text x="{}" y="{}" text-anchor="middle">{}</text>"#,
        (x0 + x1) / 2.0,
        y0 + 34.0,
        escape(xlabel)
    );
    let _ = writeln!(
        o,
        r#"<text x="16" y="{}" text-anchor="middle" transform="rotate(-90 16 {})">{}</text>"#,
        (y0 + y1) / 2.0,
        (y0 + y1) / 2.0,
        escape(ylabel)
    );
}

fn fmt_tick(v: f64) -> String {
    if (v - v.round()).abs() < 1e-9 {
        format!("{}", v.round() as i64)
    } else {
        format!("{v:.1}")
    }
}

fn legend(o: &mut String, ids: &[&str], x: f64, y: f64) {
    for (k, id) in ids.iter().enumerate().take(20) {
        let c = COLOURS[k % COLOURS.len()];
        let yy = y + 16.0 * k as f64;
        let _ = writeln!(
            o,
            r#"<line x1="{x}" y1="{yy}" x2="{}" y2="{yy}" stroke="{c}" stroke-width="2"/><text x="{}" y="{}">{}</text>"#,
            x + 18.0,
            x + 22.0,
            yy + 4.0,
            escape(id)
        );
    }
}

fn polyline(o: &mut String, pts: impl Iterator<Item = (f64, f64)>, colour: &str) {
    let mut d = String::new();
    for (px, py) in pts {
        let _ = write!(d, "{px:.1},{py:.1} ");
    }
    let _ = writeln!(
        o,
        r#"<polyline points="{d}" fill="none" stroke="{colour}" stroke-width="1.8"/>"#
    );
}

/// Paths in the plane, over the conflict zone and lane centrelines.
fn paths_svg(by_id: &BTreeMap<&str, Vec<&TrajectoryRow>>, x: &Intersection, title: &str) -> String {
    let (w, h) = (720.0, 640.0);
    let r = 30.0_f64.max(x.cz_half_m * 3.0);
    let ax = Axis {
        lo: -r,
        hi: r,
        p0: 60.0,
        p1: 560.0,
    };
    let ay = Axis {
        lo: -r,
        hi: r,
        p0: 590.0,
        p1: 90.0,
    };
    let mut o = String::new();
    frame(&mut o, w, h, &format!("{title}: paths"));
    axes(&mut o, &ax, &ay, "x (m)", "y (m)");
    let c = x.cz_half_m;
    let _ = writeln!(
        o,
        "<rect x=\"{:.1}\" y=\"{:.1}\" width=\"{:.1}\" height=\"{:.1}\" fill=\"#f3f3f3\" stroke=\"#999\"/>",
        ax.at(-c),
        ay.at(c),
        ax.at(c) - ax.at(-c),
        ay.at(-c) - ay.at(c)
    );
    for route in &x.routes {
        let pts = route
            .path
            .sample(0.5)
            .into_iter()
            .filter(|(_, p)| p.x.abs() <= r && p.y.abs() <= r)
            .map(|(_, p)| (ax.at(p.x), ay.at(p.y)));
        let mut d = String::new();
        for (px, py) in pts {
            let _ = write!(d, "{px:.1},{py:.1} ");
        }
        let _ = writeln!(
            o,
            "<polyline points=\"{d}\" fill=\"none\" stroke=\"#ccc\" stroke-dasharray=\"3,3\"/>"
        );
    }
    let ids: Vec<&str> = by_id.keys().copied().collect();
    for (k, (_, rows)) in by_id.iter().enumerate() {
        let pts = rows
            .iter()
            .filter(|t| t.x_m.abs() <= r && t.y_m.abs() <= r)
            .map(|t| (ax.at(t.x_m), ay.at(t.y_m)));
        polyline(&mut o, pts, COLOURS[k % COLOURS.len()]);
    }
    legend(&mut o, &ids, 580.0, 100.0);
    o.push_str("</svg>\n");
    o
}

/// One value over time per vehicle.
fn series_svg(
    by_id: &BTreeMap<&str, Vec<&TrajectoryRow>>,
    f: impl Fn(&TrajectoryRow) -> f64,
    ylabel: &str,
    title: &str,
) -> String {
    let (w, h) = (760.0, 440.0);
    let all = by_id.values().flatten();
    let (mut t1, mut y0, mut y1) = (0.0f64, f64::INFINITY, f64::NEG_INFINITY);
    for r in all {
        t1 = t1.max(r.time_s);
        y0 = y0.min(f(r));
        y1 = y1.max(f(r));
    }
    if !y0.is_finite() {
        (y0, y1) = (0.0, 1.0);
    }
    let pad = 0.05 * (y1 - y0).max(1.0);
    let ax = Axis {
        lo: 0.0,
        hi: t1.max(1.0),
        p0: 70.0,
        p1: 600.0,
    };
    let ay = Axis {
        lo: (y0 - pad).min(0.0),
        hi: y1 + pad,
        p0: 390.0,
        p1: 40.0,
    };
    let mut o = String::new();
    frame(&mut o, w, h, &format!("{title}: {ylabel}"));
    axes(&mut o, &ax, &ay, "time (s)", ylabel);
    let ids: Vec<&str> = by_id.keys().copied().collect();
    for (k, (_, rows)) in by_id.iter().enumerate() {
        polyline(
            &mut o,
            rows.iter().map(|r| (ax.at(r.time_s), ay.at(f(r)))),
            COLOURS[k % COLOURS.len()],
        );
    }
    legend(&mut o, &ids, 620.0, 50.0);
    o.push_str("</svg>\n");
    o
}

/// The side-by-side table of `rsu compare`: one line per mode and demand.
pub fn compare_table(s: &super::compare::CompareSummary) -> String {
    let mut o = compare_rows(s);
    o.push_str(&paired_rows(s));
    o
}

/// A value and, where there is one, its standard error.
fn plus_minus(v: f64, se: Option<f64>, digits: usize) -> String {
    match se {
        Some(se) => format!("{v:.digits$} ± {se:.digits$}"),
        None => format!("{v:.digits$}"),
    }
}

/// The comparison's rows, one per mode and demand, under their header.
fn compare_rows(s: &super::compare::CompareSummary) -> String {
    let mut o = String::new();
    let _ = writeln!(
        o,
        "{:<15} {:>7} {:>5} {:>14} {:>14} {:>8} {:>8} {:>8} {:>8} {:>14} {:>4} {:>10} {:>7} {:>8} {:>8} {:>8} {:>5} {:>5} {:>8} {:>8} {:>8} {:>7}",
        "mode",
        "demand",
        "seeds",
        "throughput",
        "delay mean",
        "delay95",
        "dly max",
        "aggr dly",
        "cons dly",
        "k_e·delay",
        "LOS",
        "confl/1000",
        "min PET",
        "body PET",
        "e-stop/v",
        "hard/v",
        "coll",
        "grid",
        "waiting",
        "longest",
        "solve99",
        "speed"
    );
    let _ = writeln!(
        o,
        "{:<15} {:>7} {:>5} {:>14} {:>14} {:>8} {:>8} {:>8} {:>8} {:>14} {:>4} {:>10} {:>7} {:>8} {:>8} {:>8} {:>5} {:>5} {:>8} {:>8} {:>8} {:>7}",
        "", "veh/h", "", "veh/h", "s", "s", "s", "s", "s", "s", "", "", "s", "s", "", "", "", "", "veh", "s", "ms", "x"
    );
    for r in &s.results {
        let _ = writeln!(
            o,
            "{:<15} {:>7.0} {:>5} {:>14} {:>14} {:>8.1} {:>8.1} {:>8} {:>8} {:>14} {:>4} {:>10.1} {:>7} {:>8} {:>8.3} {:>8.3} {:>5} {:>5} {:>8.1} {:>8.1} {:>8.2} {:>7.1}",
            r.mode.as_str(),
            r.demand_vph,
            r.seeds,
            plus_minus(r.throughput_vph, r.throughput_vph_se, 0),
            r.delay_s.mean.map_or("-".to_string(), |v| plus_minus(v, r.delay_s.mean_se, 1)),
            r.delay_s.p95.map_or("-".to_string(), |v| format!("{v:.1}")),
            r.delay_s.max.map_or("-".to_string(), |v| format!("{v:.1}")),
            r.aggressive_delay_s.map_or("-".to_string(), |v| format!("{v:.1}")),
            r.conservative_delay_s.map_or("-".to_string(), |v| format!("{v:.1}")),
            r.weighted_delay_s.map_or("-".to_string(), |v| plus_minus(v, r.weighted_delay_se_s, 2)),
            r.los.unwrap_or("-"),
            r.conflicts_per_1000_vehicles,
            r.min_pet_s.map_or("-".to_string(), |v| format!("{v:.2}")),
            r.min_pet_body_s.map_or("-".to_string(), |v| format!("{v:.2}")),
            r.emergency_stops_per_vehicle,
            r.hard_brakes_per_vehicle,
            r.collisions,
            r.gridlocks,
            r.waiting_to_enter,
            r.longest_wait_s,
            r.solve_ms_p99,
            r.sim_speed_x
        );
    }
    o
}

/// Each mode against the reference on the same seeds; empty without pairs.
fn paired_rows(s: &super::compare::CompareSummary) -> String {
    let mut o = String::new();
    if let Some(reference) = s.reference.filter(|_| !s.paired.is_empty()) {
        let _ = writeln!(
            o,
            "\npaired with {} on the same seeds (mean of the per-seed differences ± its standard error)",
            reference.as_str()
        );
        let _ = writeln!(
            o,
            "{:<15} {:>7} {:>5} {:>16} {:>8} {:>16} {:>16}",
            "mode", "demand", "seeds", "delay diff s", "%", "k_e·delay diff s", "throughput diff"
        );
        for p in &s.paired {
            let _ = writeln!(
                o,
                "{:<15} {:>7.0} {:>5} {:>16} {:>8} {:>16} {:>16}",
                p.mode.as_str(),
                p.demand_vph,
                p.seeds,
                p.delay_diff_s
                    .map_or("-".to_string(), |d| plus_minus(d, p.delay_diff_se_s, 2)),
                p.delay_diff_pct
                    .map_or("-".to_string(), |v| format!("{v:+.1}")),
                p.weighted_delay_diff_s
                    .map_or("-".to_string(), |d| plus_minus(
                        d,
                        p.weighted_delay_diff_se_s,
                        2
                    )),
                plus_minus(p.throughput_diff_vph, p.throughput_diff_se_vph, 0)
            );
        }
    }
    o
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn trajectories_csv_quotes_what_needs_quoting_and_keeps_every_digit() {
        let row = |id: &str, reasons: &str| TrajectoryRow {
            time_s: 0.1,
            id: id.into(),
            x_m: -12.345678901234567,
            y_m: 2.0,
            heading_rad: 0.0,
            speed_mps: 5.5,
            accel_mps2: -0.25,
            steer_rad: 1e-9,
            route_s_m: 3.0,
            class: "RV",
            participation: 0.5,
            fallback: "none",
            overridden: true,
            priority: None,
            reasons: reasons.into(),
        };
        let rows = [row("A", "yield:B; gap:\"C\", with a comma"), row("B,2", "")];
        let mut buf = Vec::new();
        write_trajectories(&mut buf, &rows).unwrap();
        let mut rd = csv::Reader::from_reader(buf.as_slice());
        let headers: Vec<String> = rd.headers().unwrap().iter().map(String::from).collect();
        assert_eq!(headers[0], "time_s");
        assert_eq!(headers.len(), 15);
        let back: Vec<csv::StringRecord> = rd.records().map(Result::unwrap).collect();
        assert_eq!(back.len(), 2);
        assert_eq!(&back[0][14], "yield:B; gap:\"C\", with a comma");
        assert_eq!(&back[1][1], "B,2");
        assert_eq!(back[0][2].parse::<f64>().unwrap(), -12.345678901234567);
        assert_eq!(&back[0][13], "", "no priority is an empty cell");
    }
}
