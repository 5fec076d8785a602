//! Far-field terminal values: beyond the paper.
//!
//! The paper's terminal cost is the quadratic model of the value around the nearest cycle point
//! (§VI). Where the value rises faster than quadratically away from the cycle (a quartic cost,
//! saturated controls), a short horizon that ends its plans 0.5-1.5 away from the cycle sees too
//! little of the cost of being there (docs/point2d.md, "The far field"). This module fits, for
//! each cycle point `i`, the coefficients `beta(i) >= 0` and `c(i)` of the term
//! `beta(i) s^2 + s (c(i) . dx)`, `s = 1/2 dx^T W dx` ([`ValueModel::far_field`]; `W` the metric
//! of the nearest-point search; the cubic part with [`FarFieldOptions::cubic`]), to the value of
//! the planner's own closed loop:
//!
//! 1. starts `x(i) + dx` around every cycle point at the distances `sqrt(2 s)` of
//!    [`FarFieldOptions::radii`], in seeded directions ([`sample_starts`]);
//! 2. from each, the closed loop of the planner for [`FarFieldOptions::steps`] steps, its
//!    relative value `sum_t (l(x_t, u_t) - c) + V~(x_T)` (§V: costs above the cycle's average
//!    `c`, closed by the terminal model where the run ends), kept only if the run ended within
//!    [`FarFieldOptions::end_radius`] of the cycle ([`closed_loop_value`]);
//! 3. per point, the least-squares coefficients for what the quadratic model leaves
//!    unexplained, from the samples whose nearest point is `i` (and those of
//!    [`FarFieldOptions::window`] neighbouring phases on each side, none by default),
//!    `beta(i)` floored at zero ([`fit_coefficients`]);
//!
//! repeated for [`FarFieldOptions::rounds`] rounds, each with the previous round's terminal
//! cost. Near the cycle the term is of third and fourth order in `dx`: the value, gradient and Hessian
//! of the paper's models on the cycle are unchanged, and with them the planner's behaviour on
//! the cycle.

use super::Ihmpc;
use super::closed_loop;
use crate::error::{Error, Result};
use crate::model::{Alloc, DefaultAllocator, Dim, Dynamics, RunningCost, VectorOf, zeros};
use crate::value::{ValueModel, half_metric};

/// Settings of [`fit`].
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FarFieldOptions {
    /// Distances `r` of the starts from their cycle point in the metric `W` (`s = r^2 / 2`).
    pub radii: Vec<f64>,
    /// Starts per cycle point and distance (12 by default: with fewer the per-phase fits are
    /// noisy and the rounds do not settle on the 2D problem).
    pub directions: usize,
    /// Closed-loop steps from each start.
    pub steps: usize,
    /// Fitting rounds.
    pub rounds: usize,
    /// Neighbouring phases on each side pooled into a point's coefficient (0: each phase on
    /// its own samples, the default; on the 2D problem pooling even one phase on each side
    /// loses 3.7 points of agreement, docs/point2d.md).
    pub window: usize,
    /// Seed of the directions (SplitMix64).
    pub seed: u64,
    /// Fit the cubic term `s (c(i) . dx)` beside `beta(i) s^2`.
    pub cubic: bool,
    /// A run counts only if it ends within this distance of the cycle (in the metric `W`):
    /// the value of a run that did not return is not a value of the task.
    pub end_radius: f64,
}

impl Default for FarFieldOptions {
    fn default() -> Self {
        FarFieldOptions {
            radii: vec![0.5, 1.0, 1.5, 2.0],
            directions: 12,
            steps: 100,
            rounds: 2,
            window: 0,
            seed: 1,
            cubic: true,
            end_radius: 0.5,
        }
    }
}

impl FarFieldOptions {
    /// Check the settings, naming the first bad one.
    pub fn validate(&self) -> Result<()> {
        if self.radii.is_empty() || self.radii.iter().any(|r| !(r.is_finite() && *r > 0.0)) {
            return Err(Error::invalid(
                "far_field.radii",
                "must be a non-empty list of positive distances",
            ));
        }
        if !(self.end_radius.is_finite() && self.end_radius > 0.0) {
            return Err(Error::invalid(
                "far_field.end_radius",
                "must be finite and positive",
            ));
        }
        for (name, v, max) in [
            ("far_field.directions", self.directions, 1_000),
            ("far_field.steps", self.steps, 1_000_000),
            ("far_field.rounds", self.rounds, 100),
        ] {
            if v == 0 || v > max {
                return Err(Error::invalid(
                    name,
                    format!("must be between 1 and {max}, got {v}"),
                ));
            }
        }
        Ok(())
    }
}

