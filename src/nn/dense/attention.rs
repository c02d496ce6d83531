//! Scaled dot-product multi-head attention, tiled over blocks of query rows.
//!
//! `softmax(scale * Q K^T + mask) V` per head, as `torch.nn.functional.scaled_dot_product_attention`
//! (default `scale = d^-1/2`; a boolean mask keeps the `true` entries). The `N x M` similarity of a
//! head is never materialised: the query rows of each head are split into a fixed number of
//! chunks of whole [`QUERY_BLOCK`]s, and each chunk (one parallel task) computes its blocks in
//! turn into one scratch buffer it allocates once, so memory stays `tasks x QUERY_BLOCK x M`.
//! Every output row is produced by the same sequence of operations whatever the thread count.
//!
//! A block's similarity is held transposed, `S^T = K Q_blk^T` (`M x 64`, one key per row): this
//! tall product ran 1.3x faster in faer than the wide `Q_blk K^T` (`64 x M`), which re-packs `K`
//! for every block (docs/components/lightglue.md). The softmax then runs down the columns
//! ([`exp_sub_cols_sum`]) and the output is `(S^T)^T V`.

use super::simd::{as_f32, as_f32_mut, exp_sub_cols_sum, exp_sub_sum, max_cols, max_row_cols};
use super::{contiguous, fused, scratch};
use crate::nn::{NnError, NnResult};
use crate::Real;
use ndarray::{Array3, ArrayView2, ArrayView3};
use rayon::prelude::*;
use std::any::TypeId;

/// Query rows per tile.
pub const QUERY_BLOCK: usize = 64;
// the fused kernel takes the same tasks: whole blocks of its own size
const _: () = assert!(QUERY_BLOCK.is_multiple_of(fused::BR));

/// `out[h] = softmax(scale * q[h] k[h]^T, masked) v[h]` for `q`: `H x N x d`, `k`: `H x M x d`,
/// `v`: `H x M x dv`; output `H x N x dv`.
///
/// `mask` (`N x M`, shared by all heads) keeps the entries that are `true`; a query row whose
/// entries are all masked gets a zero output (what LightGlue's `nan_to_num` after torch's NaN
/// gives). `scale` defaults to `d^-1/2`. An empty `M` gives zeros (upstream `Attention.forward`).
///
/// Float32 under `DESCSYNTH_ISA=avx2` runs the fused kernel of [`fused`] (scores, online softmax
/// and value product per L1 tile); float64 and the other instruction sets the tiled path below.
pub fn scaled_dot_product_attention<T: Real>(
    q: ArrayView3<T>,
    k: ArrayView3<T>,
    v: ArrayView3<T>,
    mask: Option<ArrayView2<bool>>,
    scale: Option<T>,
) -> NnResult<Array3<T>> {
    attention_with(fused_kernel::<T>(), q, k, v, mask, scale)
}

