//! The blocked kernels: corners of up to [`LANES`] points at a time in structure-of-arrays form,
//! then a level's forward, position backward and table backward over a batch, every value the
//! one the reference path ([`super::corners`]) computes, in the same order.

// Numeric kernels index several arrays with one loop variable (corners, axes, features, layers);
// index loops state that correspondence more plainly than zipped iterators.
#![allow(clippy::needless_range_loop, clippy::too_many_arguments)]

use super::corners::PRIMES;
#[cfg(target_arch = "x86_64")]
use super::dispatch::x86;
use super::dispatch::{build, Build};
use super::exact::{ceil_exact, floor_exact, fma_exact, int_bits};
use super::{HashGrid, HashVariant};
use crate::Real;

/// `$grid.$kernel::<HW>(args)` in the build [`build`] picks: the AVX2 + FMA one (`x86::$avx2`,
/// the same body compiled with those features), the hardware forms or the software forms.
macro_rules! in_build {
    ($grid:expr, $avx2:ident, $kernel:ident($($arg:expr),*)) => {
        match build() {
            #[cfg(target_arch = "x86_64")]
            Build::Avx2 => {
                // SAFETY: `build()` returned Avx2 only after detecting avx2 and fma on this CPU,
                // the only requirement of the `#[target_feature]` function beyond its signature.
                unsafe { x86::$avx2($grid, $($arg),*) }
            }
            Build::Hw => $grid.$kernel::<true>($($arg),*),
            Build::Soft => $grid.$kernel::<false>($($arg),*),
        }
    };
}

impl<T: Real> HashGrid<T> {
    /// Corner rows, weights (and, with `DW`, weight derivatives) of the points of `pos` (at most
    /// [`LANES`]) at level `l`, in structure-of-arrays form so that the arithmetic runs on vector
    /// lanes. Every value is the one [`HashGrid::corners`] computes: the same operations in the same
    /// order, with `fma` / `floor` / `ceil` either the exact software forms (`HW = false`) or the
    /// hardware instructions (`HW = true`, only where they exist: they round identically). Lanes
    /// past `pos` are padded with the origin. A block with a coordinate outside `|p| < 2^22` or a
    /// dense index past twice the level size (only points outside the unit cube) is recomputed
    /// lane by lane with [`HashGrid::corners`].
    #[inline(always)]
    fn block_corners<const HW: bool, const DW: bool>(
        &self,
        l: usize,
        pos: &[T],
        cb: &mut CornerBlock<T>,
    ) {
        let n = pos.len() / 3;
        let lv = &self.levels[l];
        let tcnn = self.config.variant == HashVariant::Tcnn;
        let scale = T::of(lv.scale);
        let half = T::of(0.5);
        let one = T::one();
        let lim = T::of(4_194_304.0);
        let mut xs = [[T::zero(); LANES]; 3];
        for i in 0..n {
            for d in 0..3 {
                xs[d][i] = pos[3 * i + d];
            }
        }
        // per axis: factor and integer coordinate of the lower (0) and upper (1) corner
        let mut fac = [[[T::zero(); LANES]; 2]; 3];
        let mut co = [[[0u32; LANES]; 2]; 3];
        let mut bad = false;
        for d in 0..3 {
            if tcnn {
                for i in 0..LANES {
                    let p = if HW {
                        scale.mul_add(xs[d][i], half)
                    } else {
                        fma_exact(scale, xs[d][i], half)
                    };
                    let inside = p.abs() < lim; // false for NaN
                    bad |= !inside;
                    let fl = if HW { p.floor() } else { floor_exact(p) };
                    let fr = p - fl;
                    fac[d][0][i] = one - fr;
                    fac[d][1][i] = fr;
                    let g = int_bits(fl);
                    co[d][0][i] = g;
                    co[d][1][i] = g.wrapping_add(1);
                }
            } else {
                for i in 0..LANES {
                    let s = xs[d][i] * scale;
                    let inside = s.abs() < lim;
                    bad |= !inside;
                    let fl = if HW { s.floor() } else { floor_exact(s) };
                    let ce = if HW { s.ceil() } else { ceil_exact(s) };
                    let fr = s - fl;
                    fac[d][0][i] = one - fr;
                    fac[d][1][i] = fr;
                    co[d][0][i] = int_bits(fl);
                    co[d][1][i] = int_bits(ce);
                }
            }
        }
        // Index terms per axis. nerfstudio's int64 hash modulo 2^T keeps only the low T <= 24 bits,
        // which depend only on the low 32 bits of each product: the wrapping u32 hash, masked.
        let dense = lv.dense;
        let (m1, m2) = if dense {
            (lv.resolution, lv.resolution.wrapping_mul(lv.resolution))
        } else {
            (PRIMES[1] as u32, PRIMES[2] as u32)
        };
        let mut ty = [[0u32; LANES]; 2];
        let mut tz = [[0u32; LANES]; 2];
        for b in 0..2 {
            for i in 0..LANES {
                ty[b][i] = co[1][b][i].wrapping_mul(m1);
                tz[b][i] = co[2][b][i].wrapping_mul(m2);
            }
        }
        let size = lv.size as u32;
        let pow2 = size.is_power_of_two();
        let offset = lv.offset as u32;
        for k in 0..8 {
            let (bx, by, bz) = (k & 1, (k >> 1) & 1, (k >> 2) & 1);
            for i in 0..LANES {
                let local = if dense {
                    co[0][bx][i].wrapping_add(ty[by][i]).wrapping_add(tz[bz][i])
                } else {
                    co[0][bx][i] ^ ty[by][i] ^ tz[bz][i]
                };
                // `local % size` without a division: exact whenever local < 2 size (always for
                // points in the unit cube: local <= res + res^2 + res^3 < 2 res^3 <= 2 size)
                let local = if pow2 {
                    local & (size - 1)
                } else {
                    bad |= local >= 2 * size;
                    if local >= size {
                        local - size
                    } else {
                        local
                    }
                };
                cb.rows[k][i] = offset.wrapping_add(local);
                cb.w[k][i] = fac[0][bx][i] * fac[1][by][i] * fac[2][bz][i];
            }
            if DW {
                let b = [bx, by, bz];
                for d in 0..3 {
                    let (e1, e2) = match d {
                        0 => (1, 2),
                        1 => (0, 2),
                        _ => (0, 1),
                    };
                    // corners(): g = sign * scale, then g *= fac[e] for the other axes ascending
                    let s = if b[d] == 0 { -scale } else { scale };
                    for i in 0..LANES {
                        cb.dw[d][k][i] = s * fac[e1][b[e1]][i] * fac[e2][b[e2]][i];
                    }
                }
            }
        }
        if bad {
            for i in 0..n {
                let c = self.corners(l, &[pos[3 * i], pos[3 * i + 1], pos[3 * i + 2]]);
                for k in 0..8 {
                    cb.rows[k][i] = c.rows[k];
                    cb.w[k][i] = c.weights[k];
                    if DW {
                        for d in 0..3 {
                            cb.dw[d][k][i] = c.dweights[k][d];
                        }
                    }
                }
            }
        }
    }

