//! The whole hopper experiment of the paper (§VII-B, §VII-C, §IV) on built-in defaults, as run
//! by `ihmpc hopper --out DIR`:
//!
//! 1. the optimal limit cycle ([`super::hopper::optimize_gait`], §III-B);
//! 2. the value models around it ([`super::hopper::fit_value`], §VI: least squares started from
//!    the cyclic backward integration, both reported);
//! 3. steady hopping under IHMPC (§V) from the cycle;
//! 4. recovery from [`PipelineConfig::recovery_trials`] seeded starts, lying on the ground and
//!    upside down in the air included (Fig. 4);
//! 5. random pushes during steady hopping;
//! 6. model error: a plant with a longer top segment, the planner on the nominal model (Fig. 5);
//! 7. plain MPC (no terminal cost, §IV) with the same horizon on the same starts, and a sweep
//!    of longer horizons;
//! 8. filmstrips and animations of the runs.
//!
//! Outputs in the folder: `summary.json` ([`Summary`]), `recovery.json` (every start and its
//! [`Outcome`]), and one folder per drawn run (`cycle/`, `steady/`, `recovery/`,
//! `model_error/`, `plain_mpc/`) with `trajectory.json`, `outcome.json` (runs only),
//! `filmstrip.png`, `filmstrip.svg` and `animation.gif`; and `run.json`, the manifest of the
//! run ([`ihmpc::io::RunManifest`]). The folder is one run, whole: it is built beside the
//! target and swapped in at the end ([`ihmpc::io::RunDir`]).
//!
//! The offline stages alone ([`offline`]) can be saved and read back to the last bit
//! ([`SavedOffline`], the file of `ihmpc hopper offline`).

use super::hopper::{self as stages, GaitConfig, GaitStage, GaitSummary, ValueStage};
use super::hopper_trials::{
    Controller, Criterion, Offline, Outcome, PushSchedule, RecoveryStart, StartDistribution, StartKind,
    Tally, check_trials, recovery_starts, run_steps,
};
use crate::systems::hopper::{Hopper, HopperConfig, HopperCost, Integrator, NU, NX, Trajectory};
use ihmpc::cycle::{CycleReport, LimitCycle, Ring};
use ihmpc::error::{Error, Result};
use ihmpc::io::{RunDir, RunInfo};
use ihmpc::model::Const;
use ihmpc::model::Vector;
use ihmpc::value::{FitReport, ValueModel};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;
use std::time::Instant;

/// Settings of the pipeline; every field has a default (JSON may give any subset).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PipelineConfig {
    /// The gait optimisation.
    pub gait: GaitConfig,
    /// Planning horizon of IHMPC and of plain MPC (steps; the paper: 10).
    pub horizon: usize,
    /// Start every planning call from the cheapest of the shifted plan and the two cold-start
    /// guesses (`IhmpcOptions::restart_every_step`); `false` is the paper's shift-only warm
    /// start.
    pub restart_every_step: bool,
    /// The plant's time stepping (its body, contact and torque limit are the planner's model,
    /// `gait.hopper`).
    pub plant: PlantSettings,
    /// Run the recovery starts and the steady run again on a plant with twice the substeps
    /// (half the physics step), the planner unchanged ([`ConvergenceSummary`]).
    pub convergence: bool,
    /// Length of the steady-hopping run (s; every duration here is at most
    /// [`super::hopper_trials::MAX_RUN_SECONDS`]).
    pub steady_seconds: f64,
    /// Number of recovery starts (every trial count here is between 1 and
    /// [`super::hopper_trials::MAX_TRIALS`]).
    pub recovery_trials: usize,
    /// Further IHMPC horizons at which the recovery experiment is repeated (the main one is
    /// `horizon`).
    pub recovery_horizons: Vec<usize>,
    /// Length of each recovery run (s).
    pub recovery_seconds: f64,
    /// Seed of the starts and pushes.
    pub seed: u64,
    /// Distribution of the recovery starts.
    pub starts: StartDistribution,
    /// Number of runs with pushes.
    pub push_trials: usize,
    /// The pushes.
    pub pushes: PushSchedule,
    /// Length of each run with pushes (s).
    pub push_seconds: f64,
    /// Top-segment length of the plant in the model-error experiment (m; the paper: 0.8).
    pub model_error_top_length: f64,
    /// Length of the model-error run from the cycle (s).
    pub model_error_seconds: f64,
    /// Recovery starts (the first ones) also run on the model-error plant.
    pub model_error_trials: usize,
    /// Further top-segment lengths of the plant (m), each run on the same recovery starts as
    /// `model_error_top_length`: how much of this model error the planner tolerates.
    pub model_error_sweep: Vec<f64>,
    /// Recovery starts (the first ones) run with plain MPC at each horizon of
    /// `plain_mpc_horizons`, and with IHMPC on backward-integration value models.
    pub comparison_trials: usize,
    /// Horizons of the plain-MPC sweep (`horizon` is always added).
    pub plain_mpc_horizons: Vec<usize>,
    /// Draw the filmstrips and animations.
    pub figures: bool,
    /// Use every n-th state in the animations.
    pub gif_stride: usize,
    /// Seconds of each run shown in its filmstrip and animation (from its start).
    pub figure_seconds: f64,
    /// Show progress bars.
    pub progress: bool,
}

impl Default for PipelineConfig {
    fn default() -> Self {
        PipelineConfig {
            gait: GaitConfig::default(),
            horizon: 10,
            restart_every_step: true,
            plant: PlantSettings::default(),
            convergence: true,
            steady_seconds: 30.0,
            recovery_trials: 200,
            recovery_horizons: vec![],
            recovery_seconds: 10.0,
            seed: 2011,
            starts: StartDistribution::default(),
            push_trials: 30,
            pushes: PushSchedule::default(),
            push_seconds: 10.0,
            model_error_top_length: 0.8,
            model_error_seconds: 30.0,
            model_error_trials: 30,
            model_error_sweep: vec![0.55, 0.6, 0.65, 0.7],
            comparison_trials: 12,
            plain_mpc_horizons: vec![10, 20, 40],
            figures: true,
            gif_stride: 2,
            figure_seconds: 10.0,
            progress: true,
        }
    }
}

/// Most entries of each list of further runs in [`PipelineConfig`]
/// ([`PipelineConfig::recovery_horizons`], [`PipelineConfig::model_error_sweep`],
/// [`PipelineConfig::plain_mpc_horizons`]): each entry repeats an experiment.
pub const MAX_SWEEP_LENGTH: usize = 32;

impl PipelineConfig {
    /// Settings from JSON text: an object with any subset of the fields (an array, a number or
    /// a duplicate key is refused). Not yet [`PipelineConfig::validate`]d: options given
    /// besides the file may still change it.
    pub fn from_json(text: &str) -> Result<Self> {
        let value: serde_json::Value = serde_json::from_str(text)
            .map_err(|e| Error::invalid("settings", format!("invalid JSON: {e}")))?;
        if !value.is_object() {
            return Err(Error::invalid(
                "settings",
                "must be a JSON object of settings, {\"field\": value, ...}",
            ));
        }
        serde_json::from_str(text).map_err(|e| Error::invalid("settings", e.to_string()))
    }

