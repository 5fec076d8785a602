//! The stochastic LCP of the ground contacts (Tassa & Todorov 2010), in the closed form used
//! here, and its solver.
//!
//! # Hard model
//! Each contact candidate `k` contributes two rows, the edges of the friction pyramid (in 2-D
//! the pyramid is exactly the Coulomb cone): `J_e = J_n +/- mu J_t`, with impulses `s_e >= 0`
//! whose sum `sum_e J_e^T s_e` is the generalised contact impulse. Normal impulse
//! `lambda_n = s_+ + s_-`, friction impulse `lambda_t = mu (s_+ - s_-)`, so
//! `|lambda_t| <= mu lambda_n` holds by construction. Time stepping (Anitescu-Potra):
//! `v+ = v_free + M^-1 J^T s`, and per row `w_e = J_e v+ + gap/h >= 0 _|_ s_e >= 0`: the LCP
//! `w = A s + b`, `A = J M^-1 J^T`, `b = J v_free + gap/h`.
//!
//! # Smoothing
//! Gaussian noise of standard deviation `sigma` (m/s) on every row of `b` (a velocity; at
//! `h = 20 ms`, `sigma = 1 m/s` is a gap of `sigma h = 2 cm`). For a single row the expected
//! solution of the noisy LCP is `s = S(-b) / a` with the Gaussian-smoothed ramp
//! `S(x) = E[max(0, x + sigma eps)] = sigma phi(x/sigma) + x Phi(x/sigma)`. Coupled rows
//! solve `a_e s_e = S(-(b_e + sum_{j != e} A_ej s_j))`: every row is the single-row stochastic
//! solution given the others. These equations are the stationarity conditions of the strictly
//! convex function
//! `G(s) = 1/2 s^T A s + b^T s + sum_e R_e(s_e) + (eps/2) sum_e a_e s_e^2`, with
//! `R_e'(s) = S^-1(a_e s) - a_e s` (increasing, a barrier at `s = 0`), so the solution exists,
//! is unique, is strictly inside the cone, and is a `C^inf` function of `(A, b)`. As
//! `sigma -> 0`, `S` tends to `max(0, x)` and the equations to the LCP (projected Gauss-Seidel
//! fixed point). `eps = 1e-9` is a Tikhonov term that keeps the problem strictly convex when
//! `sigma -> 0` with redundant contacts.
//!
//! The solver is Newton's method in the row arguments `x_e = S^-1(c_e s_e)` (so `s >= 0`
//! always), with a backtracking line search on `G` whose first trial is capped at ten times the
//! problem's velocity scale, to `|grad G| < 1e-12 m/s`.

use super::dual::Real;
use nalgebra::{SMatrix, SVector};

/// Rows: two per contact candidate.
pub const MAX_ROWS: usize = 12;
/// Tikhonov regularisation relative to the Delassus diagonal.
pub const REGULARISATION: f64 = 1e-9;
/// A row whose velocity `b` (or post-step velocity) exceeds this many `sigma` carries an
/// impulse below `1e-16 sigma / a`, and is left out of the solve.
pub const CUTOFF: f64 = 8.0;
/// Convergence tolerance on the stationarity residual (m/s).
pub const TOLERANCE: f64 = 1e-12;
const MAX_ITER: usize = 100;

const INV_SQRT_2PI: f64 = 0.398_942_280_401_432_7;

/// Standard normal density.
#[inline]
pub fn normal_pdf(t: f64) -> f64 {
    INV_SQRT_2PI * (-0.5 * t * t).exp()
}

/// Standard normal distribution function.
#[inline]
pub fn normal_cdf(t: f64) -> f64 {
    0.5 * libm::erfc(-t * std::f64::consts::FRAC_1_SQRT_2)
}

/// The Gaussian-smoothed ramp `S(x) = E[max(0, x + sigma eps)]`, eps ~ N(0, 1); positive for
/// every finite `x` (zero only where it underflows).
///
/// Far below zero (`x < -12 sigma`) the two terms of `sigma phi(t) + x Phi(t)` cancel, so the
/// asymptotic series `sigma phi(u) sum_k (-1)^(k+1) (2k-1)!! / u^(2k)`, `u = -x / sigma`, is
/// used there (12 terms: relative error below 1e-12 for `u >= 12`).
#[inline]
pub fn smooth_ramp(x: f64, sigma: f64) -> f64 {
    let t = x / sigma;
    smooth_ramp_from(x, sigma, normal_pdf(t), normal_cdf(t))
}

