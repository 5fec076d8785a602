//! Limit-cycle optimisation (paper §III-B), generic over any [`Dynamics`] and
//! [`RunningCost`].
//!
//! The variables are a ring of states `X = x(1..N)` closed by `x(N+1) = x(1) + shift`
//! ([`Ring`], [`Closure`]). Controls are implicit: `u(i) = argmin_u |W psi(i)|^2`,
//! `psi(i) = x(i+1) - f(x(i), u)` ([`invdyn`]). The constraints `psi = 0` are handled by the
//! penalty method of §III-B,
//!
//! ```text
//! min_X  sum_i [ l(x(i), u(i)) + lambda |W psi(i)|^2 ],
//! ```
//!
//! solved by Levenberg-Marquardt on the Gauss-Newton Hessian, which is cyclic
//! block-tridiagonal because every term couples two consecutive states; each step is one
//! `O(N NX^3)` block factorisation (`cycle::blocktri`, internal). `lambda` is raised by continuation, and a
//! hook may change the model between stages (for example the contact smoothing of a hopper).
//! The result is a [`LimitCycle`]: states, controls, shift, the average cost `c` of §VI-A and
//! the dynamics residuals. See `docs/cycle.md` for the formulation and the choices made.

pub(crate) mod blocktri;
pub mod invdyn;
mod ring;
mod solver;

pub use invdyn::{InverseDynamics, InverseDynamicsOptions};
pub use ring::{Ring, first_return};
pub use solver::{CycleOptimizer, PenaltyEvaluation, penalty_objective};

use crate::error::{Error, Result};
use crate::model::{Alloc, DefaultAllocator, Dim, DimName, Dynamics, RunningCost, VectorOf, zeros};
use serde::{Deserialize, Serialize};
use std::path::Path;
use std::time::Duration;

/// How the ring closes: `x(N+1) = x(1) + shift`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum Closure {
    /// A true cycle: the ring's shift must be zero.
    Exact,
    /// The ring's shift is held fixed (for example 0.8 m of horizontal position per 40-step
    /// cycle at 1 m/s). The model's cost and dynamics should not depend on the shifted
    /// coordinates.
    Fixed,
    /// The shift along these state coordinates is optimised with the ring (its initial value
    /// is the ring's shift; the ring's shift must be zero on every other coordinate).
    Free(Vec<usize>),
}

/// How the derivative of the implicit control `u(x(i), x(i+1))` is formed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum ControlDerivative {
    /// `du = (f_u^T W^2 f_u)^-1 f_u^T W^2 (dx' - f_x dx)`: exact when the residual vanishes
    /// or `f` is affine in `u` with constant `f_u`; costs no second derivatives.
    GaussNewton,
    /// The implicit-function-theorem derivative of the optimality condition, with the terms
    /// `W^2 psi . f_uu` and `W^2 psi . f_ux` from [`Dynamics::contract_hessian`]: the exact
    /// gradient of the penalty objective at any ring.
    Exact,
}

/// Settings of [`optimize`], for state dimension `X` and control dimension `U`
/// ([`Default`] for compile-time sizes, [`CycleOptions::new`] for any).
#[derive(Clone, Debug, PartialEq)]
pub struct CycleOptions<X: Dim, U: Dim>
where
    DefaultAllocator: Alloc<X, U>,
{
    /// How the ring closes.
    pub closure: Closure,
    /// Inverse dynamics: residual weights `W` (also used in the penalty `lambda |W psi|^2`),
    /// control bounds, iteration limit.
    pub inverse_dynamics: InverseDynamicsOptions<X, U>,
    /// The penalty weights, one optimisation stage each, in order (continuation: increasing).
    pub lambdas: Vec<f64>,
    /// Stop the continuation early once a stage ends with `max_i |psi(i)|` (unweighted) at or
    /// below this value. Set it to 0 to run every stage (for example when the stage hook of
    /// [`optimize_with`] carries a model continuation that must reach its last step).
    pub residual_tolerance: f64,
    /// Levenberg-Marquardt iterations per stage.
    pub max_iterations: usize,
    /// Wall-clock budget for the whole optimisation, in seconds.
    pub max_seconds: Option<f64>,
    /// Stage converged when `|gradient|_inf <= gradient_tolerance * max(1, |objective|)`.
    pub gradient_tolerance: f64,
    /// Stage converged when an accepted step changes the objective by at most this fraction
    /// (actual and predicted).
    pub objective_tolerance: f64,
    /// Stage converged when the step is at most `step_tolerance * (1 + |X|_inf)`.
    pub step_tolerance: f64,
    /// Derivative of the implicit controls.
    pub control_derivative: ControlDerivative,
}

