//! The hopper's equations of motion in centre-of-mass coordinates, where flight conserves what
//! physics conserves, and the conserving integrator built on them.
//!
//! # Coordinates
//! `Q = (X, Z, theta0, theta1, theta2)`: the centre of mass `(X, Z)`, the foot's absolute
//! angle `theta0` and the two hinge angles (the same angles as the state layout). The
//! conjugate momenta `P = dT/dQdot` are the total linear momentum `(P_X, P_Z) = m (Xdot, Zdot)`,
//! the angular momentum about the centre of mass `P_theta0 = L` (rotating the whole body about
//! its centre of mass moves `theta0` alone), and the hinge momenta `P_theta1`, `P_theta2`.
//!
//! With `e(phi) = (sin phi, cos phi)` and the absolute angles `phi_j = theta0 + ... + theta_j`,
//! segment `k`'s centre is `r_k = (X, Z) + sum_j A_kj e(phi_j)` with constants `A`, so the
//! kinetic energy is
//!
//! ```text
//! T = |P_XZ|^2 / (2 m) + 1/2 omega^T M_phi omega,   M_phi[j][l] = B_jl cos(phi_j - phi_l) + I_j delta_jl,
//! ```
//!
//! `B = A^T diag(m) A`, `omega = dphi/dt`. `M_phi` depends on the hinge angles only, so in
//! Hamilton's equations `dP/dt = -dH/dQ + S u`:
//!
//! ```text
//! dP_X/dt = 0,   dP_Z/dt = -m g,   dL/dt = 0,
//! dP_theta_a/dt = sum_{j >= a} G_j + u_a + tau_limit,a   (a = 1, 2),
//! G_j = dT/dphi_j = -sum_l B_jl omega_j omega_l sin(phi_j - phi_l),
//! ```
//!
//! with no approximation: the linear momentum changes by `-m g h` per step and the angular
//! momentum about the centre of mass stays constant in flight whatever the torques, because
//! they are linear invariants of `(Q, P)` that the integrator updates exactly.
//!
//! # One substep of length `h`
//! 1. Flight prediction, symplectic Euler ([`Chain::kick_drift`]): the momenta kicked by `h`
//!    times the forces at the start configuration and the kicked velocities (implicit in the
//!    two hinge momenta, solved by Newton's method), `P_X`, `P_Z` and `L` advanced by their
//!    exact solutions (constant, `-m g h`, constant); then the configuration drifted by `h`
//!    with the kicked velocities. (Explicit momentum Euler drifts in energy about ten times
//!    more; the classical Runge-Kutta method with impulse contact does not hold a body at
//!    rest, docs/physics.md.)
//! 2. Contact at the predicted configuration `Q_f`: the stochastic LCP of [`super::contact`]
//!    with rows `J_e = J_n +/- mu J_t` at `Q_f`, Delassus matrix `A = J M(Q_f)^-1 J^T` and
//!    `b_e = gap(Q_f) / tau + beta J_n Qdot_f +/- mu J_t Qdot_f` (soft contact of time
//!    constant `tau` and damping `beta`; `tau = h`, `beta = 0` for impulse stepping, with
//!    `kappa = tau / h` in the rows' smoothing, [`super::contact::Problem::kappa`]): the gap is
//!    evaluated exactly where the step ends
//!    (not linearised over the step), and the row velocity is the one the contact point would
//!    have at the end of the step, as in Anitescu-Potra time stepping.
//! 3. The impulses `s` act on the momenta, `P+ = P_f + J^T s`, and move the configuration as
//!    the velocity they add would over the step, `Q+ = Q_f + h M(Q_f)^-1 J^T s`.
//!
//! The state written after a control step is `(q, dq/dt)` of the documented layout with the
//! velocities `M(Q+)^-1 P+`, so the momenta computed from the written state by the segments'
//! kinematics are the integrator's own.

