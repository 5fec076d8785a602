//! A compile-time-sized model seen through run-time sizes: [`RuntimeSized`] wraps a model of
//! `Const` dimensions as one of `Dyn` dimensions, so that the solvers' runtime-sized path can be
//! checked bit for bit against the fixed-size one, and a fixed-size model can join code written
//! for models whose sizes come from a file.

use super::{
    Const, Contraction, CostQuadratic, Dynamics, Linearization, MatrixOf, RunningCost, TerminalCost, Vector,
    VectorOf,
};
use nalgebra::Dyn;

/// `model` with its vectors and matrices of `Dyn` size (`NX` states, `NU` controls). Each
/// call copies its arguments into stack vectors, calls the wrapped model and copies the
/// results out: the numbers are the wrapped model's, and nothing is allocated.
///
/// A vector of the wrong length reads as NaN in the missing entries (the solvers check sizes
/// before they call a model, so this only guards against misuse).
#[derive(Clone, Copy, Debug)]
pub struct RuntimeSized<M, const NX: usize, const NU: usize> {
    /// The wrapped model.
    pub model: M,
}

impl<M, const NX: usize, const NU: usize> RuntimeSized<M, NX, NU> {
    /// Wrap `model`.
    pub fn new(model: M) -> Self {
        RuntimeSized { model }
    }
}

/// The first `N` entries of `v` as a stack vector (NaN where `v` is too short).
fn fixed<const N: usize>(v: &VectorOf<Dyn>) -> Vector<N> {
    match v.as_slice().get(..N) {
        Some(head) => Vector::<N>::from_column_slice(head),
        None => Vector::<N>::from_fn(|i, _| v.get(i).copied().unwrap_or(f64::NAN)),
    }
}

/// Copy `src` into `dst`, resizing `dst` if it does not have `src`'s shape.
fn copy_into<const R: usize, const C: usize>(dst: &mut MatrixOf<Dyn, Dyn>, src: &super::Matrix<R, C>) {
    if dst.shape() != (R, C) {
        *dst = MatrixOf::<Dyn, Dyn>::zeros(R, C);
    }
    dst.copy_from_slice(src.as_slice());
}

/// Copy `src` into the vector `dst`, resizing `dst` if needed.
fn copy_vec<const N: usize>(dst: &mut VectorOf<Dyn>, src: &Vector<N>) {
    if dst.len() != N {
        *dst = VectorOf::<Dyn>::zeros(N);
    }
    dst.copy_from_slice(src.as_slice());
}

impl<M, const NX: usize, const NU: usize> Dynamics<Dyn, Dyn> for RuntimeSized<M, NX, NU>
where
    M: Dynamics<Const<NX>, Const<NU>>,
{
    fn dims(&self) -> (Dyn, Dyn) {
        (Dyn(NX), Dyn(NU))
    }
    fn step(&self, x: &VectorOf<Dyn>, u: &VectorOf<Dyn>) -> VectorOf<Dyn> {
        let mut out = VectorOf::<Dyn>::zeros(NX);
        self.step_into(x, u, &mut out);
        out
    }
    fn step_into(&self, x: &VectorOf<Dyn>, u: &VectorOf<Dyn>, out: &mut VectorOf<Dyn>) {
        let mut next = Vector::<NX>::zeros();
        self.model.step_into(&fixed(x), &fixed(u), &mut next);
        copy_vec(out, &next);
    }
    fn linearize(&self, x: &VectorOf<Dyn>, u: &VectorOf<Dyn>) -> Linearization<Dyn, Dyn> {
        let mut out = Linearization::zeros(Dyn(NX), Dyn(NU));
        self.linearize_into(x, u, &mut out);
        out
    }
    fn linearize_into(&self, x: &VectorOf<Dyn>, u: &VectorOf<Dyn>, out: &mut Linearization<Dyn, Dyn>) {
        let mut lin = Linearization::zeros(Const::<NX>, Const::<NU>);
        self.model.linearize_into(&fixed(x), &fixed(u), &mut lin);
        copy_vec(&mut out.next, &lin.next);
        copy_into(&mut out.fx, &lin.fx);
        copy_into(&mut out.fu, &lin.fu);
    }
    fn contract_hessian(
        &self,
        x: &VectorOf<Dyn>,
        u: &VectorOf<Dyn>,
        w: &VectorOf<Dyn>,
    ) -> Contraction<Dyn, Dyn> {
        let mut out = Contraction::zeros_of(Dyn(NX), Dyn(NU));
        self.contract_hessian_into(x, u, w, &mut out);
        out
    }
    fn contract_hessian_into(
        &self,
        x: &VectorOf<Dyn>,
        u: &VectorOf<Dyn>,
        w: &VectorOf<Dyn>,
        out: &mut Contraction<Dyn, Dyn>,
    ) {
        let mut c = Contraction::zeros_of(Const::<NX>, Const::<NU>);
        self.model
            .contract_hessian_into(&fixed(x), &fixed(u), &fixed(w), &mut c);
        copy_into(&mut out.xx, &c.xx);
        copy_into(&mut out.uu, &c.uu);
        copy_into(&mut out.ux, &c.ux);
    }
    fn is_affine(&self) -> bool {
        self.model.is_affine()
    }
}

