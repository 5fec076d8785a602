//! The paper's hopper pipeline: the offline stage (limit cycle §III-B, value models §VI), the
//! IHMPC planner (§V) and the closed loop.

use crate::convert::{OrPyErr, array1, counts, floats, rows, stack, to_json, to_python, value_error, vector};
use crate::systems::{Hopper, control, state};
use ihmpc::controller::Ihmpc;
use ihmpc::model::{Const, RunningCost};
use ihmpc_paper::experiments::hopper::{GaitStage, ValueStage};
use ihmpc_paper::experiments::hopper_pipeline::{self as hp, PipelineConfig, SavedOffline};
use ihmpc_paper::experiments::hopper_trials::{self as trials, Controller, Criterion, MAX_RUN_STEPS, Push};
use ihmpc_paper::systems::hopper::{self as hop, HopperCost, NU, NX};
use numpy::{PyArray1, PyArray2, PyArray3};
use pyo3::exceptions::PyTypeError;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyString};
use std::path::PathBuf;
use std::time::Instant;

/// The result of the offline stage of the paper's hopper: the optimal hopping limit cycle
/// (§III-B, with the task's 1 m/s as a constraint on the gait's mean speed) and the quadratic
/// models of the infinite-horizon value function around it (§VI: least squares started from
/// the cyclic backward integration). Made by ``ihmpc.offline(settings)``; ``save(path)`` writes
/// it to a JSON file that ``Offline.load(path)`` reads back exactly.
#[pyclass(module = "ihmpc._ihmpc", frozen)]
pub struct Offline {
    pub(crate) config: PipelineConfig,
    pub(crate) gait: GaitStage,
    pub(crate) fit: ValueStage,
}

/// The pipeline settings from `None` (the defaults), a dict of settings, or the path of a JSON
/// file of settings (`ihmpc hopper --settings FILE`).
fn pipeline_config(settings: Option<&Bound<'_, PyAny>>) -> PyResult<PipelineConfig> {
    let config = match settings {
        None => PipelineConfig::default(),
        Some(s) if s.is_none() => PipelineConfig::default(),
        Some(s) if s.cast::<PyDict>().is_ok() => {
            PipelineConfig::from_json(&to_json(s, "settings")?.to_string()).py()?
        }
        Some(s) => {
            let path: PathBuf = s.extract().map_err(|_| {
                PyTypeError::new_err(
                    "settings: expected None, a dict of settings or the path of a JSON settings file",
                )
            })?;
            let text = ihmpc::io::read_to_string(&path).py()?;
            PipelineConfig::from_json(&text)
                .map_err(|e| match e {
                    ihmpc::error::Error::InvalidInput { reason, .. } => {
                        ihmpc::error::Error::invalid(format!("settings ({})", path.display()), reason)
                    }
                    other => other,
                })
                .py()?
        }
    };
    config.validate().py()?;
    Ok(config)
}

/// Run the offline stage of the paper's hopper (``ihmpc hopper``'s first two stages): the
/// optimal limit cycle (§III-B) and the value models around it (§VI).
///
/// ``settings``: ``None`` for the defaults, a dict with any subset of the fields of the
/// pipeline's settings (the JSON of ``ihmpc hopper --settings FILE``, for example
/// ``{"gait": {"target_speed": 1.0, "gait_speed": None}}`` for the paper's cost as written),
/// or the path of such a JSON file. Every setting is checked (a ``ValueError`` names the
/// field). Takes 10-40 s on defaults; the interpreter's other threads run meanwhile.
#[pyfunction]
#[pyo3(signature = (settings=None))]
pub fn offline(py: Python<'_>, settings: Option<&Bound<'_, PyAny>>) -> PyResult<Offline> {
    let config = pipeline_config(settings)?;
    let (gait, fit) = py.detach(|| hp::offline(&config.gait)).py()?;
    Ok(Offline { config, gait, fit })
}

impl Offline {
    /// The stages of a saved offline stage (the file of `ihmpc hopper offline --out FILE`).
    fn from_saved(saved: SavedOffline) -> PyResult<Self> {
        let config = saved.settings().clone();
        let (gait, fit) = saved.into_stages().py()?;
        Ok(Offline { config, gait, fit })
    }

    fn closed_loop_settings(&self, restart_every_step: bool) -> trials::Offline<'_> {
        trials::Offline {
            gait: &self.gait,
            value: &self.fit.value,
            restart_every_step,
        }
    }
}

