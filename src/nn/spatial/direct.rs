//! Direct float32 convolution for the layers where im2col + GEMM and Winograd are overhead-bound:
//! few input or output channels (XFeat's 1 -> 4 -> 8 -> 24 stem), strided layers and 1x1 layers on
//! small maps.
//!
//! `y[o, i, j] = act(alpha[o] sum_{c, p, q} w[o, c, p, q] x[c, s_h i - p_h + p, s_w j - p_w + q]
//! + beta[o])` (dilation 1, zeros outside), computed without a column matrix:
//! 1. the output rows are cut into bands; each band copies the input rows it reads into
//!    zero-padded rows split into the `s_w` column phases (`phase_r[t] = x_pad[s_w t + r]`), so
//!    that the taps `q` of a strided row are contiguous (`x_pad[s_w j + q] = phase_{q mod s_w}[j
//!    + q / s_w]`), in a per-thread buffer small enough to stay in L2 while the band is computed;
//! 2. every output row is a sum over the taps `(c, p, q)` in this fixed order of
//!    `w[o, c, p, q] * phase row`, accumulated in registers for a block of `OB` output channels by
//!    `W` columns (AVX-512: 16 vectors of 16 lanes; AVX2: 12 vectors of 8 lanes), taps whose
//!    input row lies in the padding skipped (they add zero); the order per output element does
//!    not depend on the block, so every fused kernel gives the same bits;
//! 3. the epilogue `act(acc alpha + beta)` writes the block.
//!
//! Bands run in parallel on rayon; each output element is one sum of fixed order, so the result
//! depends neither on the thread count nor on the band size. The accumulation follows [`crate::isa::current`]:
//! `avx512` uses AVX-512 fused multiply-adds (intrinsics), `avx2` AVX2 + FMA intrinsics with
//! their own register blocks, `scalar` a plain multiply and add: the first two give
//! bit-identical results (tested), the third differs by float32 rounding only.

use super::conv::Activation;
use crate::isa::Isa;
use ndarray::{ArrayViewMut3, Axis};
use rayon::prelude::*;

/// Shape of one direct convolution (input `ci x h x w`, weight `co x ci x kh x kw`).
#[derive(Clone, Copy, Debug)]
pub(crate) struct DirectShape {
    pub ci: usize,
    pub h: usize,
    pub w: usize,
    pub co: usize,
    pub kh: usize,
    pub kw: usize,
    pub stride: (usize, usize),
    pub padding: (usize, usize),
    pub ho: usize,
    pub wo: usize,
}

/// Which accumulation kernel runs: [`Kernel::of`] the [`crate::isa`] choice, or (tests) the
/// portable loop with `mul_add` on the baseline target.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Kernel {
    /// AVX-512F intrinsics with fused multiply-adds ([`Isa::Avx512`]).
    Avx512,
    /// The portable loop compiled for AVX2 + FMA, with `mul_add` ([`Isa::Avx2`]).
    Avx2Fma,
    /// The portable loop with `mul_add` on the baseline target (slow, software fma: tests only).
    #[cfg_attr(not(test), allow(dead_code))]
    GenericFma,
    /// The portable loop with a separate multiply and add ([`Isa::Scalar`]).
    Generic,
}

impl Kernel {
    /// The kernel of an instruction-set level.
    pub(crate) fn of(isa: Isa) -> Kernel {
        match isa {
            Isa::Avx512 => Kernel::Avx512,
            Isa::Avx2 => Kernel::Avx2Fma,
            Isa::Scalar => Kernel::Generic,
        }
    }
}

/// The block `(OB, W)` of `OB` output channels by `W` columns, among `choices`, that wastes the
/// fewest multiply-adds on the padding of the last channel block and the last column strip; ties
/// go to the earlier choice (wider strips: fewer broadcasts per multiply-add).
fn blocking(co: usize, wo: usize, choices: &[(usize, usize)]) -> (usize, usize) {
    let mut best = choices[0];
    let mut best_cost = usize::MAX;
    for &(ob, wb) in choices {
        let cost = co.div_ceil(ob) * ob * wo.div_ceil(wb) * wb;
        if cost < best_cost {
            best = (ob, wb);
            best_cost = cost;
        }
    }
    best
}

