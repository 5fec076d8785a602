//! Models defined in Python: state and control sizes given at run time, the dynamics and the
//! costs as Python callables, their derivatives from optional Python callables or by the
//! library's central differences, solved by the library's DDP (paper appendix, eqs. 9-14)
//! through its runtime-sized path. [`PyModel`] is such a model seen as the library's
//! [`Dynamics`], [`RunningCost`] and [`TerminalCost`], for every stage of the pipeline
//! (`crate::custom_pipeline`).

use crate::convert::{OrPyErr, array_rows, array_unchecked, rows_dyn, value_error, vector_dyn};
use ihmpc::ddp::{Ddp, DdpOptions, MAX_DIMENSION, MAX_HORIZON, WarmStart};
use ihmpc::model::{
    Coordinate, CostQuadratic, Dyn, Dynamics, Linearization, MatrixOf, RunningCost, Term, TermCost, TermKind,
    TerminalCost, VectorOf, fd,
};
use numpy::ndarray::Array3;
use numpy::{IntoPyArray, PyArray1};
use pyo3::exceptions::PyTypeError;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyTuple};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};

/// A model written in Python (paper eq. 1-2): ``step(x, u) -> x'`` (the dynamics),
/// ``cost(x, u) -> float`` (the running cost) and optionally ``terminal(x) -> float`` (the
/// terminal cost of :func:`ddp`, zero when omitted), for states of ``nx`` and controls of ``nu``
/// entries. Arrays are passed as 1-D float64 numpy arrays.
///
/// The derivatives (eq. 11) are taken by central differences of these functions, or from
/// ``jacobians(x, u) -> (fx, fu)`` (shapes ``(nx, nx)``, ``(nx, nu)``) and
/// ``cost_derivatives(x, u) -> (lx, lu, lxx, luu, lux)`` (shapes ``(nx,)``, ``(nu,)``,
/// ``(nx, nx)``, ``(nu, nu)``, ``(nu, nx)``) when given. ``jacobians_all(xs, us) -> (fxs,
/// fus)`` takes every stage of a trajectory at once (``xs`` of shape ``(T, nx)``, ``us`` of
/// ``(T, nu)``; results ``(T, nx, nx)`` and ``(T, nx, nu)``): DDP's linearisation calls it
/// once per iteration instead of ``jacobians`` at each stage, so that a simulator can take the
/// stages in one call or in parallel (:mod:`ihmpc.mujoco` does); a single stage then uses
/// ``jacobians`` if given, else ``jacobians_all`` with ``T = 1``. An exception raised by a callable is
/// raised again, unchanged, by the function that called it; a result of the wrong shape is a
/// ``ValueError`` naming the callable and the result.
#[pyclass(frozen, module = "ihmpc._ihmpc")]
pub struct Model {
    pub(crate) nx: usize,
    pub(crate) nu: usize,
    step: Py<PyAny>,
    cost: Py<PyAny>,
    /// The declarative cost, when `cost` is a [`Cost`]: evaluated without calling Python.
    terms: Option<TermCost>,
    terminal: Option<Py<PyAny>>,
    jacobians: Option<Py<PyAny>>,
    jacobians_all: Option<Py<PyAny>>,
    cost_derivatives: Option<Py<PyAny>>,
}