#[pymethods]
impl Offline {
    /// Read an offline stage (cycle §III-B, value models §VI) written by ``save`` or by
    /// ``ihmpc hopper offline --out FILE`` (format ``ihmpc-hopper-offline-1``); a file of another
    /// format or version, or whose fields do not fit together, is refused naming the field.
    #[staticmethod]
    fn load(path: PathBuf) -> PyResult<Self> {
        let text = ihmpc::io::read_to_string(&path).py()?;
        let saved = SavedOffline::from_json(&text)
            .map_err(|e| match e {
                // The file as a whole (not JSON, or not of the format's fields): name the file.
                ihmpc::error::Error::InvalidInput { field, reason } if field == "offline" => {
                    ihmpc::error::Error::invalid(
                        path.display().to_string(),
                        format!("not a saved offline stage: {reason}"),
                    )
                }
                other => other,
            })
            .py()?;
        Self::from_saved(saved)
    }

    /// Write everything (settings, cycle of §III-B, value models of §VI, reports) to a JSON file, atomically:
    /// the file of ``ihmpc hopper offline --out FILE`` (``ihmpc hopper run --offline FILE`` takes it);
    /// ``Offline.load(path)`` reads it back to the last bit.
    fn save(&self, path: PathBuf) -> PyResult<()> {
        SavedOffline::new(&self.config, &self.gait, &self.fit)
            .save(&path)
            .py()
    }

