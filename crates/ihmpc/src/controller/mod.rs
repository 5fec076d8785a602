//! Infinite-horizon model predictive control (paper §V).
//!
//! A finite-horizon DDP ([`crate::ddp`]) whose terminal cost is the quadratic model of the
//! infinite-horizon value function around the limit cycle ([`crate::value`]). By the identity
//! `V~(x(1)) = V(x(1), 1) + V~(x(N)) + const` (§V), a short horizon then plans for the infinite
//! one, as long as the plan ends near the cycle.
//!
//! **Terminal cost.** [`CycleTerminal`] evaluates, at a terminal state `x`, the model of the
//! cycle point `i*` nearest to `x` in a scaled metric (by default each coordinate in units of
//! its spread over the cycle, invariant coordinates such as a walker's horizontal position
//! ignored): `v~(i*) + dx^T V~x(i*) + 1/2 dx^T V~xx(i*) dx`, `dx = x - x(i*)` taken modulo the
//! translation. The constant terms `v~(i)` make the models of different phases comparable, so
//! the choice of `i*` may change from one evaluation to the next.
//!
//! **Terminal curvature.** The value models of an iLQR fit omit the dynamics-curvature terms
//! `V_x . f_xx` of eq. (11c), while the planner's own rollouts carry them. Around a cycle where
//! those terms matter, the cycle's controls can then be a saddle of the finite-horizon objective
//! (stationary, with negative curvature), and DDP leaves the cycle even when started on it.
//! [`IhmpcOptions::terminal_hessian_scale`] multiplies `V~xx(i*)` in the terminal cost: the value
//! and gradient on the cycle are unchanged, so the cycle's controls stay stationary, while plans
//! that end away from the cycle are penalised more, which restores a minimum there.
//!
//! **Far field** (beyond the paper): with [`crate::value::ValueModel::far`] (and `far_cubic`)
//! set, the model of `i*` gets the term `beta(i*) s^2 + s (c(i*) . dx)`, `s = 1/2 dx^T W dx` in
//! the metric of the nearest-point search, which leaves the value, gradient and Hessian on the cycle unchanged and raises the
//! terminal cost away from it ([`far_field`] fits the coefficients).
//!
//! **Planner contract** (as in MuJoCo MPC): [`Ihmpc::plan`] performs one warm-started
//! improvement within an iteration and time budget and leaves a policy — nominal states and
//! controls plus feedback gains — from which [`Ihmpc::action`] reads the control to apply. The
//! warm start of the next call is the previous plan shifted by one step (§IV), its last control
//! the cycle's control at `i*`, the phase of the previous plan's terminal state. The first call
//! (and any call whose warm start no longer rolls out) starts cold, from the cheaper of two
//! guesses: the rollout of the cycle's locally-linear feedback policy, and the cycle's controls
//! from the phase nearest to the state, open loop.

pub mod closed_loop;
pub mod far_field;

use crate::ddp::{Ddp, DdpOptions, SolveSummary, WarmStart};
use crate::error::{Error, Result};
use crate::model::{
    Alloc, Allocator, DefaultAllocator, Dim, Dynamics, MatrixOf, NoTerminalCost, RunningCost, TerminalCost,
    VectorOf, zeros, zeros_mat,
};
use crate::value::ValueModel;

/// The terminal cost of IHMPC: the value model of the nearest cycle point.
#[derive(Clone, Copy, Debug)]
pub struct CycleTerminal<'a, X: Dim, U: Dim>
where
    DefaultAllocator: Alloc<X, U>,
{
    /// The quadratic models around the cycle.
    pub value: &'a ValueModel<X, U>,
    /// Metric weights of the nearest-point search.
    pub weights: &'a VectorOf<X>,
    /// Factor applied to the Hessians `V~xx(i)` ([`IhmpcOptions::terminal_hessian_scale`]).
    pub hessian_scale: f64,
    /// A soft minimum over the phases near `i*` instead of the model of `i*` alone
    /// ([`SoftPhase`]; `None`: the paper's nearest point).
    pub soft_phase: Option<SoftPhase>,
    /// Scratch of the evaluations ([`TerminalScratch::new`]).
    pub scratch: &'a TerminalScratch<X>,
}

