//! A declarative running cost (paper eq. 2's `l(x, u)`): a sum of weighted terms on single
//! state and control coordinates, with exact derivatives. Nothing is called back, so a task
//! written this way costs the solvers no finite differences and, from Python, no calls into
//! the interpreter.
//!
//! Each [`Term`] acts on one coordinate `z` (a state entry `x_j` or a control entry `u_j`):
//!
//! * [`TermKind::Quadratic`]: `w/2 (z - target)^2`, `w >= 0`;
//! * [`TermKind::Linear`]: `w z` (any sign: a reward on a velocity is a negative weight);
//! * [`TermKind::Bounds`]: `w/2 (max(0, lower - z)^2 + max(0, z - upper)^2)`, a smooth
//!   (continuously differentiable) penalty outside `[lower, upper]`, zero inside; a bound may
//!   be infinite (one-sided).

use super::{Alloc, CostQuadratic, DefaultAllocator, Dim, RunningCost, VectorOf};
use crate::error::{Error, Result};

/// The coordinate a [`Term`] acts on.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Coordinate {
    /// State entry `x_j`.
    State(usize),
    /// Control entry `u_j`.
    Control(usize),
}

/// What a [`Term`] adds to the cost (module docs).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TermKind {
    /// `w/2 (z - target)^2`.
    Quadratic {
        /// `w >= 0`.
        weight: f64,
        /// The coordinate's target.
        target: f64,
    },
    /// `w z`.
    Linear {
        /// `w`, any finite number.
        weight: f64,
    },
    /// `w/2 (max(0, lower - z)^2 + max(0, z - upper)^2)`.
    Bounds {
        /// `w >= 0`.
        weight: f64,
        /// Lower bound (may be `-inf`).
        lower: f64,
        /// Upper bound (may be `+inf`), at least `lower`.
        upper: f64,
    },
}

/// One term of a [`TermCost`].
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Term {
    /// The coordinate it acts on.
    pub on: Coordinate,
    /// What it adds.
    pub kind: TermKind,
}

/// A running cost that is a sum of [`Term`]s, for states of `nx` and controls of `nu` entries.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TermCost {
    nx: usize,
    nu: usize,
    terms: Vec<Term>,
}

impl TermCost {
    /// A cost of the `terms` on states of `nx` and controls of `nu` entries. Every index must
    /// be in range, every weight finite (non-negative for quadratic and bound terms), targets
    /// finite, bounds not NaN with `lower <= upper`; the error names the term.
    pub fn new(nx: usize, nu: usize, terms: Vec<Term>) -> Result<Self> {
        for (k, t) in terms.iter().enumerate() {
            let field = || format!("terms[{k}]");
            let (j, n, what) = match t.on {
                Coordinate::State(j) => (j, nx, "state"),
                Coordinate::Control(j) => (j, nu, "control"),
            };
            if j >= n {
                return Err(Error::invalid(
                    field(),
                    format!("{what} index {j} is out of range (size {n})"),
                ));
            }
            let ok = match t.kind {
                TermKind::Quadratic { weight, target } => {
                    weight.is_finite() && weight >= 0.0 && target.is_finite()
                }
                TermKind::Linear { weight } => weight.is_finite(),
                TermKind::Bounds { weight, lower, upper } => {
                    weight.is_finite()
                        && weight >= 0.0
                        && lower <= upper
                        && lower < f64::INFINITY
                        && upper > f64::NEG_INFINITY
                }
            };
            if !ok {
                return Err(Error::invalid(
                    field(),
                    "weights must be finite (non-negative for quadratic and bound terms), targets finite, and bounds ordered",
                ));
            }
        }
        Ok(TermCost { nx, nu, terms })
    }

    /// The terms.
    pub fn terms(&self) -> &[Term] {
        &self.terms
    }

    /// The state and control sizes the cost was made for.
    pub fn sizes(&self) -> (usize, usize) {
        (self.nx, self.nu)
    }

    /// Value, first and second derivative of term `t` at `z`.
    fn term(t: &TermKind, z: f64) -> (f64, f64, f64) {
        match *t {
            TermKind::Quadratic { weight, target } => {
                let d = z - target;
                (0.5 * weight * d * d, weight * d, weight)
            }
            TermKind::Linear { weight } => (weight * z, weight, 0.0),
            TermKind::Bounds { weight, lower, upper } => {
                let d = if z < lower {
                    z - lower
                } else if z > upper {
                    z - upper
                } else {
                    return (0.0, 0.0, 0.0);
                };
                (0.5 * weight * d * d, weight * d, weight)
            }
        }
    }

    fn value_of<X: Dim, U: Dim>(&self, x: &VectorOf<X>, u: &VectorOf<U>, on: Coordinate) -> f64
    where
        DefaultAllocator: Alloc<X, U>,
    {
        match on {
            Coordinate::State(j) => x.get(j).copied().unwrap_or(f64::NAN),
            Coordinate::Control(j) => u.get(j).copied().unwrap_or(f64::NAN),
        }
    }
}

