//! Stage `synthetic` (paper Fig. 2 c, d; III-C, III-D): renders every synthesised pose, extracts
//! keypoints in the view, matches them with the view's two reference frames, keeps the view when a
//! reference has at least eta matches ([`crate::features::matching::filter_view`]) and labels each
//! matched keypoint with the 3D point of the reference keypoint it matched
//! ([`super::labels::transfer_labels`]; `--label-from nerf-depth` trains on the rendered depth
//! instead, and both rules are scored in every run; `--label-agreement-cm` leaves a keypoint
//! unlabelled where the two disagree, [`super::labels::drop_disagreeing_labels`]).

use super::error::{Context, Result};
use super::features::Features;
use super::frames::Frames;
use super::labels::{
    camera_array, drop_disagreeing_labels, keypoint_list, keypoint_set_of, label_accuracy,
    label_distance, label_errors_cm, label_from_depth, transfer_labels, MatchCandidate,
};
use super::options::{LabelFrom, PipelineOptions};
use super::poses::Poses;
use super::real_labels::RealLabels;
use super::renderer::{RenderedView, Renderer};
use super::report::{LabelAccuracy, StageReport};
use super::stage::Stage;
use crate::d2s::data::{TrainingImage, TrainingSet};
use crate::features::matching::filter_view;
use crate::features::KeypointSet;
use crate::io::image::{write_depth_png_mm, write_rgb, DepthMap};
use crate::report::csv::CsvWriter;
use crate::util::progress;
use std::path::Path;
use std::time::Instant;

/// What the `synthetic` stage hands on.
pub struct SyntheticViews {
    /// The kept views as D2S training images.
    pub images: Vec<TrainingImage>,
    pub report: StageReport,
}

/// Everything the `synthetic` stage reads.
pub struct SyntheticInput<'a> {
    pub frames: &'a Frames,
    pub real: &'a RealLabels,
    pub renderer: &'a Renderer,
    pub poses: &'a Poses,
    pub features: &'a Features,
}

