//! Where and why the IHMPC policy map of the 2D problem (§VII-A, Fig. 3) departs from the MDP
//! policy (docs/point2d.md, "IHMPC against the MDP").
//!
//! `cargo run --release --example point2d_diagnosis [-- H1,H2,...]` (default horizons 2,12)
//!
//! The value fits (§VI-B) first: the convexified backward integration against the least-squares
//! models, the exact cost's backward integration started from the convexified models, least
//! squares started from zero models, and the spectral radius of each fit's closed-loop
//! monodromy around the cycle.
//!
//! For each horizon, on the 200 x 200 grid of the default problem:
//! - agreement with the MDP policy (5% of the control range), overall and by the distance from
//!   the optimised cycle of the start state and of the plan's terminal state;
//! - how many disagreeing states are local minima of DDP: the MDP policy's own rollout over the
//!   horizon has a lower planning objective (running costs plus terminal model) than the plan;
//! - the same planner with the MDP's value function (bilinear, quadratised by central
//!   differences over two grid cells, Hessian projected onto the positive semi-definite
//!   matrices) as terminal cost instead of the quadratic models: the agreement when the
//!   terminal cost is right far from the cycle;
//! - the loss of the planner's control under the MDP's Q-function,
//!   `Q(x, u) - Q(x, u_mdp)`, `Q(x, u) = l(x, u) + V(f(x, u))`;
//! - at the disagreeing states, which first control is cheaper on the continuous dynamics:
//!   3000 steps starting with the planner's or the MDP's control and continuing with the MDP
//!   policy (interpolated), minus the average cost, closed by the terminal model.
//!
//! Once: the error of the quadratic models (nearest cycle point) against the MDP's value, by
//! distance from the cycle.
//!
//! Environment: `HESSIAN_SCALE=s` scales the terminal Hessians
//! ([`ihmpc::controller::IhmpcOptions::terminal_hessian_scale`]); `CONVEXIFIED=1` plans with
//! the models of the convexified cost's backward integration instead of the least-squares ones.

use ihmpc::controller::{CycleTerminal, Ihmpc, IhmpcOptions, TerminalScratch};
use ihmpc::ddp::{ControlLimits, Ddp, DdpOptions, WarmStart};
use ihmpc::model::Const;
use ihmpc::model::{Dynamics, RunningCost, TerminalCost, Vector};
use ihmpc::value::{self, ValueFitOptions, ValueModel};
use ihmpc_paper::experiments::point2d::{self, Point2dConfig};
use ihmpc_paper::mdp;
use ihmpc_paper::systems::point2d::Point2d;
use rayon::prelude::*;

fn limits(p: &Point2d) -> ControlLimits<Const<1>> {
    ControlLimits::new(Vector::<1>::new(p.u_min), Vector::<1>::new(p.u_max)).expect("valid bounds")
}

/// Distance from the closed polyline through `cycle`.
fn distance(x: &Vector<2>, cycle: &[Vector<2>]) -> f64 {
    mdp::cycle_distance(&[*x], cycle)
        .map(|d| d.max)
        .unwrap_or(f64::NAN)
}

/// Agreement by bands of `dist` with upper edges `edges`.
fn bands(ok: &[bool], dist: &[f64], edges: &[f64]) -> String {
    let mut from = 0.0;
    let mut out = vec![];
    for &to in edges {
        let idx: Vec<usize> = (0..ok.len())
            .filter(|&k| dist[k] >= from && dist[k] < to)
            .collect();
        let agree = idx.iter().filter(|&&k| ok[k]).count();
        if !idx.is_empty() {
            out.push(format!(
                "[{from:.2}, {to:.2}): {:.3} ({} states)",
                agree as f64 / idx.len() as f64,
                idx.len()
            ));
        }
        from = to;
    }
    out.join("  ")
}

/// Largest entry of the gradient and Hessian differences of two model sets.
fn model_difference(a: &ValueModel<Const<2>, Const<1>>, b: &ValueModel<Const<2>, Const<1>>) -> (f64, f64) {
    (0..a.len()).fold((0.0f64, 0.0f64), |(g, h), i| {
        (
            g.max((a.vx[i] - b.vx[i]).amax()),
            h.max((a.vxx[i] - b.vxx[i]).amax()),
        )
    })
}

