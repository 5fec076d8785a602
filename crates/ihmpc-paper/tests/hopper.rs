//! Physical and numerical properties of the planar hopper (paper §VII-B).

use ihmpc::model::fd::FiniteDifferences;
use ihmpc::model::{Dynamics, Vector};
use ihmpc_paper::systems::hopper::{Hopper, HopperConfig, JointLimits, NU, NX};
use rand::rngs::StdRng;
use rand::{RngExt, SeedableRng};

fn state(q: [f64; 5], v: [f64; 5]) -> Vector<NX> {
    let mut x = Vector::<NX>::zeros();
    for i in 0..5 {
        x[i] = q[i];
        x[5 + i] = v[i];
    }
    x
}

fn with(f: impl FnOnce(&mut HopperConfig)) -> Hopper {
    let mut c = HopperConfig::default();
    f(&mut c);
    Hopper::new(c).expect("valid config")
}

/// Several poses in the air, tilted and bent, with some velocity.
fn drop_poses() -> Vec<Vector<NX>> {
    let h = Hopper::paper();
    let poses = vec![
        state([0.0, 0.4, 0.0, 0.0, 0.0], [0.0; 5]),
        state([0.0, 0.5, 0.3, -0.6, 0.5], [0.5, -1.0, 0.0, 0.0, 0.0]),
        state([0.0, 0.3, 1.4, 0.2, 0.1], [1.0, 0.0, 1.0, -2.0, 1.0]),
        state([0.0, 1.8, 3.0, 0.5, -1.0], [-0.5, 0.0, -2.0, 1.0, 0.0]),
        state([0.0, 0.2, -1.57, 0.0, 0.0], [0.0, -2.0, 0.0, 0.0, 0.0]),
    ];
    for x in &poses {
        assert!(h.clearance(x) > 0.05, "drop pose starts in contact");
    }
    poses
}

#[test]
fn flight_energy_converges_at_first_order() {
    let x0 = state([0.0, 2.0, 0.3, -0.8, 0.6], [1.0, 2.0, 3.0, -4.0, 5.0]);
    let mut errs = Vec::new();
    for n in [1usize, 4, 16] {
        let h = with(|c| c.substeps = n).without_contact();
        let e0 = h.energy(&x0);
        let mut x = x0;
        let mut err: f64 = 0.0;
        for _ in 0..25 {
            x = h.step(&x, &Vector::<NU>::zeros());
            err = err.max((h.energy(&x) - e0).abs());
        }
        errs.push(err);
    }
    println!("flight energy error for 1, 4, 16 substeps: {errs:?}");
    // Semi-implicit Euler: first-order energy error, so 4x smaller steps give about 4x less.
    assert!(errs[1] < errs[0] / 2.5 && errs[2] < errs[1] / 2.5, "{errs:?}");
}

#[test]
fn rigid_flight_follows_the_discrete_parabola_exactly() {
    // With no angular velocity and no torque the chain translates rigidly, so the centre of
    // mass follows semi-implicit Euler of constant gravity exactly.
    let h = Hopper::paper().without_contact();
    let x0 = state([0.3, 1.5, 0.4, -0.7, 0.9], [1.2, 3.0, 0.0, 0.0, 0.0]);
    let (p0, v0) = h.com(&x0);
    let dt = h.time_step();
    let g = h.config().gravity;
    let mut x = x0;
    for n in 1..=40 {
        x = h.step(&x, &Vector::<NU>::zeros());
        let (p, v) = h.com(&x);
        let nf = n as f64;
        let zexp = p0[1] + nf * dt * v0[1] - g * dt * dt * nf * (nf + 1.0) / 2.0;
        assert!((p[0] - (p0[0] + nf * dt * v0[0])).abs() < 1e-11);
        assert!((p[1] - zexp).abs() < 1e-11, "step {n}: {} vs {zexp}", p[1]);
        assert!((v[1] - (v0[1] - g * dt * nf)).abs() < 1e-11);
    }
}

#[test]
fn rotating_flight_com_converges_to_the_parabola() {
    let x0 = state([0.0, 2.0, 0.3, -0.8, 0.6], [1.0, 2.0, 3.0, -4.0, 5.0]);
    let mut errs = Vec::new();
    for n in [1usize, 4, 16] {
        let h = with(|c| c.substeps = n).without_contact();
        let (p0, v0) = h.com(&x0);
        let g = h.config().gravity;
        let mut x = x0;
        let mut err: f64 = 0.0;
        for k in 1..=25 {
            x = h.step(&x, &Vector::<NU>::zeros());
            let t = k as f64 * h.time_step();
            let (p, _) = h.com(&x);
            let ex = p[0] - (p0[0] + v0[0] * t);
            let ez = p[1] - (p0[1] + v0[1] * t - 0.5 * g * t * t);
            err = err.max(ex.hypot(ez));
        }
        errs.push(err);
    }
    println!("com error vs parabola for 1, 4, 16 substeps: {errs:?}");
    assert!(errs[1] < errs[0] / 2.5 && errs[2] < errs[1] / 2.5, "{errs:?}");
}

