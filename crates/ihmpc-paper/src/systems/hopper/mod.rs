//! The planar hopper of paper §VII-B (Table I): a floating chain of three capsules (foot, lower
//! leg, upper leg) joined by two actuated hinges, with smoothed stochastic-LCP ground contact.
//!
//! # State layout (10-D) and control (2-D)
//! | index | symbol | meaning | unit |
//! |---|---|---|---|
//! | 0 | `x` | horizontal position of the centre of the foot's lower end sphere (`+x` forward) | m |
//! | 1 | `z` | height of that centre above the ground plane `z = 0` (`+z` up) | m |
//! | 2 | `theta0` | foot angle from the vertical, rotation about `+y` (positive tilts the foot's upper end towards `+x`) | rad |
//! | 3 | `theta1` | ankle hinge: lower-leg angle relative to the foot, same sign | rad |
//! | 4 | `theta2` | knee hinge: upper-leg angle relative to the lower leg, same sign | rad |
//! | 5..=9 | | time derivatives of 0..=4 | m/s, rad/s |
//!
//! Controls: `u0` torque on the ankle hinge, `u1` on the knee hinge (N m), each acting
//! positively on its relative angle and with the opposite reaction on the segment below.
//! With all angles zero the chain stands straight up; the upright chain resting on its foot
//! sphere has `z = 0.07`.
//!
//! # Time stepping
//! Semi-implicit Euler with velocity-level (impulse) contact, [`contact`]:
//! `v_free = v + h M^-1 (S u - C - G)`, `v+ = v_free + M^-1 J^T s`, `q+ = q + h v+`, repeated
//! `substeps` times with `h = time_step / substeps`.
//!
//! # Derivatives
//! [`Hopper::linearize`] is exact: the smooth parts (mass matrix, forces, contact Jacobians,
//! post-step velocity at fixed impulses) are differentiated with forward-mode dual numbers, the
//! Delassus diagonals in closed form, and the contact impulses through the converged
//! stationarity conditions by the implicit-function theorem, `ds/dp = -H^-1 dF/dp`.

// Index loops are the clearest form of the small dense linear algebra below.
#![allow(clippy::needless_range_loop)]

pub mod config;
pub mod conserving;
pub mod contact;
pub mod cost;
pub mod describe;
pub mod dual;
pub mod dynamics;
pub mod trajectory;

pub use config::{
    DEFAULT_TORQUE_LIMIT, HopperConfig, Integrator, JointLimits, PLANT_SUBSTEPS, Segment, SegmentSpec,
    TorqueLimit,
};
pub use cost::HopperCost;
pub use describe::SPHERE_NAMES;
pub use trajectory::Trajectory;

use conserving::{Chain, Phase};
use contact::{MAX_ROWS, Problem};
use dual::{Real, Tangent};
use dynamics::{NC, NQ, Params, SPHERES};
use ihmpc::error::Result;
use ihmpc::model::Const;
use ihmpc::model::{Dynamics, Linearization, Matrix, Vector};
use nalgebra::{SMatrix, SVector};
use serde::Serialize;

/// State dimension.
pub const NX: usize = 10;
/// Control dimension.
pub const NU: usize = 2;

/// Meaning of every state coordinate (for printing the model).
#[derive(Clone, Copy, Debug, Serialize)]
pub struct Coordinate {
    /// Index in the state vector.
    pub index: usize,
    /// Short name.
    pub name: &'static str,
    /// Unit.
    pub unit: &'static str,
    /// Meaning, reference point and sign convention.
    pub meaning: &'static str,
}

/// The state layout, index by index.
pub const STATE_LAYOUT: [Coordinate; NX] = [
    Coordinate {
        index: 0,
        name: "x",
        unit: "m",
        meaning: "horizontal position of the centre of the foot's lower end sphere; +x forward",
    },
    Coordinate {
        index: 1,
        name: "z",
        unit: "m",
        meaning: "height of the centre of the foot's lower end sphere above the ground plane z = 0; +z up",
    },
    Coordinate {
        index: 2,
        name: "theta0",
        unit: "rad",
        meaning: "absolute foot angle from the vertical, rotation about +y: positive tilts the foot's upper end towards +x",
    },
    Coordinate {
        index: 3,
        name: "theta1",
        unit: "rad",
        meaning: "ankle hinge: lower-leg angle relative to the foot, same sign convention",
    },
    Coordinate {
        index: 4,
        name: "theta2",
        unit: "rad",
        meaning: "knee hinge: upper-leg angle relative to the lower leg, same sign convention",
    },
    Coordinate {
        index: 5,
        name: "vx",
        unit: "m/s",
        meaning: "d x / dt",
    },
    Coordinate {
        index: 6,
        name: "vz",
        unit: "m/s",
        meaning: "d z / dt",
    },
    Coordinate {
        index: 7,
        name: "omega0",
        unit: "rad/s",
        meaning: "d theta0 / dt",
    },
    Coordinate {
        index: 8,
        name: "omega1",
        unit: "rad/s",
        meaning: "d theta1 / dt",
    },
    Coordinate {
        index: 9,
        name: "omega2",
        unit: "rad/s",
        meaning: "d theta2 / dt",
    },
];

