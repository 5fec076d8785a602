//! Central finite differences: the generic fallback for every derivative in [`super`].
//!
//! Steps are relative, `h = eps^(1/3) * max(1, |x_j|)` for first derivatives (error O(h^2)).
//! For runtime-sized models these fallbacks allocate their few scratch vectors per call; a
//! model evaluated in a hot loop provides its own derivatives.

use super::{
    Alloc, Contraction, CostQuadratic, Dynamics, Linearization, MatrixOf, RunningCost, TerminalCost,
    VectorOf, zeros, zeros_mat,
};
use nalgebra::allocator::Allocator;
use nalgebra::{DefaultAllocator, Dim};

/// Step for central first differences at coordinate value `v`.
#[inline]
pub fn step_size(v: f64) -> f64 {
    6.0e-6 * v.abs().max(1.0)
}

/// Step for central second differences of a scalar at coordinate value `v`.
#[inline]
fn step_size2(v: f64) -> f64 {
    1.0e-4 * v.abs().max(1.0)
}

/// `(f, f_x, f_u)` by central differences of [`Dynamics::step`].
pub fn jacobians<D, X: Dim, U: Dim>(d: &D, x: &VectorOf<X>, u: &VectorOf<U>) -> Linearization<X, U>
where
    D: Dynamics<X, U> + ?Sized,
    DefaultAllocator: Alloc<X, U>,
{
    let (nx, nu) = (x.shape_generic().0, u.shape_generic().0);
    let next = d.step(x, u);
    let mut fx = zeros_mat(nx, nx);
    let mut fu = zeros_mat(nx, nu);
    let mut xp = x.clone();
    for j in 0..x.len() {
        let h = step_size(x[j]);
        xp[j] = x[j] + h;
        let a = d.step(&xp, u);
        xp[j] = x[j] - h;
        let b = d.step(&xp, u);
        xp[j] = x[j];
        fx.set_column(j, &((a - b) / (2.0 * h)));
    }
    let mut up = u.clone();
    for j in 0..u.len() {
        let h = step_size(u[j]);
        up[j] = u[j] + h;
        let a = d.step(x, &up);
        up[j] = u[j] - h;
        let b = d.step(x, &up);
        up[j] = u[j];
        fu.set_column(j, &((a - b) / (2.0 * h)));
    }
    Linearization { next, fx, fu }
}

/// `(w.f_xx, w.f_uu, w.f_ux)` by central differences of the Jacobians from
/// [`Dynamics::linearize`], symmetrised.
pub fn contract_hessian<D, X: Dim, U: Dim>(
    d: &D,
    x: &VectorOf<X>,
    u: &VectorOf<U>,
    w: &VectorOf<X>,
) -> Contraction<X, U>
where
    D: Dynamics<X, U> + ?Sized,
    DefaultAllocator: Alloc<X, U>,
{
    // g(x,u) = w^T f(x,u); grad_x g = f_x^T w, grad_u g = f_u^T w.
    let mut out = Contraction::zeros_of(x.shape_generic().0, u.shape_generic().0);
    let mut xp = x.clone();
    for j in 0..x.len() {
        let h = step_size2(x[j]);
        xp[j] = x[j] + h;
        let a = d.linearize(&xp, u);
        xp[j] = x[j] - h;
        let b = d.linearize(&xp, u);
        xp[j] = x[j];
        let gx = (a.fx - b.fx).tr_mul(w) / (2.0 * h);
        let gu = (a.fu - b.fu).tr_mul(w) / (2.0 * h);
        out.xx.set_column(j, &gx);
        out.ux.set_column(j, &gu);
    }
    let mut up = u.clone();
    for j in 0..u.len() {
        let h = step_size2(u[j]);
        up[j] = u[j] + h;
        let a = d.linearize(x, &up);
        up[j] = u[j] - h;
        let b = d.linearize(x, &up);
        up[j] = u[j];
        let gu = (a.fu - b.fu).tr_mul(w) / (2.0 * h);
        out.uu.set_column(j, &gu);
    }
    out.xx = (&out.xx + out.xx.transpose()) * 0.5;
    out.uu = (&out.uu + out.uu.transpose()) * 0.5;
    out
}

/// Gradient of a scalar function of a vector by central differences.
pub fn gradient<N: Dim>(f: impl Fn(&VectorOf<N>) -> f64, x: &VectorOf<N>) -> VectorOf<N>
where
    DefaultAllocator: Allocator<N>,
{
    let mut g = zeros(x.shape_generic().0);
    let mut xp = x.clone();
    for j in 0..x.len() {
        let h = step_size(x[j]);
        xp[j] = x[j] + h;
        let a = f(&xp);
        xp[j] = x[j] - h;
        let b = f(&xp);
        xp[j] = x[j];
        g[j] = (a - b) / (2.0 * h);
    }
    g
}

