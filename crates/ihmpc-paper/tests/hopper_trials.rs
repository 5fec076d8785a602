//! Closed-loop hopper experiments at small sizes (paper §VII-B, §IV): a recovery from a mild
//! perturbation, an upside-down start, plain MPC falling, pushes, and a diverging plant.

use ihmpc::model::Const;
use ihmpc::model::{Dynamics, Vector};
use ihmpc_paper::experiments::hopper;
use ihmpc_paper::experiments::hopper_trials::{
    self as trials, Controller, Criterion, Offline, Push, StartDistribution, StartKind,
};
use ihmpc_paper::systems::hopper::{HopperCost, NU, NX};

mod common;
use common::{fit, gait};

fn offline() -> Offline<'static> {
    Offline {
        gait: gait(),
        value: &fit().value,
        restart_every_step: true,
    }
}

#[test]
fn ihmpc_recovers_from_a_mild_perturbation_and_plain_mpc_falls() {
    let g = gait();
    let criterion = Criterion::for_gait(g);
    let mut start = g.cycle.states[5];
    start[5] += 0.5;
    start[7] -= 1.0;
    start[9] += 2.0;
    let (run, o) = offline()
        .trial(&g.hopper, Controller::Ihmpc, 10, &start, 200, &[], &criterion)
        .unwrap();
    assert_eq!(run.states.len(), 201);
    assert!(o.success, "{o:?}");
    assert!(
        (o.mean_speed - g.summary.mean_speed).abs() < 0.1 * g.summary.mean_speed,
        "{o:?}"
    );
    // Back on the gait: the cycle's cost over the last two periods.
    assert!(
        (o.average_cost_window - g.summary.average_cost).abs() < 0.02 * g.summary.average_cost,
        "{o:?}"
    );
    assert!(o.max_iterations <= 5);

    // Plain MPC with the same horizon, from the cycle itself, falls over (§IV).
    let (_, m) = offline()
        .trial(
            &g.hopper,
            Controller::Mpc,
            10,
            &g.cycle.states[0],
            200,
            &[],
            &criterion,
        )
        .unwrap();
    assert!(!m.success, "{m:?}");
    assert!(
        m.com_height_window[1] < 0.3,
        "plain MPC should end lying down: {m:?}"
    );
}

#[test]
fn an_upside_down_start_gets_up_and_hops() {
    let g = gait();
    let x = default_start(g, 2, StartKind::UpsideDown);
    assert!((x[2] - std::f64::consts::PI).abs() < 0.5);
    assert!(g.hopper.clearance(&x) > 0.29);
    let (_, o) = offline()
        .trial(
            &g.hopper,
            Controller::Ihmpc,
            15,
            &x,
            500,
            &[],
            &Criterion::for_gait(g),
        )
        .unwrap();
    assert!(o.success, "{o:?}");
}

#[test]
fn pushes_change_the_centre_of_mass_velocity_and_are_survived() {
    let g = gait();
    let push = Push {
        step: 40,
        dv: [0.6, 0.3],
    };
    let mut planner = offline().planner(Controller::Ihmpc, 10).unwrap();
    let run = trials::simulate(&mut planner, &g.hopper, &g.cycle.states[0], 240, &[push]).unwrap();
    // states[40] is the pushed state: its COM velocity differs from the unpushed one by dv.
    let mut planner = offline().planner(Controller::Ihmpc, 10).unwrap();
    let free = trials::simulate(&mut planner, &g.hopper, &g.cycle.states[0], 40, &[]).unwrap();
    let (_, v_pushed) = g.hopper.com(&run.states[40]);
    let (_, v_free) = g.hopper.com(&free.states[40]);
    assert!((v_pushed[0] - v_free[0] - 0.6).abs() < 1e-9);
    assert!((v_pushed[1] - v_free[1] - 0.3).abs() < 1e-9);
    let o = trials::judge(
        &g.hopper,
        &HopperCost::paper(&g.hopper),
        &fit().value,
        &run,
        &Criterion::for_gait(g),
    );
    assert!(o.success, "{o:?}");
}

/// A plant whose state turns non-finite after a few steps.
struct Exploding;

impl Dynamics<Const<NX>, Const<NU>> for Exploding {
    fn step(&self, x: &Vector<NX>, u: &Vector<NU>) -> Vector<NX> {
        let next = gait().hopper.step(x, u);
        if x[0] > 0.05 { next * f64::NAN } else { next }
    }
}

