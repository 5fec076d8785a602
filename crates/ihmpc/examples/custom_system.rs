//! Your own system through the whole pipeline, sized at run time: a cart-pole whose pole is
//! pumped around at a steady rate, one turn per second, against the friction of its hinge.
//!
//! The steps are those of the paper (Erez, Tassa, Todorov, RSS 2011) on a system it does not
//! have, written only against the library's public API:
//!
//! 1. the model `x' = f(x, u)` (eq. 1) and the running cost `l(x, u)` (eq. 2), with sizes
//!    given at run time (`Dyn`), as a model loaded from a file or written in another language
//!    would be; derivatives by the library's central differences;
//! 2. the limit cycle (§III-B): a ring of 50 states closed by one turn of the pole;
//! 3. the quadratic value models around it (§VI);
//! 4. IHMPC (§V) in closed loop from a push off the cycle, on a plant whose pole is 10%
//!    heavier than the planner's model, beside the paper's planner and plain MPC (§IV) from
//!    the same start;
//! 5. one JSON object on standard output and a GIF of the closed loop.
//!
//! ```text
//! cargo run --release --example custom_system -- [--out DIR] [--seconds S] [--horizon N]
//! ```
//!
//! `closed_loop.success` is this example's own criterion: the run did not diverge, and over
//! its last two seconds the pole turned at a mean rate within 5% of the target, the cart
//! stayed within 0.5 m of the origin, and the average running cost was within 25% of the
//! cycle's.

use ihmpc::controller::{Ihmpc, IhmpcOptions, Terminal, closed_loop};
use ihmpc::cycle::{self, Closure, CycleOptions, Ring};
use ihmpc::model::{CostQuadratic, Dyn, Dynamics, RunningCost, VectorOf};
use ihmpc::value::{self, ValueFitOptions, ValueModel};
use plotters::prelude::*;
use std::f64::consts::TAU;
use std::path::PathBuf;

/// The control step of the pipeline, in seconds.
const H: f64 = 0.02;
/// Steps of the cycle: one turn of the pole per `N * H` seconds.
const N: usize = 50;

/// A cart on a rail pushed by a horizontal force, carrying a pole on a hinge with viscous
/// friction. State `(p, theta, p', theta')`: cart position (m), pole angle from hanging down
/// (rad, growing counter-clockwise), and their rates; control: the force on the cart (N).
/// Integrated by four classical Runge-Kutta substeps per control step.
#[derive(Clone, Debug)]
struct CartPole {
    cart_mass: f64,
    pole_mass: f64,
    pole_length: f64,
    hinge_friction: f64,
}

impl CartPole {
    fn new(pole_mass: f64) -> Self {
        CartPole {
            cart_mass: 1.0,
            pole_mass,
            pole_length: 0.5,
            hinge_friction: 0.02,
        }
    }

    /// The time derivative of the state (Lagrange's equations of the cart and the point-mass
    /// pole, solved for the two accelerations).
    fn rates(&self, s: [f64; 4], force: f64) -> [f64; 4] {
        let (m_c, m_p, l, g) = (self.cart_mass, self.pole_mass, self.pole_length, 9.81);
        let (sin, cos) = s[1].sin_cos();
        // [m_c + m_p, m_p l cos] [p'']       = [force + m_p l sin theta'^2]
        // [m_p l cos, m_p l^2  ] [theta'']     [-m_p g l sin - b theta'   ]
        let (a11, a12, a22) = (m_c + m_p, m_p * l * cos, m_p * l * l);
        let b1 = force + m_p * l * sin * s[3] * s[3];
        let b2 = -m_p * g * l * sin - self.hinge_friction * s[3];
        let det = a11 * a22 - a12 * a12;
        [
            s[2],
            s[3],
            (a22 * b1 - a12 * b2) / det,
            (a11 * b2 - a12 * b1) / det,
        ]
    }
}

impl Dynamics<Dyn, Dyn> for CartPole {
    fn dims(&self) -> (Dyn, Dyn) {
        (Dyn(4), Dyn(1))
    }

