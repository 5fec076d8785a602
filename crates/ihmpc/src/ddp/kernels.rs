//! Fixed-size dense kernels for the backward pass (eqs. 11-13).
//!
//! The matrices are column-major `[[f64; R]; C]` arrays (nalgebra's `ArrayStorage`), so with
//! the sizes known at compile time every loop below has constant bounds: LLVM unrolls them and
//! keeps the accumulators in vector registers on the baseline x86-64 target (SSE2). Two shapes
//! cover every product of the backward pass:
//!
//! * `A B`, formed column by column as a sum of scaled columns of `A` (an axpy per entry of
//!   `B`), which vectorises along the rows;
//! * `A^T B`, whose entries are dot products of two contiguous columns; when the result is
//!   known to be symmetric only the upper triangle is computed and mirrored.
//!
//! The summation order is fixed, so results are deterministic.

// Triangular loops read most clearly with explicit row and column indices.
#![allow(clippy::needless_range_loop)]

use crate::model::{Matrix, Vector};

/// `a . b` with two interleaved partial sums (even and odd entries, so that it vectorises).
#[inline(always)]
pub fn dot<const N: usize>(a: &[f64; N], b: &[f64; N]) -> f64 {
    let mut acc = [0.0, 0.0];
    for c in 0..N / 2 {
        let x = [a[2 * c] * b[2 * c], a[2 * c + 1] * b[2 * c + 1]];
        acc = [acc[0] + x[0], acc[1] + x[1]];
    }
    let mut s = acc[0] + acc[1];
    if N % 2 == 1 {
        s += a[N - 1] * b[N - 1];
    }
    s
}

/// `a^T v` for a vector `v`: the dot products of the columns of `a` with `v`.
#[inline(always)]
pub fn tr_mul_vec<const K: usize, const C: usize>(a: &Matrix<K, C>, v: &Vector<K>) -> Vector<C> {
    let mut out = Vector::<C>::zeros();
    for (o, aj) in out.data.0[0].iter_mut().zip(&a.data.0) {
        *o = dot(aj, &v.data.0[0]);
    }
    out
}

/// `a b`, column by column as sums of scaled columns of `a`.
#[inline(always)]
pub fn mul<const R: usize, const K: usize, const C: usize>(
    a: &Matrix<R, K>,
    b: &Matrix<K, C>,
) -> Matrix<R, C> {
    let mut out = Matrix::<R, C>::zeros();
    for (o, bj) in out.data.0.iter_mut().zip(&b.data.0) {
        let mut acc = [0.0; R];
        for (ak, &bkj) in a.data.0.iter().zip(bj) {
            for i in 0..R {
                acc[i] += ak[i] * bkj;
            }
        }
        *o = acc;
    }
    out
}

/// `beta c + a b`, as [`mul`] with the accumulators started at `beta c`.
#[inline(always)]
pub fn mul_add<const R: usize, const K: usize, const C: usize>(
    beta: f64,
    c: &Matrix<R, C>,
    a: &Matrix<R, K>,
    b: &Matrix<K, C>,
) -> Matrix<R, C> {
    let mut out = Matrix::<R, C>::zeros();
    for ((o, cj), bj) in out.data.0.iter_mut().zip(&c.data.0).zip(&b.data.0) {
        let mut acc = [0.0; R];
        for i in 0..R {
            acc[i] = beta * cj[i];
        }
        for (ak, &bkj) in a.data.0.iter().zip(bj) {
            for i in 0..R {
                acc[i] += ak[i] * bkj;
            }
        }
        *o = acc;
    }
    out
}

/// `out = c + a^T b`, every entry a dot product of a column of `a` with a column of `b`.
#[inline(always)]
pub fn tr_mul_add_to<const K: usize, const R: usize, const C: usize>(
    out: &mut Matrix<R, C>,
    c: &Matrix<R, C>,
    a: &Matrix<K, R>,
    b: &Matrix<K, C>,
) {
    for ((oj, cj), bj) in out.data.0.iter_mut().zip(&c.data.0).zip(&b.data.0) {
        for ((o, &cij), ai) in oj.iter_mut().zip(cj).zip(&a.data.0) {
            *o = cij + dot(ai, bj);
        }
    }
}

