//! The §VII-A experiment (Fig. 3), as stages: MDP ground truth -> optimal limit cycle ->
//! value function around it -> policy maps over the grid -> agreement with the MDP policy.
//!
//! Each stage is a public function so that further stages plug in without touching the
//! others: a policy over the grid is any `Fn(&x) -> u` evaluated with
//! [`evaluate_policy_grid`] (or [`evaluate_policy_grid_with`] for policies that need a
//! per-thread workspace, such as an MPC solver), and its agreement with the MDP is
//! [`crate::mdp::policy_agreement`] at 5% of the control range.
//!
//! Outputs of [`run`] in the output folder:
//! - `summary.json`: [`Summary`];
//! - `policies.json`: [`PolicyFile`], every policy map on the grid;
//! - `policy.png`, `policy.svg`: the figure ([`crate::plot::policy`]);
//! - `run.json`: the run's manifest ([`ihmpc::io::RunManifest`]).
//!
//! The folder is one run, whole: it is built beside the target and swapped in at the end
//! ([`ihmpc::io::RunDir`]).

use crate::mdp::{self, CycleDistance, Grid2, MdpCycle, MdpSettings, MdpSolution};
use crate::plot::policy::{CycleOverlay, draw_policy_panels};
use crate::systems::point2d::{DEFAULT_PERIOD_STEPS, Point2d};
use ihmpc::controller::far_field::{self, FarFieldOptions, FarFieldRound};
use ihmpc::controller::{Ihmpc, IhmpcOptions, Terminal};
use ihmpc::cycle::{self, CycleOptions, LimitCycle, Ring};
use ihmpc::ddp::{ControlLimits, DdpOptions};
use ihmpc::error::{Error, Result};
use ihmpc::io::{RunDir, RunInfo};
use ihmpc::model::Const;
use ihmpc::model::{Dynamics, RunningCost, Vector};
use ihmpc::value::{self, FitReport, ValueFitOptions, ValueModel};
use indicatif::ProgressBar;
use plotters::style::RGBColor;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;
use std::time::Instant;

/// Fraction of the control range within which two policies are said to agree.
pub const AGREEMENT_FRACTION: f64 = 0.05;

/// Everything the experiment needs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Point2dConfig {
    /// The problem.
    pub problem: Point2d,
    /// Grid nodes per axis over the problem's state box.
    pub grid_nodes: usize,
    /// MDP solver settings; its control bounds are taken from `problem`.
    pub mdp: MdpSettings,
    /// Period `N` (steps) of the optimised limit cycle.
    pub period_steps: usize,
    /// MPC horizons whose policy maps are compared (Fig. 3 C, D).
    pub horizons: Vec<usize>,
    /// Start of the simulation that extracts the MDP's limit cycle.
    pub cycle_start: [f64; 2],
    /// Maximum steps of that simulation.
    pub cycle_max_steps: usize,
    /// Show progress bars.
    pub progress: bool,
    /// The far field of the terminal cost (beyond the paper, `ihmpc::controller::far_field`),
    /// fitted to the closed loop of the planner of horizon [`Point2dConfig::far_field_horizon`];
    /// `None`: the paper's quadratic models alone. With it, the policy maps are also made
    /// with the paper's models, for comparison.
    pub far_field: Option<FarFieldOptions>,
    /// Horizon of the planner whose closed loop the far field is fitted to.
    pub far_field_horizon: usize,
}

impl Default for Point2dConfig {
    fn default() -> Self {
        let problem = Point2d::default();
        Point2dConfig {
            problem,
            grid_nodes: 200,
            mdp: MdpSettings {
                u_min: problem.u_min,
                u_max: problem.u_max,
                ..MdpSettings::default()
            },
            period_steps: DEFAULT_PERIOD_STEPS,
            horizons: vec![2, 12],
            cycle_start: [1.0, 0.0],
            cycle_max_steps: 30_000,
            progress: true,
            far_field: Some(FarFieldOptions::default()),
            far_field_horizon: 12,
        }
    }
}

impl Point2dConfig {
    /// Check every field; the error names the offending one.
    pub fn validate(&self) -> Result<()> {
        self.problem.validate()?;
        self.mdp_settings().validate()?;
        if !(2..=4000).contains(&self.grid_nodes) {
            return Err(Error::invalid(
                "grid",
                format!(
                    "must be between 2 and 4000 nodes per axis, got {}",
                    self.grid_nodes
                ),
            ));
        }
        if self.period_steps < 8 {
            return Err(Error::invalid(
                "period",
                format!("must be at least 8 steps, got {}", self.period_steps),
            ));
        }
        if let Some(h) = self.horizons.iter().find(|&&h| h == 0) {
            return Err(Error::invalid(
                "horizons",
                format!("every horizon must be at least 1, got {h}"),
            ));
        }
        if !self.cycle_start.iter().all(|v| v.is_finite()) {
            return Err(Error::invalid("cycle_start", "must be finite"));
        }
        if self.cycle_max_steps < 10 {
            return Err(Error::invalid("cycle_max_steps", "must be at least 10"));
        }
        if let Some(f) = &self.far_field {
            f.validate()?;
        }
        if !(1..=1000).contains(&self.far_field_horizon) {
            return Err(Error::invalid("far_field_horizon", "must be between 1 and 1000"));
        }
        Ok(())
    }

