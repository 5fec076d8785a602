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
use crate::cycle::blocktri::{CyclicBlockCholesky, Slot};
use crate::ddp::{backward_step, q_coefficients};
use crate::error::{Error, Result};
use crate::model::{
    Alloc, Contraction, CostQuadratic, DefaultAllocator, Dim, Dynamics, Linearization, MatrixOf, RunningCost,
    VectorOf, all_finite, zeros, zeros_mat,
};
use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

/// Check a cycle before fitting models around it.
fn check_cycle<X: Dim, U: Dim>(cycle: &LimitCycle<X, U>) -> Result<()>
where
    DefaultAllocator: Alloc<X, U>,
{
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
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(bound(
    serialize = "VectorOf<X>: Serialize, VectorOf<U>: Serialize, MatrixOf<X, X>: Serialize, MatrixOf<U, X>: Serialize",
    deserialize = "VectorOf<X>: Deserialize<'de>, VectorOf<U>: Deserialize<'de>, MatrixOf<X, X>: Deserialize<'de>, MatrixOf<U, X>: Deserialize<'de>"
))]
pub struct ValueModel<X: Dim, U: Dim>
where
    DefaultAllocator: Alloc<X, U>,
{
    /// Cycle states `x(i)`.
    pub states: Vec<VectorOf<X>>,
    /// Cycle controls `u(i)`.
    pub controls: Vec<VectorOf<U>>,
    /// Closing shift of the ring.
    pub shift: VectorOf<X>,
    /// Average cost per step `c` (§VI-A).
    pub average_cost: f64,
    /// Constant terms `v~(i)` (§VI-A).
    pub v: Vec<f64>,
    /// Gradients `V~x(i)`.
    pub vx: Vec<VectorOf<X>>,
    /// Hessians `V~xx(i)`.
    pub vxx: Vec<MatrixOf<X, X>>,
    /// Feedback gains `K(i)` of the backward step at `i` (eq. 12): the locally-linear policy
    /// `u = u(i) + K(i) (x - x(i))` (paper Fig. 3B).
    pub gains: Vec<MatrixOf<U, X>>,
    /// Coordinates along which the value is invariant.
    pub invariant: Vec<usize>,
    /// Angle coordinates (period `2 pi`) whose differences [`ValueModel::delta`] wraps.
    #[serde(default)]
    pub periodic: Vec<usize>,
    /// Far-field coefficients `beta(i) >= 0`, one per cycle point, or empty for the paper's
    /// quadratic models alone. Beyond the paper: [`ValueModel::far_field`] adds
    /// `beta(i) s^2`, `s = 1/2 dx^T W dx`, to the model of point `i`, so that the terminal
    /// cost keeps the quadratic model on the cycle and rises faster than it away from the
    /// cycle, as the value of a quartic cost or of saturated controls does
    /// ([`crate::controller::far_field`] fits them).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub far: Vec<f64>,
    /// Far-field cubic coefficients `c(i)`, one vector per cycle point, or empty: the term
    /// `s (c(i) . dx)`, which lets the far field rise faster on one side of the cycle than on
    /// the other ([`ValueModel::far_field`]).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub far_cubic: Vec<VectorOf<X>>,
}