    /// The closed-loop settings of these experiments ([`Offline`]) around `gait` and `value`.
    pub fn offline<'a>(
        &self,
        gait: &'a GaitStage,
        value: &'a ValueModel<Const<NX>, Const<NU>>,
    ) -> Offline<'a> {
        Offline {
            gait,
            value,
            restart_every_step: self.restart_every_step,
        }
    }

    /// Check every setting; the error names the field.
    pub fn validate(&self) -> Result<()> {
        self.gait.validate()?;
        self.starts.validate()?;
        self.pushes.validate()?;
        let max = ihmpc::ddp::MAX_HORIZON;
        if self.horizon == 0 || self.horizon > max {
            return Err(Error::invalid(
                "horizon",
                format!("must be between 1 and {max}, got {}", self.horizon),
            ));
        }
        self.plant.validate()?;
        if self.convergence {
            PlantSettings {
                substeps: 2 * self.plant.substeps,
                ..self.plant.clone()
            }
            .validate()
            .map_err(|e| Error::invalid("convergence", format!("the plant with twice the substeps: {e}")))?;
        }
        let h = self.gait.hopper.time_step;
        for (name, v) in [
            ("steady_seconds", self.steady_seconds),
            ("recovery_seconds", self.recovery_seconds),
            ("push_seconds", self.push_seconds),
            ("model_error_seconds", self.model_error_seconds),
            ("figure_seconds", self.figure_seconds),
        ] {
            run_steps(name, v, h)?;
        }
        if !(self.model_error_top_length.is_finite() && self.model_error_top_length > 0.0) {
            return Err(Error::invalid(
                "model_error_top_length",
                format!("must be positive and finite, got {}", self.model_error_top_length),
            ));
        }
        for (name, n) in [
            ("recovery_trials", self.recovery_trials),
            ("push_trials", self.push_trials),
            ("model_error_trials", self.model_error_trials),
            ("comparison_trials", self.comparison_trials),
        ] {
            check_trials(name, n)?;
        }
        for (name, n) in [
            ("recovery_horizons", self.recovery_horizons.len()),
            ("model_error_sweep", self.model_error_sweep.len()),
            ("plain_mpc_horizons", self.plain_mpc_horizons.len()),
        ] {
            if n > MAX_SWEEP_LENGTH {
                return Err(Error::invalid(
                    name,
                    format!("must have at most {MAX_SWEEP_LENGTH} entries, got {n}"),
                ));
            }
        }
        if let Some(l) = self
            .model_error_sweep
            .iter()
            .find(|l| !(l.is_finite() && **l > 0.0))
        {
            return Err(Error::invalid(
                "model_error_sweep",
                format!("every length must be positive and finite, got {l}"),
            ));
        }
        if self.recovery_horizons.iter().any(|&h| h == 0 || h > max) {
            return Err(Error::invalid(
                "recovery_horizons",
                format!("every horizon must be between 1 and {max}"),
            ));
        }
        if self.plain_mpc_horizons.iter().any(|&h| h == 0 || h > max) {
            return Err(Error::invalid(
                "plain_mpc_horizons",
                format!("every horizon must be between 1 and {max}"),
            ));
        }
        if self.gif_stride == 0 {
            return Err(Error::invalid("gif_stride", "must be at least 1"));
        }
        Ok(())
    }
}

/// The time stepping of the plant of the closed-loop experiments; the body, contact and torque
/// limit are those of the planner's model.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PlantSettings {
    /// The integrator.
    pub integrator: Integrator,
    /// Substeps per control step.
    pub substeps: usize,
}

impl Default for PlantSettings {
    /// The default model's time stepping ([`HopperConfig::default`]: the conserving integrator
    /// in 2 ms substeps).
    fn default() -> Self {
        let c = HopperConfig::default();
        PlantSettings {
            integrator: c.integrator,
            substeps: c.substeps,
        }
    }
}

impl PlantSettings {
    /// Check the substeps (the error names `plant.substeps`).
    pub fn validate(&self) -> Result<()> {
        HopperConfig {
            substeps: self.substeps,
            ..HopperConfig::default()
        }
        .validate()
        .map_err(|e| match e {
            Error::InvalidInput { field, reason } => Error::invalid(format!("plant.{field}"), reason),
            other => other,
        })
    }

    /// The plant: `model` with this time stepping.
    pub fn plant(&self, model: &HopperConfig) -> Result<Hopper> {
        Hopper::new(HopperConfig {
            integrator: self.integrator,
            substeps: self.substeps,
            ..model.clone()
        })
    }
}

/// How a model steps, in the summary.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Stepping {
    /// The integrator.
    pub integrator: Integrator,
    /// Substeps per control step.
    pub substeps: usize,
    /// Physics step (s).
    pub substep_seconds: f64,
    /// Hinge torque limit (N m; `null`: unlimited).
    pub torque_limit: Option<f64>,
}

impl Stepping {
    fn of(h: &Hopper) -> Self {
        let c = h.config();
        Stepping {
            integrator: c.integrator,
            substeps: c.substeps,
            substep_seconds: c.time_step / c.substeps as f64,
            torque_limit: c.torque_limit.value(),
        }
    }
}

/// The physics audit of one experiment's runs on the plant.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PhysicsRow {
    /// Runs audited.
    pub runs: usize,
    /// Steps in flight over all runs.
    pub flight_steps: usize,
    /// Largest deviation from ballistic motion of a step in flight (m/s per step,
    /// [`Outcome::max_ballistic_deviation`]).
    pub max_ballistic_deviation: f64,
    /// Largest energy error of a step in flight (J, [`Outcome::max_flight_energy_error`]).
    pub max_flight_energy_error: f64,
    /// Largest energy gain not paid by the torques of a step in contact (J,
    /// [`Outcome::max_contact_energy_gain`]).
    pub max_contact_energy_gain: f64,
}

impl PhysicsRow {
    fn of<'a>(outcomes: impl IntoIterator<Item = &'a Outcome>) -> Self {
        let mut r = PhysicsRow::default();
        for o in outcomes {
            r.runs += 1;
            r.flight_steps += o.flight_steps;
            r.max_ballistic_deviation = r.max_ballistic_deviation.max(o.max_ballistic_deviation);
            r.max_flight_energy_error = r.max_flight_energy_error.max(o.max_flight_energy_error);
            r.max_contact_energy_gain = r.max_contact_energy_gain.max(o.max_contact_energy_gain);
        }
        r
    }
}

/// What the plant's physics was and what it did.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PhysicsSummary {
    /// The plant of the closed-loop experiments.
    pub plant: Stepping,
    /// The planners' model (the model of the limit cycle and the value fit).
    pub planner: Stepping,
    /// Largest deviation from ballistic motion over every experiment (m/s per step).
    pub max_ballistic_deviation: f64,
    /// Largest energy error of a step in flight over every experiment (J).
    pub max_flight_energy_error: f64,
    /// Largest energy gain of a step in contact not paid by the torques, over every
    /// experiment (J).
    pub max_contact_energy_gain: f64,
    /// Per experiment.
    pub experiments: BTreeMap<String, PhysicsRow>,
}

