//! The closed loop of MPC (§V): at every control step, one planning call from the measured
//! state, the policy's control, one step of the plant, which may be another model than the
//! planner's (the model error of §VII-C).
//!
//! [`Planner`] is the contract: one warm-started improvement per call, then a policy that
//! gives a control for any state. [`decide`] is one plan-and-act; [`run`] drives a plant for a
//! number of steps with a disturbance hook (pushes) and a divergence guard, recording every
//! step.

use super::Ihmpc;
use crate::ddp::SolveSummary;
use crate::error::{Error, Result};
use crate::model::{Alloc, Allocator, DefaultAllocator, Dim, Dynamics, RunningCost, VectorOf};
use std::time::Instant;

/// A receding-horizon planner: [`Planner::plan`] improves the plan from the state `x` (one
/// warm-started call), [`Planner::action`] is the current policy's control at any state.
pub trait Planner<X: Dim, U: Dim>
where
    DefaultAllocator: Alloc<X, U>,
{
    /// One planning call from `x`; on error the previous plan is kept.
    fn plan(&mut self, x: &VectorOf<X>) -> Result<SolveSummary>;
    /// The current policy's control at `x`.
    fn action(&self, x: &VectorOf<X>) -> VectorOf<U>;
}

impl<D, C, X: Dim, U: Dim> Planner<X, U> for Ihmpc<D, C, X, U>
where
    D: Dynamics<X, U>,
    C: RunningCost<X, U>,
    DefaultAllocator: Alloc<X, U>,
{
    fn plan(&mut self, x: &VectorOf<X>) -> Result<SolveSummary> {
        Ihmpc::plan(self, x)
    }

    fn action(&self, x: &VectorOf<X>) -> VectorOf<U> {
        Ihmpc::action(self, x)
    }
}

/// What one plan-and-act gave.
#[derive(Clone, Debug, PartialEq)]
pub struct Decision<U: Dim>
where
    DefaultAllocator: Allocator<U>,
{
    /// The control to apply.
    pub control: VectorOf<U>,
    /// Wall-clock seconds of the planning call.
    pub plan_seconds: f64,
    /// Solver iterations of the call (0 if it failed).
    pub iterations: usize,
    /// Whether the call returned an error (the previous plan's policy acts).
    pub failed: bool,
}

/// Plan from `x` and take the policy's control there.
pub fn decide<P, X: Dim, U: Dim>(planner: &mut P, x: &VectorOf<X>) -> Decision<U>
where
    P: Planner<X, U> + ?Sized,
    DefaultAllocator: Alloc<X, U>,
{
    let clock = Instant::now();
    let (iterations, failed) = match planner.plan(x) {
        Ok(s) => (s.iterations, false),
        Err(_) => (0, true),
    };
    let plan_seconds = clock.elapsed().as_secs_f64();
    Decision {
        control: planner.action(x),
        plan_seconds,
        iterations,
        failed,
    }
}

/// Everything recorded along one closed-loop run.
#[derive(Clone, Debug)]
pub struct Record<X: Dim, U: Dim>
where
    DefaultAllocator: Alloc<X, U>,
{
    /// Plant states, `steps + 1` of them unless the run diverged (after a disturbance:
    /// `states[t]` is the state the planner saw at step `t`).
    pub states: Vec<VectorOf<X>>,
    /// The controls applied.
    pub controls: Vec<VectorOf<U>>,
    /// Wall-clock seconds of each planning call.
    pub plan_seconds: Vec<f64>,
    /// Solver iterations of each planning call (0 for a failed call).
    pub iterations: Vec<usize>,
    /// Planning calls that returned an error (the previous plan was kept).
    pub failed_plans: usize,
    /// The step at which the plant state diverged, if it did (the run stops there; the last
    /// state kept is the last good one).
    pub diverged_at: Option<usize>,
    /// The steps `t` at which the disturbance acted (before `states[t]`):
    /// `states[t - 1] -> states[t]` is then not a plant step alone.
    pub disturbed_at: Vec<usize>,
}

impl<X: Dim, U: Dim> Default for Record<X, U>
where
    DefaultAllocator: Alloc<X, U>,
{
    fn default() -> Self {
        Record {
            states: Vec::new(),
            controls: Vec::new(),
            plan_seconds: Vec::new(),
            iterations: Vec::new(),
            failed_plans: 0,
            diverged_at: None,
            disturbed_at: Vec::new(),
        }
    }
}

