//! Vectorised float32 kernels of the attention softmax: a polynomial `exp`, row maxima and
//! `exp(x - shift)` with the sum of the results.
//!
//! The crate is built for the x86-64 baseline (SSE2, no `-C target-cpu=native`), so these loops
//! are compiled three times, for AVX-512, for AVX2 + FMA and for the baseline, and the one of
//! [`crate::isa::current`] runs (`avx512`, `avx2`, `scalar`). The source fixes every rounding: the
//! polynomial uses `mul_add` (one rounding per step whatever the instruction set; the baseline
//! computes it in software) and sums use [`LANES`] partial sums combined in a fixed order, so all
//! three versions return bit-identical results, independent of the CPU's vector width and of the
//! thread count.
//!
//! Float64 (the oracle precision) keeps the platform `exp` and plain loops; only float32 takes
//! the polynomial. [`exp_f32`] reduces `x = n ln 2 + r` (Cody-Waite, `ln 2` split in two as in
//! Cephes' `expf`) and evaluates the degree-8 Taylor polynomial of `e^r` on `|r| <= ln 2 / 2` in
//! Horner form with fused multiply-adds: within 1 ulp of the correctly rounded result on
//! `[-87.3, 88]` (tested against float64 `exp`).

use crate::Real;
use std::any::TypeId;

/// Number of independent partial sums / maxima of the float32 loops (one AVX-512 register).
pub const LANES: usize = 16;

/// `ln(f32::MIN_POSITIVE)`: below it [`exp_f32`] returns 0 (no subnormal results).
const EXP_LO: f32 = -87.336_54;
/// Above it [`exp_f32`] clamps (exp(88) = 1.65e38 is still finite).
const EXP_HI: f32 = 88.0;

/// `e^x` in float32 for the softmax (Cody-Waite reduction, Taylor polynomial with `mul_add`), 0 for
/// `x < ln(f32::MIN_POSITIVE)` (also `-inf`), `e^88` for `x > 88`, NaN for NaN.
#[inline(always)]
pub fn exp_f32(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    // 1.5 * 2^23: adding it rounds to an integer held in the low mantissa bits
    const MAGIC: f32 = 12_582_912.0;
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    let xc = if x > EXP_HI { EXP_HI } else { x };
    let xc = if xc < EXP_LO { EXP_LO } else { xc };
    let t = xc.mul_add(LOG2E, MAGIC);
    let n = t - MAGIC;
    let r = n.mul_add(-LN2_HI, xc);
    let r = n.mul_add(-LN2_LO, r);
    // Taylor series of e^r to degree 8 in Horner form, every step one fused rounding: the
    // truncation error is below 0.05 ulp on |r| <= ln 2 / 2 and the final fma rounds once
    let mut p = 1.0 / 40_320.0f32;
    p = p.mul_add(r, 1.0 / 5_040.0);
    p = p.mul_add(r, 1.0 / 720.0);
    p = p.mul_add(r, 1.0 / 120.0);
    p = p.mul_add(r, 1.0 / 24.0);
    p = p.mul_add(r, 1.0 / 6.0);
    p = p.mul_add(r, 0.5);
    p = p.mul_add(r, 1.0);
    let y = p.mul_add(r, 1.0);
    // 2^n from the integer n in t's low mantissa bits: (bits(t) << 23) = n << 23 (mod 2^32)
    let scale = f32::from_bits(t.to_bits().wrapping_shl(23).wrapping_add(127 << 23));
    let v = y * scale;
    let v = if x < EXP_LO { 0.0 } else { v };
    if x.is_nan() {
        x
    } else {
        v
    }
}

#[inline(always)]
fn max_generic(x: &[f32]) -> f32 {
    let mut acc = [f32::NEG_INFINITY; LANES];
    let mut chunks = x.chunks_exact(LANES);
    for c in &mut chunks {
        for l in 0..LANES {
            acc[l] = if c[l] > acc[l] { c[l] } else { acc[l] };
        }
    }
    let mut m = f32::NEG_INFINITY;
    for &v in acc.iter().chain(chunks.remainder()) {
        m = if v > m { v } else { m };
    }
    m
}

#[inline(always)]
fn lane_sum(acc: &[f32; LANES]) -> f32 {
    // fixed pairwise tree: (0+8, 1+9, ...), then halves again
    let mut a = *acc;
    let mut w = LANES / 2;
    while w > 0 {
        for l in 0..w {
            a[l] += a[l + w];
        }
        w /= 2;
    }
    a[0]
}

