//! The pipeline on models written in Python ([`Model`]): the limit cycle (§III-B,
//! [`optimize_cycle`]), the value models around it (§VI, [`fit_value`]), the IHMPC planner (§V,
//! [`IhmpcPlanner`]) and the library's closed loop ([`closed_loop_model`]), all through the
//! library's runtime-sized (`Dyn`) path. Every argument is checked, naming it, before any
//! callable runs.

use crate::convert::{
    OrPyErr, array_of, array_rows, array_unchecked, floats, rows_dyn, stack_dyn, to_python, value_error,
    vector_dyn,
};
use crate::custom::{Model, PyModel};
use ihmpc::controller::{Ihmpc, IhmpcOptions, Terminal, closed_loop};
use ihmpc::cycle::{self, Closure, CycleOptions, CycleReport, LimitCycle, Ring};
use ihmpc::ddp::{ControlLimits, MAX_HORIZON};
use ihmpc::model::{Dyn, VectorOf};
use ihmpc::value::{self, FitReport, ValueFitOptions, ValueModel};
use numpy::{PyArray1, PyArray2, PyArray3};
use pyo3::exceptions::PyTypeError;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList, PyString};
use std::time::Instant;

/// The most points of a cycle and steps of a closed loop.
const MAX_POINTS: usize = MAX_HORIZON;
/// The most penalty stages, iterations and rounds any setting may ask for.
const MAX_STAGES: usize = 100;
const MAX_ITERATIONS: usize = 100_000;

/// `CamelCase` as `snake_case` (the library's cycle stop reasons as the Python side names them,
/// like the DDP's).
fn snake(name: &str) -> String {
    let mut out = String::new();
    for (i, c) in name.chars().enumerate() {
        if c.is_uppercase() {
            if i > 0 {
                out.push('_');
            }
            out.extend(c.to_lowercase());
        } else {
            out.push(c);
        }
    }
    out
}

/// A count argument within `range`.
fn count(name: &str, n: usize, range: std::ops::RangeInclusive<usize>) -> PyResult<usize> {
    if range.contains(&n) {
        Ok(n)
    } else {
        Err(value_error(
            name,
            format!("must be between {} and {}, got {n}", range.start(), range.end()),
        ))
    }
}

/// An optional positive, finite number of seconds.
fn seconds_of(name: &str, s: Option<f64>) -> PyResult<Option<f64>> {
    match s {
        Some(t) if !(t.is_finite() && t > 0.0) => Err(value_error(
            name,
            format!("must be positive and finite (or None), got {t}"),
        )),
        other => Ok(other),
    }
}

