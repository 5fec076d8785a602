//! Inverse dynamics by least squares (paper §III-B): given consecutive states `x, x'`, the
//! control `u = argmin_u |W (x' - f(x, u))|^2`, optionally within box limits, by a
//! projected Levenberg-Marquardt iteration on `f_u`.

use crate::model::Const;
use crate::model::{Dynamics, Linearization, Matrix, Vector};

/// Settings of the least-squares inverse dynamics.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct InverseDynamicsOptions<const NX: usize, const NU: usize> {
    /// Diagonal weights `W` of the residual `W (x' - f(x, u))`, one per state coordinate
    /// (positive). Positions and velocities have different units; see `docs/cycle.md`.
    pub weights: Vector<NX>,
    /// Optional box limits `lo <= u <= hi` (elementwise, `lo <= hi`).
    pub bounds: Option<(Vector<NU>, Vector<NU>)>,
    /// Maximum Gauss-Newton iterations per solve.
    pub max_iterations: usize,
    /// Stop when the Gauss-Newton step is below `tolerance * (1 + |u|_inf)`.
    pub tolerance: f64,
    /// Newton instead of Gauss-Newton: add the residual curvature `-(W^2 psi) . f_uu` from
    /// [`Dynamics::contract_hessian`] (falling back to Gauss-Newton where that is not positive
    /// definite). Gauss-Newton converges only linearly when the residual is large; Newton
    /// stays quadratic at the price of the second derivatives.
    pub second_order: bool,
}

impl<const NX: usize, const NU: usize> Default for InverseDynamicsOptions<NX, NU> {
    fn default() -> Self {
        InverseDynamicsOptions {
            weights: Vector::repeat(1.0),
            bounds: None,
            max_iterations: 30,
            tolerance: 1e-12,
            second_order: false,
        }
    }
}

/// The result of one inverse-dynamics solve.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct InverseDynamics<const NX: usize, const NU: usize> {
    /// The least-squares control.
    pub u: Vector<NU>,
    /// The model linearised at `(x, u)`: `f(x, u)`, `f_x`, `f_u`.
    pub lin: Linearization<Const<NX>, Const<NU>>,
    /// `free[j]` is false when `u[j]` sits at a bound that the residual pushes against.
    pub free: [bool; NU],
    /// Iterations used.
    pub iterations: usize,
    /// Whether the step tolerance was met (otherwise the iteration limit or the damping
    /// limit stopped it; `u` is still the best control found).
    pub converged: bool,
}

impl<const NX: usize, const NU: usize> InverseDynamics<NX, NU> {
    /// The dynamics residual `psi = x' - f(x, u)` for the target `x'`.
    pub fn residual(&self, x_next: &Vector<NX>) -> Vector<NX> {
        x_next - self.lin.next
    }

    /// Every number finite?
    pub fn is_finite(&self) -> bool {
        self.u.iter().all(|v| v.is_finite())
            && self.lin.next.iter().all(|v| v.is_finite())
            && self.lin.fx.iter().all(|v| v.is_finite())
            && self.lin.fu.iter().all(|v| v.is_finite())
    }
}

#[inline]
fn clamp<const NU: usize>(u: &Vector<NU>, bounds: &Option<(Vector<NU>, Vector<NU>)>) -> Vector<NU> {
    match bounds {
        Some((lo, hi)) => u.zip_zip_map(lo, hi, |v, l, h| v.max(l).min(h)),
        None => *u,
    }
}

/// Free set of a box-constrained problem with gradient `g` at `u`.
#[inline]
fn free_set<const NU: usize>(
    u: &Vector<NU>,
    g: &Vector<NU>,
    bounds: &Option<(Vector<NU>, Vector<NU>)>,
) -> [bool; NU] {
    let mut free = [true; NU];
    if let Some((lo, hi)) = bounds {
        for j in 0..NU {
            let at_lo = u[j] <= lo[j] && g[j] > 0.0;
            let at_hi = u[j] >= hi[j] && g[j] < 0.0;
            free[j] = !(at_lo || at_hi || lo[j] == hi[j]);
        }
    }
    free
}

/// Replace the rows and columns of fixed components by the identity (and the right-hand
/// side by zero), so the reduced Newton system can be solved at full size.
#[inline]
pub(crate) fn restrict<const NU: usize, const C: usize>(
    h: &mut Matrix<NU, NU>,
    rhs: &mut Matrix<NU, C>,
    free: &[bool; NU],
) {
    for j in 0..NU {
        if !free[j] {
            for k in 0..NU {
                h[(j, k)] = 0.0;
                h[(k, j)] = 0.0;
            }
            h[(j, j)] = 1.0;
            for c in 0..C {
                rhs[(j, c)] = 0.0;
            }
        }
    }
}