/// [`scaled_dot_product_attention`] with the fused kernel `kernel` (float32 only; ignored for
/// float64), or the unfused path for `None`.
pub(crate) fn attention_with<T: Real>(
    kernel: Option<fused::Kernel>,
    q: ArrayView3<T>,
    k: ArrayView3<T>,
    v: ArrayView3<T>,
    mask: Option<ArrayView2<bool>>,
    scale: Option<T>,
) -> NnResult<Array3<T>> {
    let (h, n, d) = q.dim();
    let (hk, m, dk) = k.dim();
    let (hv, mv, dv) = v.dim();
    if hk != h || dk != d {
        return Err(NnError::ShapeMismatch {
            op: "attention",
            lhs: q.shape().to_vec(),
            rhs: k.shape().to_vec(),
            detail: "q and k need the same heads and head dimension".into(),
        });
    }
    if hv != h || mv != m {
        return Err(NnError::ShapeMismatch {
            op: "attention",
            lhs: k.shape().to_vec(),
            rhs: v.shape().to_vec(),
            detail: "k and v need the same heads and length".into(),
        });
    }
    if let Some(mk) = &mask {
        if mk.dim() != (n, m) {
            return Err(NnError::ShapeMismatch {
                op: "attention",
                lhs: vec![n, m],
                rhs: mk.shape().to_vec(),
                detail: "mask must be N x M".into(),
            });
        }
    }
    if n == 0 || m == 0 || h == 0 || dv == 0 {
        let out = vec![T::zero(); h * n * dv];
        return Ok(Array3::from_shape_vec((h, n, dv), out).expect("sized"));
    }
    // every block of `out` is written by its product (beta = 0), then normalised
    let mut out = scratch::take(h * n * dv);
    let scale = scale.unwrap_or_else(|| T::one() / T::of(d as f64).sqrt());
    let qs = contiguous(&q);
    let ks = contiguous(&k);
    let vs = contiguous(&v);
    // the mask transposed to keys x queries, the layout of S^T
    let mask_t: Option<Vec<bool>> = mask.map(|mk| {
        let mut t = vec![false; m * n];
        for ((i, j), &keep) in mk.indexed_iter() {
            t[j * n + i] = keep;
        }
        t
    });
    // fixed tasks of whole query blocks (independent of the thread count); each allocates its
    // similarity scratch once, so a forward does a handful of allocations, not one per split
    let chunks = row_chunks(h, n);
    let chunk_rows = n.div_ceil(QUERY_BLOCK).div_ceil(chunks) * QUERY_BLOCK;
    if let Some(kernel) = kernel {
        let (qf, kf, vf) = (as_f32(&qs[..]), as_f32(&ks[..]), as_f32(&vs[..]));
        if let (Some(qf), Some(kf), Some(vf), Some(of)) = (qf, kf, vf, as_f32_mut(&mut out[..])) {
            let p = fused::Problem {
                q: qf,
                k: kf,
                v: vf,
                mask_t: mask_t.as_deref(),
                heads: h,
                n,
                m,
                d,
                dv,
                scale: scale.to_f32().unwrap_or(f32::NAN),
            };
            fused::attention(kernel, &p, chunk_rows, of);
            return Ok(Array3::from_shape_vec((h, n, dv), out).expect("sized"));
        }
    }
    let mut tasks = Vec::with_capacity(h * n.div_ceil(chunk_rows));
    for (head, out_h) in out.chunks_mut(n * dv).enumerate() {
        for (c, out_c) in out_h.chunks_mut(chunk_rows * dv).enumerate() {
            tasks.push((head, c * chunk_rows, out_c));
        }
    }
    tasks.into_par_iter().for_each(|(head, c0, out_c)| {
        let qh = &qs[head * n * d..(head + 1) * n * d];
        let kh = &ks[head * m * d..(head + 1) * m * d];
        let vh = &vs[head * m * dv..(head + 1) * m * dv];
        // the transposed similarity S^T (m x rows): written by the block product before any read
        let mut st = scratch::take(m * QUERY_BLOCK);
        let mut colsum = [T::zero(); QUERY_BLOCK];
        let mut colmax = [T::zero(); QUERY_BLOCK];
        for (blk, out_b) in out_c.chunks_mut(QUERY_BLOCK * dv).enumerate() {
            let r0 = c0 + blk * QUERY_BLOCK;
            let rows = out_b.len() / dv;
            let s = &mut st[..m * rows];
            // S^T = scale K Qb^T: a tall product (m x rows, inner d), which runs faster than
            // the wide Qb K^T (rows x m)
            T::gemm(
                m,
                rows,
                d,
                scale,
                kh,
                false,
                &qh[r0 * d..(r0 + rows) * d],
                true,
                false,
                s,
                false,
            );
            let cmax = &mut colmax[..rows];
            cmax.fill(T::neg_infinity());
            for (j, row) in s.chunks_exact_mut(rows).enumerate() {
                if let Some(mt) = &mask_t {
                    for (x, &keep) in row.iter_mut().zip(&mt[j * n + r0..j * n + r0 + rows]) {
                        if !keep {
                            *x = T::neg_infinity();
                        }
                    }
                }
                max_cols(row, cmax);
            }
            // a fully masked query: exp(-inf - 0) = 0 everywhere, a zero sum and a zero output
            cmax.iter_mut()
                .filter(|c| **c == T::neg_infinity())
                .for_each(|c| *c = T::zero());
            let sums = &mut colsum[..rows];
            exp_sub_cols_sum(s, rows, cmax, sums);
            T::gemm(
                rows,
                dv,
                m,
                T::one(),
                s,
                true,
                vh,
                false,
                false,
                out_b,
                false,
            );
            normalise_rows(out_b, dv, sums);
        }
        scratch::recycle(st);
    });
    Ok(Array3::from_shape_vec((h, n, dv), out).expect("sized"))
}

