//! The two-dimensional benchmark of §VII-A (Fig. 3): a weakly driven pendulum whose running
//! cost rewards staying on the unit ring of the phase plane, so that its optimal average-cost
//! behaviour is a limit cycle.
//!
//! The paper adopts "a variant" of a problem from Todorov's ADPRL 2009 paper without stating
//! it; this module defines the variant used here exactly. With state `x = (x1, x2)` (position,
//! velocity), scalar control `u` and time step `h` (explicit Euler):
//!
//! ```text
//! x1' = x1 + h x2
//! x2' = x2 + h (u - k sin x1)
//! l(x, u) = h [ w (x1^2 + x2^2 - 1)^2 + (r/2) u^2 ]
//! ```
//!
//! with `w = r = 1`, `k = 0.5`, `h = 0.055`, on the state box `[-3, 3]^2` with controls in
//! `[-3, 3]`.
//!
//! Why the restoring force: for the plain double integrator (`k = 0`) the states `(+-1, 0)`
//! are equilibria on the ring, so resting there costs nothing and the optimal average-cost
//! behaviour is not a cycle. With `k = 0.5` every equilibrium `(x1, 0)` needs `u = k sin x1`
//! and costs at least `0.087` per unit time, while the best cycle costs `0.0247` per unit
//! time, so the optimum is a cycle. At `h = 0.055` the best closed trajectory of the
//! discrete-time problem has exactly 150 steps (period 8.25 s; see [`periodic_optimum`] and
//! docs/point2d.md for the scan over `N` that established it).
//!
//! The state box and control bounds are not part of `f` or `l`: they define the domain of the
//! ground-truth MDP ([`crate::mdp`]) and of the policy maps.

use ihmpc::error::{Error, Result};
use ihmpc::model::Const;
use ihmpc::model::{Contraction, CostQuadratic, Dynamics, Linearization, Matrix, RunningCost, Vector};
use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

/// The default time step: the one at which the optimal cycle for `w = r = 1` has 150 steps.
pub const DEFAULT_TIME_STEP: f64 = 0.055;

/// The period, in steps, of the optimal cycle at the default parameters (paper §VII-A).
pub const DEFAULT_PERIOD_STEPS: usize = 150;

/// The 2D problem of §VII-A: parameters of the dynamics, the cost and the domain.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Point2d {
    /// Weight `w` of the ring term `(x1^2 + x2^2 - 1)^2`.
    pub w: f64,
    /// Weight `r` of the control term `(r/2) u^2`.
    pub r: f64,
    /// Stiffness `k` of the pendulum restoring force `-k sin(x1)`; `k = 0` gives the plain
    /// double integrator.
    pub k: f64,
    /// Time step `h` (s).
    pub h: f64,
    /// Lower corner of the state box `(x1, x2)`.
    pub x_min: [f64; 2],
    /// Upper corner of the state box `(x1, x2)`.
    pub x_max: [f64; 2],
    /// Lower control bound.
    pub u_min: f64,
    /// Upper control bound.
    pub u_max: f64,
}

impl Default for Point2d {
    fn default() -> Self {
        Point2d {
            w: 1.0,
            r: 1.0,
            k: 0.5,
            h: DEFAULT_TIME_STEP,
            x_min: [-3.0, -3.0],
            x_max: [3.0, 3.0],
            u_min: -3.0,
            u_max: 3.0,
        }
    }
}

fn finite_positive(field: &str, v: f64) -> Result<()> {
    if !v.is_finite() {
        return Err(Error::invalid(field, format!("must be finite, got {v}")));
    }
    if v <= 0.0 {
        return Err(Error::invalid(field, format!("must be positive, got {v}")));
    }
    Ok(())
}

impl Point2d {
    /// Check every parameter; the error names the offending field.
    pub fn validate(&self) -> Result<()> {
        finite_positive("w", self.w)?;
        finite_positive("r", self.r)?;
        finite_positive("h", self.h)?;
        if !self.k.is_finite() || self.k < 0.0 {
            return Err(Error::invalid(
                "k",
                format!("must be finite and non-negative, got {}", self.k),
            ));
        }
        for (k, name) in ["x1", "x2"].iter().enumerate() {
            let (lo, hi) = (self.x_min[k], self.x_max[k]);
            if !lo.is_finite() || !hi.is_finite() {
                return Err(Error::invalid(
                    format!("{name}_bounds"),
                    format!("must be finite, got [{lo}, {hi}]"),
                ));
            }
            if lo >= hi {
                return Err(Error::invalid(
                    format!("{name}_bounds"),
                    format!("lower bound {lo} must be below upper bound {hi}"),
                ));
            }
        }
        if !self.u_min.is_finite() || !self.u_max.is_finite() {
            return Err(Error::invalid(
                "u_bounds",
                format!("must be finite, got [{}, {}]", self.u_min, self.u_max),
            ));
        }
        if self.u_min >= self.u_max {
            return Err(Error::invalid(
                "u_bounds",
                format!(
                    "lower bound {} must be below upper bound {}",
                    self.u_min, self.u_max
                ),
            ));
        }
        Ok(())
    }

