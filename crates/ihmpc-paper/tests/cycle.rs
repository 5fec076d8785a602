//! Limit-cycle optimisation (§III-B) on small systems with independently known answers.

use ihmpc::cycle::{
    self, Closure, ControlDerivative, CycleOptions, InverseDynamicsOptions, LimitCycle, Ring, StopReason,
    invdyn, penalty_objective,
};
use ihmpc::model::Const;
use ihmpc::model::{Dynamics, RunningCost, Vector, fd};
use nalgebra::{DMatrix, DVector};
use rand::{RngExt, SeedableRng, rngs::StdRng};
use systems::{DampedRotation, DoubleIntegrator, NonlinearPendulum, Skewed, Walker, ellipse};

/// The 2D ring problem: period ~ 8.9 (the best ellipse, w = r = 1) in 150 steps.
fn ring_problem() -> DoubleIntegrator {
    DoubleIntegrator {
        h: 8.9 / 150.0,
        w: 1.0,
        r: 1.0,
    }
}

/// Independent solution of the 2D ring problem: the exactly feasible rings are parametrised
/// by their positions alone, so minimise `feasible_average_cost(x1)` over `x1` by dense Newton
/// with central-difference derivatives (no inverse dynamics, no penalty, no block solver).
fn feasible_newton(p: &DoubleIntegrator, x1: &mut [f64]) -> f64 {
    let n = x1.len();
    let f = |v: &[f64]| p.feasible_average_cost(v);
    let eps = 1e-4;
    for _ in 0..30 {
        let mut g = DVector::<f64>::zeros(n);
        let mut hm = DMatrix::<f64>::zeros(n, n);
        let f0 = f(x1);
        let mut v = x1.to_vec();
        for i in 0..n {
            v[i] = x1[i] + eps;
            let fp = f(&v);
            v[i] = x1[i] - eps;
            let fm = f(&v);
            v[i] = x1[i];
            g[i] = (fp - fm) / (2.0 * eps);
            hm[(i, i)] = (fp - 2.0 * f0 + fm) / (eps * eps);
            // The cost couples positions at most two apart (u uses x1(i..i+2)), so the Hessian
            // is cyclically banded: differentiate only neighbours within distance 3.
            for d in 1..=3 {
                let j = (i + d) % n;
                let mut e = |si: f64, sj: f64| {
                    v[i] = x1[i] + si * eps;
                    v[j] = x1[j] + sj * eps;
                    let r = f(&v);
                    v[i] = x1[i];
                    v[j] = x1[j];
                    r
                };
                let hij = (e(1.0, 1.0) - e(1.0, -1.0) - e(-1.0, 1.0) + e(-1.0, -1.0)) / (4.0 * eps * eps);
                hm[(i, j)] = hij;
                hm[(j, i)] = hij;
            }
        }
        // Damped Newton (the rotation of the ring along itself is a near-null direction).
        for i in 0..n {
            hm[(i, i)] += 1e-9;
        }
        let step = hm.lu().solve(&(-&g)).expect("Newton system");
        let mut t = 1.0;
        while f(&x1
            .iter()
            .zip(step.iter())
            .map(|(a, b)| a + t * b)
            .collect::<Vec<_>>())
            > f0
            && t > 1e-6
        {
            t *= 0.5;
        }
        for (a, b) in x1.iter_mut().zip(step.iter()) {
            *a += t * b;
        }
        if g.amax() < 1e-13 {
            break;
        }
    }
    f(x1)
}

#[test]
fn ring_problem_closes_and_matches_an_independent_optimum() {
    let p = ring_problem();
    let n = 150;
    let init = Ring::periodic(ellipse(n, 1.3, 0.9));
    let opts = CycleOptions::<Const<2>, Const<1>>::default();
    let (cyc, rep) = cycle::optimize(&p, &p, &init, &opts).unwrap();
    assert_eq!(cyc.len(), n);
    // Closure: the penalty minimiser has 2 lambda psi ~ -(cost gradient), so |psi| = O(|l_x| /
    // lambda): with the cost gradient O(h) ~ 0.05 and lambda up to 1e8 the residual falls
    // below the continuation's tolerance of 1e-9 (state units).
    assert!(
        cyc.max_dynamics_residual <= opts.residual_tolerance,
        "residual {} after {:?}",
        cyc.max_dynamics_residual,
        rep.stop
    );
    assert_eq!(rep.stop, StopReason::ResidualTolerance);
    // The penalty law |psi| ~ 1/lambda: between the last stages the residual falls about as
    // fast as lambda grows.
    let s = &rep.stages;
    let k = s.len() - 1;
    let ratio = s[k - 1].max_dynamics_residual / s[k].max_dynamics_residual;
    let growth = s[k].lambda / s[k - 1].lambda;
    assert!(
        ratio > 0.5 * growth && ratio < 2.0 * growth,
        "ratio {ratio} vs {growth}"
    );

    // Independent optimum over exactly feasible rings, started from the optimised ring.
    let mut x1: Vec<f64> = cyc.states.iter().map(|x| x[0]).collect();
    let c_ref = feasible_newton(&p, &mut x1);
    let rel = (cyc.average_cost - c_ref).abs() / c_ref;
    assert!(
        rel < 1e-6,
        "average cost {} vs independent {c_ref}",
        cyc.average_cost
    );
    // And the independent optimum is the same ring.
    let dx = x1
        .iter()
        .zip(&cyc.states)
        .map(|(a, x)| (a - x[0]).abs())
        .fold(0.0, f64::max);
    assert!(dx < 1e-4, "positions differ by {dx}");

    // Every feasible ellipse of the same period costs at least as much.
    let best_ellipse = (0..200)
        .map(|k| p.feasible_average_cost(&DoubleIntegrator::ellipse_positions(n, 0.9 + 0.002 * k as f64)))
        .fold(f64::INFINITY, f64::min);
    assert!(cyc.average_cost <= best_ellipse + 1e-12);
    // Controls are the inverse dynamics of the ring.
    for i in 0..n {
        let expect = (cyc.successor(i)[1] - cyc.states[i][1]) / p.h;
        assert!((cyc.controls[i][0] - expect).abs() < 1e-6);
        assert!((cyc.costs[i] - p.cost(&cyc.states[i], &cyc.controls[i])).abs() < 1e-15);
    }
}