/// The results again with the plant's physics step halved (twice the substeps), the planner
/// and the starts unchanged.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ConvergenceSummary {
    /// Substeps of the finer plant.
    pub substeps: usize,
    /// Recovery from the same starts.
    pub recovery: Tally,
    /// Its success rate minus the main one (percentage points).
    pub recovery_change_points: f64,
    /// Mean speed of the steady run from the cycle (m/s).
    pub steady_mean_speed: f64,
    /// Its relative change from the main steady run.
    pub steady_speed_relative_change: f64,
    /// The audit of those runs.
    pub physics: PhysicsRow,
}

/// The limit cycle's numbers in the summary.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CycleSummary {
    /// Mean forward speed (closing shift over the period, m/s).
    pub mean_speed: f64,
    /// Average cost per step `c` of the task cost the cycle and the planner use (target speed
    /// [`CycleSummary::target_speed`]).
    pub average_cost: f64,
    /// Average per step of the paper's cost as written (target speed 1 m/s) on the same cycle.
    pub paper_average_cost: f64,
    /// Target speed `v*` of the task cost (calibrated unless fixed by the settings).
    pub target_speed: f64,
    /// The speed calibration, `(v*, mean speed)` per released cycle ([`GaitStage::calibration`]).
    pub calibration: Vec<[f64; 2]>,
    /// Whether the calibration reached the requested gait speed ([`GaitStage::speed_calibrated`];
    /// `null`: none asked).
    pub speed_calibrated: Option<bool>,
    /// `max_i |psi(i)|`.
    pub max_dynamics_residual: f64,
    /// Period (steps).
    pub period_steps: usize,
    /// Everything else about the cycle.
    pub details: GaitSummary,
    /// The cycle at the fixed shift of [`GaitConfig::speed`] (1 m/s by default) before the shift
    /// was released.
    pub fixed_speed: GaitSummary,
}

/// The value fits in the summary.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ValueSummary {
    /// Cyclic backward integration (§VI-B, several rounds of eq. 4).
    pub backward_integration: FitReport,
    /// Least squares (§VI-B), started from the backward integration.
    pub least_squares: FitReport,
    /// IHMPC with the backward-integration models instead, on the comparison starts.
    pub backward_integration_ihmpc: Tally,
}

/// Wall-clock seconds of the offline stages.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct OfflineSeconds {
    /// Limit cycle (initial ring and both continuations).
    pub cycle: f64,
    /// Value fit (backward integration and least squares).
    pub value: f64,
}

/// Steady hopping under IHMPC.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SteadySummary {
    /// Mean horizontal centre-of-mass speed over the run (m/s).
    pub mean_speed: f64,
    /// Median planning time per 20 ms control step (s; one thread, nothing else running in
    /// the process).
    pub mpc_step_seconds_median: f64,
    /// Largest planning time (s).
    pub mpc_step_seconds_max: f64,
    /// Control period over the median planning time.
    pub real_time_factor: f64,
    /// Mean DDP iterations per step.
    pub mean_iterations: f64,
    /// Mean running cost per step over the run.
    pub average_cost: f64,
    /// The cycle's average cost, for comparison.
    pub cycle_average_cost: f64,
    /// The whole outcome.
    pub outcome: Outcome,
}

/// Recovery from the perturbed starts.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RecoverySummary {
    /// IHMPC horizon of the figures below (steps).
    pub horizon: usize,
    /// Number of starts.
    pub trials: usize,
    /// Fraction that hop again by the end.
    pub success_rate: f64,
    /// Per family of start.
    pub by_kind: BTreeMap<String, Tally>,
    /// The trials that failed.
    pub failures: Vec<usize>,
    /// Median over the trials of each trial's median planning time (s; trials run in
    /// parallel, two at a time on two cores).
    pub plan_seconds_median: f64,
    /// Largest planning time (s).
    pub plan_seconds_max: f64,
    /// Largest number of DDP iterations of a planning call.
    pub max_iterations: usize,
    /// The criterion of success.
    pub criterion: Criterion,
    /// The distribution of the starts.
    pub distribution: StartDistribution,
    /// The same starts at the further horizons of [`PipelineConfig::recovery_horizons`]:
    /// horizon -> successes, and per family of start.
    pub other_horizons: BTreeMap<String, RecoveryAtHorizon>,
    /// Seed.
    pub seed: u64,
}

/// Recovery at a further horizon.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RecoveryAtHorizon {
    /// All starts.
    pub all: Tally,
    /// Per family of start.
    pub by_kind: BTreeMap<String, Tally>,
    /// The trials that failed.
    pub failures: Vec<usize>,
    /// Median over the trials of each trial's median planning time (s).
    pub plan_seconds_median: f64,
}

/// Model error: the plant's top segment longer than the planner's.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ModelErrorSummary {
    /// Top-segment length of the plant (m).
    pub top_length: f64,
    /// Whether the run from the cycle hops at the end, by [`ModelErrorSummary::criterion`].
    pub success: bool,
    /// Whether it also meets the recovery experiment's criterion (the nominal speed +- 20%).
    pub strict_success: bool,
    /// Its mean speed over the whole run (m/s).
    pub mean_speed: f64,
    /// Its outcome.
    pub outcome: Outcome,
    /// The criterion of this experiment ([`Criterion::for_model_error`]: hopping forward at
    /// 50-150% of the cycle's speed).
    pub criterion: Criterion,
    /// Recovery starts on the modified plant, by [`ModelErrorSummary::criterion`].
    pub recovery: Tally,
    /// The same runs by the recovery experiment's criterion.
    pub recovery_strict: Tally,
    /// The same starts on plants with the other top-segment lengths of
    /// [`PipelineConfig::model_error_sweep`].
    #[serde(default)]
    pub sweep: Vec<ModelErrorRow>,
}

/// The recovery starts on a plant with one top-segment length.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ModelErrorRow {
    /// Top-segment length of the plant (m).
    pub top_length: f64,
    /// Recovery starts on that plant, by the model-error criterion.
    pub recovery: Tally,
    /// The same runs by the recovery experiment's criterion.
    pub recovery_strict: Tally,
}

/// Plain MPC at one horizon.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PlainMpcRow {
    /// Horizon (steps).
    pub horizon: usize,
    /// The run from the cycle.
    pub from_cycle: Outcome,
    /// The comparison starts.
    pub recovery: Tally,
    /// Median planning time over the run from the cycle (s).
    pub plan_seconds_median: f64,
}

/// Plain MPC against IHMPC.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PlainMpcSummary {
    /// Success rate of plain MPC with IHMPC's horizon: the run from the cycle and the
    /// comparison starts together.
    pub success_rate: f64,
    /// Success rate of IHMPC on the same runs.
    pub ihmpc_success_rate: f64,
    /// Horizon of that comparison.
    pub horizon: usize,
    /// The sweep over horizons.
    pub sweep: Vec<PlainMpcRow>,
    /// Shortest horizon of the sweep at which plain MPC succeeds on every run, if any.
    pub shortest_horizon_that_hops: Option<usize>,
}