/// A smooth choice of phase for the terminal cost (beyond the paper): the soft minimum
/// `m - tau ln sum_i exp(-(V_i(x) - m) / tau)`, `m = min_i V_i(x)`, of the models `V_i` of the
/// `2 window + 1` phases around the nearest point `i*`. Its gradient is the softmax-weighted
/// mean of theirs; its Hessian the weighted mean of theirs (the exact Hessian's negative
/// covariance term left out, as Gauss-Newton leaves out curvature, so that it stays a sum of
/// the models' Hessians). As `tau -> 0` it is the minimum over the window, and the terminal
/// cost no longer jumps when `i*` changes.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SoftPhase {
    /// Phases on each side of `i*`.
    pub window: usize,
    /// Temperature `tau > 0` (units of cost).
    pub temperature: f64,
}

/// The scratch vectors of a [`CycleTerminal`], sized once for states of dimension `X`, so that
/// evaluating the terminal cost allocates nothing: the planner owns one and lends it to the
/// terminal cost of every solve. (A mutex, uncontended, so that a planner can be shared
/// between threads that each clone it; a clone gets scratch of its own.)
#[derive(Debug)]
pub struct TerminalScratch<X: Dim>(Scratch<X>)
where
    DefaultAllocator: Allocator<X> + Allocator<X, X>;

/// The temporaries, and the gradient and Hessian that [`TerminalCost::cost`] writes.
type Parts<X> = (Temporaries<X>, VectorOf<X>, MatrixOf<X, X>);
type Scratch<X> = std::sync::Mutex<Parts<X>>;

impl<X: Dim> Clone for TerminalScratch<X>
where
    DefaultAllocator: Allocator<X> + Allocator<X, X>,
{
    fn clone(&self) -> Self {
        TerminalScratch::new(self.lock().1.shape_generic().0)
    }
}

/// The temporaries of one evaluation (the gradient and Hessian of [`TerminalCost::cost`] are
/// written beside them in [`TerminalScratch`]).
#[derive(Clone, Debug)]
struct Temporaries<X: Dim>
where
    DefaultAllocator: Allocator<X> + Allocator<X, X>,
{
    d: VectorOf<X>,
    hd: VectorOf<X>,
    g: VectorOf<X>,
    h: MatrixOf<X, X>,
    /// The soft phase's model values (its window's size once used).
    values: Vec<f64>,
}

impl<X: Dim> TerminalScratch<X>
where
    DefaultAllocator: Allocator<X> + Allocator<X, X>,
{
    /// Scratch for states of dimension `x`.
    pub fn new(x: X) -> Self {
        let temporaries = Temporaries {
            d: zeros(x),
            hd: zeros(x),
            g: zeros(x),
            h: zeros_mat(x, x),
            values: Vec::new(),
        };
        TerminalScratch(std::sync::Mutex::new((temporaries, zeros(x), zeros_mat(x, x))))
    }

    /// The scratch (a panic of another holder leaves nothing that needs repair: every
    /// evaluation overwrites what it reads).
    fn lock(&self) -> std::sync::MutexGuard<'_, Parts<X>> {
        self.0.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
    }
}

