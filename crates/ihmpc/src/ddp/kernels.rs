//! Dense kernels for the backward pass (eqs. 11-13), for compile-time and run-time sizes alike.
//!
//! The matrices are nalgebra's column-major contiguous storage, read as slices. With the sizes
//! known at compile time (`Const` dimensions) every loop bound below is a constant after
//! inlining: LLVM unrolls the loops and keeps the accumulators in vector registers on the
//! baseline x86-64 target (SSE2). On a CPU with AVX ([`has_avx`], detected at run time) the
//! products run a copy of the same code compiled for AVX, four doubles per instruction; AVX
//! without FMA leaves every sum the same IEEE operations in the same order, so the bits do not
//! depend on the CPU. With `Dyn` dimensions, each kernel binds one of its sizes to
//! a literal when it is at most 16 (`small!`), so the same loops get constant trip counts there
//! too; above 16 they run over the run-time sizes. Every kernel writes into memory its caller
//! owns, so the backward pass allocates nothing. Two shapes cover every product of the
//! backward pass:
//!
//! * `A B`, formed two columns at a time as sums of scaled columns of `A` (an axpy per entry of
//!   `B`), which vectorises along the rows; for a symmetric product only its upper triangle;
//! * `A^T B`, whose entries are dot products of two contiguous columns; when the result is
//!   known to be symmetric only the upper triangle is computed and mirrored.
//!
//! The summation order is fixed (and the same for both kinds of sizes), so results are
//! deterministic and a runtime-sized model gives the bits of its fixed-size twin.

// Triangular loops read most clearly with explicit row and column indices.
#![allow(clippy::needless_range_loop)]

use crate::model::{MatrixOf, VectorOf};
use nalgebra::allocator::Allocator;
use nalgebra::{DefaultAllocator, Dim};

/// `$body` with `$n` bound to a literal for the sizes 1 to 16 (and to the run-time value above).
/// After inlining, a runtime-sized kernel's loops then have constant trip counts, as its
/// compile-time-sized twin's do, and are unrolled the same way; with `Const` dimensions `$n`
/// is already a constant and only one arm remains. The arithmetic is the same in every arm.
macro_rules! small {
    ($n:ident, $body:expr) => {
        match $n {
            1 => {
                let $n = 1;
                $body
            }
            2 => {
                let $n = 2;
                $body
            }
            3 => {
                let $n = 3;
                $body
            }
            4 => {
                let $n = 4;
                $body
            }
            5 => {
                let $n = 5;
                $body
            }
            6 => {
                let $n = 6;
                $body
            }
            7 => {
                let $n = 7;
                $body
            }
            8 => {
                let $n = 8;
                $body
            }
            9 => {
                let $n = 9;
                $body
            }
            10 => {
                let $n = 10;
                $body
            }
            11 => {
                let $n = 11;
                $body
            }
            12 => {
                let $n = 12;
                $body
            }
            13 => {
                let $n = 13;
                $body
            }
            14 => {
                let $n = 14;
                $body
            }
            15 => {
                let $n = 15;
                $body
            }
            16 => {
                let $n = 16;
                $body
            }
            _ => $body,
        }
    };
}

/// Whether the CPU runs AVX instructions (detected once, then cached by the standard
/// library). The kernels defined with `kernel_with_avx!` then run a copy of themselves
/// compiled for AVX: four doubles per instruction instead of two. It enables AVX alone, not FMA, so every sum is still the
/// same sequence of IEEE multiplications and additions (the compiler does not fuse or reorder
/// floating-point operations) and the results keep their bits on every x86-64 CPU.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
pub fn has_avx() -> bool {
    std::arch::is_x86_feature_detected!("avx")
}

