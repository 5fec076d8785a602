//! The Levenberg-Marquardt solver of the penalty objective of §III-B.

use super::blocktri::{CyclicBlockCholesky, Slot};
use super::invdyn::{self, InverseDynamics};
use super::ring::successor_into;
use super::{Closure, ControlDerivative, CycleOptions, LimitCycle, Ring, StageReport, StopReason};
use crate::ddp::kernels::component_mul_into;
use crate::error::{Error, Result};
use crate::model::{
    Alloc, Contraction, CostQuadratic, DefaultAllocator, Dim, Dynamics, Linearization, MatrixOf, RunningCost,
    VectorOf, zeros, zeros_mat,
};
use std::time::Instant;

/// One ring point evaluated: the implicit control and what depends on it.
#[derive(Clone, Debug)]
struct Point<X: Dim, U: Dim>
where
    DefaultAllocator: Alloc<X, U>,
{
    id: InverseDynamics<X, U>,
    psi: VectorOf<X>,
    cost: f64,
}

/// The Levenberg-Marquardt optimiser of the penalty objective
/// `sum_i [ l(x(i), u(i)) + lambda |W psi(i)|^2 ]` over the ring (§III-B), with its
/// workspace, sized once by the ring and the model: no step allocates, for compile-time and
/// run-time sizes alike, once the model's in-place methods (`step_into`, `linearize_into`,
/// `quadratize_into`, `contract_hessian_into`) allocate nothing.
///
/// [`super::optimize`] drives it through the `lambda` continuation; a caller wanting full
/// control runs [`CycleOptimizer::run_stage`] itself.
pub struct CycleOptimizer<X: Dim, U: Dim>
where
    DefaultAllocator: Alloc<X, U>,
{
    opts: CycleOptions<X, U>,
    /// 1 on the shift coordinates that are optimised.
    mask: VectorOf<X>,
    free_shift: bool,
    states: Vec<VectorOf<X>>,
    shift: VectorOf<X>,
    points: Vec<Point<X, U>>,
    trial_states: Vec<VectorOf<X>>,
    trial_shift: VectorOf<X>,
    trial_points: Vec<Point<X, U>>,
    /// Gradient and step, in the solver's block order.
    grad: Vec<VectorOf<X>>,
    step: Vec<VectorOf<X>>,
    system: CyclicBlockCholesky<X>,
    /// The temporaries of every iteration, sized once.
    scratch: Scratch<X, U>,
}

/// The temporaries of [`CycleOptimizer`]'s evaluations and assembly, sized once by the model,
/// so that no iteration allocates whatever the kind of sizes.
struct Scratch<X: Dim, U: Dim>
where
    DefaultAllocator: Alloc<X, U>,
{
    inverse_dynamics: invdyn::Scratch<X, U>,
    /// `W^2` as a vector and as a diagonal matrix; the shift mask and its complement as
    /// diagonal matrices; the identity.
    w2: VectorOf<X>,
    w2m: MatrixOf<X, X>,
    mask: MatrixOf<X, X>,
    fixed: MatrixOf<X, X>,
    eye: MatrixOf<X, X>,
    /// A successor state; `W^2 psi`; the gradients of a point's two states.
    next: VectorOf<X>,
    wpsi: VectorOf<X>,
    ga: VectorOf<X>,
    gb: VectorOf<X>,
    gv: VectorOf<X>,
    q: CostQuadratic<X, U>,
    ct: Contraction<X, U>,
    du_a: MatrixOf<U, X>,
    du_b: MatrixOf<U, X>,
    luu_a: MatrixOf<U, X>,
    luu_b: MatrixOf<U, X>,
    ja: MatrixOf<X, X>,
    jb: MatrixOf<X, X>,
    haa: MatrixOf<X, X>,
    hab: MatrixOf<X, X>,
    hbb: MatrixOf<X, X>,
    m1: MatrixOf<X, X>,
    m2: MatrixOf<X, X>,
}

