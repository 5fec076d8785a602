//! Inverse dynamics by least squares (paper §III-B): given consecutive states `x, x'`, the
//! control `u = argmin_u |W (x' - f(x, u))|^2`, optionally within box limits, by a
//! projected Levenberg-Marquardt iteration on `f_u`.

use crate::ddp::kernels::{cholesky_in_place, cholesky_solve_mut, component_mul_into, restrict_to_free};
use crate::model::{
    Alloc, Allocator, Contraction, DefaultAllocator, Dim, DimName, Dynamics, Linearization, MatrixOf,
    VectorOf, zeros, zeros_mat,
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

/// `free` <- the free set of a box-constrained problem with gradient `g` at `u`.
#[inline]
fn set_free<U: Dim>(
    free: &mut OVector<bool, U>,
    u: &VectorOf<U>,
    g: &VectorOf<U>,
    bounds: &Option<(VectorOf<U>, VectorOf<U>)>,
) where
    DefaultAllocator: Allocator<U>,
{
    free.fill(true);
    if let Some((lo, hi)) = bounds {
        for j in 0..u.len() {
            let at_lo = u[j] <= lo[j] && g[j] > 0.0;
            let at_hi = u[j] >= hi[j] && g[j] < 0.0;
            free[j] = !(at_lo || at_hi || lo[j] == hi[j]);
        }
    }
}

/// Replace the rows and columns of fixed components by the identity (and the right-hand
/// side by zero), so the reduced Newton system can be solved at full size.
#[inline]
fn restrict<U: Dim, C: Dim>(h: &mut MatrixOf<U, U>, rhs: &mut MatrixOf<U, C>, free: &OVector<bool, U>)
where
    DefaultAllocator: Allocator<U, U> + Allocator<U, C> + Allocator<U>,
{
    restrict_to_free(h, free);
    for j in 0..free.len() {
        if !free[j] {
            rhs.row_mut(j).fill(0.0);
        }
    }
}

/// The temporaries of [`solve_into`] and [`control_derivatives_into`], sized once for states
/// of dimension `X` and controls of dimension `U`.
#[derive(Clone, Debug)]
pub struct Scratch<X: Dim, U: Dim>
where
    DefaultAllocator: Alloc<X, U>,
{
    w2: VectorOf<X>,
    r: VectorOf<X>,
    rw: VectorOf<X>,
    xn: VectorOf<X>,
    wfu: MatrixOf<X, U>,
    fut_w2: MatrixOf<U, X>,
    h: MatrixOf<U, U>,
    hm: MatrixOf<U, U>,
    hc: MatrixOf<U, U>,
    g: VectorOf<U>,
    du: VectorOf<U>,
    un: VectorOf<U>,
    ct: Contraction<X, U>,
}

impl<X: Dim, U: Dim> Scratch<X, U>
where
    DefaultAllocator: Alloc<X, U>,
{
    /// Scratch for states of dimension `x` and controls of dimension `u`.
    pub fn new(x: X, u: U) -> Self {
        Scratch {
            w2: zeros(x),
            r: zeros(x),
            rw: zeros(x),
            xn: zeros(x),
            wfu: zeros_mat(x, u),
            fut_w2: zeros_mat(u, x),
            h: zeros_mat(u, u),
            hm: zeros_mat(u, u),
            hc: zeros_mat(u, u),
            g: zeros(u),
            du: zeros(u),
            un: zeros(u),
            ct: Contraction::zeros_of(x, u),
        }
    }
}

/// `out = clamp(u)` within `bounds` (a copy without them).
fn clamp_into<U: Dim>(out: &mut VectorOf<U>, u: &VectorOf<U>, bounds: &Option<(VectorOf<U>, VectorOf<U>)>)
where
    DefaultAllocator: Allocator<U>,
{
    match bounds {
        Some((lo, hi)) => {
            for j in 0..u.len() {
                out[j] = u[j].max(lo[j]).min(hi[j]);
            }
        }
        None => out.copy_from(u),
    }
}

/// `1/2 |W r|^2` as `1/2 r . (r * w2)`, `rw` scratch.
fn half_weighted_norm<X: Dim>(r: &VectorOf<X>, w2: &VectorOf<X>, rw: &mut VectorOf<X>) -> f64
where
    DefaultAllocator: Allocator<X>,
{
    component_mul_into(rw, r, w2);
    0.5 * r.dot(rw)
}

/// Solve the least-squares inverse dynamics `argmin_u |W (x' - f(x, u))|^2` (§III-B) from
/// the warm start `u0`, by projected Levenberg-Marquardt on `f_u` (one Gauss-Newton step is
/// exact when `f` is affine in `u`). See [`solve_into`].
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
    let (xd, ud) = (x.shape_generic().0, u0.shape_generic().0);
    let mut out = InverseDynamics {
        u: zeros(ud),
        lin: Linearization::zeros(xd, ud),
        free: OVector::<bool, U>::from_element_generic(ud, nalgebra::Const::<1>, true),
        iterations: 0,
        converged: false,
    };
    solve_into(d, x, x_next, u0, opts, &mut out, &mut Scratch::new(xd, ud));
    out
}

