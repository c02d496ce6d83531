//! Schedules: the learning rate `lr(t) = lr0 (lr1 / lr0)^(t / T)` (nerfstudio's
//! `ExponentialDecayScheduler` without warm-up), its fraction under a time budget, and the
//! occupancy grid's density threshold.

use super::options::TrainOptions;
use crate::nerf::sampler::SceneBox;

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
