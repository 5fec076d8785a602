//! The hopper experiment of the paper's §VII-B, as stages: optimal hopping limit cycle
//! (§III-B) -> the plant following it under the cycle's local feedback -> the quadratic value
//! models around it (§VI) -> steady hopping under IHMPC (§V).
//!
//! Everything is deterministic and built from defaults ([`GaitConfig::default`]): the initial
//! ring is a parametric guess ([`initial_ring`]), not a stored gait.

use crate::systems::hopper::{Hopper, HopperConfig, HopperCost, NU, NX};
use ihmpc::controller::{Ihmpc, IhmpcOptions};
use ihmpc::cycle::{
    self, Closure, ControlDerivative, CycleOptions, CycleReport, InverseDynamicsOptions, LimitCycle, Ring,
};
use ihmpc::error::{Error, Result};
use ihmpc::model::Const;
use ihmpc::model::{Dynamics, RunningCost, Vector};
use ihmpc::value::{self, FitReport, ValueFitOptions, ValueModel};
use serde::{Deserialize, Serialize};
use std::time::Instant;

/// Index of the horizontal position in the hopper's state: the coordinate along which the
/// gait repeats, and along which cost, dynamics and value are invariant.
pub const HORIZONTAL: usize = 0;

/// Largest speed (m/s) the gait settings may name ([`GaitConfig::speed`],
/// [`GaitConfig::target_speed`], [`GaitConfig::gait_speed`], in either direction): ten times
/// the paper's 1 m/s task, beyond anything this 1 m tall hopper can hop.
pub const MAX_SPEED: f64 = 10.0;

/// Most control steps of the cycle ([`GaitConfig::steps`]; the paper: 40).
pub const MAX_CYCLE_STEPS: usize = 1000;

/// Most stages of each list of the gait optimisation ([`GaitConfig::lambdas`],
/// [`GaitConfig::release_lambdas`], [`GaitConfig::sigmas`]) and most calibration rounds
/// ([`GaitConfig::gait_speed_rounds`]): each is a whole optimisation.
pub const MAX_STAGES: usize = 32;

/// Most Levenberg-Marquardt iterations per stage ([`GaitConfig::max_iterations`]).
pub const MAX_ITERATIONS: usize = 100_000;

/// Everything the gait optimisation needs. Every field has a default (JSON may give any
/// subset).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GaitConfig {
    /// The model of the cycle and of the planners: the paper's hopper in one 20 ms step of the
    /// default physics by default ([`HopperConfig::planner`]).
    pub hopper: HopperConfig,
    /// Number of control steps `N` of the cycle (paper: 40 steps of 20 ms).
    pub steps: usize,
    /// Mean horizontal speed of the initial ring (m/s): the ring closes modulo `speed N h` along
    /// `x` during the continuation on [`GaitConfig::lambdas`].
    pub speed: f64,
    /// Target speed `v*` of the task cost `10 (vx_com - v*)^2 + ...` (m/s; the paper: 1). With
    /// [`GaitConfig::gait_speed`] set it is only the first guess of the calibration. On this
    /// model the paper's cost with `v* = 1` is optimal at 0.71 m/s (docs/hopper-ihmpc.md).
    pub target_speed: f64,
    /// Mean speed (m/s) the released gait must have (§VII-B: "maintain a fixed horizontal
    /// velocity of 1 m/s"), or `None` to keep `target_speed` as given. The task is then the
    /// paper's cost minimised subject to that mean speed: the constraint's multiplier `lambda`
    /// adds `-lambda vx_com` to the cost, which is the paper's cost with its target moved to
    /// `v* = 1 + lambda / 20` plus a constant. `v*` is found by a secant search on the released
    /// cycle's speed ([`GaitStage::calibration`]); it needs [`GaitConfig::release_lambdas`].
    pub gait_speed: Option<f64>,
    /// Weight `w_control` of `|u|^2` in the task cost (the paper: 0.01 with `u` in N m). A gear
    /// ratio `g` between the command `u` and the hinge torque, as actuators have, divides the
    /// weight on the torque by `g^2`.
    pub control_weight: f64,
    /// Tolerance (m/s) of the calibration on [`GaitConfig::gait_speed`] (default 0.01: the
    /// released cycles stop at their iteration limits, and their speed responds to the target
    /// with a scatter of a few mm/s, docs/hopper-ihmpc.md).
    pub gait_speed_tolerance: f64,
    /// Most released cycles the calibration may optimise.
    pub gait_speed_rounds: usize,
    /// Penalty weights of a second continuation in which the closing shift is released (the
    /// gait chooses its own speed, [`Closure::Free`]), warm-started from the first; empty: the
    /// shift stays fixed. With a fixed shift the cycle is optimal only under the constraint of
    /// its mean speed, and its controls are not optimal for the value models, whose gradient
    /// along the invariant horizontal position is zero.
    pub release_lambdas: Vec<f64>,
    /// Number of steps of the initial ring with the foot on the ground.
    pub stance_steps: usize,
    /// Height (m) of the centre of mass above the foot sphere at touchdown and take-off in the
    /// initial ring.
    pub touchdown_height: f64,
    /// Height (m) by which the foot of the initial ring rises in flight beyond the centre of
    /// mass's own rise.
    pub foot_lift: f64,
    /// In flight, swing the foot forward along an arc (true), or keep the leg's shape and turn
    /// it at a constant rate from its take-off to its touchdown lean (false).
    pub swing: bool,
    /// Penalty weights of the continuation (§III-B), one optimisation stage each.
    pub lambdas: Vec<f64>,
    /// Contact smoothing `sigma` (m/s) of each stage (continuation on the model); empty: the
    /// plant's own `sigma` throughout. Otherwise one entry per penalty weight.
    pub sigmas: Vec<f64>,
    /// Exact derivatives of the implicit controls and Newton inverse dynamics (second
    /// derivatives of the plant by central differences of its exact Jacobians), instead of
    /// their Gauss-Newton forms.
    pub exact_derivatives: bool,
    /// Levenberg-Marquardt iterations per stage.
    pub max_iterations: usize,
    /// Wall-clock budget of the optimisation (s); `None` (the default): the iteration limits
    /// alone bound it, so that the gait does not depend on the machine's speed or load.
    pub max_seconds: Option<f64>,
}

