//! Occupancy grid with empty-space skipping (instant-ngp section 4; nerfacc `OccGridEstimator`):
//! a `G^3` grid over the normalised scene cube holding an exponential moving average of the density
//! at a jittered point of each cell, `d_c <- max(decay d_c, sigma(x_c))`; a cell is occupied when
//! `d_c > min(threshold, mean_c d_c)` (nerfacc's rule). Marching samples are only placed in occupied
//! cells.

// Numeric kernels index several arrays with one loop variable (corners, axes, features, layers);
// index loops state that correspondence more plainly than zipped iterators.
#![allow(clippy::needless_range_loop, clippy::too_many_arguments)]

use crate::nerf::field::{FieldCache, NerfField};
use crate::nerf::sampler::SceneBox;
use crate::util::rng::Rng;
use crate::Real;
use rayon::prelude::*;

/// The grid (over normalised coordinates `[0,1]^3`).
#[derive(Clone, Debug, PartialEq)]
///
/// The fields are private: `density`, `occupied` and `mask` each hold one value per cell of the
/// `res^3` grid and `occupied` follows from the densities, the mask and the threshold
/// ([`OccupancyGrid::refresh_bits`]); read them through the accessors.
pub struct OccupancyGrid {
    pub(in crate::nerf) res: usize,
    pub(in crate::nerf) density: Vec<f32>,
    pub(in crate::nerf) occupied: Vec<bool>,
    /// Density threshold of the last update.
    pub(in crate::nerf) threshold: f32,
    /// Cells that may become occupied at all (`None`: every cell). Set by
    /// [`OccupancyGrid::from_points`]: with depth maps, a cell farther than the dilation from every
    /// measured surface point stays empty whatever the field says there (an untrained field has
    /// density about 1 everywhere, and the first refresh would otherwise mark the whole cube
    /// occupied). Saved with a model (`occupancy_mask`) so that a resumed run continues exactly.
    pub(in crate::nerf) mask: Option<Vec<bool>>,
    /// The coarse level of `occupied` that marching steps over ([`OccupancyGrid::march`]): one
    /// value per block of [`BLOCK`]`^3` cells (`ceil(res / BLOCK)^3`, x fastest), true when any
    /// of its cells is occupied. Derived from `occupied` by [`OccupancyGrid::refresh_bits`].
    pub(in crate::nerf) blocks: Vec<bool>,
}

const CELLS_PER_CHUNK: usize = 1024;
/// Cells per side of a block of the grid's coarse level (instant-ngp keeps a cascade of such
/// levels for the same purpose: whole empty blocks are stepped over at once).
pub const BLOCK: usize = 4;
/// How far (in cells) a marching step that is passed over without a test must lie inside the faces
/// of its empty cell or block: far above the rounding error of a sample's cell coordinate (about
/// `1e-13` cells at 1024 cells per side), far below a marching step (at least `0.1` cells).
pub const SKIP_MARGIN: f64 = 1e-6;

impl OccupancyGrid {
    /// An all-occupied grid (nothing is known yet).
    pub fn new(res: usize) -> Self {
        let n = res * res * res;
        OccupancyGrid {
            res,
            density: vec![f32::MAX; n],
            occupied: vec![true; n],
            threshold: 0.01,
            mask: None,
            blocks: vec![true; res.div_ceil(BLOCK).pow(3)],
        }
    }

    /// A grid seeded from measured surface points (normalised coordinates): cells within `dilate`
    /// cells of a point start occupied with density `init`, every other cell empty and masked out
    /// (see [`OccupancyGrid::mask`]). Within the mask the moving average then lets the field's own
    /// densities take over. Used when depth maps exist, so that
    /// training samples only near surfaces from the first step.
    pub fn from_points(
        res: usize,
        points: &[[f64; 3]],
        dilate: usize,
        init: f32,
        threshold: f32,
    ) -> Self {
        let n = res * res * res;
        let mut g = OccupancyGrid {
            res,
            density: vec![0.0; n],
            occupied: vec![false; n],
            threshold,
            mask: None,
            blocks: vec![false; res.div_ceil(BLOCK).pow(3)],
        };
        let r = res as f64;
        let d = dilate as i64;
        for p in points {
            if !(0..3).all(|k| (0.0..1.0).contains(&p[k])) {
                continue;
            }
            let c: Vec<i64> = (0..3)
                .map(|k| ((p[k] * r) as i64).min(res as i64 - 1))
                .collect();
            for dz in -d..=d {
                for dy in -d..=d {
                    for dx in -d..=d {
                        let (x, y, z) = (c[0] + dx, c[1] + dy, c[2] + dz);
                        let ok = |v: i64| v >= 0 && v < res as i64;
                        if ok(x) && ok(y) && ok(z) {
                            let i = x as usize + res * (y as usize + res * z as usize);
                            g.density[i] = init;
                        }
                    }
                }
            }
        }
        g.mask = Some(g.density.iter().map(|d| *d > 0.0).collect());
        g.refresh_bits();
        g
    }

