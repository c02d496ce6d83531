//! Training: ray batches drawn across all images, occupancy + depth-guided sampling, photometric
//! MSE (+ optional L1 depth and distortion losses), Adam with a sparse table update, exponential
//! learning-rate decay, atomic checkpoints and resume.
//!
//! Loss of a batch of `R` rays (nerfstudio nerfacto's `rgb_loss` = MSE over all colour values;
//! depth supervision as an L1 on the expected ray distance of rays with a valid measurement, as
//! in the issue; nerfstudio's `distortion_loss` averaged over rays):
//! `L = 1/(3R) sum_r |C_r - C*_r|^2 + lambda_d / R_d sum_{r valid} |D_r - D*_r| + lambda_dist / R sum_r L_dist,r`.
//!
//! Adam (Kingma & Ba) with `eps = 1e-15` (instant-ngp); the hash table is updated only in the rows
//! the batch touched (instant-ngp's sparse update: untouched rows keep their moments). Learning
//! rate `lr(t) = lr0 (lr1 / lr0)^(t / T)` (nerfstudio's `ExponentialDecayScheduler` without warm-up).
//!
//! Determinism: rays are cut into fixed chunks of [`RAY_CHUNK`]; each chunk computes its gradients
//! independently (its own random stream), chunks are summed in chunk order, and the table gradient
//! is accumulated per level in sample order. The same seed therefore gives the same bits for any
//! thread count.

// Numeric kernels index several arrays with one loop variable (corners, axes, features, layers);
// index loops state that correspondence more plainly than zipped iterators.
#![allow(clippy::needless_range_loop, clippy::too_many_arguments)]

use crate::geometry::camera::Camera;
use crate::geometry::pose::CamFromWorld;
use crate::io::npz::{NdArray, Npz};
use crate::nerf::camera_opt::{
    exp_map_so3xr3, exp_map_so3xr3_backward, regulariser, CameraOptConfig, PoseCorrection,
};
use crate::nerf::field::{DenseGrads, FieldCache, FieldConfig, NerfField};
use crate::nerf::hashgrid::{HashGridConfig, HashVariant};
use crate::nerf::model::{pixel_ray, ModelMeta, NerfModel, NovelAppearance};
use crate::nerf::occupancy::OccupancyGrid;
use crate::nerf::render::{self, RayGrad, RayOutput};
use crate::nerf::sampler::{sample_ray, RaySamples, SamplerConfig, SceneBox};
use crate::nerf::sh::ShConvention;
use crate::nerf::NerfError;
use crate::util::rng::Rng;
use crate::Real;
use rayon::prelude::*;
use std::path::PathBuf;
use std::time::Instant;

/// Rays per independent work item.
pub const RAY_CHUNK: usize = 256;

/// One posed training image.
#[derive(Clone, Debug)]
pub struct TrainingView {
    pub image: image::RgbImage,
    /// z-depth in metres per pixel (`H x W`), NaN or 0 where invalid.
    pub depth: Option<Vec<f32>>,
    pub camera: Camera,
    pub pose: CamFromWorld<f64>,
}

/// Size presets.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Preset {
    /// Seconds: a small grid for CI runners and tests.
    Ci,
    /// Minutes on a 2-core laptop.
    Laptop,
    /// nerfacto-sized.
    Quality,
}

impl std::str::FromStr for Preset {
    type Err = NerfError;
    fn from_str(s: &str) -> Result<Self, NerfError> {
        match s {
            "ci" => Ok(Preset::Ci),
            "laptop" => Ok(Preset::Laptop),
            "quality" => Ok(Preset::Quality),
            _ => Err(NerfError::Config(format!(
                "unknown preset '{s}' (ci, laptop, quality)"
            ))),
        }
    }
}

/// Training options.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TrainOptions {
    pub seed: u64,
    pub iterations: usize,
    pub rays_per_batch: usize,
    pub lr: f64,
    pub lr_final: f64,
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    /// Weight of the L1 depth loss (0: off, also off without depth maps).
    pub depth_weight: f64,
    /// Weight of the distortion loss (0: off).
    pub distortion_weight: f64,
    pub sampler: SamplerConfig,
    pub occupancy_res: usize,
    pub occupancy_every: usize,
    pub occupancy_warmup: usize,
    pub occupancy_decay: f32,
    /// Occupancy threshold on the opacity of one marching step, `sigma dt` (nerfacc's `occ_thre`
    /// applied to `density * render_step_size`); the grid compares densities with
    /// `occupancy_threshold / dt` ([`occupancy_density_threshold`]).
    pub occupancy_threshold: f32,
    /// Seed the occupancy grid from the depth maps (when there are any).
    #[serde(default)]
    pub occupancy_from_depth: bool,
    /// With a depth-seeded grid, also open the cells seen through pixels without depth (and not
    /// crossed by a depth ray), so that surfaces the depth camera missed can be learned
    /// ([`OccupancyGrid::open_depth_holes`]).
    #[serde(default)]
    pub occupancy_open_holes: bool,
    /// Padding of the scene cube around the camera centres and depth points, as a fraction of
    /// their extent on every side ([`scene_box_padded`]).
    #[serde(default = "default_padding")]
    pub scene_padding: f64,
    pub field: FieldConfig,
    pub background: [f64; 3],
    /// Directory for `checkpoint.npz` (written atomically every `checkpoint_every` steps).
    pub checkpoint: Option<PathBuf>,
    pub checkpoint_every: usize,
    /// Continue from the checkpoint in `checkpoint` when it exists.
    pub resume: bool,
    /// Show a progress bar.
    pub progress: bool,
    /// Stop after this step even if `iterations` is larger (an interrupted run; the schedule still
    /// follows `iterations`, so a resumed run continues exactly).
    pub stop_at: Option<usize>,
    /// Stop after this many seconds of training (wall time), whatever the step.
    #[serde(default)]
    pub time_budget_s: Option<f64>,
    /// With held-out views ([`train_with_eval`]): evaluate their PSNR every this many seconds of
    /// training wall time (the evaluation itself is not counted as training time).
    #[serde(default)]
    pub eval_every_s: Option<f64>,
    /// Early ray termination in training: samples behind the point where the transmittance drops
    /// below this are dropped before the colour network and the backward pass (nerfacc's
    /// `early_stop_eps`, 1e-4; 0 keeps every sample).
    #[serde(default)]
    pub early_stop_eps: f64,
    /// Pixel footprint in training (instant-ngp's sub-pixel jitter): each ray goes through the
    /// pixel centre plus an offset uniform in `[-1/2, 1/2)^2` pixels, drawn from the ray's own
    /// seeded stream, so the field learns the radiance of points while the target stays the
    /// pixel's (area-integrated) colour. The depth target stays the pixel's z-depth, taken along
    /// the jittered ray ([`batch_gradients`]).
    #[serde(default)]
    pub pixel_jitter: bool,
    /// Rays per pixel side of the held-out renders of [`train_with_eval`]
    /// ([`NerfModel::render_supersampled`]; 1 = one ray through the pixel centre).
    #[serde(default = "one")]
    pub eval_supersample: usize,
    /// Pixel response in training: each supervised pixel's predicted colour is the mean of its
    /// `k x k` stratum-centre rays ([`crate::nerf::model::subpixel_offsets`], the box filter a
    /// camera pixel integrates over), compared with the pixel's colour, so the field can learn
    /// radiance that varies inside a pixel instead of its pixel-averaged value. `rays_per_batch`
    /// stays the number of rays (a batch supervises `rays_per_batch / k^2` pixels); each sub-ray
    /// gets the pixel's z-depth along itself as its depth target, averaged over the sub-rays.
    /// 1 (default) is one ray through the pixel centre, bit for bit the previous training.
    #[serde(default = "one")]
    pub train_supersample: usize,
    /// Per-image pose refinement of the training views (nerfacto's camera optimizer; off by
    /// default, see [`crate::nerf::camera_opt`]).
    #[serde(default)]
    pub camera_opt: CameraOptConfig,
    /// The appearance embedding novel views (and the held-out evaluation) are rendered with.
    #[serde(default)]
    pub novel_appearance: NovelAppearance,
}

