//! The solvers' runtime-sized path (`Dyn` dimensions) against oracles: the Riccati solution of
//! LQR problems, and the fixed-size path itself, bit for bit, on the LQR and on the hopper.

use ihmpc::ddp::{ControlLimits, Ddp, DdpOptions, WarmStart};
use ihmpc::model::{Const, Dyn, NoTerminalCost, RuntimeSized, Vector, VectorOf};
use ihmpc_paper::systems::hopper::{self, Hopper, HopperCost};
use ihmpc_paper::systems::lqr::Lqr;
use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};

fn random_vec<const N: usize>(rng: &mut rand::rngs::StdRng, scale: f64) -> Vector<N> {
    Vector::<N>::from_fn(|_, _| {
        let v: f64 = StandardNormal.sample(rng);
        v * scale
    })
}

fn dynamic<const N: usize>(v: &Vector<N>) -> VectorOf<Dyn> {
    VectorOf::<Dyn>::from_column_slice(v.as_slice())
}

fn options<U: ihmpc::model::Dim>(second_order: bool, max_iterations: usize) -> DdpOptions<U>
where
    ihmpc::model::DefaultAllocator: ihmpc::model::Allocator<U>,
{
    DdpOptions {
        second_order,
        max_iterations,
        ..DdpOptions::default()
    }
}

/// One DDP iteration on an LQR problem through `Dyn` sizes is the Riccati solution, and gives
/// the bits of the fixed-size workspace: for the fixed-size problem seen through
/// [`RuntimeSized`] and for the problem built with run-time sizes (`LqrOf<Dyn, Dyn>`).
fn lqr_runtime<const NX: usize, const NU: usize>(seed: u64, horizon: usize, second_order: bool) {
    let sys = Lqr::<NX, NU>::random_stable(seed);
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed + 1000);
    let x0 = random_vec::<NX>(&mut rng, 1.0);
    let init: Vec<Vector<NU>> = (0..horizon).map(|_| random_vec::<NU>(&mut rng, 5.0)).collect();
    let mut fixed = Ddp::<Const<NX>, Const<NU>>::new(horizon, options(second_order, 1)).unwrap();
    let sf = fixed
        .solve(&sys, &sys, &sys, &x0, WarmStart::Controls(&init))
        .unwrap();
    let reference = sys.riccati_controls(&x0, horizon);
    let check = |runtime: &Ddp<Dyn, Dyn>, cost: f64, what: &str| {
        let scale = reference.iter().map(|u| u.amax()).fold(1.0, f64::max);
        let err = runtime
            .controls()
            .iter()
            .zip(&reference)
            .map(|(a, b)| (a - dynamic(b)).amax())
            .fold(0.0, f64::max);
        assert!(
            err <= 1e-9 * scale,
            "{what} NX={NX} NU={NU} second_order={second_order}: max control error {err:e}"
        );
        assert_eq!(cost.to_bits(), sf.cost.to_bits(), "{what}");
        for (a, b) in runtime.controls().iter().zip(fixed.controls()) {
            assert_eq!(a.as_slice(), b.as_slice(), "{what}");
        }
        for (a, b) in runtime.gains().iter().zip(fixed.gains()) {
            assert_eq!(a.as_slice(), b.as_slice(), "{what}");
        }
        for (a, b) in runtime.value_hessians().iter().zip(fixed.value_hessians()) {
            assert_eq!(a.as_slice(), b.as_slice(), "{what}");
        }
    };
    let init_dyn: Vec<VectorOf<Dyn>> = init.iter().map(dynamic).collect();
    let (x0_dyn, warm) = (dynamic(&x0), WarmStart::Controls(&init_dyn));
    let mut runtime = Ddp::with_dims(Dyn(NX), Dyn(NU), horizon, options(second_order, 1)).unwrap();
    let wrapped = RuntimeSized::<_, NX, NU>::new(sys.clone());
    let sr = runtime
        .solve(&wrapped, &wrapped, &wrapped, &x0_dyn, warm)
        .unwrap();
    assert_eq!(sr.accepted, 1);
    check(&runtime, sr.cost, "RuntimeSized");
    let native = sys.runtime_sized();
    let mut runtime = Ddp::with_dims(Dyn(NX), Dyn(NU), horizon, options(second_order, 1)).unwrap();
    let sn = runtime.solve(&native, &native, &native, &x0_dyn, warm).unwrap();
    assert_eq!(sn.accepted, 1);
    check(&runtime, sn.cost, "LqrOf<Dyn, Dyn>");
}

