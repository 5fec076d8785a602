//! Differential dynamic programming (paper appendix, eqs. 9-14), with the Gauss-Newton
//! (iLQR) variant that drops the second-order dynamics terms.
//!
//! One iteration is
//! 1. the quadratic models of the dynamics and cost along the nominal trajectory;
//! 2. the backward pass: [`backward_step`] from `V_x(N) = l_Nx`, `V_xx(N) = l_Nxx`, which forms
//!    the coefficients `Q` of eq. (11), minimises eq. (10) over `du` (eq. 12, with `Q_uu`
//!    regularised as `Q_uu + mu I`, and by a box QP when controls are bounded) and gives the
//!    value model of eq. (13);
//! 3. the forward pass of eq. (14), `u^ = u + alpha k + K (x^ - x)`, with a backtracking line
//!    search on `alpha` that accepts when the actual reduction is a fraction of the expected one
//!    `-(alpha dV1 + alpha^2 dV2)`.
//!
//! The regularisation follows Tassa's iLQG: it grows on a failed factorisation or a rejected
//! step and shrinks on success. The solver owns all its memory ([`Ddp`] is the workspace, sized
//! for one horizon), so the iteration loop allocates nothing; models are borrowed immutably,
//! and several workspaces may share one model across threads.

pub mod boxqp;
pub mod kernels;

use crate::error::{Error, Result};
use crate::model::{
    Alloc, Contraction, CostQuadratic, Dynamics, Linearization, MatrixOf, RunningCost, TerminalCost,
    VectorOf, all_finite, zeros, zeros_mat,
};
use nalgebra::allocator::Allocator;
use nalgebra::{Const, DefaultAllocator, Dim, DimName};
use std::time::Instant;

/// Box limits on the controls, `lower <= u <= upper`.
#[derive(Clone, Debug, PartialEq)]
pub struct ControlLimits<U: Dim>
where
    DefaultAllocator: Allocator<U>,
{
    /// Lower bounds.
    pub lower: VectorOf<U>,
    /// Upper bounds.
    pub upper: VectorOf<U>,
}

impl<const NU: usize> Copy for ControlLimits<Const<NU>> {}

impl<U: Dim> ControlLimits<U>
where
    DefaultAllocator: Allocator<U>,
{
    /// Limits after checking `lower <= upper`, that both have the same size and that no bound
    /// is NaN.
    pub fn new(lower: VectorOf<U>, upper: VectorOf<U>) -> Result<Self> {
        if lower.len() != upper.len() {
            return Err(Error::Dimension {
                field: "control_limits upper".into(),
                expected: lower.len(),
                got: upper.len(),
            });
        }
        for i in 0..lower.len() {
            if lower[i].is_nan() || upper[i].is_nan() {
                return Err(Error::invalid("control_limits", format!("bound {i} is NaN")));
            }
            if lower[i] > upper[i] {
                return Err(Error::invalid(
                    "control_limits",
                    format!(
                        "lower bound {} exceeds upper bound {} for control {i}",
                        lower[i], upper[i]
                    ),
                ));
            }
        }
        Ok(ControlLimits { lower, upper })
    }

    /// `u` clamped into the box.
    pub fn clamp(&self, u: &VectorOf<U>) -> VectorOf<U> {
        u.zip_zip_map(&self.lower, &self.upper, |x, lo, hi| x.max(lo).min(hi))
    }

    /// `u` clamped into the box in place (the same numbers as [`ControlLimits::clamp`]).
    pub fn clamp_mut(&self, u: &mut VectorOf<U>) {
        for ((x, lo), hi) in u.iter_mut().zip(self.lower.iter()).zip(self.upper.iter()) {
            *x = x.max(*lo).min(*hi);
        }
    }
}

/// Solver settings. The defaults follow common practice (Tassa's iLQG, Crocoddyl).
#[derive(Clone, Debug, PartialEq)]
pub struct DdpOptions<U: Dim>
where
    DefaultAllocator: Allocator<U>,
{
    /// Full second-order DDP (the tensor terms of eqs. 11c-e) when `true`; iLQR / Gauss-Newton
    /// when `false`.
    pub second_order: bool,
    /// Largest number of iterations per [`Ddp::solve`] call.
    pub max_iterations: usize,
    /// Wall-clock budget per call, checked between iterations and between line-search trials.
    pub max_seconds: Option<f64>,
    /// Converged when the expected reduction of a full step is below
    /// `tolerance * (1 + |cost|)`.
    pub tolerance: f64,
    /// Initial regularisation `mu` of `Q_uu + mu I`.
    pub mu_init: f64,
    /// Below this the regularisation is set to zero.
    pub mu_min: f64,
    /// Above this the solver gives up (no descent direction).
    pub mu_max: f64,
    /// Growth factor of the regularisation schedule (Tassa: 1.6).
    pub mu_factor: f64,
    /// Line-search step lengths, tried in order (default: 11 values log-spaced from 1 to 1e-3).
    pub alphas: Vec<f64>,
    /// A step is accepted when `actual / expected` reduction exceeds this.
    pub accept_ratio: f64,
    /// Optional box limits on the controls (projected-Newton box QP in the backward pass).
    pub limits: Option<ControlLimits<U>>,
}

impl<U: Dim> Default for DdpOptions<U>
where
    DefaultAllocator: Allocator<U>,
{
    fn default() -> Self {
        DdpOptions {
            second_order: true,
            max_iterations: 100,
            max_seconds: None,
            tolerance: 1e-10,
            mu_init: 0.0,
            mu_min: 1e-6,
            mu_max: 1e10,
            mu_factor: 1.6,
            alphas: (0..11).map(|i| 10f64.powf(-3.0 * i as f64 / 10.0)).collect(),
            accept_ratio: 0.1,
            limits: None,
        }
    }
}

impl<U: Dim> DdpOptions<U>
where
    DefaultAllocator: Allocator<U>,
{
    /// [`DdpOptions::validate`], and the limits (if any) sized for `nu` controls.
    pub fn validate_for(&self, nu: usize) -> Result<()> {
        self.validate()?;
        if let Some(l) = &self.limits {
            check_len("control_limits lower", &l.lower, nu)?;
            check_len("control_limits upper", &l.upper, nu)?;
        }
        Ok(())
    }

    /// Check every setting; the error names the field.
    pub fn validate(&self) -> Result<()> {
        let positive = |name: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(Error::invalid(
                    name,
                    format!("must be positive and finite, got {v}"),
                ))
            }
        };
        if self.max_iterations == 0 {
            return Err(Error::invalid("max_iterations", "must be at least 1"));
        }
        if let Some(s) = self.max_seconds {
            positive("max_seconds", s)?;
        }
        if !(self.tolerance.is_finite() && self.tolerance >= 0.0) {
            return Err(Error::invalid("tolerance", "must be non-negative and finite"));
        }
        if !(self.mu_init.is_finite() && self.mu_init >= 0.0) {
            return Err(Error::invalid("mu_init", "must be non-negative and finite"));
        }
        positive("mu_min", self.mu_min)?;
        positive("mu_max", self.mu_max)?;
        if !(self.mu_factor.is_finite() && self.mu_factor > 1.0) {
            return Err(Error::invalid("mu_factor", "must be greater than 1"));
        }
        if self.alphas.is_empty() || self.alphas.iter().any(|a| !(a.is_finite() && *a > 0.0)) {
            return Err(Error::invalid(
                "alphas",
                "must be a non-empty list of positive step lengths",
            ));
        }
        if !self.accept_ratio.is_finite() {
            return Err(Error::invalid("accept_ratio", "must be finite"));
        }
        Ok(())
    }
}