impl TrainOptions {
    /// The defaults for real RGB-D data (Kinect frames: 7-Scenes, 12-Scenes): nerfacto's per-image
    /// appearance embedding of 32 values (the colour camera adapts exposure and white balance
    /// between frames).
    pub fn apply_real_data_defaults(&mut self) {
        self.field.appearance_dim = 32;
        self.novel_appearance = NovelAppearance::Nearest;
        self.occupancy_open_holes = true;
        self.scene_padding = 0.1;
    }

    /// Rays rendered per supervised pixel: `train_supersample^2`.
    pub fn rays_per_pixel(&self) -> usize {
        self.train_supersample.pow(2)
    }
}

fn one() -> usize {
    1
}

fn default_padding() -> f64 {
    0.05
}

impl TrainOptions {
    /// The options of a preset.
    pub fn preset(p: Preset) -> Self {
        let grid = |levels, max_res, t| HashGridConfig {
            variant: HashVariant::Tcnn,
            levels,
            min_res: 16.0,
            max_res,
            log2_table: t,
            features: 2,
        };
        // Laptop: T = 2^16 (512 KiB per level, inside a core's L2), finest resolution 512 (a
        // 160x120 pixel is about 1.5 cm at 2 m in the room, 512 cells over its 4.4 m cube are
        // 0.9 cm), 256 marching steps (3 cm) so that rendering resolves surfaces, and an occupancy
        // grid of 64^3 refreshed every 32 steps (a refresh costs as many density evaluations as
        // about five training steps). Rendering marches at twice the training steps, i.e. at the
        // spacing of the depth-guided samples (`2 * 2 dt / 8 = dt / 2`): the field learns surfaces
        // that thin, and at the training step the renderer steps over them (room, 1000 steps:
        // held-out 21.97 dB at 256 rendering steps, 23.22 at 512, 23.35 at 1024; training views
        // 24.66 / 27.26 / 27.57 dB; docs/components/nerf.md).
        let (g, iters, rays, steps, occ, occ_every) = match p {
            Preset::Ci => (grid(8, 256.0, 15), 300, 1024, 96, 32, 16),
            Preset::Laptop => (grid(16, 512.0, 16), 3000, 2048, 256, 64, 32),
            Preset::Quality => (grid(16, 2048.0, 19), 20000, 4096, 512, 64, 16),
        };
        TrainOptions {
            seed: 0,
            iterations: iters,
            rays_per_batch: rays,
            lr: 1e-2,
            lr_final: 1e-3,
            beta1: 0.9,
            beta2: 0.99,
            eps: 1e-15,
            depth_weight: 0.1,
            distortion_weight: 0.0,
            sampler: SamplerConfig {
                march_steps: steps,
                depth_samples: 8,
                depth_band_steps: 2.0,
                near: 0.05,
                render_steps: 2 * steps,
            },
            occupancy_res: occ,
            occupancy_every: occ_every,
            occupancy_warmup: 64,
            occupancy_decay: 0.95,
            occupancy_threshold: 0.01,
            occupancy_from_depth: true,
            occupancy_open_holes: false,
            scene_padding: 0.05,
            field: FieldConfig {
                grid: g,
                hidden: 64,
                geo_features: 15,
                appearance_dim: 0,
                num_images: 0,
                sh: ShConvention::Tcnn,
                table_init: 1e-4,
            },
            background: [0.0, 0.0, 0.0],
            checkpoint: None,
            checkpoint_every: 500,
            resume: false,
            progress: true,
            stop_at: None,
            time_budget_s: None,
            early_stop_eps: 1e-4,
            eval_every_s: None,
            pixel_jitter: false,
            eval_supersample: 1,
            train_supersample: 1,
            camera_opt: CameraOptConfig::default(),
            novel_appearance: NovelAppearance::Mean,
        }
    }
}

impl Default for TrainOptions {
    fn default() -> Self {
        TrainOptions::preset(Preset::Laptop)
    }
}

/// What a training run has logged so far, saved in its checkpoint (`progress.json` inside
/// `checkpoint.npz`) so that a resumed run reports the whole run: the curve, the last loss, the
/// ray and sample counts and the training seconds before the interruption.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
struct TrainProgress {
    history: Vec<HistoryPoint>,
    last_loss: Option<f64>,
    last_mse: Option<f64>,
    total_samples: usize,
    rays_done: usize,
    seconds: f64,
}

impl TrainProgress {
    /// The progress at a checkpoint (non-finite losses, before the first step, as `None`).
    fn of(
        history: &[HistoryPoint],
        last_loss: f64,
        last_mse: f64,
        total_samples: usize,
        rays_done: usize,
        seconds: f64,
    ) -> Self {
        TrainProgress {
            history: history.to_vec(),
            last_loss: last_loss.is_finite().then_some(last_loss),
            last_mse: last_mse.is_finite().then_some(last_mse),
            total_samples,
            rays_done,
            seconds,
        }
    }
}

/// One logged point of the training curve.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct HistoryPoint {
    pub step: usize,
    /// Training wall time (held-out evaluations excluded).
    pub seconds: f64,
    pub loss: f64,
    /// PSNR of the step's training batch.
    pub psnr: f64,
    /// Mean PSNR of the held-out views rendered at this point (when evaluated).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub heldout_psnr: Option<f64>,
}

/// Mean held-out PSNR of `model` over `views` (each rendered with its own camera and pose, one
/// ray through each pixel centre).
pub fn heldout_psnr<T: Real>(
    model: &NerfModel<T>,
    views: &[TrainingView],
) -> Result<f64, NerfError> {
    heldout_psnr_supersampled(model, views, 1)
}

/// Mean held-out PSNR of `model` over `views`, each rendered with `k x k` rays per pixel
/// ([`NerfModel::render_supersampled`]; `k = 1` is [`heldout_psnr`]).
pub fn heldout_psnr_supersampled<T: Real>(
    model: &NerfModel<T>,
    views: &[TrainingView],
    k: usize,
) -> Result<f64, NerfError> {
    let mut sum = 0.0;
    for v in views {
        let r = model.render_supersampled(&v.camera, &v.pose, k)?;
        sum += super::eval::psnr(&r.rgb, &v.image, None)?;
    }
    Ok(sum / views.len().max(1) as f64)
}

/// The JSON report of a training run.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TrainReport {
    pub iterations: usize,
    pub seconds: f64,
    /// Rays rendered per second of training (with `train_supersample = k`, `k^2` per pixel).
    pub rays_per_second: f64,
    /// Marching samples per rendered ray.
    pub samples_per_ray: f64,
    pub final_loss: f64,
    pub final_psnr: f64,
    pub occupied_fraction: f64,
    pub parameters: usize,
    pub history: Vec<HistoryPoint>,
}

/// A ray of the batch: image index and pixel.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RaySpec {
    pub image: u32,
    pub pixel: u32,
}

/// Loss terms and gradients of one batch.
pub struct BatchGrad<T: Real> {
    /// Mean of the total loss.
    pub loss: f64,
    /// Photometric MSE alone (for PSNR).
    pub mse: f64,
    pub dense: DenseGrads<T>,
    /// Normalised sample positions (`n x 3`) and `dL/d encoding` (`n x L F`), for the table pass.
    pub positions: Vec<T>,
    pub grad_enc: Vec<T>,
    /// `dL/dtau` of the pose corrections (`n_images x 6`, incl. the regulariser; empty without
    /// pose refinement).
    pub camera: Vec<T>,
    pub samples: usize,
}

struct ChunkOut<T: Real> {
    sq: f64,
    depth_l1: f64,
    dist: f64,
    dense: DenseGrads<T>,
    positions: Vec<T>,
    grad_enc: Vec<T>,
    /// `dL/dR`, `dL/dt` per image (`n_images x 12`; empty without pose refinement).
    pose: Vec<f64>,
}

/// Scene cube from the camera centres and (where present) the back-projected depth, enlarged by 5%;
/// without any depth, the centres' box padded by its extent plus one metre (an indoor-scale guess).
pub fn scene_box(views: &[TrainingView]) -> Result<SceneBox, NerfError> {
    scene_box_padded(views, 0.05)
}

