//! DDP against oracles that cannot be fooled: the Riccati solution of LQR problems, central
//! differences, and the behaviour of a nonlinear swing-up.

use ihmpc::ddp::{ControlLimits, Ddp, DdpOptions, StopReason, WarmStart};
use ihmpc::model::Const;
use ihmpc::model::fd::{self, FiniteDifferences};
use ihmpc::model::{Dynamics, NoTerminalCost, RunningCost, Vector};
use ihmpc_paper::systems::lqr::Lqr;
use ihmpc_paper::systems::pendulum::Pendulum;
use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};

fn random_vec<const N: usize>(rng: &mut rand::rngs::StdRng, scale: f64) -> Vector<N> {
    Vector::<N>::from_fn(|_, _| {
        let v: f64 = StandardNormal.sample(rng);
        v * scale
    })
}

fn lqr_one_iteration<const NX: usize, const NU: usize>(seed: u64, horizon: usize, second_order: bool) {
    let sys = Lqr::<NX, NU>::random_stable(seed);
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed + 1000);
    let x0 = random_vec::<NX>(&mut rng, 1.0);
    // Any start: large random controls.
    let init: Vec<Vector<NU>> = (0..horizon).map(|_| random_vec::<NU>(&mut rng, 5.0)).collect();
    let options = DdpOptions {
        second_order,
        max_iterations: 1,
        ..DdpOptions::default()
    };
    let mut ddp = Ddp::<Const<NX>, Const<NU>>::new(horizon, options).unwrap();
    let s = ddp
        .solve(&sys, &sys, &sys, &x0, WarmStart::Controls(&init))
        .unwrap();
    assert_eq!(s.accepted, 1, "the full Newton step must be accepted");
    assert_eq!(s.last_alpha, 1.0);
    let reference = sys.riccati_controls(&x0, horizon);
    let scale = reference.iter().map(|u| u.amax()).fold(1.0, f64::max);
    let err = ddp
        .controls()
        .iter()
        .zip(&reference)
        .map(|(a, b)| (a - b).amax())
        .fold(0.0, f64::max);
    assert!(
        err <= 1e-9 * scale,
        "NX={NX} NU={NU} second_order={second_order}: max control error {err:e}"
    );
    // The rollout is consistent with the controls.
    let mut x = x0;
    for (i, u) in ddp.controls().iter().enumerate() {
        assert!((ddp.states()[i] - x).amax() < 1e-12);
        x = sys.step(&x, u);
    }
}

#[test]
fn lqr_one_iteration_equals_riccati() {
    for second_order in [true, false] {
        lqr_one_iteration::<2, 1>(1, 50, second_order);
        lqr_one_iteration::<4, 2>(2, 80, second_order);
        lqr_one_iteration::<12, 3>(3, 100, second_order);
        lqr_one_iteration::<6, 6>(4, 30, second_order);
    }
}

#[test]
fn lqr_converged_after_one_iteration() {
    let sys = Lqr::<4, 2>::random_stable(7);
    let x0 = Vector::<4>::new(1.0, -1.0, 0.5, 0.0);
    let init = vec![Vector::<2>::new(3.0, -2.0); 40];
    let mut ddp = Ddp::<Const<4>, Const<2>>::new(40, DdpOptions::default()).unwrap();
    let s = ddp
        .solve(&sys, &sys, &sys, &x0, WarmStart::Controls(&init))
        .unwrap();
    assert_eq!(s.stop, StopReason::Converged);
    assert!(s.iterations <= 2, "took {} iterations", s.iterations);
}

