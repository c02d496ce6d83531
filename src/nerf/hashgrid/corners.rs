//! One point at one level: corner rows, trilinear weights and their derivatives (the reference
//! path; tcnn's `grid_index` / `pos_fract`, nerfstudio's `hash_fn`), and the point-by-point
//! passes the blocked kernels are tested against.

// Numeric kernels index several arrays with one loop variable (corners, axes, features, layers);
// index loops state that correspondence more plainly than zipped iterators.
#![allow(clippy::needless_range_loop, clippy::too_many_arguments)]

use super::exact::{ceil_exact, floor_exact, fma_exact};
use super::{HashGrid, HashVariant};
use crate::Real;

/// Corner indices (absolute rows) and trilinear weights of one point at one level.
#[derive(Clone, Copy, Debug, Default)]
pub struct Corners<T> {
    pub rows: [u32; 8],
    pub weights: [T; 8],
    /// d weight / d position (per axis), already multiplied by the level's scale.
    pub dweights: [[T; 3]; 8],
}

/// The coherent prime hash's multipliers (tcnn `coherent_prime_hash`, nerfstudio `hash_fn`).
pub(super) const PRIMES: [u64; 3] = [1, 2_654_435_761, 805_459_861];

/// Corner `idx` of a cell (bit `d` of `idx` picks `upper[d]` over `lower[d]`), its per-axis
/// trilinear factors (`1 - frac[d]` or `frac[d]`) and its weight `((1 fac_x) fac_y) fac_z`.
#[inline(always)]
fn cell_corner<T: Real, P: Copy>(
    idx: usize,
    frac: &[T; 3],
    lower: &[P; 3],
    upper: &[P; 3],
) -> ([P; 3], [T; 3], T) {
    let mut w = T::one();
    let mut pos = *lower;
    let mut fac = [T::zero(); 3];
    for d in 0..3 {
        if idx & (1 << d) == 0 {
            fac[d] = T::one() - frac[d];
        } else {
            fac[d] = frac[d];
            pos[d] = upper[d];
        }
        w *= fac[d];
    }
    (pos, fac, w)
}

impl<T: Real> HashGrid<T> {
    /// Corner rows, weights and weight derivatives of point `x` at level `l`.
    #[inline]
    pub fn corners(&self, l: usize, x: &[T; 3]) -> Corners<T> {
        let lv = &self.levels[l];
        let scale = T::of(lv.scale);
        let mut c = Corners {
            rows: [0; 8],
            weights: [T::zero(); 8],
            dweights: [[T::zero(); 3]; 8],
        };
        match self.config.variant {
            HashVariant::Tcnn => {
                let half = T::of(0.5);
                let mut frac = [T::zero(); 3];
                let mut grid = [0u32; 3];
                for d in 0..3 {
                    let p = fma_exact(scale, x[d], half);
                    let fl = floor_exact(p);
                    frac[d] = p - fl;
                    // (uint32_t)(int)tmp: negative corners wrap as in CUDA.
                    grid[d] = fl.to_f64_lossless() as i64 as i32 as u32;
                }
                let res = lv.resolution;
                let upper = grid.map(|g| g.wrapping_add(1));
                for idx in 0..8 {
                    let (pos, fac, w) = cell_corner(idx, &frac, &grid, &upper);
                    let local = if lv.dense {
                        pos[0]
                            .wrapping_add(pos[1].wrapping_mul(res))
                            .wrapping_add(pos[2].wrapping_mul(res.wrapping_mul(res)))
                    } else {
                        pos[0]
                            ^ pos[1].wrapping_mul(PRIMES[1] as u32)
                            ^ pos[2].wrapping_mul(PRIMES[2] as u32)
                    };
                    c.rows[idx] = (lv.offset + (local as usize % lv.size)) as u32;
                    c.weights[idx] = w;
                    c.dweights[idx] = weight_gradient(idx, scale, &fac);
                }
            }
            HashVariant::Nerfstudio => {
                let mut off = [T::zero(); 3];
                let mut fl = [0i64; 3];
                let mut ce = [0i64; 3];
                for d in 0..3 {
                    let s = x[d] * scale;
                    let f = floor_exact(s);
                    off[d] = s - f;
                    // .type(torch.int32)
                    fl[d] = f.to_f64_lossless() as i32 as i64;
                    ce[d] = ceil_exact(s).to_f64_lossless() as i32 as i64;
                }
                let size = lv.size as i64;
                for idx in 0..8 {
                    let (pos, fac, w) = cell_corner(idx, &off, &fl, &ce);
                    let h = (pos[0].wrapping_mul(PRIMES[0] as i64))
                        ^ (pos[1].wrapping_mul(PRIMES[1] as i64))
                        ^ (pos[2].wrapping_mul(PRIMES[2] as i64));
                    c.rows[idx] = (lv.offset as i64 + h.rem_euclid(size)) as u32;
                    c.weights[idx] = w;
                    c.dweights[idx] = weight_gradient(idx, scale, &fac);
                }
            }
        }
        c
    }

