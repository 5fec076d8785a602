//! Physical and numerical properties of the planar hopper (paper §VII-B).

use ihmpc::model::{Dynamics, Vector};
use ihmpc_paper::systems::hopper::{Hopper, HopperConfig, Integrator, JointLimits, NU, NX, TorqueLimit};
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
fn the_centre_of_mass_follows_the_discrete_parabola_exactly_while_the_chain_spins() {
    // In centre-of-mass coordinates the centre of mass is a free particle under gravity
    // whatever the joints do: each substep h is semi-implicit Euler of constant gravity,
    // z_N = z_0 + N h vz_0 - g h^2 N (N + 1) / 2 after N substeps, to round-off.
    let mut rng = StdRng::seed_from_u64(3);
    for substeps in [1usize, 10] {
        let h = with(|c| c.substeps = substeps).without_contact();
        let dt = h.time_step() / substeps as f64;
        let g = h.config().gravity;
        for _ in 0..5 {
            let x0 = state(
                [
                    0.3,
                    1.5,
                    rng.random_range(-3.0..3.0),
                    rng.random_range(-3.0..3.0),
                    rng.random_range(-3.0..3.0),
                ],
                std::array::from_fn(|_| rng.random_range(-40.0..40.0)),
            );
            let u = Vector::<NU>::new(rng.random_range(-200.0..200.0), rng.random_range(-200.0..200.0));
            let (p0, v0) = h.com(&x0);
            let mut x = x0;
            for n in 1..=40 {
                x = h.step(&x, &u);
                let (p, v) = h.com(&x);
                let nf = (n * substeps) as f64;
                let zexp = p0[1] + nf * dt * v0[1] - g * dt * dt * nf * (nf + 1.0) / 2.0;
                assert!((p[0] - (p0[0] + nf * dt * v0[0])).abs() < 1e-10, "x at step {n}");
                assert!((p[1] - zexp).abs() < 1e-10, "step {n}: {} vs {zexp}", p[1]);
                assert!((v[0] - v0[0]).abs() < 1e-10 && (v[1] - (v0[1] - g * dt * nf)).abs() < 1e-10);
            }
        }
    }
}

/// Linear momentum `sum m_k v_k` and angular momentum about the centre of mass
/// `sum m_k (r_k - r_c) x v_k + I_k omega_k`, from the state as written, by the documented
/// layout's kinematics (each segment's centre at its midpoint; chain point `k + 1` is chain
/// point `k` plus `L_k (sin phi_k, cos phi_k)`).
fn momenta(h: &Hopper, x: &Vector<NX>) -> [f64; 3] {
    let segs = h.segments();
    let pts = h.points(x);
    let phi = [x[2], x[2] + x[3], x[2] + x[3] + x[4]];
    let w = [x[7], x[7] + x[8], x[7] + x[8] + x[9]];
    let mut pv = [[x[5], x[6]]; 4];
    for k in 0..3 {
        let l = segs[k].length;
        pv[k + 1] = [
            pv[k][0] + l * phi[k].cos() * w[k],
            pv[k][1] - l * phi[k].sin() * w[k],
        ];
    }
    let m: f64 = segs.iter().map(|s| s.mass).sum();
    let (mut px, mut pz, mut cx, mut cz) = (0.0, 0.0, 0.0, 0.0);
    let mut centre = [[0.0; 2]; 3];
    let mut vel = [[0.0; 2]; 3];
    for k in 0..3 {
        centre[k] = [
            (pts[k][0] + pts[k + 1][0]) / 2.0,
            (pts[k][1] + pts[k + 1][1]) / 2.0,
        ];
        vel[k] = [(pv[k][0] + pv[k + 1][0]) / 2.0, (pv[k][1] + pv[k + 1][1]) / 2.0];
        px += segs[k].mass * vel[k][0];
        pz += segs[k].mass * vel[k][1];
        cx += segs[k].mass * centre[k][0] / m;
        cz += segs[k].mass * centre[k][1] / m;
    }
    let mut l = 0.0;
    for k in 0..3 {
        let r = [centre[k][0] - cx, centre[k][1] - cz];
        // Rotation about +y with (x, z) in the plane: L_y = z vx - x vz.
        l += segs[k].mass * (r[1] * vel[k][0] - r[0] * vel[k][1]) + segs[k].inertia * w[k];
    }
    [px, pz, l]
}