#[inline(always)]
pub(crate) fn exp_sub_sum_generic(x: &mut [f32], shift: f32) -> f32 {
    let mut acc = [0.0f32; LANES];
    let mut chunks = x.chunks_exact_mut(LANES);
    for c in &mut chunks {
        for l in 0..LANES {
            let e = exp_f32(c[l] - shift);
            c[l] = e;
            acc[l] += e;
        }
    }
    for (l, v) in chunks.into_remainder().iter_mut().enumerate() {
        let e = exp_f32(*v - shift);
        *v = e;
        acc[l] += e;
    }
    lane_sum(&acc)
}

/// Columns per stripe of [`exp_sub_cols_sum_f32`] (one attention query block).
const COL_STRIPE: usize = 64;
/// Partial sums per column in [`exp_sub_cols_sum_f32`]: row `j` goes to partial `j mod 4`.
pub const COL_PARTIALS: usize = 4;

/// One stripe of `W` columns: rows of `s` (stride `cols`) from column `c0`.
#[inline(always)]
fn exp_sub_cols_stripe<const W: usize>(
    s: &mut [f32],
    cols: usize,
    c0: usize,
    shifts: &[f32; W],
    sums: &mut [f32; W],
) {
    let mut acc = [[0.0f32; W]; COL_PARTIALS];
    let mut quads = s.chunks_exact_mut(COL_PARTIALS * cols);
    for quad in &mut quads {
        for (p, a) in acc.iter_mut().enumerate() {
            let row = &mut quad[p * cols + c0..p * cols + c0 + W];
            for c in 0..W {
                let e = exp_f32(row[c] - shifts[c]);
                row[c] = e;
                a[c] += e;
            }
        }
    }
    for (p, row) in quads.into_remainder().chunks_exact_mut(cols).enumerate() {
        for c in 0..W {
            let e = exp_f32(row[c0 + c] - shifts[c]);
            row[c0 + c] = e;
            acc[p][c] += e;
        }
    }
    for c in 0..W {
        sums[c] = (acc[0][c] + acc[2][c]) + (acc[1][c] + acc[3][c]);
    }
}

#[inline(always)]
pub(crate) fn exp_sub_cols_sum_generic(
    s: &mut [f32],
    cols: usize,
    shifts: &[f32],
    sums: &mut [f32],
) {
    let mut c0 = 0;
    while c0 < cols {
        let w = COL_STRIPE.min(cols - c0);
        let mut sh = [0.0f32; COL_STRIPE];
        sh[..w].copy_from_slice(&shifts[c0..c0 + w]);
        let mut out = [0.0f32; COL_STRIPE];
        if w == COL_STRIPE {
            exp_sub_cols_stripe::<COL_STRIPE>(s, cols, c0, &sh, &mut out);
        } else {
            // a narrow stripe, one column at a time in the same order
            for c in 0..w {
                let mut one = [0.0f32; 1];
                exp_sub_cols_stripe::<1>(s, cols, c0 + c, &[sh[c]], &mut one);
                out[c] = one[0];
            }
        }
        sums[c0..c0 + w].copy_from_slice(&out[..w]);
        c0 += w;
    }
}

#[inline(always)]
fn exp_sub_cols_acc_generic(x: &mut [f32], shifts: &[f32], acc: &mut [f32]) {
    for ((v, &s), a) in x.iter_mut().zip(shifts).zip(acc.iter_mut()) {
        let e = exp_f32(*v - s);
        *v = e;
        *a += e;
    }
}

#[inline(always)]
fn exp_sub_cols_into_generic(x: &[f32], shifts: &[f32], out: &mut [f32], acc: &mut [f32]) {
    for (((o, &v), &s), a) in out.iter_mut().zip(x).zip(shifts).zip(acc.iter_mut()) {
        let e = exp_f32(v - s);
        *o = e;
        *a += e;
    }
}

#[inline(always)]
fn max_row_cols_generic(x: &[f32], acc: &mut [f32]) -> f32 {
    let mut lanes = [f32::NEG_INFINITY; LANES];
    let mut xc = x.chunks_exact(LANES);
    let mut ac = acc.chunks_exact_mut(LANES);
    for (c, a) in (&mut xc).zip(&mut ac) {
        for l in 0..LANES {
            let v = c[l];
            lanes[l] = if v > lanes[l] { v } else { lanes[l] };
            a[l] = if v > a[l] { v } else { a[l] };
        }
    }
    for (&v, a) in xc.remainder().iter().zip(ac.into_remainder()) {
        *a = if v > *a { v } else { *a };
    }
    let mut m = f32::NEG_INFINITY;
    for &v in lanes.iter().chain(xc.remainder()) {
        m = if v > m { v } else { m };
    }
    m
}