/// A kernel written once, in three functions: `$body`, its arithmetic (inlined where it is
/// called, so compile-time sizes stay constants); `$avx`, the same compiled with AVX enabled,
/// four doubles per instruction; and `$name`, which calls `$avx` when the CPU has AVX
/// ([`has_avx`]) and `$body` otherwise. The where clause goes in brackets.
macro_rules! kernel_with_avx {
    (
        $(#[$attr:meta])*
        $vis:vis fn $name:ident / $avx:ident / $body:ident
        <$($g:ident),*>($($arg:ident: $ty:ty),* $(,)?)
        where [$($wc:tt)*]
        $block:block
    ) => {
        $(#[$attr])*
        #[inline(always)]
        $vis fn $name<$($g: Dim),*>($($arg: $ty),*) where $($wc)* {
            #[cfg(target_arch = "x86_64")]
            if has_avx() {
                // SAFETY: `$avx` is `$body` with `#[target_feature(enable = "avx")]`; its only
                // requirement is a CPU that runs AVX instructions, which `has_avx` has just
                // confirmed.
                return unsafe { $avx($($arg),*) };
            }
            $body($($arg),*)
        }

        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx")]
        fn $avx<$($g: Dim),*>($($arg: $ty),*) where $($wc)* {
            $body($($arg),*)
        }

        #[inline(always)]
        fn $body<$($g: Dim),*>($($arg: $ty),*) where $($wc)* $block
    };
}

/// `a . b` with two interleaved partial sums (even and odd entries, so that it vectorises).
#[inline(always)]
pub fn dot(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len();
    let b = &b[..n];
    let mut acc = [0.0, 0.0];
    for i in 0..n / 2 {
        acc = [acc[0] + a[2 * i] * b[2 * i], acc[1] + a[2 * i + 1] * b[2 * i + 1]];
    }
    let mut s = acc[0] + acc[1];
    if n % 2 == 1 {
        s += a[n - 1] * b[n - 1];
    }
    s
}

/// `a += b`, entry by entry.
#[inline(always)]
pub fn add_assign<R: Dim, C: Dim>(a: &mut MatrixOf<R, C>, b: &MatrixOf<R, C>)
where
    DefaultAllocator: Allocator<R, C>,
{
    for (x, &y) in a.as_mut_slice().iter_mut().zip(b.as_slice()) {
        *x += y;
    }
}

/// `a *= s`, entry by entry (`s = -1` negates exactly).
#[inline(always)]
pub fn scale<R: Dim, C: Dim>(a: &mut MatrixOf<R, C>, s: f64)
where
    DefaultAllocator: Allocator<R, C>,
{
    for x in a.as_mut_slice() {
        *x *= s;
    }
}

/// `out = a^T v` for a vector `v`: the dot products of the columns of `a` with `v`.
#[inline(always)]
pub fn tr_mul_vec_to<K: Dim, C: Dim>(out: &mut VectorOf<C>, a: &MatrixOf<K, C>, v: &VectorOf<K>)
where
    DefaultAllocator: Allocator<K, C> + Allocator<K> + Allocator<C>,
{
    let k = a.nrows();
    let (a, v, o) = (a.as_slice(), v.as_slice(), out.as_mut_slice());
    small!(k, {
        // Slices of exactly the lengths the loops read: the bounds checks then fold away.
        let (a, v) = (&a[..k * o.len()], &v[..k]);
        for (j, o) in o.iter_mut().enumerate() {
            *o = dot(&a[j * k..(j + 1) * k], v);
        }
    })
}

/// `v^T m v` for a square `m`: the sum over `j` of `v_j (m_j . v)`, `m_j` the `j`-th column
/// (contiguous), so that it reads `m` once in storage order and allocates nothing.
#[inline(always)]
pub fn quadratic_form<N: Dim>(m: &MatrixOf<N, N>, v: &VectorOf<N>) -> f64
where
    DefaultAllocator: Allocator<N, N> + Allocator<N>,
{
    let n = v.len();
    let (m, v) = (m.as_slice(), v.as_slice());
    small!(n, {
        let (m, v) = (&m[..n * n], &v[..n]);
        let mut s = 0.0;
        for (j, &vj) in v.iter().enumerate() {
            s += vj * dot(&m[j * n..(j + 1) * n], v);
        }
        s
    })
}

/// Rows `i0..i0 + W` of column `j` of `beta c + a b` (`a` is `r x k`),
/// accumulated in a local array so that the sums stay in registers.
#[inline(always)]
fn mul_rows<const W: usize>(
    o: &mut [f64],
    c: Option<(f64, &[f64])>,
    a: &[f64],
    (r, k): (usize, usize),
    b: &[f64],
    j: usize,
    i0: usize,
) {
    let mut acc = [0.0; W];
    if let Some((beta, c)) = c {
        let cj = &c[j * r + i0..j * r + i0 + W];
        for t in 0..W {
            acc[t] = beta * cj[t];
        }
    }
    for (acol, &bkj) in a.chunks_exact(r).zip(&b[j * k..(j + 1) * k]) {
        let ak = &acol[i0..i0 + W];
        for t in 0..W {
            acc[t] += ak[t] * bkj;
        }
    }
    o[j * r + i0..j * r + i0 + W].copy_from_slice(&acc);
}

/// [`mul_rows`] for the two columns `j` and `j + 1` at once: each column of `a` is loaded
/// once for both, and the loop's bookkeeping is shared. Each entry is the same sum in the same
/// order as [`mul_rows`] forms it.
#[inline(always)]
fn mul_rows_pair<const W: usize>(
    o: &mut [f64],
    c: Option<(f64, &[f64])>,
    a: &[f64],
    (r, k): (usize, usize),
    b: &[f64],
    j: usize,
    i0: usize,
) {
    let (mut acc0, mut acc1) = ([0.0; W], [0.0; W]);
    if let Some((beta, c)) = c {
        let (c0, c1) = (
            &c[j * r + i0..j * r + i0 + W],
            &c[(j + 1) * r + i0..(j + 1) * r + i0 + W],
        );
        for t in 0..W {
            acc0[t] = beta * c0[t];
            acc1[t] = beta * c1[t];
        }
    }
    let (b0, b1) = (&b[j * k..(j + 1) * k], &b[(j + 1) * k..(j + 2) * k]);
    // Two columns of `a` per trip (the sums keep their order): half the loop's bookkeeping.
    let (a2, b02, b12) = (a.chunks_exact(2 * r), b0.chunks_exact(2), b1.chunks_exact(2));
    let (a_last, b0_last, b1_last) = (a2.remainder(), b02.remainder(), b12.remainder());
    for ((acols, x0), x1) in a2.zip(b02).zip(b12) {
        let (p, q) = (&acols[i0..i0 + W], &acols[r + i0..r + i0 + W]);
        for t in 0..W {
            acc0[t] += p[t] * x0[0];
            acc0[t] += q[t] * x0[1];
            acc1[t] += p[t] * x1[0];
            acc1[t] += q[t] * x1[1];
        }
    }
    if let (Some(&x0), Some(&x1)) = (b0_last.first(), b1_last.first()) {
        let p = &a_last[i0..i0 + W];
        for t in 0..W {
            acc0[t] += p[t] * x0;
            acc1[t] += p[t] * x1;
        }
    }
    o[j * r + i0..j * r + i0 + W].copy_from_slice(&acc0);
    o[(j + 1) * r + i0..(j + 1) * r + i0 + W].copy_from_slice(&acc1);
}

/// `$kernel::<W>(args.., i0)` over the rows `0..$rows` in register blocks of the widths given,
/// largest first: the first width as often as it fits, each later one at most once (`i0` never
/// passes `rows`, so `rows - i0` does not wrap).
macro_rules! row_blocks {
    ($rows:expr, $kernel:ident, $first:literal $(, $w:literal)*; $args:tt) => {{
        let rows = $rows;
        let mut i0 = 0;
        while rows - i0 >= $first {
            row_blocks!(@call $kernel, $first, $args, i0);
            i0 += $first;
        }
        row_blocks!(@rest rows, i0, $kernel, $args; $($w),*);
        let _ = i0;
    }};
    (@rest $rows:ident, $i0:ident, $kernel:ident, $args:tt;) => {};
    (@rest $rows:ident, $i0:ident, $kernel:ident, $args:tt; $w:literal $(, $ws:literal)*) => {
        if $rows - $i0 >= $w {
            row_blocks!(@call $kernel, $w, $args, $i0);
            $i0 += $w;
        }
        row_blocks!(@rest $rows, $i0, $kernel, $args; $($ws),*);
    };
    (@call $kernel:ident, $w:literal, ($($arg:expr),*), $i0:ident) => {
        $kernel::<$w>($($arg),*, $i0)
    };
}

kernel_with_avx! {
    /// `out = beta c + a b` (`c` is not read when `beta_c` is `None`), column by column as sums of
    /// scaled columns of `a`: columns in pairs, rows in blocks of 8, 4, 2 and 1 (a single last
    /// column in blocks of 16, 12, 8, 4, 2 and 1). With `upper`, column `j` is formed only in rows
    /// `0..=j` (`0..=j + 1` for a pair starting at `j`), the rest of `out` is left as it was. Every
    /// entry is the same sum in the same order whatever the block, so compile-time and run-time
    /// sizes give the same bits.
    fn mul_impl / mul_avx / mul_body <R, K, C>(
        out: &mut MatrixOf<R, C>,
        beta_c: Option<(f64, &MatrixOf<R, C>)>,
        a: &MatrixOf<R, K>,
        b: &MatrixOf<K, C>,
        upper: bool,
    ) where [DefaultAllocator: Allocator<R, K> + Allocator<K, C> + Allocator<R, C>]
    {
        let (r, k) = (a.nrows(), a.ncols());
        let n = b.ncols();
        if r == 0 {
            return;
        }
        let (a, b) = (a.as_slice(), b.as_slice());
        let c = beta_c.map(|(beta, c)| (beta, c.as_slice()));
        let o = out.as_mut_slice();
        small!(r, {
            let (a, b, o) = (&a[..r * k], &b[..k * n], &mut o[..r * n]);
            let c = c.map(|(beta, c)| (beta, &c[..r * n]));
            let mut j = 0;
            while j + 2 <= n {
                let rows = if upper { r.min(j + 2) } else { r };
                row_blocks!(rows, mul_rows_pair, 8, 4, 2, 1; (o, c, a, (r, k), b, j));
                j += 2;
            }
            if j < n {
                let rows = if upper { r.min(j + 1) } else { r };
                row_blocks!(rows, mul_rows, 16, 12, 8, 4, 2, 1; (o, c, a, (r, k), b, j));
            }
        })
    }
}

/// `out = a b`.
#[inline(always)]
pub fn mul_to<R: Dim, K: Dim, C: Dim>(out: &mut MatrixOf<R, C>, a: &MatrixOf<R, K>, b: &MatrixOf<K, C>)
where
    DefaultAllocator: Allocator<R, K> + Allocator<K, C> + Allocator<R, C>,
{
    mul_impl(out, None, a, b, false);
}

/// The upper triangle (`i <= j`) of `out = a b`, for a product known to be symmetric; entries
/// below the diagonal are unspecified (read them through [`sym_add_upper_to`]). The same
/// entries as [`mul_to`], bit for bit, for about half the work.
#[inline(always)]
pub fn mul_upper_to<N: Dim, K: Dim>(out: &mut MatrixOf<N, N>, a: &MatrixOf<N, K>, b: &MatrixOf<K, N>)
where
    DefaultAllocator: Allocator<N, K> + Allocator<K, N> + Allocator<N, N>,
{
    mul_impl(out, None, a, b, true);
}

/// `a b` in a new matrix (for compile-time sizes a stack value).
#[inline(always)]
pub fn mul<R: Dim, K: Dim, C: Dim>(a: &MatrixOf<R, K>, b: &MatrixOf<K, C>) -> MatrixOf<R, C>
where
    DefaultAllocator: Allocator<R, K> + Allocator<K, C> + Allocator<R, C>,
{
    let mut out = MatrixOf::<R, C>::zeros_generic(a.shape_generic().0, b.shape_generic().1);
    mul_impl(&mut out, None, a, b, false);
    out
}

/// `out = beta c + a b`, as [`mul_to`] with the accumulators started at `beta c`.
#[inline(always)]
pub fn mul_add_to<R: Dim, K: Dim, C: Dim>(
    out: &mut MatrixOf<R, C>,
    beta: f64,
    c: &MatrixOf<R, C>,
    a: &MatrixOf<R, K>,
    b: &MatrixOf<K, C>,
) where
    DefaultAllocator: Allocator<R, K> + Allocator<K, C> + Allocator<R, C>,
{
    mul_impl(out, Some((beta, c)), a, b, false);
}

kernel_with_avx! {
    /// `out = c + a^T b`, every entry a dot product of a column of `a` with a column of `b`.
    pub fn tr_mul_add_to / tr_mul_add_to_avx / tr_mul_add_to_body <K, R, C>(
        out: &mut MatrixOf<R, C>,
        c: &MatrixOf<R, C>,
        a: &MatrixOf<K, R>,
        b: &MatrixOf<K, C>,
    ) where [DefaultAllocator: Allocator<K, R> + Allocator<K, C> + Allocator<R, C>]
    {
        let (k, r) = (a.nrows(), a.ncols());
        let (a, b, c) = (a.as_slice(), b.as_slice(), c.as_slice());
        let o = out.as_mut_slice();
        let n = o.len().checked_div(r).unwrap_or(0);
        small!(k, {
            let (a, b, c, o) = (&a[..k * r], &b[..k * n], &c[..r * n], &mut o[..r * n]);
            for j in 0..n {
                let bj = &b[j * k..(j + 1) * k];
                for i in 0..r {
                    o[j * r + i] = c[j * r + i] + dot(&a[i * k..(i + 1) * k], bj);
                }
            }
        })
    }
}

kernel_with_avx! {
    /// `out = (c + c^T) / 2 + a^T b` for a product `a^T b` that is symmetric in exact arithmetic
    /// (`a^T S a` with `b = S a`, `S` symmetric): only the upper triangle is formed and mirrored,
    /// so `out` is exactly symmetric.
    pub fn sym_tr_mul_add_to / sym_tr_mul_add_to_avx / sym_tr_mul_add_to_body <K, N>(
        out: &mut MatrixOf<N, N>,
        c: &MatrixOf<N, N>,
        a: &MatrixOf<K, N>,
        b: &MatrixOf<K, N>,
    ) where [DefaultAllocator: Allocator<K, N> + Allocator<N, N>]
    {
        let (k, n) = (a.nrows(), a.ncols());
        let (a, b, c) = (a.as_slice(), b.as_slice(), c.as_slice());
        let o = out.as_mut_slice();
        small!(k, {
            let (a, b, c, o) = (&a[..k * n], &b[..k * n], &c[..n * n], &mut o[..n * n]);
            for j in 0..n {
                for i in 0..=j {
                    let v =
                        0.5 * (c[i * n + j] + c[j * n + i]) + dot(&a[i * k..(i + 1) * k], &b[j * k..(j + 1) * k]);
                    o[j * n + i] = v;
                    o[i * n + j] = v;
                }
            }
        })
    }
}

/// `out = (c + c^T) / 2 + p` for a `p` that is symmetric in exact arithmetic: the upper
/// triangle of `p` is used and mirrored, so `out` is exactly symmetric.
#[inline(always)]
pub fn sym_add_upper_to<N: Dim>(out: &mut MatrixOf<N, N>, c: &MatrixOf<N, N>, p: &MatrixOf<N, N>)
where
    DefaultAllocator: Allocator<N, N>,
{
    let n = c.nrows();
    let (c, p) = (c.as_slice(), p.as_slice());
    let o = out.as_mut_slice();
    small!(n, {
        let (c, p, o) = (&c[..n * n], &p[..n * n], &mut o[..n * n]);
        for j in 0..n {
            for i in 0..=j {
                let v = 0.5 * (c[i * n + j] + c[j * n + i]) + p[j * n + i];
                o[j * n + i] = v;
                o[i * n + j] = v;
            }
        }
    })
}

/// `out = m^T`.
#[inline(always)]
pub fn transpose_to<R: Dim, C: Dim>(out: &mut MatrixOf<C, R>, m: &MatrixOf<R, C>)
where
    DefaultAllocator: Allocator<R, C> + Allocator<C, R>,
{
    let (r, c) = (m.nrows(), m.ncols());
    let m = m.as_slice();
    let o = out.as_mut_slice();
    if r == 0 {
        return;
    }
    small!(r, {
        for (i, oi) in o.chunks_exact_mut(c.max(1)).take(r).enumerate() {
            for (oij, mj) in oi.iter_mut().zip(m.chunks_exact(r)) {
                *oij = mj[i];
            }
        }
    })
}

/// `out = m + m^T` (exactly symmetric).
#[inline(always)]
pub fn sym_sum_to<N: Dim>(out: &mut MatrixOf<N, N>, m: &MatrixOf<N, N>)
where
    DefaultAllocator: Allocator<N, N>,
{
    let n = m.nrows();
    let m = m.as_slice();
    let o = out.as_mut_slice();
    small!(n, {
        let (m, o) = (&m[..n * n], &mut o[..n * n]);
        for j in 0..n {
            for i in 0..=j {
                let v = m[j * n + i] + m[i * n + j];
                o[j * n + i] = v;
                o[i * n + j] = v;
            }
        }
    })
}

/// `out = a^-1` for a symmetric positive-definite `a`, through its Cholesky factor
/// `a = L L^T` (only the lower triangle of `a` is read): `a^-1 = L^-T L^-1`, exactly symmetric.
/// `l` and `w` are scratch of `a`'s size. `false` when a pivot is not positive (or NaN), i.e.
/// `a` is not positive definite (then `out` is unspecified).
pub fn spd_inverse_to<N: Dim>(
    out: &mut MatrixOf<N, N>,
    a: &MatrixOf<N, N>,
    l: &mut MatrixOf<N, N>,
    w: &mut MatrixOf<N, N>,
) -> bool
where
    DefaultAllocator: Allocator<N, N>,
{
    let n = a.nrows();
    let (o, a, l, w) = (
        out.as_mut_slice(),
        a.as_slice(),
        l.as_mut_slice(),
        w.as_mut_slice(),
    );
    small!(n, spd_inverse_slices(o, a, l, w, n))
}

/// [`spd_inverse_to`] on the column-major entries of `n x n` matrices.
#[inline(always)]
fn spd_inverse_slices(o: &mut [f64], a: &[f64], l: &mut [f64], w: &mut [f64], n: usize) -> bool {
    let (o, a, l, w) = (&mut o[..n * n], &a[..n * n], &mut l[..n * n], &mut w[..n * n]);
    // L, column-major: l[j * n + i] = L(i, j) for i >= j.
    l.fill(0.0);
    for j in 0..n {
        let mut d = a[j * n + j];
        for k in 0..j {
            d -= l[k * n + j] * l[k * n + j];
        }
        if d.is_nan() || d <= 0.0 {
            return false;
        }
        let d = d.sqrt();
        l[j * n + j] = d;
        for i in j + 1..n {
            let mut s = a[j * n + i];
            for k in 0..j {
                s -= l[k * n + i] * l[k * n + j];
            }
            l[j * n + i] = s / d;
        }
    }
    // W = L^-1 (lower triangular), column c by forward substitution of L w = e_c.
    w.fill(0.0);
    for c in 0..n {
        for i in c..n {
            let mut s = if i == c { 1.0 } else { 0.0 };
            for k in c..i {
                s -= l[k * n + i] * w[c * n + k];
            }
            w[c * n + i] = s / l[i * n + i];
        }
    }
    // a^-1 = W^T W: entry (i, j) is the dot product of columns i and j of W.
    for j in 0..n {
        for i in 0..=j {
            let v = dot(&w[i * n..(i + 1) * n], &w[j * n..(j + 1) * n]);
            o[j * n + i] = v;
            o[i * n + j] = v;
        }
    }
    true
}

/// `m <- L`, the lower Cholesky factor of the symmetric positive-definite `m` (only its lower
/// triangle is read; the strict upper triangle is set to zero), in place. The arithmetic is that
/// of nalgebra's `Cholesky::new(m).l()` (left-looking, an axpy per earlier column), entry for
/// entry, so that the limit-cycle optimiser and the box QP, written against that factor, keep
/// their results while allocating nothing. `false` when a pivot is not positive (or NaN), as
/// `Cholesky::new` returns `None` (then `m` is unspecified).
pub(crate) fn cholesky_in_place<N: Dim>(m: &mut MatrixOf<N, N>) -> bool
where
    DefaultAllocator: Allocator<N, N>,
{
    let n = m.nrows();
    let a = m.as_mut_slice();
    for j in 0..n {
        for k in 0..j {
            let factor = -a[k * n + j];
            for i in j..n {
                a[j * n + i] += factor * a[k * n + i];
            }
        }
        let diag = a[j * n + j];
        if diag.is_nan() || diag <= 0.0 {
            return false;
        }
        let denom = diag.sqrt();
        a[j * n + j] = denom;
        for i in j + 1..n {
            a[j * n + i] /= denom;
        }
    }
    for j in 1..n {
        for i in 0..j {
            a[j * n + i] = 0.0;
        }
    }
    true
}

/// `h` with the rows and columns of the coordinates that are not `free` replaced by those of
/// the identity, in place: the reduced Newton system of a box-constrained problem, solved at
/// full size (the box QP, the inverse dynamics).
pub(crate) fn restrict_to_free<N: Dim>(h: &mut MatrixOf<N, N>, free: &nalgebra::OVector<bool, N>)
where
    DefaultAllocator: Allocator<N, N> + Allocator<N>,
{
    let n = h.nrows();
    for j in 0..n {
        for i in 0..n {
            if !(free[i] && free[j]) {
                h[(i, j)] = if i == j { 1.0 } else { 0.0 };
            }
        }
    }
}

/// `out = a * b` entry by entry (`a.component_mul(b)` without a new vector).
pub(crate) fn component_mul_into<N: Dim>(out: &mut VectorOf<N>, a: &VectorOf<N>, b: &VectorOf<N>)
where
    DefaultAllocator: Allocator<N>,
{
    for i in 0..a.len() {
        out[i] = a[i] * b[i];
    }
}

/// `b <- (L L^T)^-1 b` for the factor `l` of [`cholesky_in_place`]: nalgebra's
/// `Cholesky::solve_mut`, in place.
pub(crate) fn cholesky_solve_mut<N: Dim, C: Dim>(l: &MatrixOf<N, N>, b: &mut MatrixOf<N, C>)
where
    DefaultAllocator: Allocator<N, N> + Allocator<N, C>,
{
    l.solve_lower_triangular_unchecked_mut(b);
    l.ad_solve_lower_triangular_unchecked_mut(b);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{Matrix, Vector};
    use nalgebra::{DMatrix, Dyn};
    use rand::SeedableRng;
    use rand_distr::{Distribution, StandardNormal};

    fn random<const R: usize, const C: usize>(rng: &mut rand::rngs::StdRng) -> Matrix<R, C> {
        Matrix::<R, C>::from_fn(|_, _| StandardNormal.sample(rng))
    }

    fn close<const R: usize, const C: usize>(a: &Matrix<R, C>, b: &Matrix<R, C>) -> bool {
        (a - b).amax() <= 1e-13 * (1.0 + b.amax())
    }

    fn dynamic<const R: usize, const C: usize>(m: &Matrix<R, C>) -> DMatrix<f64> {
        DMatrix::from_column_slice(R, C, m.as_slice())
    }

    fn check_sizes<const R: usize, const K: usize, const C: usize>(seed: u64) {
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        let a = random::<R, K>(&mut rng);
        let b = random::<K, C>(&mut rng);
        let c = random::<R, C>(&mut rng);
        assert!(close(&mul(&a, &b), &(a * b)));
        let mut out = Matrix::<R, C>::zeros();
        mul_add_to(&mut out, 0.5, &c, &a, &b);
        assert!(close(&out, &(c * 0.5 + a * b)));
        // The runtime-sized kernels give the same bits.
        let mut dout = DMatrix::zeros(R, C);
        mul_add_to(&mut dout, 0.5, &dynamic(&c), &dynamic(&a), &dynamic(&b));
        assert_eq!(dout.as_slice(), out.as_slice());
        let at = random::<K, R>(&mut rng);
        tr_mul_add_to(&mut out, &c, &at, &b);
        assert!(close(&out, &(c + at.tr_mul(&b))));
        tr_mul_add_to(&mut dout, &dynamic(&c), &dynamic(&at), &dynamic(&b));
        assert_eq!(dout.as_slice(), out.as_slice());
        let mut t = Matrix::<K, R>::zeros();
        transpose_to(&mut t, &a);
        assert_eq!(t, a.transpose());
        let mut dt = DMatrix::zeros(K, R);
        transpose_to(&mut dt, &dynamic(&a));
        assert_eq!(dt.as_slice(), t.as_slice());
        let v = random::<K, 1>(&mut rng);
        let mut atv = Vector::<R>::zeros();
        tr_mul_vec_to(&mut atv, &at, &v);
        assert!(close(&atv, &at.tr_mul(&v)));
        let mut datv = nalgebra::DVector::zeros(R);
        tr_mul_vec_to::<Dyn, Dyn>(
            &mut datv,
            &dynamic(&at),
            &nalgebra::DVector::from_column_slice(v.as_slice()),
        );
        assert_eq!(datv.as_slice(), atv.as_slice());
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
        let mut dsym = DMatrix::zeros(R, R);
        sym_tr_mul_add_to(&mut dsym, &dynamic(&cs), &dynamic(&at), &dynamic(&sa));
        assert_eq!(dsym.as_slice(), sym.as_slice());
        let mut su = Matrix::<R, R>::zeros();
        sym_add_upper_to(&mut su, &cs, &(at.transpose() * sa));
        assert!(close(&su, &sym));
        assert_eq!(su, su.transpose());
        let mut ss = Matrix::<R, R>::zeros();
        sym_sum_to(&mut ss, &cs);
        assert_eq!(ss, cs + cs.transpose());
    }

    #[test]
    fn kernels_agree_with_nalgebra_and_across_kinds_of_sizes() {
        check_sizes::<12, 12, 12>(1);
        check_sizes::<12, 12, 3>(2);
        check_sizes::<3, 12, 12>(3);
        check_sizes::<12, 3, 12>(4);
        check_sizes::<1, 1, 1>(5);
        check_sizes::<5, 7, 2>(6);
        check_sizes::<2, 9, 6>(7);
        check_sizes::<17, 18, 19>(8);
    }

    /// The upper triangle of `mul_upper_to` is `mul_to`'s, bit for bit, for both kinds of
    /// sizes (and odd and even orders, which end the column pairs differently).
    fn check_upper<const N: usize, const K: usize>(seed: u64) {
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        let (a, b) = (random::<N, K>(&mut rng), random::<K, N>(&mut rng));
        let full = mul(&a, &b);
        let mut up = Matrix::<N, N>::zeros();
        mul_upper_to(&mut up, &a, &b);
        let mut dup = DMatrix::zeros(N, N);
        mul_upper_to(&mut dup, &dynamic(&a), &dynamic(&b));
        for j in 0..N {
            for i in 0..=j {
                assert_eq!(up[(i, j)].to_bits(), full[(i, j)].to_bits(), "({i}, {j})");
                assert_eq!(dup[(i, j)].to_bits(), full[(i, j)].to_bits(), "({i}, {j})");
            }
        }
    }

    /// The AVX copies of the kernels give the bits of their baseline (SSE2) bodies: AVX is
    /// enabled without FMA, so each sum is the same IEEE operations in the same order.
    #[cfg(target_arch = "x86_64")]
    fn check_avx<const R: usize, const K: usize, const C: usize>(seed: u64) {
        if !has_avx() {
            return;
        }
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        let (a, b, c) = (
            random::<R, K>(&mut rng),
            random::<K, C>(&mut rng),
            random::<R, C>(&mut rng),
        );
        let (at, sq) = (random::<K, R>(&mut rng), random::<R, R>(&mut rng));
        let (ap, bp) = (random::<K, R>(&mut rng), random::<K, R>(&mut rng));
        let (da, db, dc) = (dynamic(&a), dynamic(&b), dynamic(&c));
        for upper in [false, true] {
            let (mut base, mut avx) = (Matrix::<R, C>::zeros(), Matrix::<R, C>::zeros());
            mul_body(&mut base, Some((0.5, &c)), &a, &b, upper);
            // SAFETY: the CPU runs AVX (`has_avx` above).
            unsafe { mul_avx(&mut avx, Some((0.5, &c)), &a, &b, upper) };
            assert_eq!(base.as_slice(), avx.as_slice());
            let (mut dbase, mut davx) = (DMatrix::zeros(R, C), DMatrix::zeros(R, C));
            mul_body(&mut dbase, Some((0.5, &dc)), &da, &db, upper);
            // SAFETY: as above.
            unsafe { mul_avx(&mut davx, Some((0.5, &dc)), &da, &db, upper) };
            assert_eq!(dbase.as_slice(), davx.as_slice());
        }
        let (mut base, mut avx) = (Matrix::<R, C>::zeros(), Matrix::<R, C>::zeros());
        tr_mul_add_to_body(&mut base, &c, &at, &b);
        // SAFETY: as above.
        unsafe { tr_mul_add_to_avx(&mut avx, &c, &at, &b) };
        assert_eq!(base.as_slice(), avx.as_slice());
        let (mut base, mut avx) = (Matrix::<R, R>::zeros(), Matrix::<R, R>::zeros());
        sym_tr_mul_add_to_body(&mut base, &sq, &ap, &bp);
        // SAFETY: as above.
        unsafe { sym_tr_mul_add_to_avx(&mut avx, &sq, &ap, &bp) };
        assert_eq!(base.as_slice(), avx.as_slice());
        let (mut dbase, mut davx) = (DMatrix::zeros(R, R), DMatrix::zeros(R, R));
        sym_tr_mul_add_to_body(&mut dbase, &dynamic(&sq), &dynamic(&ap), &dynamic(&bp));
        // SAFETY: as above.
        unsafe { sym_tr_mul_add_to_avx(&mut davx, &dynamic(&sq), &dynamic(&ap), &dynamic(&bp)) };
        assert_eq!(dbase.as_slice(), davx.as_slice());
    }

    #[cfg(target_arch = "x86_64")]
    #[test]
    fn avx_kernels_give_the_bits_of_the_baseline_ones() {
        check_avx::<12, 12, 12>(21);
        check_avx::<12, 3, 12>(22);
        check_avx::<3, 12, 12>(23);
        check_avx::<5, 7, 2>(24);
        check_avx::<17, 18, 19>(25);
    }

    #[test]
    fn upper_product_is_the_full_products_upper_triangle() {
        check_upper::<12, 12>(11);
        check_upper::<7, 3>(12);
        check_upper::<1, 4>(13);
        check_upper::<17, 5>(14);
    }

    fn inverse<const N: usize>(a: &Matrix<N, N>) -> Option<Matrix<N, N>> {
        let (mut out, mut l, mut w) = (Matrix::zeros(), Matrix::zeros(), Matrix::zeros());
        spd_inverse_to(&mut out, a, &mut l, &mut w).then_some(out)
    }

    #[test]
    fn spd_inverse_inverts_and_rejects_indefinite_matrices() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(9);
        for _ in 0..20 {
            let m = random::<4, 4>(&mut rng);
            let a = m * m.transpose() + Matrix::<4, 4>::identity() * 0.1;
            let inv = inverse(&a).expect("positive definite");
            assert!((inv * a - Matrix::<4, 4>::identity()).amax() < 1e-9 * (1.0 + inv.amax()));
            assert_eq!(inv, inv.transpose());
            assert!(close(&inv, &a.cholesky().unwrap().inverse()));
            let (mut d, mut l, mut w) = (DMatrix::zeros(4, 4), DMatrix::zeros(4, 4), DMatrix::zeros(4, 4));
            assert!(spd_inverse_to(&mut d, &dynamic(&a), &mut l, &mut w));
            assert_eq!(d.as_slice(), inv.as_slice());
        }
        let indefinite = Matrix::<2, 2>::new(1.0, 2.0, 2.0, 1.0);
        assert!(inverse(&indefinite).is_none());
        assert!(inverse(&Matrix::<2, 2>::new(f64::NAN, 0.0, 0.0, 1.0)).is_none());
        assert!(inverse(&Matrix::<1, 1>::new(0.0)).is_none());
    }

    #[test]
    fn dot_matches_a_plain_sum_to_rounding() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(8);
        for _ in 0..20 {
            let a = random::<13, 1>(&mut rng);
            let b = random::<13, 1>(&mut rng);
            let plain: f64 = a.iter().zip(b.iter()).map(|(x, y)| x * y).sum();
            let scale: f64 = a.iter().zip(b.iter()).map(|(x, y)| (x * y).abs()).sum();
            assert!((dot(a.as_slice(), b.as_slice()) - plain).abs() <= 1e-14 * scale);
        }
    }

    /// `v^T m v` against nalgebra's product to rounding, and the same bits for both kinds of
    /// sizes (below, at and above the dispatch's 16).
    #[test]
    fn quadratic_form_matches_the_product_for_both_kinds_of_sizes() {
        fn check<const N: usize>(rng: &mut rand::rngs::StdRng) {
            let (m, v) = (random::<N, N>(rng), random::<N, 1>(rng));
            let q = quadratic_form(&m, &v);
            let scale = (m.abs() * v.abs()).dot(&v.abs());
            assert!((q - v.dot(&(m * v))).abs() <= 1e-13 * scale, "N = {N}");
            let vd = nalgebra::DVector::<f64>::from_column_slice(v.as_slice());
            assert_eq!(
                quadratic_form(&dynamic(&m), &vd).to_bits(),
                q.to_bits(),
                "N = {N}"
            );
        }
        let mut rng = rand::rngs::StdRng::seed_from_u64(9);
        check::<1>(&mut rng);
        check::<3>(&mut rng);
        check::<12>(&mut rng);
        check::<16>(&mut rng);
        check::<19>(&mut rng);
    }

    /// The in-place factor and solve give nalgebra's `Cholesky` bits, for both kinds of sizes,
    /// and refuse what it refuses.
    #[test]
    fn in_place_cholesky_is_nalgebras_bit_for_bit() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(7);
        for n in [1usize, 2, 3, 5, 12] {
            for _ in 0..20 {
                let a = DMatrix::<f64>::from_fn(n, n, |_, _| StandardNormal.sample(&mut rng));
                let spd = &a * a.transpose() + DMatrix::<f64>::identity(n, n) * 0.01;
                let b = DMatrix::<f64>::from_fn(n, 2, |_, _| StandardNormal.sample(&mut rng));
                let reference = spd.clone().cholesky().unwrap();
                let mut l = spd.clone();
                assert!(cholesky_in_place(&mut l));
                assert_eq!(l.as_slice(), reference.l().as_slice(), "n = {n}");
                let mut x = b.clone();
                cholesky_solve_mut(&l, &mut x);
                assert_eq!(x.as_slice(), reference.solve(&b).as_slice(), "n = {n}");
            }
        }
        let fixed = Matrix::<3, 3>::new(4.0, 1.0, 0.5, 1.0, 3.0, 0.2, 0.5, 0.2, 2.0);
        let mut l = fixed;
        assert!(cholesky_in_place(&mut l));
        assert_eq!(l, fixed.cholesky().unwrap().l());
        let mut indefinite = Matrix::<2, 2>::new(1.0, 2.0, 2.0, 1.0);
        assert!(!cholesky_in_place(&mut indefinite));
        let mut nan = Matrix::<2, 2>::new(f64::NAN, 0.0, 0.0, 1.0);
        assert!(!cholesky_in_place(&mut nan));
    }
}
