//! Ground truth by state-space discretisation (paper §VII-A): the average-cost Markov
//! decision process on a regular grid, solved by policy iteration.
//!
//! **Discretisation.** States are the nodes of a [`Grid2`]. From node `s` under control `u`
//! the continuous successor `f(s, u)` is projected onto the box and mapped onto the four
//! surrounding nodes with bilinear weights ([`Grid2::stencil`]); these weights are the
//! transition probabilities and `l(s, u)` is the stage cost. Controls are continuous in
//! `[u_min, u_max]`: the greedy step evaluates `K` evenly spaced levels, then refines the best
//! one by golden-section search on the bracket between its neighbours, to a width of
//! `u_tolerance`.
//!
//! **Solver.** Policy iteration. Policy evaluation solves the average-cost equations
//! `V(s) + c = l(s, pi(s)) + sum_s' P(s'|s) V(s')`, `V(s_ref) = 0`, exactly with a sparse LU
//! factorisation (faer). Because the grid chain of a poor policy can have several recurrent
//! classes (for which these equations are singular), the first iterations use discounted
//! evaluation, `V = l + gamma P V`, with `gamma = warmup_discount`. Convergence is measured by
//! the span of the Bellman residual `d(s) = min_u [l(s,u) + (P V)(s)] - V(s)`, which brackets
//! the optimal average cost: `min_s d(s) <= c* <= max_s d(s)`. Greedy steps run in parallel
//! over the grid with rayon.
//!
//! [`limit_cycle`] simulates the MDP's greedy policy (bilinearly interpolated) with the
//! continuous dynamics until its orbit settles, and [`cycle_distance`] and
//! [`policy_agreement`] compare cycles and policy maps.

mod grid;

pub use grid::{Grid2, Stencil};

use faer::linalg::solvers::Solve;
use faer::sparse::{SparseColMat, Triplet};
use ihmpc::error::{Error, Result};
use ihmpc::model::Const;
use ihmpc::model::{Dynamics, Matrix, RunningCost, TerminalCost, Vector};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Settings of the MDP solver.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct MdpSettings {
    /// Lower control bound.
    pub u_min: f64,
    /// Upper control bound.
    pub u_max: f64,
    /// Number `K` of evenly spaced control levels scanned in each greedy step (>= 2).
    pub u_levels: usize,
    /// Width to which golden-section search refines the best level; 0 disables refinement
    /// (pure `K`-level control set).
    pub u_tolerance: f64,
    /// Stop when the span of the Bellman residual is at most this (cost per step).
    pub tolerance: f64,
    /// Maximum number of policy-iteration steps (discounted warm-up included).
    pub max_iterations: usize,
    /// Discount factor of the warm-up iterations, in (0, 1).
    pub warmup_discount: f64,
    /// Number of warm-up iterations with discounted evaluation (on the coarsest level only).
    pub warmup_iterations: usize,
    /// Solve first on grids coarsened by factors of two, down to at least 40 nodes per
    /// axis, and start each finer level from the interpolated coarse policy (up to this many
    /// coarser levels; 0 solves on the given grid only).
    pub coarse_levels: usize,
}

impl Default for MdpSettings {
    fn default() -> Self {
        MdpSettings {
            u_min: -3.0,
            u_max: 3.0,
            u_levels: 61,
            u_tolerance: 1e-6,
            tolerance: 1e-9,
            max_iterations: 60,
            warmup_discount: 0.99,
            warmup_iterations: 3,
            coarse_levels: 2,
        }
    }
}

impl MdpSettings {
    /// Check every setting; the error names the offending field.
    pub fn validate(&self) -> Result<()> {
        if !(self.u_min.is_finite() && self.u_max.is_finite() && self.u_min < self.u_max) {
            return Err(Error::invalid(
                "u_bounds",
                format!("need finite u_min < u_max, got [{}, {}]", self.u_min, self.u_max),
            ));
        }
        if self.u_levels < 2 {
            return Err(Error::invalid(
                "u_levels",
                format!("must be at least 2, got {}", self.u_levels),
            ));
        }
        if !(self.u_tolerance.is_finite() && self.u_tolerance >= 0.0) {
            return Err(Error::invalid(
                "u_tolerance",
                format!("must be finite and non-negative, got {}", self.u_tolerance),
            ));
        }
        if !(self.tolerance.is_finite() && self.tolerance > 0.0) {
            return Err(Error::invalid(
                "tolerance",
                format!("must be positive, got {}", self.tolerance),
            ));
        }
        if self.max_iterations == 0 {
            return Err(Error::invalid("max_iterations", "must be at least 1"));
        }
        if !(self.warmup_discount > 0.0 && self.warmup_discount < 1.0) {
            return Err(Error::invalid(
                "warmup_discount",
                format!("must lie in (0, 1), got {}", self.warmup_discount),
            ));
        }
        Ok(())
    }
}

