//! D2S training (ais-lab/d2s `runners/trainer.py`): Adam, a batch of images per step (one unless
//! configured: [`TrainConfig::batch_images`]), learning rate halved
//! 7 times evenly over the run, deterministic shuffling, atomic checkpoints, bit-identical resume.
//!
//! Image order: draw `s` of the image stream belongs to epoch `e = s / n_images`; each epoch
//! visits the images in the permutation drawn by `Rng::new(seed).fork(e)` (Fisher-Yates), and
//! iteration `it` with `B` images per step takes draws `it B .. (it + 1) B`, so the order depends
//! only on the seed and the iteration, which is what a checkpoint records as the RNG state.

use super::data::{TrainingImage, TrainingSet};
use super::loss::{d2s_loss, Labels, ReprojectionConfig, ReprojectionTarget};
use super::model::{D2s, D2sConfig};
use super::D2sError;
use crate::io::npz::{NdArray, Npz};
use crate::nn::autograd::Tape;
use crate::nn::optim::{Adam, AdamConfig, StepLr};
use crate::nn::NnResult;
use crate::util::rng::Rng;
use crate::Real;
use clap::ValueEnum;
use ndarray::{Array2, ArrayD, IxDyn};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Training presets: iteration budgets that fit a CPU, and upstream's.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum, Serialize, Deserialize)]
pub enum Preset {
    /// 300 iterations with the CPU-budget recipe (a CI run that lowers the loss).
    Ci,
    /// 20 000 iterations with the CPU-budget recipe (hours on a 2-core laptop at 2048 keypoints).
    Laptop,
    /// 1 000 000 iterations, upstream's initialisation and schedule (`cfgs/7scenes.yaml`).
    Paper,
}

/// Everything that determines a training run.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainConfig {
    pub iterations: u64,
    /// Base learning rate (upstream 5e-4).
    pub lr: f64,
    /// Number of halvings spread evenly over the run (upstream `num_lr_decay_step` 7, decay 0.5).
    pub lr_halvings: u64,
    /// Checkpoint every this many iterations (and at the end).
    pub checkpoint_every: u64,
    pub seed: u64,
    pub num_layers: usize,
    pub num_heads: usize,
    pub reprojection: ReprojectionConfig,
    pub adam: AdamConfig,
    /// How the xyz bias of the last layer (`mapping.8.bias[0..3]`) starts (absent in configs
    /// written before this field: [`OutputInit::Torch`], upstream).
    #[serde(default)]
    pub output_init: OutputInit,
    /// How the regression MLP's (`mapping.*`) weights start (absent: [`MappingInit::Torch`]).
    #[serde(default)]
    pub mapping_init: MappingInit,
    /// Fraction of the run trained at the base learning rate before the `lr_halvings` halvings
    /// start (spread evenly over the rest); 0 is upstream's schedule.
    #[serde(default)]
    pub lr_hold: f64,
    /// Images per step (the paper trains with 4): the step's loss is the mean of the images'
    /// losses (upstream's `/ B`), their gradients computed in parallel and summed in batch order.
    /// Absent in configs written before this field, and left out of the JSON when 1, so that
    /// one-image runs keep their checkpoints and stage keys.
    #[serde(default = "one_image", skip_serializing_if = "is_one_image")]
    pub batch_images: usize,
    /// Standard deviation `sigma` of the Gaussian noise added to every component of each training
    /// descriptor before it is scaled back to unit length, `d' = (d + sigma n) / ||d + sigma n||`,
    /// `n ~ N(0, I)` drawn afresh for every step and image ([`noisy_descriptors_dn`]); 0 (upstream,
    /// and absent in configs written before this field): the descriptors as extracted. A
    /// deviation from upstream for few map frames (docs/components/d2s.md, "Descriptor noise").
    #[serde(default, skip_serializing_if = "is_zero")]
    pub descriptor_noise: f64,
    /// Decay `beta` of the exponential moving average of the weights that the run returns and
    /// writes as `model.npz` ([`WeightAverage`]); the optimiser keeps training the raw weights.
    /// 0 (upstream, and absent in configs written before this field): the raw weights. A
    /// deviation from upstream against the swing of the held-out error between nearby iterations
    /// (docs/components/d2s.md, "Weight averaging").
    #[serde(default, skip_serializing_if = "is_zero")]
    pub weight_average: f64,
}

/// A value of a [`TrainConfig`] that training refuses: the field, its value and what it must be.
/// The library reports it by field name ([`D2sError::Invalid`]); the command lines report it by
/// the flag that set the field.
#[derive(Clone, Debug, PartialEq)]
pub struct ConfigProblem {
    /// The field of [`TrainConfig`], e.g. `"descriptor_noise"`.
    pub field: &'static str,
    /// Its value, as given.
    pub value: String,
    /// What it must be, e.g. `"a number >= 0"`.
    pub expected: &'static str,
}

