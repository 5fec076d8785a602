//! The far-field terminal values (beyond the paper, `ihmpc::controller::far_field`) on the 2D
//! problem: the policy agreement with the MDP at each horizon with the paper's quadratic models
//! and with the fitted far field, overall and by distance from the cycle.
//!
//! `cargo run --release --example point2d_far_field` (environment: `HORIZONS=2,12,20`,
//! `FIT_HORIZON=12` the planner whose closed loop the coefficients are fitted to, `GRID=200`,
//! `ROUNDS`, `RADII`, `DIRECTIONS`, `WINDOW`, `STEPS`, `SEED`, `CUBIC=0|1`, each defaulting to
//! `FarFieldOptions::default()`; `ORACLE=mdp`
//! fits the same form to the MDP's value at the same starts instead, a diagnostic of the form).

use ihmpc::controller::far_field::{self, FarFieldOptions};
use ihmpc_paper::experiments::point2d::{self, Point2dConfig};
use ihmpc_paper::mdp;
use std::time::Instant;

fn list<T: std::str::FromStr>(name: &str, default: &str) -> anyhow::Result<Vec<T>>
where
    T::Err: std::error::Error + Send + Sync + 'static,
{
    let v = std::env::var(name).unwrap_or_else(|_| default.to_string());
    Ok(v.split(',').map(|s| s.trim().parse()).collect::<Result<_, _>>()?)
}

fn main() -> anyhow::Result<()> {
    let horizons: Vec<usize> = list("HORIZONS", "2,12,20")?;
    let fit_horizon: usize = list("FIT_HORIZON", "12")?[0];
    let grid_nodes: usize = list("GRID", "200")?[0];
    let d = FarFieldOptions::default();
    let radii = d.radii.iter().map(f64::to_string).collect::<Vec<_>>().join(",");
    let options = FarFieldOptions {
        radii: list("RADII", &radii)?,
        directions: list("DIRECTIONS", &d.directions.to_string())?[0],
        rounds: list("ROUNDS", &d.rounds.to_string())?[0],
        window: list("WINDOW", &d.window.to_string())?[0],
        steps: list("STEPS", &d.steps.to_string())?[0],
        seed: list("SEED", &d.seed.to_string())?[0],
        cubic: std::env::var("CUBIC").map_or(d.cubic, |v| v != "0"),
        ..d
    };
    let config = Point2dConfig {
        progress: false,
        grid_nodes,
        ..Point2dConfig::default()
    };
    let mdp_stage = point2d::run_mdp(&config)?;
    let sol = &mdp_stage.solution;
    let (cycle, _) = point2d::run_cycle(&config)?;
    let paper = point2d::run_value(&config, &cycle)?.model;
    let t = Instant::now();
    let mut planner = point2d::policy_planner(&config, &paper, fit_horizon)?;
    let rounds = if std::env::var("ONLY").as_deref() == Ok("paper") {
        Vec::new()
    } else if std::env::var("ORACLE").as_deref() == Ok("mdp") {
        // Diagnostic: the same functional form fitted to the MDP's value at the same starts
        // (the nearest cycle point's model value plus the MDP's rise above that point), the
        // best this form can do with a perfect oracle.
        let weights = *planner.weights();
        let value = planner.value().clone();
        let samples: Vec<_> = far_field::sample_starts(&value, &weights, &options)
            .into_iter()
            .map(|x| {
                let i = value.nearest(&x, &weights);
                let rise =
                    sol.grid.interpolate(&sol.value, &x) - sol.grid.interpolate(&sol.value, &value.states[i]);
                (x, value.v[i] + rise)
            })
            .collect();
        let field = far_field::fit_coefficients(
            &value,
            &weights,
            1.0, // policy_planner's terminal Hessian factor
            &samples,
            options.window,
            options.cubic,
        );
        planner.set_far_field(field)?;
        Vec::new()
    } else {
        far_field::fit(&mut planner, &config.problem, &options)?
    };
    let fit_seconds = t.elapsed().as_secs_f64();
    let far = planner.value().clone();
    let distance = point2d::distance_from_cycle(&sol.grid, &cycle.states)?;
    let range = config.problem.control_range();
    let mut rows = Vec::new();
    let soft_window: usize = list("SOFT_WINDOW", "0")?[0];
    let soft_tau: f64 = list("SOFT_TAU", "0.1")?[0];
    let soft = (soft_window > 0).then_some(ihmpc::controller::SoftPhase {
        window: soft_window,
        temperature: soft_tau,
    });
    let variants: Vec<(&str, &ihmpc::value::ValueModel<_, _>)> = match std::env::var("ONLY").as_deref() {
        Ok("far") => vec![("far_field", &far)],
        Ok("paper") => vec![("paper", &paper)],
        _ => vec![("paper", &paper), ("far_field", &far)],
    };
    for (name, model) in variants {
        for &h in &horizons {
            let p = point2d::ihmpc_policy_grid_with(&config, &sol.grid, model, h, soft)?;
            let a = mdp::policy_agreement(&sol.policy, &p, range, point2d::AGREEMENT_FRACTION)?;
            let bands = point2d::agreement_by_distance(
                &sol.policy,
                &p,
                &distance,
                &point2d::DISTANCE_BANDS,
                range,
                point2d::AGREEMENT_FRACTION,
            )?;
            rows.push(serde_json::json!({
                "terminal": name, "horizon": h, "agreement": a,
                "by_distance": bands.iter().map(|b| b.agreement).collect::<Vec<_>>(),
            }));
        }
    }
    let out = serde_json::json!({
        "grid": grid_nodes, "fit_horizon": fit_horizon, "options": options, "rounds": rounds,
        "fit_seconds": fit_seconds, "far": far.far, "agreement": rows,
        "distance_bands": point2d::DISTANCE_BANDS.iter().map(|e| if e.is_finite() { Some(*e) } else { None }).collect::<Vec<_>>(),
    });
    println!("{}", serde_json::to_string_pretty(&out)?);
    Ok(())
}