/// Blocks of the AVX-512 and portable kernels: 16 accumulators of 16 lanes (of 32 registers).
const BLOCKS_512: [(usize, usize); 3] = [(4, 64), (8, 32), (16, 16)];
/// Blocks of the AVX2 kernel: 12 accumulators of 8 lanes, leaving 4 of the 16 registers for the
/// `W / 8` input vectors and the broadcast weight.
const BLOCKS_256: [(usize, usize); 3] = [(4, 24), (6, 16), (12, 8)];

/// Direct convolution of one image: `x` is `ci x h x w` (row-major), `weight` is
/// `co x ci x kh x kw`, `out` is `co x ho x wo`; writes `act(acc alpha[o] + beta[o])`.
#[allow(clippy::too_many_arguments)]
pub(crate) fn conv_direct_f32(
    x: &[f32],
    g: &DirectShape,
    weight: &[f32],
    out: ArrayViewMut3<f32>,
    alpha: &[f32],
    beta: &[f32],
    act: Activation,
    kernel: Kernel,
) {
    let blocks = if kernel == Kernel::Avx2Fma {
        &BLOCKS_256
    } else {
        &BLOCKS_512
    };
    match blocking(g.co, g.wo, blocks) {
        (4, 64) => run::<4, 64>(x, g, weight, out, alpha, beta, act, kernel),
        (8, 32) => run::<8, 32>(x, g, weight, out, alpha, beta, act, kernel),
        (16, 16) => run::<16, 16>(x, g, weight, out, alpha, beta, act, kernel),
        (4, 24) => run::<4, 24>(x, g, weight, out, alpha, beta, act, kernel),
        (6, 16) => run::<6, 16>(x, g, weight, out, alpha, beta, act, kernel),
        _ => run::<12, 8>(x, g, weight, out, alpha, beta, act, kernel),
    }
}

