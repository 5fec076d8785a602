//! The `ihmpc hopper` commands as a user scripts them: JSON in, JSON out, clear errors.

use std::io::Write;
use std::process::{Command, Stdio};

fn ihmpc() -> Command {
    Command::new(env!("CARGO_BIN_EXE_ihmpc"))
}

fn run_step(args: &[&str], input: &str) -> (bool, String, String) {
    let mut child = ihmpc()
        .arg("hopper")
        .arg("step")
        .args(args)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn ihmpc");
    // The program may stop reading at a refused line.
    let _ = child.stdin.take().unwrap().write_all(input.as_bytes());
    let out = child.wait_with_output().unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

const GOOD: &str = r#"{"state": [0, 0.5, 0.1, -0.2, 0.3, 1, 0, 0, 0, 0], "control": [0, 0]}"#;

#[test]
fn step_answers_every_good_line_and_names_the_bad_one() {
    let (ok, out, _) = run_step(&[], &format!("{GOOD}\n{GOOD}\n"));
    assert!(ok);
    let lines: Vec<serde_json::Value> = out.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(lines.len(), 2);
    let next = lines[0]["next_state"].as_array().unwrap();
    assert_eq!(next.len(), 10);
    // Flight from z = 0.5: one semi-implicit Euler step of gravity on the vertical speed.
    assert!((next[6].as_f64().unwrap() + 9.81 * 0.02).abs() < 1e-9);

    let bad = [
        ("{\"state\": [1, 2], \"control\": [0, 0]}", "state"),
        ("{\"state\": [0, 0.5, 0, 0, 0, 0, 0, 0, 0, 0]}", "control"),
        ("not json", "invalid JSON"),
        (
            "{\"state\": [0, 0.5, 0, 0, 0, 0, 0, 0, 0, \"x\"], \"control\": [0, 0]}",
            "state[9]",
        ),
        (
            "{\"state\": [0, 0.5, 0, 0, 0, 0, 0, 0, 0, 1e999], \"control\": [0, 0]}",
            "out of range",
        ),
        (
            "{\"state\": [0, 0.5, 0, 0, 0, 0, 0, 0, 0, NaN], \"control\": [0, 0]}",
            "invalid JSON",
        ),
    ];
    for (line, what) in bad {
        let (ok, out, err) = run_step(&[], &format!("{GOOD}\n{line}\n{GOOD}\n"));
        assert!(!ok, "accepted {line}");
        assert_eq!(out.lines().count(), 1, "the good first line must be answered");
        assert!(
            err.contains("line 2") && err.contains(what),
            "stderr for {line}: {err}"
        );
    }
}

#[test]
fn no_contact_and_config_change_the_answer() {
    let low = r#"{"state": [0, 0.06, 0, 0, 0, 0, -1, 0, 0, 0], "control": [0, 0]}"#;
    let (_, with_ground, _) = run_step(&[], &format!("{low}\n"));
    let (_, without, _) = run_step(&["--no-contact"], &format!("{low}\n"));
    let vz = |s: &str| {
        serde_json::from_str::<serde_json::Value>(s.trim()).unwrap()["next_state"][6]
            .as_f64()
            .unwrap()
    };
    assert!(vz(&with_ground) > -0.5 && (vz(&without) + 1.0 + 9.81 * 0.02).abs() < 1e-9);
    let (ok, _, err) = run_step(&["--config", "no/such/file.toml"], "");
    assert!(!ok && err.contains("no/such/file.toml"));
}

#[test]
fn model_prints_segments_and_layout() {
    let out = ihmpc()
        .args(["hopper", "model", "--json", "--top-length", "0.8"])
        .output()
        .unwrap();
    assert!(out.status.success());
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let segs = v["segments"].as_array().unwrap();
    assert_eq!(segs.len(), 3);
    assert_eq!(segs[2]["length_m"].as_f64().unwrap(), 0.8);
    assert!((segs[0]["mass_kg"].as_f64().unwrap() - 8.77).abs() < 0.005);
    assert_eq!(v["state_layout"].as_array().unwrap().len(), 10);
    assert_eq!(v["state_layout"][2]["name"], "theta0");
    let bad = ihmpc()
        .args(["hopper", "model", "--top-length=-0.8"])
        .output()
        .unwrap();
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("top_length"));
}