/// [`scene_box`] with the cube enlarged by `padding` of its extent on every side where depth
/// exists (real scenes: the depth camera's field of view is narrower than the colour camera's,
/// so surfaces seen only by colour pixels can lie outside the depth points' box).
pub fn scene_box_padded(views: &[TrainingView], padding: f64) -> Result<SceneBox, NerfError> {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    let mut grow = |p: &[f64; 3]| {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    };
    let mut any_depth = false;
    for v in views {
        let c = v.pose.center();
        grow(&[c.x, c.y, c.z]);
        if let Some(d) = &v.depth {
            let (w, h) = (v.camera.width, v.camera.height);
            for y in (0..h).step_by(4) {
                for x in (0..w).step_by(4) {
                    let z = d[y * w + x] as f64;
                    if z.is_finite() && z > 0.0 {
                        let (o, dir, dz) = pixel_ray(&v.camera, &v.pose, x as f64, y as f64)?;
                        let t = z / dz;
                        grow(&[o[0] + t * dir[0], o[1] + t * dir[1], o[2] + t * dir[2]]);
                        any_depth = true;
                    }
                }
            }
        }
    }
    let ext = (0..3).map(|k| hi[k] - lo[k]).fold(0.0, f64::max);
    if !ext.is_finite() {
        return Err(NerfError::Input("no finite camera centres".into()));
    }
    let pad = if any_depth { padding * ext } else { ext + 1.0 };
    let size = ext + 2.0 * pad;
    let centre: Vec<f64> = (0..3).map(|k| 0.5 * (lo[k] + hi[k])).collect();
    Ok(SceneBox {
        lo: [
            centre[0] - size / 2.0,
            centre[1] - size / 2.0,
            centre[2] - size / 2.0,
        ],
        size: size.max(1e-3),
    })
}

/// Back-projected depth points of every `stride`-th pixel, in normalised scene coordinates.
pub fn depth_points(
    views: &[TrainingView],
    scene: &SceneBox,
    stride: usize,
) -> Result<Vec<[f64; 3]>, NerfError> {
    let mut out = Vec::new();
    for v in views {
        if let Some(d) = &v.depth {
            let (w, h) = (v.camera.width, v.camera.height);
            for y in (0..h).step_by(stride.max(1)) {
                for x in (0..w).step_by(stride.max(1)) {
                    let z = d[y * w + x] as f64;
                    if z.is_finite() && z > 0.0 {
                        let (o, dir, dz) = pixel_ray(&v.camera, &v.pose, x as f64, y as f64)?;
                        let t = z / dz;
                        out.push(scene.normalise(&[
                            o[0] + t * dir[0],
                            o[1] + t * dir[1],
                            o[2] + t * dir[2],
                        ]));
                    }
                }
            }
        }
    }
    Ok(out)
}

/// Normalised rays of every `stride`-th pixel of every view: those without a depth measurement
/// (origin, unit direction) and those with one (origin, unit direction, distance to the surface),
/// for [`OccupancyGrid::open_depth_holes`].
#[allow(clippy::type_complexity)]
pub fn hole_and_depth_rays(
    views: &[TrainingView],
    scene: &SceneBox,
    stride: usize,
) -> Result<(Vec<([f64; 3], [f64; 3])>, Vec<([f64; 3], [f64; 3], f64)>), NerfError> {
    let (mut holes, mut depths) = (Vec::new(), Vec::new());
    for v in views {
        let (w, h) = (v.camera.width, v.camera.height);
        for y in (0..h).step_by(stride.max(1)) {
            for x in (0..w).step_by(stride.max(1)) {
                let (o, dir, dz) = pixel_ray(&v.camera, &v.pose, x as f64, y as f64)?;
                let on = scene.normalise(&o);
                // a view without a depth map is all hole
                let z = v.depth.as_ref().map_or(f64::NAN, |d| d[y * w + x] as f64);
                if z.is_finite() && z > 0.0 {
                    depths.push((on, dir, z / dz / scene.size));
                } else {
                    holes.push((on, dir));
                }
            }
        }
    }
    Ok((holes, depths))
}

fn check_views(views: &[TrainingView]) -> Result<(), NerfError> {
    if views.is_empty() {
        return Err(NerfError::Input("no training views".into()));
    }
    for (i, v) in views.iter().enumerate() {
        v.camera
            .validate()
            .map_err(|e| NerfError::Input(format!("view {i}: {e}")))?;
        if v.image.width() as usize != v.camera.width
            || v.image.height() as usize != v.camera.height
        {
            return Err(NerfError::Shape(format!(
                "view {i}: image {}x{} but camera {}x{}",
                v.image.width(),
                v.image.height(),
                v.camera.width,
                v.camera.height
            )));
        }
        if let Some(d) = &v.depth {
            if d.len() != v.camera.width * v.camera.height {
                return Err(NerfError::Shape(format!(
                    "view {i}: depth has {} values, expected {}",
                    d.len(),
                    v.camera.width * v.camera.height
                )));
            }
        }
        let t = v.pose.translation;
        if !(t.x.is_finite() && t.y.is_finite() && t.z.is_finite()) {
            return Err(NerfError::Input(format!("view {i}: non-finite pose")));
        }
        let r = v.pose.rotation;
        if r.iter().any(|x| !x.is_finite()) {
            return Err(NerfError::Input(format!(
                "view {i}: non-finite rotation in the pose"
            )));
        }
        let err = (r.transpose() * r - nalgebra::Matrix3::identity())
            .abs()
            .max();
        if err > 1e-6 || r.determinant() < 0.0 {
            return Err(NerfError::Input(format!(
                "view {i}: the pose's rotation is not orthonormal (|R^T R - I| = {err:.2e}, det {:.6})",
                r.determinant()
            )));
        }
    }
    let with_depth: Vec<&Vec<f32>> = views.iter().filter_map(|v| v.depth.as_ref()).collect();
    if !with_depth.is_empty()
        && with_depth
            .iter()
            .all(|d| d.iter().all(|z| !(z.is_finite() && *z > 0.0)))
    {
        return Err(NerfError::Input(format!(
            "{} view(s) carry depth maps but no valid depth value (0, NaN or negative everywhere); \
             train without depth (--no-depth) or check the depth files",
            with_depth.len()
        )));
    }
    Ok(())
}

/// Draws the rays of step `step` uniformly over all pixels of all images.
pub fn draw_rays(views: &[TrainingView], n: usize, seed: u64, step: usize) -> Vec<RaySpec> {
    let mut rng = Rng::new(seed).fork(step as u64);
    (0..n)
        .map(|_| {
            let i = rng.below(views.len());
            let c = &views[i].camera;
            RaySpec {
                image: i as u32,
                pixel: rng.below(c.width * c.height) as u32,
            }
        })
        .collect()
}

/// The samples of one chunk of supervised pixels ([`draw_chunk_samples`]): everything the loss of
/// the chunk needs that is not a parameter. Sample distances are constants of the step (no
/// gradient flows through sampling, as in nerfstudio), so the loss as a function of the
/// parameters, including the pose corrections, is smooth for fixed samples
/// ([`batch_gradients_with_samples`]).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ChunkSamples {
    /// Per sub-ray: the training image.
    pub image: Vec<u32>,
    /// Per sub-ray: origin and unit direction of the pixel ray, before any pose correction.
    pub origin: Vec<[f64; 3]>,
    pub dir: Vec<[f64; 3]>,
    /// Per sub-ray: the measured distance along the ray (depth target), when supervised.
    pub depth_t: Vec<Option<f64>>,
    /// Samples of sub-ray `r`: `offsets[r]..offsets[r + 1]`.
    pub offsets: Vec<usize>,
    /// Per sample: distance along the (corrected) ray, interval start and end.
    pub t: Vec<f64>,
    pub starts: Vec<f64>,
    pub ends: Vec<f64>,
    /// Per supervised pixel: the target colour in [0, 1] (its sub-rays are consecutive).
    pub targets: Vec<[f64; 3]>,
}

/// The samples of a whole batch, chunk by chunk, with what the loss normalises by.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct BatchSamples {
    pub chunks: Vec<ChunkSamples>,
    /// Supervised pixels of the batch (the colour term's `R`).
    pub pixels: usize,
    /// Supervised pixels with a valid depth (the depth term's `R_d`).
    pub depth_valid: usize,
}

/// The pose corrections of the training images (identity where refinement is off).
pub fn pose_corrections<T: Real>(model: &NerfModel<T>) -> Vec<PoseCorrection<f64>> {
    model
        .camera_adjust
        .chunks(6)
        .map(|a| {
            let tau = [
                a[0].to_f64_lossless(),
                a[1].to_f64_lossless(),
                a[2].to_f64_lossless(),
                a[3].to_f64_lossless(),
                a[4].to_f64_lossless(),
                a[5].to_f64_lossless(),
            ];
            exp_map_so3xr3(&tau)
        })
        .collect()
}