/// Progress of one policy-iteration step, passed to the caller's callback.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct IterationReport {
    /// Grid of the level this iteration ran on.
    pub grid_nodes: [usize; 2],
    /// Iteration number, from 1.
    pub iteration: usize,
    /// Whether this step evaluated the policy with the warm-up discount.
    pub discounted: bool,
    /// Average cost per step of the evaluated policy (for a discounted step, `(1-gamma)` times
    /// the mean value, only indicative).
    pub policy_cost: f64,
    /// Lower bound `min_s d(s)` on the optimal average cost.
    pub lower_bound: f64,
    /// Upper bound `max_s d(s)` on the optimal average cost.
    pub upper_bound: f64,
}

/// The solved MDP.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MdpSolution {
    /// The grid.
    pub grid: Grid2,
    /// The settings used.
    pub settings: MdpSettings,
    /// Optimal average cost per step `c` (midpoint of the final bracket).
    pub average_cost: f64,
    /// Final bracket `[min d, max d]` of the optimal average cost.
    pub average_cost_bounds: [f64; 2],
    /// Relative value `V(s)` at each node (flat index, see [`Grid2`]), shifted so that its
    /// minimum is zero.
    pub value: Vec<f64>,
    /// Greedy policy `u(s)` at each node with respect to `value`.
    pub policy: Vec<f64>,
    /// Policy-iteration steps taken, over all grid levels.
    pub iterations: usize,
    /// Whether the residual span reached the tolerance.
    pub converged: bool,
    /// Per-iteration history.
    pub history: Vec<IterationReport>,
}

impl MdpSolution {
    /// Span of the final Bellman residual, `max d - min d`.
    pub fn residual_span(&self) -> f64 {
        self.average_cost_bounds[1] - self.average_cost_bounds[0]
    }

    /// The policy interpolated bilinearly at `x` (projected onto the box).
    pub fn control(&self, x: &Vector<2>) -> f64 {
        self.grid.interpolate(&self.policy, x)
    }
}

/// Minimise `q` over `[lo, hi]` by scanning `levels` evenly spaced values and refining the
/// best by golden-section search on the bracket of its neighbours.
fn minimise_1d(q: impl Fn(f64) -> f64, lo: f64, hi: f64, levels: usize, tol: f64) -> (f64, f64) {
    let du = (hi - lo) / (levels - 1) as f64;
    let (mut best_k, mut best_q) = (0usize, f64::INFINITY);
    for k in 0..levels {
        let v = q(lo + k as f64 * du);
        if v < best_q {
            best_q = v;
            best_k = k;
        }
    }
    let mut best_u = lo + best_k as f64 * du;
    if tol > 0.0 {
        let (mut a, mut b) = ((best_u - du).max(lo), (best_u + du).min(hi));
        const INV_PHI: f64 = 0.618_033_988_749_894_9;
        let mut c = b - INV_PHI * (b - a);
        let mut d = a + INV_PHI * (b - a);
        let (mut qc, mut qd) = (q(c), q(d));
        while b - a > tol {
            if qc < qd {
                b = d;
                d = c;
                qd = qc;
                c = b - INV_PHI * (b - a);
                qc = q(c);
            } else {
                a = c;
                c = d;
                qc = qd;
                d = a + INV_PHI * (b - a);
                qd = q(d);
            }
        }
        let (u, v) = if qc < qd { (c, qc) } else { (d, qd) };
        if v < best_q {
            best_u = u;
            best_q = v;
        }
    }
    (best_u, best_q)
}

