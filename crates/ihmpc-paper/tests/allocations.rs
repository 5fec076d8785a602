//! The hot loops allocate nothing once their workspaces are sized, with the sizes fixed at
//! compile time or given at run time (`Dyn`): a DDP iteration (with and without the box QP of
//! control limits), an IHMPC planning call and a Levenberg-Marquardt step of the limit-cycle
//! optimiser. The oracle counts the heap allocations of this thread: the same work done for
//! `k` and for `2k` iterations (or steps) must allocate the same number of times.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use ihmpc::controller::{Ihmpc, IhmpcOptions};
use ihmpc::cycle::{self, CycleOptions, LimitCycle, Ring};
use ihmpc::ddp::{ControlLimits, Ddp, DdpOptions, WarmStart};
use ihmpc::model::{Dyn, NoTerminalCost, RuntimeSized, Vector, VectorOf};
use ihmpc::value::{self, ValueFitOptions};
use ihmpc_paper::experiments::point2d::{self, Point2dConfig};
use ihmpc_paper::systems::lqr::Lqr;

thread_local! {
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

/// The system allocator, counting the allocations made by each thread.
struct Counting;

// SAFETY: every method forwards its arguments unchanged to `System`, which implements
// `GlobalAlloc` soundly, so the layout and pointer contracts the caller upholds are the ones
// `System` needs. The counter is a const-initialised thread-local `Cell<u64>` without a
// destructor: reading and writing it never allocates (no re-entry into the allocator), and
// `try_with` returns an error instead of panicking when the thread-local is already gone.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
        // SAFETY: forwarded unchanged (see the impl's comment).
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
        // SAFETY: forwarded unchanged.
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
        // SAFETY: forwarded unchanged.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: forwarded unchanged.
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Heap allocations this thread makes while running `f`.
fn allocations<R>(f: impl FnOnce() -> R) -> (u64, R) {
    let before = ALLOCATIONS.with(Cell::get);
    let r = f();
    (ALLOCATIONS.with(Cell::get) - before, r)
}

fn dynamic<const N: usize>(v: &Vector<N>) -> VectorOf<Dyn> {
    VectorOf::<Dyn>::from_column_slice(v.as_slice())
}

/// Options that run exactly `iterations` DDP iterations (no convergence stop).
fn ddp_options(iterations: usize, second_order: bool, limits: Option<ControlLimits<Dyn>>) -> DdpOptions<Dyn> {
    DdpOptions {
        max_iterations: iterations,
        tolerance: 0.0,
        second_order,
        limits,
        ..DdpOptions::default()
    }
}

/// DDP on a random 12 x 3 LQR through `Dyn` sizes: `k` more iterations allocate nothing more,
/// for iLQR and full DDP, with and without control limits (the box QP).
#[test]
fn runtime_sized_ddp_iterations_allocate_nothing() {
    const NX: usize = 12;
    const NU: usize = 3;
    let sys = RuntimeSized::<_, NX, NU>::new(Lqr::<NX, NU>::random_stable(3));
    let horizon = 50;
    let x0 = VectorOf::<Dyn>::from_fn(NX, |i, _| 1.0 + 0.1 * i as f64);
    let init = vec![VectorOf::<Dyn>::repeat(NU, 2.0); horizon];
    for second_order in [false, true] {
        for limited in [false, true] {
            let limits = limited.then(|| {
                ControlLimits::new(
                    VectorOf::<Dyn>::repeat(NU, -0.5),
                    VectorOf::<Dyn>::repeat(NU, 0.5),
                )
                .unwrap()
            });
            let count = |iterations: usize| {
                let mut ddp = Ddp::with_dims(
                    Dyn(NX),
                    Dyn(NU),
                    horizon,
                    ddp_options(iterations, second_order, limits.clone()),
                )
                .unwrap();
                // The first solve sizes everything the model's methods keep; the count is of
                // the second one, warm-started from the first.
                ddp.solve(&sys, &sys, &NoTerminalCost, &x0, WarmStart::Controls(&init))
                    .unwrap();
                let (n, s) = allocations(|| {
                    ddp.solve(&sys, &sys, &NoTerminalCost, &x0, WarmStart::Current)
                        .unwrap()
                });
                assert_eq!(
                    s.iterations, iterations,
                    "second order {second_order}, limits {limited}"
                );
                // A warm start from given controls copies them into the workspace's vectors.
                let (n_controls, s) = allocations(|| {
                    ddp.solve(&sys, &sys, &NoTerminalCost, &x0, WarmStart::Controls(&init))
                        .unwrap()
                });
                assert_eq!(s.iterations, iterations);
                assert_eq!(
                    n_controls, n,
                    "second order {second_order}, limits {limited}: a warm start from controls allocates {n_controls} times, from the current plan {n}"
                );
                n
            };
            let (few, many) = (count(2), count(6));
            assert_eq!(
                few, many,
                "second order {second_order}, limits {limited}: 2 iterations allocate {few} times, 6 iterations {many}"
            );
        }
    }
}

/// The 2D problem's limit cycle and value models with `Dyn` sizes.
fn runtime_sized_point2d() -> (
    RuntimeSized<ihmpc_paper::systems::point2d::Point2d, 2, 1>,
    LimitCycle<Dyn, Dyn>,
    Ring<Dyn>,
) {
    let config = Point2dConfig::default();
    let p = config.problem;
    let rp = RuntimeSized::<_, 2, 1>::new(p);
    let circle = point2d::initial_ring(config.period_steps);
    let ring = Ring::periodic(circle.states.iter().map(dynamic).collect());
    let (cycle, _) = cycle::optimize(&rp, &rp, &ring, &CycleOptions::new(Dyn(2))).unwrap();
    (rp, cycle, ring)
}

/// IHMPC (§V) on the 2D problem through `Dyn` sizes: after the first call, each planning call
/// (shift, warm start, DDP iterations, the terminal models of the nearest point or of the soft
/// phase) allocates nothing.
#[test]
fn runtime_sized_ihmpc_planning_calls_allocate_nothing() {
    let (rp, cycle, _) = runtime_sized_point2d();
    let fit = ValueFitOptions {
        convexify_cost: true,
        ..ValueFitOptions::default()
    };
    let (model, _) = value::backward_integration(&rp, &rp, &cycle, &fit).unwrap();
    let soft = ihmpc::controller::SoftPhase {
        window: 2,
        temperature: 0.1,
    };
    for (restart_every_step, soft_phase) in [(false, None), (true, None), (false, Some(soft))] {
        let options = IhmpcOptions::<Dyn> {
            horizon: 12,
            ddp: ddp_options(3, false, None),
            terminal: ihmpc::controller::Terminal::Value,
            terminal_hessian_scale: 1.0,
            restart_every_step,
        };
        let mut planner = Ihmpc::new(rp, rp, model.clone(), options).unwrap();
        planner.set_soft_phase(soft_phase).unwrap();
        let mut x = VectorOf::<Dyn>::from_column_slice(&[0.7, -0.4]);
        planner.plan(&x).unwrap();
        for step in 0..20 {
            let (n, _) = allocations(|| planner.plan(&x).unwrap());
            assert_eq!(
                n, 0,
                "restart {restart_every_step}, soft phase {soft_phase:?}: planning call {step} allocated {n} times"
            );
            let u = planner.action(&x);
            x = ihmpc::model::Dynamics::step(&rp, &x, &u);
        }
    }
}

/// The limit-cycle optimiser (§III-B) through `Dyn` sizes: more Levenberg-Marquardt iterations
/// (residuals, inverse dynamics, the cyclic block factorisation, the trial steps) allocate
/// nothing more.
#[test]
fn runtime_sized_cycle_iterations_allocate_nothing() {
    let (rp, _, ring) = runtime_sized_point2d();
    let count = |iterations: usize| {
        let options = CycleOptions::<Dyn, Dyn> {
            lambdas: vec![1.0],
            max_iterations: iterations,
            gradient_tolerance: 0.0,
            objective_tolerance: 0.0,
            step_tolerance: 0.0,
            residual_tolerance: 0.0,
            ..CycleOptions::new(Dyn(2))
        };
        let (n, (_, report)) = allocations(|| cycle::optimize(&rp, &rp, &ring, &options).unwrap());
        assert_eq!(
            report.stages[0].iterations, iterations,
            "{:?}",
            report.stages[0].stop
        );
        n
    };
    let (few, many) = (count(3), count(9));
    assert_eq!(
        few, many,
        "3 iterations allocate {few} times, 9 iterations {many}"
    );
}
