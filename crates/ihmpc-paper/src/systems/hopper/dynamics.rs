//! Rigid-body terms of the planar three-capsule chain, generic over the scalar so that the
//! same code gives values (`f64`) and exact first derivatives ([`Tangent`](super::dual::Tangent) dual numbers).
//!
//! Generalised coordinates `q = (x, z, theta0, theta1, theta2)`: `(x, z)` is the centre of the
//! foot's lower end sphere, `theta0` the foot's angle from the vertical, `theta1`, `theta2` the
//! relative hinge angles. A segment at absolute angle `phi` points along
//! `e(phi) = (sin phi, cos phi)`: a positive angle is a rotation about the `+y` axis of the
//! right-handed frame `(x, y, z)`, which tilts the segment towards `+x`.

use super::config::{JointLimits, Segment};
use super::dual::Real;

/// Number of generalised coordinates.
pub const NQ: usize = 5;
/// Number of contact candidates: both end spheres of each capsule.
pub const NC: usize = 6;
/// For each contact candidate: (chain point index 0..=3, segment index 0..=2).
pub const SPHERES: [(usize, usize); NC] = [(0, 0), (1, 0), (1, 1), (2, 1), (2, 2), (3, 2)];

/// Physical constants the generic code needs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Params {
    /// Segment lengths (m).
    pub length: [f64; 3],
    /// Capsule radii (m).
    pub radius: [f64; 3],
    /// Masses (kg).
    pub mass: [f64; 3],
    /// Inertias about the centres (kg m^2).
    pub inertia: [f64; 3],
    /// Gravity (m/s^2).
    pub gravity: f64,
    /// Soft hinge limits, if any.
    pub limits: Option<JointLimits>,
}

impl Params {
    /// Gather the per-segment arrays.
    pub fn new(segments: &[Segment; 3], gravity: f64, limits: Option<JointLimits>) -> Self {
        Params {
            length: segments.map(|s| s.length),
            radius: segments.map(|s| s.radius),
            mass: segments.map(|s| s.mass),
            inertia: segments.map(|s| s.inertia),
            gravity,
            limits,
        }
    }
}

/// Overshoot of `theta` past `[lo, hi]` as `(r, R, a)`: the C1 ramp `r` (a parabola over the
/// first `w` radians, then linear), its integral `R` and the smoothstep activation `a`, each
/// signed so that `r > 0` above `hi` and `r < 0` below `lo` ([`JointLimits`]).
pub fn overshoot<D: Real>(theta: D, lo: f64, hi: f64, w: f64) -> (D, D, D) {
    let (p, sign) = if theta.re() > hi {
        (theta - hi, 1.0)
    } else if theta.re() < lo {
        (-(theta - lo), -1.0)
    } else {
        return (D::zero(), D::zero(), D::zero());
    };
    let (r, big_r, a) = if p.re() < w {
        let t = p / w;
        (
            p * p / (2.0 * w),
            p * p * p / (6.0 * w),
            t * t * (t * (-2.0) + 3.0),
        )
    } else {
        (
            p - w / 2.0,
            (p - w / 2.0) * (p - w / 2.0) * 0.5 + w * w / 24.0,
            D::one(),
        )
    };
    (r * sign, big_r, a)
}

/// Torques of the soft hinge limits on `(theta1, theta2)` and their spring energy (J).
pub fn limit_torques<D: Real>(limits: &JointLimits, q: &[D; NQ], v: &[D; NQ]) -> ([D; 2], D) {
    let mut tau = [D::zero(); 2];
    let mut energy = D::zero();
    for (j, range) in [limits.ankle, limits.knee].into_iter().enumerate() {
        let (r, big_r, a) = overshoot(q[3 + j], range[0], range[1], limits.width);
        tau[j] = -(r * limits.stiffness) - v[3 + j] * a * limits.damping;
        energy += big_r * limits.stiffness;
    }
    (tau, energy)
}