    fn step(&self, x: &VectorOf<Dyn>, u: &VectorOf<Dyn>) -> VectorOf<Dyn> {
        const SUBSTEPS: usize = 4;
        let dt = H / SUBSTEPS as f64;
        let mut s = [x[0], x[1], x[2], x[3]];
        let add = |s: [f64; 4], k: [f64; 4], c: f64| std::array::from_fn(|i| s[i] + c * k[i]);
        for _ in 0..SUBSTEPS {
            let k1 = self.rates(s, u[0]);
            let k2 = self.rates(add(s, k1, dt / 2.0), u[0]);
            let k3 = self.rates(add(s, k2, dt / 2.0), u[0]);
            let k4 = self.rates(add(s, k3, dt), u[0]);
            s = std::array::from_fn(|i| s[i] + dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]));
        }
        VectorOf::<Dyn>::from_column_slice(&s)
    }
}

/// The task: the pole's rate at `TAU / (N H)` (one turn per cycle), the cart near the origin,
/// small forces; `l = H (w_rate (theta' - omega)^2 + w_pos p^2 + w_vel p'^2 + w_force u^2)`.
/// The cost does not depend on the pole's angle, so a ring closed by one turn is a cycle of it.
#[derive(Clone, Debug)]
struct SteadyTurn {
    rate: f64,
    weights: [f64; 4],
}

impl SteadyTurn {
    fn terms(&self, x: &VectorOf<Dyn>, u: &VectorOf<Dyn>) -> [f64; 4] {
        [x[3] - self.rate, x[0], x[2], u[0]]
    }
}

impl RunningCost<Dyn, Dyn> for SteadyTurn {
    fn cost(&self, x: &VectorOf<Dyn>, u: &VectorOf<Dyn>) -> f64 {
        let t = self.terms(x, u);
        H * (0..4).map(|k| self.weights[k] * t[k] * t[k]).sum::<f64>()
    }

    /// Exact derivatives of the quadratic cost (the default would take central differences).
    fn quadratize(&self, x: &VectorOf<Dyn>, u: &VectorOf<Dyn>) -> CostQuadratic<Dyn, Dyn> {
        let t = self.terms(x, u);
        let w = self.weights;
        let mut q = CostQuadratic::zeros(Dyn(4), Dyn(1));
        q.l = self.cost(x, u);
        for (k, i) in [(0, 3), (1, 0), (2, 2)] {
            q.lx[i] = 2.0 * H * w[k] * t[k];
            q.lxx[(i, i)] = 2.0 * H * w[k];
        }
        q.lu[0] = 2.0 * H * w[3] * t[3];
        q.luu[(0, 0)] = 2.0 * H * w[3];
        q
    }
}

/// The example's criterion of success, over the last two seconds of a closed-loop run.
struct Outcome {
    success: bool,
    mean_rate: f64,
    max_cart: f64,
    average_cost: f64,
}

impl Outcome {
    fn of(record: &closed_loop::Record<Dyn, Dyn>, cost: &SteadyTurn, cycle_cost: f64) -> Self {
        let s = &record.states;
        let n = s.len() - 1;
        let from = n.saturating_sub((2.0 / H).round() as usize);
        let mean_rate = (s[n][1] - s[from][1]) / ((n - from).max(1) as f64 * H);
        let max_cart = s[from..].iter().map(|x| x[0].abs()).fold(0.0, f64::max);
        let average_cost = (from..n)
            .map(|t| cost.cost(&s[t], &record.controls[t]))
            .sum::<f64>()
            / (n - from).max(1) as f64;
        let success = record.diverged_at.is_none()
            && (mean_rate - cost.rate).abs() <= 0.05 * cost.rate
            && max_cart <= 0.5
            && average_cost <= 1.25 * cycle_cost;
        Outcome {
            success,
            mean_rate,
            max_cart,
            average_cost,
        }
    }
}