/// `l(x, u) + sum_k w_k V(n_k)` with `(n_k, w_k)` the stencil of `f(x, u)`.
#[inline]
fn q_value<M: Dynamics<Const<2>, Const<1>> + RunningCost<Const<2>, Const<1>>>(
    model: &M,
    grid: &Grid2,
    value: &[f64],
    x: &Vector<2>,
    u: f64,
) -> f64 {
    let u = Vector::<1>::new(u);
    model.cost(x, &u) + grid.interpolate(value, &model.step(x, &u))
}

/// Greedy step: for every node, the best control and its Q-value.
fn greedy<M: Dynamics<Const<2>, Const<1>> + RunningCost<Const<2>, Const<1>>>(
    model: &M,
    grid: &Grid2,
    settings: &MdpSettings,
    value: &[f64],
    gamma: f64,
) -> Vec<(f64, f64)> {
    (0..grid.len())
        .into_par_iter()
        .map(|s| {
            let x = grid.node(s);
            let q = |u: f64| {
                let uu = Vector::<1>::new(u);
                model.cost(&x, &uu) + gamma * grid.interpolate(value, &model.step(&x, &uu))
            };
            minimise_1d(
                q,
                settings.u_min,
                settings.u_max,
                settings.u_levels,
                settings.u_tolerance,
            )
        })
        .collect()
}

/// Evaluate a policy exactly. With `gamma < 1`: `V = l + gamma P V`. With `gamma = 1`: the
/// average-cost equations with `V(reference) = 0`; returns `(V, c)`.
fn evaluate<M: Dynamics<Const<2>, Const<1>> + RunningCost<Const<2>, Const<1>>>(
    model: &M,
    grid: &Grid2,
    policy: &[f64],
    gamma: f64,
    reference: usize,
) -> Result<(Vec<f64>, f64)> {
    let n = grid.len();
    let average = gamma >= 1.0;
    let rows: Vec<(f64, Stencil)> = (0..n)
        .into_par_iter()
        .map(|s| {
            let x = grid.node(s);
            let u = Vector::<1>::new(policy[s]);
            (model.cost(&x, &u), grid.stencil(&model.step(&x, &u)))
        })
        .collect();
    let mut triplets: Vec<Triplet<usize, usize, f64>> = Vec::with_capacity(n * 6);
    let mut rhs = vec![0.0; n];
    for (s, (l, st)) in rows.iter().enumerate() {
        rhs[s] = *l;
        if !(average && s == reference) {
            triplets.push(Triplet::new(s, s, 1.0));
        }
        for k in 0..4 {
            let (node, w) = (st.nodes[k], st.weights[k]);
            if w != 0.0 && !(average && node == reference) {
                triplets.push(Triplet::new(s, node, -gamma * w));
            }
        }
        if average {
            // Column `reference` carries the unknown average cost c.
            triplets.push(Triplet::new(s, reference, 1.0));
        }
    }
    let a =
        SparseColMat::<usize, f64>::try_new_from_triplets(n, n, &triplets).map_err(|e| Error::Solver {
            solver: "mdp policy evaluation",
            reason: format!("{e:?}"),
        })?;
    let lu = a.sp_lu().map_err(|e| Error::Solver {
        solver: "mdp policy evaluation",
        reason: format!("sparse LU failed ({e:?}); the policy's chain may have several recurrent classes"),
    })?;
    lu.solve_in_place(faer::MatMut::from_column_major_slice_mut(&mut rhs, n, 1));
    if rhs.iter().any(|v| !v.is_finite()) {
        return Err(Error::Solver {
            solver: "mdp policy evaluation",
            reason: "singular system: the policy's chain has several recurrent classes".into(),
        });
    }
    if average {
        let c = rhs[reference];
        rhs[reference] = 0.0;
        Ok((rhs, c))
    } else {
        let mean = rhs.iter().sum::<f64>() / n as f64;
        Ok((rhs, (1.0 - gamma) * mean))
    }
}