use super::config::JointLimits;
use super::dual::Real;
use super::dynamics::{self, NC, NQ, Params, SPHERES};

/// Newton iterations of the implicit kick at most (it converges in 2-4).
const KICK_ITERATIONS: usize = 20;

/// Generalised coordinates and momenta `(Q, P)` (10 entries: `X, Z, theta0, theta1, theta2,
/// P_X, P_Z, L, P_theta1, P_theta2`).
pub type Phase<D> = [D; 2 * NQ];

/// The constants of the chain in centre-of-mass coordinates.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Chain {
    /// Total mass (kg).
    pub mass: f64,
    /// Gravity (m/s^2).
    pub gravity: f64,
    /// The centre of mass relative to the foot sphere: `sum_j abar_j e(phi_j)`.
    pub abar: [f64; 3],
    /// `B = A^T diag(m) A` of the kinetic energy.
    pub b: [[f64; 3]; 3],
    /// Segment inertias about their centres (kg m^2).
    pub inertia: [f64; 3],
    /// Chain point `p` (foot sphere 0 to top 3) relative to the centre of mass:
    /// `sum_j point[p][j] e(phi_j)`.
    pub point: [[f64; 3]; 4],
    /// Capsule radii (m).
    pub radius: [f64; 3],
    /// Soft hinge limits.
    pub limits: Option<JointLimits>,
}

/// `(sin, cos)` of the angle differences `phi_0 - phi_1 = -theta1`, `phi_1 - phi_2 = -theta2`,
/// `phi_0 - phi_2 = -(theta1 + theta2)`: all the mass matrix and the hinge forces need.
pub type Relative<D> = [(D, D); 3];

/// The smooth part of a substep ([`Chain::kick_drift`]).
#[derive(Clone, Copy, Debug)]
pub struct Drift<D> {
    /// The predicted phase: kicked momenta, drifted configuration.
    pub y: Phase<D>,
    /// The Cholesky factor of the angles' mass matrix at the start of the substep.
    pub chol: [[D; 3]; 3],
    /// The velocities of the drift, `M(Q)^-1 P_f`.
    pub qdot: [D; NQ],
}

/// Contact geometry of one sphere at one configuration.
#[derive(Clone, Copy, Debug)]
pub struct SphereRow<D> {
    /// Gap to the ground `z_centre - r` (m).
    pub gap: D,
    /// Normal velocity Jacobian w.r.t. `Qdot`.
    pub jn: [D; NQ],
    /// Tangential velocity Jacobian of the material point under the sphere w.r.t. `Qdot`.
    pub jt: [D; NQ],
}

impl Chain {
    /// The constants of the chain described by `p`.
    pub fn new(p: &Params) -> Self {
        let mass: f64 = p.mass.iter().sum();
        // Segment k's centre relative to the foot sphere: sum_j a[k][j] e(phi_j).
        let mut a = [[0.0; 3]; 3];
        for k in 0..3 {
            for j in 0..k {
                a[k][j] = p.length[j];
            }
            a[k][k] = 0.5 * p.length[k];
        }
        let abar: [f64; 3] = std::array::from_fn(|j| (0..3).map(|k| p.mass[k] * a[k][j]).sum::<f64>() / mass);
        let mut b = [[0.0; 3]; 3];
        for j in 0..3 {
            for l in 0..3 {
                b[j][l] = (0..3)
                    .map(|k| p.mass[k] * (a[k][j] - abar[j]) * (a[k][l] - abar[l]))
                    .sum();
            }
        }
        let point = std::array::from_fn(|pt| {
            std::array::from_fn(|j| if j < pt { p.length[j] } else { 0.0 } - abar[j])
        });
        Chain {
            mass,
            gravity: p.gravity,
            abar,
            b,
            inertia: p.inertia,
            point,
            radius: p.radius,
            limits: p.limits,
        }
    }

