//! The 2D problem of §VII-A: exact derivatives against central differences, and the choice of
//! the time step (the optimal closed trajectory has 150 steps).

use ihmpc::model::fd::FiniteDifferences;
use ihmpc::model::{Dynamics, RunningCost, Vector};
use ihmpc_paper::systems::point2d::{DEFAULT_PERIOD_STEPS, Point2d, periodic_optimum};
use rand::rngs::StdRng;
use rand::{RngExt, SeedableRng};

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol * (1.0 + a.abs().max(b.abs()))
}

#[test]
fn exact_derivatives_match_central_differences() {
    let p = Point2d::default();
    let fd = FiniteDifferences(&p);
    let mut rng = StdRng::seed_from_u64(7);
    for _ in 0..200 {
        let x = Vector::<2>::new(rng.random_range(-3.0..3.0), rng.random_range(-3.0..3.0));
        let u = Vector::<1>::new(rng.random_range(-3.0..3.0));
        let w = Vector::<2>::new(rng.random_range(-2.0..2.0), rng.random_range(-2.0..2.0));
        let (a, b) = (p.linearize(&x, &u), fd.linearize(&x, &u));
        assert_eq!(a.next, b.next);
        for (e, f) in a.fx.iter().zip(b.fx.iter()).chain(a.fu.iter().zip(b.fu.iter())) {
            assert!(close(*e, *f, 1e-8), "f_x/f_u at {x:?}: {e} vs {f}");
        }
        let (a, b) = (p.contract_hessian(&x, &u, &w), fd.contract_hessian(&x, &u, &w));
        for (e, f) in
            a.xx.iter()
                .zip(b.xx.iter())
                .chain(a.uu.iter().zip(b.uu.iter()))
                .chain(a.ux.iter().zip(b.ux.iter()))
        {
            assert!(close(*e, *f, 1e-6), "w.f_** at {x:?}: {e} vs {f}");
        }
        let (a, b) = (p.quadratize(&x, &u), fd.quadratize(&x, &u));
        assert_eq!(a.l, b.l);
        let pairs =
            a.lx.iter()
                .zip(b.lx.iter())
                .chain(a.lu.iter().zip(b.lu.iter()))
                .chain(a.lxx.iter().zip(b.lxx.iter()))
                .chain(a.luu.iter().zip(b.luu.iter()))
                .chain(a.lux.iter().zip(b.lux.iter()));
        for (e, f) in pairs {
            assert!(close(*e, *f, 1e-6), "cost derivative at {x:?}: {e} vs {f}");
        }
    }
}

#[test]
fn optimal_period_is_150_steps_and_beats_every_equilibrium() {
    let p = Point2d::default();
    let c = |n: usize| {
        let o = periodic_optimum(&p, n).unwrap();
        assert!(o.gradient_norm < 1e-8, "N = {n}: gradient {}", o.gradient_norm);
        o.average_cost
    };
    let (c149, c150, c151) = (c(149), c(150), c(151));
    assert_eq!(DEFAULT_PERIOD_STEPS, 150);
    assert!(
        c150 < c149 && c150 < c151,
        "c(149) = {c149}, c(150) = {c150}, c(151) = {c151}"
    );
    // Farther periods are worse still (the curve is convex near its minimum).
    assert!(c(140) > c149 && c(160) > c151);
    // Equilibria (x1, 0) need u = k sin x1; the cheapest costs several times the cycle.
    let best_equilibrium = (0..=6000)
        .map(|i| {
            let x1 = -3.0 + i as f64 * 1e-3;
            p.cost(&Vector::<2>::new(x1, 0.0), &Vector::<1>::new(p.k * x1.sin()))
        })
        .fold(f64::INFINITY, f64::min);
    assert!(
        best_equilibrium > 3.0 * c150,
        "equilibrium {best_equilibrium} vs cycle {c150}"
    );
    // The optimal cycle stays near the unit ring and inside the control bounds.
    let o = periodic_optimum(&p, 150).unwrap();
    for (x, u) in o.states.iter().zip(&o.controls) {
        assert!((x.norm() - 1.0).abs() < 0.1, "radius {}", x.norm());
        assert!(u.abs() < 0.2 * p.u_max, "control {u}");
    }
}

#[test]
fn plain_double_integrator_rests_at_a_free_equilibrium() {
    // With k = 0 the ring points (+-1, 0) are equilibria of zero cost: no cycle can beat
    // them, which is why the variant has a restoring force.
    let p = Point2d {
        k: 0.0,
        ..Point2d::default()
    };
    let rest = p.cost(&Vector::<2>::new(1.0, 0.0), &Vector::<1>::new(0.0));
    assert_eq!(rest, 0.0);
    assert_eq!(
        p.step(&Vector::<2>::new(1.0, 0.0), &Vector::<1>::new(0.0)),
        Vector::<2>::new(1.0, 0.0)
    );
    assert!(periodic_optimum(&p, 150).unwrap().average_cost > 1e-4);
}