fn value_fits(
    p: &Point2d,
    cycle: &ihmpc::cycle::LimitCycle<Const<2>, Const<1>>,
    ls: &ValueModel<Const<2>, Const<1>>,
) -> anyhow::Result<()> {
    let convex = ValueFitOptions {
        convexify_cost: true,
        ..ValueFitOptions::default()
    };
    let (bi, _) = value::backward_integration(p, p, cycle, &convex)?;
    let g_scale = ls.vx.iter().map(|g| g.amax()).fold(0.0, f64::max);
    let h_scale = ls.vxx.iter().map(|h| h.amax()).fold(0.0, f64::max);
    let (g, h) = model_difference(&bi, ls);
    let lowest = (0..ls.len())
        .map(|i| (bi.vxx[i] - ls.vxx[i]).symmetric_eigenvalues().min())
        .fold(f64::INFINITY, f64::min);
    println!("value fits (largest gradient entry {g_scale:.3}, largest Hessian entry {h_scale:.3}):");
    println!(
        "  convexified backward integration vs least squares: gradients {g:.2e}, Hessians {h:.2e}, smallest eigenvalue of the Hessian difference {lowest:.2e}"
    );
    for rounds in [100, 1000, 3000] {
        let options = ValueFitOptions {
            rounds,
            ..ValueFitOptions::default()
        };
        match value::backward_integration_from(p, p, cycle, Some(&bi), &options) {
            Ok((m, rep)) => {
                let (g, h) = model_difference(&m, ls);
                println!(
                    "  exact-cost backward integration from the convexified models, {rounds} rounds: gradients {g:.2e}, Hessians {h:.2e} from least squares, relative mismatch {:.2e}",
                    rep.relative_mismatch
                );
            }
            Err(e) => println!(
                "  exact-cost backward integration from the convexified models, {rounds} rounds: {e}"
            ),
        }
    }
    match value::least_squares(p, p, cycle, None, &ValueFitOptions::default()) {
        Ok((m, rep)) => {
            let (_, h) = model_difference(&m, ls);
            println!(
                "  least squares from zero models: relative mismatch {:.2e}, converged {}, Hessians {h:.2e} from the fit started from the convexified models, closed-loop spectral radius {:.3e}",
                rep.relative_mismatch,
                rep.converged,
                point2d::closed_loop_radius(p, &m)
            );
        }
        Err(e) => println!("  least squares from zero models: {e}"),
    }
    println!(
        "  closed-loop spectral radius: least squares {:.4}, convexified backward integration {:.4}",
        point2d::closed_loop_radius(p, ls),
        point2d::closed_loop_radius(p, &bi)
    );
    Ok(())
}

use ihmpc::controller::closed_loop::quantile;