#[pymethods]
impl Model {
    #[new]
    #[pyo3(signature = (nx, nu, step, cost, terminal=None, jacobians=None, cost_derivatives=None, jacobians_all=None))]
    #[allow(clippy::too_many_arguments)] // the Python constructor's keyword arguments
    fn new(
        nx: usize,
        nu: usize,
        step: Bound<'_, PyAny>,
        cost: Bound<'_, PyAny>,
        terminal: Option<Bound<'_, PyAny>>,
        jacobians: Option<Bound<'_, PyAny>>,
        cost_derivatives: Option<Bound<'_, PyAny>>,
        jacobians_all: Option<Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        for (name, n) in [("nx", nx), ("nu", nu)] {
            if n == 0 || n > MAX_DIMENSION {
                return Err(value_error(
                    name,
                    format!("must be between 1 and {MAX_DIMENSION}, got {n}"),
                ));
            }
        }
        let given = |f: &Bound<'_, PyAny>| !f.is_none();
        let (terminal, jacobians, jacobians_all, cost_derivatives) = (
            terminal.filter(given),
            jacobians.filter(given),
            jacobians_all.filter(given),
            cost_derivatives.filter(given),
        );
        let terms = match cost.cast::<Cost>() {
            Ok(c) => {
                let t = c.get().terms.clone();
                if t.sizes() != (nx, nu) {
                    return Err(value_error(
                        "cost",
                        format!(
                            "the Cost was made for nx={}, nu={}, the model has nx={nx}, nu={nu}",
                            t.sizes().0,
                            t.sizes().1
                        ),
                    ));
                }
                if cost_derivatives.is_some() {
                    return Err(value_error(
                        "cost_derivatives",
                        "a declarative Cost has exact derivatives; give no cost_derivatives",
                    ));
                }
                Some(t)
            }
            Err(_) => None,
        };
        for (name, f) in [
            ("step", Some(&step)),
            ("cost", if terms.is_some() { None } else { Some(&cost) }),
            ("terminal", terminal.as_ref()),
            ("jacobians", jacobians.as_ref()),
            ("jacobians_all", jacobians_all.as_ref()),
            ("cost_derivatives", cost_derivatives.as_ref()),
        ] {
            if let Some(f) = f
                && !f.is_callable()
            {
                return Err(value_error(name, "must be callable"));
            }
        }
        Ok(Model {
            nx,
            nu,
            step: step.unbind(),
            cost: cost.unbind(),
            terms,
            terminal: terminal.map(Bound::unbind),
            jacobians: jacobians.map(Bound::unbind),
            jacobians_all: jacobians_all.map(Bound::unbind),
            cost_derivatives: cost_derivatives.map(Bound::unbind),
        })
    }

    /// The state dimension.
    #[getter]
    fn nx(&self) -> usize {
        self.nx
    }

    /// The control dimension.
    #[getter]
    fn nu(&self) -> usize {
        self.nu
    }

    /// Whether the dynamics' Jacobians come from ``jacobians`` or ``jacobians_all``
    /// (otherwise central differences).
    #[getter]
    fn has_jacobians(&self) -> bool {
        self.has_jacobians_given()
    }

    /// Whether the cost's derivatives come from ``cost_derivatives`` or are exact (a
    /// declarative :class:`Cost`), rather than central differences.
    #[getter]
    fn has_cost_derivatives(&self) -> bool {
        self.cost_derivatives.is_some() || self.terms.is_some()
    }

    /// Whether the running cost is a declarative :class:`Cost` (evaluated without calling
    /// Python).
    #[getter]
    fn has_declarative_cost(&self) -> bool {
        self.terms.is_some()
    }

    fn __repr__(&self) -> String {
        let source = |given: bool| if given { "given" } else { "central differences" };
        format!(
            "Model(nx={}, nu={}, terminal={}, jacobians: {}, cost derivatives: {})",
            self.nx,
            self.nu,
            if self.terminal.is_some() { "given" } else { "zero" },
            source(self.has_jacobians_given()),
            if self.terms.is_some() {
                "exact (declarative Cost)"
            } else {
                source(self.cost_derivatives.is_some())
            },
        )
    }
}

impl Model {
    fn has_jacobians_given(&self) -> bool {
        self.jacobians.is_some() || self.jacobians_all.is_some()
    }
}

