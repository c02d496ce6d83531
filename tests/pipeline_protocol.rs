//! The frame selection of a run (issue: the paper's protocol by default): the dataset's own split
//! with p % of each training sequence, the refusal of a scene without split files, the
//! within-sequence split for one-sequence folders, frame lists in the forms people have, the
//! 12-Scenes split, and the options of `--preset paper`. Scenes are small generated rooms in the
//! 7-Scenes layout, written into temporary folders.

use descsynth::dataset::sevenscenes::{open_7scenes, SevenScenesOptions};
use descsynth::dataset::twelvescenes::open_12scenes;
use descsynth::dataset::Dataset;
use descsynth::pipeline::frames::select_frames;
use descsynth::pipeline::options::*;
use descsynth::scene::{generate, GenerateOptions};
use std::path::{Path, PathBuf};

fn temp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("descsynth-protocol-{name}-{}", std::process::id()));
    if d.exists() {
        std::fs::remove_dir_all(&d).unwrap();
    }
    d
}

/// A room with a training sequence of 8 frames (seq-01) and a test sequence of 6 (seq-02), and
/// seq-01 copied as a second training sequence seq-03 (TrainSplit: sequence1, sequence3).
fn room(dir: &Path) -> Dataset {
    generate(
        dir,
        &GenerateOptions {
            seed: 1,
            train_frames: 8,
            test_frames: 6,
            synthesis_frames: 0,
            width: 32,
            height: 24,
        },
    )
    .unwrap();
    let s3 = dir.join("seq-03");
    std::fs::create_dir_all(&s3).unwrap();
    for e in std::fs::read_dir(dir.join("seq-01")).unwrap() {
        let p = e.unwrap().path();
        std::fs::copy(&p, s3.join(p.file_name().unwrap())).unwrap();
    }
    std::fs::write(dir.join("TrainSplit.txt"), "sequence1\nsequence3\n").unwrap();
    open_7scenes(dir, &SevenScenesOptions::default()).unwrap()
}

fn options(root: &Path, train: TrainSelection, test: TestSelection) -> PipelineOptions {
    let mut o = PipelineOptions::preset(
        PipelinePreset::Ci,
        DataSource::SevenScenes {
            root: root.to_path_buf(),
        },
    );
    o.train = train;
    o.test = test;
    o
}

fn names(ds: &Dataset, ix: &[usize]) -> Vec<String> {
    ix.iter().map(|&i| ds.frames[i].name.clone()).collect()
}

