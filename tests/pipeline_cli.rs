//! `descsynth run` as a user calls it: the options its flags produce (`--dry-run`), the paper
//! preset, and the clear refusals (a scene without split files, SuperPoint without weights, a
//! folder whose training fraction the paper does not give).

use descsynth::scene::{generate, GenerateOptions};
use serde_json::{json, Value};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn descsynth(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_descsynth"))
        .args(args)
        .output()
        .expect("running descsynth")
}

/// A generated room in a folder called `name` (7-Scenes layout with split files).
fn room(name: &str) -> PathBuf {
    let dir = std::env::temp_dir()
        .join(format!("descsynth-cli-{}", std::process::id()))
        .join(name);
    if !dir.join("TrainSplit.txt").exists() {
        generate(
            &dir,
            &GenerateOptions {
                seed: 1,
                train_frames: 4,
                test_frames: 2,
                synthesis_frames: 0,
                width: 32,
                height: 24,
            },
        )
        .unwrap();
    }
    dir
}

fn dry_run(root: &Path, extra: &[&str]) -> serde_json::Value {
    let out = root.join("out");
    let mut args = vec![
        "run",
        "--dataset",
        "7scenes",
        "--root",
        root.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--dry-run",
    ];
    args.extend_from_slice(extra);
    let o = descsynth(&args);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    serde_json::from_slice(&o.stdout).expect("options JSON")
}

/// Asserts each `(JSON pointer, value)` of `want` in the options `o`.
fn expect(o: &Value, want: &[(&str, Value)]) {
    for (path, value) in want {
        assert_eq!(o.pointer(path), Some(value), "{path}");
    }
}