    /// `(sin, cos)` of the angle differences of the angles `theta` ([`Relative`]).
    pub fn relative<D: Real>(&self, theta: &[D; 3]) -> Relative<D> {
        let (s1, c1) = theta[1].sin_cos();
        let (s2, c2) = theta[2].sin_cos();
        let (s12, c12) = (theta[1] + theta[2]).sin_cos();
        [(-s1, c1), (-s2, c2), (-s12, c12)]
    }

    /// `(sin phi_j, cos phi_j)` of the absolute segment angles of the angles `theta`.
    pub fn absolute<D: Real>(&self, theta: &[D; 3]) -> [(D, D); 3] {
        let phi1 = theta[0] + theta[1];
        let phi2 = phi1 + theta[2];
        [theta[0].sin_cos(), phi1.sin_cos(), phi2.sin_cos()]
    }

    /// The mass matrix of the angles `(theta0, theta1, theta2)`, `M' = T^T M_phi T` with
    /// `T[j][a] = [a <= j]` (`omega = T thetadot`); it depends on the hinge angles only.
    pub fn angle_mass<D: Real>(&self, rel: &Relative<D>) -> [[D; 3]; 3] {
        let b = &self.b;
        let c01 = rel[0].1 * b[0][1];
        let c12 = rel[1].1 * b[1][2];
        let c02 = rel[2].1 * b[0][2];
        let d: [f64; 3] = std::array::from_fn(|j| b[j][j] + self.inertia[j]);
        let mphi = [
            [D::from(d[0]), c01, c02],
            [c01, D::from(d[1]), c12],
            [c02, c12, D::from(d[2])],
        ];
        // M'[a][c] = sum_{j >= a, l >= c} M_phi[j][l].
        let mut m = [[D::zero(); 3]; 3];
        for a in 0..3 {
            for c in a..3 {
                let mut s = D::zero();
                for j in a..3 {
                    for l in c..3 {
                        s += mphi[j][l];
                    }
                }
                m[a][c] = s;
                m[c][a] = s;
            }
        }
        m
    }

    /// `dT/dtheta_a` at fixed angular rates for the hinges `a = 1, 2`: `sum_{j >= a} G_j`.
    fn hinge_forces<D: Real>(&self, rel: &Relative<D>, thetadot: &[D; 3]) -> [D; 2] {
        let w0 = thetadot[0];
        let w1 = w0 + thetadot[1];
        let w2 = w1 + thetadot[2];
        let b = &self.b;
        // B_jl omega_j omega_l sin(phi_j - phi_l) for the three pairs j < l.
        let p01 = w0 * w1 * rel[0].0 * b[0][1];
        let p12 = w1 * w2 * rel[1].0 * b[1][2];
        let p02 = w0 * w2 * rel[2].0 * b[0][2];
        // G_1 = p01 - p12, G_2 = p12 + p02 (sin is odd).
        let g1 = p01 - p12;
        let g2 = p12 + p02;
        [g1 + g2, g2]
    }

    /// `thetadot = M'^-1 P_theta` from the Cholesky factor `l` of `M'`.
    pub fn angle_rates<D: Real>(&self, l: &[[D; 3]; 3], p: &[D; 3]) -> [D; 3] {
        dynamics::cholesky_solve(l, p)
    }

    /// Hamilton's equations `d(Q, P)/dt` at `y` with hinge torques `u` (the hinge-limit
    /// torques included).
    pub fn rate<D: Real>(&self, y: &Phase<D>, u: &[D; 2]) -> Phase<D> {
        let l = dynamics::cholesky(&self.angle_mass(&self.relative(&[y[2], y[3], y[4]])));
        let (thetadot, tau) = self.hinge_momentum_rates(y, &l, u);
        let z = D::zero();
        [
            y[5] / self.mass,
            y[6] / self.mass,
            thetadot[0],
            thetadot[1],
            thetadot[2],
            z,
            D::from(-self.mass * self.gravity),
            z,
            tau[0],
            tau[1],
        ]
    }

