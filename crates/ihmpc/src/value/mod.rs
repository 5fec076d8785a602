//! The infinite-horizon value function around a limit cycle (paper §VI).
//!
//! For each cycle point `x(i)` a quadratic model
//! `V~(x(i) + dx; i) ~ v~(i) + dx^T V~x(i) + 1/2 dx^T V~xx(i) dx` of the average-cost value
//! function (eq. 6). The constant terms come from the costs along the cycle (§VI-A,
//! [`constant_terms`]); the gradients and Hessians from the DDP backward step `B` of eq. (4)
//! applied around the ring, either by plain cyclic backward integration over several rounds
//! ([`backward_integration`]) or by least-squares minimisation of the backward-step mismatch
//! `Psi(i) = {V~x(i), V~xx(i)} - B(x(i), V~x(i+1), V~xx(i+1))` (§VI-B, [`least_squares`]).
//!
//! The successor of the last point is the first one, moved by the cycle's closing shift; the
//! models are invariant under that translation. When the ring is not exactly dynamically
//! consistent (`psi(i) = x(i+1) - f(x(i), u(i)) != 0`), the successor's gradient is moved to
//! the predicted state: `V_x' <- V~x(i+1) - V~xx(i+1) psi(i)`.

use crate::cycle::LimitCycle;
use crate::ddp::{backward_step, q_coefficients};
use crate::error::{Error, Result};
use crate::linalg::cyclic;
use crate::model::Const;
use crate::model::{
    Contraction, CostQuadratic, Dynamics, Linearization, Matrix, RunningCost, Vector, all_finite,
};
use nalgebra::{DMatrix, DVector};

/// Check a cycle before fitting models around it.
fn check_cycle<const NX: usize, const NU: usize>(cycle: &LimitCycle<NX, NU>) -> Result<()> {
    if cycle.len() < 2 {
        return Err(Error::invalid("cycle", "needs at least 2 points"));
    }
    if cycle.controls.len() != cycle.len() {
        return Err(Error::Dimension {
            field: "cycle controls".into(),
            expected: cycle.len(),
            got: cycle.controls.len(),
        });
    }
    let finite = cycle
        .states
        .iter()
        .chain(std::iter::once(&cycle.shift))
        .all(all_finite)
        && cycle.controls.iter().all(all_finite);
    if !finite {
        return Err(Error::NonFinite("cycle states or controls".into()));
    }
    Ok(())
}

/// §VI-A: the average cost `c = (1/N) sum l(i)` and the constant terms
/// `v~(i) = V(i) - Vbar(i) + b`, with `V(i) = sum_{k>=i} l(k)`, `Vbar(i) = (N - i + 1) c` and
/// `b` such that `sum_i v~(i) = 0`. They satisfy the average-cost Bellman equation (7) along
/// the cycle: `c + v~(i) = l(i) + v~(i+1)`, cyclically.
pub fn constant_terms(costs: &[f64]) -> (f64, Vec<f64>) {
    let n = costs.len();
    if n == 0 {
        return (0.0, vec![]);
    }
    let c = costs.iter().sum::<f64>() / n as f64;
    let mut v = vec![0.0; n];
    let mut acc = 0.0;
    for i in (0..n).rev() {
        acc += costs[i] - c;
        v[i] = acc;
    }
    let mean = v.iter().sum::<f64>() / n as f64;
    for vi in &mut v {
        *vi -= mean;
    }
    (c, v)
}