/// Exact derivatives: every term is a function of one coordinate, so the Hessians are diagonal
/// and `l_ux = 0`. A vector shorter than the cost's sizes reads NaN in its missing entries.
impl<X: Dim, U: Dim> RunningCost<X, U> for TermCost
where
    DefaultAllocator: Alloc<X, U>,
{
    fn cost(&self, x: &VectorOf<X>, u: &VectorOf<U>) -> f64 {
        self.terms
            .iter()
            .map(|t| Self::term(&t.kind, self.value_of(x, u, t.on)).0)
            .sum()
    }

    fn quadratize(&self, x: &VectorOf<X>, u: &VectorOf<U>) -> CostQuadratic<X, U> {
        let mut q = CostQuadratic::zeros(x.shape_generic().0, u.shape_generic().0);
        self.quadratize_into(x, u, &mut q);
        q
    }

    fn quadratize_into(&self, x: &VectorOf<X>, u: &VectorOf<U>, out: &mut CostQuadratic<X, U>) {
        out.l = 0.0;
        out.lx.fill(0.0);
        out.lu.fill(0.0);
        out.lxx.fill(0.0);
        out.luu.fill(0.0);
        out.lux.fill(0.0);
        for t in &self.terms {
            let (v, g, h) = Self::term(&t.kind, self.value_of(x, u, t.on));
            out.l += v;
            match t.on {
                Coordinate::State(j) if j < out.lx.len() => {
                    out.lx[j] += g;
                    out.lxx[(j, j)] += h;
                }
                Coordinate::Control(j) if j < out.lu.len() => {
                    out.lu[j] += g;
                    out.luu[(j, j)] += h;
                }
                _ => out.l = f64::NAN,
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{Dyn, fd};

    fn cost() -> TermCost {
        use Coordinate::{Control, State};
        TermCost::new(
            3,
            2,
            vec![
                Term {
                    on: State(0),
                    kind: TermKind::Quadratic {
                        weight: 2.0,
                        target: 0.5,
                    },
                },
                Term {
                    on: State(1),
                    kind: TermKind::Linear { weight: -1.5 },
                },
                Term {
                    on: State(2),
                    kind: TermKind::Bounds {
                        weight: 40.0,
                        lower: -0.2,
                        upper: f64::INFINITY,
                    },
                },
                Term {
                    on: Control(1),
                    kind: TermKind::Quadratic {
                        weight: 0.1,
                        target: 0.0,
                    },
                },
                Term {
                    on: Control(0),
                    kind: TermKind::Bounds {
                        weight: 10.0,
                        lower: -1.0,
                        upper: 1.0,
                    },
                },
                Term {
                    on: State(0),
                    kind: TermKind::Bounds {
                        weight: 5.0,
                        lower: 0.0,
                        upper: 0.3,
                    },
                },
            ],
        )
        .unwrap()
    }

    #[test]
    fn derivatives_are_exact_against_central_differences() {
        let c = cost();
        for (x, u) in [
            (vec![0.7, 2.0, -0.5], vec![1.4, -0.3]),
            (vec![0.1, -1.0, 0.3], vec![0.2, 0.9]),
            (vec![-0.4, 0.0, -0.25], vec![-2.0, 0.0]),
        ] {
            let (x, u) = (VectorOf::<Dyn>::from_vec(x), VectorOf::<Dyn>::from_vec(u));
            let q = RunningCost::<Dyn, Dyn>::quadratize(&c, &x, &u);
            let f = fd::cost_quadratic(&c, &x, &u);
            assert!((q.l - f.l).abs() < 1e-12);
            assert!((&q.lx - &f.lx).amax() < 1e-6 && (&q.lu - &f.lu).amax() < 1e-6);
            assert!((&q.lxx - &f.lxx).amax() < 1e-3 && (&q.luu - &f.luu).amax() < 1e-3);
            assert!(q.lux.amax() == 0.0);
        }
        // Inside every bound the penalties vanish.
        let x = VectorOf::<Dyn>::from_vec(vec![0.2, 0.0, 0.0]);
        let u = VectorOf::<Dyn>::from_vec(vec![0.5, 0.0]);
        assert!((RunningCost::<Dyn, Dyn>::cost(&c, &x, &u) - 0.5 * 2.0 * 0.09).abs() < 1e-15);
    }

    #[test]
    fn bad_terms_are_refused_by_index() {
        use Coordinate::{Control, State};
        let bad = |t: Term| {
            TermCost::new(3, 2, vec![cost().terms()[0], t])
                .unwrap_err()
                .to_string()
        };
        let e = bad(Term {
            on: Control(2),
            kind: TermKind::Linear { weight: 1.0 },
        });
        assert!(e.contains("terms[1]") && e.contains("control index 2"), "{e}");
        let e = bad(Term {
            on: State(0),
            kind: TermKind::Quadratic {
                weight: -1.0,
                target: 0.0,
            },
        });
        assert!(e.contains("terms[1]"), "{e}");
        let e = bad(Term {
            on: State(0),
            kind: TermKind::Bounds {
                weight: 1.0,
                lower: 1.0,
                upper: 0.0,
            },
        });
        assert!(e.contains("terms[1]"), "{e}");
        let e = bad(Term {
            on: State(0),
            kind: TermKind::Linear { weight: f64::NAN },
        });
        assert!(e.contains("terms[1]"), "{e}");
    }
}