    /// The MDP settings with the problem's control bounds.
    pub fn mdp_settings(&self) -> MdpSettings {
        MdpSettings {
            u_min: self.problem.u_min,
            u_max: self.problem.u_max,
            ..self.mdp
        }
    }

    /// The state grid.
    pub fn grid(&self) -> Result<Grid2> {
        Grid2::new(
            self.problem.x_min,
            self.problem.x_max,
            [self.grid_nodes, self.grid_nodes],
        )
    }
}

/// Result of the MDP stage.
#[derive(Clone, Debug)]
pub struct MdpStage {
    /// The solved MDP.
    pub solution: MdpSolution,
    /// Its limit cycle on the continuous dynamics.
    pub cycle: MdpCycle,
    /// Wall-clock seconds of the solve alone.
    pub solve_seconds: f64,
    /// Wall-clock seconds (solve and cycle extraction).
    pub seconds: f64,
}

fn bar(config: &Point2dConfig, len: u64, msg: &str) -> ProgressBar {
    super::progress_bar(config.progress, len, msg)
}

/// Stage 1: solve the MDP and extract its limit cycle.
pub fn run_mdp(config: &Point2dConfig) -> Result<MdpStage> {
    config.validate()?;
    let t = Instant::now();
    let settings = config.mdp_settings();
    let pb = bar(config, settings.max_iterations as u64, "MDP policy iteration");
    let solution = mdp::solve(&config.problem, config.grid()?, &settings, |r| {
        pb.set_message(format!(
            "MDP {}x{} span {:.1e}",
            r.grid_nodes[0],
            r.grid_nodes[1],
            r.upper_bound - r.lower_bound
        ));
        pb.inc(1);
    })?;
    pb.finish_and_clear();
    if !solution.converged {
        return Err(Error::Solver {
            solver: "mdp",
            reason: format!(
                "residual span {:.3e} above tolerance {:.3e} after {} iterations",
                solution.residual_span(),
                settings.tolerance,
                solution.iterations
            ),
        });
    }
    let start = Vector::<2>::new(config.cycle_start[0], config.cycle_start[1]);
    let solve_seconds = t.elapsed().as_secs_f64();
    let settle = 0.05 * solution.grid.spacing()[0];
    let cycle = mdp::limit_cycle(
        &config.problem,
        &solution.grid,
        |x| solution.control(x),
        start,
        config.cycle_max_steps,
        settle,
    )?;
    Ok(MdpStage {
        solution,
        cycle,
        solve_seconds,
        seconds: t.elapsed().as_secs_f64(),
    })
}

/// A closed trajectory with its controls, from any cycle optimiser.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CycleStage {
    /// Which optimiser produced it.
    pub method: String,
    /// States `x(1..N)`.
    pub states: Vec<Vector<2>>,
    /// Controls `u(1..N)`.
    pub controls: Vec<f64>,
    /// Wall-clock seconds.
    pub seconds: f64,
}

/// The ring the cycle optimisation starts from: the unit circle travelled once (clockwise) in
/// `n` steps.
pub fn initial_ring(n: usize) -> Ring<Const<2>> {
    Ring::periodic(
        (0..n)
            .map(|i| {
                let a = std::f64::consts::TAU * i as f64 / n as f64;
                Vector::<2>::new(a.cos(), -a.sin())
            })
            .collect(),
    )
}

/// Stage 2: the optimal `N`-step limit cycle by the penalty method of §III-B
/// ([`ihmpc::cycle::optimize`]), started from the unit circle travelled once per period.
pub fn run_cycle(config: &Point2dConfig) -> Result<(LimitCycle<Const<2>, Const<1>>, CycleStage)> {
    let t = Instant::now();
    let (cycle, report) = cycle::optimize(
        &config.problem,
        &config.problem,
        &initial_ring(config.period_steps),
        &CycleOptions::default(),
    )?;
    if !cycle.max_dynamics_residual.is_finite() || cycle.max_dynamics_residual > 1e-6 {
        return Err(Error::Solver {
            solver: "limit cycle",
            reason: format!(
                "dynamics residual {:.3e} after {} stages: {:?}",
                cycle.max_dynamics_residual,
                report.stages.len(),
                report.stop
            ),
        });
    }
    let stage = CycleStage {
        method: "penalty method on the ring (cycle::optimize, §III-B)".into(),
        states: cycle.states.clone(),
        controls: cycle.controls.iter().map(|u| u[0]).collect(),
        seconds: t.elapsed().as_secs_f64(),
    };
    Ok((cycle, stage))
}