#[test]
fn damped_rotation_finds_the_analytic_circle() {
    let n = 40;
    let p = DampedRotation {
        h: 0.1,
        rho: 0.95,
        alpha: std::f64::consts::TAU / n as f64,
        w: 1.0,
        r: 1.0,
    };
    let a = p.radius();
    // Start from an off-centre ellipse.
    let states: Vec<Vector<2>> = (0..n)
        .map(|i| {
            let t = p.alpha * i as f64;
            Vector::<2>::new(0.1 + 1.2 * t.cos(), 0.8 * t.sin())
        })
        .collect();
    let opts = CycleOptions::<Const<2>, Const<2>>::default();
    let (cyc, rep) = cycle::optimize(&p, &p, &Ring::periodic(states), &opts).unwrap();
    assert!(
        rep.stages.iter().all(|s| s.stop != StopReason::MaxIterations),
        "{rep:?}"
    );
    let c_exact = p.circle_cost(a);
    assert!(
        (cyc.average_cost - c_exact).abs() < 1e-9 * c_exact,
        "average cost {} vs analytic {c_exact}",
        cyc.average_cost
    );
    for x in &cyc.states {
        assert!((x.norm() - a).abs() < 1e-6, "radius {} vs {a}", x.norm());
    }
    // Fully actuated: the inverse dynamics is exact, the residual vanishes to rounding.
    assert!(cyc.max_dynamics_residual < 1e-12);
}

/// The largest difference between the penalty objective's gradient and central differences
/// of the objective, over every ring coordinate and the free shift coordinates, with the
/// gradient's scale.
fn gradient_error<D, C>(
    d: &D,
    c: &C,
    ring: &Ring<Const<2>>,
    lambda: f64,
    opts: &CycleOptions<Const<2>, Const<1>>,
    free: &[usize],
) -> (f64, f64)
where
    D: Dynamics<Const<2>, Const<1>>,
    C: RunningCost<Const<2>, Const<1>>,
{
    let ev = penalty_objective(d, c, ring, lambda, opts).unwrap();
    let f = |r: &Ring<Const<2>>| penalty_objective(d, c, r, lambda, opts).unwrap().objective;
    let scale = ev.gradient.iter().map(|g| g.amax()).fold(0.0, f64::max);
    assert!(scale > 1e-3, "a degenerate test point");
    let hstep = 1e-6;
    let mut worst = 0.0f64;
    for i in 0..ring.len() {
        for j in 0..2 {
            let mut rp = ring.clone();
            rp.states[i][j] += hstep;
            let mut rm = ring.clone();
            rm.states[i][j] -= hstep;
            let fd = (f(&rp) - f(&rm)) / (2.0 * hstep);
            worst = worst.max((fd - ev.gradient[i][j]).abs());
        }
    }
    for &j in free {
        let mut rp = ring.clone();
        rp.shift[j] += hstep;
        let mut rm = ring.clone();
        rm.shift[j] -= hstep;
        let fd = (f(&rp) - f(&rm)) / (2.0 * hstep);
        worst = worst.max((fd - ev.shift_gradient[j]).abs());
    }
    (worst, scale)
}

fn assert_gradient<D, C>(
    d: &D,
    c: &C,
    ring: &Ring<Const<2>>,
    lambda: f64,
    opts: &CycleOptions<Const<2>, Const<1>>,
    free: &[usize],
) where
    D: Dynamics<Const<2>, Const<1>>,
    C: RunningCost<Const<2>, Const<1>>,
{
    let (worst, scale) = gradient_error(d, c, ring, lambda, opts, free);
    // Central differences with step 1e-6: truncation O(1e-12), rounding O(1e-16 |f| / 1e-6).
    assert!(worst < 1e-7 * scale, "gradient error {worst} (scale {scale})");
}