    /// The angle rates at `y` (Cholesky factor `l` of its angles' mass matrix) and
    /// `dP_theta_a/dt` of the two hinges: `dT/dtheta_a` plus the torques `u` and the hinge
    /// limits'.
    fn hinge_momentum_rates<D: Real>(&self, y: &Phase<D>, l: &[[D; 3]; 3], u: &[D; 2]) -> ([D; 3], [D; 2]) {
        let theta = [y[2], y[3], y[4]];
        let thetadot = self.angle_rates(l, &[y[7], y[8], y[9]]);
        let g = self.hinge_forces(&self.relative(&theta), &thetadot);
        let mut tau = [g[0] + u[0], g[1] + u[1]];
        if let Some(l) = &self.limits {
            let (lt, _) = self.limit_torques(l, &theta, &thetadot);
            tau[0] += lt[0];
            tau[1] += lt[1];
        }
        (thetadot, tau)
    }

    fn limit_torques<D: Real>(&self, l: &JointLimits, theta: &[D; 3], thetadot: &[D; 3]) -> ([D; 2], D) {
        let z = D::zero();
        dynamics::limit_torques(
            l,
            &[z, z, theta[0], theta[1], theta[2]],
            &[z, z, thetadot[0], thetadot[1], thetadot[2]],
        )
    }

    /// The smooth part of one substep of length `h`, symplectic Euler in momentum form: the
    /// momenta kicked by `h dP/dt` at the start configuration and the kicked momenta (implicit
    /// in the two hinge momenta, `Chain::kick`), with the linear invariants advanced by their
    /// exact solutions (`P_X` and `L` unchanged, `P_Z` by `-m g h`); then the configuration
    /// drifted by `h` with the kicked velocities `M(Q)^-1 P_f`.
    pub fn kick_drift<D: Real>(&self, y: &Phase<D>, u: &[D; 2], h: f64) -> Drift<D> {
        let theta = [y[2], y[3], y[4]];
        let rel = self.relative(&theta);
        let chol = dynamics::cholesky(&self.angle_mass(&rel));
        let p = self.kick(&theta, &rel, &chol, &[y[7], y[8], y[9]], u, h);
        let mut out = *y;
        out[6] = y[6] - self.mass * self.gravity * h;
        out[8] = p[0];
        out[9] = p[1];
        let w = self.angle_rates(&chol, &[out[7], out[8], out[9]]);
        let qdot = [out[5] / self.mass, out[6] / self.mass, w[0], w[1], w[2]];
        for i in 0..NQ {
            out[i] = y[i] + qdot[i] * h;
        }
        Drift { y: out, chol, qdot }
    }

    /// The hinge momenta after a kick of length `h` from the angle momenta `p0 = (L, P_1, P_2)`:
    /// the root of `r(p) = p - p0_hinges - h tau(theta, M'^-1 (L, p))` (`tau`: `dT/dtheta` of
    /// the hinges, the torques `u` and the hinge limits at the kicked velocities), by Newton's
    /// method on the reals from the explicit kick, with the analytic Jacobian
    /// [`Chain::kick_jacobian`]; for dual numbers, one Newton correction at the root gives its
    /// derivatives (implicit-function theorem).
    fn kick<D: Real>(
        &self,
        theta: &[D; 3],
        rel: &Relative<D>,
        chol: &[[D; 3]; 3],
        p0: &[D; 3],
        u: &[D; 2],
        h: f64,
    ) -> [D; 2] {
        let (th, rl, ch) = (
            theta.map(|v| v.re()),
            rel.map(|(a, b)| (a.re(), b.re())),
            chol.map(|r| r.map(|v| v.re())),
        );
        let (pr, ur) = (p0.map(|v| v.re()), u.map(|v| v.re()));
        let explicit = self.kick_residual(&th, &rl, &ch, &pr, &ur, &[pr[1], pr[2]], h);
        let mut p = [pr[1] - explicit[0], pr[2] - explicit[1]];
        let mut jac = [[1.0, 0.0], [0.0, 1.0]];
        for _ in 0..KICK_ITERATIONS {
            let r = self.kick_residual(&th, &rl, &ch, &pr, &ur, &p, h);
            jac = self.kick_jacobian(&th, &rl, &ch, &[pr[0], p[0], p[1]], h);
            let step = solve2(&jac, &r);
            p = [p[0] - step[0], p[1] - step[1]];
            if step[0].abs().max(step[1].abs()) <= 1e-14 * (1.0 + p[0].abs().max(p[1].abs())) {
                break;
            }
        }
        let mut out = [D::from(p[0]), D::from(p[1])];
        if D::TANGENT {
            let r = self.kick_residual(theta, rel, chol, p0, u, &out, h);
            let t = solve2(&jac, &[r[0] - r[0].re(), r[1] - r[1].re()]);
            out = [out[0] - t[0], out[1] - t[1]];
        }
        out
    }

