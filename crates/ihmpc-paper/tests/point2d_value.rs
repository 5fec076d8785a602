//! The value function around the optimised cycle of the 2D problem (§VI): the least-squares
//! models satisfy the backward step, and they satisfy the average-cost Bellman equation (7)
//! near the cycle to third order in the distance from it.

use ihmpc::model::Const;
use ihmpc::model::{Dynamics, RunningCost, Vector};
use ihmpc::value::{self, ValueFitOptions, ValueModel};
use ihmpc_paper::experiments::point2d::{Point2dConfig, closed_loop_radius, run_cycle, run_value};

/// `min_u [l(x,u) + model_{i+1}(f(x,u))]` by Newton's method on the scalar control.
fn bellman_rhs(
    p: &ihmpc_paper::systems::point2d::Point2d,
    m: &ValueModel<Const<2>, Const<1>>,
    i: usize,
    x: &Vector<2>,
) -> f64 {
    let j = (i + 1) % m.len();
    let q = |u: f64| {
        let uu = Vector::<1>::new(u);
        p.cost(x, &uu) + m.evaluate(j, &p.step(x, &uu))
    };
    let mut u = m.controls[i][0];
    for _ in 0..50 {
        let h = 1e-4;
        let (a, b, c) = (q(u - h), q(u), q(u + h));
        let d2 = (a - 2.0 * b + c) / (h * h);
        let d1 = (c - a) / (2.0 * h);
        if d2 <= 0.0 {
            break;
        }
        u -= d1 / d2;
    }
    q(u)
}

/// The default problem with the paper's quadratic models alone: these tests check the value
/// fit (§VI); the far field fitted on top of it is checked in `tests/point2d_ihmpc.rs`.
fn quadratic_only() -> Point2dConfig {
    Point2dConfig {
        far_field: None,
        ..Point2dConfig::default()
    }
}

#[test]
fn fitted_value_satisfies_the_average_cost_bellman_equation() {
    let config = quadratic_only();
    let (cycle, _) = run_cycle(&config).unwrap();
    assert!(cycle.max_dynamics_residual < 1e-8);
    let v = run_value(&config, &cycle).unwrap();
    assert!(v.least_squares.relative_mismatch < 1e-8, "{:?}", v.least_squares);
    assert!(v.backward_convexified.converged);
    let m = &v.model;
    let c = m.average_cost;
    let p = config.problem;
    let mut worst = [0.0f64; 2];
    for (k, &delta) in [0.02, 0.01].iter().enumerate() {
        for i in (0..m.len()).step_by(10) {
            for a in 0..8 {
                let ang = std::f64::consts::TAU * a as f64 / 8.0;
                let x = m.states[i] + Vector::<2>::new(ang.cos(), ang.sin()) * delta;
                let err = (c + m.evaluate(i, &x) - bellman_rhs(&p, m, i, &x)).abs();
                worst[k] = worst[k].max(err);
            }
        }
    }
    // Third order: halving the distance divides the error by about 8.
    assert!(
        worst[1] < worst[0] / 4.0,
        "errors {worst:?} do not fall like delta^3"
    );
    assert!(worst[1] < 1e-6, "Bellman error {worst:?}");

    // The test can fail: without the Hessians the error is second order and much larger.
    let mut flat = m.clone();
    for h in &mut flat.vxx {
        *h *= 0.0;
    }
    let mut flat_err = 0.0f64;
    for i in (0..m.len()).step_by(10) {
        let x = m.states[i] + Vector::<2>::new(0.01, 0.0);
        flat_err = flat_err.max((c + flat.evaluate(i, &x) - bellman_rhs(&p, &flat, i, &x)).abs());
    }
    assert!(
        flat_err > 10.0 * worst[1],
        "flat {flat_err} vs fitted {}",
        worst[1]
    );
}

