//! Evaluation during training: held-out PSNR, the logged training curve and the run's report.

use super::views::TrainingView;
use crate::nerf::model::NerfModel;
use crate::nerf::NerfError;
use crate::Real;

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
        sum += crate::nerf::eval::psnr(&r.rgb, &v.image, None)?;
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
