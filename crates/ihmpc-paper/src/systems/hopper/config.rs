//! The hopper as data: segments, contact and integration parameters, loadable from TOML.

use ihmpc::error::{Error, Result};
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
    /// The time-stepping scheme of each substep ([`Integrator`]).
    #[serde(default)]
    pub integrator: Integrator,
    /// Symmetric limit (N m) on both hinge torques: a command beyond it is clamped by the
    /// model, and planners bound their controls by it. Not in the paper, whose torques are
    /// unbounded ([`TorqueLimit::Unlimited`], written `"unlimited"`).
    #[serde(default)]
    pub torque_limit: TorqueLimit,
    /// Gravitational acceleration (m/s^2), acting along `-z`.
    #[serde(default = "default_gravity")]
    pub gravity: f64,
    /// Coulomb friction coefficient `mu` between every capsule and the ground (the paper gives
    /// none; default 1). It selects the gait family the default ring converges to
    /// (docs/hopper-ihmpc.md, "Friction and the gait family").
    #[serde(default = "default_friction")]
    pub friction: f64,
    /// Contact smoothing `sigma` (m/s): standard deviation of the Gaussian noise on the
    /// velocity-level complementarity rows of the stochastic LCP (paper §VII-B: sigma = 1). With
    /// a soft contact ([`HopperConfig::contact_time_constant`]) it smooths the rows' velocity
    /// `gap / tau + ...` whatever the step, so the contact is smoothed over about `sigma tau`
    /// of gap; with impulse time stepping a substep of length `h` uses `sigma h / time_step`
    /// (the noise keeps its size relative to one substep's impulses, `sigma / (g h)` fixed).
    #[serde(default = "default_sigma")]
    pub sigma: f64,
    /// Time constant `tau` (s) of the soft contact: each friction-cone row asks that the
    /// contact close no faster than `gap / tau + contact_damping v_n`, and its impulse over a
    /// substep `h < tau` is `h / tau` of the impulse of one step of length `tau` (the rows'
    /// coupling aside). The contact is then a force law of the state that does not depend on
    /// the physics step: at a contact of effective mass `m` a spring `m / tau^2` and a damper
    /// `contact_damping m / tau` (critically damped at `contact_damping = 2`), the soft contact
    /// of MuJoCo's `solref = (tau, 1)`, smoothed by `sigma`. Default 10 ms. 0: impulse time
    /// stepping at each substep (rigid contact as the substeps shrink; the paper's model at
    /// one 20 ms step).
    #[serde(default = "default_contact_time_constant")]
    pub contact_time_constant: f64,
    /// Damping `beta` of the normal rows of the soft contact (dimensionless; default 2,
    /// critical).
    #[serde(default = "default_contact_damping")]
    pub contact_damping: f64,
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

/// The time-stepping scheme of the hopper ([`crate::systems::hopper`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Integrator {
    /// Momentum-conserving: Hamilton's equations in centre-of-mass coordinates, fourth-order
    /// Runge-Kutta in flight with the linear and angular momenta advanced exactly, contact
    /// impulses at the predicted end of each substep
    /// ([`crate::systems::hopper::conserving`]).
    #[default]
    Conserving,
    /// Semi-implicit Euler in the joint coordinates of the state layout,
    /// `v+ = v + h M^-1 (S u - C - G) + M^-1 J^T s`, `q+ = q + h v+`, with the gap linearised
    /// over the step: the model of the paper's time (and MuJoCo's Euler). It does not conserve
    /// momentum in flight: its error grows as `(h omega)^2`.
    Euler,
}

impl Integrator {
    /// One line on what the scheme is.
    pub fn describe(&self) -> &'static str {
        match self {
            Integrator::Conserving => {
                "Hamilton's equations in centre-of-mass coordinates: Runge-Kutta 4 in flight with linear and angular momentum advanced exactly; stochastic-LCP contact impulses at the predicted end of each substep"
            }
            Integrator::Euler => {
                "semi-implicit Euler in joint coordinates with velocity-level (impulse) contact, gap linearised over the substep"
            }
        }
    }
}

/// Time constant of the default soft contact (s, [`HopperConfig::contact_time_constant`]).
pub const DEFAULT_CONTACT_TIME_CONSTANT: f64 = 0.01;