/// One stage of the backward pass: the solution of eq. (12) and the value model of eq. (13).
#[derive(Clone, Debug)]
pub struct BackwardStep<X: Dim, U: Dim>
where
    DefaultAllocator: Alloc<X, U>,
{
    /// Open-loop term `k = -Q_uu^-1 Q_u`.
    pub k: VectorOf<U>,
    /// Feedback gain `K = -Q_uu^-1 Q_ux`.
    pub gain: MatrixOf<U, X>,
    /// `V_x(i)`.
    pub vx: VectorOf<X>,
    /// `V_xx(i)` (symmetric).
    pub vxx: MatrixOf<X, X>,
    /// Expected-reduction terms: the change of the value for a step `alpha k` is
    /// `alpha dv[0] + alpha^2 dv[1]` (eq. 13a for `alpha = 1`).
    pub dv: [f64; 2],
}

/// The Q-function coefficients of eq. (11).
#[derive(Clone, Debug)]
pub struct QCoefficients<X: Dim, U: Dim>
where
    DefaultAllocator: Alloc<X, U>,
{
    /// `Q_x` (11a).
    pub qx: VectorOf<X>,
    /// `Q_u` (11b).
    pub qu: VectorOf<U>,
    /// `Q_xx` (11c).
    pub qxx: MatrixOf<X, X>,
    /// `Q_uu` (11d).
    pub quu: MatrixOf<U, U>,
    /// `Q_ux` (11e).
    pub qux: MatrixOf<U, X>,
}

impl<X: Dim, U: Dim> QCoefficients<X, U>
where
    DefaultAllocator: Alloc<X, U>,
{
    /// All-zero coefficients of the given sizes (a workspace to be filled by
    /// [`q_coefficients_into`]).
    pub fn zeros_of(x: X, u: U) -> Self {
        QCoefficients {
            qx: zeros(x),
            qu: zeros(u),
            qxx: zeros_mat(x, x),
            quu: zeros_mat(u, u),
            qux: zeros_mat(u, x),
        }
    }
}

impl<const NX: usize, const NU: usize> QCoefficients<Const<NX>, Const<NU>> {
    /// All-zero coefficients (compile-time sizes).
    pub fn zeros() -> Self {
        Self::zeros_of(Const, Const)
    }
}

/// The intermediate products of one backward step (eqs. 11-13), sized once so that the
/// backward pass allocates nothing.
#[derive(Clone, Debug)]
pub struct BackwardScratch<X: Dim, U: Dim>
where
    DefaultAllocator: Alloc<X, U>,
{
    vxx_fx: MatrixOf<X, X>,
    vxx_fu: MatrixOf<X, U>,
    fx_t: MatrixOf<X, X>,
    fxt_vxx_fx: MatrixOf<X, X>,
    lxx: MatrixOf<X, X>,
    luu: MatrixOf<U, U>,
    lux: MatrixOf<U, X>,
    quu_reg: MatrixOf<U, U>,
    neg_inv: MatrixOf<U, U>,
    chol: MatrixOf<U, U>,
    chol_inv: MatrixOf<U, U>,
    half_quu: MatrixOf<U, U>,
    quu_k: VectorOf<U>,
    quu_k_qu: VectorOf<U>,
    gain_term: VectorOf<X>,
    k_term: VectorOf<X>,
    n: MatrixOf<U, X>,
    gain_t: MatrixOf<X, U>,
    m: MatrixOf<X, X>,
    boxqp: boxqp::BoxQp<U>,
}

impl<X: Dim, U: Dim> BackwardScratch<X, U>
where
    DefaultAllocator: Alloc<X, U>,
{
    /// Scratch for state dimension `x` and control dimension `u`.
    pub fn new(x: X, u: U) -> Self {
        BackwardScratch {
            vxx_fx: zeros_mat(x, x),
            vxx_fu: zeros_mat(x, u),
            fx_t: zeros_mat(x, x),
            fxt_vxx_fx: zeros_mat(x, x),
            lxx: zeros_mat(x, x),
            luu: zeros_mat(u, u),
            lux: zeros_mat(u, x),
            quu_reg: zeros_mat(u, u),
            neg_inv: zeros_mat(u, u),
            chol: zeros_mat(u, u),
            chol_inv: zeros_mat(u, u),
            half_quu: zeros_mat(u, u),
            quu_k: zeros(u),
            quu_k_qu: zeros(u),
            gain_term: zeros(x),
            k_term: zeros(x),
            n: zeros_mat(u, x),
            gain_t: zeros_mat(x, u),
            m: zeros_mat(x, x),
            boxqp: boxqp::BoxQp::new(u),
        }
    }
}

/// The coefficients of eq. (11) from the models of the dynamics (`lin`) and cost (`cost`) at
/// `(x(i), u(i))`, the successor's value model `(vx_next, vxx_next)`, and, for full DDP, the
/// tensor terms `V_x' . f_(xx,uu,ux)` (`tensor`). See [`q_coefficients_into`].
pub fn q_coefficients<X: Dim, U: Dim>(
    lin: &Linearization<X, U>,
    cost: &CostQuadratic<X, U>,
    vx_next: &VectorOf<X>,
    vxx_next: &MatrixOf<X, X>,
    tensor: Option<&Contraction<X, U>>,
) -> QCoefficients<X, U>
where
    DefaultAllocator: Alloc<X, U>,
{
    let (x, u) = lin.fu.shape_generic();
    let mut q = QCoefficients::zeros_of(x, u);
    let mut scratch = BackwardScratch::new(x, u);
    q_coefficients_into(&mut q, &mut scratch, lin, cost, vx_next, vxx_next, tensor);
    q
}