    /// `dr/dp` of the kick's residual at the angle momenta `pa = (L, p)`:
    /// `I - h (dtau/dthetadot) M'^-1[:, 1..3]`, `tau` bilinear in the absolute rates
    /// `omega = T thetadot` (plus the hinge limits' damping).
    fn kick_jacobian(
        &self,
        theta: &[f64; 3],
        rel: &Relative<f64>,
        chol: &[[f64; 3]; 3],
        pa: &[f64; 3],
        h: f64,
    ) -> [[f64; 2]; 2] {
        let td = self.angle_rates(chol, pa);
        let w = [td[0], td[0] + td[1], td[0] + td[1] + td[2]];
        let b = &self.b;
        let (c01, c12, c02) = (b[0][1] * rel[0].0, b[1][2] * rel[1].0, b[0][2] * rel[2].0);
        // d(p01, p12, p02) / d omega.
        let d01 = [c01 * w[1], c01 * w[0], 0.0];
        let d12 = [0.0, c12 * w[2], c12 * w[1]];
        let d02 = [c02 * w[2], 0.0, c02 * w[0]];
        // tau_1 = p01 + p02, tau_2 = p12 + p02; d omega_j / d thetadot_a = [a <= j].
        let mut dtau = [[0.0; 3]; 2];
        for a in 0..3 {
            for j in a..3 {
                dtau[0][a] += d01[j] + d02[j];
                dtau[1][a] += d12[j] + d02[j];
            }
        }
        if let Some(l) = &self.limits {
            for (k, range) in [l.ankle, l.knee].into_iter().enumerate() {
                let q = theta[1 + k];
                let (_, _, act) = dynamics::overshoot(q, range[0], range[1], l.width);
                dtau[k][1 + k] -= l.damping * act;
            }
        }
        let cols = [
            self.angle_rates(chol, &[0.0, 1.0, 0.0]),
            self.angle_rates(chol, &[0.0, 0.0, 1.0]),
        ];
        let mut jac = [[0.0; 2]; 2];
        for r in 0..2 {
            for c in 0..2 {
                let d: f64 = (0..3).map(|a| dtau[r][a] * cols[c][a]).sum();
                jac[r][c] = f64::from(u8::from(r == c)) - h * d;
            }
        }
        jac
    }

    /// The kick's residual `r(p)` of [`Chain::kick`].
    #[allow(clippy::too_many_arguments)]
    fn kick_residual<E: Real>(
        &self,
        theta: &[E; 3],
        rel: &Relative<E>,
        chol: &[[E; 3]; 3],
        p0: &[E; 3],
        u: &[E; 2],
        p: &[E; 2],
        h: f64,
    ) -> [E; 2] {
        let thetadot = self.angle_rates(chol, &[p0[0], p[0], p[1]]);
        let g = self.hinge_forces(rel, &thetadot);
        let mut tau = [g[0] + u[0], g[1] + u[1]];
        if let Some(l) = &self.limits {
            let (lt, _) = self.limit_torques(l, theta, &thetadot);
            tau[0] += lt[0];
            tau[1] += lt[1];
        }
        [p[0] - p0[1] - tau[0] * h, p[1] - p0[2] - tau[1] * h]
    }