#[test]
fn paper_split_takes_p_percent_of_each_training_sequence_and_tests_on_the_test_sequences() {
    let dir = temp("paper");
    let ds = room(&dir);
    let o = options(
        &dir,
        TrainSelection::Fraction { percent: 50.0 },
        TestSelection::TestSplit { every: 1 },
    );
    let (train, test) = select_frames(&ds, &o).unwrap();
    let f = |s: &str, n: usize| format!("{s}/frame-{n:06}.color.png");
    let want: Vec<String> = ["seq-01", "seq-03"]
        .iter()
        .flat_map(|s| [0, 2, 4, 6].map(|n| f(s, n)))
        .collect();
    assert_eq!(names(&ds, &train), want);
    assert_eq!(
        names(&ds, &test),
        (0..6).map(|n| f("seq-02", n)).collect::<Vec<_>>()
    );
    // every m-th test frame
    let o = options(
        &dir,
        TrainSelection::TrainSplit,
        TestSelection::TestSplit { every: 4 },
    );
    let (train, test) = select_frames(&ds, &o).unwrap();
    assert_eq!(train.len(), 16);
    assert_eq!(names(&ds, &test), vec![f("seq-02", 0), f("seq-02", 4)]);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_scene_without_split_files_is_refused_unless_a_split_is_named() {
    let dir = temp("nosplit");
    let ds = room(&dir);
    std::fs::remove_file(dir.join("TrainSplit.txt")).unwrap();
    std::fs::remove_file(dir.join("TestSplit.txt")).unwrap();
    let o = options(
        &dir,
        TrainSelection::Fraction { percent: 50.0 },
        TestSelection::TestSplit { every: 1 },
    );
    let e = select_frames(&ds, &o).unwrap_err().to_string();
    assert!(
        e.contains("TrainSplit.txt") && e.contains("--split within-sequence"),
        "{e}"
    );
    // by frame number across several sequences is refused too: numbers restart per sequence
    let (train, test) = split_selections(SplitKind::WithinSequence, &o.source);
    let o = options(&dir, train, test);
    let e = select_frames(&ds, &o).unwrap_err().to_string();
    assert!(e.contains("3 sequences"), "{e}");
    // a folder of one sequence: frames 0-399 at 2 % (0, 50, ...) and every 5th of 400-499
    let one = temp("onesequence");
    let s = one.join("seq-01");
    std::fs::create_dir_all(&s).unwrap();
    std::fs::copy(dir.join("intrinsics.txt"), one.join("intrinsics.txt")).unwrap();
    for (k, n) in [0usize, 2, 50, 100, 400, 405, 410, 499].iter().enumerate() {
        for ext in ["color.png", "depth.png", "pose.txt"] {
            std::fs::copy(
                dir.join(format!("seq-01/frame-{:06}.{ext}", k % 8)),
                s.join(format!("frame-{n:06}.{ext}")),
            )
            .unwrap();
        }
    }
    let ds1 = open_7scenes(&one, &SevenScenesOptions::default()).unwrap();
    let (train, test) = split_selections(SplitKind::WithinSequence, &o.source);
    let o = options(&one, train, test);
    let (train, test) = select_frames(&ds1, &o).unwrap();
    let f = |n: usize| format!("seq-01/frame-{n:06}.color.png");
    assert_eq!(names(&ds1, &train), vec![f(0), f(50), f(100)]);
    assert_eq!(names(&ds1, &test), vec![f(400)]);
    std::fs::remove_dir_all(&dir).unwrap();
    std::fs::remove_dir_all(&one).unwrap();
}

#[test]
fn frame_lists_accept_hloc_names_bare_names_and_split_files() {
    let dir = temp("lists");
    let ds = room(&dir);
    let list = dir.join("train_list.txt");
    std::fs::write(
        &list,
        "# a comment\nseq-01/frame-000000.color.png\nseq-01/frame-000003\n./seq-03/frame-000001.color.jpg 1 0 0 0 0 0 0\n",
    )
    .unwrap();
    let split = dir.join("test_split.txt");
    std::fs::write(&split, "sequence2\n").unwrap();
    let o = options(
        &dir,
        TrainSelection::List(list.clone()),
        TestSelection::List(split),
    );
    let (train, test) = select_frames(&ds, &o).unwrap();
    assert_eq!(
        names(&ds, &train),
        vec![
            "seq-01/frame-000000.color.png",
            "seq-01/frame-000003.color.png",
            "seq-03/frame-000001.color.png"
        ]
    );
    assert_eq!(test.len(), 6);
    // a missing frame is an error naming it
    std::fs::write(
        &list,
        "seq-01/frame-000000\nseq-01/frame-000042.color.png\n",
    )
    .unwrap();
    let e = select_frames(&ds, &o).unwrap_err().to_string();
    assert!(
        e.contains("seq-01/frame-000042.color.png") && e.contains("train_list.txt"),
        "{e}"
    );
    // a sequence the dataset does not hold
    std::fs::write(&list, "sequence9\n").unwrap();
    let e = select_frames(&ds, &o).unwrap_err().to_string();
    assert!(e.contains("seq-09"), "{e}");
    // a frame in both selections
    std::fs::write(&list, "seq-02/frame-000001\nseq-01/frame-000000\n").unwrap();
    let e = select_frames(&ds, &o).unwrap_err().to_string();
    assert!(e.contains("training and for testing"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn twelve_scenes_tests_on_sequence0_and_trains_on_the_rest() {
    let fixture = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("fixtures/12scenes_tiny");
    let dir = temp("12scenes");
    std::fs::create_dir_all(dir.join("data")).unwrap();
    std::fs::copy(fixture.join("info.txt"), dir.join("info.txt")).unwrap();
    for e in std::fs::read_dir(fixture.join("data")).unwrap() {
        let p = e.unwrap().path();
        std::fs::copy(&p, dir.join("data").join(p.file_name().unwrap())).unwrap();
    }
    let ds = open_12scenes(&dir).unwrap();
    let source = DataSource::TwelveScenes { root: dir.clone() };
    assert_eq!(paper_train_percent(&source), Some(5.0));
    let mut o = PipelineOptions::preset(PipelinePreset::Ci, source);
    // no split.txt: refused
    let e = select_frames(&ds, &o).unwrap_err().to_string();
    assert!(e.contains("split.txt"), "{e}");
    std::fs::write(
        dir.join("split.txt"),
        "sequence0 [frames=1]  [start=0 ; end=0]\nsequence1 [frames=2]  [start=1 ; end=2]\n",
    )
    .unwrap();
    o.train = TrainSelection::TrainSplit;
    let (train, test) = select_frames(&ds, &o).unwrap();
    assert_eq!(
        names(&ds, &train),
        vec!["data/frame-000001.color.jpg", "data/frame-000002.color.jpg"]
    );
    assert_eq!(names(&ds, &test), vec!["data/frame-000000.color.jpg"]);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn paper_fractions_follow_table_one() {
    let p = |name: &str| {
        paper_train_percent(&DataSource::SevenScenes {
            root: PathBuf::from("/data").join(name),
        })
    };
    for s in [
        "chess",
        "fire",
        "office",
        "redkitchen",
        "RedKitchen",
        "7scenes_redkitchen",
    ] {
        assert_eq!(p(s), Some(1.0), "{s}");
    }
    for s in ["heads", "pumpkin", "Stairs"] {
        assert_eq!(p(s), Some(2.0), "{s}");
    }
    assert_eq!(p("my_room"), None);
    let (train, test) = split_selections(
        SplitKind::Paper,
        &DataSource::SevenScenes {
            root: PathBuf::from("heads"),
        },
    );
    assert_eq!(train, TrainSelection::Fraction { percent: 2.0 });
    assert_eq!(test, TestSelection::TestSplit { every: 1 });
}

#[test]
fn the_paper_preset_is_the_papers_configuration() {
    let source = DataSource::SevenScenes {
        root: PathBuf::from("chess"),
    };
    let o = PipelineOptions::preset(PipelinePreset::Paper, source);
    assert!(matches!(o.features, FeatureKind::SuperPoint { .. }));
    assert_eq!(o.max_keypoints, 2048);
    assert_eq!((o.width, o.height), (640, 480));
    assert_eq!((o.eta, o.k, o.n), (500, 3, 40));
    assert_eq!(o.d2s_layers, 5);
    assert_eq!(o.d2s_preset, descsynth::d2s::train::Preset::Paper);
    assert_eq!(o.d2s_iterations, 1_000_000);
    assert_eq!(o.renderer, RendererKind::Nerf);
    assert_eq!(o.nerf_preset, "quality");
    assert!(!o.reliability_fallback);
    assert_eq!(o.train, TrainSelection::Fraction { percent: 1.0 });
    assert_eq!(o.test, TestSelection::TestSplit { every: 1 });
    // the D2S recipe is upstream's (7 halvings over the run, torch initialisation)
    let cfg = descsynth::pipeline::d2s::d2s_config(&o);
    assert_eq!(cfg.iterations, 1_000_000);
    assert_eq!(cfg.lr_halvings, 7);
    assert_eq!(cfg.num_layers, 5);
    assert_eq!(cfg.lr_hold, 0.0);
    // a run's own number of halvings, and its weight average, replace the preset's and nothing
    // else (each read back and set to the preset's value, the rest must equal the preset's)
    let mut o6 = o.clone();
    o6.d2s_lr_halvings = Some(6);
    let mut cfg6 = descsynth::pipeline::d2s::d2s_config(&o6);
    assert_eq!(std::mem::replace(&mut cfg6.lr_halvings, 7), 6);
    assert_eq!(cfg6, cfg);
    let mut oa = o.clone();
    oa.d2s_weight_average = 0.999;
    let mut cfga = descsynth::pipeline::d2s::d2s_config(&oa);
    assert_eq!(std::mem::take(&mut cfga.weight_average), 0.999);
    assert_eq!(cfga, cfg);
}