/// Distance of `x` from the nearest point of the cycle, the pole's angle wrapped to a half turn
/// (the value model's own state difference, [`ValueModel::delta`]).
fn distance_to_cycle(value: &ValueModel<Dyn, Dyn>, x: &VectorOf<Dyn>) -> f64 {
    (0..value.len())
        .map(|i| value.delta(i, x).norm())
        .fold(f64::INFINITY, f64::min)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut out = PathBuf::from("out/custom_system");
    let mut seconds: f64 = 10.0;
    let mut horizon: usize = 10;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--out" => out = PathBuf::from(args.next().ok_or("--out needs a folder")?),
            "--seconds" => {
                seconds = args.next().ok_or("--seconds needs a number")?.parse()?;
                if !(seconds.is_finite() && (2.0..=600.0).contains(&seconds)) {
                    return Err(format!("--seconds must be within [2, 600], got {seconds}").into());
                }
            }
            "--horizon" => {
                horizon = args.next().ok_or("--horizon needs a number")?.parse()?;
                if !(1..=500).contains(&horizon) {
                    return Err(format!("--horizon must be within [1, 500], got {horizon}").into());
                }
            }
            other => {
                return Err(
                    format!("unknown argument {other:?} (--out DIR, --seconds S, --horizon N)").into(),
                );
            }
        }
    }
    std::fs::create_dir_all(&out)?;

    // 1. Model and cost, sizes given at run time.
    let model = CartPole::new(0.2);
    let omega = TAU / (N as f64 * H);
    let cost = SteadyTurn {
        rate: omega,
        weights: [1.0, 1.0, 0.1, 0.01],
    };

    // 2. The limit cycle (§III-B), from the pole turning at a constant rate over a resting cart;
    // the ring closes after one turn: x(N+1) = x(1) + (0, 2 pi, 0, 0).
    let states = (0..N)
        .map(|i| VectorOf::<Dyn>::from_column_slice(&[0.0, TAU * i as f64 / N as f64, 0.0, omega]))
        .collect();
    let ring = Ring::with_shift(states, VectorOf::<Dyn>::from_column_slice(&[0.0, TAU, 0.0, 0.0]));
    let mut cycle_options = CycleOptions::new(Dyn(4));
    cycle_options.closure = Closure::Fixed;
    // Residuals of positions weigh as those of velocities over one step.
    cycle_options.inverse_dynamics.weights =
        VectorOf::<Dyn>::from_column_slice(&[1.0 / H, 1.0 / H, 1.0, 1.0]);
    let (cycle, cycle_report) = cycle::optimize(&model, &cost, &ring, &cycle_options)?;

    // 3. The value models around the cycle (§VI): the cyclic backward integration, then the
    // least-squares fit started from it; the pole's angle is periodic.
    let fit_options = ValueFitOptions {
        // The second-order (full DDP) backward integration diverges on this cycle; the iLQR
        // models, as for the paper's hopper.
        second_order: false,
        periodic: vec![1],
        ..ValueFitOptions::default()
    };
    let (first, _) = value::backward_integration(&model, &cost, &cycle, &fit_options)?;
    let (value_model, fit) = value::least_squares(&model, &cost, &cycle, Some(&first), &fit_options)?;

    // 4. IHMPC (§V), horizon 10, from a push off the cycle: the cart 0.3 m aside and the pole
    // 2 rad/s slower than on the cycle. The plant's pole is 10% heavier than the model's.
    // Warm-started from its last plan only (the paper's planner), the 10-step plan settles on
    // letting the pole stop, the cheaper local minimum of its finite horizon, from as little as
    // a 0.1 m push; comparing that warm start with the cycle's own controls at every step
    // (`restart_every_step`) recovers.
    let mut options = IhmpcOptions::paper(horizon);
    options.restart_every_step = true;
    let plant = CartPole::new(0.22);
    let mut planner = Ihmpc::new(model.clone(), cost.clone(), value_model, options.clone())?;
    let mut start = cycle.states[0].clone();
    start[0] += 0.3;
    start[3] -= 2.0;
    let steps = (seconds / H).round() as usize;
    let diverged = |x: &VectorOf<Dyn>| !x.iter().all(|v| v.is_finite() && v.abs() < 1e3);
    let record = closed_loop::run(&mut planner, &plant, &start, steps, |_, _| false, diverged)?;
    let outcome = Outcome::of(&record, &cost, cycle.average_cost);

    // The same start under the paper's planner (horizon 10, warm starts only) and under plain
    // MPC (the same planner without the terminal value, §IV).
    let mut paper = Ihmpc::new(
        model.clone(),
        cost.clone(),
        planner.value().clone(),
        IhmpcOptions::paper(10),
    )?;
    let paper_run = closed_loop::run(&mut paper, &plant, &start, steps, |_, _| false, diverged)?;
    let mut plain_options = options.clone();
    plain_options.terminal = Terminal::None;
    let mut plain = Ihmpc::new(
        model.clone(),
        cost.clone(),
        planner.value().clone(),
        plain_options,
    )?;
    let plain_run = closed_loop::run(&mut plain, &plant, &start, steps, |_, _| false, diverged)?;

    // 5. The figure: every other step of the closed loop as a GIF.
    let gif = out.join("custom_system.gif");
    draw(&gif, &plant, &record.states)?;

    let plan_ms: Vec<f64> = record.plan_seconds.iter().map(|t| 1e3 * t).collect();
    let report = serde_json::json!({
        "system": "cart-pole pumping its pole around at one turn per second (hinge friction 0.02 N m s)",
        "state_dimension": 4,
        "control_dimension": 1,
        "cycle": {
            "period_steps": cycle.len(),
            "period_seconds": cycle.len() as f64 * H,
            "average_cost": cycle.average_cost,
            "max_dynamics_residual": cycle.max_dynamics_residual,
            "stop": cycle_report.stop,
            "seconds": cycle_report.seconds,
        },
        "value": {
            "mismatch_norm": fit.mismatch_norm,
            "relative_mismatch": fit.relative_mismatch,
        },
        "closed_loop": {
            "success": outcome.success,
            "criterion": "no divergence; over the last 2 s: mean pole rate within 5% of the target, cart within 0.5 m, average cost within 25% of the cycle's",
            "horizon": options.horizon,
            "restart_every_step": options.restart_every_step,
            "start": start.as_slice(),
            "seconds": (record.states.len() - 1) as f64 * H,
            "average_cost": outcome.average_cost,
            "mean_pole_rate": outcome.mean_rate,
            "target_pole_rate": omega,
            "max_cart_offset": outcome.max_cart,
            "final_distance_to_cycle": distance_to_cycle(planner.value(), record.states.last().expect("a state")),
            "diverged_at": record.diverged_at,
            "plan_ms_median": closed_loop::quantile(&plan_ms, 0.5),
            "plan_ms_max": closed_loop::quantile(&plan_ms, 1.0),
            "plant_pole_mass": plant.pole_mass,
            "model_pole_mass": model.pole_mass,
        },
        "paper_planner": {"horizon": 10, "restart_every_step": false, "success": Outcome::of(&paper_run, &cost, cycle.average_cost).success},
        "plain_mpc": {"horizon": options.horizon, "terminal": "none", "success": Outcome::of(&plain_run, &cost, cycle.average_cost).success},
        "gif": gif.display().to_string(),
    });
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(())
}