impl std::fmt::Display for ConfigProblem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} {} is not {}", self.field, self.value, self.expected)
    }
}

impl TrainConfig {
    /// Checks the values training needs, in field order: at least one iteration and one image
    /// per step, a finite descriptor noise `>= 0`, a weight-average decay of 0 (off) or in
    /// `(0, 1)`, a finite positive learning rate and a hold fraction in `[0, 1)`. Returns the
    /// first value that fails.
    pub fn check(&self) -> Result<(), ConfigProblem> {
        let problem = |field, value: String, expected| ConfigProblem {
            field,
            value,
            expected,
        };
        let wa = self.weight_average;
        if self.iterations == 0 {
            Err(problem("iterations", "0".into(), "at least 1"))
        } else if self.batch_images == 0 {
            Err(problem("batch_images", "0".into(), "at least 1"))
        } else if !(self.descriptor_noise.is_finite() && self.descriptor_noise >= 0.0) {
            let v = self.descriptor_noise.to_string();
            Err(problem("descriptor_noise", v, "a number >= 0"))
        } else if !(wa == 0.0 || (wa > 0.0 && wa < 1.0)) {
            let v = wa.to_string();
            Err(problem("weight_average", v, "0 or a decay in (0, 1)"))
        } else if !(self.lr.is_finite() && self.lr > 0.0) {
            Err(problem("lr", self.lr.to_string(), "a positive number"))
        } else if !(0.0..1.0).contains(&self.lr_hold) {
            let v = self.lr_hold.to_string();
            Err(problem("lr_hold", v, "a fraction in [0, 1)"))
        } else {
            Ok(())
        }
    }
}

/// Whether an optional setting is off (serde's `skip_serializing_if` for fields whose 0 means
/// "as before the field existed").
pub(crate) fn is_zero(v: &f64) -> bool {
    *v == 0.0
}

fn one_image() -> usize {
    1
}

fn is_one_image(b: &usize) -> bool {
    *b == 1
}

/// Initialisation of the regression MLP `mapping.{0,2,4,6,8}` (the GNN keeps torch's).
///
/// torch's default `Conv1d` initialisation (weights of variance `1/(3 fan_in)`, biases uniform in
/// `+-1/sqrt(fan_in)`) shrinks the per-keypoint part of the signal at each ReLU layer while the
/// biases stay: at initialisation the xyz outputs of one room image vary by ~1.3 mm across its
/// keypoints, three orders of magnitude below the ~1 m spread of the labels, and Adam needs many
/// thousands of steps to grow it (docs/components/d2s.md). He initialisation keeps the variance
/// through ReLU layers (~10 cm at initialisation).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, ValueEnum, Serialize, Deserialize)]
pub enum MappingInit {
    /// torch's default (upstream).
    #[default]
    Torch,
    /// He / kaiming-normal for ReLU (`N(0, 2 / fan_in)`, torch `kaiming_normal_(nonlinearity =
    /// "relu")`) weights and zero biases, drawn from `Rng::new(seed).fork(MAPPING_INIT_STREAM)` in
    /// state-dict order.
    HeNormal,
}

/// RNG stream of [`MappingInit::HeNormal`] (independent of the torch-order draws).
pub const MAPPING_INIT_STREAM: u64 = 0x6d61_7070;

/// Initial value of the xyz bias of D2S's last layer.
///
/// D2S regresses world coordinates without normalisation (upstream `models/d2s.py`), and a
/// torch-initialised network outputs points within centimetres of the origin. Adam moves a bias by
/// about `lr` per step, so with lr 5e-4 the output needs thousands of steps to reach a scene that
/// lies metres from its origin (measured on the room: docs/components/d2s.md). ACE and DSAC* add
/// the scene's mean coordinate to the head's output for this reason; [`OutputInit::LabelMean`]
/// does the same at initialisation only, so the architecture, the forward pass and the checkpoint
/// format stay upstream's.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, ValueEnum, Serialize, Deserialize)]
pub enum OutputInit {
    /// torch's default uniform bias (upstream).
    #[default]
    Torch,
    /// `mapping.8.bias[k] = mean of the labelled training points' coordinate k` (k = x, y, z);
    /// the uncertainty bias keeps torch's value.
    LabelMean,
}