    /// Opens the cells that the training views see through pixels without a depth measurement
    /// (depth holes: screens, glass, dark or distant surfaces, and the border of the colour image
    /// that the narrower depth camera misses): a seeded grid ([`OccupancyGrid::from_points`])
    /// masks every cell away from measured surfaces for ever, so such surfaces could never be
    /// rendered. `hole_rays` are normalised rays `(origin, unit direction)`: each marches from its
    /// origin in steps of half a cell until it leaves the cube or enters a seeded (measured
    /// surface) cell, and every cell it passes is opened (allowed, with density `init`).
    /// `depth_rays` `(origin, unit direction, distance to the measured surface)` then close the
    /// opened cells they pass more than one cell before their surface again: space a depth ray
    /// crossed is known to be empty (space carving). Opened cells that stay allowed follow the
    /// field's density through [`OccupancyGrid::update`] (instant-ngp's decayed maximum), so a
    /// surface the depth camera missed appears once the colour loss puts density there.
    pub fn open_depth_holes(
        &mut self,
        hole_rays: &[([f64; 3], [f64; 3])],
        depth_rays: &[([f64; 3], [f64; 3], f64)],
        init: f32,
    ) {
        let Some(seeded) = self.mask.clone() else {
            return;
        };
        let n = self.res * self.res * self.res;
        let mut opened = vec![false; n];
        let step = 0.5 / self.res as f64;
        let enter = |o: &[f64; 3], d: &[f64; 3]| -> Option<(f64, f64)> {
            // slab test against the unit cube
            let (mut t0, mut t1) = (0.0f64, f64::INFINITY);
            for k in 0..3 {
                if d[k].abs() < 1e-12 {
                    if !(0.0..1.0).contains(&o[k]) {
                        return None;
                    }
                } else {
                    let a = (0.0 - o[k]) / d[k];
                    let b = (1.0 - o[k]) / d[k];
                    t0 = t0.max(a.min(b));
                    t1 = t1.min(a.max(b));
                }
            }
            (t1 > t0).then_some((t0, t1))
        };
        for (o, d) in hole_rays {
            let Some((t0, t1)) = enter(o, d) else {
                continue;
            };
            let mut t = t0 + 0.5 * step;
            while t < t1 {
                let p = [o[0] + t * d[0], o[1] + t * d[1], o[2] + t * d[2]];
                if let Some(c) = self.cell(&p) {
                    if seeded[c] {
                        break;
                    }
                    opened[c] = true;
                }
                t += step;
            }
        }
        let margin = 1.0 / self.res as f64 * 3f64.sqrt();
        for (o, d, td) in depth_rays {
            let Some((t0, t1)) = enter(o, d) else {
                continue;
            };
            let end = t1.min(td - margin);
            let mut t = t0 + 0.5 * step;
            while t < end {
                let p = [o[0] + t * d[0], o[1] + t * d[1], o[2] + t * d[2]];
                if let Some(c) = self.cell(&p) {
                    opened[c] = false;
                }
                t += step;
            }
        }
        let mut mask = seeded;
        for c in 0..n {
            if opened[c] && !mask[c] {
                mask[c] = true;
                self.density[c] = init;
            }
        }
        self.mask = Some(mask);
        self.refresh_bits();
    }

    /// Cells per side.
    pub fn res(&self) -> usize {
        self.res
    }

    /// The moving average of the density per cell (`res^3`, x fastest).
    pub fn density(&self) -> &[f32] {
        &self.density
    }

    /// Whether each cell is occupied (`res^3`, x fastest).
    pub fn occupied(&self) -> &[bool] {
        &self.occupied
    }

    /// Density threshold of the last update.
    pub fn threshold(&self) -> f32 {
        self.threshold
    }