/// What one round of [`fit`] did.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FarFieldRound {
    /// Closed-loop runs.
    pub starts: usize,
    /// Runs that ended with a finite value within [`FarFieldOptions::end_radius`] of the cycle
    /// (the others diverged, failed to plan or did not return).
    pub used: usize,
    /// Mean `|target - model|` over the used starts with the paper's quadratic models alone.
    pub mean_residual_quadratic: f64,
    /// The same with the fitted far field.
    pub mean_residual_fitted: f64,
    /// Mean fitted coefficient.
    pub beta_mean: f64,
    /// Largest fitted coefficient.
    pub beta_max: f64,
}

/// Starts around every cycle point: `x(i) + dx` with `1/2 dx^T W dx = r^2 / 2` for every
/// distance `r` of `options.radii` and `options.directions` directions, uniform on the sphere
/// of the coordinates with positive weight (SplitMix64 from `options.seed`, Box-Muller).
pub fn sample_starts<X: Dim, U: Dim>(
    value: &ValueModel<X, U>,
    weights: &VectorOf<X>,
    options: &FarFieldOptions,
) -> Vec<VectorOf<X>>
where
    DefaultAllocator: Alloc<X, U>,
{
    let mut rng = SplitMix64(options.seed);
    let mut out = Vec::with_capacity(value.len() * options.radii.len() * options.directions);
    for x in &value.states {
        for &r in &options.radii {
            for _ in 0..options.directions {
                let mut z = zeros(x.shape_generic().0);
                for (j, w) in weights.iter().enumerate() {
                    if *w > 0.0 {
                        z[j] = rng.gaussian();
                    }
                }
                let norm = z.norm();
                let mut start = x.clone();
                if norm > 0.0 {
                    for (j, w) in weights.iter().enumerate() {
                        if *w > 0.0 {
                            start[j] += r * z[j] / norm / w.sqrt();
                        }
                    }
                }
                out.push(start);
            }
        }
    }
    out
}

/// The relative value of the planner's closed loop from `start` on `plant` over `steps` steps:
/// `sum_t (l(x_t, u_t) - c) + V~(x_T)` with the planner's running cost `l`, the cycle's average
/// cost `c` and its terminal cost `V~` at the last state; `None` if the run diverged, a plan
/// failed, the last state is farther than `end_radius` from the cycle in the planner's metric
/// `W` (`sqrt(dx^T W dx)` to the nearest point), or the value is not finite.
pub fn closed_loop_value<D, C, X: Dim, U: Dim>(
    planner: &mut Ihmpc<D, C, X, U>,
    plant: &impl Dynamics<X, U>,
    start: &VectorOf<X>,
    steps: usize,
    end_radius: f64,
) -> Result<Option<f64>>
where
    D: Dynamics<X, U>,
    C: RunningCost<X, U>,
    DefaultAllocator: Alloc<X, U>,
{
    planner.reset();
    let diverged = |x: &VectorOf<X>| !x.iter().all(|v| v.is_finite());
    let rec = closed_loop::run(planner, plant, start, steps, |_, _| false, diverged)?;
    if rec.diverged_at.is_some() || rec.failed_plans > 0 {
        return Ok(None);
    }
    let c = planner.value.average_cost;
    let running: f64 = rec
        .states
        .iter()
        .zip(&rec.controls)
        .map(|(x, u)| planner.cost.cost(x, u) - c)
        .sum();
    let last = &rec.states[rec.states.len() - 1];
    let i = planner.value.nearest(last, &planner.weights);
    let dist = (2.0 * half_metric(&planner.value.delta(i, last), &planner.weights)).sqrt();
    if dist.is_nan() || dist > end_radius {
        return Ok(None);
    }
    let total = running + crate::model::TerminalCost::cost(&planner.terminal_cost(), last);
    Ok(total.is_finite().then_some(total))
}

/// The fitted far field: [`ValueModel::far`] and [`ValueModel::far_cubic`].
#[derive(Clone, Debug, PartialEq)]
pub struct FarField<X: Dim>
where
    DefaultAllocator: nalgebra::allocator::Allocator<X>,
{
    /// `beta(i)`.
    pub quartic: Vec<f64>,
    /// `c(i)` (empty without [`FarFieldOptions::cubic`]).
    pub cubic: Vec<VectorOf<X>>,
}