/// Meaning of the two controls.
pub const CONTROL_LAYOUT: [Coordinate; NU] = [
    Coordinate {
        index: 0,
        name: "u_ankle",
        unit: "N m",
        meaning: "torque on the ankle hinge (theta1), reaction on the foot",
    },
    Coordinate {
        index: 1,
        name: "u_knee",
        unit: "N m",
        meaning: "torque on the knee hinge (theta2), reaction on the lower leg",
    },
];

/// The ground impulse on one contact candidate during one control step.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct ContactImpulse {
    /// Normal impulse (N s), never negative.
    pub normal: f64,
    /// Tangential (friction) impulse along `+x` (N s), `|tangential| <= mu normal`.
    pub tangential: f64,
}

/// A step with its contact impulses, summed over substeps (one per end sphere, in the order of
/// [`dynamics::SPHERES`]: foot lower, foot upper, lower-leg lower, lower-leg upper, upper-leg
/// lower, upper-leg upper).
#[derive(Clone, Copy, Debug)]
pub struct StepReport {
    /// The next state.
    pub next: Vector<NX>,
    /// Ground impulses.
    pub impulses: [ContactImpulse; NC],
    /// Largest contact-solver residual over the substeps (m/s).
    pub residual: f64,
    /// Newton iterations summed over substeps.
    pub iterations: usize,
    /// Whether any contact row took part in the step (a sphere within the contact's reach in
    /// some substep); `false`: only gravity and the hinge torques acted.
    pub in_contact: bool,
}

/// States more than this far inside the ground (m) are refused by [`Hopper::check_state`]:
/// deeper than the soft contact compresses under hard landings (1-2 cm), and than the
/// smoothing; a state further in would be pushed out by a contact that stored energy it never
/// received.
pub const PENETRATION_TOLERANCE: f64 = 0.02;

/// What one step did to the quantities physics conserves ([`Hopper::audit_step`]).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct StepAudit {
    /// Whether a contact row took part ([`StepReport::in_contact`]); otherwise only gravity
    /// acts on the centre of mass.
    pub in_contact: bool,
    /// `|v_com(next) - v_com(x) - (0, -g h)|` (m/s): zero for ballistic motion.
    pub ballistic_deviation: f64,
    /// The work of the hinge torques over the step (J, [`Hopper::torque_work`]).
    pub work: f64,
}

/// The planar three-capsule hopper, a [`Dynamics<Const<10>, Const<2>>`].
#[derive(Clone, Debug)]
pub struct Hopper {
    config: HopperConfig,
    segments: [Segment; 3],
    params: Params,
    chain: Chain,
    h: f64,
    /// The contact smoothing of one substep: `sigma h / time_step` (m/s).
    sigma: f64,
    contact: bool,
}

/// The two edge rows `J_n +/- mu J_t` of one sphere's friction cone and their velocities
/// `b = gap / tau + beta J_n qdot +/- mu J_t qdot` (the free row velocities of the contact
/// solve; `tau` the substep and `beta = 0` for impulse time stepping).
fn edge_rows<D: Real>(
    row: &conserving::SphereRow<D>,
    qdot: &[D; NQ],
    mu: f64,
    tau: f64,
    beta: f64,
) -> ([[D; NQ]; 2], [D; 2]) {
    let (mut vn, mut vt) = (D::zero(), D::zero());
    for i in 0..NQ {
        vn += row.jn[i] * qdot[i];
        vt += row.jt[i] * qdot[i];
    }
    let edge = |sgn: f64| -> ([D; NQ], D) {
        (
            std::array::from_fn(|i| row.jn[i] + row.jt[i] * (sgn * mu)),
            row.gap / tau + vn * beta + vt * (sgn * mu),
        )
    };
    let (plus, minus) = (edge(1.0), edge(-1.0));
    ([plus.0, minus.0], [plus.1, minus.1])
}

/// What the substeps of one control step did at the contacts.
#[derive(Clone, Copy, Debug, Default)]
struct ContactLog {
    impulses: [ContactImpulse; NC],
    residual: f64,
    iterations: usize,
    in_contact: bool,
}

/// One substep's active rows and their Jacobians.
struct Rows {
    m: usize,
    /// (candidate index, +1/-1 edge sign) per row.
    id: [(usize, f64); MAX_ROWS],
    j: [[f64; NQ]; MAX_ROWS],
}

struct Substep {
    next_q: [f64; NQ],
    next_v: [f64; NQ],
    rows: Rows,
    sol: Option<contact::Solution>,
}

fn to_arr<const N: usize>(v: &Vector<NX>, off: usize) -> [f64; N] {
    std::array::from_fn(|i| v[off + i])
}

impl Hopper {
    /// Build the model from a validated configuration.
    pub fn new(config: HopperConfig) -> Result<Self> {
        let segments = config.resolved_segments()?;
        let params = Params::new(&segments, config.gravity, config.joint_limits);
        let h = config.time_step / config.substeps as f64;
        let chain = Chain::new(&params);
        // A soft contact smooths its row velocities by sigma whatever the step; impulse time
        // stepping keeps sigma / (g h) of the control step.
        let sigma = if config.soft_contact() {
            config.sigma
        } else {
            config.sigma / config.substeps as f64
        };
        Ok(Hopper {
            config,
            segments,
            params,
            chain,
            h,
            sigma,
            contact: true,
        })
    }

