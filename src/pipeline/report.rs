//! The run report: `report.json` (schema in docs/OUTPUTS.md), `report.md` (the paper's Tables I-III
//! shape) and the figures (camera positions, rendered views with matches, match-count box plot,
//! cumulative error curves).

use super::error::{Context, Result};
use super::localize::{
    CoordinateErrors, QueryRecord, COORDINATES_FILE, MIN_RELIABLE, QUERIES_FILE,
};
use super::options::PipelineOptions;
use super::stage::Stage;
use crate::geometry::pose::CamFromWorld;
use crate::geometry::synthesis::SynthPose;
use crate::pnp::metrics::{summarize, MedianErrors, QueryError};
use crate::report::canvas::Color;
use crate::report::csv::CsvTable;
use crate::report::panel::Panel;
use crate::report::plot::{cumulative_curve, BoxPlot, LinePlot, ScatterPlot};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Accuracy of 3D labels against exact geometry (the synthetic room), in cm.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct LabelAccuracy {
    pub count: usize,
    pub median_cm: Option<f64>,
    pub p90_cm: Option<f64>,
    pub within_5cm: Option<f64>,
}

impl LabelAccuracy {
    /// Summary of label errors in cm.
    pub fn of(errors_cm: &[f64]) -> LabelAccuracy {
        let mut e: Vec<f64> = errors_cm
            .iter()
            .copied()
            .filter(|v| v.is_finite())
            .collect();
        e.sort_by(f64::total_cmp);
        let q = |p: f64| (!e.is_empty()).then(|| e[((e.len() - 1) as f64 * p).round() as usize]);
        LabelAccuracy {
            count: e.len(),
            median_cm: q(0.5),
            p90_cm: q(0.9),
            within_5cm: (!e.is_empty())
                .then(|| e.iter().filter(|&&v| v <= 5.0).count() as f64 / e.len() as f64),
        }
    }
}

/// One stage in the report.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct StageReport {
    pub stage: String,
    pub fingerprint: String,
    pub seconds: f64,
    pub summary: serde_json::Value,
}

impl StageReport {
    /// The report entry of a finished stage.
    pub fn from_marker(s: &Stage) -> Result<StageReport> {
        let m = s
            .finished()
            .with_context(|| format!("stage {} did not finish", s.name))?;
        Ok(StageReport {
            stage: m.stage,
            fingerprint: m.fingerprint,
            seconds: m.seconds,
            summary: m.summary,
        })
    }
}

/// The localisation result of one model.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct ModelResult {
    pub model: String,
    pub num_queries: usize,
    pub num_failed: usize,
    #[serde(flatten)]
    pub median: MedianErrors,
    pub within_5cm_5deg: f64,
    /// Queries where fewer than [`MIN_RELIABLE`] keypoints reached the reliability threshold.
    pub few_reliable: Vec<String>,
    /// Queries localised from the [`MIN_RELIABLE`] most reliable keypoints instead (the optional
    /// fallback).
    pub reliability_fallback: Vec<String>,
    /// Per-frame errors (CSV, relative to the run folder).
    pub per_frame: String,
    /// The model's scene-coordinate errors at the test frames' depth-labelled keypoints (`None`
    /// for the structure-based reference, without depth, or in results written before it).
    #[serde(default)]
    pub coordinates: Option<CoordinateErrors>,
    #[serde(skip)]
    pub center_cm: Vec<f64>,
    #[serde(skip)]
    pub rotation_deg: Vec<f64>,
}

/// Reads `path` as typed JSON; a missing or malformed file is an error naming it.
fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))
}

impl ModelResult {
    /// The result of `model` from the per-query records the `localize` stage wrote
    /// (`queries.json`, read as typed JSON: a malformed file is an error). A query that was not
    /// localised counts as failed, with infinite errors in the cumulative curves.
    pub fn read(dir: &Path, model: &str) -> Result<ModelResult> {
        let records: Vec<QueryRecord> = read_json(&dir.join(QUERIES_FILE))?;
        let mut r = ModelResult::of(model, &records);
        let coordinates = dir.join(COORDINATES_FILE);
        if coordinates.exists() {
            r.coordinates = read_json(&coordinates)?;
        }
        Ok(r)
    }