#[allow(clippy::too_many_arguments)]
fn run<const OB: usize, const W: usize>(
    x: &[f32],
    g: &DirectShape,
    weight: &[f32],
    mut out: ArrayViewMut3<f32>,
    alpha: &[f32],
    beta: &[f32],
    act: Activation,
    kernel: Kernel,
) {
    let DirectShape {
        ci,
        h,
        w,
        co,
        kh,
        kw,
        stride: (sh, sw),
        padding: (ph, pw),
        ho,
        wo,
    } = *g;
    assert_eq!(x.len(), ci * h * w, "direct conv: input size");
    assert_eq!(weight.len(), co * ci * kh * kw, "direct conv: weight size");
    assert_eq!(out.dim(), (co, ho, wo), "direct conv: output size");
    assert!(
        alpha.len() == co && beta.len() == co,
        "direct conv: epilogue"
    );
    let wb = W;
    let wo_pad = wo.div_ceil(wb) * wb;
    // one phase row holds every column a strip reads: j0 + l + q / s_w < wo_pad + (kw - 1) / s_w
    let plen = wo_pad + (kw - 1) / sw;
    let row_len = sw * plen;
    // weights packed per block: wp[b][(c kh + p) kw + q][o], zeros past co
    let nb = co.div_ceil(OB);
    let taps = ci * kh * kw;
    let mut wp = vec![0.0f32; nb * taps * OB];
    for o in 0..co {
        let (b, oo) = (o / OB, o % OB);
        for t in 0..taps {
            wp[(b * taps + t) * OB + oo] = weight[o * taps + t];
        }
    }
    let wp = &wp[..];
    let rows_per_band = band_rows(ci * row_len, kh, sh, ho);
    #[cfg(test)]
    let rows_per_band = tests::BAND_OVERRIDE
        .with(|b| b.get())
        .unwrap_or(rows_per_band);
    out.axis_chunks_iter_mut(Axis(1), rows_per_band)
        .into_par_iter()
        .enumerate()
        .for_each_init(
            || (Vec::with_capacity(taps), vec![0.0f32; OB * wb]),
            |(steps, acc), (band, mut oband)| {
                let i0 = band * rows_per_band;
                let last = i0 + oband.dim().1 - 1;
                // the input rows this band reads, [y0, y1), phase-split into the thread's
                // scratch (reused between bands and calls; every element is written here)
                let y1 = (sh * last + kh).saturating_sub(ph).min(h);
                let y0 = (sh * i0).saturating_sub(ph).min(y1);
                let ny = y1 - y0;
                let mut xp = XP_SCRATCH.with(|c| c.take());
                xp.resize(ci * ny * row_len, 0.0);
                let xpv = &mut xp[..ci * ny * row_len];
                for c in 0..ci {
                    for y in y0..y1 {
                        let dst = &mut xpv[(c * ny + y - y0) * row_len..][..row_len];
                        phase_split(&x[(c * h + y) * w..][..w], dst, plen, sw, pw);
                    }
                }
                let xpv = &*xpv;
                for (ii, mut orow) in oband.axis_iter_mut(Axis(1)).enumerate() {
                    let i = i0 + ii;
                    // the taps of this output row whose input row is inside the image
                    steps.clear();
                    for c in 0..ci {
                        for p in 0..kh {
                            let y = (sh * i + p) as isize - ph as isize;
                            if y < 0 || y >= h as isize {
                                continue;
                            }
                            let base = (c * ny + y as usize - y0) * row_len;
                            for q in 0..kw {
                                steps
                                    .push((base + (q % sw) * plen + q / sw, (c * kh + p) * kw + q));
                            }
                        }
                    }
                    // bounds of every read below: src offset + j0 + wb <= src offset + wo_pad
                    if let Some(max_src) = steps.iter().map(|s| s.0).max() {
                        assert!(max_src + wo_pad <= xpv.len(), "direct conv: input bounds");
                    }
                    // channel blocks inside the column strips: the blocks of one strip read
                    // the same input columns, which are then in L1
                    for j0 in (0..wo_pad).step_by(wb) {
                        for b in 0..nb {
                            let wblk = &wp[b * taps * OB..(b + 1) * taps * OB];
                            match kernel {
                                #[cfg(target_arch = "x86_64")]
                                Kernel::Avx512
                                    if W.is_multiple_of(16)
                                        && std::arch::is_x86_feature_detected!("avx512f") =>
                                {
                                    // SAFETY: avx512f was detected just above; every source
                                    // read is at a step's offset + j0 + [0, W) <= max_src +
                                    // wo_pad <= xp.len() (asserted above; j0 + W <= wo_pad, a
                                    // multiple of W), every weight read at t OB + [0, OB) with
                                    // t < taps, inside `wblk`, and `acc` holds OB W values.
                                    unsafe { strip_avx512::<OB, W>(xpv, steps, wblk, j0, acc) }
                                }
                                #[cfg(target_arch = "x86_64")]
                                Kernel::Avx2Fma | Kernel::Avx512
                                    if W.is_multiple_of(8)
                                        && std::arch::is_x86_feature_detected!("avx2")
                                        && std::arch::is_x86_feature_detected!("fma") =>
                                {
                                    // SAFETY: avx2 and fma were detected just above; the reads
                                    // are in bounds as for the AVX-512 kernel (same contract).
                                    unsafe { strip_avx2::<OB, W>(xpv, steps, wblk, j0, acc) }
                                }
                                Kernel::Generic => {
                                    strip_generic::<OB, W, false>(xpv, steps, wblk, j0, acc)
                                }
                                _ => strip_generic::<OB, W, true>(xpv, steps, wblk, j0, acc),
                            }
                            let cols = wb.min(wo - j0.min(wo));
                            for oo in 0..OB {
                                let o = b * OB + oo;
                                if o >= co || cols == 0 {
                                    continue;
                                }
                                let (al, be) = (alpha[o], beta[o]);
                                let mut r = orow.row_mut(o);
                                let dst = r.as_slice_mut().expect("output rows are contiguous");
                                let src = &acc[oo * wb..oo * wb + cols];
                                for (d, &v) in dst[j0..j0 + cols].iter_mut().zip(src) {
                                    *d = act.apply(v * al + be);
                                }
                            }
                        }
                    }
                }
                XP_SCRATCH.with(|c| c.replace(xp));
            },
        );
}

