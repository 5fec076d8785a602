//! `ihmpc point2d`: the §VII-A experiment (Fig. 3) and its MDP ground truth.

use anyhow::Context;
use clap::Args;
use ihmpc_paper::experiments::point2d::{Point2dConfig, run};
use std::path::PathBuf;

/// Options of `ihmpc point2d`.
#[derive(Args, Debug)]
pub struct Point2dArgs {
    /// Output folder (summary.json, policies.json, policy.png, policy.svg, run.json); replaced
    /// whole at the end of the run, left as it was if the run fails.
    #[arg(long)]
    out: PathBuf,
    /// Grid nodes per axis of the MDP and of the policy maps.
    #[arg(long, default_value_t = 200)]
    grid: usize,
    /// Control levels scanned per greedy step before golden-section refinement.
    #[arg(long, default_value_t = 61)]
    u_levels: usize,
    /// Width of the golden-section refinement of the control (0: levels only).
    #[arg(long, default_value_t = 1e-6)]
    u_tolerance: f64,
    /// Stop policy iteration when the Bellman-residual span (cost per step) is below this.
    #[arg(long, default_value_t = 1e-9)]
    tolerance: f64,
    /// Maximum policy-iteration steps.
    #[arg(long, default_value_t = 60)]
    max_iterations: usize,
    /// Coarser grids solved first to initialise the policy (0: none).
    #[arg(long, default_value_t = 2)]
    coarse_levels: usize,
    /// MPC horizons of the IHMPC policy maps, comma separated.
    #[arg(long, value_delimiter = ',', default_value = "2,12")]
    horizons: Vec<usize>,
    /// Period (steps) of the optimised limit cycle.
    #[arg(long, default_value_t = 150)]
    period: usize,
    /// Ring weight w.
    #[arg(long, default_value_t = 1.0)]
    w: f64,
    /// Control weight r.
    #[arg(long, default_value_t = 1.0)]
    r: f64,
    /// Pendulum stiffness k.
    #[arg(long, default_value_t = 0.5)]
    k: f64,
    /// Time step h.
    #[arg(long, default_value_t = ihmpc_paper::systems::point2d::DEFAULT_TIME_STEP)]
    h: f64,
    /// Half-width of the state box [-x_max, x_max]^2.
    #[arg(long, default_value_t = 3.0)]
    x_max: f64,
    /// Control bound: u in [-u_max, u_max].
    #[arg(long, default_value_t = 3.0)]
    u_max: f64,
    /// Terminal cost of the IHMPC policies: `far-field`, the paper's quadratic models with the
    /// far field fitted to the closed loop (beyond the paper; the policies with the paper's
    /// models alone are made too, for comparison), or `paper`, the quadratic models alone.
    #[arg(long, value_enum, default_value_t = TerminalArg::FarField)]
    terminal: TerminalArg,
    /// Hide progress bars.
    #[arg(long)]
    quiet: bool,
}

/// `--terminal`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum TerminalArg {
    /// The quadratic models with the fitted far field.
    FarField,
    /// The paper's quadratic models alone.
    Paper,
}

/// Run `ihmpc point2d`.
pub fn run_point2d(args: Point2dArgs) -> anyhow::Result<()> {
    let mut config = Point2dConfig::default();
    config.problem.w = args.w;
    config.problem.r = args.r;
    config.problem.k = args.k;
    config.problem.h = args.h;
    config.problem.x_min = [-args.x_max, -args.x_max];
    config.problem.x_max = [args.x_max, args.x_max];
    config.problem.u_min = -args.u_max;
    config.problem.u_max = args.u_max;
    config.grid_nodes = args.grid;
    config.mdp.u_levels = args.u_levels;
    config.mdp.u_tolerance = args.u_tolerance;
    config.mdp.tolerance = args.tolerance;
    config.mdp.max_iterations = args.max_iterations;
    config.mdp.coarse_levels = args.coarse_levels;
    config.horizons = args.horizons;
    config.period_steps = args.period;
    config.progress = !args.quiet;
    if args.terminal == TerminalArg::Paper {
        config.far_field = None;
    }
    config.validate().context("invalid options")?;
    let summary = run(&config, &args.out, &super::new_run()).context("point2d experiment failed")?;
    println!("{}", serde_json::to_string_pretty(&summary)?);
    println!("wrote {}", args.out.display());
    Ok(())
}
