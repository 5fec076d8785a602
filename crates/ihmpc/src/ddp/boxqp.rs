//! Projected-Newton solver for the box-constrained quadratic program of the DDP backward pass
//! with control limits:
//!
//! `min_k 1/2 k^T H k + g^T k   s.t.  lower <= k <= upper`.
//!
//! This is the algorithm of Tassa, Mansard & Todorov (ICRA 2014, "Control-limited
//! differential dynamic programming"): Newton steps on the free subspace, a projected
//! Armijo line search, and the clamped set re-identified at every iteration. [`BoxQp`] is the
//! solver's workspace, sized once: a solve allocates nothing, whether the size is fixed at
//! compile time or given at run time.

use super::kernels::{cholesky_in_place, cholesky_solve_mut, restrict_to_free};
use crate::model::{MatrixOf, VectorOf, zeros, zeros_mat};
use nalgebra::allocator::Allocator;
use nalgebra::{DefaultAllocator, Dim, OVector};

/// The workspace of the box QP for `N` unknowns, and after [`BoxQp::solve`] its solution.
#[derive(Clone, Debug)]
pub struct BoxQp<N: Dim>
where
    DefaultAllocator: Allocator<N> + Allocator<N, N>,
{
    /// The minimiser.
    k: VectorOf<N>,
    /// `true` for coordinates that are free (not clamped at a bound) at the solution.
    free: OVector<bool, N>,
    old_free: OVector<bool, N>,
    grad: VectorOf<N>,
    hk: VectorOf<N>,
    rhs: VectorOf<N>,
    search: VectorOf<N>,
    trial: VectorOf<N>,
    /// Cholesky factor of `H` restricted to the free set (clamped rows/columns replaced by the
    /// identity).
    chol: MatrixOf<N, N>,
}

/// The free set at `k`: coordinates not held at a bound by the gradient.
fn free_set<N: Dim>(
    free: &mut OVector<bool, N>,
    k: &VectorOf<N>,
    grad: &VectorOf<N>,
    lower: &VectorOf<N>,
    upper: &VectorOf<N>,
) where
    DefaultAllocator: Allocator<N>,
{
    for i in 0..k.len() {
        let clamped = (k[i] <= lower[i] && grad[i] > 0.0) || (k[i] >= upper[i] && grad[i] < 0.0);
        free[i] = !clamped;
    }
}