/// [`solve`] written into `out` (`u0` may not be `out.u`), with the temporaries in `s`: nothing
/// is allocated once the model's in-place methods allocate nothing.
pub fn solve_into<D, X: Dim, U: Dim>(
    d: &D,
    x: &VectorOf<X>,
    x_next: &VectorOf<X>,
    u0: &VectorOf<U>,
    opts: &InverseDynamicsOptions<X, U>,
    out: &mut InverseDynamics<X, U>,
    s: &mut Scratch<X, U>,
) where
    D: Dynamics<X, U> + ?Sized,
    DefaultAllocator: Alloc<X, U>,
{
    component_mul_into(&mut s.w2, &opts.weights, &opts.weights);
    let u = &mut out.u;
    clamp_into(u, u0, &opts.bounds);
    if !u.iter().all(|v| v.is_finite()) {
        s.un.fill(0.0);
        clamp_into(u, &s.un, &opts.bounds);
    }
    let nu = u.len();
    let lin = &mut out.lin;
    d.linearize_into(x, u, lin);
    s.r.copy_from(x_next);
    s.r -= &lin.next;
    let mut f = half_weighted_norm(&s.r, &s.w2, &mut s.rw);
    let mut mu = 1e-12;
    let free = &mut out.free;
    free.fill(true);
    out.converged = false;
    out.iterations = 0;
    if !f.is_finite() {
        return;
    }
    while out.iterations < opts.max_iterations {
        out.iterations += 1;
        // Weighted Jacobian J = W f_u: H = J^T J, gradient of F = 1/2 |W r|^2 is -J^T W r.
        for j in 0..nu {
            for i in 0..s.w2.len() {
                s.wfu[(i, j)] = s.w2[i] * lin.fu[(i, j)];
            }
        }
        lin.fu.tr_mul_to(&s.wfu, &mut s.h);
        s.wfu.tr_mul_to(&s.r, &mut s.g);
        s.g.neg_mut();
        if opts.second_order {
            component_mul_into(&mut s.rw, &s.r, &s.w2);
            d.contract_hessian_into(x, u, &s.rw, &mut s.ct);
            // The Newton matrix f_u^T W^2 f_u - w . f_uu, where it is positive definite.
            s.hm.copy_from(&s.h);
            s.hm -= &s.ct.uu;
            if s.hm.iter().all(|v| v.is_finite()) {
                s.hc.copy_from(&s.hm);
                if cholesky_in_place(&mut s.hc) {
                    s.h.copy_from(&s.hm);
                }
            }
        }
        set_free(free, u, &s.g, &opts.bounds);
        let scale = (0..nu)
            .map(|j| s.h[(j, j)])
            .fold(0.0, f64::max)
            .max(f64::MIN_POSITIVE);
        let mut accepted = false;
        while mu < 1e10 {
            s.hm.copy_from(&s.h);
            for j in 0..nu {
                s.hm[(j, j)] += mu * (s.h[(j, j)] + 1e-6 * scale);
            }
            s.du.copy_from(&s.g);
            s.du.neg_mut();
            restrict(&mut s.hm, &mut s.du, free);
            if !cholesky_in_place(&mut s.hm) {
                mu *= 10.0;
                continue;
            }
            cholesky_solve_mut(&s.hm, &mut s.du);
            if !s.du.iter().all(|v| v.is_finite()) {
                mu *= 10.0;
                continue;
            }
            if s.du.amax() <= opts.tolerance * (1.0 + u.amax()) {
                out.converged = true;
                break;
            }
            for j in 0..nu {
                s.du[j] += u[j];
            }
            clamp_into(&mut s.un, &s.du, &opts.bounds);
            d.step_into(x, &s.un, &mut s.xn);
            for i in 0..s.xn.len() {
                s.xn[i] = x_next[i] - s.xn[i];
            }
            let fn_ = half_weighted_norm(&s.xn, &s.w2, &mut s.rw);
            // Near the solution the objective changes at the level of its rounding error:
            // accept a step that does not increase it by more than that.
            if fn_.is_finite() && fn_ <= f + 8.0 * f64::EPSILON * f {
                u.copy_from(&s.un);
                mu = (mu / 10.0).max(1e-15);
                accepted = true;
                break;
            }
            mu *= 10.0;
        }
        if out.converged || !accepted {
            break;
        }
        d.linearize_into(x, u, lin);
        s.r.copy_from(x_next);
        s.r -= &lin.next;
        f = half_weighted_norm(&s.r, &s.w2, &mut s.rw);
        if f == 0.0 {
            out.converged = true;
            break;
        }
    }
}