/// Positions and Jacobians of the chain's points and segment centres.
#[derive(Clone, Copy, Debug)]
pub struct Kinematics<D> {
    /// Absolute segment angles `phi_k` (rad).
    pub phi: [D; 3],
    /// `sin phi_k`, `cos phi_k`.
    pub sc: [(D, D); 3],
    /// Chain points `p_0` (foot's lower end) to `p_3` (top end), `(x, z)`.
    pub point: [[D; 2]; 4],
    /// `d p_k / d q`, rows `x`, `z`.
    pub jp: [[[D; NQ]; 2]; 4],
    /// Segment centres.
    pub centre: [[D; 2]; 3],
    /// `d c_k / d q`.
    pub jc: [[[D; NQ]; 2]; 3],
}

/// Forward kinematics (positions and Jacobians) at `q`.
pub fn kinematics<D: Real>(p: &Params, q: &[D; NQ]) -> Kinematics<D> {
    let z = D::zero();
    let phi0 = q[2];
    let phi1 = phi0 + q[3];
    let phi2 = phi1 + q[4];
    let phi = [phi0, phi1, phi2];
    let sc = [phi0.sin_cos(), phi1.sin_cos(), phi2.sin_cos()];
    let mut point = [[z; 2]; 4];
    let mut jp = [[[z; NQ]; 2]; 4];
    point[0] = [q[0], q[1]];
    jp[0][0][0] = D::one();
    jp[0][1][1] = D::one();
    for k in 0..3 {
        let (s, c) = sc[k];
        let l = p.length[k];
        point[k + 1] = [point[k][0] + s * l, point[k][1] + c * l];
        jp[k + 1] = jp[k];
        // d e(phi_k) / d phi_k = (cos, -sin); phi_k depends on theta_a for a <= k.
        for a in 0..=k {
            jp[k + 1][0][2 + a] += c * l;
            jp[k + 1][1][2 + a] -= s * l;
        }
    }
    let mut centre = [[z; 2]; 3];
    let mut jc = [[[z; NQ]; 2]; 3];
    for k in 0..3 {
        let (s, c) = sc[k];
        let hl = 0.5 * p.length[k];
        centre[k] = [point[k][0] + s * hl, point[k][1] + c * hl];
        jc[k] = jp[k];
        for a in 0..=k {
            jc[k][0][2 + a] += c * hl;
            jc[k][1][2 + a] -= s * hl;
        }
    }
    Kinematics {
        phi,
        sc,
        point,
        jp,
        centre,
        jc,
    }
}

/// Absolute angular rates `d phi_k / dt`.
pub fn angular_rates<D: Real>(v: &[D; NQ]) -> [D; 3] {
    let w0 = v[2];
    let w1 = w0 + v[3];
    [w0, w1, w1 + v[4]]
}

/// The equations of motion `M(q) dv/dt = tau(q, v, u)` with
/// `tau = S u - C(q, v) - G(q)`: `S` maps the two joint torques onto `theta1`, `theta2`.
#[derive(Clone, Copy, Debug)]
pub struct Terms<D> {
    /// Kinematics at `q`.
    pub kin: Kinematics<D>,
    /// Joint-space mass matrix (symmetric positive definite).
    pub mass: [[D; NQ]; NQ],
    /// Generalised force `S u - C - G`.
    pub tau: [D; NQ],
}

/// Mass matrix and generalised forces (Lagrangian mechanics of the planar chain).
pub fn terms<D: Real>(p: &Params, q: &[D; NQ], v: &[D; NQ], u: &[D; 2]) -> Terms<D> {
    let kin = kinematics(p, q);
    let w = angular_rates(v);
    let z = D::zero();
    let mut mass = [[z; NQ]; NQ];
    let mut tau = [z; NQ];
    // Velocity-product acceleration of every centre: d/dt(J_c) v = -sum of centripetal terms.
    let mut bias_x = z;
    let mut bias_z = z;
    for k in 0..3 {
        let (s, c) = kin.sc[k];
        let w2 = w[k] * w[k];
        let l = p.length[k];
        let cbx = bias_x - s * w2 * (0.5 * l);
        let cbz = bias_z - c * w2 * (0.5 * l);
        bias_x -= s * w2 * l;
        bias_z -= c * w2 * l;
        let jc = &kin.jc[k];
        let m = p.mass[k];
        for i in 0..NQ {
            let ax = jc[0][i] * m;
            let az = jc[1][i] * m;
            for j in i..NQ {
                mass[i][j] += ax * jc[0][j] + az * jc[1][j];
            }
            tau[i] -= ax * cbx + az * (cbz + p.gravity);
        }
        // Rotational inertia: d phi_k / d q = 1 on theta_a, a <= k.
        for i in 0..=k {
            for j in i..=k {
                mass[2 + i][2 + j] += D::from(p.inertia[k]);
            }
        }
    }
    for i in 0..NQ {
        for j in 0..i {
            mass[i][j] = mass[j][i];
        }
    }
    tau[3] += u[0];
    tau[4] += u[1];
    if let Some(limits) = &p.limits {
        let (t, _) = limit_torques(limits, q, v);
        tau[3] += t[0];
        tau[4] += t[1];
    }
    Terms { kin, mass, tau }
}

