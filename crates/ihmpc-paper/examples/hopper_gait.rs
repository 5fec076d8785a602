//! The hopping limit cycle of §VII-B, the plant tracking it, its value models and a
//! closed-loop IHMPC run, with timings (docs/hopper-ihmpc.md).
//!
//! `cargo run --release --example hopper_gait [-- MPC_SECONDS]`
//!
//! Environment: `GAIT='{...}'` overrides fields of `GaitConfig` (JSON); `TABLE=1` prints the cycle
//! point by point; `MU` sets the regularisation of the second-order value fit; `HORIZON`,
//! `MPC_ITERATIONS`, `MPC_SECOND_ORDER=1` set the planner; `PHASE_TERMINAL=1` adds a run with the
//! clock's phase as terminal model; `PERTURB=w` re-optimises the cycle from a ring perturbed by
//! uniform noise of width `w`; `LS2=1` fits second-order models by least squares from the iLQR
//! ones; `BOUNCE=SECONDS` runs a one-period-horizon planner for that long; `SWEEP=1` sweeps the
//! period and runs IHMPC (`STEPS` steps, default 150) on the best one. The main IHMPC run uses
//! `hopper::ihmpc_options` (terminal Hessians scaled by `hopper::TERMINAL_HESSIAN_SCALE`);
//! `HESSIAN_SCALE=s` replaces the factor (1: the paper's terminal cost); `CURVATURE=1` prints,
//! for several horizons, the smallest eigenvalue of the planner's control Hessian at the cycle;
//! `START_PHASE=i` and `START_NOISE=w` start the main IHMPC run from cycle point `i` moved by
//! `w sin(1.7 k)` on coordinate `k`, and print its distance to the cycle over the last period;
//! `POLISH=n` runs `n` rounds of policy iteration on the cycle (`polish`) and fits second-order
//! models to the result.

use ihmpc::controller::IhmpcOptions;
use ihmpc::model::Const;
use ihmpc::model::{Dynamics, RunningCost};
use ihmpc_paper::experiments::hopper::{self, GaitConfig, Tracking};

