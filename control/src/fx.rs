//! The Q format and the fixed-point primitives of the control law: float
//! boundary conversion, rounded division, rounded hypotenuse and a CORDIC
//! `atan2` in quarter turns.
//!
//! # Q format
//! Every signal crossing the crate boundary (positions in metres, speeds in
//! m/s, angles in units of 90 degrees, commands) is [`Q16`], i.e. `I16F16`:
//! a signed 32-bit integer with 16 fractional bits, LSB `2^-16 ≈ 1.53e-5`,
//! range `[-32768, 32768)`. The crate uses the symmetric range
//! `±Q16::MAX` so that negation (the `y` flip) never overflows. Intermediate
//! results are exact `i64`/`i128` integers in the same scale and are rounded
//! once, to nearest, when they become a `Q16` again.
//!
//! Two finer internal formats serve the angles: positions in Q31.32 (`i64`,
//! [`FINE_FRAC_BITS`]), which hold every f32 coordinate with `|v| >= 2^-9`
//! exactly, and angles in units of 90 degrees scaled by `2^40`
//! ([`QT_FRAC_BITS`]), in which the target-fallback decision is taken.

use fixed::types::I16F16;

/// The crate's fixed-point type: `I16F16` (Q15.16 signed, 32-bit raw).
pub type Q16 = I16F16;

/// Raw value of 1.0 in [`Q16`].
pub const ONE_RAW: i64 = 1 << 16;

/// Largest raw magnitude the crate produces (`Q16::MAX`), symmetric range.
pub const MAX_RAW: i64 = i32::MAX as i64;

/// Outcome of bringing one float into [`Q16`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Conv {
    /// Round-to-nearest value, in range.
    Exact(i32),
    /// The value lay outside `±Q16::MAX` and was saturated to the bound.
    Saturated(i32),
    /// NaN or an infinity.
    NonFinite,
}

/// Converts a float to raw [`Q16`], rounding to nearest (ties to even, as
/// `fixed`'s `from_num`), saturating symmetrically and refusing non-finite values.
pub(crate) fn conv_f32(v: f32) -> Conv {
    if !v.is_finite() {
        return Conv::NonFinite;
    }
    match Q16::checked_from_num(v) {
        Some(q) if q != Q16::MIN => Conv::Exact(q.to_bits()),
        _ => Conv::Saturated(if v > 0.0 { i32::MAX } else { -i32::MAX }),
    }
}

/// Fractional bits of the fine position format used for angles: Q31.32 in `i64`.
pub const FINE_FRAC_BITS: u32 = 32;

/// The same input in the fine format (`I32F32` raw, rounded to nearest),
/// consistent with `q16`: a saturated value maps to the saturated bound.
/// Every f32 with `|v| >= 2^-9` is exact in this format.
#[inline]
pub(crate) fn fine_f32(v: f32, q16: Conv) -> i64 {
    match q16 {
        Conv::Exact(_) => fixed::types::I32F32::from_num(v).to_bits(),
        Conv::Saturated(r) => (r as i64) << (FINE_FRAC_BITS - 16),
        Conv::NonFinite => 0,
    }
}

/// Raw [`Q16`] to `f32` (exact for |v| < 256, otherwise rounded to nearest).
#[inline]
pub(crate) fn to_f32(raw: i32) -> f32 {
    Q16::from_bits(raw).to_num::<f32>()
}

/// Saturates an `i64` raw value to the symmetric [`Q16`] range.
/// Returns the raw value and whether it saturated.
#[inline]
pub(crate) fn sat_i32(v: i64) -> (i32, bool) {
    if v > MAX_RAW {
        (i32::MAX, true)
    } else if v < -MAX_RAW {
        (-i32::MAX, true)
    } else {
        (v as i32, false)
    }
}

/// `num / den` rounded to nearest, ties away from zero; `den > 0`.
#[inline]
pub(crate) fn div_round(num: i64, den: i64) -> i64 {
    debug_assert!(den > 0);
    let half = den / 2;
    if num >= 0 {
        (num + half) / den
    } else {
        -((-num + half) / den)
    }
}