    /// Forward of a chunk of points, levels outermost (see [`HashGrid::forward_batch`]).
    pub(super) fn forward_chunk(&self, pos: &[T], out: &mut [T]) {
        let (dim, nf) = (self.config.out_dim(), self.config.features);
        for l in 0..self.levels.len() {
            self.forward_level(l, pos, out, dim, l * nf);
        }
    }

    /// Level `l` of the forward for the points of `pos`: `out[p stride + off + f]`.
    pub(super) fn forward_level(
        &self,
        l: usize,
        pos: &[T],
        out: &mut [T],
        stride: usize,
        off: usize,
    ) {
        in_build!(
            self,
            forward_level_avx2,
            forward_level_impl(l, pos, out, stride, off)
        )
    }

    #[inline(always)]
    pub(super) fn forward_level_impl<const HW: bool>(
        &self,
        l: usize,
        pos: &[T],
        out: &mut [T],
        stride: usize,
        off: usize,
    ) {
        let nf = self.config.features;
        if nf == 2 {
            return self.forward_level_f2::<HW>(l, pos, out, stride, off);
        }
        let mut cb = CornerBlock::new();
        for (bi, pb) in pos.chunks(3 * LANES).enumerate() {
            self.block_corners::<HW, false>(l, pb, &mut cb);
            for i in 0..pb.len() / 3 {
                let o = (bi * LANES + i) * stride + off;
                if nf == 2 {
                    let (mut a, mut b) = (T::zero(), T::zero());
                    for k in 0..8 {
                        let r = cb.rows[k][i] as usize * 2;
                        let w = cb.w[k][i];
                        a += w * self.table[r];
                        b += w * self.table[r + 1];
                    }
                    out[o] = a;
                    out[o + 1] = b;
                } else {
                    let o = &mut out[o..o + nf];
                    o.iter_mut().for_each(|v| *v = T::zero());
                    for k in 0..8 {
                        let row = cb.rows[k][i] as usize * nf;
                        for f in 0..nf {
                            o[f] += cb.w[k][i] * self.table[row + f];
                        }
                    }
                }
            }
        }
    }

