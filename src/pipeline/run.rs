//! The stages of a run, in order (paper Fig. 2 a-e), each resumable through [`super::stage::Stage`].
//! What each stage writes is documented in docs/OUTPUTS.md.

use super::error::{invalid, Context, Result};
use super::labels::{label_from_depth, labels_from_depth, transfer_labels, MatchCandidate};
use super::options::*;
use super::renderer::{PointSplatRenderer, RenderedView, SourceView, ViewRenderer};
use super::report::{self, LabelAccuracy, ModelResult, RunReport, StageReport};
use super::stage::Stage;
use crate::d2s::data::{TrainingImage, TrainingSet};
use crate::d2s::model::D2s;
use crate::dataset::sevenscenes::{open_7scenes, SevenScenesOptions, Split};
use crate::dataset::twelvescenes::open_12scenes;
use crate::dataset::Dataset;
use crate::features::lightglue::{LightGlue, LightGlueConfig};
use crate::features::matching::filter_view;
use crate::features::superpoint::{SuperPoint, SuperPointConfig};
use crate::features::xfeat::{XFeat, XFeatConfig};
use crate::features::{Extractor, KeypointSet, Matcher, XFEAT_WEIGHTS};
use crate::geometry::camera::Camera;
use crate::geometry::pose::CamFromWorld;
use crate::geometry::synthesis::{synthesize_poses, InterpolationSpace, SynthesisOptions};
use crate::io::image::{write_depth_png_mm, write_rgb, DepthMap};
use crate::io::poselist::{write_pose_list, PoseEntry};
use crate::nerf::model::NerfModel;
use crate::pnp::metrics::{write_reports, QueryError};
use crate::pnp::{estimate_absolute_pose_reliable, RansacOptions};
use crate::scene::room::Room;
use crate::util::progress;
use image::RgbImage;
use nalgebra::{Vector2, Vector3};
use ndarray::Array2;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// A frame at the run's working resolution.
struct WorkFrame {
    name: String,
    image: RgbImage,
    depth: Option<DepthMap>,
    camera: Camera,
    pose: CamFromWorld<f64>,
}

/// Resizes a depth map by nearest neighbour with the pixel-centre convention
/// (target pixel u samples source pixel floor((u + 0.5) / s)).
fn resize_depth(d: &DepthMap, w: usize, h: usize) -> DepthMap {
    let mut out = vec![f32::NAN; w * h];
    for v in 0..h {
        let sv = (((v as f64 + 0.5) * d.height as f64 / h as f64) as usize).min(d.height - 1);
        for u in 0..w {
            let su = (((u as f64 + 0.5) * d.width as f64 / w as f64) as usize).min(d.width - 1);
            out[v * w + u] = d.metres[sv * d.width + su];
        }
    }
    DepthMap {
        width: w,
        height: h,
        metres: out,
    }
}

fn resize_rgb(img: &RgbImage, w: usize, h: usize) -> RgbImage {
    if img.width() as usize == w && img.height() as usize == h {
        return img.clone();
    }
    image::imageops::resize(
        img,
        w as u32,
        h as u32,
        image::imageops::FilterType::Triangle,
    )
}

fn load_frame(
    ds: &Dataset,
    index: usize,
    w: usize,
    h: usize,
    with_depth: bool,
) -> Result<WorkFrame> {
    let f = ds.frame(index)?;
    let image = resize_rgb(&ds.load_colour(index)?, w, h);
    let depth = if with_depth && f.depth_path.is_some() {
        Some(resize_depth(&ds.load_depth(index)?, w, h))
    } else {
        None
    };
    Ok(WorkFrame {
        name: f.name.clone(),
        image,
        depth,
        camera: f.camera.scaled(w, h),
        pose: f.pose.inverse(),
    })
}

fn camera_array(c: &Camera) -> [f64; 6] {
    let (fx, fy, cx, cy) = c.linear_params();
    [fx, fy, cx, cy, c.width as f64, c.height as f64]
}

fn keypoint_list(k: &KeypointSet<f32>) -> Vec<[f64; 2]> {
    k.keypoints
        .rows()
        .into_iter()
        .map(|r| [r[0] as f64, r[1] as f64])
        .collect()
}