/// Settings of the quadratic-model fit.
#[derive(Clone, Debug, PartialEq)]
pub struct ValueFitOptions {
    /// Include the second-order dynamics terms (eqs. 11c-e) in the backward step.
    pub second_order: bool,
    /// Regularisation `mu` of `Q_uu + mu I` in the backward step.
    pub mu: f64,
    /// Rounds of the cyclic backward integration.
    pub rounds: usize,
    /// The backward integration stops early when a round changes the models by less than this
    /// (relative, max-norm).
    pub round_tolerance: f64,
    /// Largest number of Levenberg-Marquardt iterations of the least-squares fit.
    pub max_iterations: usize,
    /// The least-squares fit stops when the mismatch norm falls below this times the norm of
    /// the models, or a step improves it by less than this relatively.
    pub tolerance: f64,
    /// Coordinates along which the value function is invariant (the horizontal position of a
    /// walker): their gradient and Hessian rows are held at zero.
    pub invariant: Vec<usize>,
    /// Coordinates that are angles of period `2 pi` (joint angles of a mechanism without
    /// joint limits): [`ValueModel::delta`] wraps their differences to `[-pi, pi)`, so that a
    /// state a full turn away from a cycle point is the same pose. The fit itself, along the
    /// cycle, is unaffected.
    pub periodic: Vec<usize>,
    /// Replace the cost's Hessian at every cycle point by its projection onto the positive
    /// semi-definite matrices (negative eigenvalues of the joint `(x, u)` Hessian set to zero).
    /// A cost that is not convex along the cycle (a ring cost inside its ring) can make the
    /// local linear-quadratic problem unbounded, and the cyclic backward integration diverge;
    /// its convexified models are then a start for [`least_squares`] with the exact cost.
    pub convexify_cost: bool,
}

impl Default for ValueFitOptions {
    fn default() -> Self {
        ValueFitOptions {
            second_order: true,
            mu: 1e-8,
            rounds: 50,
            round_tolerance: 1e-10,
            max_iterations: 50,
            tolerance: 1e-10,
            invariant: vec![],
            periodic: vec![],
            convexify_cost: false,
        }
    }
}

/// The quadratic models of the value function around the cycle, and the locally-linear
/// feedback they define.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ValueModel<const NX: usize, const NU: usize> {
    /// Cycle states `x(i)`.
    pub states: Vec<Vector<NX>>,
    /// Cycle controls `u(i)`.
    pub controls: Vec<Vector<NU>>,
    /// Closing shift of the ring.
    pub shift: Vector<NX>,
    /// Average cost per step `c` (§VI-A).
    pub average_cost: f64,
    /// Constant terms `v~(i)` (§VI-A).
    pub v: Vec<f64>,
    /// Gradients `V~x(i)`.
    pub vx: Vec<Vector<NX>>,
    /// Hessians `V~xx(i)`.
    pub vxx: Vec<Matrix<NX, NX>>,
    /// Feedback gains `K(i)` of the backward step at `i` (eq. 12): the locally-linear policy
    /// `u = u(i) + K(i) (x - x(i))` (paper Fig. 3B).
    pub gains: Vec<Matrix<NU, NX>>,
    /// Coordinates along which the value is invariant.
    pub invariant: Vec<usize>,
    /// Angle coordinates (period `2 pi`) whose differences [`ValueModel::delta`] wraps.
    #[serde(default)]
    pub periodic: Vec<usize>,
}

impl<const NX: usize, const NU: usize> ValueModel<NX, NU> {
    /// Number of cycle points.
    pub fn len(&self) -> usize {
        self.states.len()
    }

    /// `true` when there are no points.
    pub fn is_empty(&self) -> bool {
        self.states.is_empty()
    }

    /// `x - x(i)` with the invariant coordinates zeroed (the difference taken modulo the
    /// translation) and the periodic ones wrapped to `[-pi, pi)`.
    pub fn delta(&self, i: usize, x: &Vector<NX>) -> Vector<NX> {
        let mut d = x - self.states[i];
        for &j in &self.invariant {
            d[j] = 0.0;
        }
        for &j in &self.periodic {
            let tau = std::f64::consts::TAU;
            d[j] -= tau * (d[j] / tau + 0.5).floor();
        }
        d
    }