/// Bytes of phase-split input one band holds (within a 512 KB L2 with room for the weights and
/// the band's output).
const BAND_BYTES: usize = 192 << 10;
/// Fewest bands a layer is cut into (when it has that many output rows), so that both threads
/// get work in balance.
const MIN_BANDS: usize = 8;

/// Output rows per band: as many as keep the band's `(rows - 1) s_h + k_h` phase-split input
/// rows (`row_elems` floats each) within [`BAND_BYTES`], at most `ceil(ho / MIN_BANDS)`, at least
/// one. The band size changes which rows are copied together, never a sum: results do not
/// depend on it.
fn band_rows(row_elems: usize, kh: usize, sh: usize, ho: usize) -> usize {
    let in_rows = (BAND_BYTES / (4 * row_elems.max(1))).max(kh);
    ((in_rows - kh) / sh + 1).min(ho.div_ceil(MIN_BANDS)).max(1)
}

/// One zero-padded input row `src` (`w` values) split into the `s_w` column phases of `plen`
/// entries each: `dst[r plen + t] = x_pad[s_w t + r]`, zero where `s_w t + r - p_w` lies outside
/// the row.
fn phase_split(src: &[f32], dst: &mut [f32], plen: usize, sw: usize, pw: usize) {
    let w = src.len();
    for (r, ph_row) in dst.chunks_exact_mut(plen).enumerate() {
        // phase entries t with 0 <= s_w t + r - p_w < w
        let lo = if pw > r { (pw - r).div_ceil(sw) } else { 0 }.min(plen);
        let hi = (w + pw).saturating_sub(r).div_ceil(sw).clamp(lo, plen);
        ph_row[..lo].fill(0.0);
        ph_row[hi..].fill(0.0);
        let first = sw * lo + r - pw;
        if sw == 1 {
            ph_row[lo..hi].copy_from_slice(&src[first..first + (hi - lo)]);
        } else if hi > lo {
            let seg = &src[first..first + sw * (hi - lo - 1) + 1];
            for (t, d) in ph_row[lo..hi].iter_mut().enumerate() {
                *d = seg[sw * t];
            }
        }
    }
}

thread_local! {
    /// The phase-split input rows of the last band this thread ran.
    static XP_SCRATCH: std::cell::Cell<Vec<f32>> = const { std::cell::Cell::new(Vec::new()) };
}

/// `acc[o W + l] = sum_steps wblk[t OB + o] * xp[s + j0 + l]` over `steps = (s, t)` in order,
/// each step one rounding (`mul_add` when `FUSED`) or two.
#[inline(always)]
fn strip_generic<const OB: usize, const W: usize, const FUSED: bool>(
    xp: &[f32],
    steps: &[(usize, usize)],
    wblk: &[f32],
    j0: usize,
    acc: &mut [f32],
) {
    let acc = &mut acc[..OB * W];
    acc.fill(0.0);
    for &(s, t) in steps {
        let src = &xp[s + j0..s + j0 + W];
        let wv = &wblk[t * OB..t * OB + OB];
        for (o, a) in acc.chunks_exact_mut(W).enumerate() {
            let wo = wv[o];
            for (av, &xv) in a.iter_mut().zip(src) {
                *av = if FUSED {
                    wo.mul_add(xv, *av)
                } else {
                    wo * xv + *av
                };
            }
        }
    }
}