fn stderr_of_failed(args: &[&str]) -> String {
    let o = descsynth(args);
    assert!(!o.status.success(), "expected a failure of {args:?}");
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// The error of `run` on the 7-Scenes folder `root` with the flags `extra`, which must fail.
fn run_refused(root: &str, out: &str, extra: &[&str]) -> String {
    let mut args = vec!["run", "--dataset", "7scenes", "--root", root, "--out", out];
    args.extend_from_slice(extra);
    stderr_of_failed(&args)
}

#[test]
fn paper_preset_flags_and_protocol() {
    let chess = room("chess");
    let o = dry_run(
        &chess,
        &[
            "--preset",
            "paper",
            "--superpoint-weights",
            "sp.pth",
            "--lightglue-weights",
            "lg.pth",
        ],
    );
    expect(
        &o,
        &[
            ("/eta", json!(500)),
            ("/k", json!(3)),
            ("/n", json!(40)),
            ("/max_keypoints", json!(2048)),
            ("/width", json!(640)),
            ("/height", json!(480)),
            ("/d2s_layers", json!(5)),
            ("/d2s_preset", json!("Paper")),
            ("/d2s_iterations", json!(1_000_000)),
            ("/features/SuperPoint/superpoint_weights", json!("sp.pth")),
            ("/train/Fraction/percent", json!(1.0)),
            ("/test/TestSplit/every", json!(1)),
            ("/reliability_fallback", json!(false)),
        ],
    );
    // every parameter has its flag
    let o = dry_run(
        &chess,
        &[
            "--preset",
            "ci",
            "--fraction",
            "25",
            "--test-every",
            "3",
            "--eta",
            "7",
            "--k",
            "2",
            "--n",
            "5",
            "--max-keypoints",
            "100",
            "--size",
            "64x48",
            "--nerf-preset",
            "laptop",
            "--nerf-size",
            "32x24",
            "--nerf-iterations",
            "9",
            "--d2s-preset",
            "laptop",
            "--d2s-layers",
            "3",
            "--pnp-threshold",
            "8",
            "--min-reliability",
            "0.4",
            "--reliability-fallback",
            "false",
        ],
    );
    expect(
        &o,
        &[
            ("/train/Fraction/percent", json!(25.0)),
            ("/test/TestSplit/every", json!(3)),
            ("/eta", json!(7)),
            ("/k", json!(2)),
            ("/n", json!(5)),
            ("/max_keypoints", json!(100)),
            ("/width", json!(64)),
            ("/height", json!(48)),
            ("/nerf_preset", json!("laptop")),
            ("/nerf_width", json!(32)),
            ("/nerf_iterations", json!(9)),
            ("/d2s_preset", json!("Laptop")),
            ("/d2s_iterations", json!(20_000)),
            ("/d2s_layers", json!(3)),
            ("/pnp_threshold", json!(8.0)),
            ("/min_reliability", json!(0.4)),
            ("/reliability_fallback", json!(false)),
            ("/features", json!("XFeat")),
        ],
    );
    // the within-sequence split is named explicitly
    let o = dry_run(&chess, &["--split", "within-sequence", "--test-every", "2"]);
    assert_eq!(o["train"]["RangeFraction"]["end"], 400);
    assert_eq!(o["test"]["Range"]["every"], 2);
}

#[test]
fn clear_refusals() {
    let chess = room("fire");
    let out = chess.join("out");
    let (root, out) = (chess.to_str().unwrap(), out.to_str().unwrap());
    let e = run_refused(root, out, &["--preset", "paper"]);
    assert!(e.contains("--superpoint-weights"), "{e}");
    let other = room("my_room");
    let e = run_refused(other.to_str().unwrap(), out, &[]);
    assert!(e.contains("--fraction"), "{e}");
    // a scene without split files is refused before any work
    let bare = room("office");
    std::fs::remove_file(bare.join("TrainSplit.txt")).ok();
    std::fs::remove_file(bare.join("TestSplit.txt")).ok();
    let e = stderr_of_failed(&[
        "--quiet",
        "run",
        "--dataset",
        "7scenes",
        "--root",
        bare.to_str().unwrap(),
        "--out",
        out,
    ]);
    assert!(
        e.contains("TrainSplit.txt") && e.contains("--split within-sequence"),
        "{e}"
    );
    let e = run_refused(root, out, &["--min-reliability", "2"]);
    assert!(e.contains("--min-reliability"), "{e}");
    for bad in ["0", "-3", "nan", "inf"] {
        let e = run_refused(root, out, &[&format!("--label-agreement-cm={bad}")]);
        assert!(e.contains("--label-agreement-cm"), "{bad}: {e}");
    }
}

/// The label-agreement filter is off unless asked for, and then in the options in centimetres.
#[test]
fn label_agreement_flag() {
    let root = room("chess");
    let o = dry_run(&root, &[]);
    assert_eq!(o.pointer("/label_agreement_cm"), None, "{o}");
    let o = dry_run(&root, &["--label-agreement-cm", "10"]);
    expect(&o, &[("/label_agreement_cm", json!(10.0))]);
}

/// The laptop preset on real Kinect frames (a 7-Scenes folder without the generator's
/// `intrinsics.txt`) adds D2S augmentation and takes the paper's eta proportion; on a generated
/// room it keeps the room's values. Flags override both.
#[test]
fn laptop_preset_real_data_defaults() {
    let room_dir = room("real-defaults-room");
    let o = dry_run(&room_dir, &["--fraction", "100"]);
    assert_eq!(o["eta"], 250);
    assert_eq!(o["augment"]["copies"], 0);
    assert_eq!(o["structure_reference"], true);
    assert_eq!(o["d2s_layers"], 2);
    assert_eq!(o["d2s_lr"], 5e-4);
    assert_eq!(o["d2s_iterations"], 2500);
    assert!(o.get("d2s_descriptor_noise").is_none(), "{o}");
    let kinect = room("real-defaults-kinect");
    std::fs::remove_file(kinect.join("intrinsics.txt")).ok();
    let o = dry_run(&kinect, &["--fraction", "100"]);
    assert_eq!(o["eta"], 125);
    assert_eq!(o["augment"]["copies"], 8);
    assert_eq!(o["augment"]["max_rotation_deg"], 30.0);
    assert_eq!(o["d2s_layers"], 1);
    assert_eq!(o["d2s_iterations"], 5000);
    assert_eq!(o["d2s_lr"], 2e-3);
    assert_eq!(o["d2s_descriptor_noise"], 0.06);
    // the preset's learning-rate halvings unless named (and then no key in options.json)
    assert!(o.get("d2s_lr_halvings").is_none(), "{o}");
    // the last step's weights unless an average is named (and then no key in options.json)
    assert!(o.get("d2s_weight_average").is_none(), "{o}");
    // the scene's own poses unless a pose file is named (and then no key in options.json)
    assert!(o.get("scene_poses").is_none(), "{o}");
    let o = dry_run(
        &kinect,
        &[
            "--fraction",
            "100",
            "--augment-copies",
            "2",
            "--eta",
            "300",
            "--d2s-eval-every",
            "500",
            "--d2s-layers",
            "2",
            "--d2s-lr",
            "0.0005",
            "--d2s-descriptor-noise",
            "0",
            "--d2s-lr-halvings",
            "6",
            "--d2s-weight-average",
            "0.999",
            "--scene-poses",
            "pgt.txt",
        ],
    );
    assert_eq!(o["d2s_lr_halvings"], 6);
    assert_eq!(o["d2s_weight_average"], 0.999);
    assert_eq!(o["scene_poses"], "pgt.txt");
    assert_eq!(
        (o["eta"].clone(), o["augment"]["copies"].clone()),
        (300.into(), 2.into())
    );
    assert_eq!(o["d2s_eval_every"], 500);
    assert_eq!(
        (o["d2s_layers"].clone(), o["d2s_lr"].clone()),
        (2.into(), 5e-4.into())
    );
    assert!(o.get("d2s_descriptor_noise").is_none(), "{o}");
    // the paper preset keeps upstream's 7-Scenes configuration: no augmentation, no reference
    let o = dry_run(
        &kinect,
        &[
            "--fraction",
            "100",
            "--preset",
            "paper",
            "--superpoint-weights",
            "a.pth",
            "--lightglue-weights",
            "b.pth",
        ],
    );
    assert_eq!(o["augment"]["copies"], 0);
    assert_eq!(o["structure_reference"], false);
    let e = stderr_of_failed(&[
        "run",
        "--dataset",
        "7scenes",
        "--root",
        kinect.to_str().unwrap(),
        "--out",
        kinect.join("o").to_str().unwrap(),
        "--fraction",
        "100",
        "--d2s-lr=-1",
        "--dry-run",
    ]);
    assert!(e.contains("--d2s-lr"), "{e}");
}