/// Runs the `synthetic` stage.
pub fn run(o: &PipelineOptions, out: &Path, input: &SyntheticInput) -> Result<SyntheticViews> {
    let SyntheticInput {
        frames,
        real,
        renderer,
        poses,
        features,
    } = input;
    // the filter joins the key only when it is on, so that runs without it keep their keys
    let mut settings = serde_json::json!({"eta": o.eta, "label_from": o.label_from});
    if let Some(cm) = o.label_agreement_cm {
        settings["label_agreement_cm"] = serde_json::json!(cm);
    }
    let stage = Stage::new(
        out,
        "synthetic",
        &format!(
            "{} {} {} {}",
            renderer.key, poses.report.fingerprint, real.report.fingerprint, settings
        ),
    );
    let images: Vec<TrainingImage> = if stage.finished().is_some() {
        TrainingSet::read(&stage.dir.join("kept"))?.images
    } else {
        let t = Instant::now();
        stage.begin()?;
        let train = &frames.train;
        let real_set = &real.set;
        let synth = &poses.synth;
        let room = &frames.room;
        let refs: Vec<KeypointSet<f32>> = real_set.images.iter().map(keypoint_set_of).collect();
        let camera = train[0].camera;
        let pb = progress::bar(synth.len() as u64, "synthetic");
        let mut kept = Vec::new();
        let mut counts = Vec::new();
        let mut view_rows = CsvWriter::new(&[
            "name",
            "ref_i",
            "ref_j",
            "matches_i",
            "matches_j",
            "kept",
            "labelled",
        ]);
        let mut label_difference_cm = Vec::new();
        let mut disagreeing_dropped = 0usize;
        let mut other_errors_cm = Vec::new();
        let mut dropped = serde_json::Map::new();
        let mut written = 0usize;
        for (vi, s) in synth.iter().enumerate() {
            let name = format!("synth_{vi:06}");
            // a view that cannot be rendered, extracted or matched is dropped and reported, never
            // replaced by a blank image or invented labels
            macro_rules! or_drop {
                ($result:expr) => {
                    match $result {
                        Ok(v) => v,
                        Err(e) => {
                            dropped.insert(name, serde_json::Value::String(format!("{e:#}")));
                            pb.inc(1);
                            continue;
                        }
                    }
                };
            }
            let RenderedView { color, depth } = or_drop!(renderer
                .renderer
                .render(&camera, &s.pose)
                .with_context(|| format!("rendering {name}")));
            let k = or_drop!(features
                .extractor
                .extract(&color)
                .with_context(|| format!("extracting {name}")));
            write_rgb(
                &stage.dir.join("views").join(format!("{name}.color.png")),
                &color,
            )?;
            let dmap = DepthMap::new(camera.width, camera.height, depth)?;
            write_depth_png_mm(
                &stage.dir.join("views").join(format!("{name}.depth.png")),
                &dmap,
            )?;
            written += 1;
            let outcome = or_drop!(filter_view(
                features.matcher.as_ref(),
                &k,
                &[&refs[s.ref_i], &refs[s.ref_j]],
                o.eta,
            )
            .with_context(|| format!("matching {name}")));
            counts.push(outcome.best_count());
            let mut labelled = 0;
            if outcome.is_kept() {
                let kps = keypoint_list(&k);
                // both labellings of the matched keypoints: the paper's rule (the reference
                // keypoint's label) and the rendered depth; `--label-from` picks the trained one,
                // the other is kept for the comparison in the report
                let mut from_reference = Vec::new();
                let mut from_depth = Vec::new();
                for m in &outcome.kept {
                    let r = if m.reference == 0 { s.ref_i } else { s.ref_j };
                    for (a, (&vk, &rk)) in
                        m.view_indices.iter().zip(&m.reference_indices).enumerate()
                    {
                        let score = m.scores[a] as f64;
                        from_reference.push(MatchCandidate {
                            view_index: vk,
                            label: real_set.images[r].points3d[rk],
                            score,
                        });
                        from_depth.push(MatchCandidate {
                            view_index: vk,
                            label: label_from_depth(kps[vk], &dmap, &camera, &s.pose),
                            score,
                        });
                    }
                }
                let by_reference = transfer_labels(kps.len(), &from_reference);
                let by_depth = transfer_labels(kps.len(), &from_depth);
                let (mut labels, other) = match o.label_from {
                    LabelFrom::Reference => (by_reference, by_depth),
                    LabelFrom::NerfDepth => (by_depth, by_reference),
                };
                label_difference_cm.extend(
                    labels
                        .iter()
                        .zip(&other)
                        .filter_map(|(a, b)| label_distance(a, b))
                        .map(|d| d * 100.0),
                );
                if let Some(r) = room {
                    other_errors_cm.extend(label_errors_cm(r, &camera, &s.pose, &kps, &other));
                }
                if let Some(cm) = o.label_agreement_cm {
                    disagreeing_dropped += drop_disagreeing_labels(&mut labels, &other, cm / 100.0);
                }
                let img = TrainingImage::from_labels(
                    &name,
                    kps,
                    k.descriptors.clone(),
                    labels,
                    camera_array(&camera),
                    s.pose,
                )?;
                labelled = img.num_labelled();
                kept.push(img);
            }
            view_rows.row(&[
                name,
                train[s.ref_i].name.clone(),
                train[s.ref_j].name.clone(),
                outcome.counts[0].to_string(),
                outcome.counts[1].to_string(),
                outcome.is_kept().to_string(),
                labelled.to_string(),
            ])?;
            pb.inc(1);
        }
        pb.finish_and_clear();
        view_rows.save(&stage.dir.join("views.csv"))?;
        let acc = room.as_ref().map(|r| label_accuracy(r, &kept));
        let labelled: usize = kept.iter().map(|i| i.num_labelled()).sum();
        let kept_n = kept.len();
        let set = TrainingSet {
            descriptor_dim: real_set.descriptor_dim,
            images: kept,
        };
        set.write(&stage.dir.join("kept"))?;
        stage.finish(
            t.elapsed().as_secs_f64(),
            serde_json::json!({
                "rendered_views": written,
                "dropped_views": dropped.len(),
                "dropped": dropped,
                "kept_views": kept_n,
                "eta": o.eta,
                "labelled_keypoints": labelled,
                "match_counts": counts,
                "label_accuracy": acc,
                "label_from": match o.label_from {
                    LabelFrom::Reference => "reference",
                    LabelFrom::NerfDepth => "nerf-depth",
                },
                "other_label_from": match o.label_from {
                    LabelFrom::Reference => "nerf-depth",
                    LabelFrom::NerfDepth => "reference",
                },
                "other_label_accuracy": room.as_ref().map(|_| LabelAccuracy::of(&other_errors_cm)),
                "label_difference": LabelAccuracy::of(&label_difference_cm),
                "label_agreement_cm": o.label_agreement_cm,
                "labels_dropped_by_agreement": disagreeing_dropped,
            }),
        )?;
        set.images
    };
    Ok(SyntheticViews {
        images,
        report: StageReport::from_marker(&stage)?,
    })
}