/// The argument `name` as a 1-D array of numbers (any length), its entries as they are.
fn numbers(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<Vec<f64>> {
    let n = obj
        .len()
        .map_err(|_| PyTypeError::new_err(format!("{name}: expected a sequence of numbers")))?;
    array_unchecked(obj, name, &[n])
}

/// State coordinates: distinct integers below `nx`.
fn coordinates(obj: &Bound<'_, PyAny>, name: &str, nx: usize) -> PyResult<Vec<usize>> {
    if obj.is_none() {
        return Ok(vec![]);
    }
    if obj.is_instance_of::<PyString>() {
        return Err(PyTypeError::new_err(format!(
            "{name}: expected a list of state coordinates (integers)"
        )));
    }
    let coords: Vec<i64> = obj.extract().map_err(|_| {
        PyTypeError::new_err(format!("{name}: expected a list of state coordinates (integers)"))
    })?;
    let mut out = Vec::with_capacity(coords.len());
    for (k, &c) in coords.iter().enumerate() {
        let Some(c) = usize::try_from(c).ok().filter(|&c| c < nx) else {
            return Err(value_error(
                &format!("{name}[{k}]"),
                format!("state coordinate {c} out of range (the state has {nx})"),
            ));
        };
        if out.contains(&c) {
            return Err(value_error(
                &format!("{name}[{k}]"),
                format!("coordinate {c} repeated"),
            ));
        }
        out.push(c);
    }
    Ok(out)
}

/// Control bounds `(lower, upper)`, each of `nu` numbers (infinities allowed), `lower <= upper`.
fn bounds_of(obj: Option<&Bound<'_, PyAny>>, nu: usize) -> PyResult<Option<(VectorOf<Dyn>, VectorOf<Dyn>)>> {
    let Some(obj) = obj.filter(|o| !o.is_none()) else {
        return Ok(None);
    };
    let (lo, hi): (Bound<'_, PyAny>, Bound<'_, PyAny>) = obj
        .extract()
        .map_err(|_| PyTypeError::new_err("bounds: expected a pair (lower, upper) of arrays"))?;
    let lo = array_unchecked(&lo, "bounds[0]", &[nu])?;
    let hi = array_unchecked(&hi, "bounds[1]", &[nu])?;
    for j in 0..nu {
        if lo[j].is_nan() || hi[j].is_nan() || lo[j] > hi[j] {
            return Err(value_error(
                "bounds",
                format!("control {j}: need lower <= upper, got [{}, {}]", lo[j], hi[j]),
            ));
        }
    }
    Ok(Some((
        VectorOf::<Dyn>::from_vec(lo),
        VectorOf::<Dyn>::from_vec(hi),
    )))
}

/// The model argument and its sizes.
fn model_of(model: &Bound<'_, Model>) -> (PyModel, usize, usize) {
    let pm = PyModel::new(model.clone().unbind());
    let (nx, nu) = (pm.model().nx, pm.model().nu);
    (pm, nx, nu)
}

/// A limit cycle of a :class:`Model` (§III-B), made by :func:`optimize_cycle`: the ring of
/// states ``x(1..N)`` closed by ``x(N+1) = x(1) + shift``, the inverse-dynamics controls
/// ``u(1..N)``, the costs and dynamics residuals along it, and what the optimisation did.
#[pyclass(frozen, module = "ihmpc._ihmpc")]
pub struct Cycle {
    inner: LimitCycle<Dyn, Dyn>,
    report: CycleReport,
    nx: usize,
    nu: usize,
}

#[pymethods]
impl Cycle {
    /// The ring's states ``x(1..N)``, shape (N, nx); the successor of the last is
    /// ``states[0] + shift``.
    #[getter]
    fn states<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        rows_dyn(py, &self.inner.states, self.nx)
    }

    /// The inverse-dynamics controls ``u(1..N)`` (§III-B), shape (N, nu).
    #[getter]
    fn controls<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        rows_dyn(py, &self.inner.controls, self.nu)
    }

    /// The closing shift, shape (nx,).
    #[getter]
    fn shift<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        floats(py, self.inner.shift.as_slice())
    }

    /// The running costs ``l(x(i), u(i))``, shape (N,).
    #[getter]
    fn costs<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        floats(py, &self.inner.costs)
    }

    /// The dynamics residuals ``x(i+1) - f(x(i), u(i))``, shape (N, nx).
    #[getter]
    fn residuals<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        rows_dyn(py, &self.inner.residuals, self.nx)
    }

    /// The average cost per step ``c`` (§VI-A).
    #[getter]
    fn average_cost(&self) -> f64 {
        self.inner.average_cost
    }

    /// The largest dynamics residual (Euclidean norm, state units).
    #[getter]
    fn max_dynamics_residual(&self) -> f64 {
        self.inner.max_dynamics_residual
    }

    /// The number of points ``N``.
    #[getter]
    fn steps(&self) -> usize {
        self.inner.len()
    }

    /// What the optimisation did: ``stop`` (why the continuation stopped:
    /// ``residual_tolerance``, ``completed``, ``time_budget``, ``non_finite``), ``stages`` (how
    /// many penalty stages ran), ``seconds``, and ``stage_reports``, one dict per stage
    /// (``lambda``, ``iterations``, ``accepted``, ``objective``, ``gradient_norm``,
    /// ``average_cost``, ``max_dynamics_residual``, ``stop``, ``seconds``, ...).
    #[getter]
    fn report<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        d.set_item("stop", snake(&format!("{:?}", self.report.stop)))?;
        d.set_item("stages", self.report.stages.len())?;
        d.set_item("seconds", self.report.seconds)?;
        let stages = PyList::empty(py);
        for s in &self.report.stages {
            let one = to_python(py, s)?;
            one.set_item("stop", snake(&format!("{:?}", s.stop)))?;
            stages.append(one)?;
        }
        d.set_item("stage_reports", stages)?;
        Ok(d)
    }

    fn __len__(&self) -> usize {
        self.inner.len()
    }

    fn __repr__(&self) -> String {
        format!(
            "Cycle(steps={}, nx={}, nu={}, average_cost={:.6}, max_dynamics_residual={:.2e}, stop={})",
            self.inner.len(),
            self.nx,
            self.nu,
            self.inner.average_cost,
            self.inner.max_dynamics_residual,
            snake(&format!("{:?}", self.report.stop))
        )
    }
}

