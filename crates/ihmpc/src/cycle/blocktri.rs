//! Cholesky factorisation of the cyclic block-tridiagonal systems of the limit-cycle solver
//! (§III-B).
//!
//! Every term of the penalty objective couples two consecutive ring states, so its
//! (Gauss-Newton) Hessian is block-tridiagonal with one extra pair of corner blocks coupling
//! the last state to the first, plus, when the closure shift is optimised, one more block
//! variable coupled to the first and the last state. The solver orders the variables as a
//! chain `c(0..m)` (ring states `x(1..N-1)`) followed by one or two border blocks (`x(N)` and the
//! shift). Eliminating the chain first fills in only the border rows, so the factor has
//! `O(m)` blocks and the factorisation costs `O(m NX^3)`: a block-bidiagonal chain factor plus
//! dense border rows, allocation-free after construction for `Const` and `Dyn` blocks alike
//! (the workspace holds the factorisation's temporaries). The value fit's least squares (§VI-B) solves its cyclic normal equations with the
//! same factorisation on `Dyn` blocks (one border block: the last ring point).

use crate::ddp::kernels::cholesky_in_place;
use crate::model::{Allocator, DefaultAllocator, Dim, MatrixOf, VectorOf};

/// A symmetric matrix with the structure
///
/// ```text
/// [ D0  E0^T                  B00^T B10^T ]
/// [ E0  D1   E1^T             B01^T B11^T ]
/// [      .    .    .            .     .   ]
/// [           E_{m-2} D_{m-1} ...   ...   ]
/// [ B00  B01  ...      B0m-1  G00   G10^T ]
/// [ B10  B11  ...      B1m-1  G10   G11   ]
/// ```
///
/// (lower blocks stored), with one or two border blocks, and its Cholesky factor. Blocks are
/// `N x N` for a dimension `N` (`Const<n>`: stack blocks; `Dyn`: heap blocks); either way
/// nothing is allocated after construction.
#[derive(Clone, Debug)]
pub(crate) struct CyclicBlockCholesky<N: Dim>
where
    DefaultAllocator: Allocator<N, N> + Allocator<N>,
{
    m: usize,
    nb: usize,
    n: N,
    /// Chain diagonal blocks `A(c_j, c_j)`.
    pub d: Vec<MatrixOf<N, N>>,
    /// Chain sub-diagonal blocks `A(c_{j+1}, c_j)` (the last entry is unused).
    pub e: Vec<MatrixOf<N, N>>,
    /// Border-chain blocks `A(b_k, c_j)`.
    pub b: [Vec<MatrixOf<N, N>>; 2],
    /// Border-border blocks `A(b_k, b_l)`, `k >= l`.
    pub g: [[MatrixOf<N, N>; 2]; 2],
    // Factor.
    l: Vec<MatrixOf<N, N>>,
    ls: Vec<MatrixOf<N, N>>,
    w: [Vec<MatrixOf<N, N>>; 2],
    lg: [[MatrixOf<N, N>; 2]; 2],
    // Scratch of the factorisation: the border's Schur complement, the running pivot block,
    // a transpose and a product; of the solve and the quadratic form: two vectors.
    gw: [[MatrixOf<N, N>; 2]; 2],
    dj: MatrixOf<N, N>,
    t: MatrixOf<N, N>,
    prod: MatrixOf<N, N>,
    v1: VectorOf<N>,
    v2: VectorOf<N>,
}

/// Where a block variable sits in the ordering.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Slot {
    Chain(usize),
    Border(usize),
}

