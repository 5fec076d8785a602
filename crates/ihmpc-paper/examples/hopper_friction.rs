//! The friction coefficient decides the gait family, and with it how much model error IHMPC
//! tolerates (docs/hopper-ihmpc.md, "Friction and the gait family"). For each coefficient: the
//! 1 m/s gait optimised on that plant, IHMPC (the pipeline's planner, horizon 10) from `N` recovery
//! starts on the nominal plant and on plants with longer top segments, each run 10 s, and the
//! 30 s run from the cycle on the longest; judged by the recovery criterion ("strict", the
//! cycle's speed +- 20%) and by the model-error one ("hops", +- 50%).
//!
//! `cargo run --release --example hopper_friction`
//!
//! Environment: `FRICTIONS=0.6,1` (default 0.5,0.6,0.65,0.7,0.8,0.9,1), or instead
//! `GAITS='[{...}, ...]'`, a JSON list of `GaitConfig` objects (any subset of the fields);
//! `TOPS=0.7,0.8` (default 0.5,0.8), `N=30` starts (default 30), `SEED=7` (default: the
//! pipeline's seed).

use anyhow::Context;
use ihmpc::model::Vector;
use ihmpc_paper::experiments::hopper::GaitConfig;
use ihmpc_paper::experiments::hopper_pipeline::{self as hp, PipelineConfig};
use ihmpc_paper::experiments::hopper_trials::{self as ht, Controller, Criterion, RecoveryStart, Tally};
use ihmpc_paper::systems::hopper::{Hopper, NX};

#[path = "support/env.rs"]
mod env;
use env::env_list;

fn main() -> anyhow::Result<()> {
    let frictions: Vec<f64> = env_list("FRICTIONS", vec![0.5, 0.6, 0.65, 0.7, 0.8, 0.9, 1.0])?;
    let configs: Vec<(String, GaitConfig)> = match std::env::var("GAITS") {
        Ok(s) => {
            let list: Vec<serde_json::Value> = serde_json::from_str(&s).context("GAITS")?;
            list.into_iter()
                .map(|v| Ok((v.to_string(), serde_json::from_value(v).context("GAITS")?)))
                .collect::<anyhow::Result<_>>()?
        }
        Err(_) => frictions
            .iter()
            .map(|&mu| {
                let mut c = GaitConfig::default();
                c.hopper.friction = mu;
                (format!("friction {mu}"), c)
            })
            .collect(),
    };
    let tops: Vec<f64> = env_list("TOPS", vec![0.5, 0.8])?;
    let n = env_list("N", vec![30usize])?[0];
    let defaults = PipelineConfig::default();
    let seed = env_list("SEED", vec![defaults.seed])?[0];
    for (name, config) in configs {
        let (gait, fit) = hp::offline(&config)?;
        let s = &gait.summary;
        println!(
            "{name}: gait {:.3} m/s, paper's cost {:.3} per step, knee {:.2} ... {:.2} rad, \
             v* {:.3}, largest torque {:.0} N m; {} of 40 steps airborne, {} free of ground impulse, \
             largest clearance {:.3} m",
            s.mean_speed,
            gait.paper_average_cost(),
            s.angle_ranges[2][0],
            s.angle_ranges[2][1],
            gait.cost.target_speed,
            s.max_torque,
            s.airborne_steps,
            s.flight_steps,
            gait.cycle
                .states
                .iter()
                .map(|x| gait.hopper.clearance(x))
                .fold(0.0, f64::max)
        );
        let off = defaults.offline(&gait, &fit.value);
        let strict = Criterion::for_gait(&gait);
        let hops = Criterion::for_model_error(&gait);
        let starts: Vec<Vector<NX>> =
            ht::recovery_starts(&gait.hopper, &gait.cycle.states, &defaults.starts, n, seed)?
                .iter()
                .map(RecoveryStart::vector)
                .collect();
        for (i, &top) in tops.iter().enumerate() {
            let mut plant_config = gait.hopper.config().clone();
            plant_config.top_length = Some(top);
            let plant = Hopper::new(plant_config)?;
            let steps = (defaults.recovery_seconds / plant.time_step()).round() as usize;
            let outcomes = off.trials(
                &plant,
                Controller::Ihmpc,
                defaults.horizon,
                &starts,
                &[],
                steps,
                &hops,
                &|| {},
            )?;
            let mut line = format!(
                "  top {top} m: {}/{n} strict, {}/{n} hop",
                Tally::rejudged(&outcomes, &strict)?.successes,
                Tally::of(&outcomes).successes
            );
            if i + 1 == tops.len() {
                let steps = (defaults.model_error_seconds / plant.time_step()).round() as usize;
                let (_, o) = off.trial(
                    &plant,
                    Controller::Ihmpc,
                    defaults.horizon,
                    &gait.cycle.states[0],
                    steps,
                    &[],
                    &hops,
                )?;
                line += &format!(
                    "; from the cycle, {} s: {:.3} m/s at the end, strict {}, hops {}",
                    defaults.model_error_seconds,
                    o.mean_speed,
                    strict.rejudge(&o)?.success,
                    o.success
                );
            }
            println!("{line}");
        }
    }
    Ok(())
}