impl Default for GaitConfig {
    fn default() -> Self {
        GaitConfig {
            hopper: HopperConfig::planner(),
            steps: 40,
            speed: 1.0,
            target_speed: 1.0,
            gait_speed: Some(1.0),
            control_weight: 0.01,
            gait_speed_tolerance: 0.01,
            gait_speed_rounds: 6,
            release_lambdas: (6..=9).map(|k| 10f64.powi(k)).collect(),
            stance_steps: 14,
            touchdown_height: 0.6,
            foot_lift: 0.1,
            swing: false,
            lambdas: (4..=9).map(|k| 10f64.powi(k)).collect(),
            sigmas: vec![],
            exact_derivatives: false,
            max_iterations: 200,
            max_seconds: None,
        }
    }
}

impl GaitConfig {
    /// Check every field; the error names the offending one.
    pub fn validate(&self) -> Result<()> {
        self.hopper.validate()?;
        if self.steps < 6 || self.steps > MAX_CYCLE_STEPS {
            return Err(Error::invalid(
                "steps",
                format!("need between 6 and {MAX_CYCLE_STEPS}, got {}", self.steps),
            ));
        }
        for (name, v) in [
            ("speed", Some(self.speed)),
            ("target_speed", Some(self.target_speed)),
            ("gait_speed", self.gait_speed),
        ] {
            if let Some(v) = v
                && v.abs() > MAX_SPEED
            {
                return Err(Error::invalid(
                    name,
                    format!("must be at most {MAX_SPEED} m/s in size, got {v}"),
                ));
            }
        }
        for (name, n) in [
            ("lambdas", self.lambdas.len()),
            ("release_lambdas", self.release_lambdas.len()),
            ("sigmas", self.sigmas.len()),
            ("gait_speed_rounds", self.gait_speed_rounds),
        ] {
            if n > MAX_STAGES {
                return Err(Error::invalid(
                    name,
                    format!("must be at most {MAX_STAGES}, got {n}"),
                ));
            }
        }
        if self.max_iterations > MAX_ITERATIONS {
            return Err(Error::invalid(
                "max_iterations",
                format!("must be at most {MAX_ITERATIONS}, got {}", self.max_iterations),
            ));
        }
        if let Some(t) = self.max_seconds
            && !(t.is_finite() && t > 0.0)
        {
            return Err(Error::invalid(
                "max_seconds",
                format!("must be positive and finite, got {t}"),
            ));
        }
        if !self.target_speed.is_finite() {
            return Err(Error::invalid(
                "target_speed",
                format!("must be finite, got {}", self.target_speed),
            ));
        }
        if let Some(v) = self.gait_speed {
            if !(v.is_finite() && v > 0.0) {
                return Err(Error::invalid(
                    "gait_speed",
                    format!("must be a positive speed, got {v}"),
                ));
            }
            if self.release_lambdas.is_empty() {
                return Err(Error::invalid(
                    "gait_speed",
                    "needs release_lambdas: only a released cycle chooses its speed",
                ));
            }
        }
        if !(self.control_weight.is_finite() && self.control_weight > 0.0) {
            return Err(Error::invalid(
                "control_weight",
                format!("must be positive, got {}", self.control_weight),
            ));
        }
        if !(self.gait_speed_tolerance.is_finite() && self.gait_speed_tolerance > 0.0) {
            return Err(Error::invalid(
                "gait_speed_tolerance",
                format!("must be positive, got {}", self.gait_speed_tolerance),
            ));
        }
        if self.gait_speed_rounds == 0 {
            return Err(Error::invalid("gait_speed_rounds", "need at least 1"));
        }
        if !self.speed.is_finite() {
            return Err(Error::invalid(
                "speed",
                format!("must be finite, got {}", self.speed),
            ));
        }
        if self.stance_steps < 2 || self.stance_steps + 2 > self.steps {
            return Err(Error::invalid(
                "stance_steps",
                format!("need 2 <= stance_steps <= steps - 2, got {}", self.stance_steps),
            ));
        }
        if !(self.touchdown_height.is_finite() && self.touchdown_height > 0.2 && self.touchdown_height < 0.63)
        {
            return Err(Error::invalid(
                "touchdown_height",
                format!("must lie in (0.2, 0.63) m, got {}", self.touchdown_height),
            ));
        }
        if !(self.foot_lift.is_finite() && self.foot_lift >= 0.0) {
            return Err(Error::invalid(
                "foot_lift",
                format!("must be finite and >= 0, got {}", self.foot_lift),
            ));
        }
        if self.lambdas.is_empty() {
            return Err(Error::invalid("lambdas", "need at least one penalty weight"));
        }
        if !self.sigmas.is_empty() && self.sigmas.len() != self.lambdas.len() {
            return Err(Error::Dimension {
                field: "sigmas".into(),
                expected: self.lambdas.len(),
                got: self.sigmas.len(),
            });
        }
        for (k, s) in self.sigmas.iter().enumerate() {
            if !(s.is_finite() && *s > 0.0) {
                return Err(Error::invalid(
                    format!("sigmas[{k}]"),
                    format!("must be positive, got {s}"),
                ));
            }
        }
        Ok(())
    }

    /// The plant with contact smoothing `sigma`.
    fn hopper_with_sigma(&self, sigma: f64) -> Result<Hopper> {
        Hopper::new(HopperConfig {
            sigma,
            ..self.hopper.clone()
        })
    }

    /// Residual weights `W`: `1/h` on positions, 1 on velocities (docs/cycle.md).
    pub fn residual_weights(&self) -> Vector<NX> {
        let h = self.hopper.time_step;
        Vector::<NX>::from_fn(|i, _| if i < NX / 2 { 1.0 / h } else { 1.0 })
    }