impl<N: Dim> CyclicBlockCholesky<N>
where
    DefaultAllocator: Allocator<N, N> + Allocator<N>,
{
    /// A zero matrix of `n x n` blocks with a chain of `m >= 1` blocks and `nb` (1 or 2)
    /// border blocks.
    pub fn new(n: N, m: usize, nb: usize) -> Self {
        assert!(m >= 1 && (1..=2).contains(&nb));
        let z = MatrixOf::<N, N>::zeros_generic(n, n);
        let pair = || [[z.clone(), z.clone()], [z.clone(), z.clone()]];
        CyclicBlockCholesky {
            m,
            nb,
            n,
            d: vec![z.clone(); m],
            e: vec![z.clone(); m],
            b: [vec![z.clone(); m], vec![z.clone(); m]],
            g: pair(),
            l: vec![z.clone(); m],
            ls: vec![z.clone(); m],
            w: [vec![z.clone(); m], vec![z.clone(); m]],
            lg: pair(),
            gw: pair(),
            dj: z.clone(),
            t: z.clone(),
            prod: z.clone(),
            v1: VectorOf::<N>::zeros_generic(n, nalgebra::Const::<1>),
            v2: VectorOf::<N>::zeros_generic(n, nalgebra::Const::<1>),
        }
    }

    /// Number of block variables (`m + nb`).
    pub fn blocks(&self) -> usize {
        self.m + self.nb
    }

    /// The position of a slot in a block vector of length [`Self::blocks`].
    #[inline]
    pub fn index(&self, s: Slot) -> usize {
        match s {
            Slot::Chain(j) => j,
            Slot::Border(k) => self.m + k,
        }
    }

    /// Zero every input block.
    pub fn clear(&mut self) {
        self.d.iter_mut().for_each(|v| v.fill(0.0));
        self.e.iter_mut().for_each(|v| v.fill(0.0));
        for k in 0..2 {
            self.b[k].iter_mut().for_each(|v| v.fill(0.0));
        }
        self.g.iter_mut().flatten().for_each(|v| v.fill(0.0));
    }

    /// Add `a` to the block `A(p, q)` (and implicitly its transpose to `A(q, p)`).
    /// Panics if the pair is outside the sparsity pattern (a programming error).
    pub fn add(&mut self, p: Slot, q: Slot, a: &MatrixOf<N, N>) {
        let (ip, iq) = (self.index(p), self.index(q));
        // A block above the diagonal is stored as its transpose below it.
        let (p, q, transposed) = if ip < iq { (q, p, true) } else { (p, q, false) };
        let at = |i: usize, j: usize| if transposed { a[(j, i)] } else { a[(i, j)] };
        let n = a.nrows();
        let block = match (p, q) {
            (Slot::Chain(i), Slot::Chain(j)) if i == j => &mut self.d[i],
            (Slot::Chain(i), Slot::Chain(j)) if i == j + 1 => &mut self.e[j],
            (Slot::Border(k), Slot::Chain(j)) => &mut self.b[k][j],
            (Slot::Border(k), Slot::Border(l)) if k == l => {
                // Keep diagonal blocks exactly symmetric.
                for c in 0..n {
                    for r in 0..n {
                        self.g[k][k][(r, c)] += 0.5 * (a[(r, c)] + a[(c, r)]);
                    }
                }
                return;
            }
            (Slot::Border(k), Slot::Border(l)) => &mut self.g[k][l],
            _ => panic!("block ({p:?}, {q:?}) outside the cyclic block-tridiagonal pattern"),
        };
        for c in 0..n {
            for r in 0..n {
                block[(r, c)] += at(r, c);
            }
        }
    }

    /// `v^T A v` for a block vector `v` of length [`Self::blocks`].
    pub fn quadratic_form(&mut self, v: &[VectorOf<N>]) -> f64 {
        let m = self.m;
        let t = &mut self.v1;
        let mut s = 0.0;
        for j in 0..m {
            self.d[j].mul_to(&v[j], t);
            s += v[j].dot(t);
            if j + 1 < m {
                self.e[j].mul_to(&v[j], t);
                s += 2.0 * v[j + 1].dot(t);
            }
            for k in 0..self.nb {
                self.b[k][j].mul_to(&v[j], t);
                s += 2.0 * v[m + k].dot(t);
            }
        }
        for k in 0..self.nb {
            self.g[k][k].mul_to(&v[m + k], t);
            s += v[m + k].dot(t);
            for l in 0..k {
                self.g[k][l].mul_to(&v[m + l], t);
                s += 2.0 * v[m + k].dot(t);
            }
        }
        s
    }

    /// `block <- block L^-T` for the lower-triangular `l` (as `(L^-1 block^T)^T`), through the
    /// transpose scratch `t`; `false` on a zero pivot.
    fn right_solve_lower_tr(l: &MatrixOf<N, N>, block: &mut MatrixOf<N, N>, t: &mut MatrixOf<N, N>) -> bool {
        block.transpose_to(t);
        if !l.solve_lower_triangular_mut(t) {
            return false;
        }
        t.transpose_to(block);
        true
    }

    /// Factor `A + mu I`. Returns `false` when it is not numerically positive definite.
    #[allow(clippy::needless_range_loop)] // block indices mirror the algebra
    pub fn factor(&mut self, mu: f64) -> bool {
        let m = self.m;
        let nb = self.nb;
        let n = self.n.value();
        // `m += mu I`, entry by entry as `m + identity * mu` (zeros added off the diagonal).
        let add_mu = |m: &mut MatrixOf<N, N>| {
            for c in 0..n {
                for r in 0..n {
                    m[(r, c)] += if r == c { mu } else { 0.0 };
                }
            }
        };
        for k in 0..nb {
            for (w, b) in self.w[k].iter_mut().zip(&self.b[k]) {
                w.copy_from(b);
            }
        }
        for k in 0..2 {
            for l2 in 0..2 {
                self.gw[k][l2].copy_from(&self.g[k][l2]);
            }
        }
        for k in 0..nb {
            add_mu(&mut self.gw[k][k]);
        }
        self.dj.copy_from(&self.d[0]);
        add_mu(&mut self.dj);
        for j in 0..m {
            if !cholesky_in_place(&mut self.dj) {
                return false;
            }
            // The pivot's factor is `L(j)`; `dj` is then free for the next pivot block.
            std::mem::swap(&mut self.l[j], &mut self.dj);
            let l = &self.l[j];
            // X L^-T = (L^-1 X^T)^T.
            if j + 1 < m {
                self.ls[j].copy_from(&self.e[j]);
                if !Self::right_solve_lower_tr(l, &mut self.ls[j], &mut self.t) {
                    return false;
                }
                // The next pivot block: D(j+1) + mu I - LS(j) LS(j)^T.
                self.ls[j].transpose_to(&mut self.t);
                self.ls[j].mul_to(&self.t, &mut self.prod);
                self.dj.copy_from(&self.d[j + 1]);
                add_mu(&mut self.dj);
                self.dj -= &self.prod;
            }
            for k in 0..nb {
                if !Self::right_solve_lower_tr(l, &mut self.w[k][j], &mut self.t) {
                    return false;
                }
                if j + 1 < m {
                    self.ls[j].transpose_to(&mut self.t);
                    self.w[k][j].mul_to(&self.t, &mut self.prod);
                    self.w[k][j + 1] -= &self.prod;
                }
            }
            for k in 0..nb {
                for l2 in 0..=k {
                    self.w[l2][j].transpose_to(&mut self.t);
                    self.w[k][j].mul_to(&self.t, &mut self.prod);
                    self.gw[k][l2] -= &self.prod;
                }
            }
        }
        self.lg[0][0].copy_from(&self.gw[0][0]);
        if !cholesky_in_place(&mut self.lg[0][0]) {
            return false;
        }
        if nb == 2 {
            let [lg0, lg1] = &mut self.lg;
            lg1[0].copy_from(&self.gw[1][0]);
            if !Self::right_solve_lower_tr(&lg0[0], &mut lg1[0], &mut self.t) {
                return false;
            }
            lg1[0].transpose_to(&mut self.t);
            lg1[0].mul_to(&self.t, &mut self.prod);
            lg1[1].copy_from(&self.gw[1][1]);
            lg1[1] -= &self.prod;
            if !cholesky_in_place(&mut lg1[1]) {
                return false;
            }
        }
        self.l
            .iter()
            .chain(self.lg.iter().flatten())
            .all(|l| l.iter().all(|v| v.is_finite()))
    }

    /// Solve `(A + mu I) z = r` in place with the factor from the last successful
    /// [`Self::factor`].
    pub fn solve(&mut self, r: &mut [VectorOf<N>]) {
        let m = self.m;
        let nb = self.nb;
        let t = &mut self.v1;
        // Forward: L y = r.
        for j in 0..m {
            if j > 0 {
                self.ls[j - 1].mul_to(&r[j - 1], t);
                r[j] -= &*t;
            }
            self.l[j].solve_lower_triangular_mut(&mut r[j]);
            for k in 0..nb {
                self.w[k][j].mul_to(&r[j], t);
                r[m + k] -= &*t;
            }
        }
        self.lg[0][0].solve_lower_triangular_mut(&mut r[m]);
        if nb == 2 {
            self.lg[1][0].mul_to(&r[m], t);
            r[m + 1] -= &*t;
            self.lg[1][1].solve_lower_triangular_mut(&mut r[m + 1]);
            // Backward: L^T z = y.
            self.lg[1][1].tr_solve_lower_triangular_mut(&mut r[m + 1]);
            self.lg[1][0].tr_mul_to(&r[m + 1], t);
            r[m] -= &*t;
        }
        self.lg[0][0].tr_solve_lower_triangular_mut(&mut r[m]);
        let acc = &mut self.v2;
        for j in (0..m).rev() {
            acc.copy_from(&r[j]);
            for k in 0..nb {
                self.w[k][j].tr_mul_to(&r[m + k], t);
                *acc -= &*t;
            }
            if j + 1 < m {
                self.ls[j].tr_mul_to(&r[j + 1], t);
                *acc -= &*t;
            }
            self.l[j].tr_solve_lower_triangular_mut(acc);
            r[j].copy_from(acc);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{Const, Dyn};
    use nalgebra::DMatrix;
    use rand::{RngExt, SeedableRng, rngs::StdRng};

    fn dense<N: Dim>(a: &CyclicBlockCholesky<N>) -> DMatrix<f64>
    where
        DefaultAllocator: Allocator<N, N> + Allocator<N>,
    {
        let nn = a.n.value();
        let nbk = a.blocks();
        let mut out = DMatrix::<f64>::zeros(nbk * nn, nbk * nn);
        let mut put = |p: usize, q: usize, blk: &MatrixOf<N, N>| {
            for r in 0..nn {
                for c in 0..nn {
                    out[(p * nn + r, q * nn + c)] += blk[(r, c)];
                    if p != q {
                        out[(q * nn + c, p * nn + r)] += blk[(r, c)];
                    }
                }
            }
        };
        let m = a.m;
        for j in 0..m {
            put(j, j, &a.d[j]);
            if j + 1 < m {
                put(j + 1, j, &a.e[j]);
            }
            for k in 0..a.nb {
                put(m + k, j, &a.b[k][j]);
            }
        }
        for k in 0..a.nb {
            put(m + k, m + k, &a.g[k][k]);
            for l in 0..k {
                put(m + k, m + l, &a.g[k][l]);
            }
        }
        out
    }

    /// Random SPD matrix with the cyclic pattern: a sum of random Gram terms, each coupling
    /// two consecutive ring states (and the shift at the wrap), as in the solver.
    fn random_cyclic<N: Dim>(n: N, n_ring: usize, shift: bool, rng: &mut StdRng) -> CyclicBlockCholesky<N>
    where
        DefaultAllocator: Allocator<N, N> + Allocator<N>,
    {
        let mut a = CyclicBlockCholesky::<N>::new(n, n_ring - 1, if shift { 2 } else { 1 });
        let slot = |i: usize| {
            if i + 1 < n_ring {
                Slot::Chain(i)
            } else {
                Slot::Border(0)
            }
        };
        let eye = MatrixOf::<N, N>::identity_generic(n, n) * 0.1;
        for i in 0..n_ring {
            let ja = MatrixOf::<N, N>::from_fn_generic(n, n, |_, _| rng.random_range(-1.0..1.0));
            let jb = MatrixOf::<N, N>::from_fn_generic(n, n, |_, _| rng.random_range(-1.0..1.0));
            let (p, q) = (slot(i), slot((i + 1) % n_ring));
            a.add(p, p, &(ja.transpose() * &ja + &eye));
            a.add(q, q, &(jb.transpose() * &jb));
            a.add(q, p, &(jb.transpose() * &ja));
            if shift && i + 1 == n_ring {
                let s = Slot::Border(1);
                a.add(s, s, &(jb.transpose() * &jb + &eye));
                a.add(s, q, &(jb.transpose() * &jb));
                a.add(s, p, &(jb.transpose() * &ja));
            }
        }
        a
    }

    fn check<N: Dim>(n: N, n_ring: usize, shift: bool, seed: u64)
    where
        DefaultAllocator: Allocator<N, N> + Allocator<N>,
    {
        let mut rng = StdRng::seed_from_u64(seed);
        let mut a = random_cyclic(n, n_ring, shift, &mut rng);
        let mu = 0.3;
        let mut full = dense(&a);
        for i in 0..full.nrows() {
            full[(i, i)] += mu;
        }
        let nn = n.value();
        let r: Vec<VectorOf<N>> = (0..a.blocks())
            .map(|_| VectorOf::<N>::from_fn_generic(n, Const::<1>, |_, _| rng.random_range(-1.0..1.0)))
            .collect();
        let rd = DMatrix::from_iterator(a.blocks() * nn, 1, r.iter().flat_map(|v| v.iter().copied()));
        let x_ref = full.clone().lu().solve(&rd).unwrap();
        assert!(a.factor(mu));
        let mut x = r.clone();
        a.solve(&mut x);
        let xd = DMatrix::from_iterator(a.blocks() * nn, 1, x.iter().flat_map(|v| v.iter().copied()));
        let err = (&xd - &x_ref).amax() / x_ref.amax();
        assert!(err < 1e-10, "relative error {err}");
        // Quadratic form against the dense matrix (without mu).
        let q_dense = (rd.transpose() * dense(&a) * &rd)[(0, 0)];
        assert!((a.quadratic_form(&r) - q_dense).abs() < 1e-10 * q_dense.abs().max(1.0));
    }

    #[test]
    fn solves_like_dense_lu() {
        check(Const::<1>, 3, false, 1);
        check(Const::<2>, 3, true, 2);
        check(Const::<2>, 17, false, 3);
        check(Const::<3>, 25, true, 4);
        check(Const::<10>, 40, true, 5);
    }

    #[test]
    fn runtime_sized_blocks_solve_like_dense_lu() {
        check(Dyn(1), 3, false, 1);
        check(Dyn(3), 25, true, 4);
        check(Dyn(10), 40, true, 5);
        check(Dyn(23), 7, false, 6);
    }

    #[test]
    fn reports_indefinite_matrix() {
        let mut a = CyclicBlockCholesky::new(Const::<2>, 3, 1);
        a.add(
            Slot::Chain(1),
            Slot::Chain(1),
            &(-MatrixOf::<Const<2>, Const<2>>::identity()),
        );
        assert!(!a.factor(0.5));
        assert!(a.factor(1.5));
    }
}