/// [`q_coefficients`] written into `q`: eqs. (11a-e),
///
/// ```text
/// Q_x  = l_x  + f_x^T V_x'                Q_u  = l_u  + f_u^T V_x'
/// Q_xx = l_xx + f_x^T V_xx' f_x  (+ V_x' . f_xx)
/// Q_uu = l_uu + f_u^T V_xx' f_u  (+ V_x' . f_uu)
/// Q_ux = l_ux + f_u^T V_xx' f_x  (+ V_x' . f_ux)
/// ```
///
/// `vxx_next` is taken to be symmetric (it is a value Hessian). `Q_xx` and `Q_uu` are then
/// symmetric, so only their upper triangles are computed (with the symmetric parts of `l_xx`,
/// `l_uu` and of the tensor terms) and mirrored: the results are exactly symmetric.
pub fn q_coefficients_into<X: Dim, U: Dim>(
    q: &mut QCoefficients<X, U>,
    s: &mut BackwardScratch<X, U>,
    lin: &Linearization<X, U>,
    cost: &CostQuadratic<X, U>,
    vx_next: &VectorOf<X>,
    vxx_next: &MatrixOf<X, X>,
    tensor: Option<&Contraction<X, U>>,
) where
    DefaultAllocator: Alloc<X, U>,
{
    // (11a), (11b)
    kernels::tr_mul_vec_to(&mut q.qx, &lin.fx, vx_next);
    kernels::add_assign(&mut q.qx, &cost.lx);
    kernels::tr_mul_vec_to(&mut q.qu, &lin.fu, vx_next);
    kernels::add_assign(&mut q.qu, &cost.lu);
    // V_xx' f_x and V_xx' f_u, shared by (11c-e).
    kernels::mul_to(&mut s.vxx_fx, vxx_next, &lin.fx);
    kernels::mul_to(&mut s.vxx_fu, vxx_next, &lin.fu);
    let (lxx, luu, lux) = match tensor {
        None => (&cost.lxx, &cost.luu, &cost.lux),
        Some(t) => {
            s.lxx.copy_from(&cost.lxx);
            kernels::add_assign(&mut s.lxx, &t.xx);
            s.luu.copy_from(&cost.luu);
            kernels::add_assign(&mut s.luu, &t.uu);
            s.lux.copy_from(&cost.lux);
            kernels::add_assign(&mut s.lux, &t.ux);
            (&s.lxx, &s.luu, &s.lux)
        }
    };
    // (11c) Q_xx = l_xx + f_x^T (V_xx' f_x): the full product vectorises along the rows
    // (a triangle of dot products does not), then only its upper triangle is used.
    kernels::transpose_to(&mut s.fx_t, &lin.fx);
    kernels::mul_upper_to(&mut s.fxt_vxx_fx, &s.fx_t, &s.vxx_fx);
    kernels::sym_add_upper_to(&mut q.qxx, lxx, &s.fxt_vxx_fx);
    // (11d) Q_uu = l_uu + f_u^T (V_xx' f_u)
    kernels::sym_tr_mul_add_to(&mut q.quu, luu, &lin.fu, &s.vxx_fu);
    // (11e) Q_ux = l_ux + (V_xx' f_u)^T f_x
    kernels::tr_mul_add_to(&mut q.qux, lux, &s.vxx_fu, &lin.fx);
}

/// The backward step `B` of eq. (4): from the coefficients of eq. (11), the minimiser of
/// eq. (10) (eq. 12) with `Q_uu + mu I`, and the value model of eq. (13). With control
/// `limits` (given as bounds on `du`, i.e. `limits - u`), eq. (12) becomes a box QP and the
/// gains of clamped controls are zero.
///
/// The value update uses the form `V_x = Q_x + K^T Q_uu k + K^T Q_u + Q_ux^T k` (and likewise
/// for `V_xx`), which equals eq. (13b-c) when `mu = 0` and the controls are free, and stays
/// consistent with the step actually taken otherwise. Returns `None` when the regularised
/// `Q_uu` is not positive definite. See [`backward_step_into`].
pub fn backward_step<X: Dim, U: Dim>(
    q: &QCoefficients<X, U>,
    mu: f64,
    du_limits: Option<(&VectorOf<U>, &VectorOf<U>, &VectorOf<U>)>,
) -> Option<BackwardStep<X, U>>
where
    DefaultAllocator: Alloc<X, U>,
{
    let (u, x) = q.qux.shape_generic();
    let mut st = BackwardStep {
        k: zeros(u),
        gain: zeros_mat(u, x),
        vx: zeros(x),
        vxx: zeros_mat(x, x),
        dv: [0.0; 2],
    };
    let mut scratch = BackwardScratch::new(x, u);
    st.dv = backward_step_into(
        q,
        &mut scratch,
        mu,
        du_limits,
        &mut st.k,
        &mut st.gain,
        &mut st.vx,
        &mut st.vxx,
    )?;
    Some(st)
}

/// [`backward_step`] written into `k`, `gain`, `vx` and `vxx`; returns the expected-reduction
/// terms `dv` (see [`BackwardStep::dv`]). On `None` the outputs are unspecified (but finite
/// if the inputs were).
///
/// `V_xx = Q_xx + K^T Q_uu K + K^T Q_ux + Q_ux^T K` is formed as `M + M^T` with
/// `M = Q_xx / 2 + K^T (Q_uu K / 2 + Q_ux)`, one product of rank `NU` instead of three, and
/// the result is exactly symmetric.
#[allow(clippy::too_many_arguments)]
pub fn backward_step_into<X: Dim, U: Dim>(
    q: &QCoefficients<X, U>,
    s: &mut BackwardScratch<X, U>,
    mu: f64,
    du_limits: Option<(&VectorOf<U>, &VectorOf<U>, &VectorOf<U>)>,
    k: &mut VectorOf<U>,
    gain: &mut MatrixOf<U, X>,
    vx: &mut VectorOf<X>,
    vxx: &mut MatrixOf<X, X>,
) -> Option<[f64; 2]>
where
    DefaultAllocator: Alloc<X, U>,
{
    // (Q_uu + mu I + (Q_uu + mu I)^T) / 2
    let nu = q.quu.nrows();
    let (quu, quu_reg) = (q.quu.as_slice(), s.quu_reg.as_mut_slice());
    for j in 0..nu {
        for i in 0..nu {
            let d = if i == j { mu } else { 0.0 };
            quu_reg[j * nu + i] = 0.5 * ((quu[j * nu + i] + d) + (quu[i * nu + j] + d));
        }
    }
    // (12) k = -Q_uu^-1 Q_u, K = -Q_uu^-1 Q_ux
    match du_limits {
        None => {
            // Q_uu is small (NU x NU): one explicit inverse and two products are much cheaper
            // than NX + 1 pairs of triangular solves.
            if !kernels::spd_inverse_to(&mut s.neg_inv, &s.quu_reg, &mut s.chol, &mut s.chol_inv) {
                return None;
            }
            kernels::scale(&mut s.neg_inv, -1.0);
            kernels::mul_to(k, &s.neg_inv, &q.qu);
            kernels::mul_to(gain, &s.neg_inv, &q.qux);
        }
        Some((lower, upper, k0)) => {
            if !s.boxqp.solve(&s.quu_reg, &q.qu, lower, upper, k0) {
                return None;
            }
            gain.copy_from(&q.qux);
            s.boxqp.solve_free_mut(gain);
            kernels::scale(gain, -1.0);
            for (i, free) in s.boxqp.free().iter().enumerate() {
                if !free {
                    gain.row_mut(i).fill(0.0);
                }
            }
            k.copy_from(s.boxqp.k());
        }
    }
    // (13b) V_x = Q_x + K^T (Q_uu k + Q_u) + Q_ux^T k
    kernels::mul_to(&mut s.quu_k, &q.quu, k);
    s.quu_k_qu.copy_from(&s.quu_k);
    kernels::add_assign(&mut s.quu_k_qu, &q.qu);
    kernels::tr_mul_vec_to(&mut s.gain_term, gain, &s.quu_k_qu);
    kernels::tr_mul_vec_to(&mut s.k_term, &q.qux, k);
    let (qx, g, kt) = (q.qx.as_slice(), s.gain_term.as_slice(), s.k_term.as_slice());
    for (i, v) in vx.as_mut_slice().iter_mut().enumerate() {
        *v = qx[i] + g[i] + kt[i];
    }
    // (13c) V_xx = Q_xx + K^T Q_uu K + K^T Q_ux + Q_ux^T K = M + M^T
    s.half_quu.copy_from(&q.quu);
    kernels::scale(&mut s.half_quu, 0.5);
    kernels::mul_add_to(&mut s.n, 1.0, &q.qux, &s.half_quu, gain);
    kernels::transpose_to(&mut s.gain_t, gain);
    kernels::mul_add_to(&mut s.m, 0.5, &q.qxx, &s.gain_t, &s.n);
    kernels::sym_sum_to(vxx, &s.m);
    // (13a)
    Some([k.dot(&q.qu), 0.5 * k.dot(&s.quu_k)])
}