/// Twelve states of a chain sliding and tipping over, for the drawing tests.
fn drawn_states() -> Vec<Vec<f64>> {
    (0..12)
        .map(|i| {
            vec![
                0.05 * i as f64,
                0.4,
                0.1 * i as f64,
                -0.3,
                0.4,
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
            ]
        })
        .collect()
}

#[test]
fn draw_writes_the_figures() {
    let dir = std::env::temp_dir().join(format!("ihmpc-hopper-draw-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let states = drawn_states();
    let traj = serde_json::json!({"time_step": 0.02, "states": states});
    let path = dir.join("traj.json");
    std::fs::write(&path, traj.to_string()).unwrap();
    let out = ihmpc()
        .args(["hopper", "draw", "--frames", "4", "--trajectory"])
        .arg(&path)
        .arg("--out")
        .arg(dir.join("fig"))
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    for f in ["filmstrip.png", "filmstrip.svg", "animation.gif"] {
        let meta = std::fs::metadata(dir.join("fig").join(f)).unwrap();
        assert!(meta.len() > 1000, "{f} is empty");
    }
    let png = std::fs::read(dir.join("fig/filmstrip.png")).unwrap();
    assert_eq!(&png[1..4], b"PNG");
    // A state of the wrong length is named.
    std::fs::write(&path, r#"{"time_step": 0.02, "states": [[0, 1]]}"#).unwrap();
    let out = ihmpc()
        .args(["hopper", "draw", "--trajectory"])
        .arg(&path)
        .arg("--out")
        .arg(dir.join("fig"))
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("states[0]"));
    let _ = std::fs::remove_dir_all(&dir);
}

fn run_ihmpc(args: &[&str]) -> (bool, String, String) {
    let out = ihmpc().args(args).output().expect("spawn ihmpc");
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn temp_dir(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("ihmpc-cli-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn hopper_run_drives_a_given_state_and_rejects_bad_input() {
    let dir = temp_dir("run");
    let init = dir.join("init.json");
    // Upright, the foot sphere 3.6 cm up, moving forward; the digits of the second and eighth
    // numbers are ones a fast float parser reads one unit in the last place off.
    let start = [
        0.0,
        0.10613406792180187,
        0.1,
        -0.2,
        0.3,
        0.5,
        0.0,
        1.0238288950762677,
        0.0,
        0.0,
    ];
    std::fs::write(&init, serde_json::json!({ "state": start }).to_string()).unwrap();
    let out = dir.join("out");
    let (ok, stdout, err) = run_ihmpc(&[
        "hopper",
        "run",
        "--init",
        init.to_str().unwrap(),
        "--seconds",
        "2",
        "--controller",
        "mpc",
        "--no-figures",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(ok, "{err}");
    let report: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    assert!(report["success"].is_boolean());
    assert!(report["mean_speed"].as_f64().unwrap().is_finite());
    assert_eq!(report["controller"], "mpc");
    let written: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("outcome.json")).unwrap()).unwrap();
    assert_eq!(written, report);
    let traj: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("trajectory.json")).unwrap()).unwrap();
    assert_eq!(traj["states"].as_array().unwrap().len(), 101);
    // The start is read and written back exactly (the run is chaotic enough for one ulp to
    // change its outcome).
    let first: Vec<f64> = serde_json::from_value(traj["states"][0].clone()).unwrap();
    assert_eq!(first, start);

    let cases = [
        (
            r#"{"state": [0, 0.07, 0.1]}"#,
            vec![],
            "`state` must have 10 numbers",
        ),
        (
            r#"{"stat": [0, 0.07, 0, 0, 0, 0, 0, 0, 0, 0]}"#,
            vec![],
            "missing key `state`",
        ),
        ("[1, 2]", vec![], "expected an object"),
        ("{", vec![], "invalid JSON"),
        (
            r#"{"state": [0, 0.07, 0, 0, 0, 0, 0, 0, 0, 0]}"#,
            vec!["--seconds=-1"],
            "--seconds",
        ),
        (
            r#"{"state": [0, 0.07, 0, 0, 0, 0, 0, 0, 0, 0]}"#,
            vec!["--controller", "pid"],
            "pid",
        ),
        (
            r#"{"state": [0, 0.07, 0, 0, 0, 0, 0, 0, 0, 0]}"#,
            vec!["--plant-config", "/nonexistent/plant.toml"],
            "plant.toml",
        ),
    ];
    for (k, (text, extra, what)) in cases.iter().enumerate() {
        let bad = dir.join(format!("bad{k}.json"));
        std::fs::write(&bad, text).unwrap();
        let o = dir.join(format!("bad-out{k}"));
        let mut args = vec![
            "hopper",
            "run",
            "--init",
            bad.to_str().unwrap(),
            "--out",
            o.to_str().unwrap(),
        ];
        args.extend(extra.iter().copied());
        let (ok, _, err) = run_ihmpc(&args);
        assert!(!ok, "case {k} should fail");
        assert!(err.contains(what), "case {k}: expected `{what}` in: {err}");
        assert!(!o.join("outcome.json").exists(), "case {k} wrote output");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn hopper_pipeline_writes_its_summary_and_names_bad_settings() {
    let dir = temp_dir("pipeline");
    let settings = dir.join("settings.json");
    std::fs::write(
        &settings,
        r#"{"steady_seconds": 2, "recovery_trials": 3, "recovery_seconds": 2, "recovery_horizons": [],
            "push_trials": 1, "push_seconds": 2, "model_error_seconds": 2, "model_error_trials": 1,
            "model_error_sweep": [0.6], "comparison_trials": 1, "plain_mpc_horizons": [10], "figures": false}"#,
    )
    .unwrap();
    let out = dir.join("out");
    // An earlier run's figure (a folder of a version before run.json): replaced, not kept
    // beside this run without figures.
    std::fs::create_dir_all(out.join("cycle")).unwrap();
    std::fs::write(out.join("cycle/animation.gif"), "GIF89a").unwrap();
    let (ok, _, err) = run_ihmpc(&[
        "hopper",
        "--out",
        out.to_str().unwrap(),
        "--settings",
        settings.to_str().unwrap(),
        "--quiet",
    ]);
    assert!(ok, "{err}");
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert!(!out.join("cycle/animation.gif").exists());
    let manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("run.json")).unwrap()).unwrap();
    assert_eq!(s["run"], manifest["run"]);
    assert_eq!(s["run"]["settings"], s["config"]);
    let listed: Vec<&str> = manifest["files"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| f["path"].as_str().unwrap())
        .collect();
    assert!(listed.contains(&"summary.json") && listed.contains(&"recovery.json"));
    assert!(listed.contains(&"steady/trajectory.json"), "{listed:?}");
    let entries = std::fs::read_dir(&dir).unwrap().count();
    assert_eq!(entries, 2, "only settings.json and out");
    for path in [
        "/cycle/mean_speed",
        "/cycle/average_cost",
        "/cycle/paper_average_cost",
        "/cycle/target_speed",
        "/cycle/max_dynamics_residual",
        "/offline_seconds/cycle",
        "/offline_seconds/value",
        "/ihmpc/mean_speed",
        "/ihmpc/mpc_step_seconds_median",
        "/recovery/success_rate",
        "/model_error/mean_speed",
        "/plain_mpc/success_rate",
    ] {
        let v = s.pointer(path).unwrap_or_else(|| panic!("{path} missing"));
        assert!(v.as_f64().is_some_and(f64::is_finite), "{path}: {v}");
    }
    assert_eq!(s["recovery"]["trials"], 3);
    // The default gait is calibrated to 1 m/s (within the calibration's tolerance).
    let speed = s["cycle"]["mean_speed"].as_f64().unwrap();
    let tolerance = ihmpc_paper::experiments::hopper::GaitConfig::default().gait_speed_tolerance;
    assert!((speed - 1.0).abs() <= tolerance, "{speed}");
    assert_eq!(s["cycle"]["speed_calibrated"], true);
    assert!(s["model_error"]["success"].is_boolean());
    assert!(s["model_error"]["strict_success"].is_boolean());
    // Judged by the model-error criterion: the cycle's speed +- 50%.
    let tolerance = s["model_error"]["criterion"]["speed_tolerance"].as_f64().unwrap();
    assert!((tolerance - 0.5 * speed).abs() < 1e-12, "{tolerance}");
    assert_eq!(s["model_error"]["recovery_strict"]["trials"], 1);
    assert_eq!(s["model_error"]["sweep"][0]["top_length"], 0.6);
    assert_eq!(s["model_error"]["sweep"][0]["recovery"]["trials"], 1);
    assert_eq!(s["model_error"]["sweep"][0]["recovery_strict"]["trials"], 1);
    assert!(out.join("recovery.json").exists());

    for (text, field) in [
        (r#"{"recovery_seconds": -2}"#, "recovery_seconds"),
        (r#"{"horizon": 0}"#, "horizon"),
        (r#"{"recovery_trials": 0}"#, "recovery_trials"),
        (r#"{"no_such_setting": 1}"#, "no_such_setting"),
        (r#"{"starts": {"air_clearance": [1.0, 0.2]}}"#, "air_clearance"),
        (r#"{"gait": {"gait_speed": 0}}"#, "gait_speed"),
        (r#"{"gait": {"hopper": {"torque_limit": -5}}}"#, "torque_limit"),
        (r#"{"model_error_sweep": [0.6, -0.7]}"#, "model_error_sweep"),
    ] {
        std::fs::write(&settings, text).unwrap();
        let o = dir.join("bad-out");
        let (ok, _, err) = run_ihmpc(&[
            "hopper",
            "--out",
            o.to_str().unwrap(),
            "--settings",
            settings.to_str().unwrap(),
            "--quiet",
        ]);
        assert!(!ok, "{text} should fail");
        assert!(err.contains(field), "expected `{field}` in: {err}");
        assert!(!o.join("summary.json").exists());
    }
    // A fixed target speed and a calibrated gait speed exclude each other.
    let (ok, _, err) = run_ihmpc(&[
        "hopper",
        "--out",
        dir.join("bad-out").to_str().unwrap(),
        "--target-speed",
        "1",
        "--gait-speed",
        "1",
    ]);
    assert!(!ok && err.contains("--gait-speed"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn hopper_live_serves_the_page_and_the_api_then_exits() {
    use std::io::{BufRead, BufReader, Read};
    /// Stops the server however the test ends.
    struct KillOnDrop(std::process::Child);
    impl Drop for KillOnDrop {
        fn drop(&mut self) {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
    let mut child = KillOnDrop(
        ihmpc()
            .args(["hopper", "live", "--port", "0", "--paused", "--exit-after", "20"])
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .expect("spawn ihmpc"),
    );
    let mut lines = BufReader::new(child.0.stdout.take().expect("stdout")).lines();
    let first = lines.next().expect("a first line").expect("readable");
    let addr = first
        .strip_prefix("live view: http://")
        .and_then(|a| a.strip_suffix('/'))
        .unwrap_or_else(|| panic!("unexpected first line {first:?}"))
        .to_string();
    let get = |raw: &str| -> String {
        let mut s = std::net::TcpStream::connect(&addr).expect("connect");
        s.write_all(raw.as_bytes()).expect("send");
        let mut text = String::new();
        s.read_to_string(&mut text).expect("read");
        text
    };
    let page = get("GET / HTTP/1.1\r\n\r\n");
    assert!(page.starts_with("HTTP/1.1 200") && page.contains("<canvas"));
    let state = get("POST /api/step?n=3 HTTP/1.1\r\n\r\n");
    let body = state.split_once("\r\n\r\n").expect("a body").1;
    let s: serde_json::Value = serde_json::from_str(body).expect("JSON");
    assert_eq!(s["status"], "paused");
    assert_eq!(s["step"], 3);
    drop(child);

    let (ok, _, err) = run_ihmpc(&["hopper", "live", "--horizon", "0"]);
    assert!(!ok && err.contains("--horizon"), "{err}");
    let (ok, _, err) = run_ihmpc(&["hopper", "live", "--exit-after=-1"]);
    assert!(!ok && err.contains("--exit-after"), "{err}");
    let (ok, _, err) = run_ihmpc(&["hopper", "live", "--exit-after", "1e300"]);
    assert!(!ok && err.contains("--exit-after"), "{err}");
    let (ok, _, err) = run_ihmpc(&["hopper", "live", "--horizon", "100000000000000"]);
    assert!(!ok && err.contains("--horizon"), "{err}");
    let (ok, _, err) = run_ihmpc(&["hopper", "live", "--plant-config", "/no/such/plant.toml"]);
    assert!(!ok && err.contains("--plant-config"), "{err}");
    let (ok, _, err) = run_ihmpc(&["hopper", "live", "--host", "no such host", "--port", "1"]);
    assert!(!ok && err.contains("--host"), "{err}");
}

#[test]
fn hopper_live_stops_by_itself_after_exit_after() {
    let started = std::time::Instant::now();
    let out = ihmpc()
        .args(["hopper", "live", "--port", "0", "--exit-after", "0.5"])
        .output()
        .expect("spawn ihmpc");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(String::from_utf8_lossy(&out.stdout).starts_with("live view: http://127.0.0.1:"));
    assert!(started.elapsed().as_secs() < 60);
}

#[test]
fn step_refuses_duplicate_and_unknown_keys_and_overlong_lines() {
    let line = r#"{"state": [0, 0.5, 0.1, -0.2, 0.3, 1, 0, 0, 0, 0], "control": [0, 0]"#;
    for (extra, what) in [
        (r#", "control": [1, 1]}"#, "duplicate field `control`"),
        (r#", "controll": [1, 1]}"#, "unknown field `controll`"),
    ] {
        let (ok, out, err) = run_step(&[], &format!("{GOOD}\n{line}{extra}\n"));
        assert!(!ok && out.lines().count() == 1, "{extra}");
        assert!(err.contains("line 2") && err.contains(what), "{err}");
    }
    // Read by position before: an array is not a step line.
    let (ok, _, err) = run_step(&[], "[[0, 0.5, 0.1, -0.2, 0.3, 1, 0, 0, 0, 0], [0, 0]]\n");
    assert!(!ok && err.contains("expected an object"), "{err}");
    // A line longer than the bound (16 MiB here) is refused after reading 1 MiB of it.
    let long = format!("{{\"state\": [{}]}}\n", " ".repeat(16 << 20));
    let (ok, out, err) = run_step(&[], &format!("{GOOD}\n{long}"));
    assert!(!ok && out.lines().count() == 1);
    assert!(
        err.contains("line 2") && err.contains("longer than 1048576 bytes"),
        "{err}"
    );
}

#[test]
fn step_report_gives_energy_and_contact_impulses() {
    let low = r#"{"state": [0, 0.06, 0, 0, 0, 0, -1, 0, 0, 0], "control": [0, 0]}"#;
    let (ok, out, err) = run_step(&["--report"], &format!("{low}\n{GOOD}\n"));
    assert!(ok, "{err}");
    let lines: Vec<serde_json::Value> = out.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    let (_, plain, _) = run_step(&[], &format!("{low}\n"));
    let plain: serde_json::Value = serde_json::from_str(plain.trim()).unwrap();
    assert_eq!(lines[0]["next_state"], plain["next_state"]);
    // Landing: the foot's lower sphere takes an upward impulse, the others none.
    assert_eq!(lines[0]["in_contact"], true);
    let impulses = lines[0]["impulses"].as_array().unwrap();
    assert_eq!(impulses.len(), 6);
    assert_eq!(impulses[0]["sphere"], "foot_lower");
    assert!(impulses[0]["normal"].as_f64().unwrap() > 0.0);
    // The landing loses energy; a step in flight keeps it (no torque, no work) up to the
    // integrator's error.
    let e = |l: &serde_json::Value, k: &str| l[k].as_f64().unwrap();
    assert!(e(&lines[0], "next_energy") < e(&lines[0], "energy"));
    assert_eq!(lines[1]["in_contact"], false);
    assert!(impulses.iter().skip(1).all(|c| c["normal"] == 0.0));
    assert!(
        lines[1]["impulses"]
            .as_array()
            .unwrap()
            .iter()
            .all(|c| c["normal"] == 0.0)
    );
    assert!(
        (e(&lines[1], "next_energy") - e(&lines[1], "energy") - e(&lines[1], "torque_work")).abs()
            < 1e-3 * e(&lines[1], "energy")
    );
}

#[test]
fn draw_draws_as_many_frames_as_asked_and_refuses_a_zero_stride() {
    let dir = temp_dir("draw-frames");
    let states = drawn_states();
    let path = dir.join("traj.json");
    std::fs::write(
        &path,
        serde_json::json!({"time_step": 0.02, "states": states}).to_string(),
    )
    .unwrap();
    let width = |frames: &str| {
        let out = dir.join(format!("fig{frames}"));
        let (ok, _, err) = run_ihmpc(&[
            "hopper",
            "draw",
            "--frames",
            frames,
            "--trajectory",
            path.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ]);
        assert!(ok, "{err}");
        let png = std::fs::read(out.join("filmstrip.png")).unwrap();
        u32::from_be_bytes(png[16..20].try_into().unwrap())
    };
    let (one, all) = (width("1"), width("12"));
    assert!(4 * one < all, "one frame {one} px wide, twelve {all} px");
    let init = dir.join("init.json");
    std::fs::write(&init, r#"{"state": [0, 0.5, 0.1, -0.2, 0.3, 1, 0, 0, 0, 0]}"#).unwrap();
    for cmd in [
        vec!["draw", "--trajectory", path.to_str().unwrap()],
        vec!["run", "--init", init.to_str().unwrap()],
    ] {
        let mut args = vec!["hopper"];
        args.extend(cmd);
        args.extend(["--out", "unused", "--gif-stride", "0"]);
        let (ok, _, err) = run_ihmpc(&args);
        assert!(
            !ok && err.contains("--gif-stride must be at least 1"),
            "{args:?}: {err}"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// Runs `ihmpc` and asserts that it fails fast (well before the seconds of the offline
/// stage) with `what` in its error.
fn refused_at_once(args: &[&str], what: &str) {
    let t = std::time::Instant::now();
    let (ok, _, err) = run_ihmpc(args);
    let s = t.elapsed().as_secs_f64();
    assert!(!ok, "{args:?} should fail");
    assert!(err.contains(what), "{args:?}: expected `{what}` in: {err}");
    assert!(!err.contains("panicked"), "{err}");
    assert!(s < 2.0, "{args:?} took {s} s to be refused");
}

#[test]
fn hopper_run_refuses_bad_input_before_the_offline_stage() {
    let dir = temp_dir("run-bounds");
    let init = dir.join("init.json");
    std::fs::write(&init, r#"{"state": [0, 0.5, 0.1, -0.2, 0.3, 1, 0, 0, 0, 0]}"#).unwrap();
    let plant = dir.join("plant.toml");
    std::fs::write(&plant, "time_step = 10\n").unwrap();
    let heavy = dir.join("heavy.toml");
    std::fs::write(&heavy, "density = 1e308\n").unwrap();
    let out = dir.join("out");
    let base = ["hopper", "run", "--init", init.to_str().unwrap()];
    for (extra, what) in [
        (vec!["--seconds", "1e12"], "--seconds"),
        (vec!["--seconds", "1e300"], "--seconds"),
        (vec!["--plant-config", plant.to_str().unwrap()], "time_step"),
        (vec!["--plant-config", heavy.to_str().unwrap()], "density"),
        (vec!["--gait-speed", "1e6"], "gait_speed"),
        (vec!["--target-speed", "1e6"], "target_speed"),
    ] {
        let mut args = base.to_vec();
        args.extend(["--out", out.to_str().unwrap()]);
        args.extend(extra);
        refused_at_once(&args, what);
    }
    let mut args = base.to_vec();
    args.extend(["--out", "/proc/ihmpc-no-such-folder"]);
    refused_at_once(&args, "/proc/ihmpc-no-such-folder");
    assert!(!out.join("outcome.json").exists());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn hopper_pipeline_refuses_unbounded_or_malformed_settings_at_once() {
    let dir = temp_dir("pipeline-bounds");
    let settings = dir.join("settings.json");
    let out = dir.join("out");
    for (text, what) in [
        (r#"{"steady_seconds": 1e12}"#, "steady_seconds"),
        (r#"{"steady_seconds": 1e300}"#, "steady_seconds"),
        (r#"{"recovery_trials": 100000000000}"#, "recovery_trials"),
        (r#"{"push_trials": 0}"#, "push_trials"),
        (r#"{"comparison_trials": 0}"#, "comparison_trials"),
        (r#"{"pushes": {"per_trial": 100000000000}}"#, "per_trial"),
        (r#"{"gait": {"steps": 100000000}}"#, "steps"),
        (r#"{"gait": {"gait_speed": 1e6}}"#, "gait_speed"),
        (r#"[{}, 0]"#, "must be a JSON object"),
        (r#"[]"#, "must be a JSON object"),
        (r#"{"seed": 1, "seed": 2}"#, "duplicate field `seed`"),
    ] {
        std::fs::write(&settings, text).unwrap();
        refused_at_once(
            &[
                "hopper",
                "--out",
                out.to_str().unwrap(),
                "--settings",
                settings.to_str().unwrap(),
                "--quiet",
            ],
            what,
        );
        assert!(!out.join("summary.json").exists());
    }
    refused_at_once(
        &["hopper", "--out", "/proc/ihmpc-no-such-folder", "--quiet"],
        "/proc/ihmpc-no-such-folder",
    );
    let _ = std::fs::remove_dir_all(&dir);
}