impl<X: Dim, U: Dim> ValueModel<X, U>
where
    DefaultAllocator: Alloc<X, U>,
{
    /// Number of cycle points.
    pub fn len(&self) -> usize {
        self.states.len()
    }

    /// `true` when there are no points.
    pub fn is_empty(&self) -> bool {
        self.states.is_empty()
    }

    /// The invariant and periodic coordinates as bit masks (coordinates past 63 looked up in
    /// the lists), so that the searches over every cycle point test a bit per coordinate.
    fn kinds(&self) -> Kinds<'_> {
        let mask = |list: &[usize]| list.iter().filter(|&&j| j < 64).fold(0u64, |m, &j| m | (1 << j));
        Kinds {
            invariant: mask(&self.invariant),
            periodic: mask(&self.periodic),
            invariant_list: &self.invariant,
            periodic_list: &self.periodic,
        }
    }

    /// Coordinate `j` of [`ValueModel::delta`]: `x_j - x_j(i)`, zero for an invariant
    /// coordinate, wrapped to `[-pi, pi)` for a periodic one.
    #[inline]
    fn delta_coord_of(&self, kinds: &Kinds<'_>, i: usize, x: &VectorOf<X>, j: usize) -> f64 {
        let d = x[j] - self.states[i][j];
        if kinds.invariant(j) {
            0.0
        } else if kinds.periodic(j) {
            let tau = std::f64::consts::TAU;
            d - tau * floor(d / tau + 0.5)
        } else {
            d
        }
    }

    /// `x - x(i)` with the invariant coordinates zeroed (the difference taken modulo the
    /// translation) and the periodic ones wrapped to `[-pi, pi)`.
    pub fn delta(&self, i: usize, x: &VectorOf<X>) -> VectorOf<X> {
        let mut d = zeros(x.shape_generic().0);
        self.delta_into(i, x, &mut d);
        d
    }

    /// [`ValueModel::delta`] written into `out`.
    pub fn delta_into(&self, i: usize, x: &VectorOf<X>, out: &mut VectorOf<X>) {
        let kinds = self.kinds();
        for j in 0..x.len() {
            out[j] = self.delta_coord_of(&kinds, i, x, j);
        }
    }

    /// The quadratic model of point `i` evaluated at `x`: `v~(i) + dx^T V~x(i) + 1/2 dx^T
    /// V~xx(i) dx`.
    pub fn evaluate(&self, i: usize, x: &VectorOf<X>) -> f64 {
        let d = self.delta(i, x);
        self.v[i] + d.dot(&self.vx[i]) + 0.5 * d.dot(&(&self.vxx[i] * &d))
    }

    /// Value, gradient and Hessian of point `i`'s model at `x`.
    pub fn quadratize(&self, i: usize, x: &VectorOf<X>) -> (f64, VectorOf<X>, MatrixOf<X, X>) {
        let d = self.delta(i, x);
        let hd = &self.vxx[i] * &d;
        (
            self.v[i] + d.dot(&self.vx[i]) + 0.5 * d.dot(&hd),
            &self.vx[i] + hd,
            self.vxx[i].clone(),
        )
    }

    /// The cycle point nearest to `x` in the metric `sum_j w_j (x_j - x_j(i))^2`, invariant
    /// coordinates ignored.
    ///
    /// With non-negative weights the partial sums only grow, so a point is left as soon as its
    /// partial distance exceeds the best one found (the same point is returned either way).
    pub fn nearest(&self, x: &VectorOf<X>, weights: &VectorOf<X>) -> usize {
        let prune = weights.iter().all(|w| *w >= 0.0);
        let kinds = self.kinds();
        let mut best = (f64::INFINITY, 0);
        for i in 0..self.states.len() {
            let mut dist = -0.0;
            let mut pruned = false;
            for (j, w) in weights.iter().enumerate().take(x.len()) {
                let a = self.delta_coord_of(&kinds, i, x, j);
                dist += w * a * a;
                if prune && dist > best.0 {
                    pruned = true;
                    break;
                }
            }
            if !pruned && dist < best.0 {
                best = (dist, i);
            }
        }
        best.1
    }

    /// Default metric weights: the inverse variance of each coordinate over the cycle (so
    /// every coordinate counts in units of its own spread), floored to avoid division by zero.
    pub fn default_weights(&self) -> VectorOf<X> {
        let n = self.states.len().max(1) as f64;
        let dim = self.shift.shape_generic().0;
        let mean = self.states.iter().fold(zeros(dim), |a, x| a + x) / n;
        let var = self.states.iter().fold(zeros(dim), |a, x| {
            let d = x - &mean;
            a + d.component_mul(&d)
        }) / n;
        let floor = var.max().max(1e-12) * 1e-3;
        let mut w = var.map(|v| 1.0 / v.max(floor));
        for &j in &self.invariant {
            w[j] = 0.0;
        }
        w
    }

    /// The far-field term of point `i` at the difference `d = x - x(i)` ([`ValueModel::delta`])
    /// in the metric `W = diag(weights)`: `beta(i) s^2 + s (c(i) . d)` with `s = 1/2 d^T W d`
    /// ([`ValueModel::far`], [`ValueModel::far_cubic`]), its gradient added to `grad` and the
    /// positive semi-definite part of its Hessian (that of the quartic) to `hess`; returns the
    /// value. Zero when both are empty. Beyond the paper
    /// (module [`crate::controller::far_field`]).
    pub fn far_field(
        &self,
        i: usize,
        d: &VectorOf<X>,
        weights: &VectorOf<X>,
        grad: &mut VectorOf<X>,
        hess: &mut MatrixOf<X, X>,
    ) -> f64 {
        let beta = self.far.get(i).copied().unwrap_or(0.0);
        let cubic = self.far_cubic.get(i);
        if beta == 0.0 && cubic.is_none() {
            return 0.0;
        }
        let n = d.len();
        let sv = half_metric(d, weights);
        let cd = cubic.map_or(0.0, |c| c.dot(d));
        // beta s^2 + s (c . d): gradient (2 beta s + c . d) W d + s c (exact); Hessian the
        // quartic's, 2 beta (W d d^T W + s W), positive semi-definite. The cubic's own
        // Hessian, (c . d) W + W d c^T + c d^T W, is indefinite and left out, as Gauss-Newton
        // leaves out curvature: with it the planner's terminal Newton steps leave the cycle
        // on the side the cubic lowers (docs/point2d.md, "Far field").
        let a = 2.0 * beta * sv + cd;
        for j in 0..n {
            let wdj = weights[j] * d[j];
            let cj = cubic.map_or(0.0, |c| c[j]);
            grad[j] += a * wdj + sv * cj;
            for k in 0..n {
                let wdk = weights[k] * d[k];
                hess[(j, k)] += 2.0 * beta * wdj * wdk;
            }
            hess[(j, j)] += 2.0 * beta * sv * weights[j];
        }
        beta * sv * sv + sv * cd
    }

    /// The locally-linear feedback policy of Fig. 3B at `x`: `u(i*) + K(i*) (x - x(i*))` with
    /// `i*` the nearest cycle point.
    pub fn linear_feedback(&self, x: &VectorOf<X>, weights: &VectorOf<X>) -> VectorOf<U> {
        let i = self.nearest(x, weights);
        &self.controls[i] + &self.gains[i] * self.delta(i, x)
    }

    /// [`ValueModel::linear_feedback`] written into `out`, with `dx` as scratch (the same
    /// numbers, nothing allocated).
    pub fn linear_feedback_into(
        &self,
        x: &VectorOf<X>,
        weights: &VectorOf<X>,
        out: &mut VectorOf<U>,
        dx: &mut VectorOf<X>,
    ) {
        let i = self.nearest(x, weights);
        self.delta_into(i, x, dx);
        self.gains[i].mul_to(dx, out);
        for (o, c) in out.iter_mut().zip(self.controls[i].iter()) {
            *o += c;
        }
    }
}

