//! The paper's systems: the planar hopper of §VII-B and the 2D problem of §VII-A.

use crate::convert::{
    Array1F, Linearized, OrPyErr, array_unchecked, array1, array2, from_json, to_python, value_error, vector,
    with_settings,
};
use ihmpc::model::{Dynamics, RunningCost, Vector};
use ihmpc_paper::experiments::hopper_trials;
use ihmpc_paper::plot::hopper::render_frame;
use ihmpc_paper::systems::hopper::{self as hop, HopperConfig, HopperCost, NU, NX};
use ihmpc_paper::systems::point2d;
use numpy::ndarray::Array3;
use numpy::{IntoPyArray, PyArray1, PyArray3};
use pyo3::prelude::*;
use pyo3::types::PyDict;

/// The planar hopper of the paper (§VII-B, Table I): three capsules (foot, lower leg, upper
/// leg) joined by two actuated hinges, with smoothed stochastic-LCP ground contact.
///
/// State (10): ``x, z`` of the centre of the foot's lower end sphere (m), the absolute foot
/// angle ``theta0``, the ankle and knee hinge angles ``theta1, theta2`` (rad), and their five
/// rates. Controls (2): the ankle and knee torques (N m). ``describe()`` gives every
/// coordinate's meaning.
///
/// ``Hopper(config=None, *, contact=True, **settings)``: the plant of ``ihmpc hopper run``
/// (10 substeps of 2 ms per 20 ms step, torques limited to 200 N m). ``config`` is a TOML
/// model file (``--plant-config``); ``settings`` are the fields of that file, for example
/// ``top_length=0.8`` (the model-error plant of §VII-C) or ``torque_limit="unlimited"`` (the
/// paper's unbounded torques); an unknown key is a ``ValueError``. ``contact=False`` removes
/// the ground (ballistic flight, ``ihmpc hopper step --no-contact``).
#[pyclass(module = "ihmpc._ihmpc", frozen)]
#[derive(Clone)]
pub struct Hopper {
    pub(crate) inner: hop::Hopper,
}

impl Hopper {
    /// The model (§VII-B) from a configuration.
    pub fn from_config(config: HopperConfig) -> PyResult<Self> {
        Ok(Hopper {
            inner: hop::Hopper::new(config).py()?,
        })
    }
}

/// The state argument `x` of the hopper (10 finite numbers).
pub fn state(x: &Bound<'_, PyAny>) -> PyResult<Vector<NX>> {
    vector::<NX>(x, "x")
}

/// The control argument `u` of the hopper (2 finite numbers).
pub fn control(u: &Bound<'_, PyAny>) -> PyResult<Vector<NU>> {
    vector::<NU>(u, "u")
}

#[pymethods]
impl Hopper {
    #[new]
    #[pyo3(signature = (config=None, *, contact=true, **settings))]
    fn new(
        config: Option<std::path::PathBuf>,
        contact: bool,
        settings: Option<&Bound<'_, PyDict>>,
    ) -> PyResult<Self> {
        let base = match &config {
            Some(p) => HopperConfig::from_file(p).py()?,
            None => HopperConfig::default(),
        };
        let cfg: HopperConfig = with_settings(&base, settings, "Hopper")?;
        let mut h = Self::from_config(cfg)?;
        if !contact {
            h.inner = h.inner.without_contact();
        }
        Ok(h)
    }

    /// State dimension (10: the hopper's state layout, §VII-B).
    #[classattr]
    fn nx() -> usize {
        NX
    }

    /// Control dimension (2: the ankle and knee torques, §VII-B).
    #[classattr]
    fn nu() -> usize {
        NU
    }

    /// Control time step ``h`` (s; the paper: 0.02).
    #[getter]
    fn time_step(&self) -> f64 {
        self.inner.time_step()
    }

    /// Whether the ground contact of §VII-B is simulated (``contact=False`` removes it).
    #[getter]
    fn contact(&self) -> bool {
        self.inner.has_contact()
    }

    /// The hinge torque limit (N m), or ``None`` when unlimited (the paper's §VII-B hopper).
    #[getter]
    fn torque_limit(&self) -> Option<f64> {
        self.inner.config().torque_limit.value()
    }