#[inline(always)]
fn max_cols_generic(x: &[f32], acc: &mut [f32]) {
    for (a, &v) in acc.iter_mut().zip(x) {
        *a = if v > *a { v } else { *a };
    }
}

/// Coefficients of fdlibm's `s_erff.c` (Sun Microsystems, 1993, freely redistributable; the
/// `libm` crate's `erff` uses the same), grouped by the range they serve.
mod erf_coef {
    /// The floats of the bit patterns `b`, in order.
    const fn bits<const N: usize>(b: [u32; N]) -> [f32; N] {
        let mut out = [0.0; N];
        let mut i = 0;
        while i < N {
            out[i] = f32::from_bits(b[i]);
            i += 1;
        }
        out
    }
    pub const ERX: f32 = f32::from_bits(0x3f58560b);
    pub const EFX8: f32 = f32::from_bits(0x3f8375d4);
    // erf on |x| < 0.84375: x + x P(x^2) / Q(x^2)
    pub const PP: [f32; 5] = bits([0x3e0375d4, 0xbea66beb, 0xbce9528f, 0xbbbd1489, 0xb7c756b1]);
    pub const QQ: [f32; 5] = bits([0x3ecbbbce, 0x3d852a63, 0x3ba68116, 0x390aee49, 0xb684e21a]);
    // erf on 0.84375 <= |x| < 1.25: erx + P(|x|-1) / Q(|x|-1)
    pub const PA: [f32; 7] = bits([
        0xbb1acdc6, 0x3ed46805, 0xbebe9208, 0x3ea2fe54, 0xbde31cc2, 0x3d1151b3, 0xbb0df9c0,
    ]);
    pub const QA: [f32; 6] = bits([
        0x3dd9f331, 0x3f0a5785, 0x3d931ae7, 0x3e013307, 0x3c5f6e13, 0x3c445aa3,
    ]);
    // erfc on 1.25 <= |x| < 1/0.35 (RA, SA) and 1/0.35 <= |x| (RB, SB), in 1/x^2; the RB/SB
    // sets are padded with a zero leading coefficient, which leaves Horner's result unchanged
    pub const RA: [f32; 8] = bits([
        0xbc21a093, 0xbf31a0b7, 0xc128f022, 0xc2798057, 0xc322658c, 0xc3389ae7, 0xc2a2932b,
        0xc11d077e,
    ]);
    pub const SA: [f32; 8] = bits([
        0x419d35ce, 0x4309a863, 0x43d9486f, 0x442158c9, 0x43d6810b, 0x42d9451f, 0x40d23f7c,
        0xbd777f97,
    ]);
    pub const RB: [f32; 8] = bits([
        0xbc21a092, 0xbf4c9dd4, 0xc18e104b, 0xc320a2ea, 0xc41f6441, 0xc480230b, 0xc3f1c275, 0,
    ]);
    pub const SB: [f32; 8] = bits([
        0x41f2b459, 0x43a2e571, 0x44c01759, 0x4547fdbb, 0x451f90ce, 0x43ed43a7, 0xc1b38712, 0,
    ]);
}

/// `c[0] + t (c[1] + t (... + t c[n-1]))` with separate multiplies and adds (fdlibm's order).
#[inline(always)]
fn horner(t: f32, c: &[f32]) -> f32 {
    let mut p = c[c.len() - 1];
    for &k in c[..c.len() - 1].iter().rev() {
        p = k + t * p;
    }
    p
}

/// `1 + t (q[0] + t (q[1] + ...))`.
#[inline(always)]
fn horner1(t: f32, q: &[f32]) -> f32 {
    1.0 + t * horner(t, q)
}

