//! The hopper as data: segments, contact and integration parameters, loadable from TOML.

use crate::error::{Error, Result};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Density used to derive a segment's mass when none is given (kg/m^3, water).
///
/// Table I's masses are `1000 pi r^2 (L + r)` to every printed digit: a cylinder of length `L`
/// plus the two hemispherical caps, whose volume together is `pi r^2 (L + 4 r / 3)`, is close to
/// but not this formula; the formula is the one that reproduces the table, so it is the default.
pub const DEFAULT_DENSITY: f64 = 1000.0;

/// One rigid capsule of the chain, as written in the configuration file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SegmentSpec {
    /// Human-readable name (`foot`, `lower_leg`, `upper_leg`).
    #[serde(default)]
    pub name: String,
    /// Distance between the two end-sphere centres (m), `L` in Table I.
    pub length: f64,
    /// Capsule radius (m).
    pub radius: f64,
    /// Mass (kg); default `density * pi r^2 (L + r)` (Table I).
    #[serde(default)]
    pub mass: Option<f64>,
    /// Moment of inertia about the segment's centre, perpendicular to the plane (kg m^2);
    /// default `m (3 r^2 + L^2) / 12` (a solid cylinder of radius `r`, length `L`).
    #[serde(default)]
    pub inertia: Option<f64>,
}

/// The hopper's configuration file (TOML); every field has the paper's value as default.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HopperConfig {
    /// Control time step `h` (s); paper: 0.02.
    #[serde(default = "default_time_step")]
    pub time_step: f64,
    /// Integration substeps per control step (each of length `h / substeps`).
    #[serde(default = "default_substeps")]
    pub substeps: usize,
    /// Gravitational acceleration (m/s^2), acting along `-z`.
    #[serde(default = "default_gravity")]
    pub gravity: f64,
    /// Coulomb friction coefficient `mu` between every capsule and the ground (the paper gives
    /// none; default 1). It selects the gait family the default ring converges to
    /// (docs/hopper-ihmpc.md, "Friction and the gait family").
    #[serde(default = "default_friction")]
    pub friction: f64,
    /// Contact smoothing `sigma` (m/s): standard deviation of the Gaussian noise on the
    /// velocity-level complementarity rows of the stochastic LCP (paper §VII-B: sigma = 1).
    #[serde(default = "default_sigma")]
    pub sigma: f64,
    /// Density for segments whose mass is not given (kg/m^3).
    #[serde(default = "default_density")]
    pub density: f64,
    /// If set, replaces the length of the last (top) segment (m); its mass and inertia are
    /// then re-derived from the density and the new length (an explicit mass or inertia given
    /// for that segment describes the old length and is ignored).
    #[serde(default)]
    pub top_length: Option<f64>,
    /// The three segments from the foot up: foot, lower leg, upper leg.
    #[serde(default = "default_segments")]
    pub segments: Vec<SegmentSpec>,
    /// Soft limits of the two hinges (not in the paper; none by default).
    #[serde(default)]
    pub joint_limits: Option<JointLimits>,
}

/// Soft range limits of the ankle and knee hinges (not in the paper, whose hinges turn freely).
///
/// Past a limit the hinge feels the torque `-stiffness r(p) - damping v a(p)`, `p` the
/// overshoot (rad), `r` a ramp whose first `width` radians are a parabola (so the step stays
/// C1 in the state) and `a` a smoothstep from 0 to 1 over the same width; the spring's
/// potential `stiffness R(p)` (`R' = r`) enters [`crate::systems::hopper::Hopper::energy`].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointLimits {
    /// `[lower, upper]` of the ankle angle `theta1` (rad).
    pub ankle: [f64; 2],
    /// `[lower, upper]` of the knee angle `theta2` (rad).
    pub knee: [f64; 2],
    /// Spring stiffness past a limit (N m / rad).
    #[serde(default = "default_limit_stiffness")]
    pub stiffness: f64,
    /// Damping past a limit (N m s / rad).
    #[serde(default = "default_limit_damping")]
    pub damping: f64,
    /// Width of the smooth onset (rad).
    #[serde(default = "default_limit_width")]
    pub width: f64,
}

fn default_limit_stiffness() -> f64 {
    500.0
}
fn default_limit_damping() -> f64 {
    10.0
}
fn default_limit_width() -> f64 {
    0.05
}

impl JointLimits {
    /// Both hinges limited to `[-range, range]` with the default spring.
    pub fn symmetric(range: f64) -> Self {
        JointLimits {
            ankle: [-range, range],
            knee: [-range, range],
            stiffness: default_limit_stiffness(),
            damping: default_limit_damping(),
            width: default_limit_width(),
        }
    }

    fn validate(&self) -> Result<()> {
        for (name, r) in [("ankle", self.ankle), ("knee", self.knee)] {
            if !(r[0].is_finite() && r[1].is_finite() && r[0] < r[1]) {
                return Err(Error::invalid(
                    format!("joint_limits.{name}"),
                    format!("must be finite with lower < upper, got [{}, {}]", r[0], r[1]),
                ));
            }
        }
        positive("joint_limits.stiffness", self.stiffness)?;
        if !(self.damping.is_finite() && self.damping >= 0.0) {
            return Err(Error::invalid(
                "joint_limits.damping",
                format!("must be finite and non-negative, got {}", self.damping),
            ));
        }
        positive("joint_limits.width", self.width).map(|_| ())
    }
}

