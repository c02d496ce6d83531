//! A trained NeRF: the field, its scene cube and occupancy grid, and rendering of whole views
//! (colour and depth) for any camera and pose. Saved as `model.json` (configuration, scene cube)
//! plus `model.npz` (parameters, occupancy) in a directory, both written atomically.

// Numeric kernels index several arrays with one loop variable (corners, axes, features, layers);
// index loops state that correspondence more plainly than zipped iterators.
#![allow(clippy::needless_range_loop, clippy::too_many_arguments)]

use crate::geometry::camera::Camera;
use crate::geometry::pose::CamFromWorld;
use crate::io::npz::{NdArray, Npz};
use crate::nerf::camera_opt::CameraOptConfig;
use crate::nerf::field::{CachePool, FieldCache, FieldConfig, FieldParamsMut, NerfField};
use crate::nerf::occupancy::OccupancyGrid;
use crate::nerf::render;
use crate::nerf::sampler::{SamplerConfig, SceneBox};
use crate::nerf::NerfError;
use crate::Real;
use nalgebra::Vector2;
use rayon::prelude::*;
use std::path::Path;

/// Everything about a model except its parameters (`model.json`).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ModelMeta {
    pub field: FieldConfig,
    pub scene: SceneBox,
    pub sampler: SamplerConfig,
    pub occupancy_res: usize,
    /// Density threshold of the occupancy grid (a cell is occupied when its density exceeds the
    /// smaller of this and the mean; see `train::occupancy_density_threshold`).
    pub occupancy_threshold: f32,
    pub background: [f64; 3],
    /// Training step the parameters belong to.
    pub step: usize,
    /// The camera of the training views (the default for rendering pose lists).
    #[serde(default)]
    pub camera: Option<Camera>,
    /// Pose refinement of the training views (off in models written before it existed).
    #[serde(default)]
    pub camera_opt: CameraOptConfig,
    /// Camera-from-world poses of the training views (`qw qx qy qz tx ty tz`), for the appearance
    /// of novel views ([`NovelAppearance`]).
    #[serde(default)]
    pub train_poses: Vec<[f64; 7]>,
    /// Which appearance embedding a novel view is rendered with.
    #[serde(default)]
    pub novel_appearance: NovelAppearance,
}

/// The largest occupancy grid a model file may declare (cells per side).
pub const MAX_OCCUPANCY_RES: usize = 1024;

impl ModelMeta {
    /// Checks the settings a model file declares beyond the shapes of its arrays: the hash grid's
    /// ([`crate::nerf::hashgrid::HashGridConfig::validate`]), a scene cube of
    /// positive finite size, at least one marching step, a finite non-negative near distance and
    /// depth band, an occupancy grid of 1..=[`MAX_OCCUPANCY_RES`] cells per side with a finite
    /// threshold, a background colour in [0, 1], a valid training camera (when stored:
    /// [`Camera::validate`]) and training poses (when stored) of finite values with unit
    /// quaternions. A model `nerf train` wrote always passes; an edited or foreign
    /// `model.json` that does not would render NaN or garbage without an error.
    pub fn check(&self) -> Result<(), String> {
        self.field.grid.validate().map_err(|e| e.to_string())?;
        let sc = &self.scene;
        if !(sc.size.is_finite() && sc.size > 0.0 && sc.lo.iter().all(|v| v.is_finite())) {
            return Err(format!(
                "scene cube must have finite corner and positive finite size, got lo {:?}, size {}",
                sc.lo, sc.size
            ));
        }
        let sp = &self.sampler;
        if sp.march_steps == 0 {
            return Err("sampler.march_steps must be at least 1".into());
        }
        if !(sp.near.is_finite() && sp.near >= 0.0) {
            return Err(format!(
                "sampler.near must be finite and >= 0, got {}",
                sp.near
            ));
        }
        if !(sp.depth_band_steps.is_finite() && sp.depth_band_steps >= 0.0) {
            return Err(format!(
                "sampler.depth_band_steps must be finite and >= 0, got {}",
                sp.depth_band_steps
            ));
        }
        if !(1..=MAX_OCCUPANCY_RES).contains(&self.occupancy_res) {
            return Err(format!(
                "occupancy_res must be in 1..={MAX_OCCUPANCY_RES}, got {}",
                self.occupancy_res
            ));
        }
        if !self.occupancy_threshold.is_finite() {
            return Err(format!(
                "occupancy_threshold must be finite, got {}",
                self.occupancy_threshold
            ));
        }
        if !self.background.iter().all(|c| (0.0..=1.0).contains(c)) {
            return Err(format!(
                "background must be an RGB colour in [0, 1], got {:?}",
                self.background
            ));
        }
        if let Some(cam) = &self.camera {
            cam.validate()
                .map_err(|e| format!("camera of the training views: {e}"))?;
        }
        for (i, tp) in self.train_poses.iter().enumerate() {
            let q = crate::geometry::quaternion::Quat::new(tp[0], tp[1], tp[2], tp[3]);
            if !(tp.iter().all(|v| v.is_finite()) && q.check_unit(1e-6).is_ok()) {
                return Err(format!(
                    "train_poses[{i}] must be finite with a unit quaternion (qw qx qy qz tx ty tz), got {tp:?}"
                ));
            }
        }
        Ok(())
    }
}