#[test]
fn horizontal_shift_shifts_the_result() {
    let h = Hopper::paper();
    let mut rng = StdRng::seed_from_u64(7);
    for x in drop_poses() {
        for _ in 0..3 {
            let mut x = x;
            x[1] = rng.random_range(0.05..0.2);
            let u = Vector::<NU>::new(rng.random_range(-20.0..20.0), rng.random_range(-20.0..20.0));
            let d = rng.random_range(-50.0..50.0);
            let mut xs = x;
            xs[0] += d;
            let a = h.step(&x, &u);
            let b = h.step(&xs, &u);
            assert!((b[0] - a[0] - d).abs() < 1e-12 * (1.0 + d.abs()));
            for i in 1..NX {
                assert_eq!(a[i], b[i], "component {i}");
            }
        }
    }
}

#[test]
fn resting_hopper_neither_sinks_nor_drifts() {
    // Lying on the ground, legs passive; after settling for 1 s, nothing may move for 9 s.
    let h = Hopper::paper();
    let mut x = state([0.0, 0.07, std::f64::consts::FRAC_PI_2, 0.0, 0.0], [0.0; 5]);
    let u = Vector::<NU>::zeros();
    for _ in 0..50 {
        x = h.step(&x, &u);
    }
    let settled = x;
    let mut min_clear = f64::INFINITY;
    for _ in 0..450 {
        x = h.step(&x, &u);
        min_clear = min_clear.min(h.clearance(&x));
    }
    let dq = (x - settled).fixed_rows::<5>(0).amax();
    let dv = x.fixed_rows::<5>(5).amax();
    println!(
        "rest: settled clearance {:.5} m, drift {dq:.2e}, speed {dv:.2e}",
        h.clearance(&settled)
    );
    assert!(min_clear > 0.0, "sank below the ground: {min_clear}");
    assert!(min_clear < 0.03, "floats: {min_clear}");
    assert!(dq < 1e-5, "drift {dq}");
    assert!(dv < 1e-6, "speed {dv}");
}

#[test]
fn impulses_stay_in_the_friction_cone() {
    for mu in [0.3, 1.0] {
        let h = with(|c| c.friction = mu);
        let mut rng = StdRng::seed_from_u64(3);
        for x0 in drop_poses() {
            let mut x = x0;
            for _ in 0..100 {
                let u = Vector::<NU>::new(rng.random_range(-30.0..30.0), rng.random_range(-30.0..30.0));
                let r = h.step_report(&x, &u);
                for c in r.impulses {
                    assert!(c.normal >= 0.0, "attractive normal impulse {}", c.normal);
                    assert!(c.tangential.abs() <= mu * c.normal * (1.0 + 1e-12), "{c:?}");
                }
                assert!(r.residual <= 1e-10, "contact residual {}", r.residual);
                x = r.next;
            }
        }
    }
}

#[test]
fn energy_never_increases_with_zero_torque() {
    let h = Hopper::paper();
    for (i, x0) in drop_poses().into_iter().enumerate() {
        let mut x = x0;
        let e0 = h.energy(&x0);
        let mut emax = e0;
        for _ in 0..150 {
            x = h.step(&x, &Vector::<NU>::zeros());
            emax = emax.max(h.energy(&x));
        }
        println!(
            "pose {i}: E0 {e0:.4} J, max {emax:.4} J, final {:.4} J",
            h.energy(&x)
        );
        assert!(emax <= e0 + 1e-9, "pose {i}: energy rose from {e0} to {emax}");
    }
}

