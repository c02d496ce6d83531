//! Stages `d2s_baseline` and `d2s_synthesis` (paper Fig. 2 e, III-E): D2S trained on the real
//! training set only and on the real + kept synthetic sets, with the same recipe
//! ([`d2s_config`]: schedule, iterations, seed) so that the two differ only in their data.

use super::augment::AugmentedReal;
use super::error::Result;
use super::localize::TestSet;
use super::options::PipelineOptions;
use super::real_labels::RealLabels;
use super::report::StageReport;
use super::stage::Stage;
use super::synthetic::SyntheticViews;
use crate::d2s::data::{TrainingImage, TrainingSet};
use crate::d2s::train::TrainConfig;
use crate::pnp::metrics::MedianErrors;
use crate::util::progress;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Which of the two models.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Which {
    /// Real training frames only.
    Baseline,
    /// Real + synthetic (the paper's method).
    Synthesis,
}

impl Which {
    /// The name in stage folders and reports.
    pub fn name(self) -> &'static str {
        match self {
            Which::Baseline => "baseline",
            Which::Synthesis => "synthesis",
        }
    }
}

/// A trained model.
pub struct TrainedModel {
    pub which: Which,
    /// `model.npz` in the stage folder.
    pub path: PathBuf,
    pub report: StageReport,
}

/// The D2S training recipe of a run, the same for both models: the run's D2S preset of
/// [`crate::d2s::train::Preset`] (initialisation and learning-rate schedule) with the run's
/// iterations, learning rate (and its number of halvings when set), layers, heads and seed, a
/// checkpoint every fifth of the run.
pub fn d2s_config(o: &PipelineOptions) -> TrainConfig {
    let mut cfg = o.d2s_preset.config();
    cfg.iterations = o.d2s_iterations;
    cfg.lr = o.d2s_lr;
    cfg.adam.lr = o.d2s_lr;
    cfg.batch_images = o.d2s_batch;
    cfg.descriptor_noise = o.d2s_descriptor_noise;
    cfg.weight_average = o.d2s_weight_average;
    if let Some(h) = o.d2s_lr_halvings {
        cfg.lr_halvings = h;
    }
    cfg.num_layers = o.d2s_layers;
    cfg.num_heads = o.d2s_heads;
    cfg.seed = o.seed;
    cfg.checkpoint_every = (o.d2s_iterations / 5).max(1);
    cfg
}

/// Runs the stage `d2s_<which>` (resuming an interrupted training from its checkpoint). The
/// held-out curve (`--d2s-eval-every`) is not part of the stage's key, since the model does not
/// depend on it: a stage finished without a curve is reused as is (`--force` redoes it).
pub fn run(
    o: &PipelineOptions,
    out: &Path,
    which: Which,
    real: &RealLabels,
    augmented: &AugmentedReal,
    synthetic: &SyntheticViews,
    test: Option<&TestSet>,
) -> Result<TrainedModel> {
    let cfg = d2s_config(o);
    let mut images: Vec<TrainingImage> =
        [real.set.images.clone(), augmented.images.clone()].concat();
    if which == Which::Synthesis {
        images.extend(synthetic.images.iter().cloned());
    }
    let stage = Stage::new(
        out,
        &format!("d2s_{}", which.name()),
        &format!(
            "{} {}{}{}",
            serde_json::to_value(cfg)?,
            real.report.fingerprint,
            // the baseline does not see the synthetic views: another renderer, eta or pose
            // synthesis reuses it
            match which {
                Which::Baseline => String::new(),
                Which::Synthesis => format!(" {}", synthetic.report.fingerprint),
            },
            // absent when off, so that runs without augmentation keep their fingerprints
            if augmented.images.is_empty() {
                String::new()
            } else {
                format!(" {}", augmented.report.fingerprint)
            }
        ),
    );
    if stage.finished().is_none() {
        let t = Instant::now();
        let resume = stage.begin_or_resume()?;
        progress::status(&format!(
            "stage d2s_{}: training on {} images",
            which.name(),
            images.len()
        ));
        let set = TrainingSet::new(images)?;
        let (rep, curve) = match test {
            Some(test) if o.d2s_eval_every > 0 => {
                train_with_heldout(o, &stage.dir, &cfg, &set, resume, test)?
            }
            _ => (
                crate::d2s::train::train::<f32>(&set, &stage.dir, &cfg, resume)?.1,
                Vec::new(),
            ),
        };
        stage.finish(
            t.elapsed().as_secs_f64(),
            serde_json::json!({"images": set.images.len(), "iterations": rep.iterations, "iterations_per_second": rep.iterations_per_second, "heldout_curve": curve}),
        )?;
    }
    Ok(TrainedModel {
        which,
        path: stage.dir.join("model.npz"),
        report: StageReport::from_marker(&stage)?,
    })
}

