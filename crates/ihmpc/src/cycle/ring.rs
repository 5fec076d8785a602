//! Rings of states: the variables of limit-cycle optimisation (§III-B), closed by
//! `x(N+1) = x(1) + shift`.

use crate::error::{Error, Result};
use crate::model::{Allocator, DefaultAllocator, Dim, Vector, VectorOf};
use serde::{Deserialize, Serialize};

/// A closed sequence of `N` states `x(1..N)` whose successor of the last is
/// `x(N+1) = x(1) + shift` (shift zero for an exact cycle, a translation for a gait).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Ring<const NX: usize> {
    /// The states `x(1..N)`.
    pub states: Vec<Vector<NX>>,
    /// The closure offset: `x(N+1) = x(1) + shift`.
    pub shift: Vector<NX>,
}

impl<const NX: usize> Ring<NX> {
    /// A ring closed exactly (`shift = 0`).
    pub fn periodic(states: Vec<Vector<NX>>) -> Self {
        Ring {
            states,
            shift: Vector::zeros(),
        }
    }

    /// A ring closed modulo `shift`.
    pub fn with_shift(states: Vec<Vector<NX>>, shift: Vector<NX>) -> Self {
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

    /// The successor of state `i` (0-based): `x(i+1)`, or `x(1) + shift` after the last.
    pub fn successor(&self, i: usize) -> Vector<NX> {
        successor(&self.states, &self.shift, i)
    }

    /// Check that the ring is usable: at least 3 states, every entry finite.
    pub fn validate(&self, field: &str) -> Result<()> {
        if self.states.len() < 3 {
            return Err(Error::invalid(
                format!("{field}.states"),
                format!("a ring needs at least 3 states, got {}", self.states.len()),
            ));
        }
        for (i, x) in self.states.iter().enumerate() {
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
    pub fn resample(&self, m: usize) -> Result<Ring<NX>> {
        self.resample_with_shift(m, self.shift)
    }

    /// Resample the ring to `m >= 3` points with a new closure offset.
    ///
    /// The ring is split into a drift `(t/N) shift` and a periodic part
    /// `y(t) = x(t) - (t/N) shift`; `y` is interpolated by a periodic Catmull-Rom cubic at
    /// `t = j N / m`, and the drift is rebuilt with `new_shift`: `x'(j) = y(jN/m) + (j/m)
    /// new_shift`. Useful to warm-start a ring of another period (at a fixed mean velocity a
    /// translation shift scales with the period).
    pub fn resample_with_shift(&self, m: usize, new_shift: Vector<NX>) -> Result<Ring<NX>> {
        self.validate("ring")?;
        if m < 3 {
            return Err(Error::invalid(
                "points",
                format!("a ring needs at least 3 states, got {m}"),
            ));
        }
        let n = self.states.len();
        let nf = n as f64;
        let y = |k: isize| -> Vector<NX> {
            let kk = k.rem_euclid(n as isize) as usize;
            self.states[kk] - self.shift * (kk as f64 / nf)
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
                let yv = p1 * (1.0 - 3.0 * s2 + 2.0 * s3)
                    + p2 * (3.0 * s2 - 2.0 * s3)
                    + (p2 - p0) * (0.5 * (s3 - 2.0 * s2 + s))
                    + (p3 - p1) * (0.5 * (s3 - s2));
                yv + new_shift * (j as f64 / m as f64)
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
    pub fn from_trajectory(traj: &[Vector<NX>], n: usize, translation: &[usize]) -> Result<Ring<NX>> {
        check_coords::<NX>(translation, "translation")?;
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
        let mut shift = Vector::<NX>::zeros();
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
pub fn first_return<const NX: usize>(
    traj: &[Vector<NX>],
    min_period: usize,
    max_period: usize,
    translation: &[usize],
) -> Option<(usize, f64)> {
    let last = *traj.last()?;
    let mut best: Option<(usize, f64)> = None;
    for n in min_period.max(1)..=max_period {
        if n + 1 > traj.len() {
            break;
        }
        let mut d = last - traj[traj.len() - 1 - n];
        for &c in translation {
            if c < NX {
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
    if i + 1 < states.len() {
        states[i + 1].clone()
    } else {
        &states[0] + shift
    }
}

/// Validate a list of state coordinates (in range, no repeats).
pub(crate) fn check_coords<const NX: usize>(coords: &[usize], field: &str) -> Result<()> {
    for (k, &c) in coords.iter().enumerate() {
        if c >= NX {
            return Err(Error::invalid(
                format!("{field}[{k}]"),
                format!("state coordinate {c} out of range (state dimension {NX})"),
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

    fn circle(n: usize, drift: f64) -> Ring<2> {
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
}