/// The appearance embedding of a view that is not a training view.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum NovelAppearance {
    /// The mean of the training embeddings (nerfacto's `use_average_appearance_embedding`).
    #[default]
    Mean,
    /// The embedding of the nearest training view (distance `|c - c_i| + 0.1 m * angle_i`, angle
    /// in radians): the novel views of the method lie between neighbouring training views, and a
    /// training embedding is one the colour network was trained on, where the mean of ten random
    /// codes is not.
    Nearest,
    /// The two nearest training views' embeddings (the same distance), mixed with the weights of
    /// linear interpolation between them: `e = (d_b e_a + d_a e_b) / (d_a + d_b)` (`e_a` at a
    /// training pose itself). A novel pose between two neighbouring training poses gets the
    /// exposure between theirs.
    Blend,
}

crate::util::from_str_by_name!(NovelAppearance, NerfError, |s| NerfError::Config(format!(
    "unknown novel-view appearance '{s}' (mean, nearest, blend)"
)), { "mean" => Mean, "nearest" => Nearest, "blend" => Blend });

/// A trained (or training) NeRF.
#[derive(Clone, Debug)]
///
/// The fields are private: `meta.field` is the field's configuration, the occupancy grid has
/// `meta.occupancy_res` cells per side and the pose corrections one row per training view, so a
/// model is made by training ([`crate::nerf::train`](mod@crate::nerf::train)) or [`NerfModel::load`]; the parameter
/// values change through [`NerfModel::params_mut`], the free settings through their setters.
pub struct NerfModel<T: Real = f32> {
    pub(in crate::nerf) meta: ModelMeta,
    pub(in crate::nerf) field: NerfField<T>,
    pub(in crate::nerf) occupancy: OccupancyGrid,
    /// Pose corrections of the training views, `n_images x 6` (`t`, then `w`: nerfstudio's
    /// `pose_adjustment`; empty without pose refinement).
    pub(in crate::nerf) camera_adjust: Vec<T>,
    /// Scratch buffers of the field's evaluations (not part of the model's state).
    pub(in crate::nerf) caches: CachePool<T>,
}

/// The parameter values of a [`NerfModel`] for in-place changes (shapes fixed).
#[derive(Debug)]
pub struct ModelParamsMut<'a, T> {
    /// The field's parameters.
    pub field: FieldParamsMut<'a, T>,
    /// The pose corrections, `n_images x 6` (empty without pose refinement).
    pub camera_adjust: &'a mut [T],
}

/// Rendered view: RGB (u8, row-major `H x W x 3`) and z-depth in metres (`H x W`, NaN where
/// nothing was hit).
#[derive(Clone, Debug)]
pub struct RenderOutput {
    pub image: image::RgbImage,
    pub depth: Vec<f32>,
    /// Linear colours in [0, 1] (`H x W x 3`).
    pub rgb: Vec<f32>,
    /// Field evaluations the view cost.
    pub counts: RenderCounts,
}

/// Rendered rays ([`NerfModel::render_rays`]): linear RGB (`n x 3`), ray distance of the expected
/// depth (NaN where the accumulation is below 0.5) and accumulation per ray.
#[derive(Clone, Debug, Default)]
pub struct RenderedRays {
    pub color: Vec<f64>,
    pub distance: Vec<f64>,
    pub accumulation: Vec<f64>,
    pub counts: RenderCounts,
}

/// Field evaluations of a render: density-network samples (every occupied marching sample a ray
/// reached before it stopped, plus the rest of its last window) and colour-network samples (those
/// with weight above `COLOR_WEIGHT_EPS`). Per ray, they are what a render costs; compare them with
/// another renderer's samples per ray.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct RenderCounts {
    pub rays: usize,
    pub density_samples: usize,
    pub color_samples: usize,
}

impl RenderCounts {
    /// Adds another render's counts (e.g. to total a pose list).
    pub fn add(&mut self, o: &RenderCounts) {
        self.rays += o.rays;
        self.density_samples += o.density_samples;
        self.color_samples += o.color_samples;
    }
}