/// Solve the average-cost MDP of `model` on `grid` (see the module documentation).
///
/// With `settings.coarse_levels > 0` the problem is first solved on coarser grids (node
/// counts `(n + 1) / 2` per level, at least 40 per axis) and each level starts from the
/// bilinearly interpolated policy of the one below, skipping the warm-up. `progress` is called
/// after every iteration of every level. Fails on invalid settings, on a non-finite cost or
/// value, or when an evaluation system is singular even with discounting.
pub fn solve<M: Dynamics<Const<2>, Const<1>> + RunningCost<Const<2>, Const<1>>>(
    model: &M,
    grid: Grid2,
    settings: &MdpSettings,
    mut progress: impl FnMut(&IterationReport),
) -> Result<MdpSolution> {
    settings.validate()?;
    let mut grids = vec![grid];
    while grids.len() <= settings.coarse_levels {
        let g = grids[grids.len() - 1];
        let n = [g.n[0].div_ceil(2), g.n[1].div_ceil(2)];
        if n[0] < 40 || n[1] < 40 {
            break;
        }
        grids.push(Grid2::new(g.min, g.max, n)?);
    }
    let mut initial: Option<(Grid2, Vec<f64>)> = None;
    let mut history = Vec::new();
    let mut solution = None;
    for g in grids.iter().rev() {
        let start = initial
            .as_ref()
            .map(|(cg, p)| (0..g.len()).map(|k| cg.interpolate(p, &g.node(k))).collect());
        let s = solve_level(model, *g, settings, start, &mut progress)?;
        history.extend_from_slice(&s.history);
        initial = Some((s.grid, s.policy.clone()));
        solution = Some(s);
    }
    let mut s = solution.ok_or_else(|| Error::invalid("grid", "no grid to solve on"))?;
    s.iterations = history.len();
    s.history = history;
    Ok(s)
}

/// Policy iteration on one grid, from `initial` (or `u = 0` with the discounted warm-up).
fn solve_level<M: Dynamics<Const<2>, Const<1>> + RunningCost<Const<2>, Const<1>>>(
    model: &M,
    grid: Grid2,
    settings: &MdpSettings,
    initial: Option<Vec<f64>>,
    progress: &mut impl FnMut(&IterationReport),
) -> Result<MdpSolution> {
    let n = grid.len();
    let reference = {
        let c = [(grid.n[0] - 1) / 2, (grid.n[1] - 1) / 2];
        grid.index(c[0], c[1])
    };
    let warmup = if initial.is_some() {
        0
    } else {
        settings.warmup_iterations
    };
    let mut policy = initial.unwrap_or_else(|| vec![0.0_f64.clamp(settings.u_min, settings.u_max); n]);
    let mut history = Vec::new();
    let mut value = vec![0.0; n];
    let mut bounds = [f64::NEG_INFINITY, f64::INFINITY];
    let mut converged = false;
    let mut iterations = 0;
    for it in 0..settings.max_iterations {
        iterations = it + 1;
        let warm = it < warmup;
        let (v, c, gamma) = if warm {
            let (v, c) = evaluate(model, &grid, &policy, settings.warmup_discount, reference)?;
            (v, c, settings.warmup_discount)
        } else {
            match evaluate(model, &grid, &policy, 1.0, reference) {
                Ok((v, c)) => (v, c, 1.0),
                Err(e) => {
                    // The chain of this policy has several recurrent classes: take one more
                    // discounted step, whose greedy policy is better behaved.
                    let (v, c) = evaluate(model, &grid, &policy, settings.warmup_discount, reference)
                        .map_err(|_| e)?;
                    (v, c, settings.warmup_discount)
                }
            }
        };
        let discounted = gamma < 1.0;
        value = v;
        let g = greedy(model, &grid, settings, &value, gamma);
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for (s, &(u, q)) in g.iter().enumerate() {
            policy[s] = u;
            let d = q - value[s];
            if !d.is_finite() {
                return Err(Error::NonFinite(format!("mdp Bellman residual at node {s}")));
            }
            lo = lo.min(d);
            hi = hi.max(d);
        }
        let average_step = !discounted;
        let report = IterationReport {
            grid_nodes: grid.n,
            iteration: iterations,
            discounted: !average_step,
            policy_cost: c,
            lower_bound: lo,
            upper_bound: hi,
        };
        history.push(report);
        progress(&report);
        if average_step {
            bounds = [lo, hi];
            if hi - lo <= settings.tolerance {
                converged = true;
                break;
            }
        }
    }
    if !bounds[0].is_finite() {
        return Err(Error::Solver {
            solver: "mdp",
            reason: format!(
                "no average-cost evaluation within {} iterations",
                settings.max_iterations
            ),
        });
    }
    let vmin = value.iter().cloned().fold(f64::INFINITY, f64::min);
    for v in value.iter_mut() {
        *v -= vmin;
    }
    Ok(MdpSolution {
        grid,
        settings: *settings,
        average_cost: 0.5 * (bounds[0] + bounds[1]),
        average_cost_bounds: bounds,
        value,
        policy,
        iterations,
        converged,
        history,
    })
}