fn main() -> anyhow::Result<()> {
    let config: GaitConfig = match std::env::var("GAIT") {
        Ok(text) => serde_json::from_str(&text)?,
        Err(_) => GaitConfig::default(),
    };
    let mpc_seconds: f64 = std::env::args()
        .nth(1)
        .map(|a| a.parse())
        .transpose()?
        .unwrap_or(0.0);
    let gait = hopper::optimize_gait(&config)?;
    if std::env::var("TABLE").is_ok() {
        table(&gait.hopper, &gait.cycle);
    }
    for s in &gait.report.stages {
        println!(
            "lambda {:8.1e} it {:4} acc {:4} J {:12.5e} |g| {:9.2e} c {:9.5} psi {:9.2e} {:?} {:.2}s",
            s.lambda,
            s.iterations,
            s.accepted,
            s.objective,
            s.gradient_norm,
            s.average_cost,
            s.max_dynamics_residual,
            s.stop,
            s.seconds
        );
    }
    println!(
        "fixed-speed gait {}",
        serde_json::to_string(&gait.fixed_speed_summary)?
    );
    println!("gait {}", serde_json::to_string(&gait.summary)?);
    println!(
        "target speed {:.4}; calibration (v*, mean speed): {:?}",
        gait.cost.target_speed, gait.calibration
    );
    println!(
        "optimize_gait seconds {:.3} (stop {:?})",
        gait.seconds, gait.report.stop
    );

    if let Ok(secs) = std::env::var("BOUNCE") {
        // Long-horizon MPC as a simulated bounce: does it settle on a gait?
        let secs: f64 = secs.parse()?;
        let fit = hopper::fit_value(
            &gait.hopper,
            &gait.cost,
            &gait.cycle,
            &hopper::value_options(false),
        )?;
        let mut opts = IhmpcOptions::paper(40);
        opts.ddp.second_order = false;
        opts.ddp.max_iterations = 1;
        let steps = (secs / 0.02) as usize;
        let (r, states) = hopper::run_ihmpc(
            gait.hopper.clone(),
            &gait.hopper,
            &gait.cost,
            fit.value,
            opts,
            &gait.cycle.states[0],
            steps,
        )?;
        println!("bounce {}", serde_json::to_string(&r)?);
        for w in 0..steps / 40 {
            let a = &states[w * 40];
            let b = &states[(w + 1) * 40];
            let c: f64 = (w * 40..(w + 1) * 40)
                .map(|t| gait.hopper.com(&states[t]).1[0])
                .sum::<f64>()
                / 40.0;
            println!(
                "  window {w}: dx_com {:.3}  mean vx_com {c:.3}  zmin {:.3}",
                gait.hopper.com(b).0[0] - gait.hopper.com(a).0[0],
                (w * 40..(w + 1) * 40)
                    .map(|t| gait.hopper.com(&states[t]).0[1])
                    .fold(f64::INFINITY, f64::min)
            );
        }
        for (lo, hi) in [(20, 60), (30, 50)] {
            if let Some((n, gap)) = ihmpc::cycle::first_return(&states, lo, hi, &[0]) {
                println!("  first return in [{lo}, {hi}]: n {n} gap {gap:.3e}");
            }
        }
        return Ok(());
    }
    if std::env::var("SWEEP").is_ok() {
        let mut o = hopper::cycle_options(&config);
        o.closure = ihmpc::cycle::Closure::Free(vec![0]);
        o.lambdas = vec![1e4, 1e5, 1e6, 1e7, 1e8, 1e9];
        let sweep = ihmpc::cycle::sweep_period(
            &gait.hopper,
            &gait.cost,
            &gait.cycle.ring(),
            &[36, 32, 28, 44, 48, 52, 56, 64, 72, 80],
            0.02,
            &o,
        )?;
        for p in &sweep {
            let sm = hopper::summarize(&gait.hopper, &p.cycle);
            println!(
                "N {:2}: c {:.4} speed {:.3} m/s psi {:.1e} airborne {} stop {:?}",
                p.steps, p.average_cost, sm.mean_speed, p.max_dynamics_residual, sm.airborne_steps, p.stop
            );
        }
        if let Some(best) = ihmpc::cycle::best_period(&sweep) {
            let f = hopper::fit_value(
                &gait.hopper,
                &gait.cost,
                &best.cycle,
                &hopper::value_options(false),
            )?;
            let (k, _) = hopper::cycle_stationarity(&gait.hopper, &gait.cost, &f.value, 1e-8);
            println!(
                "best N {}: value mismatch rel {:.2e}, stationarity {k:.2e}",
                best.steps, f.least_squares.relative_mismatch
            );
            let steps = std::env::var("STEPS").map(|s| s.parse()).unwrap_or(Ok(150))?;
            for hz in [10, 20, 40] {
                let mut opts = IhmpcOptions::paper(hz);
                opts.ddp.second_order = false;
                let (r, _) = hopper::run_ihmpc(
                    gait.hopper.clone(),
                    &gait.hopper,
                    &gait.cost,
                    f.value.clone(),
                    opts,
                    &best.cycle.states[0],
                    steps,
                )?;
                println!("  ihmpc horizon {hz} {}", serde_json::to_string(&r)?);
            }
        }
        return Ok(());
    }
    if std::env::var("LS2").is_ok() {
        let ilqr = hopper::fit_value(
            &gait.hopper,
            &gait.cost,
            &gait.cycle,
            &hopper::value_options(false),
        )?;
        let mut o = hopper::value_options(true);
        o.max_iterations = 100;
        if let Ok(mu) = std::env::var("MU") {
            o.mu = mu.parse()?;
        }
        let t = std::time::Instant::now();
        let (v2, rep) =
            ihmpc::value::least_squares(&gait.hopper, &gait.cost, &gait.cycle, Some(&ilqr.value), &o)?;
        println!(
            "second-order least squares from the iLQR models: {rep:?} {:.3} s",
            t.elapsed().as_secs_f64()
        );
        let (kmax, qmax) = hopper::cycle_stationarity(&gait.hopper, &gait.cost, &v2, 1e-8);
        println!("  stationarity (iLQR coefficients) {kmax:.3e} {qmax:.3e}");
        for so in [false, true] {
            let mut opts = IhmpcOptions::paper(10);
            opts.ddp.second_order = so;
            let (r, _) = hopper::run_ihmpc(
                gait.hopper.clone(),
                &gait.hopper,
                &gait.cost,
                v2.clone(),
                opts,
                &gait.cycle.states[0],
                150,
            )?;
            println!(
                "  ihmpc (planner second_order {so}) {}",
                serde_json::to_string(&r)?
            );
        }
        return Ok(());
    }
    if let Ok(iters) = std::env::var("POLISH") {
        polish(&gait, iters.parse()?)?;
        return Ok(());
    }
    if let Ok(eps) = std::env::var("PERTURB") {
        let eps: f64 = eps.parse()?;
        let mut seed: u64 = 12345;
        let mut ring = gait.cycle.ring();
        for x in &mut ring.states {
            for v in x.iter_mut() {
                seed = seed
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                *v += eps * (((seed >> 11) as f64 / (1u64 << 53) as f64) - 0.5);
            }
        }
        let mut o = hopper::cycle_options(&config);
        o.closure = ihmpc::cycle::Closure::Free(vec![0]);
        o.lambdas = vec![1e3, 1e4, 1e5, 1e6, 1e7, 1e8, 1e9];
        o.max_iterations = 400;
        let (c, r) = ihmpc::cycle::optimize(&gait.hopper, &gait.cost, &ring, &o)?;
        let sm = hopper::summarize(&gait.hopper, &c);
        println!(
            "perturbed {eps}: {} ({:.2} s)",
            serde_json::to_string(&sm)?,
            r.seconds
        );
        let f = hopper::fit_value(&gait.hopper, &gait.cost, &c, &hopper::value_options(false))?;
        let mut opts = IhmpcOptions::paper(10);
        opts.ddp.second_order = false;
        let (r, _) = hopper::run_ihmpc(
            gait.hopper.clone(),
            &gait.hopper,
            &gait.cost,
            f.value,
            opts,
            &c.states[0],
            150,
        )?;
        println!("  ihmpc {}", serde_json::to_string(&r)?);
        return Ok(());
    }
    let mut vopts = hopper::value_options(true);
    if let Ok(mu) = std::env::var("MU") {
        vopts.mu = mu.parse()?;
    }
    match hopper::fit_value(&gait.hopper, &gait.cost, &gait.cycle, &vopts) {
        Ok(fit) => print_fit("full second-order", &fit),
        Err(e) => println!("value fit full second-order (mu {}): {e}", vopts.mu),
    }
    let fit = hopper::fit_value(
        &gait.hopper,
        &gait.cost,
        &gait.cycle,
        &hopper::value_options(false),
    )?;
    print_fit("iLQR", &fit);
    let min_eig = fit
        .value
        .vxx
        .iter()
        .map(|h| h.symmetric_eigenvalues().min())
        .fold(f64::INFINITY, f64::min);
    println!("smallest eigenvalue of the iLQR V~xx(i) over the cycle {min_eig:.3e}");
    let (kmax, qmax) = hopper::cycle_stationarity(&gait.hopper, &gait.cost, &fit.value, 1e-8);
    println!("stationarity: max |k| {kmax:.3e} N m, max |Q_u| {qmax:.3e}");
    // Second-order condition on the controls: the smallest eigenvalue of the full Q_uu
    // (eq. 11d with the tensor term V_x' . f_uu) with the fitted models.
    let n = gait.cycle.len();
    let mut worst = (f64::INFINITY, 0);
    for i in 0..n {
        let j = (i + 1) % n;
        let (x, u) = (&gait.cycle.states[i], &gait.cycle.controls[i]);
        let lin = gait.hopper.linearize(x, u);
        let c = gait.cost.quadratize(x, u);
        let t = gait.hopper.contract_hessian(x, u, &fit.value.vx[j]);
        let q = ihmpc::ddp::q_coefficients(&lin, &c, &fit.value.vx[j], &fit.value.vxx[j], Some(&t));
        let e = q.quu.symmetric_eigenvalues().min();
        if e < worst.0 {
            worst = (e, i);
        }
    }
    println!(
        "second-order condition: min eigenvalue of full Q_uu {:.3e} at point {}",
        worst.0, worst.1
    );
    if std::env::var("CURVATURE").is_ok() {
        let scale = match std::env::var("HESSIAN_SCALE") {
            Ok(s) => s.parse()?,
            Err(_) => hopper::TERMINAL_HESSIAN_SCALE,
        };
        for s in [1.0, scale] {
            for hz in [1, 2, 5, 10, 20, 40] {
                let eig: Vec<f64> = (0..n)
                    .map(|p| hopper::planner_curvature(&gait, &fit.value, s, p, hz))
                    .collect();
                let (p, min) = eig
                    .iter()
                    .enumerate()
                    .fold((0, f64::INFINITY), |b, (i, &e)| if e < b.1 { (i, e) } else { b });
                println!(
                    "planner curvature, terminal Hessian x{s}, horizon {hz}: {} of {n} phases negative, \
                     smallest eigenvalue {min:.3e} at phase {p}",
                    eig.iter().filter(|&&e| e < 0.0).count()
                );
            }
        }
    }
    for tracking in [Tracking::OpenLoop, Tracking::TimeIndexed, Tracking::Nearest] {
        match hopper::track_cycle(&gait.hopper, &gait.hopper, &fit.value, 5, tracking) {
            Ok(r) => println!("track {}", serde_json::to_string(&r)?),
            Err(e) => println!("track {tracking:?}: {e}"),
        }
    }
    if mpc_seconds > 0.0 {
        let steps = (mpc_seconds / gait.hopper.time_step()).round() as usize;
        let horizon = std::env::var("HORIZON").map(|h| h.parse()).unwrap_or(Ok(10))?;
        let mut opts = hopper::ihmpc_options(horizon);
        opts.ddp.second_order = std::env::var("MPC_SECOND_ORDER").is_ok();
        if let Ok(s) = std::env::var("HESSIAN_SCALE") {
            opts.terminal_hessian_scale = s.parse()?;
        }
        if let Ok(it) = std::env::var("MPC_ITERATIONS") {
            opts.ddp.max_iterations = it.parse()?;
        }
        let phase: usize = std::env::var("START_PHASE").map(|s| s.parse()).unwrap_or(Ok(0))?;
        let noise: f64 = std::env::var("START_NOISE")
            .map(|s| s.parse())
            .unwrap_or(Ok(0.0))?;
        let mut start = gait.cycle.states[phase % n];
        for (k, v) in start.iter_mut().enumerate() {
            *v += noise * (k as f64 * 1.7).sin();
        }
        if std::env::var("PHASE_TERMINAL").is_ok() {
            phase_terminal_mpc(&gait, &fit.value, &opts, steps)?;
        }
        let (r, states) = hopper::run_ihmpc(
            gait.hopper.clone(),
            &gait.hopper,
            &gait.cost,
            fit.value.clone(),
            opts,
            &start,
            steps,
        )?;
        println!("ihmpc {}", serde_json::to_string(&r)?);
        if steps >= n {
            let w = fit.value.default_weights();
            let last = &states[steps - n..];
            let dist = last
                .iter()
                .map(|x| fit.value.delta(fit.value.nearest(x, &w), x).norm())
                .fold(0.0, f64::max);
            let advance = gait.hopper.com(&last[n]).0[0] - gait.hopper.com(&last[0]).0[0];
            println!(
                "  last period: COM advance {advance:.4} m (cycle shift {:.4}), largest distance to the cycle {dist:.2e}",
                gait.cycle.shift[0]
            );
        }
    }
    Ok(())
}