/// Most vectors of one strip row held in registers (`W / lanes <= MAX_NV`).
const MAX_NV: usize = 4;

/// Defines `$name`, the `$lanes`-lane form of [`strip_generic`] with `FUSED` for one x86
/// instruction set: the `OB x W / $lanes` accumulators live in registers; the same fused
/// multiply-adds in the same order per element as every other fused kernel, hence the same bits.
/// The two instances ([`strip_avx2`], [`strip_avx512`]) differ only in their vector type's
/// intrinsics.
macro_rules! strip_kernel {
    ($(#[$doc:meta])* $name:ident, $feature:literal, $lanes:literal,
     $zero:ident, $load:ident, $set1:ident, $fmadd:ident, $store:ident) => {
        $(#[$doc])*
        ///
        /// # Safety
        #[doc = concat!("The CPU must support ", $feature, "; for every step `(s, t)`, ")]
        /// `s + j0 + W <= xp.len()` and `t OB + OB <= wblk.len()`. (`W` a multiple of the lane
        /// count, at most `MAX_NV` vectors, and `acc.len() >= OB W` are asserted.)
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = $feature)]
        unsafe fn $name<const OB: usize, const W: usize>(
            xp: &[f32],
            steps: &[(usize, usize)],
            wblk: &[f32],
            j0: usize,
            acc: &mut [f32],
        ) {
            use std::arch::x86_64::*;
            assert!(W.is_multiple_of($lanes) && W / $lanes <= MAX_NV && acc.len() >= OB * W);
            let nv = W / $lanes;
            let mut a = [[$zero(); MAX_NV]; OB];
            let xb = xp.as_ptr();
            let wbp = wblk.as_ptr();
            for &(s, t) in steps {
                debug_assert!(s + j0 + W <= xp.len() && t * OB + OB <= wblk.len());
                // SAFETY: in bounds by the function's contract.
                let src = unsafe { xb.add(s + j0) };
                let mut v = [$zero(); MAX_NV];
                for (n, vn) in v.iter_mut().enumerate().take(nv) {
                    // SAFETY: src + lanes n + [0, lanes) < s + j0 + W <= xp.len()
                    *vn = unsafe { $load(src.add($lanes * n)) };
                }
                for (o, ao) in a.iter_mut().enumerate() {
                    // SAFETY: t OB + o < t OB + OB <= wblk.len()
                    let bw = $set1(unsafe { *wbp.add(t * OB + o) });
                    for n in 0..nv {
                        ao[n] = $fmadd(bw, v[n], ao[n]);
                    }
                }
            }
            for (o, ao) in a.iter().enumerate() {
                for (n, &an) in ao.iter().enumerate().take(nv) {
                    // SAFETY: o W + lanes n + [0, lanes) <= OB W <= acc.len() (asserted above)
                    unsafe { $store(acc.as_mut_ptr().add(o * W + $lanes * n), an) };
                }
            }
        }
    };
}

strip_kernel!(
    /// AVX2 + FMA form of [`strip_generic`] with `FUSED` (12 of the 16 registers hold
    /// accumulators for the blocks of [`BLOCKS_256`]).
    strip_avx2, "avx2,fma", 8,
    _mm256_setzero_ps, _mm256_loadu_ps, _mm256_set1_ps, _mm256_fmadd_ps, _mm256_storeu_ps
);
strip_kernel!(
    /// AVX-512 form of [`strip_generic`] with `FUSED`.
    strip_avx512, "avx512f", 16,
    _mm512_setzero_ps, _mm512_loadu_ps, _mm512_set1_ps, _mm512_fmadd_ps, _mm512_storeu_ps
);

#[cfg(test)]
mod tests {
    use super::*;
    use crate::util::rng::Rng;
    use ndarray::Array3;