    /// The closing shift of the initial ring: `speed N h` along `x`.
    pub fn shift(&self) -> Vector<NX> {
        let mut s = Vector::<NX>::zeros();
        s[HORIZONTAL] = self.speed * self.steps as f64 * self.hopper.time_step;
        s
    }
}

/// Joint angles `(theta0, theta1, theta2)` of a zig-zag leg leaning by `b` with bend `a`:
/// foot and upper leg at absolute angle `b + a`, lower leg at `b - a`.
fn zigzag(a: f64, b: f64) -> [f64; 3] {
    [b + a, -2.0 * a, 2.0 * a]
}

/// Centre of mass relative to the foot sphere for the zig-zag leg `(a, b)`.
fn com_offset(hopper: &Hopper, a: f64, b: f64) -> [f64; 2] {
    let t = zigzag(a, b);
    let mut x = Vector::<NX>::zeros();
    x[2] = t[0];
    x[3] = t[1];
    x[4] = t[2];
    hopper.com(&x).0
}

/// The zig-zag leg `(a, b)` that puts the centre of mass at `target` relative to the foot
/// sphere (Newton on central differences, from `start`).
fn leg_for_offset(hopper: &Hopper, target: [f64; 2], start: [f64; 2]) -> Result<[f64; 2]> {
    let mut p = start;
    for _ in 0..50 {
        let c = com_offset(hopper, p[0], p[1]);
        let r = [c[0] - target[0], c[1] - target[1]];
        if r[0].abs().max(r[1].abs()) < 1e-12 {
            return Ok(p);
        }
        let e = 1e-6;
        let da = com_offset(hopper, p[0] + e, p[1]);
        let da_m = com_offset(hopper, p[0] - e, p[1]);
        let db = com_offset(hopper, p[0], p[1] + e);
        let db_m = com_offset(hopper, p[0], p[1] - e);
        let j = [
            [(da[0] - da_m[0]) / (2.0 * e), (db[0] - db_m[0]) / (2.0 * e)],
            [(da[1] - da_m[1]) / (2.0 * e), (db[1] - db_m[1]) / (2.0 * e)],
        ];
        let det = j[0][0] * j[1][1] - j[0][1] * j[1][0];
        if !(det.is_finite() && det.abs() > 1e-12) {
            break;
        }
        let step = [
            (j[1][1] * r[0] - j[0][1] * r[1]) / det,
            (-j[1][0] * r[0] + j[0][0] * r[1]) / det,
        ];
        // Keep the bend positive and away from a folded leg.
        p = [
            (p[0] - step[0]).clamp(0.0, 1.4),
            (p[1] - step[1]).clamp(-1.2, 1.2),
        ];
    }
    let c = com_offset(hopper, p[0], p[1]);
    if (c[0] - target[0]).abs().max((c[1] - target[1]).abs()) < 1e-9 {
        Ok(p)
    } else {
        Err(Error::Solver {
            solver: "initial hopping ring",
            reason: format!(
                "no zig-zag leg puts the centre of mass at ({:.3}, {:.3}) m from the foot",
                target[0], target[1]
            ),
        })
    }
}

/// The parametric initial ring.
///
/// The centre of mass advances at `speed`; its height follows a ballistic arc in flight and a
/// parabola of constant upward acceleration in stance, so that its vertical velocity is
/// continuous and the stance force is constant. In stance the foot sphere rests on the ground
/// at a fixed point; in flight it travels to the next foothold (`speed N h` ahead) along a
/// smooth arc that starts and ends at rest, rising `foot_lift` above the centre of mass's own
/// rise. The leg is the zig-zag chain (foot and upper leg parallel, lower leg mirrored) that
/// puts the centre of mass at its place relative to the foot. Velocities are the backward
/// differences of the positions, so the position rows of the semi-implicit Euler step hold
/// exactly.
pub fn initial_ring(hopper: &Hopper, config: &GaitConfig) -> Result<Ring<Const<NX>>> {
    config.validate()?;
    let n = config.steps;
    let h = config.hopper.time_step;
    let g = config.hopper.gravity;
    let ns = config.stance_steps;
    let ts = ns as f64 * h;
    let tf = (n - ns) as f64 * h;
    let vz = 0.5 * g * tf; // take-off vertical speed of the centre of mass
    let apex = vz * vz / (2.0 * g);
    let rest = config.hopper.segments[0].radius;
    let z_td = rest + config.touchdown_height; // centre-of-mass height at touchdown
    let v = config.speed;
    let stride = v * n as f64 * h;
    let pi = std::f64::consts::PI;
    let td = leg_for_offset(hopper, [-0.5 * v * ts, config.touchdown_height], [0.2, -0.2])?;
    let to = leg_for_offset(hopper, [0.5 * v * ts, config.touchdown_height], [0.2, 0.2])?;
    let mut q = Vec::with_capacity(n);
    let mut guess = td;
    for i in 0..n {
        let t = i as f64 * h;
        // The centre of mass passes over the foothold at mid-stance.
        let xc = v * t - 0.5 * v * ts;
        let (zc, foot) = if i <= ns {
            (z_td - vz * t + vz / ts * t * t, [0.0, rest])
        } else if !config.swing {
            // The leg keeps its take-off bend and turns at a constant rate to its touchdown
            // lean; the foot follows the centre of mass.
            let tt = t - ts;
            let s = tt / tf;
            let zc = z_td + vz * tt - 0.5 * g * tt * tt;
            let leg = [to[0] + s * (td[0] - to[0]), to[1] + s * (td[1] - to[1])];
            let off = com_offset(hopper, leg[0], leg[1]);
            (zc, [xc - off[0], zc - off[1]])
        } else {
            let tt = t - ts;
            let s = tt / tf;
            let smooth = s * s * (3.0 - 2.0 * s);
            let zc = z_td + vz * tt - 0.5 * g * tt * tt;
            let lift = (apex + config.foot_lift) * (pi * s).sin().powi(2);
            (zc, [stride * smooth, rest + lift])
        };
        let leg = leg_for_offset(hopper, [xc - foot[0], zc - foot[1]], guess)?;
        guess = leg;
        let th = zigzag(leg[0], leg[1]);
        q.push([foot[0], foot[1], th[0], th[1], th[2]]);
    }
    let shift = config.shift();
    let mut states = Vec::with_capacity(n);
    for i in 0..n {
        let prev = if i == 0 {
            let mut p = q[n - 1];
            p[0] -= shift[HORIZONTAL];
            p
        } else {
            q[i - 1]
        };
        let mut x = Vector::<NX>::zeros();
        for k in 0..5 {
            x[k] = q[i][k];
            x[5 + k] = (q[i][k] - prev[k]) / h;
        }
        states.push(x);
    }
    Ok(Ring::with_shift(states, shift))
}