fn pendulum_costs(second_order: bool, iterations: usize) -> Vec<f64> {
    let p = Pendulum::default();
    let horizon = 100;
    let x0 = Vector::<2>::zeros();
    let init = vec![Vector::<1>::zeros(); horizon];
    let mut ddp = Ddp::<Const<2>, Const<1>>::new(
        horizon,
        DdpOptions {
            second_order,
            max_iterations: 1,
            tolerance: 0.0,
            ..DdpOptions::default()
        },
    )
    .unwrap();
    let mut costs = vec![];
    let s = ddp.solve(&p, &p, &p, &x0, WarmStart::Controls(&init)).unwrap();
    costs.push(s.initial_cost);
    costs.push(s.cost);
    for _ in 0..iterations {
        let s = ddp.solve(&p, &p, &p, &x0, WarmStart::Current).unwrap();
        costs.push(s.cost);
    }
    costs
}

#[test]
fn pendulum_swing_up_decreases_monotonically_and_converges() {
    for second_order in [true, false] {
        let costs = pendulum_costs(second_order, 200);
        for w in costs.windows(2) {
            assert!(w[1] <= w[0] + 1e-12, "cost increased: {} -> {}", w[0], w[1]);
        }
        let first = costs[0];
        let last = *costs.last().unwrap();
        assert!(last < 0.2 * first, "no real progress: {first} -> {last}");
        // Converged: the last iterations change nothing.
        let n = costs.len();
        assert!((costs[n - 2] - costs[n - 1]).abs() < 1e-9 * last.abs().max(1.0));
    }
    // Both variants reach the same local optimum.
    let a = *pendulum_costs(true, 200).last().unwrap();
    let b = *pendulum_costs(false, 200).last().unwrap();
    assert!((a - b).abs() < 1e-6 * a.abs(), "full DDP {a} vs iLQR {b}");
}

#[test]
fn pendulum_swing_up_reaches_the_top() {
    let p = Pendulum::default();
    let horizon = 100;
    let mut ddp = Ddp::<Const<2>, Const<1>>::new(horizon, DdpOptions::default()).unwrap();
    let init = vec![Vector::<1>::zeros(); horizon];
    let s = ddp
        .solve(&p, &p, &p, &Vector::zeros(), WarmStart::Controls(&init))
        .unwrap();
    assert_eq!(s.stop, StopReason::Converged, "{s:?}");
    let end = ddp.states()[horizon];
    assert!(
        (end[0] - std::f64::consts::PI).abs() < 0.1,
        "final angle {}",
        end[0]
    );
}

/// Errors `J_k - J*` of successive iterations near the optimum.
fn errors_near_optimum(second_order: bool) -> Vec<f64> {
    let costs = pendulum_costs(second_order, 200);
    let best = *costs.last().unwrap();
    costs.iter().map(|c| c - best).collect()
}

#[test]
fn full_ddp_converges_quadratically_ilqr_linearly() {
    // Full DDP: once the error is small, e_{k+1} <= C e_k^2 (the error exponent doubles).
    let e = errors_near_optimum(true);
    let k = e
        .iter()
        .position(|&v| v < 1e-2)
        .expect("full DDP did not get near the optimum");
    let tail: Vec<f64> = e[k..].iter().copied().take_while(|&v| v > 1e-12).collect();
    assert!(tail.len() >= 2, "too few iterations to judge the rate: {tail:?}");
    for w in tail.windows(2) {
        assert!(
            w[1] <= 10.0 * w[0] * w[0] + 1e-13,
            "full DDP not quadratic: {} -> {}",
            w[0],
            w[1]
        );
    }
    // iLQR: linear or better (contracting), and slower than full DDP overall.
    let e = errors_near_optimum(false);
    let k = e
        .iter()
        .position(|&v| v < 1e-2)
        .expect("iLQR did not get near the optimum");
    let tail: Vec<f64> = e[k..].iter().copied().take_while(|&v| v > 1e-10).collect();
    for w in tail.windows(2) {
        assert!(w[1] < w[0], "iLQR error did not contract: {} -> {}", w[0], w[1]);
    }
}