/// The error function in float32 without branches (every range evaluated, the right one
/// selected), so that loops over it vectorise: fdlibm's `erff` algorithm and coefficients with
/// the same operation order, hence bit-identical to `libm::erff` for `|x| < 1.25` and for
/// `|x| >= 6`; on `1.25 <= |x| < 6` the two `expf` calls are [`exp_f32`] (within 1 ulp), which
/// puts the result within 1 ulp of `libm::erff` (tested).
#[inline(always)]
pub fn erf_f32(x: f32) -> f32 {
    use erf_coef::*;
    let a = x.abs();
    let ia = a.to_bits();
    // |x| < 0.84375 (and the underflow-safe form below 2^-28)
    let z = x * x;
    let y_small = x + x * (horner(z, &PP) / horner1(z, &QQ));
    let y_tiny = 0.125 * (8.0 * x + EFX8 * x);
    // 0.84375 <= |x| < 1.25
    let sm = a - 1.0;
    let t_mid = 1.0 - ERX - horner(sm, &PA) / horner1(sm, &QA);
    // 1.25 <= |x| < 6: erfc = exp(-z^2 - 0.5625) exp((z - a)(z + a) + R/S) / a, z = a rounded
    let big_a = ia >= 0x4036_db6d;
    let s = 1.0 / (a * a);
    let mut r = 0.0f32;
    let mut q = 0.0f32;
    for k in (0..8).rev() {
        let rk = if big_a { RB[k] } else { RA[k] };
        let sk = if big_a { SB[k] } else { SA[k] };
        r = if k == 7 { rk } else { rk + s * r };
        q = if k == 7 { sk } else { sk + s * q };
    }
    let q = 1.0 + s * q;
    let zr = f32::from_bits(ia & 0xffff_e000);
    let t_big = exp_f32(-zr * zr - 0.5625) * exp_f32((zr - a) * (zr + a) + r / q) / a;
    let t = if ia < 0x3fa0_0000 { t_mid } else { t_big };
    let y_mag = if ia < 0x40c0_0000 {
        1.0 - t
    } else {
        1.0 - f32::from_bits(0x0380_0000)
    };
    let y_signed = if x < 0.0 { -y_mag } else { y_mag };
    let y = if ia < 0x3f58_0000 {
        if ia < 0x3180_0000 {
            y_tiny
        } else {
            y_small
        }
    } else {
        y_signed
    };
    if x.is_nan() {
        x
    } else {
        y
    }
}

#[inline(always)]
fn gelu_generic(x: &mut [f32]) {
    for v in x.iter_mut() {
        let t = *v;
        *v = t * 0.5 * (1.0 + erf_f32(t * std::f32::consts::FRAC_1_SQRT_2));
    }
}

/// Generates the run-time dispatch of one kernel to its AVX-512 / AVX2 / baseline builds, by
/// [`crate::isa::current`].
macro_rules! dispatch {
    ($(#[$doc:meta])* $name:ident, $generic:ident, ($($arg:ident: $ty:ty),*) -> $ret:ty) => {
        $(#[$doc])*
        pub fn $name($($arg: $ty),*) -> $ret {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f,avx2,fma")]
                fn avx512($($arg: $ty),*) -> $ret {
                    $generic($($arg),*)
                }
                #[target_feature(enable = "avx2,fma")]
                fn avx2($($arg: $ty),*) -> $ret {
                    $generic($($arg),*)
                }
                match crate::isa::current() {
                    crate::isa::Isa::Avx512
                        if std::arch::is_x86_feature_detected!("avx512f")
                            && std::arch::is_x86_feature_detected!("avx2")
                            && std::arch::is_x86_feature_detected!("fma") =>
                    {
                        // SAFETY: the CPU supports avx512f, avx2 and fma (detected just above),
                        // the only requirement of a `#[target_feature]` function beyond its
                        // signature.
                        return unsafe { avx512($($arg),*) };
                    }
                    crate::isa::Isa::Avx2 | crate::isa::Isa::Avx512
                        if std::arch::is_x86_feature_detected!("avx2")
                            && std::arch::is_x86_feature_detected!("fma") =>
                    {
                        // SAFETY: avx2 and fma were detected just above.
                        return unsafe { avx2($($arg),*) };
                    }
                    _ => {}
                }
            }
            $generic($($arg),*)
        }
    };
}

dispatch!(
    /// `max_i x_i` (`-inf` for an empty slice; NaN entries are ignored, as `f32::max` does).
    max_f32, max_generic, (x: &[f32]) -> f32
);
dispatch!(
    /// `x_i <- exp_f32(x_i - shift)`, returning the sum of the new values ([`LANES`] partial
    /// sums, combined pairwise in a fixed order).
    exp_sub_sum_f32, exp_sub_sum_generic, (x: &mut [f32], shift: f32) -> f32
);
dispatch!(
    /// Column-wise form: `x_j <- exp_f32(x_j - shifts_j)`, `acc_j += x_j` (one row of a matrix
    /// whose columns are being softmaxed).
    exp_sub_cols_acc_f32, exp_sub_cols_acc_generic, (x: &mut [f32], shifts: &[f32], acc: &mut [f32]) -> ()
);
dispatch!(
    /// The column softmax numerators of a whole row-major `k x cols` matrix: `s_jc <-
    /// exp_f32(s_jc - shifts_c)` and `sums_c = sum_j s_jc`, each sum over [`COL_PARTIALS`]
    /// partials (row `j` into partial `j mod 4`) combined as `(p0 + p2) + (p1 + p3)`; the
    /// partials of 64 columns stay in registers.
    exp_sub_cols_sum_f32, exp_sub_cols_sum_generic, (s: &mut [f32], cols: usize, shifts: &[f32], sums: &mut [f32]) -> ()
);
dispatch!(
    /// `out_j <- exp_f32(x_j - shifts_j)`, `acc_j += out_j` (the column-softmax numerators of one
    /// row written to a second buffer, `x` unchanged).
    exp_sub_cols_into_f32, exp_sub_cols_into_generic, (x: &[f32], shifts: &[f32], out: &mut [f32], acc: &mut [f32]) -> ()
);
dispatch!(
    /// `acc_j <- max(acc_j, x_j)` and `max_j x_j` in one pass (row and running column maxima).
    max_row_cols_f32, max_row_cols_generic, (x: &[f32], acc: &mut [f32]) -> f32
);
dispatch!(
    /// `x_i <- x_i / 2 (1 + erf(x_i / sqrt 2))` (exact-form GELU) with [`erf_f32`].
    gelu_f32, gelu_generic, (x: &mut [f32]) -> ()
);
dispatch!(
    /// `acc_j <- max(acc_j, x_j)` (running column maxima).
    max_cols_f32, max_cols_generic, (x: &[f32], acc: &mut [f32]) -> ()
);

/// `x` as `&[f32]` when `T` is `f32`.
pub(crate) fn as_f32<T: 'static>(x: &[T]) -> Option<&[f32]> {
    if TypeId::of::<T>() == TypeId::of::<f32>() {
        // SAFETY: T is f32 (same TypeId), so the slice has exactly the type [f32]; the cast
        // keeps its pointer, length and lifetime.
        Some(unsafe { &*(x as *const [T] as *const [f32]) })
    } else {
        None
    }
}