#[test]
fn small_sigma_approaches_hard_contact() {
    // Upright chain dropped straight down: hard contact stops it dead (zero rebound) with zero
    // gap at rest.
    let mut rest_gap = Vec::new();
    let mut rebound = Vec::new();
    let sigmas = [1.0, 0.5, 0.25, 0.1, 0.01];
    for sigma in sigmas {
        let h = with(|c| c.sigma = sigma);
        let mut x = state([0.0, 0.3, 0.0, 0.0, 0.0], [0.0; 5]);
        let mut vmax: f64 = 0.0;
        let mut touched = false;
        for _ in 0..100 {
            x = h.step(&x, &Vector::<NU>::zeros());
            if h.clearance(&x) < 0.05 {
                touched = true;
            }
            if touched {
                vmax = vmax.max(x[6]);
            }
        }
        rest_gap.push(h.clearance(&x));
        rebound.push(vmax);
    }
    println!("sigma {sigmas:?}: rest gap {rest_gap:?} m, rebound {rebound:?} m/s");
    for k in 1..sigmas.len() {
        // Strictly decreasing until the hard-contact values (zero) are reached to round-off.
        assert!(
            rest_gap[k].abs() < 0.7 * rest_gap[k - 1].abs() || rest_gap[k].abs() < 1e-9,
            "{rest_gap:?}"
        );
        assert!(
            rebound[k] < 0.7 * rebound[k - 1] || rebound[k] < 1e-7,
            "{rebound:?}"
        );
    }
    assert!(
        rest_gap[0] > 1e-4 && rebound[0] > 1e-3,
        "sigma = 1 should be visibly soft"
    );
    assert!(rest_gap[4].abs() < 1e-9 && rebound[4] < 1e-7);
}

fn check_jacobians(h: &Hopper, x: &Vector<NX>, u: &Vector<NU>, what: &str) {
    let lin = h.linearize(x, u);
    let fd = FiniteDifferences(h).linearize(x, u);
    assert_eq!(lin.next, h.step(x, u));
    let ex = (lin.fx - fd.fx).amax();
    let eu = (lin.fu - fd.fu).amax();
    let sx = fd.fx.amax().max(1.0);
    let su = fd.fu.amax().max(1.0);
    assert!(
        ex < 1e-5 * sx && eu < 1e-5 * su,
        "{what}: |fx err| {ex:.2e} (scale {sx:.1}), |fu err| {eu:.2e}"
    );
}

#[test]
fn jacobians_match_central_differences() {
    let mut rng = StdRng::seed_from_u64(11);
    for sigma in [1.0, 0.1] {
        let h = with(|c| c.sigma = sigma);
        for k in 0..12 {
            let q = [
                rng.random_range(-1.0..1.0),
                0.0,
                rng.random_range(-3.0..3.0),
                rng.random_range(-1.5..1.5),
                rng.random_range(-1.5..1.5),
            ];
            let v: [f64; 5] = std::array::from_fn(|_| rng.random_range(-2.0..2.0));
            let mut x = state(q, v);
            // Put the lowest sphere at a height in [-1, 4] cm: in contact or just above it.
            let lift = rng.random_range(-0.01..0.04) - h.clearance(&x);
            x[1] += if k % 4 == 3 { lift + 0.5 } else { lift };
            let u = Vector::<NU>::new(rng.random_range(-20.0..20.0), rng.random_range(-20.0..20.0));
            check_jacobians(&h, &x, &u, &format!("sigma {sigma}, state {k}"));
        }
    }
    // Lying on the ground: all six spheres (12 rows) in the contact solve.
    let h = Hopper::paper();
    let x = state([0.0, 0.0839, 1.5684, 0.0205, 0.0040], [0.3, -0.2, 0.1, -0.4, 0.5]);
    check_jacobians(&h, &x, &Vector::<NU>::new(-4.0, 7.0), "lying");
    let h = with(|c| c.substeps = 3);
    let x = state([0.0, 0.08, 0.2, -0.4, 0.3], [0.5, -1.0, 0.2, 0.1, -0.3]);
    check_jacobians(&h, &x, &Vector::<NU>::new(5.0, -3.0), "3 substeps");
}

