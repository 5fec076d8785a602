//! The modelling interface: discrete-time dynamics `x' = f(x, u)` (paper eq. 1), running costs
//! `l(x, u)` and terminal costs `l_N(x)` (eq. 2), with the derivatives that DDP needs
//! (eqs. 11a-e).
//!
//! Dimensions are compile-time constants, so every vector and matrix in the hot loops is a
//! stack-allocated [`nalgebra::SMatrix`]. Derivatives are exact where a model provides them;
//! every method has a central-finite-difference default ([`fd`]) that works on any model.
//!
//! Following Crocoddyl, a model is immutable and shareable across threads (`Sync`); all mutable
//! memory lives in the solvers' workspaces.

pub mod fd;

use nalgebra::{SMatrix, SVector};

/// A column vector of `N` reals.
pub type Vector<const N: usize> = SVector<f64, N>;
/// An `R x C` real matrix.
pub type Matrix<const R: usize, const C: usize> = SMatrix<f64, R, C>;

/// Discrete-time dynamics `x(i+1) = f(x(i), u(i))` (paper eq. 1) with state dimension `NX`
/// and control dimension `NU`.
pub trait Dynamics<const NX: usize, const NU: usize>: Sync {
    /// One step of the dynamics: `f(x, u)`.
    fn step(&self, x: &Vector<NX>, u: &Vector<NU>) -> Vector<NX>;

    /// The next state and the Jacobians `(f(x,u), f_x, f_u)` used in eqs. (11a-e).
    ///
    /// The default is central finite differences ([`fd::jacobians`]); models override it with
    /// exact derivatives where they have them.
    fn linearize(&self, x: &Vector<NX>, u: &Vector<NU>) -> Linearization<NX, NU> {
        fd::jacobians(self, x, u)
    }

    /// The second-order dynamics terms of full DDP, contracted with a covector `w` (the
    /// successor's value gradient `V_x'`): `(w . f_xx, w . f_uu, w . f_ux)`, the last terms of
    /// eqs. (11c), (11d) and (11e).
    ///
    /// The default differentiates [`Dynamics::linearize`] by central differences, which is
    /// exact to second order when the Jacobians are exact.
    fn contract_hessian(&self, x: &Vector<NX>, u: &Vector<NU>, w: &Vector<NX>) -> Contraction<NX, NU> {
        fd::contract_hessian(self, x, u, w)
    }

    /// [`Dynamics::linearize`] written into `out`, the form the solvers call in their hot
    /// loops. The default copies the result of [`Dynamics::linearize`]; models whose
    /// Jacobians are cheap override it to fill `out` in place.
    fn linearize_into(&self, x: &Vector<NX>, u: &Vector<NU>, out: &mut Linearization<NX, NU>) {
        *out = self.linearize(x, u);
    }

    /// `true` when `f` is affine in `(x, u)`, so that its second derivatives (the tensor terms
    /// of [`Dynamics::contract_hessian`]) vanish and full DDP may skip them. The default,
    /// `false`, is always correct.
    fn is_affine(&self) -> bool {
        false
    }
}

/// The first-order model of the dynamics at one point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Linearization<const NX: usize, const NU: usize> {
    /// `f(x, u)`.
    pub next: Vector<NX>,
    /// `df/dx`.
    pub fx: Matrix<NX, NX>,
    /// `df/du`.
    pub fu: Matrix<NX, NU>,
}

/// Second derivatives of `w . f(x, u)` for a fixed covector `w` (eqs. 11c-e tensor terms).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Contraction<const NX: usize, const NU: usize> {
    /// `w . f_xx`, symmetric.
    pub xx: Matrix<NX, NX>,
    /// `w . f_uu`, symmetric.
    pub uu: Matrix<NU, NU>,
    /// `w . f_ux`.
    pub ux: Matrix<NU, NX>,
}

impl<const NX: usize, const NU: usize> Contraction<NX, NU> {
    /// All-zero terms (linear dynamics).
    pub fn zeros() -> Self {
        Contraction {
            xx: Matrix::zeros(),
            uu: Matrix::zeros(),
            ux: Matrix::zeros(),
        }
    }
}

/// A running cost `l(x, u)` (the summand of eq. 2 and of the average cost, eq. 5).
pub trait RunningCost<const NX: usize, const NU: usize>: Sync {
    /// `l(x, u)`.
    fn cost(&self, x: &Vector<NX>, u: &Vector<NU>) -> f64;

    /// The quadratic model of `l` at `(x, u)`: value, gradients and Hessians.
    /// The default is central finite differences ([`fd::cost_quadratic`]).
    fn quadratize(&self, x: &Vector<NX>, u: &Vector<NU>) -> CostQuadratic<NX, NU> {
        fd::cost_quadratic(self, x, u)
    }

    /// [`RunningCost::quadratize`] written into `out`, the form the solvers call in their hot
    /// loops. The default copies the result of [`RunningCost::quadratize`].
    fn quadratize_into(&self, x: &Vector<NX>, u: &Vector<NU>, out: &mut CostQuadratic<NX, NU>) {
        *out = self.quadratize(x, u);
    }
}

