//! The hopper's live view: IHMPC (§V, or plain MPC, §IV) drives the plant of §VII-B in real
//! time while a browser page draws it and lets the user push it, throw it to the ground or
//! upside down, switch the planner, lengthen the plant's top segment (the model error of §VII-C,
//! the planner keeping the nominal model), pause, single-step and slow time down.
//!
//! [`HopperLive`] is the session (plant, planner, state, the last step's numbers);
//! [`SharedSession`] shares it between the server's threads; [`route`] maps the HTTP API onto
//! it; [`serve`] runs the page, the API and the real-time clock.
//!
//! API (every parameter in the query string, an unknown or repeated one an error; every answer
//! but the page JSON, errors as `{"error": ...}` naming the parameter or header, status 400,
//! 403, 404, 405 or 409):
//! - `GET /`: the page;
//! - `GET /api/state`: a [`Snapshot`];
//! - `POST /api/push?dvx=&dvz=`: add `(dvx, dvz)` m/s to the centre-of-mass velocity;
//! - `POST /api/reset?start=cycle|perturbed|lying|upside_down`: restart from the cycle's first
//!   state or from the next seeded draw of that family of the recovery experiment;
//! - `POST /api/controller?name=ihmpc|mpc`;
//! - `POST /api/plant?top_length=`: the plant's top segment (m), mass by the density rule;
//! - `POST /api/clock?paused=true|false&rate=`: pause or run, at `rate` times real time;
//! - `POST /api/step?n=`: advance `n` control steps now (paused or not), [`STEP_SLICE`] at a
//!   time, so that the clock and other requests go on meanwhile.
//!
//! Every request must be addressed to the server (`Host`) and, if it says where it comes from
//! (`Origin`), come from the server's own page; any other gets 403 ([`http::Hosts`]).
//! Every answer that took the session says for how long, at most, it held it at a time:
//! `Server-Timing: hold;dur=MILLISECONDS`.

use super::http::{self, Hosts, Request, Response};
use ihmpc::controller::Ihmpc;
use ihmpc::controller::closed_loop;
use ihmpc::error::{Error, Result};
use ihmpc::model::Const;
use ihmpc::model::{RunningCost, Vector};
use ihmpc::value::ValueModel;
use ihmpc_paper::experiments::hopper::{GaitStage, ValueStage};
use ihmpc_paper::experiments::hopper_pipeline::PlantSettings;
use ihmpc_paper::experiments::hopper_trials::{
    Controller, DIVERGED_SPEED, Offline, StartDistribution, StartKind, diverged, recovery_start,
};
use ihmpc_paper::systems::hopper::dynamics::{NC, SPHERES};
use ihmpc_paper::systems::hopper::{ContactImpulse, Hopper, HopperConfig, HopperCost, NU, NX};
use parking_lot::{Mutex, MutexGuard};
use serde::Serialize;
use std::net::TcpListener;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// The page, one self-contained HTML file (canvas drawing, controls, polling).
pub const PAGE: &str = include_str!("hopper.html");

/// Largest push accepted per component (m/s).
pub const MAX_PUSH: f64 = 20.0;
/// Largest clock rate accepted (times real time).
pub const MAX_RATE: f64 = 10.0;
/// Smallest clock rate accepted (times real time).
pub const MIN_RATE: f64 = 0.01;
/// Most steps one `/api/step` call may advance.
pub const MAX_STEPS_PER_CALL: usize = 5000;
/// How long one `/api/step` call steps the session before it lets the clock and the other
/// requests waiting for the session have it (it takes at least one step each time).
pub const STEP_SLICE: Duration = Duration::from_millis(2);

/// Planner settings of a live session.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LiveOptions {
    /// Planning horizon (control steps; the paper: 10).
    pub horizon: usize,
    /// [`ihmpc::controller::IhmpcOptions::restart_every_step`].
    pub restart_every_step: bool,
    /// Seed of the random starts ([`recovery_start`]).
    pub seed: u64,
}

