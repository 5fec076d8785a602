//! The hopper's limit cycle and value models (paper §VII-B, first stages): the full N = 40
//! ring of 20 ms steps, optimised once from the built-in defaults and shared by the tests.

use ihmpc::controller::IhmpcOptions;
use ihmpc::model::Dynamics;
use ihmpc_paper::experiments::hopper::{self, GaitConfig, GaitStage, Tracking};
use ihmpc_paper::systems::hopper::HopperConfig;

mod common;
use common::{fit, gait};

/// `max_i |x(i+1) - f(x(i), u(i))|`, recomputed by stepping the plant.
fn plant_residual(
    g: &GaitStage,
    cycle: &ihmpc::cycle::LimitCycle<ihmpc::model::Const<10>, ihmpc::model::Const<2>>,
) -> f64 {
    (0..cycle.len())
        .map(|i| (cycle.successor(i) - g.hopper.step(&cycle.states[i], &cycle.controls[i])).norm())
        .fold(0.0, f64::max)
}

#[test]
fn initial_ring_is_kinematically_consistent() {
    let config = GaitConfig::default();
    let h = ihmpc_paper::systems::hopper::Hopper::paper();
    let ring = hopper::initial_ring(&h, &config).unwrap();
    let dt = config.hopper.time_step;
    assert_eq!(ring.len(), config.steps);
    assert!((ring.shift[0] - config.speed * config.steps as f64 * dt).abs() < 1e-15);
    for i in 0..ring.len() {
        let (x, xn) = (ring.states[i], ring.successor(i));
        // Semi-implicit Euler position rows: q' = q + h v'.
        for k in 0..5 {
            assert!(
                (xn[k] - x[k] - dt * xn[5 + k]).abs() < 1e-12,
                "point {i} coordinate {k}"
            );
        }
    }
    // Stance: the foot sphere rests on the ground at one point.
    let r = config.hopper.segments[0].radius;
    for i in 0..=config.stance_steps {
        assert!((ring.states[i][1] - r).abs() < 1e-12);
        assert!(ring.states[i][0].abs() < 1e-12);
    }
    // The centre of mass advances at the requested speed (its horizontal position is linear
    // in time by construction).
    for i in 1..ring.len() {
        let a = h.com(&ring.states[i - 1]).0[0];
        let b = h.com(&ring.states[i]).0[0];
        assert!(((b - a) / dt - config.speed).abs() < 1e-9, "point {i}");
    }
}

#[test]
fn gait_closes_hops_and_beats_standing_still() {
    let g = gait();
    let f = &g.fixed_speed_summary;
    let s = &g.summary;
    // Dynamically consistent, checked by stepping the plant, not by the optimiser's report.
    // (The continuation's last stage, lambda = 1e9, stops at its iteration limit with the
    // defects at a few 1e-6.)
    assert!(plant_residual(g, &g.fixed_speed_cycle) < 1e-5);
    assert!(plant_residual(g, &g.cycle) < 1e-5);
    assert!(g.cycle.max_dynamics_residual < 1e-5);
    // The fixed-speed cycle moves at exactly 1 m/s per period, its centre of mass on average too.
    assert_eq!(f.mean_speed, 1.0);
    assert!((f.mean_com_speed - 1.0).abs() < 0.05, "{}", f.mean_com_speed);
    // The released cycle, its cost's target calibrated, hops at the task's 1 m/s.
    let goal = GaitConfig::default().gait_speed.unwrap();
    assert!(
        (s.mean_speed - goal).abs() <= GaitConfig::default().gait_speed_tolerance,
        "{s:?}"
    );
    assert_eq!(g.calibration.last().map(|p| p[1]), Some(s.mean_speed));
    assert_eq!(g.speed_calibrated, Some(true));
    assert!(g.cost.target_speed > 1.0, "{}", g.cost.target_speed);
    // A hopping gait: steps airborne and steps on the ground, in both cycles.
    for sm in [f, s] {
        assert!(sm.airborne_steps >= 5 && sm.airborne_steps <= 35, "{sm:?}");
        assert!(sm.contact_steps >= 5, "{sm:?}");
    }
    // Standing still costs at least w_speed (0 - v*)^2 per step: the released gait beats it
    // under its calibrated cost. (Under the paper's cost as written, v* = 1, the fixed 1 m/s
    // gait of the torque-limited plant does not: docs/hopper-ihmpc.md.)
    assert!(s.average_cost < 10.0 * g.cost.target_speed.powi(2) - 0.5, "{s:?}");
    // (The duality of the calibrated cost, paper cost = fixed-speed cost - 20 (v* - 1) times
    // the speed deficit, holds only at converged optima; with the stages stopped at their
    // iteration limits it is off by about 1 per step, docs/hopper-ihmpc.md.)
}

