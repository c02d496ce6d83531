//! Stage `augment_real`: DSAC*-style augmented copies of the real training images
//! ([`crate::d2s::augment`]: scale, roll, brightness and contrast; ais-lab/d2s
//! `cfgs/7scenes.yaml` `train.augmentation.dsacstar`). Each copy keeps the labels of the keypoints
//! that stay inside the warped image and is described again on it. Both D2S models train on the
//! same copies, so they differ only in the synthetic views.

use super::error::Result;
use super::features::Features;
use super::frames::Frames;
use super::options::PipelineOptions;
use super::real_labels::RealLabels;
use super::report::StageReport;
use super::stage::Stage;
use crate::d2s::augment::augment_all;
use crate::d2s::data::{TrainingImage, TrainingSet};
use crate::util::progress;
use std::path::Path;
use std::time::Instant;

/// What the `augment_real` stage hands on.
pub struct AugmentedReal {
    /// `copies` per real training image, image by image (empty when augmentation is off).
    pub images: Vec<TrainingImage>,
    pub report: StageReport,
}

/// Runs the `augment_real` stage.
pub fn run(
    o: &PipelineOptions,
    out: &Path,
    frames: &Frames,
    real: &RealLabels,
    features: &Features,
) -> Result<AugmentedReal> {
    let key = format!(
        "{} {} {}",
        serde_json::to_value(o.augment)?,
        o.seed,
        real.report.fingerprint
    );
    let stage = Stage::new(out, "augment_real", &key);
    let images = if let Some(m) = stage.finished() {
        if m.summary.get("images").and_then(|v| v.as_u64()) == Some(0) {
            Vec::new()
        } else {
            TrainingSet::read(&stage.dir)?.images
        }
    } else {
        let t = Instant::now();
        stage.begin()?;
        let samples: Vec<_> = real
            .set
            .images
            .iter()
            .zip(&frames.train)
            .map(|(s, f)| (s, &f.image))
            .collect();
        let pb = progress::bar(
            (samples.len() * o.augment.copies) as u64,
            "augmented copies",
        );
        let images = augment_all(
            &samples,
            features.extractor.as_ref(),
            &o.augment,
            o.seed,
            || pb.inc(1),
        )?;
        pb.finish_and_clear();
        if !images.is_empty() {
            TrainingSet::new(images.clone())?.write(&stage.dir)?;
        }
        let labelled: usize = images.iter().map(|i| i.num_labelled()).sum();
        let kp: usize = images.iter().map(|i| i.len()).sum();
        stage.finish(
            t.elapsed().as_secs_f64(),
            serde_json::json!({"images": images.len(), "copies_per_image": o.augment.copies, "keypoints": kp, "labelled_keypoints": labelled}),
        )?;
        images
    };
    Ok(AugmentedReal {
        images,
        report: StageReport::from_marker(&stage)?,
    })
}