    /// The generalised velocities `Qdot = dH/dP` at `y`.
    pub fn velocities<D: Real>(&self, y: &Phase<D>) -> [D; NQ] {
        let l = dynamics::cholesky(&self.angle_mass(&self.relative(&[y[2], y[3], y[4]])));
        let w = self.angle_rates(&l, &[y[7], y[8], y[9]]);
        [y[5] / self.mass, y[6] / self.mass, w[0], w[1], w[2]]
    }

    /// `(Q, P)` of the state `x = (q, dq/dt)` in the documented layout.
    pub fn to_phase<D: Real>(&self, x: &[D; 2 * NQ]) -> Phase<D> {
        let theta = [x[2], x[3], x[4]];
        let thetadot = [x[7], x[8], x[9]];
        let abs = self.absolute(&theta);
        let w = [
            thetadot[0],
            thetadot[0] + thetadot[1],
            thetadot[0] + thetadot[1] + thetadot[2],
        ];
        let mut y = [D::zero(); 2 * NQ];
        let (mut cx, mut cz, mut vx, mut vz) = (x[0], x[1], x[5], x[6]);
        for j in 0..3 {
            let (s, c) = abs[j];
            cx += s * self.abar[j];
            cz += c * self.abar[j];
            vx += c * w[j] * self.abar[j];
            vz -= s * w[j] * self.abar[j];
        }
        y[0] = cx;
        y[1] = cz;
        y[2] = theta[0];
        y[3] = theta[1];
        y[4] = theta[2];
        y[5] = vx * self.mass;
        y[6] = vz * self.mass;
        let m = self.angle_mass(&self.relative(&theta));
        for a in 0..3 {
            let mut s = D::zero();
            for c in 0..3 {
                s += m[a][c] * thetadot[c];
            }
            y[7 + a] = s;
        }
        y
    }

    /// The state `(q, dq/dt)` in the documented layout of `(Q, P)`.
    pub fn from_phase<D: Real>(&self, y: &Phase<D>) -> [D; 2 * NQ] {
        let abs = self.absolute(&[y[2], y[3], y[4]]);
        let v = self.velocities(y);
        let w = [v[2], v[2] + v[3], v[2] + v[3] + v[4]];
        let (mut px, mut pz, mut vx, mut vz) = (y[0], y[1], v[0], v[1]);
        for j in 0..3 {
            let (s, c) = abs[j];
            px -= s * self.abar[j];
            pz -= c * self.abar[j];
            vx -= c * w[j] * self.abar[j];
            vz += s * w[j] * self.abar[j];
        }
        [px, pz, y[2], y[3], y[4], vx, vz, v[2], v[3], v[4]]
    }

    /// Total energy `H(Q, P)`: kinetic, gravitational and the hinge limits' springs (J).
    pub fn energy(&self, y: &Phase<f64>) -> f64 {
        let v = self.velocities(y);
        let kinetic = 0.5 * (0..NQ).map(|i| v[i] * y[5 + i]).sum::<f64>();
        let spring = self.limits.map_or(0.0, |l| {
            self.limit_torques(&l, &[y[2], y[3], y[4]], &[v[2], v[3], v[4]]).1
        });
        kinetic + self.mass * self.gravity * y[1] + spring
    }