/// `DIR/summary.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// The run: its id (shared with the folder's `run.json`), the program's version, the
    /// command line and the settings.
    #[serde(default)]
    pub run: RunInfo,
    /// The limit cycle.
    pub cycle: CycleSummary,
    /// The value fits.
    pub value: ValueSummary,
    /// Offline wall-clock seconds.
    pub offline_seconds: OfflineSeconds,
    /// Steady hopping.
    pub ihmpc: SteadySummary,
    /// Recovery.
    pub recovery: RecoverySummary,
    /// Pushes.
    pub pushes: Tally,
    /// Model error.
    pub model_error: ModelErrorSummary,
    /// Plain MPC.
    pub plain_mpc: PlainMpcSummary,
    /// The plant's physics and its audit.
    pub physics: PhysicsSummary,
    /// The same experiments with the physics step halved (`null` when not run).
    pub convergence: Option<ConvergenceSummary>,
    /// Wall-clock seconds of every stage.
    pub seconds: BTreeMap<String, f64>,
    /// The settings.
    pub config: PipelineConfig,
}

/// A run to write and draw: folder name, plant, states, controls, outcome.
type DrawJob<'a> = (
    &'a str,
    &'a Hopper,
    &'a [Vector<NX>],
    Option<&'a [Vector<NU>]>,
    Option<&'a Outcome>,
);

fn write_run(
    dir: &Path,
    plant: &Hopper,
    states: &[Vector<NX>],
    controls: Option<&[Vector<NU>]>,
    outcome: Option<&Outcome>,
    config: &PipelineConfig,
) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| Error::Io {
        path: dir.display().to_string(),
        source: e,
    })?;
    let traj = Trajectory::new(plant.time_step(), states, controls).with_config(plant.config());
    ihmpc::io::write_json(&dir.join("trajectory.json"), &traj)?;
    if let Some(o) = outcome {
        ihmpc::io::write_json(&dir.join("outcome.json"), o)?;
    }
    if config.figures {
        let shown = ((config.figure_seconds / plant.time_step()).round() as usize + 1).min(states.len());
        crate::plot::hopper::draw_trajectory(
            plant,
            &states[..shown],
            plant.time_step(),
            dir,
            8,
            config.gif_stride,
        )?;
    }
    Ok(())
}

/// The offline stages: the limit cycle and the value models.
pub fn offline(gait: &GaitConfig) -> Result<(GaitStage, ValueStage)> {
    let g = stages::optimize_gait(gait)?;
    let v = stages::fit_value(&g.hopper, &g.cost, &g.cycle, &stages::value_options(false))?;
    Ok((g, v))
}

/// The name of the format of a saved offline stage ([`SavedOffline`]); its `format` field is
/// `<name>-<version>`, `ihmpc-hopper-offline-1` for [`OFFLINE_FORMAT_VERSION`] 1.
pub const OFFLINE_FORMAT_NAME: &str = "ihmpc-hopper-offline";

/// The version of the format of a saved offline stage that this build writes and reads.
pub const OFFLINE_FORMAT_VERSION: u32 = 1;

/// The task cost's scalars, as saved.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct SavedCost {
    target_speed: f64,
    target_height: f64,
    w_speed: f64,
    w_height: f64,
    w_control: f64,
}

/// The offline stages ([`offline`]: the limit cycle and the value models) with the settings and
/// the model they were made for, as a JSON file that reads back to the last bit: the file of
/// `ihmpc hopper offline --out FILE` and of the Python package's `Offline.save`.
///
/// Its `format` is `ihmpc-hopper-offline-<version>` ([`OFFLINE_FORMAT_NAME`],
/// [`OFFLINE_FORMAT_VERSION`]); `settings` are the complete pipeline settings (of which
/// `gait` made the stages) and `model` the planner's model of the cycle. A file of another
/// format or version, with unknown or missing fields, or whose cycle and value models do not
/// fit together, is refused with the field named; [`SavedOffline::check_made_for`] refuses
/// one made for other gait settings.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SavedOffline {
    format: String,
    settings: PipelineConfig,
    model: HopperConfig,
    cost: SavedCost,
    calibration: Vec<[f64; 2]>,
    speed_calibrated: Option<bool>,
    initial: Ring<Const<NX>>,
    cycle: LimitCycle<Const<NX>, Const<NU>>,
    fixed_speed_cycle: LimitCycle<Const<NX>, Const<NU>>,
    fixed_speed_summary: GaitSummary,
    report: CycleReport,
    summary: GaitSummary,
    seconds: f64,
    value: ValueModel<Const<NX>, Const<NU>>,
    backward: FitReport,
    least_squares: FitReport,
    backward_seconds: f64,
    least_squares_seconds: f64,
}

impl SavedOffline {
    /// The stages `gait` and `fit`, made with `settings` (`gait` of [`offline`]`(&settings.gait)`).
    pub fn new(settings: &PipelineConfig, gait: &GaitStage, fit: &ValueStage) -> Self {
        SavedOffline {
            format: format!("{OFFLINE_FORMAT_NAME}-{OFFLINE_FORMAT_VERSION}"),
            settings: settings.clone(),
            model: gait.hopper.config().clone(),
            cost: SavedCost {
                target_speed: gait.cost.target_speed,
                target_height: gait.cost.target_height,
                w_speed: gait.cost.w_speed,
                w_height: gait.cost.w_height,
                w_control: gait.cost.w_control,
            },
            calibration: gait.calibration.clone(),
            speed_calibrated: gait.speed_calibrated,
            initial: gait.initial.clone(),
            cycle: gait.cycle.clone(),
            fixed_speed_cycle: gait.fixed_speed_cycle.clone(),
            fixed_speed_summary: gait.fixed_speed_summary.clone(),
            report: gait.report.clone(),
            summary: gait.summary.clone(),
            seconds: gait.seconds,
            value: fit.value.clone(),
            backward: fit.backward.clone(),
            least_squares: fit.least_squares.clone(),
            backward_seconds: fit.backward_seconds,
            least_squares_seconds: fit.least_squares_seconds,
        }
    }

    /// The settings the stages were made with.
    pub fn settings(&self) -> &PipelineConfig {
        &self.settings
    }

