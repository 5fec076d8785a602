//! The modelling interface: discrete-time dynamics `x' = f(x, u)` (paper eq. 1), running costs
//! `l(x, u)` and terminal costs `l_N(x)` (eq. 2), with the derivatives that DDP needs
//! (eqs. 11a-e).
//!
//! Dimensions are nalgebra dimension types: `Const<N>` when the sizes are known at compile time
//! (every vector and matrix is then a stack-allocated [`nalgebra::SMatrix`], the fastest path),
//! or [`nalgebra::Dyn`] when they are known only at run time (a model loaded from a file, a
//! callback from another language). The same solvers run on both. Derivatives are exact where
//! a model provides them; every method has a central-finite-difference default ([`fd`]) that
//! works on any model.
//!
//! Following Crocoddyl, a model is immutable and shareable across threads (`Sync`); all mutable
//! memory lives in the solvers' workspaces. The solvers call the `_into` forms of the methods,
//! which write into memory the workspace sized once; their defaults copy the results of the
//! by-value forms, which costs nothing for compile-time sizes. A runtime-sized model overrides
//! [`Dynamics::step_into`], [`Dynamics::linearize_into`] and [`RunningCost::quadratize_into`]
//! to evaluate without allocating.

pub mod fd;
mod runtime;
pub mod terms;

pub use runtime::RuntimeSized;
pub use terms::{Coordinate, Term, TermCost, TermKind};

use nalgebra::{OMatrix, OVector, SMatrix, SVector};

pub use nalgebra::allocator::Allocator;
pub use nalgebra::{Const, DefaultAllocator, Dim, DimName, Dyn};

/// A column vector of `N` reals (compile-time size).
pub type Vector<const N: usize> = SVector<f64, N>;
/// An `R x C` real matrix (compile-time size).
pub type Matrix<const R: usize, const C: usize> = SMatrix<f64, R, C>;
/// A column vector of reals of dimension `D` (`Const<N>` or `Dyn`).
pub type VectorOf<D> = OVector<f64, D>;
/// An `R x C` real matrix of dimensions `R`, `C` (`Const<N>` or `Dyn`).
pub type MatrixOf<R, C> = OMatrix<f64, R, C>;

/// The storage a model with state dimension `X` and control dimension `U` needs: vectors of
/// both sizes and matrices of every pair. Generic code states `DefaultAllocator: Alloc<X, U>`
/// once instead of six allocator bounds; it holds for every `Const` and `Dyn` pair.
pub trait Alloc<X: Dim, U: Dim>:
    Allocator<X> + Allocator<U> + Allocator<X, X> + Allocator<X, U> + Allocator<U, X> + Allocator<U, U>
{
}

impl<X: Dim, U: Dim, A> Alloc<X, U> for A where
    A: Allocator<X> + Allocator<U> + Allocator<X, X> + Allocator<X, U> + Allocator<U, X> + Allocator<U, U>
{
}

/// The zero vector of dimension `d`.
pub fn zeros<D: Dim>(d: D) -> VectorOf<D>
where
    DefaultAllocator: Allocator<D>,
{
    VectorOf::<D>::zeros_generic(d, Const::<1>)
}

/// The zero `r x c` matrix.
pub fn zeros_mat<R: Dim, C: Dim>(r: R, c: C) -> MatrixOf<R, C>
where
    DefaultAllocator: Allocator<R, C>,
{
    MatrixOf::<R, C>::zeros_generic(r, c)
}

/// The dimension `D` of size `n` when `D` can hold it (`Dyn` holds any size, `Const<N>` only
/// `N`).
pub fn dim<D: Dim>(n: usize) -> Option<D> {
    match D::try_to_usize() {
        Some(fixed) if fixed != n => None,
        _ => Some(D::from_usize(n)),
    }
}

