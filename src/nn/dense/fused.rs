//! Fused float32 scaled dot-product attention (flash-attention style) for AVX2 + FMA.
//!
//! For one block of [`BR`] query rows and one block of at most [`BC`] keys, the scores
//! `S^T = K_blk (s Q_blk)^T` (`BC x BR`: one key per row, the queries along the vector lanes) are
//! computed by a register micro-kernel into a 16 KB tile that stays in L1; an online softmax
//! (Milakov & Gimelshein 2018, "Online normalizer calculation for softmax"; Dao et al. 2022,
//! FlashAttention, Alg. 1) keeps per query `i` the running maximum `m_i`, the running sum `l_i`
//! and the unnormalised output `O_i` (held transposed, `dv x BR`):
//!
//! ```text
//! m_i' = max(m_i, max_j s_ij)          f_i = e^(m_i - m_i')          p_ij = e^(s_ij - m_i')
//! l_i' = f_i l_i + sum_j p_ij          O_i' = f_i O_i + sum_j p_ij v_j
//! out_i = O_i / l_i  after the last key block (0 when l_i = 0: every key of the row masked)
//! ```
//!
//! so the `N x M` scores never leave L1 (the unfused path of `dense::attention` writes a
//! `M x 64` block, 512 KB for 2048 keys, which does not stay in a 512 KB L2). A maximum of
//! `-inf` (no unmasked key yet) shifts by 0 instead, so that `e^(-inf - shift) = 0` and no NaN
//! arises. Both products go through one micro-kernel, `C (R x 16) = init + A (R x kk) B (kk x 16)`
//! with `R <= 6` rows of broadcast `A` values and 16 lanes of `B` (12 accumulators of 8 lanes, the
//! AVX2 register file's 16 minus the two `B` vectors and the broadcast): for the scores
//! `A = K_blk` (row-major keys), `B = s Q_blk^T` (packed once per query block); for the output
//! `A = V_blk^T` (read from row-major `V` with strides), `B = P^T` (the tile), and `init = O^T f`.
//!
//! Rounding is fixed by the source: each product term is one fused multiply-add in the order of
//! the inner index, the exponentials are [`super::simd::exp_f32`] with the column sums of
//! [`super::simd::exp_sub_cols_sum`] (four partials per column), and every other operation is
//! per query lane. Results therefore do not depend on the thread count, on which task a query
//! falls into, or on whether the AVX2 micro-kernel or the portable one ([`Kernel::Portable`],
//! the same arithmetic with `f32::mul_add`) runs: the two are bit-identical (tested). They do
//! differ from the unfused path by float32 rounding (another summation order).

use super::simd::{exp_f32, exp_sub_cols_sum_generic, exp_sub_sum_generic};
use rayon::prelude::*;

/// Query rows per block: the vector lanes of the score tile (four strips of [`STRIP`]).
pub const BR: usize = 64;
/// Keys per block: the rows of the score tile (`BC x BR` floats, 16 KB).
pub const BC: usize = 64;
/// Lanes of one micro-tile (two AVX2 vectors); the cross attention's `dv` must be a multiple.
pub const STRIP: usize = 16;
/// Rows of one micro-tile (12 accumulators).
const MR: usize = 6;

/// Which micro-kernel the fused attention runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kernel {
    /// Portable Rust with `f32::mul_add` (any target; the reference the AVX2 kernel is tested
    /// against, bit for bit).
    Portable,
    /// AVX2 + FMA intrinsics; only constructible by [`Kernel::avx2`] on a CPU that has both.
    Avx2(Avx2Token),
}

/// Proof that the running CPU has AVX2 and FMA (private field: made only by [`Kernel::avx2`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Avx2Token(());

impl Kernel {
    /// The AVX2 kernel when the CPU has AVX2 and FMA ([`crate::isa::Isa::is_supported`], the
    /// crate's one detector).
    pub fn avx2() -> Option<Kernel> {
        crate::isa::Isa::Avx2
            .is_supported()
            .then_some(Kernel::Avx2(Avx2Token(())))
    }
}

/// How a micro-tile's accumulators start.
#[derive(Clone, Copy)]
enum Init<'a> {
    /// At zero.
    Zero,
    /// At `c[r][l] * f[l]` (the running output rescaled by `e^(m - m')`).
    Scaled(&'a [f32; STRIP]),
}

/// The bounds every micro-tile access stays within: `a[r rs + t cs]` for `r < rows`, `t < kk`;
/// `b[t ldb + l]` and `c[r ldc + l]` for `l < STRIP`.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn check_tile(
    rows: usize,
    kk: usize,
    a: usize,
    rs: usize,
    cs: usize,
    b: usize,
    ldb: usize,
    c: usize,
    ldc: usize,
) {
    assert!(
        (1..=MR).contains(&rows)
            && kk >= 1
            && (rows - 1) * rs + (kk - 1) * cs < a
            && (kk - 1) * ldb + STRIP <= b
            && (rows - 1) * ldc + STRIP <= c,
        "fused attention tile out of bounds: rows {rows}, kk {kk}, a {a} (rs {rs}, cs {cs}), b {b} (ldb {ldb}), c {c} (ldc {ldc})"
    );
}

/// `c[r ldc + l] = init + sum_{t < kk} a[r rs + t cs] b[t ldb + l]` (`r < R`, `l < 16`), each
/// term one fused multiply-add, in the order of `t`.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn tile_portable<const R: usize>(
    kk: usize,
    a: &[f32],
    rs: usize,
    cs: usize,
    b: &[f32],
    ldb: usize,
    c: &mut [f32],
    ldc: usize,
    init: Init,
) {
    check_tile(R, kk, a.len(), rs, cs, b.len(), ldb, c.len(), ldc);
    let mut acc = [[0.0f32; STRIP]; R];
    if let Init::Scaled(f) = init {
        for (r, row) in acc.iter_mut().enumerate() {
            for l in 0..STRIP {
                row[l] = c[r * ldc + l] * f[l];
            }
        }
    }
    for t in 0..kk {
        let bt = &b[t * ldb..t * ldb + STRIP];
        for (r, row) in acc.iter_mut().enumerate() {
            let x = a[r * rs + t * cs];
            for l in 0..STRIP {
                row[l] = x.mul_add(bt[l], row[l]);
            }
        }
    }
    for (r, row) in acc.iter().enumerate() {
        c[r * ldc..r * ldc + STRIP].copy_from_slice(row);
    }
}