/// Draws the samples of one chunk of pixels `chunk` (chunk index `ch` of `chunk_px` pixels each).
#[allow(clippy::too_many_arguments)]
fn draw_chunk_samples<T: Real>(
    model: &NerfModel<T>,
    views: &[TrainingView],
    corrections: &[PoseCorrection<f64>],
    chunk: &[RaySpec],
    ch: usize,
    chunk_px: usize,
    opts: &TrainOptions,
    jitter_root: &Rng,
) -> Result<ChunkSamples, NerfError> {
    let depth_on = opts.depth_weight > 0.0;
    let ss = opts.train_supersample;
    // k = 1: the single offset (0, 0), the pixel centre
    let subs = crate::nerf::model::subpixel_offsets(ss);
    let nsub = subs.len();
    let mut cs = ChunkSamples {
        offsets: vec![0],
        ..ChunkSamples::default()
    };
    let mut samples = RaySamples::default();
    for (k, ray) in chunk.iter().enumerate() {
        let v = &views[ray.image as usize];
        let w = v.camera.width;
        let z = pixel_depth(v, ray.pixel);
        for (si, &(ox, oy)) in subs.iter().enumerate() {
            let (mut x, mut y) = (
                (ray.pixel as usize % w) as f64 + ox,
                (ray.pixel as usize / w) as f64 + oy,
            );
            // the ray's own stream: sub-pixel offset first (when on, inside the ray's stratum),
            // then the sampler's jitter, so the batch does not depend on the thread count (with
            // one ray per pixel the stream index is the ray's index)
            let mut jr = jitter_root.fork(((ch * chunk_px + k) * nsub + si) as u64);
            if opts.pixel_jitter {
                x += (jr.uniform() - 0.5) / ss as f64;
                y += (jr.uniform() - 0.5) / ss as f64;
            }
            let (o, d, dz) = pixel_ray(&v.camera, &v.pose, x, y)?;
            // the pixel's z-depth along the (jittered) ray: exact on surfaces of constant camera
            // z, off by the depth change across half a pixel elsewhere
            let depth_t = z.map(|z| z / dz);
            let (oc, dc) = match corrections.get(ray.image as usize) {
                Some(c) => c.apply(&o, &d),
                None => (o, d),
            };
            sample_ray(
                &model.meta.scene,
                &model.occupancy,
                &opts.sampler,
                &oc,
                &dc,
                depth_t,
                Some(&mut jr),
                &mut samples,
            );
            cs.t.extend_from_slice(&samples.t);
            cs.starts.extend_from_slice(&samples.starts);
            cs.ends.extend_from_slice(&samples.ends);
            cs.offsets.push(cs.t.len());
            cs.image.push(ray.image);
            cs.origin.push(o);
            cs.dir.push(d);
            cs.depth_t.push(if depth_on { depth_t } else { None });
        }
        let px = v.image.as_raw();
        let p3 = 3 * ray.pixel as usize;
        cs.targets.push([
            px[p3] as f64 / 255.0,
            px[p3 + 1] as f64 / 255.0,
            px[p3 + 2] as f64 / 255.0,
        ]);
    }
    Ok(cs)
}

/// The root of the per-ray random streams of step `step` (sub-pixel offsets, sampler jitter).
fn jitter_root(opts: &TrainOptions, step: usize) -> Rng {
    Rng::new(opts.seed ^ 0x05EE_D0F5_A3D0).fork(step as u64)
}

/// The measured z-depth of `pixel` in view `v`, when it is valid (finite and positive).
fn pixel_depth(v: &TrainingView, pixel: u32) -> Option<f64> {
    v.depth.as_ref().and_then(|d| {
        let z = d[pixel as usize] as f64;
        (z.is_finite() && z > 0.0).then_some(z)
    })
}

/// Pixels per chunk: about [`RAY_CHUNK`] rays; a pixel's sub-rays never straddle two chunks.
fn chunk_pixels(opts: &TrainOptions) -> usize {
    (RAY_CHUNK / opts.rays_per_pixel()).max(1)
}

fn count_depth_valid(views: &[TrainingView], rays: &[RaySpec], opts: &TrainOptions) -> usize {
    if opts.depth_weight <= 0.0 {
        return 0;
    }
    rays.iter()
        .filter(|ray| pixel_depth(&views[ray.image as usize], ray.pixel).is_some())
        .count()
}

/// The samples of step `step` for the supervised pixels `rays` (what [`batch_gradients`] draws).
pub fn draw_batch_samples<T: Real>(
    model: &NerfModel<T>,
    views: &[TrainingView],
    rays: &[RaySpec],
    opts: &TrainOptions,
    step: usize,
) -> Result<BatchSamples, NerfError> {
    crate::nerf::model::check_supersample(opts.train_supersample)?;
    let jitter_root = jitter_root(opts, step);
    let corrections = pose_corrections(model);
    let chunk_px = chunk_pixels(opts);
    let chunks = rays
        .par_chunks(chunk_px)
        .enumerate()
        .map(|(ch, chunk)| {
            draw_chunk_samples(
                model,
                views,
                &corrections,
                chunk,
                ch,
                chunk_px,
                opts,
                &jitter_root,
            )
        })
        .collect::<Result<Vec<_>, _>>()?;
    Ok(BatchSamples {
        chunks,
        pixels: rays.len(),
        depth_valid: count_depth_valid(views, rays, opts),
    })
}

/// Loss and gradients of one batch (the forward and backward pass of a training step). `rays`
/// are the supervised pixels; each is rendered by `TrainOptions::train_supersample^2` sub-rays.
/// Each chunk draws its samples and evaluates them in one parallel task.
pub fn batch_gradients<T: Real>(
    model: &NerfModel<T>,
    views: &[TrainingView],
    rays: &[RaySpec],
    opts: &TrainOptions,
    step: usize,
) -> Result<BatchGrad<T>, NerfError> {
    crate::nerf::model::check_supersample(opts.train_supersample)?;
    let jitter_root = jitter_root(opts, step);
    let corrections = pose_corrections(model);
    let chunk_px = chunk_pixels(opts);
    let norm = LossNorm {
        pixels: rays.len().max(1) as f64,
        depth_valid: count_depth_valid(views, rays, opts),
    };
    let outs: Vec<Result<ChunkOut<T>, NerfError>> = rays
        .par_chunks(chunk_px)
        .enumerate()
        .map(|(ch, chunk)| {
            let cs = draw_chunk_samples(
                model,
                views,
                &corrections,
                chunk,
                ch,
                chunk_px,
                opts,
                &jitter_root,
            )?;
            Ok(evaluate_chunk(model, &corrections, &cs, opts, &norm))
        })
        .collect();
    let outs = outs.into_iter().collect::<Result<Vec<_>, _>>()?;
    Ok(sum_chunks(model, outs, opts, &norm))
}

/// Loss and gradients of a batch for samples drawn beforehand ([`draw_batch_samples`]), at the
/// model's current parameters: the same computation as [`batch_gradients`] with the samples held
/// fixed (used by the gradient checks of the pose corrections).
pub fn batch_gradients_with_samples<T: Real>(
    model: &NerfModel<T>,
    samples: &BatchSamples,
    opts: &TrainOptions,
) -> BatchGrad<T> {
    let corrections = pose_corrections(model);
    let norm = LossNorm {
        pixels: samples.pixels.max(1) as f64,
        depth_valid: samples.depth_valid,
    };
    let outs: Vec<ChunkOut<T>> = samples
        .chunks
        .par_iter()
        .map(|cs| evaluate_chunk(model, &corrections, cs, opts, &norm))
        .collect();
    sum_chunks(model, outs, opts, &norm)
}

/// What the loss terms are normalised by.
struct LossNorm {
    pixels: f64,
    depth_valid: usize,
}