#[test]
fn runtime_sized_lqr_equals_riccati_and_the_fixed_size_bits() {
    for second_order in [true, false] {
        lqr_runtime::<2, 1>(1, 50, second_order);
        lqr_runtime::<12, 3>(3, 100, second_order);
        lqr_runtime::<6, 6>(4, 30, second_order);
    }
}

#[test]
fn runtime_sized_workspace_refuses_wrong_sizes_with_the_field_named() {
    let sys = RuntimeSized::<_, 4, 2>::new(Lqr::<4, 2>::random_stable(2));
    let error = |ddp: &mut Ddp<Dyn, Dyn>, x0: usize, warm: WarmStart<'_, Dyn, Dyn>| {
        ddp.solve(&sys, &sys, &NoTerminalCost, &VectorOf::<Dyn>::zeros(x0), warm)
            .unwrap_err()
            .to_string()
    };
    let mut ddp = Ddp::with_dims(Dyn(4), Dyn(2), 10, DdpOptions::default()).unwrap();
    let err = error(&mut ddp, 3, WarmStart::Current);
    assert!(
        err.contains("initial state x0") && err.contains("expected 4, got 3"),
        "{err}"
    );
    let bad = vec![VectorOf::<Dyn>::zeros(1); 10];
    let err = error(&mut ddp, 4, WarmStart::Controls(&bad));
    assert!(err.contains("warm start controls"), "{err}");
    let mut small = Ddp::with_dims(Dyn(3), Dyn(2), 10, DdpOptions::default()).unwrap();
    let err = error(&mut small, 3, WarmStart::Current);
    assert!(err.contains("dynamics") && err.contains("4 states"), "{err}");
    assert!(Ddp::<Dyn, Dyn>::with_dims(Dyn(0), Dyn(2), 10, DdpOptions::default()).is_err());
    let limits = ControlLimits::new(VectorOf::<Dyn>::zeros(3), VectorOf::<Dyn>::zeros(3)).unwrap();
    let options = DdpOptions {
        limits: Some(limits),
        ..DdpOptions::default()
    };
    let err = Ddp::with_dims(Dyn(4), Dyn(2), 10, options)
        .unwrap_err()
        .to_string();
    assert!(err.contains("control_limits"), "{err}");
}

/// Plain MPC on the hopper (its own plant, torque limits through the box QP, full DDP) gives
/// the same bits through both kinds of sizes over 2 s of closed loop.
#[test]
fn runtime_sized_hopper_mpc_gives_the_fixed_size_bits() {
    let plant = Hopper::paper();
    let task = HopperCost::paper(&plant);
    let horizon = 10;
    let limit = 200.0;
    let fixed_opts = DdpOptions {
        limits: Some(ControlLimits::new(Vector::repeat(-limit), Vector::repeat(limit)).unwrap()),
        ..options(true, 2)
    };
    let dyn_opts = DdpOptions {
        limits: Some(
            ControlLimits::new(
                VectorOf::<Dyn>::repeat(2, -limit),
                VectorOf::<Dyn>::repeat(2, limit),
            )
            .unwrap(),
        ),
        ..options(true, 2)
    };
    let mut fixed = Ddp::<Const<{ hopper::NX }>, Const<{ hopper::NU }>>::new(horizon, fixed_opts).unwrap();
    let mut runtime = Ddp::with_dims(Dyn(hopper::NX), Dyn(hopper::NU), horizon, dyn_opts).unwrap();
    let dyn_plant = RuntimeSized::<_, { hopper::NX }, { hopper::NU }>::new(&plant);
    let dyn_task = RuntimeSized::<_, { hopper::NX }, { hopper::NU }>::new(&task);
    // Standing and barely tilted.
    let mut x = Vector::<{ hopper::NX }>::from_column_slice(&[
        -0.113234, 0.07, -0.036035, -0.00987, 0.046947, 0.0, 0.0, 0.0, 0.0, 0.0,
    ]);
    let mut xd = dynamic(&x);
    let zeros_f = vec![Vector::<{ hopper::NU }>::zeros(); horizon];
    let zeros_d = vec![VectorOf::<Dyn>::zeros(hopper::NU); horizon];
    for step in 0..100 {
        let (wf, wd) = if step == 0 {
            (WarmStart::Controls(&zeros_f), WarmStart::Controls(&zeros_d))
        } else {
            (WarmStart::Current, WarmStart::Current)
        };
        let sf = fixed.solve(&plant, &task, &NoTerminalCost, &x, wf).unwrap();
        let sd = runtime
            .solve(&dyn_plant, &dyn_task, &NoTerminalCost, &xd, wd)
            .unwrap();
        assert_eq!(sf.cost.to_bits(), sd.cost.to_bits(), "step {step}");
        assert_eq!(sf.iterations, sd.iterations);
        let u = fixed.controls()[0];
        let ud = runtime.controls()[0].clone();
        assert_eq!(u.as_slice(), ud.as_slice(), "step {step}");
        x = ihmpc::model::Dynamics::step(&plant, &x, &u);
        xd = ihmpc::model::Dynamics::step(&dyn_plant, &xd, &ud);
        assert_eq!(x.as_slice(), xd.as_slice(), "step {step}");
        fixed.shift(&u);
        runtime.shift(&ud);
    }
}

