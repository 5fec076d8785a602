//! The hopper trajectory file format (JSON), shared by every command that writes or reads
//! hopper motions.

use super::{HopperConfig, NU, NX};
use ihmpc::error::{Error, Result};
use ihmpc::model::Vector;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// A hopper trajectory: `states[i]` at time `i * time_step`, each a 10-vector in the layout
/// of [`super::STATE_LAYOUT`]; optional `controls[i]` (2-vectors, N m) applied from
/// `states[i]` to `states[i + 1]`; optional model configuration (defaults to the paper's
/// hopper when absent).
///
/// ```json
/// {"time_step": 0.02, "states": [[0, 0.07, 0, 0, 0, 0, 0, 0, 0, 0]], "controls": []}
/// ```
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Trajectory {
    /// Time between consecutive states (s).
    pub time_step: f64,
    /// The states.
    pub states: Vec<Vec<f64>>,
    /// The controls, `states.len() - 1` (or `states.len()`) of them.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub controls: Option<Vec<Vec<f64>>>,
    /// The model the trajectory belongs to.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub config: Option<HopperConfig>,
}

impl Trajectory {
    /// Build from typed states and controls.
    pub fn new(time_step: f64, states: &[Vector<NX>], controls: Option<&[Vector<NU>]>) -> Self {
        Trajectory {
            time_step,
            states: states.iter().map(|s| s.iter().copied().collect()).collect(),
            controls: controls.map(|c| c.iter().map(|u| u.iter().copied().collect()).collect()),
            config: None,
        }
    }

    /// The same, recording the model that produced it.
    pub fn with_config(mut self, config: &HopperConfig) -> Self {
        self.config = Some(config.clone());
        self
    }

    /// Check lengths and finiteness; errors name the offending entry.
    pub fn validate(&self) -> Result<()> {
        if !(self.time_step.is_finite() && self.time_step > 0.0) {
            return Err(Error::invalid(
                "time_step",
                format!("must be a positive finite number, got {}", self.time_step),
            ));
        }
        if self.states.is_empty() {
            return Err(Error::invalid("states", "must contain at least one state"));
        }
        check_rows("states", &self.states, NX)?;
        if let Some(c) = &self.controls {
            check_rows("controls", c, NU)?;
            let n = self.states.len();
            if c.len() != n && c.len() + 1 != n {
                return Err(Error::invalid(
                    "controls",
                    format!(
                        "expected {} or {n} controls for {n} states, got {}",
                        n - 1,
                        c.len()
                    ),
                ));
            }
        }
        if let Some(cfg) = &self.config {
            cfg.validate()?;
        }
        Ok(())
    }

    /// The states as typed vectors (after [`Trajectory::validate`]).
    pub fn state_vectors(&self) -> Vec<Vector<NX>> {
        self.states
            .iter()
            .map(|s| Vector::<NX>::from_iterator(s.iter().copied()))
            .collect()
    }

    /// Read and validate a trajectory file.
    pub fn from_file(path: &Path) -> Result<Self> {
        let text = ihmpc::io::read_to_string(path)?;
        let t: Trajectory = serde_json::from_str(&text)
            .map_err(|e| Error::invalid(path.display().to_string(), e.to_string()))?;
        t.validate().map_err(|e| match e {
            Error::InvalidInput { field, reason } => {
                Error::invalid(format!("{}: {field}", path.display()), reason)
            }
            other => other,
        })?;
        Ok(t)
    }
}

fn check_rows(field: &str, rows: &[Vec<f64>], n: usize) -> Result<()> {
    for (i, r) in rows.iter().enumerate() {
        if r.len() != n {
            return Err(Error::Dimension {
                field: format!("{field}[{i}]"),
                expected: n,
                got: r.len(),
            });
        }
        if let Some(j) = r.iter().position(|v| !v.is_finite()) {
            return Err(Error::invalid(format!("{field}[{i}][{j}]"), "must be finite"));
        }
    }
    Ok(())
}