/// `out = (c + c^T) / 2 + a^T b` for a product `a^T b` that is symmetric in exact arithmetic
/// (`a^T S a` with `b = S a`, `S` symmetric): only the upper triangle is formed and mirrored,
/// so `out` is exactly symmetric.
#[inline(always)]
pub fn sym_tr_mul_add_to<const K: usize, const N: usize>(
    out: &mut Matrix<N, N>,
    c: &Matrix<N, N>,
    a: &Matrix<K, N>,
    b: &Matrix<K, N>,
) {
    let (a, b, c) = (&a.data.0, &b.data.0, &c.data.0);
    for j in 0..N {
        for i in 0..=j {
            let v = 0.5 * (c[j][i] + c[i][j]) + dot(&a[i], &b[j]);
            out.data.0[j][i] = v;
            out.data.0[i][j] = v;
        }
    }
}

/// `out = (c + c^T) / 2 + p` for a `p` that is symmetric in exact arithmetic: the upper
/// triangle of `p` is used and mirrored, so `out` is exactly symmetric.
#[inline(always)]
pub fn sym_add_upper_to<const N: usize>(out: &mut Matrix<N, N>, c: &Matrix<N, N>, p: &Matrix<N, N>) {
    let (c, p) = (&c.data.0, &p.data.0);
    for j in 0..N {
        for i in 0..=j {
            let v = 0.5 * (c[j][i] + c[i][j]) + p[j][i];
            out.data.0[j][i] = v;
            out.data.0[i][j] = v;
        }
    }
}

/// `m^T`.
#[inline(always)]
pub fn transpose<const R: usize, const C: usize>(m: &Matrix<R, C>) -> Matrix<C, R> {
    let mut out = Matrix::<C, R>::zeros();
    for (j, mj) in m.data.0.iter().enumerate() {
        for (i, &v) in mj.iter().enumerate() {
            out.data.0[i][j] = v;
        }
    }
    out
}

/// `out = m + m^T` (exactly symmetric).
#[inline(always)]
pub fn sym_sum_to<const N: usize>(out: &mut Matrix<N, N>, m: &Matrix<N, N>) {
    let m = &m.data.0;
    for j in 0..N {
        for i in 0..=j {
            let v = m[j][i] + m[i][j];
            out.data.0[j][i] = v;
            out.data.0[i][j] = v;
        }
    }
}