/// Forward and backward of one chunk's samples.
fn evaluate_chunk<T: Real>(
    model: &NerfModel<T>,
    corrections: &[PoseCorrection<f64>],
    cs: &ChunkSamples,
    opts: &TrainOptions,
    norm: &LossNorm,
) -> ChunkOut<T> {
    let field = &model.field;
    let r_total = norm.pixels;
    let n_valid = norm.depth_valid;
    let nsub = opts.rays_per_pixel();
    let pose_on = !corrections.is_empty();
    let n_all = cs.t.len();
    let mut pos = Vec::with_capacity(3 * n_all);
    let mut dirs = Vec::with_capacity(3 * n_all);
    let mut ids = Vec::with_capacity(n_all);
    let mut st = Vec::with_capacity(n_all);
    let mut en = Vec::with_capacity(n_all);
    let mut ts = Vec::with_capacity(n_all);
    for r in 0..cs.image.len() {
        let (o, d) = match corrections.get(cs.image[r] as usize) {
            Some(c) => c.apply(&cs.origin[r], &cs.dir[r]),
            None => (cs.origin[r], cs.dir[r]),
        };
        for i in cs.offsets[r]..cs.offsets[r + 1] {
            let t = cs.t[i];
            let p = [o[0] + t * d[0], o[1] + t * d[1], o[2] + t * d[2]];
            let q = model.meta.scene.normalise(&p);
            pos.extend(q.iter().map(|v| T::of(*v)));
            dirs.extend(d.iter().map(|v| T::of(*v)));
            ids.push(cs.image[r]);
            st.push(T::of(cs.starts[i]));
            en.push(T::of(cs.ends[i]));
            ts.push(t);
        }
    }
    let mut offsets = cs.offsets.clone();
    let mut cache = FieldCache::default();
    let pruned = opts.early_stop_eps > 0.0 && !st.is_empty();
    if pruned {
        early_stop(
            field,
            opts.early_stop_eps,
            &mut pos,
            &mut dirs,
            &mut ids,
            &mut st,
            &mut en,
            &mut ts,
            &mut offsets,
            &mut cache,
        );
    }
    let m = st.len();
    let mut sigma = vec![T::zero(); m];
    let mut rgb = vec![T::zero(); 3 * m];
    if m > 0 {
        if pruned {
            field.forward_encoded(&dirs, Some(&ids), &mut cache, &mut sigma, &mut rgb);
        } else {
            field.forward(&pos, &dirs, Some(&ids), &mut cache, &mut sigma, &mut rgb);
        }
    }
    let bg = [
        T::of(opts.background[0]),
        T::of(opts.background[1]),
        T::of(opts.background[2]),
    ];
    let mut w = vec![T::zero(); m];
    let mut gw = vec![T::zero(); m];
    let mut gsig = vec![T::zero(); m];
    let mut grgb = vec![T::zero(); 3 * m];
    let (mut sq, mut dl1, mut dist) = (0.0, 0.0, 0.0);
    let inv_sub = 1.0 / nsub as f64;
    let mut sub_out: Vec<RayOutput<T>> = Vec::with_capacity(nsub);
    for (p, target) in cs.targets.iter().enumerate() {
        // forward of the pixel's sub-rays, then the loss on their mean colour
        sub_out.clear();
        let mut mean = [0.0f64; 3];
        for r in p * nsub..(p + 1) * nsub {
            let s = offsets[r]..offsets[r + 1];
            let (lo, hi) = if s.is_empty() {
                (T::zero(), T::zero())
            } else {
                (st[s.start], en[s.end - 1])
            };
            let o = render::forward(
                &st[s.clone()],
                &en[s.clone()],
                &sigma[s.clone()],
                &rgb[3 * s.start..3 * s.end],
                &bg,
                lo,
                hi,
                &mut w[s.clone()],
            );
            for (m, c) in mean.iter_mut().zip(o.color) {
                *m += c.to_f64_lossless();
            }
            sub_out.push(o);
        }
        let mut gc = [T::zero(); 3];
        for c in 0..3 {
            // with one ray the mean is that ray's colour (x * 1 is exact)
            let e = mean[c] * inv_sub - target[c];
            sq += e * e;
            gc[c] = T::of(2.0 * e / (3.0 * r_total) * inv_sub);
        }
        for (si, o) in sub_out.iter().enumerate() {
            let r = p * nsub + si;
            let s = offsets[r]..offsets[r + 1];
            let mut g = RayGrad {
                color: gc,
                ..RayGrad::default()
            };
            if let Some(td) = cs.depth_t[r] {
                let e = o.depth.to_f64_lossless() - td;
                dl1 += e.abs() * inv_sub;
                g.depth = T::of(opts.depth_weight * e.signum() / n_valid.max(1) as f64 * inv_sub);
            }
            if opts.distortion_weight > 0.0 {
                dist += render::distortion(&st[s.clone()], &en[s.clone()], &w[s.clone()])
                    .to_f64_lossless()
                    * inv_sub;
                g.distortion = T::of(opts.distortion_weight / r_total * inv_sub);
            }
            if !s.is_empty() {
                render::backward(
                    &st[s.clone()],
                    &en[s.clone()],
                    &sigma[s.clone()],
                    &rgb[3 * s.start..3 * s.end],
                    &bg,
                    st[s.start],
                    en[s.end - 1],
                    &w[s.clone()],
                    o,
                    &g,
                    &mut gw[s.clone()],
                    &mut gsig[s.clone()],
                    &mut grgb[3 * s.start..3 * s.end],
                );
            }
        }
    }
    let mut dense = DenseGrads::zeros(field);
    let mut grad_enc = vec![T::zero(); m * field.grid.config.out_dim()];
    let mut pose = Vec::new();
    if m > 0 {
        field.backward(
            Some(&ids),
            &mut cache,
            &sigma,
            &gsig,
            &grgb,
            &mut dense,
            &mut grad_enc,
        );
        if pose_on {
            pose =
                pose_chunk_gradient(model, cs, &offsets, &pos, &dirs, &ts, &grad_enc, &mut cache);
        }
    }
    ChunkOut {
        sq,
        depth_l1: dl1,
        dist,
        dense,
        positions: pos,
        grad_enc,
        pose,
    }
}

/// `dL/dR` and `dL/dt` of each image's correction (`n_images x 12`: `R` row-major, then `t`) from
/// one chunk: with `p_s = o' + t_s d'`, `dL/do' = sum_s dL/dp_s` and `dL/dd' = sum_s (t_s dL/dp_s +
/// dL/dd_s)` (the second term through the SH encoding of the direction); then `dL/dt = dL/do'`
/// and `dL/dR_ab = (dL/dd')_a d_b`.
#[allow(clippy::too_many_arguments)]
fn pose_chunk_gradient<T: Real>(
    model: &NerfModel<T>,
    cs: &ChunkSamples,
    offsets: &[usize],
    pos: &[T],
    dirs: &[T],
    ts: &[f64],
    grad_enc: &[T],
    cache: &mut FieldCache<T>,
) -> Vec<f64> {
    let field = &model.field;
    let m = ts.len();
    let mut gpos = vec![T::zero(); 3 * m];
    field.grid.backward_positions(pos, grad_enc, &mut gpos);
    let mut gdir = vec![T::zero(); 3 * m];
    field.backward_directions(dirs, cache, &mut gdir);
    let inv_size = 1.0 / model.meta.scene.size;
    let mut out = vec![0.0f64; 12 * (model.camera_adjust.len() / 6)];
    for r in 0..cs.image.len() {
        let (mut go, mut gd) = ([0.0f64; 3], [0.0f64; 3]);
        for s in offsets[r]..offsets[r + 1] {
            for a in 0..3 {
                let gp = gpos[3 * s + a].to_f64_lossless() * inv_size;
                go[a] += gp;
                gd[a] += ts[s] * gp + gdir[3 * s + a].to_f64_lossless();
            }
        }
        let acc = &mut out[12 * cs.image[r] as usize..12 * (cs.image[r] as usize + 1)];
        let d = cs.dir[r];
        for a in 0..3 {
            for b in 0..3 {
                acc[3 * a + b] += gd[a] * d[b];
            }
            acc[9 + a] += go[a];
        }
    }
    out
}