/// The set of a training sample, as the matcher takes it.
fn keypoint_set_of(img: &TrainingImage) -> KeypointSet<f32> {
    let n = img.keypoints.len();
    let mut kp = Array2::<f32>::zeros((n, 2));
    for (i, p) in img.keypoints.iter().enumerate() {
        kp[[i, 0]] = p[0] as f32;
        kp[[i, 1]] = p[1] as f32;
    }
    KeypointSet {
        image_size: (img.camera[4] as usize, img.camera[5] as usize),
        keypoints: kp,
        scores: ndarray::Array1::zeros(n),
        descriptors: img.descriptors.clone(),
    }
}

/// The feature pair of a run.
pub struct Features {
    pub extractor: Box<dyn Extractor<f32>>,
    pub matcher: Box<dyn Matcher<f32>>,
}

/// Loads the extractor and matcher of `kind`, keeping `max_keypoints` per image.
pub fn load_features(kind: &FeatureKind, max_keypoints: usize) -> Result<Features> {
    Ok(match kind {
        FeatureKind::XFeat => Features {
            extractor: Box::new(
                XFeat::<f32>::load(
                    Path::new(XFEAT_WEIGHTS),
                    XFeatConfig {
                        top_k: max_keypoints,
                        ..XFeatConfig::default()
                    },
                )
                .context("loading the XFeat weights")?,
            ),
            matcher: Box::new(
                LightGlue::<f32>::lighterglue().context("loading the LighterGlue weights")?,
            ),
        },
        FeatureKind::SuperPoint {
            superpoint_weights,
            lightglue_weights,
        } => Features {
            extractor: Box::new(
                SuperPoint::<f32>::load(
                    superpoint_weights,
                    SuperPointConfig {
                        max_num_keypoints: Some(max_keypoints),
                        ..SuperPointConfig::default()
                    },
                )
                .with_context(|| {
                    format!(
                        "loading SuperPoint weights {}",
                        superpoint_weights.display()
                    )
                })?,
            ),
            matcher: Box::new(
                LightGlue::<f32>::from_file(LightGlueConfig::superpoint(), lightglue_weights)
                    .with_context(|| {
                        format!("loading LightGlue weights {}", lightglue_weights.display())
                    })?,
            ),
        },
    })
}

fn open_dataset(
    source: &DataSource,
    out: &Path,
    quiet_scene: bool,
) -> Result<(Dataset, Option<Room>)> {
    Ok(match source {
        DataSource::Synthetic {
            seed,
            train_frames,
            test_frames,
            width,
            height,
        } => {
            let dir = out.join("scene");
            let key = format!("{seed} {train_frames} {test_frames} {width} {height}");
            let stage = Stage::new(out, "scene", &key);
            if stage.finished().is_none() {
                let t = Instant::now();
                stage.begin()?;
                if !quiet_scene {
                    progress::status("stage scene: generating the procedural room");
                }
                crate::scene::generate(
                    &dir,
                    &crate::scene::GenerateOptions {
                        seed: *seed,
                        train_frames: *train_frames,
                        test_frames: *test_frames,
                        synthesis_frames: 0,
                        width: *width,
                        height: *height,
                    },
                )?;
                stage.finish(
                    t.elapsed().as_secs_f64(),
                    serde_json::json!({"train_frames": train_frames, "test_frames": test_frames}),
                )?;
            }
            (
                open_7scenes(&dir, &SevenScenesOptions::default())?,
                Some(Room::new(*seed)),
            )
        }
        DataSource::SevenScenes { root } => (
            open_7scenes(
                root,
                &SevenScenesOptions {
                    split: Split::All,
                    ..Default::default()
                },
            )
            .with_context(|| format!("opening 7-Scenes scene {}", root.display()))?,
            None,
        ),
        DataSource::TwelveScenes { root } => (
            open_12scenes(root)
                .with_context(|| format!("opening 12-Scenes scene {}", root.display()))?,
            None,
        ),
    })
}

fn split_sequences(root: &Path, file: &str) -> Option<Vec<String>> {
    let text = std::fs::read_to_string(root.join(file)).ok()?;
    let seqs: Vec<String> = text
        .split_whitespace()
        .filter_map(|t| {
            t.strip_prefix("sequence")
                .and_then(|n| n.parse::<u32>().ok())
        })
        .map(|n| format!("seq-{n:02}"))
        .collect();
    (!seqs.is_empty()).then_some(seqs)
}

fn read_list(path: &Path) -> Result<Vec<String>> {
    Ok(crate::dataset::subsample::read_name_list(path)?)
}