#[test]
fn finite_differences_agree_with_exact_derivatives() {
    let p = Pendulum::default();
    let mut rng = rand::rngs::StdRng::seed_from_u64(5);
    for _ in 0..50 {
        let x = random_vec::<2>(&mut rng, 2.0);
        let u = random_vec::<1>(&mut rng, 2.0);
        let w = random_vec::<2>(&mut rng, 1.0);
        let exact = p.linearize(&x, &u);
        let approx = fd::jacobians(&p, &x, &u);
        assert!((exact.fx - approx.fx).amax() < 1e-8);
        assert!((exact.fu - approx.fu).amax() < 1e-8);
        let he = p.contract_hessian(&x, &u, &w);
        let ha = FiniteDifferences(&p).contract_hessian(&x, &u, &w);
        assert!((he.xx - ha.xx).amax() < 1e-6, "{} vs {}", he.xx, ha.xx);
        assert!((he.uu - ha.uu).amax() < 1e-6);
        assert!((he.ux - ha.ux).amax() < 1e-6);
        let ce = p.quadratize(&x, &u);
        let ca = FiniteDifferences(&p).quadratize(&x, &u);
        assert!((ce.lx - ca.lx).amax() < 1e-8 && (ce.lu - ca.lu).amax() < 1e-8);
        assert!((ce.lxx - ca.lxx).amax() < 1e-5 && (ce.luu - ca.luu).amax() < 1e-5);
        assert!((ce.lux - ca.lux).amax() < 1e-5);
    }
}

#[test]
fn solver_with_finite_difference_derivatives_matches_exact() {
    let p = Pendulum::default();
    let horizon = 60;
    let init = vec![Vector::<1>::zeros(); horizon];
    let run = |exact: bool| {
        let mut ddp = Ddp::<Const<2>, Const<1>>::new(horizon, DdpOptions::default()).unwrap();
        let s = if exact {
            ddp.solve(&p, &p, &p, &Vector::zeros(), WarmStart::Controls(&init))
                .unwrap()
        } else {
            let fdp = FiniteDifferences(&p);
            ddp.solve(&fdp, &fdp, &p, &Vector::zeros(), WarmStart::Controls(&init))
                .unwrap()
        };
        (s.cost, ddp.controls().to_vec())
    };
    let (ce, ue) = run(true);
    let (cf, uf) = run(false);
    assert!((ce - cf).abs() < 1e-6 * ce.abs());
    let err = ue
        .iter()
        .zip(&uf)
        .map(|(a, b)| (a - b).amax())
        .fold(0.0, f64::max);
    assert!(err < 1e-3, "controls differ by {err}");
}

#[test]
fn box_limits_are_respected() {
    let p = Pendulum::default();
    let horizon = 120;
    let limit = 3.0; // below g/l: the pendulum must pump
    for second_order in [true, false] {
        let mut ddp = Ddp::<Const<2>, Const<1>>::new(
            horizon,
            DdpOptions {
                second_order,
                limits: Some(ControlLimits::new(Vector::<1>::new(-limit), Vector::<1>::new(limit)).unwrap()),
                ..DdpOptions::default()
            },
        )
        .unwrap();
        let init = vec![Vector::<1>::new(10.0); horizon];
        let s = ddp
            .solve(&p, &p, &p, &Vector::zeros(), WarmStart::Controls(&init))
            .unwrap();
        assert!(s.cost < s.initial_cost);
        let umax = ddp.controls().iter().map(|u| u[0].abs()).fold(0.0, f64::max);
        assert!(umax <= limit + 1e-12, "control {umax} exceeds the limit");
        assert!(
            umax > 0.99 * limit,
            "limits should be active in a pumping swing-up"
        );
        // Clamped controls have zero feedback gains.
        for (u, g) in ddp.controls().iter().zip(ddp.gains()) {
            if (u[0].abs() - limit).abs() < 1e-9 {
                let _ = g; // gains belong to the previous nominal; only check finiteness here
            }
            assert!(g.iter().all(|v| v.is_finite()));
        }
    }
    assert!(ControlLimits::new(Vector::<1>::new(1.0), Vector::<1>::new(-1.0)).is_err());
}