/// Cholesky factor `L` (lower) of a symmetric positive definite `N x N` matrix.
pub fn cholesky<D: Real, const N: usize>(a: &[[D; N]; N]) -> [[D; N]; N] {
    let mut l = [[D::zero(); N]; N];
    for j in 0..N {
        let mut d = a[j][j];
        for k in 0..j {
            d -= l[j][k] * l[j][k];
        }
        let djj = d.sqrt();
        l[j][j] = djj;
        let inv = djj.recip();
        for i in j + 1..N {
            let mut s = a[i][j];
            for k in 0..j {
                s -= l[i][k] * l[j][k];
            }
            l[i][j] = s * inv;
        }
    }
    l
}

/// Solve `L y = b` (forward substitution).
pub fn forward_solve<D: Real, const N: usize>(l: &[[D; N]; N], b: &[D; N]) -> [D; N] {
    let mut y = *b;
    for i in 0..N {
        let mut s = y[i];
        for k in 0..i {
            s -= l[i][k] * y[k];
        }
        y[i] = s / l[i][i];
    }
    y
}

/// Solve `L^T x = y` (backward substitution).
pub fn backward_solve<D: Real, const N: usize>(l: &[[D; N]; N], y: &[D; N]) -> [D; N] {
    let mut y = *y;
    for i in (0..N).rev() {
        let mut s = y[i];
        for k in i + 1..N {
            s -= l[k][i] * y[k];
        }
        y[i] = s / l[i][i];
    }
    y
}

/// Solve `L L^T x = b`.
pub fn cholesky_solve<D: Real, const N: usize>(l: &[[D; N]; N], b: &[D; N]) -> [D; N] {
    backward_solve(l, &forward_solve(l, b))
}

/// One contact candidate: gap and velocity Jacobians of its lowest material point.
#[derive(Clone, Copy, Debug)]
pub struct ContactRow<D> {
    /// Signed distance to the ground `z_centre - r` (m).
    pub gap: D,
    /// `d gap / d q`: normal velocity Jacobian.
    pub jn: [D; NQ],
    /// Tangential velocity Jacobian of the material point under the sphere:
    /// `d x_centre / d q - r d phi / d q`.
    pub jt: [D; NQ],
}