    fn reference(x: &[f64], g: &DirectShape, wt: &[f64]) -> Array3<f64> {
        let mut y = Array3::<f64>::zeros((g.co, g.ho, g.wo));
        for o in 0..g.co {
            for i in 0..g.ho {
                for j in 0..g.wo {
                    let mut s = 0.0;
                    for c in 0..g.ci {
                        for p in 0..g.kh {
                            for q in 0..g.kw {
                                let yy = (g.stride.0 * i + p) as isize - g.padding.0 as isize;
                                let xx = (g.stride.1 * j + q) as isize - g.padding.1 as isize;
                                if yy >= 0 && xx >= 0 && (yy as usize) < g.h && (xx as usize) < g.w
                                {
                                    s += wt[((o * g.ci + c) * g.kh + p) * g.kw + q]
                                        * x[(c * g.h + yy as usize) * g.w + xx as usize];
                                }
                            }
                        }
                    }
                    y[[o, i, j]] = s;
                }
            }
        }
        y
    }

    fn shapes() -> Vec<DirectShape> {
        let mk = |ci, h, w, co, k, s, p| {
            let ho = (h + 2 * p - k) / s + 1;
            let wo = (w + 2 * p - k) / s + 1;
            DirectShape {
                ci,
                h,
                w,
                co,
                kh: k,
                kw: k,
                stride: (s, s),
                padding: (p, p),
                ho,
                wo,
            }
        };
        vec![
            mk(1, 13, 37, 4, 3, 1, 1),
            mk(4, 14, 70, 8, 3, 2, 1),
            mk(8, 9, 21, 24, 3, 2, 1),
            mk(3, 11, 17, 5, 3, 1, 0),
            mk(24, 8, 41, 64, 3, 2, 1),
            mk(16, 5, 19, 65, 1, 1, 0),
            mk(7, 6, 33, 1, 1, 1, 0),
            mk(2, 10, 12, 3, 5, 1, 2),
            mk(2, 9, 15, 9, 4, 3, 2),
            mk(5, 7, 8, 12, 3, 1, 1),
        ]
    }

    #[test]
    fn direct_matches_f64_definition_on_every_kernel() {
        let mut rng = Rng::new(11);
        for g in shapes() {
            let x: Vec<f64> = (0..g.ci * g.h * g.w).map(|_| rng.normal()).collect();
            let wt: Vec<f64> = (0..g.co * g.ci * g.kh * g.kw)
                .map(|_| rng.normal() * 0.3)
                .collect();
            let alpha: Vec<f64> = (0..g.co).map(|_| 1.0 + 0.1 * rng.normal()).collect();
            let beta: Vec<f64> = (0..g.co).map(|_| rng.normal()).collect();
            let want = reference(&x, &g, &wt);
            let xf: Vec<f32> = x.iter().map(|&v| v as f32).collect();
            let wf: Vec<f32> = wt.iter().map(|&v| v as f32).collect();
            let (af, bf): (Vec<f32>, Vec<f32>) = (
                alpha.iter().map(|&v| v as f32).collect(),
                beta.iter().map(|&v| v as f32).collect(),
            );
            let scale = want.iter().fold(1.0f64, |m, v| m.max(v.abs()));
            let mut first: Option<Array3<f32>> = None;
            // every kernel the host runs, the fused portable loop, the unfused one last
            let mut kernels: Vec<Kernel> = crate::isa::supported()
                .into_iter()
                .rev()
                .map(Kernel::of)
                .filter(|k| *k != Kernel::Generic)
                .collect();
            kernels.extend([Kernel::GenericFma, Kernel::Generic]);
            for isa in kernels {
                for act in [Activation::Identity, Activation::Relu] {
                    let mut y = Array3::<f32>::from_elem((g.co, g.ho, g.wo), f32::NAN);
                    conv_direct_f32(&xf, &g, &wf, y.view_mut(), &af, &bf, act, isa);
                    for ((o, i, j), &v) in y.indexed_iter() {
                        let e = want[[o, i, j]] * alpha[o] + beta[o];
                        let e = if act == Activation::Relu {
                            e.max(0.0)
                        } else {
                            e
                        };
                        assert!(
                            (v as f64 - e).abs() <= 2e-6 * scale * (1.0 + alpha[o].abs()),
                            "{g:?} {isa:?} {act:?} at {o},{i},{j}: {v} vs {e}"
                        );
                    }
                    if act == Activation::Identity && isa != Kernel::Generic {
                        // the fused kernels agree bit for bit whatever the instruction set
                        match &first {
                            None => first = Some(y.clone()),
                            Some(f) => assert!(
                                f.iter()
                                    .zip(y.iter())
                                    .all(|(a, b)| a.to_bits() == b.to_bits()),
                                "{g:?}: {isa:?} differs from the widest kernel"
                            ),
                        }
                    }
                }
            }
        }
    }