/// Sums the chunks' outputs in chunk order (the same bits for any thread count) and adds the
/// pose-correction gradients (through the exponential map) and their regulariser.
fn sum_chunks<T: Real>(
    model: &NerfModel<T>,
    outs: Vec<ChunkOut<T>>,
    opts: &TrainOptions,
    norm: &LossNorm,
) -> BatchGrad<T> {
    let r_total = norm.pixels;
    let n_valid = norm.depth_valid;
    let mut dense = DenseGrads::zeros(&model.field);
    let (mut sq, mut dl1, mut dist) = (0.0, 0.0, 0.0);
    let mut positions = Vec::new();
    let mut grad_enc = Vec::new();
    let mut pose_rt = vec![0.0f64; 12 * (model.camera_adjust.len() / 6)];
    for o in outs {
        sq += o.sq;
        dl1 += o.depth_l1;
        dist += o.dist;
        dense.add(&o.dense);
        positions.extend_from_slice(&o.positions);
        grad_enc.extend_from_slice(&o.grad_enc);
        for (a, b) in pose_rt.iter_mut().zip(&o.pose) {
            *a += *b;
        }
    }
    let mse = sq / (3.0 * r_total);
    let mut loss = mse;
    if n_valid > 0 {
        loss += opts.depth_weight * dl1 / n_valid as f64;
    }
    if opts.distortion_weight > 0.0 {
        loss += opts.distortion_weight * dist / r_total;
    }
    let mut camera = vec![0.0f64; model.camera_adjust.len()];
    if !model.camera_adjust.is_empty() {
        for (i, g) in pose_rt.chunks(12).enumerate() {
            let a = &model.camera_adjust[6 * i..6 * i + 6];
            let tau: [f64; 6] = std::array::from_fn(|k| a[k].to_f64_lossless());
            let g_rot = [[g[0], g[1], g[2]], [g[3], g[4], g[5]], [g[6], g[7], g[8]]];
            let gt = exp_map_so3xr3_backward(&tau, &g_rot, &[g[9], g[10], g[11]]);
            camera[6 * i..6 * i + 6].copy_from_slice(&gt);
        }
        let adj: Vec<f64> = model
            .camera_adjust
            .iter()
            .map(|v| v.to_f64_lossless())
            .collect();
        loss += regulariser(&adj, &opts.camera_opt, &mut camera);
    }
    let samples = positions.len() / 3;
    BatchGrad {
        loss,
        mse,
        dense,
        positions,
        grad_enc,
        camera: camera.into_iter().map(T::of).collect(),
        samples,
    }
}

/// Early ray termination of the training samples (nerfacc `OccGridEstimator.sampling` with
/// `early_stop_eps`, as instant-ngp): a density-only pass over all candidate samples of the chunk,
/// then each ray keeps its samples up to the first one whose transmittance before it,
/// `T_i = exp(-sum_{j<i} delta_j sigma_j)`, is below `eps`. The kept samples are compacted in place
/// (with their rows of `cache.enc`, so the full forward does not re-encode them); the loss and its
/// gradient are then exactly those of the kept samples.
fn early_stop<T: Real>(
    field: &NerfField<T>,
    eps: f64,
    pos: &mut Vec<T>,
    dirs: &mut Vec<T>,
    ids: &mut Vec<u32>,
    st: &mut Vec<T>,
    en: &mut Vec<T>,
    ts: &mut Vec<f64>,
    offsets: &mut Vec<usize>,
    cache: &mut FieldCache<T>,
) {
    let m = st.len();
    let dim = field.grid.config.out_dim();
    let mut sig = vec![T::zero(); m];
    field.density_only(pos, cache, &mut sig);
    let mut w = 0usize;
    let mut kept = Vec::with_capacity(offsets.len());
    kept.push(0usize);
    for r in 0..offsets.len() - 1 {
        let mut acc = 0.0f64;
        for i in offsets[r]..offsets[r + 1] {
            if (-acc).exp() < eps {
                break;
            }
            acc += (en[i] - st[i]).to_f64_lossless() * sig[i].to_f64_lossless();
            if w != i {
                pos.copy_within(3 * i..3 * i + 3, 3 * w);
                dirs.copy_within(3 * i..3 * i + 3, 3 * w);
                ids[w] = ids[i];
                st[w] = st[i];
                en[w] = en[i];
                ts[w] = ts[i];
                cache.enc.copy_within(i * dim..(i + 1) * dim, w * dim);
            }
            w += 1;
        }
        kept.push(w);
    }
    pos.truncate(3 * w);
    dirs.truncate(3 * w);
    ids.truncate(w);
    st.truncate(w);
    en.truncate(w);
    ts.truncate(w);
    cache.enc.truncate(w * dim);
    *offsets = kept;
}

/// Adam state (first and second moments) shaped like the parameters.
#[derive(Clone, Debug)]
struct AdamState<T: Real> {
    table_m: Vec<T>,
    table_v: Vec<T>,
    dense_m: Vec<T>,
    dense_v: Vec<T>,
    camera_m: Vec<T>,
    camera_v: Vec<T>,
}

fn dense_params_mut<T: Real>(f: &mut NerfField<T>) -> Vec<&mut Vec<T>> {
    let mut v: Vec<&mut Vec<T>> = Vec::new();
    for w in f.density_mlp.weights.iter_mut() {
        v.push(w);
    }
    for w in f.color_mlp.weights.iter_mut() {
        v.push(w);
    }
    v.push(&mut f.appearance);
    v
}

fn dense_grads_list<T: Real>(g: &DenseGrads<T>) -> Vec<&Vec<T>> {
    let mut v: Vec<&Vec<T>> = g.density_mlp.iter().chain(g.color_mlp.iter()).collect();
    v.push(&g.appearance);
    v
}

#[inline]
fn adam_update<T: Real>(p: &mut T, g: T, m: &mut T, v: &mut T, c: &AdamConsts<T>) {
    *m = c.b1 * *m + (T::one() - c.b1) * g;
    *v = c.b2 * *v + (T::one() - c.b2) * g * g;
    let mhat = *m / c.bc1;
    let vhat = *v / c.bc2;
    *p -= c.lr * mhat / (vhat.sqrt() + c.eps);
}

struct AdamConsts<T> {
    b1: T,
    b2: T,
    bc1: T,
    bc2: T,
    lr: T,
    eps: T,
}

/// The learning rate at step `t` of `opts.iterations`: `lr0 (lr1 / lr0)^(t / T)`.
pub fn learning_rate(opts: &TrainOptions, t: usize) -> f64 {
    learning_rate_at(opts, t as f64 / opts.iterations.max(1) as f64)
}

/// The learning rate after the fraction `frac` (clamped to [0, 1]) of the schedule:
/// `lr0 (lr1 / lr0)^frac`.
pub fn learning_rate_at(opts: &TrainOptions, frac: f64) -> f64 {
    opts.lr * (opts.lr_final / opts.lr).powf(frac.clamp(0.0, 1.0))
}

/// The fraction of the schedule done at step `t` after `secs` seconds of training: `t / T`, or,
/// with a time budget, the larger of that and `secs / budget`, so that a run that its budget stops
/// before `T` steps still decays to `lr_final` (on the shared 2-core machine the laptop preset gets
/// 1,800 of its 3,000 steps into 5 minutes, and stopped at `lr = 2.5e-3`). Without a time budget
/// the schedule depends on the step alone (bit-identical runs for a seed).
pub fn schedule_fraction(opts: &TrainOptions, t: usize, secs: f64) -> f64 {
    let by_step = t as f64 / opts.iterations.max(1) as f64;
    match opts.time_budget_s {
        Some(b) if b > 0.0 => by_step.max(secs / b),
        _ => by_step,
    }
}

/// The density threshold of the occupancy grid: `occupancy_threshold / dt` with the training
/// marching step `dt = sqrt(3) size / march_steps`, i.e. nerfacc's rule `sigma dt > occ_thre`.
/// (Compared with the density itself, 0.01 was 33 times stricter at the laptop preset's 3 cm step:
/// without depth maps the room's grid stayed 100 % occupied for the whole 5-minute run, 104
/// samples per ray.)
pub fn occupancy_density_threshold(opts: &TrainOptions, scene: &SceneBox) -> f32 {
    let dt = 3f64.sqrt() * scene.size / opts.sampler.march_steps.max(1) as f64;
    (opts.occupancy_threshold as f64 / dt) as f32
}