impl Preset {
    /// The configuration of this preset (upstream hyper-parameters, preset iteration budget).
    ///
    /// `ci` and `laptop` use the CPU-budget recipe (docs/components/d2s.md): He-initialised
    /// regression MLP ([`MappingInit::HeNormal`]), xyz bias at the label mean
    /// ([`OutputInit::LabelMean`]), the base learning rate held for the first half of the run and
    /// then halved 3 times evenly. `paper` is upstream's configuration exactly.
    pub fn config(self) -> TrainConfig {
        let (iterations, checkpoint_every) = match self {
            Preset::Ci => (300, 100),
            Preset::Laptop => (20_000, 1_000),
            Preset::Paper => (1_000_000, 10_000),
        };
        let short = self != Preset::Paper;
        TrainConfig {
            iterations,
            lr: 5e-4,
            lr_halvings: if short { 3 } else { 7 },
            checkpoint_every,
            seed: 0,
            num_layers: 5,
            num_heads: 4,
            reprojection: ReprojectionConfig::default(),
            adam: AdamConfig {
                lr: 5e-4,
                ..AdamConfig::default()
            },
            output_init: if short {
                OutputInit::LabelMean
            } else {
                OutputInit::Torch
            },
            mapping_init: if short {
                MappingInit::HeNormal
            } else {
                MappingInit::Torch
            },
            lr_hold: if short { 0.5 } else { 0.0 },
            batch_images: 1,
            descriptor_noise: 0.0,
            weight_average: 0.0,
        }
    }
}

/// Loss terms of one step.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct StepLosses {
    pub coord: f64,
    pub reliability: f64,
    pub reprojection: f64,
    pub total: f64,
}

/// What a run reports (written as `report.json`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainReport {
    pub config: TrainConfig,
    pub precision: String,
    pub num_images: usize,
    pub start_iteration: u64,
    pub iterations: u64,
    pub seconds: f64,
    pub iterations_per_second: f64,
    /// Mean loss terms over windows of `window` iterations (in order, this run only).
    pub window: u64,
    pub loss_curve: Vec<StepLosses>,
}

/// Model + optimiser state in memory.
pub struct TrainState<T: Real> {
    pub model: D2s<T>,
    pub adam: Adam<T>,
    /// Iterations completed.
    pub iteration: u64,
}

/// Exponential moving average of the model's weights (Polyak averaging in the form of
/// TensorFlow's `tf.train.ExponentialMovingAverage` with `num_updates`): it starts at the initial
/// weights, `avg_0 = theta_0`, and after step `t` (1-based) takes
/// `avg_t = b_t avg_{t-1} + (1 - b_t) theta_t` with `b_t = min(beta, (1 + t) / (10 + t))`, so the
/// first steps are not held back by the initial weights. Computed element by element in `T`, in
/// parameter order: the same bits for any thread count.
#[derive(Clone, Debug, PartialEq)]
pub struct WeightAverage<T: Real> {
    decay: f64,
    values: Vec<ArrayD<T>>,
}

impl<T: Real> WeightAverage<T> {
    /// The average of a run that starts at `model`'s weights, with decay `beta` in `(0, 1)`.
    pub fn new(model: &D2s<T>, decay: f64) -> Result<Self, D2sError> {
        if !(decay > 0.0 && decay < 1.0) {
            return Err(D2sError::Invalid(format!(
                "the weight-average decay must lie in (0, 1), got {decay}"
            )));
        }
        Ok(WeightAverage {
            decay,
            values: model.params().values().cloned().collect(),
        })
    }

    /// The average that `cfg` asks for, starting at `model`'s weights: `None` when
    /// [`TrainConfig::weight_average`] is 0.
    pub fn for_config(model: &D2s<T>, cfg: &TrainConfig) -> Result<Option<Self>, D2sError> {
        if cfg.weight_average == 0.0 {
            return Ok(None);
        }
        Self::new(model, cfg.weight_average).map(Some)
    }

    /// The decay `b_t` of update `t` (1-based).
    pub fn decay_at(&self, t: u64) -> f64 {
        self.decay.min((1.0 + t as f64) / (10.0 + t as f64))
    }

    /// Folds in the weights after step `t` (1-based).
    pub fn update(&mut self, model: &D2s<T>, t: u64) {
        let b = T::of(self.decay_at(t));
        let a = T::of(1.0 - self.decay_at(t));
        for (avg, theta) in self.values.iter_mut().zip(model.params().values()) {
            ndarray::Zip::from(avg)
                .and(theta)
                .for_each(|m, &x| *m = b * *m + a * x);
        }
    }

    /// The averaged tensors, in [`crate::nn::autograd::ParamStore`] order.
    pub fn values(&self) -> &[ArrayD<T>] {
        &self.values
    }

    /// `model` with the averaged weights in place of its own.
    pub fn apply(&self, model: &D2s<T>) -> NnResult<D2s<T>> {
        let mut out = model.clone();
        for (id, v) in self.values.iter().enumerate() {
            out.params_mut().set(id, v.clone())?;
        }
        Ok(out)
    }
}

/// Mean of the labelled training points (summed in image and keypoint order in f64, so it does
/// not depend on the thread count); `None` when no keypoint is labelled.
pub fn label_mean(set: &TrainingSet) -> Option<[f64; 3]> {
    let mut sum = [0.0f64; 3];
    let mut n = 0usize;
    for img in &set.images {
        for (p, &v) in img.points3d.iter().zip(&img.valid) {
            if v {
                for (acc, x) in sum.iter_mut().zip(p) {
                    *acc += x;
                }
                n += 1;
            }
        }
    }
    (n > 0).then(|| sum.map(|s| s / n as f64))
}