#[test]
fn flight_conserves_linear_and_angular_momentum_whatever_the_torques() {
    // Random flight states with joint rates up to 60 rad/s and torques up to 2000 N m: per
    // 20 ms step the linear momentum changes by exactly -m g h and the angular momentum about
    // the centre of mass is constant, to 1e-8 relative, for the conserving integrator; the
    // paper's semi-implicit Euler in joint coordinates breaks both by orders of magnitude.
    let mut rng = StdRng::seed_from_u64(2011);
    let conserving = with(|c| c.torque_limit = TorqueLimit::Unlimited).without_contact();
    let euler = with(|c| {
        c.torque_limit = TorqueLimit::Unlimited;
        c.integrator = Integrator::Euler;
        c.substeps = 1;
    })
    .without_contact();
    let mut worst = [0.0f64; 2];
    for _ in 0..500 {
        let x = state(
            [
                rng.random_range(-3.0..3.0),
                5.0,
                rng.random_range(-3.0..3.0),
                rng.random_range(-3.0..3.0),
                rng.random_range(-3.0..3.0),
            ],
            std::array::from_fn(|_| rng.random_range(-60.0..60.0)),
        );
        let u = Vector::<NU>::new(
            rng.random_range(-2000.0..2000.0),
            rng.random_range(-2000.0..2000.0),
        );
        for (k, h) in [&conserving, &euler].into_iter().enumerate() {
            let a = momenta(h, &x);
            let b = momenta(h, &h.step(&x, &u));
            let mgh = h.total_mass() * h.config().gravity * h.time_step();
            let scale = a[0].hypot(a[1]).max(mgh);
            let err = [
                (b[0] - a[0]).abs() / scale,
                (b[1] - a[1] + mgh).abs() / scale,
                (b[2] - a[2]).abs() / a[2].abs().max(1.0),
            ];
            worst[k] = worst[k].max(err.into_iter().fold(0.0, f64::max));
        }
    }
    println!(
        "largest relative momentum error per step: conserving {:.2e}, Euler {:.2e}",
        worst[0], worst[1]
    );
    assert!(worst[0] < 1e-8, "{worst:?}");
    assert!(worst[1] > 1e-2, "{worst:?}");
}

/// The tumbling state of the 80 cm plant that gained 12 J in one step of the 20 ms model.
fn twelve_joule_state() -> Vector<NX> {
    Vector::<NX>::from_column_slice(&[
        1.3940990770294395,
        0.8246969952921268,
        2.992762992897771,
        3.6255947285904977,
        -3.232476270519767,
        0.5248853868911352,
        0.5910368456103239,
        6.003061828558066,
        14.161237162297382,
        -11.100332782806769,
    ])
}

#[test]
fn states_deep_in_the_ground_are_refused() {
    let h = Hopper::paper();
    let e = h
        .check_state(&state([0.0, -0.6, 0.0, 0.0, 0.0], [0.0; 5]), "state")
        .unwrap_err()
        .to_string();
    assert!(e.contains("state") && e.contains("inside the ground"), "{e}");
    // The 12 J state is 2.4 cm inside the ground of the 80 cm plant: refused too.
    let long = with(|c| c.top_length = Some(0.8));
    let x12 = twelve_joule_state();
    assert!(long.clearance(&x12) < -0.02);
    assert!(long.check_state(&x12, "state").is_err());
    // Standing on the ground, or a little in it, is accepted; a NaN is not.
    assert!(
        h.check_state(&state([0.0, 0.07, 0.0, 0.0, 0.0], [0.0; 5]), "state")
            .is_ok()
    );
    assert!(
        h.check_state(&state([0.0, 0.06, 0.0, 0.0, 0.0], [0.0; 5]), "state")
            .is_ok()
    );
    let e = h
        .check_state(&state([0.0, f64::NAN, 0.0, 0.0, 0.0], [0.0; 5]), "state")
        .unwrap_err()
        .to_string();
    assert!(e.contains("state[1]"), "{e}");
}

/// Drop `x` with zero torque for `steps` control steps on `h`; the largest rise of the
/// energy above its start (J).
fn largest_energy_rise(h: &Hopper, x: &Vector<NX>, steps: usize) -> f64 {
    let e0 = h.energy(x);
    let mut x = *x;
    let mut rise = f64::NEG_INFINITY;
    for _ in 0..steps {
        x = h.step(&x, &Vector::<NU>::zeros());
        rise = rise.max(h.energy(&x) - e0);
    }
    rise
}

#[test]
fn tumbling_drops_gain_no_energy_on_either_top_length() {
    // Seeded tumbling drops from out of the contact's reach (lowest point 0.1-1 m up, every
    // velocity up to 3 m/s or rad/s), with zero torque, 2 s each, on the nominal and the
    // 80 cm plant: the energy never rises above its start by more than the integrator's error
    // in flight, measured on the same states without ground.
    let mut rng = StdRng::seed_from_u64(12);
    for top in [0.5, 0.8] {
        let h = with(|c| c.top_length = Some(top));
        let mut worst: f64 = f64::NEG_INFINITY;
        for _ in 0..20 {
            let mut x = state(
                [
                    0.0,
                    0.0,
                    rng.random_range(-3.2..3.2),
                    rng.random_range(-3.0..3.0),
                    rng.random_range(-3.0..3.0),
                ],
                std::array::from_fn(|_| rng.random_range(-3.0..3.0)),
            );
            x[1] += rng.random_range(0.1..1.0) - h.clearance(&x);
            let rise = largest_energy_rise(&h, &x, 100);
            let flight = largest_energy_rise(&h.clone().without_contact(), &x, 100).max(0.0);
            worst = worst.max(rise - flight);
            assert!(
                rise <= flight + 1e-6 * h.energy(&x).abs(),
                "top {top}: rose {rise} J (flight alone {flight} J)"
            );
        }
        println!("top {top} m: largest energy rise beyond the flight integrator's {worst:.3e} J");
    }
    // The 12 J state, lifted out of the contact's reach, falls and tumbles without gaining.
    let long = with(|c| c.top_length = Some(0.8));
    let mut x12 = twelve_joule_state();
    x12[1] += 0.1 - long.clearance(&x12);
    let rise = largest_energy_rise(&long, &x12, 100);
    let flight = largest_energy_rise(&long.clone().without_contact(), &x12, 100).max(0.0);
    assert!(
        rise <= flight + 1e-6 * long.energy(&x12).abs(),
        "{rise} J vs {flight} J in flight"
    );
}