impl<X: Dim, U: Dim> Scratch<X, U>
where
    DefaultAllocator: Alloc<X, U>,
{
    fn new(weights: &VectorOf<X>, mask: &VectorOf<X>, xd: X, ud: U) -> Self {
        let w2 = weights.component_mul(weights);
        Scratch {
            inverse_dynamics: invdyn::Scratch::new(xd, ud),
            w2m: MatrixOf::<X, X>::from_diagonal(&w2),
            w2,
            mask: MatrixOf::<X, X>::from_diagonal(mask),
            fixed: MatrixOf::<X, X>::from_diagonal(&mask.map(|m| 1.0 - m)),
            eye: MatrixOf::<X, X>::identity_generic(xd, xd),
            next: zeros(xd),
            wpsi: zeros(xd),
            ga: zeros(xd),
            gb: zeros(xd),
            gv: zeros(xd),
            q: CostQuadratic::zeros(xd, ud),
            ct: Contraction::zeros_of(xd, ud),
            du_a: zeros_mat(ud, xd),
            du_b: zeros_mat(ud, xd),
            luu_a: zeros_mat(ud, xd),
            luu_b: zeros_mat(ud, xd),
            ja: zeros_mat(xd, xd),
            jb: zeros_mat(xd, xd),
            haa: zeros_mat(xd, xd),
            hab: zeros_mat(xd, xd),
            hbb: zeros_mat(xd, xd),
            m1: zeros_mat(xd, xd),
            m2: zeros_mat(xd, xd),
        }
    }
}