    /// The result of `model` from its per-query records.
    pub fn of(model: &str, records: &[QueryRecord]) -> ModelResult {
        let errors: Vec<QueryError> = records
            .iter()
            .map(|r| match (r.center_cm, r.rotation_deg) {
                (Some(c), Some(rot)) => QueryError {
                    name: r.name.clone(),
                    center_cm: c,
                    rotation_deg: rot,
                    inliers: r.inliers,
                    time_ms: r.time_ms,
                },
                _ => QueryError::failed(&r.name),
            })
            .collect();
        let s = summarize(&errors);
        ModelResult {
            model: model.to_string(),
            num_queries: s.num_queries,
            num_failed: s.num_failed,
            median: s.median,
            within_5cm_5deg: s.within_5cm_5deg,
            few_reliable: records
                .iter()
                .filter(|r| r.reliable.is_some_and(|n| n < MIN_RELIABLE))
                .map(|r| r.name.clone())
                .collect(),
            reliability_fallback: records
                .iter()
                .filter(|r| r.fallback)
                .map(|r| r.name.clone())
                .collect(),
            per_frame: format!("localize/{model}/errors.csv"),
            coordinates: None,
            center_cm: errors.iter().map(|e| e.center_cm).collect(),
            rotation_deg: errors.iter().map(|e| e.rotation_deg).collect(),
        }
    }
}

/// Everything `report.json` holds.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct RunReport {
    pub format: String,
    pub options: PipelineOptions,
    pub seconds: f64,
    pub stages: Vec<StageReport>,
    pub counts: Counts,
    pub baseline: Option<ModelResult>,
    pub synthesis: Option<ModelResult>,
    /// The structure-based reference (`--structure-reference`), when it ran.
    #[serde(default)]
    pub structure: Option<ModelResult>,
    /// How the two D2S models were trained: the same recipe and the same number of iterations.
    pub d2s_budget: String,
    /// What a reader must not miss: a synthetic stage that added nothing (the synthesis model
    /// then saw exactly the baseline's data), dropped views, unequal training budgets. Also in
    /// report.md and printed by the command line.
    pub warnings: Vec<String>,
}

/// The counts of the paper's Table I.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq, Default)]
pub struct Counts {
    pub training_frames: u64,
    pub test_frames: u64,
    pub synthesised_poses: u64,
    pub kept_views: u64,
    pub real_labelled_keypoints: u64,
    pub synthetic_labelled_keypoints: u64,
    /// Synthetic views dropped after a renderer, extractor or matcher error.
    pub dropped_views: u64,
}