    /// The quadratic model of point `i` evaluated at `x`: `v~(i) + dx^T V~x(i) + 1/2 dx^T
    /// V~xx(i) dx`.
    pub fn evaluate(&self, i: usize, x: &Vector<NX>) -> f64 {
        let d = self.delta(i, x);
        self.v[i] + d.dot(&self.vx[i]) + 0.5 * d.dot(&(self.vxx[i] * d))
    }

    /// Value, gradient and Hessian of point `i`'s model at `x`.
    pub fn quadratize(&self, i: usize, x: &Vector<NX>) -> (f64, Vector<NX>, Matrix<NX, NX>) {
        let d = self.delta(i, x);
        let g = self.vx[i] + self.vxx[i] * d;
        (
            self.v[i] + d.dot(&self.vx[i]) + 0.5 * d.dot(&(self.vxx[i] * d)),
            g,
            self.vxx[i],
        )
    }

    /// The cycle point nearest to `x` in the metric `sum_j w_j (x_j - x_j(i))^2`, invariant
    /// coordinates ignored.
    pub fn nearest(&self, x: &Vector<NX>, weights: &Vector<NX>) -> usize {
        let mut best = (f64::INFINITY, 0);
        for i in 0..self.states.len() {
            let d = self.delta(i, x);
            let dist: f64 = d.iter().zip(weights.iter()).map(|(a, w)| w * a * a).sum();
            if dist < best.0 {
                best = (dist, i);
            }
        }
        best.1
    }

    /// Default metric weights: the inverse variance of each coordinate over the cycle (so
    /// every coordinate counts in units of its own spread), floored to avoid division by zero.
    pub fn default_weights(&self) -> Vector<NX> {
        let n = self.states.len().max(1) as f64;
        let mean = self.states.iter().fold(Vector::<NX>::zeros(), |a, x| a + x) / n;
        let var = self.states.iter().fold(Vector::<NX>::zeros(), |a, x| {
            let d = x - mean;
            a + d.component_mul(&d)
        }) / n;
        let floor = var.max().max(1e-12) * 1e-3;
        let mut w = var.map(|v| 1.0 / v.max(floor));
        for &j in &self.invariant {
            w[j] = 0.0;
        }
        w
    }

    /// The locally-linear feedback policy of Fig. 3B at `x`: `u(i*) + K(i*) (x - x(i*))` with
    /// `i*` the nearest cycle point.
    pub fn linear_feedback(&self, x: &Vector<NX>, weights: &Vector<NX>) -> Vector<NU> {
        let i = self.nearest(x, weights);
        self.controls[i] + self.gains[i] * self.delta(i, x)
    }
}

/// How well a set of models satisfies the backward step around the ring.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FitReport {
    /// `sqrt(sum_i |Psi(i)|^2)`: gradient and Hessian (Frobenius) mismatch together.
    pub mismatch_norm: f64,
    /// `max_i |Psi(i)|`.
    pub max_mismatch: f64,
    /// The same norm relative to the norm of the models.
    pub relative_mismatch: f64,
    /// Rounds (backward integration) or iterations (least squares) performed.
    pub iterations: usize,
    /// Whether the method met its tolerance.
    pub converged: bool,
}

/// Everything the backward step `B` at one cycle point needs, computed once.
#[derive(Clone, Debug)]
struct PointModel<const NX: usize, const NU: usize> {
    lin: Linearization<Const<NX>, Const<NU>>,
    cost: CostQuadratic<Const<NX>, Const<NU>>,
    /// `f(x(i), u(i)) - x(i+1)`.
    defect: Vector<NX>,
    /// `e_j . f_(xx,uu,ux)` for each state coordinate `j` (empty for iLQR).
    tensor: Vec<Contraction<Const<NX>, Const<NU>>>,
}

struct Stage<const NX: usize, const NU: usize> {
    points: Vec<PointModel<NX, NU>>,
    mu: f64,
    invariant: Vec<usize>,
}

