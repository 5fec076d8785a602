//! Central finite differences: the generic fallback for every derivative in [`super`].
//!
//! Steps are relative, `h = eps^(1/3) * max(1, |x_j|)` for first derivatives (error O(h^2)).

use super::{Contraction, CostQuadratic, Dynamics, Linearization, Matrix, RunningCost, TerminalCost, Vector};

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
pub fn jacobians<D, const NX: usize, const NU: usize>(
    d: &D,
    x: &Vector<NX>,
    u: &Vector<NU>,
) -> Linearization<NX, NU>
where
    D: Dynamics<NX, NU> + ?Sized,
{
    let next = d.step(x, u);
    let mut fx = Matrix::<NX, NX>::zeros();
    let mut fu = Matrix::<NX, NU>::zeros();
    let mut xp = *x;
    for j in 0..NX {
        let h = step_size(x[j]);
        xp[j] = x[j] + h;
        let a = d.step(&xp, u);
        xp[j] = x[j] - h;
        let b = d.step(&xp, u);
        xp[j] = x[j];
        fx.set_column(j, &((a - b) / (2.0 * h)));
    }
    let mut up = *u;
    for j in 0..NU {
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
pub fn contract_hessian<D, const NX: usize, const NU: usize>(
    d: &D,
    x: &Vector<NX>,
    u: &Vector<NU>,
    w: &Vector<NX>,
) -> Contraction<NX, NU>
where
    D: Dynamics<NX, NU> + ?Sized,
{
    // g(x,u) = w^T f(x,u); grad_x g = f_x^T w, grad_u g = f_u^T w.
    let mut out = Contraction::<NX, NU>::zeros();
    let mut xp = *x;
    for j in 0..NX {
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
    let mut up = *u;
    for j in 0..NU {
        let h = step_size2(u[j]);
        up[j] = u[j] + h;
        let a = d.linearize(x, &up);
        up[j] = u[j] - h;
        let b = d.linearize(x, &up);
        up[j] = u[j];
        let gu = (a.fu - b.fu).tr_mul(w) / (2.0 * h);
        out.uu.set_column(j, &gu);
    }
    out.xx = 0.5 * (out.xx + out.xx.transpose());
    out.uu = 0.5 * (out.uu + out.uu.transpose());
    out
}

/// Gradient of a scalar function of a vector by central differences.
pub fn gradient<const N: usize>(f: impl Fn(&Vector<N>) -> f64, x: &Vector<N>) -> Vector<N> {
    let mut g = Vector::<N>::zeros();
    let mut xp = *x;
    for j in 0..N {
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
pub fn hessian<const N: usize>(f: impl Fn(&Vector<N>) -> f64, x: &Vector<N>) -> Matrix<N, N> {
    let mut hm = Matrix::<N, N>::zeros();
    let f0 = f(x);
    let mut xp = *x;
    for i in 0..N {
        let hi = step_size2(x[i]);
        for j in i..N {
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
pub fn cost_quadratic<C, const NX: usize, const NU: usize>(
    c: &C,
    x: &Vector<NX>,
    u: &Vector<NU>,
) -> CostQuadratic<NX, NU>
where
    C: RunningCost<NX, NU> + ?Sized,
{
    let l = c.cost(x, u);
    let lx = gradient(|xx| c.cost(xx, u), x);
    let lu = gradient(|uu| c.cost(x, uu), u);
    let lxx = hessian(|xx| c.cost(xx, u), x);
    let luu = hessian(|uu| c.cost(x, uu), u);
    let mut lux = Matrix::<NU, NX>::zeros();
    let mut xp = *x;
    for j in 0..NX {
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
pub fn terminal_quadratic<T, const NX: usize>(t: &T, x: &Vector<NX>) -> (f64, Vector<NX>, Matrix<NX, NX>)
where
    T: TerminalCost<NX> + ?Sized,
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

impl<D, const NX: usize, const NU: usize> Dynamics<NX, NU> for FiniteDifferences<'_, D>
where
    D: Dynamics<NX, NU> + ?Sized,
{
    fn step(&self, x: &Vector<NX>, u: &Vector<NU>) -> Vector<NX> {
        self.0.step(x, u)
    }
}

impl<C, const NX: usize, const NU: usize> RunningCost<NX, NU> for FiniteDifferences<'_, C>
where
    C: RunningCost<NX, NU> + ?Sized,
{
    fn cost(&self, x: &Vector<NX>, u: &Vector<NU>) -> f64 {
        self.0.cost(x, u)
    }
}
