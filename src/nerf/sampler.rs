//! Samples along a ray: occupancy-grid marching plus depth-guided samples around the measured
//! depth, merged into sorted, non-overlapping intervals.
//!
//! Marching (instant-ngp / nerfacc `OccGridEstimator.sampling` with a constant step): candidates
//! `t_i = t_near + (i + u) dt` between the ray's entry into and exit from the scene cube, kept when
//! their occupancy cell is occupied; each stands for `[t_i - dt/2, t_i + dt/2]`. Depth-guided
//! samples (this project's choice, see docs/components/nerf.md): `n_d` stratified samples over
//! `[t_d - b, t_d + b]` around the measured ray distance `t_d`, each standing for `2b / n_d`.
//! Merging sorts all samples by `t` and clips each interval at the midpoints to its neighbours, so
//! intervals never overlap and gaps stay empty space.

// Numeric kernels index several arrays with one loop variable (corners, axes, features, layers);
// index loops state that correspondence more plainly than zipped iterators.
#![allow(clippy::needless_range_loop, clippy::too_many_arguments)]

use crate::nerf::occupancy::OccupancyGrid;
use crate::util::rng::Rng;

/// The normalised scene cube: `x_norm = (x_world - lo) / size`.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SceneBox {
    pub lo: [f64; 3],
    pub size: f64,
}

impl SceneBox {
    /// World to normalised coordinates.
    #[inline]
    pub fn normalise(&self, p: &[f64; 3]) -> [f64; 3] {
        [
            (p[0] - self.lo[0]) / self.size,
            (p[1] - self.lo[1]) / self.size,
            (p[2] - self.lo[2]) / self.size,
        ]
    }

    /// Entry and exit ray distances of `o + t d` through the cube (slab test), `None` if missed.
    pub fn intersect(&self, o: &[f64; 3], d: &[f64; 3]) -> Option<(f64, f64)> {
        let (mut t0, mut t1) = (0.0f64, f64::INFINITY);
        for k in 0..3 {
            let lo = self.lo[k];
            let hi = self.lo[k] + self.size;
            if d[k].abs() < 1e-12 {
                if o[k] < lo || o[k] > hi {
                    return None;
                }
                continue;
            }
            let (a, b) = ((lo - o[k]) / d[k], (hi - o[k]) / d[k]);
            let (a, b) = if a < b { (a, b) } else { (b, a) };
            t0 = t0.max(a);
            t1 = t1.min(b);
        }
        (t1 > t0).then_some((t0, t1))
    }
}

/// Sampling parameters.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SamplerConfig {
    /// Marching steps across the cube diagonal (`dt = sqrt(3) size / steps`).
    pub march_steps: usize,
    /// Depth-guided samples per ray (0: off).
    pub depth_samples: usize,
    /// Half-width of the depth band, in units of `dt`.
    pub depth_band_steps: f64,
    /// Closest distance to the camera.
    pub near: f64,
    /// Marching steps across the cube diagonal when rendering (0: `march_steps`). Training places
    /// the depth-guided samples `2 depth_band_steps dt / depth_samples` apart around the surface, so
    /// the field learns surfaces about that thin; rendering at the training `dt` steps over them
    /// (measured on the room: 1.65 dB lower held-out PSNR at 256 than at 512 steps).
    #[serde(default)]
    pub render_steps: usize,
}

impl SamplerConfig {
    /// The steps across the cube diagonal a render takes: `render_steps`, or `march_steps` when
    /// `render_steps` is 0.
    pub fn effective_render_steps(&self) -> usize {
        if self.render_steps > 0 {
            self.render_steps
        } else {
            self.march_steps
        }
    }

    /// The rendering step `dt = sqrt(3) size / steps` ([`SamplerConfig::effective_render_steps`]).
    pub fn render_dt(&self, scene: &SceneBox) -> f64 {
        3f64.sqrt() * scene.size / self.effective_render_steps().max(1) as f64
    }
}

/// One ray's samples: interval starts / ends and sample distances (world units along a unit
/// direction).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RaySamples {
    pub t: Vec<f64>,
    pub starts: Vec<f64>,
    pub ends: Vec<f64>,
    scratch: Vec<(f64, f64)>,
}

