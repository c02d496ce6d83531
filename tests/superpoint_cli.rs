//! `descsynth oracle superpoint` and `descsynth oracle xfeat` on the upstream inputs (committed
//! fixture and, when set, `$DESCSYNTH_REFERENCE`), comparing their npz outputs with upstream's
//! arrays; and clear one-line errors for bad input.

mod common;

use descsynth::io::npz::Npz;

fn max_abs_diff(a: &Npz, an: &str, b: &Npz, bn: &str) -> f64 {
    let x = a.get(an).unwrap();
    let y = b.get(bn).unwrap();
    assert_eq!(x.shape(), y.shape(), "{an} vs {bn}");
    x.to_f64_vec()
        .iter()
        .zip(y.to_f64_vec())
        .fold(0.0, |m, (p, q)| m.max((p - q).abs()))
}

/// The keypoints of `got` are upstream's (`want`) exactly, the scores (array `scores`) within
/// 1e-12 and the descriptors within 1e-9.
fn assert_upstream_features(got: &Npz, want: &Npz, scores: &str, src: &common::Source) {
    assert_eq!(
        max_abs_diff(got, "keypoints", want, "keypoints"),
        0.0,
        "{src}"
    );
    assert!(max_abs_diff(got, scores, want, scores) < 1e-12, "{src}");
    assert!(
        max_abs_diff(got, "descriptors", want, "descriptors") < 1e-9,
        "{src}"
    );
}

/// `descsynth oracle <component> --weights W --input IO --output OUT FLAGS`; returns OUT's arrays.
fn oracle(component: &str, weights: &std::path::Path, io: &std::path::Path, flags: &[&str]) -> Npz {
    let tmp = common::tmp_dir(&format!("{component}-cli"));
    let out = tmp.join("out.npz");
    common::run_ok(
        common::oracle(true, [component], io, &out)
            .arg("--weights")
            .arg(weights)
            .args(flags),
    );
    let got = Npz::read(&out).unwrap();
    std::fs::remove_dir_all(&tmp).ok();
    got
}

#[test]
fn oracle_superpoint_reproduces_reference() {
    for src in common::sources("superpoint_lightglue") {
        let tmp = common::tmp_dir("sp-cli-weights");
        let weights = src.weights_file("superpoint_weights_f32.npz", &tmp);
        let max = src.config()["superpoint"]["max_num_keypoints"]
            .as_u64()
            .unwrap()
            .to_string();
        let io = src.path("superpoint_io1_f64.npz");
        let got = oracle("superpoint", &weights, &io, &["--max-keypoints", &max]);
        let want = src.npz("superpoint_io1_f64.npz");
        assert_upstream_features(&got, &want, "keypoint_scores", &src);
        std::fs::remove_dir_all(&tmp).ok();
    }
}

#[test]
fn oracle_xfeat_reproduces_reference() {
    for src in common::sources("xfeat_lighterglue") {
        let top_k = src.config()["xfeat"]["top_k"].as_u64().unwrap().to_string();
        let io = src.path("xfeat_io1_f64.npz");
        let got = oracle(
            "xfeat",
            std::path::Path::new(descsynth::features::XFEAT_WEIGHTS),
            &io,
            &["--top-k", &top_k, "--detection-threshold", "0.05"],
        );
        let want = src.npz("xfeat_io1_f64.npz");
        assert_upstream_features(&got, &want, "scores", &src);
    }
}

#[test]
fn oracle_superpoint_bad_input_is_one_clear_line() {
    let tmp = common::tmp_dir("sp-bad");
    let err = common::run_err(
        common::oracle(
            false,
            ["superpoint"],
            &tmp.join("missing_in.npz"),
            &tmp.join("o.npz"),
        )
        .arg("--weights")
        .arg(tmp.join("missing.npz")),
    );
    assert!(
        err.contains("missing_in.npz") || err.contains("input"),
        "{err}"
    );
    // wrong weights: xfeat weights given to superpoint name the missing tensor
    let mut z = Npz::new();
    z.insert(
        "image",
        descsynth::io::npz::NdArray::f64(&[1, 1, 16, 16], vec![0.5; 256]),
    );
    z.write(&tmp.join("in.npz")).unwrap();
    let err = common::run_err(
        common::oracle(
            false,
            ["superpoint"],
            &tmp.join("in.npz"),
            &tmp.join("o.npz"),
        )
        .arg("--weights")
        .arg(descsynth::features::XFEAT_WEIGHTS),
    );
    assert!(err.contains("conv1a.weight"), "{err}");
    std::fs::remove_dir_all(&tmp).ok();
}