    thread_local! {
        /// Output rows per band for the calls of this test thread (none: [`band_rows`]).
        pub(super) static BAND_OVERRIDE: std::cell::Cell<Option<usize>> =
            const { std::cell::Cell::new(None) };
    }

    #[test]
    fn direct_bit_identical_for_any_band_size() {
        let mut rng = Rng::new(5);
        for g in shapes() {
            let x: Vec<f32> = (0..g.ci * g.h * g.w).map(|_| rng.normal() as f32).collect();
            let wt: Vec<f32> = (0..g.co * g.ci * g.kh * g.kw)
                .map(|_| rng.normal() as f32)
                .collect();
            let (a, b) = (vec![0.5f32; g.co], vec![0.125f32; g.co]);
            let run = |band: Option<usize>| {
                BAND_OVERRIDE.with(|o| o.set(band));
                let mut y = Array3::<f32>::from_elem((g.co, g.ho, g.wo), f32::NAN);
                let k = Kernel::of(Isa::best());
                conv_direct_f32(&x, &g, &wt, y.view_mut(), &a, &b, Activation::Identity, k);
                BAND_OVERRIDE.with(|o| o.set(None));
                y
            };
            let want = run(None);
            for band in [1, 2, 3, g.ho] {
                let got = run(Some(band));
                assert!(
                    want.iter()
                        .zip(got.iter())
                        .all(|(u, v)| u.to_bits() == v.to_bits()),
                    "{g:?}: {band} rows per band differ from the default"
                );
            }
        }
    }

    #[test]
    fn band_rows_fit_the_band_and_split_the_layer() {
        // XFeat's 4 -> 8 stride-2 layer at 640 x 480: phase rows of 2 x 337 floats, 4 channels
        let r = band_rows(4 * 674, 3, 2, 240);
        assert!(((r - 1) * 2 + 3) * 4 * 674 * 4 <= BAND_BYTES, "{r}");
        assert!(r <= 240usize.div_ceil(MIN_BANDS) && r >= 1);
        // a row wider than the band still gets one output row per band
        assert_eq!(band_rows(1 << 20, 3, 1, 100), 1);
        assert_eq!(band_rows(10, 3, 1, 1), 1);
    }

    #[test]
    fn direct_bit_identical_for_one_and_two_threads() {
        let mut rng = Rng::new(3);
        let g = shapes()[2];
        let x: Vec<f32> = (0..g.ci * g.h * g.w).map(|_| rng.normal() as f32).collect();
        let wt: Vec<f32> = (0..g.co * g.ci * 9).map(|_| rng.normal() as f32).collect();
        let (a, b) = (vec![1.5f32; g.co], vec![-0.25f32; g.co]);
        let run = |t: usize| {
            crate::util::on_threads(t, || {
                let mut y = Array3::<f32>::zeros((g.co, g.ho, g.wo));
                conv_direct_f32(
                    &x,
                    &g,
                    &wt,
                    y.view_mut(),
                    &a,
                    &b,
                    Activation::Relu,
                    Kernel::of(Isa::best()),
                );
                y
            })
        };
        let (p, q) = (run(1), run(2));
        assert!(p
            .iter()
            .zip(q.iter())
            .all(|(u, v)| u.to_bits() == v.to_bits()));
    }
}