#[test]
fn penalty_gradient_matches_central_differences() {
    let mut rng = StdRng::seed_from_u64(7);
    let mut jitter = |v: Vec<Vector<2>>| -> Vec<Vector<2>> {
        v.into_iter()
            .map(|x| x + Vector::<2>::new(rng.random_range(-0.05..0.05), rng.random_range(-0.05..0.05)))
            .collect()
    };
    let tight = InverseDynamicsOptions {
        tolerance: 1e-15,
        max_iterations: 100,
        ..Default::default()
    };
    // Linear dynamics: the Gauss-Newton control derivative is exact.
    let di = DoubleIntegrator {
        h: 0.1,
        w: 1.0,
        r: 1.0,
    };
    let opts = CycleOptions {
        inverse_dynamics: tight.clone(),
        ..CycleOptions::default()
    };
    let ring = Ring::periodic(jitter(ellipse(12, 1.1, 0.8)));
    assert_gradient(&di, &di, &ring, 3.0, &opts, &[]);
    // Weighted residuals.
    let weighted = CycleOptions {
        inverse_dynamics: InverseDynamicsOptions {
            weights: Vector::<2>::new(10.0, 1.0),
            ..tight.clone()
        },
        ..CycleOptions::default()
    };
    assert_gradient(&di, &di, &ring, 3.0, &weighted, &[]);
    // Nonlinear in u, control direction turning with u and x, large residuals: the exact
    // (implicit function theorem) control derivative, with Newton inverse dynamics.
    let sk = Skewed { h: 0.2 };
    let exact = CycleOptions {
        control_derivative: ControlDerivative::Exact,
        inverse_dynamics: InverseDynamicsOptions {
            second_order: true,
            ..tight
        },
        ..CycleOptions::default()
    };
    let ring = Ring::periodic(jitter(ellipse(10, 1.0, 0.8)));
    assert_gradient(&sk, &sk, &ring, 2.0, &exact, &[]);
    // The Gauss-Newton derivative is visibly wrong there: the check above can fail.
    let gn = CycleOptions {
        control_derivative: ControlDerivative::GaussNewton,
        ..exact.clone()
    };
    let (worst, scale) = gradient_error(&sk, &sk, &ring, 2.0, &gn, &[]);
    assert!(worst > 1e-2 * scale, "Gauss-Newton error {worst} (scale {scale})");
    // A nonlinear pendulum with a free-form ring.
    let pend = NonlinearPendulum {
        h: 0.05,
        b: 0.3,
        k: 2.0,
    };
    let ring = Ring::periodic(jitter(ellipse(10, 0.6, 1.0)));
    assert_gradient(&pend, &pend, &ring, 2.0, &exact, &[]);
    // Free translation shift.
    let walker = Walker { h: 0.05, b: 2.0 };
    let states: Vec<Vector<2>> = (0..8).map(|i| Vector::<2>::new(0.04 * i as f64, 0.9)).collect();
    let ring = Ring::with_shift(jitter(states), Vector::<2>::new(0.3, 0.0));
    let free = CycleOptions {
        closure: Closure::Free(vec![0]),
        ..opts.clone()
    };
    assert_gradient(&walker, &walker, &ring, 5.0, &free, &[0]);
}

#[test]
fn test_models_have_exact_derivatives() {
    // The analytic Jacobians and second-order terms of the test models against central
    // differences (the derivative checks above rely on them).
    let mut rng = StdRng::seed_from_u64(11);
    let pend = NonlinearPendulum {
        h: 0.05,
        b: 0.3,
        k: 2.0,
    };
    let sk = Skewed { h: 0.2 };
    for _ in 0..20 {
        let x = Vector::<2>::new(rng.random_range(-2.0..2.0), rng.random_range(-2.0..2.0));
        let u = Vector::<1>::new(rng.random_range(-2.0..2.0));
        let w = Vector::<2>::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0));
        for (a, b, ca, cb) in [
            (
                pend.linearize(&x, &u),
                fd::jacobians(&pend, &x, &u),
                pend.contract_hessian(&x, &u, &w),
                fd::contract_hessian(&pend, &x, &u, &w),
            ),
            (
                sk.linearize(&x, &u),
                fd::jacobians(&sk, &x, &u),
                sk.contract_hessian(&x, &u, &w),
                fd::contract_hessian(&sk, &x, &u, &w),
            ),
        ] {
            assert!((a.fx - b.fx).amax() < 1e-8 && (a.fu - b.fu).amax() < 1e-8);
            assert!((ca.uu - cb.uu).amax() < 1e-6 && (ca.ux - cb.ux).amax() < 1e-6);
            assert!((ca.xx - cb.xx).amax() < 1e-6);
        }
    }
}