    /// The paper's hopper (Table I, mu = 1, sigma = 1 m/s, 20 ms control step) on the default
    /// physics: the conserving integrator in [`PLANT_SUBSTEPS`] substeps, hinge torques limited
    /// to [`DEFAULT_TORQUE_LIMIT`].
    pub fn paper() -> Self {
        // The default configuration is valid by construction.
        Self::new(HopperConfig::default()).unwrap_or_else(|e| unreachable!("default hopper config: {e}"))
    }

    /// The same model with the ground removed (ballistic flight), for tests and `--no-contact`.
    pub fn without_contact(mut self) -> Self {
        self.contact = false;
        self
    }

    /// Whether ground contact is simulated.
    pub fn has_contact(&self) -> bool {
        self.contact
    }

    /// The configuration the model was built from.
    pub fn config(&self) -> &HopperConfig {
        &self.config
    }

    /// The resolved segments (foot, lower leg, upper leg).
    pub fn segments(&self) -> &[Segment; 3] {
        &self.segments
    }

    /// Control time step (s).
    pub fn time_step(&self) -> f64 {
        self.config.time_step
    }

    /// Total mass (kg).
    pub fn total_mass(&self) -> f64 {
        self.params.mass.iter().sum()
    }

    /// Chain points `p0` (foot's lower end) to `p3` (top end) as `(x, z)`, the capsules'
    /// end-sphere centres, for drawing.
    pub fn points(&self, x: &Vector<NX>) -> [[f64; 2]; 4] {
        dynamics::kinematics(&self.params, &to_arr::<NQ>(x, 0)).point
    }

    /// Centre-of-mass position `(x, z)` and velocity `(vx, vz)`.
    pub fn com(&self, x: &Vector<NX>) -> ([f64; 2], [f64; 2]) {
        let (p, v) = self.com_generic(&to_arr::<NQ>(x, 0), &to_arr::<NQ>(x, NQ));
        (p, v)
    }

    /// Centre of mass and its velocity, generic over the scalar.
    pub fn com_generic<D: Real>(&self, q: &[D; NQ], v: &[D; NQ]) -> ([D; 2], [D; 2]) {
        let kin = dynamics::kinematics(&self.params, q);
        let mt = self.total_mass();
        let mut p = [D::zero(); 2];
        let mut vel = [D::zero(); 2];
        for k in 0..3 {
            let w = self.params.mass[k] / mt;
            for a in 0..2 {
                p[a] += kin.centre[k][a] * w;
                let mut s = D::zero();
                for j in 0..NQ {
                    s += kin.jc[k][a][j] * v[j];
                }
                vel[a] += s * w;
            }
        }
        (p, vel)
    }

    /// Centre-of-mass position and velocity with their Jacobians w.r.t. the state:
    /// rows `(x_com, z_com, vx_com, vz_com)`.
    pub fn com_jacobian(&self, x: &Vector<NX>) -> (Vector<4>, Matrix<4, NX>) {
        type D = Tangent<NX>;
        let xd: [D; NX] = std::array::from_fn(|i| D::variable(x[i], i));
        let q: [D; NQ] = std::array::from_fn(|i| xd[i]);
        let v: [D; NQ] = std::array::from_fn(|i| xd[NQ + i]);
        let (p, vel) = self.com_generic(&q, &v);
        let out = [p[0], p[1], vel[0], vel[1]];
        let mut val = Vector::<4>::zeros();
        let mut jac = Matrix::<4, NX>::zeros();
        for (r, o) in out.iter().enumerate() {
            val[r] = o.re;
            for (c, g) in o.eps.iter().enumerate() {
                jac[(r, c)] = *g;
            }
        }
        (val, jac)
    }

    /// Total mechanical energy `1/2 v^T M v + sum m_k g z_k` plus the potential of the soft
    /// hinge limits, if any (J).
    pub fn energy(&self, x: &Vector<NX>) -> f64 {
        let q = to_arr::<NQ>(x, 0);
        let v = to_arr::<NQ>(x, NQ);
        let t = dynamics::terms(&self.params, &q, &v, &[0.0, 0.0]);
        let mut ke = 0.0;
        for i in 0..NQ {
            for j in 0..NQ {
                ke += 0.5 * v[i] * t.mass[i][j] * v[j];
            }
        }
        let pe: f64 = (0..3)
            .map(|k| self.params.mass[k] * self.params.gravity * t.kin.centre[k][1])
            .sum();
        let limit = self
            .params
            .limits
            .map_or(0.0, |l| dynamics::limit_torques(&l, &q, &v).1);
        ke + pe + limit
    }

    /// Height of the lowest capsule surface point above the ground (m); negative when
    /// penetrating.
    pub fn clearance(&self, x: &Vector<NX>) -> f64 {
        let pts = self.points(x);
        SPHERES
            .iter()
            .map(|&(pt, seg)| pts[pt][1] - self.params.radius[seg])
            .fold(f64::INFINITY, f64::min)
    }