/// The closure argument of :func:`optimize_cycle`.
fn closure_of(obj: &Bound<'_, PyAny>, nx: usize) -> PyResult<Closure> {
    if let Ok(s) = obj.cast::<PyString>() {
        return match s.to_str()? {
            "exact" => Ok(Closure::Exact),
            "fixed" => Ok(Closure::Fixed),
            other => Err(value_error(
                "closure",
                format!(
                    "must be \"exact\", \"fixed\" or a list of state coordinates whose shift is free, got {other:?}"
                ),
            )),
        };
    }
    let coords = coordinates(obj, "closure", nx)?;
    if coords.is_empty() {
        return Err(value_error(
            "closure",
            "a list of free coordinates must not be empty (\"fixed\" holds the whole shift)",
        ));
    }
    Ok(Closure::Free(coords))
}

/// Optimise a limit cycle of ``model`` (§III-B): the ring of ``states`` ``x(1..N)`` (shape
/// (N, nx), N >= 3) closed by ``x(N+1) = x(1) + shift``, its controls found by least-squares
/// inverse dynamics, minimising ``sum_i l(x(i), u(i)) + lambda |W psi(i)|^2`` (``psi`` the
/// dynamics residuals) by Levenberg-Marquardt, with ``lambda`` raised through ``lambdas``.
///
/// ``shift``: the closing translation (nx,), zero when ``None``. ``closure``: ``"exact"`` (a true
/// cycle, the shift must be zero), ``"fixed"`` (the shift held, for example one turn of an angle;
/// the model must not depend on the shifted coordinates) or a list of state coordinates whose
/// shift is optimised (zero on the others). ``weights``: the residual weights ``W`` (nx,
/// positive; ones by default). ``bounds``: ``(lower, upper)`` control limits of the inverse
/// dynamics. ``lambdas``: the penalty weights in order (default ``1, 10, ..., 1e10``); the
/// continuation stops once the largest residual is at most ``residual_tolerance``.
/// ``max_iterations``: per stage; ``max_seconds``: a wall-clock budget. ``controls``: (N, nu)
/// warm start of the inverse dynamics. Returns a :class:`Cycle`.
#[pyfunction]
#[pyo3(
    signature = (
        model, states, shift=None, closure=None, weights=None, bounds=None, lambdas=None,
        max_iterations=200, controls=None, *, residual_tolerance=1e-9, max_seconds=None,
    ),
    text_signature = "(model, states, shift=None, closure=\"exact\", weights=None, bounds=None, lambdas=None, max_iterations=200, controls=None, *, residual_tolerance=1e-09, max_seconds=None)"
)]
#[allow(clippy::too_many_arguments)]
pub fn optimize_cycle(
    model: &Bound<'_, Model>,
    states: &Bound<'_, PyAny>,
    shift: Option<&Bound<'_, PyAny>>,
    closure: Option<&Bound<'_, PyAny>>,
    weights: Option<&Bound<'_, PyAny>>,
    bounds: Option<&Bound<'_, PyAny>>,
    lambdas: Option<&Bound<'_, PyAny>>,
    max_iterations: usize,
    controls: Option<&Bound<'_, PyAny>>,
    residual_tolerance: f64,
    max_seconds: Option<f64>,
) -> PyResult<Cycle> {
    let (pm, nx, nu) = model_of(model);
    let ring_states = array_rows(states, "states", nx, 3..=MAX_POINTS, "N")?;
    let n = ring_states.len();
    let shift = match shift.filter(|s| !s.is_none()) {
        Some(s) => vector_dyn(s, "shift", nx)?,
        None => VectorOf::<Dyn>::zeros(nx),
    };
    let closure = match closure.filter(|c| !c.is_none()) {
        Some(c) => closure_of(c, nx)?,
        None => Closure::Exact,
    };
    match &closure {
        Closure::Exact if shift.iter().any(|v| *v != 0.0) => {
            return Err(value_error(
                "shift",
                "must be zero (or None) for closure=\"exact\"; a ring closed by a translation needs closure=\"fixed\" or free coordinates",
            ));
        }
        Closure::Free(coords) => {
            if let Some(j) = (0..nx).find(|j| !coords.contains(j) && shift[*j] != 0.0) {
                return Err(value_error(
                    &format!("shift[{j}]"),
                    "must be zero on a coordinate whose shift is not free (not in closure)",
                ));
            }
        }
        _ => {}
    }
    let mut options = CycleOptions::<Dyn, Dyn>::new(Dyn(nx));
    options.closure = closure;
    if let Some(w) = weights.filter(|w| !w.is_none()) {
        let w = vector_dyn(w, "weights", nx)?;
        if let Some(j) = w.iter().position(|v| *v <= 0.0) {
            return Err(value_error(
                &format!("weights[{j}]"),
                format!("must be positive, got {}", w[j]),
            ));
        }
        options.inverse_dynamics.weights = w;
    }
    options.inverse_dynamics.bounds = bounds_of(bounds, nu)?;
    if let Some(l) = lambdas.filter(|l| !l.is_none()) {
        let l = numbers(l, "lambdas")?;
        if !(1..=MAX_STAGES).contains(&l.len()) {
            return Err(value_error(
                "lambdas",
                format!("need between 1 and {MAX_STAGES} penalty weights, got {}", l.len()),
            ));
        }
        if let Some(k) = l.iter().position(|v| !(v.is_finite() && *v > 0.0)) {
            return Err(value_error(
                &format!("lambdas[{k}]"),
                format!("must be positive and finite, got {}", l[k]),
            ));
        }
        options.lambdas = l;
    }
    options.max_iterations = count("max_iterations", max_iterations, 1..=MAX_ITERATIONS)?;
    if !(residual_tolerance.is_finite() && residual_tolerance >= 0.0) {
        return Err(value_error(
            "residual_tolerance",
            format!("must be finite and >= 0, got {residual_tolerance}"),
        ));
    }
    options.residual_tolerance = residual_tolerance;
    options.max_seconds = seconds_of("max_seconds", max_seconds)?;
    let warm = match controls.filter(|c| !c.is_none()) {
        Some(c) => Some(
            array_of(c, "controls", &[n, nu])?
                .chunks(nu)
                .map(VectorOf::<Dyn>::from_column_slice)
                .collect::<Vec<_>>(),
        ),
        None => None,
    };
    options.validate_for(nx, nu).py()?;
    let ring = Ring::with_shift(ring_states, shift);
    let mut dynamics = &pm;
    let result = cycle::optimize_with(&mut dynamics, &pm, &ring, warm.as_deref(), &options, |_, _| true);
    let (inner, report) = pm.or_error(result)?.py()?;
    Ok(Cycle {
        inner,
        report,
        nx,
        nu,
    })
}