impl Default for LiveOptions {
    fn default() -> Self {
        LiveOptions {
            horizon: 10,
            restart_every_step: true,
            seed: 1,
        }
    }
}

/// Where [`HopperLive::reset`] puts the hopper.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LiveStart {
    /// The cycle's first state.
    Cycle,
    /// The next seeded draw of one family of the recovery starts.
    Drawn(StartKind),
}

impl LiveStart {
    /// Parse `cycle`, `perturbed`, `lying` or `upside_down`.
    pub fn parse(name: &str) -> Result<Self> {
        Ok(match name {
            "cycle" => LiveStart::Cycle,
            "perturbed" => LiveStart::Drawn(StartKind::Perturbed),
            "lying" => LiveStart::Drawn(StartKind::Lying),
            "upside_down" => LiveStart::Drawn(StartKind::UpsideDown),
            _ => {
                return Err(Error::invalid(
                    "start",
                    format!("unknown start {name:?}; one of cycle, perturbed, lying, upside_down"),
                ));
            }
        })
    }
}

/// Whether the clock advances the session.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Status {
    /// The clock steps the plant.
    Running,
    /// Stopped by the user; `/api/step` still advances.
    Paused,
    /// The plant's state left the finite range (or passed [`DIVERGED_SPEED`]); the last good
    /// state is kept until a reset.
    Diverged,
}

/// Everything the page draws, as of the last step.
#[derive(Clone, Debug, Serialize)]
pub struct Snapshot {
    /// Simulated time since the last reset (s).
    pub time: f64,
    /// Control time step (s).
    pub time_step: f64,
    /// Control steps since the last reset.
    pub step: usize,
    /// Clock status.
    pub status: Status,
    /// Clock rate (times real time).
    pub rate: f64,
    /// The plant state (layout of [`ihmpc_paper::systems::hopper::STATE_LAYOUT`]).
    pub state: [f64; NX],
    /// The control applied in the last step (N m).
    pub control: [f64; NU],
    /// The plant's chain points `(x, z)` (m), foot's lower end to the top.
    pub points: [[f64; 2]; 4],
    /// The plant's capsule radii (m).
    pub radii: [f64; 3],
    /// The planner's predicted states over its horizon, as chain points of the planner's model
    /// (empty before the first plan after a reset or a change of planner).
    pub plan: Vec<[[f64; 2]; 4]>,
    /// Centre of mass `(x, z)` (m).
    pub com: [f64; 2],
    /// Centre-of-mass velocity `(vx, vz)` (m/s).
    pub com_velocity: [f64; 2],
    /// Mean horizontal COM speed over the last cycle period (or since the reset, if shorter).
    pub mean_speed: f64,
    /// The limit cycle's mean speed (m/s).
    pub cycle_speed: f64,
    /// The task cost of the last step (evaluated on the plant).
    pub cost: f64,
    /// The cycle's average cost per step.
    pub cycle_cost: f64,
    /// DDP iterations of the last planning call.
    pub iterations: usize,
    /// Wall-clock time of the last planning call (ms).
    pub plan_ms: f64,
    /// Planning calls that failed since the reset (the previous plan was kept).
    pub failed_plans: usize,
    /// Phase of the cycle point nearest to the plan's end (none before the first plan).
    pub phase: Option<usize>,
    /// That cycle point as chain points, moved along `x` to the plan's end: the state whose
    /// value model is the plan's terminal cost (none before the first plan, and for plain MPC).
    pub terminal_target: Option<[[f64; 2]; 4]>,
    /// `ihmpc` or `mpc`.
    pub controller: Controller,
    /// Planning horizon (steps).
    pub horizon: usize,
    /// The plant's top-segment length (m).
    pub top_length: f64,
    /// The planner's top-segment length (m).
    pub nominal_top_length: f64,
    /// Ground forces of the last step on the touching end spheres: `[x, normal, tangential]`
    /// (m, N, N; the step's impulse over its duration).
    pub contacts: Vec<[f64; 3]>,
}