    fn euler_substep(&self, q: &[f64; NQ], v: &[f64; NQ], u: &[f64; 2]) -> Substep {
        let h = self.h;
        let p = &self.params;
        let t = dynamics::terms(p, q, v, u);
        let l = dynamics::cholesky(&t.mass);
        let acc = dynamics::cholesky_solve(&l, &t.tau);
        let vfree: [f64; NQ] = std::array::from_fn(|i| v[i] + h * acc[i]);
        let mut rows = Rows {
            m: 0,
            id: [(0, 0.0); MAX_ROWS],
            j: [[0.0; NQ]; MAX_ROWS],
        };
        if !self.contact {
            return Substep {
                next_q: std::array::from_fn(|i| q[i] + h * vfree[i]),
                next_v: vfree,
                rows,
                sol: None,
            };
        }
        let mu = self.config.friction;
        let sigma = self.sigma;
        let mut cand_j = [[0.0; NQ]; MAX_ROWS];
        let mut cand_b = [0.0; MAX_ROWS];
        for k in 0..NC {
            let row = dynamics::contact_row(p, &t.kin, k);
            for (e, sgn) in [1.0, -1.0].into_iter().enumerate() {
                let r = 2 * k + e;
                let mut b = row.gap / h;
                for i in 0..NQ {
                    cand_j[r][i] = row.jn[i] + sgn * mu * row.jt[i];
                    b += cand_j[r][i] * vfree[i];
                }
                cand_b[r] = b;
            }
        }
        let mut active = [false; MAX_ROWS];
        for k in 0..NC {
            let on = cand_b[2 * k].min(cand_b[2 * k + 1]) < contact::CUTOFF * sigma;
            active[2 * k] = on;
            active[2 * k + 1] = on;
        }
        loop {
            rows.m = 0;
            for r in 0..MAX_ROWS {
                if active[r] {
                    rows.id[rows.m] = (r / 2, if r % 2 == 0 { 1.0 } else { -1.0 });
                    rows.j[rows.m] = cand_j[r];
                    rows.m += 1;
                }
            }
            if rows.m == 0 {
                return Substep {
                    next_q: std::array::from_fn(|i| q[i] + h * vfree[i]),
                    next_v: vfree,
                    rows,
                    sol: None,
                };
            }
            let m = rows.m;
            // z_e = L^-1 J_e^T, so that A = Z^T Z and M^-1 J^T s = L^-T Z s.
            let mut z = [[0.0; NQ]; MAX_ROWS];
            for e in 0..m {
                z[e] = dynamics::forward_solve(&l, &rows.j[e]);
            }
            let mut prob = Problem {
                m,
                a: SMatrix::identity(),
                b: SVector::zeros(),
                c: SVector::zeros(),
                sigma,
                kappa: 1.0,
            };
            for e in 0..m {
                for f in e..m {
                    let mut a = 0.0;
                    for i in 0..NQ {
                        a += z[e][i] * z[f][i];
                    }
                    prob.a[(e, f)] = a;
                    prob.a[(f, e)] = a;
                }
                let (k, sgn) = rows.id[e];
                prob.b[e] = cand_b[2 * k + usize::from(sgn < 0.0)];
            }
            // Rows come in pairs (+, -) of the same contact.
            for e in (0..m).step_by(2) {
                let c = 0.5 * (prob.a[(e, e)] + prob.a[(e + 1, e + 1)]);
                prob.c[e] = c;
                prob.c[e + 1] = c;
            }
            let sol = prob.solve();
            let mut zs = [0.0; NQ];
            for e in 0..m {
                for i in 0..NQ {
                    zs[i] += z[e][i] * sol.s[e];
                }
            }
            let dv = dynamics::backward_solve(&l, &zs);
            let vn: [f64; NQ] = std::array::from_fn(|i| vfree[i] + dv[i]);
            // Rows left out must stay far from contact after the step.
            let mut grew = false;
            for r in 0..MAX_ROWS {
                if !active[r] {
                    let w = cand_b[r] + (0..NQ).map(|i| cand_j[r][i] * (vn[i] - vfree[i])).sum::<f64>();
                    if w < contact::CUTOFF * sigma {
                        active[r] = true;
                        active[r ^ 1] = true;
                        grew = true;
                    }
                }
            }
            if grew {
                continue;
            }
            return Substep {
                next_q: std::array::from_fn(|i| q[i] + h * vn[i]),
                next_v: vn,
                rows,
                sol: Some(sol),
            };
        }
    }

    /// How far the state `x` is inside the ground: `Ok` when no capsule is more than
    /// [`PENETRATION_TOLERANCE`] below the ground plane and every coordinate is finite, otherwise
    /// an error naming `field` (a state deep in the ground is not a physical state: the contact
    /// would push it out with a velocity of the depth over the step).
    pub fn check_state(&self, x: &Vector<NX>, field: &str) -> Result<()> {
        if let Some(i) = x.iter().position(|v| !v.is_finite()) {
            return Err(ihmpc::error::Error::invalid(
                format!("{field}[{i}]"),
                format!("must be finite, got {}", x[i]),
            ));
        }
        let c = self.clearance(x);
        if c < -PENETRATION_TOLERANCE {
            return Err(ihmpc::error::Error::invalid(
                field,
                format!(
                    "a capsule is {:.4} m inside the ground (more than the tolerance of {PENETRATION_TOLERANCE} m); lift the state so that its lowest point is at or above z = 0",
                    -c
                ),
            ));
        }
        Ok(())
    }