    /// Read a saved offline stage from JSON text, checking its format and version first, then
    /// every field, then that the cycle and the value models fit together.
    pub fn from_json(text: &str) -> Result<Self> {
        let value: serde_json::Value = serde_json::from_str(text)
            .map_err(|e| Error::invalid("offline", format!("invalid JSON: {e}")))?;
        let format = value.get("format").and_then(|f| f.as_str()).ok_or_else(|| {
            Error::invalid(
                "format",
                format!(
                    "missing: not a saved offline stage ({OFFLINE_FORMAT_NAME}-{OFFLINE_FORMAT_VERSION})"
                ),
            )
        })?;
        let version = format
            .strip_prefix(OFFLINE_FORMAT_NAME)
            .and_then(|v| v.strip_prefix('-'))
            .ok_or_else(|| {
                Error::invalid(
                    "format",
                    format!("{format:?} is not a saved offline stage ({OFFLINE_FORMAT_NAME}-<version>)"),
                )
            })?;
        if version.parse::<u32>().ok() != Some(OFFLINE_FORMAT_VERSION) {
            return Err(Error::invalid(
                "format",
                format!(
                    "version {version:?} of {OFFLINE_FORMAT_NAME} is not known to this build, which reads version {OFFLINE_FORMAT_VERSION}"
                ),
            ));
        }
        let saved: SavedOffline =
            serde_json::from_value(value).map_err(|e| Error::invalid("offline", e.to_string()))?;
        saved.settings.validate()?;
        let n = saved.cycle.len();
        let v = &saved.value;
        let lengths = [
            saved.cycle.controls.len(),
            v.len(),
            v.controls.len(),
            v.v.len(),
            v.vx.len(),
            v.vxx.len(),
            v.gains.len(),
        ];
        if n == 0 || lengths.iter().any(|&l| l != n) {
            return Err(Error::invalid(
                "cycle",
                "the cycle's states and controls and the value models must have one entry per point",
            ));
        }
        if v.invariant.iter().chain(&v.periodic).any(|&i| i >= NX) {
            return Err(Error::invalid(
                "value",
                format!("the invariant and periodic coordinates must be below {NX}"),
            ));
        }
        let own = HopperConfig {
            sigma: saved.model.sigma,
            ..saved.settings.gait.hopper.clone()
        };
        if own != saved.model {
            return Err(Error::invalid(
                "model",
                "is not the model of the settings (`settings.gait.hopper`, its contact smoothing aside)",
            ));
        }
        Ok(saved)
    }

    /// Read a saved offline stage from `path` ([`SavedOffline::from_json`]); errors name the
    /// path.
    pub fn load(path: &Path) -> Result<Self> {
        let text = ihmpc::io::read_to_string(path)?;
        Self::from_json(&text).map_err(|e| match e {
            Error::InvalidInput { field, reason } => {
                Error::invalid(format!("{}: {field}", path.display()), reason)
            }
            other => other,
        })
    }

    /// Write the file atomically.
    pub fn save(&self, path: &Path) -> Result<()> {
        ihmpc::io::write_json(path, self)
    }

    /// An error naming the first setting in which `gait` differs from the gait settings the
    /// stages were made with (`gait.target_speed`, `gait.hopper.torque_limit`, ...), so that
    /// a run with the file gives what the same run without it would.
    pub fn check_made_for(&self, gait: &GaitConfig) -> Result<()> {
        let to_value =
            |g: &GaitConfig| serde_json::to_value(g).map_err(|e| Error::invalid("gait", e.to_string()));
        match first_difference(&to_value(&self.settings.gait)?, &to_value(gait)?, "gait") {
            None => Ok(()),
            Some((path, made, wanted)) => Err(Error::invalid(
                path,
                format!("the offline stage was made with {made}, this run asks for {wanted}"),
            )),
        }
    }

    /// The stages: the gait (model, cost, cycle) and the value models.
    pub fn into_stages(self) -> Result<(GaitStage, ValueStage)> {
        let hopper = Hopper::new(self.model)?;
        let cost = HopperCost {
            hopper: hopper.clone(),
            target_speed: self.cost.target_speed,
            target_height: self.cost.target_height,
            w_speed: self.cost.w_speed,
            w_height: self.cost.w_height,
            w_control: self.cost.w_control,
        };
        Ok((
            GaitStage {
                hopper,
                cost,
                calibration: self.calibration,
                speed_calibrated: self.speed_calibrated,
                initial: self.initial,
                cycle: self.cycle,
                fixed_speed_cycle: self.fixed_speed_cycle,
                fixed_speed_summary: self.fixed_speed_summary,
                report: self.report,
                summary: self.summary,
                seconds: self.seconds,
            },
            ValueStage {
                value: self.value,
                backward: self.backward,
                least_squares: self.least_squares,
                backward_seconds: self.backward_seconds,
                least_squares_seconds: self.least_squares_seconds,
            },
        ))
    }
}

/// The first place (a path like `gait.hopper.sigma`, `gait.lambdas[2]`) where `a` and `b`
/// differ, with the two values there.
fn first_difference(
    a: &serde_json::Value,
    b: &serde_json::Value,
    path: &str,
) -> Option<(String, String, String)> {
    use serde_json::Value;
    match (a, b) {
        (Value::Object(x), Value::Object(y)) => {
            let mut keys: Vec<&String> = x.keys().chain(y.keys()).collect();
            keys.sort();
            keys.dedup();
            keys.into_iter().find_map(|k| {
                let null = Value::Null;
                first_difference(
                    x.get(k).unwrap_or(&null),
                    y.get(k).unwrap_or(&null),
                    &format!("{path}.{k}"),
                )
            })
        }
        (Value::Array(x), Value::Array(y)) if x.len() == y.len() => x
            .iter()
            .zip(y)
            .enumerate()
            .find_map(|(i, (p, q))| first_difference(p, q, &format!("{path}[{i}]"))),
        _ if a == b => None,
        _ => Some((path.to_string(), a.to_string(), b.to_string())),
    }
}

/// The names at the top of a pipeline's folder (besides `run.json`).
pub const OUTPUTS: [&str; 7] = [
    "summary.json",
    "recovery.json",
    "cycle",
    "steady",
    "recovery",
    "model_error",
    "plain_mpc",
];

/// Run the whole pipeline as `run` (its id, version and command; the settings are recorded
/// from `config`) and write its outputs into the folder `out`, which afterwards holds this run
/// alone, whole ([`RunDir`]), or, if the run fails or is interrupted, what it held before.
/// The settings and `out` are checked before any work.
pub fn run(config: &PipelineConfig, out: &Path, run: &RunInfo) -> Result<Summary> {
    config.validate()?;
    let run = run.with_settings(config)?;
    let dir = RunDir::begin(out, &run, &OUTPUTS)?;
    let summary = run_into(config, dir.path(), run)?;
    dir.finish()?;
    Ok(summary)
}

