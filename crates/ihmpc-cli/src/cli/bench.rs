//! `ihmpc bench`: micro-benchmarks that print one JSON object.

use anyhow::{Result, bail};
use clap::{Args, Subcommand, ValueEnum};
use ihmpc::ddp::kernels::{add_assign, dot};
use ihmpc::ddp::{Ddp, DdpOptions, WarmStart};
use ihmpc::model::{Alloc, Const, DefaultAllocator, Dim, Dyn, MatrixOf, VectorOf};
use ihmpc::model::{
    Contraction, CostQuadratic, Dynamics, Linearization, Matrix, RunningCost, TerminalCost, Vector,
};
use ihmpc_paper::systems::lqr::{Lqr, LqrOf};
use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use serde_json::json;
use std::time::Instant;

/// Benchmarks.
#[derive(Args, Debug)]
pub struct BenchArgs {
    #[command(subcommand)]
    command: BenchCommand,
}

#[derive(Subcommand, Debug)]
enum BenchCommand {
    /// One DDP iteration (derivatives, backward pass, forward pass with line search) on an LQR
    /// problem (random stable, or Crocoddyl's `ActionModelLQR`); prints the median over many
    /// repeats after warm-up.
    Lqr(LqrArgs),
    /// One hopper step and its Jacobians (f_x, f_u), in flight and in ground contact.
    Hopper(super::hopper::HopperBenchArgs),
}

/// Which DDP variant to time.
#[derive(Clone, Copy, Debug, ValueEnum)]
enum Variant {
    /// Full second-order DDP (tensor terms of eqs. 11c-e; zero for linear dynamics).
    Ddp,
    /// Gauss-Newton / iLQR.
    Ilqr,
}

/// Which LQR problem to time.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
enum Problem {
    /// `Lqr::random_stable(seed)` from a random start with random controls.
    Random,
    /// Crocoddyl's `ActionModelLQR(nx, nu)`: `A = I`, `B = [I; 0]`, stage cost
    /// `1/2 |x|^2 + 1/2 |u|^2 + sum x + sum u`, terminal cost `1/2 |x|^2 + sum x`, from
    /// `x0 = linspace(-1, 1, nx)` with zero controls (bench/crocoddyl/README.md).
    Crocoddyl,
}

#[derive(Args, Debug)]
struct LqrArgs {
    /// State dimension (supported: 1-12, 16, 20, 24, 32).
    #[arg(long, default_value_t = 12)]
    nx: usize,
    /// Control dimension (supported: 1-6, 8; at most nx).
    #[arg(long, default_value_t = 3)]
    nu: usize,
    /// Number of steps.
    #[arg(long, default_value_t = 100)]
    horizon: usize,
    /// Timed repeats.
    #[arg(long, default_value_t = 2000)]
    repeats: usize,
    /// Untimed warm-up repeats.
    #[arg(long, default_value_t = 200)]
    warmup: usize,
    /// Seed of the random problem and start.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// DDP variant.
    #[arg(long, value_enum, default_value_t = Variant::Ddp)]
    variant: Variant,
    /// Problem.
    #[arg(long, value_enum, default_value_t = Problem::Random)]
    problem: Problem,
}

/// Linear dynamics `x' = A x + B u` with the quadratic costs of an [`LqrOf`] plus linear terms:
/// stage cost `l + q . x + r . u`, terminal cost `l_f + q . x`, of either kind of size.
#[derive(Clone, Debug)]
struct AffineQuadratic<X: Dim, U: Dim>
where
    DefaultAllocator: Alloc<X, U>,
{
    lqr: LqrOf<X, U>,
    q: VectorOf<X>,
    r: VectorOf<U>,
}

impl<const NX: usize, const NU: usize> AffineQuadratic<Const<NX>, Const<NU>> {
    /// `ActionModelLQR(NX, NU)`: `A = I`, `B = [I; 0]`, `Q = R = Qf = I`, `q = r = 1`.
    fn crocoddyl() -> Self {
        AffineQuadratic {
            lqr: Lqr {
                a: Matrix::identity(),
                b: Matrix::identity(),
                q: Matrix::identity(),
                r: Matrix::identity(),
                qf: Matrix::identity(),
            },
            q: Vector::repeat(1.0),
            r: Vector::repeat(1.0),
        }
    }