impl RunReport {
    /// Puts the stage summaries and model results together.
    pub fn assemble(
        o: &PipelineOptions,
        stages: Vec<StageReport>,
        results: Vec<ModelResult>,
        seconds: f64,
    ) -> RunReport {
        let get = |stage: &str, key: &str| {
            stages
                .iter()
                .find(|s| s.stage == stage)
                .and_then(|s| s.summary[key].as_u64())
                .unwrap_or(0)
        };
        let counts = Counts {
            training_frames: get("frames", "training_frames"),
            test_frames: get("frames", "test_frames"),
            synthesised_poses: get("poses", "synthesised_poses"),
            kept_views: get("synthetic", "kept_views"),
            real_labelled_keypoints: get("labels_real", "labelled_keypoints"),
            synthetic_labelled_keypoints: get("synthetic", "labelled_keypoints"),
            dropped_views: get("synthetic", "dropped_views"),
        };
        let find = |m: &str| results.iter().find(|r| r.model == m).cloned();
        let mut warnings = Vec::new();
        if counts.kept_views == 0 || counts.synthetic_labelled_keypoints == 0 {
            let matches: Vec<f64> = stages
                .iter()
                .find(|s| s.stage == "synthetic")
                .and_then(|s| s.summary["match_counts"].as_array().cloned())
                .unwrap_or_default()
                .iter()
                .filter_map(|v| v.as_f64())
                .collect();
            let best = matches.iter().copied().fold(0.0, f64::max);
            warnings.push(format!(
                "the synthetic stage added nothing: {} of {} synthesised views kept, {} synthetic \
                 labelled keypoints (eta {}, the best view had {best} matches with a reference). The \
                 synthesis model was trained on exactly the baseline's data, so its figure says \
                 nothing about descriptor synthesis. To change: lower --eta below the views' match \
                 counts (match_counts.png), synthesise closer to the training poses (--k, --n), keep \
                 more keypoints (--max-keypoints) or render better views (--renderer nerf, more \
                 --nerf-iterations).",
                counts.kept_views,
                counts.synthesised_poses,
                counts.synthetic_labelled_keypoints,
                o.eta
            ));
        }
        if counts.dropped_views > 0 {
            warnings.push(format!(
                "{} synthetic views were dropped after a renderer, extractor or matcher error \
                 (reasons in the synthetic stage's `dropped`)",
                counts.dropped_views
            ));
        }
        let iterations: Vec<Option<u64>> = ["d2s_baseline", "d2s_synthesis"]
            .iter()
            .map(|n| {
                stages
                    .iter()
                    .find(|s| s.stage == *n)
                    .and_then(|s| s.summary["iterations"].as_u64())
            })
            .collect();
        let d2s_budget = format!(
            "both models: the same D2S recipe ({:?} preset initialisation and schedule{}, lr {}, {} \
             layers, {} heads, {} image(s) per step{}{}, seed {}) and the same number of iterations ({})",
            o.d2s_preset,
            o.d2s_lr_halvings
                .map(|h| format!(" with {h} learning-rate halvings"))
                .unwrap_or_default(),
            o.d2s_lr,
            o.d2s_layers,
            o.d2s_heads,
            o.d2s_batch,
            if o.d2s_descriptor_noise > 0.0 {
                format!(", descriptor noise {}", o.d2s_descriptor_noise)
            } else {
                String::new()
            },
            if o.d2s_weight_average > 0.0 {
                format!(", weight average {}", o.d2s_weight_average)
            } else {
                String::new()
            },
            o.seed,
            o.d2s_iterations
        );
        if iterations.iter().any(|i| *i != Some(o.d2s_iterations)) {
            warnings.push(format!(
                "the D2S models did not train for the same {} iterations: baseline {:?}, synthesis {:?}",
                o.d2s_iterations, iterations[0], iterations[1]
            ));
        }
        RunReport {
            format: "descsynth-run-report/1".into(),
            options: o.clone(),
            seconds,
            stages,
            counts,
            baseline: find("baseline"),
            synthesis: find("synthesis"),
            structure: find(crate::pipeline::localize::STRUCTURE),
            d2s_budget,
            warnings,
        }
    }

    /// The stage summary of `stage`.
    pub fn stage(&self, stage: &str) -> Option<&StageReport> {
        self.stages.iter().find(|s| s.stage == stage)
    }

    /// The baseline vs synthesis table as text.
    pub fn table(&self) -> String {
        let f = |v: Option<f64>| v.map(|x| format!("{x:.2}")).unwrap_or_else(|| "-".into());
        let mut s = String::from("| model | median centre error (cm) | median rotation error (deg) | within 5 cm / 5 deg | failed | scene coordinates: median error (cm), within 10 cm |\n|---|---|---|---|---|---|\n");
        for r in [&self.baseline, &self.synthesis, &self.structure]
            .into_iter()
            .flatten()
        {
            s += &format!(
                "| {} | {} | {} | {:.1}% | {}/{} | {} |\n",
                r.model,
                f(r.median.center_cm),
                f(r.median.rotation_deg),
                100.0 * r.within_5cm_5deg,
                r.num_failed,
                r.num_queries,
                r.coordinates
                    .map(|c| format!("{:.1}, {:.1}%", c.median_cm, 100.0 * c.within_10cm))
                    .unwrap_or_else(|| "-".into())
            );
        }
        s
    }
}

fn top_view_axes(poses: &[CamFromWorld<f64>]) -> (usize, usize) {
    let c: Vec<_> = poses.iter().map(|p| p.center()).collect();
    let spread = |a: usize| {
        let lo = c.iter().map(|v| v[a]).fold(f64::INFINITY, f64::min);
        let hi = c.iter().map(|v| v[a]).fold(f64::NEG_INFINITY, f64::max);
        hi - lo
    };
    let mut axes = [0usize, 1, 2];
    axes.sort_by(|&a, &b| spread(b).total_cmp(&spread(a)));
    (axes[0].min(axes[1]), axes[0].max(axes[1]))
}

