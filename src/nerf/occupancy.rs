//! Occupancy grid with empty-space skipping (instant-ngp section 4; nerfacc `OccGridEstimator`):
//! a `G^3` grid over the normalised scene cube holding an exponential moving average of the density
//! at a jittered point of each cell, `d_c <- max(decay d_c, sigma(x_c))`; a cell is occupied when
//! `d_c > min(threshold, mean_c d_c)` (nerfacc's rule). Marching samples are only placed in occupied
//! cells.

// Numeric kernels index several arrays with one loop variable (corners, axes, features, layers);
// index loops state that correspondence more plainly than zipped iterators.
#![allow(clippy::needless_range_loop, clippy::too_many_arguments)]

use crate::nerf::field::{FieldCache, NerfField};
use crate::util::rng::Rng;
use crate::Real;
use rayon::prelude::*;

/// The grid (over normalised coordinates `[0,1]^3`).
#[derive(Clone, Debug, PartialEq)]
pub struct OccupancyGrid {
    pub res: usize,
    pub density: Vec<f32>,
    pub occupied: Vec<bool>,
    /// Density threshold of the last update.
    pub threshold: f32,
    /// Cells that may become occupied at all (`None`: every cell). Set by
    /// [`OccupancyGrid::from_points`]: with depth maps, a cell farther than the dilation from every
    /// measured surface point stays empty whatever the field says there (an untrained field has
    /// density about 1 everywhere, and the first refresh would otherwise mark the whole cube
    /// occupied). Saved with a model (`occupancy_mask`) so that a resumed run continues exactly.
    pub mask: Option<Vec<bool>>,
}

const CELLS_PER_CHUNK: usize = 1024;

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

    /// Cell index of a normalised point, `None` outside the cube.
    #[inline]
    pub fn cell(&self, p: &[f64; 3]) -> Option<usize> {
        let r = self.res as f64;
        let mut idx = [0usize; 3];
        for d in 0..3 {
            if !(0.0..1.0).contains(&p[d]) {
                return None;
            }
            idx[d] = ((p[d] * r) as usize).min(self.res - 1);
        }
        Some(idx[0] + self.res * (idx[1] + self.res * idx[2]))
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
            return;
        }
        let mean = self.density.iter().map(|v| *v as f64).sum::<f64>() / self.density.len() as f64;
        let thr = self.threshold.min(mean as f32);
        for (o, d) in self.occupied.iter_mut().zip(&self.density) {
            *o = *d > thr;
        }
    }
}
