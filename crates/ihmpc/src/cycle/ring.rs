//! Rings of states: the variables of limit-cycle optimisation (§III-B), closed by
//! `x(N+1) = x(1) + shift`.

use crate::error::{Error, Result};
use crate::model::{Allocator, DefaultAllocator, Dim, VectorOf};
use serde::{Deserialize, Serialize};

/// A closed sequence of `N` states `x(1..N)` whose successor of the last is
/// `x(N+1) = x(1) + shift` (shift zero for an exact cycle, a translation for a gait), of state
/// dimension `X` (`Const<N>` or `Dyn`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(bound(
    serialize = "VectorOf<X>: Serialize",
    deserialize = "VectorOf<X>: Deserialize<'de>"
))]
pub struct Ring<X: Dim>
where
    DefaultAllocator: Allocator<X>,
{
    /// The states `x(1..N)`.
    pub states: Vec<VectorOf<X>>,
    /// The closure offset: `x(N+1) = x(1) + shift`.
    pub shift: VectorOf<X>,
}

impl<X: Dim> Ring<X>
where
    DefaultAllocator: Allocator<X>,
{
    /// A ring closed exactly (`shift = 0`). `states` must not be empty (the shift takes the
    /// first state's dimension); [`Ring::validate`] refuses rings of fewer than 3 states.
    pub fn periodic(states: Vec<VectorOf<X>>) -> Self {
        let shift = match states.first() {
            Some(x) => x.map(|_| 0.0),
            None => VectorOf::<X>::zeros_generic(
                X::from_usize(X::try_to_usize().unwrap_or(0)),
                nalgebra::Const::<1>,
            ),
        };
        Ring { states, shift }
    }

    /// A ring closed modulo `shift`.
    pub fn with_shift(states: Vec<VectorOf<X>>, shift: VectorOf<X>) -> Self {
        Ring { states, shift }
    }

    /// Number of states `N`.
    pub fn len(&self) -> usize {
        self.states.len()
    }

    /// True when the ring has no states.
    pub fn is_empty(&self) -> bool {
        self.states.is_empty()
    }

    /// The state dimension (that of the shift).
    pub fn state_dim(&self) -> usize {
        self.shift.len()
    }

    /// The successor of state `i` (0-based): `x(i+1)`, or `x(1) + shift` after the last.
    pub fn successor(&self, i: usize) -> VectorOf<X> {
        successor(&self.states, &self.shift, i)
    }

    /// Check that the ring is usable: at least 3 states, all of the shift's dimension, every
    /// entry finite.
    pub fn validate(&self, field: &str) -> Result<()> {
        if self.states.len() < 3 {
            return Err(Error::invalid(
                format!("{field}.states"),
                format!("a ring needs at least 3 states, got {}", self.states.len()),
            ));
        }
        let nx = self.shift.len();
        for (i, x) in self.states.iter().enumerate() {
            if x.len() != nx {
                return Err(Error::Dimension {
                    field: format!("{field}.states[{i}]"),
                    expected: nx,
                    got: x.len(),
                });
            }
            if let Some(j) = x.iter().position(|v| !v.is_finite()) {
                return Err(Error::invalid(
                    format!("{field}.states[{i}][{j}]"),
                    "not a finite number",
                ));
            }
        }
        if let Some(j) = self.shift.iter().position(|v| !v.is_finite()) {
            return Err(Error::invalid(
                format!("{field}.shift[{j}]"),
                "not a finite number",
            ));
        }
        Ok(())
    }

    /// The same closed curve sampled at `m` points, keeping the shift.
    /// See [`Ring::resample_with_shift`].
    pub fn resample(&self, m: usize) -> Result<Ring<X>> {
        self.resample_with_shift(m, self.shift.clone())
    }

    /// Resample the ring to `m >= 3` points with a new closure offset.
    ///
    /// The ring is split into a drift `(t/N) shift` and a periodic part
    /// `y(t) = x(t) - (t/N) shift`; `y` is interpolated by a periodic Catmull-Rom cubic at
    /// `t = j N / m`, and the drift is rebuilt with `new_shift`: `x'(j) = y(jN/m) + (j/m)
    /// new_shift`. Useful to warm-start a ring of another period (at a fixed mean velocity a
    /// translation shift scales with the period).
    pub fn resample_with_shift(&self, m: usize, new_shift: VectorOf<X>) -> Result<Ring<X>> {
        self.validate("ring")?;
        if m < 3 {
            return Err(Error::invalid(
                "points",
                format!("a ring needs at least 3 states, got {m}"),
            ));
        }
        if new_shift.len() != self.shift.len() {
            return Err(Error::Dimension {
                field: "shift".into(),
                expected: self.shift.len(),
                got: new_shift.len(),
            });
        }
        let n = self.states.len();
        let nf = n as f64;
        let y = |k: isize| -> VectorOf<X> {
            let kk = k.rem_euclid(n as isize) as usize;
            &self.states[kk] - &self.shift * (kk as f64 / nf)
        };
        let states = (0..m)
            .map(|j| {
                let t = j as f64 * nf / m as f64;
                let i = t.floor() as isize;
                let s = t - i as f64;
                let (p0, p1, p2, p3) = (y(i - 1), y(i), y(i + 1), y(i + 2));
                // Catmull-Rom on the periodic part.
                let s2 = s * s;
                let s3 = s2 * s;
                let yv = &p1 * (1.0 - 3.0 * s2 + 2.0 * s3)
                    + &p2 * (3.0 * s2 - 2.0 * s3)
                    + (&p2 - &p0) * (0.5 * (s3 - 2.0 * s2 + s))
                    + (&p3 - &p1) * (0.5 * (s3 - s2));
                yv + &new_shift * (j as f64 / m as f64)
            })
            .collect();
        Ok(Ring {
            states,
            shift: new_shift,
        })
    }

    /// A ring from the tail of a simulated trajectory `traj[0..T]` that has settled on a cycle
    /// of `n` steps: the states `traj[T-n-1 .. T-1]`, with the shift
    /// `traj[T-1] - traj[T-n-1]` on the `translation` coordinates (zero on the others, where
    /// the simulated cycle's closure gap is left for the optimiser to remove).
    pub fn from_trajectory(traj: &[VectorOf<X>], n: usize, translation: &[usize]) -> Result<Ring<X>> {
        if n < 3 {
            return Err(Error::invalid(
                "period",
                format!("a ring needs at least 3 states, got {n}"),
            ));
        }
        if traj.len() < n + 1 {
            return Err(Error::invalid(
                "trajectory",
                format!(
                    "{} states cannot hold a cycle of {n} steps (need {})",
                    traj.len(),
                    n + 1
                ),
            ));
        }
        let start = traj.len() - n - 1;
        check_coords(translation, traj[start].len(), "translation")?;
        let mut shift = traj[start].map(|_| 0.0);
        for &c in translation {
            shift[c] = traj[start + n][c] - traj[start][c];
        }
        let ring = Ring {
            states: traj[start..start + n].to_vec(),
            shift,
        };
        ring.validate("trajectory")?;
        Ok(ring)
    }
}