/// Discrete-time dynamics `x(i+1) = f(x(i), u(i))` (paper eq. 1) with state dimension `X`
/// and control dimension `U`.
pub trait Dynamics<X: Dim, U: Dim>: Sync
where
    DefaultAllocator: Alloc<X, U>,
{
    /// The sizes of the state and the control. The default is right for compile-time sizes;
    /// a runtime-sized model returns its own (`(Dyn(nx), Dyn(nu))`).
    fn dims(&self) -> (X, U) {
        (
            X::from_usize(X::try_to_usize().unwrap_or(0)),
            U::from_usize(U::try_to_usize().unwrap_or(0)),
        )
    }

    /// One step of the dynamics: `f(x, u)`.
    fn step(&self, x: &VectorOf<X>, u: &VectorOf<U>) -> VectorOf<X>;

    /// [`Dynamics::step`] written into `out` (sized `X`), the form the solvers call.
    fn step_into(&self, x: &VectorOf<X>, u: &VectorOf<U>, out: &mut VectorOf<X>) {
        *out = self.step(x, u);
    }

    /// The next state and the Jacobians `(f(x,u), f_x, f_u)` used in eqs. (11a-e).
    ///
    /// The default is central finite differences ([`fd::jacobians`]); models override it with
    /// exact derivatives where they have them.
    fn linearize(&self, x: &VectorOf<X>, u: &VectorOf<U>) -> Linearization<X, U> {
        fd::jacobians(self, x, u)
    }

    /// The second-order dynamics terms of full DDP, contracted with a covector `w` (the
    /// successor's value gradient `V_x'`): `(w . f_xx, w . f_uu, w . f_ux)`, the last terms of
    /// eqs. (11c), (11d) and (11e).
    ///
    /// The default differentiates [`Dynamics::linearize`] by central differences, which is
    /// exact to second order when the Jacobians are exact.
    fn contract_hessian(&self, x: &VectorOf<X>, u: &VectorOf<U>, w: &VectorOf<X>) -> Contraction<X, U> {
        fd::contract_hessian(self, x, u, w)
    }

    /// [`Dynamics::contract_hessian`] written into `out`, the form the solvers call.
    fn contract_hessian_into(
        &self,
        x: &VectorOf<X>,
        u: &VectorOf<U>,
        w: &VectorOf<X>,
        out: &mut Contraction<X, U>,
    ) {
        *out = self.contract_hessian(x, u, w);
    }

    /// [`Dynamics::linearize`] written into `out`, the form the solvers call in their hot
    /// loops. The default copies the result of [`Dynamics::linearize`]; models whose
    /// Jacobians are cheap override it to fill `out` in place.
    fn linearize_into(&self, x: &VectorOf<X>, u: &VectorOf<U>, out: &mut Linearization<X, U>) {
        *out = self.linearize(x, u);
    }

    /// The Jacobians `f_x, f_u` alone, written into `out.fx` and `out.fu`; `out.next` may be
    /// left as it was. DDP's backward pass (eqs. 11a-e) calls this: its nominal next states are
    /// the rollout's. The default is [`Dynamics::linearize_into`]; a model whose step is costly
    /// apart from its Jacobians (a simulator behind a foreign call) overrides it to skip the
    /// step.
    fn jacobians_into(&self, x: &VectorOf<X>, u: &VectorOf<U>, out: &mut Linearization<X, U>) {
        self.linearize_into(x, u, out);
    }

    /// [`Dynamics::jacobians_into`] at every stage of a trajectory: `out[i]` at `(xs[i],
    /// us[i])`, for `i < out.len()` (`xs` and `us` are at least that long). DDP's linearisation
    /// (eq. 11) calls this once per iteration. The default calls [`Dynamics::jacobians_into`]
    /// stage by stage; a model whose stages are costly and independent (a simulator behind a
    /// foreign call) overrides it to take them in one call, or in parallel.
    fn jacobians_all_into(&self, xs: &[VectorOf<X>], us: &[VectorOf<U>], out: &mut [Linearization<X, U>]) {
        for ((x, u), l) in xs.iter().zip(us).zip(out.iter_mut()) {
            self.jacobians_into(x, u, l);
        }
    }

    /// `true` when `f` is affine in `(x, u)`, so that its second derivatives (the tensor terms
    /// of [`Dynamics::contract_hessian`]) vanish and full DDP may skip them. The default,
    /// `false`, is always correct.
    fn is_affine(&self) -> bool {
        false
    }
}

/// The first-order model of the dynamics at one point.
#[derive(Clone, Debug, PartialEq)]
pub struct Linearization<X: Dim, U: Dim>
where
    DefaultAllocator: Alloc<X, U>,
{
    /// `f(x, u)`.
    pub next: VectorOf<X>,
    /// `df/dx`.
    pub fx: MatrixOf<X, X>,
    /// `df/du`.
    pub fu: MatrixOf<X, U>,
}

impl<const NX: usize, const NU: usize> Copy for Linearization<Const<NX>, Const<NU>> {}

impl<X: Dim, U: Dim> Linearization<X, U>
where
    DefaultAllocator: Alloc<X, U>,
{
    /// All-zero terms of the given sizes (a workspace to be filled).
    pub fn zeros(x: X, u: U) -> Self {
        Linearization {
            next: zeros(x),
            fx: zeros_mat(x, x),
            fu: zeros_mat(x, u),
        }
    }
}