struct PhaseTerminal<'a> {
    value: &'a ihmpc::value::ValueModel<Const<10>, Const<2>>,
    i: usize,
}

impl ihmpc::model::TerminalCost<Const<10>> for PhaseTerminal<'_> {
    fn cost(&self, x: &ihmpc::model::Vector<10>) -> f64 {
        self.value.evaluate(self.i, x)
    }
    fn quadratize(
        &self,
        x: &ihmpc::model::Vector<10>,
    ) -> (f64, ihmpc::model::Vector<10>, ihmpc::model::Matrix<10, 10>) {
        self.value.quadratize(self.i, x)
    }
}

/// IHMPC with the terminal model of the phase reached by the clock, `(t + H) mod N`, instead of
/// the nearest cycle point.
fn phase_terminal_mpc(
    gait: &hopper::GaitStage,
    value: &ihmpc::value::ValueModel<Const<10>, Const<2>>,
    opts: &IhmpcOptions<Const<2>>,
    steps: usize,
) -> anyhow::Result<()> {
    let n = gait.cycle.len();
    let hz = opts.horizon;
    let mut ddp = ihmpc::ddp::Ddp::<Const<10>, Const<2>>::new(hz, opts.ddp.clone())?;
    let mut x = gait.cycle.states[0];
    let x_start = gait.hopper.com(&x).0[0];
    let init: Vec<_> = (0..hz).map(|k| gait.cycle.controls[k % n]).collect();
    let mut iters = 0;
    let mut max_dev: f64 = 0.0;
    for t in 0..steps {
        let term = PhaseTerminal {
            value,
            i: (t + hz) % n,
        };
        let warm = if t == 0 {
            ihmpc::ddp::WarmStart::Controls(&init)
        } else {
            ddp.shift(&gait.cycle.controls[(t + hz - 1) % n]);
            ihmpc::ddp::WarmStart::Current
        };
        let s = ddp.solve(&gait.hopper, &gait.cost, &term, &x, warm)?;
        iters += s.iterations;
        let u = ddp.controls()[0];
        x = gait.hopper.step(&x, &u);
        max_dev = max_dev.max(value.delta((t + 1) % n, &x).norm());
    }
    let speed = (gait.hopper.com(&x).0[0] - x_start) / (steps as f64 * gait.hopper.time_step());
    println!(
        "phase-terminal mpc: {steps} steps, mean speed {speed:.4} m/s, max deviation from the cycle {max_dev:.3e}, \
         mean iterations {:.2}",
        iters as f64 / steps as f64
    );
    Ok(())
}