/// A planner of kind `controller` with the session's options (the experiments' settings,
/// [`Offline::planner`]).
fn planner(
    gait: &GaitStage,
    value: &ValueModel<Const<NX>, Const<NU>>,
    options: &LiveOptions,
    controller: Controller,
) -> Result<Ihmpc<Hopper, HopperCost, Const<NX>, Const<NU>>> {
    let offline = Offline {
        gait,
        value,
        restart_every_step: options.restart_every_step,
    };
    offline.planner(controller, options.horizon)
}

/// One live session: the offline results, the plant, the planner and the plant's state.
pub struct HopperLive {
    gait: GaitStage,
    value: ValueModel<Const<NX>, Const<NU>>,
    options: LiveOptions,
    plant: Hopper,
    plant_cost: HopperCost,
    controller: Controller,
    planner: Ihmpc<Hopper, HopperCost, Const<NX>, Const<NU>>,
    x: Vector<NX>,
    step: usize,
    u: Vector<NU>,
    iterations: usize,
    plan_seconds: f64,
    failed_plans: usize,
    /// Whether the planner has planned since the last reset or change of planner.
    planned: bool,
    cost: f64,
    impulses: [ContactImpulse; NC],
    /// Horizontal COM speeds of the last period, a ring.
    speeds: Vec<f64>,
    draws: usize,
    status: Status,
    rate: f64,
}

impl HopperLive {
    /// A session on the offline results, the plant the nominal model on the default physics
    /// ([`PlantSettings::default`]), starting on the cycle, running at real time under IHMPC.
    pub fn new(gait: GaitStage, fit: &ValueStage, options: LiveOptions) -> Result<Self> {
        if options.horizon == 0 {
            return Err(Error::invalid("horizon", "must be at least 1"));
        }
        if gait.cycle.states.is_empty() {
            return Err(Error::invalid("cycle", "the limit cycle has no states"));
        }
        let planner = planner(&gait, &fit.value, &options, Controller::Ihmpc)?;
        let x = gait.cycle.states[0];
        let plant = PlantSettings::default().plant(gait.hopper.config())?;
        let plant_cost = HopperCost {
            hopper: plant.clone(),
            ..gait.cost.clone()
        };
        let period = gait.cycle.states.len();
        Ok(HopperLive {
            value: fit.value.clone(),
            options,
            plant,
            plant_cost,
            controller: Controller::Ihmpc,
            planner,
            x,
            step: 0,
            u: Vector::<NU>::zeros(),
            iterations: 0,
            plan_seconds: 0.0,
            failed_plans: 0,
            planned: false,
            cost: 0.0,
            impulses: [ContactImpulse::default(); NC],
            speeds: vec![0.0; period],
            draws: 0,
            status: Status::Running,
            rate: 1.0,
            gait,
        })
    }

    /// The plant's current state.
    pub fn state(&self) -> &Vector<NX> {
        &self.x
    }

    /// The plant.
    pub fn plant(&self) -> &Hopper {
        &self.plant
    }

    /// Clock status.
    pub fn status(&self) -> Status {
        self.status
    }

    /// Clock rate (times real time).
    pub fn rate(&self) -> f64 {
        self.rate
    }

    /// One control step: plan from the current state (one warm-started call), apply the
    /// policy's control, step the plant. A plant state that is not finite or moves faster than
    /// [`DIVERGED_SPEED`] is not taken: the session keeps the last good state, turns
    /// [`Status::Diverged`] and refuses to step until a reset.
    pub fn advance(&mut self) -> Result<()> {
        if self.status == Status::Diverged {
            return Err(Error::Solver {
                solver: "the live simulation",
                reason: "the plant diverged; reset it".into(),
            });
        }
        let d = closed_loop::decide(&mut self.planner, &self.x);
        self.iterations = d.iterations;
        self.failed_plans += usize::from(d.failed);
        self.plan_seconds = d.plan_seconds;
        self.planned = true;
        let u = d.control;
        let report = self.plant.step_report(&self.x, &u);
        let next = report.next;
        if diverged(&next) {
            self.status = Status::Diverged;
            return Err(Error::Solver {
                solver: "the live simulation",
                reason: format!("the plant diverged at step {}; reset it", self.step + 1),
            });
        }
        self.cost = self.plant_cost.cost(&self.x, &u);
        self.u = u;
        self.impulses = report.impulses;
        self.x = next;
        let period = self.speeds.len();
        self.speeds[self.step % period] = self.plant.com(&self.x).1[0];
        self.step += 1;
        Ok(())
    }