/// The pipeline's stages, written into the folder `out`.
fn run_into(config: &PipelineConfig, out: &Path, run: RunInfo) -> Result<Summary> {
    let total = Instant::now();
    let mut seconds = BTreeMap::new();
    let bar = |len: usize, msg: &str| super::progress_bar(config.progress, len as u64, msg);

    let pb = bar(1, "limit cycle, value fit");
    let (gait, fit) = offline(&config.gait)?;
    pb.inc(1);
    pb.finish();
    seconds.insert("cycle".into(), gait.seconds);
    seconds.insert("value".into(), fit.backward_seconds + fit.least_squares_seconds);
    let h = gait.hopper.time_step();
    let off = config.offline(&gait, &fit.value);
    let criterion = Criterion::for_gait(&gait);
    let ihmpc = Controller::Ihmpc;
    let plant = config.plant.plant(gait.hopper.config())?;

    // Steady hopping, on this thread alone (its planning times are the benchmark).
    let t = Instant::now();
    let (steady_run, steady) = off.trial(
        &plant,
        ihmpc,
        config.horizon,
        &gait.cycle.states[0],
        run_steps("steady_seconds", config.steady_seconds, h)?,
        &[],
        &criterion,
    )?;
    seconds.insert("steady".into(), t.elapsed().as_secs_f64());

    // Recovery.
    let t = Instant::now();
    let starts = recovery_starts(
        &gait.hopper,
        &gait.cycle.states,
        &config.starts,
        config.recovery_trials,
        config.seed,
    )?;
    let start_states: Vec<Vector<NX>> = starts.iter().map(RecoveryStart::vector).collect();
    let rec_steps = run_steps("recovery_seconds", config.recovery_seconds, h)?;
    let pb = bar(starts.len(), "recovery (IHMPC)");
    let rec = off.trials(
        &plant,
        ihmpc,
        config.horizon,
        &start_states,
        &[],
        rec_steps,
        &criterion,
        &|| pb.inc(1),
    )?;
    pb.finish();
    seconds.insert("recovery".into(), t.elapsed().as_secs_f64());
    let mut recovery = recovery_summary(&starts, &rec, config, &criterion);
    let mut other_outcomes = Vec::new();
    for &hz in &config.recovery_horizons {
        let t = Instant::now();
        let pb = bar(starts.len(), &format!("recovery (IHMPC, horizon {hz})"));
        let o = off.trials(
            &plant,
            ihmpc,
            hz,
            &start_states,
            &[],
            rec_steps,
            &criterion,
            &|| pb.inc(1),
        )?;
        pb.finish();
        seconds.insert(format!("recovery_h{hz}"), t.elapsed().as_secs_f64());
        let r = recovery_summary(&starts, &o, config, &criterion);
        recovery.other_horizons.insert(
            hz.to_string(),
            RecoveryAtHorizon {
                all: Tally::of(&o),
                by_kind: r.by_kind,
                failures: r.failures,
                plan_seconds_median: r.plan_seconds_median,
            },
        );
        other_outcomes.push((hz, o));
    }
    #[derive(Serialize)]
    struct RecoveryFile<'a> {
        criterion: &'a Criterion,
        horizons: Vec<usize>,
        /// Per start: the start, then its outcome at each horizon of `horizons`.
        trials: Vec<(&'a RecoveryStart, Vec<&'a Outcome>)>,
    }
    let mut horizons = vec![config.horizon];
    horizons.extend(other_outcomes.iter().map(|(h, _)| *h));
    ihmpc::io::write_json(
        &out.join("recovery.json"),
        &RecoveryFile {
            criterion: &criterion,
            horizons,
            trials: starts
                .iter()
                .enumerate()
                .map(|(i, s)| {
                    let mut v = vec![&rec[i]];
                    v.extend(other_outcomes.iter().map(|(_, o)| &o[i]));
                    (s, v)
                })
                .collect(),
        },
    )?;

    // Pushes.
    let t = Instant::now();
    let pushes = config.pushes.draw(config.push_trials, h, config.seed)?;
    let push_starts = vec![gait.cycle.states[0]; config.push_trials];
    let pb = bar(config.push_trials, "pushes (IHMPC)");
    let pushed = off.trials(
        &plant,
        ihmpc,
        config.horizon,
        &push_starts,
        &pushes,
        run_steps("push_seconds", config.push_seconds, h)?,
        &criterion,
        &|| pb.inc(1),
    )?;
    pb.finish();
    seconds.insert("pushes".into(), t.elapsed().as_secs_f64());

    // Model error.
    let t = Instant::now();
    let plant_with_top = |length: f64| -> Result<Hopper> {
        let mut cfg = plant.config().clone();
        cfg.top_length = Some(length);
        Hopper::new(cfg)
    };
    let long = plant_with_top(config.model_error_top_length)?;
    let me_criterion = Criterion::for_model_error(&gait);
    let k = config.model_error_trials.min(start_states.len());
    let pb = bar(
        1 + k * (1 + config.model_error_sweep.len()),
        "model error (IHMPC)",
    );
    let (long_run, long_outcome) = off.trial(
        &long,
        ihmpc,
        config.horizon,
        &gait.cycle.states[0],
        run_steps("model_error_seconds", config.model_error_seconds, h)?,
        &[],
        &me_criterion,
    )?;
    let long_strict = criterion.rejudge(&long_outcome)?;
    pb.inc(1);
    // The first `k` recovery starts on a plant.
    let recover_on = |plant: &Hopper| {
        off.trials(
            plant,
            ihmpc,
            config.horizon,
            &start_states[..k],
            &[],
            rec_steps,
            &me_criterion,
            &|| pb.inc(1),
        )
    };
    let long_rec = recover_on(&long)?;
    let mut top_sweep = Vec::with_capacity(config.model_error_sweep.len());
    let mut sweep_outcomes = Vec::new();
    for &length in &config.model_error_sweep {
        let outcomes = recover_on(&plant_with_top(length)?)?;
        sweep_outcomes.extend(outcomes.iter().cloned());
        top_sweep.push(ModelErrorRow {
            top_length: length,
            recovery: Tally::of(&outcomes),
            recovery_strict: Tally::rejudged(&outcomes, &criterion)?,
        });
    }
    pb.finish();
    seconds.insert("model_error".into(), t.elapsed().as_secs_f64());

    // Plain MPC, and IHMPC on the backward-integration models.
    let t = Instant::now();
    let kc = config.comparison_trials.min(start_states.len());
    let comparison = &start_states[..kc];
    let pb = bar(
        (config.plain_mpc_horizons.len() + 1) * (kc + 1) + kc,
        "plain MPC sweep",
    );
    let mut sweep = Vec::new();
    // The sweep always holds IHMPC's own horizon (the comparison at equal horizon).
    let mut horizons = config.plain_mpc_horizons.clone();
    if !horizons.contains(&config.horizon) {
        horizons.insert(0, config.horizon);
    }
    let mut mpc_outcomes = Vec::new();
    for &hz in &horizons {
        let (_, from_cycle) = off.trial(
            &plant,
            Controller::Mpc,
            hz,
            &gait.cycle.states[0],
            rec_steps,
            &[],
            &criterion,
        )?;
        pb.inc(1);
        let r = off.trials(
            &plant,
            Controller::Mpc,
            hz,
            comparison,
            &[],
            rec_steps,
            &criterion,
            &|| pb.inc(1),
        )?;
        mpc_outcomes.push(from_cycle.clone());
        mpc_outcomes.extend(r.iter().cloned());
        sweep.push(PlainMpcRow {
            horizon: hz,
            plan_seconds_median: from_cycle.median_plan_seconds,
            from_cycle,
            recovery: Tally::of(&r),
        });
    }
    let (bi_value, _) = ihmpc::value::backward_integration(
        &gait.hopper,
        &gait.cost,
        &gait.cycle,
        &stages::value_options(false),
    )?;
    let bi_off = Offline {
        gait: &gait,
        value: &bi_value,
        restart_every_step: config.restart_every_step,
    };
    let bi = Tally::of(&bi_off.trials(
        &plant,
        ihmpc,
        config.horizon,
        comparison,
        &[],
        rec_steps,
        &criterion,
        &|| pb.inc(1),
    )?);
    pb.finish();
    seconds.insert("plain_mpc".into(), t.elapsed().as_secs_f64());
    let same = |hz: usize| sweep.iter().find(|r| r.horizon == hz);
    let rate = |row: &PlainMpcRow| {
        (row.recovery.successes + row.from_cycle.success as usize) as f64 / (row.recovery.trials + 1) as f64
    };
    let ihmpc_same = (Tally::of(&rec[..kc]).successes + steady.success as usize) as f64 / (kc + 1) as f64;
    let plain = PlainMpcSummary {
        success_rate: same(config.horizon).map(rate).unwrap_or(0.0),
        ihmpc_success_rate: ihmpc_same,
        horizon: config.horizon,
        shortest_horizon_that_hops: sweep
            .iter()
            .filter(|r| r.from_cycle.success && r.recovery.successes == r.recovery.trials)
            .map(|r| r.horizon)
            .min(),
        sweep,
    };

    // The physics step halved.
    let convergence = if config.convergence {
        let t = Instant::now();
        let fine = PlantSettings {
            substeps: 2 * config.plant.substeps,
            ..config.plant.clone()
        }
        .plant(gait.hopper.config())?;
        let pb = bar(starts.len() + 1, "recovery, half the physics step");
        let (_, fine_steady) = off.trial(
            &fine,
            ihmpc,
            config.horizon,
            &gait.cycle.states[0],
            run_steps("steady_seconds", config.steady_seconds, h)?,
            &[],
            &criterion,
        )?;
        pb.inc(1);
        let fine_rec = off.trials(
            &fine,
            ihmpc,
            config.horizon,
            &start_states,
            &[],
            rec_steps,
            &criterion,
            &|| pb.inc(1),
        )?;
        pb.finish();
        seconds.insert("convergence".into(), t.elapsed().as_secs_f64());
        let tally = Tally::of(&fine_rec);
        Some(ConvergenceSummary {
            substeps: fine.config().substeps,
            recovery_change_points: 100.0 * (tally.success_rate - recovery.success_rate),
            recovery: tally,
            steady_mean_speed: fine_steady.mean_speed_total,
            steady_speed_relative_change: (fine_steady.mean_speed_total - steady.mean_speed_total)
                / steady.mean_speed_total.abs().max(1e-12),
            physics: PhysicsRow::of(fine_rec.iter().chain([&fine_steady])),
        })
    } else {
        None
    };
    let mut experiments = BTreeMap::new();
    experiments.insert("steady".to_string(), PhysicsRow::of([&steady]));
    experiments.insert("recovery".to_string(), PhysicsRow::of(&rec));
    experiments.insert("pushes".to_string(), PhysicsRow::of(&pushed));
    experiments.insert(
        "model_error".to_string(),
        PhysicsRow::of(long_rec.iter().chain(&sweep_outcomes).chain([&long_outcome])),
    );
    experiments.insert("plain_mpc".to_string(), PhysicsRow::of(&mpc_outcomes));
    let physics = PhysicsSummary {
        plant: Stepping::of(&plant),
        planner: Stepping::of(&gait.hopper),
        max_ballistic_deviation: experiments
            .values()
            .map(|r| r.max_ballistic_deviation)
            .fold(0.0, f64::max),
        max_flight_energy_error: experiments
            .values()
            .map(|r| r.max_flight_energy_error)
            .fold(0.0, f64::max),
        max_contact_energy_gain: experiments
            .values()
            .map(|r| r.max_contact_energy_gain)
            .fold(0.0, f64::max),
        experiments,
    };

    // Figures and trajectories of the drawn runs, written in parallel.
    let t = Instant::now();
    let mut cycle_states = gait.cycle.states.clone();
    cycle_states.extend(gait.cycle.states.iter().map(|x| x + gait.cycle.shift));
    // The recovery example: the first upside-down start that recovered (else the first one).
    let pick = starts
        .iter()
        .zip(&rec)
        .position(|(s, o)| s.kind == StartKind::UpsideDown && o.success)
        .unwrap_or(0);
    let (rec_run, rec_outcome) = off.trial(
        &plant,
        ihmpc,
        config.horizon,
        &start_states[pick],
        rec_steps,
        &[],
        &criterion,
    )?;
    let (mpc_run, mpc_outcome) = off.trial(
        &plant,
        Controller::Mpc,
        config.horizon,
        &gait.cycle.states[0],
        rec_steps,
        &[],
        &criterion,
    )?;
    let jobs: Vec<DrawJob<'_>> = vec![
        ("cycle", &gait.hopper, &cycle_states, None, None),
        (
            "steady",
            &plant,
            &steady_run.states,
            Some(&steady_run.controls),
            Some(&steady),
        ),
        (
            "recovery",
            &plant,
            &rec_run.states,
            Some(&rec_run.controls),
            Some(&rec_outcome),
        ),
        (
            "model_error",
            &long,
            &long_run.states,
            Some(&long_run.controls),
            Some(&long_outcome),
        ),
        (
            "plain_mpc",
            &plant,
            &mpc_run.states,
            Some(&mpc_run.controls),
            Some(&mpc_outcome),
        ),
    ];
    let pb = bar(jobs.len(), "trajectories and figures");
    jobs.par_iter()
        .map(|(name, plant, states, controls, outcome)| {
            let r = write_run(&out.join(name), plant, states, *controls, *outcome, config);
            pb.inc(1);
            r
        })
        .collect::<Result<Vec<()>>>()?;
    pb.finish();
    seconds.insert("figures".into(), t.elapsed().as_secs_f64());
    seconds.insert("total".into(), total.elapsed().as_secs_f64());

    let summary = Summary {
        run,
        cycle: CycleSummary {
            mean_speed: gait.summary.mean_speed,
            average_cost: gait.summary.average_cost,
            paper_average_cost: gait.paper_average_cost(),
            target_speed: gait.cost.target_speed,
            calibration: gait.calibration.clone(),
            speed_calibrated: gait.speed_calibrated,
            max_dynamics_residual: gait.summary.max_dynamics_residual,
            period_steps: gait.summary.steps,
            details: gait.summary.clone(),
            fixed_speed: gait.fixed_speed_summary.clone(),
        },
        value: ValueSummary {
            backward_integration: fit.backward.clone(),
            least_squares: fit.least_squares.clone(),
            backward_integration_ihmpc: bi,
        },
        offline_seconds: OfflineSeconds {
            cycle: gait.seconds,
            value: fit.backward_seconds + fit.least_squares_seconds,
        },
        ihmpc: SteadySummary {
            mean_speed: steady.mean_speed_total,
            mpc_step_seconds_median: steady.median_plan_seconds,
            mpc_step_seconds_max: steady.max_plan_seconds,
            real_time_factor: h / steady.median_plan_seconds,
            mean_iterations: steady.mean_iterations,
            average_cost: steady.average_cost,
            cycle_average_cost: gait.cycle.average_cost,
            outcome: steady,
        },
        recovery,
        pushes: Tally::of(&pushed),
        model_error: ModelErrorSummary {
            top_length: config.model_error_top_length,
            success: long_outcome.success,
            strict_success: long_strict.success,
            mean_speed: long_outcome.mean_speed_total,
            outcome: long_outcome,
            criterion: me_criterion,
            recovery: Tally::of(&long_rec),
            recovery_strict: Tally::rejudged(&long_rec, &criterion)?,
            sweep: top_sweep,
        },
        plain_mpc: plain,
        physics,
        convergence,
        seconds,
        config: config.clone(),
    };
    ihmpc::io::write_json(&out.join("summary.json"), &summary)?;
    Ok(summary)
}