impl<X: DimName, U: DimName> Default for CycleOptions<X, U>
where
    DefaultAllocator: Alloc<X, U>,
{
    fn default() -> Self {
        Self::new(X::name())
    }
}

impl<X: Dim, U: Dim> CycleOptions<X, U>
where
    DefaultAllocator: Alloc<X, U>,
{
    /// The defaults for a state of dimension `x`: an exact closure, unit residual weights,
    /// penalty weights `1, 10, ..., 1e10`, 200 iterations per stage, Gauss-Newton control
    /// derivatives (see each field).
    pub fn new(x: X) -> Self {
        CycleOptions {
            closure: Closure::Exact,
            inverse_dynamics: InverseDynamicsOptions::new(x),
            lambdas: (0..=10).map(|k| 10f64.powi(k)).collect(),
            residual_tolerance: 1e-9,
            max_iterations: 200,
            max_seconds: None,
            gradient_tolerance: 1e-10,
            objective_tolerance: 1e-13,
            step_tolerance: 1e-12,
            control_derivative: ControlDerivative::GaussNewton,
        }
    }

    /// Check every setting for a model of state dimension `nx` and control dimension `nu`,
    /// naming the offending field.
    pub fn validate_for(&self, nx: usize, nu: usize) -> Result<()> {
        let id = &self.inverse_dynamics;
        if id.weights.len() != nx {
            return Err(Error::Dimension {
                field: "inverse_dynamics.weights".into(),
                expected: nx,
                got: id.weights.len(),
            });
        }
        for (j, w) in id.weights.iter().enumerate() {
            if !(w.is_finite() && *w > 0.0) {
                return Err(Error::invalid(
                    format!("inverse_dynamics.weights[{j}]"),
                    format!("must be positive and finite, got {w}"),
                ));
            }
        }
        if let Some((lo, hi)) = &id.bounds {
            for (field, v) in [("lo", lo), ("hi", hi)] {
                if v.len() != nu {
                    return Err(Error::Dimension {
                        field: format!("inverse_dynamics.bounds.{field}"),
                        expected: nu,
                        got: v.len(),
                    });
                }
            }
            for j in 0..nu {
                if lo[j].is_nan() || hi[j].is_nan() || lo[j] > hi[j] {
                    return Err(Error::invalid(
                        format!("inverse_dynamics.bounds[{j}]"),
                        format!("need lo <= hi, got [{}, {}]", lo[j], hi[j]),
                    ));
                }
            }
        }
        if id.max_iterations == 0 {
            return Err(Error::invalid(
                "inverse_dynamics.max_iterations",
                "must be at least 1",
            ));
        }
        if self.lambdas.is_empty() {
            return Err(Error::invalid("lambdas", "need at least one penalty weight"));
        }
        for (k, l) in self.lambdas.iter().enumerate() {
            if !(l.is_finite() && *l > 0.0) {
                return Err(Error::invalid(
                    format!("lambdas[{k}]"),
                    format!("must be positive and finite, got {l}"),
                ));
            }
        }
        for (name, v) in [
            ("residual_tolerance", self.residual_tolerance),
            ("gradient_tolerance", self.gradient_tolerance),
            ("objective_tolerance", self.objective_tolerance),
            ("step_tolerance", self.step_tolerance),
            ("inverse_dynamics.tolerance", id.tolerance),
        ] {
            if v.is_nan() || v < 0.0 || v.is_infinite() {
                return Err(Error::invalid(name, format!("must be finite and >= 0, got {v}")));
            }
        }
        if self.max_iterations == 0 {
            return Err(Error::invalid("max_iterations", "must be at least 1"));
        }
        if let Some(t) = self.max_seconds
            && !(t.is_finite() && t > 0.0)
        {
            return Err(Error::invalid(
                "max_seconds",
                format!("must be positive and finite, got {t}"),
            ));
        }
        if let Closure::Free(coords) = &self.closure {
            ring::check_coords(coords, nx, "closure")?;
        }
        Ok(())
    }
}

