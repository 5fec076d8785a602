//! The hopper as JSON: the full model description (`ihmpc hopper model --json`) and the
//! report of one step (`ihmpc hopper step --report`), shared by the command line and the
//! Python package.

use super::{CONTROL_LAYOUT, Hopper, NU, NX, PENETRATION_TOLERANCE, STATE_LAYOUT, StepReport, dynamics};
use ihmpc::model::Vector;
use serde_json::{Value, json};

/// Names of the end spheres of [`StepReport::impulses`], in their order.
pub const SPHERE_NAMES: [&str; dynamics::NC] = [
    "foot_lower",
    "foot_upper",
    "lower_leg_lower",
    "lower_leg_upper",
    "upper_leg_lower",
    "upper_leg_upper",
];

impl Hopper {
    /// The full model: segments (Table I), contact, time stepping, torque limit, state and
    /// control layouts, each with its meaning.
    pub fn describe(&self) -> Value {
        let cfg = self.config();
        let segs: Vec<_> = self
            .segments()
            .iter()
            .zip(["foot", "lower_leg", "upper_leg"])
            .map(|(s, name)| {
                json!({"name": name, "length_m": s.length, "radius_m": s.radius, "mass_kg": s.mass,
                       "inertia_kg_m2": s.inertia})
            })
            .collect();
        json!({
            "segments": segs,
            "total_mass_kg": self.total_mass(),
            "inertia_rule": "about each segment's centre; default m (3 r^2 + L^2) / 12 (solid cylinder of radius r, length L)",
            "mass_rule": "default density * pi r^2 (L + r), density 1000 kg/m^3 (reproduces Table I)",
            "friction": cfg.friction,
            "joint_limits": cfg.joint_limits,
            "sigma_m_per_s": cfg.sigma,
            "sigma_meaning": "standard deviation of Gaussian noise on the velocity-level complementarity rows \
                              of the stochastic LCP; with a soft contact on the rows' velocity gap/tau + damping v_n +/- mu v_t \
                              (a smoothing of about sigma * tau of gap), with impulse time stepping on gap/h + ... at \
                              sigma h / time_step per substep",
            "contact": "ground plane z = 0 against both end spheres of every capsule (6 candidates); Coulomb friction \
                        as the 2-D pyramid (exact cone); Gaussian-smoothed complementarity at the predicted end of each \
                        substep solved by Newton's method to 1e-12 m/s; with contact_time_constant tau > 0 a soft contact \
                        whose impulse over a substep h is h/tau of the one-step-tau impulse (spring m/tau^2, damper \
                        damping m/tau at a contact of effective mass m), else impulse time stepping",
            "contact_time_constant_s": cfg.contact_time_constant,
            "contact_damping": cfg.contact_damping,
            "time_step_s": cfg.time_step,
            "substeps": cfg.substeps,
            "gravity_m_per_s2": cfg.gravity,
            "integrator": cfg.integrator,
            "integrator_meaning": cfg.integrator.describe(),
            "torque_limit_n_m": cfg.torque_limit,
            "penetration_tolerance_m": PENETRATION_TOLERANCE,
            "state_layout": STATE_LAYOUT,
            "control_layout": CONTROL_LAYOUT,
            "reference_point": "the centre of the foot's lower end sphere; angles: rotation about +y, \
                                segment direction (sin phi, cos phi) in (x, z); all zero = standing straight up",
        })
    }

    /// What the step `x -> report.next` under the command `u` did ([`Hopper::step_report`]):
    /// the next state, the mechanical energy before and after (J), the work of the hinge
    /// torques (J), whether the ground took part, and the ground impulse on each end sphere
    /// (N s, normal and tangential, named by [`SPHERE_NAMES`]).
    pub fn report_json(&self, x: &Vector<NX>, u: &Vector<NU>, report: &StepReport) -> Value {
        let next = report.next;
        let impulses: Vec<_> = report
            .impulses
            .iter()
            .zip(SPHERE_NAMES)
            .map(|(c, name)| json!({"sphere": name, "normal": c.normal, "tangential": c.tangential}))
            .collect();
        json!({
            "next_state": next.iter().copied().collect::<Vec<f64>>(),
            "energy": self.energy(x),
            "next_energy": self.energy(&next),
            "torque_work": self.torque_work(x, u, &next),
            "in_contact": report.in_contact,
            "impulses": impulses,
        })
    }
}
