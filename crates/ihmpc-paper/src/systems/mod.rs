//! Concrete models: each a [`ihmpc::model::Dynamics`] with its costs.

pub mod hopper;
pub mod lqr;
pub mod pendulum;
pub mod point2d;
