//! Closed-loop experiments with the hopper: steady hopping and recovery from far-away starts
//! (paper §VII-B, Fig. 1 and 4), pushes, a plant with a longer top segment (§VII-C, Fig. 5), and
//! plain finite-horizon MPC without the value terminal cost (§IV).
//!
//! Every experiment is [`simulate`] (the plant driven by a receding-horizon planner, with
//! optional [`Push`]es) followed by [`judge`] (a documented [`Criterion`] of "hopping again").
//! Starts are drawn by [`recovery_starts`] from a seeded distribution; trials run in parallel
//! and give the same results whatever the number of threads.
//!
//! The planners use [`planner_options`]: the hopper's IHMPC settings of
//! [`super::hopper::ihmpc_options`] (at most 5 iterations per step) without the wall-clock
//! budget, so that a run depends on its inputs only; the measured planning times are reported
//! instead, and stay far below the paper's 50 ms.

use super::hopper::{self as stages, AIRBORNE_CLEARANCE, GaitStage};
use crate::systems::hopper::{Hopper, HopperCost, NU, NX};
use ihmpc::controller::closed_loop::{self, Record};
use ihmpc::controller::{Ihmpc, IhmpcOptions, Terminal};
use ihmpc::ddp::ControlLimits;
use ihmpc::error::{Error, Result};
use ihmpc::model::Const;
use ihmpc::model::{Dynamics, RunningCost, Vector};
use ihmpc::value::ValueModel;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal, Uniform};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// Which planner drives the plant.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Controller {
    /// IHMPC: the value models around the cycle as terminal cost (§V).
    Ihmpc,
    /// Plain MPC: the same finite-horizon DDP with no terminal cost (§IV).
    Mpc,
}

/// The planner settings of the experiments: [`super::hopper::ihmpc_options`] (iLQR, at most 5
/// iterations per step, terminal Hessians scaled, restarts from the cheapest guess) with no
/// wall-clock budget, and no terminal cost for [`Controller::Mpc`] (everything else equal).
pub fn planner_options(controller: Controller, horizon: usize) -> IhmpcOptions<Const<NU>> {
    let mut o = stages::ihmpc_options(horizon);
    o.ddp.max_seconds = None;
    if controller == Controller::Mpc {
        o.terminal = Terminal::None;
    }
    o
}

/// A push: before control step `step`, the centre-of-mass velocity jumps by `dv` (m/s), as
/// from an impulse `m dv` through the centre of mass (the base's translational velocity
/// changes, the angular velocities do not).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Push {
    /// Control step at which the push acts.
    pub step: usize,
    /// Velocity change `(dvx, dvz)` of the centre of mass (m/s).
    pub dv: [f64; 2],
}

/// Everything recorded along one closed-loop run (the library's record; its
/// [`Record::disturbed_at`] are the steps at which a push acted).
pub type Run = Record<Const<NX>, Const<NU>>;

/// Most simulated time of one run (s): an hour, 180,000 control steps of 20 ms (the
/// experiments' runs last 10-30 s). [`run_steps`] refuses longer durations.
pub const MAX_RUN_SECONDS: f64 = 3600.0;

/// Most control steps of one run ([`simulate`], [`run_steps`]): a run keeps every state and
/// control, about 200 bytes a step.
pub const MAX_RUN_STEPS: usize = 1_000_000;

/// Most trials of one experiment ([`recovery_starts`], [`PushSchedule::draw`], the trial
/// counts of the pipeline's settings): each trial is a closed-loop run of its own.
pub const MAX_TRIALS: usize = 10_000;

/// Most pushes of one trial ([`PushSchedule::per_trial`]).
pub const MAX_PUSHES_PER_TRIAL: usize = 1000;

/// The control steps of a run of `seconds` at the time step `time_step`, `round(seconds /
/// time_step)` and at least 1; an error naming `field` unless `seconds` is positive, finite
/// and at most [`MAX_RUN_SECONDS`], and the steps at most [`MAX_RUN_STEPS`].
pub fn run_steps(field: &str, seconds: f64, time_step: f64) -> Result<usize> {
    if !(seconds.is_finite() && seconds > 0.0) {
        return Err(Error::invalid(
            field,
            format!("must be positive and finite, got {seconds}"),
        ));
    }
    if seconds > MAX_RUN_SECONDS {
        return Err(Error::invalid(
            field,
            format!("must be at most {MAX_RUN_SECONDS} s, got {seconds:?}"),
        ));
    }
    let steps = (seconds / time_step).round();
    if !steps.is_finite() || steps > MAX_RUN_STEPS as f64 {
        return Err(Error::invalid(
            field,
            format!(
                "{seconds:?} s is {steps:?} steps of {time_step:?} s, more than the {MAX_RUN_STEPS} a run may have"
            ),
        ));
    }
    Ok((steps as usize).max(1))
}

