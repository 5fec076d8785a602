//! A torque-limited pendulum swing-up: the small nonlinear test problem of the DDP solver.

use ihmpc::model::Const;
use ihmpc::model::{
    Contraction, CostQuadratic, Dynamics, Linearization, Matrix, RunningCost, TerminalCost, Vector,
};

/// Pendulum `theta'' = u - b theta' - (g/l) sin(theta)` (unit inertia), discretised by
/// semi-implicit Euler: `w+ = w + h (u - b w - (g/l) sin th)`, `th+ = th + h w+`. `theta = 0`
/// hangs down; the swing-up target is `theta = pi`. State `(theta, omega)`, control `u`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pendulum {
    /// Time step (s).
    pub h: f64,
    /// `g / l` (1/s^2).
    pub g_over_l: f64,
    /// Viscous damping (1/s).
    pub damping: f64,
    /// Weight of `(theta - pi)^2` per unit time.
    pub w_angle: f64,
    /// Weight of `omega^2` per unit time.
    pub w_velocity: f64,
    /// Weight of `u^2` per unit time.
    pub w_control: f64,
    /// Weight of the terminal cost `(theta - pi)^2 + 0.1 omega^2`.
    pub w_terminal: f64,
}

impl Default for Pendulum {
    fn default() -> Self {
        Pendulum {
            h: 0.05,
            g_over_l: 9.81,
            damping: 0.1,
            w_angle: 1.0,
            w_velocity: 0.1,
            w_control: 0.05,
            w_terminal: 100.0,
        }
    }
}

impl Dynamics<Const<2>, Const<1>> for Pendulum {
    fn step(&self, x: &Vector<2>, u: &Vector<1>) -> Vector<2> {
        let w = x[1] + self.h * (u[0] - self.damping * x[1] - self.g_over_l * x[0].sin());
        Vector::<2>::new(x[0] + self.h * w, w)
    }
    fn linearize(&self, x: &Vector<2>, u: &Vector<1>) -> Linearization<Const<2>, Const<1>> {
        let h = self.h;
        let dw_dth = -h * self.g_over_l * x[0].cos();
        let dw_dw = 1.0 - h * self.damping;
        Linearization {
            next: self.step(x, u),
            fx: Matrix::<2, 2>::new(1.0 + h * dw_dth, h * dw_dw, dw_dth, dw_dw),
            fu: Matrix::<2, 1>::new(h * h, h),
        }
    }
    fn contract_hessian(
        &self,
        x: &Vector<2>,
        _u: &Vector<1>,
        w: &Vector<2>,
    ) -> Contraction<Const<2>, Const<1>> {
        // Only d2/dtheta2 is non-zero: d2w+/dth2 = h (g/l) sin th, d2th+/dth2 = h^2 (g/l) sin th.
        let s = self.h * self.g_over_l * x[0].sin();
        let mut c = Contraction::zeros();
        c.xx[(0, 0)] = w[0] * self.h * s + w[1] * s;
        c
    }
}

impl RunningCost<Const<2>, Const<1>> for Pendulum {
    fn cost(&self, x: &Vector<2>, u: &Vector<1>) -> f64 {
        let e = x[0] - std::f64::consts::PI;
        0.5 * self.h * (self.w_angle * e * e + self.w_velocity * x[1] * x[1] + self.w_control * u[0] * u[0])
    }
    fn quadratize(&self, x: &Vector<2>, u: &Vector<1>) -> CostQuadratic<Const<2>, Const<1>> {
        let h = self.h;
        let e = x[0] - std::f64::consts::PI;
        CostQuadratic {
            l: RunningCost::cost(self, x, u),
            lx: Vector::<2>::new(h * self.w_angle * e, h * self.w_velocity * x[1]),
            lu: Vector::<1>::new(h * self.w_control * u[0]),
            lxx: Matrix::<2, 2>::new(h * self.w_angle, 0.0, 0.0, h * self.w_velocity),
            luu: Matrix::<1, 1>::new(h * self.w_control),
            lux: Matrix::zeros(),
        }
    }
}

impl TerminalCost<Const<2>> for Pendulum {
    fn cost(&self, x: &Vector<2>) -> f64 {
        let e = x[0] - std::f64::consts::PI;
        0.5 * self.w_terminal * (e * e + 0.1 * x[1] * x[1])
    }
    fn quadratize(&self, x: &Vector<2>) -> (f64, Vector<2>, Matrix<2, 2>) {
        let e = x[0] - std::f64::consts::PI;
        let w = self.w_terminal;
        (
            TerminalCost::cost(self, x),
            Vector::<2>::new(w * e, 0.1 * w * x[1]),
            Matrix::<2, 2>::new(w, 0.0, 0.0, 0.1 * w),
        )
    }
}