#[test]
fn a_diverging_plant_ends_the_run_and_fails_it() {
    let g = gait();
    let mut planner = offline().planner(Controller::Ihmpc, 10).unwrap();
    let run = trials::simulate(&mut planner, &Exploding, &g.cycle.states[0], 200, &[]).unwrap();
    let t = run.diverged_at.expect("diverged");
    assert!(t < 200);
    assert_eq!(run.states.len(), t);
    assert!(run.states.iter().all(|x| x.iter().all(|v| v.is_finite())));
    let o = trials::judge(
        &g.hopper,
        &HopperCost::paper(&g.hopper),
        &fit().value,
        &run,
        &Criterion::for_gait(g),
    );
    assert!(!o.success);
    assert!(o.reason.contains("diverged"), "{}", o.reason);
    assert!(o.mean_speed.is_finite() && o.average_cost.is_finite());
}

#[test]
fn value_models_compare_angles_modulo_a_full_turn() {
    let v = &fit().value;
    assert_eq!(v.periodic, vec![2, 3, 4]);
    let w = v.default_weights();
    for i in [0, 13, 27] {
        let x = v.states[i];
        let mut turned = x;
        turned[4] += std::f64::consts::TAU;
        turned[2] -= std::f64::consts::TAU;
        assert_eq!(v.nearest(&turned, &w), v.nearest(&x, &w));
        assert!((v.delta(i, &turned) - v.delta(i, &x)).amax() < 1e-12);
        assert!((v.evaluate(i, &turned) - v.evaluate(i, &x)).abs() < 1e-9);
    }
}

/// Start `i` of the pipeline's default recovery set (seed 2011) around `g`, checked to be of
/// family `kind`.
fn default_start(g: &hopper::GaitStage, i: usize, kind: StartKind) -> Vector<NX> {
    let starts = trials::recovery_starts(
        &g.hopper,
        &g.cycle.states,
        &StartDistribution::default(),
        i + 1,
        2011,
    )
    .unwrap();
    assert_eq!(starts[i].kind, kind);
    Vector::<NX>::from_column_slice(&starts[i].state)
}

#[test]
fn ihmpc_holds_the_default_1_m_per_s_gait_in_one_iteration_per_step() {
    let g = gait();
    let (_, o) = offline()
        .trial(
            &g.hopper,
            Controller::Ihmpc,
            10,
            &g.cycle.states[0],
            200,
            &[],
            &Criterion::for_gait(g),
        )
        .unwrap();
    assert!(o.success && (o.mean_speed - 1.0).abs() < 0.02, "{o:?}");
    assert!(o.mean_iterations < 1.01, "{o:?}");
    assert!(
        (o.average_cost_window - g.summary.average_cost).abs() < 0.02 * g.summary.average_cost,
        "{o:?}"
    );
}

#[test]
fn every_plan_keeps_the_models_torque_limit() {
    let g = gait();
    let limit = g
        .hopper
        .config()
        .torque_limit
        .value()
        .expect("the default model limits its torques");
    let x = default_start(g, 20, StartKind::UpsideDown);
    let criterion = Criterion::for_gait(g);
    let (run, _) = offline()
        .trial(&g.hopper, Controller::Ihmpc, 10, &x, 100, &[], &criterion)
        .unwrap();
    let most = run.controls.iter().map(|u| u.amax()).fold(0.0, f64::max);
    assert!(most <= limit + 1e-9, "{most} > {limit}");
}

#[test]
fn the_model_error_criterion_widens_the_speed_band_and_rejudges_an_outcome() {
    let g = gait();
    let strict = Criterion::for_gait(g);
    let hops = Criterion::for_model_error(g);
    assert_eq!(hops.window_steps, strict.window_steps);
    assert!((hops.speed_tolerance - 2.5 * strict.speed_tolerance).abs() < 1e-12);
    let (run, o) = offline()
        .trial(
            &g.hopper,
            Controller::Ihmpc,
            10,
            &g.cycle.states[0],
            100,
            &[],
            &strict,
        )
        .unwrap();
    assert!(o.success, "{o:?}");
    // Rejudging reuses the window statistics: the same verdict as judging the run again.
    let plant_cost = HopperCost {
        hopper: g.hopper.clone(),
        ..g.cost.clone()
    };
    let judged = trials::judge(&g.hopper, &plant_cost, &fit().value, &run, &hops);
    assert_eq!(hops.rejudge(&o).unwrap(), judged);
    // A hopper at 70% of the cycle's speed hops by the model-error criterion only.
    let slow = trials::Outcome {
        mean_speed: 0.7 * strict.speed,
        ..o.clone()
    };
    let r = strict.rejudge(&slow).unwrap();
    assert!(!r.success && r.reason.contains("mean speed"), "{r:?}");
    assert!(hops.rejudge(&slow).unwrap().success);
    // Another window cannot reuse the statistics.
    let other = Criterion {
        window_steps: 40,
        ..strict
    };
    let e = other.rejudge(&o).err().unwrap().to_string();
    assert!(e.contains("window_steps"), "{e}");
}