    /// The model's settings (the fields of the TOML model file: Table I's segments, §VII-B's
    /// contact and time step) as a dict.
    fn config<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        to_python(py, self.inner.config())
    }

    /// The full model, the same dict as ``ihmpc hopper model --json``: segments (Table I),
    /// contact (§VII-B's stochastic LCP), time stepping, torque limit, state and control
    /// layouts.
    fn describe<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        from_json(py, &self.inner.describe())
    }

    /// One control step ``x' = f(x, u)`` (eq. 1): the next state (10,).
    fn step<'py>(
        &self,
        py: Python<'py>,
        x: &Bound<'py, PyAny>,
        u: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let (x, u) = (state(x)?, control(u)?);
        Ok(array1(py, &self.inner.step(&x, &u)))
    }

    /// The step and its exact first derivatives (the linearisation the DDP of the appendix
    /// uses, eq. 11): ``(next, fx, fu)`` of shapes (10,), (10, 10), (10, 2). A torque beyond
    /// the limit is clamped, so its column of ``fu`` is zero.
    fn jacobians<'py>(
        &self,
        py: Python<'py>,
        x: &Bound<'py, PyAny>,
        u: &Bound<'py, PyAny>,
    ) -> PyResult<Linearized<'py>> {
        let (x, u) = (state(x)?, control(u)?);
        let lin = self.inner.linearize(&x, &u);
        Ok((array1(py, &lin.next), array2(py, &lin.fx), array2(py, &lin.fu)))
    }

    /// Mechanical energy (J) of the §VII-B model: kinetic plus gravitational, plus the potential of the soft
    /// hinge limits if the model has them.
    fn energy(&self, x: &Bound<'_, PyAny>) -> PyResult<f64> {
        Ok(self.inner.energy(&state(x)?))
    }

    /// Centre of mass: ``(position (x, z), velocity (vx, vz))``, each of shape (2,); the task
    /// cost of §VII-B is written in these.
    fn com<'py>(&self, py: Python<'py>, x: &Bound<'py, PyAny>) -> PyResult<(Array1F<'py>, Array1F<'py>)> {
        let (p, v) = self.inner.com(&state(x)?);
        Ok((PyArray1::from_slice(py, &p), PyArray1::from_slice(py, &v)))
    }

    /// Height of the lowest capsule point above the ground plane of §VII-B (m; negative inside
    /// it).
    fn clearance(&self, x: &Bound<'_, PyAny>) -> PyResult<f64> {
        Ok(self.inner.clearance(&state(x)?))
    }

    /// Refuse a state the plant (§VII-B) does not take: a coordinate not finite, or a capsule more
    /// than 2 cm inside the ground (``ValueError`` naming ``x``).
    fn check_state(&self, x: &Bound<'_, PyAny>) -> PyResult<()> {
        let x = state(x)?;
        self.inner.check_state(&x, "x").py()
    }

    /// Whether a state counts as diverged in the closed-loop experiments (§VII-B, §VII-C): a coordinate not
    /// finite or a velocity beyond 1000 m/s or rad/s.
    #[staticmethod]
    fn diverged(x: &Bound<'_, PyAny>) -> PyResult<bool> {
        let v = array_unchecked(x, "x", &[NX])?;
        Ok(hopper_trials::diverged(&Vector::<NX>::from_column_slice(&v)))
    }

    /// One step (eq. 1) with what it did, the same dict as a line of ``ihmpc hopper step --report``:
    /// ``next_state`` (10,), ``energy`` and ``next_energy`` (J), ``torque_work`` (J) of the
    /// applied hinge torques, ``in_contact``, and the ground ``impulses`` (N s, normal and
    /// tangential) on each of the six end spheres.
    fn step_report<'py>(
        &self,
        py: Python<'py>,
        x: &Bound<'py, PyAny>,
        u: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let (x, u) = (state(x)?, control(u)?);
        let report = self.inner.step_report(&x, &u);
        let out = from_json(py, &self.inner.report_json(&x, &u, &report))?;
        out.set_item("next_state", array1(py, &report.next))?;
        Ok(out)
    }

    /// The running cost of the hopping task (§VII-B) at ``(x, u)``:
    /// ``10 (vx_com - target_speed)^2 + 0.1 (z_com - 1)^2 + control_weight |u|^2`` (the paper:
    /// target speed 1 m/s, control weight 0.01).
    #[pyo3(signature = (x, u, *, target_speed=1.0, control_weight=0.01))]
    fn task_cost(
        &self,
        x: &Bound<'_, PyAny>,
        u: &Bound<'_, PyAny>,
        target_speed: f64,
        control_weight: f64,
    ) -> PyResult<f64> {
        let (x, u) = (state(x)?, control(u)?);
        for (name, v) in [("target_speed", target_speed), ("control_weight", control_weight)] {
            if !v.is_finite() {
                return Err(value_error(name, format!("must be finite, got {v}")));
            }
        }
        let cost = HopperCost {
            target_speed,
            w_control: control_weight,
            ..HopperCost::paper(&self.inner)
        };
        Ok(cost.cost(&x, &u))
    }

    /// The pose ``x`` drawn as a frame of the project's animations (``ihmpc hopper draw``):
    /// an array of shape (height, width, 3), uint8 RGB, the camera following the centre of
    /// mass, ``label`` in the top left corner.
    #[pyo3(signature = (x, *, width=480, height=480, label=""))]
    fn render<'py>(
        &self,
        py: Python<'py>,
        x: &Bound<'py, PyAny>,
        width: u32,
        height: u32,
        label: &str,
    ) -> PyResult<Bound<'py, PyArray3<u8>>> {
        let x = state(x)?;
        let rgb = render_frame(&self.inner, &x, label, width, height).py()?;
        let a = Array3::from_shape_vec((height as usize, width as usize, 3), rgb)
            .map_err(|e| value_error("render", e))?;
        Ok(a.into_pyarray(py))
    }

    fn __repr__(&self) -> String {
        let c = self.inner.config();
        let limit = match c.torque_limit.value() {
            Some(t) => format!("{t} N m"),
            None => "unlimited".into(),
        };
        format!(
            "Hopper(time_step={}, substeps={}, integrator={}, torque_limit={limit}, top_length={}, contact={})",
            c.time_step,
            c.substeps,
            format!("{:?}", c.integrator).to_lowercase(),
            self.inner.segments()[2].length,
            self.inner.has_contact()
        )
    }
}