/// Why a stage (or the whole optimisation) stopped.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum StopReason {
    /// The gradient of the penalty objective is below tolerance.
    Gradient,
    /// An accepted step changed the objective by less than the tolerance.
    Objective,
    /// The step is below tolerance.
    Step,
    /// No step could reduce the objective even with maximal damping: a minimum to working
    /// precision, or a model that fails (non-finite) around the ring.
    NoProgress,
    /// The iteration limit of the stage.
    MaxIterations,
    /// The wall-clock budget.
    TimeBudget,
    /// The ring could not be evaluated at the start of the stage (non-finite model output,
    /// for example after the hook changed the model); the last good ring is kept.
    NonFinite,
    /// The continuation reached the residual tolerance.
    ResidualTolerance,
    /// The stage hook asked to stop.
    Hook,
    /// All stages ran.
    Completed,
}

impl StopReason {
    /// Whether the reason is a convergence test (rather than a budget or a failure).
    pub fn is_converged(self) -> bool {
        matches!(
            self,
            StopReason::Gradient | StopReason::Objective | StopReason::Step | StopReason::NoProgress
        )
    }
}

/// What one continuation stage did.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StageReport {
    /// Stage index (0-based).
    pub stage: usize,
    /// Penalty weight of the stage.
    pub lambda: f64,
    /// Levenberg-Marquardt iterations (accepted and rejected steps).
    pub iterations: usize,
    /// Accepted steps.
    pub accepted: usize,
    /// Trial rings at which the model or the cost returned a non-finite value (rejected).
    pub non_finite_trials: usize,
    /// Penalty objective at the end of the stage.
    pub objective: f64,
    /// `|gradient|_inf` at the end of the stage.
    pub gradient_norm: f64,
    /// Average cost per step `c` at the end of the stage.
    pub average_cost: f64,
    /// `max_i |psi(i)|` at the end of the stage.
    pub max_dynamics_residual: f64,
    /// Levenberg-Marquardt damping at the end of the stage.
    pub damping: f64,
    /// Why the stage stopped.
    pub stop: StopReason,
    /// Wall-clock seconds spent in the stage.
    pub seconds: f64,
}

/// What [`optimize`] did.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CycleReport {
    /// One entry per stage run.
    pub stages: Vec<StageReport>,
    /// Why the continuation stopped.
    pub stop: StopReason,
    /// Total wall-clock seconds.
    pub seconds: f64,
}

/// An optimised (or evaluated) limit cycle: the output of §III-B and the input of §VI.
///
/// Indices are 0-based: `states[i]` is the paper's `x(i+1)`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(bound(
    serialize = "VectorOf<X>: Serialize, VectorOf<U>: Serialize",
    deserialize = "VectorOf<X>: Deserialize<'de>, VectorOf<U>: Deserialize<'de>"
))]
pub struct LimitCycle<X: Dim, U: Dim>
where
    DefaultAllocator: Alloc<X, U>,
{
    /// The ring states `x(1..N)`.
    pub states: Vec<VectorOf<X>>,
    /// The inverse-dynamics controls `u(1..N)`.
    pub controls: Vec<VectorOf<U>>,
    /// The closure offset: the successor of the last state is `states[0] + shift`.
    pub shift: VectorOf<X>,
    /// Per-point running costs `l(x(i), u(i))`.
    pub costs: Vec<f64>,
    /// Per-point dynamics residuals `psi(i) = x(i+1) - f(x(i), u(i))` (state units).
    pub residuals: Vec<VectorOf<X>>,
    /// The average cost per step `c = (1/N) sum_i l(x(i), u(i))` (§VI-A).
    pub average_cost: f64,
    /// `max_i |psi(i)|` (Euclidean norm, state units).
    pub max_dynamics_residual: f64,
}

