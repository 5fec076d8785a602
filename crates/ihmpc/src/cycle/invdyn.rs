//! Inverse dynamics by least squares (paper §III-B): given consecutive states `x, x'`, the
//! control `u = argmin_u |W (x' - f(x, u))|^2`, optionally within box limits, by a
//! projected Levenberg-Marquardt iteration on `f_u`.

use crate::model::{
    Alloc, Allocator, DefaultAllocator, Dim, DimName, Dynamics, Linearization, MatrixOf, VectorOf,
};
use nalgebra::OVector;

/// Settings of the least-squares inverse dynamics, for state dimension `X` and control
/// dimension `U`.
#[derive(Clone, Debug, PartialEq)]
pub struct InverseDynamicsOptions<X: Dim, U: Dim>
where
    DefaultAllocator: Alloc<X, U>,
{
    /// Diagonal weights `W` of the residual `W (x' - f(x, u))`, one per state coordinate
    /// (positive). Positions and velocities have different units; see `docs/cycle.md`.
    pub weights: VectorOf<X>,
    /// Optional box limits `lo <= u <= hi` (elementwise, `lo <= hi`).
    pub bounds: Option<(VectorOf<U>, VectorOf<U>)>,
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

impl<X: Dim, U: Dim> InverseDynamicsOptions<X, U>
where
    DefaultAllocator: Alloc<X, U>,
{
    /// The defaults for a state of dimension `x`: unit weights, no bounds, 30 iterations,
    /// tolerance `1e-12`, Gauss-Newton.
    pub fn new(x: X) -> Self {
        InverseDynamicsOptions {
            weights: VectorOf::<X>::repeat_generic(x, nalgebra::Const::<1>, 1.0),
            bounds: None,
            max_iterations: 30,
            tolerance: 1e-12,
            second_order: false,
        }
    }
}

impl<X: DimName, U: DimName> Default for InverseDynamicsOptions<X, U>
where
    DefaultAllocator: Alloc<X, U>,
{
    fn default() -> Self {
        Self::new(X::name())
    }
}

/// The result of one inverse-dynamics solve.
#[derive(Clone, Debug, PartialEq)]
pub struct InverseDynamics<X: Dim, U: Dim>
where
    DefaultAllocator: Alloc<X, U>,
{
    /// The least-squares control.
    pub u: VectorOf<U>,
    /// The model linearised at `(x, u)`: `f(x, u)`, `f_x`, `f_u`.
    pub lin: Linearization<X, U>,
    /// `free[j]` is false when `u[j]` sits at a bound that the residual pushes against.
    pub free: OVector<bool, U>,
    /// Iterations used.
    pub iterations: usize,
    /// Whether the step tolerance was met (otherwise the iteration limit or the damping
    /// limit stopped it; `u` is still the best control found).
    pub converged: bool,
}

impl<X: Dim, U: Dim> InverseDynamics<X, U>
where
    DefaultAllocator: Alloc<X, U>,
{
    /// The dynamics residual `psi = x' - f(x, u)` for the target `x'`.
    pub fn residual(&self, x_next: &VectorOf<X>) -> VectorOf<X> {
        x_next - &self.lin.next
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
fn clamp<U: Dim>(u: &VectorOf<U>, bounds: &Option<(VectorOf<U>, VectorOf<U>)>) -> VectorOf<U>
where
    DefaultAllocator: Allocator<U>,
{
    match bounds {
        Some((lo, hi)) => u.zip_zip_map(lo, hi, |v, l, h| v.max(l).min(h)),
        None => u.clone(),
    }
}

/// Free set of a box-constrained problem with gradient `g` at `u`.
#[inline]
fn free_set<U: Dim>(
    u: &VectorOf<U>,
    g: &VectorOf<U>,
    bounds: &Option<(VectorOf<U>, VectorOf<U>)>,
) -> OVector<bool, U>
where
    DefaultAllocator: Allocator<U>,
{
    let mut free = u.map(|_| true);
    if let Some((lo, hi)) = bounds {
        for j in 0..u.len() {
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
pub(crate) fn restrict<U: Dim, C: Dim>(
    h: &mut MatrixOf<U, U>,
    rhs: &mut MatrixOf<U, C>,
    free: &OVector<bool, U>,
) where
    DefaultAllocator: Allocator<U, U> + Allocator<U, C> + Allocator<U>,
{
    let nu = h.nrows();
    for j in 0..nu {
        if !free[j] {
            for k in 0..nu {
                h[(j, k)] = 0.0;
                h[(k, j)] = 0.0;
            }
            h[(j, j)] = 1.0;
            for c in 0..rhs.ncols() {
                rhs[(j, c)] = 0.0;
            }
        }
    }
}

/// Solve the least-squares inverse dynamics `argmin_u |W (x' - f(x, u))|^2` (§III-B) from
/// the warm start `u0`, by projected Levenberg-Marquardt on `f_u` (one Gauss-Newton step is
/// exact when `f` is affine in `u`). Allocation-free for compile-time sizes.
pub fn solve<D, X: Dim, U: Dim>(
    d: &D,
    x: &VectorOf<X>,
    x_next: &VectorOf<X>,
    u0: &VectorOf<U>,
    opts: &InverseDynamicsOptions<X, U>,
) -> InverseDynamics<X, U>
where
    D: Dynamics<X, U> + ?Sized,
    DefaultAllocator: Alloc<X, U>,
{
    let w2 = opts.weights.component_mul(&opts.weights);
    let mut u = clamp(u0, &opts.bounds);
    if !u.iter().all(|v| v.is_finite()) {
        u = clamp(&u.map(|_| 0.0), &opts.bounds);
    }
    let nu = u.len();
    let mut lin = d.linearize(x, &u);
    let mut r = x_next - &lin.next;
    let mut f = 0.5 * r.dot(&r.component_mul(&w2));
    let mut mu = 1e-12;
    let mut free = u.map(|_| true);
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
        let (xd, ud) = lin.fu.shape_generic();
        let wfu = MatrixOf::<X, U>::from_fn_generic(xd, ud, |i, j| w2[i] * lin.fu[(i, j)]);
        let mut h = lin.fu.tr_mul(&wfu);
        let g = -wfu.tr_mul(&r);
        if opts.second_order {
            let ct = d.contract_hessian(x, &u, &r.component_mul(&w2));
            let hn = &h - &ct.uu;
            if hn.iter().all(|v| v.is_finite()) && hn.clone().cholesky().is_some() {
                h = hn;
            }
        }
        free = free_set(&u, &g, &opts.bounds);
        let scale = (0..nu)
            .map(|j| h[(j, j)])
            .fold(0.0, f64::max)
            .max(f64::MIN_POSITIVE);
        let mut accepted = false;
        while mu < 1e10 {
            let mut hm = h.clone();
            for j in 0..nu {
                hm[(j, j)] += mu * (h[(j, j)] + 1e-6 * scale);
            }
            let mut rhs = -&g;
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
            let un = clamp(&(&u + du), &opts.bounds);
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
        r = x_next - &lin.next;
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
#[allow(clippy::type_complexity)]
pub fn control_derivatives<X: Dim, U: Dim>(
    id: &InverseDynamics<X, U>,
    weights: &VectorOf<X>,
    contraction: Option<(&MatrixOf<U, U>, &MatrixOf<U, X>)>,
) -> (MatrixOf<U, X>, MatrixOf<U, X>)
where
    DefaultAllocator: Alloc<X, U>,
{
    let w2 = weights.component_mul(weights);
    let fu = &id.lin.fu;
    let (xd, ud) = fu.shape_generic();
    let nu = fu.ncols();
    let fut_w2 = MatrixOf::<U, X>::from_fn_generic(ud, xd, |j, i| fu[(i, j)] * w2[i]);
    let gn = &fut_w2 * fu;
    let scale = (0..nu)
        .map(|j| gn[(j, j)])
        .fold(0.0, f64::max)
        .max(f64::MIN_POSITIVE);
    let attempt = |m: &MatrixOf<U, U>, extra: Option<&MatrixOf<U, X>>| {
        let mut m = m.clone();
        for j in 0..nu {
            m[(j, j)] += 1e-12 * scale;
        }
        let mut rhs_b = fut_w2.clone();
        let mut rhs_a = -(&fut_w2 * &id.lin.fx);
        if let Some(cux) = extra {
            rhs_a += cux;
        }
        let mut m2 = m.clone();
        restrict(&mut m, &mut rhs_a, &id.free);
        restrict(&mut m2, &mut rhs_b, &id.free);
        let ch = m.cholesky()?;
        Some((ch.solve(&rhs_a), ch.solve(&rhs_b)))
    };
    if let Some((cuu, cux)) = contraction
        && let Some(r) = attempt(&(&gn - cuu), Some(cux))
    {
        return r;
    }
    attempt(&gn, None).unwrap_or_else(|| {
        (
            MatrixOf::<U, X>::zeros_generic(ud, xd),
            MatrixOf::<U, X>::zeros_generic(ud, xd),
        )
    })
}
