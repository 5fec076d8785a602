//! Linear dynamics with quadratic costs: the oracle for DDP (one iteration of DDP on an LQR
//! problem is exactly the Riccati solution) and the benchmark problem of `ihmpc bench lqr`.
//!
//! [`LqrOf`] takes either kind of size: [`Lqr`] (`Const` dimensions) for the fixed-size path,
//! `LqrOf<Dyn, Dyn>` ([`Lqr::runtime_sized`]) for the runtime-sized one. Both evaluate through
//! the same generic code (the kernels of `ihmpc::ddp::kernels` and slice loops), which keeps
//! the same sums in the same order, so the two give the same bits and neither allocates.

use ihmpc::ddp::kernels::{dot, mul_to, quadratic_form, tr_mul_vec_to};
use ihmpc::model::{
    Alloc, Const, Contraction, CostQuadratic, DefaultAllocator, Dim, Dyn, Dynamics, Linearization, Matrix,
    MatrixOf, RunningCost, TerminalCost, Vector, VectorOf,
};
use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};

/// `x' = A x + B u` with running cost `1/2 x^T Q x + 1/2 u^T R u` and terminal cost
/// `1/2 x^T Qf x`, of state dimension `X` and control dimension `U` (`Const` or `Dyn`).
#[derive(Clone, Debug, PartialEq)]
pub struct LqrOf<X: Dim, U: Dim>
where
    DefaultAllocator: Alloc<X, U>,
{
    /// State matrix.
    pub a: MatrixOf<X, X>,
    /// Input matrix.
    pub b: MatrixOf<X, U>,
    /// State cost weight (symmetric positive semi-definite).
    pub q: MatrixOf<X, X>,
    /// Control cost weight (symmetric positive definite).
    pub r: MatrixOf<U, U>,
    /// Terminal cost weight (symmetric positive semi-definite).
    pub qf: MatrixOf<X, X>,
}

/// An LQR problem of compile-time sizes.
pub type Lqr<const NX: usize, const NU: usize> = LqrOf<Const<NX>, Const<NU>>;

impl<const NX: usize, const NU: usize> Lqr<NX, NU> {
    /// A random stable problem from `seed`: `A` has spectral norm 0.95 (so its spectral radius
    /// is below 1), `B` has Gaussian entries scaled by `1/sqrt(NX)`, `Q = Qf = I`, `R = 0.1 I`.
    pub fn random_stable(seed: u64) -> Self {
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        let mut gauss = || -> f64 { StandardNormal.sample(&mut rng) };
        let m = Matrix::<NX, NX>::from_fn(|_, _| gauss());
        let norm = spectral_norm(&m).max(1e-12);
        let a = m * (0.95 / norm);
        let scale = 1.0 / (NX as f64).sqrt();
        let b = Matrix::<NX, NU>::from_fn(|_, _| gauss() * scale);
        Lqr {
            a,
            b,
            q: Matrix::identity(),
            r: Matrix::identity() * 0.1,
            qf: Matrix::identity(),
        }
    }

    /// The same problem with run-time sizes (`Dyn` dimensions): the matrices copied into
    /// heap storage, every evaluation bit for bit the fixed-size one's.
    pub fn runtime_sized(&self) -> LqrOf<Dyn, Dyn> {
        let dynamic = |m: &[f64], r: usize, c: usize| MatrixOf::<Dyn, Dyn>::from_column_slice(r, c, m);
        LqrOf {
            a: dynamic(self.a.as_slice(), NX, NX),
            b: dynamic(self.b.as_slice(), NX, NU),
            q: dynamic(self.q.as_slice(), NX, NX),
            r: dynamic(self.r.as_slice(), NU, NU),
            qf: dynamic(self.qf.as_slice(), NX, NX),
        }
    }

    /// The stabilising solution `P` of the discrete algebraic Riccati equation (the Hessian of
    /// the infinite-horizon value function) by iterating the Riccati recursion to a fixed
    /// point, with the corresponding gain `K` (`u = -K x`).
    pub fn dare(&self) -> (Matrix<NX, NX>, Matrix<NU, NX>) {
        let mut p = self.q;
        let mut k = Matrix::<NU, NX>::zeros();
        for _ in 0..100_000 {
            let s = self.r + self.b.transpose() * p * self.b;
            k = s.try_inverse().unwrap_or_else(Matrix::zeros) * self.b.transpose() * p * self.a;
            let mut pn = self.q + self.a.transpose() * p * (self.a - self.b * k);
            pn = 0.5 * (pn + pn.transpose());
            let change = (pn - p).amax();
            p = pn;
            if change <= 1e-15 * p.amax() {
                break;
            }
        }
        (p, k)
    }