#[test]
fn translation_closure_moves_at_the_optimal_speed() {
    let n = 40;
    let w = Walker { h: 0.02, b: 5.0 };
    let states: Vec<Vector<2>> = (0..n)
        .map(|i| Vector::<2>::new(0.01 * i as f64, 0.5 + 0.1 * (i as f64).sin()))
        .collect();
    // Free shift: constant speed v* minimises the (convex) cost, so shift = v* N h.
    let opts = CycleOptions::<Const<2>, Const<1>> {
        closure: Closure::Free(vec![0]),
        ..Default::default()
    };
    let init = Ring::with_shift(states.clone(), Vector::<2>::new(0.4, 0.0));
    let (cyc, _) = cycle::optimize(&w, &w, &init, &opts).unwrap();
    let v = w.best_speed();
    let expect = v * n as f64 * w.h;
    // Penalty error: each step's position residual (< 1e-9) accumulates over the N steps.
    assert!(
        (cyc.shift[0] - expect).abs() < 2.0 * n as f64 * opts.residual_tolerance,
        "shift {} vs {expect}",
        cyc.shift[0]
    );
    assert_eq!(cyc.shift[1], 0.0);
    for x in &cyc.states {
        assert!((x[1] - v).abs() < 1e-6);
    }
    let c_exact = w.h * (10.0 * (v - 1.0).powi(2) + 0.01 * (w.b * v).powi(2));
    assert!((cyc.average_cost - c_exact).abs() < 1e-9 * c_exact);
    assert!(cyc.max_dynamics_residual < 1e-9);
    // The successor wraps with the shift.
    assert!((cyc.successor(n - 1) - (cyc.states[0] + cyc.shift)).norm() == 0.0);

    // Fixed shift of 0.8 per 40 steps of 20 ms: exactly 1 m/s, control b * 1.
    let fixed = CycleOptions::<Const<2>, Const<1>> {
        closure: Closure::Fixed,
        ..Default::default()
    };
    let init = Ring::with_shift(states, Vector::<2>::new(0.8, 0.0));
    let (cyc, _) = cycle::optimize(&w, &w, &init, &fixed).unwrap();
    assert_eq!(cyc.shift[0], 0.8);
    for (x, u) in cyc.states.iter().zip(&cyc.controls) {
        assert!((x[1] - 1.0).abs() < 1e-6, "speed {}", x[1]);
        assert!((u[0] - w.b).abs() < 1e-4, "control {}", u[0]);
    }
    assert!(cyc.max_dynamics_residual < 1e-9);
}

#[test]
fn inverse_dynamics_recovers_the_control() {
    let mut rng = StdRng::seed_from_u64(3);
    let p = NonlinearPendulum {
        h: 0.05,
        b: 0.3,
        k: 2.0,
    };
    let opts = InverseDynamicsOptions::<Const<2>, Const<1>>::default();
    for _ in 0..100 {
        let x = Vector::<2>::new(rng.random_range(-3.0..3.0), rng.random_range(-3.0..3.0));
        let u = Vector::<1>::new(rng.random_range(-2.0..2.0));
        let xn = p.step(&x, &u);
        let id = invdyn::solve(&p, &x, &xn, &Vector::<1>::zeros(), &opts);
        assert!(id.converged);
        assert!((id.u - u).amax() < 1e-9, "recovered {} for {}", id.u[0], u[0]);
        assert!(id.residual(&xn).amax() < 1e-12);
    }
    // Two controls, coupled and nonlinear.
    #[derive(Clone, Copy)]
    struct Arm;
    impl Dynamics<Const<3>, Const<2>> for Arm {
        fn step(&self, x: &Vector<3>, u: &Vector<2>) -> Vector<3> {
            let h = 0.1;
            Vector::<3>::new(
                x[0] + h * (u[0].sin() + x[1] * u[1]),
                x[1] + h * (u[1] + 0.3 * u[1].powi(3) + u[0]),
                x[2] + h * x[0].cos() * (u[0] - 0.5 * u[1]),
            )
        }
    }
    let opts = InverseDynamicsOptions::<Const<3>, Const<2>>::default();
    for _ in 0..100 {
        let x = Vector::<3>::from_fn(|_, _| rng.random_range(-1.0..1.0));
        let u = Vector::<2>::from_fn(|_, _| rng.random_range(-1.0..1.0));
        let xn = Arm.step(&x, &u);
        let id = invdyn::solve(&Arm, &x, &xn, &Vector::<2>::zeros(), &opts);
        assert!((id.u - u).amax() < 1e-9, "recovered {:?} for {:?}", id.u, u);
    }
    // Box limits: a target outside the box ends on the violated bound (the residual is
    // monotone in u here); one inside is recovered exactly.
    let bounded = InverseDynamicsOptions::<Const<2>, Const<1>> {
        bounds: Some((Vector::<1>::new(-0.5), Vector::<1>::new(0.5))),
        ..Default::default()
    };
    let x = Vector::<2>::new(0.2, -0.1);
    let id = invdyn::solve(
        &p,
        &x,
        &p.step(&x, &Vector::<1>::new(1.5)),
        &Vector::<1>::zeros(),
        &bounded,
    );
    assert_eq!(id.u[0], 0.5);
    assert!(!id.free[0]);
    let id = invdyn::solve(
        &p,
        &x,
        &p.step(&x, &Vector::<1>::new(-0.3)),
        &Vector::<1>::zeros(),
        &bounded,
    );
    assert!((id.u[0] + 0.3).abs() < 1e-9);
}

/// The ring problem whose model fails (NaN) for `x1 > 0.8`, while the optimum wants radius
/// ~ 1.1: every trial ring that crosses the line must be rejected, none may leak out.
struct Cliff(DoubleIntegrator);

impl Dynamics<Const<2>, Const<1>> for Cliff {
    fn step(&self, x: &Vector<2>, u: &Vector<1>) -> Vector<2> {
        if x[0] > 0.8 {
            Vector::<2>::repeat(f64::NAN)
        } else {
            self.0.step(x, u)
        }
    }
}