    /// The same problem with run-time sizes.
    fn runtime_sized(&self) -> AffineQuadratic<Dyn, Dyn> {
        AffineQuadratic {
            lqr: self.lqr.runtime_sized(),
            q: VectorOf::<Dyn>::from_column_slice(self.q.as_slice()),
            r: VectorOf::<Dyn>::from_column_slice(self.r.as_slice()),
        }
    }
}

impl<X: Dim, U: Dim> Dynamics<X, U> for AffineQuadratic<X, U>
where
    DefaultAllocator: Alloc<X, U>,
    Self: Sync,
    LqrOf<X, U>: Sync,
{
    fn dims(&self) -> (X, U) {
        self.lqr.dims()
    }
    fn step(&self, x: &VectorOf<X>, u: &VectorOf<U>) -> VectorOf<X> {
        self.lqr.step(x, u)
    }
    fn step_into(&self, x: &VectorOf<X>, u: &VectorOf<U>, out: &mut VectorOf<X>) {
        self.lqr.step_into(x, u, out)
    }
    fn linearize(&self, x: &VectorOf<X>, u: &VectorOf<U>) -> Linearization<X, U> {
        self.lqr.linearize(x, u)
    }
    fn contract_hessian(&self, x: &VectorOf<X>, u: &VectorOf<U>, w: &VectorOf<X>) -> Contraction<X, U> {
        self.lqr.contract_hessian(x, u, w)
    }
    fn contract_hessian_into(
        &self,
        x: &VectorOf<X>,
        u: &VectorOf<U>,
        w: &VectorOf<X>,
        out: &mut Contraction<X, U>,
    ) {
        self.lqr.contract_hessian_into(x, u, w, out)
    }
    fn linearize_into(&self, x: &VectorOf<X>, u: &VectorOf<U>, out: &mut Linearization<X, U>) {
        self.lqr.linearize_into(x, u, out)
    }
    fn is_affine(&self) -> bool {
        true
    }
}

impl<X: Dim, U: Dim> RunningCost<X, U> for AffineQuadratic<X, U>
where
    DefaultAllocator: Alloc<X, U>,
    Self: Sync,
    LqrOf<X, U>: Sync,
{
    fn cost(&self, x: &VectorOf<X>, u: &VectorOf<U>) -> f64 {
        RunningCost::cost(&self.lqr, x, u) + self.linear_terms(x, u)
    }
    fn quadratize(&self, x: &VectorOf<X>, u: &VectorOf<U>) -> CostQuadratic<X, U> {
        let mut out = RunningCost::quadratize(&self.lqr, x, u);
        self.add_linear_terms(x, u, &mut out);
        out
    }
    fn quadratize_into(&self, x: &VectorOf<X>, u: &VectorOf<U>, out: &mut CostQuadratic<X, U>) {
        RunningCost::quadratize_into(&self.lqr, x, u, out);
        self.add_linear_terms(x, u, out);
    }
}

impl<X: Dim, U: Dim> AffineQuadratic<X, U>
where
    DefaultAllocator: Alloc<X, U>,
{
    /// `q . x + r . u`.
    fn linear_terms(&self, x: &VectorOf<X>, u: &VectorOf<U>) -> f64 {
        dot(self.q.as_slice(), x.as_slice()) + dot(self.r.as_slice(), u.as_slice())
    }

    fn add_linear_terms(&self, x: &VectorOf<X>, u: &VectorOf<U>, out: &mut CostQuadratic<X, U>) {
        out.l += self.linear_terms(x, u);
        add_assign(&mut out.lx, &self.q);
        add_assign(&mut out.lu, &self.r);
    }
}