    /// Cells that may become occupied at all (`None`: every cell); see the field's documentation.
    pub fn mask(&self) -> Option<&[bool]> {
        self.mask.as_deref()
    }

    /// Fraction of cells allowed to be occupied (1 without a mask).
    pub fn allowed_fraction(&self) -> f64 {
        match &self.mask {
            Some(m) => m.iter().filter(|v| **v).count() as f64 / m.len() as f64,
            None => 1.0,
        }
    }

    /// Cell index of a normalised point, `None` outside the cube.
    #[inline]
    pub fn cell(&self, p: &[f64; 3]) -> Option<usize> {
        self.cell_coords(p)
            .map(|idx| idx[0] + self.res * (idx[1] + self.res * idx[2]))
    }

    /// Cell coordinates `floor(res p)` (each clamped to `res - 1`) of a normalised point, `None`
    /// outside the cube.
    #[inline]
    fn cell_coords(&self, p: &[f64; 3]) -> Option<[usize; 3]> {
        let r = self.res as f64;
        let mut idx = [0usize; 3];
        for d in 0..3 {
            if !(0.0..1.0).contains(&p[d]) {
                return None;
            }
            idx[d] = ((p[d] * r) as usize).min(self.res - 1);
        }
        Some(idx)
    }

    /// Whether the cell holding `p` is occupied (false outside the cube).
    #[inline]
    pub fn is_occupied(&self, p: &[f64; 3]) -> bool {
        self.cell(p).is_some_and(|c| self.occupied[c])
    }

    /// Fraction of occupied cells.
    pub fn occupied_fraction(&self) -> f64 {
        self.occupied.iter().filter(|o| **o).count() as f64 / self.occupied.len() as f64
    }

    /// Re-evaluates the density at one jittered point per cell and updates the moving average and
    /// the occupancy bits. Chunks of cells run in parallel, each with its own random stream.
    pub fn update<T: Real>(&mut self, field: &NerfField<T>, rng: &Rng, decay: f32, threshold: f32) {
        let res = self.res;
        let fresh: Vec<Vec<f32>> = (0..self.density.len().div_ceil(CELLS_PER_CHUNK))
            .into_par_iter()
            .map(|ch| {
                let mut r = rng.fork(ch as u64);
                let lo = ch * CELLS_PER_CHUNK;
                let hi = (lo + CELLS_PER_CHUNK).min(res * res * res);
                let mut pos = Vec::with_capacity((hi - lo) * 3);
                for c in lo..hi {
                    let (x, y, z) = (c % res, (c / res) % res, c / (res * res));
                    for v in [x, y, z] {
                        pos.push(T::of((v as f64 + r.uniform()) / res as f64));
                    }
                }
                let mut out = vec![T::zero(); hi - lo];
                let mut cache = FieldCache::default();
                field.density_only(&pos, &mut cache, &mut out);
                out.iter().map(|v| v.to_f64_lossless() as f32).collect()
            })
            .collect();
        for (c, v) in fresh.into_iter().flatten().enumerate() {
            let old = if self.density[c] == f32::MAX {
                0.0
            } else {
                self.density[c]
            };
            let allowed = self.mask.as_ref().is_none_or(|m| m[c]);
            self.density[c] = if allowed {
                (old * decay).max(if v.is_finite() { v } else { 0.0 })
            } else {
                0.0
            };
        }
        self.threshold = threshold;
        self.refresh_bits();
    }

    /// Recomputes the occupancy bits from the moving averages (`d > min(threshold, mean)`).
    pub fn refresh_bits(&mut self) {
        if self.density.contains(&f32::MAX) {
            self.occupied.iter_mut().for_each(|o| *o = true);
        } else {
            let mean =
                self.density.iter().map(|v| *v as f64).sum::<f64>() / self.density.len() as f64;
            let thr = self.threshold.min(mean as f32);
            for (o, d) in self.occupied.iter_mut().zip(&self.density) {
                *o = *d > thr;
            }
        }
        self.refresh_blocks();
    }

    /// Recomputes the coarse level from the occupancy bits (a block is occupied when any of its
    /// cells is).
    fn refresh_blocks(&mut self) {
        let (res, nb) = (self.res, self.res.div_ceil(BLOCK));
        self.blocks.clear();
        self.blocks.resize(nb * nb * nb, false);
        for z in 0..res {
            for y in 0..res {
                let row = res * (y + res * z);
                let brow = nb * (y / BLOCK + nb * (z / BLOCK));
                for x in 0..res {
                    if self.occupied[row + x] {
                        self.blocks[brow + x / BLOCK] = true;
                    }
                }
            }
        }
    }