/// Substeps per control step of the planners' model ([`HopperConfig::planner`]): 6.7 ms steps,
/// fine enough for the 10 ms contact.
pub const PLANNER_SUBSTEPS: usize = 3;

/// Substeps per control step of the default model: 2 ms physics steps under the paper's 20 ms
/// control step, the physics step of MuJoCo's example models and of gymnasium's hopper.
/// Planners use fewer ([`HopperConfig::planner`]).
pub const PLANT_SUBSTEPS: usize = 10;

/// The default limit on both hinge torques (N m): the actuators of gymnasium's MuJoCo hopper
/// (gear 200 on controls in [-1, 1]), a robot of similar size; three times the largest torque
/// of the default hopping gait.
pub const DEFAULT_TORQUE_LIMIT: f64 = 200.0;

/// A symmetric bound on the hinge torques: a positive number of N m, or `"unlimited"`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum TorqueLimit {
    /// `|u_i| <= limit` (N m).
    Limit(f64),
    /// No bound (the paper).
    Unlimited,
}

impl Default for TorqueLimit {
    fn default() -> Self {
        TorqueLimit::Limit(DEFAULT_TORQUE_LIMIT)
    }
}

impl TorqueLimit {
    /// The bound in N m, `None` when unlimited.
    pub fn value(&self) -> Option<f64> {
        match *self {
            TorqueLimit::Limit(t) => Some(t),
            TorqueLimit::Unlimited => None,
        }
    }

    /// Parse `"unlimited"` or a positive number of N m (the form of the command line).
    pub fn parse(text: &str) -> Result<Self> {
        let t = text.trim();
        if t.eq_ignore_ascii_case("unlimited") || t.eq_ignore_ascii_case("none") {
            return Ok(TorqueLimit::Unlimited);
        }
        let v: f64 = t.parse().map_err(|_| {
            Error::invalid(
                "torque_limit",
                format!("must be a positive number of N m or \"unlimited\", got {t:?}"),
            )
        })?;
        TorqueLimit::Limit(v).validated()
    }

    /// `self` after checking that a limit is positive and finite.
    pub fn validated(self) -> Result<Self> {
        match self {
            TorqueLimit::Limit(v) if !(v.is_finite() && v > 0.0) => Err(Error::invalid(
                "torque_limit",
                format!("must be positive and finite (or \"unlimited\"), got {v}"),
            )),
            other => Ok(other),
        }
    }
}

impl Serialize for TorqueLimit {
    fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        match self {
            TorqueLimit::Limit(v) => s.serialize_f64(*v),
            TorqueLimit::Unlimited => s.serialize_str("unlimited"),
        }
    }
}