impl<X: Dim, U: Dim> CycleOptimizer<X, U>
where
    DefaultAllocator: Alloc<X, U>,
{
    /// A solver starting from `init` (and, optionally, warm-start controls for the inverse
    /// dynamics), with the ring evaluated: an error if the options or the ring are invalid
    /// or of another size than the model, or if the model or the cost is not finite on the
    /// ring.
    pub fn new<D, C>(
        d: &D,
        c: &C,
        init: &Ring<X>,
        init_controls: Option<&[VectorOf<U>]>,
        opts: &CycleOptions<X, U>,
    ) -> Result<Self>
    where
        D: Dynamics<X, U> + ?Sized,
        C: RunningCost<X, U> + ?Sized,
    {
        let (xd, ud) = d.dims();
        let (nx, nu) = (xd.value(), ud.value());
        opts.validate_for(nx, nu)?;
        if init.shift.len() != nx {
            return Err(Error::Dimension {
                field: "init.shift".into(),
                expected: nx,
                got: init.shift.len(),
            });
        }
        init.validate("init")?;
        let n = init.len();
        let mut mask = zeros(xd);
        match &opts.closure {
            Closure::Exact => {
                if init.shift.iter().any(|v| *v != 0.0) {
                    return Err(Error::invalid(
                        "init.shift",
                        "must be zero for an exact closure (use a fixed or free shift)",
                    ));
                }
            }
            Closure::Fixed => {}
            Closure::Free(coords) => {
                for &c in coords {
                    mask[c] = 1.0;
                }
                if let Some(j) = (0..nx).find(|&j| mask[j] == 0.0 && init.shift[j] != 0.0) {
                    return Err(Error::invalid(
                        format!("init.shift[{j}]"),
                        "non-zero on a coordinate whose shift is not optimised",
                    ));
                }
            }
        }
        let free_shift = mask.iter().any(|v| *v != 0.0);
        let mut u0 = vec![zeros(ud); n];
        if let Some(uc) = init_controls {
            if uc.len() != n {
                return Err(Error::Dimension {
                    field: "init_controls".into(),
                    expected: n,
                    got: uc.len(),
                });
            }
            for (i, u) in uc.iter().enumerate() {
                if u.len() != nu {
                    return Err(Error::Dimension {
                        field: format!("init_controls[{i}]"),
                        expected: nu,
                        got: u.len(),
                    });
                }
                if u.iter().any(|v| !v.is_finite()) {
                    return Err(Error::invalid(
                        format!("init_controls[{i}]"),
                        "not a finite number",
                    ));
                }
            }
            u0.clone_from_slice(uc);
        }
        let points: Vec<Point<X, U>> = u0
            .iter()
            .map(|u| Point {
                id: InverseDynamics {
                    u: u.clone(),
                    lin: Linearization::zeros(xd, ud),
                    free: u.map(|_| true),
                    iterations: 0,
                    converged: false,
                },
                psi: zeros(xd),
                cost: 0.0,
            })
            .collect();
        let nb = if free_shift { 2 } else { 1 };
        let system = CyclicBlockCholesky::new(xd, n - 1, nb);
        let blocks = system.blocks();
        let mut me = CycleOptimizer {
            opts: opts.clone(),
            mask: mask.clone(),
            free_shift,
            states: init.states.clone(),
            shift: init.shift.clone(),
            trial_states: init.states.clone(),
            trial_shift: init.shift.clone(),
            trial_points: points.clone(),
            points,
            grad: vec![zeros(xd); blocks],
            step: vec![zeros(xd); blocks],
            system,
            scratch: Scratch::new(&opts.inverse_dynamics.weights, &mask, xd, ud),
        };
        if let Err(i) = me.evaluate_trial(d, c) {
            return Err(Error::NonFinite(format!(
                "the model or the cost at point {i} of the initial ring"
            )));
        }
        me.accept_trial();
        Ok(me)
    }

    /// The current ring.
    pub fn ring(&self) -> Ring<X> {
        Ring::with_shift(self.states.clone(), self.shift.clone())
    }

    /// The limit cycle at the current (last accepted) ring.
    pub fn cycle(&self) -> LimitCycle<X, U> {
        let mut out = LimitCycle {
            states: self.states.clone(),
            controls: self.points.iter().map(|p| p.id.u.clone()).collect(),
            shift: self.shift.clone(),
            costs: self.points.iter().map(|p| p.cost).collect(),
            residuals: self.points.iter().map(|p| p.psi.clone()).collect(),
            average_cost: 0.0,
            max_dynamics_residual: 0.0,
        };
        out.summarise();
        out
    }

    /// Inverse dynamics, costs and residuals at the trial ring, warm-started from the current
    /// controls. `Err(i)` names the first point with a non-finite value.
    fn evaluate_trial<D, C>(&mut self, d: &D, c: &C) -> std::result::Result<(), usize>
    where
        D: Dynamics<X, U> + ?Sized,
        C: RunningCost<X, U> + ?Sized,
    {
        let n = self.trial_states.len();
        let xn = &mut self.scratch.next;
        for i in 0..n {
            successor_into(&self.trial_states, &self.trial_shift, i, xn);
            let x = &self.trial_states[i];
            let p = &mut self.trial_points[i];
            let (u0, opts) = (&self.points[i].id.u, &self.opts.inverse_dynamics);
            invdyn::solve_into(d, x, xn, u0, opts, &mut p.id, &mut self.scratch.inverse_dynamics);
            p.psi.copy_from(xn);
            p.psi -= &p.id.lin.next;
            p.cost = c.cost(x, &p.id.u);
            if !(p.id.is_finite() && p.cost.is_finite()) {
                return Err(i);
            }
        }
        Ok(())
    }

    fn accept_trial(&mut self) {
        std::mem::swap(&mut self.states, &mut self.trial_states);
        std::mem::swap(&mut self.points, &mut self.trial_points);
        std::mem::swap(&mut self.shift, &mut self.trial_shift);
    }

    /// Penalty objective of `points` (`tmp`: scratch).
    fn penalty(points: &[Point<X, U>], w2: &VectorOf<X>, tmp: &mut VectorOf<X>, lambda: f64) -> f64 {
        let mut total = -0.0;
        for p in points {
            component_mul_into(tmp, &p.psi, w2);
            total += p.cost + lambda * p.psi.dot(tmp);
        }
        total
    }

    /// Penalty objective at the current points.
    fn objective(&mut self, lambda: f64) -> f64 {
        Self::penalty(&self.points, &self.scratch.w2, &mut self.scratch.wpsi, lambda)
    }

    fn trial_objective(&mut self, lambda: f64) -> f64 {
        Self::penalty(
            &self.trial_points,
            &self.scratch.w2,
            &mut self.scratch.wpsi,
            lambda,
        )
    }

    #[inline]
    fn slot(&self, i: usize) -> Slot {
        if i + 1 < self.states.len() {
            Slot::Chain(i)
        } else {
            Slot::Border(0)
        }
    }

    /// Gradient and Gauss-Newton Hessian of the penalty objective at the current points,
    /// assembled into `self.grad` and `self.system`. Returns `false` on a non-finite value.
    fn assemble<D, C>(&mut self, d: &D, c: &C, lambda: f64) -> bool
    where
        D: Dynamics<X, U> + ?Sized,
        C: RunningCost<X, U> + ?Sized,
    {
        let n = self.states.len();
        let w = &self.opts.inverse_dynamics.weights;
        let t = &mut self.scratch;
        self.system.clear();
        self.grad.iter_mut().for_each(|g| g.fill(0.0));
        let two_lambda = 2.0 * lambda;
        for i in 0..n {
            let p = &self.points[i];
            let x = &self.states[i];
            let lin = &p.id.lin;
            let ids = &mut t.inverse_dynamics;
            component_mul_into(&mut t.wpsi, &p.psi, &t.w2);
            match self.opts.control_derivative {
                ControlDerivative::GaussNewton => {
                    invdyn::control_derivatives_into(&p.id, w, None, &mut t.du_a, &mut t.du_b, ids)
                }
                ControlDerivative::Exact => {
                    d.contract_hessian_into(x, &p.id.u, &t.wpsi, &mut t.ct);
                    let contraction = Some((&t.ct.uu, &t.ct.ux));
                    invdyn::control_derivatives_into(&p.id, w, contraction, &mut t.du_a, &mut t.du_b, ids)
                }
            };
            // Total Jacobians of psi = b - f(a, u(a, b)): ja = -f_x - f_u du_a, jb = I - f_u du_b.
            lin.fu.mul_to(&t.du_a, &mut t.m1);
            t.ja.copy_from(&lin.fx);
            t.ja.neg_mut();
            t.ja -= &t.m1;
            lin.fu.mul_to(&t.du_b, &mut t.m1);
            t.jb.copy_from(&t.eye);
            t.jb -= &t.m1;
            c.quadratize_into(x, &p.id.u, &mut t.q);
            let q = &t.q;
            // ga = l_x + du_a^T l_u + 2 lambda ja^T W^2 psi; gb = du_b^T l_u + 2 lambda jb^T W^2 psi.
            t.ga.copy_from(&q.lx);
            t.du_a.tr_mul_to(&q.lu, &mut t.gv);
            t.ga += &t.gv;
            t.ja.tr_mul_to(&t.wpsi, &mut t.gv);
            t.gv *= two_lambda;
            t.ga += &t.gv;
            t.du_b.tr_mul_to(&q.lu, &mut t.gb);
            t.jb.tr_mul_to(&t.wpsi, &mut t.gv);
            t.gv *= two_lambda;
            t.gb += &t.gv;
            // Cost Hessian through the linear control map u = u0 + du_a da + du_b db.
            q.luu.mul_to(&t.du_a, &mut t.luu_a);
            q.luu.mul_to(&t.du_b, &mut t.luu_b);
            // haa = l_xx + du_a^T l_ux + l_ux^T du_a + du_a^T luu_a + 2 lambda ja^T W^2 ja.
            t.haa.copy_from(&q.lxx);
            t.du_a.tr_mul_to(&q.lux, &mut t.m1);
            t.haa += &t.m1;
            q.lux.tr_mul_to(&t.du_a, &mut t.m1);
            t.haa += &t.m1;
            t.du_a.tr_mul_to(&t.luu_a, &mut t.m1);
            t.haa += &t.m1;
            t.w2m.mul_to(&t.ja, &mut t.m2);
            t.ja.tr_mul_to(&t.m2, &mut t.m1);
            t.m1 *= two_lambda;
            t.haa += &t.m1;
            // hab = l_ux^T du_b + du_a^T luu_b + 2 lambda ja^T W^2 jb.
            q.lux.tr_mul_to(&t.du_b, &mut t.hab);
            t.du_a.tr_mul_to(&t.luu_b, &mut t.m1);
            t.hab += &t.m1;
            t.w2m.mul_to(&t.jb, &mut t.m2);
            t.ja.tr_mul_to(&t.m2, &mut t.m1);
            t.m1 *= two_lambda;
            t.hab += &t.m1;
            // hbb = du_b^T luu_b + 2 lambda jb^T W^2 jb (W^2 jb is still in m2).
            t.du_b.tr_mul_to(&t.luu_b, &mut t.hbb);
            t.jb.tr_mul_to(&t.m2, &mut t.m1);
            t.m1 *= two_lambda;
            t.hbb += &t.m1;
            let ok = [t.ga.iter(), t.gb.iter()]
                .into_iter()
                .flatten()
                .all(|v| v.is_finite())
                && [t.haa.iter(), t.hab.iter(), t.hbb.iter()]
                    .into_iter()
                    .flatten()
                    .all(|v| v.is_finite());
            if !ok {
                return false;
            }
            let slot = |i: usize| {
                if i + 1 < n {
                    Slot::Chain(i)
                } else {
                    Slot::Border(0)
                }
            };
            let (sa, sb) = (slot(i), slot((i + 1) % n));
            let (ia, ib) = (self.system.index(sa), self.system.index(sb));
            self.grad[ia] += &t.ga;
            self.grad[ib] += &t.gb;
            self.system.add(sa, sa, &t.haa);
            self.system.add(sb, sb, &t.hbb);
            // The block (b, a) is hab^T: stored as (a, b) = hab, transposed by `add`.
            self.system.add(sa, sb, &t.hab);
            if self.free_shift && i + 1 == n {
                let ss = Slot::Border(1);
                let is = self.system.index(ss);
                t.mask.mul_to(&t.gb, &mut t.gv);
                self.grad[is] += &t.gv;
                t.mask.mul_to(&t.hbb, &mut t.m1);
                t.m1.mul_to(&t.mask, &mut t.m2);
                self.system.add(ss, ss, &t.m2);
                self.system.add(ss, sb, &t.m1);
                t.hab.transpose_to(&mut t.m2);
                t.mask.mul_to(&t.m2, &mut t.m1);
                self.system.add(ss, sa, &t.m1);
            }
        }
        if self.free_shift {
            // Coordinates of the shift that are not optimised: unit diagonal, zero gradient.
            self.system.add(Slot::Border(1), Slot::Border(1), &t.fixed);
        }
        true
    }

    fn gradient_norm(&self) -> f64 {
        self.grad.iter().map(|g| g.amax()).fold(0.0, f64::max)
    }

    fn max_residual(&self) -> f64 {
        self.points.iter().map(|p| p.psi.norm()).fold(0.0, f64::max)
    }

    fn average_cost(&self) -> f64 {
        self.points.iter().map(|p| p.cost).sum::<f64>() / self.points.len() as f64
    }

    /// Write `current + step` into the trial ring.
    fn apply_step(&mut self) {
        let n = self.states.len();
        for i in 0..n {
            let k = self.system.index(self.slot(i));
            self.trial_states[i].copy_from(&self.states[i]);
            self.trial_states[i] += &self.step[k];
        }
        self.trial_shift.copy_from(&self.shift);
        if self.free_shift {
            let k = self.system.index(Slot::Border(1));
            component_mul_into(&mut self.scratch.gv, &self.step[k], &self.mask);
            self.trial_shift += &self.scratch.gv;
        }
    }

    /// One stage of the continuation: Levenberg-Marquardt on the penalty objective with
    /// weight `lambda`, from the current ring, until a convergence test, the iteration limit
    /// or the `deadline`. The ring is re-evaluated first (the model may have changed since the
    /// last stage); if that fails, or `lambda` is not positive and finite, the previous ring
    /// is kept and the stage reports [`StopReason::NonFinite`].
    pub fn run_stage<D, C>(
        &mut self,
        d: &D,
        c: &C,
        lambda: f64,
        stage: usize,
        deadline: Option<Instant>,
    ) -> StageReport
    where
        D: Dynamics<X, U> + ?Sized,
        C: RunningCost<X, U> + ?Sized,
    {
        let t0 = Instant::now();
        let mut rep = StageReport {
            stage,
            lambda,
            iterations: 0,
            accepted: 0,
            non_finite_trials: 0,
            objective: f64::NAN,
            gradient_norm: f64::NAN,
            average_cost: f64::NAN,
            max_dynamics_residual: f64::NAN,
            damping: 0.0,
            stop: StopReason::NonFinite,
            seconds: 0.0,
        };
        let finish = |me: &Self, mut rep: StageReport, stop: StopReason, f: f64, mu: f64| {
            rep.stop = stop;
            rep.objective = f;
            rep.gradient_norm = me.gradient_norm();
            rep.average_cost = me.average_cost();
            rep.max_dynamics_residual = me.max_residual();
            rep.damping = mu;
            rep.seconds = t0.elapsed().as_secs_f64();
            rep
        };
        // Re-evaluate (warm-started) at the current ring.
        for (t, x) in self.trial_states.iter_mut().zip(&self.states) {
            t.copy_from(x);
        }
        self.trial_shift.copy_from(&self.shift);
        let valid = lambda.is_finite() && lambda > 0.0;
        if !valid || self.evaluate_trial(d, c).is_err() {
            let f = self.objective(if valid { lambda } else { 0.0 });
            return finish(self, rep, StopReason::NonFinite, f, 0.0);
        }
        self.accept_trial();
        if !self.assemble(d, c, lambda) {
            // Restore the previous evaluation (the states are unchanged).
            self.accept_trial();
            let f = self.objective(lambda);
            return finish(self, rep, StopReason::NonFinite, f, 0.0);
        }
        let mut f = self.objective(lambda);
        // Initial damping relative to the Hessian's scale (Madsen-Nielsen).
        let diag_max = self
            .system
            .d
            .iter()
            .chain(self.system.g.iter().flatten())
            .map(|m| m.diagonal().amax())
            .fold(0.0, f64::max);
        let mu_floor = 1e-15 * diag_max.max(f64::MIN_POSITIVE);
        let mu_max = 1e16 * diag_max.max(1.0);
        let mut mu = 1e-6 * diag_max.max(f64::MIN_POSITIVE);
        let mut nu = 2.0;
        loop {
            if rep.iterations >= self.opts.max_iterations {
                return finish(self, rep, StopReason::MaxIterations, f, mu);
            }
            if deadline.is_some_and(|t| Instant::now() >= t) {
                return finish(self, rep, StopReason::TimeBudget, f, mu);
            }
            if self.gradient_norm() <= self.opts.gradient_tolerance * f.abs().max(1.0) {
                return finish(self, rep, StopReason::Gradient, f, mu);
            }
            if mu > mu_max {
                return finish(self, rep, StopReason::NoProgress, f, mu);
            }
            rep.iterations += 1;
            if !self.system.factor(mu) {
                mu *= nu;
                nu *= 2.0;
                continue;
            }
            for (s, g) in self.step.iter_mut().zip(&self.grad) {
                s.copy_from(g);
                s.neg_mut();
            }
            self.system.solve(&mut self.step);
            let gd: f64 = self.step.iter().zip(&self.grad).map(|(s, g)| s.dot(g)).sum();
            let predicted = -(gd + 0.5 * self.system.quadratic_form(&self.step));
            let step_norm = self.step.iter().map(|s| s.amax()).fold(0.0, f64::max);
            let x_norm = self
                .states
                .iter()
                .map(|s| s.amax())
                .fold(self.shift.amax(), f64::max);
            if !step_norm.is_finite() {
                mu *= nu;
                nu *= 2.0;
                continue;
            }
            if step_norm <= self.opts.step_tolerance * (1.0 + x_norm) {
                return finish(self, rep, StopReason::Step, f, mu);
            }
            self.apply_step();
            let trial_ok = self.evaluate_trial(d, c).is_ok();
            let ft = if trial_ok {
                self.trial_objective(lambda)
            } else {
                f64::NAN
            };
            if !ft.is_finite() {
                rep.non_finite_trials += 1;
            }
            let actual = f - ft;
            if ft.is_finite() && actual > 0.0 && predicted > 0.0 {
                self.accept_trial();
                if !self.assemble(d, c, lambda) {
                    // Non-finite derivatives at the new ring: go back to the previous one.
                    self.accept_trial();
                    let ok = self.assemble(d, c, lambda);
                    debug_assert!(ok);
                    rep.non_finite_trials += 1;
                    mu *= nu;
                    nu *= 2.0;
                    continue;
                }
                rep.accepted += 1;
                f = ft;
                let rho = actual / predicted;
                mu = (mu * (1.0f64 / 3.0).max(1.0 - (2.0 * rho - 1.0).powi(3))).max(mu_floor);
                nu = 2.0;
                let tol = self.opts.objective_tolerance * f.abs().max(f64::MIN_POSITIVE);
                if actual <= tol && predicted <= tol {
                    return finish(self, rep, StopReason::Objective, f, mu);
                }
            } else {
                mu *= nu;
                nu *= 2.0;
            }
        }
    }
}