/// The same hopper with its sizes given at run time (`Dyn`, through [`RuntimeSized`]): the
/// value fit of §VI and 10 s of IHMPC in closed loop from a perturbed start with a push give
/// the fixed-size bits.
#[test]
fn runtime_sized_hopper_gives_the_fixed_size_fit_and_closed_loop_bits() {
    use ihmpc::controller::closed_loop;
    use ihmpc::controller::{Ihmpc, IhmpcOptions};
    use ihmpc::cycle::LimitCycle;
    use ihmpc::ddp::{ControlLimits, DdpOptions};
    use ihmpc::model::{Dyn, RuntimeSized, VectorOf};
    use ihmpc::value;
    let g = gait();
    let d = |v: &Vector<NX>| VectorOf::<Dyn>::from_column_slice(v.as_slice());
    let du = |v: &Vector<NU>| VectorOf::<Dyn>::from_column_slice(v.as_slice());
    let cycle = LimitCycle::<Dyn, Dyn> {
        states: g.cycle.states.iter().map(d).collect(),
        controls: g.cycle.controls.iter().map(du).collect(),
        shift: d(&g.cycle.shift),
        costs: g.cycle.costs.clone(),
        residuals: g.cycle.residuals.iter().map(d).collect(),
        average_cost: g.cycle.average_cost,
        max_dynamics_residual: g.cycle.max_dynamics_residual,
    };
    let model = RuntimeSized::<_, NX, NU>::new(&g.hopper);
    let cost = RuntimeSized::<_, NX, NU>::new(&g.cost);
    let options = hopper::value_options(false);
    let (init, _) = value::backward_integration(&model, &cost, &cycle, &options).unwrap();
    let (fitted, _) = value::least_squares(&model, &cost, &cycle, Some(&init), &options).unwrap();
    let fixed = &fit().value;
    assert_eq!(fitted.v, fixed.v);
    for i in 0..fixed.len() {
        assert_eq!(fitted.vx[i].as_slice(), fixed.vx[i].as_slice(), "V_x at {i}");
        assert_eq!(fitted.vxx[i].as_slice(), fixed.vxx[i].as_slice(), "V_xx at {i}");
        assert_eq!(fitted.gains[i].as_slice(), fixed.gains[i].as_slice(), "K at {i}");
    }

    let mut fixed_planner = offline().planner(Controller::Ihmpc, 10).unwrap();
    let f = trials::planner_options(Controller::Ihmpc, 10);
    let limit = g.hopper.config().torque_limit.value().expect("a torque limit");
    let dyn_options = IhmpcOptions::<Dyn> {
        horizon: f.horizon,
        ddp: DdpOptions {
            second_order: f.ddp.second_order,
            max_iterations: f.ddp.max_iterations,
            max_seconds: f.ddp.max_seconds,
            tolerance: f.ddp.tolerance,
            mu_init: f.ddp.mu_init,
            mu_min: f.ddp.mu_min,
            mu_max: f.ddp.mu_max,
            mu_factor: f.ddp.mu_factor,
            alphas: f.ddp.alphas.clone(),
            accept_ratio: f.ddp.accept_ratio,
            limits: Some(
                ControlLimits::new(
                    VectorOf::<Dyn>::repeat(NU, -limit),
                    VectorOf::<Dyn>::repeat(NU, limit),
                )
                .unwrap(),
            ),
        },
        terminal: f.terminal,
        terminal_hessian_scale: f.terminal_hessian_scale,
        restart_every_step: true,
    };
    let mut dyn_planner = Ihmpc::new(model, cost, fitted, dyn_options).unwrap();
    let mut start = g.cycle.states[7];
    start[5] += 0.4;
    start[9] -= 1.5;
    let steps = 500;
    let fixed_run = trials::simulate(
        &mut fixed_planner,
        &g.hopper,
        &start,
        steps,
        &[Push {
            step: 150,
            dv: [0.5, 0.2],
        }],
    )
    .unwrap();
    let push = |t: usize, x: &mut VectorOf<Dyn>| {
        if t == 150 {
            x[5] += 0.5;
            x[6] += 0.2;
        }
        t == 150
    };
    let diverged = |x: &VectorOf<Dyn>| trials::diverged(&Vector::<NX>::from_column_slice(x.as_slice()));
    let dyn_run = closed_loop::run(&mut dyn_planner, &model, &d(&start), steps, push, diverged).unwrap();
    assert_eq!(fixed_run.diverged_at, None);
    assert_eq!(dyn_run.states.len(), steps + 1);
    for (t, (a, b)) in fixed_run.states.iter().zip(&dyn_run.states).enumerate() {
        assert_eq!(a.as_slice(), b.as_slice(), "state at step {t}");
    }
    for (a, b) in fixed_run.controls.iter().zip(&dyn_run.controls) {
        assert_eq!(a.as_slice(), b.as_slice());
    }
    assert_eq!(fixed_run.iterations, dyn_run.iterations);
}