    /// The complete pipeline settings (§VII-B's experiment) this stage was made with (defaults filled in), a dict
    /// that ``ihmpc.offline`` takes back.
    #[getter]
    fn settings<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        to_python(py, &self.config)
    }

    /// Number of control steps ``N`` of the cycle (the paper: 40).
    #[getter]
    fn steps(&self) -> usize {
        self.gait.cycle.len()
    }

    /// Control time step ``h`` (s; §VII-B: 0.02).
    #[getter]
    fn time_step(&self) -> f64 {
        self.gait.hopper.time_step()
    }

    /// Period of the cycle (§III-B), ``N h`` (s).
    #[getter]
    fn period(&self) -> f64 {
        self.gait.cycle.len() as f64 * self.gait.hopper.time_step()
    }

    /// Mean forward speed of the gait (§VII-B): the closing shift over the period (m/s).
    #[getter]
    fn speed(&self) -> f64 {
        self.gait.summary.mean_speed
    }

    /// The cycle's states ``x(1..N)`` (§III-B), shape (N, 10); the successor of the last is
    /// ``states[0] + shift``.
    #[getter]
    fn states<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        rows(py, &self.gait.cycle.states)
    }

    /// The cycle's controls ``u(1..N)`` (§III-B, N m), shape (N, 2).
    #[getter]
    fn controls<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        rows(py, &self.gait.cycle.controls)
    }

    /// The closing translation of the cycle (§III-B), shape (10,): one period moves the hopper by
    /// ``shift[0]`` metres.
    #[getter]
    fn shift<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        array1(py, &self.gait.cycle.shift)
    }

    /// Target speed ``v*`` of the task cost of §VII-B (m/s; calibrated so that the gait hops at the
    /// settings' ``gait.gait_speed`` unless ``gait.target_speed`` is fixed).
    #[getter]
    fn target_speed(&self) -> f64 {
        self.gait.cost.target_speed
    }

    /// Whether the speed calibration (§VII-B's 1 m/s as a constraint) reached the requested gait speed (``None``: none asked).
    #[getter]
    fn speed_calibrated(&self) -> Option<bool> {
        self.gait.speed_calibrated
    }

    /// Average cost per step ``c`` of the cycle (§VI-A).
    #[getter]
    fn average_cost(&self) -> f64 {
        self.gait.cycle.average_cost
    }

    /// Summary numbers of the gait of §VII-B (speed, cost, contact and flight steps, torques, angle
    /// ranges, ...) as a dict.
    #[getter]
    fn summary<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        to_python(py, &self.gait.summary)
    }

    /// Wall-clock seconds of the stages (§III-B, §VI): ``{"cycle": ..., "backward": ..., "least_squares": ...}``.
    #[getter]
    fn seconds<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        d.set_item("cycle", self.gait.seconds)?;
        d.set_item("backward", self.fit.backward_seconds)?;
        d.set_item("least_squares", self.fit.least_squares_seconds)?;
        Ok(d)
    }

    /// The value models of §VI around the cycle, a dict of arrays: ``v`` (N,) constant terms,
    /// ``vx`` (N, 10) gradients, ``vxx`` (N, 10, 10) Hessians, ``gains`` (N, 2, 10) the
    /// feedback gains of the locally-linear policy (Fig. 3B), ``average_cost``, and the two
    /// fits' reports ``backward`` and ``least_squares``.
    #[getter]
    fn value<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let v = &self.fit.value;
        let d = PyDict::new(py);
        d.set_item("v", floats(py, &v.v))?;
        d.set_item("vx", rows(py, &v.vx))?;
        d.set_item("vxx", stack(py, &v.vxx))?;
        d.set_item("gains", stack(py, &v.gains))?;
        d.set_item("average_cost", v.average_cost)?;
        d.set_item("backward", to_python(py, &self.fit.backward)?)?;
        d.set_item("least_squares", to_python(py, &self.fit.least_squares)?)?;
        Ok(d)
    }

    /// The planners' model of the cycle (the paper's §VII-B hopper in 3 substeps per step).
    fn model(&self) -> Hopper {
        Hopper {
            inner: self.gait.hopper.clone(),
        }
    }

    /// The plant of the closed-loop experiments (§VII-B, §VII-C): the planners' model with the settings'
    /// ``plant`` time stepping (10 substeps by default, the plant of ``ihmpc hopper run``).
    fn plant(&self) -> PyResult<Hopper> {
        Ok(Hopper {
            inner: self.config.plant.plant(self.gait.hopper.config()).py()?,
        })
    }

    /// The task's running cost at ``(x, u)`` with the calibrated target speed (§VII-B).
    fn cost(&self, x: &Bound<'_, PyAny>, u: &Bound<'_, PyAny>) -> PyResult<f64> {
        Ok(self.gait.cost.cost(&state(x)?, &control(u)?))
    }

    /// The control of the cycle's locally-linear feedback policy at ``x`` (Fig. 3B): the gains
    /// of the nearest cycle point, ``u(i) + K(i) (x - x(i))``.
    fn linear_feedback<'py>(
        &self,
        py: Python<'py>,
        x: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let v = &self.fit.value;
        Ok(array1(py, &v.linear_feedback(&state(x)?, &v.default_weights())))
    }

    /// Index of the cycle point nearest to ``x`` (the terminal cost's choice, §V) (each coordinate in units of its spread over
    /// the cycle, the horizontal position ignored, angles modulo a turn).
    fn nearest(&self, x: &Bound<'_, PyAny>) -> PyResult<usize> {
        let v = &self.fit.value;
        Ok(v.nearest(&state(x)?, &v.default_weights()))
    }

    fn __repr__(&self) -> String {
        format!(
            "Offline(steps={}, period={:.3} s, speed={:.4} m/s, target_speed={:.4}, average_cost={:.4})",
            self.gait.cycle.len(),
            self.period(),
            self.gait.summary.mean_speed,
            self.gait.cost.target_speed,
            self.gait.cycle.average_cost
        )
    }
}

fn parse_controller(name: &str) -> PyResult<Controller> {
    match name {
        "ihmpc" => Ok(Controller::Ihmpc),
        "mpc" => Ok(Controller::Mpc),
        other => Err(value_error(
            "controller",
            format!("must be \"ihmpc\" or \"mpc\", got {other:?}"),
        )),
    }
}

/// The receding-horizon planner of the paper's hopper (§V), with the planner contract of
/// MuJoCo MPC: ``plan(x)`` is one warm-started improvement of the plan from the state ``x``,
/// ``action(x)`` the current policy's control (the first planned control plus its feedback,
/// eq. 14b).
///
/// ``Planner(offline, horizon=None, controller="ihmpc", restart_every_step=None)``: IHMPC,
/// whose terminal cost is the value model of the nearest cycle point (§V), or ``"mpc"``, plain
/// finite-horizon MPC with no terminal cost (§IV). The settings are those of the experiments
/// (iLQR, one iteration per step, no wall-clock budget, torques bounded by the model's limit);
/// ``horizon`` and ``restart_every_step`` default to the offline stage's settings (10, true).
#[pyclass(module = "ihmpc._ihmpc")]
pub struct Planner {
    offline: Py<Offline>,
    inner: Ihmpc<hop::Hopper, HopperCost, Const<NX>, Const<NU>>,
    controller: Controller,
    horizon: usize,
    restart_every_step: bool,
}

