//! The whole run: the stages of paper Fig. 2 in order, each in its own module, each resumable
//! through [`super::stage::Stage`]. What each stage writes is documented in docs/OUTPUTS.md.

use super::d2s::Which;
use super::error::{Context, Result};
use super::features::load_features;
use super::options::PipelineOptions;
use super::report::{self, RunReport};
use super::synthetic::SyntheticInput;
use super::{augment, d2s, frames, localize, poses, real_labels, renderer, synthetic};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Runs the whole pipeline into `out`, reusing finished stages unless `force`. Returns the report
/// (also written as `out/report.json` and `out/report.md`).
pub fn run_pipeline(o: &PipelineOptions, out: &Path, force: bool) -> Result<RunReport> {
    let t_all = Instant::now();
    prepare_run_dir(o, out, force)?;
    let frames = frames::run(o, out)?;
    let features = load_features(&o.features, o.max_keypoints)?;
    let real = real_labels::run(o, out, &frames, &features)?;
    let augmented = augment::run(o, out, &frames, &real, &features)?;
    let renderer = renderer::run(o, out, &frames)?;
    let poses = poses::run(o, out, &frames)?;
    let synthetic = synthetic::run(
        o,
        out,
        &SyntheticInput {
            frames: &frames,
            real: &real,
            renderer: &renderer,
            poses: &poses,
            features: &features,
        },
    )?;
    let test = if o.d2s_eval_every > 0 {
        Some(localize::TestSet::load(o, &frames, &features)?)
    } else {
        None
    };
    let models = [Which::Baseline, Which::Synthesis]
        .into_iter()
        .map(|which| d2s::run(o, out, which, &real, &augmented, &synthetic, test.as_ref()))
        .collect::<Result<Vec<_>>>()?;
    let mut stages = vec![
        frames.report.clone(),
        real.report.clone(),
        augmented.report.clone(),
        renderer.report.clone(),
        poses.report.clone(),
        synthetic.report.clone(),
    ];
    stages.extend(models.iter().map(|m| m.report.clone()));
    let loc = localize::run(o, out, &frames, &features, &real, &models, &stages)?;
    stages.push(loc.report);
    let rep = RunReport::assemble(o, stages, loc.results, t_all.elapsed().as_secs_f64());
    let train_poses: Vec<_> = frames.train.iter().map(|f| f.pose).collect();
    report::write_all(out, &rep, &train_poses, &poses.synth)?;
    Ok(rep)
}

/// Creates `out`, drops every stage marker when `force` (so each stage is redone) and writes
/// `options.json`.
fn prepare_run_dir(o: &PipelineOptions, out: &Path, force: bool) -> Result<()> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    if force {
        for entry in std::fs::read_dir(out)? {
            let p = entry?.path();
            if p.join("stage.json").exists() {
                std::fs::remove_file(p.join("stage.json"))?;
            }
        }
    }
    crate::report::write_json(&out.join("options.json"), o)?;
    Ok(())
}

/// The output directory default of `descsynth demo`.
pub fn default_demo_dir() -> PathBuf {
    PathBuf::from("descsynth-demo")
}
