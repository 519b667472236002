//! The float trait the network maths is generic over.
//!
//! Only two types implement it: `f32`, which training and inference use, and
//! `f64`, which the finite-difference gradient checks use so that the
//! difference quotients are accurate to ~1e-10 and a wrong sign or a missing
//! term in the backward pass cannot hide in rounding noise. Keeping one
//! generic implementation (rather than an `f64` reference copy) means the
//! tests check the code that actually runs.

use std::fmt::Debug;
use std::ops::{Add, AddAssign, Div, Mul, MulAssign, Neg, Sub, SubAssign};

use rand::RngExt;
use rand_distr::StandardNormal;

use crate::seed::Rng;

/// A floating-point scalar of the networks: `f32` or `f64`.
pub trait Real:
    Copy
    + Debug
    + Default
    + PartialOrd
    + Send
    + Sync
    + 'static
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
    + AddAssign
    + SubAssign
    + MulAssign
{
    /// Zero.
    const ZERO: Self;
    /// One.
    const ONE: Self;
    /// The smallest positive normal value; anything smaller in magnitude is
    /// subnormal.
    const MIN_POSITIVE: Self;

    /// The nearest value of this type to `x`.
    fn from_f64(x: f64) -> Self;
    /// This value widened (or kept) as `f64`.
    fn to_f64(self) -> f64;
    /// The hidden-layer activation: [`super::fast_tanh`] for `f32`, the exact
    /// `tanh` for `f64`. Its derivative is taken as `1 − y²` from the output.
    fn tanh(self) -> Self;
    /// `eˣ`.
    fn exp(self) -> Self;
    /// Natural logarithm.
    fn ln(self) -> Self;
    /// Square root.
    fn sqrt(self) -> Self;
    /// Absolute value.
    fn abs(self) -> Self;
    /// `self · a + b` with one rounding (a fused multiply-add). Only the
    /// fused kernel paths call it: without FMA instructions it is a slow
    /// library call.
    fn mul_add(self, a: Self, b: Self) -> Self;
    /// One draw from the standard normal distribution, N(0, 1).
    fn sample_standard_normal(rng: &mut Rng) -> Self;
    /// `x` as `f32` values if this type is `f32` (the explicit-vector
    /// kernels are `f32` only), `None` otherwise.
    fn as_f32(x: &[Self]) -> Option<&[f32]>;
    /// The same for a mutable slice.
    fn as_f32_mut(x: &mut [Self]) -> Option<&mut [f32]>;
}

impl Real for f32 {
    #[inline(always)]
    fn as_f32(x: &[Self]) -> Option<&[f32]> {
        Some(x)
    }
    #[inline(always)]
    fn as_f32_mut(x: &mut [Self]) -> Option<&mut [f32]> {
        Some(x)
    }
    const ZERO: Self = 0.0;
    const ONE: Self = 1.0;
    const MIN_POSITIVE: Self = f32::MIN_POSITIVE;

    #[inline]
    fn from_f64(x: f64) -> Self {
        x as f32
    }
    #[inline]
    fn to_f64(self) -> f64 {
        f64::from(self)
    }
    #[inline]
    fn tanh(self) -> Self {
        super::fast_tanh(self)
    }
    #[inline]
    fn exp(self) -> Self {
        f32::exp(self)
    }
    #[inline]
    fn ln(self) -> Self {
        f32::ln(self)
    }
    #[inline]
    fn sqrt(self) -> Self {
        f32::sqrt(self)
    }
    #[inline]
    fn abs(self) -> Self {
        f32::abs(self)
    }
    #[inline]
    fn mul_add(self, a: Self, b: Self) -> Self {
        f32::mul_add(self, a, b)
    }
    #[inline]
    fn sample_standard_normal(rng: &mut Rng) -> Self {
        rng.sample(StandardNormal)
    }
}

impl Real for f64 {
    #[inline(always)]
    fn as_f32(_: &[Self]) -> Option<&[f32]> {
        None
    }
    #[inline(always)]
    fn as_f32_mut(_: &mut [Self]) -> Option<&mut [f32]> {
        None
    }
    const ZERO: Self = 0.0;
    const ONE: Self = 1.0;
    const MIN_POSITIVE: Self = f64::MIN_POSITIVE;

    #[inline]
    fn from_f64(x: f64) -> Self {
        x
    }
    #[inline]
    fn to_f64(self) -> f64 {
        self
    }
    #[inline]
    fn tanh(self) -> Self {
        f64::tanh(self)
    }
    #[inline]
    fn exp(self) -> Self {
        f64::exp(self)
    }
    #[inline]
    fn ln(self) -> Self {
        f64::ln(self)
    }
    #[inline]
    fn sqrt(self) -> Self {
        f64::sqrt(self)
    }
    #[inline]
    fn abs(self) -> Self {
        f64::abs(self)
    }
    #[inline]
    fn mul_add(self, a: Self, b: Self) -> Self {
        f64::mul_add(self, a, b)
    }
    #[inline]
    fn sample_standard_normal(rng: &mut Rng) -> Self {
        rng.sample(StandardNormal)
    }
}