impl<const NX: usize, const NU: usize> Stage<NX, NU> {
    fn new<D, C>(
        dynamics: &D,
        cost: &C,
        cycle: &LimitCycle<NX, NU>,
        options: &ValueFitOptions,
    ) -> Result<Self>
    where
        D: Dynamics<Const<NX>, Const<NU>> + ?Sized,
        C: RunningCost<Const<NX>, Const<NU>> + ?Sized,
    {
        check_cycle(cycle)?;
        if let Some(&j) = options.invariant.iter().find(|&&j| j >= NX) {
            return Err(Error::invalid(
                "invariant",
                format!("coordinate {j} is out of range (state has {NX})"),
            ));
        }
        if let Some(&j) = options.periodic.iter().find(|&&j| j >= NX) {
            return Err(Error::invalid(
                "periodic",
                format!("coordinate {j} is out of range (state has {NX})"),
            ));
        }
        if !(options.mu.is_finite() && options.mu >= 0.0) {
            return Err(Error::invalid("mu", "must be non-negative and finite"));
        }
        let mut points = Vec::with_capacity(cycle.len());
        for i in 0..cycle.len() {
            let (x, u) = (&cycle.states[i], &cycle.controls[i]);
            let lin = dynamics.linearize(x, u);
            let mut c = cost.quadratize(x, u);
            if options.convexify_cost {
                convexify(&mut c);
            }
            let tensor = if options.second_order {
                (0..NX)
                    .map(|j| {
                        let mut e = Vector::<NX>::zeros();
                        e[j] = 1.0;
                        dynamics.contract_hessian(x, u, &e)
                    })
                    .collect()
            } else {
                vec![]
            };
            let defect = lin.next - cycle.successor(i);
            points.push(PointModel {
                lin,
                cost: c,
                defect,
                tensor,
            });
        }
        let finite = points.iter().all(|p| {
            p.lin
                .fx
                .iter()
                .chain(p.lin.fu.iter())
                .chain(p.defect.iter())
                .all(|v| v.is_finite())
                && p.cost
                    .lx
                    .iter()
                    .chain(p.cost.lxx.iter())
                    .chain(p.cost.luu.iter())
                    .all(|v| v.is_finite())
        });
        if !finite {
            return Err(Error::NonFinite("model derivatives along the cycle".into()));
        }
        Ok(Stage {
            points,
            mu: options.mu,
            invariant: options.invariant.clone(),
        })
    }

    /// `B(x(i), V_x', V_xx')` (eq. 4): returns `(V_x, V_xx, K)`.
    fn backward(
        &self,
        i: usize,
        vx_next: &Vector<NX>,
        vxx_next: &Matrix<NX, NX>,
    ) -> Option<(Vector<NX>, Matrix<NX, NX>, Matrix<NU, NX>)> {
        let p = &self.points[i];
        let vx_pred = vx_next + vxx_next * p.defect;
        let tensor = (!p.tensor.is_empty()).then(|| {
            let mut t = Contraction::<Const<NX>, Const<NU>>::zeros();
            for (j, tj) in p.tensor.iter().enumerate() {
                t.xx += tj.xx * vx_pred[j];
                t.uu += tj.uu * vx_pred[j];
                t.ux += tj.ux * vx_pred[j];
            }
            t
        });
        let q = q_coefficients(&p.lin, &p.cost, &vx_pred, vxx_next, tensor.as_ref());
        // Q_uu + mu I, with mu raised tenfold until it is positive definite (as in the DDP
        // backward pass): early rounds from poor models can make Q_uu indefinite.
        let scale = 1.0 + q.quu.amax();
        let mut mu = self.mu;
        let s = loop {
            if let Some(s) = backward_step(&q, mu, None) {
                break s;
            }
            mu = if mu <= 0.0 { 1e-8 * scale } else { mu * 10.0 };
            if mu > 1e10 * scale {
                return None;
            }
        };
        let (mut vx, mut vxx, mut gain) = (s.vx, s.vxx, s.gain);
        for &j in &self.invariant {
            vx[j] = 0.0;
            vxx.row_mut(j).fill(0.0);
            vxx.column_mut(j).fill(0.0);
            gain.column_mut(j).fill(0.0);
        }
        Some((vx, vxx, gain))
    }