/// `x` as `&mut [f32]` when `T` is `f32`.
pub(crate) fn as_f32_mut<T: 'static>(x: &mut [T]) -> Option<&mut [f32]> {
    if TypeId::of::<T>() == TypeId::of::<f32>() {
        // SAFETY: as in `as_f32`; the exclusive borrow of `x` is moved into the result.
        Some(unsafe { &mut *(x as *mut [T] as *mut [f32]) })
    } else {
        None
    }
}

/// `max_i x_i` (`-inf` when empty; NaN ignored).
pub fn row_max<T: Real>(x: &[T]) -> T {
    if let Some(xf) = as_f32(x) {
        return T::of(max_f32(xf) as f64);
    }
    x.iter()
        .fold(T::neg_infinity(), |m, &v| if v > m { v } else { m })
}

/// `x_i <- e^(x_i - shift)` and the sum of the new values: [`exp_sub_sum_f32`] for `f32`, the
/// platform `exp` summed in order for `f64`.
pub fn exp_sub_sum<T: Real>(x: &mut [T], shift: T) -> T {
    let shift_f = shift.to_f32().unwrap_or(f32::NAN);
    if let Some(xf) = as_f32_mut(x) {
        return T::of(exp_sub_sum_f32(xf, shift_f) as f64);
    }
    let mut sum = T::zero();
    for v in x.iter_mut() {
        *v = (*v - shift).exp();
        sum += *v;
    }
    sum
}

/// Column softmax numerators of the row-major `k x cols` matrix `s`: `s_jc <- e^(s_jc -
/// shifts_c)`, `sums_c = sum_j s_jc`, summed over [`COL_PARTIALS`] partials (row `j` into
/// partial `j mod 4`, combined `(p0 + p2) + (p1 + p3)`) in both precisions
/// ([`exp_sub_cols_sum_f32`] for `f32`).
pub fn exp_sub_cols_sum<T: Real>(s: &mut [T], cols: usize, shifts: &[T], sums: &mut [T]) {
    assert!(
        cols > 0 && s.len().is_multiple_of(cols) && shifts.len() == cols && sums.len() == cols,
        "exp_sub_cols_sum: {} values, {} columns, {} shifts, {} sums",
        s.len(),
        cols,
        shifts.len(),
        sums.len()
    );
    if let (Some(sh), Some(out)) = (as_f32(shifts), as_f32_mut(sums)) {
        if let Some(sf) = as_f32_mut(s) {
            exp_sub_cols_sum_f32(sf, cols, sh, out);
            return;
        }
    }
    let mut acc = vec![T::zero(); COL_PARTIALS * cols];
    for (j, row) in s.chunks_exact_mut(cols).enumerate() {
        let a = &mut acc[(j % COL_PARTIALS) * cols..(j % COL_PARTIALS + 1) * cols];
        for ((v, &sh), a) in row.iter_mut().zip(shifts).zip(a.iter_mut()) {
            *v = (*v - sh).exp();
            *a += *v;
        }
    }
    for (c, out) in sums.iter_mut().enumerate() {
        *out = (acc[c] + acc[2 * cols + c]) + (acc[cols + c] + acc[3 * cols + c]);
    }
}