/// The quadratic expansion of a running cost at one point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CostQuadratic<const NX: usize, const NU: usize> {
    /// `l(x, u)`.
    pub l: f64,
    /// `l_x`.
    pub lx: Vector<NX>,
    /// `l_u`.
    pub lu: Vector<NU>,
    /// `l_xx`.
    pub lxx: Matrix<NX, NX>,
    /// `l_uu`.
    pub luu: Matrix<NU, NU>,
    /// `l_ux`.
    pub lux: Matrix<NU, NX>,
}

/// A terminal cost `l_N(x)` (eq. 2); in IHMPC it is the quadratic model of the
/// infinite-horizon value function (§V).
pub trait TerminalCost<const NX: usize>: Sync {
    /// `l_N(x)`.
    fn cost(&self, x: &Vector<NX>) -> f64;

    /// `(l_N, l_Nx, l_Nxx)` at `x`, the initial condition of the backward pass.
    /// The default is central finite differences.
    fn quadratize(&self, x: &Vector<NX>) -> (f64, Vector<NX>, Matrix<NX, NX>) {
        fd::terminal_quadratic(self, x)
    }
}

/// The zero terminal cost (plain finite-horizon MPC).
#[derive(Clone, Copy, Debug, Default)]
pub struct NoTerminalCost;

impl<const NX: usize> TerminalCost<NX> for NoTerminalCost {
    fn cost(&self, _x: &Vector<NX>) -> f64 {
        0.0
    }
    fn quadratize(&self, _x: &Vector<NX>) -> (f64, Vector<NX>, Matrix<NX, NX>) {
        (0.0, Vector::zeros(), Matrix::zeros())
    }
}

/// A quadratic terminal cost `v + g^T (x - x0) + 1/2 (x - x0)^T H (x - x0)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct QuadraticTerminal<const NX: usize> {
    /// Expansion point.
    pub x0: Vector<NX>,
    /// Constant term.
    pub v: f64,
    /// Gradient at `x0`.
    pub g: Vector<NX>,
    /// Hessian (symmetric).
    pub h: Matrix<NX, NX>,
}

impl<const NX: usize> TerminalCost<NX> for QuadraticTerminal<NX> {
    fn cost(&self, x: &Vector<NX>) -> f64 {
        let d = x - self.x0;
        self.v + self.g.dot(&d) + 0.5 * d.dot(&(self.h * d))
    }
    fn quadratize(&self, x: &Vector<NX>) -> (f64, Vector<NX>, Matrix<NX, NX>) {
        let d = x - self.x0;
        (self.cost(x), self.g + self.h * d, self.h)
    }
}

/// Every entry finite?
///
/// Branch-free and vectorisable: `v * 0` is `+-0` for finite `v` and NaN for an infinity or a
/// NaN, so the sum of these products (kept in two lanes) is zero exactly when every entry is
/// finite.
pub fn all_finite<const R: usize, const C: usize>(m: &Matrix<R, C>) -> bool {
    let s = m.as_slice();
    let mut acc = [0.0, 0.0];
    let pairs = s.chunks_exact(2);
    let tail = pairs.remainder();
    for p in pairs {
        acc = [acc[0] + p[0] * 0.0, acc[1] + p[1] * 0.0];
    }
    for v in tail {
        acc[0] += v * 0.0;
    }
    acc[0] + acc[1] == 0.0
}

impl<T, const NX: usize, const NU: usize> Dynamics<NX, NU> for &T
where
    T: Dynamics<NX, NU> + ?Sized,
{
    fn step(&self, x: &Vector<NX>, u: &Vector<NU>) -> Vector<NX> {
        (**self).step(x, u)
    }
    fn linearize(&self, x: &Vector<NX>, u: &Vector<NU>) -> Linearization<NX, NU> {
        (**self).linearize(x, u)
    }
    fn contract_hessian(&self, x: &Vector<NX>, u: &Vector<NU>, w: &Vector<NX>) -> Contraction<NX, NU> {
        (**self).contract_hessian(x, u, w)
    }
    fn linearize_into(&self, x: &Vector<NX>, u: &Vector<NU>, out: &mut Linearization<NX, NU>) {
        (**self).linearize_into(x, u, out)
    }
    fn is_affine(&self) -> bool {
        (**self).is_affine()
    }
}

impl<T, const NX: usize, const NU: usize> RunningCost<NX, NU> for &T
where
    T: RunningCost<NX, NU> + ?Sized,
{
    fn cost(&self, x: &Vector<NX>, u: &Vector<NU>) -> f64 {
        (**self).cost(x, u)
    }
    fn quadratize(&self, x: &Vector<NX>, u: &Vector<NU>) -> CostQuadratic<NX, NU> {
        (**self).quadratize(x, u)
    }
    fn quadratize_into(&self, x: &Vector<NX>, u: &Vector<NU>, out: &mut CostQuadratic<NX, NU>) {
        (**self).quadratize_into(x, u, out)
    }
}
