//! `descsynth run` killed once in each stage (SIGKILL, as a crash or a CI timeout would) and
//! resumed gives the same report as an uninterrupted run: the same counts, label figures,
//! per-query errors and estimated poses, and the same model bits (issue #17, "resumable"). Only
//! wall-clock fields may differ.

use descsynth::scene::{generate, GenerateOptions};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

/// The stages in run order, and the file whose appearance means the stage is well under way
/// (a checkpoint for the trained stages; otherwise the stage folder itself).
const STAGES: [(&str, Option<&str>); 10] = [
    ("frames", None),
    ("labels_real", None),
    ("augment_real", None),
    ("renderer", Some("checkpoint.json")),
    ("poses", None),
    ("synthetic", None),
    ("d2s_baseline", Some("checkpoint.npz")),
    ("d2s_synthesis", Some("checkpoint.npz")),
    ("localize", None),
    ("report", None),
];

fn run_args(root: &Path, out: &Path) -> Vec<String> {
    ["run", "--quiet", "--dataset", "7scenes", "--root"]
        .iter()
        .map(|s| s.to_string())
        .chain([root.display().to_string()])
        .chain(
            [
                "--fraction",
                "100",
                "--preset",
                "ci",
                "--size",
                "160x120",
                "--max-keypoints",
                "256",
                "--nerf-iterations",
                "300",
                "--nerf-size",
                "80x60",
                "--k",
                "2",
                "--n",
                "1",
                "--eta",
                "20",
                "--d2s-iterations",
                "200",
                "--d2s-layers",
                "1",
                "--augment-copies",
                "1",
                "--d2s-eval-every",
                "100",
                "--out",
            ]
            .iter()
            .map(|s| s.to_string()),
        )
        .chain([out.display().to_string()])
        .collect()
}

/// Removes wall-clock fields (and the stage times) so that two reports can be compared.
fn strip_times(v: &mut serde_json::Value) {
    match v {
        serde_json::Value::Object(m) => {
            for k in [
                "seconds",
                "iterations_per_second",
                "median_time_ms",
                "time_ms",
                "rays_per_second",
                "wall_seconds",
                "elapsed_s",
            ] {
                m.remove(k);
            }
            for x in m.values_mut() {
                strip_times(x);
            }
        }
        serde_json::Value::Array(a) => a.iter_mut().for_each(strip_times),
        _ => {}
    }
}

fn report(out: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(out.join("report.json")).expect("report.json");
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    strip_times(&mut v);
    // the output folder is part of nothing in the report, but keep the check honest
    v
}

#[test]
fn killed_in_each_stage_and_resumed_gives_the_same_report() {
    let base: PathBuf =
        std::env::temp_dir().join(format!("descsynth-resume-{}", std::process::id()));
    // a folder left by an earlier failed run under the same process id would hold finished stages
    std::fs::remove_dir_all(&base).ok();
    let root = base.join("room");
    generate(
        &root,
        &GenerateOptions {
            seed: 2,
            train_frames: 5,
            test_frames: 3,
            synthesis_frames: 0,
            width: 160,
            height: 120,
        },
    )
    .unwrap();
    let bin = env!("CARGO_BIN_EXE_descsynth");
    // the uninterrupted run
    let plain = base.join("plain");
    let st = Command::new(bin)
        .args(run_args(&root, &plain))
        .status()
        .unwrap();
    assert!(st.success());
    // the same run, killed once in every stage it can be caught in. One child is followed from
    // stage to stage: a stage that finished between two polls is passed over and the same child is
    // watched in the next one, so that no child runs the remaining stages unobserved.
    let killed = base.join("killed");
    let mut interrupted = Vec::new();
    let mut next = 0;
    while next < STAGES.len() {
        let mut child = Command::new(bin)
            .args(run_args(&root, &killed))
            .spawn()
            .unwrap();
        let mut t = Instant::now();
        loop {
            if next == STAGES.len() {
                assert!(child.wait().unwrap().success(), "run failed after report");
                break;
            }
            let (stage, marker) = STAGES[next];
            let dir = killed.join(stage);
            if dir.join("stage.json").exists() {
                next += 1;
                t = Instant::now();
                continue;
            }
            if let Some(status) = child.try_wait().unwrap() {
                assert!(status.success(), "run failed in {stage}");
                // the child ended between the check above and this one: look at the folder again
                if dir.join("stage.json").exists() {
                    continue;
                }
                panic!("run ended without finishing {stage}");
            }
            let under_way = match marker {
                Some(f) => dir.join(f).exists(),
                None => dir.exists(),
            } || (stage == "report" && killed.join("localize/stage.json").exists());
            if under_way {
                child.kill().unwrap();
                child.wait().unwrap();
                interrupted.push(stage);
                next += 1;
                break;
            }
            assert!(
                t.elapsed() < Duration::from_secs(600),
                "{stage} never started"
            );
            std::thread::sleep(Duration::from_millis(2));
        }
    }
    let st = Command::new(bin)
        .args(run_args(&root, &killed))
        .status()
        .unwrap();
    assert!(st.success());
    // the stages that take long enough to catch must have been interrupted
    for s in ["renderer", "d2s_baseline", "d2s_synthesis"] {
        assert!(
            interrupted.contains(&s),
            "{s} was not interrupted: {interrupted:?}"
        );
    }
    let (a, b) = (report(&plain), report(&killed));
    assert_eq!(a["counts"], b["counts"]);
    assert_eq!(a["baseline"], b["baseline"]);
    assert_eq!(a["synthesis"], b["synthesis"]);
    assert_eq!(a["structure"], b["structure"]);
    assert_eq!(a["stages"], b["stages"], "interrupted in {interrupted:?}");
    assert_eq!(a, b);
    for f in [
        "d2s_baseline/model.npz",
        "d2s_synthesis/model.npz",
        "localize/baseline/poses.txt",
        "localize/synthesis/poses.txt",
        "localize/structure/poses.txt",
    ] {
        assert_eq!(
            std::fs::read(plain.join(f)).unwrap(),
            std::fs::read(killed.join(f)).unwrap(),
            "{f} differs after the interrupted stages {interrupted:?}"
        );
    }
    std::fs::remove_dir_all(&base).ok();
}