/// The limit cycle that a policy produces on the continuous dynamics.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MdpCycle {
    /// Mean period over the last revolutions, in steps (fractional: the orbit need not
    /// close after an integer number of steps).
    pub period: f64,
    /// `period` rounded to the nearest integer.
    pub period_steps: usize,
    /// States of the last revolution, `period_steps` of them, starting at the Poincaré section.
    pub states: Vec<Vector<2>>,
    /// Controls applied at `states`.
    pub controls: Vec<f64>,
    /// Average cost per step over the last revolution.
    pub average_cost: f64,
    /// Spread (max - min) of the section crossings' positions over the last five
    /// revolutions (settling measure).
    pub crossing_spread: f64,
    /// Whether the settling criterion was met.
    pub settled: bool,
    /// Steps simulated.
    pub steps: usize,
}

/// Simulate `x' = f(x, policy(x))` from `start` (states projected onto `grid`'s box) and
/// extract its limit cycle.
///
/// Revolutions are delimited by the Poincaré section `x2 = 0` crossed downwards with
/// `x1 > 0` (the orbit runs clockwise in the `(x1, x2)` plane); crossing times and positions
/// are found by linear interpolation between steps. The orbit is settled when the last five
/// crossings lie within `settle_tolerance` of each other in position and their periods within
/// half a step. A policy interpolated on a grid is only piecewise smooth, so the orbit may
/// settle onto a thin band rather than a single closed curve: a tolerance of a small fraction
/// of the grid spacing is appropriate. Fails if fewer than three crossings occur in
/// `max_steps`.
pub fn limit_cycle<M: Dynamics<Const<2>, Const<1>> + RunningCost<Const<2>, Const<1>>>(
    model: &M,
    grid: &Grid2,
    policy: impl Fn(&Vector<2>) -> f64,
    start: Vector<2>,
    max_steps: usize,
    settle_tolerance: f64,
) -> Result<MdpCycle> {
    let mut x = grid.clamp(&start);
    if !x.iter().all(|v| v.is_finite()) {
        return Err(Error::invalid("start", "must be finite"));
    }
    let mut crossings: Vec<(f64, f64, usize)> = Vec::new(); // (time, x1, step index after)
    let mut trajectory: Vec<(Vector<2>, f64)> = Vec::with_capacity(max_steps.min(1 << 20));
    let mut settled = false;
    let mut steps = 0;
    for t in 0..max_steps {
        let u = policy(&x);
        if !u.is_finite() {
            return Err(Error::NonFinite(format!("policy at step {t}")));
        }
        trajectory.push((x, u));
        let next = grid.clamp(&model.step(&x, &Vector::<1>::new(u)));
        steps = t + 1;
        if x[1] > 0.0 && next[1] <= 0.0 && x[0] + next[0] > 0.0 {
            let a = x[1] / (x[1] - next[1]);
            crossings.push((t as f64 + a, x[0] + a * (next[0] - x[0]), t + 1));
            let m = crossings.len();
            if m >= 6 {
                let last = &crossings[m - 5..];
                let (lo, hi) = last
                    .iter()
                    .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), c| {
                        (lo.min(c.1), hi.max(c.1))
                    });
                let periods: Vec<f64> = last.windows(2).map(|w| w[1].0 - w[0].0).collect();
                let (plo, phi) = periods
                    .iter()
                    .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &p| {
                        (lo.min(p), hi.max(p))
                    });
                if hi - lo <= settle_tolerance && phi - plo <= 0.5 {
                    settled = true;
                    break;
                }
            }
        }
        x = next;
    }
    let m = crossings.len();
    if m < 3 {
        return Err(Error::Solver {
            solver: "limit cycle",
            reason: format!(
                "the orbit made fewer than two revolutions in {max_steps} steps (it may rest at an equilibrium)"
            ),
        });
    }
    let last = m - 1;
    let first = last.saturating_sub(3).max(1);
    let period = (crossings[last].0 - crossings[first - 1].0) / (last - first + 1) as f64;
    let period_steps = period.round().max(1.0) as usize;
    let begin = crossings[last - 1].2;
    let end = (begin + period_steps).min(trajectory.len());
    let slice = &trajectory[begin..end];
    let states: Vec<Vector<2>> = slice.iter().map(|p| p.0).collect();
    let controls: Vec<f64> = slice.iter().map(|p| p.1).collect();
    let average_cost = slice
        .iter()
        .map(|p| model.cost(&p.0, &Vector::<1>::new(p.1)))
        .sum::<f64>()
        / slice.len().max(1) as f64;
    Ok(MdpCycle {
        period,
        period_steps,
        states,
        controls,
        average_cost,
        crossing_spread: {
            let tail = &crossings[m.saturating_sub(5)..];
            tail.iter().map(|c| c.1).fold(f64::NEG_INFINITY, f64::max)
                - tail.iter().map(|c| c.1).fold(f64::INFINITY, f64::min)
        },
        settled,
        steps,
    })
}