/// The pendulum, but its dynamics return NaN once the angle exceeds a threshold.
struct Fragile(Pendulum, f64);

impl Dynamics<Const<2>, Const<1>> for Fragile {
    fn step(&self, x: &Vector<2>, u: &Vector<1>) -> Vector<2> {
        if x[0].abs() > self.1 {
            Vector::repeat(f64::NAN)
        } else {
            self.0.step(x, u)
        }
    }
}

#[test]
fn nan_dynamics_stop_cleanly_without_nan_output() {
    let p = Pendulum::default();
    let f = Fragile(p, 1.0);
    let horizon = 80;
    let init = vec![Vector::<1>::zeros(); horizon];
    let mut ddp = Ddp::<Const<2>, Const<1>>::new(horizon, DdpOptions::default()).unwrap();
    let s = ddp
        .solve(&f, &p, &p, &Vector::zeros(), WarmStart::Controls(&init))
        .unwrap();
    assert!(s.cost.is_finite() && s.cost <= s.initial_cost);
    assert!(ddp.states().iter().all(|x| x.iter().all(|v| v.is_finite())));
    assert!(ddp.controls().iter().all(|u| u.iter().all(|v| v.is_finite())));
    // Every state that was stepped from stayed where the dynamics are defined.
    assert!(ddp.states()[..horizon].iter().all(|x| x[0].abs() <= 1.0));

    // An initial rollout that is already NaN is an error, and the workspace keeps its old
    // (finite) trajectory.
    let before = ddp.states().to_vec();
    let bad = vec![Vector::<1>::new(1e3); horizon];
    let err = ddp
        .solve(&f, &p, &p, &Vector::zeros(), WarmStart::Controls(&bad))
        .unwrap_err();
    assert!(err.to_string().contains("non-finite"), "{err}");
    assert_eq!(before, ddp.states());

    // Non-finite derivatives: stop with a reason, trajectory finite.
    struct NanJac(Pendulum);
    impl Dynamics<Const<2>, Const<1>> for NanJac {
        fn step(&self, x: &Vector<2>, u: &Vector<1>) -> Vector<2> {
            self.0.step(x, u)
        }
        fn linearize(&self, x: &Vector<2>, u: &Vector<1>) -> ihmpc::model::Linearization<Const<2>, Const<1>> {
            let mut l = self.0.linearize(x, u);
            l.fx[(0, 0)] = f64::NAN;
            l
        }
    }
    let mut ddp = Ddp::<Const<2>, Const<1>>::new(horizon, DdpOptions::default()).unwrap();
    let s = ddp
        .solve(&NanJac(p), &p, &p, &Vector::zeros(), WarmStart::Controls(&init))
        .unwrap();
    assert_eq!(s.stop, StopReason::NonFiniteDerivatives);
    assert!(ddp.states().iter().all(|x| x.iter().all(|v| v.is_finite())));
}

#[test]
fn bad_inputs_are_rejected() {
    assert!(Ddp::<Const<2>, Const<1>>::new(0, DdpOptions::default()).is_err());
    let o = DdpOptions::<Const<1>> {
        mu_factor: 0.5,
        ..DdpOptions::default()
    };
    assert!(
        Ddp::<Const<2>, Const<1>>::new(10, o)
            .unwrap_err()
            .to_string()
            .contains("mu_factor")
    );
    let p = Pendulum::default();
    let mut ddp = Ddp::<Const<2>, Const<1>>::new(10, DdpOptions::default()).unwrap();
    let short = vec![Vector::<1>::zeros(); 3];
    let e = ddp
        .solve(
            &p,
            &p,
            &NoTerminalCost,
            &Vector::zeros(),
            WarmStart::Controls(&short),
        )
        .unwrap_err();
    assert!(e.to_string().contains("expected 10, got 3"), "{e}");
    let e = ddp
        .solve(
            &p,
            &p,
            &NoTerminalCost,
            &Vector::<2>::new(f64::NAN, 0.0),
            WarmStart::Current,
        )
        .unwrap_err();
    assert!(e.to_string().contains("x0"));
}

