//! Linear dynamics with quadratic costs: the oracle for DDP (one iteration of DDP on an LQR
//! problem is exactly the Riccati solution) and the benchmark problem of `ihmpc bench lqr`.

use ihmpc::ddp::kernels::mul;
use ihmpc::model::Const;
use ihmpc::model::{
    Contraction, CostQuadratic, Dynamics, Linearization, Matrix, RunningCost, TerminalCost, Vector,
};
use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};

/// `x' = A x + B u` with running cost `1/2 x^T Q x + 1/2 u^T R u` and terminal cost
/// `1/2 x^T Qf x`.
#[derive(Clone, Debug, PartialEq)]
pub struct Lqr<const NX: usize, const NU: usize> {
    /// State matrix.
    pub a: Matrix<NX, NX>,
    /// Input matrix.
    pub b: Matrix<NX, NU>,
    /// State cost weight (symmetric positive semi-definite).
    pub q: Matrix<NX, NX>,
    /// Control cost weight (symmetric positive definite).
    pub r: Matrix<NU, NU>,
    /// Terminal cost weight.
    pub qf: Matrix<NX, NX>,
}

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

impl<const NX: usize, const NU: usize> Dynamics<Const<NX>, Const<NU>> for Lqr<NX, NU> {
    fn step(&self, x: &Vector<NX>, u: &Vector<NU>) -> Vector<NX> {
        mul(&self.a, x) + mul(&self.b, u)
    }
    fn linearize(&self, x: &Vector<NX>, u: &Vector<NU>) -> Linearization<Const<NX>, Const<NU>> {
        Linearization {
            next: self.step(x, u),
            fx: self.a,
            fu: self.b,
        }
    }
    fn contract_hessian(
        &self,
        _x: &Vector<NX>,
        _u: &Vector<NU>,
        _w: &Vector<NX>,
    ) -> Contraction<Const<NX>, Const<NU>> {
        Contraction::zeros()
    }
    fn linearize_into(&self, x: &Vector<NX>, u: &Vector<NU>, out: &mut Linearization<Const<NX>, Const<NU>>) {
        out.next = self.step(x, u);
        out.fx = self.a;
        out.fu = self.b;
    }
    fn is_affine(&self) -> bool {
        true
    }
}

impl<const NX: usize, const NU: usize> RunningCost<Const<NX>, Const<NU>> for Lqr<NX, NU> {
    fn cost(&self, x: &Vector<NX>, u: &Vector<NU>) -> f64 {
        0.5 * x.dot(&mul(&self.q, x)) + 0.5 * u.dot(&mul(&self.r, u))
    }
    fn quadratize(&self, x: &Vector<NX>, u: &Vector<NU>) -> CostQuadratic<Const<NX>, Const<NU>> {
        let mut out = CostQuadratic {
            l: 0.0,
            lx: Vector::zeros(),
            lu: Vector::zeros(),
            lxx: Matrix::zeros(),
            luu: Matrix::zeros(),
            lux: Matrix::zeros(),
        };
        RunningCost::quadratize_into(self, x, u, &mut out);
        out
    }
    fn quadratize_into(&self, x: &Vector<NX>, u: &Vector<NU>, out: &mut CostQuadratic<Const<NX>, Const<NU>>) {
        // The gradients give the value too: l = 1/2 (x . Q x + u . R u).
        out.lx = mul(&self.q, x);
        out.lu = mul(&self.r, u);
        out.l = 0.5 * (x.dot(&out.lx) + u.dot(&out.lu));
        out.lxx = self.q;
        out.luu = self.r;
        out.lux.fill(0.0);
    }
}

impl<const NX: usize, const NU: usize> TerminalCost<Const<NX>> for Lqr<NX, NU> {
    fn cost(&self, x: &Vector<NX>) -> f64 {
        0.5 * x.dot(&mul(&self.qf, x))
    }
    fn quadratize(&self, x: &Vector<NX>) -> (f64, Vector<NX>, Matrix<NX, NX>) {
        (TerminalCost::cost(self, x), mul(&self.qf, x), self.qf)
    }
}