/// The inverse of a symmetric positive-definite matrix through its Cholesky factor
/// `a = L L^T` (only the lower triangle of `a` is read): `a^-1 = L^-T L^-1`, exactly symmetric.
/// `None` when a pivot is not positive (or NaN), i.e. `a` is not positive definite.
pub fn spd_inverse<const N: usize>(a: &Matrix<N, N>) -> Option<Matrix<N, N>> {
    let a = &a.data.0;
    // L, column-major: l[j][i] = L(i, j) for i >= j.
    let mut l = [[0.0; N]; N];
    for j in 0..N {
        let mut d = a[j][j];
        for k in 0..j {
            d -= l[k][j] * l[k][j];
        }
        if d.is_nan() || d <= 0.0 {
            return None;
        }
        let d = d.sqrt();
        l[j][j] = d;
        for i in j + 1..N {
            let mut s = a[j][i];
            for k in 0..j {
                s -= l[k][i] * l[k][j];
            }
            l[j][i] = s / d;
        }
    }
    // W = L^-1 (lower triangular), column c by forward substitution of L w = e_c.
    let mut w = [[0.0; N]; N];
    for c in 0..N {
        for i in c..N {
            let mut s = if i == c { 1.0 } else { 0.0 };
            for k in c..i {
                s -= l[k][i] * w[c][k];
            }
            w[c][i] = s / l[i][i];
        }
    }
    // a^-1 = W^T W: entry (i, j) is the dot product of columns i and j of W.
    let mut out = Matrix::<N, N>::zeros();
    for j in 0..N {
        for i in 0..=j {
            let v = dot(&w[i], &w[j]);
            out.data.0[j][i] = v;
            out.data.0[i][j] = v;
        }
    }
    Some(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_distr::{Distribution, StandardNormal};

    fn random<const R: usize, const C: usize>(rng: &mut rand::rngs::StdRng) -> Matrix<R, C> {
        Matrix::<R, C>::from_fn(|_, _| StandardNormal.sample(rng))
    }

    fn close<const R: usize, const C: usize>(a: &Matrix<R, C>, b: &Matrix<R, C>) -> bool {
        (a - b).amax() <= 1e-13 * (1.0 + b.amax())
    }

    fn check_sizes<const R: usize, const K: usize, const C: usize>(seed: u64) {
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        let a = random::<R, K>(&mut rng);
        let b = random::<K, C>(&mut rng);
        let c = random::<R, C>(&mut rng);
        assert!(close(&mul(&a, &b), &(a * b)));
        assert!(close(&mul_add(0.5, &c, &a, &b), &(c * 0.5 + a * b)));
        let at = random::<K, R>(&mut rng);
        let mut out = Matrix::<R, C>::zeros();
        tr_mul_add_to(&mut out, &c, &at, &b);
        assert!(close(&out, &(c + at.tr_mul(&b))));
        assert_eq!(transpose(&a), a.transpose());
        let v = random::<K, 1>(&mut rng);
        assert!(close(&tr_mul_vec(&at, &v), &at.tr_mul(&v)));
        // Symmetric products a^T S a.
        let s = random::<K, K>(&mut rng);
        let s = s + s.transpose();
        let sa = s * at;
        let cs = random::<R, R>(&mut rng);
        let mut sym = Matrix::<R, R>::zeros();
        sym_tr_mul_add_to(&mut sym, &cs, &at, &sa);
        assert!(close(
            &sym,
            &((cs + cs.transpose()) * 0.5 + at.transpose() * s * at)
        ));
        assert_eq!(sym, sym.transpose());
        let mut su = Matrix::<R, R>::zeros();
        sym_add_upper_to(&mut su, &cs, &(at.transpose() * sa));
        assert!(close(&su, &sym));
        assert_eq!(su, su.transpose());
        let mut ss = Matrix::<R, R>::zeros();
        sym_sum_to(&mut ss, &cs);
        assert_eq!(ss, cs + cs.transpose());
    }

    #[test]
    fn kernels_agree_with_nalgebra() {
        check_sizes::<12, 12, 12>(1);
        check_sizes::<12, 12, 3>(2);
        check_sizes::<3, 12, 12>(3);
        check_sizes::<12, 3, 12>(4);
        check_sizes::<1, 1, 1>(5);
        check_sizes::<5, 7, 2>(6);
        check_sizes::<2, 9, 6>(7);
    }

    #[test]
    fn spd_inverse_inverts_and_rejects_indefinite_matrices() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(9);
        for _ in 0..20 {
            let m = random::<4, 4>(&mut rng);
            let a = m * m.transpose() + Matrix::<4, 4>::identity() * 0.1;
            let inv = spd_inverse(&a).expect("positive definite");
            assert!((inv * a - Matrix::<4, 4>::identity()).amax() < 1e-9 * (1.0 + inv.amax()));
            assert_eq!(inv, inv.transpose());
            assert!(close(&inv, &a.cholesky().unwrap().inverse()));
        }
        let indefinite = Matrix::<2, 2>::new(1.0, 2.0, 2.0, 1.0);
        assert!(spd_inverse(&indefinite).is_none());
        assert!(spd_inverse(&Matrix::<2, 2>::new(f64::NAN, 0.0, 0.0, 1.0)).is_none());
        assert!(spd_inverse(&Matrix::<1, 1>::new(0.0)).is_none());
    }

    #[test]
    fn dot_matches_a_plain_sum_to_rounding() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(8);
        for _ in 0..20 {
            let a = random::<13, 1>(&mut rng);
            let b = random::<13, 1>(&mut rng);
            let plain: f64 = a.iter().zip(b.iter()).map(|(x, y)| x * y).sum();
            let scale: f64 = a.iter().zip(b.iter()).map(|(x, y)| (x * y).abs()).sum();
            assert!((dot(&a.data.0[0], &b.data.0[0]) - plain).abs() <= 1e-14 * scale);
        }
    }
}