    /// Advance `n` control steps (at most [`MAX_STEPS_PER_CALL`]).
    pub fn advance_by(&mut self, n: usize) -> Result<()> {
        step_count(n)?;
        for _ in 0..n {
            self.advance()?;
        }
        Ok(())
    }

    /// Add `dv = (dvx, dvz)` (m/s) to the centre-of-mass velocity, as an impulse through the
    /// centre of mass (the pushes of the recovery experiment, [`ihmpc_paper::experiments::hopper_trials::Push`]).
    pub fn push(&mut self, dv: [f64; 2]) -> Result<()> {
        for (k, (name, v)) in [("dvx", dv[0]), ("dvz", dv[1])].into_iter().enumerate() {
            if !(v.is_finite() && v.abs() <= MAX_PUSH) {
                return Err(Error::invalid(
                    name,
                    format!("must be finite and at most {MAX_PUSH} m/s in size, got {v}"),
                ));
            }
            if (self.x[5 + k] + v).abs() > DIVERGED_SPEED {
                return Err(Error::invalid(
                    name,
                    format!("the push would take the velocity past {DIVERGED_SPEED} m/s"),
                ));
            }
        }
        if self.status == Status::Diverged {
            return Err(Error::Solver {
                solver: "the live simulation",
                reason: "the plant diverged; reset it".into(),
            });
        }
        self.x[5] += dv[0];
        self.x[6] += dv[1];
        Ok(())
    }

    /// Restart from `start`: the planner forgets its warm start, the clock keeps its status
    /// (a diverged session runs again).
    pub fn reset(&mut self, start: LiveStart) -> Result<()> {
        let x = match start {
            LiveStart::Cycle => self.gait.cycle.states[0],
            LiveStart::Drawn(kind) => {
                let family = match kind {
                    StartKind::Perturbed => 0,
                    StartKind::Lying => 1,
                    StartKind::UpsideDown => 2,
                };
                let s = recovery_start(
                    &self.plant,
                    &self.gait.cycle.states,
                    &StartDistribution::default(),
                    3 * self.draws + family,
                    self.options.seed,
                )?;
                self.draws += 1;
                s.vector()
            }
        };
        self.x = x;
        self.step = 0;
        self.u = Vector::<NU>::zeros();
        self.iterations = 0;
        self.plan_seconds = 0.0;
        self.failed_plans = 0;
        self.planned = false;
        self.cost = 0.0;
        self.impulses = [ContactImpulse::default(); NC];
        self.speeds.iter_mut().for_each(|v| *v = 0.0);
        self.planner.reset();
        if self.status == Status::Diverged {
            self.status = Status::Running;
        }
        Ok(())
    }

    /// Switch the planner (a fresh one, with the session's options).
    pub fn set_controller(&mut self, controller: Controller) -> Result<()> {
        self.planner = planner(&self.gait, &self.value, &self.options, controller)?;
        self.controller = controller;
        self.planned = false;
        Ok(())
    }

    /// Give the plant a top segment of `length` m (mass by the density rule, inertia by the
    /// cylinder rule), the rest of the plant as it is; the planner keeps the nominal model
    /// (§VII-C).
    pub fn set_top_length(&mut self, length: f64) -> Result<()> {
        if !(length.is_finite() && (0.1..=2.0).contains(&length)) {
            return Err(Error::invalid(
                "top_length",
                format!("must be between 0.1 and 2 m, got {length}"),
            ));
        }
        let mut config = self.plant.config().clone();
        config.top_length = Some(length);
        self.set_plant(config)
    }

