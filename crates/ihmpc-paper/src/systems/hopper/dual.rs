//! Forward-mode dual numbers for the hopper's exact Jacobians.
//!
//! The hopper's step is written once, generic over [`Real`]: with `f64` it is the step, with
//! [`Tangent<N>`] (a value and its derivatives in `N` directions) the same code gives the step
//! and its exact first derivatives, the appendix's `f_x, f_u` (eq. 10). A tangent is a plain
//! array, so a product is `N` fused multiply-adds with no branch and no allocation.

use std::fmt::Debug;
use std::iter::Sum;
use std::ops::{Add, AddAssign, Div, DivAssign, Mul, MulAssign, Neg, Sub, SubAssign};

/// The scalars the hopper's step is written in: reals, or reals with tangents.
pub trait Real:
    Copy
    + Debug
    + From<f64>
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
    + Add<f64, Output = Self>
    + Sub<f64, Output = Self>
    + Mul<f64, Output = Self>
    + Div<f64, Output = Self>
    + AddAssign
    + SubAssign
    + MulAssign
    + DivAssign
    + AddAssign<f64>
    + SubAssign<f64>
    + MulAssign<f64>
    + DivAssign<f64>
    + Sum
{
    /// Whether the scalar carries derivatives (then the solutions of the step's implicit
    /// equations get theirs by the implicit-function theorem).
    const TANGENT: bool;
    /// The value.
    fn re(&self) -> f64;
    /// Zero.
    fn zero() -> Self {
        Self::from(0.0)
    }
    /// One.
    fn one() -> Self {
        Self::from(1.0)
    }
    /// Absolute value (the derivative of `|x|` at 0 taken as that of `x`).
    fn abs(self) -> Self;
    /// Sine and cosine.
    fn sin_cos(self) -> (Self, Self);
    /// Square root.
    fn sqrt(self) -> Self;
    /// `1 / x`.
    fn recip(self) -> Self;
    /// `e^x`.
    fn exp(self) -> Self;
}

impl Real for f64 {
    const TANGENT: bool = false;
    fn re(&self) -> f64 {
        *self
    }
    fn abs(self) -> Self {
        f64::abs(self)
    }
    fn sin_cos(self) -> (Self, Self) {
        f64::sin_cos(self)
    }
    fn sqrt(self) -> Self {
        f64::sqrt(self)
    }
    fn recip(self) -> Self {
        f64::recip(self)
    }
    fn exp(self) -> Self {
        f64::exp(self)
    }
}

/// A value with its derivatives in `N` directions.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Tangent<const N: usize> {
    /// The value.
    pub re: f64,
    /// The derivatives.
    pub eps: [f64; N],
}

impl<const N: usize> Tangent<N> {
    /// The `i`-th independent variable at `value` (derivative 1 in direction `i`).
    pub fn variable(value: f64, i: usize) -> Self {
        let mut eps = [0.0; N];
        eps[i] = 1.0;
        Tangent { re: value, eps }
    }

    /// `f(self)` given `f(re)` and `f'(re)`.
    #[inline(always)]
    fn chain(self, value: f64, slope: f64) -> Self {
        Tangent {
            re: value,
            eps: self.eps.map(|e| e * slope),
        }
    }
}

impl<const N: usize> From<f64> for Tangent<N> {
    fn from(re: f64) -> Self {
        Tangent { re, eps: [0.0; N] }
    }
}

impl<const N: usize> Real for Tangent<N> {
    const TANGENT: bool = true;
    fn re(&self) -> f64 {
        self.re
    }
    fn abs(self) -> Self {
        if self.re < 0.0 { -self } else { self }
    }
    fn sin_cos(self) -> (Self, Self) {
        let (s, c) = self.re.sin_cos();
        (self.chain(s, c), self.chain(c, -s))
    }
    fn sqrt(self) -> Self {
        let r = self.re.sqrt();
        self.chain(r, 0.5 / r)
    }
    fn recip(self) -> Self {
        let r = 1.0 / self.re;
        self.chain(r, -r * r)
    }
    fn exp(self) -> Self {
        let e = self.re.exp();
        self.chain(e, e)
    }
}

impl<const N: usize> Neg for Tangent<N> {
    type Output = Self;
    #[inline(always)]
    fn neg(self) -> Self {
        Tangent {
            re: -self.re,
            eps: self.eps.map(|e| -e),
        }
    }
}

impl<const N: usize> Add for Tangent<N> {
    type Output = Self;
    #[inline(always)]
    fn add(mut self, o: Self) -> Self {
        self += o;
        self
    }
}

impl<const N: usize> Sub for Tangent<N> {
    type Output = Self;
    #[inline(always)]
    fn sub(mut self, o: Self) -> Self {
        self -= o;
        self
    }
}