/// [`smooth_ramp`] given `phi(x / sigma)` and `Phi(x / sigma)` already computed.
#[inline]
fn smooth_ramp_from(x: f64, sigma: f64, pdf: f64, cdf: f64) -> f64 {
    let t = x / sigma;
    if t < -12.0 {
        const DOUBLE_FACTORIALS: [f64; 12] = [
            1.0,
            3.0,
            15.0,
            105.0,
            945.0,
            10395.0,
            135135.0,
            2027025.0,
            34459425.0,
            654729075.0,
            13749310575.0,
            316234143225.0,
        ];
        let inv = 1.0 / (t * t);
        let mut term = inv;
        let mut sum = 0.0;
        for (k, df) in DOUBLE_FACTORIALS.iter().enumerate() {
            let sign = if k % 2 == 0 { 1.0 } else { -1.0 };
            sum += sign * df * term;
            term *= inv;
        }
        return sigma * pdf * sum;
    }
    sigma * pdf + x * cdf
}

/// `P(x) = E[max(0, x + sigma eps)^2] / 2`, the antiderivative of [`smooth_ramp`].
#[inline]
pub fn smooth_ramp_integral(x: f64, sigma: f64) -> f64 {
    let t = x / sigma;
    0.5 * ((x * x + sigma * sigma) * normal_cdf(t) + x * sigma * normal_pdf(t))
}

/// In-place Cholesky factorisation `K = L L^T` of the leading `m x m` block (lower triangle
/// of `k` overwritten by `L`); false if the block is not positive definite.
pub fn cholesky_leading(k: &mut SMatrix<f64, MAX_ROWS, MAX_ROWS>, m: usize) -> bool {
    for j in 0..m {
        let mut d = k[(j, j)];
        for p in 0..j {
            d -= k[(j, p)] * k[(j, p)];
        }
        if d.is_nan() || d <= 0.0 {
            return false;
        }
        let djj = d.sqrt();
        k[(j, j)] = djj;
        for i in j + 1..m {
            let mut s = k[(i, j)];
            for p in 0..j {
                s -= k[(i, p)] * k[(j, p)];
            }
            k[(i, j)] = s / djj;
        }
    }
    true
}

/// Solve `L L^T y = b` in place for the leading `m` entries of `b`, `L` from
/// [`cholesky_leading`]; `b` holds reals or dual numbers (the solve is linear in `b`).
pub fn solve_leading<D: Real>(l: &SMatrix<f64, MAX_ROWS, MAX_ROWS>, m: usize, b: &mut [D]) {
    for i in 0..m {
        let mut s = b[i];
        for p in 0..i {
            s -= b[p] * l[(i, p)];
        }
        b[i] = s / l[(i, i)];
    }
    for i in (0..m).rev() {
        let mut s = b[i];
        for p in i + 1..m {
            s -= b[p] * l[(p, i)];
        }
        b[i] = s / l[(i, i)];
    }
}

/// The LCP data of one step restricted to its active rows.
#[derive(Clone, Copy, Debug)]
pub struct Problem {
    /// Number of rows in use.
    pub m: usize,
    /// Delassus matrix `A = J M^-1 J^T` (leading `m x m` block).
    pub a: SMatrix<f64, MAX_ROWS, MAX_ROWS>,
    /// Free row velocities `b = J v_free + gap / h`.
    pub b: SVector<f64, MAX_ROWS>,
    /// Smoothing scale `c_e` of each row (the mean Delassus diagonal of its contact's two
    /// edges, so that both edges of a contact are smoothed alike).
    pub c: SVector<f64, MAX_ROWS>,
    /// Noise standard deviation (m/s).
    pub sigma: f64,
    /// Time-scale factor `kappa = tau / h >= 1` of a contact whose time constant `tau` exceeds
    /// the step `h`: the rows solve `kappa c_e s_e = S(-(b_e + (A s)_e - c_e s_e))`, so that an
    /// impulse well below the rows' coupling is `h / tau` of the impulse of one step of length
    /// `tau`: a force that does not depend on the step. 1: the impulse of one step.
    pub kappa: f64,
}

