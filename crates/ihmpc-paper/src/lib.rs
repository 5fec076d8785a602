//! # ihmpc-paper
//!
//! The systems and experiments of Erez, Tassa and Todorov (RSS 2011), written as users of the
//! [`ihmpc`] library:
//! - [`systems`]: LQR, pendulum, the 2D problem of §VII-A, the planar hopper of §VII-B with its
//!   contacts;
//! - [`mdp`]: the 200x200 grid MDP, the ground truth of §VII-A;
//! - [`experiments`]: the paper's experiments (Fig. 1, 3, 4, 5; §IV);
//! - [`plot`]: their figures.

#![deny(missing_docs)]

pub mod experiments;
pub mod mdp;
pub mod plot;
pub mod systems;