/// Writes report.json, report.md and the figures into `out`.
pub fn write_all(
    out: &Path,
    rep: &RunReport,
    train: &[CamFromWorld<f64>],
    synth: &[SynthPose<f64>],
) -> Result<()> {
    crate::report::write_json(&out.join("report.json"), rep)?;
    // Fig. 3: training vs synthesised camera positions (top view over the two widest axes)
    let (a, b) = top_view_axes(train);
    let axis = ["x", "y", "z"];
    let tp: Vec<(f64, f64)> = train
        .iter()
        .map(|p| (p.center()[a], p.center()[b]))
        .collect();
    let sp: Vec<(f64, f64)> = synth
        .iter()
        .map(|s| (s.pose.center()[a], s.pose.center()[b]))
        .collect();
    ScatterPlot::new("Camera positions: training vs synthesised")
        .series("synthesised", &sp)
        .series("training", &tp)
        .equal_aspect(true)
        .x_label(&format!("{} (m)", axis[a]))
        .y_label(&format!("{} (m)", axis[b]))
        .save_png(&out.join("camera_positions.png"))?;
    // Fig. 6: match counts of the rendered views
    if let Some(s) = rep.stage("synthetic") {
        let counts: Vec<f64> = s.summary["match_counts"]
            .as_array()
            .map(|v| v.iter().filter_map(|x| x.as_f64()).collect())
            .unwrap_or_default();
        if !counts.is_empty() {
            BoxPlot::new("Matches of rendered views with their references")
                .group("scene", &counts)
                .hline(rep.options.eta as f64, "eta")
                .y_label("matches")
                .save_png(&out.join("match_counts.png"))?;
        }
    }
    // cumulative error curves of both models: y in percent (as `cumulative_curve` gives it), x
    // over the paper's range (20 cm / 10 deg) widened to the largest finite error, at most 10x
    let models: Vec<&ModelResult> = [&rep.baseline, &rep.synthesis, &rep.structure]
        .into_iter()
        .flatten()
        .collect();
    let x_max = |v: &dyn Fn(&ModelResult) -> &Vec<f64>, base: f64| {
        models
            .iter()
            .flat_map(|m| v(m).iter().copied())
            .filter(|x| x.is_finite())
            .fold(base, f64::max)
            .min(10.0 * base)
    };
    let mut cdf_t = LinePlot::new("Cumulative centre error")
        .x_label("centre error (cm)")
        .y_label("queries within (%)")
        .x_range(0.0, x_max(&|m| &m.center_cm, 20.0))
        .y_range(0.0, 100.0);
    let mut cdf_r = LinePlot::new("Cumulative rotation error")
        .x_label("rotation error (deg)")
        .y_label("queries within (%)")
        .x_range(0.0, x_max(&|m| &m.rotation_deg, 10.0))
        .y_range(0.0, 100.0);
    for r in &models {
        cdf_t = cdf_t.series(&r.model, &cumulative_curve(&r.center_cm));
        cdf_r = cdf_r.series(&r.model, &cumulative_curve(&r.rotation_deg));
    }
    cdf_t.save_png(&out.join("cdf_translation.png"))?;
    cdf_r.save_png(&out.join("cdf_rotation.png"))?;
    let curves = save_d2s_curves(rep, out)?;
    let views_png = match matches_panel(out) {
        Ok(v) => v,
        Err(e) => {
            crate::util::progress::status(&format!("note: no match figure: {e:#}"));
            false
        }
    };
    // report.md
    let c = &rep.counts;
    let mut md = String::new();
    md += "# descsynth run report\n\n";
    for w in &rep.warnings {
        md += &format!("> **Warning:** {w}\n\n");
    }
    let stage_seconds: f64 = rep.stages.iter().map(|s| s.seconds).sum();
    md += &format!("Stage time {stage_seconds:.1} s in all (the sum of the stages' own times, also when they ran in earlier, resumed invocations; this invocation {:.1} s). Options in `options.json`, machine-readable figures in `report.json`.\n\n", rep.seconds);
    if let Some(file) = &rep.options.scene_poses {
        md += &format!(
            "Poses of every stage (NeRF training, 3D labels from depth, the test frames' ground truth): `{}`, mapped into the scene's frame (`--scene-poses`), not the scene's own.\n\n",
            file.display()
        );
    }
    md += "## Data (Table I)\n\n| training frames | synthesised poses | kept views (eta) | labelled real keypoints | labelled synthetic keypoints | test frames |\n|---|---|---|---|---|---|\n";
    md += &format!(
        "| {} | {} | {} ({}) | {} | {} | {} |\n\n",
        c.training_frames,
        c.synthesised_poses,
        c.kept_views,
        rep.options.eta,
        c.real_labelled_keypoints,
        c.synthetic_labelled_keypoints,
        c.test_frames
    );
    md += &labels_section(rep);
    md += "## Localisation (Table II)\n\n";
    md += &rep.table();
    md += &format!("\nD2S: {}.\n", rep.d2s_budget);
    if rep.structure.is_some() {
        md += "\n`structure`: the structure-based reference without D2S: each test frame matched to every training frame, 3D points from the training frames' registered depth, PnP-RANSAC at the same threshold.\n";
    }
    for r in [&rep.baseline, &rep.synthesis].into_iter().flatten() {
        if !r.few_reliable.is_empty() {
            md += &format!(
                "\n{}: {} of {} queries had fewer than {MIN_RELIABLE} keypoints with reliability >= {} ({}): {}.\n",
                r.model,
                r.few_reliable.len(),
                r.num_queries,
                rep.options.min_reliability,
                if rep.options.reliability_fallback {
                    format!(
                        "{} localised from the {MIN_RELIABLE} most reliable instead",
                        r.reliability_fallback.len()
                    )
                } else {
                    "no fallback: localised from those that passed".to_string()
                },
                r.few_reliable.join(", ")
            );
        }
    }
    md += "\n## Stages\n\n| stage | seconds | summary |\n|---|---|---|\n";
    for s in &rep.stages {
        let mut summary = s.summary.clone();
        if let Some(o) = summary.as_object_mut() {
            o.remove("match_counts");
            o.remove("train");
            o.remove("heldout_curve");
        }
        md += &format!("| {} | {:.1} | `{}` |\n", s.stage, s.seconds, summary);
    }
    md += "\n## Figures\n\n![camera positions](camera_positions.png)\n\n![match counts](match_counts.png)\n\n![centre error](cdf_translation.png) ![rotation error](cdf_rotation.png)\n";
    if views_png {
        md += "\n![rendered views and matches](views_and_matches.png)\n";
    }
    if !curves.is_empty() {
        md += "\n";
        for (file, alt) in &curves {
            md += &format!("![{alt}]({file}) ");
        }
        md += "\n";
    }
    crate::util::atomic::write_atomic(&out.join("report.md"), md.as_bytes())?;
    Ok(())
}