/// Frame indices of the training and test selections.
fn select_frames(ds: &Dataset, o: &PipelineOptions) -> Result<(Vec<usize>, Vec<usize>)> {
    let by_names = |names: &[String]| -> Result<Vec<usize>> {
        names
            .iter()
            .map(|n| {
                ds.index_of(n)
                    .with_context(|| format!("frame '{n}' of the list is not in the dataset"))
            })
            .collect()
    };
    let train_seqs = split_sequences(&ds.root, "TrainSplit.txt");
    let test_seqs = split_sequences(&ds.root, "TestSplit.txt");
    let in_seqs = |seqs: &Option<Vec<String>>| -> Vec<usize> {
        (0..ds.len())
            .filter(|&i| {
                seqs.as_ref()
                    .is_none_or(|s| s.contains(&ds.frames[i].sequence))
            })
            .collect()
    };
    // (index, frame number) of the frames numbered in [start, end), in dataset order.
    let numbered_in = |start: usize, end: usize| -> Result<Vec<(usize, usize)>> {
        let mut out = Vec::new();
        for (i, f) in ds.frames.iter().enumerate() {
            let n = f.number().with_context(|| {
                format!("frame {} has no frame number for a range selection", f.name)
            })?;
            if (start..end).contains(&n) {
                out.push((i, n));
            }
        }
        Ok(out)
    };
    let train = match &o.train {
        TrainSelection::TrainSplit => in_seqs(&train_seqs),
        TrainSelection::Fraction { percent } => {
            let step = crate::dataset::subsample::subsample_step(*percent)?;
            let all = in_seqs(&train_seqs);
            let mut out = Vec::new();
            let mut last_seq = String::new();
            let mut k = 0;
            for i in all {
                if ds.frames[i].sequence != last_seq {
                    last_seq = ds.frames[i].sequence.clone();
                    k = 0;
                }
                if k % step == 0 {
                    out.push(i);
                }
                k += 1;
            }
            out
        }
        TrainSelection::List(p) => by_names(&read_list(p)?)?,
        TrainSelection::RangeFraction {
            start,
            end,
            percent,
        } => {
            let step = crate::dataset::subsample::subsample_step(*percent)?;
            numbered_in(*start, *end)?
                .into_iter()
                .filter(|&(_, n)| (n - start).is_multiple_of(step))
                .map(|(i, _)| i)
                .collect()
        }
    };
    let test = match &o.test {
        TestSelection::TestSplit { every } => in_seqs(&test_seqs)
            .into_iter()
            .step_by((*every).max(1))
            .collect(),
        TestSelection::List(p) => by_names(&read_list(p)?)?,
        TestSelection::Range { start, end, every } => numbered_in(*start, *end)?
            .into_iter()
            .step_by((*every).max(1))
            .map(|(i, _)| i)
            .collect(),
    };
    if train.len() < 2 {
        invalid!(
            "the training selection has {} frames; pose synthesis needs at least 2",
            train.len()
        );
    }
    if test.is_empty() {
        invalid!("the test selection is empty");
    }
    Ok((train, test))
}