/// [`tile_portable`] with AVX2 + FMA intrinsics: the same operations in the same order
/// (`vfmadd231ps` rounds `x b + acc` once, as `mul_add`), hence the same bits.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline]
#[allow(clippy::too_many_arguments)]
fn tile_avx2<const R: usize>(
    kk: usize,
    a: &[f32],
    rs: usize,
    cs: usize,
    b: &[f32],
    ldb: usize,
    c: &mut [f32],
    ldc: usize,
    init: Init,
) {
    use std::arch::x86_64::*;
    check_tile(R, kk, a.len(), rs, cs, b.len(), ldb, c.len(), ldc);
    let ap = a.as_ptr();
    let bp = b.as_ptr();
    let cp = c.as_mut_ptr();
    // SAFETY: `check_tile` (a real assertion, above) proved for the largest indices used here,
    // r = R - 1, t = kk - 1, lane 15: `(R-1) rs + (kk-1) cs < a.len()`, `(kk-1) ldb + 16 <=
    // b.len()`, `(R-1) ldc + 16 <= c.len()`; every pointer below is `base + r rs + t cs`,
    // `base + t ldb (+ 8)` or `base + r ldc (+ 8)` with r < R, t < kk, so each 8-lane unaligned
    // load / store (`loadu` / `storeu`, no alignment needed) and each scalar read lies inside
    // its slice. `c` is borrowed exclusively, `a` and `b` shared, so nothing aliases a write.
    // The intrinsics need AVX (loads, stores) and FMA, enabled on this function.
    unsafe {
        let mut acc = [[_mm256_setzero_ps(); 2]; R];
        if let Init::Scaled(f) = init {
            let f0 = _mm256_loadu_ps(f.as_ptr());
            let f1 = _mm256_loadu_ps(f.as_ptr().add(8));
            for (r, row) in acc.iter_mut().enumerate() {
                row[0] = _mm256_mul_ps(_mm256_loadu_ps(cp.add(r * ldc)), f0);
                row[1] = _mm256_mul_ps(_mm256_loadu_ps(cp.add(r * ldc + 8)), f1);
            }
        }
        for t in 0..kk {
            let b0 = _mm256_loadu_ps(bp.add(t * ldb));
            let b1 = _mm256_loadu_ps(bp.add(t * ldb + 8));
            for (r, row) in acc.iter_mut().enumerate() {
                let x = _mm256_set1_ps(*ap.add(r * rs + t * cs));
                row[0] = _mm256_fmadd_ps(x, b0, row[0]);
                row[1] = _mm256_fmadd_ps(x, b1, row[1]);
            }
        }
        for (r, row) in acc.iter().enumerate() {
            _mm256_storeu_ps(cp.add(r * ldc), row[0]);
            _mm256_storeu_ps(cp.add(r * ldc + 8), row[1]);
        }
    }
}

/// One micro-tile of `rows` (1..=6) rows with the chosen kernel.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn tile(
    kernel: Kernel,
    rows: usize,
    kk: usize,
    a: &[f32],
    rs: usize,
    cs: usize,
    b: &[f32],
    ldb: usize,
    c: &mut [f32],
    ldc: usize,
    init: Init,
) {
    macro_rules! by_rows {
        ($f:ident) => {
            match rows {
                1 => $f::<1>(kk, a, rs, cs, b, ldb, c, ldc, init),
                2 => $f::<2>(kk, a, rs, cs, b, ldb, c, ldc, init),
                3 => $f::<3>(kk, a, rs, cs, b, ldb, c, ldc, init),
                4 => $f::<4>(kk, a, rs, cs, b, ldb, c, ldc, init),
                5 => $f::<5>(kk, a, rs, cs, b, ldb, c, ldc, init),
                _ => $f::<MR>(kk, a, rs, cs, b, ldb, c, ldc, init),
            }
        };
    }
    match kernel {
        Kernel::Portable => by_rows!(tile_portable),
        #[cfg(target_arch = "x86_64")]
        // SAFETY: an `Avx2Token` exists only when AVX2 and FMA were detected on this CPU
        // (`Kernel::avx2`), the one requirement of the `#[target_feature]` function.
        Kernel::Avx2(_) => unsafe { by_rows!(tile_avx2) },
        #[cfg(not(target_arch = "x86_64"))]
        Kernel::Avx2(_) => by_rows!(tile_portable),
    }
}

/// The inputs of one attention call, row-major per head: `q` `H x N x d`, `k` `H x M x d`, `v`
/// `H x M x dv`, the mask transposed to `M x N` (`true` keeps), the score scale.
#[derive(Clone, Copy)]
pub struct Problem<'a> {
    /// Queries, `heads x n x d`.
    pub q: &'a [f32],
    /// Keys, `heads x m x d`.
    pub k: &'a [f32],
    /// Values, `heads x m x dv`.
    pub v: &'a [f32],
    /// The mask transposed, `m x n`, shared by the heads (`true` keeps a score); `None` keeps all.
    pub mask_t: Option<&'a [bool]>,
    /// Number of heads.
    pub heads: usize,
    /// Queries per head.
    pub n: usize,
    /// Keys per head.
    pub m: usize,
    /// Head dimension of queries and keys.
    pub d: usize,
    /// Head dimension of the values.
    pub dv: usize,
    /// The factor `s` of the scores `s q k^T` (applied to the packed queries).
    pub scale: f32,
}

/// Per-task buffers, allocated once per task (never in the block loops).
struct Work {
    /// `s Q_blk^T`, `d x BR` (pad lanes zero).
    qt: Vec<f32>,
    /// The running output transposed, `dv x BR`.
    ot: Vec<f32>,
    /// The score tile `S^T` / `P^T`, `BC x BR`.
    st: Vec<f32>,
    mx: [f32; BR],
    l: [f32; BR],
    shift: [f32; BR],
    f: [f32; BR],
    bmax: [f32; BR],
    bsum: [f32; BR],
}