/// Per cycle point `i`, the least-squares coefficients of the far field (`beta(i) s^2`, and
/// with `cubic` also `s (c(i) . dx)`) for the residual `target - q(x)` of the paper's quadratic
/// model `q` (Hessian scaled by `hessian_scale`) of the nearest point, over the samples
/// `(x, target)` whose nearest point lies within `window` phases of `i`. Where the fit's
/// `beta(i)` would be negative the cubic part is dropped and `beta(i)` refitted alone, floored
/// at 0; points with no sample get 0.
pub fn fit_coefficients<X: Dim, U: Dim>(
    value: &ValueModel<X, U>,
    weights: &VectorOf<X>,
    hessian_scale: f64,
    samples: &[(VectorOf<X>, f64)],
    window: usize,
    cubic: bool,
) -> FarField<X>
where
    DefaultAllocator: Alloc<X, U>,
{
    let n = value.len();
    let nx = weights.len();
    let p = if cubic { nx + 1 } else { 1 };
    let mut normal = vec![nalgebra::DMatrix::<f64>::zeros(p, p); n];
    let mut rhs = vec![nalgebra::DVector::<f64>::zeros(p); n];
    for (x, target) in samples {
        let i = value.nearest(x, weights);
        let (r, s, d) = residual(value, weights, hessian_scale, i, x, *target);
        let mut phi = nalgebra::DVector::<f64>::zeros(p);
        phi[0] = s * s;
        if cubic {
            for j in 0..nx {
                phi[1 + j] = s * d[j];
            }
        }
        normal[i] += &phi * phi.transpose();
        rhs[i] += &phi * r;
    }
    let w = window.min(n / 2);
    let mut quartic = vec![0.0; n];
    let mut cubics = Vec::with_capacity(if cubic { n } else { 0 });
    for (i, beta_i) in quartic.iter_mut().enumerate() {
        let mut a = nalgebra::DMatrix::<f64>::zeros(p, p);
        let mut b = nalgebra::DVector::<f64>::zeros(p);
        for k in 0..=2 * w {
            let j = (i + n + k - w) % n;
            a += &normal[j];
            b += &rhs[j];
        }
        let mut c = zeros(weights.shape_generic().0);
        let mut beta = if a[(0, 0)] > 0.0 {
            (b[0] / a[(0, 0)]).max(0.0)
        } else {
            0.0
        };
        if cubic && a[(0, 0)] > 0.0 {
            let ridge = 1e-10 * a.trace().max(f64::MIN_POSITIVE);
            let mut reg = a.clone();
            for t in 0..p {
                reg[(t, t)] += ridge;
            }
            if let Some(sol) = reg.cholesky().map(|ch| ch.solve(&b))
                && sol[0] >= 0.0
                && sol.iter().all(|v| v.is_finite())
            {
                beta = sol[0];
                for j in 0..nx {
                    c[j] = sol[1 + j];
                }
            }
        }
        *beta_i = beta;
        if cubic {
            cubics.push(c);
        }
    }
    FarField {
        quartic,
        cubic: cubics,
    }
}

/// `target - q(x)` for the quadratic model of point `i`, `s = 1/2 dx^T W dx` and `dx`.
fn residual<X: Dim, U: Dim>(
    value: &ValueModel<X, U>,
    weights: &VectorOf<X>,
    hessian_scale: f64,
    i: usize,
    x: &VectorOf<X>,
    target: f64,
) -> (f64, f64, VectorOf<X>)
where
    DefaultAllocator: Alloc<X, U>,
{
    let d = value.delta(i, x);
    let q = value.v[i] + d.dot(&value.vx[i]) + 0.5 * hessian_scale * d.dot(&(&value.vxx[i] * &d));
    (target - q, half_metric(&d, weights), d)
}

/// Fit the far-field coefficients of `planner`'s value model to its own closed loop on `plant`
/// (module docs), set them in the planner, and report each round. The planner keeps its
/// options; its warm start is reset.
pub fn fit<D, C, X: Dim, U: Dim>(
    planner: &mut Ihmpc<D, C, X, U>,
    plant: &impl Dynamics<X, U>,
    options: &FarFieldOptions,
) -> Result<Vec<FarFieldRound>>
where
    D: Dynamics<X, U>,
    C: RunningCost<X, U>,
    DefaultAllocator: Alloc<X, U>,
{
    options.validate()?;
    let weights = planner.weights.clone();
    let starts = sample_starts(&planner.value, &weights, options);
    let scale = planner.hessian_scale;
    let mut rounds = Vec::with_capacity(options.rounds);
    for _ in 0..options.rounds {
        let mut samples = Vec::with_capacity(starts.len());
        for x in &starts {
            if let Some(v) = closed_loop_value(planner, plant, x, options.steps, options.end_radius)? {
                samples.push((x.clone(), v));
            }
        }
        let field = fit_coefficients(
            &planner.value,
            &weights,
            scale,
            &samples,
            options.window,
            options.cubic,
        );
        // Mean |target - model| with the quadratic models alone and with the fitted far field.
        let (mut quadratic, mut fitted) = (0.0, 0.0);
        for (x, t) in &samples {
            let i = planner.value.nearest(x, &weights);
            let (r, s, d) = residual(&planner.value, &weights, scale, i, x, *t);
            let far = field.quartic[i] * s * s + field.cubic.get(i).map_or(0.0, |c| s * c.dot(&d));
            quadratic += r.abs();
            fitted += (r - far).abs();
        }
        let used = samples.len().max(1) as f64;
        let beta = &field.quartic;
        rounds.push(FarFieldRound {
            starts: starts.len(),
            used: samples.len(),
            mean_residual_quadratic: quadratic / used,
            mean_residual_fitted: fitted / used,
            beta_mean: beta.iter().sum::<f64>() / beta.len().max(1) as f64,
            beta_max: beta.iter().copied().fold(0.0, f64::max),
        });
        planner.set_far_field(field)?;
    }
    planner.reset();
    Ok(rounds)
}

