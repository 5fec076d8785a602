//! Models defined in Python: state and control sizes given at run time, the dynamics and the
//! costs as Python callables, their derivatives by the library's central differences, solved
//! by the library's DDP (paper appendix, eqs. 9-14) through its runtime-sized path.

use crate::convert::{OrPyErr, array_of, value_error};
use ihmpc::ddp::{Ddp, DdpOptions, MAX_DIMENSION, MAX_HORIZON, WarmStart};
use ihmpc::model::{Dyn, Dynamics, RunningCost, TerminalCost, VectorOf};
use numpy::{PyArray1, PyArray2, PyArray3};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use std::sync::Mutex;

/// A model written in Python (paper eq. 1-2): ``step(x, u) -> x'`` (the dynamics),
/// ``cost(x, u) -> float`` (the running cost) and optionally ``terminal(x) -> float`` (the
/// terminal cost, zero when omitted), for states of ``nx`` and controls of ``nu`` entries.
/// Arrays are passed as 1-D float64 numpy arrays. Derivatives are taken by central
/// differences of these functions.
#[pyclass(frozen, module = "ihmpc._ihmpc")]
pub struct Model {
    nx: usize,
    nu: usize,
    step: Py<PyAny>,
    cost: Py<PyAny>,
    terminal: Option<Py<PyAny>>,
}

#[pymethods]
impl Model {
    #[new]
    #[pyo3(signature = (nx, nu, step, cost, terminal=None))]
    fn new(
        nx: usize,
        nu: usize,
        step: Bound<'_, PyAny>,
        cost: Bound<'_, PyAny>,
        terminal: Option<Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        for (name, n) in [("nx", nx), ("nu", nu)] {
            if n == 0 || n > MAX_DIMENSION {
                return Err(value_error(
                    name,
                    format!("must be between 1 and {MAX_DIMENSION}, got {n}"),
                ));
            }
        }
        for (name, f) in [
            ("step", Some(&step)),
            ("cost", Some(&cost)),
            ("terminal", terminal.as_ref()),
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
            terminal: terminal.map(Bound::unbind),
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
}

/// The Python callables seen as the library's model; the first exception a callable raises (or
/// a result of the wrong shape) is kept and re-raised after the solve, and the call itself
/// returns NaN so that the solver stops at once.
struct Callbacks<'a> {
    model: &'a Model,
    error: Mutex<Option<PyErr>>,
}

impl Callbacks<'_> {
    fn keep(&self, e: PyErr) {
        let mut slot = self.error.lock().unwrap_or_else(|p| p.into_inner());
        if slot.is_none() {
            *slot = Some(e);
        }
    }

    fn scalar(&self, f: &Py<PyAny>, name: &str, args: &[&VectorOf<Dyn>]) -> f64 {
        Python::attach(|py| {
            let arrays: Vec<_> = args
                .iter()
                .map(|v| PyArray1::from_slice(py, v.as_slice()))
                .collect();
            let out = match arrays.as_slice() {
                [x] => f.call1(py, (x,)),
                [x, u] => f.call1(py, (x, u)),
                _ => unreachable!("one or two arguments"),
            };
            match out.and_then(|v| v.extract::<f64>(py)) {
                Ok(v) => v,
                Err(e) => {
                    self.keep(value_error(name, format!("the callable failed: {e}")));
                    f64::NAN
                }
            }
        })
    }
}

impl Dynamics<Dyn, Dyn> for Callbacks<'_> {
    fn dims(&self) -> (Dyn, Dyn) {
        (Dyn(self.model.nx), Dyn(self.model.nu))
    }
    fn step(&self, x: &VectorOf<Dyn>, u: &VectorOf<Dyn>) -> VectorOf<Dyn> {
        let nx = self.model.nx;
        Python::attach(|py| {
            let (xa, ua) = (
                PyArray1::from_slice(py, x.as_slice()),
                PyArray1::from_slice(py, u.as_slice()),
            );
            let out = self
                .model
                .step
                .call1(py, (xa, ua))
                .and_then(|v| array_of(v.bind(py), "step(x, u)", &[nx]));
            match out {
                Ok(v) => VectorOf::<Dyn>::from_vec(v),
                Err(e) => {
                    self.keep(e);
                    VectorOf::<Dyn>::from_element(nx, f64::NAN)
                }
            }
        })
    }
}

impl RunningCost<Dyn, Dyn> for Callbacks<'_> {
    fn cost(&self, x: &VectorOf<Dyn>, u: &VectorOf<Dyn>) -> f64 {
        self.scalar(&self.model.cost, "cost", &[x, u])
    }
}

impl TerminalCost<Dyn> for Callbacks<'_> {
    fn cost(&self, x: &VectorOf<Dyn>) -> f64 {
        match &self.model.terminal {
            Some(f) => self.scalar(f, "terminal", &[x]),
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
    let m = model.get();
    let x0 = VectorOf::<Dyn>::from_vec(array_of(x0, "x0", &[m.nx])?);
    let shape: Vec<usize> = controls
        .getattr("shape")
        .and_then(|s| s.extract())
        .unwrap_or_default();
    let horizon = shape.first().copied().unwrap_or(0);
    if horizon == 0 || horizon > MAX_HORIZON {
        return Err(value_error(
            "controls",
            format!("expected shape (T, {}) with 1 <= T <= {MAX_HORIZON}", m.nu),
        ));
    }
    let flat = array_of(controls, "controls", &[horizon, m.nu])?;
    let us: Vec<VectorOf<Dyn>> = flat
        .chunks(m.nu)
        .map(VectorOf::<Dyn>::from_column_slice)
        .collect();
    let options = DdpOptions {
        second_order,
        max_iterations,
        tolerance,
        ..DdpOptions::default()
    };
    let mut solver = Ddp::with_dims(Dyn(m.nx), Dyn(m.nu), horizon, options).py()?;
    let cb = Callbacks {
        model: m,
        error: Mutex::new(None),
    };
    let result = solver.solve(&cb, &cb, &cb, &x0, WarmStart::Controls(&us));
    if let Some(e) = cb.error.into_inner().unwrap_or_else(|p| p.into_inner()) {
        return Err(e);
    }
    let s = result.py()?;
    let d = PyDict::new(py);
    let states: Vec<Vec<f64>> = solver.states().iter().map(|x| x.as_slice().to_vec()).collect();
    let controls: Vec<Vec<f64>> = solver.controls().iter().map(|u| u.as_slice().to_vec()).collect();
    let gains: Vec<Vec<Vec<f64>>> = solver
        .gains()
        .iter()
        .map(|k| k.row_iter().map(|r| r.iter().copied().collect()).collect())
        .collect();
    d.set_item("states", PyArray2::from_vec2(py, &states)?)?;
    d.set_item("controls", PyArray2::from_vec2(py, &controls)?)?;
    d.set_item("gains", PyArray3::from_vec3(py, &gains)?)?;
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