/// Summary numbers of a hopping cycle.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GaitSummary {
    /// Number of steps `N`.
    pub steps: usize,
    /// Mean horizontal speed: closing shift along `x` over the period `N h` (m/s).
    pub mean_speed: f64,
    /// Mean of the centre of mass's horizontal velocity over the ring states (m/s).
    pub mean_com_speed: f64,
    /// Average cost per step `c` (§VI-A).
    pub average_cost: f64,
    /// `max_i |psi(i)|` (state units).
    pub max_dynamics_residual: f64,
    /// Steps whose ground impulse exceeds [`CONTACT_FRACTION`] of the weight's impulse.
    pub contact_steps: usize,
    /// The other steps.
    pub flight_steps: usize,
    /// Lowest and highest centre-of-mass height over the ring (m).
    pub com_height_range: [f64; 2],
    /// Largest torque magnitude (N m).
    pub max_torque: f64,
    /// Range `[min, max]` of each angle `theta0, theta1, theta2` over the ring (rad).
    pub angle_ranges: [[f64; 2]; 3],
    /// Steps whose lowest capsule point is more than [`AIRBORNE_CLEARANCE`] above the ground.
    pub airborne_steps: usize,
}

/// Clearance (m) above which a state counts as airborne in [`GaitSummary::airborne_steps`].
pub const AIRBORNE_CLEARANCE: f64 = 0.01;

/// A step counts as a contact step when its total normal ground impulse exceeds this fraction
/// of `m g h` (the impulse of the weight over the step).
pub const CONTACT_FRACTION: f64 = 0.05;

/// Per-step contact flags of a cycle: the plant stepped with the cycle's controls from each
/// ring state, normal ground impulse above [`CONTACT_FRACTION`] `m g h`.
pub fn contact_flags(hopper: &Hopper, cycle: &LimitCycle<Const<NX>, Const<NU>>) -> Vec<bool> {
    let c = hopper.config();
    let threshold = CONTACT_FRACTION * hopper.total_mass() * c.gravity * c.time_step;
    cycle
        .states
        .iter()
        .zip(&cycle.controls)
        .map(|(x, u)| {
            let r = hopper.step_report(x, u);
            r.impulses.iter().map(|i| i.normal).sum::<f64>() > threshold
        })
        .collect()
}

/// The summary numbers of `cycle` on `hopper`.
pub fn summarize(hopper: &Hopper, cycle: &LimitCycle<Const<NX>, Const<NU>>) -> GaitSummary {
    let n = cycle.len();
    let flags = contact_flags(hopper, cycle);
    let contact = flags.iter().filter(|&&f| f).count();
    let (mut lo, mut hi, mut vsum) = (f64::INFINITY, f64::NEG_INFINITY, 0.0);
    for x in &cycle.states {
        let (p, v) = hopper.com(x);
        lo = lo.min(p[1]);
        hi = hi.max(p[1]);
        vsum += v[0];
    }
    GaitSummary {
        steps: n,
        mean_speed: cycle.shift[HORIZONTAL] / (n as f64 * hopper.time_step()),
        mean_com_speed: vsum / n.max(1) as f64,
        average_cost: cycle.average_cost,
        max_dynamics_residual: cycle.max_dynamics_residual,
        contact_steps: contact,
        flight_steps: n - contact,
        com_height_range: [lo, hi],
        max_torque: cycle.controls.iter().map(|u| u.amax()).fold(0.0, f64::max),
        angle_ranges: std::array::from_fn(|k| {
            cycle
                .states
                .iter()
                .fold([f64::INFINITY, f64::NEG_INFINITY], |r, x| {
                    [r[0].min(x[2 + k]), r[1].max(x[2 + k])]
                })
        }),
        airborne_steps: cycle
            .states
            .iter()
            .filter(|x| hopper.clearance(x) > AIRBORNE_CLEARANCE)
            .count(),
    }
}

/// The optimised hopping cycle and what it took.
#[derive(Clone, Debug)]
pub struct GaitStage {
    /// The plant at the final contact smoothing.
    pub hopper: Hopper,
    /// The task cost of §VII-B, its target speed calibrated if [`GaitConfig::gait_speed`] is set.
    pub cost: HopperCost,
    /// Every completed release of the speed calibration as `(target speed v*, mean speed)`, in
    /// order; the one closest to [`GaitConfig::gait_speed`] is [`GaitStage::cycle`]. Empty
    /// without calibration.
    pub calibration: Vec<[f64; 2]>,
    /// Whether the calibration reached [`GaitConfig::gait_speed`] within its tolerance with a
    /// completed release (`None`: no calibration asked). `false` means the gait hops at another
    /// speed: the fixed-speed stage or a release stopped early (time budget, non-finite
    /// residual), or the rounds ran out.
    pub speed_calibrated: Option<bool>,
    /// The initial ring.
    pub initial: Ring<Const<NX>>,
    /// The limit cycle (after the release of the shift, if any).
    pub cycle: LimitCycle<Const<NX>, Const<NU>>,
    /// The cycle at the end of the fixed-shift continuation (mean speed [`GaitConfig::speed`]).
    pub fixed_speed_cycle: LimitCycle<Const<NX>, Const<NU>>,
    /// Summary numbers of the fixed-speed cycle.
    pub fixed_speed_summary: GaitSummary,
    /// The optimiser's report, stage by stage: the fixed-speed continuation, then the release
    /// that gave [`GaitStage::cycle`] (its `seconds` count every release).
    pub report: CycleReport,
    /// Summary numbers of the cycle.
    pub summary: GaitSummary,
    /// Wall-clock seconds, initial ring included.
    pub seconds: f64,
}

