//! The `rsu` binary as users and scripts call it.

use std::process::Command;

fn rsu(args: &[&str]) -> (i32, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_rsu"))
        .args(args)
        .output()
        .expect("rsu runs");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn temp_file(name: &str, text: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("rsu-it-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

#[test]
fn check_config_prints_routes_and_conflict_points() {
    let (code, out, _) = rsu(&[
        "check-config",
        concat!(env!("CARGO_MANIFEST_DIR"), "/config/default.toml"),
    ]);
    assert_eq!(code, 0);
    assert!(out.contains("routes (16)"), "{out}");
    assert!(out.contains("conflict points (46)"), "{out}");
    assert!(out.contains("M1-inside-left"));
}

#[test]
fn check_config_json_is_the_geometry() {
    let f = temp_file(
        "one-lane.toml",
        "[intersection]\nlanes_per_arm = 1\nmovements = [[\"left\", \"straight\", \"right\"]]\n",
    );
    let (code, out, err) = rsu(&["check-config", f.to_str().unwrap(), "--format", "json"]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["routes"].as_array().unwrap().len(), 12);
    assert_eq!(v["cz_half_m"], 4.0);
    assert!(!v["conflict_points"].as_array().unwrap().is_empty());
}

#[test]
fn bad_config_fails_naming_the_key() {
    for (text, key) in [
        ("[game]\nmax_sweeps = 0\n", "game.max_sweeps"),
        ("[tick]\nperiod = 100\n", "tick.period"),
        (
            "[limits]\nspeed_max_mps = \"fast\"\n",
            "limits.speed_max_mps",
        ),
        // Values the typed tree cannot take: the key is named all the same.
        ("[tick]\nperiod_ms = -1\n", "tick.period_ms"),
        ("[game]\nmode = \"chaos\"\n", "game.mode"),
        // A syntax error: where it is, on one line.
        ("[game]\nmode = \"grand\n", "line 2, column"),
    ] {
        let f = temp_file("bad.toml", text);
        let (code, out, err) = rsu(&["check-config", f.to_str().unwrap()]);
        assert_ne!(code, 0);
        assert!(out.is_empty(), "{out}");
        assert!(err.contains(key), "{err}");
        assert_eq!(err.trim().lines().count(), 1, "one-line reason: {err}");
    }
}

/// Every command that reads a configuration applies the `RSU_…` overrides, so `check-config`
/// judges what `serve` would run, and `sim` runs what it was told.
#[test]
fn environment_overrides_apply_to_every_command() {
    let f = temp_file("plain.toml", "[game]\nmax_sweeps = 12\n");
    let mut checked = 0;
    for args in [
        vec!["check-config", f.to_str().unwrap()],
        vec![
            "sim",
            "--scenario",
            "paper-case1-a",
            "--config",
            f.to_str().unwrap(),
        ],
        vec!["sim", "--scenario", "paper-case1-a"],
    ] {
        let out = Command::new(env!("CARGO_BIN_EXE_rsu"))
            .args(&args)
            .env("RSU_GAME_MAX_SWEEPS", "0")
            .output()
            .expect("rsu runs");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?} ran with max_sweeps = 0");
        assert!(err.contains("game.max_sweeps"), "{args:?}: {err}");
        checked += 1;
    }
    assert_eq!(checked, 3);
}

/// The command line's own `RSU_…` variables (`--config`, the log filter, `rsu load --token`)
/// are not configuration keys, and a configuration read beside them does not refuse them.
#[test]
fn the_command_lines_own_variables_are_not_refused_as_keys() {
    let f = temp_file("own.toml", "");
    let mut checked = 0;
    for (var, value) in [
        ("RSU_LOG", "debug"),
        ("RSU_LOAD_TOKEN", "abcdefghijklmnopqrstuv"),
        ("RSU_CONFIG", f.to_str().unwrap()),
    ] {
        let out = Command::new(env!("CARGO_BIN_EXE_rsu"))
            .args(["check-config", f.to_str().unwrap()])
            .env(var, value)
            .output()
            .expect("rsu runs");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(out.status.success(), "{var} was refused: {err}");
        checked += 1;
    }
    assert_eq!(checked, 3);
    // `rsu load` reads the token from its variable and gets as far as the (absent) server.
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let url = format!("http://127.0.0.1:{port}");
    let out = Command::new(env!("CARGO_BIN_EXE_rsu"))
        .args([
            "load",
            "--url",
            &url,
            "--vehicles",
            "1",
            "--duration-s",
            "1",
        ])
        .env("RSU_LOAD_TOKEN", "abcdefghijklmnopqrstuv")
        .output()
        .expect("rsu runs");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains(&url), "{err}");
    assert!(!err.contains("names no configuration key"), "{err}");
}

#[test]
fn geometry_that_cannot_be_driven_is_refused() {
    // Steering that cannot follow even a 30 m arc makes the left turns impossible.
    let f = temp_file("stiff.toml", "[limits]\nsteer_max_deg = 1.0\n");
    let (code, _, err) = rsu(&["check-config", f.to_str().unwrap()]);
    assert_ne!(code, 0);
    assert!(err.contains("geometry") || err.contains("radius"), "{err}");
}

#[test]
fn bench_json_has_the_contract_fields() {
    let (code, out, err) = rsu(&[
        "bench",
        "--vehicles",
        "4,8",
        "--ticks",
        "5",
        "--format",
        "json",
    ]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    let r = v["results"].as_array().unwrap();
    assert_eq!(r.len(), 2);
    assert_eq!(r[0]["vehicles"], 4);
    assert_eq!(r[1]["vehicles"], 8);
    assert_eq!(r[0]["ticks"], 5);
    assert_eq!(r[0]["gate"], true);
    for k in ["p50", "p99", "max"] {
        assert!(r[0]["solve_ms"][k].as_f64().unwrap() > 0.0);
    }
    assert!(r[0]["iterations_mean"].as_f64().unwrap() >= 1.0);
    // Every subproblem the dense method solves takes at least one iteration, and it hands
    // one on to Clarabel at 100.
    for res in r {
        let per_solve = res["qp_iterations_per_solve"].as_f64().unwrap();
        assert!((1.0..=100.0).contains(&per_solve), "{res}");
        let handed_on = res["qp_reference_solves"].as_u64().unwrap() as f64;
        let ticks = res["ticks"].as_f64().unwrap();
        let solved = res["qp_solves_mean"].as_f64().unwrap() * ticks;
        assert!(handed_on <= solved + 0.5, "{res}");
    }
}

#[test]
fn bench_of_a_paper_case_and_bad_flags() {
    let (code, out, _) = rsu(&[
        "bench",
        "--scenario",
        "paper-case3",
        "--ticks",
        "20",
        "--gate",
        "both",
    ]);
    assert_eq!(code, 0);
    assert!(out.contains("paper-case3"));
    let (code, _, err) = rsu(&["bench", "--scenario", "no-such-case"]);
    assert_ne!(code, 0);
    assert!(err.contains("no-such-case"));
    let (code, _, _) = rsu(&["bench", "--mode", "chaos"]);
    assert_ne!(code, 0);
}

#[test]
fn compare_refuses_a_reference_it_does_not_compare() {
    let (code, _, err) = rsu(&[
        "compare",
        "--modes",
        "grand,fuzzy",
        "--reference",
        "signal",
        "--seeds",
        "1",
        "--duration-s",
        "10",
    ]);
    assert_ne!(code, 0);
    assert!(err.contains("--reference signal"), "{err}");
}

/// `rsu compare` with `args` (30 s runs, warm-up 10 s) as JSON.
fn compare_json(args: &[&str]) -> serde_json::Value {
    let mut all = vec![
        "compare",
        "--duration-s",
        "30",
        "--warmup-s",
        "10",
        "--format",
        "json",
    ];
    all.extend_from_slice(args);
    let (code, out, err) = rsu(&all);
    assert_eq!(code, 0, "{err}");
    serde_json::from_str(&out).expect("stdout is JSON only")
}

#[test]
fn compare_lists_every_run_and_first_seed_shifts_the_seeds() {
    let dir = std::env::temp_dir().join(format!("rsu-it-compare-runs-{}", std::process::id()));
    let two = compare_json(&[
        "--demands-vph",
        "300",
        "--modes",
        "noncooperative,grand",
        "--seeds",
        "2",
        "--out",
        dir.to_str().unwrap(),
    ]);
    let runs = two["runs"].as_array().unwrap();
    let keys: Vec<(&str, u64)> = runs
        .iter()
        .map(|r| (r["mode"].as_str().unwrap(), r["seed"].as_u64().unwrap()))
        .collect();
    assert_eq!(
        keys,
        [
            ("noncooperative", 0),
            ("noncooperative", 1),
            ("grand", 0),
            ("grand", 1)
        ]
    );
    // Each row is the mean of its runs.
    let mut checked = 0;
    for row in two["results"].as_array().unwrap() {
        let mine: Vec<&serde_json::Value> =
            runs.iter().filter(|r| r["mode"] == row["mode"]).collect();
        let mean = |f: &dyn Fn(&serde_json::Value) -> f64| {
            mine.iter().map(|r| f(r)).sum::<f64>() / mine.len() as f64
        };
        let throughput = mean(&|r| r["throughput_vph"].as_f64().unwrap());
        let delay = mean(&|r| r["delay_mean_s"].as_f64().expect("vehicles left"));
        assert!((throughput - row["throughput_vph"].as_f64().unwrap()).abs() < 1e-9);
        assert!((delay - row["delay_s"]["mean"].as_f64().unwrap()).abs() < 1e-9);
        // So is the k_e-weighted delay, which weighs every vehicle by at most 1.
        let weighted = mean(&|r| r["weighted_delay_mean_s"].as_f64().expect("vehicles left"));
        assert!((weighted - row["weighted_delay_s"].as_f64().unwrap()).abs() < 1e-9);
        assert!(
            weighted > 0.0 && weighted < delay,
            "{weighted} against {delay}"
        );
        // The worst waits are the worst run's.
        let most = |f: &dyn Fn(&serde_json::Value) -> f64| {
            mine.iter().map(|r| f(r)).fold(f64::NEG_INFINITY, f64::max)
        };
        let delay_max = most(&|r| r["delay_max_s"].as_f64().expect("vehicles left"));
        assert_eq!(delay_max, row["delay_s"]["max"].as_f64().unwrap());
        assert!(delay_max >= row["delay_s"]["p95"].as_f64().unwrap());
        let longest = most(&|r| r["longest_wait_s"].as_f64().unwrap());
        assert_eq!(longest, row["longest_wait_s"].as_f64().unwrap());
        let long_stops: u64 = mine.iter().map(|r| r["long_stops"].as_u64().unwrap()).sum();
        assert_eq!(long_stops, row["long_stops"].as_u64().unwrap());
        checked += 1;
    }
    assert_eq!(checked, 2);
    // The CSV has the same runs, one line each, under a header.
    let csv = std::fs::read_to_string(dir.join("runs.csv")).unwrap();
    let lines: Vec<&str> = csv.lines().collect();
    assert!(lines[0].starts_with("mode,demand_vph,seed,throughput_vph,delay_mean_s"));
    assert_eq!(lines.len(), 1 + runs.len(), "{csv}");
    assert!(lines[4].starts_with("grand,300.0,1,"), "{}", lines[4]);
    // --first-seed 1 runs seed 1 alone, the same run as above.
    let one = compare_json(&[
        "--demands-vph",
        "300",
        "--modes",
        "grand",
        "--seeds",
        "1",
        "--first-seed",
        "1",
    ]);
    let alone = &one["runs"].as_array().unwrap()[..];
    assert_eq!(alone.len(), 1);
    assert_eq!(alone[0], runs[3]);
}

#[test]
fn compare_json_has_every_field_for_every_mode() {
    let dir = std::env::temp_dir().join(format!("rsu-it-compare-{}", std::process::id()));
    let v = compare_json(&[
        "--demands-vph",
        "150",
        "--seeds",
        "1",
        "--out",
        dir.to_str().unwrap(),
    ]);
    let rows = v["results"].as_array().unwrap();
    let modes: Vec<&str> = rows.iter().map(|r| r["mode"].as_str().unwrap()).collect();
    assert_eq!(
        modes,
        ["fuzzy", "noncooperative", "grand", "fcfs", "signal"]
    );
    let fields = [
        "mode",
        "demand_vph",
        "seeds",
        "throughput_vph",
        "throughput_vph_se",
        "delay_s",
        "aggressive_delay_s",
        "conservative_delay_s",
        "weighted_delay_s",
        "weighted_delay_se_s",
        "los",
        "conflicts_per_1000_vehicles",
        "min_pet_s",
        "emergency_stops_per_vehicle",
        "hard_brakes_per_vehicle",
        "off_path_per_vehicle",
        "max_offpath_m",
        "collisions",
        "gridlocks",
        "waiting_to_enter",
        "solve_ms_p99",
        "sim_speed_x",
    ];
    let mut checked = 0;
    for r in rows {
        for f in fields {
            assert!(r.get(f).is_some(), "{} lacks {f}", r["mode"]);
            checked += 1;
        }
        for f in ["mean", "mean_se", "p95"] {
            assert!(
                r["delay_s"].get(f).is_some(),
                "{} lacks delay_s.{f}",
                r["mode"]
            );
            checked += 1;
        }
        assert_eq!(r["demand_vph"], 150.0);
        assert_eq!(r["seeds"], 1);
        assert!(r["sim_speed_x"].as_f64().unwrap() > 0.0);
    }
    assert_eq!(checked, 5 * (fields.len() + 3));
    // One run per mode on the one seed.
    assert_eq!(v["runs"].as_array().unwrap().len(), 5);
    // Every other mode paired with noncooperative on the one seed.
    assert_eq!(v["reference"], "noncooperative");
    let paired = v["paired"].as_array().unwrap();
    let paired_modes: Vec<&str> = paired.iter().map(|p| p["mode"].as_str().unwrap()).collect();
    assert_eq!(paired_modes, ["fuzzy", "grand", "fcfs", "signal"]);
    for p in paired {
        assert_eq!(p["reference"], "noncooperative");
        assert!(p["delay_diff_se_s"].is_null(), "one seed has no error");
        // In 20 s after the warm-up the light may let nobody through who arrived after it.
        match p["seeds"].as_u64().unwrap() {
            1 => assert!(p["delay_diff_s"].as_f64().unwrap().is_finite()),
            0 => assert!(p["delay_diff_s"].is_null()),
            n => panic!("{n} seeds paired from one"),
        }
        assert!(p["throughput_diff_vph"].as_f64().unwrap().is_finite());
    }
    let paired_game_modes = paired[..2].iter().filter(|p| p["seeds"] == 1).count();
    assert_eq!(paired_game_modes, 2, "the game modes let vehicles through");
    let saved: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("compare.json")).unwrap()).unwrap();
    assert_eq!(saved, v);
    for svg in ["delay.svg", "throughput.svg"] {
        let text = std::fs::read_to_string(dir.join(svg)).unwrap();
        assert!(text.starts_with("<svg") && text.contains("fcfs"), "{svg}");
        assert!(
            text.contains("demand per approach lane"),
            "{svg} has its axis label"
        );
    }
}