/// `v / 2^shift` rounded to nearest, ties away from zero (`i128` input).
#[inline]
pub(crate) fn shr_round_i128(v: i128, shift: u32) -> i128 {
    let half = 1i128 << (shift - 1);
    if v >= 0 {
        (v + half) >> shift
    } else {
        -((-v + half) >> shift)
    }
}

/// `a * b` for two raw [`Q16`] values, rounded to nearest, as raw `i64`.
#[inline]
pub(crate) fn mul_q16(a: i64, b: i64) -> i64 {
    shr_round_i128(a as i128 * b as i128, 16) as i64
}

/// `sqrt(x^2 + y^2)` of raw values, rounded to the nearest integer.
///
/// Error bound: at most 0.5 LSB (`2^-17` in Q16 units) from the exact
/// hypotenuse of the given integers. Uses the integer square root of the
/// standard library (exact floor), then one rounding correction.
#[inline]
pub(crate) fn hypot_round(x: i64, y: i64) -> i64 {
    let s = x.unsigned_abs() as u128 * x.unsigned_abs() as u128
        + y.unsigned_abs() as u128 * y.unsigned_abs() as u128;
    if let Ok(s64) = u64::try_from(s) {
        let r = s64.isqrt();
        // sqrt(s) >= r + 1/2  <=>  s >= r^2 + r + 1/4  <=>  s > r^2 + r (integers).
        (if s64 - r * r > r { r + 1 } else { r }) as i64
    } else {
        let r = s.isqrt();
        (if s - r * r > r { r + 1 } else { r }) as i64
    }
}

/// Fractional bits of a CORDIC angle: one quarter turn (90 degrees) is `2^40`.
pub const QT_FRAC_BITS: u32 = 40;
/// CORDIC iterations of [`atan2_qt`].
pub const CORDIC_ITERS: usize = 28;

/// `atan(2^-i)` in quarter turns scaled by `2^40`, rounded to nearest
/// (checked against `f64::atan` in the tests).
const ATAN_TABLE_QT40: [i64; CORDIC_ITERS] = [
    549755813888,
    324539807352,
    171477921148,
    87044870263,
    43691347001,
    21866972516,
    10936154481,
    5468410951,
    2734247195,
    1367128813,
    683565058,
    341782611,
    170891315,
    85445659,
    42722830,
    21361415,
    10680707,
    5340354,
    2670177,
    1335088,
    667544,
    333772,
    166886,
    83443,
    41722,
    20861,
    10430,
    5215,
];

/// `atan2(y, x)` in quarter turns (units of 90 degrees) scaled by `2^40`,
/// result in `(-2^41, 2^41]`, by CORDIC vectoring.
///
/// Hand-written because no maintained crate offers an `atan2` on integers
/// with a documented bound and quarter-turn output: the `cordic` crate
/// works in the argument's own type (radians in 16 fractional bits), so its
/// error grows for short vectors; here the vector is first normalised so
/// that its larger component lies in `[2^59, 2^60)`, which makes the
/// precision independent of the vector length.
///
/// Conventions: `atan2(0, 0) = 0`; on the negative `x` axis (`y == 0`,
/// `x < 0`) the result is `+2` quarter turns (`+pi`), as IEEE `atan2` with
/// `y = +0.0`.
///
/// Error bound (inputs |x|, |y| < 2^62): the residual after 28 iterations
/// is at most `atan(2^-27) < 2^-27` rad `< 4.8e-9` quarter turns; the table
/// rounding adds at most `28 * 2^-41` quarter turns and the shift
/// truncations at most `28 * 2^-58` rad. Total `|error| < 5e-9` quarter
/// turns (about 4.3e-7 degrees). Measured in the tests over 1e6 vectors.
pub fn atan2_qt(y: i64, x: i64) -> i64 {
    // Exact results on the axes (straight ahead gives exactly angle 0).
    if y == 0 {
        return if x < 0 { 2 << QT_FRAC_BITS } else { 0 };
    }
    if x == 0 {
        return if y > 0 {
            1 << QT_FRAC_BITS
        } else {
            -(1 << QT_FRAC_BITS)
        };
    }
    // Normalise: larger magnitude into [2^59, 2^60). Inputs come from sums and
    // differences of Q16 raw values (|v| < 2^34), so only left shifts occur;
    // larger inputs are shifted right (relative precision 2^-59 kept).
    let m = x.unsigned_abs().max(y.unsigned_abs());
    let bits = 64 - m.leading_zeros();
    let (mut x, mut y) = if bits <= 60 {
        let s = 60 - bits;
        (x << s, y << s)
    } else {
        let s = bits - 60;
        (x >> s, y >> s)
    };
    // Pre-rotate by a quarter turn into the right half plane (x >= 0).
    let mut z: i64 = 0;
    if x < 0 {
        if y >= 0 {
            (x, y) = (y, -x);
            z = 1 << QT_FRAC_BITS;
        } else {
            (x, y) = (-y, x);
            z = -(1 << QT_FRAC_BITS);
        }
    }
    // Branch-free rotations (the direction is data-dependent, so a branch
    // would mispredict about half the time): `s` is 0 for y >= 0, -1 for
    // y < 0, and `(v ^ s) - s` negates `v` when `s == -1`.
    for (i, a) in ATAN_TABLE_QT40.iter().enumerate() {
        let s = y >> 63;
        let (dx, dy) = (y >> i, x >> i);
        x += (dx ^ s) - s;
        y -= (dy ^ s) - s;
        z += (a ^ s) - s;
    }
    z
}

