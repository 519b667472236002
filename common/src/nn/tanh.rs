//! A fast, branch-free `tanh` for `f32`.
//!
//! glibc's `tanhf` took ~60 % of a prototype's PPO step, as measured before
//! the networks were written: it is a scalar library call that the compiler cannot
//! vectorise. [`fast_tanh`] is a clamp, two short polynomials and a division,
//! which the compiler inlines and vectorises across a batch.

/// Inputs are clamped to `±FAST_TANH_CLAMP` before the rational is
/// evaluated. `1 − tanh(9) = 3.0e-8` is half an `f32` ulp below 1, so every
/// `|x| ≥ 9` has `tanh(x)` within 3.0e-8 of the clamped result (which rounds
/// to exactly ±1).
pub const FAST_TANH_CLAMP: f64 = 9.0;

/// Numerator coefficients `α₁₃, α₁₁, …, α₁` (highest first) of the odd
/// polynomial `x·P(x²)`. They are the 13/6 rational minimax fit of Eigen's
/// `generic_fast_tanh_float` (Eigen 3.4, `GenericPacketMathFunctions.h`; the
/// same numbers are in ONNX Runtime's MLAS `tanh.cpp` and XLA).
const NUMERATOR: [f64; 7] = [
    -2.760_768_477_423_55e-16,
    2.000_187_904_824_77e-13,
    -8.604_671_522_137_35e-11,
    5.122_297_090_371_14e-8,
    1.485_722_357_179_79e-5,
    6.372_619_288_754_36e-4,
    4.893_524_558_917_86e-3,
];

/// Denominator coefficients `β₆, β₄, β₂, β₀` (highest first) of the even
/// polynomial `Q(x²)`, from the same fit.
const DENOMINATOR: [f64; 4] =
    [1.198_258_394_667_02e-6, 1.185_347_056_866_54e-4, 2.268_434_632_439_00e-3, 4.893_525_185_543_85e-3];

/// `tanh(x)` for any `f32`, with an absolute error of at most 5.5e-8
/// (about one ulp near ±1), branch-free.
///
/// The rational `x·P(x²)/Q(x²)` is evaluated in `f64`. In `f32` the Horner
/// steps' rounding alone reached 4.1e-7 (seven ulps near |x| ≈ 5.8); in
/// `f64` the only errors left are the fit's own (≤ 3.5e-8) and the final
/// rounding to `f32`. The maximum 5.5e-8 was measured against `f64::tanh`
/// over every non-negative `f32` below 30 (the function is odd, and constant
/// beyond the clamp); the unit test rechecks a dense grid. NaN stays NaN,
/// ±∞ gives ±1, and small inputs keep full relative accuracy (`Q(0) ≈ α₁`).
///
/// The quotient avoids an `f64` division, which was a third of a
/// vectorised PPO step (an `f64` divide handles half the lanes of an `f32`
/// one, at several times the cost): `r₀ = P/Q` is taken in `f32`, good to
/// ~2⁻²³, and one correction `r₀ + (xP − r₀Q)·(1/Q)` in `f64` squares that
/// error away before the final rounding. No step is fused, so every kernel
/// path gives the same bits.
#[inline]
pub fn fast_tanh(x: f32) -> f32 {
    let x = f64::from(x).clamp(-FAST_TANH_CLAMP, FAST_TANH_CLAMP);
    let x2 = x * x;
    let mut p = NUMERATOR[0];
    for &a in &NUMERATOR[1..] {
        p = p * x2 + a;
    }
    let mut q = DENOMINATOR[0];
    for &b in &DENOMINATOR[1..] {
        q = q * x2 + b;
    }
    let num = x * p;
    let inv_q = 1.0 / q as f32;
    let r0 = f64::from(num as f32 * inv_q);
    (r0 + (num - r0 * q) * f64::from(inv_q)) as f32
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fast_tanh_is_within_1e7_of_tanh_on_a_dense_grid() {
        let mut max_err = 0.0f64;
        let mut worst = 0.0f32;
        let mut check = |x: f32| {
            let err = (f64::from(fast_tanh(x)) - f64::from(x).tanh()).abs();
            if err > max_err {
                max_err = err;
                worst = x;
            }
        };
        // Two million evenly spaced points over [-12, 12], past the clamp.
        let n = 2_000_000;
        for k in 0..=n {
            check(-12.0 + 24.0 * k as f32 / n as f32);
        }
        // Magnitudes from the smallest subnormal to the largest f32, about
        // 4000 per binade (bit patterns of positive floats are ordered).
        for bits in (1..f32::INFINITY.to_bits()).step_by(2048) {
            let m = f32::from_bits(bits);
            check(m);
            check(-m);
        }
        check(f32::MAX);
        check(f32::MIN);
        assert!(max_err <= 1e-7, "max error {max_err:e} at x = {worst}");
    }

    #[test]
    fn fast_tanh_is_odd_bounded_and_monotone() {
        let mut previous = -1.0f32;
        for k in 0..=200_000 {
            let x = -10.0 + 20.0 * k as f32 / 200_000.0;
            let y = fast_tanh(x);
            assert_eq!(y, -fast_tanh(-x), "not odd at {x}");
            assert!((-1.0..=1.0).contains(&y), "out of [-1, 1] at {x}: {y}");
            assert!(y >= previous, "decreases at {x}: {previous} then {y}");
            previous = y;
        }
    }

    #[test]
    fn fast_tanh_special_values() {
        assert_eq!(fast_tanh(0.0), 0.0);
        assert_eq!(fast_tanh(f32::INFINITY), 1.0);
        assert_eq!(fast_tanh(f32::NEG_INFINITY), -1.0);
        assert!(fast_tanh(f32::NAN).is_nan());
        // Tiny inputs keep their relative accuracy: tanh(x) = x to f32 precision.
        for x in [1e-30f32, 1e-10, 1e-6, -3e-5] {
            assert!(((fast_tanh(x) - x) / x).abs() < 2e-7, "relative error at {x}");
        }
    }
}