/// Rays rendered per parallel work item.
const RENDER_CHUNK: usize = 512;
/// Samples per call of the colour network in a render (its activations stay in cache).
const COLOR_BATCH: usize = 2048;
/// Samples whose weight is below this skip the colour network when rendering.
const COLOR_WEIGHT_EPS: f64 = 1e-4;
/// Rendering stops marching a ray once its transmittance is below this (instant-ngp, nerfacc).
pub const RENDER_EARLY_STOP: f64 = 1e-4;
/// Occupied marching samples each live ray takes in the first round of density evaluation, and in
/// every later round. A ray's samples past its termination point are evaluated but unused, so a
/// smaller window wastes fewer evaluations and costs more rounds (each round scans the chunk's
/// rays once); the result does not depend on the window.
const RENDER_WINDOW: (usize, usize) = (8, 4);

/// The largest supersampling factor a render accepts (`k x k = 64` rays per pixel).
pub const MAX_SUPERSAMPLE: usize = 8;
/// Rays per band of rows of a supersampled render (bounds its memory at large sizes).
const SUPERSAMPLE_BAND_RAYS: usize = 1 << 18;

/// `Ok` when `k` is a supersampling factor a render accepts (`1..=MAX_SUPERSAMPLE`).
pub fn check_supersample(k: usize) -> Result<(), NerfError> {
    if (1..=MAX_SUPERSAMPLE).contains(&k) {
        Ok(())
    } else {
        Err(NerfError::Config(format!(
            "supersample must be in 1..={MAX_SUPERSAMPLE} (rays per pixel side), got {k}"
        )))
    }
}

/// The `k x k` sub-pixel offsets of [`NerfModel::render_supersampled`], row by row: the centres
/// of the pixel square's strata, `((i + 1/2) / k - 1/2, (j + 1/2) / k - 1/2)`, `j` the row.
pub fn subpixel_offsets(k: usize) -> Vec<(f64, f64)> {
    let c = |i: usize| (i as f64 + 0.5) / k as f64 - 0.5;
    (0..k)
        .flat_map(|j| (0..k).map(move |i| (c(i), c(j))))
        .collect()
}

/// World-frame ray (origin, unit direction, z per unit of ray distance) through the image point
/// `(u, v)` (pixel centres at integer coordinates, docs/CONVENTIONS.md).
pub fn pixel_ray(
    camera: &Camera,
    pose: &CamFromWorld<f64>,
    u: f64,
    v: f64,
) -> Result<([f64; 3], [f64; 3], f64), NerfError> {
    let (o, d) = camera
        .ray(pose, &Vector2::new(u, v))
        .map_err(|e| NerfError::Input(format!("pixel ({u}, {v}): {e}")))?;
    // z of the unit direction in the camera frame
    let dz = (pose.rotation * d).z;
    Ok(([o.x, o.y, o.z], [d.x, d.y, d.z], dz))
}

impl<T: Real> NerfModel<T> {
    /// Everything about the model except its parameters (`model.json`).
    pub fn meta(&self) -> &ModelMeta {
        &self.meta
    }

    /// The radiance field.
    pub fn field(&self) -> &NerfField<T> {
        &self.field
    }

    /// The occupancy grid.
    pub fn occupancy(&self) -> &OccupancyGrid {
        &self.occupancy
    }

    /// Pose corrections of the training views, `n_images x 6` (`t`, then `w`; empty without pose
    /// refinement).
    pub fn camera_adjust(&self) -> &[T] {
        &self.camera_adjust
    }

