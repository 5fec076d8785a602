//! A regular 2D grid over a box and the bilinear interpolation that maps continuous states
//! onto it.

use ihmpc::error::{Error, Result};
use ihmpc::model::Vector;
use serde::{Deserialize, Serialize};

/// A regular grid of `n[0] x n[1]` nodes spanning the box `[min, max]`, nodes on the
/// boundary included (`node(i, j) = min + (i dx, j dy)`).
///
/// Node `(i, j)` (position index `i`, velocity index `j`) has the flat index `j * n[0] + i`:
/// values are stored row by row, one row per velocity, position fastest.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Grid2 {
    /// Lower corner.
    pub min: [f64; 2],
    /// Upper corner.
    pub max: [f64; 2],
    /// Number of nodes along each axis.
    pub n: [usize; 2],
}

/// The four nodes surrounding a point and their bilinear weights (non-negative, summing to
/// one). Nodes may repeat when the point lies on the boundary.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Stencil {
    /// Flat node indices.
    pub nodes: [usize; 4],
    /// Bilinear weights.
    pub weights: [f64; 4],
}

impl Grid2 {
    /// A grid with `n` nodes per axis over `[min, max]`; needs at least two nodes per axis
    /// and a non-empty finite box.
    pub fn new(min: [f64; 2], max: [f64; 2], n: [usize; 2]) -> Result<Self> {
        for k in 0..2 {
            if n[k] < 2 {
                return Err(Error::invalid(
                    "grid",
                    format!("needs at least 2 nodes per axis, got {}", n[k]),
                ));
            }
            if n[k] > 20_000 {
                return Err(Error::invalid(
                    "grid",
                    format!("at most 20000 nodes per axis, got {}", n[k]),
                ));
            }
            if !(min[k].is_finite() && max[k].is_finite() && min[k] < max[k]) {
                return Err(Error::invalid(
                    "grid",
                    format!(
                        "axis {k} needs finite bounds with min < max, got [{}, {}]",
                        min[k], max[k]
                    ),
                ));
            }
        }
        Ok(Grid2 { min, max, n })
    }

    /// Number of nodes.
    pub fn len(&self) -> usize {
        self.n[0] * self.n[1]
    }

    /// `true` if the grid has no nodes (never, for a grid made by [`Grid2::new`]).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Node spacing along each axis.
    pub fn spacing(&self) -> [f64; 2] {
        [
            (self.max[0] - self.min[0]) / (self.n[0] - 1) as f64,
            (self.max[1] - self.min[1]) / (self.n[1] - 1) as f64,
        ]
    }

    /// Flat index of node `(i, j)`.
    #[inline]
    pub fn index(&self, i: usize, j: usize) -> usize {
        j * self.n[0] + i
    }

    /// Coordinates of the node with flat index `k`.
    #[inline]
    pub fn node(&self, k: usize) -> Vector<2> {
        let (i, j) = (k % self.n[0], k / self.n[0]);
        let d = self.spacing();
        Vector::<2>::new(self.min[0] + i as f64 * d[0], self.min[1] + j as f64 * d[1])
    }

    /// Node coordinates along `axis` (0: position, 1: velocity).
    pub fn axis(&self, axis: usize) -> Vec<f64> {
        let d = self.spacing()[axis];
        (0..self.n[axis]).map(|i| self.min[axis] + i as f64 * d).collect()
    }

    /// Project `x` onto the box.
    #[inline]
    pub fn clamp(&self, x: &Vector<2>) -> Vector<2> {
        Vector::<2>::new(
            x[0].clamp(self.min[0], self.max[0]),
            x[1].clamp(self.min[1], self.max[1]),
        )
    }

    /// The bilinear stencil of `x`, after projecting `x` onto the box. A non-finite
    /// coordinate is mapped to the lower boundary, so the stencil is always valid.
    #[inline]
    pub fn stencil(&self, x: &Vector<2>) -> Stencil {
        let mut cell = [0usize; 2];
        let mut frac = [0.0f64; 2];
        let d = self.spacing();
        for k in 0..2 {
            let t = ((x[k] - self.min[k]) / d[k]).clamp(0.0, (self.n[k] - 1) as f64);
            let t = if t.is_finite() { t } else { 0.0 };
            let c = (t.floor() as usize).min(self.n[k] - 2);
            cell[k] = c;
            frac[k] = t - c as f64;
        }
        let (i, j) = (cell[0], cell[1]);
        let (a, b) = (frac[0], frac[1]);
        Stencil {
            nodes: [
                self.index(i, j),
                self.index(i + 1, j),
                self.index(i, j + 1),
                self.index(i + 1, j + 1),
            ],
            weights: [(1.0 - a) * (1.0 - b), a * (1.0 - b), (1.0 - a) * b, a * b],
        }
    }

    /// Bilinear interpolation of node `values` at `x` (projected onto the box).
    #[inline]
    pub fn interpolate(&self, values: &[f64], x: &Vector<2>) -> f64 {
        let s = self.stencil(x);
        s.weights[0] * values[s.nodes[0]]
            + s.weights[1] * values[s.nodes[1]]
            + s.weights[2] * values[s.nodes[2]]
            + s.weights[3] * values[s.nodes[3]]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn interpolation_reproduces_bilinear_functions_and_clamps() {
        let g = Grid2::new([-1.0, -2.0], [3.0, 2.0], [5, 9]).unwrap();
        let f = |x: &Vector<2>| 0.5 + 2.0 * x[0] - 3.0 * x[1] + 0.25 * x[0] * x[1];
        let vals: Vec<f64> = (0..g.len()).map(|k| f(&g.node(k))).collect();
        for &(a, b) in &[(0.3, 0.7), (-1.0, -2.0), (3.0, 2.0), (2.99, -1.5), (1.0, 0.0)] {
            let x = Vector::<2>::new(a, b);
            assert!((g.interpolate(&vals, &x) - f(&x)).abs() < 1e-12);
            let s = g.stencil(&x);
            assert!((s.weights.iter().sum::<f64>() - 1.0).abs() < 1e-15);
        }
        let outside = Vector::<2>::new(10.0, -10.0);
        assert!((g.interpolate(&vals, &outside) - f(&g.clamp(&outside))).abs() < 1e-12);
        let nan = Vector::<2>::new(f64::NAN, 0.0);
        assert!(g.interpolate(&vals, &nan).is_finite());
        assert!(Grid2::new([0.0, 0.0], [1.0, 1.0], [1, 5]).is_err());
        assert!(Grid2::new([0.0, 1.0], [1.0, 1.0], [5, 5]).is_err());
    }
}