impl<X: Dim, U: Dim> TerminalCost<X> for AffineQuadratic<X, U>
where
    DefaultAllocator: Alloc<X, U>,
    Self: Sync,
    LqrOf<X, U>: Sync,
{
    fn cost(&self, x: &VectorOf<X>) -> f64 {
        TerminalCost::cost(&self.lqr, x) + dot(self.q.as_slice(), x.as_slice())
    }
    fn quadratize(&self, x: &VectorOf<X>) -> (f64, VectorOf<X>, MatrixOf<X, X>) {
        let (l, lx, lxx) = TerminalCost::quadratize(&self.lqr, x);
        (l + dot(self.q.as_slice(), x.as_slice()), lx + &self.q, lxx)
    }
    fn quadratize_into(&self, x: &VectorOf<X>, g: &mut VectorOf<X>, h: &mut MatrixOf<X, X>) -> f64 {
        let l = TerminalCost::quadratize_into(&self.lqr, x, g, h);
        add_assign(g, &self.q);
        l + dot(self.q.as_slice(), x.as_slice())
    }
}

/// Crocoddyl 3.2.1's costs before and after one iteration on `ActionModelLQR(12, 3)` with 100
/// running nodes (bench/crocoddyl/README.md; the second is the exact optimum).
const CROCODDYL_12_3_100: (f64, f64) = (238.72727272727266, 229.04138157792877);

/// Run `ihmpc bench ...`.
pub fn run(args: BenchArgs) -> Result<()> {
    match args.command {
        BenchCommand::Lqr(a) => bench_lqr(&a),
        BenchCommand::Hopper(a) => super::hopper::bench(&a),
    }
}

use ihmpc::controller::closed_loop::quantile;

fn time_lqr<const NX: usize, const NU: usize>(a: &LqrArgs) -> Result<serde_json::Value> {
    match a.problem {
        Problem::Random => {
            let sys = Lqr::<NX, NU>::random_stable(a.seed);
            let runtime = sys.runtime_sized();
            let mut rng = rand::rngs::StdRng::seed_from_u64(a.seed.wrapping_add(1));
            let mut gauss = || -> f64 { StandardNormal.sample(&mut rng) };
            let x0 = Vector::<NX>::from_fn(|_, _| gauss());
            let init: Vec<Vector<NU>> = (0..a.horizon)
                .map(|_| Vector::<NU>::from_fn(|_, _| gauss()))
                .collect();
            time_both(a, (&sys, &runtime), &x0, &init)
        }
        Problem::Crocoddyl => {
            let sys = AffineQuadratic::<Const<NX>, Const<NU>>::crocoddyl();
            let runtime = sys.runtime_sized();
            let x0 = Vector::<NX>::from_fn(|i, _| {
                if NX == 1 {
                    -1.0
                } else {
                    -1.0 + 2.0 * i as f64 / (NX - 1) as f64
                }
            });
            let init = vec![Vector::<NU>::zeros(); a.horizon];
            let mut out = time_both(a, (&sys, &runtime), &x0, &init)?;
            if (NX, NU, a.horizon) == (12, 3, 100) {
                let (j0, j1) = CROCODDYL_12_3_100;
                let (c0, c1) = (out["initial_cost"].as_f64(), out["cost_after_iteration"].as_f64());
                let off = |c: Option<f64>, r: f64| c.is_none_or(|c| (c - r).abs() > 1e-9 * r.abs());
                if off(c0, j0) || off(c1, j1) {
                    bail!("costs {c0:?} -> {c1:?} differ from Crocoddyl's {j0} -> {j1} on the same problem");
                }
                out["crocoddyl_initial_cost"] = json!(j0);
                out["crocoddyl_cost_after_iteration"] = json!(j1);
            }
            Ok(out)
        }
    }
}

