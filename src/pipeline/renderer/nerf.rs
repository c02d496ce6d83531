//! The NeRF as a [`ViewRenderer`]: trains [`crate::nerf`]'s hash-grid field on the training frames
//! (resized to the NeRF's own resolution) in the `renderer` stage folder, resuming an interrupted
//! training from its checkpoint, and scores it by PSNR on held-out test frames.

use super::{RenderedView, ViewRenderer};
use crate::dataset::Dataset;
use crate::geometry::camera::Camera;
use crate::geometry::pose::CamFromWorld;
use crate::nerf::model::NerfModel;
use crate::pipeline::error::Result;
use crate::pipeline::frames::{load_frame, resize_depth, resize_rgb, Frames};
use crate::pipeline::options::PipelineOptions;
use crate::pipeline::stage::Stage;
use crate::util::progress;
use std::time::Instant;

/// The NeRF as a [`ViewRenderer`].
pub struct NerfRenderer(pub NerfModel<f32>);

impl ViewRenderer for NerfRenderer {
    fn render(&self, camera: &Camera, pose: &CamFromWorld<f64>) -> Result<RenderedView> {
        let r = self.0.render(camera, pose)?;
        Ok(RenderedView {
            color: r.image,
            depth: r.depth,
        })
    }
    fn name(&self) -> &'static str {
        "nerf"
    }
}

/// Trains the NeRF of the run into `stage` unless its marker matches, then loads it. The marker
/// records the held-out PSNR and the trainer's report.
pub(super) fn train_or_load(
    o: &PipelineOptions,
    stage: &Stage,
    frames: &Frames,
) -> Result<NerfRenderer> {
    if stage.finished().is_none() {
        let t = Instant::now();
        // an interrupted training of the same stage continues from its checkpoint
        let resume = stage.begin_or_resume()?;
        let (nw, nh) = (o.nerf_width, o.nerf_height);
        let views: Vec<crate::nerf::train::TrainingView> = frames
            .train
            .iter()
            .map(|f| crate::nerf::train::TrainingView {
                image: resize_rgb(&f.image, nw, nh),
                depth: f
                    .depth
                    .as_ref()
                    .map(|d| resize_depth(d, nw, nh).into_metres()),
                camera: f.camera.scaled(nw, nh),
                pose: f.pose,
            })
            .collect();
        let preset: crate::nerf::train::Preset = o.nerf_preset.parse()?;
        let mut topts = crate::nerf::train::TrainOptions::preset(preset);
        topts.iterations = o.nerf_iterations;
        topts.seed = o.seed;
        topts.depth_weight = o.nerf_depth_weight;
        // real Kinect frames: the defaults `nerf train` takes for them
        if crate::pipeline::options::is_real_data(&o.source) {
            topts.apply_real_data_defaults();
        }
        topts.checkpoint = Some(stage.dir.clone());
        topts.resume = resume;
        topts.progress = !progress::is_quiet();
        progress::status(&format!(
            "stage renderer: training the NeRF on {} views at {nw}x{nh}",
            views.len()
        ));
        let (model, rep) = crate::nerf::train::train_with_report::<f32>(&views, &topts)?;
        model.save(&stage.dir)?;
        let psnr = heldout_psnr(&model, &frames.dataset, &frames.test_idx, o.width, o.height)?;
        stage.finish(
            t.elapsed().as_secs_f64(),
            serde_json::json!({"renderer": "nerf", "iterations": o.nerf_iterations, "heldout_psnr_db": psnr, "train": rep}),
        )?;
    }
    Ok(NerfRenderer(NerfModel::<f32>::load(&stage.dir)?))
}

/// Mean PSNR ([`crate::nerf::eval::psnr`]: the float render against the frame) of the NeRF on up
/// to 5 held-out test frames at the working resolution.
fn heldout_psnr(
    model: &NerfModel<f32>,
    ds: &Dataset,
    test_idx: &[usize],
    w: usize,
    h: usize,
) -> Result<Option<f64>> {
    let pick: Vec<usize> = test_idx
        .iter()
        .copied()
        .step_by((test_idx.len() / 5).max(1))
        .take(5)
        .collect();
    let mut sum = 0.0;
    for &i in &pick {
        let f = load_frame(ds, i, w, h, false)?;
        let r = model.render(&f.camera, &f.pose)?;
        sum += crate::nerf::eval::psnr(&r.rgb, &f.image, None)?;
    }
    Ok((!pick.is_empty()).then(|| sum / pick.len() as f64))
}
