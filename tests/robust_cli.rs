//! Bad and unusual input through the command line: each gives one `error:` line on stderr and exit
//! code 1 (never a panic, exit code 101), naming what is supported.

mod common;

use std::path::{Path, PathBuf};
use std::process::Output;

fn manifest() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// Runs descsynth with `args`; asserts exit code 1 and one `error:` line, and returns it.
fn fails(args: &[&str]) -> String {
    let o: Output = common::descsynth()
        .arg("--quiet")
        .args(args)
        .output()
        .expect("cannot start descsynth");
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert_eq!(o.status.code(), Some(1), "{args:?}: {err}");
    assert!(!err.contains("panicked"), "{args:?}: {err}");
    let lines: Vec<&str> = err.lines().collect();
    assert_eq!(lines.len(), 1, "{args:?}: {err}");
    assert!(lines[0].starts_with("error: "), "{args:?}: {err}");
    lines[0].to_string()
}

fn golden(component: &str, file: &str) -> PathBuf {
    manifest()
        .join("fixtures/golden/seed0")
        .join(component)
        .join(file)
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn hash_grid_resolution_beyond_the_supported_bound_is_an_error() {
    let tmp = common::tmp_dir("robust-hashgrid");
    let input = golden("hashgrid", "input.npz");
    let out = tmp.join("out.npz");
    let e = fails(&[
        "oracle",
        "hashgrid",
        "--input",
        s(&input),
        "--output",
        s(&out),
        "--levels",
        "4",
        "--log2-table",
        "10",
        "--max-res",
        "1e30",
    ]);
    assert!(
        e.contains("max_res must be at most 2097152 (2^21), got 1000000000000000000000000000000"),
        "{e}"
    );
}

/// Runs descsynth with `args`; asserts success.
fn ok(args: &[&str]) {
    let mut c = common::descsynth();
    c.arg("--quiet").args(args);
    common::run_ok(&mut c);
}

/// The stderr of a failing `run --preset ci --renderer points --size 64x48` on the room `scene`.
fn fails_ci_run(scene: &Path, out: &Path) -> String {
    fails(&[
        "run",
        "--dataset",
        "synthetic",
        "--root",
        s(scene),
        "--out",
        s(out),
        "--preset",
        "ci",
        "--renderer",
        "points",
        "--size",
        "64x48",
    ])
}

/// Generates a 64x48 room with `train` training and `test` test frames in `dir`.
fn generate_room(dir: &Path, train: usize, test: usize) {
    common::generate_room(dir, train, test, (64, 48));
}

/// A generated room of four 64x48 training frames and a NeRF trained on them for two steps at
/// 32x24: (scene folder, model folder, a one-pose list).
fn tiny_nerf(tmp: &Path) -> (PathBuf, PathBuf, PathBuf) {
    let scene = tmp.join("scene");
    generate_room(&scene, 4, 1);
    let frames = tmp.join("frames.txt");
    std::fs::write(
        &frames,
        "seq-01/frame-000000\nseq-01/frame-000001\nseq-01/frame-000002\n",
    )
    .unwrap();
    let model = tmp.join("model");
    ok(&[
        "nerf",
        "train",
        "--scene",
        s(&scene),
        "--frames",
        s(&frames),
        "--out",
        s(&model),
        "--preset",
        "ci",
        "--iterations",
        "2",
        "--size",
        "32x24",
    ]);
    let poses = tmp.join("poses.txt");
    std::fs::write(&poses, "a 1 0 0 0 0 0 0\n").unwrap();
    (scene, model, poses)
}

#[test]
fn edited_nerf_model_files_are_errors_not_panics_or_nan_renders() {
    let tmp = common::tmp_dir("robust-nerf-model");
    let (_, model, poses) = tiny_nerf(&tmp);
    let meta: serde_json::Value =
        serde_json::from_slice(&std::fs::read(model.join("model.json")).unwrap()).unwrap();
    let npz = std::fs::read(model.join("model.npz")).unwrap();
    type Edit = fn(&mut serde_json::Value);
    let cases: [(&str, Edit, &str); 9] = [
        // once a remainder by zero in the hash (panic)
        (
            "max_res",
            |m| m["field"]["grid"]["max_res"] = 1e30.into(),
            "max_res must be at most 2097152 (2^21), got 1000000000000000000000000000000",
        ),
        // once renders of NaN colour and depth
        (
            "size",
            |m| m["scene"]["size"] = 0.0.into(),
            "scene cube must have finite corner and positive finite size",
        ),
        (
            "negative size",
            |m| m["scene"]["size"] = (-1.0).into(),
            "scene cube must have finite corner and positive finite size",
        ),
        (
            "march steps",
            |m| m["sampler"]["march_steps"] = 0.into(),
            "sampler.march_steps must be at least 1",
        ),
        (
            "near",
            |m| m["sampler"]["near"] = (-1.0).into(),
            "sampler.near must be finite and >= 0, got -1",
        ),
        (
            "occupancy",
            |m| m["occupancy_res"] = 100000.into(),
            "occupancy_res must be in 1..=1024, got 100000",
        ),
        (
            "background",
            |m| m["background"] = serde_json::json!([5.0, -1.0, 0.5]),
            "background must be an RGB colour in [0, 1], got [5.0, -1.0, 0.5]",
        ),
        (
            "train pose",
            |m| m["train_poses"] = serde_json::json!([[0, 0, 0, 0, 0, 0, 0]]),
            "train_poses[0] must be finite with a unit quaternion",
        ),
        // once reported as a problem of the pose list
        (
            "camera width",
            |m| m["camera"]["width"] = 0.into(),
            "camera of the training views: ",
        ),
    ];
    for (i, (what, edit, want)) in cases.iter().enumerate() {
        let dir = tmp.join(format!("edited{i}"));
        std::fs::create_dir_all(&dir).unwrap();
        let mut m = meta.clone();
        edit(&mut m);
        std::fs::write(dir.join("model.json"), serde_json::to_vec(&m).unwrap()).unwrap();
        std::fs::write(dir.join("model.npz"), &npz).unwrap();
        let out = tmp.join(format!("render{i}"));
        let e = fails(&[
            "nerf",
            "render",
            "--model",
            s(&dir),
            "--poses",
            s(&poses),
            "--out",
            s(&out),
        ]);
        assert!(e.contains(want), "{what}: {e}");
        assert!(e.contains("model.json"), "{what}: {e}");
    }
    // a non-finite occupancy density in model.npz (once a render of NaN everywhere)
    let dir = tmp.join("edited_npz");
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::copy(model.join("model.json"), dir.join("model.json")).unwrap();
    let mut z = descsynth::io::npz::Npz::read(&model.join("model.npz")).unwrap();
    let n = z.get("occupancy_density").unwrap().shape()[0];
    z.insert(
        "occupancy_density",
        descsynth::io::npz::NdArray::f32(&[n], vec![f32::NAN; n]),
    );
    z.write(&dir.join("model.npz")).unwrap();
    let e = fails(&[
        "nerf",
        "render",
        "--model",
        s(&dir),
        "--poses",
        s(&poses),
        "--out",
        s(&tmp.join("render_npz")),
    ]);
    assert!(
        e.contains("model.npz: occupancy_density is not finite at cell 0"),
        "{e}"
    );
}

#[test]
fn an_error_line_names_each_cause_once() {
    // the library's errors carry their source in their own text; the line once repeated it
    // ("...: File exists (os error 17): File exists (os error 17)")
    let tmp = common::tmp_dir("robust-error-line");
    let file = tmp.join("a-file");
    std::fs::write(&file, "").unwrap();
    let e = fails(&[
        "d2s",
        "train",
        "--data",
        s(&tmp.join("absent")),
        "--out",
        s(&tmp),
    ]);
    assert_eq!(e.matches("(os error").count(), 1, "{e}");
    assert!(e.contains("absent/index.json"), "{e}");
    let poses = tmp.join("poses.txt");
    std::fs::write(&poses, "a 1 0 0 0 0 0 0\nb 1 0 0 0 1 0 0\n").unwrap();
    let e = fails(&[
        "poses",
        "synth",
        "--poses",
        s(&poses),
        "--out",
        s(&file.join("synth.txt")),
    ]);
    assert_eq!(e.matches("(os error").count(), 1, "{e}");
    let e = fails(&[
        "localize",
        "evaluate",
        "--estimates",
        s(&poses),
        "--truth",
        s(&poses),
        "--out",
        s(&file),
    ]);
    assert_eq!(e.matches("(os error").count(), 1, "{e}");
}

#[test]
fn d2s_localize_rejects_thresholds_that_fail_every_query() {
    // a threshold of 0 or a reliability filter above 1 once localised none of the queries and
    // reported it as a result
    let tmp = common::tmp_dir("robust-d2s-localize");
    let base = |extra: &[&str]| {
        let mut args = vec![
            "d2s",
            "localize",
            "--model",
            s(&tmp.join("model.npz")),
            "--data",
            s(&tmp),
            "--out",
            s(&tmp.join("out")),
        ]
        .into_iter()
        .map(String::from)
        .collect::<Vec<_>>();
        args.extend(extra.iter().map(|a| a.to_string()));
        fails(&args.iter().map(String::as_str).collect::<Vec<_>>())
    };
    assert_eq!(
        base(&["--threshold", "0"]),
        "error: --threshold 0 is not a positive number"
    );
    assert_eq!(
        base(&["--threshold=-5"]),
        "error: --threshold -5 is not a positive number"
    );
    assert_eq!(
        base(&["--min-reliability", "2"]),
        "error: --min-reliability 2 is not in [0, 1]"
    );
    assert_eq!(
        base(&["--min-reliability", "nan"]),
        "error: --min-reliability NaN is not in [0, 1]"
    );
}

/// The error line of a `run --preset ci --dry-run` on the room with `flag` added.
fn fails_dry_run(tag: &str, flag: &[&str]) -> String {
    let tmp = common::tmp_dir(tag);
    let (root, out) = (tmp.clone(), tmp.join("run"));
    let mut args = vec!["run", "--dataset", "synthetic", "--root", s(&root)];
    args.extend(["--out", s(&out), "--preset", "ci", "--dry-run"]);
    args.extend(flag);
    fails(&args)
}

#[test]
fn run_rejects_zero_keypoints_per_image_up_front() {
    let e = fails_dry_run("robust-max-keypoints", &["--max-keypoints", "0"]);
    assert_eq!(e, "error: --max-keypoints must be at least 1");
}

#[test]
fn run_rejects_a_weight_average_decay_outside_the_unit_interval() {
    for bad in ["1", "1.5", "-0.2", "NaN"] {
        let flag = format!("--d2s-weight-average={bad}");
        let e = fails_dry_run("robust-weight-average", &[&flag]);
        assert_eq!(
            e,
            format!("error: --d2s-weight-average {bad} is not 0 or a decay in (0, 1)")
        );
    }
}

/// Every D2S option that training would refuse is refused up front by its flag, before the
/// stages before D2S run.
#[test]
fn run_rejects_bad_d2s_options_up_front() {
    for (flag, message) in [
        ("--d2s-lr=0", "--d2s-lr 0 is not a positive number"),
        ("--d2s-lr=-1e-3", "--d2s-lr -0.001 is not a positive number"),
        ("--d2s-batch=0", "--d2s-batch 0 is not at least 1"),
        (
            "--d2s-descriptor-noise=-0.5",
            "--d2s-descriptor-noise -0.5 is not a number >= 0",
        ),
        ("--d2s-iterations=0", "--d2s-iterations 0 is not at least 1"),
    ] {
        let e = fails_dry_run("robust-d2s-options", &[flag]);
        assert_eq!(e, format!("error: {message}"), "{flag}");
    }
}

#[test]
fn a_featureless_training_frame_is_named_with_what_to_do() {
    // once "seq-01/frame-000001.color.png: empty keypoint set", from reading back the D2S set
    let tmp = common::tmp_dir("robust-flat-frame");
    let scene = tmp.join("scene");
    generate_room(&scene, 3, 1);
    image::RgbImage::from_pixel(64, 48, image::Rgb([128, 128, 128]))
        .save(scene.join("seq-01/frame-000001.color.png"))
        .unwrap();
    let e = fails_ci_run(&scene, &tmp.join("run"));
    assert!(
        e.contains(
            "training frame seq-01/frame-000001.color.png: the extractor found no keypoints in it \
             at 64x48"
        ),
        "{e}"
    );
    assert!(e.contains("leave it out of the training frames"), "{e}");
}

#[test]
fn thread_counts_beyond_the_supported_bound_are_a_usage_error() {
    // --threads 100000 once spent minutes starting OS threads before any work
    let tmp = common::tmp_dir("robust-threads");
    let poses = tmp.join("poses.txt");
    std::fs::write(&poses, "a 1 0 0 0 0 0 0\nb 1 0 0 0 1 0 0\n").unwrap();
    let out = tmp.join("synth.txt");
    let run = |threads: &str| {
        common::descsynth()
            .args(["--quiet", "--threads", threads, "poses", "synth", "--poses"])
            .arg(&poses)
            .arg("--out")
            .arg(&out)
            .output()
            .unwrap()
    };
    let o = run("100000");
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("'100000' is not a thread count in 0..=1024 (0: all cores)"),
        "{err}"
    );
    for ok in ["0", "1", "1024"] {
        let o = run(ok);
        assert!(
            o.status.success(),
            "--threads {ok}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
    }
}

#[test]
fn training_frames_without_valid_depth_are_named_as_the_cause() {
    // once "output_init label-mean needs at least one labelled keypoint", a D2S setting the user
    // never chose, when every depth map was zero
    let tmp = common::tmp_dir("robust-zero-depth");
    let scene = tmp.join("scene");
    generate_room(&scene, 3, 1);
    for i in 0..3 {
        image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::new(64, 48)
            .save(scene.join(format!("seq-01/frame-{i:06}.depth.png")))
            .unwrap();
    }
    let e = fails_ci_run(&scene, &tmp.join("run"));
    assert!(
        e.contains("no keypoint of the 3 training frames got a 3D label"),
        "{e}"
    );
    assert!(e.contains("check the frames' .depth.png files"), "{e}");
}

#[test]
fn a_frame_listed_twice_is_an_error() {
    // a repeated test frame was localised twice and counted twice in the medians
    let tmp = common::tmp_dir("robust-repeated-frame");
    let scene = tmp.join("scene");
    generate_room(&scene, 3, 2);
    let test = tmp.join("test.txt");
    std::fs::write(
        &test,
        "seq-02/frame-000001\nseq-02/frame-000000\nseq-02/frame-000001.color.png\n",
    )
    .unwrap();
    let e = fails(&[
        "run",
        "--dataset",
        "synthetic",
        "--root",
        s(&scene),
        "--test-list",
        s(&test),
        "--out",
        s(&tmp.join("run")),
        "--preset",
        "ci",
        "--renderer",
        "points",
        "--size",
        "64x48",
    ]);
    assert!(
        e.contains("selects frame seq-02/frame-000001.color.png more than once"),
        "{e}"
    );
}