fn print_fit(name: &str, fit: &hopper::ValueStage) {
    println!(
        "value fit {name}: backward integration mismatch {:.3e} (relative {:.3e}, {} rounds, {:.4} s); \
         least squares mismatch {:.3e} (relative {:.3e}, {} iterations, {:.4} s)",
        fit.backward.mismatch_norm,
        fit.backward.relative_mismatch,
        fit.backward.iterations,
        fit.backward_seconds,
        fit.least_squares.mismatch_norm,
        fit.least_squares.relative_mismatch,
        fit.least_squares.iterations,
        fit.least_squares_seconds
    );
}

fn table(h: &ihmpc_paper::systems::hopper::Hopper, c: &ihmpc::cycle::LimitCycle<Const<10>, Const<2>>) {
    let flags = hopper::contact_flags(h, c);
    for (i, flag) in flags.iter().enumerate() {
        let x = &c.states[i];
        let (p, v) = h.com(x);
        println!(
            "{i:2} {} x {:6.3} z {:6.3} th {:6.3} {:6.3} {:6.3} | com x {:6.3} z {:6.3} vx {:6.3} vz {:6.3} | u {:7.2} {:7.2} | l {:7.3} psi {:8.2e} clr {:6.3}",
            if *flag { "C" } else { "." },
            x[0],
            x[1],
            x[2],
            x[3],
            x[4],
            p[0],
            p[1],
            v[0],
            v[1],
            c.controls[i][0],
            c.controls[i][1],
            c.costs[i],
            c.residuals[i].norm(),
            h.clearance(x)
        );
    }
}