/// The model a run starts from: torch's initialisation from `cfg.seed`
/// ([`D2s::new_random`]), then the regression MLP re-drawn as `cfg.mapping_init` says and the
/// last layer's xyz bias set as `cfg.output_init` says.
pub fn initial_model<T: Real>(
    cfg: &TrainConfig,
    model_config: D2sConfig,
    set: &TrainingSet,
) -> Result<D2s<T>, D2sError> {
    let mut model = D2s::<T>::new_random(model_config, cfg.seed)?;
    if cfg.mapping_init == MappingInit::HeNormal {
        let mut rng = Rng::new(cfg.seed).fork(MAPPING_INIT_STREAM);
        for i in 0..=super::model::MAPPING_HIDDEN.len() {
            for (name, weight) in [
                (format!("mapping.{}.weight", 2 * i), true),
                (format!("mapping.{}.bias", 2 * i), false),
            ] {
                let id = model
                    .params()
                    .id(&name)
                    .ok_or_else(|| D2sError::Invalid(format!("D2s has no parameter {name}")))?;
                let mut p = model.params_mut().value_mut(id);
                if weight {
                    let fan_in: usize = p.shape()[1..].iter().product();
                    let std = (2.0 / fan_in as f64).sqrt();
                    p.iter_mut().for_each(|v| *v = T::of(std * rng.normal()));
                } else {
                    p.fill(T::zero());
                }
            }
        }
    }
    if cfg.output_init == OutputInit::LabelMean {
        let mean = label_mean(set).ok_or_else(|| {
            D2sError::Invalid("output_init label-mean needs at least one labelled keypoint".into())
        })?;
        let name = format!("mapping.{}.bias", 2 * super::model::MAPPING_HIDDEN.len());
        let id = model
            .params()
            .id(&name)
            .ok_or_else(|| D2sError::Invalid(format!("D2s has no parameter {name}")))?;
        let mut b = model.params_mut().value_mut(id);
        for (k, m) in mean.iter().enumerate() {
            b[[k]] = T::of(*m);
        }
    }
    Ok(model)
}

/// The learning rate of iteration `it`: `cfg.lr` for the first `floor(lr_hold T)` iterations,
/// then halved `lr_halvings` times evenly over the remaining ones ([`StepLr::evenly`]); with
/// `lr_hold = 0` this is upstream's schedule exactly.
pub fn lr_at(cfg: &TrainConfig, it: u64) -> f64 {
    let hold = ((cfg.lr_hold.clamp(0.0, 1.0) * cfg.iterations as f64).floor() as u64)
        .min(cfg.iterations.saturating_sub(1));
    if it < hold {
        return cfg.lr;
    }
    StepLr::evenly(cfg.lr, 0.5, cfg.lr_halvings, cfg.iterations - hold).lr(it - hold)
}

/// The images visited at iteration `it` with `batch` images per step: positions
/// `it * batch .. (it + 1) * batch` of the stream [`image_at`] draws (with `batch = 1`, exactly
/// `image_at(seed, n, it)`).
pub fn images_at(seed: u64, num_images: usize, batch: usize, it: u64) -> Vec<usize> {
    let b = batch.max(1) as u64;
    (it * b..(it + 1) * b)
        .map(|s| image_at(seed, num_images, s))
        .collect()
}

/// The image index visited at iteration `it` (see module docs).
pub fn image_at(seed: u64, num_images: usize, it: u64) -> usize {
    let n = num_images as u64;
    let epoch = it / n;
    let mut perm: Vec<usize> = (0..num_images).collect();
    Rng::new(seed).fork(epoch).shuffle(&mut perm);
    perm[(it % n) as usize]
}

/// Descriptors `D x N` of `img` as `T`.
pub fn descriptors_dn<T: Real>(img: &TrainingImage) -> Array2<T> {
    img.descriptors.t().mapv(|v| T::of(v as f64))
}

/// RNG stream of [`TrainConfig::descriptor_noise`] (independent of the image order's draws).
pub const DESCRIPTOR_NOISE_STREAM: u64 = 0x6465_7363;

/// Descriptors `D x N` of `img` as `T` with the training noise of [`TrainConfig::descriptor_noise`]:
/// column i becomes `(d_i + sigma n_i) / ||d_i + sigma n_i||` (in f64, then cast), with `n_i` the
/// next D standard normals of `Rng::new(seed).fork(DESCRIPTOR_NOISE_STREAM).fork(draw)`, where
/// `draw` is the image's position in the stream of visited images (`iteration * batch + b`), so
/// the noise depends neither on the thread count nor on resuming. `sigma = 0` returns
/// [`descriptors_dn`] exactly.
pub fn noisy_descriptors_dn<T: Real>(
    img: &TrainingImage,
    sigma: f64,
    seed: u64,
    draw: u64,
) -> Array2<T> {
    if sigma == 0.0 {
        return descriptors_dn(img);
    }
    let mut rng = Rng::new(seed).fork(DESCRIPTOR_NOISE_STREAM).fork(draw);
    let (n, d) = img.descriptors.dim();
    let mut out = Array2::<T>::zeros((d, n));
    let mut col = vec![0.0f64; d];
    for i in 0..n {
        for (k, c) in col.iter_mut().enumerate() {
            *c = img.descriptors[[i, k]] as f64 + sigma * rng.normal();
        }
        let norm = col.iter().map(|v| v * v).sum::<f64>().sqrt();
        let inv = if norm > 0.0 { 1.0 / norm } else { 0.0 };
        for (k, c) in col.iter().enumerate() {
            out[[k, i]] = T::of(c * inv);
        }
    }
    out
}

