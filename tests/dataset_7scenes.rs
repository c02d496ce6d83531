//! The 7-Scenes loader on real data: `$DESCSYNTH_DATA/7scenes_redkitchen` (skips when unset).

use descsynth::dataset::sevenscenes::{open_7scenes, SevenScenesOptions};
use descsynth::dataset::subsample::uniform_subsample;
use descsynth::geometry::pose::{center_error, rotation_error};
use descsynth::io::poselist::read_pose_list;
use std::path::PathBuf;

mod common;

/// Real frames, which their licence keeps out of the repository: skips when unset.
fn root() -> Option<PathBuf> {
    common::data_root().map(|d| d.join("7scenes_redkitchen"))
}

#[test]
fn reads_250_frames_with_colour_poses_of_the_rgb_camera() {
    let Some(root) = root() else { return };
    let ds = open_7scenes(&root, &SevenScenesOptions::default()).unwrap();
    assert_eq!(ds.len(), 250);
    assert_eq!(ds.frames[0].name, "seq-01/frame-000000.color.jpg");
    assert_eq!(ds.frames[249].name, "seq-01/frame-000498.color.jpg");
    // the registered colour poses are the dSLAM colour-camera poses (the rig constant is their mean)
    let pgt = read_pose_list(&root.join("pgt_dslam_rgb.txt")).unwrap();
    assert_eq!(pgt.len(), 250);
    let mut worst = (0.0f64, 0.0f64);
    for (f, p) in ds.frames.iter().zip(&pgt) {
        assert_eq!(
            f.name.replace(".jpg", ".png"),
            p.name,
            "frame order follows the pgt file"
        );
        let ours = f.pose.inverse();
        worst.0 = worst.0.max(center_error(&ours, &p.pose));
        worst.1 = worst.1.max(rotation_error(&ours, &p.pose).to_degrees());
    }
    assert!(worst.0 < 1e-3 && worst.1 < 0.02, "{worst:?}");
    let sub = uniform_subsample(&ds.sequences(), 5.0).unwrap();
    assert_eq!(sub.len(), 13);
    assert_eq!(sub[1], "seq-01/frame-000040.color.jpg");
}

#[test]
fn registered_depth_of_two_frames_agrees_after_reprojection() {
    let Some(root) = root() else { return };
    let ds = open_7scenes(&root, &SevenScenesOptions::default()).unwrap();
    let img = ds.load_colour(0).unwrap();
    assert_eq!((img.width(), img.height()), (640, 480));
    let (a, b) = (0usize, 5usize); // frames 000000 and 000010
    let sc_a = ds.scene_coordinates(a).unwrap();
    let depth_b = ds.load_depth(b).unwrap();
    let valid = depth_b.valid_count();
    assert!(
        valid > 640 * 480 / 2,
        "registered depth has {valid} valid pixels"
    );
    let cam = ds.frames[b].camera;
    let b_from_world = ds.frames[b].pose.inverse();
    let mut diffs = Vec::new();
    for x in sc_a.iter().step_by(7).filter(|x| x.x.is_finite()) {
        let xb = b_from_world.transform_point(x);
        let Some(uv) = cam.project(&xb) else { continue };
        let (u, v) = (uv.x.round(), uv.y.round());
        if u < 0.0 || v < 0.0 || u >= 640.0 || v >= 480.0 {
            continue;
        }
        let d = depth_b.metres()[v as usize * 640 + u as usize] as f64;
        if d.is_finite() {
            diffs.push((d - xb.z).abs());
        }
    }
    diffs.sort_by(|p, q| p.total_cmp(q));
    assert!(diffs.len() > 10_000, "{}", diffs.len());
    let median = diffs[diffs.len() / 2];
    let within = diffs.iter().filter(|d| **d < 0.05).count() as f64 / diffs.len() as f64;
    assert!(
        median < 0.02 && within > 0.8,
        "median {median} m, within 5 cm {within}"
    );
    // without registration (depth read at the colour pixel itself), the 585/525 scale error shows
    let raw = ds.load_raw_depth(b).unwrap();
    let mut naive = Vec::new();
    for x in sc_a.iter().step_by(7).filter(|x| x.x.is_finite()) {
        let xb = b_from_world.transform_point(x);
        let Some(uv) = cam.project(&xb) else { continue };
        if let Some(d) = raw.get(uv.x.round() as usize, uv.y.round() as usize) {
            if d.is_finite() && uv.x >= 0.0 && uv.y >= 0.0 {
                naive.push((d as f64 - xb.z).abs());
            }
        }
    }
    naive.sort_by(|p, q| p.total_cmp(q));
    assert!(naive[naive.len() / 2] > median, "registration must help");
}