    /// Simulate the plant `config` (any hopper with the planner's time step); the planner
    /// keeps the nominal model.
    pub fn set_plant(&mut self, config: HopperConfig) -> Result<()> {
        config.validate()?;
        let h = self.gait.hopper.time_step();
        if (config.time_step - h).abs() > 1e-15 {
            return Err(Error::invalid(
                "time_step",
                format!(
                    "the plant's {} s differs from the planner's {h} s",
                    config.time_step
                ),
            ));
        }
        let plant = Hopper::new(config)?;
        self.plant_cost = HopperCost {
            hopper: plant.clone(),
            ..self.gait.cost.clone()
        };
        self.plant = plant;
        Ok(())
    }

    /// Pause or run the clock, and set its rate (times real time, in `[MIN_RATE, MAX_RATE]`).
    /// A diverged session cannot be paused or run (reset it); nothing changes on an error.
    pub fn set_clock(&mut self, paused: Option<bool>, rate: Option<f64>) -> Result<()> {
        if let Some(r) = rate
            && !(r.is_finite() && (MIN_RATE..=MAX_RATE).contains(&r))
        {
            return Err(Error::invalid(
                "rate",
                format!("must be between {MIN_RATE} and {MAX_RATE}, got {r}"),
            ));
        }
        if paused.is_some() && self.status == Status::Diverged {
            return Err(Error::Solver {
                solver: "the live simulation",
                reason: "the plant diverged; reset it before pausing or running".into(),
            });
        }
        if let Some(r) = rate {
            self.rate = r;
        }
        if let Some(p) = paused {
            self.status = if p { Status::Paused } else { Status::Running };
        }
        Ok(())
    }

    /// The cycle point nearest to the plan's end, moved along `x` (the value's invariant
    /// coordinate) to the plan's end, as chain points of the planner's model.
    fn terminal_target(&self) -> Option<[[f64; 2]; 4]> {
        if !self.planned || self.controller != Controller::Ihmpc {
            return None;
        }
        let end = self.planner.workspace().states().last()?;
        let mut x = *self.value.states.get(self.planner.phase())?;
        x[0] = end[0];
        Some(self.gait.hopper.points(&x))
    }

    /// Everything the page draws.
    pub fn snapshot(&self) -> Snapshot {
        let h = self.plant.time_step();
        let (com, com_velocity) = self.plant.com(&self.x);
        let filled = self.step.min(self.speeds.len());
        let mean_speed = if filled == 0 {
            com_velocity[0]
        } else {
            let period = self.speeds.len();
            (0..filled)
                .map(|k| self.speeds[(self.step - 1 - k) % period])
                .sum::<f64>()
                / filled as f64
        };
        let points = self.plant.points(&self.x);
        let contacts = SPHERES
            .iter()
            .zip(&self.impulses)
            .filter(|(_, c)| c.normal > 1e-9)
            .map(|(&(p, _), c)| [points[p][0], c.normal / h, c.tangential / h])
            .collect();
        let segments = self.plant.segments();
        Snapshot {
            time: self.step as f64 * h,
            time_step: h,
            step: self.step,
            status: self.status,
            rate: self.rate,
            state: std::array::from_fn(|k| self.x[k]),
            control: [self.u[0], self.u[1]],
            points,
            radii: std::array::from_fn(|k| segments[k].radius),
            plan: if self.planned {
                self.planner
                    .workspace()
                    .states()
                    .iter()
                    .map(|s| self.gait.hopper.points(s))
                    .collect()
            } else {
                Vec::new()
            },
            com,
            com_velocity,
            mean_speed,
            cycle_speed: self.gait.summary.mean_speed,
            cost: self.cost,
            cycle_cost: self.gait.summary.average_cost,
            iterations: self.iterations,
            plan_ms: self.plan_seconds * 1e3,
            failed_plans: self.failed_plans,
            phase: self.planned.then(|| self.planner.phase()),
            terminal_target: self.terminal_target(),
            controller: self.controller,
            horizon: self.options.horizon,
            top_length: segments[2].length,
            nominal_top_length: self.gait.hopper.segments()[2].length,
            contacts,
        }
    }
}