/// Result of the value stage (§VI).
#[derive(Clone, Debug)]
pub struct ValueStage {
    /// The quadratic models fitted by least squares (§VI-B), used by the policies.
    pub model: ValueModel<Const<2>, Const<1>>,
    /// Mismatch of the plain cyclic backward integration, or why it failed (it diverges on
    /// this problem from zero models).
    pub backward: std::result::Result<FitReport, String>,
    /// Mismatch of the backward integration with the convexified cost (the start of the
    /// least-squares fit).
    pub backward_convexified: FitReport,
    /// Mismatch of the least-squares fit.
    pub least_squares: FitReport,
    /// The least-squares models with the far field fitted (the policies' terminal cost), if
    /// [`Point2dConfig::far_field`].
    pub far_field: Option<(ValueModel<Const<2>, Const<1>>, Vec<FarFieldRound>)>,
    /// Wall-clock seconds of the fits.
    pub seconds: f64,
}

impl ValueStage {
    /// The value model of the policies' terminal cost: with the far field if fitted.
    pub fn terminal_model(&self) -> &ValueModel<Const<2>, Const<1>> {
        self.far_field.as_ref().map_or(&self.model, |(m, _)| m)
    }
}

/// Stage 3: the value function around the cycle, by cyclic backward integration and by least
/// squares started from it (§VI).
pub fn run_value(config: &Point2dConfig, cycle: &LimitCycle<Const<2>, Const<1>>) -> Result<ValueStage> {
    let t = Instant::now();
    let exact = ValueFitOptions::default();
    // The ring cost is not convex inside the ring, so the plain backward integration of the
    // exact models diverges here; it converges with the convexified cost, and least squares
    // with the exact cost starts from there.
    let convex = ValueFitOptions {
        convexify_cost: true,
        ..exact.clone()
    };
    let plain = value::backward_integration(&config.problem, &config.problem, cycle, &exact);
    let (start, convex_report) =
        value::backward_integration(&config.problem, &config.problem, cycle, &convex)?;
    let (model, least_squares) =
        value::least_squares(&config.problem, &config.problem, cycle, Some(&start), &exact)?;
    let far_field = match &config.far_field {
        Some(options) => {
            let mut planner = policy_planner(config, &model, config.far_field_horizon)?;
            let rounds = far_field::fit(&mut planner, &config.problem, options)?;
            Some((planner.value().clone(), rounds))
        }
        None => None,
    };
    Ok(ValueStage {
        model,
        backward: plain.map(|(_, r)| r).map_err(|e| e.to_string()),
        backward_convexified: convex_report,
        least_squares,
        far_field,
        seconds: t.elapsed().as_secs_f64(),
    })
}

/// The IHMPC planner of the policy maps: full DDP with the problem's control bounds, run to
/// convergence from the cycle's linear feedback at every state (the policy of §V, not a
/// real-time budget).
pub fn policy_planner(
    config: &Point2dConfig,
    value: &ValueModel<Const<2>, Const<1>>,
    horizon: usize,
) -> Result<Ihmpc<Point2d, Point2d, Const<2>, Const<1>>> {
    let limits = ControlLimits::new(
        Vector::<1>::new(config.problem.u_min),
        Vector::<1>::new(config.problem.u_max),
    )?;
    let options = IhmpcOptions {
        horizon,
        ddp: DdpOptions {
            max_iterations: 100,
            limits: Some(limits),
            ..DdpOptions::default()
        },
        terminal: Terminal::Value,
        terminal_hessian_scale: 1.0,
        restart_every_step: false,
    };
    Ihmpc::new(config.problem, config.problem, value.clone(), options)
}

/// Stage 4: the IHMPC policy `u(x)` at every grid node, in parallel, one planner per worker.
pub fn ihmpc_policy_grid(
    config: &Point2dConfig,
    grid: &Grid2,
    value: &ValueModel<Const<2>, Const<1>>,
    horizon: usize,
) -> Result<Vec<f64>> {
    ihmpc_policy_grid_with(config, grid, value, horizon, None)
}