#[test]
fn non_finite_model_is_reported_not_propagated() {
    let p = DoubleIntegrator {
        h: 0.1,
        w: 1.0,
        r: 1.0,
    };
    let init = Ring::periodic(ellipse(60, 0.5, 0.5));
    let opts = CycleOptions::<Const<2>, Const<1>>::default();
    let (cyc, rep) = cycle::optimize(&Cliff(p), &p, &init, &opts).unwrap();
    assert!(rep.stages.iter().map(|s| s.non_finite_trials).sum::<usize>() > 0);
    cyc.validate().unwrap();
    assert!(cyc.average_cost.is_finite() && cyc.max_dynamics_residual.is_finite());
    assert!(cyc.states.iter().all(|x| x[0] <= 0.8));
    // The optimum without the cliff is better: the cliff really constrained the ring.
    let (free, _) = cycle::optimize(&p, &p, &init, &opts).unwrap();
    assert!(free.states.iter().any(|x| x[0] > 0.8));

    // A model that is never finite: an error naming the initial ring, not a NaN cycle.
    struct Broken;
    impl Dynamics<Const<2>, Const<1>> for Broken {
        fn step(&self, _x: &Vector<2>, _u: &Vector<1>) -> Vector<2> {
            Vector::<2>::repeat(f64::INFINITY)
        }
    }
    let err = cycle::optimize(&Broken, &p, &init, &opts).unwrap_err();
    assert!(err.to_string().contains("initial ring"), "{err}");

    // A model that breaks between stages (through the stage hook): the stage reports it and
    // the cycle of the previous stage is returned.
    struct Switch {
        p: DoubleIntegrator,
        broken: bool,
    }
    impl Dynamics<Const<2>, Const<1>> for Switch {
        fn step(&self, x: &Vector<2>, u: &Vector<1>) -> Vector<2> {
            if self.broken {
                Vector::<2>::repeat(f64::NAN)
            } else {
                self.p.step(x, u)
            }
        }
    }
    let mut sw = Switch { p, broken: false };
    let (cyc, rep) = cycle::optimize_with(&mut sw, &p, &init, None, &opts, |_, m| {
        m.broken = true;
        true
    })
    .unwrap();
    assert_eq!(rep.stop, StopReason::NonFinite);
    assert_eq!(rep.stages.len(), 2);
    cyc.validate().unwrap();
    assert_eq!(cyc.average_cost, rep.stages[0].average_cost);

    // Invalid input is named.
    let bad = CycleOptions::<Const<2>, Const<1>> {
        lambdas: vec![1.0, -2.0],
        ..Default::default()
    };
    let err = cycle::optimize(&p, &p, &init, &bad).unwrap_err();
    assert!(err.to_string().contains("lambdas[1]"), "{err}");
    let mut nan_ring = init.clone();
    nan_ring.states[4][1] = f64::NAN;
    let err = cycle::optimize(&p, &p, &nan_ring, &opts).unwrap_err();
    assert!(err.to_string().contains("states[4][1]"), "{err}");
}

#[test]
fn continuation_hook_changes_the_model_between_stages() {
    // Continuation on the drag of the walker: the final cycle is the optimum of the final
    // model, whatever the path.
    let mut w = Walker { h: 0.02, b: 0.0 };
    let states: Vec<Vector<2>> = (0..20).map(|i| Vector::<2>::new(0.02 * i as f64, 1.0)).collect();
    let opts = CycleOptions::<Const<2>, Const<1>> {
        closure: Closure::Free(vec![0]),
        ..Default::default()
    };
    let init = Ring::with_shift(states, Vector::<2>::new(0.4, 0.0));
    let mut seen = Vec::new();
    let cost = w;
    let (cyc, rep) = cycle::optimize_with(&mut w, &cost, &init, None, &opts, |r, m| {
        seen.push(r.stage);
        m.b += 1.0;
        true
    })
    .unwrap();
    let k = rep.stages.len();
    assert_eq!(seen, (0..k - 1).collect::<Vec<_>>());
    // The cost object is the same throughout; only the dynamics' drag changed.
    let b = (k - 1) as f64;
    let v = 10.0 / (10.0 + 0.01 * b * b);
    assert!(
        (cyc.states[3][1] - v).abs() < 1e-6,
        "speed {} vs {v}",
        cyc.states[3][1]
    );
}

#[test]
fn period_sweep_finds_the_natural_period() {
    // The damped rotation turns by 2 pi / 40 per step: a ring of N != 40 steps must be driven
    // faster or slower than the natural rotation, so the best period is N = 40, where the
    // analytic circle is the optimum.
    let p = DampedRotation {
        h: 0.1,
        rho: 0.95,
        alpha: std::f64::consts::TAU / 40.0,
        w: 1.0,
        r: 1.0,
    };
    let init: Vec<Vector<2>> = (0..30)
        .map(|i| {
            let t = std::f64::consts::TAU * i as f64 / 30.0;
            Vector::<2>::new(1.1 * t.cos(), 0.9 * t.sin())
        })
        .collect();
    let steps = [30, 35, 40, 45, 50];
    let sweep = cycle::sweep_period(
        &p,
        &p,
        &Ring::periodic(init),
        &steps,
        p.h,
        &CycleOptions::default(),
    )
    .unwrap();
    assert_eq!(sweep.iter().map(|s| s.steps).collect::<Vec<_>>(), steps);
    for pt in &sweep {
        assert!(pt.max_dynamics_residual < 1e-9);
        assert!((pt.cost_per_time - pt.average_cost / p.h).abs() < 1e-15);
        assert!((pt.period - pt.steps as f64 * p.h).abs() < 1e-12);
    }
    let best = cycle::best_period(&sweep).unwrap();
    assert_eq!(best.steps, 40);
    let c_exact = p.circle_cost(p.radius());
    assert!((best.average_cost - c_exact).abs() < 1e-9 * c_exact);
}