    fn fail(i: usize) -> Error {
        Error::Solver {
            solver: "value backward step",
            reason: format!("Q_uu is not positive definite at cycle point {i}; increase mu"),
        }
    }

    /// Mismatch `Psi(i)` for every point, as packed vectors, and the gains.
    fn mismatch(
        &self,
        vx: &[Vector<NX>],
        vxx: &[Matrix<NX, NX>],
    ) -> Result<(Vec<DVector<f64>>, Vec<Matrix<NU, NX>>)> {
        let n = vx.len();
        let mut out = Vec::with_capacity(n);
        let mut gains = Vec::with_capacity(n);
        for i in 0..n {
            let j = (i + 1) % n;
            let (bx, bxx, g) = self.backward(i, &vx[j], &vxx[j]).ok_or_else(|| Self::fail(i))?;
            out.push(pack(&(vx[i] - bx), &(vxx[i] - bxx)));
            gains.push(g);
        }
        Ok((out, gains))
    }
}

/// Project the joint Hessian `[l_xx l_ux^T; l_ux l_uu]` onto the positive semi-definite cone.
fn convexify<const NX: usize, const NU: usize>(c: &mut CostQuadratic<Const<NX>, Const<NU>>) {
    let n = NX + NU;
    let mut h = DMatrix::<f64>::zeros(n, n);
    h.view_mut((0, 0), (NX, NX)).copy_from(&c.lxx);
    h.view_mut((NX, NX), (NU, NU)).copy_from(&c.luu);
    h.view_mut((NX, 0), (NU, NX)).copy_from(&c.lux);
    h.view_mut((0, NX), (NX, NU)).copy_from(&c.lux.transpose());
    let h = 0.5 * (&h + h.transpose());
    let eig = h.symmetric_eigen();
    let d = DMatrix::from_diagonal(&eig.eigenvalues.map(|v| v.max(0.0)));
    let p = &eig.eigenvectors * d * eig.eigenvectors.transpose();
    c.lxx.copy_from(&p.view((0, 0), (NX, NX)));
    c.luu.copy_from(&p.view((NX, NX), (NU, NU)));
    c.lux.copy_from(&p.view((NX, 0), (NU, NX)));
}

/// Pack `(g, H)` as `[g; vech(H)]` with off-diagonal entries weighted by `sqrt(2)`, so that the
/// Euclidean norm of the packed vector is `sqrt(|g|^2 + |H|_F^2)` for symmetric `H`.
fn pack<const NX: usize>(g: &Vector<NX>, h: &Matrix<NX, NX>) -> DVector<f64> {
    let p = NX + NX * (NX + 1) / 2;
    let mut v = DVector::zeros(p);
    v.rows_mut(0, NX).copy_from(g);
    let mut k = NX;
    let s2 = std::f64::consts::SQRT_2;
    for a in 0..NX {
        for b in a..NX {
            v[k] = if a == b {
                h[(a, b)]
            } else {
                s2 * 0.5 * (h[(a, b)] + h[(b, a)])
            };
            k += 1;
        }
    }
    v
}

/// Inverse of [`pack`].
fn unpack<const NX: usize>(v: &DVector<f64>) -> (Vector<NX>, Matrix<NX, NX>) {
    let g = Vector::<NX>::from_fn(|i, _| v[i]);
    let mut h = Matrix::<NX, NX>::zeros();
    let mut k = NX;
    let s2 = std::f64::consts::SQRT_2;
    for a in 0..NX {
        for b in a..NX {
            let val = if a == b { v[k] } else { v[k] / s2 };
            h[(a, b)] = val;
            h[(b, a)] = val;
            k += 1;
        }
    }
    (g, h)
}

fn model_norm<const NX: usize>(vx: &[Vector<NX>], vxx: &[Matrix<NX, NX>]) -> f64 {
    vx.iter()
        .zip(vxx)
        .map(|(g, h)| g.norm_squared() + h.norm_squared())
        .sum::<f64>()
        .sqrt()
}