/// Hessian of a scalar function by central differences of [`gradient`]-like second
/// differences, symmetrised.
pub fn hessian<N: Dim>(f: impl Fn(&VectorOf<N>) -> f64, x: &VectorOf<N>) -> MatrixOf<N, N>
where
    DefaultAllocator: Allocator<N> + Allocator<N, N>,
{
    let n = x.shape_generic().0;
    let mut hm = zeros_mat(n, n);
    let f0 = f(x);
    let mut xp = x.clone();
    for i in 0..x.len() {
        let hi = step_size2(x[i]);
        for j in i..x.len() {
            let hj = step_size2(x[j]);
            let v = if i == j {
                xp[i] = x[i] + hi;
                let a = f(&xp);
                xp[i] = x[i] - hi;
                let b = f(&xp);
                xp[i] = x[i];
                (a - 2.0 * f0 + b) / (hi * hi)
            } else {
                let mut eval = |si: f64, sj: f64| {
                    xp[i] = x[i] + si * hi;
                    xp[j] = x[j] + sj * hj;
                    let v = f(&xp);
                    xp[i] = x[i];
                    xp[j] = x[j];
                    v
                };
                (eval(1.0, 1.0) - eval(1.0, -1.0) - eval(-1.0, 1.0) + eval(-1.0, -1.0)) / (4.0 * hi * hj)
            };
            hm[(i, j)] = v;
            hm[(j, i)] = v;
        }
    }
    hm
}

/// The quadratic model of a running cost by central differences.
pub fn cost_quadratic<C, X: Dim, U: Dim>(c: &C, x: &VectorOf<X>, u: &VectorOf<U>) -> CostQuadratic<X, U>
where
    C: RunningCost<X, U> + ?Sized,
    DefaultAllocator: Alloc<X, U>,
{
    let l = c.cost(x, u);
    let lx = gradient(|xx| c.cost(xx, u), x);
    let lu = gradient(|uu| c.cost(x, uu), u);
    let lxx = hessian(|xx| c.cost(xx, u), x);
    let luu = hessian(|uu| c.cost(x, uu), u);
    let mut lux = zeros_mat(u.shape_generic().0, x.shape_generic().0);
    let mut xp = x.clone();
    for j in 0..x.len() {
        let h = step_size2(x[j]);
        xp[j] = x[j] + h;
        let a = gradient(|uu| c.cost(&xp, uu), u);
        xp[j] = x[j] - h;
        let b = gradient(|uu| c.cost(&xp, uu), u);
        xp[j] = x[j];
        lux.set_column(j, &((a - b) / (2.0 * h)));
    }
    CostQuadratic {
        l,
        lx,
        lu,
        lxx,
        luu,
        lux,
    }
}

/// The quadratic model of a terminal cost by central differences.
pub fn terminal_quadratic<T, X: Dim>(t: &T, x: &VectorOf<X>) -> (f64, VectorOf<X>, MatrixOf<X, X>)
where
    T: TerminalCost<X> + ?Sized,
    DefaultAllocator: Allocator<X> + Allocator<X, X>,
{
    (
        t.cost(x),
        gradient(|xx| t.cost(xx), x),
        hessian(|xx| t.cost(xx), x),
    )
}

/// Wraps a model so that every derivative is taken by finite differences, ignoring the exact
/// ones it provides: the reference in tests that check exact derivatives.
#[derive(Clone, Copy, Debug)]
pub struct FiniteDifferences<'a, M: ?Sized>(pub &'a M);

impl<D, X: Dim, U: Dim> Dynamics<X, U> for FiniteDifferences<'_, D>
where
    D: Dynamics<X, U> + ?Sized,
    DefaultAllocator: Alloc<X, U>,
{
    fn dims(&self) -> (X, U) {
        self.0.dims()
    }
    fn step(&self, x: &VectorOf<X>, u: &VectorOf<U>) -> VectorOf<X> {
        self.0.step(x, u)
    }
    fn step_into(&self, x: &VectorOf<X>, u: &VectorOf<U>, out: &mut VectorOf<X>) {
        self.0.step_into(x, u, out)
    }
}

impl<C, X: Dim, U: Dim> RunningCost<X, U> for FiniteDifferences<'_, C>
where
    C: RunningCost<X, U> + ?Sized,
    DefaultAllocator: Alloc<X, U>,
{
    fn cost(&self, x: &VectorOf<X>, u: &VectorOf<U>) -> f64 {
        self.0.cost(x, u)
    }
}