/// The 2D problem of §VII-A: a weakly driven pendulum whose cost rewards staying on the unit
/// ring of the phase plane, ``x1' = x1 + h x2``, ``x2' = x2 + h (u - k sin x1)``,
/// ``l(x, u) = h [w (x1^2 + x2^2 - 1)^2 + (r/2) u^2]``.
///
/// ``Point2d(**settings)``: ``w``, ``r``, ``k``, ``h`` and the domain ``x_min``, ``x_max``,
/// ``u_min``, ``u_max`` (defaults: 1, 1, 0.5, 0.055, the box [-3, 3]^2, controls in
/// [-3, 3]); an unknown key is a ``ValueError``.
#[pyclass(module = "ihmpc._ihmpc", frozen)]
pub struct Point2d {
    inner: point2d::Point2d,
}

#[pymethods]
impl Point2d {
    #[new]
    #[pyo3(signature = (**settings))]
    fn new(settings: Option<&Bound<'_, PyDict>>) -> PyResult<Self> {
        let p: point2d::Point2d = with_settings(&point2d::Point2d::default(), settings, "Point2d")?;
        p.validate().py()?;
        Ok(Point2d { inner: p })
    }

    /// State dimension (2: position and velocity, §VII-A).
    #[classattr]
    fn nx() -> usize {
        2
    }

    /// Control dimension (1: the force, §VII-A).
    #[classattr]
    fn nu() -> usize {
        1
    }

    /// Time step ``h`` (s; §VII-A: 0.055).
    #[getter]
    fn time_step(&self) -> f64 {
        self.inner.h
    }

    /// The settings of the §VII-A problem as a dict.
    fn config<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        to_python(py, &self.inner)
    }

    /// One step ``x' = f(x, u)`` (explicit Euler, §VII-A): the next state (2,).
    fn step<'py>(
        &self,
        py: Python<'py>,
        x: &Bound<'py, PyAny>,
        u: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let (x, u) = (vector::<2>(x, "x")?, vector::<1>(u, "u")?);
        Ok(array1(py, &self.inner.step(&x, &u)))
    }

    /// The running cost ``l(x, u)`` of one step (§VII-A).
    fn cost(&self, x: &Bound<'_, PyAny>, u: &Bound<'_, PyAny>) -> PyResult<f64> {
        let (x, u) = (vector::<2>(x, "x")?, vector::<1>(u, "u")?);
        Ok(self.inner.cost(&x, &u))
    }

    /// The step and its derivatives (eq. 11): ``(next, fx, fu)`` of shapes (2,), (2, 2), (2, 1).
    fn jacobians<'py>(
        &self,
        py: Python<'py>,
        x: &Bound<'py, PyAny>,
        u: &Bound<'py, PyAny>,
    ) -> PyResult<Linearized<'py>> {
        let (x, u) = (vector::<2>(x, "x")?, vector::<1>(u, "u")?);
        let lin = self.inner.linearize(&x, &u);
        Ok((array1(py, &lin.next), array2(py, &lin.fx), array2(py, &lin.fu)))
    }

    fn __repr__(&self) -> String {
        let p = &self.inner;
        format!("Point2d(w={}, r={}, k={}, h={})", p.w, p.r, p.k, p.h)
    }
}
