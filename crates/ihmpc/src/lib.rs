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
//! The paper's systems and experiments (the `ihmpc-paper` crate), the command-line program
//! and its live view (`ihmpc-cli`) are users of this library.

#![deny(missing_docs)]

pub mod controller;
pub mod cycle;
pub mod ddp;
pub mod error;
pub mod io;
pub mod linalg;
pub mod model;
pub mod value;

pub use error::{Error, Result};