/// The fused float32 kernel ([`fused`]) when it serves this call: `T = f32` under
/// [`crate::isa::Isa::Avx2`] on a CPU with AVX2 and FMA. Float64, `scalar` and `avx512` keep the
/// unfused path (faer products and the softmax kernels), so `DESCSYNTH_ISA=scalar` reproduces
/// its float32 bits on any host, and AVX-512 hosts keep the path that was timed there.
fn fused_kernel<T: Real>() -> Option<fused::Kernel> {
    if TypeId::of::<T>() != TypeId::of::<f32>() || crate::isa::current() != crate::isa::Isa::Avx2 {
        return None;
    }
    fused::Kernel::avx2()
}

/// Divides row `r` of the `rows x dv` matrix `out` by `sums[r]` (rows with a zero sum, fully
/// masked, stay zero).
fn normalise_rows<T: Real>(out: &mut [T], dv: usize, sums: &[T]) {
    for (row, &z) in out.chunks_exact_mut(dv).zip(sums) {
        if z == T::zero() {
            row.iter_mut().for_each(|x| *x = T::zero());
        } else {
            row.iter_mut().for_each(|x| *x /= z);
        }
    }
}

/// Number of fixed row chunks per head in [`scaled_dot_product_attention`] and
/// [`bidirectional_attention`]: about 16 tasks over all heads (never depending on the thread
/// count), each at least one [`QUERY_BLOCK`]. 16 rather than 8: with 4 tasks per core, a core
/// the host paused left the other idle at the end of a call; with 8 per core the minimum of 4
/// LightGlue forwards was lower in each of 4 paired rounds.
fn row_chunks(heads: usize, m: usize) -> usize {
    16usize
        .div_ceil(heads.max(1))
        .min(m.div_ceil(QUERY_BLOCK))
        .max(1)
}

/// LightGlue's bidirectional cross-attention (upstream `CrossBlock.forward`): per head one
/// similarity `s = a b^T` (`a`: `H x M x d`, `b`: `H x N x d`, callers fold the scale into `a`
/// and `b`), then `out_a = softmax_j(s) v_b` and `out_b = softmax_i(s)^T v_a` (`v_a`: `H x M x
/// dv`, `v_b`: `H x N x dv`).
///
/// Each block of [`QUERY_BLOCK`] rows of `s` is computed once, transposed (`s_blk^T = b a_blk^T`,
/// one tall GEMM, as in [`scaled_dot_product_attention`]), and used for both directions while it
/// is in cache: the row softmax times `v_b` gives its rows of `out_a`; for the
/// columns, a flash-attention style pass keeps per column a running maximum `c_j`, the sum
/// `z_j = sum_i e^(s_ij - c_j)` and the accumulator `u_j = sum_i e^(s_ij - c_j) v_a,i` (one
/// GEMM per block), rescaled by `e^(c_old - c_new)` when a column maximum grows. The rows of a
/// head are split into a fixed number of chunks (`row_chunks`, independent of the thread
/// count) that run in parallel; their partial `(c, z, u)` are merged in chunk order, `out_b_j =
/// sum_c e^(c_cj - c_j) u_cj / sum_c e^(c_cj - c_j) z_cj`, so results are bit-identical for any
/// number of threads. No `M x N` buffer is allocated.
///
/// Float32 under `DESCSYNTH_ISA=avx2` with `dv` a multiple of 16 computes each task with the
/// fused kernel ([`fused::bidirectional_task`]: per 64 x 64 tile of `s`, both directions'
/// exponentials and products while the tile is in L1); the merge is the same.
pub fn bidirectional_attention<T: Real>(
    a: ArrayView3<T>,
    b: ArrayView3<T>,
    va: ArrayView3<T>,
    vb: ArrayView3<T>,
) -> NnResult<(Array3<T>, Array3<T>)> {
    bidirectional_with(fused_kernel::<T>(), a, b, va, vb)
}

