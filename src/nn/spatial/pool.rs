//! Pooling as `F.max_pool2d` / `F.avg_pool2d` with `ceil_mode=False`, dilation 1.
//!
//! Output length per axis `floor((n + 2 p - k) / s) + 1`; torch requires `p <= k / 2`.
//! Max pooling ignores padded positions (padding acts as -inf) and propagates NaN; average pooling
//! counts padded positions in the divisor (`count_include_pad=True`, torch's default), with the
//! window clipped to the padded extent as ATen's `avg_pool2d` does.

use super::window_out_len;
use crate::nn::{NnError, NnResult};
use crate::Real;
use ndarray::Array4;
use rayon::prelude::*;

/// Window geometry of a 2-D pooling layer: (vertical, horizontal) kernel, stride and padding.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Pool2d {
    pub kernel: (usize, usize),
    pub stride: (usize, usize),
    pub padding: (usize, usize),
}

impl Pool2d {
    /// A square window `k` with stride `s` and padding `p`.
    pub fn square(k: usize, s: usize, p: usize) -> Self {
        Pool2d {
            kernel: (k, k),
            stride: (s, s),
            padding: (p, p),
        }
    }

    fn out_size(&self, op: &'static str, h: usize, w: usize) -> NnResult<(usize, usize)> {
        if 2 * self.padding.0 > self.kernel.0 || 2 * self.padding.1 > self.kernel.1 {
            return Err(NnError::InvalidArgument {
                op,
                why: format!(
                    "padding {:?} must be at most half the kernel {:?}",
                    self.padding, self.kernel
                ),
            });
        }
        Ok((
            window_out_len(op, h, self.kernel.0, self.stride.0, self.padding.0, 1)?,
            window_out_len(op, w, self.kernel.1, self.stride.1, self.padding.1, 1)?,
        ))
    }
}

#[inline(always)]
fn max_nan<T: Real>(m: T, v: T) -> T {
    if v > m || v.is_nan() {
        v
    } else {
        m
    }
}

/// `F.max_pool2d(x, kernel, stride, padding)`; computed separably (row maxima, then column
/// maxima), which picks the same value as torch's row-major scan (the first of equal maxima,
/// NaN wins). Planes are split into bands of output rows so that a single plane (a heatmap's
/// NMS) also runs on every thread; each band computes the row maxima of the input rows it needs.
pub fn max_pool2d<T: Real>(x: &Array4<T>, pool: Pool2d) -> NnResult<Array4<T>> {
    let (n, c, h, w) = x.dim();
    let (ho, wo) = pool.out_size("max_pool2d", h, w)?;
    let xs = x.as_standard_layout();
    let src = xs.as_slice().expect("standard layout");
    let mut out = Array4::<T>::zeros((n, c, ho, wo));
    let dst = out.as_slice_mut().expect("standard layout");
    let (kh, kw) = pool.kernel;
    let (sh, sw) = pool.stride;
    let (ph, pw) = (pool.padding.0 as isize, pool.padding.1 as isize);
    if h * w == 0 || ho * wo == 0 {
        return Ok(out);
    }
    // bands of output rows: enough for every thread even with one plane
    let planes = n * c;
    let want = (4 * rayon::current_num_threads()).div_ceil(planes).max(1);
    let band = ho.div_ceil(want).max(1);
    // input rows [a, b) of output row i
    let rows_of = |i: usize| {
        let s = i as isize * sh as isize - ph;
        let a = s.max(0) as usize;
        let b = ((s + kh as isize).min(h as isize)).max(0) as usize;
        (a, b.max(a))
    };
    // output columns j whose window [s_w j - p_w, + k_w) lies inside [0, w)
    let inner = |j: usize| {
        let s = j as isize * sw as isize - pw;
        s >= 0 && s + kw as isize <= w as isize
    };
    let (j_lo, j_hi) = {
        let lo = (0..wo).find(|&j| inner(j)).unwrap_or(wo);
        let hi = (lo..wo)
            .take_while(|&j| inner(j))
            .last()
            .map_or(lo, |j| j + 1);
        (lo, hi)
    };
    dst.par_chunks_mut(ho * wo)
        .enumerate()
        .flat_map(|(pl, plane)| {
            plane
                .par_chunks_mut(band * wo)
                .enumerate()
                .map(move |(k, o)| (pl, k * band, o))
        })
        .for_each_init(Vec::new, |rows, (pl, b0, o)| {
            let p = &src[pl * h * w..(pl + 1) * h * w];
            let nrows = o.len() / wo;
            let (ra, _) = rows_of(b0);
            let (_, rb) = rows_of(b0 + nrows - 1);
            // horizontal pass over input rows ra..rb: (rb - ra) x wo
            rows.clear();
            rows.resize((rb - ra) * wo, T::neg_infinity());
            for (r, m) in rows.chunks_exact_mut(wo).enumerate() {
                let line = &p[(ra + r) * w..(ra + r + 1) * w];
                for (j, mj) in m.iter_mut().enumerate().take(j_lo) {
                    *mj = window_max(line, j, sw, pw, kw);
                }
                for (j, mj) in m.iter_mut().enumerate().skip(j_hi) {
                    *mj = window_max(line, j, sw, pw, kw);
                }
                if j_lo < j_hi {
                    let s0 = (j_lo as isize * sw as isize - pw) as usize;
                    let mid = &mut m[j_lo..j_hi];
                    for q in 0..kw {
                        if sw == 1 {
                            let seg = &line[s0 + q..s0 + q + mid.len()];
                            for (d, &v) in mid.iter_mut().zip(seg) {
                                *d = max_nan(*d, v);
                            }
                        } else {
                            for (t, d) in mid.iter_mut().enumerate() {
                                *d = max_nan(*d, line[s0 + q + t * sw]);
                            }
                        }
                    }
                }
            }
            for (r, orow) in o.chunks_exact_mut(wo).enumerate() {
                let (a, b) = rows_of(b0 + r);
                orow.fill(T::neg_infinity());
                for rr in a..b {
                    let m = &rows[(rr - ra) * wo..(rr - ra + 1) * wo];
                    for (d, &v) in orow.iter_mut().zip(m) {
                        *d = max_nan(*d, v);
                    }
                }
            }
        });
    Ok(out)
}

