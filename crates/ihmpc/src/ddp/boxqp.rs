//! Projected-Newton solver for the box-constrained quadratic program of the DDP backward pass
//! with control limits:
//!
//! `min_k 1/2 k^T H k + g^T k   s.t.  lower <= k <= upper`.
//!
//! This is the algorithm of Tassa, Mansard & Todorov (ICRA 2014, "Control-limited
//! differential dynamic programming"): Newton steps on the free subspace, a projected
//! Armijo line search, and the clamped set re-identified at every iteration. With
//! compile-time sizes everything lives on the stack; with run-time sizes its few control-sized
//! vectors are allocated per call.

use crate::model::{MatrixOf, VectorOf, zeros};
use nalgebra::allocator::Allocator;
use nalgebra::{Cholesky, DefaultAllocator, Dim, OVector};

/// Result of [`solve`].
#[derive(Clone, Debug)]
pub struct BoxQpSolution<N: Dim>
where
    DefaultAllocator: Allocator<N> + Allocator<N, N>,
{
    /// The minimiser.
    pub k: VectorOf<N>,
    /// `true` for coordinates that are free (not clamped at a bound) at the solution.
    pub free: OVector<bool, N>,
    /// Cholesky factor of `H` restricted to the free set (clamped rows/columns replaced by the
    /// identity), used to compute the feedback gains of the free controls.
    pub chol_free: Cholesky<f64, N>,
}

/// `H` with the rows and columns of clamped coordinates replaced by those of the identity.
fn restrict<N: Dim>(h: &MatrixOf<N, N>, free: &OVector<bool, N>) -> MatrixOf<N, N>
where
    DefaultAllocator: Allocator<N> + Allocator<N, N>,
{
    let mut hf = h.clone();
    let n = h.nrows();
    for i in 0..n {
        for j in 0..n {
            if !(free[i] && free[j]) {
                hf[(i, j)] = if i == j { 1.0 } else { 0.0 };
            }
        }
    }
    hf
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

/// Solve the box QP from the starting guess `k0`. Returns `None` when `H` is not positive
/// definite on the free subspace (the caller then increases its regularisation).
pub fn solve<N: Dim>(
    h: &MatrixOf<N, N>,
    g: &VectorOf<N>,
    lower: &VectorOf<N>,
    upper: &VectorOf<N>,
    k0: &VectorOf<N>,
) -> Option<BoxQpSolution<N>>
where
    DefaultAllocator: Allocator<N> + Allocator<N, N>,
{
    const MAX_ITER: usize = 100;
    const MIN_GRAD: f64 = 1e-10;
    const MIN_REL_IMPROVE: f64 = 1e-12;
    const STEP_DEC: f64 = 0.6;
    const MIN_STEP: f64 = 1e-22;
    const ARMIJO: f64 = 0.1;

    let nd = g.shape_generic().0;
    let n = g.len();
    let clamp = |v: &VectorOf<N>| v.zip_zip_map(lower, upper, |x, lo, hi| x.max(lo).min(hi));
    let value = |k: &VectorOf<N>| k.dot(g) + 0.5 * k.dot(&(h * k));

    let mut k = clamp(k0);
    let mut f = value(&k);
    let mut free = OVector::<bool, N>::from_element_generic(nd, nalgebra::Const::<1>, true);
    let mut chol: Option<Cholesky<f64, N>> = None;
    for iter in 0..MAX_ITER {
        let grad = g + h * &k;
        let old_free = free.clone();
        free_set(&mut free, &k, &grad, lower, upper);
        if free.iter().all(|f| !f) {
            // Every coordinate clamped: the identity "factor" is returned and K is zero.
            chol = Cholesky::new(MatrixOf::<N, N>::identity_generic(nd, nd));
            break;
        }
        if iter == 0 || free != old_free || chol.is_none() {
            chol = Some(Cholesky::new(restrict(h, &free))?);
        }
        let gnorm: f64 = (0..n)
            .filter(|&i| free[i])
            .map(|i| grad[i] * grad[i])
            .sum::<f64>()
            .sqrt();
        if gnorm < MIN_GRAD {
            break;
        }
        // Newton step on the free subspace, holding the clamped coordinates.
        let mut kc = k.clone();
        for i in 0..n {
            if free[i] {
                kc[i] = 0.0;
            }
        }
        let mut rhs = g + h * kc;
        for i in 0..n {
            if !free[i] {
                rhs[i] = 0.0;
            }
        }
        let newton = -chol.as_ref()?.solve(&rhs);
        let mut search = zeros(nd);
        for i in 0..n {
            if free[i] {
                search[i] = newton[i] - k[i];
            }
        }
        let sdotg = search.dot(&grad);
        if sdotg >= 0.0 {
            break;
        }
        let mut step = 1.0;
        let mut kn = clamp(&(&k + &search * step));
        let mut fnew = value(&kn);
        while (fnew - f) / (step * sdotg) < ARMIJO {
            step *= STEP_DEC;
            if step < MIN_STEP {
                break;
            }
            kn = clamp(&(&k + &search * step));
            fnew = value(&kn);
        }
        if step < MIN_STEP {
            break;
        }
        let improvement = f - fnew;
        k = kn;
        f = fnew;
        if improvement.abs() < MIN_REL_IMPROVE * f.abs().max(1e-300) {
            break;
        }
    }
    // Final free set at the solution, with the matching factorisation.
    let grad = g + h * &k;
    let mut final_free = free.clone();
    free_set(&mut final_free, &k, &grad, lower, upper);
    let chol_free = if final_free == free {
        chol?
    } else {
        Cholesky::new(restrict(h, &final_free))?
    };
    Some(BoxQpSolution {
        k,
        free: final_free,
        chol_free,
    })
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
        let s = solve(&h, &g, &-big, &big, &Vector::zeros()).unwrap();
        let exact = -h.cholesky().unwrap().solve(&g);
        assert!((s.k - exact).norm() < 1e-12);
        assert!(s.free.iter().all(|f| *f));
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
            let s = solve(&h, &g, &lo, &hi, &Vector::zeros()).unwrap();
            let grad = g + h * s.k;
            for i in 0..3 {
                assert!(s.k[i] >= lo[i] - 1e-12 && s.k[i] <= hi[i] + 1e-12);
                if s.k[i] > lo[i] + 1e-9 && s.k[i] < hi[i] - 1e-9 {
                    assert!(
                        grad[i].abs() < 1e-7,
                        "interior coordinate with gradient {}",
                        grad[i]
                    );
                } else if s.k[i] <= lo[i] + 1e-9 {
                    assert!(grad[i] >= -1e-7);
                } else {
                    assert!(grad[i] <= 1e-7);
                }
            }
        }
    }
}