/// Draw the cart and the pole, every other control step, into a GIF.
fn draw(
    path: &std::path::Path,
    model: &CartPole,
    states: &[VectorOf<Dyn>],
) -> Result<(), Box<dyn std::error::Error>> {
    let (w, h) = (480u32, 240u32);
    let root = BitMapBackend::gif(path, (w, h), (2.0 * H * 1000.0) as u32)?.into_drawing_area();
    // Metres to pixels: the rail spans [-1.5, 1.5] m.
    let scale = w as f64 / 3.0;
    let px = |x: f64, y: f64| {
        (
            (w as f64 / 2.0 + scale * x) as i32,
            (h as f64 * 0.55 - scale * y) as i32,
        )
    };
    for x in states.iter().step_by(2) {
        root.fill(&WHITE)?;
        root.draw(&PathElement::new(
            vec![px(-1.5, 0.0), px(1.5, 0.0)],
            BLACK.stroke_width(1),
        ))?;
        let (c0, c1) = (px(x[0] - 0.15, 0.06), px(x[0] + 0.15, -0.06));
        root.draw(&Rectangle::new([c0, c1], RGBColor(70, 110, 180).filled()))?;
        let tip = (
            x[0] + model.pole_length * x[1].sin(),
            -model.pole_length * x[1].cos(),
        );
        root.draw(&PathElement::new(
            vec![px(x[0], 0.0), px(tip.0, tip.1)],
            RGBColor(200, 60, 40).stroke_width(4),
        ))?;
        root.draw(&Circle::new(px(tip.0, tip.1), 7, RGBColor(200, 60, 40).filled()))?;
        root.present()?;
    }
    Ok(())
}