/// [`ihmpc_policy_grid`] with the terminal cost's phase chosen softly
/// ([`ihmpc::controller::SoftPhase`]; `None`: the nearest cycle point).
pub fn ihmpc_policy_grid_with(
    config: &Point2dConfig,
    grid: &Grid2,
    value: &ValueModel<Const<2>, Const<1>>,
    horizon: usize,
    soft: Option<ihmpc::controller::SoftPhase>,
) -> Result<Vec<f64>> {
    // Validate once; workers then clone a planner that is known to build.
    let mut planner = policy_planner(config, value, horizon)?;
    planner.set_soft_phase(soft)?;
    let (lo, hi) = (config.problem.u_min, config.problem.u_max);
    Ok(evaluate_policy_grid_with(
        grid,
        || planner.clone(),
        |mpc, x| {
            mpc.reset();
            match mpc.plan(x) {
                Ok(_) => mpc.action(x)[0].clamp(lo, hi),
                Err(_) => value.linear_feedback(x, &value.default_weights())[0].clamp(lo, hi),
            }
        },
    ))
}

/// Upper edges of the distance bands of [`agreement_by_distance`] in the summary: distance of a
/// grid state from the optimised cycle (the last band is unbounded).
pub const DISTANCE_BANDS: [f64; 4] = [0.5, 1.0, 1.5, f64::INFINITY];

/// Agreement of a policy map with the MDP policy over the grid states whose distance from the
/// cycle lies in `[from, to)`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AgreementBand {
    /// Lower edge of the band.
    pub from: f64,
    /// Upper edge of the band (`None`: unbounded).
    pub to: Option<f64>,
    /// Grid states in the band.
    pub states: usize,
    /// Fraction of them where the policy agrees with the reference (as
    /// [`crate::mdp::policy_agreement`]; 0 for an empty band).
    pub agreement: f64,
}

/// Distance of every node of `grid` from the closed polyline through `cycle`.
pub fn distance_from_cycle(grid: &Grid2, cycle: &[Vector<2>]) -> Result<Vec<f64>> {
    (0..grid.len())
        .into_par_iter()
        .map(|k| mdp::cycle_distance(&[grid.node(k)], cycle).map(|d| d.max))
        .collect()
}

/// Policy agreement (§VII-A, Fig. 3) split by the distance of each state from the cycle:
/// `distance[k]` is that of state `k` ([`distance_from_cycle`]), `upper` the increasing upper
/// edges of the bands (the first band starts at 0; an infinite edge gives an unbounded band).
/// States agree when `|other - reference| <= fraction * range`.
pub fn agreement_by_distance(
    reference: &[f64],
    other: &[f64],
    distance: &[f64],
    upper: &[f64],
    range: f64,
    fraction: f64,
) -> Result<Vec<AgreementBand>> {
    if other.len() != reference.len() || distance.len() != reference.len() {
        return Err(Error::Dimension {
            field: "policy map".into(),
            expected: reference.len(),
            got: if other.len() != reference.len() {
                other.len()
            } else {
                distance.len()
            },
        });
    }
    if !(range > 0.0 && fraction > 0.0) {
        return Err(Error::invalid(
            "range",
            format!("need positive range and fraction, got {range}, {fraction}"),
        ));
    }
    if upper.is_empty() || upper.windows(2).any(|w| w[0] >= w[1]) || upper[0] <= 0.0 {
        return Err(Error::invalid(
            "bands",
            "upper edges must be positive and increasing",
        ));
    }
    let tol = fraction * range;
    let mut from = 0.0;
    let mut bands = Vec::with_capacity(upper.len());
    for &to in upper {
        let (mut states, mut agree) = (0usize, 0usize);
        for k in 0..reference.len() {
            if distance[k] >= from && distance[k] < to {
                states += 1;
                if other[k].is_finite() && (other[k] - reference[k]).abs() <= tol {
                    agree += 1;
                }
            }
        }
        bands.push(AgreementBand {
            from,
            to: to.is_finite().then_some(to),
            states,
            agreement: if states > 0 {
                agree as f64 / states as f64
            } else {
                0.0
            },
        });
        from = to;
    }
    Ok(bands)
}

/// The summary fields of a cycle.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CycleSummary {
    /// Which optimiser produced it.
    pub method: String,
    /// Number of steps `N`.
    pub period_steps: usize,
    /// Average cost per step `(1/N) sum l(x(i), u(i))` (§VI-A).
    pub average_cost: f64,
    /// The same per unit time, `average_cost / h`.
    pub average_cost_per_time: f64,
    /// `max_i |f(x(i), u(i)) - x(i+1)|` (infinity norm), indices modulo `N`.
    pub max_dynamics_residual: f64,
    /// Mean distance of the cycle's points to the MDP cycle's polyline.
    pub distance_to_mdp_cycle: f64,
    /// Largest such distance.
    pub distance_to_mdp_cycle_max: f64,
}