    /// The optimal controls from `x0` over `horizon` steps by the discrete Riccati recursion
    /// `P = Q + A^T P A - A^T P B (R + B^T P B)^-1 B^T P A`, independent of the DDP code.
    pub fn riccati_controls(&self, x0: &Vector<NX>, horizon: usize) -> Vec<Vector<NU>> {
        let mut p = self.qf;
        let mut gains = vec![Matrix::<NU, NX>::zeros(); horizon];
        for t in (0..horizon).rev() {
            let s = self.r + self.b.transpose() * p * self.b;
            let k = s.try_inverse().unwrap_or_else(Matrix::zeros) * self.b.transpose() * p * self.a;
            p = self.q + self.a.transpose() * p * (self.a - self.b * k);
            p = 0.5 * (p + p.transpose());
            gains[t] = k;
        }
        let mut x = *x0;
        let mut us = Vec::with_capacity(horizon);
        for k in &gains {
            let u = -(k * x);
            x = self.a * x + self.b * u;
            us.push(u);
        }
        us
    }
}

/// The largest singular value of `m`, by power iteration on `m^T m`.
fn spectral_norm<const N: usize>(m: &Matrix<N, N>) -> f64 {
    let mtm = m.transpose() * m;
    let mut v = Vector::<N>::repeat(1.0 / (N as f64).sqrt());
    let mut lambda = 0.0;
    for _ in 0..500 {
        let w = mtm * v;
        let n = w.norm();
        if n == 0.0 {
            return 0.0;
        }
        v = w / n;
        if (n - lambda).abs() <= 1e-15 * n {
            lambda = n;
            break;
        }
        lambda = n;
    }
    lambda.sqrt()
}

impl<X: Dim, U: Dim> Dynamics<X, U> for LqrOf<X, U>
where
    DefaultAllocator: Alloc<X, U>,
    Self: Sync,
{
    fn dims(&self) -> (X, U) {
        self.b.shape_generic()
    }
    fn step(&self, x: &VectorOf<X>, u: &VectorOf<U>) -> VectorOf<X> {
        let mut out = ihmpc::model::zeros(self.b.shape_generic().0);
        self.step_into(x, u, &mut out);
        out
    }
    /// `A x`, then the columns of `B` scaled by `u` added in turn.
    fn step_into(&self, x: &VectorOf<X>, u: &VectorOf<U>, out: &mut VectorOf<X>) {
        mul_to(out, &self.a, x);
        let o = out.as_mut_slice();
        for (col, &uk) in self.b.as_slice().chunks_exact(o.len()).zip(u.as_slice()) {
            for (oi, &bik) in o.iter_mut().zip(col) {
                *oi += bik * uk;
            }
        }
    }
    fn linearize(&self, x: &VectorOf<X>, u: &VectorOf<U>) -> Linearization<X, U> {
        let (nx, nu) = self.b.shape_generic();
        let mut out = Linearization::zeros(nx, nu);
        self.linearize_into(x, u, &mut out);
        out
    }
    fn linearize_into(&self, x: &VectorOf<X>, u: &VectorOf<U>, out: &mut Linearization<X, U>) {
        self.step_into(x, u, &mut out.next);
        out.fx.as_mut_slice().copy_from_slice(self.a.as_slice());
        out.fu.as_mut_slice().copy_from_slice(self.b.as_slice());
    }
    fn contract_hessian(&self, _x: &VectorOf<X>, _u: &VectorOf<U>, _w: &VectorOf<X>) -> Contraction<X, U> {
        let (nx, nu) = self.b.shape_generic();
        Contraction::zeros_of(nx, nu)
    }
    fn contract_hessian_into(
        &self,
        _x: &VectorOf<X>,
        _u: &VectorOf<U>,
        _w: &VectorOf<X>,
        out: &mut Contraction<X, U>,
    ) {
        out.xx.fill(0.0);
        out.uu.fill(0.0);
        out.ux.fill(0.0);
    }
    fn is_affine(&self) -> bool {
        true
    }
}