impl Work {
    fn new(d: usize, dv: usize) -> Work {
        Work {
            qt: vec![0.0; d * BR],
            ot: vec![0.0; dv * BR],
            st: vec![0.0; BC * BR],
            mx: [0.0; BR],
            l: [0.0; BR],
            shift: [0.0; BR],
            f: [0.0; BR],
            bmax: [0.0; BR],
            bsum: [0.0; BR],
        }
    }
}

/// The column direction of the cross attention for one task ([`bidirectional_task`]): per key
/// `j` (a row of `b`) the running maximum `c_j`, sum `z_j` and accumulator `u_j` (`dv` values)
/// of `e^(s_ij - c_j)` and `e^(s_ij - c_j) va_i` over the task's query rows `i`.
struct Columns<'a> {
    /// `va` of the head, `rows(a) x dv`.
    va: &'a [f32],
    cmax: &'a mut [f32],
    csum: &'a mut [f32],
    acc: &'a mut [f32],
    /// The column numerators of one tile, `BC x BR`.
    et: &'a mut [f32],
}

/// Ones: the accumulator start of a product into a running state that was rescaled already.
const ONES: [f32; STRIP] = [1.0; STRIP];

/// One block of `rows <= BR` queries from row `r0` of head `head`: `out` is `rows x dv`; with
/// `cols`, also the column direction (the scores of the pad lanes are then `-inf`, so that they
/// add nothing to a column).
#[inline(always)]
fn query_block(
    kernel: Kernel,
    p: &Problem,
    head: usize,
    r0: usize,
    out: &mut [f32],
    w: &mut Work,
    mut cols: Option<&mut Columns>,
) {
    let (n, m, d, dv) = (p.n, p.m, p.d, p.dv);
    let rows = out.len() / dv;
    debug_assert!((1..=BR).contains(&rows) && r0 + rows <= n);
    let qh = &p.q[(head * n + r0) * d..(head * n + r0 + rows) * d];
    let kh = &p.k[head * m * d..(head + 1) * m * d];
    let vh = &p.v[head * m * dv..(head + 1) * m * dv];
    // s Q_blk^T, zero in the pad lanes (their scores are 0 and their outputs are not stored)
    for t in 0..d {
        let row = &mut w.qt[t * BR..(t + 1) * BR];
        for (i, x) in row.iter_mut().enumerate() {
            *x = if i < rows {
                p.scale * qh[i * d + t]
            } else {
                0.0
            };
        }
    }
    w.ot.fill(0.0);
    w.mx.fill(f32::NEG_INFINITY);
    w.l.fill(0.0);
    let qt = &w.qt[..];
    for j0 in (0..m).step_by(BC) {
        let bc = BC.min(m - j0);
        let st = &mut w.st[..bc * BR];
        // S^T = K_blk (s Q_blk^T), strip by strip of 16 queries
        for s in 0..BR / STRIP {
            let mut jr = 0;
            while jr < bc {
                let r = MR.min(bc - jr);
                tile(
                    kernel,
                    r,
                    d,
                    &kh[(j0 + jr) * d..],
                    d,
                    1,
                    &qt[s * STRIP..],
                    BR,
                    &mut st[jr * BR + s * STRIP..],
                    BR,
                    Init::Zero,
                );
                jr += r;
            }
        }
        if let Some(mt) = p.mask_t {
            for (jj, row) in st.chunks_exact_mut(BR).enumerate() {
                let keep = &mt[(j0 + jj) * n + r0..(j0 + jj) * n + r0 + rows];
                for (x, &k) in row.iter_mut().zip(keep) {
                    if !k {
                        *x = f32::NEG_INFINITY;
                    }
                }
            }
        }
        // online softmax: the block maxima, the rescale factors, the exponentials and sums
        w.bmax.fill(f32::NEG_INFINITY);
        if let Some(c) = cols.as_deref_mut() {
            column_pass(kernel, c, st, rows, j0, dv, &mut w.bmax);
        } else {
            block_maxima(kernel, st, &mut w.bmax);
        }
        for i in 0..BR {
            let old = w.mx[i];
            let new = if w.bmax[i] > old { w.bmax[i] } else { old };
            let so = if old == f32::NEG_INFINITY { 0.0 } else { old };
            let sn = if new == f32::NEG_INFINITY { 0.0 } else { new };
            // e^0 = 1 exactly when the maximum did not grow; an earlier state that was all
            // zeros (no unmasked key yet) stays zero whatever f is (f is finite)
            w.f[i] = exp_f32(so - sn);
            w.shift[i] = sn;
            w.mx[i] = new;
        }
        exp_sub_cols_sum_generic(st, BR, &w.shift, &mut w.bsum);
        for i in 0..BR {
            w.l[i] = w.l[i] * w.f[i] + w.bsum[i];
        }
        // O^T = O^T f + V_blk^T P^T
        let st = &w.st[..bc * BR];
        for s in 0..BR / STRIP {
            let fs: &[f32; STRIP] = w.f[s * STRIP..(s + 1) * STRIP]
                .try_into()
                .expect("STRIP lanes");
            let mut r = 0;
            while r < dv {
                let rr = MR.min(dv - r);
                tile(
                    kernel,
                    rr,
                    bc,
                    &vh[j0 * dv + r..],
                    1,
                    dv,
                    &st[s * STRIP..],
                    BR,
                    &mut w.ot[r * BR + s * STRIP..],
                    BR,
                    Init::Scaled(fs),
                );
                r += rr;
            }
        }
    }
    for (i, orow) in out.chunks_exact_mut(dv).enumerate() {
        let z = w.l[i];
        if z == 0.0 {
            orow.fill(0.0);
        } else {
            for (c, o) in orow.iter_mut().enumerate() {
                *o = w.ot[c * BR + i] / z;
            }
        }
    }
}