/// A freshly initialised model for `views` (scene cube from the views, all-occupied grid).
pub fn init_model<T: Real>(
    views: &[TrainingView],
    opts: &TrainOptions,
) -> Result<NerfModel<T>, NerfError> {
    check_views(views)?;
    if opts.iterations == 0 || opts.rays_per_batch == 0 {
        return Err(NerfError::Config(
            "iterations and rays per batch must be positive".into(),
        ));
    }
    crate::nerf::model::check_supersample(opts.eval_supersample)?;
    crate::nerf::model::check_supersample(opts.train_supersample)?;
    let mut fcfg = opts.field;
    if fcfg.appearance_dim > 0 {
        fcfg.num_images = views.len();
    } else {
        fcfg.num_images = 0;
    }
    let scene = scene_box_padded(views, opts.scene_padding)?;
    let occ_thr = occupancy_density_threshold(opts, &scene);
    let mut rng = Rng::new(opts.seed);
    let field = NerfField::<T>::new(fcfg, &mut rng)?;
    let train_poses = if fcfg.appearance_dim > 0 {
        views
            .iter()
            .map(|v| {
                let q = v.pose.quat();
                let t = v.pose.translation;
                [q.w, q.x, q.y, q.z, t.x, t.y, t.z]
            })
            .collect()
    } else {
        Vec::new()
    };
    let meta = ModelMeta {
        train_poses,
        novel_appearance: opts.novel_appearance,
        camera_opt: opts.camera_opt,
        field: fcfg,
        scene,
        sampler: opts.sampler,
        occupancy_res: opts.occupancy_res,
        occupancy_threshold: occ_thr,
        background: opts.background,
        step: 0,
        camera: Some(views[0].camera),
    };
    let points = depth_points(views, &scene, 2)?;
    let mut occupancy = if points.is_empty() || !opts.occupancy_from_depth {
        OccupancyGrid::new(opts.occupancy_res)
    } else {
        OccupancyGrid::from_points(opts.occupancy_res, &points, 1, 1.0, occ_thr)
    };
    if opts.occupancy_open_holes && occupancy.mask.is_some() {
        let (holes, depths) = hole_and_depth_rays(views, &scene, 4)?;
        occupancy.open_depth_holes(&holes, &depths, 1.0);
    }
    let camera_adjust = if opts.camera_opt.enabled() {
        vec![T::zero(); 6 * views.len()]
    } else {
        Vec::new()
    };
    let model = NerfModel {
        meta,
        occupancy,
        field,
        camera_adjust,
    };
    Ok(model)
}

/// Trains a NeRF on `views` (see [`train_with_report`]).
pub fn train(views: &[TrainingView], opts: &TrainOptions) -> Result<NerfModel<f32>, NerfError> {
    Ok(train_with_report::<f32>(views, opts)?.0)
}

/// Trains a NeRF on `views` and returns the model with its training report.
pub fn train_with_report<T: Real>(
    views: &[TrainingView],
    opts: &TrainOptions,
) -> Result<(NerfModel<T>, TrainReport), NerfError> {
    train_with_eval(views, &[], opts)
}