impl<X: Dim, U: Dim> RunningCost<X, U> for LqrOf<X, U>
where
    DefaultAllocator: Alloc<X, U>,
    Self: Sync,
{
    fn cost(&self, x: &VectorOf<X>, u: &VectorOf<U>) -> f64 {
        0.5 * (quadratic_form(&self.q, x) + quadratic_form(&self.r, u))
    }
    fn quadratize(&self, x: &VectorOf<X>, u: &VectorOf<U>) -> CostQuadratic<X, U> {
        let (nx, nu) = self.b.shape_generic();
        let mut out = CostQuadratic::zeros(nx, nu);
        RunningCost::quadratize_into(self, x, u, &mut out);
        out
    }
    /// The gradients `Q x` and `R u` as the dot products of the (symmetric) weights' columns
    /// with `x` and `u`; they give the value too: `l = 1/2 (x . Q x + u . R u)`.
    fn quadratize_into(&self, x: &VectorOf<X>, u: &VectorOf<U>, out: &mut CostQuadratic<X, U>) {
        tr_mul_vec_to(&mut out.lx, &self.q, x);
        tr_mul_vec_to(&mut out.lu, &self.r, u);
        out.l = 0.5 * (dot(x.as_slice(), out.lx.as_slice()) + dot(u.as_slice(), out.lu.as_slice()));
        out.lxx.as_mut_slice().copy_from_slice(self.q.as_slice());
        out.luu.as_mut_slice().copy_from_slice(self.r.as_slice());
        out.lux.fill(0.0);
    }
}

impl<X: Dim, U: Dim> TerminalCost<X> for LqrOf<X, U>
where
    DefaultAllocator: Alloc<X, U>,
    Self: Sync,
{
    fn cost(&self, x: &VectorOf<X>) -> f64 {
        0.5 * quadratic_form(&self.qf, x)
    }
    fn quadratize(&self, x: &VectorOf<X>) -> (f64, VectorOf<X>, MatrixOf<X, X>) {
        let (mut g, mut h) = (x.clone(), self.qf.clone());
        let l = TerminalCost::quadratize_into(self, x, &mut g, &mut h);
        (l, g, h)
    }
    fn quadratize_into(&self, x: &VectorOf<X>, g: &mut VectorOf<X>, h: &mut MatrixOf<X, X>) -> f64 {
        tr_mul_vec_to(g, &self.qf, x);
        h.as_mut_slice().copy_from_slice(self.qf.as_slice());
        0.5 * dot(x.as_slice(), g.as_slice())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ihmpc::model::fd;

    /// The generic evaluation against the closed forms, the derivatives against central
    /// differences, and the runtime-sized copy bit for bit against the fixed-size problem.
    #[test]
    fn evaluations_match_closed_forms_differences_and_the_runtime_sized_copy() {
        let sys = Lqr::<5, 2>::random_stable(4);
        let x = Vector::<5>::from_fn(|i, _| 0.4 * i as f64 - 0.7);
        let u = Vector::<2>::new(0.3, -1.1);
        let next = Dynamics::step(&sys, &x, &u);
        assert!((next - (sys.a * x + sys.b * u)).amax() < 1e-14);
        let l = RunningCost::cost(&sys, &x, &u);
        assert!((l - 0.5 * (x.dot(&(sys.q * x)) + u.dot(&(sys.r * u)))).abs() < 1e-14);
        let exact = RunningCost::quadratize(&sys, &x, &u);
        let approx = fd::cost_quadratic(&sys, &x, &u);
        assert!((exact.l - l).abs() < 1e-14);
        assert!((exact.lx - approx.lx).amax() < 1e-7 && (exact.lu - approx.lu).amax() < 1e-7);
        assert!((exact.lxx - approx.lxx).amax() < 1e-4 && (exact.luu - approx.luu).amax() < 1e-4);
        let lin = Dynamics::linearize(&sys, &x, &u);
        let fd_lin = fd::jacobians(&sys, &x, &u);
        assert!((lin.fx - fd_lin.fx).amax() < 1e-8 && (lin.fu - fd_lin.fu).amax() < 1e-8);
        let (lf, gf, _) = TerminalCost::quadratize(&sys, &x);
        assert!((lf - TerminalCost::cost(&sys, &x)).abs() < 1e-14 && (gf - sys.qf * x).amax() < 1e-14);

        let d = sys.runtime_sized();
        let (xd, ud) = (
            VectorOf::<Dyn>::from_column_slice(x.as_slice()),
            VectorOf::<Dyn>::from_column_slice(u.as_slice()),
        );
        assert_eq!(Dynamics::dims(&d), (Dyn(5), Dyn(2)));
        assert_eq!(Dynamics::step(&d, &xd, &ud).as_slice(), next.as_slice());
        assert_eq!(RunningCost::cost(&d, &xd, &ud).to_bits(), l.to_bits());
        let qd = RunningCost::quadratize(&d, &xd, &ud);
        assert_eq!(qd.lx.as_slice(), exact.lx.as_slice());
        assert_eq!(qd.lu.as_slice(), exact.lu.as_slice());
        assert_eq!(qd.l.to_bits(), exact.l.to_bits());
        assert_eq!(
            TerminalCost::cost(&d, &xd).to_bits(),
            TerminalCost::cost(&sys, &x).to_bits()
        );
    }
}