/// Solve the cyclic block-tridiagonal SPD system with diagonal blocks `diag`, `A(i, i+1) =
/// upper[i]` and the corner `A(N-1, 0) = upper[N-1]` (`A(i+1, i) = upper[i]^T`), right-hand
/// side blocks `b`, by the ring's block Cholesky (`cycle::blocktri`: blocks `0..N-1` the chain,
/// block `N-1` the border), `O(N p^3)` for blocks of size `p`. Needs `N >= 2`.
fn solve_cyclic(
    diag: &[DMatrix<f64>],
    upper: &[DMatrix<f64>],
    b: &[DVector<f64>],
) -> Result<Vec<DVector<f64>>> {
    let n = diag.len();
    if n < 2 || upper.len() != n || b.len() != n {
        return Err(Error::Dimension {
            field: "cyclic block system".into(),
            expected: n.max(2),
            got: upper.len().min(b.len()),
        });
    }
    let p = diag[0].nrows();
    let mut a = CyclicBlockCholesky::new(nalgebra::Dyn(p), n - 1, 1);
    let slot = |i: usize| {
        if i + 1 < n {
            Slot::Chain(i)
        } else {
            Slot::Border(0)
        }
    };
    for i in 0..n {
        a.add(slot(i), slot(i), &diag[i]);
        a.add(slot((i + 1) % n), slot(i), &upper[i].transpose());
    }
    if !a.factor(0.0) {
        return Err(Error::Solver {
            solver: "cyclic block-tridiagonal Cholesky",
            reason: "matrix is not positive definite".into(),
        });
    }
    let mut r = b.to_vec();
    a.solve(&mut r);
    Ok(r)
}

/// `s = 1/2 d^T W d` for `W = diag(weights)`: the far field's variable
/// ([`ValueModel::far_field`]), half the squared distance of the nearest-point metric.
pub fn half_metric<X: Dim>(d: &VectorOf<X>, weights: &VectorOf<X>) -> f64
where
    DefaultAllocator: nalgebra::allocator::Allocator<X>,
{
    0.5 * d
        .iter()
        .zip(weights.iter())
        .map(|(dj, wj)| wj * dj * dj)
        .sum::<f64>()
}