#[test]
fn backward_integration_of_the_exact_models_diverges_here_and_is_reported() {
    let config = quadratic_only();
    let (cycle, _) = run_cycle(&config).unwrap();
    let v = run_value(&config, &cycle).unwrap();
    // The ring cost is not convex inside the ring: the plain sweep blows up (documented), and
    // the error says so rather than returning non-finite models.
    match &v.backward {
        Err(e) => assert!(e.contains("diverged") || e.contains("positive definite"), "{e}"),
        Ok(r) => assert!(r.mismatch_norm.is_finite()),
    }
    assert!(v.model.vxx.iter().all(|h| h.iter().all(|x| x.is_finite())));
}

#[test]
fn backward_integration_and_least_squares_agree_on_the_2d_problem() {
    // §VI-B: the two ways of fitting the quadratic models give the same models here, where the
    // plain sweep from zero models diverges. The convexified sweep converges; its gradients
    // are those of the exact problem (on an optimal cycle `Q_u = 0`, so the gradient recursion
    // does not involve the cost Hessians), its Hessians bound the exact ones from above (a
    // larger cost in the positive semi-definite order gives a larger Riccati solution). The
    // sweep of the exact cost started from the convexified models converges towards the
    // least-squares models.
    let config = quadratic_only();
    let p = config.problem;
    let (cycle, _) = run_cycle(&config).unwrap();
    let v = run_value(&config, &cycle).unwrap();
    assert!(v.backward_convexified.converged, "{:?}", v.backward_convexified);
    let convex = ValueFitOptions {
        convexify_cost: true,
        ..ValueFitOptions::default()
    };
    let (bi, _) = value::backward_integration(&p, &p, &cycle, &convex).unwrap();
    let ls = &v.model;
    let n = ls.len();
    let g_scale = ls.vx.iter().map(|g| g.amax()).fold(0.0, f64::max);
    let h_scale = ls.vxx.iter().map(|h| h.amax()).fold(0.0, f64::max);
    let g_diff = (0..n).map(|i| (bi.vx[i] - ls.vx[i]).amax()).fold(0.0, f64::max);
    assert!(
        g_diff < 1e-3 * g_scale,
        "gradients differ by {g_diff:.3e} (scale {g_scale:.3e})"
    );
    let (mut lowest, mut highest) = (f64::INFINITY, 0.0f64);
    for i in 0..n {
        let e = (bi.vxx[i] - ls.vxx[i]).symmetric_eigenvalues();
        lowest = lowest.min(e.min());
        highest = highest.max(e.max());
    }
    assert!(
        lowest > -1e-6 * h_scale,
        "convexified Hessian below the exact one: {lowest:.3e}"
    );
    // The convexification is not idle: the two Hessians differ visibly somewhere.
    assert!(
        highest > 1e-2 * h_scale,
        "largest Hessian difference {highest:.3e}"
    );

    // The exact cost's sweep from the convexified models: over the first thousand rounds the
    // Hessians approach the least-squares ones (measured: to 1.3e-4 of the largest entry).
    // Later rounds drift away again, by about 0.5% per round, until the sweep diverges near
    // round 2360: the phase of the cycle is nearly neutral (closed-loop multiplier 0.998), so
    // the cyclic Riccati fixed point is ill-conditioned, and least squares settles it.
    let hess_diff = |rounds: usize| {
        let options = ValueFitOptions {
            rounds,
            ..ValueFitOptions::default()
        };
        let (m, rep) = value::backward_integration_from(&p, &p, &cycle, Some(&bi), &options).unwrap();
        let d = (0..n).map(|i| (m.vxx[i] - ls.vxx[i]).amax()).fold(0.0, f64::max);
        (d, rep)
    };
    let (d100, _) = hess_diff(100);
    let (d1000, rep) = hess_diff(1000);
    assert!(
        d1000 < 1e-3 * h_scale,
        "after 1000 rounds the Hessians differ by {d1000:.3e}"
    );
    assert!(d1000 < 0.5 * d100, "no approach: {d100:.3e} then {d1000:.3e}");
    assert!(rep.relative_mismatch < 1e-7, "{rep:?}");

    // The least-squares models are the stabilising solution: their feedback keeps the
    // linearised closed loop around the cycle stable (the phase is nearly neutral).
    let rho = closed_loop_radius(&p, ls);
    assert!(rho < 1.0 && rho > 0.9, "closed-loop spectral radius {rho}");
}