fn main() -> anyhow::Result<()> {
    let horizons: Vec<usize> = match std::env::args().nth(1) {
        Some(a) => a.split(',').map(|h| h.trim().parse()).collect::<Result<_, _>>()?,
        None => vec![2, 12],
    };
    let scale: f64 = std::env::var("HESSIAN_SCALE").map_or(Ok(1.0), |s| s.parse())?;
    let config = Point2dConfig {
        progress: false,
        ..Point2dConfig::default()
    };
    let p = config.problem;
    let mdp_stage = point2d::run_mdp(&config)?;
    let sol = &mdp_stage.solution;
    let grid = sol.grid;
    let (cycle, _) = point2d::run_cycle(&config)?;
    let mut model = point2d::run_value(&config, &cycle)?.model;
    value_fits(&p, &cycle, &model)?;
    if std::env::var("CONVEXIFIED").is_ok_and(|v| v == "1") {
        let convex = ValueFitOptions {
            convexify_cost: true,
            ..ValueFitOptions::default()
        };
        model = value::backward_integration(&p, &p, &cycle, &convex)?.0;
        println!("planning with the convexified backward-integration models");
    }
    let model: &ValueModel<Const<2>, Const<1>> = &model;
    let weights = model.default_weights();
    let tol = point2d::AGREEMENT_FRACTION * p.control_range();
    let start_dist: Vec<f64> = point2d::distance_from_cycle(&grid, &cycle.states)?;
    let q = |x: &Vector<2>, u: f64| mdp::q_value_at(&p, sol, x, u);

    // The quadratic models against the MDP's value, by distance from the cycle; the constant is
    // matched on average over the cycle points.
    let offset = (0..model.len())
        .map(|i| grid.interpolate(&sol.value, &model.states[i]) - model.v[i])
        .sum::<f64>()
        / model.len() as f64;
    println!("quadratic model (nearest cycle point) against the MDP value, by distance from the cycle:");
    let edges = [0.25, 0.5, 0.75, 1.0, 1.5, 2.0, f64::INFINITY];
    let mut from = 0.0;
    for &to in &edges {
        let (mut rise_model, mut rise_mdp, mut n) = (0.0, 0.0, 0usize);
        for (k, &d) in start_dist.iter().enumerate() {
            if d >= from && d < to {
                let x = grid.node(k);
                let i = model.nearest(&x, &weights);
                let base = model.v[i] + offset;
                rise_model += model.evaluate(i, &x) + offset - base;
                rise_mdp += sol.value[k] - base;
                n += 1;
            }
        }
        println!(
            "  [{from:.2}, {to:.2}): mean rise above the cycle point: model {:.3}, MDP {:.3} (model/MDP {:.2}, {n} states)",
            rise_model / n as f64,
            rise_mdp / n as f64,
            rise_model / rise_mdp
        );
        from = to;
    }

    for &h in &horizons {
        let options = IhmpcOptions {
            horizon: h,
            ddp: DdpOptions {
                max_iterations: 100,
                limits: Some(limits(&p)),
                ..DdpOptions::default()
            },
            terminal: ihmpc::controller::Terminal::Value,
            terminal_hessian_scale: scale,
            restart_every_step: false,
        };
        let planner = Ihmpc::new(p, p, model.clone(), options.clone())?;
        let scratch = TerminalScratch::new(Const::<2>);
        let terminal = CycleTerminal {
            value: model,
            weights: &weights,
            hessian_scale: scale,
            soft_phase: None,
            scratch: &scratch,
        };
        let objective = |x: &Vector<2>, us: &[f64]| {
            let (mut x, mut j) = (*x, 0.0);
            for &u in us {
                let u = Vector::<1>::new(u);
                j += p.cost(&x, &u);
                x = p.step(&x, &u);
            }
            j + terminal.cost(&x)
        };
        // (control, terminal distance, local minimum of DDP?)
        let rows: Vec<(f64, f64, bool)> = (0..grid.len())
            .into_par_iter()
            .map_init(
                || planner.clone(),
                |mpc, k| {
                    let x = grid.node(k);
                    mpc.reset();
                    if mpc.plan(&x).is_err() {
                        return (f64::NAN, f64::NAN, false);
                    }
                    let u = mpc.action(&x)[0];
                    let end = mpc.workspace().states()[h];
                    let plan: Vec<f64> = mpc.workspace().controls().iter().map(|u| u[0]).collect();
                    let mut xm = x;
                    let mut roll = Vec::with_capacity(h);
                    for _ in 0..h {
                        let um = sol.control(&xm);
                        roll.push(um);
                        xm = p.step(&xm, &Vector::<1>::new(um));
                    }
                    let local = (u - sol.policy[k]).abs() > tol
                        && objective(&x, &roll) < objective(&x, &plan) - 1e-12;
                    (u, distance(&end, &cycle.states), local)
                },
            )
            .collect();
        let ok: Vec<bool> = (0..grid.len())
            .map(|k| (rows[k].0 - sol.policy[k]).abs() <= tol)
            .collect();
        let end_dist: Vec<f64> = rows.iter().map(|r| r.1).collect();
        let planned: Vec<f64> = rows.iter().map(|r| r.0).collect();
        let crossings = |policy: &[f64]| -> String {
            [-1.5, -2.0, -2.5, -3.0]
                .iter()
                .map(|&x1| {
                    let i = ((x1 - grid.min[0]) / grid.spacing()[0]).round() as usize;
                    let x2 = (0..grid.n[1] - 1)
                        .find(|&j| {
                            grid.node(grid.index(i, j))[1] > -0.2
                                && policy[grid.index(i, j)] > 0.0
                                && policy[grid.index(i, j + 1)] <= 0.0
                        })
                        .map_or(f64::NAN, |j| grid.node(grid.index(i, j))[1]);
                    format!("{x2:.2}")
                })
                .collect::<Vec<_>>()
                .join(" / ")
        };
        let agree = ok.iter().filter(|&&b| b).count() as f64 / ok.len() as f64;
        let locals = rows.iter().filter(|r| r.2).count();
        let disagree = ok.iter().filter(|&&b| !b).count();
        println!("\nhorizon {h} (terminal Hessian scale {scale}): agreement {agree:.4}");
        println!(
            "  by start distance:    {}",
            bands(&ok, &start_dist, &[0.5, 1.0, 1.5, f64::INFINITY])
        );
        println!(
            "  by terminal distance: {}",
            bands(&ok, &end_dist, &[0.25, 0.5, 1.0, 1.5, f64::INFINITY])
        );
        println!(
            "  u = 0 crossing (lowest x2 > -0.2 where u changes from + to -) at x1 = -1.5 / -2 / -2.5 / -3: planner {}, MDP {}",
            crossings(&planned),
            crossings(&sol.policy)
        );
        println!(
            "  disagreeing states {disagree}; of them DDP local minima (the MDP rollout plans better) {locals}"
        );
        let loss: Vec<f64> = (0..grid.len())
            .map(|k| {
                let x = grid.node(k);
                (q(&x, rows[k].0) - q(&x, sol.policy[k])).max(0.0)
            })
            .collect();
        let rel: Vec<f64> = (0..grid.len()).map(|k| loss[k] / sol.value[k].max(1.0)).collect();
        println!(
            "  Q-loss of its control: 99th percentile {:.2e}, max {:.2e}; relative to max(V, 1): 99th percentile {:.2e}, max {:.2e}",
            quantile(&loss, 0.99),
            quantile(&loss, 1.0),
            quantile(&rel, 0.99),
            quantile(&rel, 1.0)
        );
        let continuation = |x: &Vector<2>, u0: f64| {
            let (mut x, mut j) = (*x, 0.0);
            for step in 0..3000 {
                let u = Vector::<1>::new(if step == 0 { u0 } else { sol.control(&x) });
                j += p.cost(&x, &u) - model.average_cost;
                x = p.step(&x, &u);
            }
            j + terminal.cost(&x)
        };
        let mdp_cheaper = (0..grid.len())
            .into_par_iter()
            .filter(|&k| !ok[k] && rows[k].0.is_finite())
            .filter(|&k| {
                let x = grid.node(k);
                continuation(&x, sol.policy[k]) < continuation(&x, rows[k].0)
            })
            .count();
        println!(
            "  continuous dynamics, then the MDP policy: the MDP's first control is cheaper at {mdp_cheaper} of the {disagree} disagreeing states"
        );

        let oracle = mdp::ValueTerminal {
            solution: sol,
            step: 2.0 * grid.spacing()[0],
        };
        let us: Vec<f64> = (0..grid.len())
            .into_par_iter()
            .map_init(
                || Ddp::<Const<2>, Const<1>>::new(h, options.ddp.clone()).expect("valid horizon"),
                |ddp, k| {
                    let x = grid.node(k);
                    let mut xi = x;
                    let mut init = Vec::with_capacity(h);
                    for _ in 0..h {
                        let u = limits(&p).clamp(&model.linear_feedback(&xi, &weights));
                        init.push(u);
                        xi = p.step(&xi, &u);
                    }
                    ddp.reset_regularization();
                    match ddp.solve(&p, &p, &oracle, &x, WarmStart::Controls(&init)) {
                        Ok(_) => ddp.controls()[0][0],
                        Err(_) => f64::NAN,
                    }
                },
            )
            .collect();
        let ok: Vec<bool> = (0..grid.len())
            .map(|k| (us[k] - sol.policy[k]).abs() <= tol)
            .collect();
        let agree = ok.iter().filter(|&&b| b).count() as f64 / ok.len() as f64;
        println!("  with the MDP value as terminal cost: agreement {agree:.4}");
        println!(
            "    by start distance:  {}",
            bands(&ok, &start_dist, &[0.5, 1.0, 1.5, f64::INFINITY])
        );
    }
    Ok(())
}