/// `x_j <- e^(x_j - shifts_j)`, `acc_j += x_j` ([`exp_sub_cols_acc_f32`] for `f32`).
pub fn exp_sub_cols_acc<T: Real>(x: &mut [T], shifts: &[T], acc: &mut [T]) {
    if let (Some(s), Some(a)) = (as_f32(shifts), as_f32_mut(acc)) {
        if let Some(xf) = as_f32_mut(x) {
            exp_sub_cols_acc_f32(xf, s, a);
            return;
        }
    }
    for ((v, &s), a) in x.iter_mut().zip(shifts).zip(acc.iter_mut()) {
        *v = (*v - s).exp();
        *a += *v;
    }
}

/// `out_j <- e^(x_j - shifts_j)`, `acc_j += out_j` ([`exp_sub_cols_into_f32`] for `f32`).
pub fn exp_sub_cols_into<T: Real>(x: &[T], shifts: &[T], out: &mut [T], acc: &mut [T]) {
    if let (Some(xf), Some(s)) = (as_f32(x), as_f32(shifts)) {
        if let (Some(o), Some(a)) = (as_f32_mut(out), as_f32_mut(acc)) {
            exp_sub_cols_into_f32(xf, s, o, a);
            return;
        }
    }
    for (((o, &v), &s), a) in out.iter_mut().zip(x).zip(shifts).zip(acc.iter_mut()) {
        *o = (v - s).exp();
        *a += *o;
    }
}

/// `acc_j <- max(acc_j, x_j)` and the row maximum `max_j x_j` (`-inf` when empty; NaN ignored).
pub fn max_row_cols<T: Real>(x: &[T], acc: &mut [T]) -> T {
    if let (Some(xf), Some(a)) = (as_f32(x), as_f32_mut(acc)) {
        return T::of(max_row_cols_f32(xf, a) as f64);
    }
    let mut m = T::neg_infinity();
    for (a, &v) in acc.iter_mut().zip(x) {
        if v > *a {
            *a = v;
        }
        if v > m {
            m = v;
        }
    }
    m
}

/// GELU in place: [`gelu_f32`] for `f32`, [`crate::nn::dense::activation::gelu_scalar`] (libm
/// `erf`) for `f64`.
pub fn gelu_slice<T: Real>(x: &mut [T]) {
    if let Some(xf) = as_f32_mut(x) {
        gelu_f32(xf);
        return;
    }
    x.iter_mut()
        .for_each(|v| *v = super::activation::gelu_scalar(*v));
}