impl GaitStage {
    /// Average per step of the paper's cost as written (`HopperCost::paper`: weights 10, 0.1,
    /// 0.01, target speed 1 m/s, §VII-B) along the cycle. Equal to [`GaitSummary::average_cost`]
    /// without speed calibration and with the paper's control weight; with calibration, it is
    /// the cost the calibrated gait has in the paper's terms, to compare with
    /// [`GaitStage::fixed_speed_summary`].
    pub fn paper_average_cost(&self) -> f64 {
        let paper = HopperCost::paper(&self.hopper);
        let n = self.cycle.len().max(1) as f64;
        self.cycle
            .states
            .iter()
            .zip(&self.cycle.controls)
            .map(|(x, u)| paper.cost(x, u))
            .sum::<f64>()
            / n
    }
}

/// The cycle optimiser's settings for `config`.
pub fn cycle_options(config: &GaitConfig) -> CycleOptions<Const<NX>, Const<NU>> {
    CycleOptions {
        closure: Closure::Fixed,
        inverse_dynamics: InverseDynamicsOptions {
            weights: config.residual_weights(),
            bounds: config
                .hopper
                .torque_limit
                .value()
                .map(|t| (Vector::<NU>::repeat(-t), Vector::<NU>::repeat(t))),
            second_order: config.exact_derivatives,
            ..Default::default()
        },
        control_derivative: if config.exact_derivatives {
            ControlDerivative::Exact
        } else {
            ControlDerivative::GaussNewton
        },
        lambdas: config.lambdas.clone(),
        residual_tolerance: if config.sigmas.is_empty() { 1e-9 } else { 0.0 },
        max_iterations: config.max_iterations,
        max_seconds: config.max_seconds,
        ..Default::default()
    }
}

/// Stage 1: the optimal hopping limit cycle of §VII-B (§III-B), from the parametric ring of
/// [`initial_ring`], with the penalty continuation on `lambda` and, if
/// [`GaitConfig::sigmas`] is given, on the contact smoothing.
pub fn optimize_gait(config: &GaitConfig) -> Result<GaitStage> {
    config.validate()?;
    let t = Instant::now();
    let first_sigma = config.sigmas.first().copied().unwrap_or(config.hopper.sigma);
    let mut hopper = config.hopper_with_sigma(first_sigma)?;
    let cost = HopperCost {
        target_speed: config.target_speed,
        w_control: config.control_weight,
        ..HopperCost::paper(&hopper)
    };
    let initial = initial_ring(&hopper, config)?;
    let opts = cycle_options(config);
    let sigmas = config.sigmas.clone();
    let base = config.hopper.clone();
    let (cycle, report) =
        cycle::optimize_with(&mut hopper, &cost, &initial, None, &opts, |stage, m| match sigmas
            .get(stage.stage + 1)
        {
            Some(&s) if s != m.config().sigma => match Hopper::new(HopperConfig {
                sigma: s,
                ..base.clone()
            }) {
                Ok(next) => {
                    *m = next;
                    true
                }
                Err(_) => false,
            },
            _ => true,
        })?;
    let fixed_speed_cycle = cycle.clone();
    let fixed_speed_summary = summarize(&hopper, &cycle);
    let completed = |r: &CycleReport| {
        matches!(
            r.stop,
            cycle::StopReason::Completed | cycle::StopReason::ResidualTolerance
        )
    };
    let fixed_ok = completed(&report);
    let mut cost = cost;
    let mut calibration = Vec::new();
    let mut speed_calibrated = config.gait_speed.map(|_| false);
    let (cycle, report) = if config.release_lambdas.is_empty() || !fixed_ok {
        (cycle, report)
    } else {
        let base_cost = cost.clone();
        let h = hopper.time_step();
        // Release the shift under the cost with target `v`, always from the fixed-speed cycle,
        // so that each result depends on `v` only.
        let release = |hopper: &mut Hopper, v: f64, spent: f64| {
            let budget = CycleOptions {
                max_seconds: config.max_seconds.map(|s| (s - spent).max(1e-3)),
                ..opts.clone()
            };
            let c = HopperCost {
                target_speed: v,
                ..base_cost.clone()
            };
            cycle::release_shift(
                hopper,
                &c,
                &fixed_speed_cycle,
                &[HORIZONTAL],
                &config.release_lambdas,
                &budget,
            )
        };
        let speed_of = |c: &LimitCycle<Const<NX>, Const<NU>>| c.shift[HORIZONTAL] / (c.len() as f64 * h);
        let mut v = config.target_speed;
        let (mut best, mut r2) = release(&mut hopper, v, report.seconds)?;
        let mut spent = report.seconds + r2.seconds;
        if let Some(goal) = config.gait_speed {
            let mut best_v = v;
            let out_of_time = |spent: f64| config.max_seconds.is_some_and(|m| spent >= m);
            // Only a release that completed its continuation is a cycle of its `v*`; one that
            // stopped early ends the search (its speed says nothing about `v*`).
            let mut usable = completed(&r2);
            let mut points = if usable {
                vec![[v, speed_of(&best)]]
            } else {
                vec![]
            };
            while usable && points.len() < config.gait_speed_rounds && !out_of_time(spent) {
                let [vk, sk] = points[points.len() - 1];
                if (sk - goal).abs() <= config.gait_speed_tolerance {
                    break;
                }
                // Secant on the speed's response to the target; slope 1 first, kept in
                // [0.25, 4] against a noisy or flat response.
                let slope = match points.len() {
                    1 => 1.0,
                    n => {
                        let [vp, sp] = points[n - 2];
                        let s = (sk - sp) / (vk - vp);
                        if s.is_finite() { s.clamp(0.25, 4.0) } else { 1.0 }
                    }
                };
                v = vk + (goal - sk) / slope;
                let (c, r) = release(&mut hopper, v, spent)?;
                spent += r.seconds;
                usable = completed(&r);
                if !usable {
                    break;
                }
                points.push([v, speed_of(&c)]);
                if (speed_of(&c) - goal).abs() < (speed_of(&best) - goal).abs() {
                    best = c;
                    best_v = v;
                    r2 = r;
                }
            }
            cost.target_speed = best_v;
            calibration = points;
            speed_calibrated =
                Some(completed(&r2) && (speed_of(&best) - goal).abs() <= config.gait_speed_tolerance);
        }
        let mut stages = report.stages;
        for mut st in r2.stages {
            st.stage += stages.len();
            stages.push(st);
        }
        (
            best,
            CycleReport {
                stages,
                stop: r2.stop,
                seconds: spent,
            },
        )
    };
    let summary = summarize(&hopper, &cycle);
    Ok(GaitStage {
        hopper,
        cost,
        calibration,
        speed_calibrated,
        initial,
        cycle,
        fixed_speed_cycle,
        fixed_speed_summary,
        report,
        summary,
        seconds: t.elapsed().as_secs_f64(),
    })
}