/// Labels of `img` as `T`.
pub fn labels_of<T: Real>(img: &TrainingImage) -> Labels<T> {
    let n = img.len();
    Labels {
        points3d: Array2::from_shape_fn((3, n), |(k, i)| T::of(img.points3d[i][k])),
        valid: img.valid.clone(),
    }
}

/// Reprojection target of `img`.
pub fn target_of(img: &TrainingImage) -> ReprojectionTarget {
    ReprojectionTarget {
        keypoints: img.keypoints.clone(),
        intrinsics: [img.camera[0], img.camera[1], img.camera[2], img.camera[3]],
        pose: img.pose,
    }
}

/// One training step: forward, loss (with the reprojection term when active at `it`), backward,
/// Adam update with learning rate `lr`.
pub fn train_step<T: Real>(
    state: &mut TrainState<T>,
    img: &TrainingImage,
    cfg: &TrainConfig,
    lr: f64,
) -> NnResult<StepLosses> {
    let (out, grads) = image_gradients(&state.model, img, cfg, state.iteration)?;
    state.adam.step(state.model.params_mut(), &grads, lr)?;
    state.iteration += 1;
    Ok(out)
}

/// Loss terms and one gradient per parameter (`None`: not reached by the loss), in
/// [`crate::nn::autograd::ParamStore`] order.
pub type LossAndGradients<T> = (StepLosses, Vec<Option<ArrayD<T>>>);

/// One step on a batch of images: [`batch_gradients`], then one Adam update. A batch of one is
/// [`train_step`] exactly.
pub fn train_step_batch<T: Real>(
    state: &mut TrainState<T>,
    imgs: &[&TrainingImage],
    cfg: &TrainConfig,
    lr: f64,
) -> NnResult<StepLosses> {
    if let [one] = imgs {
        return train_step(state, one, cfg, lr);
    }
    let (losses, grads) = batch_gradients(&state.model, imgs, cfg, state.iteration)?;
    state.adam.step(state.model.params_mut(), &grads, lr)?;
    state.iteration += 1;
    Ok(losses)
}

/// Mean loss terms and mean parameter gradients over a batch of images, `(1/B) sum_b g_b` with
/// `g_b` = [`image_gradients`] of image b: the images run in parallel, each on its own tape, and
/// the sum runs in batch order, so the result does not depend on the thread count.
pub fn batch_gradients<T: Real>(
    model: &D2s<T>,
    imgs: &[&TrainingImage],
    cfg: &TrainConfig,
    iteration: u64,
) -> NnResult<LossAndGradients<T>> {
    use rayon::prelude::*;
    if imgs.is_empty() {
        return Err(crate::nn::NnError::Input(
            "a training step needs at least one image".into(),
        ));
    }
    let b0 = iteration * imgs.len() as u64;
    let per_image: Vec<NnResult<LossAndGradients<T>>> = imgs
        .par_iter()
        .enumerate()
        .map(|(b, img)| image_gradients_at(model, img, cfg, iteration, b0 + b as u64))
        .collect();
    let b = imgs.len() as f64;
    let scale = T::of(1.0 / b);
    let mut sum: Vec<Option<ArrayD<T>>> = vec![None; model.params().len()];
    let mut losses = StepLosses::default();
    for r in per_image {
        let (l, g) = r?;
        losses.coord += l.coord;
        losses.reliability += l.reliability;
        losses.reprojection += l.reprojection;
        losses.total += l.total;
        for (acc, gi) in sum.iter_mut().zip(g) {
            match (acc.as_mut(), gi) {
                (Some(a), Some(gi)) => *a += &gi,
                (None, Some(gi)) => *acc = Some(gi),
                (_, None) => {}
            }
        }
    }
    for a in sum.iter_mut().flatten() {
        a.mapv_inplace(|v| v * scale);
    }
    let mean = |v: f64| v / b;
    Ok((
        StepLosses {
            coord: mean(losses.coord),
            reliability: mean(losses.reliability),
            reprojection: mean(losses.reprojection),
            total: mean(losses.total),
        },
        sum,
    ))
}