/// A declarative running cost (eq. 2's ``l(x, u)``) for ``nx`` states and ``nu`` controls: a
/// sum of terms on single coordinates, evaluated with exact derivatives and without calling
/// Python. Pass it as the ``cost`` of :class:`Model`. Each term is a dict:
///
/// * ``{"kind": "quadratic", "state": j, "weight": w, "target": t}``: ``w/2 (x_j - t)^2``
///   (``"control": j`` for ``u_j``; ``target`` defaults to 0);
/// * ``{"kind": "linear", "state": j, "weight": w}``: ``w x_j`` (a reward is a negative
///   weight);
/// * ``{"kind": "bounds", "state": j, "weight": w, "lower": a, "upper": b}``: the smooth
///   penalty ``w/2 (max(0, a - x_j)^2 + max(0, x_j - b)^2)``; either bound may be omitted.
///
/// An unknown kind or key, an index out of range or a bad number is a ``ValueError`` naming
/// the term (``terms[k]``) and the key.
#[pyclass(frozen, module = "ihmpc._ihmpc")]
pub struct Cost {
    terms: TermCost,
}

#[pymethods]
impl Cost {
    #[new]
    fn new(nx: usize, nu: usize, terms: Vec<Bound<'_, PyDict>>) -> PyResult<Self> {
        for (name, n) in [("nx", nx), ("nu", nu)] {
            if n == 0 || n > MAX_DIMENSION {
                return Err(value_error(
                    name,
                    format!("must be between 1 and {MAX_DIMENSION}, got {n}"),
                ));
            }
        }
        let mut out = Vec::with_capacity(terms.len());
        for (k, d) in terms.iter().enumerate() {
            let field = |key: &str| format!("terms[{k}].{key}");
            let kind: String = match d.get_item("kind")? {
                Some(v) => v
                    .extract()
                    .map_err(|_| value_error(&field("kind"), "must be a string"))?,
                None => return Err(value_error(&field("kind"), "missing")),
            };
            let allowed: &[&str] = match kind.as_str() {
                "quadratic" => &["kind", "state", "control", "weight", "target"],
                "linear" => &["kind", "state", "control", "weight"],
                "bounds" => &["kind", "state", "control", "weight", "lower", "upper"],
                _ => {
                    return Err(value_error(
                        &field("kind"),
                        format!("must be \"quadratic\", \"linear\" or \"bounds\", got {kind:?}"),
                    ));
                }
            };
            for key in d.keys() {
                let key: String = key.extract()?;
                if !allowed.contains(&key.as_str()) {
                    return Err(value_error(
                        &field(&key),
                        format!("unknown key for a {kind} term"),
                    ));
                }
            }
            let number = |key: &str, default: Option<f64>| -> PyResult<f64> {
                match d.get_item(key)? {
                    Some(v) => v
                        .extract::<f64>()
                        .map_err(|_| value_error(&field(key), "must be a number")),
                    None => default.ok_or_else(|| value_error(&field(key), "missing")),
                }
            };
            let index = |key: &str| -> PyResult<Option<usize>> {
                match d.get_item(key)? {
                    Some(v) => {
                        Ok(Some(v.extract::<usize>().map_err(|_| {
                            value_error(&field(key), "must be a non-negative integer")
                        })?))
                    }
                    None => Ok(None),
                }
            };
            let on = match (index("state")?, index("control")?) {
                (Some(j), None) => Coordinate::State(j),
                (None, Some(j)) => Coordinate::Control(j),
                _ => {
                    return Err(value_error(
                        &field("state"),
                        "give exactly one of \"state\" and \"control\"",
                    ));
                }
            };
            let weight = number("weight", None)?;
            let kind = match kind.as_str() {
                "quadratic" => TermKind::Quadratic {
                    weight,
                    target: number("target", Some(0.0))?,
                },
                "linear" => TermKind::Linear { weight },
                _ => TermKind::Bounds {
                    weight,
                    lower: number("lower", Some(f64::NEG_INFINITY))?,
                    upper: number("upper", Some(f64::INFINITY))?,
                },
            };
            out.push(Term { on, kind });
        }
        Ok(Cost {
            terms: TermCost::new(nx, nu, out).py()?,
        })
    }