/// The lane maxima of a score tile (`bc` key rows of `BR` query lanes): `bmax[i] = max(bmax[i],
/// st[j BR + i])` over the rows, as `if x > m { x } else { m }` ([`row_maxima`] says why that
/// form and why it gives the outputs of `f32::max`). On AVX2 the 64 lanes stay in eight vector
/// registers over the rows (`f32::max` compiled to `vmaxps` with a NaN test and a blend).
#[inline(always)]
fn block_maxima(kernel: Kernel, st: &[f32], bmax: &mut [f32; BR]) {
    assert!(
        st.len().is_multiple_of(BR),
        "a score tile has rows of BR lanes"
    );
    match kernel {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: an `Avx2Token` exists only on a CPU with AVX2 and FMA (`Kernel::avx2`).
        Kernel::Avx2(_) => unsafe { block_maxima_avx2(st, bmax) },
        _ => {
            for row in st.chunks_exact(BR) {
                for (b, &x) in bmax.iter_mut().zip(row) {
                    *b = if x > *b { x } else { *b };
                }
            }
        }
    }
}

/// [`block_maxima`] with AVX2 (`_mm256_max_ps(x, m)` is `x > m ? x : m`).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline]
fn block_maxima_avx2(st: &[f32], bmax: &mut [f32; BR]) {
    use std::arch::x86_64::*;
    const V: usize = BR / 8;
    assert!(
        st.len().is_multiple_of(BR),
        "a score tile has rows of BR lanes"
    );
    // SAFETY: `bmax` has BR = 8 V floats and each row of `st` BR (its length is a multiple of
    // BR, asserted); every access is an unaligned 8-lane load or store at `8 v < BR` from the
    // start of `bmax` or of a row, so inside the slices. `bmax` is borrowed exclusively and `st`
    // shared, so nothing aliases a write. AVX is enabled here.
    unsafe {
        let bp = bmax.as_mut_ptr();
        let mut m: [__m256; V] = std::array::from_fn(|v| _mm256_loadu_ps(bp.add(8 * v)));
        for row in st.chunks_exact(BR) {
            let rp = row.as_ptr();
            for (v, mv) in m.iter_mut().enumerate() {
                *mv = _mm256_max_ps(_mm256_loadu_ps(rp.add(8 * v)), *mv);
            }
        }
        for (v, mv) in m.iter().enumerate() {
            _mm256_storeu_ps(bp.add(8 * v), *mv);
        }
    }
}

/// The maximum of one key row of a score tile (`BR` lanes) and, lane by lane, `bmax[i] =
/// max(bmax[i], row[i])`, both as `if x > m { x } else { m }`: per lane of 16 first, then over the
/// 16 lanes in order. Scores are never NaN here; which of two equal zeros is kept does not change
/// any output (the maxima only shift exponentials and are compared), and both kernels keep the
/// same one.
#[inline(always)]
fn row_maxima(kernel: Kernel, row: &[f32], bmax: &mut [f32; BR]) -> f32 {
    assert_eq!(row.len(), BR, "a score-tile row has BR lanes");
    let mut lanes = [f32::NEG_INFINITY; STRIP];
    match kernel {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: an `Avx2Token` exists only on a CPU with AVX2 and FMA (`Kernel::avx2`).
        Kernel::Avx2(_) => unsafe { row_maxima_avx2(row, bmax, &mut lanes) },
        _ => {
            for (x16, b16) in row.chunks_exact(STRIP).zip(bmax.chunks_exact_mut(STRIP)) {
                for l in 0..STRIP {
                    let x = x16[l];
                    lanes[l] = if x > lanes[l] { x } else { lanes[l] };
                    b16[l] = if x > b16[l] { x } else { b16[l] };
                }
            }
        }
    }
    lanes
        .iter()
        .fold(f32::NEG_INFINITY, |m, &x| if x > m { x } else { m })
}

/// [`row_maxima`]'s lane loop with AVX2: `_mm256_max_ps(x, m)` is `x > m ? x : m` lane by lane
/// (Intel's definition), the portable loop's select. (`f32::max` compiled to a scalar compare,
/// NaN test and blend per score here, and the select form to scalar `vmaxss`.)
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline]
fn row_maxima_avx2(row: &[f32], bmax: &mut [f32; BR], lanes: &mut [f32; STRIP]) {
    use std::arch::x86_64::*;
    assert_eq!(row.len(), BR, "a score-tile row has BR lanes");
    // SAFETY: `row` has BR floats (asserted) and `bmax` BR, `lanes` STRIP = 16; every access
    // below is an unaligned 8-lane load or store at offset `c * 16 + h * 8` with `c < BR / 16`,
    // `h < 2`, so it ends at most at BR, inside each slice; `bmax` and `lanes` are exclusive
    // borrows and `row` a shared one, so nothing aliases a write. AVX is enabled here.
    unsafe {
        let (rp, bp) = (row.as_ptr(), bmax.as_mut_ptr());
        let mut m0 = _mm256_loadu_ps(lanes.as_ptr());
        let mut m1 = _mm256_loadu_ps(lanes.as_ptr().add(8));
        for c in 0..BR / STRIP {
            let x0 = _mm256_loadu_ps(rp.add(c * STRIP));
            let x1 = _mm256_loadu_ps(rp.add(c * STRIP + 8));
            m0 = _mm256_max_ps(x0, m0);
            m1 = _mm256_max_ps(x1, m1);
            let b0 = bp.add(c * STRIP);
            let b1 = bp.add(c * STRIP + 8);
            _mm256_storeu_ps(b0, _mm256_max_ps(x0, _mm256_loadu_ps(b0)));
            _mm256_storeu_ps(b1, _mm256_max_ps(x1, _mm256_loadu_ps(b1)));
        }
        _mm256_storeu_ps(lanes.as_mut_ptr(), m0);
        _mm256_storeu_ps(lanes.as_mut_ptr().add(8), m1);
    }
}