/// Maximum of `line[s_w j - p_w .. + k_w]` clipped to the line, scanned left to right.
#[inline]
fn window_max<T: Real>(line: &[T], j: usize, sw: usize, pw: isize, kw: usize) -> T {
    let s = j as isize * sw as isize - pw;
    let a = s.max(0) as usize;
    let b = ((s + kw as isize).min(line.len() as isize)).max(0) as usize;
    let mut m = T::neg_infinity();
    for &v in &line[a.min(b)..b] {
        m = max_nan(m, v);
    }
    m
}

/// `F.avg_pool2d(x, kernel, stride, padding)` with `count_include_pad=True`: the sum over the valid
/// part of the window divided by `(min(h0 + k_h, H + p_h) - h0) (min(w0 + k_w, W + p_w) - w0)`,
/// `h0 = s_h i - p_h`.
pub fn avg_pool2d<T: Real>(x: &Array4<T>, pool: Pool2d) -> NnResult<Array4<T>> {
    let (n, c, h, w) = x.dim();
    let (ho, wo) = pool.out_size("avg_pool2d", h, w)?;
    let xs = x.as_standard_layout();
    let src = xs.as_slice().expect("standard layout");
    let mut out = Array4::<T>::zeros((n, c, ho, wo));
    if h * w == 0 || ho * wo == 0 {
        return Ok(out);
    }
    let dst = out.as_slice_mut().expect("standard layout");
    let (kh, kw) = (pool.kernel.0 as isize, pool.kernel.1 as isize);
    let (sh, sw) = (pool.stride.0 as isize, pool.stride.1 as isize);
    let (ph, pw) = (pool.padding.0 as isize, pool.padding.1 as isize);
    let (hi, wi) = (h as isize, w as isize);
    // one task per output row (a single plane, XFeat's skip path, also uses every thread)
    dst.par_chunks_mut(wo).enumerate().for_each(|(row, o)| {
        let p = &src[(row / ho) * h * w..(row / ho + 1) * h * w];
        let i = (row % ho) as isize;
        let h0 = i * sh - ph;
        let h1 = (h0 + kh).min(hi + ph);
        for j in 0..wo as isize {
            let w0 = j * sw - pw;
            let w1 = (w0 + kw).min(wi + pw);
            let count = T::of(((h1 - h0) * (w1 - w0)) as f64);
            let mut s = T::zero();
            for r in h0.max(0)..h1.min(hi) {
                for q in w0.max(0)..w1.min(wi) {
                    s += p[(r * wi + q) as usize];
                }
            }
            o[j as usize] = s / count;
        }
    });
    Ok(out)
}