/// The quadratic models of the infinite-horizon value function around a :class:`Cycle` (§VI),
/// made by :func:`fit_value`: for each cycle point ``x(i)``,
/// ``V(x(i) + dx) ~ v(i) + dx . vx(i) + 1/2 dx . vxx(i) dx``, and the feedback gains of the
/// locally-linear policy ``u(i) + K(i) dx`` (Fig. 3B).
#[pyclass(frozen, module = "ihmpc._ihmpc")]
pub struct Value {
    pub(crate) inner: ValueModel<Dyn, Dyn>,
    backward: FitReport,
    least_squares: Option<FitReport>,
    seconds: (f64, f64),
    pub(crate) nx: usize,
    pub(crate) nu: usize,
}

impl Value {
    fn state(&self, x: &Bound<'_, PyAny>) -> PyResult<VectorOf<Dyn>> {
        vector_dyn(x, "x", self.nx)
    }
}

#[pymethods]
impl Value {
    /// The constant terms ``v(i)`` (§VI-A), shape (N,).
    #[getter]
    fn v<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        floats(py, &self.inner.v)
    }

    /// The gradients ``vx(i)``, shape (N, nx).
    #[getter]
    fn vx<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        rows_dyn(py, &self.inner.vx, self.nx)
    }

    /// The Hessians ``vxx(i)``, shape (N, nx, nx).
    #[getter]
    fn vxx<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray3<f64>> {
        stack_dyn(py, &self.inner.vxx, self.nx, self.nx)
    }

    /// The feedback gains ``K(i)`` of the backward step (eq. 12), shape (N, nu, nx).
    #[getter]
    fn gains<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray3<f64>> {
        stack_dyn(py, &self.inner.gains, self.nu, self.nx)
    }

    /// The cycle's states, shape (N, nx).
    #[getter]
    fn states<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        rows_dyn(py, &self.inner.states, self.nx)
    }

    /// The cycle's controls, shape (N, nu).
    #[getter]
    fn controls<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        rows_dyn(py, &self.inner.controls, self.nu)
    }

    /// The average cost per step ``c`` of the cycle (§VI-A).
    #[getter]
    fn average_cost(&self) -> f64 {
        self.inner.average_cost
    }

    /// The coordinates along which the value is invariant.
    #[getter]
    fn invariant(&self) -> Vec<usize> {
        self.inner.invariant.clone()
    }

    /// The angle coordinates (period 2 pi) whose differences are wrapped to [-pi, pi).
    #[getter]
    fn periodic(&self) -> Vec<usize> {
        self.inner.periodic.clone()
    }

    /// How well the models satisfy the backward step around the cycle (§VI-B):
    /// ``backward`` (the cyclic backward integration) and ``least_squares`` (``None`` unless
    /// asked), each with ``mismatch_norm``, ``max_mismatch``, ``relative_mismatch``,
    /// ``iterations`` and ``converged``; and ``seconds`` of each.
    #[getter]
    fn report<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        d.set_item("backward", to_python(py, &self.backward)?)?;
        d.set_item(
            "least_squares",
            match &self.least_squares {
                Some(r) => Some(to_python(py, r)?),
                None => None,
            },
        )?;
        let s = PyDict::new(py);
        s.set_item("backward", self.seconds.0)?;
        s.set_item("least_squares", self.seconds.1)?;
        d.set_item("seconds", s)?;
        Ok(d)
    }

    /// The index of the cycle point nearest to ``x`` (the terminal cost's choice, §V), each
    /// coordinate in units of its spread over the cycle, invariant coordinates ignored.
    fn nearest(&self, x: &Bound<'_, PyAny>) -> PyResult<usize> {
        let x = self.state(x)?;
        Ok(self.inner.nearest(&x, &self.inner.default_weights()))
    }

    /// The value model of the cycle point ``i`` (the nearest when ``None``) at ``x`` (§V's
    /// terminal cost).
    #[pyo3(signature = (x, i=None))]
    fn evaluate(&self, x: &Bound<'_, PyAny>, i: Option<usize>) -> PyResult<f64> {
        let x = self.state(x)?;
        let n = self.inner.len();
        let i = match i {
            Some(i) if i >= n => {
                return Err(value_error("i", format!("must be below {n}, got {i}")));
            }
            Some(i) => i,
            None => self.inner.nearest(&x, &self.inner.default_weights()),
        };
        Ok(self.inner.evaluate(i, &x))
    }

    /// The control of the cycle's locally-linear feedback policy at ``x`` (Fig. 3B):
    /// ``u(i) + K(i) (x - x(i))`` at the nearest cycle point.
    fn linear_feedback<'py>(
        &self,
        py: Python<'py>,
        x: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let x = self.state(x)?;
        let u = self.inner.linear_feedback(&x, &self.inner.default_weights());
        Ok(floats(py, u.as_slice()))
    }

    fn __len__(&self) -> usize {
        self.inner.len()
    }

    fn __repr__(&self) -> String {
        let last = self.least_squares.as_ref().unwrap_or(&self.backward);
        format!(
            "Value(steps={}, nx={}, nu={}, relative_mismatch={:.2e}, fit={})",
            self.inner.len(),
            self.nx,
            self.nu,
            last.relative_mismatch,
            if self.least_squares.is_some() {
                "least_squares"
            } else {
                "backward"
            }
        )
    }
}

