//! # ihmpc
//!
//! Infinite-horizon model predictive control for periodic tasks with contacts, after Erez,
//! Tassa and Todorov, "Infinite-Horizon Model Predictive Control for Periodic Tasks with
//! Contacts" (RSS 2011).
//!
//! The pipeline, one module per stage:
//! - [`model`]: dynamics `x' = f(x, u)` (eq. 1) and costs, with derivatives;
//! - [`ddp`]: differential dynamic programming (appendix, eqs. 9-14) and its iLQR variant;
//! - [`cycle`]: limit-cycle optimisation (§III-B);
//! - [`value`]: the infinite-horizon value function around the cycle (§VI);
//! - [`controller`]: infinite-horizon MPC (§V).
//!
//! # Your own system, in brief
//!
//! A pendulum driven by a torque against the friction of its hinge, asked to turn at one turn
//! per second; its sizes are given at run time (`Dyn`), as those of a model loaded from a
//! file would be, and its derivatives come from the library's central differences. The
//! limit cycle, its value models and IHMPC in closed loop, from the pendulum at rest:
//! `examples/custom_system.rs` is the same pipeline on a cart-pole, with its figure, and
//! `docs/design.md` ("Bring your own system") says what each option means.
//!
//! ```
//! use ihmpc::controller::{Ihmpc, IhmpcOptions, closed_loop};
//! use ihmpc::cycle::{self, Closure, CycleOptions, Ring};
//! use ihmpc::model::{Dyn, Dynamics, RunningCost, VectorOf};
//! use ihmpc::value::{self, ValueFitOptions};
//! use std::f64::consts::TAU;
//!
//! const H: f64 = 0.02;
//! let (n, rate) = (50, TAU / (50.0 * H));
//!
//! /// State (angle, rate), control: the torque. Semi-implicit Euler in 10 substeps.
//! struct Pendulum;
//! impl Dynamics<Dyn, Dyn> for Pendulum {
//!     fn dims(&self) -> (Dyn, Dyn) {
//!         (Dyn(2), Dyn(1))
//!     }
//!     fn step(&self, x: &VectorOf<Dyn>, u: &VectorOf<Dyn>) -> VectorOf<Dyn> {
//!         let (mut q, mut v, dt) = (x[0], x[1], H / 10.0);
//!         for _ in 0..10 {
//!             v += dt * (-9.81 * q.sin() - 0.5 * v + u[0]);
//!             q += dt * v;
//!         }
//!         VectorOf::<Dyn>::from_column_slice(&[q, v])
//!     }
//! }
//!
//! /// Turn at `rate` with small torques; independent of the angle.
//! struct Turn(f64);
//! impl RunningCost<Dyn, Dyn> for Turn {
//!     fn cost(&self, x: &VectorOf<Dyn>, u: &VectorOf<Dyn>) -> f64 {
//!         H * ((x[1] - self.0).powi(2) + 0.01 * u[0] * u[0])
//!     }
//! }
//!
//! // The limit cycle (§III-B): a ring of 50 states closed by one turn.
//! let ring = Ring::with_shift(
//!     (0..n)
//!         .map(|i| VectorOf::<Dyn>::from_column_slice(&[TAU * i as f64 / n as f64, rate]))
//!         .collect(),
//!     VectorOf::<Dyn>::from_column_slice(&[TAU, 0.0]),
//! );
//! let mut options = CycleOptions::new(Dyn(2));
//! options.closure = Closure::Fixed;
//! let (cycle, _) = cycle::optimize(&Pendulum, &Turn(rate), &ring, &options)?;
//! assert!(cycle.max_dynamics_residual < 1e-6);
//!
//! // The value models around it (§VI): iLQR models (first-order dynamics); the angle is
//! // periodic.
//! let fit = ValueFitOptions { second_order: false, periodic: vec![0], ..ValueFitOptions::default() };
//! let (model, _) = value::backward_integration(&Pendulum, &Turn(rate), &cycle, &fit)?;
//!
//! // IHMPC (§V), horizon 10, in closed loop for 4 s from rest.
//! let mut planner = Ihmpc::new(Pendulum, Turn(rate), model, IhmpcOptions::paper(10))?;
//! let start = VectorOf::<Dyn>::from_column_slice(&[0.0, 0.0]);
//! let run = closed_loop::run(&mut planner, &Pendulum, &start, 200, |_, _| false, |x| !x[1].is_finite())?;
//! // The last second: one turn, at the cycle's cost.
//! let s = &run.states;
//! let turns = (s[200][0] - s[150][0]) / TAU;
//! assert!((turns - 1.0).abs() < 0.05, "{turns} turns in the last second");
//! # Ok::<(), ihmpc::Error>(())
//! ```
//!
//! The paper's systems and experiments (the `ihmpc-paper` crate), the command-line program
//! and its live view (`ihmpc-cli`) are users of this library.

#![deny(missing_docs)]

pub mod controller;
pub mod cycle;
pub mod ddp;
pub mod error;
pub mod io;
pub mod model;
pub mod value;

pub use error::{Error, Result};
