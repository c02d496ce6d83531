//! `descsynth features extract` and `descsynth features match` on upstream's XFeat frames
//! (committed fixture: procedural-room frames; with `$DESCSYNTH_REFERENCE`: 7-Scenes frames):
//! XFeat keypoints as upstream (top k), LighterGlue matches as upstream.

mod common;

use descsynth::io::npz::{NdArray, Npz};
use std::path::Path;

/// Writes upstream's keypoint set `side` in the `features` file layout.
fn keypoint_file(z: &Npz, side: usize, path: &Path) {
    let mut w = Npz::new();
    let k = z.get(&format!("keypoints{side}")).unwrap();
    w.insert(
        "keypoints",
        NdArray::f64(&[k.shape()[0], 2], k.to_f64_vec()),
    );
    let d = z.get(&format!("descriptors{side}")).unwrap();
    w.insert("descriptors", NdArray::f64(d.shape(), d.to_f64_vec()));
    let size = z.get("image_size").unwrap().to_f64_vec();
    w.insert("image_size", NdArray::f64(&[2], size));
    w.write(path).unwrap();
}

#[test]
fn match_and_extract_reproduce_upstream() {
    for src in common::sources("xfeat_lighterglue") {
        let tmp = common::tmp_dir("feat-cli");
        let io = src.npz("lighterglue_io_f64.npz");
        let (a, b, out) = (tmp.join("a.npz"), tmp.join("b.npz"), tmp.join("m.npz"));
        keypoint_file(&io, 0, &a);
        keypoint_file(&io, 1, &b);
        let matcher = || {
            let mut c = common::descsynth();
            c.args(["--quiet", "features", "match", "--precision", "f64", "--a"])
                .arg(&a);
            c
        };
        // f64 with float64 keypoints: the normalisation is not float32 here, so compare matches only
        let o = matcher().output().unwrap();
        assert!(!o.status.success(), "missing arguments must fail");
        common::run_ok(matcher().arg("--b").arg(&b).arg("--out").arg(&out));
        let m = Npz::read(&out).unwrap();
        let want = io.get("matches0").unwrap().to_i64_vec().unwrap();
        let count = want.iter().filter(|&&j| j >= 0).count();
        assert!(count > 0, "{src}: upstream found no match");
        assert_eq!(
            m.get("matches0").unwrap().to_i64_vec().unwrap(),
            want,
            "{src}"
        );
        assert_eq!(m.get("matches").unwrap().shape(), vec![count, 2], "{src}");

        // extract: XFeat top k on image 0 as upstream
        let x = src.npz("xfeat_io0_f64.npz");
        let rgb = x.get("image_rgb_u8").unwrap();
        let (h, w) = (rgb.shape()[0] as u32, rgb.shape()[1] as u32);
        let bytes: Vec<u8> = rgb.to_f64_vec().into_iter().map(|v| v as u8).collect();
        let img = image::RgbImage::from_raw(w, h, bytes).unwrap();
        let png = tmp.join("frame.png");
        img.save(&png).unwrap();
        let kp = tmp.join("kp.npz");
        let top_k = src.config()["xfeat"]["top_k"].as_u64().unwrap();
        common::run_ok(
            common::descsynth()
                .args(["--quiet", "features", "extract", "--precision", "f64"])
                .arg("--max-keypoints")
                .arg(top_k.to_string())
                .arg("--image")
                .arg(&png)
                .arg("--out")
                .arg(&kp),
        );
        let got = Npz::read(&kp).unwrap();
        let gk = got.get("keypoints").unwrap().to_f64_vec();
        let wk = x.get("keypoints").unwrap().to_f64_vec();
        assert_eq!(gk.len(), wk.len(), "{src}");
        let worst = gk
            .iter()
            .zip(&wk)
            .map(|(g, w)| (g - w).abs())
            .fold(0.0, f64::max);
        assert!(worst < 1e-3, "{src}: keypoints differ by {worst}");
        assert_eq!(
            got.get("descriptors").unwrap().shape(),
            vec![wk.len() / 2, 64],
            "{src}"
        );
        std::fs::remove_dir_all(&tmp).ok();
    }
}