/// The column direction of one score tile `st` (`bc x BR`, queries `r0 .. r0 + rows` of the
/// task in the lanes, keys `j0 ..` in the rows), and the lane maxima `bmax` of the row
/// direction on the way: per key row `j` the row maximum `b_j`; where `b_j > c_j` the running
/// `z_j` and `u_j` are rescaled by `e^(c_j - b_j)` (0 when `c_j = -inf`) and `c_j = b_j`; then
/// `e_ij = e^(s_ij - c_j)`, `z_j += sum_i e_ij` ([`exp_sub_sum_generic`], 16 partials) and
/// `u_j += sum_i e_ij va_i` (micro-kernel, 16 lanes of `dv`).
#[inline(always)]
fn column_pass(
    kernel: Kernel,
    c: &mut Columns,
    st: &mut [f32],
    rows: usize,
    j0: usize,
    dv: usize,
    bmax: &mut [f32; BR],
) {
    let bc = st.len() / BR;
    for (jj, row) in st.chunks_exact_mut(BR).enumerate() {
        row[rows..].fill(f32::NEG_INFINITY);
        let bm = row_maxima(kernel, row, bmax);
        let j = j0 + jj;
        if bm > c.cmax[j] {
            let f = if c.cmax[j] == f32::NEG_INFINITY {
                0.0
            } else {
                exp_f32(c.cmax[j] - bm)
            };
            c.csum[j] *= f;
            c.acc[j * dv..(j + 1) * dv].iter_mut().for_each(|x| *x *= f);
            c.cmax[j] = bm;
        }
        let e = &mut c.et[jj * BR..(jj + 1) * BR];
        e.copy_from_slice(row);
        c.csum[j] += exp_sub_sum_generic(e, c.cmax[j]);
    }
    // U_blk += E Va_blk: rows of E are keys, lanes are 16 of the dv values
    let va_rows = c.va;
    for s in 0..dv / STRIP {
        let mut jr = 0;
        while jr < bc {
            let r = MR.min(bc - jr);
            tile(
                kernel,
                r,
                rows,
                &c.et[jr * BR..],
                BR,
                1,
                &va_rows[s * STRIP..],
                dv,
                &mut c.acc[(j0 + jr) * dv + s * STRIP..],
                dv,
                Init::Scaled(&ONES),
            );
            jr += r;
        }
    }
}

/// The query blocks of one task (`out`: whole blocks of head `head` from row `r0`).
#[inline(always)]
fn task(kernel: Kernel, p: &Problem, head: usize, r0: usize, out: &mut [f32]) {
    let mut w = Work::new(p.d, p.dv);
    for (blk, ob) in out.chunks_mut(BR * p.dv).enumerate() {
        query_block(kernel, p, head, r0 + blk * BR, ob, &mut w, None);
    }
}

/// The cross-attention task of `dense::bidirectional_attention` for head `head` and the rows
/// `r0 .. r0 + rows` of `a` (`p.q`; `p.k` is `b`, `p.v` is `vb`, `p.n` and `p.m` the rows of `a`
/// and `b`, scale folded in by the caller): `out_a` (`rows x dv`) fully, and the column state of
/// this chunk, `cmax`, `csum` (`m`), `acc` (`m x dv`), from `-inf`, 0, 0, which the caller merges
/// over the chunks. `dv` must be a multiple of 16.
///
/// # Panics
/// On sizes that do not match `p`.
#[allow(clippy::too_many_arguments)]
pub fn bidirectional_task(
    kernel: Kernel,
    p: &Problem,
    va: &[f32],
    head: usize,
    r0: usize,
    out_a: &mut [f32],
    cmax: &mut [f32],
    csum: &mut [f32],
    acc: &mut [f32],
) {
    let (n, m, dv) = (p.n, p.m, p.dv);
    let rows = out_a.len() / dv;
    assert!(
        dv.is_multiple_of(STRIP)
            && p.mask_t.is_none()
            && va.len() == p.heads * n * dv
            && r0 + rows <= n
            && cmax.len() == m
            && csum.len() == m
            && acc.len() == m * dv
            && p.q.len() == p.heads * n * p.d
            && p.k.len() == p.heads * m * p.d
            && p.v.len() == p.heads * m * dv,
        "fused cross attention: inconsistent sizes"
    );
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    #[allow(clippy::too_many_arguments)]
    fn run_avx2(
        kernel: Kernel,
        p: &Problem,
        va: &[f32],
        head: usize,
        r0: usize,
        out_a: &mut [f32],
        cmax: &mut [f32],
        csum: &mut [f32],
        acc: &mut [f32],
    ) {
        run(kernel, p, va, head, r0, out_a, cmax, csum, acc)
    }
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn run(
        kernel: Kernel,
        p: &Problem,
        va: &[f32],
        head: usize,
        r0: usize,
        out_a: &mut [f32],
        cmax: &mut [f32],
        csum: &mut [f32],
        acc: &mut [f32],
    ) {
        let mut w = Work::new(p.d, p.dv);
        let mut et = vec![0.0f32; BC * BR];
        let dv = p.dv;
        let vah = &va[head * p.n * dv..(head + 1) * p.n * dv];
        for (blk, ob) in out_a.chunks_mut(BR * dv).enumerate() {
            let rb = r0 + blk * BR;
            let mut cols = Columns {
                va: &vah[rb * dv..],
                cmax: &mut *cmax,
                csum: &mut *csum,
                acc: &mut *acc,
                et: &mut et,
            };
            query_block(kernel, p, head, rb, ob, &mut w, Some(&mut cols));
        }
    }
    match kernel {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: an `Avx2Token` exists only on a CPU with AVX2 and FMA (`Kernel::avx2`).
        Kernel::Avx2(_) => unsafe { run_avx2(kernel, p, va, head, r0, out_a, cmax, csum, acc) },
        _ => run(kernel, p, va, head, r0, out_a, cmax, csum, acc),
    }
}

/// [`task`] compiled for AVX2 + FMA (the exponentials, maxima and sums of the softmax inline
/// here and vectorise with 8 lanes).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn task_avx2(kernel: Kernel, p: &Problem, head: usize, r0: usize, out: &mut [f32]) {
    task(kernel, p, head, r0, out)
}

