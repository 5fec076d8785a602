//! Python bindings of `ihmpc`, infinite-horizon model predictive control for periodic tasks
//! with contacts (Erez, Tassa, Todorov, RSS 2011): the module `ihmpc._ihmpc` of the Python
//! package `ihmpc` (built by maturin; the pure-Python part is in `python/ihmpc`).
//!
//! Every array goes in and out as numpy float64; every error is a Python exception carrying
//! the library's message, which names the offending argument or setting.

mod convert;
mod custom;
mod custom_pipeline;
mod pipeline;
mod systems;

use pyo3::prelude::*;

/// Infinite-horizon MPC for periodic tasks with contacts (Erez, Tassa, Todorov, RSS 2011): the
/// paper's planar hopper and 2D problem, the offline stage (limit cycle §III-B, value models
/// §VI), the IHMPC planner (§V) and its closed loop; and the same pipeline on models written in
/// Python.
#[pymodule]
#[pyo3(name = "_ihmpc")]
mod ihmpc_module {
    use super::*;

    #[pymodule_export]
    use crate::systems::{Hopper, Point2d};

    #[pymodule_export]
    use crate::pipeline::{Offline, Planner, closed_loop, offline};

    #[pymodule_export]
    use crate::custom::{Cost, Model, ddp};

    #[pymodule_export]
    use crate::custom_pipeline::{Cycle, IhmpcPlanner, Value, closed_loop_model, fit_value, optimize_cycle};

    #[pymodule_init]
    fn init(m: &Bound<'_, PyModule>) -> PyResult<()> {
        m.add("__version__", env!("CARGO_PKG_VERSION"))?;
        m.add(
            "DIVERGED_SPEED",
            ihmpc_paper::experiments::hopper_trials::DIVERGED_SPEED,
        )?;
        Ok(())
    }
}