/// The period of a settled trajectory: the `n` in `min_period..=max_period` that minimises the
/// gap `|traj[T-1] - traj[T-1-n]|` over the coordinates that are not `translation`
/// coordinates, with that gap. `None` when the trajectory is too short.
pub fn first_return<X: Dim>(
    traj: &[VectorOf<X>],
    min_period: usize,
    max_period: usize,
    translation: &[usize],
) -> Option<(usize, f64)>
where
    DefaultAllocator: Allocator<X>,
{
    let last = traj.last()?;
    let mut best: Option<(usize, f64)> = None;
    for n in min_period.max(1)..=max_period {
        if n + 1 > traj.len() {
            break;
        }
        let mut d = last - &traj[traj.len() - 1 - n];
        for &c in translation {
            if c < d.len() {
                d[c] = 0.0;
            }
        }
        let gap = d.norm();
        if gap.is_finite() && best.is_none_or(|(_, g)| gap < g) {
            best = Some((n, gap));
        }
    }
    best
}

/// Successor with the closure applied at the wrap.
#[inline]
pub(crate) fn successor<X: Dim>(states: &[VectorOf<X>], shift: &VectorOf<X>, i: usize) -> VectorOf<X>
where
    DefaultAllocator: Allocator<X>,
{
    let mut out = shift.clone();
    successor_into(states, shift, i, &mut out);
    out
}