#[test]
fn cycle_file_round_trip_and_bad_files() {
    let p = ring_problem();
    let init = Ring::periodic(ellipse(30, 1.1, 0.8));
    let cyc: LimitCycle<Const<2>, Const<1>> =
        LimitCycle::evaluate(&p, &p, &init, &InverseDynamicsOptions::default()).unwrap();
    let dir = std::env::temp_dir().join(format!("ihmpc-cycle-test-{}", std::process::id()));
    let path = dir.join("cycle.json");
    cyc.write_json(&path).unwrap();
    let back = LimitCycle::<Const<2>, Const<1>>::read_json(&path).unwrap();
    assert_eq!(back.len(), cyc.len());
    let close = |a: f64, b: f64| (a - b).abs() <= 1e-15 * a.abs().max(1.0);
    for i in 0..cyc.len() {
        assert!((back.states[i] - cyc.states[i]).amax() <= 1e-15);
        assert!((back.controls[i] - cyc.controls[i]).amax() <= 1e-14);
        assert!(close(back.costs[i], cyc.costs[i]));
    }
    assert!(close(back.average_cost, cyc.average_cost));
    // Wrong state dimension.
    let text = std::fs::read_to_string(&path).unwrap();
    assert!(LimitCycle::<Const<3>, Const<1>>::from_json(&text).is_err());
    // Inconsistent lengths.
    let mut short = cyc.clone();
    short.controls.pop();
    let err =
        LimitCycle::<Const<2>, Const<1>>::from_json(&serde_json::to_string(&short).unwrap()).unwrap_err();
    assert!(err.to_string().contains("controls"), "{err}");
    // Not JSON.
    std::fs::write(&path, "{ states: ").unwrap();
    assert!(LimitCycle::<Const<2>, Const<1>>::read_json(&path).is_err());
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn control_limits_and_budgets() {
    let n = 40;
    let rot = DampedRotation {
        h: 0.1,
        rho: 0.95,
        alpha: std::f64::consts::TAU / n as f64,
        w: 1.0,
        r: 1.0,
    };
    let circle: Vec<Vector<2>> = (0..n)
        .map(|i| {
            let t = rot.alpha * i as f64;
            Vector::<2>::new(t.cos(), t.sin())
        })
        .collect();
    let ring = Ring::periodic(circle);
    let (free, _) = cycle::optimize(&rot, &rot, &ring, &CycleOptions::default()).unwrap();
    let umax = 0.6 * free.controls.iter().map(|u| u.amax()).fold(0.0, f64::max);
    // Box limits below the unconstrained peak control: the ring reshapes so that its
    // inverse dynamics fits within them, at a higher cost.
    let opts = CycleOptions::<Const<2>, Const<2>> {
        inverse_dynamics: InverseDynamicsOptions {
            bounds: Some((Vector::<2>::repeat(-umax), Vector::<2>::repeat(umax))),
            ..Default::default()
        },
        ..Default::default()
    };
    let (cyc, rep) = cycle::optimize(&rot, &rot, &ring, &opts).unwrap();
    let peak = cyc.controls.iter().map(|u| u.amax()).fold(0.0, f64::max);
    assert!(peak <= umax);
    assert!(
        peak > (1.0 - 1e-6) * umax,
        "limits not active: peak {peak} vs {umax}"
    );
    assert!(
        cyc.max_dynamics_residual < 1e-8,
        "residual {} ({:?})",
        cyc.max_dynamics_residual,
        rep.stop
    );
    assert!(cyc.average_cost > free.average_cost);

    let p = DoubleIntegrator {
        h: 0.1,
        w: 1.0,
        r: 1.0,
    };
    let init = Ring::periodic(ellipse(60, 1.1, 0.8));
    // Budgets stop the optimisation with a finite cycle and say why.
    let one = CycleOptions::<Const<2>, Const<1>> {
        max_iterations: 1,
        lambdas: vec![1.0],
        ..Default::default()
    };
    let (cyc, rep) = cycle::optimize(&p, &p, &init, &one).unwrap();
    assert_eq!(rep.stages[0].stop, StopReason::MaxIterations);
    cyc.validate().unwrap();
    let quick = CycleOptions::<Const<2>, Const<1>> {
        max_seconds: Some(1e-9),
        ..Default::default()
    };
    let (cyc, rep) = cycle::optimize(&p, &p, &init, &quick).unwrap();
    assert_eq!(rep.stop, StopReason::TimeBudget);
    cyc.validate().unwrap();
}

/// Small systems with known cycles for the tests above.
mod systems {
    use ihmpc::model::{Const, Contraction, Dynamics, Linearization, Matrix, RunningCost, Vector};

    /// `x1' = x1 + h x2, x2' = x2 + h u` with the ring cost `h [w (x1^2 + x2^2 - 1)^2 + (r/2) u^2]`.
    #[derive(Clone, Copy, Debug)]
    pub struct DoubleIntegrator {
        pub h: f64,
        pub w: f64,
        pub r: f64,
    }

    impl Dynamics<Const<2>, Const<1>> for DoubleIntegrator {
        fn step(&self, x: &Vector<2>, u: &Vector<1>) -> Vector<2> {
            Vector::<2>::new(x[0] + self.h * x[1], x[1] + self.h * u[0])
        }
    }

    impl RunningCost<Const<2>, Const<1>> for DoubleIntegrator {
        fn cost(&self, x: &Vector<2>, u: &Vector<1>) -> f64 {
            let q = x[0] * x[0] + x[1] * x[1] - 1.0;
            self.h * (self.w * q * q + 0.5 * self.r * u[0] * u[0])
        }
    }

    impl DoubleIntegrator {
        /// Average cost of the dynamically consistent ring whose positions are `x1(i)`:
        /// `x2(i) = (x1(i+1) - x1(i)) / h`, `u(i) = (x2(i+1) - x2(i)) / h` (indices cyclic).
        pub fn feasible_average_cost(&self, x1: &[f64]) -> f64 {
            let n = x1.len();
            let x2: Vec<f64> = (0..n).map(|i| (x1[(i + 1) % n] - x1[i]) / self.h).collect();
            let total: f64 = (0..n)
                .map(|i| {
                    let u = (x2[(i + 1) % n] - x2[i]) / self.h;
                    self.cost(&Vector::<2>::new(x1[i], x2[i]), &Vector::<1>::new(u))
                })
                .sum();
            total / n as f64
        }

        /// The dynamically consistent ring sampled from `x1 = a cos(2 pi i / N)`.
        pub fn ellipse_positions(n: usize, a: f64) -> Vec<f64> {
            (0..n)
                .map(|i| a * (std::f64::consts::TAU * i as f64 / n as f64).cos())
                .collect()
        }
    }

    /// A damped rotation driven by a 2-D control: `x' = rho R(alpha) x + h u`, with the cost
    /// `h [w (|x|^2 - 1)^2 + (r/2) |u|^2]`. With `alpha = 2 pi / N` its best `N`-step cycle is,
    /// by symmetry, the circle of radius `a`, `a^2 = 1 - r (1 - rho)^2 / (4 w h^2)`.
    #[derive(Clone, Copy, Debug)]
    pub struct DampedRotation {
        pub h: f64,
        pub rho: f64,
        pub alpha: f64,
        pub w: f64,
        pub r: f64,
    }

    impl Dynamics<Const<2>, Const<2>> for DampedRotation {
        fn step(&self, x: &Vector<2>, u: &Vector<2>) -> Vector<2> {
            let (s, c) = self.alpha.sin_cos();
            Vector::<2>::new(c * x[0] - s * x[1], s * x[0] + c * x[1]) * self.rho + u * self.h
        }
    }

    impl RunningCost<Const<2>, Const<2>> for DampedRotation {
        fn cost(&self, x: &Vector<2>, u: &Vector<2>) -> f64 {
            let q = x.norm_squared() - 1.0;
            self.h * (self.w * q * q + 0.5 * self.r * u.norm_squared())
        }
    }

    impl DampedRotation {
        /// Radius of the optimal circle.
        pub fn radius(&self) -> f64 {
            (1.0 - self.r * (1.0 - self.rho).powi(2) / (4.0 * self.w * self.h * self.h)).sqrt()
        }
        /// Average cost per step on the circle of radius `a` travelled at the natural rotation.
        pub fn circle_cost(&self, a: f64) -> f64 {
            let u = (1.0 - self.rho) * a / self.h;
            self.h * (self.w * (a * a - 1.0).powi(2) + 0.5 * self.r * u * u)
        }
    }

    /// A pendulum with a nonlinear, state-dependent actuator (`f_u` depends on `x` and `u`, the
    /// least-squares control is unique since `g(u) = u + sin(u)/2` is strictly increasing),
    /// semi-implicit Euler: `w' = w + h (-sin q - b w + k g(u) (1 + cos(q)/2))`,
    /// `q' = q + h w'`. Cost `h [(q - 0.3)^2 + 0.1 w^2 + 0.05 u^2]`.
    #[derive(Clone, Copy, Debug)]
    pub struct NonlinearPendulum {
        pub h: f64,
        pub b: f64,
        pub k: f64,
    }

    impl Dynamics<Const<2>, Const<1>> for NonlinearPendulum {
        fn step(&self, x: &Vector<2>, u: &Vector<1>) -> Vector<2> {
            let acc =
                -x[0].sin() - self.b * x[1] + self.k * (u[0] + 0.5 * u[0].sin()) * (1.0 + 0.5 * x[0].cos());
            let w = x[1] + self.h * acc;
            Vector::<2>::new(x[0] + self.h * w, w)
        }

        /// Exact Jacobians (checked against central differences in the tests).
        fn linearize(&self, x: &Vector<2>, u: &Vector<1>) -> Linearization<Const<2>, Const<1>> {
            let (q, u) = (x[0], u[0]);
            let (g, gp) = (u + 0.5 * u.sin(), 1.0 + 0.5 * u.cos());
            let c = 1.0 + 0.5 * q.cos();
            let a_q = -q.cos() - 0.5 * self.k * g * q.sin();
            let a_w = -self.b;
            let a_u = self.k * gp * c;
            let h = self.h;
            Linearization {
                next: self.step(x, &Vector::<1>::new(u)),
                fx: Matrix::<2, 2>::new(1.0 + h * h * a_q, h * (1.0 + h * a_w), h * a_q, 1.0 + h * a_w),
                fu: Matrix::<2, 1>::new(h * h * a_u, h * a_u),
            }
        }

        /// Exact second-order terms.
        fn contract_hessian(
            &self,
            x: &Vector<2>,
            u: &Vector<1>,
            w: &Vector<2>,
        ) -> Contraction<Const<2>, Const<1>> {
            let (q, u) = (x[0], u[0]);
            let (g, gp, gpp) = (u + 0.5 * u.sin(), 1.0 + 0.5 * u.cos(), -0.5 * u.sin());
            let s = self.h * self.h * w[0] + self.h * w[1];
            let a_qq = q.sin() - 0.5 * self.k * g * q.cos();
            Contraction {
                xx: Matrix::<2, 2>::new(s * a_qq, 0.0, 0.0, 0.0),
                uu: Matrix::<1, 1>::new(s * self.k * gpp * (1.0 + 0.5 * q.cos())),
                ux: Matrix::<1, 2>::new(-s * 0.5 * self.k * gp * q.sin(), 0.0),
            }
        }
    }

    impl RunningCost<Const<2>, Const<1>> for NonlinearPendulum {
        fn cost(&self, x: &Vector<2>, u: &Vector<1>) -> f64 {
            self.h * ((x[0] - 0.3).powi(2) + 0.1 * x[1] * x[1] + 0.05 * u[0] * u[0])
        }
    }

    /// A point mass with linear drag that should move forward at unit speed:
    /// `v' = v + h (u - b v)`, `p' = p + h v'`, cost `h [10 (v - 1)^2 + 0.01 u^2]`. Neither depends
    /// on the position `p`. Its best gait is constant speed `v* = 10 / (10 + 0.01 b^2)`.
    #[derive(Clone, Copy, Debug)]
    pub struct Walker {
        pub h: f64,
        pub b: f64,
    }

    impl Dynamics<Const<2>, Const<1>> for Walker {
        fn step(&self, x: &Vector<2>, u: &Vector<1>) -> Vector<2> {
            let v = x[1] + self.h * (u[0] - self.b * x[1]);
            Vector::<2>::new(x[0] + self.h * v, v)
        }
    }

    impl RunningCost<Const<2>, Const<1>> for Walker {
        fn cost(&self, x: &Vector<2>, u: &Vector<1>) -> f64 {
            self.h * (10.0 * (x[1] - 1.0).powi(2) + 0.01 * u[0] * u[0])
        }
    }

    impl Walker {
        pub fn best_speed(&self) -> f64 {
            10.0 / (10.0 + 0.01 * self.b * self.b)
        }
    }

    /// A ring of `n` points on an ellipse with semi-axes `(a, b)`, traversed clockwise in the
    /// `(x1, x2)` plane as a position-velocity orbit is.
    pub fn ellipse(n: usize, a: f64, b: f64) -> Vec<Vector<2>> {
        (0..n)
            .map(|i| {
                let t = std::f64::consts::TAU * i as f64 / n as f64;
                Vector::<2>::new(a * t.cos(), -b * t.sin())
            })
            .collect()
    }

    /// A system whose control direction turns with `u` and `x` (so the Gauss-Newton control
    /// derivative is not exact off the constraint): `x0' = x0 + h (x1 + sin(u)/2)`,
    /// `x1' = x1 + h (u + 0.2 u^2 x0)`, cost `h [(|x|^2 - 1)^2 + u^2/2]`, exact derivatives.
    #[derive(Clone, Copy, Debug)]
    pub struct Skewed {
        pub h: f64,
    }

    impl Dynamics<Const<2>, Const<1>> for Skewed {
        fn step(&self, x: &Vector<2>, u: &Vector<1>) -> Vector<2> {
            let (h, u) = (self.h, u[0]);
            Vector::<2>::new(
                x[0] + h * (x[1] + 0.5 * u.sin()),
                x[1] + h * (u + 0.2 * u * u * x[0]),
            )
        }

        fn linearize(&self, x: &Vector<2>, u: &Vector<1>) -> Linearization<Const<2>, Const<1>> {
            let (h, uu) = (self.h, u[0]);
            Linearization {
                next: self.step(x, u),
                fx: Matrix::<2, 2>::new(1.0, h, 0.2 * h * uu * uu, 1.0),
                fu: Matrix::<2, 1>::new(0.5 * h * uu.cos(), h * (1.0 + 0.4 * uu * x[0])),
            }
        }

        fn contract_hessian(
            &self,
            x: &Vector<2>,
            u: &Vector<1>,
            w: &Vector<2>,
        ) -> Contraction<Const<2>, Const<1>> {
            let (h, u) = (self.h, u[0]);
            Contraction {
                xx: Matrix::<2, 2>::zeros(),
                uu: Matrix::<1, 1>::new(-0.5 * h * u.sin() * w[0] + 0.4 * h * x[0] * w[1]),
                ux: Matrix::<1, 2>::new(0.4 * h * u * w[1], 0.0),
            }
        }
    }

    impl RunningCost<Const<2>, Const<1>> for Skewed {
        fn cost(&self, x: &Vector<2>, u: &Vector<1>) -> f64 {
            let q = x.norm_squared() - 1.0;
            self.h * (q * q + 0.5 * u[0] * u[0])
        }
    }
}