/// The value models around ``cycle`` for ``model`` (§VI): the cyclic backward integration of
/// the DDP backward step (eq. 4) from zero models, then, when ``least_squares``, the
/// least-squares minimisation of the backward-step mismatch started from it (§VI-B).
///
/// ``second_order``: include the dynamics' second derivatives (full DDP; ``False``: iLQR
/// models). ``periodic``: angle coordinates (period 2 pi) whose differences the models wrap.
/// ``invariant``: coordinates along which the value does not change (a walker's horizontal
/// position). ``convexify_cost``: the backward integration uses the cost's Hessians projected
/// onto the positive semi-definite ones (for a cost not convex along the cycle); the
/// least-squares fit always uses the exact cost. ``rounds``: of the backward integration;
/// ``max_iterations``: of the least squares. Returns a :class:`Value`.
#[pyfunction]
#[pyo3(
    signature = (
        model, cycle, second_order=false, periodic=None, invariant=None, convexify_cost=false,
        least_squares=true, *, rounds=50, max_iterations=50,
    ),
    text_signature = "(model, cycle, second_order=False, periodic=(), invariant=(), convexify_cost=False, least_squares=True, *, rounds=50, max_iterations=50)"
)]
#[allow(clippy::too_many_arguments)]
pub fn fit_value(
    model: &Bound<'_, Model>,
    cycle: &Bound<'_, Cycle>,
    second_order: bool,
    periodic: Option<&Bound<'_, PyAny>>,
    invariant: Option<&Bound<'_, PyAny>>,
    convexify_cost: bool,
    least_squares: bool,
    rounds: usize,
    max_iterations: usize,
) -> PyResult<Value> {
    let (pm, nx, nu) = model_of(model);
    let c = cycle.get();
    if (c.nx, c.nu) != (nx, nu) {
        return Err(value_error(
            "cycle",
            format!(
                "is a cycle of {} states and {} controls, the model has {nx} and {nu}",
                c.nx, c.nu
            ),
        ));
    }
    let periodic = match periodic {
        Some(p) => coordinates(p, "periodic", nx)?,
        None => vec![],
    };
    let invariant = match invariant {
        Some(p) => coordinates(p, "invariant", nx)?,
        None => vec![],
    };
    if let Some(k) = periodic.iter().position(|j| invariant.contains(j)) {
        return Err(value_error(
            &format!("periodic[{k}]"),
            format!("coordinate {} is also invariant", periodic[k]),
        ));
    }
    let options = ValueFitOptions {
        second_order,
        rounds: count("rounds", rounds, 1..=MAX_ITERATIONS)?,
        max_iterations: count("max_iterations", max_iterations, 1..=MAX_ITERATIONS)?,
        invariant,
        periodic,
        convexify_cost,
        ..ValueFitOptions::default()
    };
    let clock = Instant::now();
    let result = value::backward_integration(&pm, &pm, &c.inner, &options);
    let (backward_model, backward) = pm.or_error(result)?.py()?;
    let backward_seconds = clock.elapsed().as_secs_f64();
    let (inner, least, ls_seconds) = if least_squares {
        let clock = Instant::now();
        let exact = ValueFitOptions {
            convexify_cost: false,
            ..options
        };
        let result = value::least_squares(&pm, &pm, &c.inner, Some(&backward_model), &exact);
        let (m, r) = pm.or_error(result)?.py()?;
        (m, Some(r), clock.elapsed().as_secs_f64())
    } else {
        (backward_model, None, 0.0)
    };
    Ok(Value {
        inner,
        backward,
        least_squares: least,
        seconds: (backward_seconds, ls_seconds),
        nx,
        nu,
    })
}