fn report(mismatch: &[DVector<f64>], norm: f64, iterations: usize, converged: bool) -> FitReport {
    let total = mismatch.iter().map(|m| m.norm_squared()).sum::<f64>().sqrt();
    FitReport {
        mismatch_norm: total,
        max_mismatch: mismatch.iter().map(|m| m.norm()).fold(0.0, f64::max),
        relative_mismatch: total / norm.max(1e-300),
        iterations,
        converged,
    }
}

fn assemble<const NX: usize, const NU: usize>(
    cycle: &LimitCycle<NX, NU>,
    costs: &[f64],
    vx: Vec<Vector<NX>>,
    vxx: Vec<Matrix<NX, NX>>,
    gains: Vec<Matrix<NU, NX>>,
    options: &ValueFitOptions,
) -> ValueModel<NX, NU> {
    let (c, v) = constant_terms(costs);
    ValueModel {
        states: cycle.states.clone(),
        controls: cycle.controls.clone(),
        shift: cycle.shift,
        average_cost: c,
        v,
        vx,
        vxx,
        gains,
        invariant: options.invariant.clone(),
        periodic: options.periodic.clone(),
    }
}

/// The gradients and Hessians of `init` (checked to have `n` points), or zeros.
#[allow(clippy::type_complexity)]
fn initial_models<const NX: usize, const NU: usize>(
    init: Option<&ValueModel<NX, NU>>,
    n: usize,
) -> Result<(Vec<Vector<NX>>, Vec<Matrix<NX, NX>>)> {
    match init {
        Some(m) if m.len() != n => Err(Error::Dimension {
            field: "initial value model".into(),
            expected: n,
            got: m.len(),
        }),
        Some(m) => Ok((m.vx.clone(), m.vxx.clone())),
        None => Ok((vec![Vector::<NX>::zeros(); n], vec![Matrix::<NX, NX>::zeros(); n])),
    }
}

/// Quadratic models by plain cyclic backward integration of eq. (4) around the ring, for
/// `options.rounds` rounds or until a round changes nothing (§VI-B, first approach), starting
/// from zero models.
pub fn backward_integration<D, C, const NX: usize, const NU: usize>(
    dynamics: &D,
    cost: &C,
    cycle: &LimitCycle<NX, NU>,
    options: &ValueFitOptions,
) -> Result<(ValueModel<NX, NU>, FitReport)>
where
    D: Dynamics<Const<NX>, Const<NU>> + ?Sized,
    C: RunningCost<Const<NX>, Const<NU>> + ?Sized,
{
    backward_integration_from(dynamics, cost, cycle, None, options)
}

/// The cyclic backward integration of [`backward_integration`] (§VI-B) started from the
/// models `init` (zero models when `None`), for example from the models of a convexified
/// cost when the sweep of the exact cost diverges from zero.
pub fn backward_integration_from<D, C, const NX: usize, const NU: usize>(
    dynamics: &D,
    cost: &C,
    cycle: &LimitCycle<NX, NU>,
    init: Option<&ValueModel<NX, NU>>,
    options: &ValueFitOptions,
) -> Result<(ValueModel<NX, NU>, FitReport)>
where
    D: Dynamics<Const<NX>, Const<NU>> + ?Sized,
    C: RunningCost<Const<NX>, Const<NU>> + ?Sized,
{
    let stage = Stage::new(dynamics, cost, cycle, options)?;
    let n = cycle.len();
    let (mut vx, mut vxx) = initial_models(init, n)?;
    let mut rounds = 0;
    let mut converged = false;
    for _ in 0..options.rounds {
        rounds += 1;
        let mut change: f64 = 0.0;
        for i in (0..n).rev() {
            let j = (i + 1) % n;
            let (gx, gxx, _) = stage
                .backward(i, &vx[j], &vxx[j])
                .ok_or_else(|| Stage::<NX, NU>::fail(i))?;
            if !(gx.iter().all(|v| v.is_finite()) && gxx.iter().all(|v| v.is_finite())) {
                return Err(Error::Solver {
                    solver: "cyclic backward integration",
                    reason: format!("diverged at round {rounds}, cycle point {i}"),
                });
            }
            change = change.max((gx - vx[i]).amax()).max((gxx - vxx[i]).amax());
            vx[i] = gx;
            vxx[i] = gxx;
        }
        let scale = vx
            .iter()
            .map(|g| g.amax())
            .chain(vxx.iter().map(|h| h.amax()))
            .fold(1.0, f64::max);
        if change <= options.round_tolerance * scale {
            converged = true;
            break;
        }
    }
    let (mismatch, gains) = stage.mismatch(&vx, &vxx)?;
    let rep = report(&mismatch, model_norm(&vx, &vxx), rounds, converged);
    let costs: Vec<f64> = (0..n).map(|i| stage.points[i].cost.l).collect();
    Ok((assemble(cycle, &costs, vx, vxx, gains, options), rep))
}