/// `out[h] = softmax(scale q[h] k[h]^T, mask) v[h]` (`out`: `H x N x dv`, row-major) by the fused
/// kernel: fixed tasks of `chunk_rows` query rows (a multiple of [`BR`]) per head on the rayon
/// pool; every query row's result is the same whatever the split and the thread count.
///
/// # Panics
/// When the slices do not have the sizes of `p` or `chunk_rows` is not a positive multiple of
/// [`BR`] (callers check shapes and return typed errors first).
pub fn attention(kernel: Kernel, p: &Problem, chunk_rows: usize, out: &mut [f32]) {
    let Problem {
        heads, n, m, d, dv, ..
    } = *p;
    assert!(
        p.q.len() == heads * n * d
            && p.k.len() == heads * m * d
            && p.v.len() == heads * m * dv
            && out.len() == heads * n * dv
            && p.mask_t.is_none_or(|mt| mt.len() == m * n)
            && chunk_rows > 0
            && chunk_rows.is_multiple_of(BR)
            && m > 0
            && d > 0
            && dv > 0,
        "fused attention: inconsistent sizes"
    );
    let mut tasks = Vec::with_capacity(heads * n.div_ceil(chunk_rows));
    for (head, out_h) in out.chunks_mut(n * dv).enumerate() {
        for (c, out_c) in out_h.chunks_mut(chunk_rows * dv).enumerate() {
            tasks.push((head, c * chunk_rows, out_c));
        }
    }
    tasks
        .into_par_iter()
        .for_each(|(head, r0, out_c)| match kernel {
            #[cfg(target_arch = "x86_64")]
            // SAFETY: an `Avx2Token` exists only on a CPU with AVX2 and FMA (`Kernel::avx2`).
            Kernel::Avx2(_) => unsafe { task_avx2(kernel, p, head, r0, out_c) },
            _ => task(kernel, p, head, r0, out_c),
        });
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::util::rng::Rng;

    fn rand(rng: &mut Rng, len: usize, s: f64) -> Vec<f32> {
        (0..len).map(|_| (rng.normal() * s) as f32).collect()
    }

    /// The attention of one head in float64 from float32 inputs, straight from the definition.
    #[allow(clippy::too_many_arguments)]
    fn naive(
        q: &[f32],
        k: &[f32],
        v: &[f32],
        mask_t: Option<&[bool]>,
        (h, n, m, d, dv): (usize, usize, usize, usize, usize),
        scale: f64,
    ) -> Vec<f64> {
        let mut out = vec![0.0f64; h * n * dv];
        for hh in 0..h {
            for i in 0..n {
                let s: Vec<f64> = (0..m)
                    .map(|j| {
                        if mask_t.is_some_and(|mt| !mt[j * n + i]) {
                            return f64::NEG_INFINITY;
                        }
                        scale
                            * (0..d)
                                .map(|t| {
                                    q[(hh * n + i) * d + t] as f64 * k[(hh * m + j) * d + t] as f64
                                })
                                .sum::<f64>()
                    })
                    .collect();
                let mx = s.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
                if mx == f64::NEG_INFINITY {
                    continue;
                }
                let e: Vec<f64> = s.iter().map(|x| (x - mx).exp()).collect();
                let z: f64 = e.iter().sum();
                for (j, ej) in e.iter().enumerate() {
                    for c in 0..dv {
                        out[(hh * n + i) * dv + c] += ej / z * v[(hh * m + j) * dv + c] as f64;
                    }
                }
            }
        }
        out
    }

    fn run(kernel: Kernel, p: &Problem, chunk_rows: usize, threads: usize) -> Vec<f32> {
        let mut out = vec![f32::NAN; p.heads * p.n * p.dv];
        crate::util::on_threads(threads, || attention(kernel, p, chunk_rows, &mut out));
        out
    }

    fn kernels() -> Vec<Kernel> {
        let mut k = vec![Kernel::Portable];
        k.extend(Kernel::avx2());
        k
    }

    #[test]
    fn row_maxima_of_both_kernels_agree_bit_for_bit() {
        let mut rng = Rng::new(4);
        for case in 0..20 {
            let mut row = rand(&mut rng, BR, 3.0);
            // equal zeros of both signs, masked scores and a row that is all -inf
            row[3] = 0.0;
            row[19] = -0.0;
            row[40 + case % 7] = f32::NEG_INFINITY;
            if case == 0 {
                row.fill(f32::NEG_INFINITY);
            }
            if case == 1 {
                row.iter_mut().for_each(|x| *x = -x.abs() - 1.0);
                row[10] = -0.0;
                row[50] = 0.0;
            }
            let start: [f32; BR] = std::array::from_fn(|i| if i % 5 == 0 { 0.5 } else { -0.0 });
            let mut want = start;
            let m = row_maxima(Kernel::Portable, &row, &mut want);
            let top = row.iter().copied().fold(f32::NEG_INFINITY, f32::max);
            assert_eq!(m, top, "case {case}");
            for i in 0..BR {
                assert_eq!(want[i], if row[i] > start[i] { row[i] } else { start[i] });
            }
            if let Some(k) = Kernel::avx2() {
                let mut got = start;
                let m2 = row_maxima(k, &row, &mut got);
                assert_eq!(m2.to_bits(), m.to_bits(), "case {case}");
                for i in 0..BR {
                    assert_eq!(got[i].to_bits(), want[i].to_bits(), "case {case} lane {i}");
                }
            }
        }
    }

    #[test]
    fn block_maxima_of_both_kernels_agree_bit_for_bit() {
        let mut rng = Rng::new(9);
        for rows in [1usize, 5, 64] {
            let mut st = rand(&mut rng, rows * BR, 2.0);
            st[7] = -0.0;
            st[(rows - 1) * BR + 7] = 0.0;
            st[(rows - 1) * BR + 20] = f32::NEG_INFINITY;
            let start: [f32; BR] = std::array::from_fn(|i| if i % 3 == 0 { -0.0 } else { -9.0 });
            let mut want = start;
            block_maxima(Kernel::Portable, &st, &mut want);
            for i in 0..BR {
                let m = (0..rows).fold(start[i], |m, j| {
                    let x = st[j * BR + i];
                    if x > m {
                        x
                    } else {
                        m
                    }
                });
                assert_eq!(want[i].to_bits(), m.to_bits(), "rows {rows} lane {i}");
            }
            if let Some(k) = Kernel::avx2() {
                let mut got = start;
                block_maxima(k, &st, &mut got);
                for i in 0..BR {
                    assert_eq!(got[i].to_bits(), want[i].to_bits(), "rows {rows} lane {i}");
                }
            }
        }
    }

    #[test]
    fn micro_tiles_of_both_kernels_agree_bit_for_bit() {
        let mut rng = Rng::new(21);
        let (kk, rs, cs, ldb, ldc) = (37usize, 41usize, 1usize, 19usize, 23usize);
        let a = rand(&mut rng, 6 * rs + kk, 1.0);
        let b = rand(&mut rng, kk * ldb + STRIP, 1.0);
        let c0 = rand(&mut rng, 6 * ldc + STRIP, 1.0);
        let f: [f32; STRIP] = std::array::from_fn(|l| 0.25 + l as f32 * 0.1);
        for rows in 1..=MR {
            for init in [Init::Zero, Init::Scaled(&f)] {
                let mut want = c0.clone();
                tile(
                    Kernel::Portable,
                    rows,
                    kk,
                    &a,
                    rs,
                    cs,
                    &b,
                    ldb,
                    &mut want,
                    ldc,
                    init,
                );
                // against the definition, in float64
                for r in 0..rows {
                    for l in 0..STRIP {
                        let base = match init {
                            Init::Zero => 0.0,
                            Init::Scaled(f) => c0[r * ldc + l] as f64 * f[l] as f64,
                        };
                        let x: f64 = base
                            + (0..kk)
                                .map(|t| a[r * rs + t * cs] as f64 * b[t * ldb + l] as f64)
                                .sum::<f64>();
                        assert!((want[r * ldc + l] as f64 - x).abs() < 1e-5 * (kk as f64));
                    }
                }
                // rows beyond the tile untouched
                assert_eq!(want[rows * ldc..], c0[rows * ldc..]);
                for kern in kernels() {
                    let mut got = c0.clone();
                    tile(kern, rows, kk, &a, rs, cs, &b, ldb, &mut got, ldc, init);
                    assert_eq!(
                        got.iter().map(|x| x.to_bits()).collect::<Vec<_>>(),
                        want.iter().map(|x| x.to_bits()).collect::<Vec<_>>(),
                        "{kern:?}, {rows} rows"
                    );
                }
            }
        }
    }

    #[test]
    #[should_panic(expected = "out of bounds")]
    fn a_tile_beyond_its_slices_is_refused() {
        let a = vec![0.0f32; 10];
        let b = vec![0.0f32; 16];
        let mut c = vec![0.0f32; 16];
        // two rows of a with stride 10 need 11 values
        tile(
            Kernel::Portable,
            2,
            1,
            &a,
            10,
            1,
            &b,
            16,
            &mut c,
            0,
            Init::Zero,
        );
    }

    #[test]
    fn matches_naive_attention_for_every_shape_class() {
        // (heads, n, m, d, dv): several query blocks with a partial one, m not a multiple of
        // BC, tiny m, n = 1, m < 6 (short tiles only), d and dv not multiples of 6
        let shapes = [
            (2, 2 * BR + 5, 3 * BC + 37, 16, 8),
            (1, 1, 1, 4, 3),
            (1, 1, 200, 64, 64),
            (3, 70, 5, 7, 13),
            (1, BR, BC, 64, 64),
        ];
        for (seed, &(h, n, m, d, dv)) in shapes.iter().enumerate() {
            let mut rng = Rng::new(100 + seed as u64);
            let q = rand(&mut rng, h * n * d, 1.0);
            let k = rand(&mut rng, h * m * d, 1.0);
            let v = rand(&mut rng, h * m * dv, 1.0);
            // a mask with a fully masked query row (3 when present), a fully masked key block
            let mask_t: Vec<bool> = (0..m * n)
                .map(|x| {
                    let (j, i) = (x / n, x % n);
                    i != 3 && (i + 2 * j) % 3 != 0 && !(BC..2 * BC).contains(&j)
                })
                .collect();
            for mask in [None, Some(&mask_t[..])] {
                for scale in [1.0 / (d as f32).sqrt(), 0.3] {
                    let p = Problem {
                        q: &q,
                        k: &k,
                        v: &v,
                        mask_t: mask,
                        heads: h,
                        n,
                        m,
                        d,
                        dv,
                        scale,
                    };
                    let want = naive(&q, &k, &v, mask, (h, n, m, d, dv), scale as f64);
                    let reference = run(Kernel::Portable, &p, BR, 1);
                    for (x, y) in reference.iter().zip(&want) {
                        assert!(
                            (*x as f64 - y).abs() < 2e-6 * (1.0 + y.abs()),
                            "{x} vs {y} (shape {:?}, mask {})",
                            (h, n, m, d, dv),
                            mask.is_some()
                        );
                    }
                    if mask.is_some() && n > 3 {
                        assert!(reference[3 * dv..4 * dv].iter().all(|&x| x == 0.0));
                    }
                    // every kernel, 1 and 2 threads, one or several blocks per task: same bits
                    for kern in kernels() {
                        for (chunk, threads) in [(BR, 2), (2 * BR, 1), (4 * BR, 2)] {
                            let got = run(kern, &p, chunk, threads);
                            assert!(
                                got.iter()
                                    .zip(&reference)
                                    .all(|(a, b)| a.to_bits() == b.to_bits()),
                                "{kern:?}, chunks of {chunk}, {threads} threads"
                            );
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn large_score_ranges_stay_finite() {
        // scores spanning hundreds (rescale factors e^(m - m') that underflow to 0, maxima that
        // grow in late blocks): still the softmax of the definition
        let (h, n, m, d, dv) = (1, 9, 3 * BC + 1, 2, 3);
        let q: Vec<f32> = (0..n * d).map(|x| (x % 5) as f32 * 3.0 - 6.0).collect();
        let k: Vec<f32> = (0..m * d)
            .map(|x| (x as f32 * 0.37).sin() * 20.0 + (x / 100) as f32 * 5.0)
            .collect();
        let v: Vec<f32> = (0..m * dv).map(|x| (x as f32 * 0.11).cos()).collect();
        let p = Problem {
            q: &q,
            k: &k,
            v: &v,
            mask_t: None,
            heads: h,
            n,
            m,
            d,
            dv,
            scale: 1.0,
        };
        let want = naive(&q, &k, &v, None, (h, n, m, d, dv), 1.0);
        for kern in kernels() {
            let got = run(kern, &p, BR, 2);
            for (x, y) in got.iter().zip(&want) {
                assert!(x.is_finite() && (*x as f64 - y).abs() < 1e-5, "{x} vs {y}");
            }
        }
    }

    #[test]
    fn cross_attention_matches_naive_and_is_bit_identical_across_kernels_and_threads() {
        use crate::nn::dense::attention::bidirectional_with;
        use ndarray::Array3;
        // (heads, rows of a, rows of b, d, dv): partial query and key blocks, several chunks
        // (maxima rescaled across blocks), tiny b, one row of a
        for (seed, (h, m, n, d, dv)) in [
            (1u64, (2, 2 * BR + 9, 3 * BC + 5, 8, 16)),
            (2, (1, 9 * BR + 5, 70, 4, 32)),
            (3, (1, 1, 3, 5, 16)),
            (4, (3, 40, 1, 64, 16)),
        ] {
            let mut rng = Rng::new(200 + seed);
            let mut arr = |r: usize, c: usize, s: f64| {
                Array3::from_shape_vec((h, r, c), rand(&mut rng, h * r * c, s)).unwrap()
            };
            let (a, b) = (arr(m, d, 1.0), arr(n, d, 1.0));
            let (va, vb) = (arr(m, dv, 1.0), arr(n, dv, 1.0));
            let wa = naive(
                a.as_slice().unwrap(),
                b.as_slice().unwrap(),
                vb.as_slice().unwrap(),
                None,
                (h, m, n, d, dv),
                1.0,
            );
            let wb = naive(
                b.as_slice().unwrap(),
                a.as_slice().unwrap(),
                va.as_slice().unwrap(),
                None,
                (h, n, m, d, dv),
                1.0,
            );
            let run = |kern: Kernel, threads: usize| {
                crate::util::on_threads(threads, || {
                    bidirectional_with(Some(kern), a.view(), b.view(), va.view(), vb.view())
                        .unwrap()
                })
            };
            let (ra, rb) = run(Kernel::Portable, 1);
            for (x, y) in ra.iter().zip(&wa).chain(rb.iter().zip(&wb)) {
                assert!((*x as f64 - y).abs() < 1e-5 * (1.0 + y.abs()), "{x} vs {y}");
            }
            let bits = |x: &Array3<f32>| x.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
            for kern in kernels() {
                for threads in [1, 2] {
                    let (xa, xb) = run(kern, threads);
                    assert!(
                        bits(&xa) == bits(&ra) && bits(&xb) == bits(&rb),
                        "{kern:?}, {threads} threads"
                    );
                }
            }
        }
    }

    /// Times the products of a LightGlue layer at 2048 x 2048 keypoints (not a test: run with
    /// `cargo test --release --lib nn::dense::fused -- --ignored --nocapture`).
    #[test]
    #[ignore]
    fn profile_lightglue_layer_parts() {
        use crate::nn::dense::attention::{attention_with, bidirectional_with};
        use crate::nn::dense::gemm_row_tasks;
        use ndarray::Array3;
        let mut rng = Rng::new(1);
        let (h, n, d) = (4, 2048, 64);
        let mk =
            |rng: &mut Rng| Array3::from_shape_vec((h, n, d), rand(rng, h * n * d, 1.0)).unwrap();
        let (q, k, v) = (mk(&mut rng), mk(&mut rng), mk(&mut rng));
        let time = |name: &str, f: &mut dyn FnMut()| {
            f();
            let mut best = f64::INFINITY;
            for _ in 0..5 {
                let t = std::time::Instant::now();
                f();
                best = best.min(t.elapsed().as_secs_f64());
            }
            eprintln!("{name}: {:.1} ms", best * 1e3);
        };
        let kern = Kernel::avx2();
        // on-CPU time of the one pool thread (ns, /proc/thread-self/schedstat): what the work
        // costs when other processes share the cores
        let cpu_ns = || -> u64 {
            std::fs::read_to_string("/proc/thread-self/schedstat")
                .ok()
                .and_then(|t| t.split_whitespace().next()?.parse().ok())
                .unwrap_or(0)
        };
        let (mut unfused, mut fused) = (f64::INFINITY, f64::INFINITY);
        for _ in 0..6 {
            for (best, kk) in [(&mut unfused, None), (&mut fused, kern)] {
                let ns = crate::util::on_threads(1, || {
                    let c0 = cpu_ns();
                    attention_with(kk, q.view(), k.view(), v.view(), None, None).unwrap();
                    cpu_ns() - c0
                });
                *best = best.min(ns as f64 * 1e-9);
            }
        }
        eprintln!(
            "self attention 4 x 2048 x 2048 x 64, CPU time on 1 thread: unfused {:.1} ms, fused {:.1} ms",
            unfused * 1e3,
            fused * 1e3
        );
        let (mut unfused, mut fused) = (f64::INFINITY, f64::INFINITY);
        for _ in 0..4 {
            for (best, kk) in [(&mut unfused, None), (&mut fused, kern)] {
                let ns = crate::util::on_threads(1, || {
                    let c0 = cpu_ns();
                    bidirectional_with(kk, q.view(), k.view(), v.view(), q.view()).unwrap();
                    cpu_ns() - c0
                });
                *best = best.min(ns as f64 * 1e-9);
            }
        }
        eprintln!(
            "cross attention 4 x 2048 x 2048 x 64, CPU time on 1 thread: unfused {:.1} ms, fused {:.1} ms",
            unfused * 1e3,
            fused * 1e3
        );
        let x = rand(&mut rng, n * 512, 1.0);
        let w = rand(&mut rng, 768 * 512, 1.0);
        let mut y = vec![0.0f32; n * 768];
        time("linear 2048 x 256 -> 768 (Wqkv)", &mut || {
            gemm_row_tasks(
                n,
                768,
                256,
                1.0,
                &x[..n * 256],
                &w[..768 * 256],
                true,
                false,
                &mut y,
            )
        });
        time("linear 2048 x 256 -> 256", &mut || {
            gemm_row_tasks(
                n,
                256,
                256,
                1.0,
                &x[..n * 256],
                &w[..256 * 256],
                true,
                false,
                &mut y[..n * 256],
            )
        });
        time("linear 2048 x 512 -> 512", &mut || {
            gemm_row_tasks(
                n,
                512,
                512,
                1.0,
                &x,
                &w[..512 * 512],
                true,
                false,
                &mut y[..n * 512],
            )
        });
        let mut g = rand(&mut rng, n * 512, 1.0);
        time("gelu 2048 x 512", &mut || {
            crate::nn::dense::simd::gelu_f32(&mut g)
        });
    }
}