/// Refuse a step count outside `1..=MAX_STEPS_PER_CALL`, naming `n`.
fn step_count(n: usize) -> Result<()> {
    if n == 0 || n > MAX_STEPS_PER_CALL {
        return Err(Error::invalid(
            "n",
            format!("must be between 1 and {MAX_STEPS_PER_CALL}, got {n}"),
        ));
    }
    Ok(())
}

/// `live`'s snapshot as JSON (or, should it not serialize, a JSON error).
fn snapshot_json(live: &HopperLive) -> Arc<[u8]> {
    serde_json::to_vec(&live.snapshot())
        .unwrap_or_else(|e| {
            serde_json::json!({ "error": e.to_string() })
                .to_string()
                .into_bytes()
        })
        .into()
}

/// A [`HopperLive`] shared by the server's threads: the session behind a lock that is handed
/// on in turn ([`STEP_SLICE`]; step calls take turns among themselves), and the [`Snapshot`] of its latest state as JSON, published
/// under that lock after every change, which `GET /api/state` answers without waiting for the
/// session.
pub struct SharedSession {
    live: Mutex<HopperLive>,
    latest: Mutex<Arc<[u8]>>,
    /// Taken by a step call for its whole length, so that step calls take turns and the clock
    /// and the other commands wait for one slice at most.
    stepping: Mutex<()>,
}

/// The session, held by one request or the clock: since when, and the longest hold so far.
struct Held<'a> {
    live: MutexGuard<'a, HopperLive>,
    since: Instant,
    longest: Duration,
}

impl Held<'_> {
    /// Hand the session to whoever waits for it, if anyone does, and take it back after them.
    fn bump(&mut self) {
        self.longest = self.longest();
        MutexGuard::bump(&mut self.live);
        self.since = Instant::now();
    }

    /// The longest time the session was held at a time.
    fn longest(&self) -> Duration {
        self.longest.max(self.since.elapsed())
    }
}

impl SharedSession {
    /// Share `live`.
    pub fn new(live: HopperLive) -> Self {
        let latest = Mutex::new(snapshot_json(&live));
        SharedSession {
            live: Mutex::new(live),
            latest,
            stepping: Mutex::new(()),
        }
    }

    /// The snapshot of the latest state, as JSON.
    pub fn latest(&self) -> Arc<[u8]> {
        self.latest.lock().clone()
    }

    fn hold(&self) -> Held<'_> {
        Held {
            live: self.live.lock(),
            since: Instant::now(),
            longest: Duration::ZERO,
        }
    }

    /// Take a snapshot of `live` (held) and make it the latest.
    fn publish(&self, live: &HopperLive) -> Arc<[u8]> {
        let snap = snapshot_json(live);
        *self.latest.lock() = snap.clone();
        snap
    }

    /// Advance `n` steps, [`STEP_SLICE`] at a time, publishing the state and handing the
    /// session on between slices.
    fn step(&self, held: &mut Held<'_>, n: usize) -> Result<()> {
        step_count(n)?;
        let mut done = 0;
        loop {
            let slice = Instant::now();
            let first = done;
            while done < n && (done == first || slice.elapsed() < STEP_SLICE) {
                held.live.advance()?;
                done += 1;
            }
            if done == n {
                return Ok(());
            }
            self.publish(&held.live);
            held.bump();
        }
    }
}