#[test]
fn the_paper_cost_as_written_prefers_a_slower_gait() {
    // One round of calibration is the release under the paper's cost as written, and it
    // reports that it missed the requested 1 m/s.
    let g = hopper::optimize_gait(&GaitConfig {
        gait_speed_rounds: 1,
        ..GaitConfig::default()
    })
    .unwrap();
    let s = &g.summary;
    assert_eq!(g.speed_calibrated, Some(false));
    assert_eq!(g.calibration, vec![[1.0, s.mean_speed]]);
    assert_eq!(g.cost.target_speed, 1.0);
    assert!(s.mean_speed > 0.5 && s.mean_speed < 0.9, "{s:?}");
    assert!(s.max_dynamics_residual < 1e-6 && s.airborne_steps >= 5, "{s:?}");
    // Free to choose its speed, it beats the 1 m/s optimum of the same cost.
    assert!(s.average_cost < g.fixed_speed_summary.average_cost - 0.1, "{s:?}");
    assert!((g.paper_average_cost() - s.average_cost).abs() < 1e-9);
}

#[test]
fn value_fit_is_consistent_with_the_backward_step() {
    let f = fit();
    assert!(f.backward.relative_mismatch < 1e-9, "{:?}", f.backward);
    assert!(f.least_squares.relative_mismatch < 1e-9, "{:?}", f.least_squares);
    assert!(f.least_squares.mismatch_norm <= f.backward.mismatch_norm * (1.0 + 1e-9));
    // Invariant along the horizontal position (to rounding).
    for (g, h) in f.value.vx.iter().zip(&f.value.vxx) {
        assert!(g[0].abs() <= 1e-9 * g.amax(), "{g:?}");
        let off = h.row(0).amax().max(h.column(0).amax());
        assert!(off <= 1e-9 * h.amax(), "{off}");
    }
}

#[test]
fn local_feedback_holds_the_plant_on_the_cycle() {
    let g = gait();
    let v = &fit().value;
    let open = hopper::track_cycle(&g.hopper, &g.hopper, v, 3, Tracking::OpenLoop).unwrap();
    let closed = hopper::track_cycle(&g.hopper, &g.hopper, v, 3, Tracking::TimeIndexed).unwrap();
    let nearest = hopper::track_cycle(&g.hopper, &g.hopper, v, 3, Tracking::Nearest).unwrap();
    assert!(closed.max_deviation < 1e-3, "{closed:?}");
    assert!(nearest.max_deviation < 1e-3, "{nearest:?}");
    // Without feedback the rounding errors grow: the cycle is open-loop unstable.
    assert!(open.max_deviation > 100.0 * closed.max_deviation, "{open:?}");
    assert!((closed.mean_speed - g.summary.mean_speed).abs() < 1e-3);
}