#[test]
fn the_soft_contact_converges_in_the_physics_step() {
    // A tilted drop onto the ground, 0.5 s: the trajectories at 10, 20 and 40 substeps approach
    // the one at 160 (the contact is a force law of the state, not of the step), and the rest
    // gap does not drift with the step.
    let x0 = state([0.0, 0.2, 0.3, -0.6, 0.5], [0.5, -1.0, 0.0, 0.0, 0.0]);
    let run = |n: usize| {
        let h = with(|c| c.substeps = n);
        let mut x = x0;
        let mut out = Vec::new();
        for _ in 0..25 {
            x = h.step(&x, &Vector::<NU>::zeros());
            out.push(x);
        }
        out
    };
    let (a, b, c, d) = (run(10), run(20), run(40), run(160));
    let dist =
        |p: &[Vector<NX>], q: &[Vector<NX>]| p.iter().zip(q).map(|(x, y)| (x - y).norm()).fold(0.0, f64::max);
    let errs = [dist(&a, &d), dist(&b, &d), dist(&c, &d)];
    println!("distance to 160 substeps at 10, 20, 40: {errs:?}");
    assert!(errs[1] < 0.7 * errs[0] && errs[2] < 0.7 * errs[1], "{errs:?}");
    let rest = |n: usize| {
        let h = with(|c| c.substeps = n);
        let mut x = state([0.0, 0.08, 0.0, 0.0, 0.0], [0.0; 5]);
        for _ in 0..100 {
            x = h.step(&x, &Vector::<NU>::zeros());
        }
        (h.clearance(&x), x[6])
    };
    let (g10, v10) = rest(10);
    let (g20, _) = rest(20);
    let (g40, v40) = rest(40);
    println!(
        "upright rest gap {g10:.5} m (10 substeps), {g20:.5} (20), {g40:.5} (40); vz {v10:.1e}, {v40:.1e}"
    );
    // First order: each halving of the step halves the change.
    let (d1, d2) = (g10 - g20, g20 - g40);
    assert!(
        d1.abs() > 1e-6 && (d2 / d1 - 0.5).abs() < 0.2,
        "{g10} {g20} {g40}"
    );
    assert!(v10.abs() < 1e-6 && v40.abs() < 1e-6);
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
    // Impulse time stepping in one 20 ms step (the paper's model, no soft contact), upright
    // chain dropped straight down: hard contact stops it dead (zero rebound) with zero gap at
    // rest.
    let mut rest_gap = Vec::new();
    let mut rebound = Vec::new();
    let sigmas = [1.0, 0.5, 0.25, 0.1, 0.01];
    for sigma in sigmas {
        let h = with(|c| {
            c.sigma = sigma;
            c.contact_time_constant = 0.0;
            c.substeps = 1;
        });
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

/// The exact Jacobians against central differences, at the best of three difference steps
/// (the truncation error of a stiff contact needs a small step, round-off a large one).
fn check_jacobians(h: &Hopper, x: &Vector<NX>, u: &Vector<NU>, what: &str) {
    let lin = h.linearize(x, u);
    assert!((lin.next - h.step(x, u)).amax() < 1e-12 * (1.0 + lin.next.amax()));
    let scale = lin.fx.amax().max(lin.fu.amax()).max(1.0);
    let err = [1e-5, 1e-6, 1e-7]
        .into_iter()
        .map(|e| {
            let mut worst: f64 = 0.0;
            for c in 0..NX + NU {
                let (mut xp, mut xm, mut up, mut um) = (*x, *x, *u, *u);
                if c < NX {
                    xp[c] += e;
                    xm[c] -= e;
                } else {
                    up[c - NX] += e;
                    um[c - NX] -= e;
                }
                let d = (h.step(&xp, &up) - h.step(&xm, &um)) / (2.0 * e);
                for r in 0..NX {
                    let a = if c < NX {
                        lin.fx[(r, c)]
                    } else {
                        lin.fu[(r, c - NX)]
                    };
                    worst = worst.max((a - d[r]).abs());
                }
            }
            worst
        })
        .fold(f64::INFINITY, f64::min);
    assert!(
        err < 1e-6 * scale,
        "{what}: |jacobian err| {err:.2e} (scale {scale:.1})"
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
