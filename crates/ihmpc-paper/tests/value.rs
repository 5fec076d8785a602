//! The value function around a cycle (§VI) against the Riccati oracle: for linear dynamics and
//! quadratic costs, a "cycle" resting at the equilibrium has the value Hessian of the discrete
//! algebraic Riccati equation at every point, and zero gradient.

use ihmpc::cycle::{InverseDynamicsOptions, LimitCycle, Ring};
use ihmpc::model::Const;
use ihmpc::model::{Matrix, Vector};
use ihmpc::value::{self, ValueFitOptions};
use ihmpc_paper::systems::lqr::Lqr;

/// A "cycle" of `n` points resting at the equilibrium of an LQR problem.
fn rest_cycle<const NX: usize, const NU: usize>(
    sys: &Lqr<NX, NU>,
    n: usize,
) -> LimitCycle<Const<NX>, Const<NU>> {
    let ring = Ring::periodic(vec![Vector::<NX>::zeros(); n]);
    LimitCycle::evaluate(sys, sys, &ring, &InverseDynamicsOptions::default()).unwrap()
}

#[test]
fn cyclic_backward_integration_and_least_squares_find_the_riccati_solution() {
    let sys = Lqr::<4, 2>::random_stable(11);
    let (p, k) = sys.dare();
    let n = 6;
    let ring = rest_cycle::<4, 2>(&sys, n);
    let options = ValueFitOptions {
        rounds: 2000,
        mu: 0.0,
        ..ValueFitOptions::default()
    };
    let (bi, rep) = value::backward_integration(&sys, &sys, &ring, &options).unwrap();
    assert!(rep.converged, "{rep:?}");
    for i in 0..n {
        assert!(
            (bi.vxx[i] - p).amax() < 1e-8 * p.amax(),
            "point {i}: {} vs {}",
            bi.vxx[i],
            p
        );
        assert!(bi.vx[i].amax() < 1e-12);
        assert!((bi.gains[i] + k).amax() < 1e-8);
    }
    // Least squares from zero models reaches the same fixed point.
    let (ls, rep) = value::least_squares(&sys, &sys, &ring, None, &options).unwrap();
    assert!(rep.relative_mismatch < 1e-10, "{rep:?}");
    for i in 0..n {
        assert!(
            (ls.vxx[i] - p).amax() < 1e-7 * p.amax(),
            "point {i}: {} vs {}",
            ls.vxx[i],
            p
        );
    }
}

#[test]
fn least_squares_converges_from_a_poor_start_on_an_unstable_system() {
    // An open-loop unstable system; least squares started far from the solution (a single
    // backward round, scaled down) reaches the Riccati models with a tiny mismatch.
    let mut sys = Lqr::<3, 1>::random_stable(5);
    sys.a *= 1.3; // spectral radius up to 1.235: open-loop unstable
    let (p, _) = sys.dare();
    let n = 4;
    let ring = rest_cycle::<3, 1>(&sys, n);
    let options = ValueFitOptions {
        mu: 0.0,
        ..ValueFitOptions::default()
    };
    let mut init = value::backward_integration(
        &sys,
        &sys,
        &ring,
        &ValueFitOptions {
            rounds: 1,
            ..options.clone()
        },
    )
    .unwrap()
    .0;
    for h in &mut init.vxx {
        *h *= 0.2;
    }
    let (ls, rep) = value::least_squares(&sys, &sys, &ring, Some(&init), &options).unwrap();
    assert!(rep.relative_mismatch < 1e-10, "{rep:?}");
    for i in 0..n {
        assert!((ls.vxx[i] - p).amax() < 1e-7 * p.amax());
    }
}

#[test]
fn constant_terms_and_quadratic_evaluation() {
    let sys = Lqr::<2, 1>::random_stable(2);
    let ring = rest_cycle::<2, 1>(&sys, 3);
    let (m, _) = value::backward_integration(&sys, &sys, &ring, &ValueFitOptions::default()).unwrap();
    assert_eq!(m.average_cost, 0.0);
    let x = Vector::<2>::new(0.3, -0.2);
    let expect = 0.5 * x.dot(&(m.vxx[1] * x));
    assert!((m.evaluate(1, &x) - expect).abs() < 1e-14);
    let _: Matrix<2, 2> = m.vxx[0];
}

#[test]
fn bad_rings_are_rejected() {
    let sys = Lqr::<2, 1>::random_stable(2);
    let mut ring = rest_cycle::<2, 1>(&sys, 3);
    ring.controls.pop();
    let e = value::backward_integration(&sys, &sys, &ring, &ValueFitOptions::default()).unwrap_err();
    assert!(e.to_string().contains("cycle controls"), "{e}");
    let mut ring = rest_cycle::<2, 1>(&sys, 3);
    ring.states[1][0] = f64::NAN;
    assert!(value::least_squares(&sys, &sys, &ring, None, &ValueFitOptions::default()).is_err());
}