    /// The physics audit of one step `x -> next` under the command `u` ([`StepAudit`]).
    pub fn audit_step(&self, x: &Vector<NX>, u: &Vector<NU>, next: &Vector<NX>) -> StepAudit {
        let (_, v0) = self.com(x);
        let (_, v1) = self.com(next);
        let g = self.config.gravity * self.config.time_step;
        StepAudit {
            in_contact: self.step_report(x, u).in_contact,
            ballistic_deviation: (v1[0] - v0[0]).hypot(v1[1] - v0[1] + g),
            work: self.torque_work(x, u, next),
        }
    }

    /// The work of the applied hinge torques over the step `x -> next`,
    /// `u . (theta(next) - theta(x))` over the two hinges (J; exact for torques held over the
    /// step).
    pub fn torque_work(&self, x: &Vector<NX>, u: &Vector<NU>, next: &Vector<NX>) -> f64 {
        let ua = self.applied_torques(u);
        ua[0] * (next[3] - x[3]) + ua[1] * (next[4] - x[4])
    }

    /// The hinge torques the model applies for the command `u`: `u` clamped to the torque
    /// limit ([`HopperConfig::torque_limit`]).
    pub fn applied_torques(&self, u: &Vector<NU>) -> Vector<NU> {
        match self.config.torque_limit.value() {
            Some(t) => u.map(|v| v.clamp(-t, t)),
            None => *u,
        }
    }

    /// One control step with the contact impulses it applied.
    pub fn step_report(&self, x: &Vector<NX>, u: &Vector<NU>) -> StepReport {
        let u = self.applied_torques(u);
        match self.config.integrator {
            Integrator::Euler => self.euler_step_report(x, &u),
            Integrator::Conserving => {
                let mut log = ContactLog::default();
                let next = self.conserving_step(&to_arr::<NX>(x, 0), &[u[0], u[1]], &mut log);
                StepReport {
                    next: Vector::<NX>::from(next),
                    impulses: log.impulses,
                    residual: log.residual,
                    iterations: log.iterations,
                    in_contact: log.in_contact,
                }
            }
        }
    }

    /// One control step of the conserving integrator ([`conserving`]) from the state `x` of
    /// the documented layout, generic over the scalar (its derivatives are those of the step).
    fn conserving_step<D: Real>(&self, x: &[D; NX], u: &[D; 2], log: &mut ContactLog) -> [D; NX] {
        let mut y = self.chain.to_phase(x);
        for _ in 0..self.config.substeps {
            y = self.conserving_substep(&y, u, log);
        }
        self.chain.from_phase(&y)
    }