/// Distance from one closed cycle to another.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct CycleDistance {
    /// Mean over the points of the first cycle of the distance to the second cycle's closed
    /// polyline.
    pub mean: f64,
    /// The largest such distance.
    pub max: f64,
}

/// Distance from each point of `a` to the closed polyline through `b` (Euclidean), averaged
/// and maximised over `a`. Not symmetric. Fails on an empty cycle.
pub fn cycle_distance<const N: usize>(a: &[Vector<N>], b: &[Vector<N>]) -> Result<CycleDistance> {
    if a.is_empty() || b.is_empty() {
        return Err(Error::invalid("cycle", "cycles must not be empty"));
    }
    let mut sum = 0.0;
    let mut max = 0.0f64;
    for p in a {
        let mut best = f64::INFINITY;
        for k in 0..b.len() {
            let (s, e) = (&b[k], &b[(k + 1) % b.len()]);
            let d = e - s;
            let len2 = d.norm_squared();
            let t = if len2 > 0.0 {
                ((p - s).dot(&d) / len2).clamp(0.0, 1.0)
            } else {
                0.0
            };
            best = best.min((p - (s + d * t)).norm());
        }
        sum += best;
        max = max.max(best);
    }
    if !sum.is_finite() {
        return Err(Error::NonFinite("cycle distance".into()));
    }
    Ok(CycleDistance {
        mean: sum / a.len() as f64,
        max,
    })
}

/// Fraction of grid states where `other` is within `fraction * range` of `reference`
/// (|other - reference| <= fraction * range); a non-finite entry of `other` counts as a
/// disagreement. The paper's comparison uses `fraction = 0.05` of the control range.
pub fn policy_agreement(reference: &[f64], other: &[f64], range: f64, fraction: f64) -> Result<f64> {
    if reference.len() != other.len() {
        return Err(Error::Dimension {
            field: "policy".into(),
            expected: reference.len(),
            got: other.len(),
        });
    }
    if reference.is_empty() {
        return Err(Error::invalid("policy", "must not be empty"));
    }
    if !(range.is_finite() && range > 0.0 && fraction.is_finite() && fraction >= 0.0) {
        return Err(Error::invalid(
            "range",
            format!("need positive range and fraction, got {range}, {fraction}"),
        ));
    }
    let tol = fraction * range;
    let agree = reference
        .iter()
        .zip(other)
        .filter(|(a, b)| b.is_finite() && (*a - *b).abs() <= tol)
        .count();
    Ok(agree as f64 / reference.len() as f64)
}