#[pymethods]
impl Planner {
    #[new]
    #[pyo3(signature = (offline, horizon=None, controller="ihmpc", restart_every_step=None))]
    fn new(
        offline: Bound<'_, Offline>,
        horizon: Option<usize>,
        controller: &str,
        restart_every_step: Option<bool>,
    ) -> PyResult<Self> {
        let off = offline.get();
        let controller = parse_controller(controller)?;
        let horizon = horizon.unwrap_or(off.config.horizon);
        let max = ihmpc::ddp::MAX_HORIZON;
        if horizon == 0 || horizon > max {
            return Err(value_error(
                "horizon",
                format!("must be between 1 and {max} steps, got {horizon}"),
            ));
        }
        let restart = restart_every_step.unwrap_or(off.config.restart_every_step);
        let inner = off
            .closed_loop_settings(restart)
            .planner(controller, horizon)
            .py()?;
        Ok(Planner {
            offline: offline.unbind(),
            inner,
            controller,
            horizon,
            restart_every_step: restart,
        })
    }

    /// Planning horizon (steps; §VII-B: 10).
    #[getter]
    fn horizon(&self) -> usize {
        self.horizon
    }

    /// ``"ihmpc"`` (§V) or ``"mpc"`` (§IV).
    #[getter]
    fn controller(&self) -> &'static str {
        match self.controller {
            Controller::Ihmpc => "ihmpc",
            Controller::Mpc => "mpc",
        }
    }

    /// Whether every plan (§V) starts from the cheapest of the shifted plan and two guesses from the
    /// cycle (``false``: the paper's shift-only warm start).
    #[getter]
    fn restart_every_step(&self) -> bool {
        self.restart_every_step
    }

    /// The offline stage (§III-B, §VI) the planner was made from.
    #[getter]
    fn offline(&self, py: Python<'_>) -> Py<Offline> {
        self.offline.clone_ref(py)
    }

    /// One planning call from the state ``x`` (§V): a warm-started DDP improvement of the plan.
    /// Returns the plan's statistics: ``cost`` (eq. 2 with the terminal value), ``initial_cost``,
    /// ``iterations``, ``accepted``, ``mu`` (regularisation), ``last_alpha`` (line-search step),
    /// ``expected_reduction``, ``stop`` (the stop reason) and ``stop_meaning``, ``phase`` (the
    /// cycle point nearest to the plan's end) and ``plan_seconds`` (wall clock). A failed call
    /// raises and keeps the previous plan.
    fn plan<'py>(&mut self, py: Python<'py>, x: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyAny>> {
        let x = state(x)?;
        let clock = Instant::now();
        let summary = self.inner.plan(&x).py()?;
        let seconds = clock.elapsed().as_secs_f64();
        let d = to_python(py, &summary)?;
        d.set_item("stop_meaning", summary.stop.describe())?;
        d.set_item("phase", self.inner.phase())?;
        d.set_item("plan_seconds", seconds)?;
        Ok(d)
    }

    /// The current policy's control at ``x`` (N m, shape (2,)): ``u(1) + K(1) (x - x(1))``,
    /// within the torque limit.
    fn action<'py>(&self, py: Python<'py>, x: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyArray1<f64>>> {
        Ok(array1(py, &self.inner.action(&state(x)?)))
    }

    /// Forget the warm start (§IV): the next plan starts cold, from the cycle.
    fn reset(&mut self) {
        self.inner.reset();
    }

    /// The current plan's states (§V), shape (horizon + 1, 10).
    #[getter]
    fn plan_states<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        rows(py, self.inner.workspace().states())
    }

    /// The current plan's controls (§V), shape (horizon, 2).
    #[getter]
    fn plan_controls<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        rows(py, self.inner.workspace().controls())
    }

    /// The current plan's feedback gains ``K`` (eq. 12), shape (horizon, 2, 10).
    #[getter]
    fn plan_gains<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray3<f64>> {
        stack(py, self.inner.workspace().gains())
    }

    fn __repr__(&self) -> String {
        format!(
            "Planner(controller={:?}, horizon={}, restart_every_step={})",
            self.controller(),
            self.horizon,
            self.restart_every_step
        )
    }
}