    /// One substep of the conserving integrator: the flight prediction, then the contact
    /// impulses at the predicted configuration ([`conserving`], steps 1-3). For dual numbers
    /// the impulses are differentiated through their stationarity conditions (implicit-function
    /// theorem, `ds = -H^-1 dF`).
    fn conserving_substep<D: Real>(&self, y: &Phase<D>, u: &[D; 2], log: &mut ContactLog) -> Phase<D> {
        let h = self.h;
        let chain = &self.chain;
        let conserving::Drift { y: yf, chol, qdot } = chain.kick_drift(y, u, h);
        if !self.contact {
            return yf;
        }
        let mu = self.config.friction;
        let sigma = self.sigma;
        let zero = D::zero();
        let (tau, beta) = if self.config.soft_contact() {
            (
                self.config.contact_time_constant.max(h),
                self.config.contact_damping,
            )
        } else {
            (h, 0.0)
        };
        // Candidate rows: both edges of every sphere's friction cone at the predicted end, on
        // the real parts first, to find the spheres near the ground.
        let yr: Phase<f64> = yf.map(|d| d.re());
        let qr = qdot.map(|d| d.re());
        let absr = chain.absolute(&[yr[2], yr[3], yr[4]]);
        let mut cand_jr = [[0.0; NQ]; MAX_ROWS];
        let mut cand_br = [0.0; MAX_ROWS];
        for k in 0..NC {
            let (j, b) = edge_rows(&chain.sphere(&yr, &absr, k), &qr, mu, tau, beta);
            cand_jr[2 * k..2 * k + 2].copy_from_slice(&j);
            cand_br[2 * k..2 * k + 2].copy_from_slice(&b);
        }
        let mut active = [false; MAX_ROWS];
        for k in 0..NC {
            let on = cand_br[2 * k].min(cand_br[2 * k + 1]) < contact::CUTOFF * sigma;
            active[2 * k] = on;
            active[2 * k + 1] = on;
        }
        if !active.contains(&true) {
            return yf;
        }
        // The rows as functions of (x, u), for the spheres in the solve.
        let abs = D::TANGENT.then(|| chain.absolute(&[yf[2], yf[3], yf[4]]));
        let mut cand_j = [[zero; NQ]; MAX_ROWS];
        let mut cand_b = [zero; MAX_ROWS];
        let mut have = [false; NC];
        let inv_mass = 1.0 / chain.mass;
        loop {
            for k in 0..NC {
                if active[2 * k] && !have[k] {
                    have[k] = true;
                    let (j, b) = match &abs {
                        Some(abs) => edge_rows(&chain.sphere(&yf, abs, k), &qdot, mu, tau, beta),
                        None => (
                            [0, 1].map(|e| cand_jr[2 * k + e].map(D::from)),
                            [0, 1].map(|e| D::from(cand_br[2 * k + e])),
                        ),
                    };
                    cand_j[2 * k..2 * k + 2].copy_from_slice(&j);
                    cand_b[2 * k..2 * k + 2].copy_from_slice(&b);
                }
            }
            let mut id = [0usize; MAX_ROWS];
            let mut m = 0;
            for r in 0..MAX_ROWS {
                if active[r] {
                    id[m] = r;
                    m += 1;
                }
            }
            // y_e = M^-1 J_e^T and the Delassus matrix A = J M^-1 J^T.
            let mut ys = [[zero; NQ]; MAX_ROWS];
            for e in 0..m {
                let j = &cand_j[id[e]];
                let w = chain.angle_rates(&chol, &[j[2], j[3], j[4]]);
                ys[e] = [j[0] * inv_mass, j[1] * inv_mass, w[0], w[1], w[2]];
            }
            // The Delassus matrix A = J M^-1 J^T on the real parts.
            let mut prob = Problem {
                m,
                a: SMatrix::identity(),
                b: SVector::zeros(),
                c: SVector::zeros(),
                sigma,
                kappa: tau / h,
            };
            for e in 0..m {
                for f in e..m {
                    let v: f64 = (0..NQ).map(|i| cand_j[id[e]][i].re() * ys[f][i].re()).sum();
                    prob.a[(e, f)] = v;
                    prob.a[(f, e)] = v;
                }
                prob.b[e] = cand_b[id[e]].re();
            }
            // Rows come in pairs (+, -) of the same sphere.
            for e in (0..m).step_by(2) {
                let c = 0.5 * (prob.a[(e, e)] + prob.a[(e + 1, e + 1)]);
                prob.c[e] = c;
                prob.c[e + 1] = c;
            }
            let sol = prob.solve();
            let mut s = [zero; MAX_ROWS];
            for e in 0..m {
                s[e] = D::from(sol.s[e]);
            }
            if D::TANGENT {
                // The stationarity conditions F_e = (A s)_e + b_e + (eps a_e - c_e) s_e +
                // S^-1(kappa c_e s_e) at the solution, with the data as functions of (x, u):
                // (A s)_e = J_e . (M^-1 J^T s), and the tangent of S^-1(kappa c_e s_e) in c_e is
                // kappa s_e / Phi_e.
                let mut ms = [zero; NQ];
                for f in 0..m {
                    for i in 0..NQ {
                        ms[i] += ys[f][i] * sol.s[f];
                    }
                }
                let dot = |j: &[D; NQ], v: &[D; NQ]| (0..NQ).fold(zero, |acc, i| acc + j[i] * v[i]);
                let diag: [D; MAX_ROWS] =
                    std::array::from_fn(|e| if e < m { dot(&cand_j[id[e]], &ys[e]) } else { zero });
                let mut g = [zero; MAX_ROWS];
                for e in 0..m {
                    let c = (diag[e] + diag[e ^ 1]) * 0.5;
                    let se = sol.s[e];
                    let f =
                        cand_b[id[e]] + dot(&cand_j[id[e]], &ms) + diag[e] * (contact::REGULARISATION * se)
                            - c * se
                            + (c - prob.c[e]) * (prob.kappa * se / sol.cdf[e].max(1e-300));
                    g[e] = f - f.re();
                }
                let mut lk = SMatrix::<f64, MAX_ROWS, MAX_ROWS>::zeros();
                let mut w = SVector::<f64, MAX_ROWS>::zeros();
                if prob.factor_scaled_hessian(&sol.cdf, &mut lk, &mut w) {
                    for e in 0..m {
                        g[e] *= w[e];
                    }
                    contact::solve_leading(&lk, m, &mut g[..m]);
                    for e in 0..m {
                        s[e] -= g[e] * w[e];
                    }
                }
            }
            let mut dp = [zero; NQ];
            let mut dqdot = [zero; NQ];
            for e in 0..m {
                for i in 0..NQ {
                    dp[i] += cand_j[id[e]][i] * s[e];
                    dqdot[i] += ys[e][i] * s[e];
                }
            }
            // Rows left out must stay far from contact after the step.
            let mut grew = false;
            for r in 0..MAX_ROWS {
                if !active[r] {
                    let w = cand_br[r] + (0..NQ).map(|i| cand_jr[r][i] * dqdot[i].re()).sum::<f64>();
                    if w < contact::CUTOFF * sigma {
                        active[r] = true;
                        active[r ^ 1] = true;
                        grew = true;
                    }
                }
            }
            if grew {
                continue;
            }
            log.residual = log.residual.max(sol.residual);
            log.iterations += sol.iterations;
            log.in_contact = true;
            for e in 0..m {
                let r = id[e];
                let sgn = if r % 2 == 0 { 1.0 } else { -1.0 };
                log.impulses[r / 2].normal += sol.s[e];
                log.impulses[r / 2].tangential += sgn * mu * sol.s[e];
            }
            let mut out = yf;
            for i in 0..NQ {
                out[i] += dqdot[i] * h;
                out[NQ + i] += dp[i];
            }
            return out;
        }
    }