/// SplitMix64 (Steele, Lea, Flood 2014): a fixed algorithm, so the starts are the same on every
/// platform and version.
struct SplitMix64(u64);

impl SplitMix64 {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    /// Uniform in `(0, 1]`.
    fn uniform(&mut self) -> f64 {
        ((self.next() >> 11) as f64 + 1.0) / (1u64 << 53) as f64
    }

    fn gaussian(&mut self) -> f64 {
        let (a, b) = (self.uniform(), self.uniform());
        (-2.0 * a.ln()).sqrt() * (std::f64::consts::TAU * b).cos()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{Const, Matrix, Vector};

    fn ring(n: usize) -> ValueModel<Const<2>, Const<1>> {
        let states = (0..n)
            .map(|i| {
                let a = std::f64::consts::TAU * i as f64 / n as f64;
                Vector::<2>::new(a.cos(), a.sin())
            })
            .collect();
        ValueModel {
            states,
            controls: vec![Vector::<1>::zeros(); n],
            shift: Vector::<2>::zeros(),
            average_cost: 0.0,
            v: vec![0.0; n],
            vx: vec![Vector::<2>::zeros(); n],
            vxx: vec![Matrix::<2, 2>::identity(); n],
            gains: vec![Matrix::<1, 2>::zeros(); n],
            invariant: vec![],
            periodic: vec![],
            far: vec![],
            far_cubic: vec![],
        }
    }

    #[test]
    fn the_fit_recovers_planted_coefficients() {
        let value = ring(24);
        let w = value.default_weights();
        let options = FarFieldOptions {
            directions: 6,
            ..FarFieldOptions::default()
        };
        let starts = sample_starts(&value, &w, &options);
        assert_eq!(starts.len(), 24 * 4 * 6);
        // Targets: the quadratic model plus 2 s^2 + s (c . d), c = 0.5 (x(i) direction).
        let samples: Vec<_> = starts
            .iter()
            .map(|x| {
                let i = value.nearest(x, &w);
                let d = value.delta(i, x);
                let s = 0.5 * d.iter().zip(w.iter()).map(|(a, b)| b * a * a).sum::<f64>();
                let c = value.states[i] * 0.5;
                (*x, 0.5 * d.norm_squared() + 2.0 * s * s + s * c.dot(&d))
            })
            .collect();
        let fit = fit_coefficients(&value, &w, 1.0, &samples, 0, true);
        for i in 0..24 {
            assert!((fit.quartic[i] - 2.0).abs() < 1e-6, "{}", fit.quartic[i]);
            assert!((fit.cubic[i] - value.states[i] * 0.5).norm() < 1e-6);
        }
        let quartic_only = fit_coefficients(&value, &w, 1.0, &samples, 2, false);
        assert!(quartic_only.cubic.is_empty());
        assert!(quartic_only.quartic.iter().all(|b| *b > 0.0));
    }

    #[test]
    fn bad_settings_and_coefficients_are_refused_by_name() {
        let bad = FarFieldOptions {
            radii: vec![1.0, f64::NAN],
            ..FarFieldOptions::default()
        };
        assert!(
            bad.validate()
                .unwrap_err()
                .to_string()
                .contains("far_field.radii")
        );
        let bad = FarFieldOptions {
            steps: 0,
            ..FarFieldOptions::default()
        };
        assert!(
            bad.validate()
                .unwrap_err()
                .to_string()
                .contains("far_field.steps")
        );
        assert!(FarFieldOptions::default().validate().is_ok());
    }
}