    /// The coarse level: whether each block of [`BLOCK`]`^3` cells holds an occupied cell
    /// (`ceil(res / BLOCK)^3`, x fastest).
    pub fn blocks(&self) -> &[bool] {
        &self.blocks
    }

    /// Marches the ray `o + t d` (world frame; `scene` maps it into the grid's unit cube) at the
    /// steps `t, t + dt, t + 2 dt, ...` (each the previous plus `dt`, a running sum) while
    /// `t < t_end`, and calls `visit(t, q)` at every step whose normalised position
    /// `q = scene.normalise(o + t d)` lies in an occupied cell ([`OccupancyGrid::is_occupied`]);
    /// it stops after a call that returns `false`. Returns the step after the last one examined
    /// (the first `t >= t_end`, or the step after the one at which `visit` stopped).
    ///
    /// This is the fixed-step marching of instant-ngp (section 4) and nerfacc's
    /// `OccGridEstimator.sampling` with its empty-space skipping: at a step in an empty cell the
    /// ray's exit from that cell, or from its whole block when the block is empty, is computed
    /// from the cell coordinate `u(t) = res q(t)`, linear in `t`, and the steps before it are
    /// passed over without computing their positions. A step is passed over only when it lies
    /// at least [`SKIP_MARGIN`] cells inside the faces of the empty cell or block, so the steps
    /// visited, their `t` and their `q` are exactly those of testing every step.
    pub fn march(
        &self,
        scene: &SceneBox,
        o: &[f64; 3],
        d: &[f64; 3],
        mut t: f64,
        t_end: f64,
        dt: f64,
        mut visit: impl FnMut(f64, &[f64; 3]) -> bool,
    ) -> f64 {
        let res = self.res;
        let nb = res.div_ceil(BLOCK);
        let r = res as f64;
        // cells per unit of t along each axis
        let rate = [
            d[0] * r / scene.size,
            d[1] * r / scene.size,
            d[2] * r / scene.size,
        ];
        while t < t_end {
            let p = [o[0] + t * d[0], o[1] + t * d[1], o[2] + t * d[2]];
            let q = scene.normalise(&p);
            if let Some(idx) = self.cell_coords(&q) {
                let c = idx[0] + res * (idx[1] + res * idx[2]);
                if self.occupied[c] {
                    if !visit(t, &q) {
                        return t + dt;
                    }
                } else {
                    let b = idx[0] / BLOCK + nb * (idx[1] / BLOCK + nb * (idx[2] / BLOCK));
                    let (lo, hi) = if self.blocks[b] {
                        (idx, idx.map(|i| i + 1))
                    } else {
                        (
                            idx.map(|i| i / BLOCK * BLOCK),
                            idx.map(|i| (i / BLOCK * BLOCK + BLOCK).min(res)),
                        )
                    };
                    if let Some(until) = Self::inside_until(&q, r, &rate, &lo, &hi) {
                        let until = (t + until).min(t_end);
                        let mut next = t + dt;
                        while next < until {
                            t = next;
                            next = t + dt;
                        }
                    }
                }
            }
            t += dt;
        }
        t
    }

