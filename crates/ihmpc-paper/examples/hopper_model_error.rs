//! The model-error experiment of §VII-B (Fig. 5) under several planner settings: the plant's
//! top segment is longer, the planner keeps the nominal model, and each run starts on the cycle
//! for 30 s and is judged by the pipeline's model-error criterion ("hops": forward at 50-150% of
//! the cycle's speed) and by the recovery one ("strict": +- 20%) (docs/hopper-ihmpc.md,
//! Stage 5).
//!
//! `cargo run --release --example hopper_model_error`
//!
//! Environment: `GAIT='{...}'` overrides fields of `GaitConfig` (JSON); `TOPS=0.8,0.65` sets the
//! plant's top-segment lengths (m), their mass following the density rule unless `TOP_MASS=kg`
//! fixes it (the inertia then follows the cylinder rule). For each length it runs terminal Hessian factors 1, 10 and
//! 100, with and without restarts, at horizons 10 and 20 (`HORIZONS=10,40` sets them), in
//! parallel. `PLANNER_KNOWS=1` gives the planner the plant's model (the value models stay those
//! of the nominal cycle); `ITERS=n` allows `n` DDP iterations per step instead of 5;
//! `NO_WRAP=1` measures angle differences without wrapping them to a turn.

use anyhow::Context;
use ihmpc::controller::Ihmpc;
use ihmpc_paper::experiments::hopper::GaitConfig;
use ihmpc_paper::experiments::hopper_pipeline as hp;
use ihmpc_paper::experiments::hopper_trials::{self as ht, Controller, Criterion};
use ihmpc_paper::systems::hopper::{Hopper, HopperCost};
use rayon::prelude::*;

#[path = "support/env.rs"]
mod env;
use env::env_list;

fn main() -> anyhow::Result<()> {
    let gait_config: GaitConfig = match std::env::var("GAIT") {
        Ok(s) => serde_json::from_str(&s).context("GAIT")?,
        Err(_) => GaitConfig::default(),
    };
    let tops: Vec<f64> = env_list("TOPS", vec![0.8])?;
    let top_mass: Option<f64> = match std::env::var("TOP_MASS") {
        Ok(s) => Some(s.trim().parse().context("TOP_MASS")?),
        Err(_) => None,
    };
    let planner_knows = std::env::var("PLANNER_KNOWS").is_ok_and(|v| v == "1");
    let iterations: Option<usize> = match std::env::var("ITERS") {
        Ok(s) => Some(s.trim().parse().context("ITERS")?),
        Err(_) => None,
    };
    let horizons: Vec<usize> = env_list("HORIZONS", vec![10, 20])?;
    let (gait, mut fit) = hp::offline(&gait_config)?;
    if std::env::var("NO_WRAP").is_ok_and(|v| v == "1") {
        fit.value.periodic.clear();
    }
    let mut grid = vec![];
    for &top in &tops {
        for scale in [1.0, 10.0, 100.0] {
            for restarts in [true, false] {
                for &horizon in &horizons {
                    grid.push((top, scale, restarts, horizon));
                }
            }
        }
    }
    let criterion = Criterion::for_model_error(&gait);
    let strict = Criterion::for_gait(&gait);
    let lines: Vec<String> = grid
        .par_iter()
        .map(|&(top, scale, restarts, horizon)| -> anyhow::Result<String> {
            let mut config = gait.hopper.config().clone();
            match top_mass {
                // Keep the top segment's mass (Table I) and derive its inertia for the new length.
                Some(m) => {
                    config.top_length = None;
                    config.segments[2].length = top;
                    config.segments[2].mass = Some(m);
                    config.segments[2].inertia = None;
                }
                None => config.top_length = Some(top),
            }
            let plant = Hopper::new(config)?;
            let mut options = ht::planner_options(Controller::Ihmpc, horizon);
            options.terminal_hessian_scale = scale;
            options.restart_every_step = restarts;
            if let Some(n) = iterations {
                options.ddp.max_iterations = n;
            }
            let model = if planner_knows {
                plant.clone()
            } else {
                gait.hopper.clone()
            };
            let plan_cost = HopperCost {
                hopper: model.clone(),
                ..gait.cost.clone()
            };
            let mut planner = Ihmpc::new(model, plan_cost, fit.value.clone(), options)?;
            let run = ht::simulate(&mut planner, &plant, &gait.cycle.states[0], 1500, &[])?;
            let cost = HopperCost {
                hopper: plant.clone(),
                ..gait.cost.clone()
            };
            let o = ht::judge(&plant, &cost, &fit.value, &run, &criterion);
            Ok(format!(
                "top {top} factor {scale} restarts {restarts} horizon {horizon}: hops {} \
                 (strict {}) speed {:.3} cost {:.1} iterations {:.2} | {}",
                o.success,
                strict.rejudge(&o)?.success,
                o.mean_speed,
                o.average_cost_window,
                o.mean_iterations,
                o.reason
            ))
        })
        .collect::<anyhow::Result<_>>()?;
    for l in lines {
        println!("{l}");
    }
    Ok(())
}
