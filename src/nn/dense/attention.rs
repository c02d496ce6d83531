//! Scaled dot-product multi-head attention, tiled over blocks of query rows.
//!
//! `softmax(scale * Q K^T + mask) V` per head, as `torch.nn.functional.scaled_dot_product_attention`
//! (default `scale = d^-1/2`; a boolean mask keeps the `true` entries). The `N x M` similarity of a
//! head is never materialised: each task computes a block of [`QUERY_BLOCK`] query rows into a
//! scratch buffer it owns (allocated once per rayon task, not per block), so memory stays
//! `threads x QUERY_BLOCK x M`. Every output row is produced by the same sequence of operations
//! whatever the thread count.

use super::contiguous;
use super::simd::{exp_sub_cols_acc, exp_sub_sum, max_cols, row_max};
use crate::nn::{NnError, NnResult};
use crate::Real;
use ndarray::{Array3, ArrayView2, ArrayView3};
use rayon::prelude::*;

/// Query rows per tile.
pub const QUERY_BLOCK: usize = 64;

/// `out[h] = softmax(scale * q[h] k[h]^T, masked) v[h]` for `q`: `H x N x d`, `k`: `H x M x d`,
/// `v`: `H x M x dv`; output `H x N x dv`.
///
/// `mask` (`N x M`, shared by all heads) keeps the entries that are `true`; a query row whose
/// entries are all masked gets a zero output (what LightGlue's `nan_to_num` after torch's NaN
/// gives). `scale` defaults to `d^-1/2`. An empty `M` gives zeros (upstream `Attention.forward`).
pub fn scaled_dot_product_attention<T: Real>(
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
    let mut out = vec![T::zero(); h * n * dv];
    if n == 0 || m == 0 || h == 0 || dv == 0 {
        return Ok(Array3::from_shape_vec((h, n, dv), out).expect("sized"));
    }
    let scale = scale.unwrap_or_else(|| T::one() / T::of(d as f64).sqrt());
    let qs = contiguous(&q);
    let ks = contiguous(&k);
    let vs = contiguous(&v);
    let mask = mask.map(|mk| mk.as_standard_layout().to_owned());
    out.par_chunks_mut(n * dv)
        .enumerate()
        .for_each(|(head, out_h)| {
            let qh = &qs[head * n * d..(head + 1) * n * d];
            let kh = &ks[head * m * d..(head + 1) * m * d];
            let vh = &vs[head * m * dv..(head + 1) * m * dv];
            out_h
                .par_chunks_mut(QUERY_BLOCK * dv)
                .enumerate()
                .for_each_init(
                    || vec![T::zero(); QUERY_BLOCK * m],
                    |sim, (blk, out_b)| {
                        let r0 = blk * QUERY_BLOCK;
                        let rows = out_b.len() / dv;
                        let s = &mut sim[..rows * m];
                        T::gemm(
                            rows,
                            m,
                            d,
                            scale,
                            &qh[r0 * d..(r0 + rows) * d],
                            false,
                            kh,
                            true,
                            false,
                            s,
                            false,
                        );
                        let mut sums = [T::zero(); QUERY_BLOCK];
                        for (r, row) in s.chunks_exact_mut(m).enumerate() {
                            if let Some(mk) = &mask {
                                for (x, &keep) in row.iter_mut().zip(mk.row(r0 + r).iter()) {
                                    if !keep {
                                        *x = T::neg_infinity();
                                    }
                                }
                            }
                            let max = row_max(row);
                            if max == T::neg_infinity() {
                                row.iter_mut().for_each(|x| *x = T::zero());
                                continue;
                            }
                            sums[r] = exp_sub_sum(row, max);
                        }
                        T::gemm(
                            rows,
                            dv,
                            m,
                            T::one(),
                            s,
                            false,
                            vh,
                            false,
                            false,
                            out_b,
                            false,
                        );
                        normalise_rows(out_b, dv, &sums[..rows]);
                    },
                );
        });
    Ok(Array3::from_shape_vec((h, n, dv), out).expect("sized"))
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

/// Largest `M x N` similarity [`bidirectional_attention`] materialises (2^26 elements, 256 MB in
/// f32); beyond it the two directions run as two tiled attentions.
pub const MAX_SHARED_SIMILARITY: usize = 1 << 26;

/// LightGlue's bidirectional cross-attention (upstream `CrossBlock.forward`): per head one
/// similarity `s = a b^T` (`a`: `H x M x d`, `b`: `H x N x d`, callers fold the scale into `a`
/// and `b`), then `out_a = softmax_j(s) v_b` and `out_b = softmax_i(s)^T v_a` (`v_a`: `H x M x
/// dv`, `v_b`: `H x N x dv`).
///
/// `s` is computed once per head, in blocks of [`QUERY_BLOCK`] rows that run in parallel: each
/// block's row softmax and product with `v_b` are done while the block is in cache, its column
/// maxima kept; a second pass turns `s` into `exp(s_ij - max_i s_ij)` with per-block column sums,
/// and one GEMM gives `out_b = exp(s)^T v_a / colsum`. Block partial maxima and sums are combined
/// in block order, so results do not depend on the thread count. When `M N` exceeds
/// [`MAX_SHARED_SIMILARITY`] both directions run through [`scaled_dot_product_attention`]
/// instead (`s^T = b a^T` recomputed, no `M x N` buffer).
pub fn bidirectional_attention<T: Real>(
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
    if m * n > MAX_SHARED_SIMILARITY || m == 0 || n == 0 {
        let one = Some(T::one());
        let oa = scaled_dot_product_attention(a, b, vb, None, one)?;
        let ob = scaled_dot_product_attention(b, a, va, None, one)?;
        return Ok((oa, ob));
    }
    let asl = contiguous(&a);
    let bsl = contiguous(&b);
    let vasl = contiguous(&va);
    let vbsl = contiguous(&vb);
    let mut out_a = vec![T::zero(); h * m * dv];
    let mut out_b = vec![T::zero(); h * n * dv];
    let blocks = m.div_ceil(QUERY_BLOCK);
    let mut sim = vec![T::zero(); m * n];
    let mut parts = vec![T::zero(); blocks * n];
    let mut colred = vec![T::zero(); n];
    for head in 0..h {
        let ah = &asl[head * m * d..(head + 1) * m * d];
        let bh = &bsl[head * n * d..(head + 1) * n * d];
        let vah = &vasl[head * m * dv..(head + 1) * m * dv];
        let vbh = &vbsl[head * n * dv..(head + 1) * n * dv];
        let oah = &mut out_a[head * m * dv..(head + 1) * m * dv];
        // pass 1: s by row blocks, row softmax times vb, block column maxima
        sim.par_chunks_mut(QUERY_BLOCK * n)
            .zip(oah.par_chunks_mut(QUERY_BLOCK * dv))
            .zip(parts.par_chunks_mut(n))
            .enumerate()
            .for_each_init(
                || vec![T::zero(); QUERY_BLOCK * n],
                |p, (blk, ((s, o), cmax))| {
                    let r0 = blk * QUERY_BLOCK;
                    let rows = s.len() / n;
                    T::gemm(
                        rows,
                        n,
                        d,
                        T::one(),
                        &ah[r0 * d..(r0 + rows) * d],
                        false,
                        bh,
                        true,
                        false,
                        s,
                        false,
                    );
                    let p = &mut p[..rows * n];
                    p.copy_from_slice(s);
                    cmax.iter_mut().for_each(|x| *x = T::neg_infinity());
                    let mut sums = [T::zero(); QUERY_BLOCK];
                    for (r, row) in p.chunks_exact_mut(n).enumerate() {
                        max_cols(row, cmax);
                        let max = row_max(row);
                        sums[r] = exp_sub_sum(row, max);
                    }
                    T::gemm(rows, dv, n, T::one(), p, false, vbh, false, false, o, false);
                    normalise_rows(o, dv, &sums[..rows]);
                },
            );
        colred.iter_mut().for_each(|x| *x = T::neg_infinity());
        for part in parts.chunks_exact(n) {
            max_cols(part, &mut colred);
        }
        // pass 2: s <- exp(s - column max), block column sums
        let cmax = &colred;
        sim.par_chunks_mut(QUERY_BLOCK * n)
            .zip(parts.par_chunks_mut(n))
            .for_each(|(s, csum)| {
                csum.iter_mut().for_each(|x| *x = T::zero());
                for row in s.chunks_exact_mut(n) {
                    exp_sub_cols_acc(row, cmax, csum);
                }
            });
        let mut colsum = vec![T::zero(); n];
        for part in parts.chunks_exact(n) {
            for (c, &x) in colsum.iter_mut().zip(part) {
                *c += x;
            }
        }
        let obh = &mut out_b[head * n * dv..(head + 1) * n * dv];
        T::gemm(n, dv, m, T::one(), &sim, true, vah, false, false, obh, true);
        obh.par_chunks_mut(QUERY_BLOCK * dv)
            .zip(colsum.par_chunks(QUERY_BLOCK))
            .for_each(|(o, z)| normalise_rows(o, dv, z));
    }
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
            rayon::ThreadPoolBuilder::new()
                .num_threads(t)
                .build()
                .unwrap()
                .install(|| {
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
        let mut rng = Rng::new(11);
        let (h, m, n, d, dv) = (2, QUERY_BLOCK + 9, 2 * QUERY_BLOCK + 3, 8, 5);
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
            rayon::ThreadPoolBuilder::new()
                .num_threads(t)
                .build()
                .unwrap()
                .install(|| {
                    bidirectional_attention(a32.view(), b32.view(), va32.view(), vb32.view())
                        .unwrap()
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