/// Why [`Ddp::solve`] returned.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum StopReason {
    /// The expected reduction fell below the tolerance.
    Converged,
    /// The iteration budget was used up.
    MaxIterations,
    /// The wall-clock budget was used up.
    TimeBudget,
    /// No step was accepted even at the largest regularisation: a local minimum, or a
    /// non-smooth problem. The last good trajectory is kept.
    NoDescent,
    /// The derivatives of the model were not finite along the trajectory; the last good
    /// trajectory is kept.
    NonFiniteDerivatives,
}

impl StopReason {
    /// A short human-readable description.
    pub fn describe(&self) -> &'static str {
        match self {
            StopReason::Converged => "converged",
            StopReason::MaxIterations => "iteration budget used up",
            StopReason::TimeBudget => "time budget used up",
            StopReason::NoDescent => "no descent step found (regularisation at its maximum)",
            StopReason::NonFiniteDerivatives => {
                "model derivatives were not finite; kept the last good trajectory"
            }
        }
    }
}

/// The outcome of one [`Ddp::solve`] call. The trajectory, controls, gains and value model are
/// read from the workspace ([`Ddp::states`], ...).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct SolveSummary {
    /// Total cost of the returned trajectory (eq. 2).
    pub cost: f64,
    /// Cost of the initial rollout.
    pub initial_cost: f64,
    /// Iterations performed (backward passes that produced an accepted or rejected step).
    pub iterations: usize,
    /// Accepted steps.
    pub accepted: usize,
    /// Regularisation at return.
    pub mu: f64,
    /// Step length of the last accepted step (0 if none).
    pub last_alpha: f64,
    /// Expected reduction of a full step at the last backward pass.
    pub expected_reduction: f64,
    /// Why it stopped.
    pub stop: StopReason,
}