/// One point of a held-out curve: after `iteration` iterations, the mean training loss of the
/// last logging window and the median test-frame errors (`None`: more than half failed).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct HeldoutPoint {
    pub iteration: u64,
    pub loss: f64,
    pub coord_loss: f64,
    #[serde(flatten)]
    pub median: MedianErrors,
    pub failed: usize,
    /// The scene-coordinate errors at the test frames' depth-labelled keypoints
    /// ([`TestSet::coordinate_errors`]; absent in curves written before it).
    #[serde(default)]
    pub coordinates: Option<super::localize::CoordinateErrors>,
}

/// The held-out curve file of a D2S stage, rewritten atomically after each point.
pub const HELDOUT_FILE: &str = "heldout_curve.json";

/// Trains in segments of `o.d2s_eval_every` iterations (the schedule spans the whole run, so the
/// model is bit-identical to one trained without stops) and localises the test frames after each;
/// the points are for the report's loss and error curves, never for choosing a model. An
/// interrupted stage resumes from its checkpoint and keeps the points already written.
fn train_with_heldout(
    o: &PipelineOptions,
    dir: &Path,
    cfg: &TrainConfig,
    set: &TrainingSet,
    resume: bool,
    test: &TestSet,
) -> Result<(crate::d2s::train::TrainReport, Vec<HeldoutPoint>)> {
    let path = dir.join(HELDOUT_FILE);
    let mut curve: Vec<HeldoutPoint> = if resume && path.exists() {
        let text = std::fs::read_to_string(&path)?;
        serde_json::from_str(&text)?
    } else {
        Vec::new()
    };
    // segments end on the loss-logging windows (`iterations / 100`), so that the segments' loss
    // curves join into the curve of one run
    let window = (cfg.iterations / 100).max(1);
    let every = o.d2s_eval_every.div_ceil(window) * window;
    let mut ends: Vec<u64> = (1..)
        .map(|k| k * every)
        .take_while(|&e| e < cfg.iterations)
        .collect();
    ends.push(cfg.iterations);
    // a checkpoint beyond the first missing point (a finished or forced stage trained without
    // the curve) cannot give the points before it: train again from the start
    let first_missing = ends
        .iter()
        .copied()
        .find(|e| !curve.iter().any(|p| p.iteration == *e));
    let mut resume = resume;
    if let (true, Some(first), Some(at)) = (
        resume,
        first_missing,
        crate::d2s::train::checkpoint_iteration(dir)?,
    ) {
        if at > first {
            resume = false;
            curve.retain(|p| p.iteration < first);
        }
    }
    let mut last: Option<crate::d2s::train::TrainReport> = None;
    for end in ends {
        if curve.iter().any(|p| p.iteration == end) {
            continue;
        }
        let (model, rep) = crate::d2s::train::train_until::<f32>(set, dir, cfg, resume, end)?;
        resume = true;
        let (median, failed) = test.median_errors(&model, o);
        let coordinates = test.coordinate_errors(&model)?;
        let tail = rep.loss_curve.last().copied().unwrap_or_default();
        curve.push(HeldoutPoint {
            iteration: rep.iterations,
            loss: tail.total,
            coord_loss: tail.coord,
            median,
            failed,
            coordinates,
        });
        crate::report::write_json(&path, &curve)?;
        last = Some(match last {
            None => rep,
            Some(mut m) => {
                m.loss_curve.extend(rep.loss_curve);
                m.seconds += rep.seconds;
                let done = rep.iterations.saturating_sub(m.start_iteration);
                m.iterations = rep.iterations;
                m.iterations_per_second = if m.seconds > 0.0 {
                    done as f64 / m.seconds
                } else {
                    0.0
                };
                m
            }
        });
    }
    // one report for the whole run (each segment wrote its own)
    if let Some(m) = &last {
        crate::report::write_json(&dir.join("report.json"), m)?;
    }
    let rep = match last {
        Some(r) => r,
        // every point was written before an interruption: the final model is on disk
        None => crate::d2s::train::train_until::<f32>(set, dir, cfg, true, cfg.iterations)?.1,
    };
    Ok((rep, curve))
}