impl<X: Dim, U: Dim> CycleTerminal<'_, X, U>
where
    DefaultAllocator: Alloc<X, U>,
{
    /// Value of the model of cycle point `i` at `x`, with the Hessian scaled and the far field
    /// added: `v~(i) + dx^T V~x(i) + s/2 dx^T V~xx(i) dx + far(i)`; its gradient into `g`, its
    /// Hessian into `h` (`d`, `hd`: scratch).
    fn point_model(
        &self,
        i: usize,
        x: &VectorOf<X>,
        [d, hd]: [&mut VectorOf<X>; 2],
        g: &mut VectorOf<X>,
        h: &mut MatrixOf<X, X>,
    ) -> f64 {
        self.value.delta_into(i, x, d);
        h.copy_from(&self.value.vxx[i]);
        *h *= self.hessian_scale;
        h.mul_to(d, hd);
        let v = self.value.v[i] + d.dot(&self.value.vx[i]) + 0.5 * d.dot(hd);
        g.copy_from(&self.value.vx[i]);
        *g += &*hd;
        v + self.value.far_field(i, d, self.weights, g, h)
    }

    /// The terminal model at `x`, its gradient into `g` and Hessian into `h`: that of the
    /// nearest cycle point `i*`, or the soft minimum around it ([`SoftPhase`]).
    fn model_into(
        &self,
        x: &VectorOf<X>,
        s: &mut Temporaries<X>,
        g: &mut VectorOf<X>,
        h: &mut MatrixOf<X, X>,
    ) -> f64 {
        let i = self.value.nearest(x, self.weights);
        let Some(soft) = self.soft_phase else {
            return self.point_model(i, x, [&mut s.d, &mut s.hd], g, h);
        };
        let n = self.value.len();
        let w = soft.window.min((n - 1) / 2);
        let phase = |k: usize| (i + n + k - w) % n;
        // The window's values, then its gradients and Hessians weighted by their softmax.
        s.values.clear();
        for k in 0..=2 * w {
            let v = self.point_model(phase(k), x, [&mut s.d, &mut s.hd], &mut s.g, &mut s.h);
            s.values.push(v);
        }
        let m = s.values.iter().copied().fold(f64::INFINITY, f64::min);
        for v in &mut s.values {
            *v = (-(*v - m) / soft.temperature).exp();
        }
        let z: f64 = s.values.iter().sum();
        g.fill(0.0);
        h.fill(0.0);
        for k in 0..=2 * w {
            self.point_model(phase(k), x, [&mut s.d, &mut s.hd], &mut s.g, &mut s.h);
            let wk = s.values[k] / z;
            g.axpy(wk, &s.g, 1.0);
            for (hij, sij) in h.iter_mut().zip(s.h.iter()) {
                *hij += sij * wk;
            }
        }
        m - soft.temperature * z.ln()
    }
}

/// Evaluations write into the planner's [`TerminalScratch`] and the solver's buffers: nothing is
/// allocated, for either kind of sizes.
impl<X: Dim, U: Dim> TerminalCost<X> for CycleTerminal<'_, X, U>
where
    DefaultAllocator: Alloc<X, U>,
{
    fn cost(&self, x: &VectorOf<X>) -> f64 {
        let (s, g, h) = &mut *self.scratch.lock();
        self.model_into(x, s, g, h)
    }
    fn quadratize(&self, x: &VectorOf<X>) -> (f64, VectorOf<X>, MatrixOf<X, X>) {
        let dim = x.shape_generic().0;
        let (mut g, mut h) = (zeros(dim), zeros_mat(dim, dim));
        let v = self.quadratize_into(x, &mut g, &mut h);
        (v, g, h)
    }
    fn quadratize_into(&self, x: &VectorOf<X>, g: &mut VectorOf<X>, h: &mut MatrixOf<X, X>) -> f64 {
        self.model_into(x, &mut self.scratch.lock().0, g, h)
    }
}

/// Which terminal cost the planner uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Terminal {
    /// The infinite-horizon value model: IHMPC (§V).
    Value,
    /// No terminal cost: plain finite-horizon MPC (§IV).
    None,
}

/// Settings of the receding-horizon planner.
#[derive(Clone, Debug, PartialEq)]
pub struct IhmpcOptions<U: Dim>
where
    DefaultAllocator: Allocator<U>,
{
    /// Planning horizon (number of controls).
    pub horizon: usize,
    /// The DDP settings of one planning call; `max_iterations` and `max_seconds` are the
    /// per-step budgets (the paper: 5 iterations or 50 ms).
    pub ddp: DdpOptions<U>,
    /// Terminal cost.
    pub terminal: Terminal,
    /// Factor `s >= 1` on the terminal Hessians `V~xx(i)` (module docs, "Terminal curvature");
    /// 1 is the paper's terminal cost.
    pub terminal_hessian_scale: f64,
    /// Compare, at every call, the shifted warm start with the two cold-start guesses (module
    /// docs) and start from the cheapest by planning cost; `false` (the paper's MPC) always
    /// starts from the shifted plan. Costs one extra rollout per guess and lets the planner
    /// leave a local minimum of the finite-horizon problem when a guess toward the cycle is
    /// cheaper.
    pub restart_every_step: bool,
}

impl<U: Dim> IhmpcOptions<U>
where
    DefaultAllocator: Allocator<U>,
{
    /// The paper's settings for a given horizon: full DDP, at most 5 iterations or 50 ms.
    pub fn paper(horizon: usize) -> Self {
        IhmpcOptions {
            horizon,
            ddp: DdpOptions {
                max_iterations: 5,
                max_seconds: Some(0.05),
                ..DdpOptions::default()
            },
            terminal: Terminal::Value,
            terminal_hessian_scale: 1.0,
            restart_every_step: false,
        }
    }
}