/// How [`Ddp::solve`] initialises its controls.
#[derive(Clone, Copy, Debug)]
pub enum WarmStart<'a, X: Dim, U: Dim>
where
    DefaultAllocator: Alloc<X, U>,
{
    /// Use these controls (one per step of the horizon).
    Controls(&'a [VectorOf<U>]),
    /// Reuse the workspace's current controls (after [`Ddp::shift`] in MPC).
    Current,
    /// A trajectory the caller has already rolled out from `x0` with the same dynamics: the
    /// controls (one per step, within the limits) and the `T + 1` states they reach. It is
    /// taken as the nominal trajectory without stepping the dynamics again (an MPC that rolls
    /// out several candidate starts and keeps the cheapest, [`crate::controller::Ihmpc`]).
    Rollout {
        /// The states `x(0) = x0, ..., x(T)`.
        states: &'a [VectorOf<X>],
        /// The controls `u(0), ..., u(T - 1)`.
        controls: &'a [VectorOf<U>],
    },
}

/// Longest horizon [`Ddp::new`] accepts (steps): a workspace of this many steps of a 10-state
/// model is already about 150 MB, and a longer one is a typing error, not a plan.
pub const MAX_HORIZON: usize = 100_000;

/// Largest state or control dimension [`Ddp::with_dims`] accepts: the workspace holds
/// `horizon` dense `NX x NX` matrices, and a model of more than a few thousand states is
/// beyond dense DDP.
pub const MAX_DIMENSION: usize = 4096;

/// The DDP workspace: the nominal trajectory, the local models along it, the gains and the
/// value models, all sized once for a horizon of `T` steps and for the model's dimensions
/// (`Const` or `Dyn`).
#[derive(Clone, Debug)]
pub struct Ddp<X: Dim, U: Dim>
where
    DefaultAllocator: Alloc<X, U>,
{
    options: DdpOptions<U>,
    horizon: usize,
    dims: (X, U),
    xs: Vec<VectorOf<X>>,
    us: Vec<VectorOf<U>>,
    xs_new: Vec<VectorOf<X>>,
    us_new: Vec<VectorOf<U>>,
    lin: Vec<Linearization<X, U>>,
    quad: Vec<CostQuadratic<X, U>>,
    k: Vec<VectorOf<U>>,
    gains: Vec<MatrixOf<U, X>>,
    vx: Vec<VectorOf<X>>,
    vxx: Vec<MatrixOf<X, X>>,
    work: Work<X, U>,
    cost: f64,
    mu: f64,
    dmu: f64,
    has_trajectory: bool,
}

/// The per-stage temporaries of one iteration.
#[derive(Clone, Debug)]
struct Work<X: Dim, U: Dim>
where
    DefaultAllocator: Alloc<X, U>,
{
    q: QCoefficients<X, U>,
    backward: BackwardScratch<X, U>,
    tensor: Contraction<X, U>,
    terminal_hessian: MatrixOf<X, X>,
    lo: VectorOf<U>,
    hi: VectorOf<U>,
    k0: VectorOf<U>,
    dx: VectorOf<X>,
    kdx: VectorOf<U>,
}

/// An error naming `field` unless `v` has `n` entries (always true for compile-time sizes).
fn check_len<D: Dim>(field: &str, v: &VectorOf<D>, n: usize) -> Result<()>
where
    DefaultAllocator: Allocator<D>,
{
    if v.len() == n {
        Ok(())
    } else {
        Err(Error::Dimension {
            field: field.into(),
            expected: n,
            got: v.len(),
        })
    }
}

/// Trajectory cost (eq. 2): running costs plus the terminal cost. `None` if not finite.
fn trajectory_cost<C, T, X: Dim, U: Dim>(
    cost: &C,
    terminal: &T,
    xs: &[VectorOf<X>],
    us: &[VectorOf<U>],
) -> Option<f64>
where
    C: RunningCost<X, U> + ?Sized,
    T: TerminalCost<X> + ?Sized,
    DefaultAllocator: Alloc<X, U>,
{
    let mut j = 0.0;
    for (x, u) in xs.iter().zip(us) {
        j += cost.cost(x, u);
    }
    j += terminal.cost(&xs[us.len()]);
    j.is_finite().then_some(j)
}

impl<X: DimName, U: DimName> Ddp<X, U>
where
    DefaultAllocator: Alloc<X, U>,
{
    /// A workspace for horizon `horizon` (number of controls; the trajectory has
    /// `horizon + 1` states), at most [`MAX_HORIZON`], for compile-time sizes.
    pub fn new(horizon: usize, options: DdpOptions<U>) -> Result<Self> {
        Self::with_dims(X::name(), U::name(), horizon, options)
    }
}

impl<X: Dim, U: Dim> Ddp<X, U>
where
    DefaultAllocator: Alloc<X, U>,
{
    /// A workspace for a model of state dimension `nx` and control dimension `nu` (for a
    /// runtime-sized model, `Dyn(n)`; see [`Dynamics::dims`]) and horizon `horizon`.
    pub fn with_dims(nx: X, nu: U, horizon: usize, options: DdpOptions<U>) -> Result<Self> {
        if horizon == 0 {
            return Err(Error::invalid("horizon", "must be at least 1 step"));
        }
        if horizon > MAX_HORIZON {
            return Err(Error::invalid(
                "horizon",
                format!("must be at most {MAX_HORIZON} steps, got {horizon}"),
            ));
        }
        for (name, n) in [("state dimension", nx.value()), ("control dimension", nu.value())] {
            if n == 0 || n > MAX_DIMENSION {
                return Err(Error::invalid(
                    name,
                    format!("must be between 1 and {MAX_DIMENSION}, got {n}"),
                ));
            }
        }
        options.validate_for(nu.value())?;
        let mu = options.mu_init;
        let (x, u) = (nx, nu);
        Ok(Ddp {
            options,
            horizon,
            dims: (x, u),
            xs: vec![zeros(x); horizon + 1],
            us: vec![zeros(u); horizon],
            xs_new: vec![zeros(x); horizon + 1],
            us_new: vec![zeros(u); horizon],
            lin: vec![Linearization::zeros(x, u); horizon],
            quad: vec![CostQuadratic::zeros(x, u); horizon],
            k: vec![zeros(u); horizon],
            gains: vec![zeros_mat(u, x); horizon],
            vx: vec![zeros(x); horizon + 1],
            vxx: vec![zeros_mat(x, x); horizon + 1],
            work: Work {
                q: QCoefficients::zeros_of(x, u),
                backward: BackwardScratch::new(x, u),
                tensor: Contraction::zeros_of(x, u),
                terminal_hessian: zeros_mat(x, x),
                lo: zeros(u),
                hi: zeros(u),
                k0: zeros(u),
                dx: zeros(x),
                kdx: zeros(u),
            },
            cost: f64::INFINITY,
            mu,
            dmu: 1.0,
            has_trajectory: false,
        })
    }

    /// The horizon (number of controls).
    pub fn horizon(&self) -> usize {
        self.horizon
    }

    /// The state and control dimensions the workspace was sized for.
    pub fn dims(&self) -> (X, U) {
        self.dims
    }

    /// The settings.
    pub fn options(&self) -> &DdpOptions<U> {
        &self.options
    }

    /// Replace the settings (the regularisation state is kept).
    pub fn set_options(&mut self, options: DdpOptions<U>) -> Result<()> {
        options.validate_for(self.dims.1.value())?;
        self.options = options;
        Ok(())
    }

    /// Nominal states `x(1..N)` of the last accepted trajectory.
    pub fn states(&self) -> &[VectorOf<X>] {
        &self.xs
    }

    /// Nominal controls `u(1..N-1)`.
    pub fn controls(&self) -> &[VectorOf<U>] {
        &self.us
    }

    /// Open-loop terms `k(i)` of eq. (12) from the last backward pass.
    pub fn feedforward(&self) -> &[VectorOf<U>] {
        &self.k
    }

    /// Feedback gains `K(i)` of eq. (12) from the last backward pass.
    pub fn gains(&self) -> &[MatrixOf<U, X>] {
        &self.gains
    }

    /// Value gradients `V_x(i)` (eq. 13b) from the last backward pass, `i = 0..=N`.
    pub fn value_gradients(&self) -> &[VectorOf<X>] {
        &self.vx
    }

    /// Value Hessians `V_xx(i)` (eq. 13c) from the last backward pass, `i = 0..=N`.
    pub fn value_hessians(&self) -> &[MatrixOf<X, X>] {
        &self.vxx
    }

    /// Cost of the nominal trajectory.
    pub fn cost(&self) -> f64 {
        self.cost
    }

    /// Current regularisation.
    pub fn regularization(&self) -> f64 {
        self.mu
    }

    /// Reset the regularisation to its initial value.
    pub fn reset_regularization(&mut self) {
        self.mu = self.options.mu_init;
        self.dmu = 1.0;
    }

    /// The MPC warm start of §IV: shift the controls and gains by one step and append `last`
    /// as the final control.
    pub fn shift(&mut self, last: &VectorOf<U>) {
        self.us.rotate_left(1);
        self.us[self.horizon - 1].copy_from(last);
        self.k.rotate_left(1);
        self.k[self.horizon - 1].fill(0.0);
        self.gains.rotate_left(1);
        self.gains[self.horizon - 1].fill(0.0);
    }

    fn increase_mu(&mut self) {
        let f = self.options.mu_factor;
        self.dmu = (self.dmu * f).max(f);
        self.mu = (self.mu * self.dmu).max(self.options.mu_min);
    }

    fn decrease_mu(&mut self) {
        let f = self.options.mu_factor;
        self.dmu = (self.dmu / f).min(1.0 / f);
        self.mu *= self.dmu;
        if self.mu < self.options.mu_min {
            self.mu = 0.0;
        }
    }

    /// Roll `us_new` out from `x0` into `xs_new` (clamped to the limits); `false` if a state
    /// is not finite or not of the state's size.
    fn rollout_new<D: Dynamics<X, U> + ?Sized>(&mut self, dynamics: &D, x0: &VectorOf<X>) -> bool {
        let nx = self.dims.0.value();
        self.xs_new[0].copy_from(x0);
        for i in 0..self.horizon {
            if let Some(l) = &self.options.limits {
                l.clamp_mut(&mut self.us_new[i]);
            }
            let (done, next) = self.xs_new.split_at_mut(i + 1);
            dynamics.step_into(&done[i], &self.us_new[i], &mut next[0]);
            if next[0].len() != nx || !all_finite(&next[0]) {
                return false;
            }
        }
        true
    }

    /// Backward pass over the current nominal trajectory; `None` on a failed factorisation.
    ///
    /// Everything is written in place into the workspace. The tensor terms of full DDP are
    /// skipped for dynamics that declare themselves affine ([`Dynamics::is_affine`]).
    fn backward_pass<D, T>(&mut self, dynamics: &D, terminal: &T) -> Option<[f64; 2]>
    where
        D: Dynamics<X, U> + ?Sized,
        T: TerminalCost<X> + ?Sized,
    {
        let n = self.horizon;
        let w = &mut self.work;
        terminal.quadratize_into(&self.xs[n], &mut self.vx[n], &mut w.terminal_hessian);
        // The Q coefficients treat V_xx' as symmetric.
        let lxx = &w.terminal_hessian;
        let nx = lxx.nrows();
        let vxx_n = &mut self.vxx[n];
        for j in 0..nx {
            for i in 0..nx {
                vxx_n[(i, j)] = 0.5 * (lxx[(i, j)] + lxx[(j, i)]);
            }
        }
        let with_tensor = self.options.second_order && !dynamics.is_affine();
        let mut dv = [0.0, 0.0];
        for i in (0..n).rev() {
            if with_tensor {
                dynamics.contract_hessian_into(&self.xs[i], &self.us[i], &self.vx[i + 1], &mut w.tensor);
            }
            q_coefficients_into(
                &mut w.q,
                &mut w.backward,
                &self.lin[i],
                &self.quad[i],
                &self.vx[i + 1],
                &self.vxx[i + 1],
                with_tensor.then_some(&w.tensor),
            );
            let (k, gain, vx, vxx) = (
                &mut self.k[i],
                &mut self.gains[i],
                &mut self.vx[i],
                &mut self.vxx[i],
            );
            let step = match &self.options.limits {
                None => backward_step_into(&w.q, &mut w.backward, self.mu, None, k, gain, vx, vxx),
                Some(l) => {
                    w.lo.copy_from(&l.lower);
                    w.lo -= &self.us[i];
                    w.hi.copy_from(&l.upper);
                    w.hi -= &self.us[i];
                    w.k0.copy_from(k);
                    backward_step_into(
                        &w.q,
                        &mut w.backward,
                        self.mu,
                        Some((&w.lo, &w.hi, &w.k0)),
                        k,
                        gain,
                        vx,
                        vxx,
                    )
                }
            };
            let finite = step.is_some() && all_finite(vx) & all_finite(vxx);
            let Some(step) = step.filter(|_| finite) else {
                // Leave no non-finite value in the workspace.
                k.fill(0.0);
                gain.fill(0.0);
                vx.fill(0.0);
                vxx.fill(0.0);
                return None;
            };
            dv[0] += step[0];
            dv[1] += step[1];
        }
        Some(dv)
    }

    /// Quadratic models of dynamics and cost along the nominal trajectory; `Ok(false)` if any
    /// derivative is not finite, an error if the model wrote a derivative of the wrong shape.
    fn linearize_all<D, C>(&mut self, dynamics: &D, cost: &C) -> Result<bool>
    where
        D: Dynamics<X, U> + ?Sized,
        C: RunningCost<X, U> + ?Sized,
    {
        let (nx, nu) = (self.dims.0.value(), self.dims.1.value());
        let h = self.horizon;
        dynamics.jacobians_all_into(&self.xs[..h], &self.us[..h], &mut self.lin[..h]);
        for i in 0..h {
            cost.quadratize_into(&self.xs[i], &self.us[i], &mut self.quad[i]);
            let (l, q) = (&self.lin[i], &self.quad[i]);
            let shapes = [
                ("dynamics f_x", l.fx.shape(), (nx, nx)),
                ("dynamics f_u", l.fu.shape(), (nx, nu)),
                ("cost l_x", q.lx.shape(), (nx, 1)),
                ("cost l_u", q.lu.shape(), (nu, 1)),
                ("cost l_xx", q.lxx.shape(), (nx, nx)),
                ("cost l_uu", q.luu.shape(), (nu, nu)),
                ("cost l_ux", q.lux.shape(), (nu, nx)),
            ];
            for (field, got, expected) in shapes {
                if got != expected {
                    return Err(Error::invalid(
                        field,
                        format!(
                            "the model wrote a {}x{} matrix, expected {}x{}",
                            got.0, got.1, expected.0, expected.1
                        ),
                    ));
                }
            }
            let finite = all_finite(&l.fx)
                & all_finite(&l.fu)
                & all_finite(&q.lx)
                & all_finite(&q.lu)
                & all_finite(&q.lxx)
                & all_finite(&q.luu)
                & all_finite(&q.lux);
            if !finite {
                return Ok(false);
            }
        }
        Ok(true)
    }

    /// Run DDP from the initial state `x0` (eq. 14a), warm-started as `warm` says, until
    /// convergence or a budget is used up.
    ///
    /// Errors: a warm start of the wrong length, a non-finite `x0`, or an initial rollout
    /// whose states or cost are not finite (the workspace keeps its previous trajectory).
    /// Non-finite values met later never replace the last good trajectory; the summary says
    /// why the solver stopped.
    pub fn solve<D, C, T>(
        &mut self,
        dynamics: &D,
        cost: &C,
        terminal: &T,
        x0: &VectorOf<X>,
        warm: WarmStart<'_, X, U>,
    ) -> Result<SolveSummary>
    where
        D: Dynamics<X, U> + ?Sized,
        C: RunningCost<X, U> + ?Sized,
        T: TerminalCost<X> + ?Sized,
    {
        self.solve_with(dynamics, cost, terminal, x0, warm, |_| {})
    }

    /// [`Ddp::solve`] calling `on_iteration` after every iteration (one backward pass and its
    /// line search), as Crocoddyl's solver callbacks do: to log or plot the convergence. The
    /// iteration reads as its steps: the derivatives along the nominal trajectory (eqs.
    /// 11a-e), the regularised backward pass (eqs. 12-13), the forward pass with line search
    /// (eq. 14), the acceptance and the regularisation update.
    pub fn solve_with<D, C, T, F>(
        &mut self,
        dynamics: &D,
        cost: &C,
        terminal: &T,
        x0: &VectorOf<X>,
        warm: WarmStart<'_, X, U>,
        mut on_iteration: F,
    ) -> Result<SolveSummary>
    where
        D: Dynamics<X, U> + ?Sized,
        C: RunningCost<X, U> + ?Sized,
        T: TerminalCost<X> + ?Sized,
        F: FnMut(&Iteration),
    {
        let start = Instant::now();
        // The regularisation carries over between calls (an MPC planner's plans warm-start each
        // other), except from a call that stopped above its maximum: with that `mu` every step
        // would be negligible, the solver would report convergence and the plan would freeze.
        if self.mu > self.options.mu_max {
            self.reset_regularization();
        }
        let j0 = self.initial_rollout(dynamics, cost, terminal, x0, warm)?;
        let mut summary = SolveSummary {
            cost: j0,
            initial_cost: j0,
            iterations: 0,
            accepted: 0,
            mu: self.mu,
            last_alpha: 0.0,
            expected_reduction: f64::NAN,
            stop: StopReason::MaxIterations,
        };
        let mut need_derivatives = true;
        while summary.iterations < self.options.max_iterations {
            if out_of_time(start, &self.options) {
                summary.stop = StopReason::TimeBudget;
                break;
            }
            if need_derivatives && !self.linearize_all(dynamics, cost)? {
                summary.stop = StopReason::NonFiniteDerivatives;
                break;
            }
            let Some(dv) = self.regularized_backward_pass(dynamics, terminal) else {
                summary.stop = StopReason::NoDescent;
                break;
            };
            summary.iterations += 1;
            let expected_full = -(dv[0] + dv[1]);
            summary.expected_reduction = expected_full;
            // Converged: the full step is still taken when it does not increase the cost (it
            // is nearly free and polishes the answer), then the solver stops.
            let converged = expected_full.abs() <= self.options.tolerance * (1.0 + self.cost.abs());
            let accepted = self.line_search(dynamics, cost, terminal, x0, dv, converged, start)?;
            let stop = self.accept(accepted, converged, &mut summary);
            need_derivatives = accepted.is_some();
            on_iteration(&Iteration {
                iteration: summary.iterations,
                cost: self.cost,
                expected_reduction: expected_full,
                alpha: accepted.map(|(alpha, _)| alpha),
                mu: self.mu,
            });
            if let Some(stop) = stop {
                summary.stop = stop;
                break;
            }
        }
        summary.cost = self.cost;
        summary.mu = self.mu;
        Ok(summary)
    }

    /// Check the inputs, set the controls from the warm start and roll them out from `x0`
    /// (eq. 14a): the nominal trajectory and its cost. On error the workspace keeps its
    /// previous trajectory.
    fn initial_rollout<D, C, T>(
        &mut self,
        dynamics: &D,
        cost: &C,
        terminal: &T,
        x0: &VectorOf<X>,
        warm: WarmStart<'_, X, U>,
    ) -> Result<f64>
    where
        D: Dynamics<X, U> + ?Sized,
        C: RunningCost<X, U> + ?Sized,
        T: TerminalCost<X> + ?Sized,
    {
        let (nx, nu) = (self.dims.0.value(), self.dims.1.value());
        let (mx, mdu) = dynamics.dims();
        if (mx.value(), mdu.value()) != (nx, nu) {
            return Err(Error::invalid(
                "dynamics",
                format!(
                    "the model has {} states and {} controls, the workspace was sized for {nx} and {nu}",
                    mx.value(),
                    mdu.value()
                ),
            ));
        }
        check_len("initial state x0", x0, nx)?;
        if !x0.iter().all(|v| v.is_finite()) {
            return Err(Error::NonFinite("initial state x0".into()));
        }
        match warm {
            WarmStart::Controls(us) => {
                if us.len() != self.horizon {
                    return Err(Error::Dimension {
                        field: "warm start controls".into(),
                        expected: self.horizon,
                        got: us.len(),
                    });
                }
                for u in us {
                    check_len("warm start controls", u, nu)?;
                }
                if !us.iter().all(|u| u.iter().all(|v| v.is_finite())) {
                    return Err(Error::NonFinite("warm start controls".into()));
                }
                // Entry by entry into the workspace's vectors (a slice's `clone_from_slice`
                // would allocate a new vector per control for run-time sizes).
                for (new, u) in self.us_new.iter_mut().zip(us) {
                    new.copy_from(u);
                }
            }
            WarmStart::Current => {
                for (new, u) in self.us_new.iter_mut().zip(&self.us) {
                    new.copy_from(u);
                }
            }
            WarmStart::Rollout { states, controls } => {
                if controls.len() != self.horizon || states.len() != self.horizon + 1 {
                    return Err(Error::Dimension {
                        field: "warm start rollout".into(),
                        expected: self.horizon,
                        got: controls.len(),
                    });
                }
                for x in states {
                    check_len("warm start rollout states", x, nx)?;
                }
                for u in controls {
                    check_len("warm start rollout controls", u, nu)?;
                }
                if !(states.iter().all(all_finite) && controls.iter().all(all_finite)) || states[0] != *x0 {
                    return Err(Error::NonFinite(
                        "warm start rollout (non-finite, or not starting at x0)".into(),
                    ));
                }
                for (new, u) in self.us_new.iter_mut().zip(controls) {
                    new.copy_from(u);
                }
                for (new, x) in self.xs_new.iter_mut().zip(states) {
                    new.copy_from(x);
                }
            }
        }
        let rolled = matches!(warm, WarmStart::Rollout { .. });
        if !rolled && !self.rollout_new(dynamics, x0) {
            return Err(Error::NonFinite(
                "initial rollout: the dynamics returned a non-finite state (or one of the wrong size)".into(),
            ));
        }
        let Some(j0) = trajectory_cost(cost, terminal, &self.xs_new, &self.us_new) else {
            return Err(Error::NonFinite("initial rollout: the cost is not finite".into()));
        };
        std::mem::swap(&mut self.xs, &mut self.xs_new);
        std::mem::swap(&mut self.us, &mut self.us_new);
        self.cost = j0;
        self.has_trajectory = true;
        Ok(j0)
    }

    /// The backward pass (eqs. 12-13), raising the regularisation until `Q_uu` is positive
    /// definite; `None` when it passes its maximum.
    fn regularized_backward_pass<D, T>(&mut self, dynamics: &D, terminal: &T) -> Option<[f64; 2]>
    where
        D: Dynamics<X, U> + ?Sized,
        T: TerminalCost<X> + ?Sized,
    {
        loop {
            match self.backward_pass(dynamics, terminal) {
                Some(dv) => return Some(dv),
                None => {
                    self.increase_mu();
                    if self.mu > self.options.mu_max {
                        return None;
                    }
                }
            }
        }
    }

    /// The forward pass with backtracking line search (eq. 14): new controls
    /// `u + alpha k + K (x_new - x)` rolled out into the trial trajectory, for each step length
    /// in turn until one reduces the cost enough (only the full step when `converged`).
    /// Returns the accepted step length and cost.
    #[allow(clippy::too_many_arguments)]
    fn line_search<D, C, T>(
        &mut self,
        dynamics: &D,
        cost: &C,
        terminal: &T,
        x0: &VectorOf<X>,
        dv: [f64; 2],
        converged: bool,
        start: Instant,
    ) -> Result<Option<(f64, f64)>>
    where
        D: Dynamics<X, U> + ?Sized,
        C: RunningCost<X, U> + ?Sized,
        T: TerminalCost<X> + ?Sized,
    {
        let (nx, nu) = (self.dims.0.value(), self.dims.1.value());
        let n_alphas = if converged { 1 } else { self.options.alphas.len() };
        let mut accepted = None;
        for ai in 0..n_alphas {
            let alpha = self.options.alphas[ai];
            self.xs_new[0].copy_from(x0);
            let w = &mut self.work;
            for i in 0..self.horizon {
                let (done, next) = self.xs_new.split_at_mut(i + 1);
                let (x_new, x) = (&done[i], &self.xs[i]);
                let (xn, xo) = (&x_new.as_slice()[..nx], &x.as_slice()[..nx]);
                for (j, d) in w.dx.as_mut_slice()[..nx].iter_mut().enumerate() {
                    *d = xn[j] - xo[j];
                }
                kernels::mul_to(&mut w.kdx, &self.gains[i], &w.dx);
                let (u_new, u, k) = (&mut self.us_new[i], &self.us[i], &self.k[i]);
                let (u, k, kdx) = (&u.as_slice()[..nu], &k.as_slice()[..nu], &w.kdx.as_slice()[..nu]);
                for (j, un) in u_new.as_mut_slice()[..nu].iter_mut().enumerate() {
                    *un = u[j] + k[j] * alpha + kdx[j];
                }
                if let Some(l) = &self.options.limits {
                    l.clamp_mut(u_new);
                }
                dynamics.step_into(x_new, u_new, &mut next[0]);
                if next[0].len() != nx {
                    return Err(Error::Dimension {
                        field: "dynamics step".into(),
                        expected: nx,
                        got: next[0].len(),
                    });
                }
            }
            let Some(jn) = (self.xs_new.iter().all(all_finite))
                .then(|| trajectory_cost(cost, terminal, &self.xs_new, &self.us_new))
                .flatten()
            else {
                continue;
            };
            let expected = -(alpha * dv[0] + alpha * alpha * dv[1]);
            let actual = self.cost - jn;
            let ratio = if expected > 0.0 {
                actual / expected
            } else {
                actual.signum()
            };
            if (converged || ratio > self.options.accept_ratio) && actual >= 0.0 {
                accepted = Some((alpha, jn));
                break;
            }
            if ai + 1 < n_alphas && out_of_time(start, &self.options) {
                break;
            }
        }
        Ok(accepted)
    }

    /// Accept the line search's step (the trial trajectory becomes the nominal one) and update
    /// the regularisation: down after a step, up after none. Returns why to stop, if so.
    fn accept(
        &mut self,
        accepted: Option<(f64, f64)>,
        converged: bool,
        summary: &mut SolveSummary,
    ) -> Option<StopReason> {
        if let Some((alpha, jn)) = accepted {
            std::mem::swap(&mut self.xs, &mut self.xs_new);
            std::mem::swap(&mut self.us, &mut self.us_new);
            let improvement = self.cost - jn;
            self.cost = jn;
            summary.accepted += 1;
            summary.last_alpha = alpha;
            if converged {
                return Some(StopReason::Converged);
            }
            self.decrease_mu();
            if improvement <= self.options.tolerance * (1.0 + jn.abs()) && alpha == 1.0 {
                return Some(StopReason::Converged);
            }
            return None;
        }
        if converged {
            return Some(StopReason::Converged);
        }
        self.increase_mu();
        (self.mu > self.options.mu_max).then_some(StopReason::NoDescent)
    }
}

/// Whether the wall-clock budget of `options` is used up since `start`.
fn out_of_time<U: Dim>(start: Instant, options: &DdpOptions<U>) -> bool
where
    DefaultAllocator: Allocator<U>,
{
    options
        .max_seconds
        .is_some_and(|s| start.elapsed().as_secs_f64() >= s)
}

/// What one iteration of [`Ddp::solve_with`] did, passed to its callback.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Iteration {
    /// The iteration's number, from 1.
    pub iteration: usize,
    /// The cost of the nominal trajectory after the iteration.
    pub cost: f64,
    /// The expected reduction of a full step (eq. 13 summed over the horizon).
    pub expected_reduction: f64,
    /// The step length accepted by the line search, `None` when every step was rejected.
    pub alpha: Option<f64>,
    /// The regularisation after the iteration.
    pub mu: f64,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{Matrix, Vector};
    use rand::SeedableRng;
    use rand_distr::{Distribution, StandardNormal};

    fn random<const R: usize, const C: usize>(rng: &mut rand::rngs::StdRng) -> Matrix<R, C> {
        Matrix::<R, C>::from_fn(|_, _| StandardNormal.sample(rng))
    }

    fn symmetric<const N: usize>(rng: &mut rand::rngs::StdRng) -> Matrix<N, N> {
        let m = random::<N, N>(rng);
        m + m.transpose()
    }

    /// The in-place eqs. (11)-(13) against the textbook formulas in plain nalgebra, with tensor
    /// terms and regularisation.
    fn check<const NX: usize, const NU: usize>(seed: u64) {
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        let lin = Linearization::<Const<NX>, Const<NU>> {
            next: random(&mut rng),
            fx: random(&mut rng),
            fu: random(&mut rng),
        };
        let m = random::<NU, NU>(&mut rng);
        let cost = CostQuadratic::<Const<NX>, Const<NU>> {
            l: 0.0,
            lx: random(&mut rng),
            lu: random(&mut rng),
            lxx: symmetric(&mut rng),
            luu: m * m.transpose() + Matrix::identity() * NX as f64,
            lux: random(&mut rng),
        };
        let vx: Vector<NX> = random(&mut rng);
        let g = random::<NX, NX>(&mut rng);
        let vxx = g * g.transpose();
        let t = Contraction::<Const<NX>, Const<NU>> {
            xx: symmetric(&mut rng) * 0.1,
            uu: symmetric(&mut rng) * 0.1,
            ux: random::<NU, NX>(&mut rng) * 0.1,
        };
        let tol = |a: f64| 1e-11 * (1.0 + a);
        for tensor in [None, Some(&t)] {
            let q = q_coefficients(&lin, &cost, &vx, &vxx, tensor);
            let z = Contraction::zeros();
            let t = tensor.unwrap_or(&z);
            let qxx = cost.lxx + lin.fx.transpose() * vxx * lin.fx + t.xx;
            let quu = cost.luu + lin.fu.transpose() * vxx * lin.fu + t.uu;
            let qux = cost.lux + lin.fu.transpose() * vxx * lin.fx + t.ux;
            assert!((q.qx - (cost.lx + lin.fx.transpose() * vx)).amax() <= tol(q.qx.amax()));
            assert!((q.qu - (cost.lu + lin.fu.transpose() * vx)).amax() <= tol(q.qu.amax()));
            assert!((q.qxx - qxx).amax() <= tol(qxx.amax()));
            assert!((q.quu - quu).amax() <= tol(quu.amax()));
            assert!((q.qux - qux).amax() <= tol(qux.amax()));
            assert_eq!(q.qxx, q.qxx.transpose());
            assert_eq!(q.quu, q.quu.transpose());
            for mu in [0.0, 0.7] {
                let s = backward_step(&q, mu, None).expect("Q_uu is positive definite");
                let inv = (quu + Matrix::<NU, NU>::identity() * mu).try_inverse().unwrap();
                let (k, gain) = (-(inv * q.qu), -(inv * qux));
                assert!((s.k - k).amax() <= tol(k.amax()));
                assert!((s.gain - gain).amax() <= tol(gain.amax()));
                let vx_ref =
                    q.qx + gain.transpose() * quu * k + gain.transpose() * q.qu + qux.transpose() * k;
                let vxx_ref =
                    qxx + gain.transpose() * quu * gain + gain.transpose() * qux + qux.transpose() * gain;
                assert!((s.vx - vx_ref).amax() <= tol(vx_ref.amax()));
                assert!((s.vxx - vxx_ref).amax() <= tol(vxx_ref.amax()));
                assert_eq!(s.vxx, s.vxx.transpose());
                assert!((s.dv[0] - k.dot(&q.qu)).abs() <= tol(s.dv[0].abs()));
                assert!((s.dv[1] - 0.5 * k.dot(&(quu * k))).abs() <= tol(s.dv[1].abs()));
            }
        }
        // An indefinite Q_uu is rejected.
        let mut q = q_coefficients(&lin, &cost, &vx, &vxx, None);
        q.quu = -q.quu;
        assert!(backward_step(&q, 0.0, None).is_none());
    }

    #[test]
    fn in_place_backward_step_matches_the_textbook_formulas() {
        check::<12, 3>(1);
        check::<5, 2>(2);
        check::<1, 1>(3);
        check::<7, 7>(4);
    }
}