    /// [`HashGrid::forward_level_impl`] for two features: the 16 table values of each lane
    /// gathered first (loads only), then the sums on vector lanes (the same order per lane).
    #[inline(always)]
    pub(super) fn forward_level_f2<const HW: bool>(
        &self,
        l: usize,
        pos: &[T],
        out: &mut [T],
        stride: usize,
        off: usize,
    ) {
        let mut cb = CornerBlock::new();
        let mut tv = [[[T::zero(); LANES]; 8]; 2];
        for (bi, pb) in pos.chunks(3 * LANES).enumerate() {
            self.block_corners::<HW, false>(l, pb, &mut cb);
            let m = pb.len() / 3;
            // a full block with a constant trip count, so that its lane loop has no exit tests
            if m == LANES {
                self.gather_f2::<true>(&cb, m, &mut tv);
            } else {
                self.gather_f2::<false>(&cb, m, &mut tv);
            }
            let mut a = [T::zero(); LANES];
            let mut b = [T::zero(); LANES];
            for k in 0..8 {
                for i in 0..LANES {
                    a[i] += cb.w[k][i] * tv[0][k][i];
                    b[i] += cb.w[k][i] * tv[1][k][i];
                }
            }
            for i in 0..m {
                let o = (bi * LANES + i) * stride + off;
                out[o] = a[i];
                out[o + 1] = b[i];
            }
        }
    }

    /// The two table values of each corner of the first `m` lanes of a block (`FULL`: all
    /// [`LANES`], as a constant), `tv[f][k][i]`.
    #[inline(always)]
    fn gather_f2<const FULL: bool>(
        &self,
        cb: &CornerBlock<T>,
        m: usize,
        tv: &mut [[[T; LANES]; 8]; 2],
    ) {
        let lanes = if FULL { LANES } else { m };
        for k in 0..8 {
            for i in 0..lanes {
                let r = cb.rows[k][i] as usize * 2;
                let t = &self.table[r..r + 2];
                tv[0][k][i] = t[0];
                tv[1][k][i] = t[1];
            }
        }
    }

    /// [`HashGrid::backward_positions_level_impl`] for two features, gathering first.
    #[inline(always)]
    pub(super) fn backward_positions_level_f2<const HW: bool>(
        &self,
        l: usize,
        pos: &[T],
        g: &[T],
        stride: usize,
        off: usize,
        gp: &mut [T],
    ) {
        let mut cb = CornerBlock::new();
        let mut tv = [[[T::zero(); LANES]; 8]; 2];
        for (bi, pb) in pos.chunks(3 * LANES).enumerate() {
            self.block_corners::<HW, true>(l, pb, &mut cb);
            let m = pb.len() / 3;
            let mut g0 = [T::zero(); LANES];
            let mut g1 = [T::zero(); LANES];
            let mut acc = [[T::zero(); LANES]; 3];
            for i in 0..m {
                let p = bi * LANES + i;
                g0[i] = g[p * stride + off];
                g1[i] = g[p * stride + off + 1];
                for d in 0..3 {
                    acc[d][i] = gp[3 * p + d];
                }
            }
            if m == LANES {
                self.gather_f2::<true>(&cb, m, &mut tv);
            } else {
                self.gather_f2::<false>(&cb, m, &mut tv);
            }
            for k in 0..8 {
                for i in 0..LANES {
                    let mut dot = T::zero();
                    dot += g0[i] * tv[0][k][i];
                    dot += g1[i] * tv[1][k][i];
                    for d in 0..3 {
                        acc[d][i] += dot * cb.dw[d][k][i];
                    }
                }
            }
            for i in 0..m {
                let p = bi * LANES + i;
                for d in 0..3 {
                    gp[3 * p + d] = acc[d][i];
                }
            }
        }
    }

    /// Level `l` of the position backward: adds the level's terms to `gp` (`3` per point of
    /// `pos`), reading point `p`'s upstream gradient at `g[p stride + off + f]`.
    pub(super) fn backward_positions_level(
        &self,
        l: usize,
        pos: &[T],
        g: &[T],
        stride: usize,
        off: usize,
        gp: &mut [T],
    ) {
        in_build!(
            self,
            backward_positions_level_avx2,
            backward_positions_level_impl(l, pos, g, stride, off, gp)
        )
    }