/// Infinite-horizon MPC (§V) of a :class:`Model`: a finite-horizon DDP whose terminal cost is
/// the value model of the cycle point nearest to the plan's end (``terminal="value"``), or
/// plain MPC with none (``terminal="none"``, §IV). The planner contract of MuJoCo MPC:
/// ``plan(x)`` is one warm-started improvement of the plan from the state ``x`` (the previous
/// plan shifted by one step, or a cold start from the cycle), ``action(x)`` the current
/// policy's control ``u(1) + K(1) (x - x(1))`` (eq. 14b).
///
/// ``IhmpcPlanner(model, value, horizon=10, restart_every_step=False, terminal="value",
/// terminal_hessian_scale=1.0, max_iterations=5, bounds=None, *, second_order=True,
/// max_seconds=None)``: ``horizon`` controls per plan; ``restart_every_step`` compares, at every
/// call, the shifted plan with two guesses from the cycle and starts from the cheapest (the
/// paper: ``False``); ``terminal_hessian_scale`` (>= 1) multiplies the terminal Hessians;
/// ``max_iterations`` DDP iterations per call (the paper: 5), full DDP when ``second_order``
/// (iLQR otherwise); ``bounds`` ``(lower, upper)`` on the controls; ``max_seconds`` a wall-clock
/// budget per call (the paper: 0.05; ``None`` for none, so that runs repeat exactly).
#[pyclass(module = "ihmpc._ihmpc")]
pub struct IhmpcPlanner {
    model: Py<Model>,
    value: Py<Value>,
    pm: PyModel,
    inner: Ihmpc<PyModel, PyModel, Dyn, Dyn>,
    horizon: usize,
    terminal: Terminal,
    restart_every_step: bool,
}