impl<'de> Deserialize<'de> for TorqueLimit {
    fn deserialize<De: serde::Deserializer<'de>>(d: De) -> std::result::Result<Self, De::Error> {
        struct Visit;
        impl serde::de::Visitor<'_> for Visit {
            type Value = TorqueLimit;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("a positive number of N m or \"unlimited\"")
            }
            fn visit_f64<E: serde::de::Error>(self, v: f64) -> std::result::Result<TorqueLimit, E> {
                TorqueLimit::Limit(v).validated().map_err(E::custom)
            }
            fn visit_i64<E: serde::de::Error>(self, v: i64) -> std::result::Result<TorqueLimit, E> {
                self.visit_f64(v as f64)
            }
            fn visit_u64<E: serde::de::Error>(self, v: u64) -> std::result::Result<TorqueLimit, E> {
                self.visit_f64(v as f64)
            }
            fn visit_str<E: serde::de::Error>(self, v: &str) -> std::result::Result<TorqueLimit, E> {
                if v == "unlimited" {
                    Ok(TorqueLimit::Unlimited)
                } else {
                    Err(E::custom(format!(
                        "expected a number of N m or \"unlimited\", got {v:?}"
                    )))
                }
            }
            fn visit_unit<E: serde::de::Error>(self) -> std::result::Result<TorqueLimit, E> {
                Ok(TorqueLimit::Unlimited)
            }
        }
        d.deserialize_any(Visit)
    }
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
    PLANT_SUBSTEPS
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
fn default_contact_time_constant() -> f64 {
    DEFAULT_CONTACT_TIME_CONSTANT
}
fn default_contact_damping() -> f64 {
    2.0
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
            integrator: Integrator::default(),
            torque_limit: TorqueLimit::default(),
            gravity: default_gravity(),
            friction: default_friction(),
            sigma: default_sigma(),
            contact_time_constant: default_contact_time_constant(),
            contact_damping: default_contact_damping(),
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
    /// Whether the contact is soft (a positive [`HopperConfig::contact_time_constant`]) rather
    /// than impulse time stepping.
    pub fn soft_contact(&self) -> bool {
        self.contact_time_constant > 0.0
    }

    /// The planners' model of the default hopper: the same physics in [`PLANNER_SUBSTEPS`]
    /// substeps, cheaper to differentiate; the plant keeps [`PLANT_SUBSTEPS`].
    pub fn planner() -> Self {
        HopperConfig {
            substeps: PLANNER_SUBSTEPS,
            ..HopperConfig::default()
        }
    }

    /// Parse a TOML document; unknown keys and wrong types are errors naming the key.
    pub fn from_toml_str(text: &str) -> Result<Self> {
        let cfg: HopperConfig = toml::from_str(text)
            .map_err(|e| Error::invalid("hopper config", e.to_string().trim().replace('\n', " ")))?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Read and validate a TOML file.
    pub fn from_file(path: &Path) -> Result<Self> {
        let text = ihmpc::io::read_to_string(path)?;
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
        self.torque_limit.validated()?;
        positive("gravity", self.gravity)?;
        positive("friction", self.friction)?;
        positive("sigma", self.sigma)?;
        positive("density", self.density)?;
        if !(self.contact_time_constant.is_finite() && self.contact_time_constant >= 0.0) {
            return Err(Error::invalid(
                "contact_time_constant",
                format!(
                    "must be finite and non-negative (0: impulse time stepping), got {}",
                    self.contact_time_constant
                ),
            ));
        }
        if !(self.contact_damping.is_finite() && self.contact_damping >= 0.0) {
            return Err(Error::invalid(
                "contact_damping",
                format!("must be finite and non-negative, got {}", self.contact_damping),
            ));
        }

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
        // The resolved masses and inertias: a density or radius at the ends of the floating
        // point range makes them overflow or vanish.
        for (i, (s, r)) in self.segments.iter().zip(self.resolve()).enumerate() {
            for (what, v, given) in [("mass", r.mass, s.mass), ("inertia", r.inertia, s.inertia)] {
                if !(v.is_finite() && v > 0.0) {
                    let from = if given.is_some() && !(i == 2 && self.top_length.is_some()) {
                        String::new()
                    } else {
                        format!(
                            " from density {:?} and segments[{i}].radius {:?} (length {:?})",
                            self.density, r.radius, r.length
                        )
                    };
                    return Err(Error::invalid(
                        format!("segments[{i}].{what}"),
                        format!("must be positive and finite, got {v:?}{from}"),
                    ));
                }
            }
        }
        Ok(())
    }

    /// The three segments with the top-length override applied and masses and inertias
    /// resolved (Table I rule and `m (3 r^2 + L^2) / 12` where not given).
    pub fn resolved_segments(&self) -> Result<[Segment; 3]> {
        self.validate()?;
        Ok(self.resolve())
    }

    /// [`HopperConfig::resolved_segments`] without the checks.
    fn resolve(&self) -> [Segment; 3] {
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
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_mass_that_overflows_or_vanishes_is_refused_with_its_field() {
        let e = HopperConfig::from_toml_str("density = 1e308")
            .unwrap_err()
            .to_string();
        assert!(e.contains("segments[0].mass") && e.contains("density"), "{e}");
        let mut tiny = HopperConfig::default();
        tiny.segments[1].radius = 1e-200;
        tiny.segments[1].mass = None;
        tiny.segments[1].inertia = None;
        let e = tiny.validate().unwrap_err().to_string();
        assert!(e.contains("segments[1].mass") && e.contains("radius"), "{e}");
        assert!(HopperConfig::default().validate().is_ok());
    }
}