/// The MDP's relative value function as a terminal cost (§VII-A): `V` interpolated bilinearly
/// on `solution`'s grid, quadratised by central differences of step `step` (a few grid cells,
/// to smooth the piecewise-bilinear interpolant), the Hessian projected onto the positive
/// semi-definite matrices. Not available to a controller in general; it shows what a planner
/// does when its terminal cost is right far from the cycle.
#[derive(Clone, Copy, Debug)]
pub struct ValueTerminal<'a> {
    /// The solved MDP.
    pub solution: &'a MdpSolution,
    /// Finite-difference step of [`TerminalCost::quadratize`].
    pub step: f64,
}

impl TerminalCost<Const<2>> for ValueTerminal<'_> {
    fn cost(&self, x: &Vector<2>) -> f64 {
        self.solution.grid.interpolate(&self.solution.value, x)
    }
    fn quadratize(&self, x: &Vector<2>) -> (f64, Vector<2>, Matrix<2, 2>) {
        let e = self.step;
        let f = |a: f64, b: f64| self.cost(&(x + Vector::<2>::new(a, b)));
        let f0 = f(0.0, 0.0);
        let g = Vector::<2>::new(
            (f(e, 0.0) - f(-e, 0.0)) / (2.0 * e),
            (f(0.0, e) - f(0.0, -e)) / (2.0 * e),
        );
        let a = (f(e, 0.0) - 2.0 * f0 + f(-e, 0.0)) / (e * e);
        let d = (f(0.0, e) - 2.0 * f0 + f(0.0, -e)) / (e * e);
        let b = (f(e, e) - f(e, -e) - f(-e, e) + f(-e, -e)) / (4.0 * e * e);
        let eig = Matrix::<2, 2>::new(a, b, b, d).symmetric_eigen();
        let clipped = eig.eigenvalues.map(|l| l.max(0.0));
        let h = eig.eigenvectors * Matrix::<2, 2>::from_diagonal(&clipped) * eig.eigenvectors.transpose();
        (f0, g, h)
    }
}

/// The Q-value `l(x,u) + V(f(x,u))` with `V` interpolated on `solution`'s grid: useful to
/// compare another policy's choice with the MDP's at one state.
pub fn q_value_at<M: Dynamics<Const<2>, Const<1>> + RunningCost<Const<2>, Const<1>>>(
    model: &M,
    solution: &MdpSolution,
    x: &Vector<2>,
    u: f64,
) -> f64 {
    q_value(model, &solution.grid, &solution.value, x, u)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn golden_section_finds_interior_and_boundary_minima() {
        let (u, q) = minimise_1d(|u| (u - 0.123_456).powi(2) + 1.0, -3.0, 3.0, 7, 1e-9);
        // Values closer than sqrt(eps) to the minimum are indistinguishable in floating point.
        assert!((u - 0.123_456).abs() < 1e-7 && (q - 1.0).abs() < 1e-14);
        let (u, _) = minimise_1d(|u| -u, -3.0, 3.0, 7, 1e-9);
        assert_eq!(u, 3.0);
        let (u, _) = minimise_1d(|u| (u - 0.3).abs(), -1.0, 1.0, 5, 0.0);
        assert_eq!(u, 0.5);
    }

    #[test]
    fn cycle_distance_of_concentric_circles() {
        let circle = |r: f64, n: usize| -> Vec<Vector<2>> {
            (0..n)
                .map(|i| {
                    let t = 2.0 * std::f64::consts::PI * i as f64 / n as f64;
                    Vector::<2>::new(r * t.cos(), r * t.sin())
                })
                .collect()
        };
        let d = cycle_distance(&circle(1.5, 50), &circle(1.0, 2000)).unwrap();
        // The polyline is inscribed: its distance from the circle is at most 1 - cos(pi/2000).
        assert!((d.mean - 0.5).abs() < 2e-6 && (d.max - 0.5).abs() < 2e-6, "{d:?}");
        let same = circle(1.0, 30);
        assert!(cycle_distance(&same, &same).unwrap().max < 1e-15);
    }

    #[test]
    fn agreement_counts_within_tolerance() {
        let a = [0.0, 1.0, 2.0, 3.0];
        let b = [0.05, 1.2, 2.0, f64::NAN];
        assert_eq!(policy_agreement(&a, &b, 2.0, 0.05).unwrap(), 0.5);
        assert!(policy_agreement(&a, &b[..3], 2.0, 0.05).is_err());
    }
}
