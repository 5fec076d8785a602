//! IHMPC against the MDP on the 2D problem (§VII-A, Fig. 3 C, D), on a 100 x 100 grid: near the
//! cycle horizon 12 agrees with the MDP policy; farther out the quadratic terminal models limit
//! it, and the same planner with the MDP's own value as terminal cost agrees almost everywhere
//! (docs/point2d.md, "IHMPC against the MDP").

use ihmpc::ddp::{Ddp, WarmStart};
use ihmpc::model::Const;
use ihmpc::model::{Dynamics, Vector};
use ihmpc_paper::experiments::point2d::{
    AGREEMENT_FRACTION, DISTANCE_BANDS, Point2dConfig, agreement_by_distance, distance_from_cycle,
    evaluate_policy_grid_with, ihmpc_policy_grid, policy_planner, run_cycle, run_mdp, run_value,
};
use ihmpc_paper::mdp::{self, ValueTerminal};

#[test]
fn horizon_12_is_limited_by_the_terminal_models_far_from_the_cycle() {
    let config = Point2dConfig {
        grid_nodes: 100,
        progress: false,
        ..Point2dConfig::default()
    };
    let p = config.problem;
    let range = p.control_range();
    let stage = run_mdp(&config).unwrap();
    let sol = &stage.solution;
    let grid = sol.grid;
    let (cycle, _) = run_cycle(&config).unwrap();
    let stage_value = run_value(&config, &cycle).unwrap();
    let model = stage_value.model.clone();
    let h = 12;

    let quadratic = ihmpc_policy_grid(&config, &grid, &model, h).unwrap();
    // The planner of the policy maps with the MDP's value as terminal cost, from the same start.
    let ddp_options = policy_planner(&config, &model, h)
        .unwrap()
        .workspace()
        .options()
        .clone();
    let terminal = ValueTerminal {
        solution: sol,
        step: 2.0 * grid.spacing()[0],
    };
    let weights = model.default_weights();
    let exact = evaluate_policy_grid_with(
        &grid,
        || Ddp::<Const<2>, Const<1>>::new(h, ddp_options.clone()).unwrap(),
        |ddp, x| {
            let mut xi = *x;
            let mut init = Vec::with_capacity(h);
            for _ in 0..h {
                let u = Vector::<1>::new(model.linear_feedback(&xi, &weights)[0].clamp(p.u_min, p.u_max));
                init.push(u);
                xi = p.step(&xi, &u);
            }
            ddp.reset_regularization();
            match ddp.solve(&p, &p, &terminal, x, WarmStart::Controls(&init)) {
                Ok(_) => ddp.controls()[0][0],
                Err(_) => f64::NAN,
            }
        },
    );
    let a_quadratic = mdp::policy_agreement(&sol.policy, &quadratic, range, AGREEMENT_FRACTION).unwrap();
    let a_exact = mdp::policy_agreement(&sol.policy, &exact, range, AGREEMENT_FRACTION).unwrap();
    let distance = distance_from_cycle(&grid, &cycle.states).unwrap();
    let bands = agreement_by_distance(
        &sol.policy,
        &quadratic,
        &distance,
        &DISTANCE_BANDS,
        range,
        AGREEMENT_FRACTION,
    )
    .unwrap();
    // Measured: 89.4% with the quadratic models, 99.8% with the MDP's value; by distance from
    // the cycle 96.1% (< 0.5), 86.1% (0.5-1.0), 84.9% (1.0-1.5), 90.1% (beyond).
    // The planner itself (DDP, horizon, starts) reproduces the MDP policy when its terminal
    // cost is right.
    assert!(a_exact > 0.99, "with the MDP value as terminal cost: {a_exact}");
    // Near the cycle the quadratic models are right, and so is IHMPC.
    assert!(bands[0].agreement > 0.94, "{bands:?}");
    // Farther out they are not: the agreement drops, and the terminal cost is the difference.
    assert!(
        bands[1].agreement < bands[0].agreement - 0.05 && bands[2].agreement < bands[0].agreement - 0.05,
        "{bands:?}"
    );
    assert!(
        a_quadratic < a_exact - 0.05,
        "quadratic {a_quadratic}, exact {a_exact}"
    );

    // The far field fitted to the planner's closed loop (beyond the paper) closes most of the
    // gap. Measured: 98.7% overall (88.8% without); 99.6% (< 0.5), 98.8% (0.5-1.0), 97.6%
    // (1.0-1.5).
    let far = stage_value.terminal_model();
    assert!(!far.far.is_empty() && far.far.iter().all(|b| *b >= 0.0));
    let with_far = ihmpc_policy_grid(&config, &grid, far, h).unwrap();
    let a_far = mdp::policy_agreement(&sol.policy, &with_far, range, AGREEMENT_FRACTION).unwrap();
    let far_bands = agreement_by_distance(
        &sol.policy,
        &with_far,
        &distance,
        &DISTANCE_BANDS,
        range,
        AGREEMENT_FRACTION,
    )
    .unwrap();
    assert!(
        a_far > a_quadratic + 0.08 && a_far > 0.97,
        "far field {a_far}, quadratic {a_quadratic}"
    );
    for b in 1..3 {
        assert!(
            far_bands[b].agreement > bands[b].agreement + 0.1,
            "{far_bands:?} {bands:?}"
        );
    }
}