/// How the plant is driven along the cycle in [`track_cycle`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Tracking {
    /// The cycle's controls in time order, no feedback.
    OpenLoop,
    /// Time-indexed local feedback `u(i) + K(i) (x - x(i))`, `i = t mod N` (the gains of the
    /// value fit, eq. 12).
    TimeIndexed,
    /// The locally-linear policy of Fig. 3B: the gains of the nearest cycle point
    /// ([`ValueModel::linear_feedback`]).
    Nearest,
}

/// How far the plant drifted from the cycle in [`track_cycle`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrackingReport {
    /// The policy.
    pub tracking: Tracking,
    /// Cycles simulated.
    pub cycles: usize,
    /// `|x(kN) - x(0) - k shift|` after every cycle `k = 1..` (Euclidean, state units).
    pub drift: Vec<f64>,
    /// Largest `|x(t) - x(t mod N) - floor(t/N) shift|` over the run.
    pub max_deviation: f64,
    /// Mean horizontal centre-of-mass speed over the run (m/s).
    pub mean_speed: f64,
    /// Lowest centre-of-mass height over the run (m).
    pub min_com_height: f64,
}

/// Stage 2: simulate `plant` from the cycle's first state for `cycles` periods under
/// `tracking`, and measure the drift away from the cycle (the cycle's own controls with the
/// value fit's gains). A plant state that turns non-finite ends the run with an error.
pub fn track_cycle<D: Dynamics<Const<NX>, Const<NU>>>(
    plant: &D,
    com: &Hopper,
    value: &ValueModel<Const<NX>, Const<NU>>,
    cycles: usize,
    tracking: Tracking,
) -> Result<TrackingReport> {
    let n = value.len();
    if n == 0 {
        return Err(Error::invalid("value", "the value model has no cycle points"));
    }
    if cycles == 0 {
        return Err(Error::invalid("cycles", "must be at least 1"));
    }
    let weights = value.default_weights();
    let x0 = value.states[0];
    let mut x = x0;
    let mut drift = Vec::with_capacity(cycles);
    let (mut max_dev, mut zmin): (f64, f64) = (0.0, com.com(&x).0[1]);
    let start_x = com.com(&x).0[0];
    for t in 0..cycles * n {
        let i = t % n;
        let k = (t / n) as f64;
        let reference = value.states[i] + value.shift * k;
        max_dev = max_dev.max((x - reference).norm());
        let u = match tracking {
            Tracking::OpenLoop => value.controls[i],
            Tracking::TimeIndexed => value.controls[i] + value.gains[i] * value.delta(i, &x),
            Tracking::Nearest => value.linear_feedback(&x, &weights),
        };
        x = plant.step(&x, &u);
        if !x.iter().all(|v| v.is_finite()) {
            return Err(Error::NonFinite(format!("the plant state at step {}", t + 1)));
        }
        zmin = zmin.min(com.com(&x).0[1]);
        if (t + 1) % n == 0 {
            drift.push((x - x0 - value.shift * (k + 1.0)).norm());
        }
    }
    let duration = (cycles * n) as f64 * com.time_step();
    Ok(TrackingReport {
        tracking,
        cycles,
        drift,
        max_deviation: max_dev,
        mean_speed: (com.com(&x).0[0] - start_x) / duration,
        min_com_height: zmin,
    })
}

/// The value models around the cycle and what they took.
#[derive(Clone, Debug)]
pub struct ValueStage {
    /// The least-squares models (§VI-B), initialised from the backward integration.
    pub value: ValueModel<Const<NX>, Const<NU>>,
    /// The backward integration's fit (§VI, several rounds of eq. 4).
    pub backward: FitReport,
    /// The least-squares fit.
    pub least_squares: FitReport,
    /// Seconds of the backward integration.
    pub backward_seconds: f64,
    /// Seconds of the least-squares fit.
    pub least_squares_seconds: f64,
}

/// The value-fit settings of the hopper: invariant along the horizontal position; the three
/// angles periodic (the model has no joint limits, so a joint a full turn away is the same
/// pose; the cycle's upper leg itself turns a full circle).
pub fn value_options(second_order: bool) -> ValueFitOptions {
    ValueFitOptions {
        second_order,
        invariant: vec![HORIZONTAL],
        periodic: vec![2, 3, 4],
        ..ValueFitOptions::default()
    }
}