/// Loss terms and parameter gradients of `model` on one image at iteration `iteration` (the
/// reprojection term active as [`d2s_loss`] says for `iteration / cfg.iterations`).
pub fn image_gradients<T: Real>(
    model: &D2s<T>,
    img: &TrainingImage,
    cfg: &TrainConfig,
    iteration: u64,
) -> NnResult<LossAndGradients<T>> {
    image_gradients_at(model, img, cfg, iteration, iteration)
}

/// [`image_gradients`] for the image at position `draw` of the stream of visited images (its
/// descriptor noise, [`noisy_descriptors_dn`]); a batch of one has `draw = iteration`.
pub fn image_gradients_at<T: Real>(
    model: &D2s<T>,
    img: &TrainingImage,
    cfg: &TrainConfig,
    iteration: u64,
    draw: u64,
) -> NnResult<LossAndGradients<T>> {
    let mut tape = Tape::new();
    let desc = tape
        .constant(noisy_descriptors_dn::<T>(img, cfg.descriptor_noise, cfg.seed, draw).into_dyn());
    let fwd = model.forward(&mut tape, desc)?;
    let labels = labels_of::<T>(img);
    let target = target_of(img);
    let loss = d2s_loss(
        &mut tape,
        &fwd,
        &labels,
        Some((&target, &cfg.reprojection, iteration, cfg.iterations)),
    )?;
    let grads = tape.backward(loss.total)?.params(model.params().len());
    let out = StepLosses {
        coord: tape.scalar(loss.coord)?.to_f64_lossless(),
        reliability: tape.scalar(loss.reliability)?.to_f64_lossless(),
        reprojection: match loss.reprojection {
            Some(v) => tape.scalar(v)?.to_f64_lossless(),
            None => 0.0,
        },
        total: tape.scalar(loss.total)?.to_f64_lossless(),
    };
    Ok((out, grads))
}

const CHECKPOINT: &str = "checkpoint.npz";

/// The key of a training set that a checkpoint records ([`crate::util::fingerprint`] of each
/// image's name, keypoint count and labelled count, in order), so that a resume on other data is
/// refused.
pub fn training_set_key(set: &TrainingSet) -> String {
    let mut s = String::new();
    for im in &set.images {
        s.push_str(&format!(
            "{}\t{}\t{}\n",
            im.name,
            im.keypoints.len(),
            im.num_labelled()
        ));
    }
    crate::util::fingerprint(&s)
}

/// Writes model, Adam moments, the weight average (`average.<name>`, when the run keeps one),
/// iteration, Adam step, seed, the config and the training set's key ([`training_set_key`])
/// atomically.
pub fn save_checkpoint<T: Real>(
    state: &TrainState<T>,
    average: Option<&WeightAverage<T>>,
    cfg: &TrainConfig,
    set_key: &str,
    path: &Path,
) -> Result<(), D2sError> {
    let mut z = Npz::new();
    if let Some(avg) = average {
        for (name, v) in state.model.params().names().iter().zip(avg.values()) {
            z.insert(&format!("average.{name}"), super::model::to_ndarray(v));
        }
    }
    for (id, name) in state.model.params().names().iter().enumerate() {
        z.insert(
            &format!("model.{name}"),
            super::model::to_ndarray(state.model.params().value(id)),
        );
        z.insert(
            &format!("adam_m.{name}"),
            super::model::to_ndarray(&state.adam.m[id]),
        );
        z.insert(
            &format!("adam_v.{name}"),
            super::model::to_ndarray(&state.adam.v[id]),
        );
    }
    z.insert(
        "state",
        NdArray::i64(
            &[3],
            vec![
                state.iteration as i64,
                state.adam.step as i64,
                cfg.seed as i64,
            ],
        ),
    );
    let json = serde_json::to_vec(cfg).map_err(|e| D2sError::Invalid(e.to_string()))?;
    z.insert("config_json", NdArray::u8(&[json.len()], json));
    let key = set_key.as_bytes().to_vec();
    z.insert("training_set_key", NdArray::u8(&[key.len()], key));
    z.write(path)?;
    Ok(())
}