/// `acc_j <- max(acc_j, x_j)`.
pub fn max_cols<T: Real>(x: &[T], acc: &mut [T]) {
    if let (Some(xf), Some(a)) = (as_f32(x), as_f32_mut(acc)) {
        max_cols_f32(xf, a);
        return;
    }
    for (a, &v) in acc.iter_mut().zip(x) {
        if v > *a {
            *a = v;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ulps(a: f32, b: f32) -> i64 {
        (a.to_bits() as i64 - b.to_bits() as i64).abs()
    }

    #[test]
    fn exp_within_one_ulp_of_correctly_rounded() {
        let mut worst = 0;
        let mut x = -87.3f32;
        while x < 88.0 {
            let want = (x as f64).exp() as f32;
            let got = exp_f32(x);
            worst = worst.max(ulps(got, want));
            x += 0.000_713;
        }
        assert!(worst <= 1, "worst error {worst} ulp");
        assert_eq!(exp_f32(0.0), 1.0);
        assert_eq!(exp_f32(f32::NEG_INFINITY), 0.0);
        assert_eq!(exp_f32(-100.0), 0.0);
        assert!(exp_f32(f32::NAN).is_nan());
        assert!(exp_f32(1000.0).is_finite());
    }

    #[test]
    fn kernels_match_scalar_definitions() {
        let x: Vec<f32> = (0..1003)
            .map(|i| ((i * 37 % 101) as f32 - 50.0) * 0.37)
            .collect();
        let m = max_f32(&x);
        assert_eq!(m, x.iter().cloned().fold(f32::NEG_INFINITY, f32::max));
        assert_eq!(max_f32(&[]), f32::NEG_INFINITY);
        let mut y = x.clone();
        let s = exp_sub_sum_f32(&mut y, m);
        let want: f64 = x.iter().map(|&v| ((v - m) as f64).exp()).sum();
        assert!(((s as f64) - want).abs() < 1e-5 * want, "{s} vs {want}");
        for (a, b) in y.iter().zip(&x) {
            assert_eq!(*a, exp_f32(b - m));
        }
        // the generic (baseline) build gives the same bits as the dispatched one
        let mut z = x.clone();
        assert_eq!(exp_sub_sum_generic(&mut z, m).to_bits(), s.to_bits());
        assert_eq!(z, y);
        // the column kernel: full and narrow stripes, 1..=3 remainder rows, against the scalar
        // definition in its order; dispatched, generic and float64 wrappers agree
        for (k, cols) in [(37usize, 64usize), (9, 100), (4, 3), (2, 64), (1, 1)] {
            let src: Vec<f32> = (0..k * cols).map(|i| x[i % 1003]).collect();
            let shifts: Vec<f32> = (0..cols).map(|c| (c as f32 * 0.37).sin() * 9.0).collect();
            let mut a = src.clone();
            let mut sums = vec![f32::NAN; cols];
            exp_sub_cols_sum_f32(&mut a, cols, &shifts, &mut sums);
            let mut b = src.clone();
            let mut sums_g = vec![f32::NAN; cols];
            exp_sub_cols_sum_generic(&mut b, cols, &shifts, &mut sums_g);
            assert_eq!(a, b);
            assert_eq!(sums, sums_g);
            for c in 0..cols {
                let mut p = [0.0f32; COL_PARTIALS];
                for j in 0..k {
                    let e = exp_f32(src[j * cols + c] - shifts[c]);
                    assert_eq!(a[j * cols + c], e);
                    p[j % COL_PARTIALS] += e;
                }
                assert_eq!(sums[c], (p[0] + p[2]) + (p[1] + p[3]));
            }
            let mut d: Vec<f64> = src.iter().map(|&v| v as f64).collect();
            let sh64: Vec<f64> = shifts.iter().map(|&v| v as f64).collect();
            let mut s64 = vec![0.0f64; cols];
            exp_sub_cols_sum(&mut d, cols, &sh64, &mut s64);
            for c in 0..cols {
                let want: f64 = (0..k)
                    .map(|j| (src[j * cols + c] as f64 - sh64[c]).exp())
                    .sum();
                assert!(
                    (s64[c] - want).abs() <= 1e-14 * want,
                    "{} vs {want}",
                    s64[c]
                );
                // a sum of k positive terms, each within 1 ulp: (k + 1) u relative at worst
                // (of the float32 differences, which round before the exponential)
                let want32: f64 = (0..k)
                    .map(|j| ((src[j * cols + c] - shifts[c]) as f64).exp())
                    .sum();
                let bound = (k as f64 + 1.0) * f32::EPSILON as f64 * want32;
                assert!(
                    (sums[c] as f64 - want32).abs() <= bound,
                    "{} vs {want32}",
                    sums[c]
                );
            }
        }
        let mut acc = vec![0.0f32; 1003];
        let shifts: Vec<f32> = (0..1003).map(|i| i as f32 * 0.01).collect();
        let mut w = x.clone();
        exp_sub_cols_acc_f32(&mut w, &shifts, &mut acc);
        for j in 0..1003 {
            assert_eq!(w[j], exp_f32(x[j] - shifts[j]));
            assert_eq!(acc[j], w[j]);
        }
        let mut out = vec![0.0f32; 1003];
        let mut acc2 = vec![1.0f32; 1003];
        exp_sub_cols_into_f32(&x, &shifts, &mut out, &mut acc2);
        for j in 0..1003 {
            assert_eq!(out[j], w[j]);
            assert_eq!(acc2[j], 1.0 + w[j]);
        }
        let mut cm = vec![0.0f32; 1003];
        let rm = max_row_cols_f32(&x, &mut cm);
        assert_eq!(rm, m);
        let mut cm2 = vec![0.0f32; 1003];
        assert_eq!(max_row_cols_generic(&x, &mut cm2), m);
        assert_eq!(cm, cm2);
        let mut cm64 = vec![0.0f64; 5];
        let rm64 = max_row_cols(&[1.0f64, -2.0, 7.0, 0.5, -1.0], &mut cm64);
        assert_eq!(rm64, 7.0);
        assert_eq!(cm64, vec![1.0, 0.0, 7.0, 0.5, 0.0]);
        let mut mx = vec![0.0f32; 1003];
        max_cols_f32(&x, &mut mx);
        for j in 0..1003 {
            assert_eq!(mx[j], x[j].max(0.0));
            assert_eq!(cm[j], x[j].max(0.0));
        }
    }

    #[test]
    fn erf_matches_libm_erff() {
        // bit-identical below 1.25 and from 6 on, within 1 ulp in between (exp_f32 for expf)
        let mut x = -7.0f32;
        let mut worst = 0;
        while x < 7.0 {
            let want = libm::erff(x);
            let got = erf_f32(x);
            if x.abs() < 1.25 || x.abs() >= 6.0 {
                assert_eq!(
                    got.to_bits(),
                    want.to_bits(),
                    "erf({x}) = {got}, libm {want}"
                );
            } else {
                worst = worst.max(ulps(got, want));
            }
            x += 0.000_37;
        }
        assert!(worst <= 1, "worst {worst} ulp");
        for x in [
            0.0f32, -0.0, 1e-30, -1e-9, 3e-5, 0.84375, 1.25, 2.857, 6.0, 1e30,
        ] {
            let (got, want) = (erf_f32(x), libm::erff(x));
            assert!(ulps(got, want) <= 1, "erf({x}) = {got}, libm {want}");
        }
        assert_eq!(erf_f32(f32::INFINITY), 1.0);
        assert_eq!(erf_f32(f32::NEG_INFINITY), -1.0);
        assert!(erf_f32(f32::NAN).is_nan());
        // the dispatched GELU equals the scalar form on the bit-identical range
        let xs: Vec<f32> = (0..1000).map(|i| (i as f32 - 500.0) * 0.0035).collect();
        let mut g = xs.clone();
        gelu_f32(&mut g);
        let mut h = xs.clone();
        gelu_generic(&mut h);
        assert_eq!(g, h);
        for (&v, &x) in g.iter().zip(&xs) {
            assert_eq!(v, crate::nn::dense::activation::gelu_scalar(x), "gelu({x})");
        }
    }

    #[test]
    fn every_isa_the_host_runs_gives_the_same_bits() {
        let x: Vec<f32> = (0..1037)
            .map(|i| ((i * 53 % 211) as f32 - 105.0) * 0.071)
            .collect();
        let shifts: Vec<f32> = (0..1037).map(|i| (i as f32 * 0.11).cos() * 3.0).collect();
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<u32>>();
        let run = |isa| {
            crate::isa::run_with(isa, 1, || {
                let mut out = vec![max_f32(&x).to_bits()];
                let mut e = x.clone();
                out.push(exp_sub_sum_f32(&mut e, 1.5).to_bits());
                out.extend(bits(&e));
                let (k, cols) = (17, 61);
                let mut m = x[..k * cols].to_vec();
                let mut sums = vec![0.0f32; cols];
                exp_sub_cols_sum_f32(&mut m, cols, &shifts[..cols], &mut sums);
                out.extend(bits(&m));
                out.extend(bits(&sums));
                let mut a = x.clone();
                let mut acc = vec![0.5f32; x.len()];
                exp_sub_cols_acc_f32(&mut a, &shifts, &mut acc);
                out.extend(bits(&a));
                out.extend(bits(&acc));
                let mut o = vec![0.0f32; x.len()];
                exp_sub_cols_into_f32(&x, &shifts, &mut o, &mut acc);
                out.extend(bits(&o));
                out.extend(bits(&acc));
                let mut cm = shifts.clone();
                out.push(max_row_cols_f32(&x, &mut cm).to_bits());
                max_cols_f32(&x, &mut cm);
                out.extend(bits(&cm));
                let mut g = x.clone();
                gelu_f32(&mut g);
                out.extend(bits(&g));
                out
            })
            .expect("a supported ISA")
        };
        let want = run(crate::isa::Isa::Scalar);
        for isa in crate::isa::supported() {
            assert!(run(isa) == want, "{isa} differs from scalar");
        }
    }

    #[test]
    fn generic_wrappers_take_the_right_path() {
        let mut a = vec![1.0f64, 2.0, 3.0];
        let s = exp_sub_sum(&mut a, 3.0);
        assert_eq!(a, vec![(-2.0f64).exp(), (-1.0f64).exp(), 1.0]);
        assert_eq!(s, (-2.0f64).exp() + (-1.0f64).exp() + 1.0);
        assert_eq!(row_max(&[1.0f64, 5.0, -2.0]), 5.0);
        let mut b = vec![1.0f32, 2.0, 3.0];
        let s = exp_sub_sum(&mut b, 3.0f32);
        assert_eq!(b[2], 1.0);
        assert!((s - 1.503_214_7).abs() < 1e-6);
        assert_eq!(row_max(&[1.0f32, 5.0, -2.0]), 5.0);
    }
}