#[pymethods]
impl IhmpcPlanner {
    #[new]
    #[pyo3(signature = (
        model, value, horizon=10, restart_every_step=false, terminal="value",
        terminal_hessian_scale=1.0, max_iterations=5, bounds=None, *, second_order=true,
        max_seconds=None,
    ))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        model: &Bound<'_, Model>,
        value: &Bound<'_, Value>,
        horizon: usize,
        restart_every_step: bool,
        terminal: &str,
        terminal_hessian_scale: f64,
        max_iterations: usize,
        bounds: Option<&Bound<'_, PyAny>>,
        second_order: bool,
        max_seconds: Option<f64>,
    ) -> PyResult<Self> {
        let (pm, nx, nu) = model_of(model);
        let v = value.get();
        if (v.nx, v.nu) != (nx, nu) {
            return Err(value_error(
                "value",
                format!(
                    "models a cycle of {} states and {} controls, the model has {nx} and {nu}",
                    v.nx, v.nu
                ),
            ));
        }
        let horizon = count("horizon", horizon, 1..=MAX_HORIZON)?;
        let terminal = match terminal {
            "value" => Terminal::Value,
            "none" => Terminal::None,
            other => {
                return Err(value_error(
                    "terminal",
                    format!("must be \"value\" or \"none\", got {other:?}"),
                ));
            }
        };
        if !(terminal_hessian_scale.is_finite() && terminal_hessian_scale >= 1.0) {
            return Err(value_error(
                "terminal_hessian_scale",
                format!("must be finite and at least 1, got {terminal_hessian_scale}"),
            ));
        }
        let mut options = IhmpcOptions::<Dyn>::paper(horizon);
        options.terminal = terminal;
        options.terminal_hessian_scale = terminal_hessian_scale;
        options.restart_every_step = restart_every_step;
        options.ddp.second_order = second_order;
        options.ddp.max_iterations = count("max_iterations", max_iterations, 1..=MAX_ITERATIONS)?;
        options.ddp.max_seconds = seconds_of("max_seconds", max_seconds)?;
        options.ddp.limits = match bounds_of(bounds, nu)? {
            Some((lo, hi)) => Some(ControlLimits::new(lo, hi).py()?),
            None => None,
        };
        options.ddp.validate_for(nu).py()?;
        let inner = Ihmpc::new(pm.clone(), pm.clone(), v.inner.clone(), options).py()?;
        Ok(IhmpcPlanner {
            model: model.clone().unbind(),
            value: value.clone().unbind(),
            pm,
            inner,
            horizon,
            terminal,
            restart_every_step,
        })
    }

    /// Planning horizon (controls per plan).
    #[getter]
    fn horizon(&self) -> usize {
        self.horizon
    }

    /// ``"value"`` (IHMPC, §V) or ``"none"`` (plain MPC, §IV).
    #[getter]
    fn terminal(&self) -> &'static str {
        match self.terminal {
            Terminal::Value => "value",
            Terminal::None => "none",
        }
    }

    /// Whether every plan starts from the cheapest of the shifted plan and two guesses from the
    /// cycle.
    #[getter]
    fn restart_every_step(&self) -> bool {
        self.restart_every_step
    }

    /// The planner's model.
    #[getter]
    fn model(&self, py: Python<'_>) -> Py<Model> {
        self.model.clone_ref(py)
    }

    /// The value models of the terminal cost (§VI).
    #[getter]
    fn value(&self, py: Python<'_>) -> Py<Value> {
        self.value.clone_ref(py)
    }

    /// One planning call from the state ``x`` (§V): a warm-started DDP improvement of the plan.
    /// Returns the plan's statistics: ``cost`` (eq. 2 with the terminal value),
    /// ``initial_cost``, ``iterations``, ``accepted``, ``mu`` (regularisation), ``last_alpha``
    /// (line-search step), ``expected_reduction``, ``stop`` and ``stop_meaning``, ``phase`` (the
    /// cycle point nearest to the plan's end) and ``plan_seconds`` (wall clock). A failed call
    /// raises and keeps the previous plan; an exception raised by the model's callables is raised
    /// again unchanged, and the next call starts cold.
    fn plan<'py>(&mut self, py: Python<'py>, x: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyAny>> {
        let x = vector_dyn(x, "x", self.pm.model().nx)?;
        let clock = Instant::now();
        let result = self.inner.plan(&x);
        let seconds = clock.elapsed().as_secs_f64();
        if let Some(e) = self.pm.take_error() {
            self.inner.reset();
            return Err(e);
        }
        let summary = result.py()?;
        let d = to_python(py, &summary)?;
        d.set_item("stop_meaning", summary.stop.describe())?;
        d.set_item("phase", self.inner.phase())?;
        d.set_item("plan_seconds", seconds)?;
        Ok(d)
    }

    /// The current policy's control at ``x``, shape (nu,): ``u(1) + K(1) (x - x(1))`` (eq.
    /// 14b), within the bounds. Before the first plan, the plan is all zeros.
    fn action<'py>(&self, py: Python<'py>, x: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let x = vector_dyn(x, "x", self.pm.model().nx)?;
        Ok(floats(py, self.inner.action(&x).as_slice()))
    }

    /// Forget the warm start: the next plan starts cold, from the cycle.
    fn reset(&mut self) {
        self.inner.reset();
    }

    /// The current plan's states, shape (horizon + 1, nx).
    #[getter]
    fn plan_states<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        rows_dyn(py, self.inner.workspace().states(), self.pm.model().nx)
    }

    /// The current plan's controls, shape (horizon, nu).
    #[getter]
    fn plan_controls<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        rows_dyn(py, self.inner.workspace().controls(), self.pm.model().nu)
    }

    /// The current plan's feedback gains ``K`` (eq. 12), shape (horizon, nu, nx).
    #[getter]
    fn plan_gains<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray3<f64>> {
        let m = self.pm.model();
        stack_dyn(py, self.inner.workspace().gains(), m.nu, m.nx)
    }

    fn __repr__(&self) -> String {
        format!(
            "IhmpcPlanner(horizon={}, terminal={:?}, restart_every_step={})",
            self.horizon,
            self.terminal(),
            self.restart_every_step
        )
    }
}