/// The contact candidate `k` (index into [`SPHERES`]).
pub fn contact_row<D: Real>(p: &Params, kin: &Kinematics<D>, k: usize) -> ContactRow<D> {
    let (pt, seg) = SPHERES[k];
    let r = p.radius[seg];
    let mut jt = kin.jp[pt][0];
    for a in 0..=seg {
        jt[2 + a] -= D::from(r);
    }
    ContactRow {
        gap: kin.point[pt][1] - r,
        jn: kin.jp[pt][1],
        jt,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::systems::hopper::HopperConfig;
    use rand::rngs::StdRng;
    use rand::{RngExt, SeedableRng};

    fn params() -> Params {
        let c = HopperConfig::default();
        Params::new(&c.resolved_segments().unwrap(), c.gravity, c.joint_limits)
    }

    fn random_q(rng: &mut StdRng) -> [f64; NQ] {
        std::array::from_fn(|_| rng.random_range(-2.0..2.0))
    }

    #[test]
    fn jacobians_are_derivatives_of_positions() {
        let p = params();
        let mut rng = StdRng::seed_from_u64(1);
        for _ in 0..10 {
            let q = random_q(&mut rng);
            let k = kinematics(&p, &q);
            for j in 0..NQ {
                let h = 1e-6;
                let mut qp = q;
                let mut qm = q;
                qp[j] += h;
                qm[j] -= h;
                let (kp, km) = (kinematics(&p, &qp), kinematics(&p, &qm));
                for a in 0..2 {
                    for pt in 0..4 {
                        let d = (kp.point[pt][a] - km.point[pt][a]) / (2.0 * h);
                        assert!((d - k.jp[pt][a][j]).abs() < 1e-8);
                    }
                    for s in 0..3 {
                        let d = (kp.centre[s][a] - km.centre[s][a]) / (2.0 * h);
                        assert!((d - k.jc[s][a][j]).abs() < 1e-8);
                    }
                }
            }
        }
    }

    #[test]
    fn equations_of_motion_are_lagrangian() {
        let p = params();
        let mut rng = StdRng::seed_from_u64(2);
        let potential = |q: &[f64; NQ]| -> f64 {
            let k = kinematics(&p, q);
            (0..3).map(|s| p.mass[s] * p.gravity * k.centre[s][1]).sum()
        };
        for _ in 0..10 {
            let q = random_q(&mut rng);
            let v: [f64; NQ] = std::array::from_fn(|_| rng.random_range(-3.0..3.0));
            let t0 = terms(&p, &q, &[0.0; NQ], &[0.0, 0.0]);
            let t = terms(&p, &q, &v, &[0.0, 0.0]);
            // Mass matrix: symmetric positive definite, and 1/2 v^T M v equals the kinetic
            // energy summed segment by segment.
            let l = cholesky(&t.mass);
            assert!(l.iter().all(|r| r.iter().all(|x| x.is_finite())));
            let w = angular_rates(&v);
            let mut ke = 0.0;
            let mut vmv = 0.0;
            for s in 0..3 {
                for a in 0..2 {
                    let vc: f64 = (0..NQ).map(|j| t.kin.jc[s][a][j] * v[j]).sum();
                    ke += 0.5 * p.mass[s] * vc * vc;
                }
                ke += 0.5 * p.inertia[s] * w[s] * w[s];
            }
            for i in 0..NQ {
                for j in 0..NQ {
                    assert_eq!(t.mass[i][j], t.mass[j][i]);
                    vmv += 0.5 * v[i] * t.mass[i][j] * v[j];
                }
            }
            assert!((ke - vmv).abs() < 1e-10 * (1.0 + ke));
            // Gravity: tau(v = 0) = -grad of the potential.
            for j in 0..NQ {
                let h = 1e-6;
                let mut qp = q;
                let mut qm = q;
                qp[j] += h;
                qm[j] -= h;
                let g = (potential(&qp) - potential(&qm)) / (2.0 * h);
                assert!((t0.tau[j] + g).abs() < 1e-6, "gravity row {j}");
            }
            // Velocity-product terms: v^T C = 1/2 v^T (dM/dt) v (no work by Coriolis forces).
            let h = 1e-6;
            let qp: [f64; NQ] = std::array::from_fn(|i| q[i] + h * v[i]);
            let qm: [f64; NQ] = std::array::from_fn(|i| q[i] - h * v[i]);
            let (mp, mm) = (
                terms(&p, &qp, &v, &[0.0, 0.0]).mass,
                terms(&p, &qm, &v, &[0.0, 0.0]).mass,
            );
            let mut vmdotv = 0.0;
            let mut vc = 0.0;
            for i in 0..NQ {
                vc -= v[i] * (t.tau[i] - t0.tau[i]);
                for j in 0..NQ {
                    vmdotv += 0.5 * v[i] * (mp[i][j] - mm[i][j]) / (2.0 * h) * v[j];
                }
            }
            assert!((vc - vmdotv).abs() < 1e-5 * (1.0 + vc.abs()), "{vc} vs {vmdotv}");
        }
    }
}