    /// One control step of the semi-implicit Euler integrator with its contact impulses.
    fn euler_step_report(&self, x: &Vector<NX>, u: &Vector<NU>) -> StepReport {
        let mut q = to_arr::<NQ>(x, 0);
        let mut v = to_arr::<NQ>(x, NQ);
        let uu = [u[0], u[1]];
        let mut impulses = [ContactImpulse::default(); NC];
        let mut residual: f64 = 0.0;
        let mut iterations = 0;
        let mut in_contact = false;
        for _ in 0..self.config.substeps {
            let st = self.euler_substep(&q, &v, &uu);
            if let Some(sol) = &st.sol {
                in_contact = true;
                residual = residual.max(sol.residual);
                iterations += sol.iterations;
                for e in 0..st.rows.m {
                    let (k, sgn) = st.rows.id[e];
                    impulses[k].normal += sol.s[e];
                    impulses[k].tangential += sgn * self.config.friction * sol.s[e];
                }
            }
            q = st.next_q;
            v = st.next_v;
        }
        let mut next = Vector::<NX>::zeros();
        for i in 0..NQ {
            next[i] = q[i];
            next[NQ + i] = v[i];
        }
        StepReport {
            next,
            impulses,
            residual,
            iterations,
            in_contact,
        }
    }

    /// Jacobian of one substep w.r.t. `(q, v, u)` (10 x 12), by dual numbers through the smooth
    /// parts and the implicit-function theorem through the contact solve.
    fn euler_substep_jacobian(
        &self,
        q: &[f64; NQ],
        v: &[f64; NQ],
        u: &[f64; 2],
        st: &Substep,
    ) -> SMatrix<f64, NX, 12> {
        type D = Tangent<12>;
        let h = self.h;
        let p = &self.params;
        let var = D::variable;
        let qd: [D; NQ] = std::array::from_fn(|i| var(q[i], i));
        let vd: [D; NQ] = std::array::from_fn(|i| var(v[i], NQ + i));
        let ud: [D; 2] = std::array::from_fn(|i| var(u[i], 2 * NQ + i));
        let t = dynamics::terms(p, &qd, &vd, &ud);
        let l = dynamics::cholesky(&t.mass);
        type E = SVector<f64, 12>;
        let eps_of = |d: &D| -> E { E::from(d.eps) };
        let mut jac = SMatrix::<f64, NX, 12>::zeros();
        // Generalised impulse h tau + J^T s at fixed s, solved once: v+ = v + M^-1 (h tau + J^T s).
        let mut rhs: [D; NQ] = std::array::from_fn(|i| t.tau[i] * h);
        let m = st.sol.as_ref().map_or(0, |_| st.rows.m);
        let mu = self.config.friction;
        let mut jrows = [[D::from(0.0); NQ]; MAX_ROWS];
        let mut gaps = [D::from(0.0); MAX_ROWS];
        if let Some(sol) = &st.sol {
            let mut rows_cache: [Option<dynamics::ContactRow<D>>; NC] = [None; NC];
            for e in 0..m {
                let (k, sgn) = st.rows.id[e];
                let row = *rows_cache[k].get_or_insert_with(|| dynamics::contact_row(p, &t.kin, k));
                gaps[e] = row.gap;
                for i in 0..NQ {
                    jrows[e][i] = row.jn[i] + row.jt[i] * (sgn * mu);
                    rhs[i] += jrows[e][i] * sol.s[e];
                }
            }
        }
        let dv = dynamics::cholesky_solve(&l, &rhs);
        let vn: [D; NQ] = std::array::from_fn(|i| vd[i] + dv[i]);
        let mut vjac = SMatrix::<f64, NQ, 12>::zeros();
        for i in 0..NQ {
            vjac.set_row(i, &eps_of(&vn[i]).transpose());
        }
        if let Some(sol) = &st.sol {
            let sigma = self.sigma;
            // Real parts: Y = M^-1 J^T and the Delassus matrix.
            let lr: [[f64; NQ]; NQ] = std::array::from_fn(|i| std::array::from_fn(|j| l[i][j].re));
            let mut y = [[0.0; NQ]; MAX_ROWS];
            let mut jr = [[0.0; NQ]; MAX_ROWS];
            for e in 0..m {
                jr[e] = std::array::from_fn(|i| jrows[e][i].re);
                y[e] = dynamics::cholesky_solve(&lr, &jr[e]);
            }
            let mut prob = Problem {
                m,
                a: SMatrix::identity(),
                b: SVector::zeros(),
                c: SVector::zeros(),
                sigma,
                kappa: 1.0,
            };
            for e in 0..m {
                for f in e..m {
                    let a: f64 = (0..NQ).map(|i| jr[e][i] * y[f][i]).sum();
                    prob.a[(e, f)] = a;
                    prob.a[(f, e)] = a;
                }
            }
            // d a_e = 2 y_e . dJ_e - y_e^T dM y_e.
            let dm: [[E; NQ]; NQ] = std::array::from_fn(|i| std::array::from_fn(|j| eps_of(&t.mass[i][j])));
            let mut da = [E::zeros(); MAX_ROWS];
            for e in 0..m {
                let mut g = E::zeros();
                for i in 0..NQ {
                    g.axpy(2.0 * y[e][i], &eps_of(&jrows[e][i]), 1.0);
                    for j in 0..NQ {
                        g.axpy(-y[e][i] * y[e][j], &dm[i][j], 1.0);
                    }
                }
                da[e] = g;
            }
            // F_e = J_e . v+ + gap_e / h + (eps a_e - c_e) s_e + S^-1(c_e s_e) at fixed s.
            let vr: [f64; NQ] = std::array::from_fn(|i| vn[i].re);
            let mut fp = SMatrix::<f64, MAX_ROWS, 12>::zeros();
            for e in 0..m {
                let pair = e ^ 1;
                prob.c[e] = 0.5 * (prob.a[(e, e)] + prob.a[(pair, pair)]);
                let dc = (da[e] + da[pair]) * 0.5;
                let se = sol.s[e];
                let mut g = eps_of(&gaps[e]) / h;
                for i in 0..NQ {
                    g.axpy(vr[i], &eps_of(&jrows[e][i]), 1.0);
                    g += vjac.row(i).transpose() * jr[e][i];
                }
                g.axpy(contact::REGULARISATION * se, &da[e], 1.0);
                g.axpy(se * (1.0 / sol.cdf[e].max(1e-300) - 1.0), &dc, 1.0);
                fp.set_row(e, &g.transpose());
            }
            // ds/dp = -W K^-1 W dF/dp.
            let mut lk = SMatrix::<f64, MAX_ROWS, MAX_ROWS>::zeros();
            let mut w = SVector::<f64, MAX_ROWS>::zeros();
            if prob.factor_scaled_hessian(&sol.cdf, &mut lk, &mut w) {
                for c in 0..12 {
                    let mut col = SVector::<f64, MAX_ROWS>::zeros();
                    for e in 0..m {
                        col[e] = w[e] * fp[(e, c)];
                    }
                    contact::solve_leading(&lk, m, col.as_mut_slice());
                    for e in 0..m {
                        let ds = -w[e] * col[e];
                        for i in 0..NQ {
                            vjac[(i, c)] += y[e][i] * ds;
                        }
                    }
                }
            }
        }
        for i in 0..NQ {
            jac.set_row(NQ + i, &vjac.row(i));
        }
        for i in 0..NQ {
            for c in 0..12 {
                jac[(i, c)] = h * jac[(NQ + i, c)];
            }
            jac[(i, i)] += 1.0;
        }
        jac
    }
}

