//! End to end: every stage of the pipeline on a tiny generated room (NeRF renderer, XFeat +
//! LighterGlue, D2S on real only and on real + synthetic, PnP localisation), with sanity checks on
//! each stage's outputs. Sized to run in about a minute on 2 cores.

use descsynth::pipeline::options::*;
use descsynth::pipeline::run::run_pipeline;

fn tiny_options() -> PipelineOptions {
    let source = DataSource::Synthetic {
        seed: 3,
        train_frames: 5,
        test_frames: 3,
        width: 160,
        height: 120,
    };
    let mut o = PipelineOptions::preset(PipelinePreset::Ci, source);
    o.width = 160;
    o.height = 120;
    o.max_keypoints = 256;
    o.nerf_iterations = 60;
    o.nerf_width = 80;
    o.nerf_height = 60;
    o.k = 2;
    o.n = 1;
    o.dedup = true;
    o.eta = 20;
    o.d2s_iterations = 60;
    o.d2s_layers = 1;
    o
}

/// With the point-splatting renderer (exact up to resampling), label transfer must be accurate.
#[test]
fn every_stage_runs_and_its_outputs_are_sane() {
    descsynth::util::progress::set_quiet(true);
    let out = std::env::temp_dir().join(format!("descsynth-e2e-{}", std::process::id()));
    let mut o = tiny_options();
    o.renderer = RendererKind::Points;
    // XFeat localises keypoints on a 1/8-resolution grid: at 160x120 a pixel of error is ~1.5 cm at
    // room depths and mismatches are common, so the label check runs at 320x240.
    o.source = DataSource::Synthetic {
        seed: 3,
        train_frames: 5,
        test_frames: 3,
        width: 320,
        height: 240,
    };
    o.width = 320;
    o.height = 240;
    o.max_keypoints = 512;
    let rep = run_pipeline(&o, &out, true).expect("pipeline run");
    let c = &rep.counts;
    assert_eq!(c.training_frames, 5);
    assert_eq!(c.test_frames, 3);
    // k = 2 neighbours, N = 1 pose per pair, mutual pairs once: between 5 (all mutual) and 10 poses
    assert!((5..=10).contains(&c.synthesised_poses), "{c:?}");
    let synth = std::fs::read_to_string(out.join("poses/synth.txt")).unwrap();
    assert_eq!(
        synth
            .lines()
            .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
            .count() as u64,
        c.synthesised_poses
    );
    assert!(c.kept_views >= 1, "no synthetic view kept: {c:?}");
    assert!(c.real_labelled_keypoints > 500, "{c:?}");
    assert!(c.synthetic_labelled_keypoints > 20, "{c:?}");
    // labels against the room's exact geometry: real labels come from exact depth, synthetic ones
    // from matches with the reference keypoints (a few mismatches allowed)
    let stage = |name: &str| {
        rep.stage(name)
            .unwrap_or_else(|| panic!("stage {name}"))
            .summary
            .clone()
    };
    let real_med = stage("labels_real")["label_accuracy"]["median_cm"]
        .as_f64()
        .unwrap();
    assert!(real_med < 1.0, "real label median error {real_med} cm");
    let syn_med = stage("synthetic")["label_accuracy"]["median_cm"]
        .as_f64()
        .unwrap();
    assert!(syn_med < 5.0, "synthetic label median error {syn_med} cm");
    // the other rule (rendered depth of the point splatter) is scored too, and both labellings of
    // the same keypoints lie close together on this exact scene
    let syn = stage("synthetic");
    assert_eq!(syn["label_from"], "reference");
    assert_eq!(syn["other_label_from"], "nerf-depth");
    let other_med = syn["other_label_accuracy"]["median_cm"].as_f64().unwrap();
    assert!(other_med < 5.0, "depth-label median error {other_med} cm");
    let diff = &syn["label_difference"];
    assert!(diff["count"].as_u64().unwrap() > 100, "{diff}");
    assert!(diff["median_cm"].as_f64().unwrap() < 5.0, "{diff}");
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(md.contains("## 3D labels"), "{md}");
    // both models produce a pose for every test frame
    for m in [&rep.baseline, &rep.synthesis] {
        let m = m.as_ref().expect("model result");
        assert_eq!(m.num_queries, 3);
        assert_eq!(m.num_failed, 0, "{m:?}");
        assert!(m.median.center_cm.unwrap().is_finite());
    }
    // the structure-based reference (exact room depth, matched to all training frames) localises
    // every test frame of the room to within a few centimetres
    let st = rep.structure.as_ref().expect("structure-based reference");
    assert_eq!(st.model, "structure");
    assert_eq!((st.num_queries, st.num_failed), (3, 0), "{st:?}");
    assert!(st.median.center_cm.unwrap() < 10.0, "{st:?}");
    assert!(md.contains("| structure |"), "{md}");
    for f in [
        "report.json",
        "report.md",
        "camera_positions.png",
        "match_counts.png",
        "cdf_translation.png",
    ] {
        assert!(out.join(f).exists(), "{f} missing");
    }
    // a second run reuses every stage
    let t = std::time::Instant::now();
    let again = run_pipeline(&o, &out, false).expect("resumed run");
    assert!(t.elapsed().as_secs_f64() < 30.0);
    assert_eq!(again.counts, rep.counts);
    assert_eq!(
        again.baseline.as_ref().unwrap().median.center_cm,
        rep.baseline.as_ref().unwrap().median.center_cm
    );
    // held-out evaluation during training: the D2S stages re-run in segments, record a point per
    // segment, and the models are the same bits as without the stops
    let model_bytes =
        |which: &str| std::fs::read(out.join(format!("d2s_{which}/model.npz"))).unwrap();
    let before = [model_bytes("baseline"), model_bytes("synthesis")];
    let mut oe = o.clone();
    oe.d2s_eval_every = 25;
    // the curve is not part of the stages' key: drop their markers so that they train again
    for which in ["baseline", "synthesis"] {
        std::fs::remove_file(out.join(format!("d2s_{which}/stage.json"))).unwrap();
    }
    let rep_e = run_pipeline(&oe, &out, false).expect("run with held-out curve");
    for (which, bytes) in ["baseline", "synthesis"].iter().zip(&before) {
        assert_eq!(
            &model_bytes(which),
            bytes,
            "{which}: the stops changed the model"
        );
        let curve = &rep_e.stage(&format!("d2s_{which}")).unwrap().summary["heldout_curve"];
        let its: Vec<u64> = curve
            .as_array()
            .unwrap()
            .iter()
            .map(|p| p["iteration"].as_u64().unwrap())
            .collect();
        assert_eq!(its, vec![25, 50, 60], "{curve}");
        assert!(curve[2]["loss"].as_f64().unwrap().is_finite(), "{curve}");
        // the scene-coordinate error at the test frames' depth-labelled keypoints
        let c = &curve[2]["coordinates"];
        assert!(c["labelled"].as_u64().unwrap() > 100, "{curve}");
        let median = c["median_cm"].as_f64().unwrap();
        assert!(median.is_finite() && median > 0.0, "{curve}");
        let within = c["within_10cm"].as_f64().unwrap();
        assert!((0.0..=1.0).contains(&within), "{curve}");
    }
    // the final model's coordinate errors reach the report, equal to the localize stage's file
    let b = rep_e
        .baseline
        .as_ref()
        .unwrap()
        .coordinates
        .expect("baseline coordinates");
    let file: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("localize/baseline/coordinates.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(file["median_cm"].as_f64().unwrap(), b.median_cm);
    assert!(b.labelled > 100 && b.median_cm > 0.0, "{b:?}");
    assert!(out.join("d2s_heldout_coordinates.png").exists());
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(md.contains("](d2s_heldout_coordinates.png)"), "{md}");
    assert_eq!(
        rep_e.baseline.as_ref().unwrap().median.center_cm,
        rep.baseline.as_ref().unwrap().median.center_cm
    );
    assert!(out.join("d2s_heldout_error.png").exists() && out.join("d2s_loss.png").exists());
    // augmented copies: two per real frame, in both models' data
    let mut oa = o.clone();
    oa.augment.copies = 2;
    let rep_a = run_pipeline(&oa, &out, false).expect("run with augmentation");
    let aug = &rep_a.stage("augment_real").unwrap().summary;
    assert_eq!(aug["images"], 10, "{aug}");
    assert!(aug["labelled_keypoints"].as_u64().unwrap() > 500, "{aug}");
    let base = &rep_a.stage("d2s_baseline").unwrap().summary;
    assert_eq!(base["images"], 15, "{base}");
    assert_ne!(model_bytes("baseline"), before[0]);
    // the label-agreement filter: the same views, some of their labels dropped (both labellings
    // of a keypoint more than 1 cm apart), the baseline untouched
    let baseline_bytes = model_bytes("baseline");
    let mut of = oa.clone();
    of.label_agreement_cm = Some(1.0);
    let rep_f = run_pipeline(&of, &out, false).expect("run with the label-agreement filter");
    let syn_f = &rep_f.stage("synthetic").unwrap().summary;
    let dropped = syn_f["labels_dropped_by_agreement"].as_u64().unwrap();
    assert!(dropped > 0, "{syn_f}");
    assert_eq!(rep_f.counts.kept_views, rep_a.counts.kept_views);
    assert_eq!(
        rep_f.counts.synthetic_labelled_keypoints + dropped,
        rep_a.counts.synthetic_labelled_keypoints
    );
    assert_eq!(
        syn_f["label_difference"],
        rep_a.stage("synthetic").unwrap().summary["label_difference"]
    );
    assert_eq!(model_bytes("baseline"), baseline_bytes);
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(
        md.contains(&format!("filter left {dropped} matched")),
        "{md}"
    );
    std::fs::remove_dir_all(&out).ok();
}

/// The NeRF renderer stage in the same pipeline: trains, reports a held-out PSNR, renders every
/// synthesised pose, and the run completes. At this size (60 iterations at 80x60) the renders are
/// blurry, so the labels transferred through matches are far less accurate than with the point
/// renderer; the bound only guards against a broken stage (e.g. labels from the wrong frame).
#[test]
fn nerf_renderer_stage_runs() {
    descsynth::util::progress::set_quiet(true);
    let out = std::env::temp_dir().join(format!("descsynth-e2e-nerf-{}", std::process::id()));
    let o = tiny_options();
    let rep = run_pipeline(&o, &out, true).expect("pipeline run");
    let r = &rep.stage("renderer").expect("renderer stage").summary;
    assert_eq!(r["renderer"], "nerf");
    let psnr = r["heldout_psnr_db"].as_f64().expect("held-out PSNR");
    assert!(psnr > 8.0 && psnr < 60.0, "PSNR {psnr}");
    let rendered = rep.stage("synthetic").unwrap().summary["rendered_views"]
        .as_u64()
        .unwrap();
    assert_eq!(rendered, rep.counts.synthesised_poses);
    let views = std::fs::read_dir(out.join("synthetic/views"))
        .unwrap()
        .count() as u64;
    assert_eq!(views, 2 * rendered);
    if let Some(med) =
        rep.stage("synthetic").unwrap().summary["label_accuracy"]["median_cm"].as_f64()
    {
        assert!(med < 100.0, "synthetic label median error {med} cm");
    }
    assert!(rep.baseline.is_some() && rep.synthesis.is_some());
    std::fs::remove_dir_all(&out).ok();
}

/// `scene_poses`: the frames stage takes a pose file's poses, mapped into the scene's frame. A
/// file with the room's own poses in another frame and scale (x_file = 2 R x + t) gives back the
/// room's poses; a file that misses a frame is a clear error; and the stage key changes, so the
/// run does not reuse stages made on other poses.
#[test]
fn frames_stage_takes_a_pose_file_in_another_frame() {
    use descsynth::geometry::pose::WorldFromCam;
    use descsynth::io::poselist::{write_pose_list, PoseEntry};
    use nalgebra::{Rotation3, Vector3};
    descsynth::util::progress::set_quiet(true);
    let root = std::env::temp_dir().join(format!("descsynth-e2e-poses-{}", std::process::id()));
    let o = tiny_options();
    let own = descsynth::pipeline::frames::run(&o, &root.join("own")).unwrap();
    let r = *Rotation3::from_scaled_axis(Vector3::new(0.3, -1.2, 0.7)).matrix();
    let t = Vector3::new(1.0, -2.0, 0.5);
    let entries: Vec<PoseEntry> = own
        .dataset
        .frames()
        .iter()
        .map(|f| PoseEntry {
            name: f.name.clone(),
            pose: WorldFromCam::new(r * f.pose.rotation, 2.0 * (r * f.pose.translation) + t)
                .inverse(),
            focal: None,
        })
        .collect();
    let file = root.join("poses.txt");
    write_pose_list(&file, &entries).unwrap();
    let mut op = o.clone();
    op.scene_poses = Some(file.clone());
    let mapped = descsynth::pipeline::frames::run(&op, &root.join("mapped")).unwrap();
    assert_ne!(mapped.key, own.key);
    assert_eq!(mapped.train.len(), own.train.len());
    for (a, b) in mapped.train.iter().zip(&own.train) {
        assert!(
            (a.pose.rotation - b.pose.rotation).abs().max() < 1e-6,
            "{}",
            a.name
        );
        assert!((a.pose.translation - b.pose.translation).abs().max() < 1e-6);
    }
    write_pose_list(&file, &entries[1..]).unwrap();
    let e = match descsynth::pipeline::frames::run(&op, &root.join("missing")) {
        Err(e) => format!("{e:#}"),
        Ok(_) => panic!("a pose file without frame 0 was accepted"),
    };
    assert!(
        e.contains("--scene-poses")
            && e.contains(&format!("no pose for frame {}", entries[0].name)),
        "{e}"
    );
    std::fs::remove_dir_all(&root).ok();
}