fn number(req: &Request, name: &str) -> std::result::Result<Option<f64>, Response> {
    match req.param(name) {
        None => Ok(None),
        Some(s) => {
            s.trim().parse::<f64>().map(Some).map_err(|_| {
                Response::error(400, format!("invalid value for `{name}`: {s:?} is not a number"))
            })
        }
    }
}

fn required(req: &Request, name: &str) -> std::result::Result<f64, Response> {
    number(req, name)?.ok_or_else(|| Response::error(400, format!("missing parameter `{name}`")))
}

fn flag(req: &Request, name: &str) -> std::result::Result<Option<bool>, Response> {
    match req.param(name) {
        None => Ok(None),
        Some("true" | "1") => Ok(Some(true)),
        Some("false" | "0") => Ok(Some(false)),
        Some(s) => Err(Response::error(
            400,
            format!("invalid value for `{name}`: {s:?} is not true or false"),
        )),
    }
}

/// The query parameters each route takes; any other is an error naming it.
const ROUTES: [(&str, &str, &[&str]); 9] = [
    ("/", "GET", &[]),
    ("/index.html", "GET", &[]),
    ("/api/state", "GET", &[]),
    ("/api/push", "POST", &["dvx", "dvz"]),
    ("/api/reset", "POST", &["start"]),
    ("/api/controller", "POST", &["name"]),
    ("/api/plant", "POST", &["top_length"]),
    ("/api/clock", "POST", &["paused", "rate"]),
    ("/api/step", "POST", &["n"]),
];

/// Answer one API request on `session` (the routes of the module documentation). A command
/// and the snapshot it answers with are taken under one hold of the session, so the answer
/// shows the command's effect and nothing else; `/api/step` hands the session on between
/// slices ([`STEP_SLICE`]), so its answer also shows what the clock and other commands did
/// meanwhile, and waits for the step calls before it to end. `GET /api/state` answers the latest snapshot without taking the session.
pub fn route(session: &SharedSession, req: &Request) -> Response {
    let result = (|| -> std::result::Result<Response, Response> {
        let Some(&(_, method, allowed)) = ROUTES.iter().find(|r| r.0 == req.path) else {
            return Err(Response::error(404, format!("no such page: {}", req.path)));
        };
        if req.method != method {
            return Err(Response::error(
                405,
                format!("{} is not allowed on {}; use {method}", req.method, req.path),
            ));
        }
        if let Some((k, _)) = req.query.iter().find(|(k, _)| !allowed.contains(&k.as_str())) {
            return Err(Response::error(
                400,
                format!(
                    "unknown parameter `{k}` for {}; it takes {}",
                    req.path,
                    if allowed.is_empty() {
                        "none".to_string()
                    } else {
                        allowed
                            .iter()
                            .map(|a| format!("`{a}`"))
                            .collect::<Vec<_>>()
                            .join(", ")
                    }
                ),
            ));
        }
        // Parse everything before taking the session.
        enum Command {
            Push([f64; 2]),
            Reset(LiveStart),
            Controller(Controller),
            Plant(f64),
            Clock(Option<bool>, Option<f64>),
            Step(usize),
        }
        let command = match req.path.as_str() {
            "/" | "/index.html" => return Ok(Response::html(PAGE)),
            "/api/state" => return Ok(Response::json(session.latest().to_vec())),
            "/api/push" => Command::Push([required(req, "dvx")?, number(req, "dvz")?.unwrap_or(0.0)]),
            "/api/reset" => Command::Reset(
                LiveStart::parse(req.param("start").unwrap_or("cycle"))
                    .map_err(|e| Response::error(400, e.to_string()))?,
            ),
            "/api/controller" => Command::Controller(match req.param("name") {
                Some("ihmpc") => Controller::Ihmpc,
                Some("mpc") => Controller::Mpc,
                Some(s) => {
                    return Err(Response::error(
                        400,
                        format!("invalid value for `name`: unknown controller {s:?}; ihmpc or mpc"),
                    ));
                }
                None => return Err(Response::error(400, "missing parameter `name`")),
            }),
            "/api/plant" => Command::Plant(required(req, "top_length")?),
            "/api/clock" => {
                let (paused, rate) = (flag(req, "paused")?, number(req, "rate")?);
                if paused.is_none() && rate.is_none() {
                    return Err(Response::error(400, "give `paused`, `rate` or both"));
                }
                Command::Clock(paused, rate)
            }
            "/api/step" => Command::Step(match req.param("n") {
                None => 1,
                Some(s) => s.trim().parse::<usize>().map_err(|_| {
                    Response::error(400, format!("invalid value for `n`: {s:?} is not a step count"))
                })?,
            }),
            other => return Err(Response::error(404, format!("no such page: {other}"))),
        };
        let _turn = matches!(command, Command::Step(_)).then(|| session.stepping.lock());
        let mut held = session.hold();
        let done = match command {
            Command::Push(dv) => held.live.push(dv),
            Command::Reset(start) => held.live.reset(start),
            Command::Controller(c) => held.live.set_controller(c),
            Command::Plant(l) => held.live.set_top_length(l),
            Command::Clock(paused, rate) => held.live.set_clock(paused, rate),
            Command::Step(n) => session.step(&mut held, n),
        };
        // A refused command changed nothing, but steps taken before a divergence did.
        let snap = session.publish(&held.live);
        let hold = held.longest();
        drop(held);
        let mut answer = match done {
            Ok(()) => Response::json(snap.to_vec()),
            Err(e @ Error::Solver { .. }) => Response::error(409, e.to_string()),
            Err(e) => Response::error(400, e.to_string()),
        };
        answer.hold = Some(hold);
        Ok(answer)
    })();
    result.unwrap_or_else(|r| r)
}