/// The label comparison of report.md: the accuracy of the trained labels and of the other rule
/// (`--label-from reference|nerf-depth`) against the room's exact geometry where it is known, and
/// how far the two rules' labels of the same keypoints lie apart (from the `labels_real` and
/// `synthetic` stage summaries; empty for runs made before these were recorded).
fn labels_section(rep: &RunReport) -> String {
    let acc = |v: &serde_json::Value| -> Option<String> {
        let a: LabelAccuracy = serde_json::from_value(v.clone()).ok()?;
        Some(format!(
            "{} | {} | {} | {}",
            a.count,
            a.median_cm.map_or("-".into(), |x| format!("{x:.2}")),
            a.p90_cm.map_or("-".into(), |x| format!("{x:.2}")),
            a.within_5cm
                .map_or("-".into(), |x| format!("{:.1}%", 100.0 * x))
        ))
    };
    let mut rows = Vec::new();
    if let Some(r) = rep
        .stage("labels_real")
        .and_then(|s| acc(&s.summary["label_accuracy"]))
    {
        rows.push(format!("| real frames (depth) vs exact geometry | {r} |"));
    }
    if let Some(s) = rep.stage("synthetic") {
        let name = |k: &str| s.summary[k].as_str().unwrap_or("?").to_string();
        if let Some(r) = acc(&s.summary["label_accuracy"]) {
            rows.push(format!(
                "| synthetic, trained labels ({}) vs exact geometry | {r} |",
                name("label_from")
            ));
        }
        if let Some(r) = acc(&s.summary["other_label_accuracy"]) {
            rows.push(format!(
                "| synthetic, other rule ({}) vs exact geometry | {r} |",
                name("other_label_from")
            ));
        }
        if let Some(r) = acc(&s.summary["label_difference"]) {
            rows.push(format!(
                "| synthetic, {} vs {} labels of the same keypoints | {r} |",
                name("label_from"),
                name("other_label_from")
            ));
        }
    }
    if rows.is_empty() {
        return String::new();
    }
    let mut md = String::from("## 3D labels\n\n| labels | keypoints | median (cm) | 90th percentile (cm) | within 5 cm |\n|---|---|---|---|---|\n");
    for r in rows {
        md += &r;
        md.push('\n');
    }
    md.push('\n');
    if let Some(s) = rep.stage("synthetic") {
        if let Some(cm) = s.summary["label_agreement_cm"].as_f64() {
            md += &format!(
                "The label-agreement filter left {} matched synthetic keypoints unlabelled, whose two labellings lie more than {cm} cm apart (the row comparing the two labellings counts them before the filter).\n\n",
                s.summary["labels_dropped_by_agreement"].as_u64().unwrap_or(0)
            );
        }
    }
    md
}