/// The official steering angle `degrees(pi/2 - atan2(y, x)) / 90` of a vector
/// (flipped frame, forward positive `y`) in the fine angle scale: units of
/// 90 degrees times `2^40`, range `[-2^40, 3 * 2^40)`. Error `< 5e-9`
/// (units of 90 degrees) from the exact angle of the given integer vector.
#[inline]
pub(crate) fn angle_fine(y: i64, x: i64) -> i64 {
    (1i64 << QT_FRAC_BITS) - atan2_qt(y, x)
}

/// A fine-scale angle rounded to raw [`Q16`] (adds at most `2^-17`).
#[inline]
pub(crate) fn fine_angle_to_q16(a: i64) -> i32 {
    shr_round_i128(a as i128, QT_FRAC_BITS - 16) as i32
}

/// The official steering angle as raw [`Q16`] in `[-1, 3)`.
///
/// Bound: `|error| <= 2^-17 + 5e-9` (units of 90 degrees) from the exact
/// angle of the given integer vector.
#[cfg(test)]
pub(crate) fn angle_q16(y: i64, x: i64) -> i32 {
    fine_angle_to_q16(angle_fine(y, x))
}

#[cfg(test)]
mod tests {
    use super::*;

    use proptest::prelude::Rng;
    use proptest::test_runner::{RngAlgorithm, TestRng};

    /// The sweep tests' deterministic generator, seeded by `seed`.
    fn sweep_rng(seed: u8) -> TestRng {
        TestRng::from_seed(RngAlgorithm::ChaCha, &[seed; 32])
    }

    #[test]
    fn atan_table_matches_f64() {
        for (i, &a) in ATAN_TABLE_QT40.iter().enumerate() {
            let want = (2f64.powi(-(i as i32))).atan() / std::f64::consts::FRAC_PI_2
                * 2f64.powi(QT_FRAC_BITS as i32);
            assert!(
                (a as f64 - want).abs() <= 0.5 + 1e-3,
                "entry {i}: {a} vs {want}"
            );
        }
    }