/// The converged solution.
#[derive(Clone, Copy, Debug)]
pub struct Solution {
    /// Row impulses `s_e > 0`.
    pub s: SVector<f64, MAX_ROWS>,
    /// Row arguments `x_e = S^-1(c_e s_e)`.
    pub x: SVector<f64, MAX_ROWS>,
    /// `Phi(x_e / sigma) = S'(x_e)`.
    pub cdf: SVector<f64, MAX_ROWS>,
    /// Newton iterations used.
    pub iterations: usize,
    /// Final residual `max_e |dG/ds_e|` (m/s).
    pub residual: f64,
}

struct Eval {
    s: SVector<f64, MAX_ROWS>,
    cdf: SVector<f64, MAX_ROWS>,
    f: SVector<f64, MAX_ROWS>,
    g: f64,
    fmax: f64,
}

impl Problem {
    fn eval(&self, x: &SVector<f64, MAX_ROWS>) -> Eval {
        let m = self.m;
        let sg = self.sigma;
        let mut s = SVector::<f64, MAX_ROWS>::zeros();
        let mut cdf = SVector::<f64, MAX_ROWS>::zeros();
        let mut barrier = 0.0;
        for e in 0..m {
            let ce = self.c[e];
            let kc = self.kappa * ce;
            let t = x[e] / sg;
            let pdf = normal_pdf(t);
            let c = normal_cdf(t);
            let ramp = smooth_ramp_from(x[e], sg, pdf, c);
            let integral = 0.5 * ((x[e] * x[e] + sg * sg) * c + x[e] * sg * pdf);
            s[e] = ramp / kc;
            cdf[e] = c;
            barrier += (x[e] * ramp - integral) / kc - 0.5 * ramp * ramp / (kc * self.kappa);
        }
        let mut f = SVector::<f64, MAX_ROWS>::zeros();
        let mut g = barrier;
        let mut fmax: f64 = 0.0;
        for e in 0..m {
            let ae = self.a[(e, e)];
            let mut as_e = 0.0;
            for j in 0..m {
                as_e += self.a[(e, j)] * s[j];
            }
            g += s[e] * (0.5 * as_e + self.b[e] + 0.5 * REGULARISATION * ae * s[e]);
            let fe = as_e - self.c[e] * s[e] + self.b[e] + x[e] + REGULARISATION * ae * s[e];
            f[e] = fe;
            fmax = fmax.max(fe.abs());
        }
        Eval { s, cdf, f, g, fmax }
    }

    /// Cholesky factor of `K = W H W` with `W = diag(sqrt(Phi / (kappa c)))`, `H = d grad G / d s`:
    /// writes `L` into the lower triangle of `l` (leading `m x m` block) and `W` into `w`;
    /// false if `K` is not numerically positive definite.
    pub fn factor_scaled_hessian(
        &self,
        cdf: &SVector<f64, MAX_ROWS>,
        l: &mut SMatrix<f64, MAX_ROWS, MAX_ROWS>,
        w: &mut SVector<f64, MAX_ROWS>,
    ) -> bool {
        let m = self.m;
        for e in 0..m {
            w[e] = (cdf[e].max(1e-300) / (self.kappa * self.c[e])).sqrt();
        }
        for j in 0..m {
            let (aj, cj) = (self.a[(j, j)], self.c[j]);
            l[(j, j)] = 1.0 + cdf[j] * ((1.0 + REGULARISATION) * aj - cj) / (self.kappa * cj);
            for i in j + 1..m {
                l[(i, j)] = w[i] * self.a[(i, j)] * w[j];
            }
        }
        cholesky_leading(l, m)
    }