/// Figs. 4 and 5: a few kept rendered views beside their reference frames with the transferred
/// matches drawn (from the stored views and training sets).
fn matches_panel(out: &Path) -> Result<bool> {
    use crate::d2s::data::{TrainingImage, TrainingSet};
    let kept = TrainingSet::read(&out.join("synthetic").join("kept"))?;
    let real = TrainingSet::read(&out.join("labels_real"))?;
    let views = CsvTable::read(&out.join("synthetic").join("views.csv"))?;
    let name_col = views.column("name")?;
    let ref_cols = [views.column("ref_i")?, views.column("ref_j")?];
    let (ds, width, height) = run_dataset(out)?;
    let mut panel =
        Panel::new("Rendered views (left) and reference frames (right): transferred labels")
            .columns(2);
    let mut shown = 0;
    let colours: [Color; 3] = [[30, 200, 30], [230, 120, 20], [40, 120, 230]];
    for img in kept
        .images
        .iter()
        .step_by((kept.images.len() / 3).max(1))
        .take(3)
    {
        let Some(row) = views.rows.iter().find(|r| r[name_col] == img.name) else {
            continue;
        };
        // a view is labelled from whichever of its two references it matched (or from both): show
        // the reference that gave most of its labels, so that the drawn pairs are its labels
        let labels_from = |r: &TrainingImage| {
            img.points3d
                .iter()
                .filter(|p| p[0].is_finite() && r.points3d.contains(p))
                .count()
        };
        let Some(reference) = ref_cols
            .iter()
            .rev() // max_by_key keeps the last maximum: ref_i on a tie
            .filter_map(|&c| real.images.iter().find(|r| r.name == row[c]))
            .max_by_key(|r| labels_from(r))
        else {
            continue;
        };
        let ref_name = reference.name.as_str();
        let view = crate::io::image::read_rgb(
            &out.join("synthetic")
                .join("views")
                .join(format!("{}.color.png", img.name)),
        )?;
        // the reference frame as the dataset holds it, at the run's size
        let ref_png = reference_image(&ds, ref_name, width, height)?;
        // pairs: synthetic keypoints whose label equals a reference keypoint's label
        let mut pairs = Vec::new();
        for (k, p) in img.keypoints.iter().zip(&img.points3d) {
            if !p[0].is_finite() {
                continue;
            }
            if let Some(j) = reference.points3d.iter().position(|q| q == p) {
                pairs.push((
                    (k[0], k[1]),
                    (reference.keypoints[j][0], reference.keypoints[j][1]),
                ));
            }
        }
        let step = (pairs.len() / 60).max(1);
        let pairs: Vec<_> = pairs.into_iter().step_by(step).collect();
        let base = 2 * shown;
        panel = panel
            .image(
                view,
                &format!("{} ({} labelled)", img.name, img.num_labelled()),
            )
            .image(
                ref_png,
                &format!("{ref_name} ({} of the labels)", labels_from(reference)),
            )
            .matches(base, base + 1, &pairs, colours[shown % 3]);
        shown += 1;
    }
    if shown == 0 {
        return Ok(false);
    }
    panel.save_png(&out.join("views_and_matches.png"))?;
    Ok(true)
}