/// Stage 3: the quadratic value models around the cycle (§VI): `value::least_squares`
/// initialised from `value::backward_integration`, invariant along the horizontal position.
pub fn fit_value<D, C>(
    dynamics: &D,
    cost: &C,
    cycle: &LimitCycle<Const<NX>, Const<NU>>,
    options: &ValueFitOptions,
) -> Result<ValueStage>
where
    D: Dynamics<Const<NX>, Const<NU>>,
    C: RunningCost<Const<NX>, Const<NU>>,
{
    let t = Instant::now();
    let (init, backward) = value::backward_integration(dynamics, cost, cycle, options)?;
    let backward_seconds = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let (value, least_squares) = value::least_squares(dynamics, cost, cycle, Some(&init), options)?;
    Ok(ValueStage {
        value,
        backward,
        least_squares,
        backward_seconds,
        least_squares_seconds: t.elapsed().as_secs_f64(),
    })
}

/// Factor on the terminal Hessians `V~xx(i)` of the hopper's IHMPC
/// ([`IhmpcOptions::terminal_hessian_scale`]). With the iLQR value models the default cycle's
/// controls are a saddle of the 10-step planning objective at 14 of the 40 phases (smallest
/// eigenvalue of its control Hessian -1.34, docs/hopper-ihmpc.md); a factor of 100 leaves one
/// phase at -4.3e-3 (none on the 0.711 m/s gait of the uncalibrated cost), and IHMPC then holds
/// the gait in one iteration per step.
pub const TERMINAL_HESSIAN_SCALE: f64 = 100.0;

/// The hopper's IHMPC settings (§V, §VII-B): one warm-started DDP iteration per control step
/// (the planner contract of MuJoCo MPC; the paper allows up to 5 iterations or 50 ms, and on the
/// default physics more iterations neither hold the gait better nor recover more starts,
/// docs/hopper-ihmpc.md), an iLQR planner (the value models are iLQR fits, [`value_options`]),
/// the terminal Hessians scaled by [`TERMINAL_HESSIAN_SCALE`], and every step started from the
/// cheapest of the shifted plan and the two cold-start guesses
/// ([`IhmpcOptions::restart_every_step`]: without it 16-22 of 30 recovery starts hop again
/// instead of 30, docs/hopper-ihmpc.md).
pub fn ihmpc_options(horizon: usize) -> IhmpcOptions<Const<NU>> {
    let mut o = IhmpcOptions::paper(horizon);
    o.ddp.max_iterations = 1;
    o.ddp.second_order = false;
    o.terminal_hessian_scale = TERMINAL_HESSIAN_SCALE;
    o.restart_every_step = true;
    o
}

/// What a closed-loop IHMPC run did.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MpcReport {
    /// Control steps simulated.
    pub steps: usize,
    /// Mean horizontal centre-of-mass speed (m/s).
    pub mean_speed: f64,
    /// Mean running cost per step along the run.
    pub average_cost: f64,
    /// Median and largest wall-clock seconds of one planning call.
    pub median_plan_seconds: f64,
    /// Largest planning time (s).
    pub max_plan_seconds: f64,
    /// Mean DDP iterations per planning call.
    pub mean_iterations: f64,
    /// Planning calls that returned an error (the previous plan was kept).
    pub failed_plans: usize,
    /// Lowest and highest centre-of-mass height (m).
    pub com_height_range: [f64; 2],
}

/// Stage 4: closed-loop IHMPC (§V) on `plant` from `start` for `steps` control steps, the
/// planner using `model` (the model it was fitted with) and `options`.
pub fn run_ihmpc<D, P>(
    model: D,
    plant: &P,
    cost: &HopperCost,
    value: ValueModel<Const<NX>, Const<NU>>,
    options: IhmpcOptions<Const<NU>>,
    start: &Vector<NX>,
    steps: usize,
) -> Result<(MpcReport, Vec<Vector<NX>>)>
where
    D: Dynamics<Const<NX>, Const<NU>>,
    P: Dynamics<Const<NX>, Const<NU>>,
{
    if steps == 0 {
        return Err(Error::invalid("steps", "must be at least 1"));
    }
    let mut mpc = Ihmpc::new(model, cost.clone(), value, options)?;
    let run = super::hopper_trials::simulate(&mut mpc, plant, start, steps, &[])?;
    if let Some(t) = run.diverged_at {
        return Err(Error::NonFinite(format!("the plant state at step {t}")));
    }
    let states = run.states;
    let total: f64 = states
        .iter()
        .zip(&run.controls)
        .map(|(x, u)| cost.cost(x, u))
        .sum();
    let (lo, hi) = states
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), x| {
            let z = cost.hopper.com(x).0[1];
            (l.min(z), h.max(z))
        });
    let mut times = run.plan_seconds;
    times.sort_by(f64::total_cmp);
    let duration = steps as f64 * cost.hopper.time_step();
    let report = MpcReport {
        steps,
        mean_speed: (cost.hopper.com(&states[steps]).0[0] - cost.hopper.com(start).0[0]) / duration,
        average_cost: total / steps as f64,
        median_plan_seconds: times[times.len() / 2],
        max_plan_seconds: times[times.len() - 1],
        mean_iterations: run.iterations.iter().sum::<usize>() as f64 / steps as f64,
        failed_plans: run.failed_plans,
        com_height_range: [lo, hi],
    };
    Ok((report, states))
}