#[test]
fn toml_loader_names_the_bad_field() {
    let cases = [
        ("time_step = -0.02", "time_step"),
        ("sigma = nan", "sigma"),
        ("friction = 0.0", "friction"),
        ("substeps = 0", "substeps"),
        ("colour = 3", "colour"),
        ("top_length = -1.0", "top_length"),
        (
            "[[segments]]\nlength = 0.5\nradius = 0.07\n[[segments]]\nlength = -0.5\nradius = 0.06\n[[segments]]\nlength = 0.5\nradius = 0.05",
            "segments[1].length",
        ),
        (
            "[[segments]]\nlength = 0.5\nradius = 0.07\nmass = 0.0\n[[segments]]\nlength = 0.5\nradius = 0.06\n[[segments]]\nlength = 0.5\nradius = 0.05",
            "segments[0].mass",
        ),
        ("[[segments]]\nlength = 0.5\nradius = 0.07", "segments"),
        ("[[segments]]\nlength = 0.5\nradius = 0.07\nmas = 1.0", "mas"),
        ("time_step = \"fast\"", "time_step"),
    ];
    for (text, field) in cases {
        match HopperConfig::from_toml_str(text) {
            Ok(_) => panic!("accepted bad input {text:?}"),
            Err(e) => {
                let msg = e.to_string();
                assert!(
                    msg.contains(field),
                    "error for {text:?} does not name `{field}`: {msg}"
                );
            }
        }
    }
    let paper = HopperConfig::from_toml_str("").expect("empty file = defaults");
    let m: Vec<f64> = paper
        .resolved_segments()
        .unwrap()
        .iter()
        .map(|s| s.mass)
        .collect();
    for (a, b) in m.iter().zip([8.77, 6.33, 4.32]) {
        assert!((a - b).abs() < 0.005, "mass {a} vs Table I {b}");
    }
}

#[test]
fn cost_gradient_is_exact_and_hessian_is_gauss_newton() {
    use ihmpc::model::RunningCost;
    use ihmpc::model::fd;
    use ihmpc_paper::systems::hopper::HopperCost;
    let h = Hopper::paper();
    let cost = HopperCost::paper(&h);
    let mut rng = StdRng::seed_from_u64(21);
    for _ in 0..5 {
        let x = Vector::<NX>::from_fn(|_, _| rng.random_range(-1.5..1.5));
        let u = Vector::<NU>::new(rng.random_range(-20.0..20.0), rng.random_range(-20.0..20.0));
        let q = cost.quadratize(&x, &u);
        assert!((q.l - cost.cost(&x, &u)).abs() < 1e-12);
        let gx = fd::gradient(|xx| cost.cost(xx, &u), &x);
        let gu = fd::gradient(|uu| cost.cost(&x, uu), &u);
        assert!(
            (q.lx - gx).amax() < 1e-6 * (1.0 + gx.amax()),
            "lx {} vs {}",
            q.lx,
            gx
        );
        assert!((q.lu - gu).amax() < 1e-6 * (1.0 + gu.amax()));
        // Gauss-Newton: 2 (w_v grad vx grad vx^T + w_z grad z grad z^T) from difference
        // gradients of the centre of mass.
        let gvx = fd::gradient(|xx| h.com(xx).1[0], &x);
        let gz = fd::gradient(|xx| h.com(xx).0[1], &x);
        let gn = gvx * gvx.transpose() * (2.0 * cost.w_speed) + gz * gz.transpose() * (2.0 * cost.w_height);
        assert!((q.lxx - gn).amax() < 1e-6 * (1.0 + gn.amax()));
        assert!((q.luu - ihmpc::model::Matrix::<NU, NU>::identity() * (2.0 * cost.w_control)).amax() < 1e-15);
        // The centre-of-mass Jacobian itself.
        let (val, jac) = h.com_jacobian(&x);
        let (p, v) = h.com(&x);
        assert_eq!([val[0], val[1], val[2], val[3]], [p[0], p[1], v[0], v[1]]);
        assert!((jac.row(2).transpose() - gvx).amax() < 1e-7 && (jac.row(1).transpose() - gz).amax() < 1e-7);
    }
}

#[test]
fn contact_lift_is_bounded_by_the_rest_height() {
    // The one way the smoothed contact raises mechanical energy: a body placed closer to the
    // ground than its rest height is lifted to it. The gain is at most m g times that height,
    // and it vanishes as sigma shrinks.
    let mut gains = Vec::new();
    for sigma in [1.0, 0.25, 0.05] {
        let h = with(|c| c.sigma = sigma);
        let mut x = state([0.0, 0.07, std::f64::consts::FRAC_PI_2, 0.0, 0.0], [0.0; 5]);
        let e0 = h.energy(&x);
        let mut emax = e0;
        for _ in 0..150 {
            x = h.step(&x, &Vector::<NU>::zeros());
            emax = emax.max(h.energy(&x));
        }
        // Rest height: the largest gap of an end sphere at rest (every sphere of the lying
        // chain carries load); 10 % margin for the overshoot while lifting.
        let pts = h.points(&x);
        let radii = h.segments().map(|s| s.radius);
        let rest = [(0, 0), (1, 0), (2, 1), (3, 2)]
            .iter()
            .map(|&(p, s)| pts[p][1] - radii[s])
            .fold(f64::NEG_INFINITY, f64::max);
        let bound = 1.1 * h.total_mass() * h.config().gravity * rest.max(0.0) + 1e-9;
        println!(
            "sigma {sigma}: energy gain {:.4} J, rest height {rest:.2e} m, bound {bound:.4} J",
            emax - e0
        );
        assert!(
            emax - e0 <= bound,
            "sigma {sigma}: gain {} above 1.1 m g rest = {bound}",
            emax - e0
        );
        gains.push(emax - e0);
    }
    assert!(
        gains[2] < 0.05 * gains[0].max(1e-12) || gains[2] < 1e-6,
        "{gains:?}"
    );
}