/// Step `session` at its clock rate until `stop` is set: one control step per `h / rate` of
/// wall-clock time while it runs, each published as the latest snapshot. A clock that falls
/// more than a quarter second behind (slow plans far from the cycle) drops the backlog instead
/// of racing to catch up. It sleeps at most 50 ms at a time, so a new rate or `stop` takes
/// effect at once.
pub fn run_clock(session: &SharedSession, stop: &AtomicBool) {
    let slice = Duration::from_millis(50);
    let mut next = Instant::now();
    while !stop.load(Ordering::Relaxed) {
        let now = Instant::now();
        if next > now {
            std::thread::sleep((next - now).min(slice));
            continue;
        }
        let (running, interval) = {
            let mut held = session.hold();
            let s = &mut held.live;
            let running = s.status == Status::Running;
            if running {
                // A divergence is recorded in the session's status; the page shows it.
                let _ = s.advance();
                session.publish(s);
            }
            // The rate is in [MIN_RATE, MAX_RATE], so the interval is a few seconds at most.
            (running, Duration::from_secs_f64(s.plant.time_step() / s.rate))
        };
        let now = Instant::now();
        if !running {
            next = now + Duration::from_millis(10);
            continue;
        }
        next += interval;
        if now > next + Duration::from_millis(250) {
            next = now;
        }
    }
}

/// Serve the page and the API of `session` on `listener` until `stop` is set; with `realtime`
/// a clock thread advances the session ([`run_clock`]), without it only `/api/step` does.
/// Requests must be addressed to the listening port on a loopback name or on `host` (the
/// address the listener was bound to, if not a loopback one), [`Hosts`].
pub fn serve(
    listener: &TcpListener,
    session: HopperLive,
    realtime: bool,
    host: Option<&str>,
    stop: &AtomicBool,
) -> std::io::Result<()> {
    let hosts = Hosts::new(listener.local_addr()?.port(), host);
    let session = Arc::new(SharedSession::new(session));
    std::thread::scope(|scope| {
        if realtime {
            let session = &*session;
            scope.spawn(move || run_clock(session, stop));
        }
        let shared = session.clone();
        let served = http::serve(listener, hosts, move |req: &Request| route(&shared, req), stop);
        stop.store(true, Ordering::Relaxed);
        served
    })
}
