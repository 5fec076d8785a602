//! Solver for symmetric positive-definite **cyclic block-tridiagonal** systems: the normal
//! equations of every least-squares problem posed on a ring where each term couples only
//! consecutive points (the value-function fit of §VI-B, the ring of §III-B).
//!
//! The matrix has diagonal blocks `D(i)`, super-diagonal blocks `U(i) = A(i, i+1)` and the
//! corner `U(N-1) = A(N-1, 0)`, with `A(i+1, i) = U(i)^T`. Block Gaussian elimination treats the
//! last block as a border: eliminating block `i` updates block `i+1` and the border only, so the
//! cost is `O(N p^3)` for blocks of size `p`, against `O(N^3 p^3)` for a dense factorisation.
//!
//! Blocks here are dynamically sized: the value fit's block is `NX + NX (NX + 1) / 2`, which
//! stable Rust cannot compute as a const generic. The ring optimiser of §III-B, whose blocks
//! are `NX x NX`, uses the allocation-free fixed-size counterpart in `cycle::blocktri`.

use crate::error::{Error, Result};
use nalgebra::{DMatrix, DVector};

/// Solve `A x = b` for a cyclic block-tridiagonal SPD `A` given by its diagonal blocks `diag`
/// and super-diagonal blocks `upper` (`upper[N-1]` is the corner `A(N-1, 0)`). `b` is split
/// into the same blocks. Needs `N >= 3`; smaller rings are assembled and solved densely.
pub fn solve(diag: &[DMatrix<f64>], upper: &[DMatrix<f64>], b: &[DVector<f64>]) -> Result<Vec<DVector<f64>>> {
    let n = diag.len();
    if upper.len() != n || b.len() != n {
        return Err(Error::Dimension {
            field: "cyclic block system".into(),
            expected: n,
            got: upper.len().min(b.len()),
        });
    }
    if n < 3 {
        return solve_dense(diag, upper, b);
    }
    let not_pd = || Error::Solver {
        solver: "cyclic block-tridiagonal Cholesky",
        reason: "matrix is not positive definite".into(),
    };
    let last = n - 1;
    let mut d: Vec<DMatrix<f64>> = diag.to_vec();
    let mut y: Vec<DVector<f64>> = b.to_vec();
    // border[i] = A(i, N-1) as elimination proceeds; initially only block 0 touches the border
    // (through the corner).
    let mut border: Vec<DMatrix<f64>> = Vec::with_capacity(last);
    border.push(upper[last].transpose());
    for _ in 1..last {
        border.push(DMatrix::zeros(diag[0].nrows(), diag[last].ncols()));
    }
    let mut chol = Vec::with_capacity(last);
    for i in 0..last {
        let c = d[i].clone().cholesky().ok_or_else(not_pd)?;
        if i + 1 < last {
            let dinv_u = c.solve(&upper[i]);
            let dinv_b = c.solve(&border[i]);
            let dinv_y = c.solve(&y[i]);
            d[i + 1] -= upper[i].transpose() * &dinv_u;
            let bi1 = &border[i + 1] - upper[i].transpose() * &dinv_b;
            border[i + 1] = bi1;
            d[last] -= border[i].transpose() * &dinv_b;
            let yi1 = &y[i + 1] - upper[i].transpose() * &dinv_y;
            y[i + 1] = yi1;
            let yl = &y[last] - border[i].transpose() * &dinv_y;
            y[last] = yl;
        } else {
            // Block N-2 couples to the border through both its super-diagonal and its border.
            let w = &upper[i] + &border[i];
            let dinv_w = c.solve(&w);
            let dinv_y = c.solve(&y[i]);
            d[last] -= w.transpose() * &dinv_w;
            let yl = &y[last] - w.transpose() * &dinv_y;
            y[last] = yl;
            border[i] = w;
        }
        chol.push(c);
    }
    let cl = d[last].clone().cholesky().ok_or_else(not_pd)?;
    let mut x = vec![DVector::zeros(0); n];
    x[last] = cl.solve(&y[last]);
    for i in (0..last).rev() {
        let mut r = y[i].clone() - &border[i] * &x[last];
        if i + 1 < last {
            r -= &upper[i] * &x[i + 1];
        }
        x[i] = chol[i].solve(&r);
    }
    Ok(x)
}

/// Dense fallback: assemble and factor the whole matrix.
fn solve_dense(
    diag: &[DMatrix<f64>],
    upper: &[DMatrix<f64>],
    b: &[DVector<f64>],
) -> Result<Vec<DVector<f64>>> {
    let n = diag.len();
    let sizes: Vec<usize> = diag.iter().map(|m| m.nrows()).collect();
    let offs: Vec<usize> = sizes
        .iter()
        .scan(0, |s, &p| {
            let o = *s;
            *s += p;
            Some(o)
        })
        .collect();
    let total: usize = sizes.iter().sum();
    let mut a = DMatrix::<f64>::zeros(total, total);
    let mut rhs = DVector::<f64>::zeros(total);
    for i in 0..n {
        let (oi, pi) = (offs[i], sizes[i]);
        let mut blk = a.view_mut((oi, oi), (pi, pi));
        blk += &diag[i];
        rhs.rows_mut(oi, pi).copy_from(&b[i]);
        let j = (i + 1) % n;
        if n > 1 && (n > 2 || i == 0) {
            let (oj, pj) = (offs[j], sizes[j]);
            let mut blk = a.view_mut((oi, oj), (pi, pj));
            blk += &upper[i];
            let mut blk = a.view_mut((oj, oi), (pj, pi));
            blk += upper[i].transpose();
        }
    }
    let c = a.cholesky().ok_or(Error::Solver {
        solver: "dense Cholesky",
        reason: "matrix is not positive definite".into(),
    })?;
    let x = c.solve(&rhs);
    Ok((0..n).map(|i| x.rows(offs[i], sizes[i]).into_owned()).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lcg(seed: &mut u64) -> f64 {
        *seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((*seed >> 11) as f64) / ((1u64 << 53) as f64) - 0.5
    }

    #[test]
    fn matches_dense_solution() {
        let mut seed = 1;
        for &(n, p) in &[(3usize, 2usize), (5, 3), (12, 4), (40, 6)] {
            let upper: Vec<DMatrix<f64>> = (0..n)
                .map(|_| DMatrix::from_fn(p, p, |_, _| lcg(&mut seed)))
                .collect();
            // Diagonally dominant => SPD.
            let diag: Vec<DMatrix<f64>> = (0..n)
                .map(|_| {
                    let m = DMatrix::from_fn(p, p, |_, _| lcg(&mut seed));
                    &m * m.transpose() + DMatrix::identity(p, p) * (4.0 * p as f64)
                })
                .collect();
            let b: Vec<DVector<f64>> = (0..n)
                .map(|_| DVector::from_fn(p, |_, _| lcg(&mut seed)))
                .collect();
            let x = solve(&diag, &upper, &b).unwrap();
            let xd = solve_dense(&diag, &upper, &b).unwrap();
            for i in 0..n {
                assert!((&x[i] - &xd[i]).amax() < 1e-10, "n={n} p={p} block {i}");
            }
            // Residual check against the definition.
            for i in 0..n {
                let prev = (i + n - 1) % n;
                let next = (i + 1) % n;
                let r = &diag[i] * &x[i] + &upper[i] * &x[next] + upper[prev].transpose() * &x[prev] - &b[i];
                assert!(r.amax() < 1e-10);
            }
        }
    }
}
