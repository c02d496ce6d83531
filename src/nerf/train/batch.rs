//! The rays of a training step, drawn uniformly over all pixels of all images, and their samples
//! (occupancy + depth-guided), cut into chunks of [`RAY_CHUNK`] rays with their own random streams.

// Numeric kernels index several arrays with one loop variable (corners, axes, features, layers);
// index loops state that correspondence more plainly than zipped iterators.
#![allow(clippy::needless_range_loop, clippy::too_many_arguments)]

use super::options::TrainOptions;
use super::views::TrainingView;
use crate::nerf::camera_opt::exp_map_so3xr3;
use crate::nerf::camera_opt::PoseCorrection;
use crate::nerf::model::pixel_ray;
use crate::nerf::model::NerfModel;
use crate::nerf::sampler::sample_ray;
use crate::nerf::sampler::RaySamples;
use crate::nerf::NerfError;
use crate::util::rng::Rng;
use crate::Real;
use rayon::prelude::*;

/// Rays per independent work item.
pub const RAY_CHUNK: usize = 256;

/// A ray of the batch: image index and pixel.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RaySpec {
    pub image: u32,
    pub pixel: u32,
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

/// The samples of one chunk of supervised pixels (`draw_chunk_samples`): everything the loss of
/// the chunk needs that is not a parameter. Sample distances are constants of the step (no
/// gradient flows through sampling, as in nerfstudio), so the loss as a function of the
/// parameters, including the pose corrections, is smooth for fixed samples
/// ([`batch_gradients_with_samples`](super::gradients::batch_gradients_with_samples)).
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
    /// Per supervised pixel: its random background colour
    /// ([`TrainOptions::random_background`]); empty when that is off.
    pub backgrounds: Vec<[f64; 3]>,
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
pub(super) fn draw_chunk_samples<T: Real>(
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
        if opts.random_background {
            // the pixel's own stream, apart from the sub-ray streams above (a stream index
            // above every sub-ray's), so the draw does not depend on the thread count
            let mut br = jitter_root
                .fork(BACKGROUND_STREAMS)
                .fork((ch * chunk_px + k) as u64);
            cs.backgrounds
                .push([br.uniform(), br.uniform(), br.uniform()]);
        }
    }
    Ok(cs)
}

/// Stream index (under [`jitter_root`]) of the per-pixel random backgrounds, above every
/// sub-ray stream index of a step.
const BACKGROUND_STREAMS: u64 = 1 << 62;

/// The root of the per-ray random streams of step `step` (sub-pixel offsets, sampler jitter).
pub(super) fn jitter_root(opts: &TrainOptions, step: usize) -> Rng {
    Rng::new(opts.seed ^ 0x05EE_D0F5_A3D0).fork(step as u64)
}

/// The measured z-depth of `pixel` in view `v`, when it is valid (finite and positive).
pub(super) fn pixel_depth(v: &TrainingView, pixel: u32) -> Option<f64> {
    v.depth.as_ref().and_then(|d| {
        let z = d[pixel as usize] as f64;
        (z.is_finite() && z > 0.0).then_some(z)
    })
}

/// Pixels per chunk: about [`RAY_CHUNK`] rays; a pixel's sub-rays never straddle two chunks.
pub(super) fn chunk_pixels(opts: &TrainOptions) -> usize {
    (RAY_CHUNK / opts.rays_per_pixel()).max(1)
}

pub(super) fn count_depth_valid(
    views: &[TrainingView],
    rays: &[RaySpec],
    opts: &TrainOptions,
) -> usize {
    if opts.depth_weight <= 0.0 {
        return 0;
    }
    rays.iter()
        .filter(|ray| pixel_depth(&views[ray.image as usize], ray.pixel).is_some())
        .count()
}

/// The samples of step `step` for the supervised pixels `rays` (what [`batch_gradients`](super::gradients::batch_gradients) draws).
pub fn draw_batch_samples<T: Real>(
    model: &NerfModel<T>,
    views: &[TrainingView],
    rays: &[RaySpec],
    opts: &TrainOptions,
    step: usize,
) -> Result<BatchSamples, NerfError> {
    let chunks = map_chunk_samples(model, views, rays, opts, step, |_, cs| cs)?;
    Ok(BatchSamples {
        chunks,
        pixels: rays.len(),
        depth_valid: count_depth_valid(views, rays, opts),
    })
}

/// Draws the samples of each chunk of `rays` in parallel (chunk `ch` from its own seeds, so the
/// samples do not depend on the thread count) and applies `f` to them, with the model's pose
/// corrections, in the chunk's own task; the results in chunk order. The one chunk loop of
/// [`draw_batch_samples`] and [`batch_gradients`](super::gradients::batch_gradients).
pub(super) fn map_chunk_samples<T: Real, R: Send>(
    model: &NerfModel<T>,
    views: &[TrainingView],
    rays: &[RaySpec],
    opts: &TrainOptions,
    step: usize,
    f: impl Fn(&[PoseCorrection<f64>], ChunkSamples) -> R + Sync + Send,
) -> Result<Vec<R>, NerfError> {
    crate::nerf::model::check_supersample(opts.train_supersample)?;
    let jitter_root = jitter_root(opts, step);
    let corrections = pose_corrections(model);
    let chunk_px = chunk_pixels(opts);
    rays.par_chunks(chunk_px)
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
            Ok(f(&corrections, cs))
        })
        .collect()
}