#[test]
fn contact_solver_converges_on_random_states() {
    // Random poses near or in the ground, fast motions and large torques, from the paper's
    // sigma down to nearly hard contact.
    let mut rng = StdRng::seed_from_u64(1);
    for sigma in [1.0, 0.1, 0.01, 0.001] {
        let h = with(|c| c.sigma = sigma);
        for _ in 0..3000 {
            let mut x = Vector::<NX>::from_fn(|_, _| rng.random_range(-3.0..3.0));
            x[1] = 0.0;
            x[1] = rng.random_range(-0.05..0.1) - h.clearance(&x);
            for i in 5..NX {
                x[i] *= 5.0;
            }
            let u = Vector::<NU>::from_fn(|_, _| rng.random_range(-100.0..100.0));
            let r = h.step_report(&x, &u);
            assert!(r.next.iter().all(|v| v.is_finite()));
            assert!(
                r.residual <= 1e-10,
                "sigma {sigma}: residual {:.2e} at {:?}",
                r.residual,
                x.as_slice()
            );
        }
    }
}

/// Soft hinge limits: the step stays exactly differentiable in every regime of the ramp (inside,
/// on the parabola, on the linear part, both sides), an undamped limit stores energy as a spring
/// does, and a limited knee driven hard against its stop stays near it.
#[test]
fn joint_limits_are_smooth_conservative_and_hold() {
    let limits = JointLimits::symmetric(2.0);
    let h = with(|c| c.joint_limits = Some(limits));
    let w = limits.width;
    for (k, (t1, t2)) in [
        (0.5, 1.0),
        (2.0 + 0.3 * w, -2.0 - 0.6 * w),
        (-2.0 - 3.0 * w, 2.0 + 5.0 * w),
    ]
    .into_iter()
    .enumerate()
    {
        let x = state([0.0, 1.5, 0.3, t1, t2], [0.4, -0.5, 0.2, 1.5, -2.0]);
        check_jacobians(
            &h,
            &x,
            &Vector::<NU>::new(3.0, -2.0),
            &format!("limits, pose {k}"),
        );
    }
    // Undamped, in flight: spring plus gravity plus motion conserve energy to first order.
    let x0 = state([0.0, 3.0, 0.0, 1.9, -1.9], [0.0, 0.0, 0.0, 4.0, -4.0]);
    let mut errs = Vec::new();
    for n in [4usize, 16] {
        let h = with(|c| {
            c.substeps = n;
            c.joint_limits = Some(JointLimits {
                damping: 0.0,
                ..limits
            });
        })
        .without_contact();
        let e0 = h.energy(&x0);
        let (mut x, mut err, mut past) = (x0, 0.0f64, false);
        for _ in 0..15 {
            x = h.step(&x, &Vector::<NU>::zeros());
            past |= x[3] > 2.0 + w;
            err = err.max((h.energy(&x) - e0).abs());
        }
        assert!(past, "the ankle never reached its limit");
        errs.push(err);
    }
    println!("energy error with undamped limits, 4 and 16 substeps: {errs:?}");
    assert!(errs[1] < errs[0] / 2.5, "{errs:?}");
    // 40 N m pressing the knee against its stop for 1 s: it settles where the spring balances it.
    let h = h.without_contact();
    let mut x = state([0.0, 10.0, 0.0, 0.0, 1.5], [0.0; 5]);
    let mut most: f64 = 0.0;
    for _ in 0..50 {
        x = h.step(&x, &Vector::<NU>::new(0.0, 40.0));
        most = most.max(x[4]);
    }
    // At rest the spring balances the torque: r(p) = 40 / stiffness, p = r + width / 2.
    let rest = 2.0 + 40.0 / limits.stiffness + 0.5 * w;
    assert!(
        (x[4] - rest).abs() < 2e-3,
        "knee rests at {} instead of {rest}",
        x[4]
    );
    assert!(most < 2.4, "knee overshot to {most}");
}