impl<N: Dim> BoxQp<N>
where
    DefaultAllocator: Allocator<N> + Allocator<N, N>,
{
    /// A workspace for `n` unknowns.
    pub fn new(n: N) -> Self {
        BoxQp {
            k: zeros(n),
            free: OVector::<bool, N>::from_element_generic(n, nalgebra::Const::<1>, true),
            old_free: OVector::<bool, N>::from_element_generic(n, nalgebra::Const::<1>, true),
            grad: zeros(n),
            hk: zeros(n),
            rhs: zeros(n),
            search: zeros(n),
            trial: zeros(n),
            chol: zeros_mat(n, n),
        }
    }

    /// The minimiser of the last successful [`BoxQp::solve`].
    pub fn k(&self) -> &VectorOf<N> {
        &self.k
    }

    /// Which coordinates are free (not clamped at a bound) at the minimiser.
    pub fn free(&self) -> &OVector<bool, N> {
        &self.free
    }

    /// `b <- H_f^-1 b` with `H_f` the last solve's `H` restricted to its free set (clamped rows
    /// and columns replaced by the identity): the feedback gains of the free controls.
    pub fn solve_free_mut<C: Dim>(&self, b: &mut MatrixOf<N, C>)
    where
        DefaultAllocator: Allocator<N, C>,
    {
        cholesky_solve_mut(&self.chol, b);
    }

    /// Factor `H` restricted to the free set; `false` when it is not positive definite.
    fn factor(&mut self, h: &MatrixOf<N, N>) -> bool {
        self.chol.copy_from(h);
        restrict_to_free(&mut self.chol, &self.free);
        cholesky_in_place(&mut self.chol)
    }

    /// `1/2 k^T H k + g^T k` at `self.trial` (into `hk`).
    fn trial_value(&mut self, h: &MatrixOf<N, N>, g: &VectorOf<N>) -> f64 {
        h.mul_to(&self.trial, &mut self.hk);
        self.trial.dot(g) + 0.5 * self.trial.dot(&self.hk)
    }

    /// `self.trial = clamp(k + step search)`.
    fn set_trial(&mut self, step: f64, lower: &VectorOf<N>, upper: &VectorOf<N>) {
        for i in 0..self.k.len() {
            self.trial[i] = (self.k[i] + self.search[i] * step).max(lower[i]).min(upper[i]);
        }
    }

    /// `self.grad = g + H k`.
    fn gradient(&mut self, h: &MatrixOf<N, N>, g: &VectorOf<N>) {
        h.mul_to(&self.k, &mut self.hk);
        for i in 0..g.len() {
            self.grad[i] = g[i] + self.hk[i];
        }
    }

    /// Solve the box QP from the starting guess `k0`; the minimiser is then [`BoxQp::k`], its
    /// free set [`BoxQp::free`]. Returns `false` when `H` is not positive definite on the free
    /// subspace (the caller then increases its regularisation).
    pub fn solve(
        &mut self,
        h: &MatrixOf<N, N>,
        g: &VectorOf<N>,
        lower: &VectorOf<N>,
        upper: &VectorOf<N>,
        k0: &VectorOf<N>,
    ) -> bool {
        const MAX_ITER: usize = 100;
        const MIN_GRAD: f64 = 1e-10;
        const MIN_REL_IMPROVE: f64 = 1e-12;
        const STEP_DEC: f64 = 0.6;
        const MIN_STEP: f64 = 1e-22;
        const ARMIJO: f64 = 0.1;

        let n = g.len();
        for i in 0..n {
            self.k[i] = k0[i].max(lower[i]).min(upper[i]);
        }
        self.trial.copy_from(&self.k);
        let mut f = self.trial_value(h, g);
        self.free.fill(true);
        let mut factored = false;
        for iter in 0..MAX_ITER {
            self.gradient(h, g);
            self.old_free.copy_from(&self.free);
            free_set(&mut self.free, &self.k, &self.grad, lower, upper);
            if self.free.iter().all(|f| !f) {
                // The restriction to an empty free set is the identity.
                factored = self.factor(h);
                break;
            }
            if iter == 0 || self.free != self.old_free || !factored {
                if !self.factor(h) {
                    return false;
                }
                factored = true;
            }
            let gnorm: f64 = (0..n)
                .filter(|&i| self.free[i])
                .map(|i| self.grad[i] * self.grad[i])
                .sum::<f64>()
                .sqrt();
            if gnorm < MIN_GRAD {
                break;
            }
            // The Newton step on the free subspace, the clamped coordinates held.
            for i in 0..n {
                self.trial[i] = if self.free[i] { 0.0 } else { self.k[i] };
            }
            h.mul_to(&self.trial, &mut self.hk);
            for i in 0..n {
                self.rhs[i] = if self.free[i] { g[i] + self.hk[i] } else { 0.0 };
            }
            cholesky_solve_mut(&self.chol, &mut self.rhs);
            for i in 0..n {
                self.search[i] = if self.free[i] {
                    -self.rhs[i] - self.k[i]
                } else {
                    0.0
                };
            }
            let sdotg = self.search.dot(&self.grad);
            if sdotg >= 0.0 {
                break;
            }
            let mut step = 1.0;
            self.set_trial(step, lower, upper);
            let mut fnew = self.trial_value(h, g);
            while (fnew - f) / (step * sdotg) < ARMIJO {
                step *= STEP_DEC;
                if step < MIN_STEP {
                    break;
                }
                self.set_trial(step, lower, upper);
                fnew = self.trial_value(h, g);
            }
            if step < MIN_STEP {
                break;
            }
            let improvement = f - fnew;
            self.k.copy_from(&self.trial);
            f = fnew;
            if improvement.abs() < MIN_REL_IMPROVE * f.abs().max(1e-300) {
                break;
            }
        }
        if !factored {
            return false;
        }
        // The free set at the minimiser; refactor if it moved.
        self.gradient(h, g);
        self.old_free.copy_from(&self.free);
        free_set(&mut self.free, &self.k, &self.grad, lower, upper);
        if self.free != self.old_free {
            return self.factor(h);
        }
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{Matrix, Vector};

    #[test]
    fn unconstrained_matches_newton() {
        let h = Matrix::<2, 2>::new(2.0, 0.5, 0.5, 1.0);
        let g = Vector::<2>::new(1.0, -1.0);
        let big = Vector::<2>::repeat(1e9);
        let mut s = BoxQp::new(nalgebra::Const::<2>);
        assert!(s.solve(&h, &g, &-big, &big, &Vector::zeros()));
        let exact = -h.cholesky().unwrap().solve(&g);
        assert!((s.k() - exact).norm() < 1e-12);
        assert!(s.free().iter().all(|f| *f));
    }

    #[test]
    fn clamped_solution_satisfies_kkt() {
        // Brute-force check of the KKT conditions on random problems.
        let mut seed = 12345u64;
        let mut rnd = || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((seed >> 11) as f64) / ((1u64 << 53) as f64) * 2.0 - 1.0
        };
        for _ in 0..200 {
            let a = Matrix::<3, 3>::from_fn(|_, _| rnd());
            let h = a * a.transpose() + Matrix::<3, 3>::identity() * 0.1;
            let g = Vector::<3>::from_fn(|_, _| 3.0 * rnd());
            let lo = Vector::<3>::from_fn(|_, _| -rnd().abs() - 0.05);
            let hi = Vector::<3>::from_fn(|_, _| rnd().abs() + 0.05);
            let mut qp = BoxQp::new(nalgebra::Const::<3>);
            assert!(qp.solve(&h, &g, &lo, &hi, &Vector::zeros()));
            let s = qp.k();
            let grad = g + h * s;
            for i in 0..3 {
                assert!(s[i] >= lo[i] - 1e-12 && s[i] <= hi[i] + 1e-12);
                if s[i] > lo[i] + 1e-9 && s[i] < hi[i] - 1e-9 {
                    assert!(
                        grad[i].abs() < 1e-7,
                        "interior coordinate with gradient {}",
                        grad[i]
                    );
                } else if s[i] <= lo[i] + 1e-9 {
                    assert!(grad[i] >= -1e-7);
                } else {
                    assert!(grad[i] <= 1e-7);
                }
            }
        }
    }
}