    /// ``l(x, u)``.
    fn __call__(&self, x: Bound<'_, PyAny>, u: Bound<'_, PyAny>) -> PyResult<f64> {
        let (nx, nu) = self.terms.sizes();
        let x = vector_dyn(&x, "x", nx)?;
        let u = vector_dyn(&u, "u", nu)?;
        Ok(RunningCost::<Dyn, Dyn>::cost(&self.terms, &x, &u))
    }

    /// The number of terms.
    fn __len__(&self) -> usize {
        self.terms.terms().len()
    }

    fn __repr__(&self) -> String {
        let (nx, nu) = self.terms.sizes();
        format!("Cost(nx={nx}, nu={nu}, {} terms)", self.terms.terms().len())
    }
}

/// What a [`PyModel`] shares among its copies: the Python model and the first error one of its
/// callables raised.
struct Shared {
    model: Py<Model>,
    failed: AtomicBool,
    error: Mutex<Option<PyErr>>,
}

/// A [`Model`] seen as the library's model (dynamics, running cost, terminal cost). The first
/// exception a callable raises (or a result of the wrong shape or kind) is kept for
/// [`PyModel::take_error`]; that call and every later one return NaN without calling Python, so
/// that the solver stops at once. Copies share the model and the kept error.
#[derive(Clone)]
pub struct PyModel {
    shared: Arc<Shared>,
}

impl PyModel {
    /// The model `model`, with no error kept.
    pub fn new(model: Py<Model>) -> Self {
        PyModel {
            shared: Arc::new(Shared {
                model,
                failed: AtomicBool::new(false),
                error: Mutex::new(None),
            }),
        }
    }

    /// The Python model.
    pub fn model(&self) -> &Model {
        self.shared.model.get()
    }

    /// Whether a callable has failed since the last [`PyModel::take_error`].
    pub fn failed(&self) -> bool {
        self.shared.failed.load(Ordering::Relaxed)
    }

    /// The first error since the last call, which clears it: raise it instead of the result of
    /// the computation that ran into it.
    pub fn take_error(&self) -> Option<PyErr> {
        let e = self.lock().take();
        self.shared.failed.store(false, Ordering::Relaxed);
        e
    }

