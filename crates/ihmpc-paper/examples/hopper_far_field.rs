//! The far-field terminal values (beyond the paper, `ihmpc::controller::far_field`) on the
//! hopper: for each terminal Hessian factor, the far field is fitted to the closed loop of the
//! hopper's IHMPC on the experiments' plant, then the recovery starts of the pipeline, the
//! steady run from the cycle and the 80 cm top segment (runs from the cycle and from seeded
//! starts) are run with the paper's models and with the far field.
//!
//! `cargo run --release --example hopper_far_field`
//!
//! Environment: `FACTORS=1,100` (terminal Hessian factors), `TRIALS=60` (recovery starts, the
//! pipeline's distribution and seed), `TOP_TRIALS=30` (80 cm starts), `RADII=0.5,1,1.5,2`,
//! `DIRECTIONS=2`, `ROUNDS=1`, `WINDOW=3`, `STEPS=150`, `CUBIC=1` (the settings the measured table in
//! docs/point2d.md was taken with, not the library's defaults); `ORACLE_FACTOR=f` fits each
//! factor's far field to the closed loop of the planner with factor `f` instead of its own
//! (one round).

use ihmpc::controller::Ihmpc;
use ihmpc::controller::far_field::{self, FarFieldOptions};
use ihmpc_paper::experiments::hopper_pipeline::{self as hp, PipelineConfig};
use ihmpc_paper::experiments::hopper_trials::{self as ht, Controller, Criterion};
use ihmpc_paper::systems::hopper::{Hopper, HopperCost};
use rayon::prelude::*;
use std::time::Instant;

#[path = "support/env.rs"]
mod env;
use env::env_list;

fn main() -> anyhow::Result<()> {
    let factors: Vec<f64> = env_list("FACTORS", vec![1.0, 100.0])?;
    let trials: usize = env_list("TRIALS", vec![60])?[0];
    let top_trials: usize = env_list("TOP_TRIALS", vec![30])?[0];
    let oracle_factor: Option<f64> = env_list("ORACLE_FACTOR", Vec::<f64>::new())?.first().copied();
    let options = FarFieldOptions {
        radii: env_list("RADII", vec![0.5, 1.0, 1.5, 2.0])?,
        directions: env_list("DIRECTIONS", vec![2])?[0],
        rounds: env_list("ROUNDS", vec![1])?[0],
        window: env_list("WINDOW", vec![3])?[0],
        steps: env_list("STEPS", vec![150])?[0],
        cubic: env_list("CUBIC", vec![1])?[0] == 1,
        ..FarFieldOptions::default()
    };
    let config = PipelineConfig::default();
    let (gait, fit) = hp::offline(&config.gait)?;
    let plant = config.plant.plant(gait.hopper.config())?;
    let mut top = gait.hopper.config().clone();
    top.top_length = Some(0.8);
    let top_plant = Hopper::new(top)?;
    let starts = ht::recovery_starts(
        &gait.hopper,
        &gait.cycle.states,
        &config.starts,
        trials,
        config.seed,
    )?;
    let top_starts = ht::recovery_starts(
        &gait.hopper,
        &gait.cycle.states,
        &config.starts,
        top_trials,
        config.seed,
    )?;
    let criterion = Criterion::for_gait(&gait);
    let me_criterion = Criterion::for_model_error(&gait);
    let steps = ht::run_steps(
        "recovery_seconds",
        config.recovery_seconds,
        gait.hopper.time_step(),
    )?;
    let limits = gait.hopper.config().torque_limit.value();
    let planner = |scale: f64,
                   value: &ihmpc::value::ValueModel<_, _>|
     -> anyhow::Result<Ihmpc<Hopper, HopperCost, _, _>> {
        let mut o = ht::planner_options(Controller::Ihmpc, config.horizon);
        o.terminal_hessian_scale = scale;
        if let Some(t) = limits {
            o.ddp.limits = Some(ihmpc::ddp::ControlLimits::new(
                ihmpc::model::Vector::<2>::from_element(-t),
                ihmpc::model::Vector::<2>::from_element(t),
            )?);
        }
        Ok(Ihmpc::new(
            gait.hopper.clone(),
            gait.cost.clone(),
            value.clone(),
            o,
        )?)
    };
    for &scale in &factors {
        let t = Instant::now();
        let mut p = planner(scale, &fit.value)?;
        let rounds = match oracle_factor {
            // The coefficients for this factor's quadratic models, fitted to the closed loop
            // of the planner with the oracle's factor (its runs long enough to end on the
            // cycle, where the oracle's terminal cost adds nothing).
            Some(f) => {
                let weights = *p.weights();
                let values = far_field::sample_starts(&fit.value, &weights, &options)
                    .into_par_iter()
                    .map_init(
                        || planner(f, &fit.value),
                        |oracle, x| {
                            let oracle = oracle.as_mut().map_err(|e| anyhow::anyhow!("{e}"))?;
                            let v = far_field::closed_loop_value(
                                oracle,
                                &plant,
                                &x,
                                options.steps,
                                options.end_radius,
                            )?;
                            anyhow::Ok(v.map(|v| (x, v)))
                        },
                    )
                    .collect::<anyhow::Result<Vec<_>>>()?;
                let samples: Vec<_> = values.into_iter().flatten().collect();
                let field = far_field::fit_coefficients(
                    &fit.value,
                    &weights,
                    scale,
                    &samples,
                    options.window,
                    options.cubic,
                );
                println!(
                    "factor {scale}: oracle factor {f}: {} of {} runs used",
                    samples.len(),
                    fit.value.len() * options.radii.len() * options.directions
                );
                p.set_far_field(field)?;
                Vec::new()
            }
            None => far_field::fit(&mut p, &plant, &options)?,
        };
        let far = p.value().clone();
        println!(
            "factor {scale}: far field fitted in {:.1} s: {}",
            t.elapsed().as_secs_f64(),
            serde_json::to_string(&rounds)?
        );
        for (name, value) in [("paper", &fit.value), ("far_field", &far)] {
            let run_from = |plant: &Hopper, crit: &Criterion, x: &ihmpc::model::Vector<10>, n: usize| {
                let mut p = planner(scale, value)?;
                let run = ht::simulate(&mut p, plant, x, n, &[])?;
                let cost = HopperCost {
                    hopper: plant.clone(),
                    ..gait.cost.clone()
                };
                anyhow::Ok(ht::judge(plant, &cost, value, &run, crit))
            };
            // Successes of the runs from `starts`, in parallel.
            let successes = |plant: &Hopper, crit: &Criterion, starts: &[ht::RecoveryStart]| {
                starts
                    .par_iter()
                    .map(|s| run_from(plant, crit, &s.vector(), steps).map(|o| usize::from(o.success)))
                    .sum::<anyhow::Result<usize>>()
            };
            let ok = successes(&plant, &criterion, &starts)?;
            let steady = run_from(&plant, &criterion, &gait.cycle.states[0], 1500)?;
            let top_ok = successes(&top_plant, &me_criterion, &top_starts)?;
            let top_cycle = run_from(&top_plant, &me_criterion, &gait.cycle.states[0], 1500)?;
            println!(
                "factor {scale} {name}: recovery {ok}/{} | steady: success {} speed {:.3} cost {:.2} | \
                 80 cm: {top_ok}/{} starts hop, from the cycle {} ({})",
                starts.len(),
                steady.success,
                steady.mean_speed,
                steady.average_cost_window,
                top_starts.len(),
                top_cycle.success,
                top_cycle.reason
            );
        }
    }
    Ok(())
}
