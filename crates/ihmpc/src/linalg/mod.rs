//! Structured linear algebra shared by the offline solvers.

pub mod cyclic;