/// The IHMPC planner: owns its DDP workspace and the value model; borrows nothing mutable.
#[derive(Clone, Debug)]
pub struct Ihmpc<D, C, X: Dim, U: Dim>
where
    DefaultAllocator: Alloc<X, U>,
{
    dynamics: D,
    cost: C,
    value: ValueModel<X, U>,
    weights: VectorOf<X>,
    terminal: Terminal,
    hessian_scale: f64,
    ddp: Ddp<X, U>,
    warm: bool,
    phase: usize,
    init: Vec<VectorOf<U>>,
    scratch: Vec<VectorOf<U>>,
    /// The states of the rollout of `init` (valid when `init_rolled`) and of `scratch`.
    init_states: Vec<VectorOf<X>>,
    scratch_states: Vec<VectorOf<X>>,
    /// Scratch of the feedback policy's rollout.
    dx: VectorOf<X>,
    init_rolled: bool,
    restart: bool,
    soft_phase: Option<SoftPhase>,
    terminal_scratch: TerminalScratch<X>,
}

/// The initial control sequences [`Ihmpc`] compares.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Start {
    Current,
    Feedback,
    Cycle,
}

impl<D, C, X: Dim, U: Dim> Ihmpc<D, C, X, U>
where
    D: Dynamics<X, U>,
    C: RunningCost<X, U>,
    DefaultAllocator: Alloc<X, U>,
{
    /// A planner for `dynamics` and `cost` with the value model `value` (§VI).
    pub fn new(dynamics: D, cost: C, value: ValueModel<X, U>, options: IhmpcOptions<U>) -> Result<Self> {
        if value.is_empty() {
            return Err(Error::invalid("value", "the value model has no cycle points"));
        }
        let (xd, ud) = dynamics.dims();
        let sizes_match = value.shift.len() == xd.value()
            && value.states.iter().all(|x| x.len() == xd.value())
            && value.controls.iter().all(|u| u.len() == ud.value());
        if !sizes_match {
            return Err(Error::invalid(
                "value",
                format!(
                    "the value model's states or controls are not of the model's sizes ({} states, {} controls)",
                    xd.value(),
                    ud.value()
                ),
            ));
        }
        let scale = options.terminal_hessian_scale;
        if !(scale.is_finite() && scale >= 1.0) {
            return Err(Error::invalid(
                "terminal_hessian_scale",
                format!("must be finite and at least 1, got {scale}"),
            ));
        }
        let weights = value.default_weights();
        let ddp = Ddp::with_dims(xd, ud, options.horizon, options.ddp)?;
        Ok(Ihmpc {
            dynamics,
            cost,
            weights,
            terminal: options.terminal,
            hessian_scale: scale,
            init: vec![zeros(ud); options.horizon],
            scratch: vec![zeros(ud); options.horizon],
            init_states: vec![zeros(xd); options.horizon + 1],
            scratch_states: vec![zeros(xd); options.horizon + 1],
            dx: zeros(xd),
            init_rolled: false,
            restart: options.restart_every_step,
            ddp,
            value,
            warm: false,
            phase: 0,
            soft_phase: None,
            terminal_scratch: TerminalScratch::new(xd),
        })
    }

    /// Choose the terminal model's phase softly ([`SoftPhase`], beyond the paper) or, with
    /// `None`, as the paper does (the nearest cycle point).
    pub fn set_soft_phase(&mut self, soft: Option<SoftPhase>) -> Result<()> {
        if let Some(s) = soft
            && !(s.temperature.is_finite() && s.temperature > 0.0)
        {
            return Err(Error::invalid(
                "soft_phase.temperature",
                "must be finite and positive",
            ));
        }
        self.soft_phase = soft;
        Ok(())
    }

    /// Replace the metric weights of the nearest-cycle-point search.
    pub fn set_weights(&mut self, weights: VectorOf<X>) -> Result<()> {
        if weights.len() != self.weights.len() {
            return Err(Error::Dimension {
                field: "weights".into(),
                expected: self.weights.len(),
                got: weights.len(),
            });
        }
        if weights.iter().any(|w| !(w.is_finite() && *w >= 0.0)) {
            return Err(Error::invalid("weights", "must be finite and non-negative"));
        }
        self.weights = weights;
        Ok(())
    }

    /// The metric weights of the nearest-cycle-point search.
    pub fn weights(&self) -> &VectorOf<X> {
        &self.weights
    }

    /// Set the far field of the value model ([`ValueModel::far`], [`ValueModel::far_cubic`];
    /// module docs, "Far field"): per cycle point a finite `beta >= 0` (or none) and a finite
    /// cubic vector of the state's size (or none).
    pub fn set_far_field(&mut self, field: far_field::FarField<X>) -> Result<()> {
        let n = self.value.len();
        let nx = self.weights.len();
        for (name, len) in [
            ("far_field.quartic", field.quartic.len()),
            ("far_field.cubic", field.cubic.len()),
        ] {
            if len != 0 && len != n {
                return Err(Error::Dimension {
                    field: name.into(),
                    expected: n,
                    got: len,
                });
            }
        }
        if field.quartic.iter().any(|b| !(b.is_finite() && *b >= 0.0)) {
            return Err(Error::invalid(
                "far_field.quartic",
                "must be finite and non-negative",
            ));
        }
        if field
            .cubic
            .iter()
            .any(|c| c.len() != nx || !c.iter().all(|v| v.is_finite()))
        {
            return Err(Error::invalid(
                "far_field.cubic",
                format!("must be finite vectors of {nx} entries"),
            ));
        }
        self.value.far = field.quartic;
        self.value.far_cubic = field.cubic;
        Ok(())
    }

    /// The value model.
    pub fn value(&self) -> &ValueModel<X, U> {
        &self.value
    }

    /// The DDP workspace: the current plan, its gains and value models.
    pub fn workspace(&self) -> &Ddp<X, U> {
        &self.ddp
    }

    /// The phase `i*` of the cycle point nearest to the current plan's terminal state.
    pub fn phase(&self) -> usize {
        self.phase
    }

    /// Forget the warm start: the next [`Ihmpc::plan`] starts from the cycle's linear feedback.
    pub fn reset(&mut self) {
        self.warm = false;
        self.ddp.reset_regularization();
    }

    /// Plan from the current state `x`: one warm-started DDP improvement within the budgets.
    /// On error (non-finite state, a rollout that diverges) the previous plan is kept.
    ///
    /// A warm start whose rollout fails (its states or cost not finite) falls back to a cold
    /// start, as does the first call.
    pub fn plan(&mut self, x: &VectorOf<X>) -> Result<SolveSummary> {
        if x.len() != self.weights.len() {
            return Err(Error::Dimension {
                field: "state given to the planner".into(),
                expected: self.weights.len(),
                got: x.len(),
            });
        }
        if !x.iter().all(|v| v.is_finite()) {
            return Err(Error::NonFinite("state given to the planner".into()));
        }
        let summary = if self.warm {
            let n = self.value.len();
            // The appended control acts at the previous plan's terminal state, whose nearest
            // cycle point is `phase`.
            self.ddp.shift(&self.value.controls[self.phase % n]);
            let warm = if self.restart {
                self.pick_start(x, true);
                self.solve_from_init(x)
            } else {
                self.solve(x, WarmStart::Current)
            };
            warm.or_else(|_| self.cold_start(x))
        } else {
            self.cold_start(x)
        }?;
        self.warm = true;
        self.phase = self
            .value
            .nearest(&self.ddp.states()[self.ddp.horizon()], &self.weights);
        Ok(summary)
    }

    /// Solve from the cheapest of two initial control sequences (planning cost: running
    /// costs plus terminal cost of the rollout): the rollout of the cycle's locally-linear
    /// feedback policy (paper Fig. 3B), and the cycle's own controls from the phase nearest to
    /// `x`, open loop. Near the cycle the first is the better guess; far from it (a hopper
    /// lying on the ground) the feedback extrapolates its gains and can ask for torques that
    /// throw the rollout away, and the open-loop controls are the safer start.
    fn cold_start(&mut self, x: &VectorOf<X>) -> Result<SolveSummary> {
        self.ddp.reset_regularization();
        self.pick_start(x, false);
        self.solve_from_init(x)
    }

    /// Solve from the controls in `self.init` (from their rollout, if [`Self::pick_start`]
    /// kept it).
    fn solve_from_init(&mut self, x: &VectorOf<X>) -> Result<SolveSummary> {
        let init = std::mem::take(&mut self.init);
        let states = std::mem::take(&mut self.init_states);
        let warm = if self.init_rolled {
            WarmStart::Rollout {
                states: &states,
                controls: &init,
            }
        } else {
            WarmStart::Controls(&init)
        };
        let s = self.solve(x, warm);
        self.init = init;
        self.init_states = states;
        s
    }

    /// Put into `self.init` the cheapest (planning cost of its rollout from `x`) of: the
    /// current (shifted) plan's controls if `with_current`, the rollout of the cycle's
    /// locally-linear feedback, and the cycle's controls from the phase nearest to `x`. If
    /// every rollout diverges, the feedback rollout is left there for the solver to report.
    fn pick_start(&mut self, x: &VectorOf<X>, with_current: bool) {
        let n = self.value.len();
        let p = self.value.nearest(x, &self.weights);
        let mut best: Option<f64> = None;
        self.init_rolled = false;
        for candidate in [Start::Current, Start::Feedback, Start::Cycle] {
            if candidate == Start::Current && !with_current {
                continue;
            }
            let mut total = 0.0;
            let steps = self.scratch.len();
            self.scratch_states[0].copy_from(x);
            for i in 0..steps {
                let (done, next) = self.scratch_states.split_at_mut(i + 1);
                let (xi, u) = (&done[i], &mut self.scratch[i]);
                match candidate {
                    Start::Current => u.copy_from(&self.ddp.controls()[i]),
                    Start::Feedback => self
                        .value
                        .linear_feedback_into(xi, &self.weights, u, &mut self.dx),
                    Start::Cycle => u.copy_from(&self.value.controls[(p + i) % n]),
                }
                if let Some(l) = &self.ddp.options().limits {
                    l.clamp_mut(u);
                }
                total += self.cost.cost(xi, u);
                self.dynamics.step_into(xi, u, &mut next[0]);
                if !(next[0].iter().all(|v| v.is_finite()) && u.iter().all(|v| v.is_finite())) {
                    total = f64::INFINITY;
                    break;
                }
            }
            if total.is_finite() {
                total += match self.terminal {
                    Terminal::Value => self.terminal_cost().cost(&self.scratch_states[steps]),
                    Terminal::None => 0.0,
                };
            }
            if total.is_finite() && best.is_none_or(|b| total < b) {
                best = Some(total);
                std::mem::swap(&mut self.init, &mut self.scratch);
                std::mem::swap(&mut self.init_states, &mut self.scratch_states);
                self.init_rolled = true;
            } else if best.is_none() && candidate == Start::Feedback {
                self.init.clone_from_slice(&self.scratch);
            }
        }
    }

    fn terminal_cost(&self) -> CycleTerminal<'_, X, U> {
        CycleTerminal {
            value: &self.value,
            weights: &self.weights,
            hessian_scale: self.hessian_scale,
            soft_phase: self.soft_phase,
            scratch: &self.terminal_scratch,
        }
    }

    fn solve(&mut self, x: &VectorOf<X>, warm: WarmStart<'_, X, U>) -> Result<SolveSummary> {
        match self.terminal {
            Terminal::Value => {
                let t = CycleTerminal {
                    value: &self.value,
                    weights: &self.weights,
                    hessian_scale: self.hessian_scale,
                    soft_phase: self.soft_phase,
                    scratch: &self.terminal_scratch,
                };
                self.ddp.solve(&self.dynamics, &self.cost, &t, x, warm)
            }
            Terminal::None => self
                .ddp
                .solve(&self.dynamics, &self.cost, &NoTerminalCost, x, warm),
        }
    }

    /// The control the current policy applies at state `x`: the first planned control plus its
    /// feedback, `u(1) + K(1) (x - x(1))` (eq. 14b with `alpha = 0`). Between two plans this is
    /// the locally-optimal reaction to a state that differs from the planned one.
    pub fn action(&self, x: &VectorOf<X>) -> VectorOf<U> {
        let u = &self.ddp.controls()[0] + &self.ddp.gains()[0] * (x - &self.ddp.states()[0]);
        match &self.ddp.options().limits {
            Some(l) => l.clamp(&u),
            None => u,
        }
    }
}