    /// Solve the smoothed complementarity problem from the uncoupled guess `x = -b`.
    pub fn solve(&self) -> Solution {
        let m = self.m;
        let mut x = SVector::<f64, MAX_ROWS>::zeros();
        for e in 0..m {
            x[e] = -self.b[e];
        }
        let mut cur = self.eval(&x);
        let mut iterations = 0;
        let mut l = SMatrix::<f64, MAX_ROWS, MAX_ROWS>::zeros();
        let mut w = SVector::<f64, MAX_ROWS>::zeros();
        let step_cap = 10.0 * (self.sigma + self.b.amax());
        while cur.fmax > TOLERANCE && iterations < MAX_ITER {
            iterations += 1;
            if !self.factor_scaled_hessian(&cur.cdf, &mut l, &mut w) {
                break;
            }
            let wf = w.component_mul(&cur.f);
            let mut y = wf;
            solve_leading(&l, m, y.as_mut_slice());
            let mut dx = SVector::<f64, MAX_ROWS>::zeros();
            for e in 0..m {
                dx[e] = -y[e] / w[e];
            }
            let slope = -wf.dot(&y);
            // Near the hard limit K can be close to singular and the Newton step huge: start
            // the line search at a step no longer than the problem's velocity scale.
            let dmax = dx.amax();
            let mut alpha = if dmax > step_cap { step_cap / dmax } else { 1.0 };
            let mut accepted = false;
            for _ in 0..60 {
                let xn = x + dx * alpha;
                let next = self.eval(&xn);
                if next.g.is_finite()
                    && (next.g <= cur.g + 1e-4 * alpha * slope
                        || next.fmax < 0.5 * cur.fmax
                        || (cur.fmax < 1e-8 && next.fmax < cur.fmax))
                {
                    x = xn;
                    cur = next;
                    accepted = true;
                    break;
                }
                alpha *= 0.5;
            }
            if !accepted {
                break;
            }
        }
        Solution {
            s: cur.s,
            x,
            cdf: cur.cdf,
            iterations,
            residual: cur.fmax,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::rngs::StdRng;
    use rand::{RngExt, SeedableRng};

    #[test]
    fn ramp_derivatives_and_limit() {
        for sigma in [0.1, 1.0, 3.0] {
            for x in [-3.0, -0.4, 0.0, 0.7, 2.5] {
                let h = 1e-6;
                let ds = (smooth_ramp(x + h, sigma) - smooth_ramp(x - h, sigma)) / (2.0 * h);
                assert!((ds - normal_cdf(x / sigma)).abs() < 1e-8);
                let dp =
                    (smooth_ramp_integral(x + h, sigma) - smooth_ramp_integral(x - h, sigma)) / (2.0 * h);
                assert!((dp - smooth_ramp(x, sigma)).abs() < 1e-8);
                // S(x) >= max(0, x), and it is the Gaussian average of the ramp (quadrature).
                assert!(smooth_ramp(x, sigma) >= x.max(0.0));
                let n = 20_000;
                let mut avg = 0.0;
                for k in 0..n {
                    let e = -10.0 + 20.0 * (k as f64 + 0.5) / n as f64;
                    avg += (x + sigma * e).max(0.0) * normal_pdf(e) * (20.0 / n as f64);
                }
                assert!(
                    (avg - smooth_ramp(x, sigma)).abs() < 1e-6,
                    "{avg} vs {}",
                    smooth_ramp(x, sigma)
                );
            }
        }
        for x in [-1.0, -0.1, 0.1, 1.0] {
            assert!((smooth_ramp(x, 1e-4) - x.max(0.0)).abs() < 1e-12);
        }
        // Both branches agree where they meet, and the far tail stays positive.
        let (a, b) = (smooth_ramp(-12.0 + 1e-13, 1.0), smooth_ramp(-12.0 - 1e-13, 1.0));
        assert!((a - b).abs() < 1e-10 * a, "{a} vs {b}");
        let mut prev = smooth_ramp(-12.0, 1.0);
        for k in 1..60 {
            let v = smooth_ramp(-12.0 - 0.5 * k as f64, 1.0);
            assert!(v >= 0.0 && v <= prev);
            prev = v;
        }
    }

    fn random_problem(rng: &mut StdRng, m: usize, sigma: f64) -> Problem {
        let mut j = SMatrix::<f64, MAX_ROWS, 5>::zeros();
        for v in j.iter_mut() {
            *v = rng.random_range(-1.0..1.0);
        }
        let mut a = SMatrix::<f64, MAX_ROWS, MAX_ROWS>::identity();
        let jj = j * j.transpose();
        for r in 0..m {
            for c in 0..m {
                a[(r, c)] = jj[(r, c)] + if r == c { 0.3 } else { 0.0 };
            }
        }
        let mut b = SVector::<f64, MAX_ROWS>::zeros();
        let mut c = SVector::<f64, MAX_ROWS>::zeros();
        for e in 0..m {
            b[e] = rng.random_range(-2.0..1.0);
        }
        for e in (0..m).step_by(2) {
            let ce = 0.5 * (a[(e, e)] + a[(e + 1, e + 1)]);
            c[e] = ce;
            c[e + 1] = ce;
        }
        Problem {
            m,
            a,
            b,
            c,
            sigma,
            kappa: 1.0,
        }
    }

    /// Minimise `G` one coordinate at a time (bisection on the monotone row equation): an
    /// independent, slow route to the unique minimiser.
    fn coordinate_descent(p: &Problem) -> SVector<f64, MAX_ROWS> {
        let m = p.m;
        let mut s = SVector::<f64, MAX_ROWS>::zeros();
        for _ in 0..3000 {
            let before = s;
            for e in 0..m {
                let mut rest = p.b[e];
                for j in 0..m {
                    if j != e {
                        rest += p.a[(e, j)] * s[j];
                    }
                }
                // F(x) = rest + (a(1+eps) - c) S(x)/c + x, increasing in x.
                let k = (p.a[(e, e)] * (1.0 + REGULARISATION) - p.c[e]) / p.c[e];
                let f = |x: f64| rest + k * smooth_ramp(x, p.sigma) + x;
                let (mut lo, mut hi) = (-100.0, 100.0);
                for _ in 0..200 {
                    let mid = 0.5 * (lo + hi);
                    if f(mid) > 0.0 {
                        hi = mid;
                    } else {
                        lo = mid;
                    }
                }
                s[e] = smooth_ramp(0.5 * (lo + hi), p.sigma) / p.c[e];
            }
            if (s - before).amax() < 1e-15 {
                break;
            }
        }
        s
    }

    #[test]
    fn newton_finds_the_unique_minimiser() {
        let mut rng = StdRng::seed_from_u64(5);
        for trial in 0..20 {
            let m = 2 * (1 + trial % 6);
            let sigma = [1.0, 0.3, 0.05][trial % 3];
            let p = random_problem(&mut rng, m, sigma);
            let sol = p.solve();
            assert!(
                sol.residual <= TOLERANCE,
                "trial {trial}: residual {}",
                sol.residual
            );
            let cd = coordinate_descent(&p);
            for e in 0..m {
                assert!(sol.s[e] >= 0.0);
                assert!(
                    (sol.s[e] - cd[e]).abs() < 1e-7 * (1.0 + cd[e].abs()),
                    "trial {trial} row {e}"
                );
            }
        }
    }

    #[test]
    fn single_row_is_the_expected_lcp_solution() {
        // One row pair, uncoupled, with c = a: s = E[max(0, -(b + sigma eps))] / a.
        for (a, b, sigma) in [(0.5, -0.3, 1.0), (2.0, 0.4, 0.5), (1.0, -2.0, 0.1)] {
            let mut p = Problem {
                m: 2,
                a: SMatrix::identity(),
                b: SVector::zeros(),
                c: SVector::zeros(),
                sigma,
                kappa: 1.0,
            };
            for e in 0..2 {
                p.a[(e, e)] = a;
                p.b[e] = b;
                p.c[e] = a * (1.0 + REGULARISATION);
            }
            let sol = p.solve();
            let expected = smooth_ramp(-b, sigma) / (a * (1.0 + REGULARISATION));
            assert!((sol.s[0] - expected).abs() < 1e-12 && (sol.s[1] - expected).abs() < 1e-12);
        }
    }

    /// Projected Gauss-Seidel on the hard LCP `w = A s + b >= 0 _|_ s >= 0`.
    fn hard_lcp(p: &Problem) -> SVector<f64, MAX_ROWS> {
        let mut s = SVector::<f64, MAX_ROWS>::zeros();
        for _ in 0..20_000 {
            let before = s;
            for e in 0..p.m {
                let mut r = p.b[e];
                for j in 0..p.m {
                    if j != e {
                        r += p.a[(e, j)] * s[j];
                    }
                }
                s[e] = (-r / p.a[(e, e)]).max(0.0);
            }
            if (s - before).amax() < 1e-16 {
                break;
            }
        }
        s
    }

    #[test]
    fn vanishing_sigma_gives_the_hard_lcp_solution() {
        let mut rng = StdRng::seed_from_u64(9);
        for _ in 0..10 {
            let base = random_problem(&mut rng, 6, 1.0);
            let hard = hard_lcp(&base);
            let mut prev = f64::INFINITY;
            for sigma in [0.3, 0.03, 0.003, 3e-4] {
                let p = Problem { sigma, ..base };
                let sol = p.solve();
                let err = (0..p.m).map(|e| (sol.s[e] - hard[e]).abs()).fold(0.0, f64::max);
                assert!(err < prev || err < 1e-6, "sigma {sigma}: {err} after {prev}");
                prev = err;
            }
            assert!(prev < 1e-3, "distance to the hard solution {prev}");
        }
    }
}