impl<X: Dim, U: Dim> LimitCycle<X, U>
where
    DefaultAllocator: Alloc<X, U>,
{
    /// Number of points `N`.
    pub fn len(&self) -> usize {
        self.states.len()
    }

    /// True when the cycle has no points.
    pub fn is_empty(&self) -> bool {
        self.states.is_empty()
    }

    /// The successor of point `i < N`: `states[i+1]`, or `states[0] + shift` after the last.
    pub fn successor(&self, i: usize) -> VectorOf<X> {
        ring::successor(&self.states, &self.shift, i)
    }

    /// Recompute `average_cost` and `max_dynamics_residual` from the per-point data (`costs`,
    /// `residuals`), after a caller changed them.
    pub fn summarise(&mut self) {
        let n = self.costs.len().max(1) as f64;
        self.average_cost = self.costs.iter().sum::<f64>() / n;
        self.max_dynamics_residual = self.residuals.iter().map(|r| r.norm()).fold(0.0, f64::max);
    }

    /// Check consistency: `N >= 3`, equal lengths, every number finite.
    pub fn validate(&self) -> Result<()> {
        let n = self.states.len();
        if n < 3 {
            return Err(Error::invalid(
                "states",
                format!("a cycle needs at least 3 states, got {n}"),
            ));
        }
        for (field, len) in [
            ("controls", self.controls.len()),
            ("costs", self.costs.len()),
            ("residuals", self.residuals.len()),
        ] {
            if len != n {
                return Err(Error::Dimension {
                    field: field.into(),
                    expected: n,
                    got: len,
                });
            }
        }
        let finite = |field: &str, i: usize, v: &[f64]| -> Result<()> {
            match v.iter().position(|v| !v.is_finite()) {
                Some(j) => Err(Error::invalid(
                    format!("{field}[{i}][{j}]"),
                    "not a finite number",
                )),
                None => Ok(()),
            }
        };
        for i in 0..n {
            finite("states", i, self.states[i].as_slice())?;
            finite("controls", i, self.controls[i].as_slice())?;
            finite("residuals", i, self.residuals[i].as_slice())?;
            if !self.costs[i].is_finite() {
                return Err(Error::invalid(format!("costs[{i}]"), "not a finite number"));
            }
        }
        if let Some(j) = self.shift.iter().position(|v| !v.is_finite()) {
            return Err(Error::invalid(format!("shift[{j}]"), "not a finite number"));
        }
        Ok(())
    }
}

impl<X: Dim, U: Dim> LimitCycle<X, U>
where
    DefaultAllocator: Alloc<X, U>,
    VectorOf<X>: Serialize + serde::de::DeserializeOwned,
    VectorOf<U>: Serialize + serde::de::DeserializeOwned,
{
    /// Write the cycle as JSON, atomically.
    pub fn write_json(&self, path: &Path) -> Result<()> {
        crate::io::write_json(path, self)
    }

    /// Read a cycle written by [`LimitCycle::write_json`], checking dimensions and values;
    /// the summary fields are recomputed from the per-point data.
    pub fn read_json(path: &Path) -> Result<Self> {
        let text = crate::io::read_to_string(path)?;
        Self::from_json(&text).map_err(|e| match e {
            Error::InvalidInput { field, reason } => {
                Error::invalid(format!("{}: {field}", path.display()), reason)
            }
            other => other,
        })
    }

    /// Parse a cycle from JSON text (see [`LimitCycle::read_json`]).
    pub fn from_json(text: &str) -> Result<Self> {
        let mut c: Self = serde_json::from_str(text).map_err(|e| Error::invalid("cycle", e.to_string()))?;
        c.validate()?;
        c.summarise();
        Ok(c)
    }
}

impl<X: Dim, U: Dim> LimitCycle<X, U>
where
    DefaultAllocator: Alloc<X, U>,
{
    /// The ring of states (for a warm start or a resampling).
    pub fn ring(&self) -> Ring<X> {
        Ring::with_shift(self.states.clone(), self.shift.clone())
    }

    /// Evaluate a given ring: controls by inverse dynamics (each warm-started from the previous
    /// point's), costs, residuals.
    pub fn evaluate<D, C>(
        dynamics: &D,
        cost: &C,
        ring: &Ring<X>,
        opts: &InverseDynamicsOptions<X, U>,
    ) -> Result<Self>
    where
        D: Dynamics<X, U> + ?Sized,
        C: RunningCost<X, U> + ?Sized,
    {
        let (xd, ud) = dynamics.dims();
        if ring.shift.len() != xd.value() {
            return Err(Error::Dimension {
                field: "ring.shift".into(),
                expected: xd.value(),
                got: ring.shift.len(),
            });
        }
        if opts.weights.len() != xd.value() {
            return Err(Error::Dimension {
                field: "weights".into(),
                expected: xd.value(),
                got: opts.weights.len(),
            });
        }
        ring.validate("ring")?;
        let n = ring.len();
        let mut out = LimitCycle {
            states: ring.states.clone(),
            controls: Vec::with_capacity(n),
            shift: ring.shift.clone(),
            costs: Vec::with_capacity(n),
            residuals: Vec::with_capacity(n),
            average_cost: 0.0,
            max_dynamics_residual: 0.0,
        };
        let mut u0 = zeros(ud);
        for i in 0..n {
            let x = &ring.states[i];
            let xn = ring.successor(i);
            // Warm start from the previous point's control.
            let id = invdyn::solve(dynamics, x, &xn, &u0, opts);
            u0.copy_from(&id.u);
            let l = cost.cost(x, &id.u);
            let psi = id.residual(&xn);
            if !(id.is_finite() && l.is_finite()) {
                return Err(Error::NonFinite(format!(
                    "the model or the cost at ring point {i}"
                )));
            }
            out.controls.push(id.u);
            out.costs.push(l);
            out.residuals.push(psi);
        }
        out.summarise();
        Ok(out)
    }
}