/// Spectral radius of the closed-loop monodromy `prod_i (f_x(i) + f_u(i) K(i))` of the
/// locally-linear feedback policy of `value` (Fig. 3B, eq. 12's gains) once around the cycle:
/// below 1, the policy is a locally stable controller of the cycle.
pub fn closed_loop_radius(model: &Point2d, value: &ValueModel<Const<2>, Const<1>>) -> f64 {
    let mut a = ihmpc::model::Matrix::<2, 2>::identity();
    for i in 0..value.len() {
        let lin = model.linearize(&value.states[i], &value.controls[i]);
        a = (lin.fx + lin.fu * value.gains[i]) * a;
    }
    a.complex_eigenvalues()
        .iter()
        .map(|z| z.norm())
        .fold(0.0, f64::max)
}

/// Summarise any closed trajectory against the MDP's cycle.
pub fn cycle_summary<M: Dynamics<Const<2>, Const<1>> + RunningCost<Const<2>, Const<1>>>(
    model: &M,
    h: f64,
    cycle: &CycleStage,
    mdp_cycle: &[Vector<2>],
) -> Result<CycleSummary> {
    let n = cycle.states.len();
    if n == 0 || cycle.controls.len() != n {
        return Err(Error::Dimension {
            field: "cycle.controls".into(),
            expected: n,
            got: cycle.controls.len(),
        });
    }
    let mut total = 0.0;
    let mut residual = 0.0f64;
    for i in 0..n {
        let u = Vector::<1>::new(cycle.controls[i]);
        total += model.cost(&cycle.states[i], &u);
        residual = residual.max((model.step(&cycle.states[i], &u) - cycle.states[(i + 1) % n]).amax());
    }
    let CycleDistance { mean, max } = mdp::cycle_distance(&cycle.states, mdp_cycle)?;
    let average_cost = total / n as f64;
    Ok(CycleSummary {
        method: cycle.method.clone(),
        period_steps: n,
        average_cost,
        average_cost_per_time: average_cost / h,
        max_dynamics_residual: residual,
        distance_to_mdp_cycle: mean,
        distance_to_mdp_cycle_max: max,
    })
}

/// Evaluate a policy at every node of `grid`, in parallel (stage 4).
pub fn evaluate_policy_grid(grid: &Grid2, policy: impl Fn(&Vector<2>) -> f64 + Sync) -> Vec<f64> {
    (0..grid.len())
        .into_par_iter()
        .map(|k| policy(&grid.node(k)))
        .collect()
}

/// Evaluate a policy that needs mutable per-thread state (for example an MPC solver with its
/// workspace) at every node of `grid`, in parallel; `init` makes one state per worker.
pub fn evaluate_policy_grid_with<S>(
    grid: &Grid2,
    init: impl Fn() -> S + Sync + Send,
    policy: impl Fn(&mut S, &Vector<2>) -> f64 + Sync + Send,
) -> Vec<f64> {
    (0..grid.len())
        .into_par_iter()
        .map_init(&init, |s, k| policy(s, &grid.node(k)))
        .collect()
}

/// The `mdp` section of the summary.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MdpSummary {
    /// Optimal average cost per step.
    pub average_cost: f64,
    /// The same per unit time.
    pub average_cost_per_time: f64,
    /// Bracket `[min d, max d]` of the optimal average cost.
    pub average_cost_bounds: [f64; 2],
    /// Span of the final Bellman residual.
    pub residual_span: f64,
    /// Tolerance on that span.
    pub tolerance: f64,
    /// Policy-iteration steps over all levels.
    pub iterations: usize,
    /// Grid nodes per axis.
    pub grid_nodes: [usize; 2],
    /// Control levels scanned per greedy step.
    pub u_levels: usize,
    /// Golden-section refinement width.
    pub u_tolerance: f64,
    /// The MDP cycle's period rounded to steps.
    pub cycle_period_steps: usize,
    /// The MDP cycle's mean period (fractional steps).
    pub cycle_period: f64,
    /// Whether the MDP cycle met the settling criterion (crossings within 5% of the grid
    /// spacing over five revolutions).
    pub cycle_settled: bool,
    /// Spread of the MDP cycle's section crossings over its last five revolutions.
    pub cycle_crossing_spread: f64,
    /// Average cost per step along the MDP cycle on the continuous dynamics.
    pub cycle_average_cost: f64,
    /// Range of the MDP cycle's radius `|x|`.
    pub cycle_radius_range: [f64; 2],
}

/// The `value` section of the summary: how well each fit satisfies the backward step.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ValueSummary {
    /// Plain cyclic backward integration over several rounds (`Err` with the reason when it
    /// diverged).
    pub backward_integration: std::result::Result<FitReport, String>,
    /// Cyclic backward integration with the convexified cost.
    pub backward_integration_convexified: FitReport,
    /// Least-squares minimisation of the backward-step mismatch, started from the above.
    pub least_squares: FitReport,
    /// The far field of the terminal cost (beyond the paper), if fitted.
    #[serde(default)]
    pub far_field: Option<FarFieldSummary>,
}

