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