#[test]
fn invalid_configurations_name_the_field() {
    let bad = |c: GaitConfig, field: &str| {
        let e = hopper::optimize_gait(&c).unwrap_err().to_string();
        assert!(e.contains(field), "{e}");
    };
    bad(
        GaitConfig {
            steps: 3,
            ..GaitConfig::default()
        },
        "steps",
    );
    bad(
        GaitConfig {
            stance_steps: 39,
            ..GaitConfig::default()
        },
        "stance_steps",
    );
    bad(
        GaitConfig {
            speed: f64::NAN,
            ..GaitConfig::default()
        },
        "speed",
    );
    bad(
        GaitConfig {
            gait_speed: Some(-1.0),
            ..GaitConfig::default()
        },
        "gait_speed",
    );
    bad(
        GaitConfig {
            release_lambdas: vec![],
            ..GaitConfig::default()
        },
        "gait_speed",
    );
    bad(
        GaitConfig {
            control_weight: 0.0,
            ..GaitConfig::default()
        },
        "control_weight",
    );
    bad(
        GaitConfig {
            hopper: HopperConfig {
                joint_limits: Some(ihmpc_paper::systems::hopper::JointLimits {
                    knee: [1.0, -1.0],
                    ..ihmpc_paper::systems::hopper::JointLimits::symmetric(2.0)
                }),
                ..HopperConfig::default()
            },
            ..GaitConfig::default()
        },
        "joint_limits.knee",
    );
    bad(
        GaitConfig {
            touchdown_height: 0.9,
            ..GaitConfig::default()
        },
        "touchdown_height",
    );
    bad(
        GaitConfig {
            foot_lift: -1.0,
            ..GaitConfig::default()
        },
        "foot_lift",
    );
    bad(
        GaitConfig {
            lambdas: vec![],
            ..GaitConfig::default()
        },
        "lambdas",
    );
    bad(
        GaitConfig {
            sigmas: vec![1.0],
            ..GaitConfig::default()
        },
        "sigmas",
    );
    bad(
        GaitConfig {
            hopper: HopperConfig {
                time_step: -0.02,
                ..HopperConfig::default()
            },
            ..GaitConfig::default()
        },
        "time_step",
    );
    let e = serde_json::from_str::<GaitConfig>(r#"{"stepz": 40}"#)
        .unwrap_err()
        .to_string();
    assert!(e.contains("stepz"), "{e}");
    let c: GaitConfig = serde_json::from_str(r#"{"steps": 30}"#).unwrap();
    assert_eq!(c.steps, 30);
    assert_eq!(c.stance_steps, GaitConfig::default().stance_steps);
}

#[test]
fn ihmpc_run_reports_its_measurements() {
    // A short closed-loop run: the report is finite and consistent with the states.
    let g = gait();
    let mut opts = IhmpcOptions::paper(10);
    opts.ddp.second_order = false;
    let (r, states) = hopper::run_ihmpc(
        g.hopper.clone(),
        &g.hopper,
        &g.cost,
        fit().value.clone(),
        opts,
        &g.cycle.states[0],
        5,
    )
    .unwrap();
    assert_eq!(states.len(), 6);
    assert_eq!(r.steps, 5);
    for w in states.windows(2) {
        assert!(w[1].iter().all(|v| v.is_finite()));
    }
    assert!(r.median_plan_seconds <= r.max_plan_seconds);
    let z: Vec<f64> = states.iter().map(|x| g.hopper.com(x).0[1]).collect();
    assert!(
        z.iter()
            .all(|&v| v >= r.com_height_range[0] - 1e-12 && v <= r.com_height_range[1] + 1e-12)
    );
}

/// Smallest eigenvalue of the Hessian, with respect to all `2 hz` controls, of the planner's
/// objective `sum l + V~(x(hz))` (the true rollout cost and the IHMPC terminal cost with the
/// given Hessian factor) at the cycle's controls from cycle point `p`, by central differences.
fn planner_curvature(g: &GaitStage, scale: f64, p: usize, hz: usize) -> f64 {
    hopper::planner_curvature(g, &fit().value, scale, p, hz)
}

#[test]
fn scaled_terminal_hessian_makes_the_cycle_nearly_a_minimum_of_the_planner() {
    // With the paper's terminal cost (factor 1) the cycle's controls are a saddle of the 10-step
    // planning objective at most phases; with the hopper's factor the objective is convex at
    // most phases, and its most negative curvature is much smaller.
    let g = gait();
    let n = g.cycle.len();
    let curvatures =
        |scale: f64| -> Vec<f64> { (0..n).map(|p| planner_curvature(g, scale, p, 10)).collect() };
    let plain = curvatures(1.0);
    let scaled = curvatures(hopper::TERMINAL_HESSIAN_SCALE);
    let negative = |c: &[f64]| c.iter().filter(|&&e| e < 0.0).count();
    let smallest = |c: &[f64]| c.iter().copied().fold(f64::INFINITY, f64::min);
    assert!(negative(&plain) >= 20 && smallest(&plain) < -1.0, "{plain:?}");
    assert!(2 * negative(&scaled) <= negative(&plain), "{scaled:?}");
    assert!(smallest(&scaled) > smallest(&plain) / 50.0, "{scaled:?}");
}

#[test]
fn ihmpc_with_the_scaled_terminal_keeps_the_gait() {
    // From a perturbed cycle state the closed loop hops the gait again: its advance per period
    // and its average cost are the cycle's (it settles within a few cm and tenths of rad/s of
    // the cycle, not onto it: the cycle's optimisation stops at its iteration limits); with
    // the paper's terminal cost it falls behind and pays twice the cost.
    let g = gait();
    let value = &fit().value;
    let mut start = g.cycle.states[13];
    for (k, v) in start.iter_mut().enumerate() {
        *v += 0.01 * ((k as f64 * 1.7).sin());
    }
    let steps = 280;
    let run = |opts: IhmpcOptions<ihmpc::model::Const<2>>| {
        hopper::run_ihmpc(
            g.hopper.clone(),
            &g.hopper,
            &g.cost,
            value.clone(),
            opts,
            &start,
            steps,
        )
    };
    let (r, states) = run(hopper::ihmpc_options(10)).unwrap();
    let last = &states[steps - 40..];
    let advance = g.hopper.com(&last[40]).0[0] - g.hopper.com(&last[0]).0[0];
    assert!(
        (advance - g.cycle.shift[0]).abs() < 0.01 * g.cycle.shift[0],
        "advance {advance}"
    );
    assert!(
        (r.average_cost - g.summary.average_cost).abs() < 0.02 * g.summary.average_cost,
        "{r:?}"
    );
    assert!(r.mean_iterations < 2.0 && r.failed_plans == 0);
    let mut paper = IhmpcOptions::paper(10);
    paper.ddp.second_order = false;
    let (p, plain) = run(paper).unwrap();
    let lost = g.hopper.com(&plain[steps]).0[0] - g.hopper.com(&plain[steps - 40]).0[0];
    assert!(lost < 0.5 * g.cycle.shift[0], "advance {lost}");
    assert!(p.average_cost > 1.5 * g.summary.average_cost, "{p:?}");
}

#[test]
fn terminal_hessian_scale_is_validated() {
    let g = gait();
    for bad in [0.5, f64::NAN, f64::INFINITY] {
        let mut o = hopper::ihmpc_options(10);
        o.terminal_hessian_scale = bad;
        let e = ihmpc::controller::Ihmpc::new(g.hopper.clone(), g.cost.clone(), fit().value.clone(), o)
            .unwrap_err();
        assert!(e.to_string().contains("terminal_hessian_scale"), "{e}");
    }
}

#[test]
fn scaled_terminal_matches_its_derivatives_and_the_value_on_the_cycle() {
    // The terminal cost's gradient and Hessian agree with central differences of its value; on
    // a cycle point the value and gradient do not depend on the factor.
    use ihmpc::controller::CycleTerminal;
    use ihmpc::model::TerminalCost;
    let value = &fit().value;
    let weights = value.default_weights();
    let scratch =
        ihmpc::controller::TerminalScratch::new(ihmpc::model::Const::<{ ihmpc_paper::systems::hopper::NX }>);
    let t = |s| CycleTerminal {
        value,
        weights: &weights,
        hessian_scale: s,
        soft_phase: None,
        scratch: &scratch,
    };
    let x0 = value.states[20];
    let (c1, g1, _) = t(1.0).quadratize(&x0);
    let (c2, g2, _) = t(100.0).quadratize(&x0);
    assert!((c1 - c2).abs() < 1e-12 && (g1 - g2).amax() < 1e-12);
    let mut x = x0;
    for (k, v) in x.iter_mut().enumerate() {
        *v += 1e-3 * (k as f64 + 1.0).cos();
    }
    let term = t(100.0);
    let (_, g, h) = term.quadratize(&x);
    let e = 1e-5;
    for k in 0..10 {
        let mut xp = x;
        xp[k] += e;
        let mut xm = x;
        xm[k] -= e;
        let fd = (term.cost(&xp) - term.cost(&xm)) / (2.0 * e);
        assert!(
            (fd - g[k]).abs() < 1e-5 * (1.0 + g[k].abs()),
            "gradient {k}: {fd} vs {}",
            g[k]
        );
        let fdh = (term.quadratize(&xp).1 - term.quadratize(&xm).1) / (2.0 * e);
        assert!(
            (fdh - h.column(k)).amax() < 1e-5 * (1.0 + h.amax()),
            "Hessian column {k}"
        );
    }
}

#[test]
fn a_gait_out_of_time_says_it_is_not_calibrated() {
    let g = hopper::optimize_gait(&GaitConfig {
        max_seconds: Some(0.05),
        ..GaitConfig::default()
    })
    .unwrap();
    assert_eq!(g.speed_calibrated, Some(false));
    assert!(g.calibration.is_empty(), "{:?}", g.calibration);
    assert!(g.summary.average_cost.is_finite());
}
