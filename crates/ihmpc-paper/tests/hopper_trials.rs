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