    /// The state cost rate `q(x) = w (x1^2 + x2^2 - 1)^2` (per unit time).
    #[inline]
    pub fn state_cost_rate(&self, x: &Vector<2>) -> f64 {
        let s = x[0] * x[0] + x[1] * x[1] - 1.0;
        self.w * s * s
    }

    /// Width of the control range, `u_max - u_min`.
    pub fn control_range(&self) -> f64 {
        self.u_max - self.u_min
    }
}

impl Dynamics<Const<2>, Const<1>> for Point2d {
    #[inline]
    fn step(&self, x: &Vector<2>, u: &Vector<1>) -> Vector<2> {
        Vector::<2>::new(x[0] + self.h * x[1], x[1] + self.h * (u[0] - self.k * x[0].sin()))
    }

    fn linearize(&self, x: &Vector<2>, u: &Vector<1>) -> Linearization<Const<2>, Const<1>> {
        Linearization {
            next: self.step(x, u),
            fx: Matrix::<2, 2>::new(1.0, self.h, -self.h * self.k * x[0].cos(), 1.0),
            fu: Matrix::<2, 1>::new(0.0, self.h),
        }
    }

    fn contract_hessian(
        &self,
        x: &Vector<2>,
        _u: &Vector<1>,
        w: &Vector<2>,
    ) -> Contraction<Const<2>, Const<1>> {
        // Only d^2 f2 / dx1^2 = h k sin(x1) is non-zero.
        let mut c = Contraction::zeros();
        c.xx[(0, 0)] = w[1] * self.h * self.k * x[0].sin();
        c
    }
}

impl RunningCost<Const<2>, Const<1>> for Point2d {
    #[inline]
    fn cost(&self, x: &Vector<2>, u: &Vector<1>) -> f64 {
        self.h * (self.state_cost_rate(x) + 0.5 * self.r * u[0] * u[0])
    }

    fn quadratize(&self, x: &Vector<2>, u: &Vector<1>) -> CostQuadratic<Const<2>, Const<1>> {
        // l = h w s^2 + h r u^2 / 2 with s = |x|^2 - 1, grad s = 2x, hess s = 2I.
        let s = x[0] * x[0] + x[1] * x[1] - 1.0;
        let hw = self.h * self.w;
        CostQuadratic {
            l: self.cost(x, u),
            lx: x * (4.0 * hw * s),
            lu: Vector::<1>::new(self.h * self.r * u[0]),
            lxx: (x * x.transpose()) * (8.0 * hw) + Matrix::<2, 2>::identity() * (4.0 * hw * s),
            luu: Matrix::<1, 1>::new(self.h * self.r),
            lux: Matrix::<1, 2>::zeros(),
        }
    }
}

/// An optimal `N`-step cycle of the discrete-time problem, from [`periodic_optimum`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PeriodicOptimum {
    /// Number of steps `N`.
    pub period_steps: usize,
    /// The states `x(1..N)`; `x(N+1) = x(1)`.
    pub states: Vec<Vector<2>>,
    /// The controls `u(1..N)`, with `f(x(i), u(i)) = x(i+1)` exactly.
    pub controls: Vec<f64>,
    /// Average cost per step `c = (1/N) sum_i l(x(i), u(i))` (§VI-A).
    pub average_cost: f64,
    /// Gradient norm at the returned point (infinity norm, in positions).
    pub gradient_norm: f64,
    /// Newton iterations used.
    pub iterations: usize,
}