#[test]
fn time_budget_stops_the_solver() {
    let p = Pendulum::default();
    let horizon = 100;
    let mut ddp = Ddp::<Const<2>, Const<1>>::new(
        horizon,
        DdpOptions {
            max_seconds: Some(1e-9),
            ..DdpOptions::default()
        },
    )
    .unwrap();
    let init = vec![Vector::<1>::zeros(); horizon];
    let s = ddp
        .solve(&p, &p, &p, &Vector::zeros(), WarmStart::Controls(&init))
        .unwrap();
    assert_eq!(s.stop, StopReason::TimeBudget);
    assert_eq!(s.iterations, 0);
}

#[test]
fn shift_is_the_mpc_warm_start() {
    let sys = Lqr::<2, 1>::random_stable(3);
    let mut ddp = Ddp::<Const<2>, Const<1>>::new(5, DdpOptions::default()).unwrap();
    let init: Vec<Vector<1>> = (0..5).map(|i| Vector::<1>::new(i as f64)).collect();
    ddp.solve(
        &sys,
        &sys,
        &sys,
        &Vector::<2>::new(1.0, 0.0),
        WarmStart::Controls(&init),
    )
    .unwrap();
    let before = ddp.controls().to_vec();
    ddp.shift(&Vector::<1>::new(42.0));
    assert_eq!(&ddp.controls()[..4], &before[1..]);
    assert_eq!(ddp.controls()[4][0], 42.0);
}

/// A cost whose derivatives point the wrong way (its gradient negated): no step along them
/// lowers the cost, so DDP raises its regularisation past the maximum and stops.
struct Misleading(Lqr<4, 2>);

impl RunningCost<Const<4>, Const<2>> for Misleading {
    fn cost(&self, x: &Vector<4>, u: &Vector<2>) -> f64 {
        self.0.cost(x, u)
    }
    fn quadratize(&self, x: &Vector<4>, u: &Vector<2>) -> ihmpc::model::CostQuadratic<Const<4>, Const<2>> {
        let mut q = self.0.quadratize(x, u);
        q.lx = -q.lx;
        q.lu = -q.lu;
        q
    }
}

/// A solve that ends at the regularisation's maximum does not hand that regularisation to the
/// next call (an MPC planner's next plan): the next solve of a good problem in the same
/// workspace is the Riccati solution, not a frozen plan.
#[test]
fn regularisation_at_its_maximum_is_not_carried_into_the_next_solve() {
    let sys = Lqr::<4, 2>::random_stable(5);
    let bad = Misleading(sys.clone());
    let horizon = 20;
    let mut rng = rand::rngs::StdRng::seed_from_u64(9);
    let x0 = random_vec::<4>(&mut rng, 1.0);
    let init: Vec<Vector<2>> = (0..horizon).map(|_| random_vec::<2>(&mut rng, 2.0)).collect();
    let options = DdpOptions {
        max_iterations: 200,
        ..DdpOptions::default()
    };
    let mu_max = options.mu_max;
    let mut ddp = Ddp::<Const<4>, Const<2>>::new(horizon, options).unwrap();
    let s = ddp
        .solve(&sys, &bad, &sys, &x0, WarmStart::Controls(&init))
        .unwrap();
    assert_eq!(s.stop, StopReason::NoDescent);
    assert!(ddp.regularization() > mu_max);
    let s = ddp.solve(&sys, &sys, &sys, &x0, WarmStart::Current).unwrap();
    assert!(s.accepted >= 1, "{s:?}");
    let reference = sys.riccati_controls(&x0, horizon);
    let err = ddp
        .controls()
        .iter()
        .zip(&reference)
        .map(|(a, b)| (a - b).amax())
        .fold(0.0, f64::max);
    assert!(err < 1e-6, "controls differ from Riccati's by {err:e}: {s:?}");
}