impl Dynamics<Const<NX>, Const<NU>> for Hopper {
    fn step(&self, x: &Vector<NX>, u: &Vector<NU>) -> Vector<NX> {
        self.step_report(x, u).next
    }

    fn linearize(&self, x: &Vector<NX>, u: &Vector<NU>) -> Linearization<Const<NX>, Const<NU>> {
        // A clamped torque does not respond to its command.
        let limit = self.config.torque_limit.value().unwrap_or(f64::INFINITY);
        let free = [u[0].abs() <= limit, u[1].abs() <= limit];
        let ua = self.applied_torques(u);
        let mut lin = match self.config.integrator {
            Integrator::Euler => self.euler_linearize(x, &ua),
            Integrator::Conserving => {
                type D = Tangent<12>;
                let var = D::variable;
                let xd: [D; NX] = std::array::from_fn(|i| var(x[i], i));
                let ud: [D; 2] = std::array::from_fn(|i| var(ua[i], NX + i));
                let next = self.conserving_step(&xd, &ud, &mut ContactLog::default());
                // The real parts are the step (rounded differently from `step`'s reals, within
                // a few ulps).
                let mut lin = Linearization {
                    next: Vector::<NX>::from(next.map(|v| v.re)),
                    fx: Matrix::<NX, NX>::zeros(),
                    fu: Matrix::<NX, NU>::zeros(),
                };
                for (r, v) in next.iter().enumerate() {
                    let g = v.eps;
                    for c in 0..NX {
                        lin.fx[(r, c)] = g[c];
                    }
                    for c in 0..NU {
                        lin.fu[(r, c)] = g[NX + c];
                    }
                }
                lin
            }
        };
        for (c, f) in free.iter().enumerate() {
            if !f {
                lin.fu.column_mut(c).fill(0.0);
            }
        }
        lin
    }
}

impl Hopper {
    /// The semi-implicit Euler step with its Jacobians, chained over the substeps.
    fn euler_linearize(&self, x: &Vector<NX>, u: &Vector<NU>) -> Linearization<Const<NX>, Const<NU>> {
        let mut q = to_arr::<NQ>(x, 0);
        let mut v = to_arr::<NQ>(x, NQ);
        let uu = [u[0], u[1]];
        let mut fx = Matrix::<NX, NX>::identity();
        let mut fu = Matrix::<NX, NU>::zeros();
        for _ in 0..self.config.substeps {
            let st = self.euler_substep(&q, &v, &uu);
            let j = self.euler_substep_jacobian(&q, &v, &uu, &st);
            let jx: Matrix<NX, NX> = j.fixed_view::<NX, NX>(0, 0).into_owned();
            let ju: Matrix<NX, NU> = j.fixed_view::<NX, NU>(0, NX).into_owned();
            fx = jx * fx;
            fu = jx * fu + ju;
            q = st.next_q;
            v = st.next_v;
        }
        let mut next = Vector::<NX>::zeros();
        for i in 0..NQ {
            next[i] = q[i];
            next[NQ + i] = v[i];
        }
        Linearization { next, fx, fu }
    }
}