/// Second derivatives of `w . f(x, u)` for a fixed covector `w` (eqs. 11c-e tensor terms).
#[derive(Clone, Debug, PartialEq)]
pub struct Contraction<X: Dim, U: Dim>
where
    DefaultAllocator: Alloc<X, U>,
{
    /// `w . f_xx`, symmetric.
    pub xx: MatrixOf<X, X>,
    /// `w . f_uu`, symmetric.
    pub uu: MatrixOf<U, U>,
    /// `w . f_ux`.
    pub ux: MatrixOf<U, X>,
}

impl<const NX: usize, const NU: usize> Copy for Contraction<Const<NX>, Const<NU>> {}

impl<const NX: usize, const NU: usize> Contraction<Const<NX>, Const<NU>> {
    /// All-zero terms (linear dynamics).
    pub fn zeros() -> Self {
        Self::zeros_of(Const, Const)
    }
}

impl<X: Dim, U: Dim> Contraction<X, U>
where
    DefaultAllocator: Alloc<X, U>,
{
    /// All-zero terms of the given sizes.
    pub fn zeros_of(x: X, u: U) -> Self {
        Contraction {
            xx: zeros_mat(x, x),
            uu: zeros_mat(u, u),
            ux: zeros_mat(u, x),
        }
    }
}

/// A running cost `l(x, u)` (the summand of eq. 2 and of the average cost, eq. 5).
pub trait RunningCost<X: Dim, U: Dim>: Sync
where
    DefaultAllocator: Alloc<X, U>,
{
    /// `l(x, u)`.
    fn cost(&self, x: &VectorOf<X>, u: &VectorOf<U>) -> f64;

    /// The quadratic model of `l` at `(x, u)`: value, gradients and Hessians.
    /// The default is central finite differences ([`fd::cost_quadratic`]).
    fn quadratize(&self, x: &VectorOf<X>, u: &VectorOf<U>) -> CostQuadratic<X, U> {
        fd::cost_quadratic(self, x, u)
    }

    /// [`RunningCost::quadratize`] written into `out`, the form the solvers call in their hot
    /// loops. The default copies the result of [`RunningCost::quadratize`].
    fn quadratize_into(&self, x: &VectorOf<X>, u: &VectorOf<U>, out: &mut CostQuadratic<X, U>) {
        *out = self.quadratize(x, u);
    }
}

/// The quadratic expansion of a running cost at one point.
#[derive(Clone, Debug, PartialEq)]
pub struct CostQuadratic<X: Dim, U: Dim>
where
    DefaultAllocator: Alloc<X, U>,
{
    /// `l(x, u)`.
    pub l: f64,
    /// `l_x`.
    pub lx: VectorOf<X>,
    /// `l_u`.
    pub lu: VectorOf<U>,
    /// `l_xx`.
    pub lxx: MatrixOf<X, X>,
    /// `l_uu`.
    pub luu: MatrixOf<U, U>,
    /// `l_ux`.
    pub lux: MatrixOf<U, X>,
}

impl<const NX: usize, const NU: usize> Copy for CostQuadratic<Const<NX>, Const<NU>> {}

impl<X: Dim, U: Dim> CostQuadratic<X, U>
where
    DefaultAllocator: Alloc<X, U>,
{
    /// All-zero terms of the given sizes (a workspace to be filled).
    pub fn zeros(x: X, u: U) -> Self {
        CostQuadratic {
            l: 0.0,
            lx: zeros(x),
            lu: zeros(u),
            lxx: zeros_mat(x, x),
            luu: zeros_mat(u, u),
            lux: zeros_mat(u, x),
        }
    }
}

/// A terminal cost `l_N(x)` (eq. 2); in IHMPC it is the quadratic model of the
/// infinite-horizon value function (§V). Unlike dynamics and running costs it need not be
/// `Sync`: it is often a short-lived view of a planner's value model.
pub trait TerminalCost<X: Dim>
where
    DefaultAllocator: Allocator<X> + Allocator<X, X>,
{
    /// `l_N(x)`.
    fn cost(&self, x: &VectorOf<X>) -> f64;

    /// `(l_N, l_Nx, l_Nxx)` at `x`, the initial condition of the backward pass.
    /// The default is central finite differences.
    fn quadratize(&self, x: &VectorOf<X>) -> (f64, VectorOf<X>, MatrixOf<X, X>) {
        fd::terminal_quadratic(self, x)
    }

    /// [`TerminalCost::quadratize`] with the gradient and Hessian written into `g` and `h`;
    /// returns `l_N`. The default copies the result of [`TerminalCost::quadratize`].
    fn quadratize_into(&self, x: &VectorOf<X>, g: &mut VectorOf<X>, h: &mut MatrixOf<X, X>) -> f64 {
        let (l, gx, hx) = self.quadratize(x);
        *g = gx;
        *h = hx;
        l
    }
}

