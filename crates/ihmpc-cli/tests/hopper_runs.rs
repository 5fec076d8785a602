//! `ihmpc hopper run` and `ihmpc hopper offline`: an output folder holds one run, whole; a
//! saved offline stage gives the same runs as computing it; many starts give one outcome each,
//! the same as one run each.

use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

fn ihmpc() -> Command {
    Command::new(env!("CARGO_BIN_EXE_ihmpc"))
}

fn run(args: &[&str]) -> (bool, String, String) {
    let out = ihmpc().args(args).output().expect("spawn ihmpc");
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn run_ok(args: &[&str]) -> String {
    let (ok, out, err) = run(args);
    assert!(ok, "{args:?}: {err}");
    out
}

/// Runs `ihmpc` and asserts that it fails at once with `what` in its error.
fn refused(args: &[&str], what: &str) {
    let t = std::time::Instant::now();
    let (ok, _, err) = run(args);
    assert!(!ok, "{args:?} should fail");
    assert!(err.contains(what), "{args:?}: expected `{what}` in: {err}");
    assert!(!err.contains("panicked"), "{err}");
    assert!(
        t.elapsed().as_secs_f64() < 2.0,
        "{args:?} was not refused at once"
    );
}

fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("ihmpc-runs-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn read_json(p: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display())))
        .unwrap()
}

/// A start (upright, the foot sphere 3.6 cm up, moving forward), its forward speed `vx`.
fn start(vx: f64) -> Value {
    serde_json::json!({"state": [0.0, 0.10613406792180187, 0.1, -0.2, 0.3, vx, 0.0, 1.0238288950762677, 0.0, 0.0]})
}

/// The offline stage on defaults, computed once for the tests of this file.
fn gait() -> &'static str {
    static GAIT: OnceLock<PathBuf> = OnceLock::new();
    s(GAIT.get_or_init(|| {
        let p = Path::new(env!("CARGO_TARGET_TMPDIR")).join("hopper-gait.json");
        let out = run_ok(&["hopper", "offline", "--out", s(&p)]);
        let brief: Value = serde_json::from_str(&out).unwrap();
        assert_eq!(brief["format"], "ihmpc-hopper-offline-1");
        p
    }))
}

/// Every file under `dir`, relative paths, sorted.
fn files(dir: &Path) -> Vec<String> {
    fn walk(dir: &Path, prefix: &str, out: &mut Vec<String>) {
        for e in std::fs::read_dir(dir).unwrap() {
            let e = e.unwrap();
            let name = e.file_name().to_string_lossy().into_owned();
            let rel = if prefix.is_empty() {
                name
            } else {
                format!("{prefix}/{name}")
            };
            if e.file_type().unwrap().is_dir() {
                walk(&e.path(), &rel, out);
            } else {
                out.push(rel);
            }
        }
    }
    let mut v = Vec::new();
    walk(dir, "", &mut v);
    v.sort();
    v
}

/// Checks that `dir` is one run, whole: its `run.json` lists exactly its other files with their
/// sizes, and every JSON file that records a run records this one. Returns the run's id.
fn whole_run(dir: &Path) -> String {
    let manifest = read_json(&dir.join("run.json"));
    assert_eq!(manifest["format"], "ihmpc-run-1");
    let listed: Vec<(String, u64)> = manifest["files"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| {
            (
                f["path"].as_str().unwrap().to_string(),
                f["bytes"].as_u64().unwrap(),
            )
        })
        .collect();
    let on_disk: Vec<(String, u64)> = files(dir)
        .into_iter()
        .filter(|f| f != "run.json")
        .map(|f| {
            let n = std::fs::metadata(dir.join(&f)).unwrap().len();
            (f, n)
        })
        .collect();
    assert_eq!(listed, on_disk, "{}", dir.display());
    let mut recorded = 0;
    for (f, _) in &on_disk {
        if f.ends_with(".json") && !f.ends_with("trajectory.json") {
            assert_eq!(read_json(&dir.join(f))["run"], manifest["run"], "{f}");
            recorded += 1;
        }
    }
    assert!(recorded > 0);
    let id = manifest["run"]["id"].as_str().unwrap().to_string();
    assert!(!id.is_empty() && manifest["run"]["version"].as_str().is_some_and(|v| !v.is_empty()));
    id
}