/// The coordinate kinds of a [`ValueModel`] ([`ValueModel::kinds`]).
struct Kinds<'a> {
    invariant: u64,
    periodic: u64,
    invariant_list: &'a [usize],
    periodic_list: &'a [usize],
}

impl Kinds<'_> {
    #[inline]
    fn invariant(&self, j: usize) -> bool {
        Self::has(self.invariant, self.invariant_list, j)
    }

    #[inline]
    fn periodic(&self, j: usize) -> bool {
        Self::has(self.periodic, self.periodic_list, j)
    }

    #[inline]
    fn has(mask: u64, list: &[usize], j: usize) -> bool {
        if j < 64 {
            mask >> j & 1 == 1
        } else {
            list.contains(&j)
        }
    }
}

/// `v.floor()`, without the library call that `f64::floor` is on CPUs without SSE4.1 (the
/// nearest-point search wraps three angles per cycle point; the result is the same).
#[inline]
fn floor(v: f64) -> f64 {
    if v.abs() < 4.5e15 {
        let t = v as i64 as f64;
        if t > v { t - 1.0 } else { t }
    } else {
        v.floor()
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
struct PointModel<X: Dim, U: Dim>
where
    DefaultAllocator: Alloc<X, U>,
{
    lin: Linearization<X, U>,
    cost: CostQuadratic<X, U>,
    /// `f(x(i), u(i)) - x(i+1)`.
    defect: VectorOf<X>,
    /// `e_j . f_(xx,uu,ux)` for each state coordinate `j` (empty for iLQR).
    tensor: Vec<Contraction<X, U>>,
}

struct Stage<X: Dim, U: Dim>
where
    DefaultAllocator: Alloc<X, U>,
{
    points: Vec<PointModel<X, U>>,
    mu: f64,
    invariant: Vec<usize>,
    dims: (X, U),
}

impl<X: Dim, U: Dim> Stage<X, U>
where
    DefaultAllocator: Alloc<X, U>,
{
    fn new<D, C>(dynamics: &D, cost: &C, cycle: &LimitCycle<X, U>, options: &ValueFitOptions) -> Result<Self>
    where
        D: Dynamics<X, U> + ?Sized,
        C: RunningCost<X, U> + ?Sized,
    {
        check_cycle(cycle)?;
        let dims = (cycle.shift.shape_generic().0, cycle.controls[0].shape_generic().0);
        let nx = dims.0.value();
        let (mx, mu) = dynamics.dims();
        if (mx.value(), mu.value()) != (nx, dims.1.value()) {
            return Err(Error::invalid(
                "dynamics",
                format!(
                    "the model has {} states and {} controls, the cycle {nx} and {}",
                    mx.value(),
                    mu.value(),
                    dims.1.value()
                ),
            ));
        }
        for (i, (x, u)) in cycle.states.iter().zip(&cycle.controls).enumerate() {
            if x.len() != nx || u.len() != dims.1.value() {
                return Err(Error::Dimension {
                    field: format!("cycle point {i}"),
                    expected: nx,
                    got: x.len(),
                });
            }
        }
        if let Some(&j) = options.invariant.iter().find(|&&j| j >= nx) {
            return Err(Error::invalid(
                "invariant",
                format!("coordinate {j} is out of range (state has {nx})"),
            ));
        }
        if let Some(&j) = options.periodic.iter().find(|&&j| j >= nx) {
            return Err(Error::invalid(
                "periodic",
                format!("coordinate {j} is out of range (state has {nx})"),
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
                (0..nx)
                    .map(|j| {
                        let mut e = zeros(dims.0);
                        e[j] = 1.0;
                        dynamics.contract_hessian(x, u, &e)
                    })
                    .collect()
            } else {
                vec![]
            };
            let defect = &lin.next - cycle.successor(i);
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
            dims,
        })
    }

    /// `B(x(i), V_x', V_xx')` (eq. 4): returns `(V_x, V_xx, K)`.
    #[allow(clippy::type_complexity)]
    fn backward(
        &self,
        i: usize,
        vx_next: &VectorOf<X>,
        vxx_next: &MatrixOf<X, X>,
    ) -> Option<(VectorOf<X>, MatrixOf<X, X>, MatrixOf<U, X>)> {
        let p = &self.points[i];
        let vx_pred = vx_next + vxx_next * &p.defect;
        let tensor = (!p.tensor.is_empty()).then(|| {
            let mut t = Contraction::zeros_of(self.dims.0, self.dims.1);
            for (j, tj) in p.tensor.iter().enumerate() {
                t.xx += &tj.xx * vx_pred[j];
                t.uu += &tj.uu * vx_pred[j];
                t.ux += &tj.ux * vx_pred[j];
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
    #[allow(clippy::type_complexity)]
    fn mismatch(
        &self,
        vx: &[VectorOf<X>],
        vxx: &[MatrixOf<X, X>],
    ) -> Result<(Vec<DVector<f64>>, Vec<MatrixOf<U, X>>)> {
        let n = vx.len();
        let mut out = Vec::with_capacity(n);
        let mut gains = Vec::with_capacity(n);
        for i in 0..n {
            let j = (i + 1) % n;
            let (bx, bxx, g) = self.backward(i, &vx[j], &vxx[j]).ok_or_else(|| Self::fail(i))?;
            out.push(pack(&(&vx[i] - bx), &(&vxx[i] - bxx)));
            gains.push(g);
        }
        Ok((out, gains))
    }
}

/// Project the joint Hessian `[l_xx l_ux^T; l_ux l_uu]` onto the positive semi-definite cone.
fn convexify<X: Dim, U: Dim>(c: &mut CostQuadratic<X, U>)
where
    DefaultAllocator: Alloc<X, U>,
{
    let (nx, nu) = (c.lx.len(), c.lu.len());
    let n = nx + nu;
    // [l_xx l_ux^T; l_ux l_uu]
    let h = DMatrix::<f64>::from_fn(n, n, |i, j| match (i < nx, j < nx) {
        (true, true) => c.lxx[(i, j)],
        (false, false) => c.luu[(i - nx, j - nx)],
        (false, true) => c.lux[(i - nx, j)],
        (true, false) => c.lux[(j - nx, i)],
    });
    let h = 0.5 * (&h + h.transpose());
    let eig = h.symmetric_eigen();
    let d = DMatrix::from_diagonal(&eig.eigenvalues.map(|v| v.max(0.0)));
    let p = &eig.eigenvectors * d * eig.eigenvectors.transpose();
    for j in 0..nx {
        for i in 0..nx {
            c.lxx[(i, j)] = p[(i, j)];
        }
        for i in 0..nu {
            c.lux[(i, j)] = p[(nx + i, j)];
        }
    }
    for j in 0..nu {
        for i in 0..nu {
            c.luu[(i, j)] = p[(nx + i, nx + j)];
        }
    }
}

/// Pack `(g, H)` as `[g; vech(H)]` with off-diagonal entries weighted by `sqrt(2)`, so that the
/// Euclidean norm of the packed vector is `sqrt(|g|^2 + |H|_F^2)` for symmetric `H`.
fn pack<X: Dim>(g: &VectorOf<X>, h: &MatrixOf<X, X>) -> DVector<f64>
where
    DefaultAllocator: Alloc<X, X>,
{
    #[allow(non_snake_case)]
    let NX = g.len();
    let p = NX + NX * (NX + 1) / 2;
    let mut v = DVector::zeros(p);
    for i in 0..NX {
        v[i] = g[i];
    }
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
fn unpack<X: Dim>(v: &DVector<f64>, dim: X) -> (VectorOf<X>, MatrixOf<X, X>)
where
    DefaultAllocator: Alloc<X, X>,
{
    #[allow(non_snake_case)]
    let NX = dim.value();
    let mut g = zeros(dim);
    for i in 0..NX {
        g[i] = v[i];
    }
    let mut h = zeros_mat(dim, dim);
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

fn model_norm<X: Dim>(vx: &[VectorOf<X>], vxx: &[MatrixOf<X, X>]) -> f64
where
    DefaultAllocator: Alloc<X, X>,
{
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

fn assemble<X: Dim, U: Dim>(
    cycle: &LimitCycle<X, U>,
    costs: &[f64],
    vx: Vec<VectorOf<X>>,
    vxx: Vec<MatrixOf<X, X>>,
    gains: Vec<MatrixOf<U, X>>,
    options: &ValueFitOptions,
) -> ValueModel<X, U>
where
    DefaultAllocator: Alloc<X, U>,
{
    let (c, v) = constant_terms(costs);
    ValueModel {
        states: cycle.states.clone(),
        controls: cycle.controls.clone(),
        shift: cycle.shift.clone(),
        average_cost: c,
        v,
        vx,
        vxx,
        gains,
        invariant: options.invariant.clone(),
        periodic: options.periodic.clone(),
        far: Vec::new(),
        far_cubic: Vec::new(),
    }
}

/// The gradients and Hessians of `init` (checked to have `n` points), or zeros.
#[allow(clippy::type_complexity)]
fn initial_models<X: Dim, U: Dim>(
    init: Option<&ValueModel<X, U>>,
    n: usize,
    dim: X,
) -> Result<(Vec<VectorOf<X>>, Vec<MatrixOf<X, X>>)>
where
    DefaultAllocator: Alloc<X, U>,
{
    match init {
        Some(m) if m.len() != n => Err(Error::Dimension {
            field: "initial value model".into(),
            expected: n,
            got: m.len(),
        }),
        Some(m) if m.vx.iter().any(|g| g.len() != dim.value()) => Err(Error::Dimension {
            field: "initial value model gradients".into(),
            expected: dim.value(),
            got: m
                .vx
                .iter()
                .map(|g| g.len())
                .find(|&l| l != dim.value())
                .unwrap_or(0),
        }),
        Some(m) => Ok((m.vx.clone(), m.vxx.clone())),
        None => Ok((vec![zeros(dim); n], vec![zeros_mat(dim, dim); n])),
    }
}

/// Quadratic models by plain cyclic backward integration of eq. (4) around the ring, for
/// `options.rounds` rounds or until a round changes nothing (§VI-B, first approach), starting
/// from zero models.
pub fn backward_integration<D, C, X: Dim, U: Dim>(
    dynamics: &D,
    cost: &C,
    cycle: &LimitCycle<X, U>,
    options: &ValueFitOptions,
) -> Result<(ValueModel<X, U>, FitReport)>
where
    D: Dynamics<X, U> + ?Sized,
    C: RunningCost<X, U> + ?Sized,
    DefaultAllocator: Alloc<X, U>,
{
    backward_integration_from(dynamics, cost, cycle, None, options)
}

/// The cyclic backward integration of [`backward_integration`] (§VI-B) started from the
/// models `init` (zero models when `None`), for example from the models of a convexified
/// cost when the sweep of the exact cost diverges from zero.
pub fn backward_integration_from<D, C, X: Dim, U: Dim>(
    dynamics: &D,
    cost: &C,
    cycle: &LimitCycle<X, U>,
    init: Option<&ValueModel<X, U>>,
    options: &ValueFitOptions,
) -> Result<(ValueModel<X, U>, FitReport)>
where
    D: Dynamics<X, U> + ?Sized,
    C: RunningCost<X, U> + ?Sized,
    DefaultAllocator: Alloc<X, U>,
{
    let stage = Stage::new(dynamics, cost, cycle, options)?;
    let n = cycle.len();
    let (mut vx, mut vxx) = initial_models(init, n, stage.dims.0)?;
    let mut rounds = 0;
    let mut converged = false;
    for _ in 0..options.rounds {
        rounds += 1;
        let mut change: f64 = 0.0;
        for i in (0..n).rev() {
            let j = (i + 1) % n;
            let (gx, gxx, _) = stage
                .backward(i, &vx[j], &vxx[j])
                .ok_or_else(|| Stage::<X, U>::fail(i))?;
            if !(gx.iter().all(|v| v.is_finite()) && gxx.iter().all(|v| v.is_finite())) {
                return Err(Error::Solver {
                    solver: "cyclic backward integration",
                    reason: format!("diverged at round {rounds}, cycle point {i}"),
                });
            }
            change = change.max((&gx - &vx[i]).amax()).max((&gxx - &vxx[i]).amax());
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
/// is solved by the ring's cyclic block Cholesky (`solve_cyclic`). The Jacobian of `B` with respect to the successor's
/// model is taken by central differences. Starts from `init` (typically the result of
/// [`backward_integration`]) or from zero models.
pub fn least_squares<D, C, X: Dim, U: Dim>(
    dynamics: &D,
    cost: &C,
    cycle: &LimitCycle<X, U>,
    init: Option<&ValueModel<X, U>>,
    options: &ValueFitOptions,
) -> Result<(ValueModel<X, U>, FitReport)>
where
    D: Dynamics<X, U> + ?Sized,
    C: RunningCost<X, U> + ?Sized,
    DefaultAllocator: Alloc<X, U>,
{
    let stage = Stage::new(dynamics, cost, cycle, options)?;
    let n = cycle.len();
    let nx = stage.dims.0.value();
    let p = nx + nx * (nx + 1) / 2;
    let (mut vx, mut vxx) = initial_models(init, n, stage.dims.0)?;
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
                let (gp, hp) = unpack(&tp, stage.dims.0);
                let (ap, app, _) = stage
                    .backward(i, &gp, &hp)
                    .ok_or_else(|| Stage::<X, U>::fail(i))?;
                tp[k] -= 2.0 * h;
                let (gm, hm) = unpack(&tp, stage.dims.0);
                let (am, amm, _) = stage
                    .backward(i, &gm, &hm)
                    .ok_or_else(|| Stage::<X, U>::fail(i))?;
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
            let step = match solve_cyclic(&diag, &upper, &neg_g) {
                Ok(s) => s,
                Err(_) => {
                    lambda *= 10.0;
                    continue;
                }
            };
            let trial: Vec<DVector<f64>> = theta.iter().zip(&step).map(|(t, s)| t + s).collect();
            let (tvx, tvxx): (Vec<_>, Vec<_>) = trial.iter().map(|t| unpack(t, stage.dims.0)).unzip();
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
    use crate::model::{Const, Matrix, Vector};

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
    fn the_floor_is_f64_floor() {
        for v in [
            0.0,
            0.3,
            0.5,
            0.99999,
            1.0,
            2.5,
            -0.3,
            -0.5,
            -1.0,
            -1.5,
            -2.0,
            1e15,
            -1e15 - 0.5,
            4e15 + 0.5,
            1e300,
            -1e300,
        ] {
            assert_eq!(floor(v).to_bits(), v.floor().to_bits(), "{v}");
        }
        assert!(floor(f64::NAN).is_nan());
    }

    #[test]
    fn the_pruned_nearest_point_search_is_the_full_search() {
        use rand::{RngExt, SeedableRng};
        let mut rng = rand::rngs::StdRng::seed_from_u64(7);
        let n = 17;
        let states: Vec<Vector<3>> = (0..n)
            .map(|_| Vector::<3>::from_fn(|_, _| rng.random_range(-4.0..4.0)))
            .collect();
        let m = ValueModel {
            controls: vec![Vector::<1>::zeros(); n],
            shift: Vector::<3>::zeros(),
            average_cost: 0.0,
            v: vec![0.0; n],
            vx: vec![Vector::<3>::zeros(); n],
            vxx: vec![Matrix::<3, 3>::zeros(); n],
            gains: vec![Matrix::<1, 3>::zeros(); n],
            invariant: vec![0],
            periodic: vec![2],
            far: Vec::new(),
            far_cubic: Vec::new(),
            states,
        };
        for _ in 0..500 {
            let x = Vector::<3>::from_fn(|_, _| rng.random_range(-8.0..8.0));
            let w = Vector::<3>::from_fn(|_, _| rng.random_range(0.0..2.0));
            let full = (0..n)
                .map(|i| (0..3).map(|j| w[j] * m.delta(i, &x)[j].powi(2)).sum::<f64>())
                .enumerate()
                .fold((0, f64::INFINITY), |b, (i, d)| if d < b.1 { (i, d) } else { b })
                .0;
            assert_eq!(m.nearest(&x, &w), full);
        }
    }

    #[test]
    fn the_far_field_gradient_is_exact_and_its_hessian_the_quartics() {
        let n = 3;
        let mut m = ValueModel {
            states: vec![
                Vector::<2>::new(1.0, 0.0),
                Vector::<2>::new(0.0, 1.0),
                Vector::<2>::new(-1.0, 0.0),
            ],
            controls: vec![Vector::<1>::zeros(); n],
            shift: Vector::<2>::zeros(),
            average_cost: 0.0,
            v: vec![0.0; n],
            vx: vec![Vector::<2>::zeros(); n],
            vxx: vec![Matrix::<2, 2>::zeros(); n],
            gains: vec![Matrix::<1, 2>::zeros(); n],
            invariant: vec![],
            periodic: vec![],
            far: vec![0.7, 0.0, 1.3],
            far_cubic: vec![Vector::<2>::new(0.4, -0.9); n],
        };
        let w = Vector::<2>::new(2.0, 0.5);
        let f = |m: &ValueModel<Const<2>, Const<1>>, d: &Vector<2>| {
            m.far_field(0, d, &w, &mut Vector::<2>::zeros(), &mut Matrix::<2, 2>::zeros())
        };
        let d = Vector::<2>::new(0.3, -0.8);
        let (mut g, mut h) = (Vector::<2>::zeros(), Matrix::<2, 2>::zeros());
        let v = m.far_field(0, &d, &w, &mut g, &mut h);
        let s = 0.5 * (2.0 * 0.09 + 0.5 * 0.64);
        assert!((v - (0.7 * s * s + s * (0.4 * 0.3 + 0.9 * 0.8))).abs() < 1e-14);
        for j in 0..2 {
            let e = Vector::<2>::from_fn(|i, _| if i == j { 1e-6 } else { 0.0 });
            let fd = (f(&m, &(d + e)) - f(&m, &(d - e))) / 2e-6;
            assert!((fd - g[j]).abs() < 1e-8, "{fd} {}", g[j]);
        }
        // The Hessian is the quartic's alone: the exact Hessian of beta s^2 (no cubic).
        m.far_cubic.clear();
        for j in 0..2 {
            let e = Vector::<2>::from_fn(|i, _| if i == j { 1e-5 } else { 0.0 });
            let grad = |d: &Vector<2>| {
                let mut g = Vector::<2>::zeros();
                m.far_field(0, d, &w, &mut g, &mut Matrix::<2, 2>::zeros());
                g
            };
            let fd = (grad(&(d + e)) - grad(&(d - e))) / 2e-5;
            for i in 0..2 {
                assert!((fd[i] - h[(i, j)]).abs() < 1e-7, "{} {}", fd[i], h[(i, j)]);
            }
        }
        assert!(h.symmetric_eigenvalues().min() >= -1e-12);
        // Without coefficients the term is zero and adds nothing.
        m.far.clear();
        let (mut g0, mut h0) = (Vector::<2>::zeros(), Matrix::<2, 2>::zeros());
        assert_eq!(m.far_field(0, &d, &w, &mut g0, &mut h0), 0.0);
        assert_eq!((g0, h0), (Vector::<2>::zeros(), Matrix::<2, 2>::zeros()));
    }

    #[test]
    fn the_cyclic_solve_satisfies_the_ring_system() {
        use rand::SeedableRng;
        use rand_distr::{Distribution, StandardNormal};
        let mut rng = rand::rngs::StdRng::seed_from_u64(5);
        let mut g = || -> f64 { StandardNormal.sample(&mut rng) };
        for &(n, p) in &[(2usize, 3usize), (3, 2), (5, 3), (12, 4), (40, 6)] {
            let upper: Vec<DMatrix<f64>> = (0..n).map(|_| DMatrix::from_fn(p, p, |_, _| 0.3 * g())).collect();
            let diag: Vec<DMatrix<f64>> = (0..n)
                .map(|_| {
                    let m = DMatrix::from_fn(p, p, |_, _| g());
                    &m * m.transpose() + DMatrix::identity(p, p) * (4.0 * p as f64)
                })
                .collect();
            let b: Vec<DVector<f64>> = (0..n).map(|_| DVector::from_fn(p, |_, _| g())).collect();
            let x = solve_cyclic(&diag, &upper, &b).unwrap();
            for i in 0..n {
                let (prev, next) = ((i + n - 1) % n, (i + 1) % n);
                let r = &diag[i] * &x[i] + &upper[i] * &x[next] + upper[prev].transpose() * &x[prev] - &b[i];
                assert!(r.amax() < 1e-10, "n={n} p={p} block {i}: {}", r.amax());
            }
        }
        let neg = vec![DMatrix::<f64>::identity(2, 2) * -1.0; 3];
        let zero = vec![DMatrix::<f64>::zeros(2, 2); 3];
        let e = solve_cyclic(
            &neg,
            &zero,
            &[DVector::zeros(2), DVector::zeros(2), DVector::zeros(2)],
        );
        assert!(e.unwrap_err().to_string().contains("not positive definite"));
    }

    #[test]
    fn pack_roundtrip() {
        let g = Vector::<3>::new(1.0, 2.0, 3.0);
        let h = Matrix::<3, 3>::new(1.0, 2.0, 3.0, 2.0, 5.0, 6.0, 3.0, 6.0, 9.0);
        let v = pack(&g, &h);
        assert!((v.norm_squared() - (g.norm_squared() + h.norm_squared())).abs() < 1e-12);
        let (g2, h2) = unpack(&v, nalgebra::Const::<3>);
        assert!((g - g2).amax() < 1e-15 && (h - h2).amax() < 1e-14);
    }
}
