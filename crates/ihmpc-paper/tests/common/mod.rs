//! Shared fixtures of the hopper integration tests: the default gait and its value fit,
//! computed once per test binary.

use ihmpc_paper::experiments::hopper::{self, GaitConfig, GaitStage, ValueStage};
use std::sync::OnceLock;

/// The default N = 40 gait (`optimize_gait(&GaitConfig::default())`).
pub fn gait() -> &'static GaitStage {
    static GAIT: OnceLock<GaitStage> = OnceLock::new();
    GAIT.get_or_init(|| hopper::optimize_gait(&GaitConfig::default()).expect("default gait"))
}

/// Its iLQR value fit (`value_options(false)`).
pub fn fit() -> &'static ValueStage {
    static FIT: OnceLock<ValueStage> = OnceLock::new();
    FIT.get_or_init(|| {
        let g = gait();
        hopper::fit_value(&g.hopper, &g.cost, &g.cycle, &hopper::value_options(false)).expect("value fit")
    })
}