/// `POLISH=n`: policy iteration on the cycle. Each round fits the iLQR value models, takes the
/// DDP step `u(i) + alpha k(i) + K(i) dx` as a time-indexed periodic policy, runs it on the
/// planners' model until its orbit closes, and keeps the last period as the new cycle if its
/// average cost is lower (halving alpha otherwise).
fn polish(gait: &hopper::GaitStage, rounds: usize) -> anyhow::Result<()> {
    use ihmpc::model::Vector;
    let h = &gait.hopper;
    let n = gait.cycle.len();
    let mut cycle = gait.cycle.clone();
    let mut alpha = 1.0;
    let limit = h.config().torque_limit.value().unwrap_or(f64::INFINITY);
    for round in 0..rounds {
        let fit = hopper::fit_value(h, &gait.cost, &cycle, &hopper::value_options(false))?;
        let v = &fit.value;
        let mut ks = Vec::with_capacity(n);
        let mut gains = Vec::with_capacity(n);
        for i in 0..n {
            let j = (i + 1) % n;
            let lin = h.linearize(&v.states[i], &v.controls[i]);
            let c = gait.cost.quadratize(&v.states[i], &v.controls[i]);
            let q = ihmpc::ddp::q_coefficients(&lin, &c, &v.vx[j], &v.vxx[j], None);
            let b = ihmpc::ddp::backward_step(&q, 1e-8, None).ok_or_else(|| anyhow::anyhow!("Q_uu"))?;
            ks.push(b.k);
            gains.push(b.gain);
        }
        let kmax = ks.iter().map(|k| k.amax()).fold(0.0, f64::max);
        let mut accepted = false;
        while alpha > 1e-4 {
            // Run the policy for up to 60 periods; the orbit closes when a period's start
            // repeats (horizontal position aside).
            let mut x = cycle.states[0];
            let mut states: Vec<Vector<10>> = Vec::new();
            let mut controls: Vec<Vector<2>> = Vec::new();
            let mut closure = f64::INFINITY;
            let mut ok = true;
            for _period in 0..60 {
                let start = x;
                states.clear();
                controls.clear();
                for i in 0..n {
                    let d = v.delta(i, &x);
                    let mut u = v.controls[i] + ks[i] * alpha + gains[i] * d;
                    u.apply(|e| *e = e.clamp(-limit, limit));
                    states.push(x);
                    controls.push(u);
                    x = h.step(&x, &u);
                }
                if !x.iter().all(|e| e.is_finite()) {
                    ok = false;
                    break;
                }
                let mut e = x - start;
                e[0] = 0.0;
                closure = e.norm();
                if closure < 1e-11 {
                    break;
                }
            }
            if !ok {
                alpha *= 0.5;
                continue;
            }
            let mut shift = Vector::<10>::zeros();
            shift[0] = x[0] - states[0][0];
            let x0 = states[0][0];
            for s in &mut states {
                s[0] -= x0;
            }
            let mut next = cycle.clone();
            for i in 0..n {
                next.states[i] = states[i];
                next.controls[i] = controls[i];
                next.costs[i] = gait.cost.cost(&states[i], &controls[i]);
            }
            next.shift = shift;
            for i in 0..n {
                let f = h.step(&next.states[i], &next.controls[i]);
                next.residuals[i] = next.successor(i) - f;
            }
            next.summarise();
            println!(
                "round {round} alpha {alpha}: max |k| {kmax:.3e}, average cost {:.5} -> {:.5}, speed {:.4} m/s, closure {closure:.1e}, residual {:.1e}",
                cycle.average_cost,
                next.average_cost,
                shift[0] / (n as f64 * h.time_step()),
                next.max_dynamics_residual
            );
            if next.average_cost < cycle.average_cost {
                cycle = next;
                accepted = true;
                alpha = (alpha * 2.0).min(1.0);
                break;
            }
            alpha *= 0.5;
        }
        if !accepted {
            println!("round {round}: no improving step (max |k| {kmax:.3e})");
            break;
        }
    }
    let fit = hopper::fit_value(h, &gait.cost, &cycle, &hopper::value_options(false))?;
    let (kmax, qmax) = hopper::cycle_stationarity(h, &gait.cost, &fit.value, 1e-8);
    println!(
        "polished: max |k| {kmax:.3e} N m, max |Q_u| {qmax:.3e}, average cost {:.5}",
        cycle.average_cost
    );
    match hopper::fit_value(h, &gait.cost, &cycle, &hopper::value_options(true)) {
        Ok(f2) => {
            print_fit("full second-order (polished)", &f2);
            let polished = hopper::GaitStage {
                cycle: cycle.clone(),
                ..gait.clone()
            };
            for (name, value) in [("iLQR", &fit.value), ("second-order", &f2.value)] {
                for hz in [2, 10] {
                    let eig: Vec<f64> = (0..n)
                        .map(|p| hopper::planner_curvature(&polished, value, 1.0, p, hz))
                        .collect();
                    let min = eig.iter().copied().fold(f64::INFINITY, f64::min);
                    println!(
                        "{name}: factor 1, horizon {hz}: {} of {n} phases negative, smallest {min:.3e}",
                        eig.iter().filter(|&&e| e < 0.0).count()
                    );
                }
                let mut opts = IhmpcOptions::paper(10);
                opts.ddp.second_order = false;
                let (r, _) = hopper::run_ihmpc(
                    h.clone(),
                    h,
                    &gait.cost,
                    value.clone(),
                    opts,
                    &cycle.states[0],
                    500,
                )?;
                println!("  ihmpc factor 1 ({name}) {}", serde_json::to_string(&r)?);
            }
        }
        Err(e) => println!("second-order fit on the polished cycle: {e}"),
    }
    Ok(())
}