/// The run's dataset (the generated room or the real scene of `options.json`) and the size the
/// run works at, opened once for all panels.
fn run_dataset(out: &Path) -> Result<(crate::dataset::Dataset, u32, u32)> {
    let opts: PipelineOptions =
        serde_json::from_str(&std::fs::read_to_string(out.join("options.json"))?)?;
    let mut ds = match &opts.source {
        super::options::DataSource::Synthetic { .. } => {
            crate::dataset::sevenscenes::open_7scenes(&out.join("scene"), &Default::default())?
        }
        super::options::DataSource::SevenScenes { root } => {
            crate::dataset::sevenscenes::open_7scenes(root, &Default::default())?
        }
        super::options::DataSource::TwelveScenes { root } => {
            crate::dataset::twelvescenes::open_12scenes(root)?
        }
    };
    if let Some(file) = &opts.scene_poses {
        ds.use_pose_file(file)?;
    }
    Ok((ds, opts.width as u32, opts.height as u32))
}

/// The colour image of frame `name`, resized to the run's size.
fn reference_image(
    ds: &crate::dataset::Dataset,
    name: &str,
    width: u32,
    height: u32,
) -> Result<image::RgbImage> {
    let i = ds
        .index_of(name)
        .with_context(|| format!("reference {name} not in the dataset"))?;
    let img = ds.load_colour(i)?;
    Ok(image::imageops::resize(
        &img,
        width,
        height,
        image::imageops::FilterType::Triangle,
    ))
}