/// An error naming `field` unless `0 < n <= MAX_TRIALS` ([`MAX_TRIALS`]).
pub fn check_trials(field: &str, n: usize) -> Result<()> {
    if n == 0 || n > MAX_TRIALS {
        return Err(Error::invalid(
            field,
            format!("must be between 1 and {MAX_TRIALS}, got {n}"),
        ));
    }
    Ok(())
}

/// The generator of trial `trial` of the experiment `domain` (`b"starts"`, `b"pushes"`) under
/// `seed`: ChaCha8 (a fixed, documented algorithm) keyed by the seed and the domain, on the
/// stream numbered by the trial, so a draw depends on `(seed, domain, trial)` alone.
fn trial_rng(seed: u64, domain: &[u8; 6], trial: usize) -> ChaCha8Rng {
    let mut key = [0u8; 32];
    key[..8].copy_from_slice(&seed.to_le_bytes());
    key[8..14].copy_from_slice(domain);
    let mut rng = ChaCha8Rng::from_seed(key);
    rng.set_stream(trial as u64);
    rng
}

/// A velocity coordinate beyond this (m/s or rad/s) counts as a diverged simulation in
/// [`simulate`]: no motion of this robot comes near it.
pub const DIVERGED_SPEED: f64 = 1e3;

/// Whether a plant state counts as diverged: a coordinate not finite, or a velocity beyond
/// [`DIVERGED_SPEED`].
pub fn diverged(x: &Vector<NX>) -> bool {
    !(x.iter().all(|v| v.is_finite()) && x.fixed_rows::<5>(5).amax() <= DIVERGED_SPEED)
}

/// Drive `plant` from `start` for `steps` control steps with `planner` (one warm-started
/// planning call per step, [`Ihmpc::plan`], then [`Ihmpc::action`]), applying `pushes`.
/// A plant state that turns non-finite, or a velocity beyond [`DIVERGED_SPEED`], ends the run
/// (recorded in [`Run::diverged_at`]; the last state kept is the last good one).
pub fn simulate<D, C, P>(
    planner: &mut Ihmpc<D, C, Const<NX>, Const<NU>>,
    plant: &P,
    start: &Vector<NX>,
    steps: usize,
    pushes: &[Push],
) -> Result<Run>
where
    D: Dynamics<Const<NX>, Const<NU>>,
    C: RunningCost<Const<NX>, Const<NU>>,
    P: Dynamics<Const<NX>, Const<NU>>,
{
    if steps > MAX_RUN_STEPS {
        return Err(Error::invalid(
            "steps",
            format!("must be between 1 and {MAX_RUN_STEPS}, got {steps}"),
        ));
    }
    let push = |t: usize, x: &mut Vector<NX>| {
        let mut pushed = false;
        for p in pushes.iter().filter(|p| p.step == t) {
            x[5] += p.dv[0];
            x[6] += p.dv[1];
            pushed = true;
        }
        pushed
    };
    closed_loop::run(planner, plant, start, steps, push, diverged)
}

/// When a run counts as hopping again (the success criterion of the recovery experiments).
///
/// Over the last `window_steps` control steps of the run: the mean horizontal speed of the
/// centre of mass is within `speed_tolerance` of `speed`; the centre of mass stays above
/// `min_com_height`; and at least `min_airborne_steps` of the states have every capsule more
/// than [`AIRBORNE_CLEARANCE`] above the ground (it hops, it does not shuffle). A run that
/// diverged fails.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Criterion {
    /// Length of the judged window at the end of the run (steps).
    pub window_steps: usize,
    /// Target mean speed (m/s): the cycle's.
    pub speed: f64,
    /// Allowed deviation of the mean speed (m/s).
    pub speed_tolerance: f64,
    /// Lowest allowed centre-of-mass height (m).
    pub min_com_height: f64,
    /// Fewest airborne states in the window.
    pub min_airborne_steps: usize,
}

impl Criterion {
    /// The default criterion for `gait`: the last two periods (80 steps, 1.6 s); speed within
    /// 20% of the cycle's mean speed; centre of mass above 0.45 m (the cycle's lowest is
    /// 0.59 m, a hopper lying or kneeling is below 0.3 m); airborne in at least a quarter of
    /// the window (the cycle is airborne in about half of its steps).
    pub fn for_gait(gait: &GaitStage) -> Self {
        let n = gait.cycle.len();
        Criterion {
            window_steps: 2 * n,
            speed: gait.summary.mean_speed,
            speed_tolerance: 0.2 * gait.summary.mean_speed.abs(),
            min_com_height: 0.45,
            min_airborne_steps: n / 2,
        }
    }

    /// The criterion of the model-error experiment (§VII-C, Fig. 5) for `gait`: that of
    /// [`Criterion::for_gait`] with the speed band widened to 50% of the cycle's speed. The
    /// altered body's own optimum under the same task cost is a slower gait (0.55 m/s for the
    /// 80 cm top segment on defaults, docs/hopper-ihmpc.md), so the experiment asks that the
    /// hopper keeps hopping forward, not that it keeps the nominal speed.
    pub fn for_model_error(gait: &GaitStage) -> Self {
        let c = Criterion::for_gait(gait);
        Criterion {
            speed_tolerance: 0.5 * c.speed.abs(),
            ..c
        }
    }