    /// Corner rows and trilinear weights of point `x` at level `l`, without the weight derivatives
    /// (what the forward pass and the table backward need). Same rows and bit-identical weights as
    /// [`HashGrid::corners`]: `w = (fac_x fac_y) fac_z`, the product order of `corners`.
    #[inline(always)]
    pub fn corner_weights(&self, l: usize, x: &[T; 3]) -> ([u32; 8], [T; 8]) {
        let lv = &self.levels[l];
        match self.config.variant {
            HashVariant::Tcnn => {
                let scale = T::of(lv.scale);
                let half = T::of(0.5);
                // per axis: (weight, coordinate) of the lower (bit 0) and upper (bit 1) corner
                let mut fac = [[T::zero(); 2]; 3];
                let mut pos = [[0u32; 2]; 3];
                for d in 0..3 {
                    let p = fma_exact(scale, x[d], half);
                    let fl = floor_exact(p);
                    let fr = p - fl;
                    let g = fl.to_f64_lossless() as i64 as i32 as u32;
                    fac[d] = [T::one() - fr, fr];
                    pos[d] = [g, g.wrapping_add(1)];
                }
                // per-axis index terms, so that each corner costs one combine
                let res = lv.resolution;
                let (ty, tz) = if lv.dense {
                    (
                        [pos[1][0].wrapping_mul(res), pos[1][1].wrapping_mul(res)],
                        [
                            pos[2][0].wrapping_mul(res.wrapping_mul(res)),
                            pos[2][1].wrapping_mul(res.wrapping_mul(res)),
                        ],
                    )
                } else {
                    (
                        [
                            pos[1][0].wrapping_mul(PRIMES[1] as u32),
                            pos[1][1].wrapping_mul(PRIMES[1] as u32),
                        ],
                        [
                            pos[2][0].wrapping_mul(PRIMES[2] as u32),
                            pos[2][1].wrapping_mul(PRIMES[2] as u32),
                        ],
                    )
                };
                let size = lv.size;
                let pow2 = size.is_power_of_two();
                let mut rows = [0u32; 8];
                let mut w = [T::zero(); 8];
                for idx in 0..8 {
                    let (bx, by, bz) = (idx & 1, (idx >> 1) & 1, (idx >> 2) & 1);
                    let local = if lv.dense {
                        pos[0][bx].wrapping_add(ty[by]).wrapping_add(tz[bz])
                    } else {
                        pos[0][bx] ^ ty[by] ^ tz[bz]
                    } as usize;
                    let local = if pow2 {
                        local & (size - 1)
                    } else {
                        local % size
                    };
                    rows[idx] = (lv.offset + local) as u32;
                    w[idx] = fac[0][bx] * fac[1][by] * fac[2][bz];
                }
                (rows, w)
            }
            HashVariant::Nerfstudio => {
                let c = self.corners(l, x);
                (c.rows, c.weights)
            }
        }
    }

    /// The point-by-point forward (each point through all levels with [`HashGrid::corner_weights`]),
    /// kept as the reference the blocked kernels are tested against.
    #[cfg(test)]
    pub(super) fn forward_reference(&self, positions: &[T], out: &mut [T]) {
        let dim = self.config.out_dim();
        for (oi, pi) in out.chunks_mut(dim).zip(positions.chunks(3)) {
            self.forward_point(&[pi[0], pi[1], pi[2]], oi);
        }
    }

    /// The point-by-point position backward with [`HashGrid::corners`] (reference for tests).
    #[cfg(test)]
    pub(super) fn backward_positions_reference(
        &self,
        positions: &[T],
        grad_enc: &[T],
        grad_pos: &mut [T],
    ) {
        let dim = self.config.out_dim();
        let nf = self.config.features;
        for ((gpi, pi), gi) in grad_pos
            .chunks_mut(3)
            .zip(positions.chunks(3))
            .zip(grad_enc.chunks(dim))
        {
            let x = [pi[0], pi[1], pi[2]];
            let mut acc = [T::zero(); 3];
            for l in 0..self.levels.len() {
                let c = self.corners(l, &x);
                for k in 0..8 {
                    let row = c.rows[k] as usize * nf;
                    let mut dot = T::zero();
                    for f in 0..nf {
                        dot += gi[l * nf + f] * self.table[row + f];
                    }
                    for d in 0..3 {
                        acc[d] += dot * c.dweights[k][d];
                    }
                }
            }
            gpi.copy_from_slice(&acc);
        }
    }

    /// The sequential point-order table backward with [`HashGrid::corner_weights`] (reference for
    /// tests).
    #[cfg(test)]
    pub(super) fn backward_table_reference(
        &self,
        positions: &[T],
        grad_enc: &[T],
        grad_table: &mut [T],
        mut touched: Option<(&mut [Vec<u32>], &mut [bool])>,
    ) {
        let dim = self.config.out_dim();
        let nf = self.config.features;
        let block = self.config.block();
        for l in 0..self.levels.len() {
            let base = l * block;
            for (i, x) in positions.chunks(3).enumerate() {
                let (rows, w) = self.corner_weights(l, &[x[0], x[1], x[2]]);
                for k in 0..8 {
                    let local = rows[k] as usize - base;
                    for f in 0..nf {
                        grad_table[rows[k] as usize * nf + f] +=
                            w[k] * grad_enc[i * dim + l * nf + f];
                    }
                    if let Some((lists, marks)) = touched.as_mut() {
                        if !marks[base + local] {
                            marks[base + local] = true;
                            lists[l].push(rows[k]);
                        }
                    }
                }
            }
        }
    }
}

/// The gradient of corner `idx`'s trilinear weight with respect to the position: along `d`,
/// `±scale` (minus for the lower corner) times the other two factors, in axis order.
#[inline(always)]
fn weight_gradient<T: Real>(idx: usize, scale: T, fac: &[T; 3]) -> [T; 3] {
    let mut out = [T::zero(); 3];
    for (d, o) in out.iter_mut().enumerate() {
        let sign = if idx & (1 << d) == 0 {
            -T::one()
        } else {
            T::one()
        };
        let mut g = sign * scale;
        for e in 0..3 {
            if e != d {
                g *= fac[e];
            }
        }
        *o = g;
    }
    out
}