/// Restores a checkpoint written by [`save_checkpoint`] for the same configuration and the same
/// training set (checkpoints written before the set's key was recorded are taken as they are),
/// with its weight average when the configuration keeps one.
pub fn load_checkpoint<T: Real>(
    path: &Path,
    cfg: &TrainConfig,
    set_key: &str,
    model_config: D2sConfig,
) -> Result<(TrainState<T>, Option<WeightAverage<T>>), D2sError> {
    let z = Npz::read(path)?;
    let bad = |msg: String| D2sError::Data {
        path: path.to_path_buf(),
        msg,
    };
    let saved_cfg: TrainConfig = match &z.get("config_json")?.data {
        crate::io::npz::Data::U8(b) => serde_json::from_slice(b).map_err(|e| bad(e.to_string()))?,
        _ => return Err(bad("config_json is not a byte array".into())),
    };
    if saved_cfg != *cfg {
        return Err(bad(format!(
            "checkpoint was written with a different configuration: {saved_cfg:?} vs {cfg:?}"
        )));
    }
    if let Some(saved) = z.arrays.get("training_set_key") {
        let same = matches!(&saved.data, crate::io::npz::Data::U8(b) if b == set_key.as_bytes());
        if !same {
            return Err(bad(
                "checkpoint was written for another training set (other images, or other \
                 keypoints or labels); resume with the data it was trained on, or start afresh"
                    .into(),
            ));
        }
    }
    let st = z
        .get("state")?
        .to_i64_vec()
        .filter(|v| v.len() == 3)
        .ok_or_else(|| bad("state must hold 3 integers".into()))?;
    let mut model = D2s::<T>::new_random(model_config, cfg.seed)?;
    let mut adam = Adam::new(model.params(), cfg.adam);
    let mut average = WeightAverage::for_config(&model, cfg)?;
    let names: Vec<String> = model.params().names().to_vec();
    for (id, name) in names.iter().enumerate() {
        let shape = model.params().value(id).shape().to_vec();
        let get = |key: String| -> Result<ArrayD<T>, D2sError> {
            let a = z.get(&key)?;
            if a.shape != shape {
                return Err(bad(format!(
                    "{key} has shape {:?}, expected {shape:?}",
                    a.shape
                )));
            }
            let v: Vec<T> = a.to_f64_vec().into_iter().map(T::of).collect();
            ArrayD::from_shape_vec(IxDyn(&shape), v).map_err(|e| bad(e.to_string()))
        };
        model.params_mut().set(id, get(format!("model.{name}"))?)?;
        adam.m[id] = get(format!("adam_m.{name}"))?;
        adam.v[id] = get(format!("adam_v.{name}"))?;
        if let Some(avg) = average.as_mut() {
            avg.values[id] = get(format!("average.{name}"))?;
        }
    }
    adam.step = st[1] as u64;
    let state = TrainState {
        model,
        adam,
        iteration: st[0] as u64,
    };
    Ok((state, average))
}

/// The iteration a checkpoint directory's `checkpoint.npz` holds (`None` without a checkpoint).
pub fn checkpoint_iteration(out: &Path) -> Result<Option<u64>, D2sError> {
    let path = out.join(CHECKPOINT);
    if !path.exists() {
        return Ok(None);
    }
    let z = Npz::read(&path)?;
    let st = z
        .get("state")?
        .to_i64_vec()
        .filter(|v| v.len() == 3 && v[0] >= 0)
        .ok_or_else(|| D2sError::Data {
            path: path.clone(),
            msg: "state must hold 3 integers".into(),
        })?;
    Ok(Some(st[0] as u64))
}

/// Trains D2S on `set`, writing `out/checkpoint.npz` every `checkpoint_every` iterations,
/// `out/model.npz` (state dict, upstream names) and `out/report.json` at the end. With `resume`,
/// continues from `out/checkpoint.npz` when it exists; the result is bit-identical to an
/// uninterrupted run.
pub fn train<T: Real>(
    set: &TrainingSet,
    out: &Path,
    cfg: &TrainConfig,
    resume: bool,
) -> Result<(D2s<T>, TrainReport), D2sError> {
    train_until(set, out, cfg, resume, cfg.iterations)
}