fn default_time_step() -> f64 {
    0.02
}
fn default_substeps() -> usize {
    1
}
fn default_gravity() -> f64 {
    9.81
}
fn default_friction() -> f64 {
    1.0
}
fn default_sigma() -> f64 {
    1.0
}
fn default_density() -> f64 {
    DEFAULT_DENSITY
}
fn default_segments() -> Vec<SegmentSpec> {
    [("foot", 0.07), ("lower_leg", 0.06), ("upper_leg", 0.05)]
        .into_iter()
        .map(|(name, radius)| SegmentSpec {
            name: name.to_string(),
            length: 0.5,
            radius,
            mass: None,
            inertia: None,
        })
        .collect()
}

impl Default for HopperConfig {
    fn default() -> Self {
        HopperConfig {
            time_step: default_time_step(),
            substeps: default_substeps(),
            gravity: default_gravity(),
            friction: default_friction(),
            sigma: default_sigma(),
            density: default_density(),
            top_length: None,
            segments: default_segments(),
            joint_limits: None,
        }
    }
}

/// A validated segment with every quantity resolved.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Segment {
    /// Distance between the end-sphere centres (m).
    pub length: f64,
    /// Capsule radius (m).
    pub radius: f64,
    /// Mass (kg).
    pub mass: f64,
    /// Moment of inertia about the centre (kg m^2).
    pub inertia: f64,
}

fn positive(field: &str, v: f64) -> Result<f64> {
    if !v.is_finite() {
        return Err(Error::invalid(field, format!("must be a finite number, got {v}")));
    }
    if v <= 0.0 {
        return Err(Error::invalid(field, format!("must be positive, got {v}")));
    }
    Ok(v)
}

impl HopperConfig {
    /// Parse a TOML document; unknown keys and wrong types are errors naming the key.
    pub fn from_toml_str(text: &str) -> Result<Self> {
        let cfg: HopperConfig = toml::from_str(text)
            .map_err(|e| Error::invalid("hopper config", e.to_string().trim().replace('\n', " ")))?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Read and validate a TOML file.
    pub fn from_file(path: &Path) -> Result<Self> {
        let text = crate::io::read_to_string(path)?;
        Self::from_toml_str(&text).map_err(|e| match e {
            Error::InvalidInput { field, reason } => {
                Error::invalid(format!("{}: {field}", path.display()), reason)
            }
            other => other,
        })
    }

    /// Check every field; the error names the first offending one.
    pub fn validate(&self) -> Result<()> {
        positive("time_step", self.time_step)?;
        if self.substeps == 0 || self.substeps > 1000 {
            return Err(Error::invalid(
                "substeps",
                format!("must be between 1 and 1000, got {}", self.substeps),
            ));
        }
        positive("gravity", self.gravity)?;
        positive("friction", self.friction)?;
        positive("sigma", self.sigma)?;
        positive("density", self.density)?;
        if let Some(t) = self.top_length {
            positive("top_length", t)?;
        }
        if self.segments.len() != 3 {
            return Err(Error::Dimension {
                field: "segments".into(),
                expected: 3,
                got: self.segments.len(),
            });
        }
        if let Some(l) = &self.joint_limits {
            l.validate()?;
        }
        for (i, s) in self.segments.iter().enumerate() {
            positive(&format!("segments[{i}].length"), s.length)?;
            positive(&format!("segments[{i}].radius"), s.radius)?;
            if let Some(m) = s.mass {
                positive(&format!("segments[{i}].mass"), m)?;
            }
            if let Some(j) = s.inertia {
                positive(&format!("segments[{i}].inertia"), j)?;
            }
        }
        Ok(())
    }

    /// The three segments with the top-length override applied and masses and inertias
    /// resolved (Table I rule and `m (3 r^2 + L^2) / 12` where not given).
    pub fn resolved_segments(&self) -> Result<[Segment; 3]> {
        self.validate()?;
        let mut out = [Segment {
            length: 0.0,
            radius: 0.0,
            mass: 0.0,
            inertia: 0.0,
        }; 3];
        for (i, s) in self.segments.iter().enumerate() {
            let overridden = i == 2 && self.top_length.is_some();
            let length = if overridden {
                self.top_length.unwrap_or(s.length)
            } else {
                s.length
            };
            let r = s.radius;
            let mass = match s.mass {
                Some(m) if !overridden => m,
                _ => self.density * std::f64::consts::PI * r * r * (length + r),
            };
            let inertia = match s.inertia {
                Some(j) if !overridden => j,
                _ => mass * (3.0 * r * r + length * length) / 12.0,
            };
            out[i] = Segment {
                length,
                radius: r,
                mass,
                inertia,
            };
        }
        Ok(out)
    }
}
