//! 3D labels of keypoints: from a depth map (real frames, rendered depth) and by transfer from the
//! reference keypoint a synthetic keypoint matched (paper III-D).

use super::report::LabelAccuracy;
use crate::d2s::data::TrainingImage;
use crate::features::KeypointSet;
use crate::geometry::camera::Camera;
use crate::geometry::pose::CamFromWorld;
use crate::io::image::DepthMap;
use crate::scene::room::Room;
use nalgebra::{Vector2, Vector3};
use ndarray::Array2;

/// The world point behind keypoint (u, v): the depth of the nearest pixel (rounded position),
/// back-projected through `camera` and moved to the world by `pose`; NaN where the depth is
/// missing or the keypoint lies outside the map.
pub fn label_from_depth(
    uv: [f64; 2],
    depth: &DepthMap,
    camera: &Camera,
    pose: &CamFromWorld<f64>,
) -> [f64; 3] {
    const NONE: [f64; 3] = [f64::NAN; 3];
    let (u, v) = (uv[0].round(), uv[1].round());
    if !(u >= 0.0 && v >= 0.0 && (u as usize) < depth.width() && (v as usize) < depth.height()) {
        return NONE;
    }
    let d = depth.metres()[v as usize * depth.width() + u as usize];
    if !(d.is_finite() && d > 0.0) {
        return NONE;
    }
    match camera.unproject(&Vector2::new(uv[0], uv[1]), d as f64) {
        Ok(pc) => {
            let pw = pose.inverse().transform_point(&pc);
            [pw.x, pw.y, pw.z]
        }
        Err(_) => NONE,
    }
}

/// Labels of all keypoints of an image from its depth map.
pub fn labels_from_depth(
    keypoints: &[[f64; 2]],
    depth: &DepthMap,
    camera: &Camera,
    pose: &CamFromWorld<f64>,
) -> Vec<[f64; 3]> {
    keypoints
        .iter()
        .map(|&uv| label_from_depth(uv, depth, camera, pose))
        .collect()
}

/// One candidate label of a synthetic keypoint: it matched `reference_index` of a reference frame
/// with `score`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MatchCandidate {
    pub view_index: usize,
    pub label: [f64; 3],
    pub score: f64,
}

/// The paper's rule: each matched synthetic keypoint takes the 3D point of the reference keypoint it
/// matched. A keypoint matched in several reference frames takes the label of its highest-scoring
/// match whose reference keypoint is labelled (ties: the earlier candidate). Unmatched keypoints stay
/// unlabelled (NaN): they still enter D2S and count as negatives for the reliability loss.
pub fn transfer_labels(num_keypoints: usize, candidates: &[MatchCandidate]) -> Vec<[f64; 3]> {
    let mut labels = vec![[f64::NAN; 3]; num_keypoints];
    let mut best = vec![f64::NEG_INFINITY; num_keypoints];
    for c in candidates {
        if c.view_index >= num_keypoints || !c.label.iter().all(|v| v.is_finite()) {
            continue;
        }
        if c.score > best[c.view_index] {
            best[c.view_index] = c.score;
            labels[c.view_index] = c.label;
        }
    }
    labels
}

/// The distance (metres) between two labellings of the same keypoint, `None` unless both are
/// labelled (finite): what `synthetic.label_difference` reports and what
/// [`drop_disagreeing_labels`] compares with its threshold.
pub fn label_distance(a: &[f64; 3], b: &[f64; 3]) -> Option<f64> {
    let labelled = |p: &[f64; 3]| p.iter().all(|v| v.is_finite());
    (labelled(a) && labelled(b)).then(|| Vector3::new(a[0] - b[0], a[1] - b[1], a[2] - b[2]).norm())
}

/// The label-agreement filter (a deviation from the paper, off by default): where a keypoint has
/// both labellings, `labels[i]` (the one trained on) and `other[i]` (the other rule of
/// [`transfer_labels`]: the reference keypoint's 3D point or the rendered depth's), and they lie
/// farther apart than `max_distance` (metres), `labels[i]` becomes unlabelled (NaN). Such a pair
/// is a wrong match or a part of the view the renderer got wrong; either way the label is not
/// trusted, and the keypoint stays in the image as a negative of the reliability loss, as
/// unmatched keypoints do. A keypoint with only one labelling keeps it. Returns how many labels
/// were dropped.
pub fn drop_disagreeing_labels(
    labels: &mut [[f64; 3]],
    other: &[[f64; 3]],
    max_distance: f64,
) -> usize {
    let mut dropped = 0;
    for (a, b) in labels.iter_mut().zip(other) {
        if label_distance(a, b).is_some_and(|d| d > max_distance) {
            *a = [f64::NAN; 3];
            dropped += 1;
        }
    }
    dropped
}