impl<const N: usize> Mul for Tangent<N> {
    type Output = Self;
    #[inline(always)]
    fn mul(mut self, o: Self) -> Self {
        self *= o;
        self
    }
}

impl<const N: usize> Div for Tangent<N> {
    type Output = Self;
    #[inline(always)]
    fn div(mut self, o: Self) -> Self {
        self /= o;
        self
    }
}

impl<const N: usize> AddAssign for Tangent<N> {
    #[inline(always)]
    fn add_assign(&mut self, o: Self) {
        self.re += o.re;
        for (a, b) in self.eps.iter_mut().zip(o.eps) {
            *a += b;
        }
    }
}

impl<const N: usize> SubAssign for Tangent<N> {
    #[inline(always)]
    fn sub_assign(&mut self, o: Self) {
        self.re -= o.re;
        for (a, b) in self.eps.iter_mut().zip(o.eps) {
            *a -= b;
        }
    }
}

impl<const N: usize> MulAssign for Tangent<N> {
    #[inline(always)]
    fn mul_assign(&mut self, o: Self) {
        for (a, b) in self.eps.iter_mut().zip(o.eps) {
            *a = *a * o.re + b * self.re;
        }
        self.re *= o.re;
    }
}

impl<const N: usize> DivAssign for Tangent<N> {
    #[inline(always)]
    fn div_assign(&mut self, o: Self) {
        let inv = 1.0 / o.re;
        let q = self.re * inv;
        for (a, b) in self.eps.iter_mut().zip(o.eps) {
            *a = (*a - q * b) * inv;
        }
        self.re = q;
    }
}

impl<const N: usize> Add<f64> for Tangent<N> {
    type Output = Self;
    #[inline(always)]
    fn add(mut self, o: f64) -> Self {
        self.re += o;
        self
    }
}

impl<const N: usize> Sub<f64> for Tangent<N> {
    type Output = Self;
    #[inline(always)]
    fn sub(mut self, o: f64) -> Self {
        self.re -= o;
        self
    }
}

impl<const N: usize> Mul<f64> for Tangent<N> {
    type Output = Self;
    #[inline(always)]
    fn mul(mut self, o: f64) -> Self {
        self *= o;
        self
    }
}

impl<const N: usize> Div<f64> for Tangent<N> {
    type Output = Self;
    #[inline(always)]
    fn div(mut self, o: f64) -> Self {
        self *= 1.0 / o;
        self
    }
}

impl<const N: usize> AddAssign<f64> for Tangent<N> {
    #[inline(always)]
    fn add_assign(&mut self, o: f64) {
        self.re += o;
    }
}

impl<const N: usize> SubAssign<f64> for Tangent<N> {
    #[inline(always)]
    fn sub_assign(&mut self, o: f64) {
        self.re -= o;
    }
}

impl<const N: usize> MulAssign<f64> for Tangent<N> {
    #[inline(always)]
    fn mul_assign(&mut self, o: f64) {
        self.re *= o;
        for a in self.eps.iter_mut() {
            *a *= o;
        }
    }
}

impl<const N: usize> DivAssign<f64> for Tangent<N> {
    #[inline(always)]
    fn div_assign(&mut self, o: f64) {
        *self *= 1.0 / o;
    }
}

impl<const N: usize> Sum for Tangent<N> {
    fn sum<I: Iterator<Item = Self>>(iter: I) -> Self {
        iter.fold(Tangent::from(0.0), |a, b| a + b)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Each rule against a central difference of the real function.
    #[test]
    fn derivatives_match_central_differences() {
        let x0 = 0.7;
        let y0 = -1.3;
        let f = |x: Tangent<2>, y: Tangent<2>| {
            let (s, c) = (x * y).sin_cos();
            (s + c * 2.0) / (y * y + 1.5).sqrt() + x.recip() * (y * 0.3).exp() - (x - y).abs() * 4.0
        };
        let g = |x: f64, y: f64| {
            let (s, c) = (x * y).sin_cos();
            (s + c * 2.0) / (y * y + 1.5).sqrt() + x.recip() * (y * 0.3).exp() - (x - y).abs() * 4.0
        };
        let v = f(Tangent::variable(x0, 0), Tangent::variable(y0, 1));
        assert!((v.re - g(x0, y0)).abs() < 1e-15);
        let h = 1e-6;
        let dx = (g(x0 + h, y0) - g(x0 - h, y0)) / (2.0 * h);
        let dy = (g(x0, y0 + h) - g(x0, y0 - h)) / (2.0 * h);
        assert!((v.eps[0] - dx).abs() < 1e-8, "{} vs {dx}", v.eps[0]);
        assert!((v.eps[1] - dy).abs() < 1e-8, "{} vs {dy}", v.eps[1]);
    }
}