/// Runs the whole pipeline into `out`, reusing finished stages unless `force`. Returns the report
/// (also written as `out/report.json` and `out/report.md`).
pub fn run_pipeline(o: &PipelineOptions, out: &Path, force: bool) -> Result<RunReport> {
    let t_all = Instant::now();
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
    // Each stage is keyed by the options it reads and its inputs' fingerprints, so that changing,
    // say, the D2S iterations re-trains D2S but reuses the rendered views.
    let key = |v: serde_json::Value| v.to_string();
    let mut stages: Vec<StageReport> = Vec::new();
    let (ds, room) = open_dataset(&o.source, out, progress::is_quiet())?;
    let (w, h) = (o.width, o.height);
    let (train_idx, test_idx) = select_frames(&ds, o)?;

    // ---- stage 1: frames ----
    let key_frames = key(serde_json::json!({
        "source": o.source, "train": o.train, "test": o.test, "width": o.width, "height": o.height,
        "train_idx": train_idx, "test_idx": test_idx,
    }));
    let s_frames = Stage::new(out, "frames", &key_frames);
    let t = Instant::now();
    if s_frames.finished().is_none() {
        s_frames.begin()?;
        let names = |ix: &[usize]| {
            ix.iter()
                .map(|&i| ds.frames[i].name.clone())
                .collect::<Vec<_>>()
        };
        crate::dataset::subsample::write_name_list(
            &s_frames.dir.join("train.txt"),
            &names(&train_idx),
        )?;
        crate::dataset::subsample::write_name_list(
            &s_frames.dir.join("test.txt"),
            &names(&test_idx),
        )?;
        s_frames.finish(
            t.elapsed().as_secs_f64(),
            serde_json::json!({"training_frames": train_idx.len(), "test_frames": test_idx.len()}),
        )?;
    }
    stages.push(StageReport::from_marker(&s_frames)?);
    progress::status(&format!(
        "frames: {} training, {} test",
        train_idx.len(),
        test_idx.len()
    ));

    let features = load_features(&o.features, o.max_keypoints)?;
    progress::status("loading training frames");
    let train_frames: Vec<WorkFrame> = train_idx
        .iter()
        .map(|&i| load_frame(&ds, i, w, h, true))
        .collect::<Result<_>>()?;

    // ---- stage 2: labels of the real training frames ----
    let key_features = key(serde_json::json!({
        "features": o.features, "max_keypoints": o.max_keypoints,
    }));
    let s_real = Stage::new(out, "labels_real", &format!("{key_frames} {key_features}"));
    let real_set = if s_real.finished().is_some() {
        TrainingSet::read(&s_real.dir)?
    } else {
        let t = Instant::now();
        s_real.begin()?;
        let pb = progress::bar(train_frames.len() as u64, "real labels");
        let mut images = Vec::new();
        for f in &train_frames {
            let k = features
                .extractor
                .extract(&f.image)
                .with_context(|| format!("extracting {}", f.name))?;
            let kps = keypoint_list(&k);
            let labels = match &f.depth {
                Some(d) => labels_from_depth(&kps, d, &f.camera, &f.pose),
                None => vec![[f64::NAN; 3]; kps.len()],
            };
            images.push(TrainingImage::from_labels(
                &f.name,
                kps,
                k.descriptors.clone(),
                labels,
                camera_array(&f.camera),
                f.pose,
            )?);
            pb.inc(1);
        }
        pb.finish_and_clear();
        let set = TrainingSet::new(images)?;
        set.write(&s_real.dir)?;
        let acc = room.as_ref().map(|r| label_accuracy(r, &set.images));
        let labelled: usize = set.images.iter().map(|i| i.num_labelled()).sum();
        let kp: usize = set.images.iter().map(|i| i.len()).sum();
        s_real.finish(
            t.elapsed().as_secs_f64(),
            serde_json::json!({"images": set.images.len(), "keypoints": kp, "labelled_keypoints": labelled, "label_accuracy": acc}),
        )?;
        set
    };
    stages.push(StageReport::from_marker(&s_real)?);

    // ---- stage 3: the renderer ----
    let key_render = match o.renderer {
        RendererKind::Points => key(serde_json::json!({"renderer": o.renderer})),
        RendererKind::Nerf => key(serde_json::json!({
            "renderer": o.renderer, "preset": o.nerf_preset, "iterations": o.nerf_iterations,
            "width": o.nerf_width, "height": o.nerf_height, "depth_weight": o.nerf_depth_weight,
            "seed": o.seed,
        })),
    };
    let key_render = format!("{key_frames} {key_render}");
    let s_render = Stage::new(out, "renderer", &key_render);
    let renderer: Box<dyn ViewRenderer> = match o.renderer {
        RendererKind::Points => {
            if s_render.finished().is_none() {
                s_render.begin()?;
                s_render.finish(0.0, serde_json::json!({"renderer": "points"}))?;
            }
            let views: Vec<SourceView> = train_frames
                .iter()
                .filter_map(|f| {
                    f.depth.as_ref().map(|d| SourceView {
                        color: f.image.clone(),
                        depth: d.metres.clone(),
                        camera: f.camera,
                        pose: f.pose,
                    })
                })
                .collect();
            Box::new(PointSplatRenderer::new(&views, 1))
        }
        RendererKind::Nerf => {
            if s_render.finished().is_none() {
                let t = Instant::now();
                // an interrupted training of the same stage continues from its checkpoint
                let resume = s_render.begin_or_resume()?;
                let (nw, nh) = (o.nerf_width, o.nerf_height);
                let views: Vec<crate::nerf::train::TrainingView> = train_frames
                    .iter()
                    .map(|f| crate::nerf::train::TrainingView {
                        image: resize_rgb(&f.image, nw, nh),
                        depth: f.depth.as_ref().map(|d| resize_depth(d, nw, nh).metres),
                        camera: f.camera.scaled(nw, nh),
                        pose: f.pose,
                    })
                    .collect();
                let preset: crate::nerf::train::Preset = o.nerf_preset.parse()?;
                let mut topts = crate::nerf::train::TrainOptions::preset(preset);
                topts.iterations = o.nerf_iterations;
                topts.seed = o.seed;
                topts.depth_weight = o.nerf_depth_weight;
                topts.checkpoint = Some(s_render.dir.clone());
                topts.resume = resume;
                topts.progress = !progress::is_quiet();
                progress::status(&format!(
                    "stage renderer: training the NeRF on {} views at {nw}x{nh}",
                    views.len()
                ));
                let (model, rep) = crate::nerf::train::train_with_report::<f32>(&views, &topts)?;
                model.save(&s_render.dir)?;
                let psnr = heldout_psnr(&model, &ds, &test_idx, w, h)?;
                s_render.finish(
                    t.elapsed().as_secs_f64(),
                    serde_json::json!({"renderer": "nerf", "iterations": o.nerf_iterations, "heldout_psnr_db": psnr, "train": rep}),
                )?;
            }
            Box::new(NerfRenderer(NerfModel::<f32>::load(&s_render.dir)?))
        }
    };
    stages.push(StageReport::from_marker(&s_render)?);

    // ---- stage 4: pose synthesis ----
    let train_poses: Vec<CamFromWorld<f64>> = train_frames.iter().map(|f| f.pose).collect();
    let synth = synthesize_poses(
        &train_poses,
        &SynthesisOptions {
            k: o.k.min(train_poses.len() - 1),
            n: o.n,
            space: if o.space == SynthSpace::Center {
                InterpolationSpace::Center
            } else {
                InterpolationSpace::Extrinsic
            },
            dedup: o.dedup,
        },
    )?;
    let key_poses =
        key(serde_json::json!({"k": o.k, "n": o.n, "space": o.space, "dedup": o.dedup}));
    let s_poses = Stage::new(out, "poses", &format!("{key_frames} {key_poses}"));
    if s_poses.finished().is_none() {
        let t = Instant::now();
        s_poses.begin()?;
        let entries: Vec<PoseEntry> = synth
            .iter()
            .enumerate()
            .map(|(i, s)| PoseEntry {
                name: format!("synth_{i:06}"),
                pose: s.pose,
                focal: None,
            })
            .collect();
        write_pose_list(&s_poses.dir.join("synth.txt"), &entries)?;
        let mut csv = String::from("name,ref_i,ref_j,delta\n");
        for (i, s) in synth.iter().enumerate() {
            csv += &format!(
                "synth_{i:06},{},{},{}\n",
                train_frames[s.ref_i].name, train_frames[s.ref_j].name, s.delta
            );
        }
        crate::util::atomic::write_atomic(&s_poses.dir.join("synth.txt.refs.csv"), csv.as_bytes())?;
        s_poses.finish(
            t.elapsed().as_secs_f64(),
            serde_json::json!({"synthesised_poses": synth.len(), "k": o.k, "n": o.n}),
        )?;
    }
    stages.push(StageReport::from_marker(&s_poses)?);

    // ---- stage 5: render, extract, match, filter, label ----
    let s_synth = Stage::new(
        out,
        "synthetic",
        &format!(
            "{key_render} {} {} {}",
            s_poses.fingerprint,
            s_real.fingerprint,
            key(serde_json::json!({"eta": o.eta, "label_from": o.label_from}))
        ),
    );
    let synth_set: Vec<TrainingImage> = if s_synth.finished().is_some() {
        TrainingSet::read(&s_synth.dir.join("kept"))?.images
    } else {
        let t = Instant::now();
        s_synth.begin()?;
        let refs: Vec<KeypointSet<f32>> = real_set.images.iter().map(keypoint_set_of).collect();
        let camera = train_frames[0].camera;
        let pb = progress::bar(synth.len() as u64, "synthetic");
        let mut kept = Vec::new();
        let mut counts = Vec::new();
        let mut view_rows = String::from("name,ref_i,ref_j,matches_i,matches_j,kept,labelled\n");
        let mut label_difference_cm = Vec::new();
        let mut other_errors_cm = Vec::new();
        for (vi, s) in synth.iter().enumerate() {
            let name = format!("synth_{vi:06}");
            let RenderedView { color, depth } = renderer.render(&camera, &s.pose);
            write_rgb(
                &s_synth.dir.join("views").join(format!("{name}.color.png")),
                &color,
            )?;
            let dmap = DepthMap {
                width: camera.width,
                height: camera.height,
                metres: depth,
            };
            write_depth_png_mm(
                &s_synth.dir.join("views").join(format!("{name}.depth.png")),
                &dmap,
            )?;
            let k = features
                .extractor
                .extract(&color)
                .with_context(|| format!("extracting {name}"))?;
            let outcome = filter_view(
                features.matcher.as_ref(),
                &k,
                &[&refs[s.ref_i], &refs[s.ref_j]],
                o.eta,
            )?;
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
                let (labels, other) = match o.label_from {
                    LabelFrom::Reference => (by_reference, by_depth),
                    LabelFrom::NerfDepth => (by_depth, by_reference),
                };
                for (a, b) in labels.iter().zip(&other) {
                    if a[0].is_finite() && b[0].is_finite() {
                        let d = Vector3::new(a[0] - b[0], a[1] - b[1], a[2] - b[2]);
                        label_difference_cm.push(d.norm() * 100.0);
                    }
                }
                if let Some(r) = &room {
                    other_errors_cm.extend(label_errors_cm(r, &camera, &s.pose, &kps, &other));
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
            view_rows += &format!(
                "{name},{},{},{},{},{},{labelled}\n",
                train_frames[s.ref_i].name,
                train_frames[s.ref_j].name,
                outcome.counts[0],
                outcome.counts[1],
                outcome.is_kept()
            );
            pb.inc(1);
        }
        pb.finish_and_clear();
        crate::util::atomic::write_atomic(&s_synth.dir.join("views.csv"), view_rows.as_bytes())?;
        let acc = room.as_ref().map(|r| label_accuracy(r, &kept));
        let labelled: usize = kept.iter().map(|i| i.num_labelled()).sum();
        let kept_n = kept.len();
        let set = TrainingSet {
            descriptor_dim: real_set.descriptor_dim,
            images: kept,
        };
        set.write(&s_synth.dir.join("kept"))?;
        s_synth.finish(
            t.elapsed().as_secs_f64(),
            serde_json::json!({
                "rendered_views": synth.len(),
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
            }),
        )?;
        set.images
    };
    stages.push(StageReport::from_marker(&s_synth)?);

    // ---- stage 6: D2S, real only and real + synthetic ----
    let mut cfg = crate::d2s::train::Preset::Ci.config();
    cfg.iterations = o.d2s_iterations;
    cfg.lr = o.d2s_lr;
    cfg.adam.lr = o.d2s_lr;
    cfg.num_layers = o.d2s_layers;
    cfg.num_heads = o.d2s_heads;
    cfg.seed = o.seed;
    cfg.checkpoint_every = (o.d2s_iterations / 5).max(1);
    let mut models = Vec::new();
    for (which, images) in [
        ("baseline", real_set.images.clone()),
        (
            "synthesis",
            [real_set.images.clone(), synth_set.clone()].concat(),
        ),
    ] {
        let stage = Stage::new(
            out,
            &format!("d2s_{which}"),
            &format!(
                "{} {} {}",
                key(serde_json::to_value(cfg)?),
                s_real.fingerprint,
                s_synth.fingerprint
            ),
        );
        if stage.finished().is_none() {
            let t = Instant::now();
            let resume = stage.begin_or_resume()?;
            progress::status(&format!(
                "stage d2s_{which}: training on {} images",
                images.len()
            ));
            let set = TrainingSet::new(images)?;
            let (_, rep) = crate::d2s::train::train::<f32>(&set, &stage.dir, &cfg, resume)?;
            stage.finish(
                t.elapsed().as_secs_f64(),
                serde_json::json!({"images": set.images.len(), "iterations": rep.iterations, "iterations_per_second": rep.iterations_per_second}),
            )?;
        }
        stages.push(StageReport::from_marker(&stage)?);
        models.push((which, stage.dir.join("model.npz")));
    }

    // ---- stage 7: localisation ----
    progress::status("stage localize: test frames");
    let test_frames: Vec<WorkFrame> = test_idx
        .iter()
        .map(|&i| load_frame(&ds, i, w, h, false))
        .collect::<Result<_>>()?;
    let s_loc = Stage::new(
        out,
        "localize",
        &format!(
            "{} {:?} {:?}",
            key(serde_json::json!({
                "pnp_threshold": o.pnp_threshold, "min_reliability": o.min_reliability,
                "seed": o.seed, "width": o.width, "height": o.height,
            })),
            test_idx,
            stages
                .iter()
                .map(|s| s.fingerprint.clone())
                .collect::<Vec<_>>()
        ),
    );
    let mut results = Vec::new();
    if s_loc.finished().is_none() {
        let t = Instant::now();
        s_loc.begin()?;
        let test_kps: Vec<KeypointSet<f32>> = test_frames
            .iter()
            .map(|f| {
                features
                    .extractor
                    .extract(&f.image)
                    .with_context(|| format!("extracting {}", f.name))
            })
            .collect::<Result<_>>()?;
        let mut summary = serde_json::Map::new();
        for (which, path) in &models {
            let model = D2s::<f32>::load(path, o.d2s_heads)?;
            let mut errors = Vec::new();
            let mut estimates = Vec::new();
            let mut failures = serde_json::Map::new();
            let mut fallbacks = 0usize;
            for (f, k) in test_frames.iter().zip(&test_kps) {
                let e = localize_one(&model, f, k, o);
                match e {
                    Ok((pose, inliers, ms, fallback)) => {
                        fallbacks += fallback as usize;
                        let mut q = QueryError::of(&f.name, &pose, &f.pose);
                        q.inliers = Some(inliers);
                        q.time_ms = Some(ms);
                        errors.push(q);
                        estimates.push(PoseEntry {
                            name: f.name.clone(),
                            pose,
                            focal: None,
                        });
                    }
                    Err(e) => {
                        failures
                            .insert(f.name.clone(), serde_json::Value::String(format!("{e:#}")));
                        errors.push(QueryError::failed(&f.name));
                    }
                }
            }
            let dir = s_loc.dir.join(which);
            let sum = write_reports(&dir, &errors)?;
            write_pose_list(&dir.join("poses.txt"), &estimates)?;
            let mut v = serde_json::to_value(&sum)?;
            v["failures"] = serde_json::Value::Object(failures);
            v["reliability_fallback"] = serde_json::json!(fallbacks);
            summary.insert(which.to_string(), v);
        }
        let truth: Vec<PoseEntry> = test_frames
            .iter()
            .map(|f| PoseEntry {
                name: f.name.clone(),
                pose: f.pose,
                focal: None,
            })
            .collect();
        write_pose_list(&s_loc.dir.join("truth.txt"), &truth)?;
        s_loc.finish(
            t.elapsed().as_secs_f64(),
            serde_json::Value::Object(summary),
        )?;
    }
    stages.push(StageReport::from_marker(&s_loc)?);
    for (which, _) in &models {
        results.push(ModelResult::read(&s_loc.dir.join(which), which)?);
    }

    let rep = RunReport::assemble(o, stages, results, t_all.elapsed().as_secs_f64());
    report::write_all(
        out,
        &rep,
        &train_frames.iter().map(|f| f.pose).collect::<Vec<_>>(),
        &synth,
    )?;
    Ok(rep)
}

/// Predicts scene coordinates for a test frame and estimates its pose (r >= min_reliability,
/// PnP-RANSAC with the run's threshold). Returns the pose, inlier count and time.
/// Fewest correspondences PnP-RANSAC gets when the reliability filter leaves fewer.
pub const MIN_RELIABLE: usize = 64;

fn localize_one(
    model: &D2s<f32>,
    f: &WorkFrame,
    k: &KeypointSet<f32>,
    o: &PipelineOptions,
) -> Result<(CamFromWorld<f64>, usize, f64, bool)> {
    if k.is_empty() {
        invalid!("no keypoints");
    }
    let desc_dn = k.descriptors.t().to_owned();
    let pred = model.predict(&desc_dn)?;
    let n = k.len();
    let p2: Vec<Vector2<f64>> = (0..n)
        .map(|i| Vector2::new(k.keypoints[[i, 0]] as f64, k.keypoints[[i, 1]] as f64))
        .collect();
    let p3: Vec<Vector3<f64>> = (0..n)
        .map(|i| {
            Vector3::new(
                pred.xyz[[0, i]] as f64,
                pred.xyz[[1, i]] as f64,
                pred.xyz[[2, i]] as f64,
            )
        })
        .collect();
    let r: Vec<f64> = pred.reliability.iter().map(|&v| v as f64).collect();
    let opts = RansacOptions {
        max_reproj_error: o.pnp_threshold,
        seed: o.seed,
        ..RansacOptions::default()
    };
    // D2S keeps r >= min_reliability. A model trained for few iterations may rate (almost) every
    // keypoint below it; then the MIN_RELIABLE most reliable keypoints are used instead (the
    // localisation summary counts these frames as `reliability_fallback`).
    let passing = r.iter().filter(|&&v| v >= o.min_reliability).count();
    let threshold = if passing >= MIN_RELIABLE {
        o.min_reliability
    } else {
        let mut sorted = r.clone();
        sorted.sort_by(|a, b| b.total_cmp(a));
        sorted[MIN_RELIABLE.min(sorted.len()) - 1]
    };
    let res = estimate_absolute_pose_reliable(&p2, &p3, &r, threshold, &f.camera, &opts)?;
    Ok((
        res.pose,
        res.num_inliers,
        res.time_ms,
        passing < MIN_RELIABLE,
    ))
}

/// Mean PSNR of the NeRF on up to 5 held-out test frames at the working resolution.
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
        sum += psnr(&r.image, &f.image);
    }
    Ok((!pick.is_empty()).then(|| sum / pick.len() as f64))
}