/// The timing of [`time_solve`] on the fixed-size problem, and on the same problem with
/// run-time sizes (`Dyn` dimensions, the same generic evaluation) as `runtime_sized_*` fields;
/// the two must reach the same costs, bit for bit.
fn time_both<M, D, const NX: usize, const NU: usize>(
    a: &LqrArgs,
    (sys, runtime): (&M, &D),
    x0: &Vector<NX>,
    init: &[Vector<NU>],
) -> Result<serde_json::Value>
where
    M: Dynamics<Const<NX>, Const<NU>> + RunningCost<Const<NX>, Const<NU>> + TerminalCost<Const<NX>>,
    D: Dynamics<Dyn, Dyn> + RunningCost<Dyn, Dyn> + TerminalCost<Dyn>,
{
    let (fixed, costs) = time_solve(a, sys, Const::<NX>, Const::<NU>, x0, init)?;
    let x0d = VectorOf::<Dyn>::from_column_slice(x0.as_slice());
    let initd: Vec<VectorOf<Dyn>> = init
        .iter()
        .map(|u| VectorOf::<Dyn>::from_column_slice(u.as_slice()))
        .collect();
    let (dynamic, dyn_costs) = time_solve(a, runtime, Dyn(NX), Dyn(NU), &x0d, &initd)?;
    if costs != dyn_costs {
        bail!("the runtime-sized path reached the costs {dyn_costs:?}, the fixed-size one {costs:?}");
    }
    Ok(json!({
        "benchmark": "lqr_ddp_iteration",
        "problem": format!("{:?}", a.problem).to_lowercase(),
        "nx": NX,
        "nu": NU,
        "horizon": a.horizon,
        "variant": format!("{:?}", a.variant).to_lowercase(),
        "repeats": a.repeats,
        "warmup": a.warmup,
        "median_iteration_seconds": quantile(&fixed, 0.5),
        "p10_iteration_seconds": quantile(&fixed, 0.1),
        "p90_iteration_seconds": quantile(&fixed, 0.9),
        "runtime_sized_median_iteration_seconds": quantile(&dynamic, 0.5),
        "runtime_sized_p10_iteration_seconds": quantile(&dynamic, 0.1),
        "runtime_sized_p90_iteration_seconds": quantile(&dynamic, 0.9),
        "initial_cost": costs.0,
        "cost_after_iteration": costs.1,
        "timed": "Ddp::solve with max_iterations = 1 from the same controls: rollout, derivatives, backward pass, forward pass with line search; runtime_sized_*: the same problem with Dyn dimensions (a model of run-time sizes, the same generic evaluation)",
    }))
}

/// Sorted times of one DDP iteration on `sys` (dimensions `nx`, `nu`) and the costs before
/// and after it.
fn time_solve<M, X: Dim, U: Dim>(
    a: &LqrArgs,
    sys: &M,
    nx: X,
    nu: U,
    x0: &VectorOf<X>,
    init: &[VectorOf<U>],
) -> Result<(Vec<f64>, (f64, f64))>
where
    M: Dynamics<X, U> + RunningCost<X, U> + TerminalCost<X>,
    DefaultAllocator: Alloc<X, U>,
{
    let options = DdpOptions {
        second_order: matches!(a.variant, Variant::Ddp),
        max_iterations: 1,
        ..DdpOptions::default()
    };
    let mut ddp = Ddp::with_dims(nx, nu, a.horizon, options)?;
    let mut times = Vec::with_capacity(a.repeats);
    let mut last = None;
    for r in 0..a.warmup + a.repeats {
        let t = Instant::now();
        let s = ddp.solve(sys, sys, sys, x0, WarmStart::Controls(init))?;
        let dt = t.elapsed().as_secs_f64();
        if r >= a.warmup {
            times.push(dt);
        }
        last = Some(s);
    }
    let s = last.expect("at least one repeat");
    if s.iterations != 1 || s.accepted != 1 {
        bail!("the timed solve did not perform exactly one accepted iteration: {s:?}");
    }
    times.sort_by(f64::total_cmp);
    Ok((times, (s.initial_cost, s.cost)))
}

macro_rules! dispatch_lqr {
    ($args:expr; $( ($nx:literal, $nu:literal) ),* $(,)?) => {
        match ($args.nx, $args.nu) {
            $( ($nx, $nu) => time_lqr::<$nx, $nu>($args), )*
            (nx, nu) => bail!(
                "unsupported size nx={nx}, nu={nu}: the solver is compiled for fixed sizes; \
                 nx in 1-12, 16, 20, 24, 32 and nu in 1-6, 8 with nu <= nx"
            ),
        }
    };
}

