//! `descsynth nerf train | render | eval` on a generated room (std::process::Command on the binary).

mod common;

use common::descsynth as bin;
use std::path::{Path, PathBuf};

/// A generated room under `root` with `train` / `test` frames of `size`.
fn room(root: &std::path::Path, train: usize, test: usize, size: (usize, usize)) -> PathBuf {
    let scene = root.join("room");
    common::generate_room(&scene, train, test, size);
    scene
}

/// A 32x24 room of two training frames and one test frame in a fresh folder, with a frame list
/// naming the two: `(folder, scene, list)`.
fn two_frame_room(tag: &str) -> (PathBuf, PathBuf, PathBuf) {
    let root = common::tmp_dir(tag);
    let scene = room(&root, 2, 1, (32, 24));
    let frames = root.join("frames.txt");
    std::fs::write(&frames, "seq-01/frame-000000\nseq-01/frame-000001\n").unwrap();
    (root, scene, frames)
}

/// `nerf train --preset ci` of the listed frames of `scene` into `out`.
fn ci_train(scene: &Path, frames: &Path, out: &Path) -> std::process::Command {
    let mut c = bin();
    c.args(["nerf", "train", "--preset", "ci", "--scene"])
        .arg(scene)
        .arg("--frames")
        .arg(frames)
        .arg("--out")
        .arg(out);
    c
}