/// Quadratic models by least-squares minimisation of the backward-step mismatch (§VI-B):
/// `min sum_i |Psi(i)|^2` over all `V~x(i), V~xx(i)`, by Levenberg-Marquardt. Each mismatch
/// couples only models `i` and `i+1`, so the Gauss-Newton matrix is cyclic block-tridiagonal and
/// is solved by [`crate::linalg::cyclic`]. The Jacobian of `B` with respect to the successor's
/// model is taken by central differences. Starts from `init` (typically the result of
/// [`backward_integration`]) or from zero models.
pub fn least_squares<D, C, const NX: usize, const NU: usize>(
    dynamics: &D,
    cost: &C,
    cycle: &LimitCycle<NX, NU>,
    init: Option<&ValueModel<NX, NU>>,
    options: &ValueFitOptions,
) -> Result<(ValueModel<NX, NU>, FitReport)>
where
    D: Dynamics<Const<NX>, Const<NU>> + ?Sized,
    C: RunningCost<Const<NX>, Const<NU>> + ?Sized,
{
    let stage = Stage::new(dynamics, cost, cycle, options)?;
    let n = cycle.len();
    let p = NX + NX * (NX + 1) / 2;
    let (mut vx, mut vxx) = initial_models(init, n)?;
    let objective = |r: &[DVector<f64>]| r.iter().map(|m| m.norm_squared()).sum::<f64>();
    let (mut r, _) = stage.mismatch(&vx, &vxx)?;
    let mut f = objective(&r);
    let mut lambda = 1e-6;
    let mut iterations = 0;
    let mut converged = false;
    let mut theta: Vec<DVector<f64>> = (0..n).map(|i| pack(&vx[i], &vxx[i])).collect();
    for _ in 0..options.max_iterations {
        let norm = model_norm(&vx, &vxx).max(1.0);
        if f.sqrt() <= options.tolerance * norm {
            converged = true;
            break;
        }
        iterations += 1;
        // Jacobians J(i) = dB_i / d theta(i+1), by central differences.
        let mut jac = Vec::with_capacity(n);
        for i in 0..n {
            let j = (i + 1) % n;
            let mut jm = DMatrix::<f64>::zeros(p, p);
            for k in 0..p {
                let h = 1e-6 * theta[j][k].abs().max(1.0);
                let mut tp = theta[j].clone();
                tp[k] += h;
                let (gp, hp) = unpack::<NX>(&tp);
                let (ap, app, _) = stage
                    .backward(i, &gp, &hp)
                    .ok_or_else(|| Stage::<NX, NU>::fail(i))?;
                tp[k] -= 2.0 * h;
                let (gm, hm) = unpack::<NX>(&tp);
                let (am, amm, _) = stage
                    .backward(i, &gm, &hm)
                    .ok_or_else(|| Stage::<NX, NU>::fail(i))?;
                let col = (pack(&ap, &app) - pack(&am, &amm)) / (2.0 * h);
                jm.set_column(k, &col);
            }
            jac.push(jm);
        }
        // r_i = theta_i - B_i(theta_{i+1}): d r_i / d theta_i = I, d r_i / d theta_{i+1} = -J_i.
        // Normal equations: A(i,i) = I + J_{i-1}^T J_{i-1}, A(i,i+1) = -J_i, g_i = r_i - J_{i-1}^T r_{i-1}.
        let g: Vec<DVector<f64>> = (0..n)
            .map(|i| {
                let prev = (i + n - 1) % n;
                &r[i] - jac[prev].transpose() * &r[prev]
            })
            .collect();
        let upper: Vec<DMatrix<f64>> = jac.iter().map(|j| -j).collect();
        let mut improved = false;
        for _ in 0..20 {
            let diag: Vec<DMatrix<f64>> = (0..n)
                .map(|i| {
                    let prev = (i + n - 1) % n;
                    let mut a = DMatrix::<f64>::identity(p, p) + jac[prev].transpose() * &jac[prev];
                    for k in 0..p {
                        a[(k, k)] *= 1.0 + lambda;
                    }
                    a
                })
                .collect();
            let neg_g: Vec<DVector<f64>> = g.iter().map(|v| -v).collect();
            let step = match cyclic::solve(&diag, &upper, &neg_g) {
                Ok(s) => s,
                Err(_) => {
                    lambda *= 10.0;
                    continue;
                }
            };
            let trial: Vec<DVector<f64>> = theta.iter().zip(&step).map(|(t, s)| t + s).collect();
            let (tvx, tvxx): (Vec<_>, Vec<_>) = trial.iter().map(unpack::<NX>).unzip();
            if let Ok((tr, _)) = stage.mismatch(&tvx, &tvxx) {
                let ft = objective(&tr);
                if ft.is_finite() && ft < f {
                    let rel = (f - ft) / f.max(1e-300);
                    theta = trial;
                    vx = tvx;
                    vxx = tvxx;
                    r = tr;
                    f = ft;
                    lambda = (lambda / 3.0).max(1e-12);
                    improved = true;
                    if rel < options.tolerance {
                        converged = true;
                    }
                    break;
                }
            }
            lambda *= 10.0;
        }
        if !improved || converged {
            converged = converged || f.sqrt() <= options.tolerance * model_norm(&vx, &vxx).max(1.0);
            break;
        }
    }
    let (mismatch, gains) = stage.mismatch(&vx, &vxx)?;
    let rep = report(&mismatch, model_norm(&vx, &vxx), iterations, converged);
    let costs: Vec<f64> = (0..n).map(|i| stage.points[i].cost.l).collect();
    Ok((assemble(cycle, &costs, vx, vxx, gains, options), rep))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn constant_terms_satisfy_bellman_along_the_cycle() {
        let costs = [1.0, 3.0, 0.5, 2.0, 7.0];
        let (c, v) = constant_terms(&costs);
        assert!((c - 2.7).abs() < 1e-12);
        assert!(v.iter().sum::<f64>().abs() < 1e-12);
        for i in 0..costs.len() {
            let j = (i + 1) % costs.len();
            assert!((c + v[i] - (costs[i] + v[j])).abs() < 1e-12);
        }
    }

    #[test]
    fn pack_roundtrip() {
        let g = Vector::<3>::new(1.0, 2.0, 3.0);
        let h = Matrix::<3, 3>::new(1.0, 2.0, 3.0, 2.0, 5.0, 6.0, 3.0, 6.0, 9.0);
        let v = pack(&g, &h);
        assert!((v.norm_squared() - (g.norm_squared() + h.norm_squared())).abs() < 1e-12);
        let (g2, h2) = unpack::<3>(&v);
        assert!((g - g2).amax() < 1e-15 && (h - h2).amax() < 1e-14);
    }
}
