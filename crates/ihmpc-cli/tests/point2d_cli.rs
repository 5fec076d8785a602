//! `ihmpc point2d` rejects bad options with a message naming the option, and writes its
//! outputs on a small grid.

use std::process::Command;

fn run(args: &[&str]) -> (bool, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_ihmpc"))
        .args(args)
        .output()
        .unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn bad_values_are_rejected_with_the_field_named() {
    let dir = std::env::temp_dir().join(format!("ihmpc-point2d-cli-bad-{}", std::process::id()));
    let d = dir.to_str().unwrap();
    for (flag, value, field) in [
        ("--h=-0.1", "", "`h`"),
        ("--w", "NaN", "`w`"),
        ("--grid", "1", "`grid`"),
        ("--u-levels", "1", "`u_levels`"),
        ("--tolerance", "0", "`tolerance`"),
        ("--horizons", "2,0", "`horizons`"),
        ("--u-max=-1", "", "`u_bounds`"),
        ("--period", "3", "`period`"),
    ] {
        let mut args = vec!["point2d", "--out", d, "--quiet", flag];
        if !value.is_empty() {
            args.push(value);
        }
        let (ok, _, err) = run(&args);
        assert!(!ok, "{flag} {value} was accepted");
        assert!(
            err.contains(field),
            "{flag} {value}: message does not name {field}: {err}"
        );
    }
    let (ok, _, err) = run(&["point2d", "--out", d, "--grid", "many"]);
    assert!(!ok && err.contains("--grid"), "{err}");
    assert!(!dir.join("summary.json").exists());
}

#[test]
fn small_run_writes_summary_policies_and_figure() {
    let dir = std::env::temp_dir().join(format!("ihmpc-point2d-cli-{}", std::process::id()));
    let d = dir.to_str().unwrap();
    let (ok, _, err) = run(&[
        "point2d",
        "--out",
        d,
        "--quiet",
        "--grid",
        "60",
        "--coarse-levels",
        "0",
    ]);
    assert!(ok, "{err}");
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    let c = summary["mdp"]["average_cost"].as_f64().unwrap();
    let b = &summary["mdp"]["average_cost_bounds"];
    assert!(b[0].as_f64().unwrap() <= c && c <= b[1].as_f64().unwrap());
    assert!(summary["mdp"]["cycle_period_steps"].as_u64().unwrap() > 0);
    assert!(
        summary["cycle"]["distance_to_mdp_cycle"]
            .as_f64()
            .unwrap()
            .is_finite()
    );
    assert!(summary["seconds"]["mdp"].as_f64().unwrap() > 0.0);
    assert!(summary["policy_agreement"].get("ihmpc_h12").is_some());
    // The distance bands cover the grid, and their agreements average to the overall one.
    for name in ["linear_feedback", "ihmpc_h2", "ihmpc_h12"] {
        let bands = summary["policy_agreement_by_distance"][name].as_array().unwrap();
        assert_eq!(bands.len(), 4, "{name}");
        let states: u64 = bands.iter().map(|b| b["states"].as_u64().unwrap()).sum();
        assert_eq!(states, 3600, "{name}");
        let agree: f64 = bands
            .iter()
            .map(|b| b["states"].as_f64().unwrap() * b["agreement"].as_f64().unwrap())
            .sum();
        let overall = summary["policy_agreement"][name].as_f64().unwrap();
        assert!(
            (agree / 3600.0 - overall).abs() < 1e-12,
            "{name}: {agree} vs {overall}"
        );
        assert!(bands[3]["to"].is_null() && bands[0]["from"].as_f64() == Some(0.0));
    }
    let policies: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("policies.json")).unwrap()).unwrap();
    assert_eq!(policies["policies"]["mdp"].as_array().unwrap().len(), 3600);
    let png = std::fs::read(dir.join("policy.png")).unwrap();
    assert_eq!(&png[1..4], b"PNG");
    // The folder is one run: its manifest lists every file and carries the summary's run.
    let manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("run.json")).unwrap()).unwrap();
    assert_eq!(manifest["run"], summary["run"]);
    assert_eq!(summary["run"]["settings"]["grid_nodes"], 60);
    let listed: Vec<&str> = manifest["files"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| f["path"].as_str().unwrap())
        .collect();
    assert_eq!(
        listed,
        ["policies.json", "policy.png", "policy.svg", "summary.json"]
    );
    assert!(
        std::fs::read_to_string(dir.join("policy.svg"))
            .unwrap()
            .contains("<svg")
    );
    let _ = std::fs::remove_dir_all(&dir);
}