/// The far field's fit in the summary.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FarFieldSummary {
    /// Horizon of the planner whose closed loop it was fitted to.
    pub horizon: usize,
    /// The fit's settings.
    pub options: FarFieldOptions,
    /// Each round's report.
    pub rounds: Vec<FarFieldRound>,
}

/// `summary.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// The run: its id (shared with the folder's `run.json`), the program's version, the
    /// command line and the settings.
    #[serde(default)]
    pub run: RunInfo,
    /// The problem solved.
    pub problem: Point2d,
    /// MDP ground truth.
    pub mdp: MdpSummary,
    /// The optimised limit cycle.
    pub cycle: Option<CycleSummary>,
    /// Mismatch of the two value fits (§VI-B).
    pub value: Option<ValueSummary>,
    /// Fraction of grid states where each policy is within 5% of the control range of the MDP
    /// policy; `null` for policies not computed. Keys: `linear_feedback`, `ihmpc_h{H}`.
    pub policy_agreement: BTreeMap<String, Option<f64>>,
    /// The same split by the distance of the state from the optimised cycle, in the bands of
    /// [`DISTANCE_BANDS`] ([`agreement_by_distance`]); keys as `policy_agreement`, computed
    /// policies only.
    pub policy_agreement_by_distance: BTreeMap<String, Vec<AgreementBand>>,
    /// The terminal cost of the IHMPC policies: `far_field` or `paper` (the quadratic models
    /// alone).
    #[serde(default)]
    pub terminal: String,
    /// With the far field: the IHMPC policies' agreement with the paper's quadratic models as
    /// terminal cost instead (keys `ihmpc_h{H}`), for comparison; empty otherwise.
    #[serde(default)]
    pub policy_agreement_paper_terminal: BTreeMap<String, f64>,
    /// The same by distance from the cycle.
    #[serde(default)]
    pub policy_agreement_by_distance_paper_terminal: BTreeMap<String, Vec<AgreementBand>>,
    /// Wall-clock seconds per stage (`mdp` with `mdp_solve` its solve alone, `cycle`,
    /// `value`, `policies`, `figure`, `total`).
    pub seconds: BTreeMap<String, f64>,
}

/// `policies.json`: every policy map on the grid.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PolicyFile {
    /// The grid; values are stored with flat index `j * n[0] + i` for position index `i` and
    /// velocity index `j` (rows of constant velocity, position fastest).
    pub grid: Grid2,
    /// Node positions `x1(i)`.
    pub x1: Vec<f64>,
    /// Node velocities `x2(j)`.
    pub x2: Vec<f64>,
    /// Control bounds `[u_min, u_max]`.
    pub u_bounds: [f64; 2],
    /// Policy maps by name (`mdp`, `linear_feedback`, `ihmpc_h{H}`).
    pub policies: BTreeMap<String, Vec<f64>>,
    /// The MDP's relative value function (minimum zero).
    pub mdp_value: Vec<f64>,
    /// The MDP's limit cycle `[x1, x2]` per step.
    pub mdp_cycle: Vec<[f64; 2]>,
    /// The optimised limit cycle `[x1, x2]` per step, if computed.
    pub optimised_cycle: Vec<[f64; 2]>,
}

/// The names at the top of the experiment's folder (besides `run.json`).
pub const OUTPUTS: [&str; 4] = ["summary.json", "policies.json", "policy.png", "policy.svg"];

/// Run every available stage as `run` (its id, version and command; the settings are recorded
/// from `config`) and write the outputs into the folder `out`, which afterwards holds this run
/// alone, whole ([`RunDir`]), or, if the run fails or is interrupted, what it held before.
/// The settings and `out` are checked before any work. Returns the summary.
pub fn run(config: &Point2dConfig, out: &Path, run: &RunInfo) -> Result<Summary> {
    config.validate()?;
    let run = run.with_settings(config)?;
    let dir = RunDir::begin(out, &run, &OUTPUTS)?;
    let summary = run_into(config, dir.path(), run)?;
    dir.finish()?;
    Ok(summary)
}