#[test]
fn train_render_eval_on_a_generated_room() {
    let root = common::tmp_dir("nerf-cli");
    let scene = room(&root, 4, 2, (64, 48));
    let frames = root.join("frames.txt");
    std::fs::write(
        &frames,
        (0..4)
            .map(|i| format!("seq-01/frame-{i:06}.color.png\n"))
            .collect::<String>(),
    )
    .unwrap();
    let model = root.join("model");
    // `nerf train` on the room's frames into `model`, with `extra` options
    let train = |extra: &[&str]| {
        bin()
            .args(["--quiet", "nerf", "train"])
            .args(extra)
            .arg("--scene")
            .arg(&scene)
            .arg("--frames")
            .arg(&frames)
            .arg("--out")
            .arg(&model)
            .output()
            .unwrap()
    };
    // a size that is not WxH in 1..=8192 is refused before any work, with the reason
    for bad in ["0x24", "32", "32x9000"] {
        let out = train(&["--size", bad]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            !out.status.success() && err.contains("--size"),
            "{bad}: {err}"
        );
        assert!(!model.exists(), "{bad}");
    }
    // supersampling factors outside 1..=8 are refused before any work, naming the flag
    for flag in ["--eval-supersample", "--train-supersample"] {
        for bad in ["0", "9", "two"] {
            let out = train(&[flag, bad]);
            let err = String::from_utf8_lossy(&out.stderr);
            assert!(
                !out.status.success() && err.contains(flag),
                "{flag} {bad}: {err}"
            );
            assert!(!model.exists(), "{flag} {bad}");
        }
    }
    // a pose file that is missing, or that misses a frame, is refused before any work, naming it
    let partial = root.join("partial_poses.txt");
    std::fs::write(&partial, "seq-01/frame-000000.color.png 1 0 0 0 0 0 0\n").unwrap();
    for (file, why) in [
        (root.join("no_such_poses.txt"), "no_such_poses.txt"),
        (partial.clone(), "no pose for frame seq-01/frame-000001"),
    ] {
        let out = train(&["--scene-poses", file.to_str().unwrap()]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            !out.status.success() && err.contains("--scene-poses") && err.contains(why),
            "{err}"
        );
        assert!(!model.exists());
    }
    let out = train(&[
        "--preset",
        "ci",
        "--iterations",
        "12",
        "--size",
        "32x24",
        "--pixel-jitter",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for f in [
        "model.json",
        "model.npz",
        "train_report.json",
        "checkpoint.npz",
    ] {
        assert!(model.join(f).exists(), "{f} missing");
    }
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(model.join("train_report.json")).unwrap()).unwrap();
    assert_eq!(report["iterations"], 12);
    assert!(report["final_psnr"].as_f64().unwrap() > 0.0);

    // render a pose list with two poses
    let poses = root.join("poses.txt");
    std::fs::write(
        &poses,
        "a/view0.color.png 1 0 0 0 0 0 0\nview1 0.9238795 0 0.3826834 0 0.1 0 0\n",
    )
    .unwrap();
    let rend: PathBuf = root.join("render");
    // `nerf render` of `poses` with `extra` flags into `out`
    let render = |extra: &[&str], out: &std::path::Path| {
        let mut c = bin();
        c.args(["--quiet", "nerf", "render"])
            .args(extra)
            .arg("--model")
            .arg(&model)
            .arg("--poses")
            .arg(&poses)
            .arg("--out")
            .arg(out);
        c
    };
    common::run_ok(&mut render(&[], &rend));
    for bad in ["0", "9", "two"] {
        let err = common::run_err(&mut render(
            &["--supersample", bad],
            &root.join("render_bad"),
        ));
        assert!(
            err.contains("--supersample") && err.contains(bad),
            "{bad}: {err}"
        );
    }
    let img = image::open(rend.join("a/view0.color.png")).unwrap();
    assert_eq!((img.width(), img.height()), (32, 24));
    assert!(rend.join("a/view0.depth.png").exists());
    assert!(rend.join("view1.depth.npy").exists());

    // eval on the test sequence
    let held = root.join("held.txt");
    std::fs::write(
        &held,
        "seq-02/frame-000000.color.png\nseq-02/frame-000001.color.png\n",
    )
    .unwrap();
    // `nerf eval` of the frames listed in `held` with `extra` flags into `dir`
    let run_eval = |extra: &[&str], dir: &std::path::Path| -> std::process::Output {
        bin()
            .args(["--quiet", "nerf", "eval"])
            .args(extra)
            .arg("--model")
            .arg(&model)
            .arg("--scene")
            .arg(&scene)
            .arg("--frames")
            .arg(&held)
            .arg("--out")
            .arg(dir)
            .output()
            .unwrap()
    };
    // a successful run's eval.json
    let eval = |extra: &[&str], dir: &std::path::Path| -> serde_json::Value {
        let out = run_eval(extra, dir);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        serde_json::from_slice(&std::fs::read(dir.join("eval.json")).unwrap()).unwrap()
    };
    let ev = root.join("eval");
    let e = eval(&[], &ev);
    let p = e["mean_psnr"].as_f64().unwrap();
    assert!(p > 5.0 && p < 60.0, "{p}");
    assert_eq!(e["supersample"], 1);
    // the same frames with 2 x 2 rays per pixel
    let e2 = eval(&["--supersample", "2"], &root.join("eval_ss2"));
    assert_eq!(e2["supersample"], 2);
    let p2 = e2["mean_psnr"].as_f64().unwrap();
    assert!(p2 > 5.0 && p2 < 60.0 && p2 != p, "{p2} vs {p}");
    // fewer rendering steps than the model's: recorded, and a different render
    let model_steps = e["render_steps"].as_u64().unwrap();
    assert!(model_steps > 16, "{e}");
    let e16 = eval(&["--render-steps", "16"], &root.join("eval_rs16"));
    assert_eq!(e16["render_steps"], 16);
    assert_ne!(e16["mean_psnr"], e["mean_psnr"]);
    for bad in ["0", "2.5", "many", "16385", "100000000"] {
        let out = run_eval(&["--render-steps", bad], &root.join("eval_rs_bad"));
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            !out.status.success() && err.contains("--render-steps") && err.contains(bad),
            "{bad}: {err}"
        );
        let err = common::run_err(&mut render(
            &["--render-steps", bad],
            &root.join("render_bad"),
        ));
        assert!(err.contains("--render-steps"), "{bad}: {err}");
    }
    let side = image::open(ev.join("seq-02/frame-000000.side.png")).unwrap();
    assert_eq!((side.width(), side.height()), (96, 24));

    // a frame named twice (once without its suffix): an error naming it, not a double count
    std::fs::write(
        &held,
        "seq-02/frame-000000.color.png\nseq-02/frame-000000\n",
    )
    .unwrap();
    let out = run_eval(&[], &ev);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains(
            "frame seq-02/frame-000000 is listed twice (first as seq-02/frame-000000.color.png)"
        ),
        "{err}"
    );
    // a frame that is not in the scene: one clear line, exit code 1
    std::fs::write(&held, "seq-09/frame-000000.color.png\n").unwrap();
    let out = run_eval(&[], &ev);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("seq-09/frame-000000.color.png") && err.lines().count() == 1,
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&root);
}