    /// Why `outcome` fails this criterion, or [`HOPPING`] if it holds, from the window
    /// statistics the outcome carries.
    pub fn reason(&self, outcome: &Outcome) -> String {
        let w = outcome.window_steps;
        let lo = outcome.com_height_window[0];
        let airborne = outcome.airborne_steps_window;
        if let Some(t) = outcome.diverged_at {
            format!("the simulation diverged at step {t} (non-finite state or speed above {DIVERGED_SPEED})")
        } else if outcome.steps < self.window_steps {
            format!(
                "the run is shorter than the judged window ({} < {} steps)",
                outcome.steps, self.window_steps
            )
        } else if (outcome.mean_speed - self.speed).abs() > self.speed_tolerance {
            format!(
                "mean speed {:.3} m/s over the last {w} steps, outside {:.3} +- {:.3}",
                outcome.mean_speed, self.speed, self.speed_tolerance
            )
        } else if lo.is_nan() || lo < self.min_com_height {
            format!(
                "centre of mass down to {lo:.3} m over the last {w} steps (below {:.2})",
                self.min_com_height
            )
        } else if airborne < self.min_airborne_steps {
            format!(
                "airborne in {airborne} of the last {w} steps (fewer than {})",
                self.min_airborne_steps
            )
        } else {
            HOPPING.into()
        }
    }

    /// `outcome` judged again by this criterion. Its window statistics are reused, so the
    /// window must be the one it was judged over; otherwise an error names `window_steps`.
    pub fn rejudge(&self, outcome: &Outcome) -> Result<Outcome> {
        if outcome.window_steps != self.window_steps.min(outcome.steps) {
            return Err(Error::invalid(
                "window_steps",
                format!(
                    "the outcome was judged over {} steps, this criterion's window is {}",
                    outcome.window_steps, self.window_steps
                ),
            ));
        }
        let reason = self.reason(outcome);
        Ok(Outcome {
            success: reason == HOPPING,
            reason,
            ..outcome.clone()
        })
    }
}

/// The [`Outcome::reason`] of a run that meets its [`Criterion`].
pub const HOPPING: &str = "hopping";

/// How one closed-loop run went.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Outcome {
    /// Whether the [`Criterion`] holds.
    pub success: bool,
    /// Why it failed, or [`HOPPING`].
    pub reason: String,
    /// Control steps simulated.
    pub steps: usize,
    /// Steps of the judged window (the criterion's, or the whole run if shorter).
    #[serde(default)]
    pub window_steps: usize,
    /// Mean horizontal centre-of-mass speed over the judged window (m/s).
    pub mean_speed: f64,
    /// Mean horizontal centre-of-mass speed over the whole run (m/s).
    pub mean_speed_total: f64,
    /// Lowest and highest centre-of-mass height over the judged window (m).
    pub com_height_window: [f64; 2],
    /// Mean centre-of-mass height over the judged window (m).
    pub mean_com_height_window: f64,
    /// Airborne states in the judged window.
    pub airborne_steps_window: usize,
    /// Mean running cost per step over the run.
    pub average_cost: f64,
    /// Mean running cost per step over the judged window.
    pub average_cost_window: f64,
    /// Largest distance (Euclidean, modulo the translation) from a state of the judged window
    /// to its nearest cycle point.
    pub cycle_distance_window: f64,
    /// Median planning time (s).
    pub median_plan_seconds: f64,
    /// Largest planning time (s).
    pub max_plan_seconds: f64,
    /// Mean DDP iterations per planning call.
    pub mean_iterations: f64,
    /// Largest number of DDP iterations of one call.
    pub max_iterations: usize,
    /// Planning calls that failed.
    pub failed_plans: usize,
    /// Step at which the plant diverged, if it did.
    pub diverged_at: Option<usize>,
    /// Largest deviation of the centre of mass from ballistic motion over the run's steps in
    /// flight (steps with no contact row, [`crate::systems::hopper::StepAudit`], m/s per step;
    /// 0 when no step is in flight).
    #[serde(default)]
    pub max_ballistic_deviation: f64,
    /// Steps in flight.
    #[serde(default)]
    pub flight_steps: usize,
    /// Largest change of the mechanical energy over a step in flight not paid by the hinge
    /// torques, `|E(t+1) - E(t) - W(t)|` (J): the integrator's error, zero for exact flight.
    #[serde(default)]
    pub max_flight_energy_error: f64,
    /// Largest energy gain over a step with contact not paid by the hinge torques,
    /// `E(t+1) - E(t) - W(t)` (J; 0 when every such step lost energy): what a soft contact
    /// gives back of the energy it stored, plus the integrator's error of that step.
    #[serde(default)]
    pub max_contact_energy_gain: f64,
}