/// The closed loop of MPC (§V) around ``planner`` (an :class:`IhmpcPlanner`) driving ``plant``
/// (a :class:`Model` of the same sizes: the planner's own, or another for model error, §VII-C)
/// from ``start`` for ``steps`` control steps: at every step one planning call from the measured
/// state, the policy's control, one step of the plant; the library's ``closed_loop::run``. A
/// plant state with an entry that is not finite ends the run (``diverged_at``); an exception in
/// a callable of either model is raised. The planner continues from its current warm start (a
/// new planner starts cold).
///
/// Returns a dict: ``states`` (T + 1, nx), ``controls`` (T, nu), ``plan_seconds`` (T,),
/// ``iterations`` (T,), ``failed_plans`` and ``diverged_at`` (``None`` or the step).
#[pyfunction]
#[pyo3(signature = (planner, plant, start, steps))]
pub fn closed_loop_model<'py>(
    py: Python<'py>,
    planner: &Bound<'py, IhmpcPlanner>,
    plant: &Bound<'py, Model>,
    start: &Bound<'py, PyAny>,
    steps: usize,
) -> PyResult<Bound<'py, PyDict>> {
    let mut guard = planner.try_borrow_mut()?;
    let (nx, nu) = (guard.pm.model().nx, guard.pm.model().nu);
    let (plant_model, px, pu) = model_of(plant);
    if (px, pu) != (nx, nu) {
        return Err(value_error(
            "plant",
            format!("has {px} states and {pu} controls, the planner's model {nx} and {nu}"),
        ));
    }
    let start = vector_dyn(start, "start", nx)?;
    let steps = count("steps", steps, 1..=MAX_POINTS)?;
    let planner_model = guard.pm.clone();
    let diverged = |x: &VectorOf<Dyn>| {
        !x.iter().all(|v| v.is_finite()) || planner_model.failed() || plant_model.failed()
    };
    let result = closed_loop::run(
        &mut guard.inner,
        &plant_model,
        &start,
        steps,
        |_, _| false,
        diverged,
    );
    if let Some(e) = planner_model.take_error().or_else(|| plant_model.take_error()) {
        guard.inner.reset();
        return Err(e);
    }
    let record = result.py()?;
    let d = PyDict::new(py);
    d.set_item("states", rows_dyn(py, &record.states, nx))?;
    d.set_item("controls", rows_dyn(py, &record.controls, nu))?;
    d.set_item("plan_seconds", floats(py, &record.plan_seconds))?;
    d.set_item("iterations", crate::convert::counts(py, &record.iterations))?;
    d.set_item("failed_plans", record.failed_plans)?;
    d.set_item("diverged_at", record.diverged_at)?;
    Ok(d)
}
