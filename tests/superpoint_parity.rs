//! SuperPoint parity against cvg/LightGlue's `superpoint.py` run in float64 with seeded random
//! weights (`superpoint_lightglue/` of the committed fixture and, when set, of
//! `$DESCSYNTH_REFERENCE`): dense maps and descriptors within 1e-9 relative (f64) / 1e-4 (f32),
//! identical keypoints.

mod common;

use common::{arr, rel_err, Source};
use descsynth::features::superpoint::{SuperPoint, SuperPointConfig};
use descsynth::Real;
use ndarray::Array4;

/// The source's SuperPoint settings (`config.json`: `superpoint`), and the image size (W, H).
fn config(src: &Source) -> (SuperPointConfig, (usize, usize)) {
    let c = src.config();
    let s = &c["superpoint"];
    let u = |k: &str| {
        s[k].as_u64()
            .unwrap_or_else(|| panic!("{src}: superpoint.{k}")) as usize
    };
    let wh = &c["image_size_wh"];
    (
        SuperPointConfig {
            nms_radius: u("nms_radius"),
            remove_borders: u("remove_borders"),
            detection_threshold: s["detection_threshold"].as_f64().unwrap(),
            max_num_keypoints: Some(u("max_num_keypoints")),
        },
        (
            wh[0].as_u64().unwrap() as usize,
            wh[1].as_u64().unwrap() as usize,
        ),
    )
}

fn check<T: Real>(src: &Source, dense_tol: f64, out_tol: f64) {
    let w = src.weights("superpoint_weights_f32.npz");
    let (cfg, size) = config(src);
    let net = SuperPoint::<T>::from_weights(&w, cfg).unwrap();
    for i in 0..2 {
        let z = src.npz(&format!("superpoint_io{i}_f64.npz"));
        let img = arr(&z, "image");
        let img: Array4<T> = img.mapv(T::of).into_dimensionality().unwrap();
        let dense = net.dense(&img).unwrap();
        if i == 0 {
            let maps = [
                ("dense_conv4b", &dense.conv4b),
                ("dense_logits", &dense.logits),
                ("dense_desc_raw", &dense.desc_raw),
            ];
            common::check_dense(src, &z, &maps, dense_tol);
        }
        let kp = net.keypoints_from_dense(&dense, size).unwrap();
        let want_k = arr(&z, "keypoints");
        assert!(
            kp.len() >= 16,
            "{src}: image {i}: only {} keypoints",
            kp.len()
        );
        assert_eq!(
            kp.len(),
            want_k.shape()[1],
            "{src}: image {i}: keypoint count"
        );
        if T::NAME == "f64" {
            let mut same = 0;
            for j in 0..kp.len() {
                if kp.keypoints[[j, 0]].to_f64_lossless() == want_k[[0, j, 0]]
                    && kp.keypoints[[j, 1]].to_f64_lossless() == want_k[[0, j, 1]]
                {
                    same += 1;
                }
            }
            assert_eq!(same, kp.len(), "{src}: image {i}: keypoints differ");
            let e = rel_err(kp.scores.iter().copied(), &arr(&z, "keypoint_scores"));
            assert!(e <= out_tol, "{src}: scores {e:e}");
            let e = rel_err(kp.descriptors.iter().copied(), &arr(&z, "descriptors"));
            eprintln!("{src}: f64 image {i} descriptors: rel err {e:.3e}");
            assert!(e <= out_tol, "{src}: descriptors {e:e}");
        } else {
            // f32: the random-weight scores are nearly uniform (ties at 1e-7), so rounding reorders
            // the top-k; compare the keypoints found in both by position.
            let want_s = arr(&z, "keypoint_scores");
            let want_d = arr(&z, "descriptors");
            let mut common = 0;
            for j in 0..kp.len() {
                let (x, y) = (
                    kp.keypoints[[j, 0]].to_f64_lossless(),
                    kp.keypoints[[j, 1]].to_f64_lossless(),
                );
                let Some(r) = (0..want_k.shape()[1])
                    .find(|&r| want_k[[0, r, 0]] == x && want_k[[0, r, 1]] == y)
                else {
                    continue;
                };
                common += 1;
                let ds = (kp.scores[j].to_f64_lossless() - want_s[[0, r]]).abs();
                assert!(
                    ds <= out_tol * want_s[[0, r]].abs(),
                    "{src}: score {j}: {ds:e}"
                );
                for c in 0..256 {
                    let dd = (kp.descriptors[[j, c]].to_f64_lossless() - want_d[[0, r, c]]).abs();
                    assert!(dd <= out_tol, "{src}: descriptor {j}[{c}]: {dd:e}");
                }
            }
            eprintln!(
                "{src}: f32 image {i}: {common}/{} keypoints in common",
                kp.len()
            );
            assert!(
                common * 10 >= kp.len() * 9,
                "{src}: only {common} keypoints in common"
            );
        }
    }
}

#[test]
fn superpoint_f64_matches_upstream() {
    for src in common::sources("superpoint_lightglue") {
        check::<f64>(&src, 1e-9, 1e-9);
    }
}

#[test]
fn superpoint_f32_matches_upstream() {
    for src in common::sources("superpoint_lightglue") {
        check::<f32>(&src, 1e-4, 1e-4);
    }
}