/// Judge `run` on `plant` (its centre of mass and clearance) with `cost` (the task cost on the
/// plant) against `criterion`; `value` gives the distance to the cycle.
pub fn judge(
    plant: &Hopper,
    cost: &HopperCost,
    value: &ValueModel<Const<NX>, Const<NU>>,
    run: &Run,
    criterion: &Criterion,
) -> Outcome {
    let steps = run.controls.len();
    let h = plant.time_step();
    let costs: Vec<f64> = run
        .states
        .iter()
        .zip(&run.controls)
        .map(|(x, u)| cost.cost(x, u))
        .collect();
    let w = criterion.window_steps.min(steps);
    let end = run.states.len() - 1;
    let from = end.saturating_sub(w);
    let window = &run.states[from..=end];
    let com_x = |x: &Vector<NX>| plant.com(x).0[0];
    let speed = |a: &Vector<NX>, b: &Vector<NX>, n: usize| {
        if n == 0 {
            0.0
        } else {
            (com_x(b) - com_x(a)) / (n as f64 * h)
        }
    };
    let mean_speed = speed(&window[0], &window[window.len() - 1], end - from);
    let heights: Vec<f64> = window.iter().map(|x| plant.com(x).0[1]).collect();
    let (lo, hi) = heights
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, u), &z| {
            (l.min(z), u.max(z))
        });
    let airborne = window
        .iter()
        .filter(|x| plant.clearance(x) > AIRBORNE_CLEARANCE)
        .count();
    let weights = value.default_weights();
    let dist = window
        .iter()
        .map(|x| value.delta(value.nearest(x, &weights), x).norm())
        .fold(0.0, f64::max);
    let mean = |v: &[f64]| {
        if v.is_empty() {
            f64::NAN
        } else {
            v.iter().sum::<f64>() / v.len() as f64
        }
    };
    let (mut flight_steps, mut max_dev, mut flight_error, mut max_gain) = (0, 0.0f64, 0.0f64, 0.0f64);
    for (t, u) in run.controls.iter().enumerate() {
        let Some(next) = run.states.get(t + 1) else {
            break;
        };
        if run.disturbed_at.contains(&(t + 1)) {
            continue;
        }
        let x = &run.states[t];
        let a = plant.audit_step(x, u, next);
        let gain = plant.energy(next) - plant.energy(x) - a.work;
        if a.in_contact {
            max_gain = max_gain.max(gain);
        } else {
            flight_steps += 1;
            max_dev = max_dev.max(a.ballistic_deviation);
            flight_error = flight_error.max(gain.abs());
        }
    }
    let mut outcome = Outcome {
        success: false,
        reason: String::new(),
        steps,
        window_steps: w,
        mean_speed,
        mean_speed_total: speed(&run.states[0], &run.states[end], end),
        com_height_window: [lo, hi],
        mean_com_height_window: mean(&heights),
        airborne_steps_window: airborne,
        average_cost: mean(&costs),
        average_cost_window: mean(&costs[from.min(costs.len())..]),
        cycle_distance_window: dist,
        median_plan_seconds: ihmpc::controller::closed_loop::quantile(&run.plan_seconds, 0.5),
        max_plan_seconds: run.plan_seconds.iter().copied().fold(0.0, f64::max),
        mean_iterations: run.iterations.iter().sum::<usize>() as f64 / run.iterations.len().max(1) as f64,
        max_iterations: run.iterations.iter().copied().max().unwrap_or(0),
        failed_plans: run.failed_plans,
        diverged_at: run.diverged_at,
        max_ballistic_deviation: max_dev,
        flight_steps,
        max_flight_energy_error: flight_error,
        max_contact_energy_gain: max_gain,
    };
    outcome.reason = criterion.reason(&outcome);
    outcome.success = outcome.reason == HOPPING;
    outcome
}

/// The three families of perturbed starts of [`recovery_starts`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StartKind {
    /// A cycle state at a random phase, angles and velocities perturbed.
    Perturbed,
    /// Lying on the ground: the foot nearly horizontal, the leg in any posture.
    Lying,
    /// Upside down in the air: the foot pointing up, the leg in any posture.
    UpsideDown,
}

/// The distribution of the recovery starts (every field has a default).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StartDistribution {
    /// Standard deviation of the Gaussian noise on every velocity coordinate (m/s, rad/s);
    /// for [`StartKind::Perturbed`] it is added to the cycle's velocities, otherwise it is
    /// the velocity.
    pub velocity_std: f64,
    /// Half-width of the uniform noise on the three angles of a [`StartKind::Perturbed`]
    /// start, and on the foot angle of the others (rad).
    pub angle_noise: f64,
    /// Range of the lowest capsule point above the ground of a [`StartKind::Lying`] start (m).
    pub lying_clearance: [f64; 2],
    /// Range of the lowest capsule point above the ground of a [`StartKind::UpsideDown`]
    /// start (m).
    pub air_clearance: [f64; 2],
}