    /// `result`, unless a callable failed on the way: then that callable's error.
    pub fn or_error<T>(&self, result: T) -> PyResult<T> {
        match self.take_error() {
            Some(e) => Err(e),
            None => Ok(result),
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Option<PyErr>> {
        self.shared.error.lock().unwrap_or_else(|p| p.into_inner())
    }

    fn keep(&self, e: PyErr) {
        let mut slot = self.lock();
        if slot.is_none() {
            *slot = Some(e);
        }
        self.shared.failed.store(true, Ordering::Relaxed);
    }

    /// Call `f` with the vectors `args` as numpy arrays and convert its result with `convert`;
    /// `None` (the error kept) if a callable failed before or fails now. An exception raised by
    /// `f` is kept unchanged (with a note naming `name` where Python takes notes); a result
    /// `convert` refuses is kept as its error.
    fn call<T>(
        &self,
        f: &Py<PyAny>,
        name: &str,
        args: &[&VectorOf<Dyn>],
        convert: impl FnOnce(&Bound<'_, PyAny>) -> PyResult<T>,
    ) -> Option<T> {
        self.call_with(
            f,
            name,
            |py| PyTuple::new(py, args.iter().map(|v| PyArray1::from_slice(py, v.as_slice()))),
            convert,
        )
    }

    /// [`PyModel::call`] with the arguments built by `args`.
    fn call_with<T>(
        &self,
        f: &Py<PyAny>,
        name: &str,
        args: impl for<'py> FnOnce(Python<'py>) -> PyResult<Bound<'py, PyTuple>>,
        convert: impl FnOnce(&Bound<'_, PyAny>) -> PyResult<T>,
    ) -> Option<T> {
        if self.failed() {
            return None;
        }
        Python::attach(|py| {
            let out = match args(py).and_then(|a| f.bind(py).call1(a)) {
                Ok(out) => out,
                Err(e) => {
                    if let Ok(note) = e.value(py).getattr("add_note") {
                        let _ = note.call1((format!("raised by the model's {name}"),));
                    }
                    self.keep(e);
                    return None;
                }
            };
            match convert(&out) {
                Ok(v) => Some(v),
                Err(e) => {
                    self.keep(e);
                    None
                }
            }
        })
    }

    fn scalar(&self, f: &Py<PyAny>, name: &str, args: &[&VectorOf<Dyn>]) -> f64 {
        self.call(f, name, args, |v| {
            v.extract::<f64>().map_err(|_| {
                PyTypeError::new_err(format!("{name}: must return a float, got {}", type_name(v)))
            })
        })
        .unwrap_or(f64::NAN)
    }
}

fn type_name(v: &Bound<'_, PyAny>) -> String {
    v.get_type()
        .name()
        .map(|n| n.to_string())
        .unwrap_or_else(|_| "object".into())
}

/// The `k`-th of the `names.len()` arrays of the tuple `out` that the callable `callable`
/// returned, each of its shape in `shapes`, as row-major numbers (non-finite entries kept: the
/// solvers refuse them).
fn arrays_of(
    out: &Bound<'_, PyAny>,
    callable: &str,
    names: &[&str],
    shapes: &[&[usize]],
) -> PyResult<Vec<Vec<f64>>> {
    let items: Vec<Bound<'_, PyAny>> = match out.cast::<PyTuple>() {
        Ok(t) => t.iter().collect(),
        Err(_) => match out.extract::<Vec<Bound<'_, PyAny>>>() {
            Ok(v) if !out.hasattr("shape").unwrap_or(false) => v,
            _ => vec![],
        },
    };
    if items.len() != names.len() {
        return Err(PyTypeError::new_err(format!(
            "{callable}: must return a tuple ({}), got {}",
            names.join(", "),
            type_name(out)
        )));
    }
    items
        .iter()
        .zip(names)
        .zip(shapes)
        .map(|((v, n), s)| array_unchecked(v, &format!("{callable}: {n}"), s))
        .collect()
}

/// A row-major `rows x columns` matrix of runtime size.
fn matrix(rows: usize, columns: usize, v: &[f64]) -> MatrixOf<Dyn, Dyn> {
    MatrixOf::<Dyn, Dyn>::from_row_slice(rows, columns, v)
}

/// `out.fx`, `out.fu` from the row-major `(fx, fu)` a Jacobians callable returned, or NaN
/// (the solver stops) when it failed.
fn set_jacobians(out: &mut Linearization<Dyn, Dyn>, nx: usize, nu: usize, parts: Option<(&[f64], &[f64])>) {
    match parts {
        Some((fx, fu)) => {
            out.fx = matrix(nx, nx, fx);
            out.fu = matrix(nx, nu, fu);
        }
        None => {
            out.fx = MatrixOf::<Dyn, Dyn>::from_element(nx, nx, f64::NAN);
            out.fu = MatrixOf::<Dyn, Dyn>::from_element(nx, nu, f64::NAN);
        }
    }
}

impl Dynamics<Dyn, Dyn> for PyModel {
    fn dims(&self) -> (Dyn, Dyn) {
        let m = self.model();
        (Dyn(m.nx), Dyn(m.nu))
    }

    fn step(&self, x: &VectorOf<Dyn>, u: &VectorOf<Dyn>) -> VectorOf<Dyn> {
        let nx = self.model().nx;
        self.call(&self.model().step, "step(x, u)", &[x, u], |v| {
            array_unchecked(v, "step(x, u)", &[nx])
        })
        .map(VectorOf::<Dyn>::from_vec)
        .unwrap_or_else(|| VectorOf::<Dyn>::from_element(nx, f64::NAN))
    }

    fn linearize(&self, x: &VectorOf<Dyn>, u: &VectorOf<Dyn>) -> Linearization<Dyn, Dyn> {
        let m = self.model();
        if !m.has_jacobians_given() {
            return fd::jacobians(self, x, u);
        }
        let mut out = Linearization::zeros(Dyn(m.nx), Dyn(m.nu));
        out.next = self.step(x, u);
        self.jacobians_into(x, u, &mut out);
        out
    }