/// [`bidirectional_attention`] with the fused kernel `kernel` (float32 and `dv` a multiple of
/// 16 only; otherwise, and for `None`, the unfused path).
pub(crate) fn bidirectional_with<T: Real>(
    kernel: Option<fused::Kernel>,
    a: ArrayView3<T>,
    b: ArrayView3<T>,
    va: ArrayView3<T>,
    vb: ArrayView3<T>,
) -> NnResult<(Array3<T>, Array3<T>)> {
    let (h, m, d) = a.dim();
    let (hb, n, db) = b.dim();
    let (hva, mva, dv) = va.dim();
    let (hvb, nvb, dvb) = vb.dim();
    if hb != h || db != d || hva != h || mva != m || hvb != h || nvb != n || dvb != dv {
        return Err(NnError::ShapeMismatch {
            op: "bidirectional_attention",
            lhs: [a.shape(), va.shape()].concat(),
            rhs: [b.shape(), vb.shape()].concat(),
            detail: "need a: H x M x d, b: H x N x d, va: H x M x dv, vb: H x N x dv".into(),
        });
    }
    if m == 0 || n == 0 || h == 0 || dv == 0 {
        return Ok((Array3::zeros((h, m, dv)), Array3::zeros((h, n, dv))));
    }
    // out_a: every block written by its product (beta = 0); out_b: zeroed row by row in the merge
    let mut out_a = scratch::take(h * m * dv);
    let mut out_b = scratch::take(h * n * dv);
    let asl = contiguous(&a);
    let bsl = contiguous(&b);
    let vasl = contiguous(&va);
    let vbsl = contiguous(&vb);
    let chunks = row_chunks(h, m);
    // rows per chunk, a multiple of QUERY_BLOCK
    let chunk_rows = m.div_ceil(QUERY_BLOCK).div_ceil(chunks) * QUERY_BLOCK;
    let chunks = m.div_ceil(chunk_rows);
    // per (head, chunk): column maxima, column sums, accumulator N x dv
    let mut cmax = vec![T::neg_infinity(); h * chunks * n];
    let mut csum = vec![T::zero(); h * chunks * n];
    let mut acc = vec![T::zero(); h * chunks * n * dv];
    let mut tasks = Vec::with_capacity(h * chunks);
    {
        let mut oa_rest: &mut [T] = &mut out_a;
        let mut cm_rest: &mut [T] = &mut cmax;
        let mut cs_rest: &mut [T] = &mut csum;
        let mut ac_rest: &mut [T] = &mut acc;
        for head in 0..h {
            for c in 0..chunks {
                let r0 = c * chunk_rows;
                let rows = chunk_rows.min(m - r0);
                let (oa, r) = std::mem::take(&mut oa_rest).split_at_mut(rows * dv);
                oa_rest = r;
                let (cm, r) = std::mem::take(&mut cm_rest).split_at_mut(n);
                cm_rest = r;
                let (cs, r) = std::mem::take(&mut cs_rest).split_at_mut(n);
                cs_rest = r;
                let (ac, r) = std::mem::take(&mut ac_rest).split_at_mut(n * dv);
                ac_rest = r;
                tasks.push((head, r0, oa, cm, cs, ac));
            }
        }
    }
    let kernel = kernel.filter(|_| dv.is_multiple_of(fused::STRIP));
    let views = (
        as_f32(&asl[..]),
        as_f32(&bsl[..]),
        as_f32(&vasl[..]),
        as_f32(&vbsl[..]),
    );
    tasks
        .into_par_iter()
        .for_each(|(head, c0, oa, cm, cs, ac)| {
            if let (Some(kernel), (Some(af), Some(bf), Some(vaf), Some(vbf))) = (kernel, views) {
                let outs = (
                    as_f32_mut(&mut *oa),
                    as_f32_mut(&mut *cm),
                    as_f32_mut(&mut *cs),
                    as_f32_mut(&mut *ac),
                );
                if let (Some(oa), Some(cm), Some(cs), Some(ac)) = outs {
                    let p = fused::Problem {
                        q: af,
                        k: bf,
                        v: vbf,
                        mask_t: None,
                        heads: h,
                        n: m,
                        m: n,
                        d,
                        dv,
                        scale: 1.0,
                    };
                    fused::bidirectional_task(kernel, &p, vaf, head, c0, oa, cm, cs, ac);
                    return;
                }
            }
            // s (S^T of a block, n x rows): written by the block product, e: by the exponentials
            // of the column direction, before any read
            let mut sbuf = scratch::take(n * QUERY_BLOCK);
            let mut ebuf = scratch::take(n * QUERY_BLOCK);
            let mut bmax = vec![T::neg_infinity(); n];
            let mut colsum = [T::zero(); QUERY_BLOCK];
            let mut rmax = [T::zero(); QUERY_BLOCK];
            let ah = &asl[head * m * d..(head + 1) * m * d];
            let bh = &bsl[head * n * d..(head + 1) * n * d];
            let vah = &vasl[head * m * dv..(head + 1) * m * dv];
            let vbh = &vbsl[head * n * dv..(head + 1) * n * dv];
            let total = oa.len() / dv;
            for (blk, o) in oa.chunks_mut(QUERY_BLOCK * dv).enumerate() {
                let r0 = c0 + blk * QUERY_BLOCK;
                let rows = o.len() / dv;
                debug_assert!(blk * QUERY_BLOCK + rows <= total);
                let s = &mut sbuf[..n * rows];
                let e = &mut ebuf[..n * rows];
                // S^T = B A_blk^T (n x rows, the tall product, faster than A_blk B^T)
                T::gemm(
                    n,
                    rows,
                    d,
                    T::one(),
                    bh,
                    false,
                    &ah[r0 * d..(r0 + rows) * d],
                    true,
                    false,
                    s,
                    false,
                );
                // the block's maxima of every column j of S (rows of S^T) and the maxima of
                // its rows i (columns of S^T)
                let rm = &mut rmax[..rows];
                rm.fill(T::neg_infinity());
                for (bm, row) in bmax.iter_mut().zip(s.chunks_exact(rows)) {
                    *bm = max_row_cols(row, rm);
                }
                // rescale the running column state where a maximum grew
                for j in 0..n {
                    if bmax[j] > cm[j] {
                        let f = if cm[j] == T::neg_infinity() {
                            T::zero()
                        } else {
                            (cm[j] - bmax[j]).exp()
                        };
                        cs[j] *= f;
                        ac[j * dv..(j + 1) * dv].iter_mut().for_each(|x| *x *= f);
                        cm[j] = bmax[j];
                    }
                }
                // column-direction numerators into e (their block sums into cs); s stays for
                // the row direction below
                e.copy_from_slice(s);
                for (j, erow) in e.chunks_exact_mut(rows).enumerate() {
                    cs[j] += exp_sub_sum(erow, cm[j]);
                }
                // row direction: S^T becomes the numerators in place, sums over its rows
                let sums = &mut colsum[..rows];
                exp_sub_cols_sum(s, rows, rm, sums);
                T::gemm(rows, dv, n, T::one(), s, true, vbh, false, false, o, false);
                normalise_rows(o, dv, sums);
                T::gemm(
                    n,
                    dv,
                    rows,
                    T::one(),
                    e,
                    false,
                    &vah[r0 * dv..(r0 + rows) * dv],
                    false,
                    true,
                    ac,
                    false,
                );
            }
            scratch::recycle(sbuf);
            scratch::recycle(ebuf);
        });
    // merge the chunks of each head in chunk order
    out_b
        .par_chunks_mut(QUERY_BLOCK * dv)
        .enumerate()
        .for_each(|(blk, ob)| {
            let j0 = blk * QUERY_BLOCK;
            for (t, orow) in ob.chunks_exact_mut(dv).enumerate() {
                let g = j0 + t; // global row of out_b: head * n + j
                let (head, j) = (g / n, g % n);
                let base = head * chunks;
                let mut gmax = T::neg_infinity();
                for c in 0..chunks {
                    let v = cmax[(base + c) * n + j];
                    if v > gmax {
                        gmax = v;
                    }
                }
                let mut z = T::zero();
                orow.iter_mut().for_each(|x| *x = T::zero());
                for c in 0..chunks {
                    let w = (cmax[(base + c) * n + j] - gmax).exp();
                    z += w * csum[(base + c) * n + j];
                    let u = &acc[((base + c) * n + j) * dv..((base + c) * n + j + 1) * dv];
                    for (x, &uv) in orow.iter_mut().zip(u) {
                        *x += w * uv;
                    }
                }
                orow.iter_mut().for_each(|x| *x /= z);
            }
        });
    Ok((
        Array3::from_shape_vec((h, m, dv), out_a).expect("sized"),
        Array3::from_shape_vec((h, n, dv), out_b).expect("sized"),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::util::rng::Rng;

    fn rand3(rng: &mut Rng, s: (usize, usize, usize)) -> Array3<f64> {
        Array3::from_shape_fn(s, |_| rng.normal())
    }

    fn naive(
        q: &Array3<f64>,
        k: &Array3<f64>,
        v: &Array3<f64>,
        mask: Option<&ndarray::Array2<bool>>,
        scale: f64,
    ) -> Array3<f64> {
        let (h, n, _) = q.dim();
        let (_, m, dv) = v.dim();
        let mut out = Array3::zeros((h, n, dv));
        for hh in 0..h {
            for i in 0..n {
                let mut s: Vec<f64> = (0..m)
                    .map(|j| {
                        let keep = mask.map(|mk| mk[[i, j]]).unwrap_or(true);
                        if keep {
                            scale
                                * (0..q.dim().2)
                                    .map(|t| q[[hh, i, t]] * k[[hh, j, t]])
                                    .sum::<f64>()
                        } else {
                            f64::NEG_INFINITY
                        }
                    })
                    .collect();
                let mx = s.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
                if mx == f64::NEG_INFINITY {
                    continue;
                }
                let z: f64 = s
                    .iter_mut()
                    .map(|x| {
                        *x = (*x - mx).exp();
                        *x
                    })
                    .sum();
                for j in 0..m {
                    for t in 0..dv {
                        out[[hh, i, t]] += s[j] / z * v[[hh, j, t]];
                    }
                }
            }
        }
        out
    }

    #[test]
    fn matches_naive_over_several_tiles_with_mask() {
        let mut rng = Rng::new(7);
        let (h, n, m, d, dv) = (2, 2 * QUERY_BLOCK + 5, 37, 8, 6);
        let q = rand3(&mut rng, (h, n, d));
        let k = rand3(&mut rng, (h, m, d));
        let v = rand3(&mut rng, (h, m, dv));
        let got = scaled_dot_product_attention(q.view(), k.view(), v.view(), None, None).unwrap();
        let want = naive(&q, &k, &v, None, 1.0 / (d as f64).sqrt());
        for (a, b) in got.iter().zip(want.iter()) {
            assert!((a - b).abs() < 1e-12, "{a} vs {b}");
        }
        let mut mask = ndarray::Array2::from_shape_fn((n, m), |(i, j)| (i + 2 * j) % 3 != 0);
        mask.row_mut(3).fill(false);
        let got = scaled_dot_product_attention(
            q.view(),
            k.view(),
            v.view(),
            Some(mask.view()),
            Some(0.3),
        )
        .unwrap();
        let want = naive(&q, &k, &v, Some(&mask), 0.3);
        for (a, b) in got.iter().zip(want.iter()) {
            assert!((a - b).abs() < 1e-12, "{a} vs {b}");
        }
        assert!(got.slice(ndarray::s![.., 3, ..]).iter().all(|&x| x == 0.0));
    }

    #[test]
    fn hand_computed_single_query() {
        // one head, q = [1, 0], keys [1,0] and [0,1], values 10 and 20, scale 1:
        // weights e/(e+1), 1/(e+1)
        let q = Array3::from_shape_vec((1, 1, 2), vec![1.0f64, 0.0]).unwrap();
        let k = Array3::from_shape_vec((1, 2, 2), vec![1.0, 0.0, 0.0, 1.0]).unwrap();
        let v = Array3::from_shape_vec((1, 2, 1), vec![10.0, 20.0]).unwrap();
        let o =
            scaled_dot_product_attention(q.view(), k.view(), v.view(), None, Some(1.0)).unwrap();
        let e = std::f64::consts::E;
        assert!((o[[0, 0, 0]] - (10.0 * e + 20.0) / (e + 1.0)).abs() < 1e-13);
    }

    #[test]
    fn bit_identical_for_one_and_two_threads() {
        let mut rng = Rng::new(3);
        let q = rand3(&mut rng, (2, 300, 16)).mapv(|x| x as f32);
        let k = rand3(&mut rng, (2, 250, 16)).mapv(|x| x as f32);
        let v = rand3(&mut rng, (2, 250, 16)).mapv(|x| x as f32);
        let run = |t: usize| {
            crate::util::on_threads(t, || {
                scaled_dot_product_attention(q.view(), k.view(), v.view(), None, None).unwrap()
            })
        };
        let a = run(1);
        let b = run(2);
        assert!(a
            .iter()
            .zip(b.iter())
            .all(|(x, y)| x.to_bits() == y.to_bits()));
    }

    #[test]
    fn bidirectional_matches_two_naive_directions() {
        // two chunks of one block each; five chunks of two blocks (column maxima rescaled)
        for (seed, shape) in [
            (11, (2, QUERY_BLOCK + 9, 2 * QUERY_BLOCK + 3, 8, 5)),
            (12, (1, 9 * QUERY_BLOCK + 5, 70, 4, 3)),
        ] {
            bidirectional_case(seed, shape);
        }
    }

    fn bidirectional_case(seed: u64, (h, m, n, d, dv): (usize, usize, usize, usize, usize)) {
        let mut rng = Rng::new(seed);
        let a = rand3(&mut rng, (h, m, d));
        let b = rand3(&mut rng, (h, n, d));
        let va = rand3(&mut rng, (h, m, dv));
        let vb = rand3(&mut rng, (h, n, dv));
        let (oa, ob) = bidirectional_attention(a.view(), b.view(), va.view(), vb.view()).unwrap();
        let wa = naive(&a, &b, &vb, None, 1.0);
        let wb = naive(&b, &a, &va, None, 1.0);
        assert_eq!(oa.dim(), (h, m, dv));
        assert_eq!(ob.dim(), (h, n, dv));
        for (x, y) in oa.iter().zip(wa.iter()).chain(ob.iter().zip(wb.iter())) {
            assert!((x - y).abs() < 1e-12, "{x} vs {y}");
        }
        // f32 through the polynomial exp, 1 and 2 threads bit-identical
        let f = |x: &Array3<f64>| x.mapv(|v| v as f32);
        let (a32, b32, va32, vb32) = (f(&a), f(&b), f(&va), f(&vb));
        let run = |t: usize| {
            crate::util::on_threads(t, || {
                bidirectional_attention(a32.view(), b32.view(), va32.view(), vb32.view()).unwrap()
            })
        };
        let (x1, y1) = run(1);
        let (x2, y2) = run(2);
        assert!(x1
            .iter()
            .zip(x2.iter())
            .all(|(p, q)| p.to_bits() == q.to_bits()));
        assert!(y1
            .iter()
            .zip(y2.iter())
            .all(|(p, q)| p.to_bits() == q.to_bits()));
        for (x, y) in x1.iter().zip(wa.iter()).chain(y1.iter().zip(wb.iter())) {
            assert!((*x as f64 - y).abs() < 1e-5, "{x} vs {y}");
        }
        assert!(bidirectional_attention(a.view(), b.view(), vb.view(), va.view()).is_err());
    }

    #[test]
    fn shape_errors() {
        let q = Array3::<f64>::zeros((2, 3, 4));
        let k = Array3::<f64>::zeros((2, 5, 3));
        let e = scaled_dot_product_attention(q.view(), k.view(), k.view(), None, None).unwrap_err();
        assert!(e.to_string().contains("attention"), "{e}");
        let k = Array3::<f64>::zeros((2, 5, 4));
        let v = Array3::<f64>::zeros((2, 6, 4));
        assert!(scaled_dot_product_attention(q.view(), k.view(), v.view(), None, None).is_err());
        let mk = ndarray::Array2::from_elem((3, 4), true);
        assert!(
            scaled_dot_product_attention(q.view(), k.view(), k.view(), Some(mk.view()), None)
                .is_err()
        );
    }
}