/// The zero terminal cost (plain finite-horizon MPC).
#[derive(Clone, Copy, Debug, Default)]
pub struct NoTerminalCost;

impl<X: Dim> TerminalCost<X> for NoTerminalCost
where
    DefaultAllocator: Allocator<X> + Allocator<X, X>,
{
    fn cost(&self, _x: &VectorOf<X>) -> f64 {
        0.0
    }
    fn quadratize(&self, x: &VectorOf<X>) -> (f64, VectorOf<X>, MatrixOf<X, X>) {
        let d = x.shape_generic().0;
        (0.0, zeros(d), zeros_mat(d, d))
    }
    fn quadratize_into(&self, _x: &VectorOf<X>, g: &mut VectorOf<X>, h: &mut MatrixOf<X, X>) -> f64 {
        g.fill(0.0);
        h.fill(0.0);
        0.0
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

impl<const NX: usize> TerminalCost<Const<NX>> for QuadraticTerminal<NX> {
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
pub fn all_finite<R: Dim, C: Dim>(m: &MatrixOf<R, C>) -> bool
where
    DefaultAllocator: Allocator<R, C>,
{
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

impl<T, X: Dim, U: Dim> Dynamics<X, U> for &T
where
    T: Dynamics<X, U> + ?Sized,
    DefaultAllocator: Alloc<X, U>,
{
    fn dims(&self) -> (X, U) {
        (**self).dims()
    }
    fn step(&self, x: &VectorOf<X>, u: &VectorOf<U>) -> VectorOf<X> {
        (**self).step(x, u)
    }
    fn step_into(&self, x: &VectorOf<X>, u: &VectorOf<U>, out: &mut VectorOf<X>) {
        (**self).step_into(x, u, out)
    }
    fn linearize(&self, x: &VectorOf<X>, u: &VectorOf<U>) -> Linearization<X, U> {
        (**self).linearize(x, u)
    }
    fn contract_hessian(&self, x: &VectorOf<X>, u: &VectorOf<U>, w: &VectorOf<X>) -> Contraction<X, U> {
        (**self).contract_hessian(x, u, w)
    }
    fn contract_hessian_into(
        &self,
        x: &VectorOf<X>,
        u: &VectorOf<U>,
        w: &VectorOf<X>,
        out: &mut Contraction<X, U>,
    ) {
        (**self).contract_hessian_into(x, u, w, out)
    }
    fn linearize_into(&self, x: &VectorOf<X>, u: &VectorOf<U>, out: &mut Linearization<X, U>) {
        (**self).linearize_into(x, u, out)
    }
    fn jacobians_into(&self, x: &VectorOf<X>, u: &VectorOf<U>, out: &mut Linearization<X, U>) {
        (**self).jacobians_into(x, u, out)
    }
    fn jacobians_all_into(&self, xs: &[VectorOf<X>], us: &[VectorOf<U>], out: &mut [Linearization<X, U>]) {
        (**self).jacobians_all_into(xs, us, out)
    }
    fn is_affine(&self) -> bool {
        (**self).is_affine()
    }
}

impl<T, X: Dim, U: Dim> RunningCost<X, U> for &T
where
    T: RunningCost<X, U> + ?Sized,
    DefaultAllocator: Alloc<X, U>,
{
    fn cost(&self, x: &VectorOf<X>, u: &VectorOf<U>) -> f64 {
        (**self).cost(x, u)
    }
    fn quadratize(&self, x: &VectorOf<X>, u: &VectorOf<U>) -> CostQuadratic<X, U> {
        (**self).quadratize(x, u)
    }
    fn quadratize_into(&self, x: &VectorOf<X>, u: &VectorOf<U>, out: &mut CostQuadratic<X, U>) {
        (**self).quadratize_into(x, u, out)
    }
}

impl<T, X: Dim> TerminalCost<X> for &T
where
    T: TerminalCost<X> + ?Sized,
    DefaultAllocator: Allocator<X> + Allocator<X, X>,
{
    fn cost(&self, x: &VectorOf<X>) -> f64 {
        (**self).cost(x)
    }
    fn quadratize(&self, x: &VectorOf<X>) -> (f64, VectorOf<X>, MatrixOf<X, X>) {
        (**self).quadratize(x)
    }
    fn quadratize_into(&self, x: &VectorOf<X>, g: &mut VectorOf<X>, h: &mut MatrixOf<X, X>) -> f64 {
        (**self).quadratize_into(x, g, h)
    }
}