impl Default for StartDistribution {
    fn default() -> Self {
        StartDistribution {
            velocity_std: 1.5,
            angle_noise: 0.4,
            lying_clearance: [0.0, 0.05],
            air_clearance: [0.3, 1.0],
        }
    }
}

impl StartDistribution {
    /// Check every field; the error names it.
    pub fn validate(&self) -> Result<()> {
        let check_range = |name: &str, r: [f64; 2]| {
            if r[0].is_finite() && r[1].is_finite() && r[0] <= r[1] {
                Ok(())
            } else {
                Err(Error::invalid(
                    name,
                    format!("must be a finite range [lo, hi], got {r:?}"),
                ))
            }
        };
        if !(self.velocity_std.is_finite() && self.velocity_std >= 0.0) {
            return Err(Error::invalid("velocity_std", "must be finite and non-negative"));
        }
        if !(self.angle_noise.is_finite() && self.angle_noise >= 0.0) {
            return Err(Error::invalid("angle_noise", "must be finite and non-negative"));
        }
        check_range("lying_clearance", self.lying_clearance)?;
        check_range("air_clearance", self.air_clearance)?;
        Ok(())
    }
}

/// One drawn start.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RecoveryStart {
    /// Trial number.
    pub index: usize,
    /// Family.
    pub kind: StartKind,
    /// The state (layout of [`crate::systems::hopper::STATE_LAYOUT`]).
    pub state: [f64; NX],
}

impl RecoveryStart {
    /// The state as a vector.
    pub fn vector(&self) -> Vector<NX> {
        Vector::<NX>::from(self.state)
    }
}

/// `n` starts drawn from `dist` (`n` at most [`MAX_TRIALS`]), trial `i` of family `i mod 3`
/// (perturbed, lying, upside down) and drawn from its own generator, ChaCha8 keyed by `seed` on
/// stream `i`, so a trial does not depend on `n`.
///
/// * perturbed: the cycle state at a uniform random phase, each angle moved by
///   `U(-angle_noise, angle_noise)`, each velocity by `N(0, velocity_std^2)`;
/// * lying: foot angle `+-pi/2` (either side, equally likely) plus `U(-angle_noise,
///   angle_noise)`, ankle and knee angles `U(-pi, pi)`, velocities `N(0, velocity_std^2)`,
///   lifted so that the lowest capsule point is `U(lying_clearance)` above the ground;
/// * upside down: foot angle `pi + U(-angle_noise, angle_noise)`, ankle and knee `U(-pi,
///   pi)`, velocities `N(0, velocity_std^2)`, lowest point `U(air_clearance)` above the ground.
///
/// Every start has horizontal position 0 for its foot sphere, except the perturbed ones,
/// which keep the cycle's.
pub fn recovery_starts(
    hopper: &Hopper,
    cycle_states: &[Vector<NX>],
    dist: &StartDistribution,
    n: usize,
    seed: u64,
) -> Result<Vec<RecoveryStart>> {
    check_trials("recovery_trials", n)?;
    (0..n)
        .map(|i| recovery_start(hopper, cycle_states, dist, i, seed))
        .collect()
}

/// Trial `i` of [`recovery_starts`] alone (family `i mod 3`, its own generator: ChaCha8 keyed
/// by `seed`, stream `i`).
pub fn recovery_start(
    hopper: &Hopper,
    cycle_states: &[Vector<NX>],
    dist: &StartDistribution,
    i: usize,
    seed: u64,
) -> Result<RecoveryStart> {
    dist.validate()?;
    if cycle_states.is_empty() {
        return Err(Error::invalid("cycle", "no cycle states to perturb"));
    }
    let uniform = |rng: &mut ChaCha8Rng, lo: f64, hi: f64| {
        if hi > lo {
            Uniform::new(lo, hi).map(|u| u.sample(rng)).unwrap_or(lo)
        } else {
            lo
        }
    };
    let gauss = |rng: &mut ChaCha8Rng| -> f64 { StandardNormal.sample(rng) };
    let mut rng = trial_rng(seed, b"starts", i);
    let kind = [StartKind::Perturbed, StartKind::Lying, StartKind::UpsideDown][i % 3];
    let a = dist.angle_noise;
    let mut x = Vector::<NX>::zeros();
    match kind {
        StartKind::Perturbed => {
            let p = (uniform(&mut rng, 0.0, cycle_states.len() as f64) as usize).min(cycle_states.len() - 1);
            x = cycle_states[p];
            for k in 2..5 {
                x[k] += uniform(&mut rng, -a, a);
            }
            for k in 5..NX {
                x[k] += dist.velocity_std * gauss(&mut rng);
            }
            // Turning the leg may put a capsule into the ground: lift it to touch.
            let c = hopper.clearance(&x);
            if c < 0.0 {
                x[1] -= c;
            }
        }
        StartKind::Lying | StartKind::UpsideDown => {
            let base = match kind {
                StartKind::Lying if uniform(&mut rng, 0.0, 1.0) < 0.5 => PI / 2.0,
                StartKind::Lying => -PI / 2.0,
                _ => PI,
            };
            x[2] = base + uniform(&mut rng, -a, a);
            x[3] = uniform(&mut rng, -PI, PI);
            x[4] = uniform(&mut rng, -PI, PI);
            for k in 5..NX {
                x[k] = dist.velocity_std * gauss(&mut rng);
            }
            let r = if kind == StartKind::Lying {
                dist.lying_clearance
            } else {
                dist.air_clearance
            };
            let target = uniform(&mut rng, r[0], r[1]);
            x[1] += target - hopper.clearance(&x);
        }
    }
    Ok(RecoveryStart {
        index: i,
        kind,
        state: std::array::from_fn(|k| x[k]),
    })
}