/// The keypoint positions of a set as `[x, y]` pixel pairs.
pub fn keypoint_list(k: &KeypointSet<f32>) -> Vec<[f64; 2]> {
    k.keypoints
        .rows()
        .into_iter()
        .map(|r| [r[0] as f64, r[1] as f64])
        .collect()
}

/// A training image's keypoints and descriptors as the matcher takes them (scores zero).
pub fn keypoint_set_of(img: &TrainingImage) -> KeypointSet<f32> {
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

/// A pinhole camera as the D2S training format stores it: `[fx, fy, cx, cy, width, height]`.
pub fn camera_array(c: &Camera) -> [f64; 6] {
    let (fx, fy, cx, cy) = c.linear_params();
    [fx, fy, cx, cy, c.width as f64, c.height as f64]
}

/// Accuracy of 3D labels against the room's exact geometry: the ray through each labelled
/// keypoint hits the room at the true point; the label's distance to it.
pub fn label_accuracy(room: &Room, images: &[TrainingImage]) -> LabelAccuracy {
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
pub fn label_errors_cm(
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn disagreeing_labels_are_dropped_and_single_ones_kept() {
        let nan = [f64::NAN; 3];
        let mut labels = vec![
            [0.0, 0.0, 1.0], // 5 cm from the other: kept at 10 cm
            [1.0, 2.0, 3.0], // 30 cm: dropped
            [0.5, 0.5, 0.5], // no other labelling: kept
            nan,             // unlabelled stays unlabelled
            [0.0, 0.1, 0.0], // exactly 10 cm (not farther): kept
        ];
        let other = vec![
            [0.0, 0.05, 1.0],
            [1.0, 2.0, 3.3],
            nan,
            [0.0, 0.0, 0.0],
            [0.0, 0.0, 0.0],
        ];
        let dropped = drop_disagreeing_labels(&mut labels, &other, 0.1);
        assert_eq!(dropped, 1);
        assert_eq!(labels[0], [0.0, 0.0, 1.0]);
        assert!(labels[1].iter().all(|v| v.is_nan()));
        assert_eq!(labels[2], [0.5, 0.5, 0.5]);
        assert!(labels[3][0].is_nan());
        assert_eq!(labels[4], [0.0, 0.1, 0.0]);
        // a threshold no pair exceeds drops nothing
        let mut again = labels.clone();
        assert_eq!(drop_disagreeing_labels(&mut again, &other, 1.0), 0);
    }

    #[test]
    fn depth_labels_back_project() {
        let cam = Camera::pinhole(4, 3, 2.0, 2.0, 1.5, 1.0).unwrap();
        let pose = CamFromWorld::new(nalgebra::Matrix3::identity(), Vector3::new(0.0, 0.0, -1.0));
        let mut m = vec![2.0f32; 12];
        m[5] = f32::NAN;
        let d = DepthMap::new(4, 3, m).unwrap();
        let l = label_from_depth([1.5, 1.0], &d, &cam, &pose);
        // pixel (2,1) has depth 2: camera point (0, 0, 2); world = camera - t = (0, 0, 3)
        assert_eq!(l, [0.0, 0.0, 3.0]);
        assert!(label_from_depth([1.0, 1.0], &d, &cam, &pose)[0].is_nan());
        assert!(label_from_depth([-3.0, 1.0], &d, &cam, &pose)[0].is_nan());
    }

    #[test]
    fn transfer_takes_best_labelled_match() {
        let c = |i, x: f64, s| MatchCandidate {
            view_index: i,
            label: [x, 0.0, 0.0],
            score: s,
        };
        let l = transfer_labels(
            3,
            &[
                c(0, 1.0, 0.5),
                c(0, 2.0, 0.9),
                c(2, f64::NAN, 1.0),
                c(2, 3.0, 0.1),
                c(7, 1.0, 1.0),
            ],
        );
        assert_eq!(l[0][0], 2.0);
        assert!(l[1][0].is_nan());
        assert_eq!(l[2][0], 3.0);
    }
}