    /// With a `jacobians` callable, that callable alone: DDP's backward pass reads `f_x, f_u`
    /// only, so the step (a Python call, for a MuJoCo model `frame_skip` physics steps) is
    /// skipped there. With `jacobians_all` alone, that callable for one stage.
    fn jacobians_into(&self, x: &VectorOf<Dyn>, u: &VectorOf<Dyn>, out: &mut Linearization<Dyn, Dyn>) {
        let m = self.model();
        let Some(jacobians) = &m.jacobians else {
            if m.jacobians_all.is_some() {
                return self.jacobians_all_into(
                    std::slice::from_ref(x),
                    std::slice::from_ref(u),
                    std::slice::from_mut(out),
                );
            }
            return self.linearize_into(x, u, out);
        };
        let (nx, nu) = (m.nx, m.nu);
        let parts = self.call(jacobians, "jacobians(x, u)", &[x, u], |v| {
            arrays_of(v, "jacobians(x, u)", &["fx", "fu"], &[&[nx, nx], &[nx, nu]])
        });
        set_jacobians(out, nx, nu, parts.as_ref().map(|p| (&p[0][..], &p[1][..])));
    }

    /// With a `jacobians_all` callable, one call for every stage (NaN Jacobians at every stage
    /// when it fails); else stage by stage.
    fn jacobians_all_into(
        &self,
        xs: &[VectorOf<Dyn>],
        us: &[VectorOf<Dyn>],
        out: &mut [Linearization<Dyn, Dyn>],
    ) {
        let m = self.model();
        let Some(all) = &m.jacobians_all else {
            for ((x, u), l) in xs.iter().zip(us).zip(out.iter_mut()) {
                self.jacobians_into(x, u, l);
            }
            return;
        };
        let (nx, nu, t) = (m.nx, m.nu, out.len());
        let name = "jacobians_all(xs, us)";
        let parts = self.call_with(
            all,
            name,
            |py| PyTuple::new(py, [rows_dyn(py, &xs[..t], nx), rows_dyn(py, &us[..t], nu)]),
            |v| arrays_of(v, name, &["fxs", "fus"], &[&[t, nx, nx], &[t, nx, nu]]),
        );
        for (i, l) in out.iter_mut().enumerate() {
            let stage = parts.as_ref().map(|p| {
                (
                    &p[0][i * nx * nx..(i + 1) * nx * nx],
                    &p[1][i * nx * nu..(i + 1) * nx * nu],
                )
            });
            set_jacobians(l, nx, nu, stage);
        }
    }
}

impl RunningCost<Dyn, Dyn> for PyModel {
    fn cost(&self, x: &VectorOf<Dyn>, u: &VectorOf<Dyn>) -> f64 {
        match &self.model().terms {
            Some(t) => RunningCost::<Dyn, Dyn>::cost(t, x, u),
            None => self.scalar(&self.model().cost, "cost(x, u)", &[x, u]),
        }
    }

    /// A declarative cost writes into the solver's workspace, allocating nothing.
    fn quadratize_into(&self, x: &VectorOf<Dyn>, u: &VectorOf<Dyn>, out: &mut CostQuadratic<Dyn, Dyn>) {
        match &self.model().terms {
            Some(t) => RunningCost::<Dyn, Dyn>::quadratize_into(t, x, u, out),
            None => *out = RunningCost::<Dyn, Dyn>::quadratize(self, x, u),
        }
    }