fn recovery_summary(
    starts: &[RecoveryStart],
    outcomes: &[Outcome],
    config: &PipelineConfig,
    criterion: &Criterion,
) -> RecoverySummary {
    let mut by_kind = BTreeMap::new();
    for kind in [StartKind::Perturbed, StartKind::Lying, StartKind::UpsideDown] {
        let name = serde_json::to_value(kind)
            .ok()
            .and_then(|v| v.as_str().map(String::from))
            .unwrap_or_default();
        by_kind.insert(
            name,
            Tally::of(
                starts
                    .iter()
                    .zip(outcomes)
                    .filter(|(s, _)| s.kind == kind)
                    .map(|(_, o)| o),
            ),
        );
    }
    let all = Tally::of(outcomes);
    RecoverySummary {
        horizon: config.horizon,
        other_horizons: BTreeMap::new(),
        trials: all.trials,
        success_rate: all.success_rate,
        by_kind,
        failures: starts
            .iter()
            .zip(outcomes)
            .filter(|(_, o)| !o.success)
            .map(|(s, _)| s.index)
            .collect(),
        plan_seconds_median: {
            let mut m: Vec<f64> = outcomes.iter().map(|o| o.median_plan_seconds).collect();
            m.sort_by(f64::total_cmp);
            m.get(m.len() / 2).copied().unwrap_or(f64::NAN)
        },
        plan_seconds_max: outcomes.iter().map(|o| o.max_plan_seconds).fold(0.0, f64::max),
        max_iterations: outcomes.iter().map(|o| o.max_iterations).max().unwrap_or(0),
        criterion: criterion.clone(),
        distribution: config.starts.clone(),
        seed: config.seed,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::experiments::hopper_trials::{MAX_PUSHES_PER_TRIAL, MAX_RUN_SECONDS, MAX_TRIALS};

    #[test]
    fn settings_are_an_object_with_each_key_once() {
        for text in ["[{}, 0]", "[]", "0", "\"x\"", "{\"seed\": 1, \"seed\": 2}", "{"] {
            let e = PipelineConfig::from_json(text).unwrap_err().to_string();
            assert!(e.contains("settings"), "{text}: {e}");
        }
        assert_eq!(
            PipelineConfig::from_json("{}").unwrap(),
            PipelineConfig::default()
        );
        assert_eq!(PipelineConfig::from_json("{\"seed\": 7}").unwrap().seed, 7);
    }

    #[test]
    fn a_saved_offline_stage_of_another_format_or_version_is_refused() {
        for (text, what) in [
            ("[]", "missing"),
            ("{}", "missing"),
            ("{", "invalid JSON"),
            (r#"{"format": "ihmpc-hopper-offline-2"}"#, "version \"2\""),
            (r#"{"format": "ihmpc-hopper-offline-x"}"#, "version \"x\""),
            (r#"{"format": "something-1"}"#, "not a saved offline stage"),
            (r#"{"format": "ihmpc-hopper-offline-1"}"#, "missing field"),
        ] {
            let e = SavedOffline::from_json(text).unwrap_err().to_string();
            assert!(e.contains(what), "{text}: expected `{what}` in {e}");
        }
        let value = |g: &GaitConfig| serde_json::to_value(g).unwrap();
        let a = GaitConfig::default();
        assert_eq!(first_difference(&value(&a), &value(&a), "gait"), None);
        let mut b = a.clone();
        b.hopper.torque_limit = crate::systems::hopper::TorqueLimit::parse("100").unwrap();
        b.lambdas.push(1.0);
        let (path, _, wanted) = first_difference(&value(&a), &value(&b), "gait").unwrap();
        assert_eq!(
            (path.as_str(), wanted.as_str()),
            ("gait.hopper.torque_limit", "100.0")
        );
        b.hopper = a.hopper.clone();
        let (path, _, _) = first_difference(&value(&a), &value(&b), "gait").unwrap();
        assert_eq!(path, "gait.lambdas");
    }

    #[test]
    fn every_duration_and_count_has_a_bound_named_in_its_error() {
        let big = MAX_RUN_SECONDS * 2.0;
        let too_many = MAX_TRIALS + 1;
        let cases = [
            ("{\"steady_seconds\": 1e12}".to_string(), "steady_seconds"),
            ("{\"steady_seconds\": 1e300}".to_string(), "steady_seconds"),
            (format!("{{\"recovery_seconds\": {big}}}"), "recovery_seconds"),
            (format!("{{\"push_seconds\": {big}}}"), "push_seconds"),
            (
                format!("{{\"model_error_seconds\": {big}}}"),
                "model_error_seconds",
            ),
            (format!("{{\"figure_seconds\": {big}}}"), "figure_seconds"),
            (
                "{\"recovery_trials\": 100000000000}".to_string(),
                "recovery_trials",
            ),
            (format!("{{\"push_trials\": {too_many}}}"), "push_trials"),
            ("{\"push_trials\": 0}".to_string(), "push_trials"),
            ("{\"model_error_trials\": 0}".to_string(), "model_error_trials"),
            (
                format!("{{\"comparison_trials\": {too_many}}}"),
                "comparison_trials",
            ),
            ("{\"comparison_trials\": 0}".to_string(), "comparison_trials"),
            (
                format!("{{\"recovery_horizons\": {:?}}}", vec![10; MAX_SWEEP_LENGTH + 1]),
                "recovery_horizons",
            ),
            (
                format!("{{\"model_error_sweep\": {:?}}}", vec![0.6; MAX_SWEEP_LENGTH + 1]),
                "model_error_sweep",
            ),
            (
                format!("{{\"pushes\": {{\"per_trial\": {}}}}}", MAX_PUSHES_PER_TRIAL + 1),
                "per_trial",
            ),
            (format!("{{\"pushes\": {{\"interval\": {big}}}}}"), "interval"),
            (
                "{\"gait\": {\"hopper\": {\"time_step\": 1e-9}}}".to_string(),
                "steady_seconds",
            ),
            ("{\"plant\": {\"substeps\": 600}}".to_string(), "convergence"),
        ];
        for (text, field) in cases {
            let e = PipelineConfig::from_json(&text)
                .and_then(|c| c.validate())
                .unwrap_err()
                .to_string();
            assert!(e.contains(field), "{text}: expected `{field}` in {e}");
        }
        assert!(PipelineConfig::default().validate().is_ok());
    }
}