/// The limit-cycle optimiser of §III-B through `Dyn` sizes: the 2D problem's cycle and its
/// value models agree with the fixed-size path's to rounding (the block factorisation of
/// runtime-sized blocks multiplies in another order), and the sizes are checked.
#[test]
fn runtime_sized_cycle_and_value_fit_match_the_fixed_size_path() {
    use ihmpc::cycle::{self, CycleOptions, Ring};
    use ihmpc::value::{self, ValueFitOptions};
    use ihmpc_paper::experiments::point2d::{self, Point2dConfig};
    let config = Point2dConfig::default();
    let p = &config.problem;
    let n = config.period_steps;
    let circle = point2d::initial_ring(n);
    let (fixed, _) = cycle::optimize(p, p, &circle, &CycleOptions::default()).unwrap();
    let rp = RuntimeSized::<_, 2, 1>::new(*p);
    let ring = Ring::periodic(circle.states.iter().map(dynamic).collect());
    let (runtime, report) = cycle::optimize(&rp, &rp, &ring, &CycleOptions::new(Dyn(2))).unwrap();
    assert!(report.stop != cycle::StopReason::NonFinite);
    assert_eq!(runtime.len(), fixed.len());
    let gap = fixed
        .states
        .iter()
        .zip(&runtime.states)
        .map(|(a, b)| (dynamic(a) - b).amax())
        .fold(0.0, f64::max);
    assert!(gap < 1e-9, "cycle states differ by {gap:e}");
    assert!((fixed.average_cost - runtime.average_cost).abs() < 1e-9 * fixed.average_cost.abs().max(1.0));
    assert!(runtime.max_dynamics_residual < 1e-6);
    // The value fit on the runtime-sized cycle (with the cost convexified, as the 2D
    // experiment starts it: its ring cost is not convex inside the ring).
    let fit = ValueFitOptions {
        convexify_cost: true,
        ..ValueFitOptions::default()
    };
    let (vf, _) = value::backward_integration(p, p, &fixed, &fit).unwrap();
    let (vr, _) = value::backward_integration(&rp, &rp, &runtime, &fit).unwrap();
    let vgap = vf
        .vxx
        .iter()
        .zip(&vr.vxx)
        .map(|(a, b)| (a - b).iter().fold(0.0f64, |m, v| m.max(v.abs())))
        .fold(0.0, f64::max);
    let vscale = vf.vxx.iter().map(|h| h.amax()).fold(1.0, f64::max);
    assert!(
        vgap < 1e-6 * vscale,
        "value Hessians differ by {vgap:e} (scale {vscale:e})"
    );
    // A ring of the wrong state size, and options of the wrong size, are refused by name.
    let short = Ring::periodic(vec![VectorOf::<Dyn>::zeros(3); n]);
    let e = cycle::optimize(&rp, &rp, &short, &CycleOptions::new(Dyn(2)))
        .unwrap_err()
        .to_string();
    assert!(e.contains("init.shift"), "{e}");
    let e = cycle::optimize(&rp, &rp, &ring, &CycleOptions::new(Dyn(3)))
        .unwrap_err()
        .to_string();
    assert!(e.contains("inverse_dynamics.weights"), "{e}");
}