/// The best closed `N`-step trajectory of the problem, found by damped Newton on the
/// positions alone.
///
/// For this system a closed trajectory is fixed by its positions `p(i) = x1(i)`: the
/// dynamics give `x2(i) = (p(i+1) - p(i)) / h` and `u(i) = (x2(i+1) - x2(i)) / h + k sin p(i)`,
/// so the
/// §III-B problem (minimise the cycle's cost subject to `x(i+1) = f(x(i), u(i))` around the
/// ring) becomes an unconstrained problem in `N` variables, solved here to a gradient norm of
/// `1e-9`. This reduced form is specific to this system; it serves to choose the
/// time step (by comparing `N`) and as an independent check of the general cycle optimiser.
///
/// The start is the circle-like orbit `x1 = 1.1 cos(2 pi i / N)`, travelled in the direction
/// the dynamics allow (clockwise in the `(x1, x2)` plane). The result is a local optimum.
pub fn periodic_optimum(problem: &Point2d, n: usize) -> Result<PeriodicOptimum> {
    problem.validate()?;
    if n < 8 {
        return Err(Error::invalid(
            "period_steps",
            format!("must be at least 8, got {n}"),
        ));
    }
    let h = problem.h;
    let (w, r, kk) = (problem.w, problem.r, problem.k);
    let mut p = DVector::<f64>::from_fn(n, |i, _| {
        1.1 * (2.0 * std::f64::consts::PI * i as f64 / n as f64).cos()
    });
    let objective = |p: &DVector<f64>| -> f64 {
        let mut total = 0.0;
        for i in 0..n {
            let (a, b, c) = (p[i], p[(i + 1) % n], p[(i + 2) % n]);
            let d = (b - a) / h;
            let s = a * a + d * d - 1.0;
            let u = (c - 2.0 * b + a) / (h * h) + kk * a.sin();
            total += h * (w * s * s + 0.5 * r * u * u);
        }
        total
    };
    let mut grad = DVector::<f64>::zeros(n);
    let mut hess = DMatrix::<f64>::zeros(n, n);
    let mut mu = 1e-6;
    let mut iterations = 0;
    let mut fval = objective(&p);
    let mut gnorm = f64::INFINITY;
    for it in 0..200 {
        iterations = it + 1;
        grad.fill(0.0);
        hess.fill(0.0);
        for i in 0..n {
            let (i1, i2) = ((i + 1) % n, (i + 2) % n);
            let (a, b, c) = (p[i], p[i1], p[i2]);
            let d = (b - a) / h;
            let s = a * a + d * d - 1.0;
            // Ring term h w s^2 over (a, b).
            let ds = [2.0 * a - 2.0 * d / h, 2.0 * d / h];
            let dds = [
                [2.0 + 2.0 / (h * h), -2.0 / (h * h)],
                [-2.0 / (h * h), 2.0 / (h * h)],
            ];
            let idx = [i, i1];
            for j in 0..2 {
                grad[idx[j]] += 2.0 * h * w * s * ds[j];
                for k in 0..2 {
                    hess[(idx[j], idx[k])] += 2.0 * h * w * (ds[j] * ds[k] + s * dds[j][k]);
                }
            }
            // Control term h r u^2 / 2 over (a, b, c).
            // u = (c - 2b + a) / h^2 + k sin(a).
            let du = [1.0 / (h * h) + kk * a.cos(), -2.0 / (h * h), 1.0 / (h * h)];
            let u = (c - 2.0 * b + a) / (h * h) + kk * a.sin();
            let idx = [i, i1, i2];
            for j in 0..3 {
                grad[idx[j]] += h * r * u * du[j];
                for k in 0..3 {
                    hess[(idx[j], idx[k])] += h * r * du[j] * du[k];
                }
            }
            hess[(i, i)] -= h * r * u * kk * a.sin();
        }
        gnorm = grad.amax();
        if gnorm < 1e-9 {
            break;
        }
        // Levenberg-Marquardt damping keeps the step a descent step; the phase of the cycle
        // is a flat direction, which the damping also regularises.
        let mut accepted = false;
        for _ in 0..60 {
            let mut m = hess.clone();
            for j in 0..n {
                m[(j, j)] += mu;
            }
            if let Some(ch) = m.cholesky() {
                let step = ch.solve(&grad);
                let trial = &p - &step;
                let ft = objective(&trial);
                if ft.is_finite() && ft <= fval {
                    p = trial;
                    fval = ft;
                    mu = (mu * 0.3).max(1e-12);
                    accepted = true;
                    break;
                }
            }
            mu *= 10.0;
        }
        if !accepted {
            break;
        }
    }
    if !fval.is_finite() {
        return Err(Error::NonFinite("periodic_optimum objective".into()));
    }
    let states: Vec<Vector<2>> = (0..n)
        .map(|i| Vector::<2>::new(p[i], (p[(i + 1) % n] - p[i]) / h))
        .collect();
    let controls: Vec<f64> = (0..n)
        .map(|i| (states[(i + 1) % n][1] - states[i][1]) / h + kk * states[i][0].sin())
        .collect();
    Ok(PeriodicOptimum {
        period_steps: n,
        states,
        controls,
        average_cost: fval / n as f64,
        gradient_norm: gnorm,
        iterations,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn validate_names_the_field() {
        let bad = Point2d {
            h: -0.1,
            ..Point2d::default()
        };
        assert!(bad.validate().unwrap_err().to_string().contains("`h`"));
        let bad = Point2d {
            w: f64::NAN,
            ..Point2d::default()
        };
        assert!(bad.validate().unwrap_err().to_string().contains("`w`"));
        let bad = Point2d {
            u_min: 1.0,
            u_max: 1.0,
            ..Point2d::default()
        };
        assert!(bad.validate().unwrap_err().to_string().contains("`u_bounds`"));
        let bad = Point2d {
            x_min: [-3.0, 4.0],
            ..Point2d::default()
        };
        assert!(bad.validate().unwrap_err().to_string().contains("`x2_bounds`"));
        assert!(Point2d::default().validate().is_ok());
    }

    #[test]
    fn periodic_optimum_is_a_closed_trajectory() {
        let p = Point2d::default();
        let opt = periodic_optimum(&p, 150).unwrap();
        assert!(opt.gradient_norm < 1e-9, "gradient {}", opt.gradient_norm);
        let mut total = 0.0;
        for i in 0..150 {
            let x = opt.states[i];
            let u = Vector::<1>::new(opt.controls[i]);
            let next = p.step(&x, &u);
            assert!((next - opt.states[(i + 1) % 150]).amax() < 1e-12);
            total += p.cost(&x, &u);
        }
        assert!((total / 150.0 - opt.average_cost).abs() < 1e-14);
    }
}