#[test]
fn sim_json_has_the_steady_state_fields_and_adversaries_parse() {
    let (code, out, err) = rsu(&[
        "sim",
        "--scenario",
        "random",
        "--duration-s",
        "20",
        "--warmup-s",
        "5",
        "--adversary",
        "R00003:stop@4",
        "--adversary",
        "R00004:silent@9",
        "--format",
        "json",
    ]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    let top = [
        "gridlocks",
        "long_stops",
        "longest_wait_s",
        "emergency_stops_per_vehicle",
        "hard_brakes",
        "hard_brakes_per_vehicle",
        "off_path",
        "max_offpath_m",
        "conflicts_per_1000_vehicles",
        "los",
        "queue_length_p95_veh",
        "throughput_vph",
        "waiting_to_enter",
        "warmup_s",
        "sim_speed_x",
    ];
    for f in top {
        assert!(v.get(f).is_some(), "sim JSON lacks {f}");
    }
    for f in ["mean", "p50", "p95", "max"] {
        assert!(v["delay_s"][f].is_number(), "delay_s.{f}");
    }
    let pairs = v["pairs"].as_array().unwrap();
    assert!(!pairs.is_empty());
    for p in pairs {
        for f in ["min_ttc_s", "min_dttc_s", "start_ttc_s", "pet_s"] {
            assert!(p.get(f).is_some(), "pair lacks {f}");
        }
    }
    let adversaries = v["vehicles"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|x| x["compliant"] == false)
        .count();
    assert_eq!(adversaries, 2);
    assert_eq!(v["warmup_s"], 5.0);
    for bad in ["R1", "R1:fly", "R1:stop@-2"] {
        let (code, _, err) = rsu(&["sim", "--scenario", "random", "--adversary", bad]);
        assert_ne!(code, 0, "{bad}");
        assert!(
            err.contains(&format!("adversary `{bad}`")) && err.contains("--adversary"),
            "{bad}: a clear error: {err}"
        );
    }
    assert_eq!(top.len(), 15);
}

/// `rsu campaign` names the run behind each extreme, and `rsu sim` with that seed, demand and
/// `--lossy` reproduces the value: how a user replays the worst run of a campaign.
#[test]
fn a_campaigns_worst_run_replays_with_sim() {
    let (code, out, err) = rsu(&[
        "campaign",
        "--seeds",
        "2",
        "--demands-vph",
        "300",
        "--duration-s",
        "10",
        "--lossy",
        "--threads",
        "1",
        "--format",
        "json",
    ]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    let w = &v["worst"]["farthest_off_path"];
    assert_eq!(w["value"], v["max_offpath_m"], "{v}");
    let (seed, demand) = (w["seed"].to_string(), w["demand_vph"].to_string());
    let mut args = vec![
        "sim",
        "--scenario",
        "random",
        "--seed",
        &seed,
        "--demand-vph",
        &demand,
        "--duration-s",
        "10",
        "--format",
        "json",
    ];
    if w["lossy"] == true {
        args.push("--lossy");
    }
    let (code, out, err) = rsu(&args);
    assert_eq!(code, 0, "{args:?}: {err}");
    let r: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(r["max_offpath_m"], w["value"], "{args:?}");
}

/// `rsu check-config | head` and the like: a reader that goes away ends the command quietly
/// (SIGPIPE), not with a panic's backtrace. The pipe's read end is closed before `rsu` starts,
/// so every write fails (closing it after the spawn raced a fast command that had already
/// written into the pipe's buffer and exited 0).
#[cfg(unix)]
#[test]
fn a_closed_output_pipe_ends_a_command_without_a_panic() {
    use std::os::unix::process::ExitStatusExt;
    use std::process::Stdio;
    let mut checked = 0;
    for args in [&["scenarios"][..], &["check-config", "--format", "json"]] {
        let mut args = args.to_vec();
        let default = concat!(env!("CARGO_MANIFEST_DIR"), "/config/default.toml");
        if args[0] == "check-config" {
            args.insert(1, default);
        }
        let (reader, writer) = std::io::pipe().expect("a pipe");
        drop(reader);
        let out = Command::new(env!("CARGO_BIN_EXE_rsu"))
            .args(&args)
            .stdout(writer)
            .stderr(Stdio::piped())
            .output()
            .expect("rsu runs");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!stderr.contains("panicked"), "{args:?}: {stderr}");
        assert_eq!(
            out.status.signal(),
            Some(13),
            "{args:?}: SIGPIPE, {:?}",
            out.status
        );
        checked += 1;
    }
    assert_eq!(checked, 2);
}

/// Flags that would make a run meaningless or lose its result are refused before any run, with
/// a one-line reason that names the flag: repeated list values (they would count a sample
/// twice), seeds past the last one, demands out of range, an adversary no vehicle can be, a
/// bench larger than the engine takes, an `--out` that cannot be written.
#[test]
fn bad_run_flags_are_refused_before_any_run() {
    let blocker = temp_file("not-a-dir", "");
    let blocked = blocker.join("out");
    // A layout without the paper cases' routes (right and left turns only).
    let layout = temp_file(
        "turns-only.toml",
        "[intersection]\nmovements = [[\"right\"], [\"left\"]]\n",
    );
    let layout = layout.to_str().unwrap();
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (
            vec!["compare", "--seeds", "1", "--demands-vph", "150,150"],
            "--demands-vph: 150 is given twice",
        ),
        (
            vec!["compare", "--seeds", "1", "--modes", "grand,fcfs,grand"],
            "--modes: grand is given twice",
        ),
        (
            vec!["campaign", "--seeds", "1", "--demands-vph", "300,300"],
            "--demands-vph: 300 is given twice",
        ),
        (
            vec![
                "campaign",
                "--seeds",
                "3",
                "--first-seed",
                "18446744073709551615",
            ],
            "--first-seed",
        ),
        (
            vec![
                "compare",
                "--seeds",
                "2",
                "--first-seed",
                "18446744073709551615",
            ],
            "--first-seed",
        ),
        (
            vec!["compare", "--demands-vph", "1e9"],
            "--demands-vph: 1000000000",
        ),
        (
            vec!["sim", "--scenario", "random", "--demand-vph", "1e12"],
            "--demand-vph",
        ),
        (
            vec!["sim", "--scenario", "random", "--demand-vph", "0"],
            "--demand-vph",
        ),
        (
            vec!["sim", "--scenario", "random", "--adversary", "V999:ignore"],
            "--adversary V999",
        ),
        (
            vec![
                "sim",
                "--scenario",
                "paper-case2",
                "--adversary",
                "R00001:ignore",
            ],
            "its vehicles are V1",
        ),
        (
            vec!["compare", "--seeds", "1", "--adversary", "V1:ignore"],
            "--adversary V1",
        ),
        (
            vec!["bench", "--vehicles", "257", "--ticks", "1"],
            "--vehicles: 257",
        ),
        (
            vec!["sim", "--scenario", "paper-case3", "--config", layout],
            "needs route M1-inside-left",
        ),
        (
            vec!["bench", "--scenario", "paper-case2", "--config", layout],
            "needs route",
        ),
        (
            vec![
                "sim",
                "--scenario",
                "paper-case1-a",
                "--out",
                blocked.to_str().unwrap(),
            ],
            "--out",
        ),
        (
            vec![
                "compare",
                "--seeds",
                "1",
                "--out",
                blocked.to_str().unwrap(),
            ],
            "--out",
        ),
    ];
    let mut checked = 0;
    for (args, expected) in &cases {
        let started = std::time::Instant::now();
        let (code, out, err) = rsu(args);
        assert_eq!(code, 1, "{args:?}: {err}");
        assert!(out.is_empty(), "{args:?} printed {out}");
        assert!(err.contains(expected), "{args:?}: {err}");
        assert_eq!(
            err.trim().lines().count(),
            1,
            "{args:?}: one-line reason: {err}"
        );
        assert!(
            started.elapsed() < std::time::Duration::from_secs(5),
            "{args:?} ran before refusing"
        );
        checked += 1;
    }
    assert_eq!(checked, cases.len());
    // Vehicles longer than the bench's usual queue spacing are queued further apart.
    let long = temp_file("long.toml", "[vehicle]\nlength_m = 15.0\n");
    let (code, _, err) = rsu(&[
        "bench",
        "--vehicles",
        "4",
        "--ticks",
        "2",
        "--config",
        long.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    // A named random-traffic vehicle is accepted (it may come in a longer run).
    let (code, _, err) = rsu(&[
        "sim",
        "--scenario",
        "random",
        "--duration-s",
        "5",
        "--adversary",
        "R00001:ignore",
    ]);
    assert_eq!(code, 0, "{err}");
}

/// The level of service of an uncongested run is its delay's, not F: vehicles still on their
/// way through the zone at the end are not unserved demand. And a row whose seeds measured no
/// delay prints `null`, not a placeholder 0.
#[test]
fn an_uncongested_run_is_graded_by_its_delay_and_undefined_delays_are_null() {
    let (code, out, err) = rsu(&[
        "sim",
        "--scenario",
        "random",
        "--demand-vph",
        "150",
        "--duration-s",
        "60",
        "--format",
        "json",
    ]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["duration_s"], 60.0, "the run lasts its duration");
    assert!(
        v["delay_s"]["mean"].as_f64().unwrap() < 10.0,
        "{}",
        v["delay_s"]
    );
    assert_eq!(v["los"], "A", "{}", v["los"]);
    let (code, out, err) = rsu(&[
        "compare",
        "--modes",
        "fcfs",
        "--demands-vph",
        "150",
        "--seeds",
        "2",
        "--duration-s",
        "12",
        "--warmup-s",
        "8",
        "--format",
        "json",
    ]);
    assert_eq!(code, 0, "{err}");
    let s: serde_json::Value = serde_json::from_str(&out).unwrap();
    let row = &s["results"][0];
    for field in ["mean", "p95", "max"] {
        assert!(
            row["delay_s"][field].is_null(),
            "{field}: {}",
            row["delay_s"]
        );
    }
}