/// PSNR in dB of two 8-bit images (peak 255).
pub fn psnr(a: &RgbImage, b: &RgbImage) -> f64 {
    let mse: f64 = a
        .as_raw()
        .iter()
        .zip(b.as_raw())
        .map(|(&x, &y)| (x as f64 - y as f64).powi(2))
        .sum::<f64>()
        / a.as_raw().len().max(1) as f64;
    if mse == 0.0 {
        return f64::INFINITY;
    }
    10.0 * (255.0f64 * 255.0 / mse).log10()
}

/// The NeRF as a [`ViewRenderer`].
pub struct NerfRenderer(pub NerfModel<f32>);

impl ViewRenderer for NerfRenderer {
    fn render(&self, camera: &Camera, pose: &CamFromWorld<f64>) -> RenderedView {
        match self.0.render(camera, pose) {
            Ok(r) => RenderedView {
                color: r.image,
                depth: r.depth,
            },
            Err(_) => RenderedView {
                color: RgbImage::new(camera.width as u32, camera.height as u32),
                depth: vec![f32::NAN; camera.width * camera.height],
            },
        }
    }
    fn name(&self) -> &'static str {
        "nerf"
    }
}

/// Accuracy of 3D labels against the room's exact geometry: the ray through each labelled
/// keypoint hits the room at the true point; the label's distance to it.
fn label_accuracy(room: &Room, images: &[TrainingImage]) -> LabelAccuracy {
    let mut errs = Vec::new();
    for img in images {
        let c = img.camera;
        let Ok(cam) = Camera::pinhole(c[4] as usize, c[5] as usize, c[0], c[1], c[2], c[3]) else {
            continue;
        };
        errs.extend(label_errors_cm(
            room,
            &cam,
            &img.pose,
            &img.keypoints,
            &img.points3d,
        ));
    }
    LabelAccuracy::of(&errs)
}

/// Distances (cm) between the labels of `keypoints` and the room's exact surface point behind each
/// keypoint; unlabelled keypoints and rays that miss the room are left out.
fn label_errors_cm(
    room: &Room,
    camera: &Camera,
    pose: &CamFromWorld<f64>,
    keypoints: &[[f64; 2]],
    labels: &[[f64; 3]],
) -> Vec<f64> {
    let mut errs = Vec::new();
    for (k, p) in keypoints.iter().zip(labels) {
        if !p[0].is_finite() {
            continue;
        }
        let Ok((o, d)) = camera.ray(pose, &Vector2::new(k[0], k[1])) else {
            continue;
        };
        if let Some(hit) = room.intersect(&o, &d) {
            let truth = o + d * hit.t;
            errs.push((truth - Vector3::new(p[0], p[1], p[2])).norm() * 100.0);
        }
    }
    errs
}

/// The output directory default of `descsynth demo`.
pub fn default_demo_dir() -> PathBuf {
    PathBuf::from("descsynth-demo")
}