    fn quadratize(&self, x: &VectorOf<Dyn>, u: &VectorOf<Dyn>) -> CostQuadratic<Dyn, Dyn> {
        let m = self.model();
        if let Some(t) = &m.terms {
            return RunningCost::<Dyn, Dyn>::quadratize(t, x, u);
        }
        let Some(derivatives) = &m.cost_derivatives else {
            return fd::cost_quadratic(self, x, u);
        };
        let (nx, nu) = (m.nx, m.nu);
        let l = RunningCost::cost(self, x, u);
        let parts = self.call(derivatives, "cost_derivatives(x, u)", &[x, u], |v| {
            arrays_of(
                v,
                "cost_derivatives(x, u)",
                &["lx", "lu", "lxx", "luu", "lux"],
                &[&[nx], &[nu], &[nx, nx], &[nu, nu], &[nu, nx]],
            )
        });
        let mut q = CostQuadratic::zeros(Dyn(nx), Dyn(nu));
        q.l = l;
        match parts {
            Some(p) => {
                q.lx = VectorOf::<Dyn>::from_column_slice(&p[0]);
                q.lu = VectorOf::<Dyn>::from_column_slice(&p[1]);
                q.lxx = matrix(nx, nx, &p[2]);
                q.luu = matrix(nu, nu, &p[3]);
                q.lux = matrix(nu, nx, &p[4]);
            }
            None => {
                q.l = f64::NAN;
                q.lx.fill(f64::NAN);
                q.lxx.fill(f64::NAN);
            }
        }
        q
    }
}

impl TerminalCost<Dyn> for PyModel {
    fn cost(&self, x: &VectorOf<Dyn>) -> f64 {
        match &self.model().terminal {
            Some(f) => self.scalar(f, "terminal(x)", &[x]),
            None => 0.0,
        }
    }
}

/// Differential dynamic programming (paper appendix, eqs. 9-14) on a :class:`Model` from
/// ``x0`` (shape ``(nx,)``), warm-started from ``controls`` (shape ``(T, nu)``): full DDP when
/// ``second_order``, iLQR otherwise, at most ``max_iterations`` iterations. Returns a dict with
/// ``states`` ``(T + 1, nx)``, ``controls`` ``(T, nu)``, ``gains`` ``(T, nu, nx)`` (the feedback
/// ``K`` of eq. 12), ``cost``, ``initial_cost``, ``iterations`` and ``stop``.
#[pyfunction]
#[pyo3(signature = (model, x0, controls, *, max_iterations=100, second_order=false, tolerance=1e-10))]
pub fn ddp<'py>(
    py: Python<'py>,
    model: &Bound<'py, Model>,
    x0: &Bound<'py, PyAny>,
    controls: &Bound<'py, PyAny>,
    max_iterations: usize,
    second_order: bool,
    tolerance: f64,
) -> PyResult<Bound<'py, PyDict>> {
    let pm = PyModel::new(model.clone().unbind());
    let (nx, nu) = (pm.model().nx, pm.model().nu);
    let x0 = vector_dyn(x0, "x0", nx)?;
    let us = array_rows(controls, "controls", nu, 1..=MAX_HORIZON, "T")?;
    let horizon = us.len();
    let options = DdpOptions {
        second_order,
        max_iterations,
        tolerance,
        ..DdpOptions::default()
    };
    let mut solver = Ddp::with_dims(Dyn(nx), Dyn(nu), horizon, options).py()?;
    let result = solver.solve(&pm, &pm, &pm, &x0, WarmStart::Controls(&us));
    let s = pm.or_error(result)?.py()?;
    let d = PyDict::new(py);
    let gains = Array3::from_shape_fn((horizon, nu, nx), |(t, i, j)| solver.gains()[t][(i, j)]);
    d.set_item("states", rows_dyn(py, solver.states(), nx))?;
    d.set_item("controls", rows_dyn(py, solver.controls(), nu))?;
    d.set_item("gains", gains.into_pyarray(py))?;
    d.set_item("cost", s.cost)?;
    d.set_item("initial_cost", s.initial_cost)?;
    d.set_item("iterations", s.iterations)?;
    d.set_item(
        "stop",
        serde_json::to_value(s.stop)
            .ok()
            .and_then(|v| v.as_str().map(str::to_owned)),
    )?;
    Ok(d)
}