impl RaySamples {
    /// Number of samples.
    pub fn len(&self) -> usize {
        self.t.len()
    }
    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.t.is_empty()
    }
}

/// Fills `out` with the samples of the ray `o + t d` (unit `d`, world frame). `jitter` draws the
/// stratification offsets (training); `None` samples cell centres (rendering). `depth_t` is the
/// measured ray distance, when known.
#[allow(clippy::too_many_arguments)]
pub fn sample_ray(
    scene: &SceneBox,
    occ: &OccupancyGrid,
    cfg: &SamplerConfig,
    o: &[f64; 3],
    d: &[f64; 3],
    depth_t: Option<f64>,
    mut jitter: Option<&mut Rng>,
    out: &mut RaySamples,
) {
    out.t.clear();
    out.starts.clear();
    out.ends.clear();
    out.scratch.clear();
    let dt = 3f64.sqrt() * scene.size / cfg.march_steps.max(1) as f64;
    if let Some((t0, t1)) = scene.intersect(o, d) {
        let t0 = t0.max(cfg.near);
        let u = match jitter.as_mut() {
            Some(r) => r.uniform(),
            None => 0.5,
        };
        let scratch = &mut out.scratch;
        occ.march(scene, o, d, t0 + u * dt, t1, dt, |t, _| {
            scratch.push((t, 0.5 * dt));
            true
        });
    }
    if let Some(td) = depth_t {
        let nd = cfg.depth_samples;
        if nd > 0 && td.is_finite() && td > cfg.near {
            let b = cfg.depth_band_steps * dt;
            let w = 2.0 * b / nd as f64;
            for i in 0..nd {
                let u = match jitter.as_mut() {
                    Some(r) => r.uniform(),
                    None => 0.5,
                };
                let t = td - b + (i as f64 + u) * w;
                if t > cfg.near {
                    out.scratch.push((t, 0.5 * w));
                }
            }
        }
    }
    out.scratch
        .sort_by(|a, b| a.0.partial_cmp(&b.0).unwrap_or(std::cmp::Ordering::Equal));
    let n = out.scratch.len();
    for i in 0..n {
        let (t, h) = out.scratch[i];
        let mut s = t - h;
        let mut e = t + h;
        if i > 0 {
            s = s.max(0.5 * (out.scratch[i - 1].0 + t));
        }
        if i + 1 < n {
            e = e.min(0.5 * (t + out.scratch[i + 1].0));
        }
        if e > s {
            out.t.push(t);
            out.starts.push(s);
            out.ends.push(e);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn intervals_are_sorted_and_disjoint_and_cover_the_depth() {
        let scene = SceneBox {
            lo: [-1.0, -1.0, -1.0],
            size: 2.0,
        };
        let occ = OccupancyGrid::new(8);
        let cfg = SamplerConfig {
            march_steps: 32,
            depth_samples: 8,
            depth_band_steps: 2.0,
            near: 0.05,
            render_steps: 0,
        };
        let mut rng = Rng::new(1);
        let mut s = RaySamples::default();
        let o = [0.0, 0.0, -0.9];
        let d = [0.0, 0.0, 1.0];
        sample_ray(
            &scene,
            &occ,
            &cfg,
            &o,
            &d,
            Some(1.0),
            Some(&mut rng),
            &mut s,
        );
        assert!(s.len() > 8);
        for i in 0..s.len() {
            assert!(s.starts[i] < s.ends[i]);
            assert!(s.starts[i] <= s.t[i] && s.t[i] <= s.ends[i]);
            if i > 0 {
                assert!(s.ends[i - 1] <= s.starts[i] + 1e-12);
            }
        }
        let near_depth = s.t.iter().filter(|t| (**t - 1.0).abs() < 0.25).count();
        assert!(near_depth >= 8, "{near_depth}");
        // a ray that misses the cube gets no marching samples
        sample_ray(&scene, &occ, &cfg, &[5.0, 5.0, 5.0], &d, None, None, &mut s);
        assert!(s.is_empty());
    }
}