/// The pushes argument: `(step, dvx, dvz)` entries.
fn pushes_of(obj: Option<&Bound<'_, PyAny>>) -> PyResult<Vec<Push>> {
    let Some(obj) = obj.filter(|o| !o.is_none()) else {
        return Ok(vec![]);
    };
    if obj.is_instance_of::<PyString>() {
        return Err(PyTypeError::new_err(
            "pushes: expected a list of (step, dvx, dvz)",
        ));
    }
    let mut out = Vec::new();
    for (i, p) in obj.try_iter()?.enumerate() {
        let name = format!("pushes[{i}]");
        let (step, dvx, dvz): (usize, f64, f64) = p?.extract().map_err(|_| {
            PyTypeError::new_err(format!(
                "{name}: expected (step, dvx, dvz): a step number and a velocity change in m/s"
            ))
        })?;
        if !(dvx.is_finite() && dvz.is_finite()) {
            return Err(value_error(&name, "the velocity change must be finite"));
        }
        out.push(Push { step, dv: [dvx, dvz] });
    }
    if out.len() > MAX_RUN_STEPS {
        return Err(value_error("pushes", format!("at most {MAX_RUN_STEPS} pushes")));
    }
    Ok(out)
}

/// The closed loop of MPC (§V) around ``planner``: at every control step one planning call from
/// the measured state, the policy's control, one step of ``plant`` (a ``Hopper``, possibly
/// another model than the planner's: the model error of §VII-C). The same loop as
/// ``ihmpc hopper run`` and the experiments, so the same planner, plant and start give the
/// same trajectory.
///
/// ``pushes``: ``(step, dvx, dvz)`` entries, the centre-of-mass velocity jumping by
/// ``(dvx, dvz)`` m/s before that step. A state that turns non-finite or a velocity beyond
/// 1000 ends the run. The planner continues from its current warm start (a new planner starts
/// cold).
///
/// Returns a dict: ``states`` (T + 1, 10), ``controls`` (T, 2), ``plan_seconds`` (T,),
/// ``iterations`` (T,), ``failed_plans``, ``diverged_at`` (``None`` or the step),
/// ``disturbed_at`` (the steps a push acted at), and ``outcome``, the run judged as in the
/// experiments (``success`` when it hops at the cycle's speed over the last two periods, mean
/// speed, heights, costs, planning times; the ``outcome.json`` of ``ihmpc hopper run``).
#[pyfunction]
#[pyo3(signature = (planner, plant, start, steps, *, pushes=None))]
pub fn closed_loop<'py>(
    py: Python<'py>,
    planner: &Bound<'py, Planner>,
    plant: &Bound<'py, Hopper>,
    start: &Bound<'py, PyAny>,
    steps: usize,
    pushes: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyDict>> {
    let start = vector::<NX>(start, "start")?;
    if steps == 0 || steps > MAX_RUN_STEPS {
        return Err(value_error(
            "steps",
            format!("must be between 1 and {MAX_RUN_STEPS}, got {steps}"),
        ));
    }
    let pushes = pushes_of(pushes)?;
    let plant = plant.get().inner.clone();
    plant.check_state(&start, "start").py()?;
    let mut guard = planner.borrow_mut();
    let offline = guard.offline.clone_ref(py);
    let off = offline.bind(py).get();
    let model_step = off.gait.hopper.time_step();
    if (plant.time_step() - model_step).abs() > 1e-15 {
        return Err(value_error(
            "plant",
            format!(
                "time_step {} differs from the planner's {model_step}",
                plant.time_step()
            ),
        ));
    }
    let inner = &mut guard.inner;
    let (run, outcome) = py
        .detach(|| {
            let run = trials::simulate(inner, &plant, &start, steps, &pushes)?;
            let cost = HopperCost {
                hopper: plant.clone(),
                ..off.gait.cost.clone()
            };
            let outcome = trials::judge(
                &plant,
                &cost,
                &off.fit.value,
                &run,
                &Criterion::for_gait(&off.gait),
            );
            Ok::<_, ihmpc::error::Error>((run, outcome))
        })
        .py()?;
    let d = PyDict::new(py);
    d.set_item("states", rows(py, &run.states))?;
    d.set_item("controls", rows(py, &run.controls))?;
    d.set_item("plan_seconds", floats(py, &run.plan_seconds))?;
    d.set_item("iterations", counts(py, &run.iterations))?;
    d.set_item("failed_plans", run.failed_plans)?;
    d.set_item("diverged_at", run.diverged_at)?;
    d.set_item("disturbed_at", counts(py, &run.disturbed_at))?;
    d.set_item("outcome", to_python(py, &outcome)?)?;
    Ok(d)
}