    #[test]
    fn atan2_error_bound_over_random_vectors() {
        let mut rng = sweep_rng(7);
        let scale = 2f64.powi(QT_FRAC_BITS as i32);
        let mut worst = 0.0f64;
        for k in 0..1_000_000u32 {
            // Mix of magnitudes from 1 raw unit to 2^34.
            let bits = 1 + (rng.next_u64() % 34) as u32;
            let mask = (1u64 << bits) - 1;
            let mut x = (rng.next_u64() & mask) as i64;
            let mut y = (rng.next_u64() & mask) as i64;
            if rng.next_u64() & 1 == 1 {
                x = -x;
            }
            if rng.next_u64() & 1 == 1 {
                y = -y;
            }
            if x == 0 && y == 0 {
                continue;
            }
            let got = atan2_qt(y, x) as f64 / scale;
            let mut want = (y as f64).atan2(x as f64) / std::f64::consts::FRAC_PI_2;
            if y == 0 && x < 0 {
                want = 2.0;
            }
            let err = (got - want).abs();
            worst = worst.max(err);
            assert!(err < 5e-9, "case {k}: atan2({y}, {x}) = {got}, want {want}");
        }
        eprintln!("atan2_qt worst error over 1e6 vectors: {worst:e} quarter turns");
    }

    #[test]
    fn atan2_conventions() {
        let q = 1i64 << QT_FRAC_BITS;
        assert_eq!(atan2_qt(0, 0), 0);
        assert_eq!(atan2_qt(0, 5), 0);
        assert_eq!(atan2_qt(0, -5), 2 * q);
        assert_eq!(atan2_qt(5, 0), q);
        assert_eq!(atan2_qt(-5, 0), -q);
        // Official angles: forward 0, right +1, left -1, behind 2.
        assert_eq!(angle_q16(10, 0), 0);
        assert_eq!(angle_q16(0, 10), 1 << 16);
        assert_eq!(angle_q16(0, -10), -(1 << 16));
        assert_eq!(angle_q16(-10, 0), 2 << 16);
        assert_eq!(angle_q16(0, 0), 1 << 16);
    }

    #[test]
    fn hypot_is_correctly_rounded() {
        let mut rng = sweep_rng(11);
        for _ in 0..200_000 {
            let x = (rng.next_u64() >> 28) as i64 - (1 << 35);
            let y = (rng.next_u64() >> 40) as i64 - (1 << 23);
            let h = hypot_round(x, y);
            let exact = ((x as f64).powi(2) + (y as f64).powi(2)).sqrt();
            assert!(
                (h as f64 - exact).abs() <= 0.5 + 1e-6,
                "{x} {y}: {h} vs {exact}"
            );
        }
        assert_eq!(hypot_round(3, 4), 5);
        assert_eq!(hypot_round(0, 0), 0);
        // Beyond u64 squares (the u128 path).
        let big = i32::MAX as i64 * 2;
        let exact = big as f64 * std::f64::consts::SQRT_2;
        assert!((hypot_round(big, -big) as f64 - exact).abs() <= 0.5 + 1e-3);
    }

    #[test]
    fn conversion_rounds_saturates_and_refuses() {
        let lsb = 1.0 / 65536.0;
        assert_eq!(conv_f32(0.7 * lsb), Conv::Exact(1));
        assert_eq!(conv_f32(-0.7 * lsb), Conv::Exact(-1));
        assert_eq!(conv_f32(1.5 * lsb), Conv::Exact(2));
        assert_eq!(conv_f32(2.5 * lsb), Conv::Exact(2));
        assert_eq!(conv_f32(1.0), Conv::Exact(65536));
        assert_eq!(conv_f32(4e4), Conv::Saturated(i32::MAX));
        assert_eq!(conv_f32(-32768.0), Conv::Saturated(-i32::MAX));
        assert_eq!(conv_f32(-4e4), Conv::Saturated(-i32::MAX));
        assert_eq!(conv_f32(f32::NAN), Conv::NonFinite);
        assert_eq!(conv_f32(f32::NEG_INFINITY), Conv::NonFinite);
    }

    #[test]
    fn rounding_helpers() {
        assert_eq!(div_round(7, 2), 4);
        assert_eq!(div_round(-7, 2), -4);
        assert_eq!(div_round(5, 3), 2);
        assert_eq!(shr_round_i128(3, 1), 2);
        assert_eq!(shr_round_i128(-3, 1), -2);
        assert_eq!(mul_q16(ONE_RAW, 12345), 12345);
        assert_eq!(sat_i32(1 << 40), (i32::MAX, true));
        assert_eq!(sat_i32(-(1 << 40)), (-i32::MAX, true));
    }
}