/// `nerf train` says whether it trains with depth: with the room's depth maps, and without them
/// once they are gone (it used to train without depth and say nothing).
#[test]
fn train_says_whether_the_frames_have_depth() {
    let (root, scene, frames) = two_frame_room("nerf-cli-depth");
    let train = |out: &str| {
        let o = ci_train(&scene, &frames, &root.join(out))
            .args(["--iterations", "1"])
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        String::from_utf8_lossy(&o.stderr).into_owned()
    };
    let err = train("with");
    assert!(err.contains("2 with depth maps"), "{err}");
    for i in 0..2 {
        std::fs::remove_file(scene.join(format!("seq-01/frame-{i:06}.depth.png"))).unwrap();
    }
    let err = train("without");
    assert!(
        err.contains("without depth: none of the frames has a depth map (.depth.png)"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&root);
}

/// `descsynth oracle camera-opt`: the contract of nerfacto's camera optimizer on rays gives the
/// library's bits in float64, agrees in float32, and names a bad input.
#[test]
fn oracle_camera_opt_matches_the_library_and_refuses_bad_input() {
    use descsynth::io::npz::{NdArray, Npz};
    use descsynth::nerf::camera_opt::{apply_to_rays, CameraOptConfig};
    let dir = common::tmp_dir("camopt");
    let adj = vec![
        0.01, -0.02, 0.03, 0.2, -0.1, 0.05, 0.0, 0.0, 0.0, 0.004, 0.0, -0.003,
    ];
    let idx = vec![0i64, 1, 1, 0, 1];
    let v = |k: usize, s: f64| -> Vec<f64> {
        (0..15).map(|i| ((i * k % 7) as f64 - 3.0) * s).collect()
    };
    let (o, d, go, gd) = (v(3, 0.2), v(5, 0.3), v(2, 0.1), v(4, 0.15));
    let mut npz = Npz::new();
    npz.insert("pose_adjustment", NdArray::f64(&[2, 6], adj.clone()));
    npz.insert("camera_indices", NdArray::i64(&[5], idx.clone()));
    npz.insert("origins", NdArray::f64(&[5, 3], o.clone()));
    npz.insert("directions", NdArray::f64(&[5, 3], d.clone()));
    npz.insert("upstream_grad_origins", NdArray::f64(&[5, 3], go.clone()));
    npz.insert(
        "upstream_grad_directions",
        NdArray::f64(&[5, 3], gd.clone()),
    );
    let input = dir.join("in.npz");
    npz.write(&input).unwrap();
    let idx_u: Vec<usize> = idx.iter().map(|i| *i as usize).collect();
    let lib = apply_to_rays(&adj, &CameraOptConfig::so3xr3(), &idx_u, &o, &d, &go, &gd).unwrap();
    for precision in ["f64", "f32"] {
        let out = dir.join(format!("out_{precision}.npz"));
        common::run_ok(&mut common::oracle(
            false,
            ["camera-opt", "--precision", precision],
            &input,
            &out,
        ));
        let r = Npz::read(&out).unwrap();
        let tol = if precision == "f64" { 0.0 } else { 1e-6 };
        for (name, want) in [
            ("grad_pose_adjustment", &lib.grad_pose_adjustment),
            ("directions", &lib.directions),
            ("correction_matrices", &lib.correction_matrices),
            ("grad_regularizer", &lib.grad_regularizer),
        ] {
            let (got, _) = r
                .get_f64(name, &[None, None])
                .or_else(|_| r.get_f64(name, &[None, None, None]))
                .unwrap();
            for (a, b) in got.iter().zip(want.iter()) {
                assert!(
                    (a - b).abs() <= tol * (1.0 + b.abs()),
                    "{precision} {name}: {a} vs {b}"
                );
            }
        }
    }
    // a camera index beyond the adjustments is named
    npz.insert("camera_indices", NdArray::i64(&[5], vec![0, 1, 2, 0, 1]));
    npz.write(&input).unwrap();
    let e = common::run_err(&mut common::oracle(
        false,
        ["camera-opt"],
        &input,
        &dir.join("bad.npz"),
    ));
    assert!(e.contains("camera_indices[2]"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// `nerf train --lr / --lr-final` set the field's learning-rate schedule: the defaults spelled
/// out train the same model bit for bit, another final rate a different one, and a rate that is
/// not finite and positive is refused naming its flag.
#[test]
fn train_takes_the_learning_rate_schedule() {
    let (root, scene, frames) = two_frame_room("nerf-cli-lr");
    let train = |out: &str, extra: &[&str]| {
        ci_train(&scene, &frames, &root.join(out))
            .args(["--quiet", "--iterations", "4"])
            .args(extra)
            .output()
            .unwrap()
    };
    for (out, extra) in [
        ("default", &[][..]),
        ("spelled", &["--lr", "0.01", "--lr-final", "0.001"][..]),
        ("slower", &["--lr-final", "0.005"][..]),
    ] {
        let o = train(out, extra);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    }
    let model = |out: &str| std::fs::read(root.join(out).join("model.npz")).unwrap();
    assert_eq!(model("default"), model("spelled"));
    assert_ne!(model("default"), model("slower"));
    for (flag, bad) in [
        ("--lr", "0"),
        ("--lr", "-1e-2"),
        ("--lr-final", "nan"),
        ("--lr-final", "inf"),
    ] {
        let o = train("bad", &[&format!("{flag}={bad}")]);
        assert!(!o.status.success(), "{flag} {bad} was accepted");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(
            err.contains(&format!("{flag} must be finite and positive")),
            "{flag} {bad}: {err}"
        );
    }
    let _ = std::fs::remove_dir_all(&root);
}