    /// Every parameter value (field and pose corrections) for in-place changes; no shape can
    /// change through it.
    pub fn params_mut(&mut self) -> ModelParamsMut<'_, T> {
        ModelParamsMut {
            field: self.field.params_mut(),
            camera_adjust: &mut self.camera_adjust,
        }
    }

    /// The sampler's settings (marching steps of rendering and training; they hold no invariant
    /// with the parameters).
    pub fn sampler_mut(&mut self) -> &mut SamplerConfig {
        &mut self.meta.sampler
    }

    /// Which appearance embedding novel views are rendered with.
    pub fn set_novel_appearance(&mut self, a: NovelAppearance) {
        self.meta.novel_appearance = a;
    }

    /// Renders colour and depth of a batch of rays (parallel over fixed chunks of rays). Returns
    /// linear RGB (`n x 3`), ray distance of the expected depth and accumulation per ray.
    pub fn render_rays(&self, origins: &[[f64; 3]], dirs: &[[f64; 3]]) -> RenderedRays {
        self.render_rays_with(origins, dirs, None)
    }

    /// The appearance embedding a novel view at `pose` is rendered with ([`NovelAppearance`];
    /// `None`: the mean, also without an embedding or without stored training poses).
    pub fn novel_appearance_for(&self, pose: &CamFromWorld<f64>) -> Option<Vec<T>> {
        let ad = self.field.config.appearance_dim;
        if ad == 0
            || self.meta.novel_appearance == NovelAppearance::Mean
            || self.meta.train_poses.len() != self.field.config.num_images
        {
            return None;
        }
        let c = pose.center();
        let q = pose.quat();
        // the two nearest (distance, index), nearest first; ties keep the lower index
        let mut best = (f64::INFINITY, 0usize);
        let mut second = (f64::INFINITY, 0usize);
        for (i, tp) in self.meta.train_poses.iter().enumerate() {
            let qi = crate::geometry::quaternion::Quat::new(tp[0], tp[1], tp[2], tp[3]);
            let pi = CamFromWorld::from_quat(&qi, nalgebra::Vector3::new(tp[4], tp[5], tp[6]));
            let dc = (pi.center() - c).norm();
            let dot = (q.w * qi.w + q.x * qi.x + q.y * qi.y + q.z * qi.z)
                .abs()
                .min(1.0);
            let d = dc + 0.1 * 2.0 * dot.acos();
            if d < best.0 {
                second = best;
                best = (d, i);
            } else if d < second.0 {
                second = (d, i);
            }
        }
        let row = |i: usize| &self.field.appearance[i * ad..(i + 1) * ad];
        let blend = self.meta.novel_appearance == NovelAppearance::Blend
            && second.0.is_finite()
            && best.0 + second.0 > 0.0;
        if !blend {
            return Some(row(best.1).to_vec());
        }
        let wa = second.0 / (best.0 + second.0);
        let (wa, wb) = (T::of(wa), T::of(1.0 - wa));
        Some(
            row(best.1)
                .iter()
                .zip(row(second.1))
                .map(|(&a, &b)| wa * a + wb * b)
                .collect(),
        )
    }

    /// [`NerfModel::render_rays`] with the appearance embedding `appearance` for every ray
    /// (`None`: the mean embedding).
    pub fn render_rays_with(
        &self,
        origins: &[[f64; 3]],
        dirs: &[[f64; 3]],
        appearance: Option<&[T]>,
    ) -> RenderedRays {
        let n = origins.len();
        let parts: Vec<RenderedRays> = (0..n.div_ceil(RENDER_CHUNK))
            .into_par_iter()
            .map(|ch| {
                let lo = ch * RENDER_CHUNK;
                let hi = (lo + RENDER_CHUNK).min(n);
                self.caches.with(|cache| {
                    self.render_chunk(&origins[lo..hi], &dirs[lo..hi], appearance, cache)
                })
            })
            .collect();
        let (mut c, mut d, mut a) = (
            Vec::with_capacity(3 * n),
            Vec::with_capacity(n),
            Vec::with_capacity(n),
        );
        let mut counts = RenderCounts::default();
        for p in parts {
            c.extend(p.color);
            d.extend(p.distance);
            a.extend(p.accumulation);
            counts.add(&p.counts);
        }
        RenderedRays {
            color: c,
            distance: d,
            accumulation: a,
            counts,
        }
    }

    /// Renders one chunk of rays by progressive marching with early termination (instant-ngp /
    /// nerfacc `OccGridEstimator` at inference): every ray that is still alive takes its next
    /// [`RENDER_WINDOW`] (8, then 4) occupied marching samples (cell-centre samples as `sample_ray` places them
    /// without jitter, at the rendering step `dt = SamplerConfig::render_dt`:
    /// `t = t_near + (i + 1/2) dt`, interval `[t - dt/2, t + dt/2]`), their
    /// densities are evaluated together, the weights `w_i = (1 - e^{-dt sigma_i}) T_i` are
    /// accumulated (`T_{i+1} = T_i e^{-dt sigma_i}`), and a ray stops once `T < RENDER_EARLY_STOP`.
    /// The colour network runs only
    /// for samples with `w > COLOR_WEIGHT_EPS`, on the encodings of the density pass. Colour
    /// `sum w c + bg (1 - sum w)`, expected depth `sum w t / (sum w + 1e-10)` clipped to the
    /// evaluated range (nerfstudio's renderers).
    fn render_chunk(
        &self,
        origins: &[[f64; 3]],
        dirs: &[[f64; 3]],
        appearance: Option<&[T]>,
        cache: &mut FieldCache<T>,
    ) -> RenderedRays {
        let n = origins.len();
        let mut counts = RenderCounts {
            rays: n,
            ..RenderCounts::default()
        };
        let scene = &self.meta.scene;
        let cfg = &self.meta.sampler;
        let dt = cfg.render_dt(scene);
        // per ray: next t, exit t, optical depth so far, alive, weight sum, sum w t, lo, hi
        let mut t_next = vec![0.0f64; n];
        let mut t_exit = vec![0.0f64; n];
        let mut alive = vec![false; n];
        for r in 0..n {
            if let Some((t0, t1)) = scene.intersect(&origins[r], &dirs[r]) {
                t_next[r] = t0.max(cfg.near) + 0.5 * dt;
                t_exit[r] = t1;
                alive[r] = t_next[r] < t1;
            }
        }
        // transmittance before the next sample, T = exp(-optical depth), updated multiplicatively
        let mut trans = vec![1.0f64; n];
        let mut wsum = vec![0.0f64; n];
        let mut wt = vec![0.0f64; n];
        let mut lo = vec![f64::INFINITY; n];
        let mut hi = vec![f64::NEG_INFINITY; n];
        let (mut pos, mut ts, mut ray_of) = (Vec::new(), Vec::new(), Vec::new());
        let mut sigma: Vec<T> = Vec::new();
        // samples that get the colour network: ray, weight, geometry features
        let geo = self.field.config.geo_features;
        let mut col_ray: Vec<usize> = Vec::new();
        let mut col_w: Vec<f64> = Vec::new();
        let mut col_geo: Vec<T> = Vec::new();
        let mut round = 0usize;
        loop {
            let window = if round == 0 {
                RENDER_WINDOW.0
            } else {
                RENDER_WINDOW.1
            };
            round += 1;
            pos.clear();
            ts.clear();
            ray_of.clear();
            for r in 0..n {
                if !alive[r] {
                    continue;
                }
                let mut taken = 0;
                let t = self.occupancy.march(
                    scene,
                    &origins[r],
                    &dirs[r],
                    t_next[r],
                    t_exit[r],
                    dt,
                    |t, q| {
                        pos.extend(q.iter().map(|v| T::of(*v)));
                        ts.push(t);
                        ray_of.push(r);
                        taken += 1;
                        taken < window
                    },
                );
                t_next[r] = t;
                if t >= t_exit[r] {
                    alive[r] = false;
                }
            }
            if ts.is_empty() {
                break;
            }
            counts.density_samples += ts.len();
            sigma.resize(ts.len(), T::zero());
            self.field.density_only(&pos, cache, &mut sigma);
            let mut stopped = usize::MAX;
            for i in 0..ts.len() {
                let r = ray_of[i];
                if r == stopped {
                    continue;
                }
                let s = dt * sigma[i].to_f64_lossless();
                let e = (-s).exp();
                let wi = (1.0 - e) * trans[r];
                let wi = if wi.is_finite() { wi } else { 0.0 };
                trans[r] *= e;
                wsum[r] += wi;
                wt[r] += wi * ts[i];
                lo[r] = lo[r].min(ts[i] - 0.5 * dt);
                hi[r] = hi[r].max(ts[i] + 0.5 * dt);
                if wi > COLOR_WEIGHT_EPS {
                    col_ray.push(r);
                    col_w.push(wi);
                    col_geo.extend_from_slice(self.field.geometry_features(&*cache, i));
                }
                if trans[r] < RENDER_EARLY_STOP || !trans[r].is_finite() {
                    alive[r] = false;
                    stopped = r;
                }
            }
        }
        let mut color = vec![0.0; 3 * n];
        counts.color_samples += col_ray.len();
        if !col_ray.is_empty() {
            let mut terms = Vec::new();
            self.field.color_ray_terms(dirs, appearance, &mut terms);
            let mut krgb = [T::zero(); 3 * COLOR_BATCH];
            // in batches that keep the colour network's activations in cache
            for lo in (0..col_ray.len()).step_by(COLOR_BATCH) {
                let hi = (lo + COLOR_BATCH).min(col_ray.len());
                let k = hi - lo;
                self.field.colors_from_geometry(
                    &col_geo[lo * geo..hi * geo],
                    &col_ray[lo..hi],
                    &terms,
                    cache,
                    &mut krgb[..3 * k],
                );
                for i in 0..k {
                    let r = col_ray[lo + i];
                    for c in 0..3 {
                        color[3 * r + c] += col_w[lo + i] * krgb[3 * i + c].to_f64_lossless();
                    }
                }
            }
        }
        let bg = self.meta.background;
        let mut depth = vec![f64::NAN; n];
        for r in 0..n {
            for c in 0..3 {
                color[3 * r + c] += bg[c] * (1.0 - wsum[r]);
            }
            if wsum[r] > 0.5 {
                depth[r] = (wt[r] / (wsum[r] + render::DEPTH_EPS)).clamp(lo[r], hi[r]);
            }
        }
        RenderedRays {
            color,
            distance: depth,
            accumulation: wsum,
            counts,
        }
    }

    /// Renders a whole view: colour and z-depth (metres, NaN where the accumulated opacity is
    /// below 0.5), one ray through each pixel centre. This is what the pipeline calls for the
    /// synthesised poses; [`NerfModel::render_supersampled`] with `k = 1` is the same.
    pub fn render(
        &self,
        camera: &Camera,
        pose: &CamFromWorld<f64>,
    ) -> Result<RenderOutput, NerfError> {
        camera
            .validate()
            .map_err(|e| NerfError::Input(format!("camera: {e}")))?;
        self.render_centre(camera, pose)
    }

    /// Renders a whole view with `k x k` rays per pixel (supersampling, the pixel footprint of an
    /// area-integrating camera): the rays go through the centres of the `k x k` equal strata of
    /// the pixel square, `(u + (i + 1/2) / k - 1/2, v + (j + 1/2) / k - 1/2)` for `i, j < k`
    /// (pixel centres at integer coordinates, docs/CONVENTIONS.md; a fixed grid, no random
    /// jitter, so the render is a deterministic oracle), and
    /// * colour = the mean of the `k^2` linear colours, `C = 1/k^2 sum_s C_s` (instant-ngp
    ///   averages its sub-pixel samples the same way, `testbed_nerf.cu` `spp`);
    /// * z-depth = the accumulation-weighted mean of the sub-rays' z-depths,
    ///   `z = sum_s A_s z_s / sum_s A_s` over the sub-rays with a depth (the expected depth of
    ///   the footprint; `A_s` the sub-ray's accumulated opacity), NaN where the footprint's mean
    ///   accumulation `1/k^2 sum_s A_s` is not above 0.5 (the single-ray rule). At a depth edge this
    ///   mixes the two surfaces, as the expected depth of one ray does.
    ///
    /// `k = 1` is [`NerfModel::render`] bit for bit (one ray through the centre). `k` must be in
    /// `1..=MAX_SUPERSAMPLE`; the cost is `k^2` renders.
    pub fn render_supersampled(
        &self,
        camera: &Camera,
        pose: &CamFromWorld<f64>,
        k: usize,
    ) -> Result<RenderOutput, NerfError> {
        check_supersample(k)?;
        camera
            .validate()
            .map_err(|e| NerfError::Input(format!("camera: {e}")))?;
        if k == 1 {
            return self.render_centre(camera, pose);
        }
        let (w, h) = (camera.width, camera.height);
        let kk = k * k;
        let offs = subpixel_offsets(k);
        let mut rgb = vec![0.0f64; 3 * w * h];
        let mut depth = vec![f32::NAN; w * h];
        let mut counts = RenderCounts::default();
        // rows in bands of about SUPERSAMPLE_BAND_RAYS rays (bounded memory at 640x480); each
        // pixel's sub-rays are consecutive, reduced in stratum order
        let rows = (SUPERSAMPLE_BAND_RAYS / (w * kk)).max(1);
        let app = self.novel_appearance_for(pose);
        let mut origins = Vec::with_capacity(rows * w * kk);
        let mut dirs = Vec::with_capacity(rows * w * kk);
        let mut zs = Vec::with_capacity(rows * w * kk);
        for v0 in (0..h).step_by(rows) {
            let v1 = (v0 + rows).min(h);
            origins.clear();
            dirs.clear();
            zs.clear();
            for v in v0..v1 {
                for u in 0..w {
                    for (du, dv) in &offs {
                        let (o, d, dz) = pixel_ray(camera, pose, u as f64 + du, v as f64 + dv)?;
                        origins.push(o);
                        dirs.push(d);
                        zs.push(dz);
                    }
                }
            }
            let r = self.render_rays_with(&origins, &dirs, app.as_deref());
            counts.add(&r.counts);
            let inv = 1.0 / kk as f64;
            for p in 0..(v1 - v0) * w {
                let px = v0 * w + p;
                let (mut c, mut az, mut a, mut acc) = ([0.0f64; 3], 0.0, 0.0, 0.0);
                for s in p * kk..(p + 1) * kk {
                    for ch in 0..3 {
                        c[ch] += r.color[3 * s + ch];
                    }
                    acc += r.accumulation[s];
                    if r.distance[s].is_finite() {
                        az += r.accumulation[s] * r.distance[s] * zs[s];
                        a += r.accumulation[s];
                    }
                }
                for ch in 0..3 {
                    rgb[3 * px + ch] = c[ch] * inv;
                }
                if acc * inv > 0.5 && a > 0.0 {
                    depth[px] = (az / a) as f32;
                }
            }
        }
        Ok(self.output(w, h, &rgb, depth, counts))
    }

    /// The image, depth and linear colours of a render (`rgb` linear, `H x W x 3`).
    fn output(
        &self,
        w: usize,
        h: usize,
        c: &[f64],
        depth: Vec<f32>,
        counts: RenderCounts,
    ) -> RenderOutput {
        let mut image = image::RgbImage::new(w as u32, h as u32);
        for (i, px) in image.pixels_mut().enumerate() {
            for k in 0..3 {
                px.0[k] = (c[3 * i + k].clamp(0.0, 1.0) * 255.0).round() as u8;
            }
        }
        RenderOutput {
            image,
            depth,
            rgb: c.iter().map(|v| *v as f32).collect(),
            counts,
        }
    }

    /// The pixels of a `w x h` image in tiles of `TILE.0 x TILE.1`, row-major within a tile and
    /// tiles row-major: neighbouring rays of a render chunk then look at neighbouring parts of the
    /// scene in both image directions, so the hash-grid rows they read are shared in cache.
    fn tile_order(w: usize, h: usize) -> impl Iterator<Item = (usize, usize)> {
        const TILE: (usize, usize) = (32, 16);
        (0..h.div_ceil(TILE.1)).flat_map(move |ty| {
            (0..w.div_ceil(TILE.0)).flat_map(move |tx| {
                let (u0, v0) = (tx * TILE.0, ty * TILE.1);
                (v0..(v0 + TILE.1).min(h))
                    .flat_map(move |v| (u0..(u0 + TILE.0).min(w)).map(move |u| (u, v)))
            })
        })
    }

    /// One ray through each pixel centre (the camera is validated by the caller).
    fn render_centre(
        &self,
        camera: &Camera,
        pose: &CamFromWorld<f64>,
    ) -> Result<RenderOutput, NerfError> {
        let (w, h) = (camera.width, camera.height);
        let mut origins = Vec::with_capacity(w * h);
        let mut dirs = Vec::with_capacity(w * h);
        let mut zs = Vec::with_capacity(w * h);
        let mut pix = Vec::with_capacity(w * h);
        for (u, v) in Self::tile_order(w, h) {
            let (o, d, dz) = pixel_ray(camera, pose, u as f64, v as f64)?;
            origins.push(o);
            dirs.push(d);
            zs.push(dz);
            pix.push(v * w + u);
        }
        let app = self.novel_appearance_for(pose);
        let r = self.render_rays_with(&origins, &dirs, app.as_deref());
        let mut c = vec![0.0f64; 3 * w * h];
        let mut depth = vec![f32::NAN; w * h];
        for (i, &px) in pix.iter().enumerate() {
            c[3 * px..3 * px + 3].copy_from_slice(&r.color[3 * i..3 * i + 3]);
            depth[px] = (r.distance[i] * zs[i]) as f32;
        }
        Ok(self.output(w, h, &c, depth, r.counts))
    }

    /// The refined pose of training view `i` given its pose as loaded (`pose`): the correction moves
    /// that view's rays as `o' = o + t`, `d' = R d` (world frame), so the camera's centre becomes
    /// `c + t` and its world-from-camera rotation `R R_wc` (re-orthonormalised: below the exponential
    /// map's clamp `R` is a rotation only to within `1e-9`). `None` without pose refinement or for
    /// an index beyond the training views.
    pub fn refined_pose(&self, i: usize, pose: &CamFromWorld<f64>) -> Option<CamFromWorld<f64>> {
        let a = self.camera_adjust.get(6 * i..6 * i + 6)?;
        let tau: [f64; 6] = std::array::from_fn(|k| a[k].to_f64_lossless());
        let c = crate::nerf::camera_opt::exp_map_so3xr3(&tau);
        let r = nalgebra::Matrix3::from_fn(|i, j| c.rot[i][j]);
        let wc = pose.inverse();
        let rot = r * wc.rotation;
        let centre = wc.translation + nalgebra::Vector3::new(c.trans[0], c.trans[1], c.trans[2]);
        let refined = crate::geometry::pose::WorldFromCam::new(rot, centre).orthonormalized();
        Some(refined.inverse())
    }

    /// Writes `dir/model.json` and `dir/model.npz` atomically.
    pub fn save(&self, dir: &Path) -> Result<(), NerfError> {
        let ferr = |why: String| NerfError::File {
            path: dir.to_path_buf(),
            why,
        };
        std::fs::create_dir_all(dir).map_err(|e| ferr(e.to_string()))?;
        let mut npz = Npz::new();
        self.insert_params(&mut npz);
        npz.write(&dir.join("model.npz"))?;
        let json = serde_json::to_vec_pretty(&self.meta).map_err(|e| ferr(e.to_string()))?;
        crate::util::atomic::write_atomic(&dir.join("model.json"), &json)
            .map_err(|e| ferr(e.to_string()))?;
        Ok(())
    }

    pub(crate) fn insert_params(&self, npz: &mut Npz) {
        let f = |v: &[T]| v.iter().map(|x| x.to_f64_lossless()).collect::<Vec<f64>>();
        let nf = self.field.grid.config.features;
        npz.insert(
            "hash_table",
            NdArray::f64(
                &[self.field.grid.table.len() / nf, nf],
                f(&self.field.grid.table),
            ),
        );
        for (l, w) in self.field.density_mlp.weights.iter().enumerate() {
            let d = &self.field.density_mlp.dims;
            npz.insert(
                &format!("density_mlp.{l}"),
                NdArray::f64(&[d[l + 1], d[l]], f(w)),
            );
        }
        for (l, w) in self.field.color_mlp.weights.iter().enumerate() {
            let d = &self.field.color_mlp.dims;
            npz.insert(
                &format!("color_mlp.{l}"),
                NdArray::f64(&[d[l + 1], d[l]], f(w)),
            );
        }
        let ad = self.field.config.appearance_dim;
        npz.insert(
            "appearance",
            NdArray::f64(
                &[self.field.config.num_images, ad],
                f(&self.field.appearance),
            ),
        );
        npz.insert(
            "occupancy_density",
            NdArray::f32(
                &[self.occupancy.density.len()],
                self.occupancy.density.clone(),
            ),
        );
        if !self.camera_adjust.is_empty() {
            npz.insert(
                "camera_adjustment",
                NdArray::f64(&[self.camera_adjust.len() / 6, 6], f(&self.camera_adjust)),
            );
        }
        if let Some(mask) = &self.occupancy.mask {
            npz.insert(
                "occupancy_mask",
                NdArray::u8(&[mask.len()], mask.iter().map(|m| *m as u8).collect()),
            );
        }
    }

    /// Reads a model written by [`NerfModel::save`], checking every array's shape.
    pub fn load(dir: &Path) -> Result<Self, NerfError> {
        let ferr = |why: String| NerfError::File {
            path: dir.join("model.json"),
            why,
        };
        let bytes = std::fs::read(dir.join("model.json")).map_err(|e| ferr(e.to_string()))?;
        let meta: ModelMeta = serde_json::from_slice(&bytes).map_err(|e| ferr(e.to_string()))?;
        meta.check().map_err(ferr)?;
        let npz = Npz::read(&dir.join("model.npz"))?;
        Self::from_npz(meta, &npz)
    }

    pub(crate) fn from_npz(meta: ModelMeta, npz: &Npz) -> Result<Self, NerfError> {
        let mut field = NerfField::<T>::new(meta.field, &mut crate::util::rng::Rng::new(0))?;
        let t = |v: Vec<f64>| -> Result<Vec<T>, NerfError> {
            if let Some(i) = v.iter().position(|x| !x.is_finite()) {
                return Err(NerfError::Input(format!(
                    "{}: non-finite parameter at index {i}",
                    npz.path.display()
                )));
            }
            Ok(v.into_iter().map(T::of).collect())
        };
        let nf = field.grid.config.features;
        let rows = field.grid.table.len() / nf;
        field.grid.table = t(npz.get_f64("hash_table", &[Some(rows), Some(nf)])?.0)?;
        for l in 0..field.density_mlp.weights.len() {
            let d = field.density_mlp.dims.clone();
            field.density_mlp.weights[l] = t(npz
                .get_f64(&format!("density_mlp.{l}"), &[Some(d[l + 1]), Some(d[l])])?
                .0)?;
        }
        for l in 0..field.color_mlp.weights.len() {
            let d = field.color_mlp.dims.clone();
            field.color_mlp.weights[l] = t(npz
                .get_f64(&format!("color_mlp.{l}"), &[Some(d[l + 1]), Some(d[l])])?
                .0)?;
        }
        let ad = meta.field.appearance_dim;
        field.appearance = t(npz
            .get_f64("appearance", &[Some(meta.field.num_images), Some(ad)])?
            .0)?;
        let cells = meta.occupancy_res.pow(3);
        let (dens, _) = npz.get_f64("occupancy_density", &[Some(cells)])?;
        if let Some(i) = dens.iter().position(|v| !v.is_finite()) {
            return Err(NerfError::Input(format!(
                "{}: occupancy_density is not finite at cell {i}",
                npz.path.display()
            )));
        }
        let mut occupancy = OccupancyGrid::new(meta.occupancy_res);
        occupancy.threshold = meta.occupancy_threshold;
        occupancy.density = dens.iter().map(|v| *v as f32).collect();
        if npz.get("occupancy_mask").is_ok() {
            let (m, _) = npz.get_f64("occupancy_mask", &[Some(cells)])?;
            occupancy.mask = Some(m.iter().map(|v| *v != 0.0).collect());
        }
        occupancy.refresh_bits();
        let camera_adjust = if meta.camera_opt.enabled() {
            let (a, shape) = npz.get_f64("camera_adjustment", &[None, Some(6)])?;
            if shape[0] == 0 {
                return Err(NerfError::Input(format!(
                    "{}: camera_adjustment has no rows",
                    npz.path.display()
                )));
            }
            t(a)?
        } else {
            Vec::new()
        };
        Ok(NerfModel {
            meta,
            field,
            occupancy,
            camera_adjust,
            caches: CachePool::default(),
        })
    }
}