/// The offline results a closed-loop experiment needs: the gait (the planner's model, cost,
/// cycle) and the value models around the cycle.
#[derive(Clone, Copy, Debug)]
pub struct Offline<'a> {
    /// The limit cycle and its model.
    pub gait: &'a GaitStage,
    /// The value models (§VI).
    pub value: &'a ValueModel<Const<NX>, Const<NU>>,
    /// [`IhmpcOptions::restart_every_step`] of the planners (the hopper's default: `true`).
    pub restart_every_step: bool,
}

impl Offline<'_> {
    /// A planner of kind `controller` with horizon `horizon` on the nominal model; its controls
    /// are bounded by the model's torque limit ([`crate::systems::hopper::HopperConfig::torque_limit`])
    /// through the DDP's box QP.
    pub fn planner(
        &self,
        controller: Controller,
        horizon: usize,
    ) -> Result<Ihmpc<Hopper, HopperCost, Const<NX>, Const<NU>>> {
        let mut options = planner_options(controller, horizon);
        options.restart_every_step = self.restart_every_step;
        if let Some(t) = self.gait.hopper.config().torque_limit.value() {
            options.ddp.limits = Some(ControlLimits::new(
                Vector::<NU>::from_element(-t),
                Vector::<NU>::from_element(t),
            )?);
        }
        Ihmpc::new(
            self.gait.hopper.clone(),
            self.gait.cost.clone(),
            self.value.clone(),
            options,
        )
    }

    /// One run on `plant` from `start`, judged by `criterion`.
    #[allow(clippy::too_many_arguments)]
    pub fn trial(
        &self,
        plant: &Hopper,
        controller: Controller,
        horizon: usize,
        start: &Vector<NX>,
        steps: usize,
        pushes: &[Push],
        criterion: &Criterion,
    ) -> Result<(Run, Outcome)> {
        let mut planner = self.planner(controller, horizon)?;
        let run = simulate(&mut planner, plant, start, steps, pushes)?;
        let cost = HopperCost {
            hopper: plant.clone(),
            ..self.gait.cost.clone()
        };
        let outcome = judge(plant, &cost, self.value, &run, criterion);
        Ok((run, outcome))
    }

    /// Many runs, one per start, in parallel (rayon); `progress` is called after each.
    #[allow(clippy::too_many_arguments)]
    pub fn trials(
        &self,
        plant: &Hopper,
        controller: Controller,
        horizon: usize,
        starts: &[Vector<NX>],
        pushes: &[Vec<Push>],
        steps: usize,
        criterion: &Criterion,
        progress: &(dyn Fn() + Sync),
    ) -> Result<Vec<Outcome>> {
        if !pushes.is_empty() && pushes.len() != starts.len() {
            return Err(Error::Dimension {
                field: "pushes".into(),
                expected: starts.len(),
                got: pushes.len(),
            });
        }
        starts
            .par_iter()
            .enumerate()
            .map(|(i, x)| {
                let p = pushes.get(i).map(Vec::as_slice).unwrap_or(&[]);
                let r = self.trial(plant, controller, horizon, x, steps, p, criterion);
                progress();
                r.map(|(_, o)| o)
            })
            .collect()
    }
}

/// Random pushes for `n` trials: trial `i` gets `per_trial` pushes, the `k`-th at time
/// `first + k * interval + U(0, jitter)` seconds, each a velocity change of uniformly random
/// direction and magnitude `U(0, max_dv)` m/s; trial `i` draws from its own generator
/// (ChaCha8 keyed by `seed`, stream `i`, apart from the starts' generators).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PushSchedule {
    /// Pushes per trial (at most [`MAX_PUSHES_PER_TRIAL`]).
    pub per_trial: usize,
    /// Time of the first push (s).
    pub first: f64,
    /// Time between pushes (s).
    pub interval: f64,
    /// Random delay added to each push (s).
    pub jitter: f64,
    /// Largest velocity change (m/s).
    pub max_dv: f64,
}

impl Default for PushSchedule {
    fn default() -> Self {
        PushSchedule {
            per_trial: 3,
            first: 1.5,
            interval: 2.5,
            jitter: 0.8,
            max_dv: 1.5,
        }
    }
}

