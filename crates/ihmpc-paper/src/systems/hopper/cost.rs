//! The hopping task cost of paper §VII-B.

use super::{Hopper, NU, NX};
use ihmpc::model::Const;
use ihmpc::model::{CostQuadratic, Matrix, RunningCost, Vector};

/// The running cost `w_speed (vx_com - target_speed)^2 + w_height (z_com - target_height)^2 +
/// w_control |u|^2` per control step (paper §VII-B: weights 10, 0.1, 0.01, targets 1 m/s and
/// 1 m; the paper writes `y` for horizontal and `x` for vertical).
///
/// [`RunningCost::quadratize`] is the Gauss-Newton model: exact value and gradient, Hessian
/// `2 sum_i w_i grad r_i grad r_i^T` for the residuals `r = (vx_com - v*, z_com - z*)` (the
/// terms with second derivatives of the centre of mass are dropped, which keeps it positive
/// semidefinite); the control part is exact.
#[derive(Clone, Debug)]
pub struct HopperCost {
    /// The model whose centre of mass is measured.
    pub hopper: Hopper,
    /// Target horizontal centre-of-mass speed (m/s).
    pub target_speed: f64,
    /// Target centre-of-mass height (m).
    pub target_height: f64,
    /// Weight of the speed error.
    pub w_speed: f64,
    /// Weight of the height error.
    pub w_height: f64,
    /// Weight of the squared torques.
    pub w_control: f64,
}

impl HopperCost {
    /// The paper's task cost for `hopper`.
    pub fn paper(hopper: &Hopper) -> Self {
        HopperCost {
            hopper: hopper.clone(),
            target_speed: 1.0,
            target_height: 1.0,
            w_speed: 10.0,
            w_height: 0.1,
            w_control: 0.01,
        }
    }
}

impl RunningCost<Const<NX>, Const<NU>> for HopperCost {
    fn cost(&self, x: &Vector<NX>, u: &Vector<NU>) -> f64 {
        let (p, v) = self.hopper.com(x);
        let ev = v[0] - self.target_speed;
        let ez = p[1] - self.target_height;
        self.w_speed * ev * ev + self.w_height * ez * ez + self.w_control * u.norm_squared()
    }

    fn quadratize(&self, x: &Vector<NX>, u: &Vector<NU>) -> CostQuadratic<Const<NX>, Const<NU>> {
        let (val, jac) = self.hopper.com_jacobian(x);
        let ev = val[2] - self.target_speed;
        let ez = val[1] - self.target_height;
        let gv = jac.row(2).transpose();
        let gz = jac.row(1).transpose();
        let l = self.w_speed * ev * ev + self.w_height * ez * ez + self.w_control * u.norm_squared();
        let lx = gv * (2.0 * self.w_speed * ev) + gz * (2.0 * self.w_height * ez);
        let lxx = gv * gv.transpose() * (2.0 * self.w_speed) + gz * gz.transpose() * (2.0 * self.w_height);
        CostQuadratic {
            l,
            lx,
            lu: u * (2.0 * self.w_control),
            lxx,
            luu: Matrix::<NU, NU>::identity() * (2.0 * self.w_control),
            lux: Matrix::<NU, NX>::zeros(),
        }
    }
}