fn bench_lqr(a: &LqrArgs) -> Result<()> {
    if a.horizon == 0 {
        bail!("--horizon must be at least 1");
    }
    if a.repeats == 0 {
        bail!("--repeats must be at least 1");
    }
    let out = dispatch_lqr!(a;
        (1, 1),
        (2, 1), (2, 2),
        (3, 1), (3, 2), (3, 3),
        (4, 1), (4, 2), (4, 3), (4, 4),
        (5, 1), (5, 2), (5, 3), (5, 4), (5, 5),
        (6, 1), (6, 2), (6, 3), (6, 4), (6, 5), (6, 6),
        (7, 1), (7, 2), (7, 3), (7, 4), (7, 5), (7, 6),
        (8, 1), (8, 2), (8, 3), (8, 4), (8, 5), (8, 6), (8, 8),
        (9, 1), (9, 2), (9, 3), (9, 4), (9, 5), (9, 6), (9, 8),
        (10, 1), (10, 2), (10, 3), (10, 4), (10, 5), (10, 6), (10, 8),
        (11, 1), (11, 2), (11, 3), (11, 4), (11, 5), (11, 6), (11, 8),
        (12, 1), (12, 2), (12, 3), (12, 4), (12, 5), (12, 6), (12, 8),
        (16, 2), (16, 4), (16, 8),
        (20, 5), (20, 8),
        (24, 6), (24, 8),
        (32, 8),
    )?;
    println!("{}", serde_json::to_string(&out)?);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use ihmpc::model::fd;

    /// The Crocoddyl problem: exact derivatives agree with central differences, and one DDP
    /// iteration reaches Crocoddyl's optimum, after which no further reduction is expected.
    #[test]
    fn crocoddyl_problem_matches_crocoddyl() {
        let sys = AffineQuadratic::<Const<12>, Const<3>>::crocoddyl();
        let x = Vector::<12>::from_fn(|i, _| 0.3 * i as f64 - 1.0);
        let u = Vector::<3>::new(0.5, -1.5, 2.0);
        let exact = RunningCost::quadratize(&sys, &x, &u);
        let approx = fd::cost_quadratic(&sys, &x, &u);
        assert!((exact.l - approx.l).abs() < 1e-12);
        assert!((exact.lx - approx.lx).amax() < 1e-7 && (exact.lu - approx.lu).amax() < 1e-7);
        assert!((exact.lxx - approx.lxx).amax() < 1e-4 && (exact.luu - approx.luu).amax() < 1e-4);
        let (l, lx, lxx) = TerminalCost::quadratize(&sys, &x);
        let (fl, flx, flxx) = fd::terminal_quadratic(&sys, &x);
        assert!((l - fl).abs() < 1e-12 && (lx - flx).amax() < 1e-7 && (lxx - flxx).amax() < 1e-4);

        let x0 = Vector::<12>::from_fn(|i, _| -1.0 + 2.0 * i as f64 / 11.0);
        let init = vec![Vector::<3>::zeros(); 100];
        let options = DdpOptions {
            max_iterations: 1,
            ..DdpOptions::default()
        };
        let mut ddp = Ddp::<Const<12>, Const<3>>::new(100, options).unwrap();
        let s = ddp
            .solve(&sys, &sys, &sys, &x0, WarmStart::Controls(&init))
            .unwrap();
        let (j0, j1) = CROCODDYL_12_3_100;
        assert!((s.initial_cost - j0).abs() < 1e-9 * j0, "{}", s.initial_cost);
        assert!((s.cost - j1).abs() < 1e-9 * j1, "{}", s.cost);
        let again = ddp.solve(&sys, &sys, &sys, &x0, WarmStart::Current).unwrap();
        assert!(again.expected_reduction.abs() < 1e-9, "{again:?}");
    }
}