/// Solve the least-squares inverse dynamics `argmin_u |W (x' - f(x, u))|^2` (§III-B) from
/// the warm start `u0`, by projected Levenberg-Marquardt on `f_u` (one Gauss-Newton step is
/// exact when `f` is affine in `u`). Allocation-free.
pub fn solve<D, const NX: usize, const NU: usize>(
    d: &D,
    x: &Vector<NX>,
    x_next: &Vector<NX>,
    u0: &Vector<NU>,
    opts: &InverseDynamicsOptions<NX, NU>,
) -> InverseDynamics<NX, NU>
where
    D: Dynamics<Const<NX>, Const<NU>> + ?Sized,
{
    let w2 = opts.weights.component_mul(&opts.weights);
    let mut u = clamp(u0, &opts.bounds);
    if !u.iter().all(|v| v.is_finite()) {
        u = clamp(&Vector::zeros(), &opts.bounds);
    }
    let mut lin = d.linearize(x, &u);
    let mut r = x_next - lin.next;
    let mut f = 0.5 * r.dot(&r.component_mul(&w2));
    let mut mu = 1e-12;
    let mut free = [true; NU];
    let mut converged = false;
    let mut iterations = 0;
    if !f.is_finite() {
        return InverseDynamics {
            u,
            lin,
            free,
            iterations,
            converged,
        };
    }
    while iterations < opts.max_iterations {
        iterations += 1;
        // Weighted Jacobian J = W f_u: H = J^T J, gradient of F = 1/2 |W r|^2 is -J^T W r.
        let wfu = Matrix::<NX, NU>::from_fn(|i, j| w2[i] * lin.fu[(i, j)]);
        let mut h = lin.fu.tr_mul(&wfu);
        let g = -wfu.tr_mul(&r);
        if opts.second_order {
            let ct = d.contract_hessian(x, &u, &r.component_mul(&w2));
            let hn = h - ct.uu;
            if hn.iter().all(|v| v.is_finite()) && hn.cholesky().is_some() {
                h = hn;
            }
        }
        free = free_set(&u, &g, &opts.bounds);
        let scale = (0..NU)
            .map(|j| h[(j, j)])
            .fold(0.0, f64::max)
            .max(f64::MIN_POSITIVE);
        let mut accepted = false;
        while mu < 1e10 {
            let mut hm = h;
            for j in 0..NU {
                hm[(j, j)] += mu * (h[(j, j)] + 1e-6 * scale);
            }
            let mut rhs = -g;
            restrict(&mut hm, &mut rhs, &free);
            let Some(ch) = hm.cholesky() else {
                mu *= 10.0;
                continue;
            };
            let du = ch.solve(&rhs);
            if !du.iter().all(|v| v.is_finite()) {
                mu *= 10.0;
                continue;
            }
            if du.amax() <= opts.tolerance * (1.0 + u.amax()) {
                converged = true;
                break;
            }
            let un = clamp(&(u + du), &opts.bounds);
            let rn = x_next - d.step(x, &un);
            let fn_ = 0.5 * rn.dot(&rn.component_mul(&w2));
            // Near the solution the objective changes at the level of its rounding error:
            // accept a step that does not increase it by more than that.
            if fn_.is_finite() && fn_ <= f + 8.0 * f64::EPSILON * f {
                u = un;
                mu = (mu / 10.0).max(1e-15);
                accepted = true;
                break;
            }
            mu *= 10.0;
        }
        if converged || !accepted {
            break;
        }
        lin = d.linearize(x, &u);
        r = x_next - lin.next;
        f = 0.5 * r.dot(&r.component_mul(&w2));
        if f == 0.0 {
            converged = true;
            break;
        }
    }
    InverseDynamics {
        u,
        lin,
        free,
        iterations,
        converged,
    }
}

/// Derivatives of the inverse-dynamics control with respect to the two states,
/// `(du/dx, du/dx')`, from its optimality condition `f_u^T W^2 (x' - f(x, u)) = 0`
/// (implicit function theorem). Components at an active bound have zero derivative.
///
/// `contraction` holds `(w . f_uu, w . f_ux)` for `w = W^2 psi` (exact derivative) or `None`
/// for the Gauss-Newton approximation `du = (f_u^T W^2 f_u)^-1 f_u^T W^2 (dx' - f_x dx)`,
/// which is exact when `psi = 0` or `f` is affine in `u` with constant `f_u`.
pub fn control_derivatives<const NX: usize, const NU: usize>(
    id: &InverseDynamics<NX, NU>,
    weights: &Vector<NX>,
    contraction: Option<(&Matrix<NU, NU>, &Matrix<NU, NX>)>,
) -> (Matrix<NU, NX>, Matrix<NU, NX>) {
    let w2 = weights.component_mul(weights);
    let fu = &id.lin.fu;
    let fut_w2 = Matrix::<NU, NX>::from_fn(|j, i| fu[(i, j)] * w2[i]);
    let gn = fut_w2 * fu;
    let scale = (0..NU)
        .map(|j| gn[(j, j)])
        .fold(0.0, f64::max)
        .max(f64::MIN_POSITIVE);
    let attempt = |m: &Matrix<NU, NU>, extra: Option<&Matrix<NU, NX>>| {
        let mut m = *m;
        for j in 0..NU {
            m[(j, j)] += 1e-12 * scale;
        }
        let mut rhs_b = fut_w2;
        let mut rhs_a = -(fut_w2 * id.lin.fx);
        if let Some(cux) = extra {
            rhs_a += cux;
        }
        let mut m2 = m;
        restrict(&mut m, &mut rhs_a, &id.free);
        restrict(&mut m2, &mut rhs_b, &id.free);
        let ch = m.cholesky()?;
        Some((ch.solve(&rhs_a), ch.solve(&rhs_b)))
    };
    if let Some((cuu, cux)) = contraction
        && let Some(r) = attempt(&(gn - cuu), Some(cux))
    {
        return r;
    }
    attempt(&gn, None).unwrap_or((Matrix::zeros(), Matrix::zeros()))
}