/// Drive `plant` from `start` for `steps` control steps with `planner` ([`decide`] at every
/// step). Before each step `t`, `disturb(t, &mut x)` may change the state and says whether it
/// did (pushes); a plant state for which `diverged` holds ends the run
/// ([`Record::diverged_at`]).
pub fn run<P, D, X: Dim, U: Dim>(
    planner: &mut P,
    plant: &D,
    start: &VectorOf<X>,
    steps: usize,
    mut disturb: impl FnMut(usize, &mut VectorOf<X>) -> bool,
    diverged: impl Fn(&VectorOf<X>) -> bool,
) -> Result<Record<X, U>>
where
    P: Planner<X, U> + ?Sized,
    D: Dynamics<X, U> + ?Sized,
    DefaultAllocator: Alloc<X, U>,
{
    if steps == 0 {
        return Err(Error::invalid("steps", "must be at least 1"));
    }
    if !start.iter().all(|v| v.is_finite()) {
        return Err(Error::NonFinite("the initial state".into()));
    }
    let mut rec = Record {
        states: Vec::with_capacity(steps + 1),
        controls: Vec::with_capacity(steps),
        plan_seconds: Vec::with_capacity(steps),
        iterations: Vec::with_capacity(steps),
        ..Record::default()
    };
    let mut x = start.clone();
    for t in 0..steps {
        if disturb(t, &mut x) {
            rec.disturbed_at.push(t);
        }
        rec.states.push(x.clone());
        let d = decide(planner, &x);
        rec.plan_seconds.push(d.plan_seconds);
        rec.iterations.push(d.iterations);
        rec.failed_plans += usize::from(d.failed);
        x = plant.step(&x, &d.control);
        rec.controls.push(d.control);
        if diverged(&x) {
            rec.diverged_at = Some(t + 1);
            return Ok(rec);
        }
    }
    rec.states.push(x);
    Ok(rec)
}

/// The `q`-quantile (`0 <= q <= 1`) of `values` by the nearest rank, `sorted[round((n - 1) q)]`
/// (the median for `q = 0.5`: the upper middle of an even count); NaN when `values` is empty.
/// Summaries of plan times ([`Record::plan_seconds`]) and of benchmarks use it.
pub fn quantile(values: &[f64], q: f64) -> f64 {
    if values.is_empty() || q.is_nan() {
        return f64::NAN;
    }
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q.clamp(0.0, 1.0)).round() as usize]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{Const, Vector};

    #[test]
    fn quantile_takes_the_nearest_rank() {
        assert_eq!(quantile(&[3.0, 1.0, 2.0], 0.5), 2.0);
        assert_eq!(quantile(&[4.0, 1.0, 3.0, 2.0], 0.5), 3.0);
        assert_eq!(quantile(&[4.0, 1.0, 3.0, 2.0], 0.0), 1.0);
        assert_eq!(quantile(&[4.0, 1.0, 3.0, 2.0], 1.0), 4.0);
        assert_eq!(quantile(&(0..11).map(f64::from).collect::<Vec<_>>(), 0.9), 9.0);
        assert!(quantile(&[], 0.5).is_nan());
    }

    /// A planner that always asks `u = -x` and fails every third call.
    struct Gain(usize);

    impl Planner<Const<1>, Const<1>> for Gain {
        fn plan(&mut self, _x: &Vector<1>) -> Result<SolveSummary> {
            self.0 += 1;
            if self.0.is_multiple_of(3) {
                return Err(Error::NonFinite("test".into()));
            }
            Ok(SolveSummary {
                cost: 0.0,
                initial_cost: 0.0,
                iterations: 1,
                accepted: 1,
                mu: 0.0,
                last_alpha: 1.0,
                expected_reduction: 0.0,
                stop: crate::ddp::StopReason::MaxIterations,
            })
        }
        fn action(&self, x: &Vector<1>) -> Vector<1> {
            -x
        }
    }

    /// `x' = x + 0.5 u`.
    struct Half;

    impl Dynamics<Const<1>, Const<1>> for Half {
        fn step(&self, x: &Vector<1>, u: &Vector<1>) -> Vector<1> {
            x + u * 0.5
        }
    }

    #[test]
    fn records_every_step_the_disturbances_and_the_failed_calls() {
        let start = Vector::<1>::new(8.0);
        let rec = run(
            &mut Gain(0),
            &Half,
            &start,
            4,
            |t, x| {
                if t == 2 {
                    x[0] += 1.0;
                }
                t == 2
            },
            |x| !x[0].is_finite(),
        )
        .unwrap();
        let xs: Vec<f64> = rec.states.iter().map(|x| x[0]).collect();
        assert_eq!(xs, vec![8.0, 4.0, 3.0, 1.5, 0.75]);
        assert_eq!(rec.controls.len(), 4);
        assert_eq!(rec.iterations, vec![1, 1, 0, 1]);
        assert_eq!(rec.failed_plans, 1);
        assert_eq!(rec.disturbed_at, vec![2]);
        assert_eq!(rec.diverged_at, None);
    }

    #[test]
    fn a_diverging_plant_ends_the_run_at_the_last_good_state() {
        struct Blow;
        impl Dynamics<Const<1>, Const<1>> for Blow {
            fn step(&self, x: &Vector<1>, _u: &Vector<1>) -> Vector<1> {
                x * 100.0
            }
        }
        let rec = run(
            &mut Gain(0),
            &Blow,
            &Vector::<1>::new(1.0),
            10,
            |_, _| false,
            |x| x[0].abs() > 1e5,
        )
        .unwrap();
        assert_eq!(rec.diverged_at, Some(3));
        assert_eq!(rec.states.len(), 3);
        assert!(
            run(
                &mut Gain(0),
                &Half,
                &Vector::<1>::new(f64::NAN),
                1,
                |_, _| false,
                |_| false
            )
            .is_err()
        );
        assert!(
            run(
                &mut Gain(0),
                &Half,
                &Vector::<1>::new(0.0),
                0,
                |_, _| false,
                |_| false
            )
            .is_err()
        );
    }
}