    #[inline(always)]
    pub(super) fn backward_positions_level_impl<const HW: bool>(
        &self,
        l: usize,
        pos: &[T],
        g: &[T],
        stride: usize,
        off: usize,
        gp: &mut [T],
    ) {
        let nf = self.config.features;
        if nf == 2 {
            return self.backward_positions_level_f2::<HW>(l, pos, g, stride, off, gp);
        }
        let mut cb = CornerBlock::new();
        for (bi, pb) in pos.chunks(3 * LANES).enumerate() {
            self.block_corners::<HW, true>(l, pb, &mut cb);
            for i in 0..pb.len() / 3 {
                let p = bi * LANES + i;
                let gi = &g[p * stride + off..p * stride + off + nf];
                let mut acc = [gp[3 * p], gp[3 * p + 1], gp[3 * p + 2]];
                for k in 0..8 {
                    let row = cb.rows[k][i] as usize * nf;
                    let mut dot = T::zero();
                    if nf == 2 {
                        dot += gi[0] * self.table[row];
                        dot += gi[1] * self.table[row + 1];
                    } else {
                        for f in 0..nf {
                            dot += gi[f] * self.table[row + f];
                        }
                    }
                    for d in 0..3 {
                        acc[d] += dot * cb.dw[d][k][i];
                    }
                }
                gp[3 * p..3 * p + 3].copy_from_slice(&acc);
            }
        }
    }

    /// Table backward of level `l` into its block `gt` of the gradient (and its touched list and
    /// marks), points in order.
    pub(super) fn backward_table_level(
        &self,
        l: usize,
        pos: &[T],
        g: &[T],
        gt: &mut [T],
        tm: Option<(&mut Vec<u32>, &mut [bool])>,
    ) {
        in_build!(
            self,
            backward_table_level_avx2,
            backward_table_level_impl(l, pos, g, gt, tm)
        )
    }

    #[inline(always)]
    pub(super) fn backward_table_level_impl<const HW: bool>(
        &self,
        l: usize,
        pos: &[T],
        g: &[T],
        gt: &mut [T],
        mut tm: Option<(&mut Vec<u32>, &mut [bool])>,
    ) {
        let dim = self.config.out_dim();
        let nf = self.config.features;
        let base = self.levels[l].offset;
        let mut cb = CornerBlock::new();
        if nf == 2 {
            // the products w g on vector lanes, then only the read-modify-writes per corner
            let mut prod = [[[T::zero(); LANES]; 8]; 2];
            for (bi, pb) in pos.chunks(3 * LANES).enumerate() {
                self.block_corners::<HW, false>(l, pb, &mut cb);
                let m = pb.len() / 3;
                let mut g0 = [T::zero(); LANES];
                let mut g1 = [T::zero(); LANES];
                for i in 0..m {
                    let o = (bi * LANES + i) * dim + l * 2;
                    g0[i] = g[o];
                    g1[i] = g[o + 1];
                }
                for k in 0..8 {
                    for i in 0..LANES {
                        prod[0][k][i] = cb.w[k][i] * g0[i];
                        prod[1][k][i] = cb.w[k][i] * g1[i];
                    }
                }
                for i in 0..m {
                    for k in 0..8 {
                        let local = cb.rows[k][i] as usize - base;
                        let cell = &mut gt[2 * local..2 * local + 2];
                        cell[0] += prod[0][k][i];
                        cell[1] += prod[1][k][i];
                        if let Some((list, mark)) = tm.as_mut() {
                            if !mark[local] {
                                mark[local] = true;
                                list.push(cb.rows[k][i]);
                            }
                        }
                    }
                }
            }
            return;
        }
        for (bi, pb) in pos.chunks(3 * LANES).enumerate() {
            self.block_corners::<HW, false>(l, pb, &mut cb);
            for i in 0..pb.len() / 3 {
                let p = bi * LANES + i;
                let gi = &g[p * dim + l * nf..p * dim + (l + 1) * nf];
                for k in 0..8 {
                    let local = cb.rows[k][i] as usize - base;
                    let w = cb.w[k][i];
                    if nf == 2 {
                        gt[local * 2] += w * gi[0];
                        gt[local * 2 + 1] += w * gi[1];
                    } else {
                        for f in 0..nf {
                            gt[local * nf + f] += w * gi[f];
                        }
                    }
                    if let Some((list, mark)) = tm.as_mut() {
                        if !mark[local] {
                            mark[local] = true;
                            list.push(cb.rows[k][i]);
                        }
                    }
                }
            }
        }
    }
}

/// Points per parallel task of one level of the forward and of the position backward.
pub(super) const CHUNK: usize = 2048;

/// Points per block of the structure-of-arrays corner kernels.
pub(super) const LANES: usize = 16;

/// Corner data of up to [`LANES`] points at one level, structure of arrays: `rows[k][i]`,
/// `w[k][i]` and `dw[d][k][i]` are corner `k`'s row, weight and `d w / d x_d` of lane `i`.
struct CornerBlock<T> {
    rows: [[u32; LANES]; 8],
    w: [[T; LANES]; 8],
    dw: [[[T; LANES]; 8]; 3],
}

impl<T: Real> CornerBlock<T> {
    fn new() -> Self {
        CornerBlock {
            rows: [[0; LANES]; 8],
            w: [[T::zero(); LANES]; 8],
            dw: [[[T::zero(); LANES]; 8]; 3],
        }
    }
}