impl PushSchedule {
    /// Check every field; the error names it. The times are at most [`MAX_RUN_SECONDS`].
    pub fn validate(&self) -> Result<()> {
        if self.per_trial > MAX_PUSHES_PER_TRIAL {
            return Err(Error::invalid(
                "per_trial",
                format!("must be at most {MAX_PUSHES_PER_TRIAL}, got {}", self.per_trial),
            ));
        }
        for (name, v) in [
            ("first", self.first),
            ("interval", self.interval),
            ("jitter", self.jitter),
        ] {
            if v > MAX_RUN_SECONDS {
                return Err(Error::invalid(
                    name,
                    format!("must be at most {MAX_RUN_SECONDS} s, got {v}"),
                ));
            }
        }
        for (name, v) in [
            ("first", self.first),
            ("interval", self.interval),
            ("jitter", self.jitter),
            ("max_dv", self.max_dv),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(Error::invalid(
                    name,
                    format!("must be finite and non-negative, got {v}"),
                ));
            }
        }
        Ok(())
    }

    /// The pushes of `n` trials (at most [`MAX_TRIALS`]) with time step `h`.
    pub fn draw(&self, n: usize, h: f64, seed: u64) -> Result<Vec<Vec<Push>>> {
        self.validate()?;
        check_trials("push_trials", n)?;
        Ok((0..n)
            .map(|i| {
                let mut rng = trial_rng(seed, b"pushes", i);
                let mut u = |lo: f64, hi: f64| {
                    if hi > lo {
                        Uniform::new(lo, hi).map(|d| d.sample(&mut rng)).unwrap_or(lo)
                    } else {
                        lo
                    }
                };
                (0..self.per_trial)
                    .map(|k| {
                        let t = self.first + k as f64 * self.interval + u(0.0, self.jitter);
                        let angle = u(-PI, PI);
                        let mag = u(0.0, self.max_dv);
                        Push {
                            step: (t / h).round() as usize,
                            dv: [mag * angle.cos(), mag * angle.sin()],
                        }
                    })
                    .collect()
            })
            .collect())
    }
}

/// Success count and rate of a set of outcomes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Tally {
    /// Trials.
    pub trials: usize,
    /// Successful trials.
    pub successes: usize,
    /// `successes / trials`.
    pub success_rate: f64,
}

impl Tally {
    /// Count the successes among `outcomes` judged again by `criterion`
    /// ([`Criterion::rejudge`]; an error if they were judged over another window).
    pub fn rejudged(outcomes: &[Outcome], criterion: &Criterion) -> Result<Self> {
        let judged = outcomes
            .iter()
            .map(|o| criterion.rejudge(o))
            .collect::<Result<Vec<_>>>()?;
        Ok(Tally::of(&judged))
    }