fn run_into(config: &Point2dConfig, out: &Path, run: RunInfo) -> Result<Summary> {
    let t0 = Instant::now();
    let mut seconds = BTreeMap::new();
    let mdp_stage = run_mdp(config)?;
    seconds.insert("mdp".to_string(), mdp_stage.seconds);
    seconds.insert("mdp_solve".to_string(), mdp_stage.solve_seconds);
    let sol = &mdp_stage.solution;
    let radii: Vec<f64> = mdp_stage.cycle.states.iter().map(|x| x.norm()).collect();

    let pb = bar(config, 1, "limit cycle (§III-B)");
    let (limit_cycle, cycle_stage) = run_cycle(config)?;
    pb.finish_and_clear();
    seconds.insert("cycle".to_string(), cycle_stage.seconds);
    let cycle = cycle_summary(
        &config.problem,
        config.problem.h,
        &cycle_stage,
        &mdp_stage.cycle.states,
    )?;

    let pb = bar(config, 1, "value function (§VI)");
    let value_stage = run_value(config, &limit_cycle)?;
    pb.finish_and_clear();
    seconds.insert("value".to_string(), value_stage.seconds);

    let tp = Instant::now();
    let mut policies = BTreeMap::new();
    policies.insert("mdp".to_string(), sol.policy.clone());
    let model = value_stage.terminal_model();
    let weights = model.default_weights();
    let (lo, hi) = (config.problem.u_min, config.problem.u_max);
    policies.insert(
        "linear_feedback".to_string(),
        evaluate_policy_grid(&sol.grid, |x| model.linear_feedback(x, &weights)[0].clamp(lo, hi)),
    );
    // The IHMPC policy maps with `terminal` at every horizon, timed as `policy_ihmpc_h{H}{tag}`.
    let mut policy_maps = |terminal: &ValueModel<Const<2>, Const<1>>, tag: &str, label: &str| {
        let mut maps = BTreeMap::new();
        for &h in &config.horizons {
            let pb = bar(config, 1, &format!("IHMPC policy map, horizon {h}{label}"));
            let t = Instant::now();
            let p = ihmpc_policy_grid(config, &sol.grid, terminal, h)?;
            seconds.insert(format!("policy_ihmpc_h{h}{tag}"), t.elapsed().as_secs_f64());
            pb.finish_and_clear();
            maps.insert(format!("ihmpc_h{h}"), p);
        }
        Ok::<_, Error>(maps)
    };
    policies.extend(policy_maps(model, "", "")?);
    let paper_policies = match value_stage.far_field {
        Some(_) => policy_maps(&value_stage.model, "_paper_terminal", ", paper's terminal cost")?,
        None => BTreeMap::new(),
    };
    seconds.insert("policies".to_string(), tp.elapsed().as_secs_f64());
    let mut agreement = BTreeMap::new();
    agreement.insert("linear_feedback".to_string(), None);
    for h in &config.horizons {
        agreement.insert(format!("ihmpc_h{h}"), None);
    }
    let distance = distance_from_cycle(&sol.grid, &cycle_stage.states)?;
    let mut by_distance = BTreeMap::new();
    let range = config.problem.control_range();
    let compare = |p: &[f64]| -> Result<(f64, Vec<AgreementBand>)> {
        Ok((
            mdp::policy_agreement(&sol.policy, p, range, AGREEMENT_FRACTION)?,
            agreement_by_distance(
                &sol.policy,
                p,
                &distance,
                &DISTANCE_BANDS,
                range,
                AGREEMENT_FRACTION,
            )?,
        ))
    };
    for (name, p) in &policies {
        if name != "mdp" {
            let (a, bands) = compare(p)?;
            agreement.insert(name.clone(), Some(a));
            by_distance.insert(name.clone(), bands);
        }
    }

    let mut paper_agreement = BTreeMap::new();
    let mut paper_by_distance = BTreeMap::new();
    for (name, p) in &paper_policies {
        let (a, bands) = compare(p)?;
        paper_agreement.insert(name.clone(), a);
        paper_by_distance.insert(name.clone(), bands);
    }

    let tf = Instant::now();
    let mut panels: Vec<(String, &[f64])> = vec![("MDP".to_string(), sol.policy.as_slice())];
    if let Some(p) = policies.get("linear_feedback") {
        panels.push(("linear feedback".to_string(), p.as_slice()));
    }
    for h in &config.horizons {
        if let Some(p) = policies.get(&format!("ihmpc_h{h}")) {
            panels.push((format!("IHMPC horizon {h}"), p.as_slice()));
        }
    }
    let panel_refs: Vec<(&str, &[f64])> = panels.iter().map(|(t, v)| (t.as_str(), *v)).collect();
    let overlays = [
        CycleOverlay {
            label: "MDP limit cycle",
            states: &mdp_stage.cycle.states,
            color: RGBColor(0, 0, 0),
            width: 5,
        },
        CycleOverlay {
            label: "optimised limit cycle",
            states: &cycle_stage.states,
            color: RGBColor(0, 200, 70),
            width: 2,
        },
    ];
    draw_policy_panels(
        Some(&out.join("policy.png")),
        Some(&out.join("policy.svg")),
        &sol.grid,
        &panel_refs,
        &overlays,
        (config.problem.u_min, config.problem.u_max),
    )?;
    seconds.insert("figure".to_string(), tf.elapsed().as_secs_f64());

    let to_pairs = |v: &[Vector<2>]| v.iter().map(|x| [x[0], x[1]]).collect::<Vec<_>>();
    let file = PolicyFile {
        grid: sol.grid,
        x1: sol.grid.axis(0),
        x2: sol.grid.axis(1),
        u_bounds: [config.problem.u_min, config.problem.u_max],
        policies,
        mdp_value: sol.value.clone(),
        mdp_cycle: to_pairs(&mdp_stage.cycle.states),
        optimised_cycle: to_pairs(&cycle_stage.states),
    };
    ihmpc::io::write_json(&out.join("policies.json"), &file)?;
    seconds.insert("total".to_string(), t0.elapsed().as_secs_f64());

    let settings = config.mdp_settings();
    let summary = Summary {
        run,
        problem: config.problem,
        mdp: MdpSummary {
            average_cost: sol.average_cost,
            average_cost_per_time: sol.average_cost / config.problem.h,
            average_cost_bounds: sol.average_cost_bounds,
            residual_span: sol.residual_span(),
            tolerance: settings.tolerance,
            iterations: sol.iterations,
            grid_nodes: sol.grid.n,
            u_levels: settings.u_levels,
            u_tolerance: settings.u_tolerance,
            cycle_period_steps: mdp_stage.cycle.period_steps,
            cycle_period: mdp_stage.cycle.period,
            cycle_settled: mdp_stage.cycle.settled,
            cycle_crossing_spread: mdp_stage.cycle.crossing_spread,
            cycle_average_cost: mdp_stage.cycle.average_cost,
            cycle_radius_range: [
                radii.iter().cloned().fold(f64::INFINITY, f64::min),
                radii.iter().cloned().fold(0.0, f64::max),
            ],
        },
        cycle: Some(cycle),
        value: Some(ValueSummary {
            backward_integration: value_stage.backward.clone(),
            backward_integration_convexified: value_stage.backward_convexified.clone(),
            least_squares: value_stage.least_squares.clone(),
            far_field: value_stage.far_field.as_ref().zip(config.far_field.as_ref()).map(
                |((_, rounds), o)| FarFieldSummary {
                    horizon: config.far_field_horizon,
                    options: o.clone(),
                    rounds: rounds.clone(),
                },
            ),
        }),
        terminal: if value_stage.far_field.is_some() {
            "far_field"
        } else {
            "paper"
        }
        .to_string(),
        policy_agreement_paper_terminal: paper_agreement,
        policy_agreement_by_distance_paper_terminal: paper_by_distance,
        policy_agreement: agreement,
        policy_agreement_by_distance: by_distance,
        seconds,
    };
    ihmpc::io::write_json(&out.join("summary.json"), &summary)?;
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn agreement_bands_split_by_distance() {
        let reference = [0.0, 0.0, 0.0, 0.0, 0.0];
        let other = [0.1, 1.0, 0.0, f64::NAN, 0.2];
        let distance = [0.1, 0.2, 0.7, 0.8, 5.0];
        let bands = agreement_by_distance(
            &reference,
            &other,
            &distance,
            &[0.5, 1.0, f64::INFINITY],
            2.0,
            0.1,
        )
        .unwrap();
        let got: Vec<(usize, f64)> = bands.iter().map(|b| (b.states, b.agreement)).collect();
        assert_eq!(got, vec![(2, 0.5), (2, 0.5), (1, 1.0)]);
        assert_eq!((bands[1].from, bands[1].to, bands[2].to), (0.5, Some(1.0), None));
        assert!(agreement_by_distance(&reference, &other, &distance, &[1.0, 0.5], 2.0, 0.1).is_err());
        assert!(agreement_by_distance(&reference, &other[..4], &distance, &[1.0], 2.0, 0.1).is_err());
    }

    #[test]
    fn distance_from_a_square_cycle() {
        let grid = Grid2::new([-2.0, -2.0], [2.0, 2.0], [5, 5]).unwrap();
        let square: Vec<Vector<2>> = [(1.0, 1.0), (1.0, -1.0), (-1.0, -1.0), (-1.0, 1.0)]
            .iter()
            .map(|&(a, b)| Vector::<2>::new(a, b))
            .collect();
        let d = distance_from_cycle(&grid, &square).unwrap();
        // Node (i, j) = (2, 2) is the origin, 1 from every side; (0, 2) is (-2, 0), 1 from the
        // left side; the corner (0, 0) is sqrt(2) from (-1, -1).
        assert!((d[grid.index(2, 2)] - 1.0).abs() < 1e-15);
        assert!((d[grid.index(0, 2)] - 1.0).abs() < 1e-15);
        assert!((d[grid.index(0, 0)] - 2f64.sqrt()).abs() < 1e-15);
        assert!(d[grid.index(3, 3)].abs() < 1e-15);
    }
}