/// Optimise a limit cycle from `init` with the penalty continuation of §III-B.
///
/// Returns the cycle at the last accepted ring of the last stage run, and a report of every
/// stage. Errors only on invalid options or an initial ring at which the model or the cost is
/// not finite; later failures stop the optimisation and are reported, never propagated as
/// non-finite numbers.
pub fn optimize<D, C, X: Dim, U: Dim>(
    dynamics: &D,
    cost: &C,
    init: &Ring<X>,
    opts: &CycleOptions<X, U>,
) -> Result<(LimitCycle<X, U>, CycleReport)>
where
    D: Dynamics<X, U>,
    C: RunningCost<X, U> + ?Sized,
    DefaultAllocator: Alloc<X, U>,
{
    // The model is only read (a shared reference is itself a model); the hook never runs.
    let mut d = dynamics;
    optimize_with(&mut d, cost, init, None, opts, |_, _| true)
}

/// [`optimize`] with a warm start for the controls and a hook run after every stage but the
/// last: `hook(&report, &mut dynamics)` may change the model (continuation on a model
/// parameter, such as a contact smoothing) and returns `false` to stop. The continuation
/// also stops when a stage reaches [`CycleOptions::residual_tolerance`], possibly before the
/// hook has taken the model to its final parameter: set that tolerance to 0 to prevent it.
pub fn optimize_with<D, C, H, X: Dim, U: Dim>(
    dynamics: &mut D,
    cost: &C,
    init: &Ring<X>,
    init_controls: Option<&[VectorOf<U>]>,
    opts: &CycleOptions<X, U>,
    mut hook: H,
) -> Result<(LimitCycle<X, U>, CycleReport)>
where
    D: Dynamics<X, U>,
    C: RunningCost<X, U> + ?Sized,
    H: FnMut(&StageReport, &mut D) -> bool,
    DefaultAllocator: Alloc<X, U>,
{
    let start = std::time::Instant::now();
    let deadline = opts.max_seconds.map(|t| start + Duration::from_secs_f64(t));
    let mut opt = CycleOptimizer::new(&*dynamics, cost, init, init_controls, opts)?;
    let mut stages = Vec::with_capacity(opts.lambdas.len());
    let mut stop = StopReason::Completed;
    for (k, &lambda) in opts.lambdas.iter().enumerate() {
        let rep = opt.run_stage(dynamics, cost, lambda, k, deadline);
        let s = rep.stop;
        let residual = rep.max_dynamics_residual;
        stages.push(rep);
        if matches!(s, StopReason::TimeBudget | StopReason::NonFinite) {
            stop = s;
            break;
        }
        if residual <= opts.residual_tolerance {
            stop = StopReason::ResidualTolerance;
            break;
        }
        if k + 1 < opts.lambdas.len() && !hook(stages.last().expect("a stage ran"), dynamics) {
            stop = StopReason::Hook;
            break;
        }
    }
    Ok((
        opt.cycle(),
        CycleReport {
            stages,
            stop,
            seconds: start.elapsed().as_secs_f64(),
        },
    ))
}