/// The open-loop terms `k(i) = -Q_uu^-1 Q_u` of the backward step (eq. 12) along the cycle with
/// the fitted value models (iLQR coefficients, eq. 11 without the tensor terms): zero at every
/// point when the cycle's controls are optimal for the value models, which is the condition for
/// IHMPC started on the cycle to stay on it. Returns `max_i |k(i)|` and `max_i |Q_u(i)|`.
pub fn cycle_stationarity<D, C>(
    dynamics: &D,
    cost: &C,
    value: &ValueModel<Const<NX>, Const<NU>>,
    mu: f64,
) -> (f64, f64)
where
    D: Dynamics<Const<NX>, Const<NU>>,
    C: RunningCost<Const<NX>, Const<NU>>,
{
    let n = value.len();
    let (mut kmax, mut qmax): (f64, f64) = (0.0, 0.0);
    for i in 0..n {
        let j = (i + 1) % n;
        let lin = dynamics.linearize(&value.states[i], &value.controls[i]);
        let c = cost.quadratize(&value.states[i], &value.controls[i]);
        let q = ihmpc::ddp::q_coefficients(&lin, &c, &value.vx[j], &value.vxx[j], None);
        qmax = qmax.max(q.qu.amax());
        match ihmpc::ddp::backward_step(&q, mu, None) {
            Some(b) => kmax = kmax.max(b.k.amax()),
            None => kmax = f64::INFINITY,
        }
    }
    (kmax, qmax)
}

/// Smallest eigenvalue of the Hessian, with respect to all `2 hz` controls, of the planner's
/// objective (rollout cost plus the IHMPC terminal cost with Hessian factor `scale`) at the
/// cycle's controls from cycle point `p`, by central differences (step 1e-3 N m). Negative: the
/// cycle is a saddle of the planning problem (§V), and IHMPC started on it leaves it.
pub fn planner_curvature(
    gait: &GaitStage,
    value: &ihmpc::value::ValueModel<Const<10>, Const<2>>,
    scale: f64,
    p: usize,
    hz: usize,
) -> f64 {
    use ihmpc::model::{Dynamics, RunningCost, TerminalCost};
    let weights = value.default_weights();
    let scratch = ihmpc::controller::TerminalScratch::new(Const::<10>);
    let terminal = ihmpc::controller::CycleTerminal {
        value,
        weights: &weights,
        hessian_scale: scale,
        soft_phase: None,
        scratch: &scratch,
    };
    let n = value.len();
    let u0: Vec<f64> = (0..hz)
        .flat_map(|k| {
            let u = gait.cycle.controls[(p + k) % n];
            [u[0], u[1]]
        })
        .collect();
    let j = |u: &[f64]| {
        let mut x = gait.cycle.states[p];
        let mut s = 0.0;
        for k in 0..hz {
            let uk = ihmpc::model::Vector::<2>::new(u[2 * k], u[2 * k + 1]);
            s += gait.cost.cost(&x, &uk);
            x = gait.hopper.step(&x, &uk);
        }
        s + terminal.cost(&x)
    };
    let m = 2 * hz;
    let h = 1e-3;
    let at = |a: usize, da: f64, b: usize, db: f64| {
        let mut u = u0.clone();
        u[a] += da;
        u[b] += db;
        j(&u)
    };
    let mut hess = nalgebra::DMatrix::<f64>::zeros(m, m);
    for a in 0..m {
        for b in a..m {
            let v = (at(a, h, b, h) - at(a, h, b, -h) - at(a, -h, b, h) + at(a, -h, b, -h)) / (4.0 * h * h);
            hess[(a, b)] = v;
            hess[(b, a)] = v;
        }
    }
    hess.symmetric_eigenvalues().min()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gait_settings_beyond_their_bounds_are_refused() {
        let d = GaitConfig::default;
        for (c, field) in [
            (
                GaitConfig {
                    gait_speed: Some(1e6),
                    ..d()
                },
                "gait_speed",
            ),
            (
                GaitConfig {
                    target_speed: -1e3,
                    ..d()
                },
                "target_speed",
            ),
            (
                GaitConfig {
                    steps: MAX_CYCLE_STEPS + 1,
                    ..d()
                },
                "steps",
            ),
            (
                GaitConfig {
                    gait_speed_rounds: MAX_STAGES + 1,
                    ..d()
                },
                "gait_speed_rounds",
            ),
            (
                GaitConfig {
                    lambdas: vec![1.0; MAX_STAGES + 1],
                    ..d()
                },
                "lambdas",
            ),
            (
                GaitConfig {
                    max_iterations: MAX_ITERATIONS + 1,
                    ..d()
                },
                "max_iterations",
            ),
            (
                GaitConfig {
                    max_seconds: Some(f64::INFINITY),
                    ..d()
                },
                "max_seconds",
            ),
        ] {
            let e = c.validate().unwrap_err().to_string();
            assert!(e.contains(field), "{field}: {e}");
        }
        assert!(d().validate().is_ok());
    }

    #[test]
    fn zigzag_leg_places_the_centre_of_mass() {
        let h = Hopper::paper();
        for target in [[0.0, 0.6], [0.2, 0.55], [-0.15, 0.35], [0.05, 0.3]] {
            let leg = leg_for_offset(&h, target, [0.3, 0.0]).unwrap();
            let c = com_offset(&h, leg[0], leg[1]);
            assert!(
                (c[0] - target[0]).abs() < 1e-9 && (c[1] - target[1]).abs() < 1e-9,
                "{target:?}"
            );
            // Foot and upper leg parallel, lower leg mirrored about the lean.
            let t = zigzag(leg[0], leg[1]);
            assert!((t[0] + t[1] + t[2] - t[0]).abs() < 1e-15);
            assert!((t[0] + t[1] - (leg[1] - leg[0])).abs() < 1e-15);
        }
        // The straight chain's centre of mass is 0.635 m from the foot sphere: beyond reach.
        let e = leg_for_offset(&h, [0.0, 0.7], [0.3, 0.0])
            .unwrap_err()
            .to_string();
        assert!(e.contains("initial hopping ring"), "{e}");
    }

    #[test]
    fn residual_weights_scale_positions_by_the_step() {
        let w = GaitConfig::default().residual_weights();
        for i in 0..NX {
            assert_eq!(w[i], if i < 5 { 50.0 } else { 1.0 });
        }
    }
}
