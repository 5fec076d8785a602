//! IHMPC (§V) against its defining identity: with the exact infinite-horizon value as the
//! terminal cost, the finite-horizon plan's first control is the infinite-horizon optimal
//! control, for any horizon. For LQR that is `u = -K x` with `K` from the Riccati equation.

use ihmpc::controller::{Ihmpc, IhmpcOptions, Terminal};
use ihmpc::cycle::{InverseDynamicsOptions, LimitCycle, Ring};
use ihmpc::model::Const;
use ihmpc::model::{Dynamics, Vector};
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

fn equilibrium_value(sys: &Lqr<4, 2>) -> ihmpc::value::ValueModel<Const<4>, Const<2>> {
    let ring = rest_cycle::<4, 2>(sys, 5);
    let options = ValueFitOptions {
        rounds: 5000,
        mu: 0.0,
        ..ValueFitOptions::default()
    };
    value::backward_integration(sys, sys, &ring, &options).unwrap().0
}

#[test]
fn ihmpc_with_exact_value_is_infinite_horizon_optimal_for_any_horizon() {
    let sys = Lqr::<4, 2>::random_stable(21);
    let (_, k) = sys.dare();
    let value = equilibrium_value(&sys);
    let x0 = Vector::<4>::new(1.0, -0.5, 0.3, 0.8);
    for horizon in [1, 2, 5, 12] {
        let mut mpc = Ihmpc::new(&sys, &sys, value.clone(), IhmpcOptions::paper(horizon)).unwrap();
        mpc.plan(&x0).unwrap();
        let u = mpc.action(&x0);
        let u_opt = -(k * x0);
        assert!((u - u_opt).amax() < 1e-8, "horizon {horizon}: {u} vs {u_opt}");
    }
    // Plain MPC with a short horizon is myopic: it does not match.
    let mut options = IhmpcOptions::paper(2);
    options.terminal = Terminal::None;
    let mut mpc = Ihmpc::new(&sys, &sys, value.clone(), options).unwrap();
    mpc.plan(&x0).unwrap();
    assert!((mpc.action(&x0) + k * x0).amax() > 1e-3);
}

#[test]
fn receding_horizon_loop_tracks_the_optimal_closed_loop() {
    let sys = Lqr::<4, 2>::random_stable(22);
    let (_, k) = sys.dare();
    let value = equilibrium_value(&sys);
    let mut mpc = Ihmpc::new(&sys, &sys, value, IhmpcOptions::paper(3)).unwrap();
    let mut x = Vector::<4>::new(2.0, 1.0, -1.0, 0.5);
    let mut x_ref = x;
    for _ in 0..30 {
        let s = mpc.plan(&x).unwrap();
        assert!(s.iterations <= 5);
        x = sys.step(&x, &mpc.action(&x));
        x_ref = sys.step(&x_ref, &(-(k * x_ref)));
        assert!((x - x_ref).amax() < 1e-7);
    }
    assert!(mpc.plan(&Vector::<4>::new(f64::NAN, 0.0, 0.0, 0.0)).is_err());
}