/// The penalty objective `sum_i [ l(x(i), u(i)) + lambda |W psi(i)|^2 ]` of §III-B at a ring,
/// with its gradient (the one the solver uses): a diagnostic for derivative checks.
#[derive(Clone, Debug, PartialEq)]
pub struct PenaltyEvaluation<X: Dim>
where
    DefaultAllocator: crate::model::Allocator<X>,
{
    /// The objective.
    pub objective: f64,
    /// Its gradient with respect to each ring state.
    pub gradient: Vec<VectorOf<X>>,
    /// Its gradient with respect to the shift (zero on coordinates that are not optimised).
    pub shift_gradient: VectorOf<X>,
}

/// Evaluate [`PenaltyEvaluation`] at `ring` (controls by inverse dynamics from zero).
pub fn penalty_objective<D, C, X: Dim, U: Dim>(
    d: &D,
    c: &C,
    ring: &Ring<X>,
    lambda: f64,
    opts: &CycleOptions<X, U>,
) -> Result<PenaltyEvaluation<X>>
where
    D: Dynamics<X, U> + ?Sized,
    C: RunningCost<X, U> + ?Sized,
    DefaultAllocator: Alloc<X, U>,
{
    if !(lambda.is_finite() && lambda > 0.0) {
        return Err(Error::invalid(
            "lambda",
            format!("must be positive and finite, got {lambda}"),
        ));
    }
    let mut opt = CycleOptimizer::new(d, c, ring, None, opts)?;
    if !opt.assemble(d, c, lambda) {
        return Err(Error::NonFinite(
            "the derivatives of the penalty objective".into(),
        ));
    }
    let n = ring.len();
    let gradient = (0..n)
        .map(|i| opt.grad[opt.system.index(opt.slot(i))].clone())
        .collect();
    let shift_gradient = if opt.free_shift {
        opt.grad[opt.system.index(Slot::Border(1))].clone()
    } else {
        opt.shift.map(|_| 0.0)
    };
    Ok(PenaltyEvaluation {
        objective: opt.objective(lambda),
        gradient,
        shift_gradient,
    })
}
