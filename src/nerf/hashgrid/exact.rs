//! Exactly rounded `fma`, `floor` and `ceil` without the library calls the baseline x86-64 target
//! makes (every path of the hash grid computes its corners with these, so that all give the same
//! bits as tiny-cuda-nn's `fmaf` / `floorf`).

use crate::Real;

/// `fma(a, b, c)` rounded once, as CUDA's `fmaf` (and `f64::mul_add`), without the slow library
/// call the baseline x86-64 target makes of `mul_add` (no FMA instruction may be assumed).
///
/// For `f32`: the product of two `f32` is exact in `f64`, so `s = a b + c` in `f64` is the exact
/// value `v` rounded once. Every `f32` rounding boundary (a midpoint between neighbouring `f32`
/// values) is an `f64` number, and `f64` rounding is monotonic, so unless `s` is itself such a
/// midpoint, `s` and `v` lie on the same side of every boundary and round to the same `f32`. When
/// `s` is a midpoint (its 29 bits below `f32` precision are `1000...0`), or in the `f32` subnormal
/// range where that bit count does not apply, the exact library `mul_add` is used. For `f64` this
/// is `mul_add`. (Proof-carrying; tested against `mul_add` in `fma_and_floor_are_exact`.)
#[inline(always)]
pub fn fma_exact<T: Real>(a: T, b: T, c: T) -> T {
    if T::NAME == "f32" {
        let s = a.to_f64_lossless() * b.to_f64_lossless() + c.to_f64_lossless();
        if s.to_bits() & 0x1FFF_FFFF != 0x1000_0000 && s.abs() >= 1e-37 && s.is_finite() {
            return T::of(s);
        }
    }
    a.mul_add(b, c)
}

/// `floor(p)` exactly (also for `-0.0` and non-finite values), without the library call the
/// baseline x86-64 target (no SSE4.1 `roundss`) makes of `floor`: below `2^22` in magnitude the
/// integer part is exact through an `i64` conversion (truncation toward zero, then one step down
/// for negative non-integers).
#[inline(always)]
pub fn floor_exact<T: Real>(p: T) -> T {
    let v = p.to_f64_lossless();
    if v.abs() < 4_194_304.0 && v != 0.0 {
        let t = v as i64 as f64;
        return T::of(if t > v { t - 1.0 } else { t });
    }
    p.floor()
}

/// `ceil(p) = -floor(-p)`, exactly (see [`floor_exact`]).
#[inline(always)]
pub fn ceil_exact<T: Real>(p: T) -> T {
    let v = p.to_f64_lossless();
    if v.abs() < 4_194_304.0 && v != 0.0 {
        let t = v as i64 as f64;
        let c = if t < v { t + 1.0 } else { t };
        // ceil of a value in (-1, 0) is -0.0
        return T::of(if c == 0.0 && v < 0.0 { -0.0 } else { c });
    }
    p.ceil()
}

/// `v as i32 as u32` for an integer-valued `v` with `|v| < 2^31`, on vector lanes: `v + 1.5 2^52`
/// is exact in `f64` (an integer in `[2^52, 2^53)`, where the spacing is 1), so its low 32
/// mantissa bits are `(2^51 + v) mod 2^32 = v mod 2^32`. (The saturating `as` cast compiles to
/// one scalar conversion per lane.) Other inputs give an unspecified value; the blocked kernels
/// only use lanes with `|v| < 2^22`.
#[inline(always)]
pub(super) fn int_bits<T: Real>(v: T) -> u32 {
    (v.to_f64_lossless() + 6_755_399_441_055_744.0).to_bits() as u32
}