impl<M, const NX: usize, const NU: usize> RunningCost<Dyn, Dyn> for RuntimeSized<M, NX, NU>
where
    M: RunningCost<Const<NX>, Const<NU>>,
{
    fn cost(&self, x: &VectorOf<Dyn>, u: &VectorOf<Dyn>) -> f64 {
        self.model.cost(&fixed(x), &fixed(u))
    }
    fn quadratize(&self, x: &VectorOf<Dyn>, u: &VectorOf<Dyn>) -> CostQuadratic<Dyn, Dyn> {
        let mut out = CostQuadratic::zeros(Dyn(NX), Dyn(NU));
        self.quadratize_into(x, u, &mut out);
        out
    }
    fn quadratize_into(&self, x: &VectorOf<Dyn>, u: &VectorOf<Dyn>, out: &mut CostQuadratic<Dyn, Dyn>) {
        let mut q = CostQuadratic::zeros(Const::<NX>, Const::<NU>);
        self.model.quadratize_into(&fixed(x), &fixed(u), &mut q);
        out.l = q.l;
        copy_vec(&mut out.lx, &q.lx);
        copy_vec(&mut out.lu, &q.lu);
        copy_into(&mut out.lxx, &q.lxx);
        copy_into(&mut out.luu, &q.luu);
        copy_into(&mut out.lux, &q.lux);
    }
}

impl<M, const NX: usize, const NU: usize> TerminalCost<Dyn> for RuntimeSized<M, NX, NU>
where
    M: TerminalCost<Const<NX>>,
{
    fn cost(&self, x: &VectorOf<Dyn>) -> f64 {
        self.model.cost(&fixed(x))
    }
    fn quadratize(&self, x: &VectorOf<Dyn>) -> (f64, VectorOf<Dyn>, MatrixOf<Dyn, Dyn>) {
        let (mut g, mut h) = (VectorOf::<Dyn>::zeros(NX), MatrixOf::<Dyn, Dyn>::zeros(NX, NX));
        let l = self.quadratize_into(x, &mut g, &mut h);
        (l, g, h)
    }
    fn quadratize_into(&self, x: &VectorOf<Dyn>, g: &mut VectorOf<Dyn>, h: &mut MatrixOf<Dyn, Dyn>) -> f64 {
        let (mut gf, mut hf) = (Vector::<NX>::zeros(), super::Matrix::<NX, NX>::zeros());
        let l = self.model.quadratize_into(&fixed(x), &mut gf, &mut hf);
        copy_vec(g, &gf);
        copy_into(h, &hf);
        l
    }
}