/// [`successor`] written into `out`.
#[inline]
pub(crate) fn successor_into<X: Dim>(
    states: &[VectorOf<X>],
    shift: &VectorOf<X>,
    i: usize,
    out: &mut VectorOf<X>,
) where
    DefaultAllocator: Allocator<X>,
{
    if i + 1 < states.len() {
        out.copy_from(&states[i + 1]);
    } else {
        for j in 0..out.len() {
            out[j] = states[0][j] + shift[j];
        }
    }
}

/// Validate a list of state coordinates (in range for state dimension `nx`, no repeats).
pub(crate) fn check_coords(coords: &[usize], nx: usize, field: &str) -> Result<()> {
    for (k, &c) in coords.iter().enumerate() {
        if c >= nx {
            return Err(Error::invalid(
                format!("{field}[{k}]"),
                format!("state coordinate {c} out of range (state dimension {nx})"),
            ));
        }
        if coords[..k].contains(&c) {
            return Err(Error::invalid(
                format!("{field}[{k}]"),
                format!("coordinate {c} repeated"),
            ));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{Const, Dyn, Vector};

    fn circle(n: usize, drift: f64) -> Ring<Const<2>> {
        let states = (0..n)
            .map(|i| {
                let t = std::f64::consts::TAU * i as f64 / n as f64;
                Vector::<2>::new(t.cos() + drift * i as f64 / n as f64, t.sin())
            })
            .collect();
        Ring::with_shift(states, Vector::<2>::new(drift, 0.0))
    }

    #[test]
    fn resampling_reproduces_the_curve() {
        let r = circle(60, 0.8).resample(97).unwrap();
        assert_eq!(r.len(), 97);
        let exact = circle(97, 0.8);
        let err = r
            .states
            .iter()
            .zip(&exact.states)
            .map(|(a, b)| (a - b).norm())
            .fold(0.0, f64::max);
        // Cubic interpolation error on a unit circle sampled at 60 points: O(h^4) with h ~ 0.1.
        assert!(err < 1e-4, "max error {err}");
        // Back to the original sampling: every original point is a node, so exact.
        let back = r.resample(97).unwrap();
        assert!((back.states[5] - r.states[5]).norm() < 1e-12);
    }

    #[test]
    fn from_trajectory_takes_the_tail() {
        let traj: Vec<Vector<2>> = (0..50)
            .map(|k| Vector::<2>::new(0.1 * k as f64, (k % 5) as f64))
            .collect();
        let r = Ring::from_trajectory(&traj, 5, &[0]).unwrap();
        assert_eq!(r.len(), 5);
        assert_eq!(r.states[0], traj[44]);
        assert!((r.shift[0] - 0.5).abs() < 1e-12);
        assert_eq!(r.shift[1], 0.0);
        assert_eq!(first_return(&traj, 2, 12, &[0]).map(|p| p.0), Some(5));
        assert!(Ring::from_trajectory(&traj, 60, &[0]).is_err());
        assert!(Ring::from_trajectory(&traj, 5, &[2]).is_err());
    }

    #[test]
    fn runtime_sized_rings_resample_like_fixed_ones() {
        let fixed = circle(60, 0.8);
        let dynamic = Ring::<Dyn>::with_shift(
            fixed
                .states
                .iter()
                .map(|x| VectorOf::<Dyn>::from_column_slice(x.as_slice()))
                .collect(),
            VectorOf::<Dyn>::from_column_slice(fixed.shift.as_slice()),
        );
        let (a, b) = (fixed.resample(97).unwrap(), dynamic.resample(97).unwrap());
        for (x, y) in a.states.iter().zip(&b.states) {
            assert_eq!(x.as_slice(), y.as_slice());
        }
        let mut bad = dynamic.clone();
        bad.states[3] = VectorOf::<Dyn>::zeros(3);
        let e = bad.validate("ring").unwrap_err().to_string();
        assert!(e.contains("ring.states[3]"), "{e}");
    }
}