    /// How much farther along `t` (from the point `q`, moving at `rate` cells per unit `t`) the
    /// ray stays at least [`SKIP_MARGIN`] cells inside the box of cells `[lo, hi)`; `None` when
    /// `q`'s own cell coordinate is within the margin of a face it moves away from (rounding
    /// could then place the next step on the other side) or of the face it moves towards.
    fn inside_until(
        q: &[f64; 3],
        r: f64,
        rate: &[f64; 3],
        lo: &[usize; 3],
        hi: &[usize; 3],
    ) -> Option<f64> {
        let mut until = f64::INFINITY;
        for k in 0..3 {
            if rate[k] == 0.0 {
                // d_k = 0: the coordinate is the same at every step
                continue;
            }
            let u = q[k] * r;
            let (behind, ahead) = if rate[k] > 0.0 {
                (u - lo[k] as f64, hi[k] as f64 - u)
            } else {
                (hi[k] as f64 - u, u - lo[k] as f64)
            };
            if behind < SKIP_MARGIN || ahead <= SKIP_MARGIN {
                return None;
            }
            until = until.min((ahead - SKIP_MARGIN) / rate[k].abs());
        }
        Some(until)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A grid with occupied cells in a few clusters (so that whole blocks are empty) and some
    /// scattered single cells.
    fn clustered_grid(res: usize, rng: &mut Rng) -> OccupancyGrid {
        let mut g = OccupancyGrid::new(res);
        g.density.iter_mut().for_each(|v| *v = 0.0);
        for _ in 0..3 {
            let c: Vec<usize> = (0..3).map(|_| rng.below(res)).collect();
            let r = 1 + rng.below(res / 4 + 1);
            for z in c[2].saturating_sub(r)..(c[2] + r).min(res) {
                for y in c[1].saturating_sub(r)..(c[1] + r).min(res) {
                    for x in c[0].saturating_sub(r)..(c[0] + r).min(res) {
                        if rng.uniform() < 0.7 {
                            g.density[x + res * (y + res * z)] = 1.0;
                        }
                    }
                }
            }
        }
        for _ in 0..res {
            g.density[rng.below(res * res * res)] = 1.0;
        }
        g.refresh_bits();
        g
    }

    #[test]
    fn blocks_hold_exactly_the_blocks_with_an_occupied_cell() {
        let mut rng = Rng::new(3);
        for res in [1, 5, 8, 13] {
            let g = clustered_grid(res, &mut rng);
            let nb = res.div_ceil(BLOCK);
            let mut want = vec![false; nb * nb * nb];
            for c in 0..res * res * res {
                let (x, y, z) = (c % res, (c / res) % res, c / (res * res));
                want[x / BLOCK + nb * (y / BLOCK + nb * (z / BLOCK))] |= g.occupied()[c];
            }
            assert_eq!(g.blocks(), &want[..], "res {res}");
        }
        assert!(OccupancyGrid::new(6).blocks().iter().all(|b| *b));
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(200))]
        /// Skipping empty cells and blocks visits the same steps, at the same `t` and `q` to the
        /// bit, and stops at the same `t`, as testing every step; also for rays along an axis and
        /// in a face plane (a zero direction component), grids whose side is not a multiple of
        /// the block, and marching that stops after a window of occupied steps.
        #[test]
        fn march_visits_the_steps_of_testing_every_step(
            seed in 0u64..1_000_000,
            res in proptest::sample::select(vec![3usize, 8, 17, 32, 64]),
            steps in proptest::sample::select(vec![7usize, 64, 256, 512, 1500]),
            zero_axes in 0usize..3,
            window in proptest::sample::select(vec![4usize, 8, usize::MAX]),
        ) {
            let mut rng = Rng::new(seed);
            let g = clustered_grid(res, &mut rng);
            let scene = SceneBox { lo: [-1.3, 0.4, -2.0], size: 3.1 };
            let o = [
                scene.lo[0] + rng.uniform_range(-0.5, 1.5) * scene.size,
                scene.lo[1] + rng.uniform_range(-0.5, 1.5) * scene.size,
                scene.lo[2] + rng.uniform_range(-0.5, 1.5) * scene.size,
            ];
            let mut d = [rng.normal(), rng.normal(), rng.normal()];
            // 1: one component zero; 2: two (a ray along an axis)
            for k in 0..zero_axes {
                d[(seed as usize + k) % 3] = 0.0;
            }
            let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
            proptest::prop_assume!(n > 1e-6);
            let d = d.map(|v| v / n);
            let dt = 3f64.sqrt() * scene.size / steps as f64;
            let Some((t0, t1)) = scene.intersect(&o, &d) else {
                return Ok(());
            };
            let start = t0 + rng.uniform() * dt;
            // every step tested with `is_occupied`: what `march` must reproduce exactly
            let (mut want, mut t) = (Vec::new(), start);
            while t < t1 && want.len() < window {
                let p = [o[0] + t * d[0], o[1] + t * d[1], o[2] + t * d[2]];
                let q = scene.normalise(&p);
                if g.is_occupied(&q) {
                    want.push((t, q));
                }
                t += dt;
            }
            let want_end = t;
            let mut got = Vec::new();
            let end = g.march(&scene, &o, &d, start, t1, dt, |t, q| {
                got.push((t, *q));
                got.len() < window
            });
            proptest::prop_assert_eq!(&got, &want);
            proptest::prop_assert_eq!(end.to_bits(), want_end.to_bits());
        }
    }
}