/// [`train_with_report`], also rendering the `heldout` views every `opts.eval_every_s` seconds of
/// training (and at the end) and logging their mean PSNR in the history (`heldout_psnr`). The
/// evaluation time is excluded from the training clock and from the time budget.
pub fn train_with_eval<T: Real>(
    views: &[TrainingView],
    heldout: &[TrainingView],
    opts: &TrainOptions,
) -> Result<(NerfModel<T>, TrainReport), NerfError> {
    let mut model = init_model::<T>(views, opts)?;
    let dense_len: usize = dense_params_mut(&mut model.field)
        .iter()
        .map(|v| v.len())
        .sum();
    let mut adam = AdamState {
        table_m: vec![T::zero(); model.field.grid.table.len()],
        table_v: vec![T::zero(); model.field.grid.table.len()],
        dense_m: vec![T::zero(); dense_len],
        dense_v: vec![T::zero(); dense_len],
        camera_m: vec![T::zero(); model.camera_adjust.len()],
        camera_v: vec![T::zero(); model.camera_adjust.len()],
    };
    let mut start = 0usize;
    let mut progress = TrainProgress::default();
    let ckpt_path = opts.checkpoint.as_ref().map(|d| d.join("checkpoint.npz"));
    let ckpt_meta = opts.checkpoint.as_ref().map(|d| d.join("checkpoint.json"));
    if opts.resume {
        if let (Some(p), Some(j)) = (&ckpt_path, &ckpt_meta) {
            if p.exists() && j.exists() {
                let bytes = std::fs::read(j).map_err(|e| NerfError::File {
                    path: j.clone(),
                    why: e.to_string(),
                })?;
                let meta: ModelMeta =
                    serde_json::from_slice(&bytes).map_err(|e| NerfError::File {
                        path: j.clone(),
                        why: e.to_string(),
                    })?;
                if meta.field != model.meta.field || meta.camera_opt != model.meta.camera_opt {
                    return Err(NerfError::Config(format!(
                        "{}: checkpoint was made with a different model configuration",
                        j.display()
                    )));
                }
                let npz = Npz::read(p)?;
                let loaded = NerfModel::<T>::from_npz(meta, &npz)?;
                let get = |name: &str, len: usize| -> Result<Vec<T>, NerfError> {
                    Ok(npz
                        .get_f64(name, &[Some(len)])?
                        .0
                        .into_iter()
                        .map(T::of)
                        .collect())
                };
                adam.table_m = get("adam.table_m", adam.table_m.len())?;
                adam.table_v = get("adam.table_v", adam.table_v.len())?;
                adam.dense_m = get("adam.dense_m", dense_len)?;
                adam.dense_v = get("adam.dense_v", dense_len)?;
                let cam_len = model.camera_adjust.len();
                if cam_len > 0 {
                    adam.camera_m = get("adam.camera_m", cam_len)?;
                    adam.camera_v = get("adam.camera_v", cam_len)?;
                }
                if loaded.camera_adjust.len() != cam_len {
                    return Err(NerfError::Config(format!(
                        "{}: checkpoint has {} pose corrections, the run has {}",
                        p.display(),
                        loaded.camera_adjust.len() / 6,
                        cam_len / 6
                    )));
                }
                let step = npz.get_f64("step", &[Some(1)])?.0[0] as usize;
                model = loaded;
                model.meta.step = step;
                start = step;
                // checkpoints written before the progress was saved resume without it
                if let Ok(a) = npz.get("progress.json") {
                    if let crate::io::npz::Data::U8(b) = &a.data {
                        progress = serde_json::from_slice(b).map_err(|e| NerfError::File {
                            path: p.clone(),
                            why: format!("progress.json: {e}"),
                        })?;
                    }
                }
            }
        }
    }
    let block = model.field.grid.config.block();
    let levels = model.field.grid.config.levels;
    let nf = model.field.grid.config.features;
    let mut grad_table = vec![T::zero(); model.field.grid.table.len()];
    let mut touched: Vec<Vec<u32>> = vec![Vec::new(); levels];
    let mut marks = vec![false; levels * block];
    let pb = crate::util::progress::bar(opts.iterations as u64, "nerf train");
    if !opts.progress {
        pb.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    pb.set_position(start as u64);
    let t0 = Instant::now();
    // seconds spent on held-out evaluations, subtracted from the training clock
    let mut eval_secs = 0.0f64;
    let mut next_eval = opts
        .eval_every_s
        .filter(|e| *e > 0.0 && !heldout.is_empty());
    let prior_secs = progress.seconds;
    let mut history: Vec<HistoryPoint> = std::mem::take(&mut progress.history);
    let (mut last_loss, mut last_mse) = (
        progress.last_loss.unwrap_or(f64::NAN),
        progress.last_mse.unwrap_or(f64::NAN),
    );
    let mut total_samples = progress.total_samples;
    let mut rays_done = progress.rays_done;
    let end = opts
        .stop_at
        .map_or(opts.iterations, |s| s.min(opts.iterations));
    let mut end = end;
    for step in start..end {
        if opts
            .time_budget_s
            .is_some_and(|b| prior_secs + t0.elapsed().as_secs_f64() - eval_secs > b)
        {
            end = step;
            break;
        }
        if step >= opts.occupancy_warmup && step.is_multiple_of(opts.occupancy_every.max(1)) {
            let occ_rng = Rng::new(opts.seed ^ 0x0CC0_0CC0).fork(step as u64);
            model.occupancy.update(
                &model.field,
                &occ_rng,
                opts.occupancy_decay,
                model.meta.occupancy_threshold,
            );
        }
        let pixels = (opts.rays_per_batch / opts.rays_per_pixel()).max(1);
        let rays = draw_rays(views, pixels, opts.seed, step);
        let bgrad = batch_gradients(&model, views, &rays, opts, step)?;
        if !bgrad.loss.is_finite() {
            return Err(NerfError::Input(format!(
                "training diverged at step {step} (loss {})",
                bgrad.loss
            )));
        }
        last_loss = bgrad.loss;
        last_mse = bgrad.mse;
        total_samples += bgrad.samples;
        rays_done += rays.len() * opts.rays_per_pixel();
        model.field.grid.backward_table(
            &bgrad.positions,
            &bgrad.grad_enc,
            &mut grad_table,
            Some((&mut touched, &mut marks)),
        );
        let t = step + 1;
        let c = AdamConsts {
            b1: T::of(opts.beta1),
            b2: T::of(opts.beta2),
            bc1: T::of(1.0 - opts.beta1.powi(t as i32)),
            bc2: T::of(1.0 - opts.beta2.powi(t as i32)),
            lr: T::of(learning_rate_at(
                opts,
                schedule_fraction(opts, step, t0.elapsed().as_secs_f64() - eval_secs),
            )),
            eps: T::of(opts.eps),
        };
        // sparse table update, levels in parallel
        model
            .field
            .grid
            .table
            .par_chunks_mut(block * nf)
            .zip(grad_table.par_chunks_mut(block * nf))
            .zip(adam.table_m.par_chunks_mut(block * nf))
            .zip(adam.table_v.par_chunks_mut(block * nf))
            .zip(touched.par_iter_mut())
            .zip(marks.par_chunks_mut(block))
            .enumerate()
            .for_each(|(l, (((((p, g), m), v), list), mark))| {
                for &row in list.iter() {
                    let local = row as usize - l * block;
                    for f in 0..nf {
                        let i = local * nf + f;
                        adam_update(&mut p[i], g[i], &mut m[i], &mut v[i], &c);
                        g[i] = T::zero();
                    }
                    mark[local] = false;
                }
                list.clear();
            });
        // dense update
        {
            let grads = dense_grads_list(&bgrad.dense);
            let mut off = 0;
            for (p, g) in dense_params_mut(&mut model.field).into_iter().zip(grads) {
                for (i, (pv, gv)) in p.iter_mut().zip(g).enumerate() {
                    adam_update(
                        pv,
                        *gv,
                        &mut adam.dense_m[off + i],
                        &mut adam.dense_v[off + i],
                        &c,
                    );
                }
                off += p.len();
            }
        }
        // pose corrections: Adam with their own learning rate, on the same schedule fraction
        if !model.camera_adjust.is_empty() {
            let frac = schedule_fraction(opts, step, t0.elapsed().as_secs_f64() - eval_secs);
            let cam = &opts.camera_opt;
            let cc = AdamConsts {
                lr: T::of(cam.lr * (cam.lr_final / cam.lr).powf(frac.clamp(0.0, 1.0))),
                ..c
            };
            let first = if cam.fix_first { 6 } else { 0 };
            for (i, p) in model.camera_adjust.iter_mut().enumerate().skip(first) {
                adam_update(
                    p,
                    bgrad.camera[i],
                    &mut adam.camera_m[i],
                    &mut adam.camera_v[i],
                    &cc,
                );
            }
        }
        model.meta.step = t;
        let secs = prior_secs + t0.elapsed().as_secs_f64() - eval_secs;
        let psnr = -10.0 * last_mse.max(1e-12).log10();
        let eval_now = next_eval.is_some_and(|e| secs >= e);
        if t.is_multiple_of(10) || t == opts.iterations || eval_now {
            let mut heldout_psnr = None;
            if eval_now {
                let te = Instant::now();
                heldout_psnr = Some(heldout_psnr_supersampled(
                    &model,
                    heldout,
                    opts.eval_supersample,
                )?);
                eval_secs += te.elapsed().as_secs_f64();
                if let (Some(e), Some(every)) = (next_eval.as_mut(), opts.eval_every_s) {
                    while *e <= secs {
                        *e += every;
                    }
                }
            }
            history.push(HistoryPoint {
                step: t,
                seconds: secs,
                loss: last_loss,
                psnr,
                heldout_psnr,
            });
            pb.set_message(format!(
                "loss {last_loss:.5} psnr {psnr:.2} rays/s {:.0}",
                rays_done as f64 / secs.max(1e-9)
            ));
        }
        pb.set_position(t as u64);
        if let (Some(p), Some(j)) = (&ckpt_path, &ckpt_meta) {
            if t.is_multiple_of(opts.checkpoint_every.max(1)) || t == end {
                let prog = TrainProgress::of(
                    &history,
                    last_loss,
                    last_mse,
                    total_samples,
                    rays_done,
                    secs,
                );
                write_checkpoint(&model, &adam, &prog, p, j)?;
            }
        }
    }
    pb.finish_and_clear();
    if let (Some(p), Some(j)) = (&ckpt_path, &ckpt_meta) {
        if end > start && !end.is_multiple_of(opts.checkpoint_every.max(1)) {
            let secs = prior_secs + t0.elapsed().as_secs_f64() - eval_secs;
            let prog = TrainProgress::of(
                &history,
                last_loss,
                last_mse,
                total_samples,
                rays_done,
                secs,
            );
            write_checkpoint(&model, &adam, &prog, p, j)?;
        }
    }
    let secs = prior_secs + t0.elapsed().as_secs_f64() - eval_secs;
    if !heldout.is_empty() && opts.eval_every_s.is_some() {
        let p = heldout_psnr_supersampled(&model, heldout, opts.eval_supersample)?;
        match history.last_mut() {
            Some(h) if h.step == end => h.heldout_psnr = Some(p),
            _ => history.push(HistoryPoint {
                step: end,
                seconds: secs,
                loss: last_loss,
                psnr: -10.0 * last_mse.max(1e-12).log10(),
                heldout_psnr: Some(p),
            }),
        }
    }
    let report = TrainReport {
        iterations: end,
        seconds: secs,
        rays_per_second: rays_done as f64 / secs.max(1e-9),
        samples_per_ray: total_samples as f64 / rays_done.max(1) as f64,
        final_loss: last_loss,
        final_psnr: -10.0 * last_mse.max(1e-12).log10(),
        occupied_fraction: model.occupancy.occupied_fraction(),
        parameters: model.field.num_params(),
        history,
    };
    Ok((model, report))
}

fn write_checkpoint<T: Real>(
    model: &NerfModel<T>,
    adam: &AdamState<T>,
    progress: &TrainProgress,
    npz_path: &std::path::Path,
    json_path: &std::path::Path,
) -> Result<(), NerfError> {
    let mut npz = Npz::new();
    model.insert_params(&mut npz);
    let f = |v: &[T]| {
        v.iter()
            .map(|x| x.to_f64_lossless() as f32)
            .collect::<Vec<f32>>()
    };
    npz.insert(
        "adam.table_m",
        NdArray::f32(&[adam.table_m.len()], f(&adam.table_m)),
    );
    npz.insert(
        "adam.table_v",
        NdArray::f32(&[adam.table_v.len()], f(&adam.table_v)),
    );
    npz.insert(
        "adam.dense_m",
        NdArray::f32(&[adam.dense_m.len()], f(&adam.dense_m)),
    );
    npz.insert(
        "adam.dense_v",
        NdArray::f32(&[adam.dense_v.len()], f(&adam.dense_v)),
    );
    if !adam.camera_m.is_empty() {
        npz.insert(
            "adam.camera_m",
            NdArray::f32(&[adam.camera_m.len()], f(&adam.camera_m)),
        );
        npz.insert(
            "adam.camera_v",
            NdArray::f32(&[adam.camera_v.len()], f(&adam.camera_v)),
        );
    }
    npz.insert("step", NdArray::i64(&[1], vec![model.meta.step as i64]));
    let prog = serde_json::to_vec(progress).map_err(|e| NerfError::File {
        path: npz_path.to_path_buf(),
        why: e.to_string(),
    })?;
    npz.insert("progress.json", NdArray::u8(&[prog.len()], prog));
    // npz first: the step inside it is authoritative, the JSON only carries the configuration.
    npz.write(npz_path)?;
    let json = serde_json::to_vec_pretty(&model.meta).map_err(|e| NerfError::File {
        path: json_path.to_path_buf(),
        why: e.to_string(),
    })?;
    crate::util::atomic::write_atomic(json_path, &json).map_err(|e| NerfError::File {
        path: json_path.to_path_buf(),
        why: e.to_string(),
    })
}