    /// The contact geometry of sphere `k` (index into [`SPHERES`]) at `y`.
    pub fn sphere<D: Real>(&self, y: &Phase<D>, abs: &[(D, D); 3], k: usize) -> SphereRow<D> {
        let (pt, seg) = SPHERES[k];
        let c = &self.point[pt];
        let z = D::zero();
        let mut jn = [z, D::one(), z, z, z];
        let mut jx = [D::one(), z, z, z, z];
        let mut height = y[1];
        // d/dtheta_a of sum_j c_j e(phi_j) = sum_{j >= a} c_j e'(phi_j), e' = (cos, -sin).
        let mut sx = z;
        let mut sz = z;
        for j in (0..3).rev() {
            let (s, co) = abs[j];
            height += co * c[j];
            sx += co * c[j];
            sz -= s * c[j];
            jx[2 + j] = sx;
            jn[2 + j] = sz;
        }
        let mut jt = jx;
        for a in 0..=seg {
            jt[2 + a] -= D::from(self.radius[seg]);
        }
        SphereRow {
            gap: height - self.radius[seg],
            jn,
            jt,
        }
    }

    /// Number of contact candidates.
    pub const SPHERES: usize = NC;
}

/// Solve the 2x2 system `a x = b` (Cramer's rule); `b` holds reals or dual numbers.
fn solve2<D: Real>(a: &[[f64; 2]; 2], b: &[D; 2]) -> [D; 2] {
    let det = a[0][0] * a[1][1] - a[0][1] * a[1][0];
    [
        (b[0] * a[1][1] - b[1] * a[0][1]) / det,
        (b[1] * a[0][0] - b[0] * a[1][0]) / det,
    ]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::systems::hopper::HopperConfig;
    use rand::rngs::StdRng;
    use rand::{RngExt, SeedableRng};

    fn chain_and_params() -> (Chain, Params) {
        let c = HopperConfig::default();
        let p = Params::new(&c.resolved_segments().unwrap(), c.gravity, c.joint_limits);
        (Chain::new(&p), p)
    }

    fn random_state(rng: &mut StdRng, rate: f64) -> [f64; 2 * NQ] {
        std::array::from_fn(|i| {
            if i < NQ {
                rng.random_range(-2.0..2.0)
            } else {
                rng.random_range(-rate..rate)
            }
        })
    }

    #[test]
    fn the_layout_and_the_phase_are_inverse_maps_with_the_same_energy_and_momenta() {
        let (chain, p) = chain_and_params();
        let mut rng = StdRng::seed_from_u64(3);
        for _ in 0..20 {
            let x = random_state(&mut rng, 20.0);
            let y = chain.to_phase(&x);
            let back = chain.from_phase(&y);
            for i in 0..2 * NQ {
                assert!(
                    (back[i] - x[i]).abs() < 1e-12 * (1.0 + x[i].abs()),
                    "{i}: {} vs {}",
                    back[i],
                    x[i]
                );
            }
            // Energy against the joint-space model of `dynamics`.
            let q: [f64; NQ] = std::array::from_fn(|i| x[i]);
            let v: [f64; NQ] = std::array::from_fn(|i| x[NQ + i]);
            let t = dynamics::terms(&p, &q, &v, &[0.0, 0.0]);
            let mut e = 0.0;
            for i in 0..NQ {
                for j in 0..NQ {
                    e += 0.5 * v[i] * t.mass[i][j] * v[j];
                }
            }
            for k in 0..3 {
                e += p.mass[k] * p.gravity * t.kin.centre[k][1];
            }
            assert!((chain.energy(&y) - e).abs() < 1e-10 * (1.0 + e.abs()));
            // Linear momentum and angular momentum about the centre of mass, segment by
            // segment.
            let (mut px, mut pz, mut cx, mut cz) = (0.0, 0.0, 0.0, 0.0);
            for k in 0..3 {
                let vk: [f64; 2] = std::array::from_fn(|a| (0..NQ).map(|j| t.kin.jc[k][a][j] * v[j]).sum());
                px += p.mass[k] * vk[0];
                pz += p.mass[k] * vk[1];
                cx += p.mass[k] * t.kin.centre[k][0] / chain.mass;
                cz += p.mass[k] * t.kin.centre[k][1] / chain.mass;
            }
            let w = dynamics::angular_rates(&v);
            let mut l = 0.0;
            for k in 0..3 {
                let vk: [f64; 2] = std::array::from_fn(|a| (0..NQ).map(|j| t.kin.jc[k][a][j] * v[j]).sum());
                let r = [t.kin.centre[k][0] - cx, t.kin.centre[k][1] - cz];
                // Rotation about +y with (x, z) in the plane: L_y = z vx - x vz.
                l += p.mass[k] * (r[1] * vk[0] - r[0] * vk[1]) + p.inertia[k] * w[k];
            }
            assert!((y[0] - cx).abs() < 1e-12 && (y[1] - cz).abs() < 1e-12);
            assert!((y[5] - px).abs() < 1e-10 && (y[6] - pz).abs() < 1e-10);
            assert!((y[7] - l).abs() < 1e-10 * (1.0 + l.abs()), "{} vs {l}", y[7]);
        }
    }

    #[test]
    fn hamiltons_equations_are_the_joint_space_equations_of_motion() {
        // Along the joint-space flow (v, M^-1 tau), d(Q, P)/dt by central differences equals
        // `Chain::rate`.
        let (chain, p) = chain_and_params();
        let mut rng = StdRng::seed_from_u64(4);
        for _ in 0..20 {
            let x = random_state(&mut rng, 10.0);
            let u = [rng.random_range(-100.0..100.0), rng.random_range(-100.0..100.0)];
            let q: [f64; NQ] = std::array::from_fn(|i| x[i]);
            let v: [f64; NQ] = std::array::from_fn(|i| x[NQ + i]);
            let t = dynamics::terms(&p, &q, &v, &u);
            let acc = dynamics::cholesky_solve(&dynamics::cholesky(&t.mass), &t.tau);
            let e = 1e-6;
            let along = |s: f64| -> [f64; 2 * NQ] {
                std::array::from_fn(|i| {
                    if i < NQ {
                        x[i] + s * (v[i] + 0.5 * s * acc[i])
                    } else {
                        x[i] + s * acc[i - NQ]
                    }
                })
            };
            let (yp, ym) = (chain.to_phase(&along(e)), chain.to_phase(&along(-e)));
            let r = chain.rate(&chain.to_phase(&x), &u);
            for i in 0..2 * NQ {
                let d = (yp[i] - ym[i]) / (2.0 * e);
                assert!(
                    (d - r[i]).abs() < 1e-5 * (1.0 + r[i].abs()),
                    "component {i}: {d} vs {}",
                    r[i]
                );
            }
        }
    }

    #[test]
    fn sphere_rows_are_the_geometry_of_the_joint_space_model() {
        let (chain, p) = chain_and_params();
        let mut rng = StdRng::seed_from_u64(5);
        for _ in 0..10 {
            let x = random_state(&mut rng, 5.0);
            let q: [f64; NQ] = std::array::from_fn(|i| x[i]);
            let v: [f64; NQ] = std::array::from_fn(|i| x[NQ + i]);
            let kin = dynamics::kinematics(&p, &q);
            let y = chain.to_phase(&x);
            let abs = chain.absolute(&[y[2], y[3], y[4]]);
            let qdot = chain.velocities(&y);
            for k in 0..NC {
                let old = dynamics::contact_row(&p, &kin, k);
                let new = chain.sphere(&y, &abs, k);
                assert!((old.gap - new.gap).abs() < 1e-12);
                let dot = |a: &[f64; NQ], b: &[f64; NQ]| (0..NQ).map(|i| a[i] * b[i]).sum::<f64>();
                assert!((dot(&old.jn, &v) - dot(&new.jn, &qdot)).abs() < 1e-10);
                assert!((dot(&old.jt, &v) - dot(&new.jt, &qdot)).abs() < 1e-10);
            }
        }
    }
}
