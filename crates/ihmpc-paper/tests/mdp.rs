//! The average-cost MDP solver: against a problem with a known average cost, against plain
//! relative value iteration, and on the 2D problem of §VII-A at a reduced grid.

use ihmpc::model::Const;
use ihmpc::model::{Dynamics, RunningCost, Vector};
use ihmpc_paper::mdp::{Grid2, MdpSettings, cycle_distance, limit_cycle, solve};
use ihmpc_paper::systems::point2d::{Point2d, periodic_optimum};

/// A double integrator with a convex cost whose best equilibrium `(a, 0)` is a grid node.
///
/// Bilinear interpolation reproduces linear functions, so under any stationary distribution
/// of the grid chain (away from the box boundary, where every state is expensive) the mean
/// state is a fixed point of the dynamics: `x2 = 0` and mean `u = 0`. By Jensen's inequality
/// the average cost is at least the cost of that fixed point, `>= v^2`, and resting at the
/// node `(a, 0)` with `u = 0` attains it: the optimal average cost is exactly `v^2`.
struct Convex {
    h: f64,
    a: f64,
    v: f64,
}

impl Dynamics<Const<2>, Const<1>> for Convex {
    fn step(&self, x: &Vector<2>, u: &Vector<1>) -> Vector<2> {
        Vector::<2>::new(x[0] + self.h * x[1], x[1] + self.h * u[0])
    }
}

impl RunningCost<Const<2>, Const<1>> for Convex {
    fn cost(&self, x: &Vector<2>, u: &Vector<1>) -> f64 {
        (x[0] - self.a).powi(2) + (x[1] - self.v).powi(2) + 0.5 * u[0] * u[0]
    }
}

#[test]
fn convex_problem_has_the_known_average_cost() {
    let m = Convex {
        h: 0.1,
        a: 0.4,
        v: 0.5,
    };
    let grid = Grid2::new([-2.0, -2.0], [2.0, 2.0], [41, 41]).unwrap();
    for (u_levels, u_tolerance) in [(21, 1e-7), (21, 0.0)] {
        let settings = MdpSettings {
            u_min: -2.0,
            u_max: 2.0,
            u_levels,
            u_tolerance,
            tolerance: 1e-10,
            coarse_levels: 0,
            ..MdpSettings::default()
        };
        let sol = solve(&m, grid, &settings, |_| {}).unwrap();
        assert!(sol.converged);
        let exact = m.v * m.v;
        assert!(
            (sol.average_cost - exact).abs() < 1e-9,
            "c = {} vs {exact}",
            sol.average_cost
        );
        assert!(sol.average_cost_bounds[0] <= exact + 1e-12 && exact <= sol.average_cost_bounds[1] + 1e-12);
        // The optimal policy rests at (a, 0).
        let rest = grid.index(24, 20);
        assert!((grid.node(rest) - Vector::<2>::new(0.4, 0.0)).norm() < 1e-12);
        assert!(
            sol.policy[rest].abs() < 1e-6,
            "u at the rest state: {}",
            sol.policy[rest]
        );
    }
}

/// Relative value iteration with the aperiodicity transform `T' = (1 - tau) I + tau T`, on a
/// finite control set: an independent computation of the same MDP.
fn relative_value_iteration<M: Dynamics<Const<2>, Const<1>> + RunningCost<Const<2>, Const<1>>>(
    m: &M,
    grid: &Grid2,
    controls: &[f64],
) -> f64 {
    let n = grid.len();
    let mut v = vec![0.0; n];
    let mut next = vec![0.0; n];
    let tau = 0.5;
    let mut gain = 0.0;
    for _ in 0..200_000 {
        for (s, out) in next.iter_mut().enumerate() {
            let x = grid.node(s);
            let best = controls
                .iter()
                .map(|&u| {
                    let u = Vector::<1>::new(u);
                    m.cost(&x, &u) + grid.interpolate(&v, &m.step(&x, &u))
                })
                .fold(f64::INFINITY, f64::min);
            *out = (1.0 - tau) * v[s] + tau * best;
        }
        let (lo, hi) = next
            .iter()
            .zip(&v)
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), (a, b)| {
                (lo.min(a - b), hi.max(a - b))
            });
        gain = 0.5 * (lo + hi) / tau;
        let shift = next[0];
        for (a, b) in v.iter_mut().zip(&next) {
            *a = b - shift;
        }
        if hi - lo < 1e-12 {
            break;
        }
    }
    gain
}

#[test]
fn policy_iteration_agrees_with_relative_value_iteration() {
    let m = Point2d {
        h: 0.2,
        ..Point2d::default()
    };
    let grid = Grid2::new([-2.0, -2.0], [2.0, 2.0], [13, 13]).unwrap();
    let settings = MdpSettings {
        u_min: -2.0,
        u_max: 2.0,
        u_levels: 9,
        u_tolerance: 0.0,
        tolerance: 1e-11,
        coarse_levels: 0,
        ..MdpSettings::default()
    };
    let sol = solve(&m, grid, &settings, |_| {}).unwrap();
    assert!(sol.converged);
    let levels: Vec<f64> = (0..9).map(|k| -2.0 + 0.5 * k as f64).collect();
    let rvi = relative_value_iteration(&m, &grid, &levels);
    assert!(
        (sol.average_cost - rvi).abs() < 1e-8 * rvi.abs().max(1e-3),
        "PI {} vs RVI {rvi}",
        sol.average_cost
    );
}

#[test]
fn mdp_limit_cycle_is_the_ring_cycle_with_period_near_150() {
    let p = Point2d::default();
    let grid = Grid2::new(p.x_min, p.x_max, [100, 100]).unwrap();
    let settings = MdpSettings {
        u_min: p.u_min,
        u_max: p.u_max,
        coarse_levels: 1,
        ..MdpSettings::default()
    };
    let sol = solve(&p, grid, &settings, |_| {}).unwrap();
    assert!(sol.converged, "residual span {}", sol.residual_span());
    let dx = grid.spacing()[0];
    let cycle = limit_cycle(
        &p,
        &grid,
        |x| sol.control(x),
        Vector::<2>::new(1.0, 0.0),
        30_000,
        0.05 * dx,
    )
    .unwrap();
    assert!(cycle.settled);
    // Near the ring x1^2 + x2^2 = 1 ...
    for x in &cycle.states {
        assert!((x.norm() - 1.0).abs() < 0.12, "radius {}", x.norm());
    }
    // ... and on the optimal 150-step cycle of the continuous-state problem, to a fraction of
    // the grid spacing (bilinear interpolation smooths the MDP's value over one cell).
    let opt = periodic_optimum(&p, 150).unwrap();
    let d = cycle_distance(&opt.states, &cycle.states).unwrap();
    assert!(d.mean < 0.5 * dx && d.max < dx, "{d:?}, dx = {dx}");
    // The period of the optimal cycle is flat in N (c(149) and c(151) are within 0.1% of
    // c(150)), and the grid perturbs the orbit's speed: allow 2%.
    assert!((cycle.period - 150.0).abs() < 3.0, "period {}", cycle.period);
    // Along its own orbit the MDP policy costs at most 10% more than the optimum (the grid
    // has 100 nodes per axis; it is within 1% at 200).
    assert!(
        cycle.average_cost < 1.1 * opt.average_cost,
        "{} vs {}",
        cycle.average_cost,
        opt.average_cost
    );
    assert!(cycle.average_cost > opt.average_cost * (1.0 - 1e-3));
}