    /// Count the successes among `outcomes`.
    pub fn of<'a>(outcomes: impl IntoIterator<Item = &'a Outcome>) -> Self {
        let (mut trials, mut successes) = (0, 0);
        for o in outcomes {
            trials += 1;
            successes += o.success as usize;
        }
        Tally {
            trials,
            successes,
            success_rate: if trials == 0 {
                0.0
            } else {
                successes as f64 / trials as f64
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn starts_are_seeded_per_trial_and_of_the_stated_families() {
        let h = Hopper::paper();
        let cycle = vec![Vector::<NX>::from_fn(|i, _| if i == 1 { 0.1 } else { 0.0 }); 4];
        let d = StartDistribution::default();
        let a = recovery_starts(&h, &cycle, &d, 9, 5).unwrap();
        let b = recovery_starts(&h, &cycle, &d, 30, 5).unwrap();
        assert_eq!(a[..], b[..9]);
        assert_ne!(a, recovery_starts(&h, &cycle, &d, 9, 6).unwrap());
        for s in &a {
            let x = s.vector();
            let c = h.clearance(&x);
            match s.kind {
                StartKind::Perturbed => assert!((x[2]).abs() <= d.angle_noise + 1e-12),
                StartKind::Lying => {
                    assert!((x[2].abs() - PI / 2.0).abs() <= d.angle_noise + 1e-12);
                    assert!((d.lying_clearance[0] - 1e-9..=d.lying_clearance[1] + 1e-9).contains(&c));
                }
                StartKind::UpsideDown => {
                    assert!((x[2] - PI).abs() <= d.angle_noise + 1e-12);
                    assert!((d.air_clearance[0] - 1e-9..=d.air_clearance[1] + 1e-9).contains(&c));
                }
            }
        }
        let bad = StartDistribution {
            air_clearance: [1.0, 0.5],
            ..d
        };
        let e = recovery_starts(&h, &cycle, &bad, 3, 1).unwrap_err().to_string();
        assert!(e.contains("air_clearance"), "{e}");
    }

    /// Four fixed cycle states (upright, 0.1 m up, moving forward, the angles apart).
    fn fixed_cycle() -> Vec<Vector<NX>> {
        (0..4)
            .map(|k| {
                let mut x = Vector::<NX>::zeros();
                x[1] = 0.1;
                x[2] = 0.05 * k as f64;
                x[5] = 1.0;
                x
            })
            .collect()
    }

    /// The draws of seed 2011 pinned to their numbers: ChaCha8 on stream `i` is a fixed
    /// algorithm, so these stay whatever the version of `rand`.
    #[test]
    fn seed_2011_draws_are_pinned() {
        let h = Hopper::paper();
        let d = StartDistribution::default();
        let s = recovery_starts(&h, &fixed_cycle(), &d, 3, 2011).unwrap();
        let pinned = [
            (
                StartKind::Perturbed,
                [
                    0.0,
                    0.1,
                    -0.1759278200402946,
                    0.050641176355266104,
                    0.21462422758825395,
                    1.3198747520023568,
                    1.112984713820413,
                    0.688578816366238,
                    -0.9212917192241179,
                    -0.1509317129736984,
                ],
            ),
            (
                StartKind::Lying,
                [
                    0.0,
                    0.43090363606495075,
                    1.2185259276685065,
                    1.9389485804723376,
                    -2.7264389241700266,
                    3.715325129581067,
                    0.6745439659385953,
                    -0.10441288198637723,
                    0.23557320140294302,
                    -0.9484558365781737,
                ],
            ),
            (
                StartKind::UpsideDown,
                [
                    0.0,
                    2.163093720774297,
                    3.375190002986531,
                    -1.1703483544861162,
                    0.7118013091058213,
                    0.8100019265946401,
                    -0.10765360020622823,
                    -0.7026384497342725,
                    1.487027383359393,
                    0.41521527098655175,
                ],
            ),
        ];
        for (k, (start, (kind, state))) in s.iter().zip(pinned).enumerate() {
            assert_eq!(
                (start.index, start.kind, start.state),
                (k, kind, state),
                "start {k}"
            );
            assert_eq!(*start, recovery_start(&h, &fixed_cycle(), &d, k, 2011).unwrap());
        }
        let p = PushSchedule::default().draw(2, 0.02, 2011).unwrap();
        assert_eq!(
            p[0],
            [
                Push {
                    step: 83,
                    dv: [0.5068902889701706, 0.23432834554054327]
                },
                Push {
                    step: 206,
                    dv: [0.9113257565979563, -0.13791031177887028]
                },
                Push {
                    step: 362,
                    dv: [-0.2861365964620662, -0.10330350371422092]
                },
            ]
        );
        assert_ne!(p[0], p[1]);
    }

    #[test]
    fn counts_and_durations_beyond_their_bounds_are_refused() {
        let h = Hopper::paper();
        let d = StartDistribution::default();
        for n in [0, MAX_TRIALS + 1] {
            let e = recovery_starts(&h, &fixed_cycle(), &d, n, 1)
                .unwrap_err()
                .to_string();
            assert!(e.contains("recovery_trials"), "{e}");
            let e = PushSchedule::default().draw(n, 0.02, 1).unwrap_err().to_string();
            assert!(e.contains("push_trials"), "{e}");
        }
        let many = PushSchedule {
            per_trial: MAX_PUSHES_PER_TRIAL + 1,
            ..PushSchedule::default()
        };
        assert!(
            many.draw(1, 0.02, 1)
                .unwrap_err()
                .to_string()
                .contains("per_trial")
        );
        assert_eq!(run_steps("s", 2.0, 0.02).unwrap(), 100);
        assert_eq!(run_steps("s", 0.001, 0.02).unwrap(), 1);
        for (seconds, h) in [
            (1e12, 0.02),
            (1e300, 0.02),
            (0.0, 0.02),
            (f64::NAN, 0.02),
            (100.0, 1e-9),
        ] {
            let e = run_steps("steady_seconds", seconds, h).unwrap_err().to_string();
            assert!(e.contains("steady_seconds"), "{e}");
        }
    }

    #[test]
    fn pushes_follow_the_schedule() {
        let s = PushSchedule::default();
        let p = s.draw(4, 0.02, 3).unwrap();
        assert_eq!(p.len(), 4);
        for trial in &p {
            assert_eq!(trial.len(), s.per_trial);
            for (k, push) in trial.iter().enumerate() {
                let t = push.step as f64 * 0.02;
                let t0 = s.first + k as f64 * s.interval;
                assert!(t >= t0 - 0.011 && t <= t0 + s.jitter + 0.011, "{t} {t0}");
                assert!((push.dv[0].hypot(push.dv[1])) <= s.max_dv + 1e-12);
            }
        }
        assert_eq!(p, s.draw(4, 0.02, 3).unwrap());
        let bad = PushSchedule {
            max_dv: f64::NAN,
            ..s
        };
        assert!(bad.draw(1, 0.02, 0).unwrap_err().to_string().contains("max_dv"));
    }
}