/// The names in `dir`, sorted.
fn entries(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

/// An outcome without what differs between identical runs: the run, the planning times, and
/// the start's place in a file of many.
fn comparable(mut v: Value) -> Value {
    let o = v.as_object_mut().unwrap();
    for k in ["run", "start", "line"] {
        o.remove(k);
    }
    let outcome = o["outcome"].as_object_mut().unwrap();
    outcome.remove("median_plan_seconds");
    outcome.remove("max_plan_seconds");
    v
}

#[test]
fn a_folder_is_one_run_whole_and_an_interrupted_run_leaves_the_previous_one() {
    let dir = temp_dir("whole");
    let init = dir.join("init.json");
    std::fs::write(&init, start(0.5).to_string()).unwrap();
    let out = dir.join("out");
    let args = |seconds: &'static str, figures: bool| {
        let mut a = vec![
            "hopper",
            "run",
            "--offline",
            gait(),
            "--init",
            s(&init),
            "--seconds",
            seconds,
            "--out",
            s(&out),
        ];
        if !figures {
            a.push("--no-figures");
        }
        a.iter().map(|x| x.to_string()).collect::<Vec<_>>()
    };
    // A run with figures.
    let a: Vec<String> = args("2", true);
    run_ok(&a.iter().map(String::as_str).collect::<Vec<_>>());
    let first = whole_run(&out);
    let first_files = files(&out);
    assert!(first_files.contains(&"animation.gif".to_string()));
    // A second run, killed while it draws its figures: the first run's folder is untouched,
    // and the second run's staging folder is the only other thing there.
    let mut child = ihmpc()
        .args(args("4", true))
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let staged = || {
        entries(&dir)
            .into_iter()
            .find(|e| e.starts_with("out.tmp-"))
            .filter(|e| dir.join(e).join("trajectory.json").exists())
    };
    let t = std::time::Instant::now();
    while staged().is_none() {
        assert!(t.elapsed().as_secs() < 20, "no staged trajectory");
        assert!(
            child.try_wait().unwrap().is_none(),
            "the run ended before it was killed"
        );
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    assert_eq!(whole_run(&out), first);
    assert_eq!(files(&out), first_files);
    let leftovers: Vec<String> = entries(&dir)
        .into_iter()
        .filter(|e| !["init.json", "out"].contains(&e.as_str()))
        .collect();
    assert_eq!(leftovers.len(), 1, "{leftovers:?}");
    assert!(leftovers[0].starts_with("out.tmp-"), "{leftovers:?}");
    // A third run without figures: a new id, no old figure kept, the stale staging folder gone.
    run_ok(&args("2", false).iter().map(String::as_str).collect::<Vec<_>>());
    let third = whole_run(&out);
    assert_ne!(third, first);
    assert_eq!(files(&out), ["outcome.json", "run.json", "trajectory.json"]);
    assert_eq!(entries(&dir), ["init.json", "out"]);
    let outcome = read_json(&out.join("outcome.json"));
    assert_eq!(outcome["run"]["settings"]["figures"], false);
    assert_eq!(outcome["run"]["command"][1], "hopper");
    // A folder that is not a run's is not replaced, before any work.
    let mine = dir.join("mine");
    std::fs::create_dir_all(&mine).unwrap();
    std::fs::write(mine.join("notes.txt"), "keep").unwrap();
    refused(
        &["hopper", "run", "--init", s(&init), "--out", s(&mine)],
        "notes.txt",
    );
    assert_eq!(entries(&mine), ["notes.txt"]);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_saved_offline_stage_gives_the_same_run_as_computing_it() {
    let dir = temp_dir("offline");
    let init = dir.join("init.json");
    std::fs::write(&init, start(0.5).to_string()).unwrap();
    let plain = dir.join("plain");
    let base = [
        "hopper",
        "run",
        "--init",
        s(&init),
        "--seconds",
        "2",
        "--no-figures",
    ];
    // The run without the file, alongside the offline stage of `gait()`.
    let child = ihmpc()
        .args(base)
        .args(["--out", s(&plain)])
        .output_in_background();
    let saved = dir.join("saved");
    let mut args = base.to_vec();
    args.extend(["--offline", gait(), "--out", s(&saved)]);
    run_ok(&args);
    let out = child.join().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(
        std::fs::read(plain.join("trajectory.json")).unwrap(),
        std::fs::read(saved.join("trajectory.json")).unwrap()
    );
    let (a, b) = (
        read_json(&plain.join("outcome.json")),
        read_json(&saved.join("outcome.json")),
    );
    assert_eq!(b["run"]["settings"]["offline"], gait());
    assert_eq!(comparable(a), comparable(b));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn an_offline_file_of_other_settings_or_format_is_refused() {
    let dir = temp_dir("offline-bad");
    let init = dir.join("init.json");
    std::fs::write(&init, start(0.5).to_string()).unwrap();
    let out = dir.join("out");
    let with = |file: &str, extra: &[&str], what: &str| {
        let mut args = vec![
            "hopper",
            "run",
            "--init",
            s(&init),
            "--offline",
            file,
            "--out",
            s(&out),
        ];
        args.extend(extra);
        refused(&args, what);
        assert!(!out.exists());
    };
    with(gait(), &["--torque-limit", "100"], "gait.hopper.torque_limit");
    with(gait(), &["--target-speed", "0.8"], "made for other settings");
    let text = std::fs::read_to_string(gait()).unwrap();
    for (k, (edited, what)) in [
        (
            text.replacen("ihmpc-hopper-offline-1", "ihmpc-hopper-offline-2", 1),
            "version \"2\"",
        ),
        (
            text.replacen("ihmpc-hopper-offline-1", "something-else", 1),
            "format",
        ),
        (text[..text.len() / 2].to_string(), "invalid JSON"),
        ("{}".to_string(), "format"),
    ]
    .into_iter()
    .enumerate()
    {
        let f = dir.join(format!("bad{k}.json"));
        std::fs::write(&f, edited).unwrap();
        with(s(&f), &[], what);
    }
    with("/no/such/gait.json", &[], "/no/such/gait.json");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn json_lines_of_starts_give_one_outcome_each_as_single_runs_do() {
    let dir = temp_dir("many");
    let vxs = [0.5, 0.8, -0.3];
    let lines: Vec<String> = vxs.iter().map(|&v| start(v).to_string()).collect();
    let init = dir.join("starts.jsonl");
    // A blank line is skipped; the line numbers are the file's.
    std::fs::write(&init, format!("{}\n\n{}\n{}\n", lines[0], lines[1], lines[2])).unwrap();
    let base = [
        "hopper",
        "run",
        "--offline",
        gait(),
        "--seconds",
        "2",
        "--no-figures",
    ];
    let many = |threads: &str, out: &Path| {
        let o = ihmpc()
            .env("RAYON_NUM_THREADS", threads)
            .args(base)
            .args(["--init", s(&init), "--out", s(out)])
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        serde_json::from_slice::<Value>(&o.stdout).unwrap()
    };
    let out = dir.join("many");
    let summary = many("2", &out);
    assert_eq!(summary, read_json(&out.join("summary.json")));
    whole_run(&out);
    assert_eq!(summary["starts"], 3);
    let outcomes = summary["outcomes"].as_array().unwrap();
    assert_eq!(
        outcomes
            .iter()
            .map(|o| o["line"].as_u64().unwrap())
            .collect::<Vec<_>>(),
        [1, 3, 4]
    );
    // One thread: the same trajectories, byte for byte.
    let one = dir.join("one-thread");
    many("1", &one);
    for (k, &vx) in vxs.iter().enumerate() {
        let sub = format!("start-{k:05}");
        let traj = std::fs::read(out.join(&sub).join("trajectory.json")).unwrap();
        assert_eq!(
            traj,
            std::fs::read(one.join(&sub).join("trajectory.json")).unwrap()
        );
        // The same start alone.
        let single = dir.join(format!("single{k}.json"));
        std::fs::write(&single, start(vx).to_string()).unwrap();
        let alone = dir.join(format!("alone{k}"));
        let mut args = base.to_vec();
        args.extend(["--init", s(&single), "--out", s(&alone)]);
        run_ok(&args);
        assert_eq!(
            traj,
            std::fs::read(alone.join("trajectory.json")).unwrap(),
            "start {k}"
        );
        let own = read_json(&out.join(&sub).join("outcome.json"));
        assert_eq!(own["start"], k);
        assert_eq!(
            comparable(own),
            comparable(read_json(&alone.join("outcome.json")))
        );
        assert_eq!(
            comparable(outcomes[k].clone()),
            comparable(read_json(&alone.join("outcome.json")))
        );
    }
    // Bad lines are named, before any work.
    let bad = dir.join("bad.jsonl");
    let o = dir.join("bad-out");
    for (text, what) in [
        (format!("{}\n{{\"state\": [1, 2]}}\n", lines[0]), "line 2"),
        (format!("{}\nnot json\n", lines[0]), "line 2: invalid JSON"),
        (
            format!("{}\n{}\n", lines[0], " ".repeat(70_000)),
            "line 2: longer than 65536 bytes",
        ),
        (
            format!("{}\n", lines[0]).repeat(10_001),
            "line 10001: more than 10000 starts",
        ),
        ("\n\n".to_string(), "no start"),
    ] {
        std::fs::write(&bad, text).unwrap();
        let mut args = base.to_vec();
        args.extend(["--init", s(&bad), "--out", s(&o)]);
        refused(&args, what);
        assert!(!o.exists());
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// `Command::output` on a thread of its own.
trait InBackground {
    fn output_in_background(&mut self) -> std::thread::JoinHandle<std::process::Output>;
}

impl InBackground for Command {
    fn output_in_background(&mut self) -> std::thread::JoinHandle<std::process::Output> {
        let child = self
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .expect("spawn ihmpc");
        std::thread::spawn(move || child.wait_with_output().expect("wait for ihmpc"))
    }
}