/// [`train`], stopping after iteration `stop_at` (<= `cfg.iterations`) with a checkpoint, as an
/// interrupted run would; the schedule still spans `cfg.iterations`. `model.npz` and
/// `report.json` are written for the state reached.
pub fn train_until<T: Real>(
    set: &TrainingSet,
    out: &Path,
    cfg: &TrainConfig,
    resume: bool,
    stop_at: u64,
) -> Result<(D2s<T>, TrainReport), D2sError> {
    let stop_at = stop_at.min(cfg.iterations);
    cfg.check()
        .map_err(|p| D2sError::Invalid(format!("training config: {p}")))?;
    if set.images.is_empty() {
        return Err(D2sError::Invalid(
            "training needs at least one image".into(),
        ));
    }
    let model_config = D2sConfig {
        descriptor_dim: set.descriptor_dim,
        num_layers: cfg.num_layers,
        num_heads: cfg.num_heads,
    };
    let ckpt = out.join(CHECKPOINT);
    let set_key = training_set_key(set);
    let (mut state, mut average) = if resume && ckpt.exists() {
        load_checkpoint::<T>(&ckpt, cfg, &set_key, model_config)?
    } else {
        let model = initial_model::<T>(cfg, model_config, set)?;
        let adam = Adam::new(model.params(), cfg.adam);
        let average = WeightAverage::for_config(&model, cfg)?;
        let state = TrainState {
            model,
            adam,
            iteration: 0,
        };
        (state, average)
    };
    let start = state.iteration;
    let window = (cfg.iterations / 100).max(1);
    let mut curve = Vec::new();
    let mut acc = StepLosses::default();
    let mut acc_n = 0u64;
    let pb = crate::util::progress::bar(cfg.iterations, "d2s train");
    pb.set_position(start);
    let t0 = std::time::Instant::now();
    while state.iteration < stop_at {
        let it = state.iteration;
        let batch: Vec<&TrainingImage> =
            images_at(cfg.seed, set.images.len(), cfg.batch_images, it)
                .into_iter()
                .map(|i| &set.images[i])
                .collect();
        let names = || {
            batch
                .iter()
                .map(|i| i.name.as_str())
                .collect::<Vec<_>>()
                .join(", ")
        };
        let l = train_step_batch(&mut state, &batch, cfg, lr_at(cfg, it)).map_err(|e| match e {
            crate::nn::NnError::Input(msg) => {
                D2sError::Invalid(format!("image {}: {msg}", names()))
            }
            other => D2sError::Nn(other),
        })?;
        if !l.total.is_finite() {
            return Err(D2sError::Invalid(format!(
                "loss became non-finite at iteration {it} (image {})",
                names()
            )));
        }
        if let Some(avg) = average.as_mut() {
            avg.update(&state.model, state.iteration);
        }
        acc.coord += l.coord;
        acc.reliability += l.reliability;
        acc.reprojection += l.reprojection;
        acc.total += l.total;
        acc_n += 1;
        if acc_n == window || state.iteration == stop_at {
            let k = acc_n as f64;
            curve.push(StepLosses {
                coord: acc.coord / k,
                reliability: acc.reliability / k,
                reprojection: acc.reprojection / k,
                total: acc.total / k,
            });
            acc = StepLosses::default();
            acc_n = 0;
        }
        pb.set_position(state.iteration);
        pb.set_message(format!(
            "coord {:.4} rel {:.4} repro {:.4} lr {:.2e}",
            l.coord,
            l.reliability,
            l.reprojection,
            lr_at(cfg, it)
        ));
        if state.iteration % cfg.checkpoint_every.max(1) == 0 || state.iteration == stop_at {
            save_checkpoint(&state, average.as_ref(), cfg, &set_key, &ckpt)?;
        }
    }
    pb.finish_and_clear();
    let seconds = t0.elapsed().as_secs_f64();
    let model = match &average {
        Some(avg) => avg.apply(&state.model)?,
        None => state.model,
    };
    model.to_npz().write(&out.join("model.npz"))?;
    let done = state.iteration.saturating_sub(start);
    let report = TrainReport {
        config: *cfg,
        precision: T::NAME.to_string(),
        num_images: set.images.len(),
        start_iteration: start,
        iterations: state.iteration,
        seconds,
        iterations_per_second: if seconds > 0.0 {
            done as f64 / seconds
        } else {
            0.0
        },
        window,
        loss_curve: curve,
    };
    let json = serde_json::to_vec_pretty(&report).map_err(|e| D2sError::Invalid(e.to_string()))?;
    let rp = out.join("report.json");
    crate::util::atomic::write_atomic(&rp, &json)
        .map_err(|source| D2sError::Io { path: rp, source })?;
    Ok((model, report))
}

/// The attention-head count that a `model.npz` written by [`train`] was trained with, read from
/// the `report.json` that [`train`] writes beside it; `None` without one (a state dict converted
/// from upstream, say: the state dict itself does not record the head count, and a wrong one
/// gives wrong predictions without any error). A `report.json` that is not a training report is
/// an error naming it.
pub fn recorded_heads(model: &Path) -> Result<Option<usize>, D2sError> {
    let report = model
        .parent()
        .unwrap_or_else(|| Path::new("."))
        .join("report.json");
    let text = match std::fs::read_to_string(&report) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(source) => {
            return Err(D2sError::Io {
                path: report,
                source,
            })
        }
    };
    let parsed: TrainReport = serde_json::from_str(&text).map_err(|e| D2sError::Data {
        path: report.clone(),
        msg: format!("not a D2S training report ({e}); move it away or pass --heads"),
    })?;
    Ok(Some(parsed.config.num_heads))
}

/// Median Euclidean error (world units) of the predicted coordinates over the labelled keypoints
/// of `set` (NaN when nothing is labelled).
pub fn median_coordinate_error<T: Real>(model: &D2s<T>, set: &TrainingSet) -> NnResult<f64> {
    let mut errs = Vec::new();
    for img in &set.images {
        let pred = model.predict(&descriptors_dn::<T>(img))?;
        for (i, p) in img.points3d.iter().enumerate() {
            if img.valid[i] {
                let e: f64 = (0..3)
                    .map(|k| (pred.xyz[[k, i]].to_f64_lossless() - p[k]).powi(2))
                    .sum::<f64>()
                    .sqrt();
                errs.push(e);
            }
        }
    }
    if errs.is_empty() {
        return Ok(f64::NAN);
    }
    errs.sort_by(|a, b| a.total_cmp(b));
    Ok(errs[errs.len() / 2])
}