/// The D2S curves: `d2s_loss.png`, the training loss (window means of each model's
/// `report.json`) against iterations, and, where the stages recorded a held-out curve
/// (`--d2s-eval-every`), `d2s_heldout_error.png`, the median test-frame centre error, and
/// `d2s_heldout_coordinates.png`, the median scene-coordinate error at the test frames'
/// depth-labelled keypoints, against iterations; one series per model. Returns the figures
/// drawn, as (file name, caption).
fn save_d2s_curves(rep: &RunReport, out: &Path) -> Result<Vec<(&'static str, &'static str)>> {
    let mut err = LinePlot::new("D2S during training: median test-frame centre error")
        .x_label("iteration")
        .y_label("median centre error (cm)");
    let mut loss = LinePlot::new("D2S training loss (window means)")
        .x_label("iteration")
        .y_label("training loss");
    let mut coords = LinePlot::new("D2S during training: test-frame scene-coordinate error")
        .x_label("iteration")
        .y_label("median coordinate error (cm)");
    let (mut any_loss, mut any_err, mut any_coords) = (false, false, false);
    for which in ["baseline", "synthesis"] {
        let stage = format!("d2s_{which}");
        let Some(s) = rep.stage(&stage) else {
            continue;
        };
        let report = std::fs::read_to_string(out.join(&stage).join("report.json"))
            .ok()
            .and_then(|t| serde_json::from_str::<crate::d2s::train::TrainReport>(&t).ok());
        if let Some(r) = report {
            let pts: Vec<(f64, f64)> = r
                .loss_curve
                .iter()
                .enumerate()
                .map(|(i, l)| {
                    let end = (r.start_iteration + (i as u64 + 1) * r.window).min(r.iterations);
                    (end as f64, l.total)
                })
                .collect();
            // a report of a resumed segment covers only its own iterations: plot it only when
            // it starts at 0
            if !pts.is_empty() && r.start_iteration == 0 {
                loss = loss.series(which, &pts);
                any_loss = true;
            }
        }
        if let Ok(points) = serde_json::from_value::<Vec<super::d2s::HeldoutPoint>>(
            s.summary["heldout_curve"].clone(),
        ) {
            let e: Vec<(f64, f64)> = points
                .iter()
                .filter_map(|p| p.median.center_cm.map(|c| (p.iteration as f64, c)))
                .collect();
            if !e.is_empty() {
                err = err.series(which, &e);
                any_err = true;
            }
            let c: Vec<(f64, f64)> = points
                .iter()
                .filter_map(|p| p.coordinates.map(|c| (p.iteration as f64, c.median_cm)))
                .collect();
            if !c.is_empty() {
                coords = coords.series(which, &c);
                any_coords = true;
            }
        }
    }
    let mut drawn = Vec::new();
    if any_loss {
        loss.save_png(&out.join("d2s_loss.png"))?;
        drawn.push(("d2s_loss.png", "D2S loss"));
    }
    if any_err {
        err.save_png(&out.join("d2s_heldout_error.png"))?;
        drawn.push((
            "d2s_heldout_error.png",
            "D2S held-out error during training",
        ));
    }
    if any_coords {
        coords.save_png(&out.join("d2s_heldout_coordinates.png"))?;
        drawn.push((
            "d2s_heldout_coordinates.png",
            "D2S scene-coordinate error during training",
        ));
    }
    Ok(drawn)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pipeline::options::{DataSource, PipelinePreset};

    fn stage(name: &str, summary: serde_json::Value) -> StageReport {
        StageReport {
            stage: name.into(),
            fingerprint: "0".into(),
            seconds: 0.0,
            summary,
        }
    }

    fn options() -> PipelineOptions {
        PipelineOptions::preset(
            PipelinePreset::Ci,
            DataSource::SevenScenes {
                root: "chess".into(),
            },
        )
    }

    #[test]
    fn a_synthetic_stage_that_added_nothing_is_a_warning() {
        let o = options();
        let it = serde_json::json!({"iterations": o.d2s_iterations});
        let stages = |kept: u64, dropped: u64| {
            vec![
                stage("poses", serde_json::json!({"synthesised_poses": 192})),
                stage(
                    "synthetic",
                    serde_json::json!({"kept_views": kept, "labelled_keypoints": 10 * kept,
                        "dropped_views": dropped, "match_counts": [12, 40]}),
                ),
                stage("d2s_baseline", it.clone()),
                stage("d2s_synthesis", it.clone()),
            ]
        };
        let rep = RunReport::assemble(&o, stages(0, 0), vec![], 1.0);
        assert_eq!(rep.warnings.len(), 1, "{:?}", rep.warnings);
        let w = &rep.warnings[0];
        assert!(w.contains("added nothing") && w.contains("0 of 192") && w.contains("--eta"));
        assert!(w.contains("40 matches"), "{w}");
        assert!(rep.d2s_budget.contains("same number of iterations (300)"));
        let rep = RunReport::assemble(&o, stages(3, 2), vec![], 1.0);
        assert_eq!(rep.counts.dropped_views, 2);
        assert_eq!(rep.warnings.len(), 1);
        assert!(rep.warnings[0].contains("2 synthetic views were dropped"));
        // unequal budgets are said too
        let mut s = stages(3, 0);
        s[3] = stage("d2s_synthesis", serde_json::json!({"iterations": 10}));
        let rep = RunReport::assemble(&o, s, vec![], 1.0);
        assert!(rep.warnings[0].contains("did not train for the same"));
    }

    #[test]
    fn model_results_come_from_typed_query_records() {
        let q = |name: &str, c: Option<f64>, reliable: usize, fallback: bool| QueryRecord {
            name: name.into(),
            center_cm: c,
            rotation_deg: c.map(|v| v / 2.0),
            inliers: c.map(|_| 40),
            time_ms: None,
            reliable: Some(reliable),
            fallback,
            failure: c.is_none().then(|| "too few".into()),
        };
        let r = ModelResult::of(
            "baseline",
            &[
                q("a", Some(2.0), 100, false),
                q("b", Some(8.0), 10, true),
                q("c", None, 2, false),
            ],
        );
        assert_eq!((r.num_queries, r.num_failed), (3, 1));
        assert_eq!(r.median.center_cm, Some(8.0));
        assert_eq!(r.center_cm[2], f64::INFINITY);
        assert_eq!(r.few_reliable, vec!["b", "c"]);
        assert_eq!(r.reliability_fallback, vec!["b"]);
        assert!((r.within_5cm_5deg - 1.0 / 3.0).abs() < 1e-12);
        // a damaged record file is an error, not a number
        let dir = std::env::temp_dir().join(format!("descsynth-queries-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(
            dir.join(QUERIES_FILE),
            r#"[{"name": "a", "center_cm": "x"}]"#,
        )
        .unwrap();
        let e = ModelResult::read(&dir, "baseline").unwrap_err().to_string();
        assert!(e.contains("queries.json"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