/// The second half of the fixed-then-free closure continuation: from a cycle optimised with
/// its shift held fixed ([`Closure::Fixed`], where the penalty continuation converges most
/// easily, for example a gait at a prescribed stride), optimise again with the shift released
/// along the coordinates `free` ([`Closure::Free`]), warm-started from that cycle's states and
/// controls, with the penalty weights `lambdas` (the released problem starts near a solution, so
/// a short continuation of large weights suffices) and the rest of `options`. The hopper's gait
/// stage uses it to let the hopping speed settle where the cost puts it.
pub fn release_shift<D, C, X: Dim, U: Dim>(
    dynamics: &mut D,
    cost: &C,
    fixed: &LimitCycle<X, U>,
    free: &[usize],
    lambdas: &[f64],
    options: &CycleOptions<X, U>,
) -> Result<(LimitCycle<X, U>, CycleReport)>
where
    D: Dynamics<X, U>,
    C: RunningCost<X, U> + ?Sized,
    DefaultAllocator: Alloc<X, U>,
{
    let released = CycleOptions {
        closure: Closure::Free(free.to_vec()),
        lambdas: lambdas.to_vec(),
        ..options.clone()
    };
    optimize_with(
        dynamics,
        cost,
        &fixed.ring(),
        Some(&fixed.controls),
        &released,
        |_, _| true,
    )
}

/// One point of a period sweep.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(bound(
    serialize = "VectorOf<X>: Serialize, VectorOf<U>: Serialize",
    deserialize = "VectorOf<X>: Deserialize<'de>, VectorOf<U>: Deserialize<'de>"
))]
pub struct PeriodPoint<X: Dim, U: Dim>
where
    DefaultAllocator: Alloc<X, U>,
{
    /// Number of steps `N`.
    pub steps: usize,
    /// Period `N h`.
    pub period: f64,
    /// Average cost per step `c`.
    pub average_cost: f64,
    /// Average cost per unit time `c / h` (when `l` is a per-step cost, `h` times a rate).
    pub cost_per_time: f64,
    /// Largest dynamics residual of the cycle.
    pub max_dynamics_residual: f64,
    /// Why the optimisation stopped.
    pub stop: StopReason,
    /// The cycle.
    pub cycle: LimitCycle<X, U>,
}

/// The best cycle of every period in `steps` (a ring of fixed `N` only finds the best cycle
/// of period `N h`). Each `N` is warm-started by resampling the previous optimum
/// ([`Ring::resample_with_shift`]); with [`Closure::Fixed`] the shift is scaled with `N`
/// (constant mean velocity), with [`Closure::Free`] it stays free.
pub fn sweep_period<D, C, X: Dim, U: Dim>(
    dynamics: &D,
    cost: &C,
    init: &Ring<X>,
    steps: &[usize],
    time_step: f64,
    opts: &CycleOptions<X, U>,
) -> Result<Vec<PeriodPoint<X, U>>>
where
    D: Dynamics<X, U>,
    C: RunningCost<X, U> + ?Sized,
    DefaultAllocator: Alloc<X, U>,
{
    if !(time_step.is_finite() && time_step > 0.0) {
        return Err(Error::invalid(
            "time_step",
            format!("must be positive, got {time_step}"),
        ));
    }
    if steps.is_empty() {
        return Err(Error::invalid("steps", "need at least one period"));
    }
    init.validate("init")?;
    let n0 = init.len() as f64;
    let mut ring = init.clone();
    let mut out: Vec<PeriodPoint<X, U>> = Vec::with_capacity(steps.len());
    for (k, &n) in steps.iter().enumerate() {
        if n < 3 {
            return Err(Error::invalid(
                format!("steps[{k}]"),
                format!("need at least 3, got {n}"),
            ));
        }
        let shift = match opts.closure {
            Closure::Fixed => &init.shift * (n as f64 / n0),
            _ => ring.shift.clone(),
        };
        let start = ring.resample_with_shift(n, shift)?;
        let (cycle, report) = optimize(dynamics, cost, &start, opts)?;
        ring = cycle.ring();
        out.push(PeriodPoint {
            steps: n,
            period: n as f64 * time_step,
            average_cost: cycle.average_cost,
            cost_per_time: cycle.average_cost / time_step,
            max_dynamics_residual: cycle.max_dynamics_residual,
            stop: report.stop,
            cycle,
        });
    }
    Ok(out)
}

/// The point of a sweep with the lowest cost per unit time.
pub fn best_period<X: Dim, U: Dim>(sweep: &[PeriodPoint<X, U>]) -> Option<&PeriodPoint<X, U>>
where
    DefaultAllocator: Alloc<X, U>,
{
    sweep
        .iter()
        .min_by(|a, b| a.cost_per_time.total_cmp(&b.cost_per_time))
}