/// Derivatives of the inverse-dynamics control with respect to the two states,
/// `(du/dx, du/dx')`, from its optimality condition `f_u^T W^2 (x' - f(x, u)) = 0`
/// (implicit function theorem). Components at an active bound have zero derivative.
///
/// `contraction` holds `(w . f_uu, w . f_ux)` for `w = W^2 psi` (exact derivative) or `None`
/// for the Gauss-Newton approximation `du = (f_u^T W^2 f_u)^-1 f_u^T W^2 (dx' - f_x dx)`,
/// which is exact when `psi = 0` or `f` is affine in `u` with constant `f_u`.
/// See [`control_derivatives_into`].
#[allow(clippy::type_complexity)]
pub fn control_derivatives<X: Dim, U: Dim>(
    id: &InverseDynamics<X, U>,
    weights: &VectorOf<X>,
    contraction: Option<(&MatrixOf<U, U>, &MatrixOf<U, X>)>,
) -> (MatrixOf<U, X>, MatrixOf<U, X>)
where
    DefaultAllocator: Alloc<X, U>,
{
    let (xd, ud) = id.lin.fu.shape_generic();
    let (mut du_a, mut du_b) = (zeros_mat(ud, xd), zeros_mat(ud, xd));
    let mut s = Scratch::new(xd, ud);
    control_derivatives_into(id, weights, contraction, &mut du_a, &mut du_b, &mut s);
    (du_a, du_b)
}

/// [`control_derivatives`] written into `du_a` (`du/dx`) and `du_b` (`du/dx'`), with the
/// temporaries in `s`.
#[allow(clippy::type_complexity)]
pub fn control_derivatives_into<X: Dim, U: Dim>(
    id: &InverseDynamics<X, U>,
    weights: &VectorOf<X>,
    contraction: Option<(&MatrixOf<U, U>, &MatrixOf<U, X>)>,
    du_a: &mut MatrixOf<U, X>,
    du_b: &mut MatrixOf<U, X>,
    s: &mut Scratch<X, U>,
) where
    DefaultAllocator: Alloc<X, U>,
{
    component_mul_into(&mut s.w2, weights, weights);
    let fu = &id.lin.fu;
    let (nx, nu) = (fu.nrows(), fu.ncols());
    for i in 0..nx {
        for j in 0..nu {
            s.fut_w2[(j, i)] = fu[(i, j)] * s.w2[i];
        }
    }
    // The Gauss-Newton matrix f_u^T W^2 f_u.
    s.fut_w2.mul_to(fu, &mut s.h);
    let scale = (0..nu)
        .map(|j| s.h[(j, j)])
        .fold(0.0, f64::max)
        .max(f64::MIN_POSITIVE);
    // Solve (m + 1e-12 scale I) [du_a du_b] = [-f_u^T W^2 f_x (+ cux), f_u^T W^2] on the free
    // components; `m` is `s.hm` on entry.
    let attempt = |s: &mut Scratch<X, U>,
                   du_a: &mut MatrixOf<U, X>,
                   du_b: &mut MatrixOf<U, X>,
                   extra: Option<&MatrixOf<U, X>>| {
        for j in 0..nu {
            s.hm[(j, j)] += 1e-12 * scale;
        }
        du_b.copy_from(&s.fut_w2);
        s.fut_w2.mul_to(&id.lin.fx, du_a);
        du_a.neg_mut();
        if let Some(cux) = extra {
            *du_a += cux;
        }
        restrict(&mut s.hm, du_a, &id.free);
        for j in 0..nu {
            if !id.free[j] {
                du_b.row_mut(j).fill(0.0); // the rows `restrict` zeroes in du_a
            }
        }
        if !cholesky_in_place(&mut s.hm) {
            return false;
        }
        cholesky_solve_mut(&s.hm, du_a);
        cholesky_solve_mut(&s.hm, du_b);
        true
    };
    if let Some((cuu, cux)) = contraction {
        s.hm.copy_from(&s.h);
        s.hm -= cuu;
        if attempt(s, du_a, du_b, Some(cux)) {
            return;
        }
    }
    s.hm.copy_from(&s.h);
    if !attempt(s, du_a, du_b, None) {
        du_a.fill(0.0);
        du_b.fill(0.0);
    }
}
