//! Options of a pipeline run and its presets.

use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// Where the posed RGB-D frames come from.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub enum DataSource {
    /// The procedural room, generated into `OUT/scene` (the demo).
    Synthetic {
        seed: u64,
        train_frames: usize,
        test_frames: usize,
        width: usize,
        height: usize,
    },
    /// A scene in the 7-Scenes layout (also a room written by `descsynth scene generate`).
    SevenScenes { root: PathBuf },
    /// A scene in the 12-Scenes layout.
    TwelveScenes { root: PathBuf },
}

/// How the training frames are chosen.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub enum TrainSelection {
    /// The training split's sequences (`TrainSplit.txt`), all frames.
    TrainSplit,
    /// p percent of the frames of each training-split sequence, uniformly: every round(100/p)-th
    /// frame from the sequence's first (upstream's sampling, [`crate::dataset::subsample`]). The
    /// paper's protocol with p from [`paper_train_percent`].
    Fraction { percent: f64 },
    /// The frames a file lists: frame names (`seq-01/frame-000000.color.png`, with or without the
    /// `.color.*` suffix, a first column of a pose list), or 7-Scenes split lines (`sequence1`:
    /// every frame of `seq-01`).
    List(PathBuf),
    /// Frames whose frame number (see [`crate::dataset::Frame::number`]) lies in `[start, end)` and
    /// is a multiple of `round(100 / percent)` after `start`: "2% of frames 0-399" selects frames
    /// 0, 50, ..., 350 whether the copy holds every frame or only every second one.
    RangeFraction {
        start: usize,
        end: usize,
        percent: f64,
    },
}

/// How the test frames are chosen.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub enum TestSelection {
    /// The test split's sequences, every `every`-th frame.
    TestSplit { every: usize },
    /// The frames a file lists (as [`TrainSelection::List`]).
    List(PathBuf),
    /// Frames whose frame number lies in `[start, end)`, every `every`-th of those present.
    Range {
        start: usize,
        end: usize,
        every: usize,
    },
}

/// Which renderer produces the synthetic views.
#[derive(Clone, Copy, Debug, Serialize, Deserialize, PartialEq, Eq, clap::ValueEnum)]
pub enum RendererKind {
    /// The hash-grid NeRF trained on the training frames (the paper).
    Nerf,
    /// Forward splatting of the training views' RGB-D points (no training).
    Points,
}

/// Where a synthetic keypoint's 3D label comes from.
#[derive(Clone, Copy, Debug, Serialize, Deserialize, PartialEq, Eq, clap::ValueEnum)]
pub enum LabelFrom {
    /// The 3D point of the reference keypoint it matched (the paper's rule).
    Reference,
    /// The rendered depth at the keypoint (only for matched keypoints, for comparability).
    NerfDepth,
}

/// The extractor / matcher pair.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub enum FeatureKind {
    /// XFeat + LighterGlue with the shipped weights.
    XFeat,
    /// SuperPoint + LightGlue with user-supplied weights (the paper's configuration).
    SuperPoint {
        superpoint_weights: PathBuf,
        lightglue_weights: PathBuf,
    },
}

/// Where pose synthesis measures and interpolates translations (paper III-B uses the extrinsic t).
#[derive(Clone, Copy, Debug, Serialize, Deserialize, PartialEq, Eq, clap::ValueEnum)]
pub enum SynthSpace {
    /// The camera-from-world translation t (the paper's equations and the upstream script).
    Extrinsic,
    /// The camera centre (a straight path in the world).
    Center,
}

/// Presets sized for a CPU.
#[derive(Clone, Copy, Debug, Serialize, Deserialize, PartialEq, Eq, clap::ValueEnum)]
pub enum PipelinePreset {
    /// A tiny run for the test suite and CI (minutes on 2 cores).
    Ci,
    /// The demo's default, sized so that D2S converges on 2 cores (docs/components/d2s.md):
    /// 320x240, 512 XFeat keypoints, D2S with 2 GNN layers for 2500 iterations (at 700
    /// iterations, 640x480 and 5 layers, neither model had converged and synthesis did not help;
    /// docs/results/pipeline_demo). Renders the synthetic views with the point-splatting renderer
    /// (`--renderer nerf` trains the NeRF first, docs/PERFORMANCE.md has its cost). On real
    /// Kinect frames also 8 augmented copies of each training image and eta 125 (the paper's
    /// proportion of matches to keypoints; docs/results/pipeline_redkitchen).
    Laptop,
    /// The paper's full configuration (Bui et al., Sec. IV): SuperPoint + LightGlue (user weights)
    /// with 2048 keypoints at 640x480, eta 500, k 3, N 40, the NeRF's `quality` preset at 640x480,
    /// D2S with 5 GNN layers and upstream's initialisation and schedule for 1 000 000 iterations,
    /// the reliability filter without fallback. Days on a CPU.
    Paper,
}

/// How a real scene is split into training and test frames.
#[derive(Clone, Copy, Debug, Serialize, Deserialize, PartialEq, Eq, clap::ValueEnum)]
pub enum SplitKind {
    /// The dataset's own split: training on p % of the frames of the training sequences
    /// (`TrainSplit.txt` of 7-Scenes, every sequence but `sequence0` of 12-Scenes' `split.txt`),
    /// testing on the test sequences.
    Paper,
    /// For a folder holding one sequence: training on 2 % of frames 0-399, testing on every fifth
    /// of frames 400-499 of the same sequence (easier than the paper's cross-sequence protocol).
    WithinSequence,
}

/// The training fraction of the paper's Table I for a scene folder: 1 % for Chess, Fire, Office
/// and RedKitchen, 2 % for Heads, Pumpkin and Stairs (7-Scenes), 5 % for every 12-Scenes scene.
/// The 7-Scenes scene is recognised by the end of the folder name, case-insensitively
/// (`redkitchen`, `7scenes_redkitchen`, `RedKitchen`); `None` for other names.
pub fn paper_train_percent(source: &DataSource) -> Option<f64> {
    match source {
        DataSource::Synthetic { .. } => None,
        DataSource::TwelveScenes { .. } => Some(5.0),
        DataSource::SevenScenes { root } => {
            let name = root.file_name()?.to_string_lossy().to_lowercase();
            let one = ["chess", "fire", "office", "redkitchen"];
            let two = ["heads", "pumpkin", "stairs"];
            if one.iter().any(|s| name.ends_with(s)) {
                Some(1.0)
            } else if two.iter().any(|s| name.ends_with(s)) {
                Some(2.0)
            } else {
                None
            }
        }
    }
}

/// The selections of `split` for `source`. The paper split of a 7-Scenes folder whose name is
/// not one of the seven scenes takes 1 %; give the fraction explicitly for such folders.
pub fn split_selections(split: SplitKind, source: &DataSource) -> (TrainSelection, TestSelection) {
    match split {
        SplitKind::Paper => (
            TrainSelection::Fraction {
                percent: paper_train_percent(source).unwrap_or(1.0),
            },
            TestSelection::TestSplit { every: 1 },
        ),
        SplitKind::WithinSequence => (
            TrainSelection::RangeFraction {
                start: 0,
                end: 400,
                percent: 2.0,
            },
            TestSelection::Range {
                start: 400,
                end: 500,
                every: 5,
            },
        ),
    }
}

/// Everything that determines a run.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct PipelineOptions {
    pub source: DataSource,
    pub train: TrainSelection,
    pub test: TestSelection,
    /// Resolution every stage works at (images are resized from the dataset's).
    pub width: usize,
    pub height: usize,
    pub features: FeatureKind,
    /// Keypoints per image (top-k by score).
    pub max_keypoints: usize,
    pub renderer: RendererKind,
    /// NeRF preset and iteration count.
    pub nerf_preset: String,
    pub nerf_iterations: usize,
    /// Resolution the NeRF trains at (it renders at `width x height`).
    pub nerf_width: usize,
    pub nerf_height: usize,
    /// Depth supervision weight of the NeRF (0: off).
    pub nerf_depth_weight: f64,
    /// Pose synthesis: k nearest neighbours, N poses per pair, interpolation space, dedup.
    pub k: usize,
    pub n: usize,
    pub space: SynthSpace,
    pub dedup: bool,
    /// Minimum number of matches with a reference frame for a synthetic view to be kept.
    pub eta: usize,
    pub label_from: LabelFrom,
    /// The label-agreement filter ([`crate::pipeline::labels::drop_disagreeing_labels`]): a
    /// synthetic keypoint whose two labellings (the reference keypoint's 3D point and the
    /// rendered depth's) lie farther apart than this many centimetres is left unlabelled. `None`
    /// (and absent in options written before it): every label is kept, the paper's rule.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub label_agreement_cm: Option<f64>,
    /// D2S: the preset whose initialisation and schedule both models use, iterations, learning
    /// rate, layers, heads.
    pub d2s_preset: crate::d2s::train::Preset,
    pub d2s_iterations: u64,
    pub d2s_lr: f64,
    /// Images per D2S step ([`crate::d2s::train::TrainConfig::batch_images`]; absent in options
    /// written before it: 1).
    #[serde(default = "one_image")]
    pub d2s_batch: usize,
    /// D2S training descriptor noise ([`crate::d2s::train::TrainConfig::descriptor_noise`]; absent
    /// in options written before it, and left out when 0: none).
    #[serde(default, skip_serializing_if = "crate::d2s::train::is_zero")]
    pub d2s_descriptor_noise: f64,
    /// Halvings of the D2S learning rate over the run after the preset's hold
    /// ([`crate::d2s::train::TrainConfig::lr_halvings`]); `None` (and absent in options written
    /// before it): the preset's.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub d2s_lr_halvings: Option<u64>,
    /// Decay of the exponential moving average of the D2S weights that both models are evaluated
    /// with ([`crate::d2s::train::TrainConfig::weight_average`]; absent in options written before
    /// it, and left out when 0: the raw weights).
    #[serde(default, skip_serializing_if = "crate::d2s::train::is_zero")]
    pub d2s_weight_average: f64,
    pub d2s_layers: usize,
    pub d2s_heads: usize,
    /// PnP: reprojection threshold (px) and reliability filter.
    pub pnp_threshold: f64,
    pub min_reliability: f64,
    /// When fewer than [`crate::pipeline::localize::MIN_RELIABLE`] keypoints pass the reliability
    /// filter, use that many most reliable ones instead (counted per query in the report); off,
    /// such a query is localised from the keypoints that pass (and fails below 4).
    pub reliability_fallback: bool,
    /// DSAC*-style augmented copies of the real training images for both D2S models
    /// ([`crate::d2s::augment`]; `copies` 0: none, upstream's 7-Scenes default).
    #[serde(default)]
    pub augment: crate::d2s::augment::AugmentConfig,
    /// Also localise the test frames structure-based ([`crate::pipeline::localize`]: matched to
    /// every training frame, 3D points from registered depth, PnP-RANSAC), the figure D2S is
    /// measured against. Costs one match per test and training frame pair.
    #[serde(default)]
    pub structure_reference: bool,
    /// Localise the test frames every this many D2S iterations during training and record the
    /// curve (`heldout_curve.json` of the D2S stages and `d2s_curves.png`; 0: off). For plots
    /// only: the model of a run never depends on it.
    #[serde(default)]
    pub d2s_eval_every: u64,
    /// Poses of the scene's frames from a pose file instead of the scene's own
    /// ([`crate::dataset::Dataset::use_pose_file`]: e.g. 7-Scenes' SfM pseudo ground truth), for
    /// every stage; absent in options written before it, and left out when unset.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scene_poses: Option<std::path::PathBuf>,
    pub seed: u64,
}

/// Whether `source` holds real Kinect RGB-D frames (7-Scenes, 12-Scenes) rather than a room that
/// `descsynth scene generate` wrote (a 7-Scenes-layout folder with its own `intrinsics.txt`).
/// Real frames get the real-data defaults: the NeRF's
/// [`crate::nerf::train::TrainOptions::apply_real_data_defaults`] and, in the laptop preset, D2S
/// augmentation, the paper's eta proportion and the real-data D2S recipe (one layer, lr 2e-3,
/// descriptor noise, 5000 iterations; docs/components/d2s.md).
pub fn is_real_data(source: &DataSource) -> bool {
    match source {
        DataSource::Synthetic { .. } => false,
        DataSource::SevenScenes { root } => !root
            .join(crate::dataset::sevenscenes::INTRINSICS_FILE)
            .exists(),
        DataSource::TwelveScenes { .. } => true,
    }
}

/// Augmented copies per real training image in the laptop preset on real data: at the same
/// 2500 iterations, 8 copies halve the baseline's median error on RedKitchen
/// (docs/components/d2s.md).
pub const LAPTOP_REAL_AUGMENT_COPIES: usize = 8;

/// The laptop preset's eta on real data: the paper's proportion of matches to keypoints
/// (500 of 2048, about a quarter) at its 512 keypoints.
pub const LAPTOP_REAL_ETA: usize = 125;

/// GNN layers of the laptop preset's D2S on real data. With one layer (and the learning rate and
/// descriptor noise below) the baseline halves its median error on a RedKitchen split no recipe
/// was chosen on, 39.1 cm -> 20.2 cm at the same 2500 iterations (docs/components/d2s.md,
/// "Descriptor noise"); on the generated room the preset keeps two.
pub const LAPTOP_REAL_D2S_LAYERS: usize = 1;

/// D2S iterations of the laptop preset on real data (2500 on the generated room). At 5000 the
/// recipe's synthesis model localises RedKitchen's queries from 16 map frames at 11.3 cm / 2.8 deg
/// (baseline 14.9 cm), and the whole run takes about 40 minutes on 2 cores; with 8 map frames the
/// extra iterations neither help nor hurt the translation (docs/components/d2s.md).
pub const LAPTOP_REAL_D2S_ITERATIONS: u64 = 5000;

/// Adam learning rate of the laptop preset's D2S on real data (the presets' 5e-4 elsewhere).
pub const LAPTOP_REAL_D2S_LR: f64 = 2e-3;

/// Standard deviation of the Gaussian noise added to each training descriptor (then
/// renormalised) by the laptop preset's D2S on real data: the regression has to be smooth at the
/// scale by which a descriptor changes between viewpoints ([`crate::d2s::train::TrainConfig`]).
pub const LAPTOP_REAL_D2S_DESCRIPTOR_NOISE: f64 = 0.06;

impl PipelineOptions {
    /// The options of `preset` for `source` (selections as the preset's defaults).
    pub fn preset(preset: PipelinePreset, source: DataSource) -> PipelineOptions {
        let synthetic = matches!(source, DataSource::Synthetic { .. });
        let (train, test) = if synthetic {
            (
                TrainSelection::TrainSplit,
                TestSelection::TestSplit { every: 1 },
            )
        } else {
            split_selections(SplitKind::Paper, &source)
        };
        let real = is_real_data(&source);
        // the CI preset; the others state where they differ from it
        let ci = PipelineOptions {
            source,
            train,
            test,
            width: 320,
            height: 240,
            features: FeatureKind::XFeat,
            max_keypoints: 512,
            renderer: RendererKind::Nerf,
            nerf_preset: "ci".into(),
            nerf_iterations: 400,
            nerf_width: 160,
            nerf_height: 120,
            nerf_depth_weight: 0.1,
            k: 2,
            n: 2,
            space: SynthSpace::Extrinsic,
            dedup: true,
            eta: 100,
            label_from: LabelFrom::Reference,
            label_agreement_cm: None,
            d2s_preset: crate::d2s::train::Preset::Ci,
            d2s_iterations: 300,
            d2s_lr: 5e-4,
            d2s_batch: 1,
            d2s_descriptor_noise: 0.0,
            d2s_lr_halvings: None,
            d2s_weight_average: 0.0,
            d2s_layers: 2,
            d2s_heads: 4,
            pnp_threshold: 12.0,
            min_reliability: 0.6,
            reliability_fallback: true,
            augment: crate::d2s::augment::AugmentConfig::default(),
            structure_reference: true,
            d2s_eval_every: 0,
            scene_poses: None,
            seed: 0,
        };
        match preset {
            PipelinePreset::Ci => ci,
            PipelinePreset::Laptop => {
                let room = PipelineOptions {
                    renderer: RendererKind::Points,
                    nerf_preset: "laptop".into(),
                    nerf_iterations: 2000,
                    nerf_width: 320,
                    nerf_height: 240,
                    k: 3,
                    n: 4,
                    dedup: false,
                    eta: 250,
                    d2s_iterations: 2500,
                    ..ci
                };
                if real {
                    room.with_laptop_real_data_recipe()
                } else {
                    room
                }
            }
            PipelinePreset::Paper => PipelineOptions {
                width: 640,
                height: 480,
                features: FeatureKind::SuperPoint {
                    superpoint_weights: PathBuf::from(PAPER_SUPERPOINT_WEIGHTS),
                    lightglue_weights: PathBuf::from(PAPER_LIGHTGLUE_WEIGHTS),
                },
                max_keypoints: 2048,
                nerf_preset: "quality".into(),
                nerf_iterations: 20_000,
                nerf_width: 640,
                nerf_height: 480,
                k: 3,
                n: 40,
                dedup: false,
                eta: 500,
                d2s_preset: crate::d2s::train::Preset::Paper,
                d2s_iterations: crate::d2s::train::Preset::Paper.config().iterations,
                d2s_layers: 5,
                reliability_fallback: false,
                structure_reference: false,
                ..ci
            },
        }
    }

    /// The laptop preset's changes on real frames: D2S augmentation, the paper's eta proportion
    /// and the real-data D2S recipe (the `LAPTOP_REAL_*` constants above).
    fn with_laptop_real_data_recipe(self) -> PipelineOptions {
        PipelineOptions {
            eta: LAPTOP_REAL_ETA,
            d2s_iterations: LAPTOP_REAL_D2S_ITERATIONS,
            d2s_layers: LAPTOP_REAL_D2S_LAYERS,
            d2s_lr: LAPTOP_REAL_D2S_LR,
            d2s_descriptor_noise: LAPTOP_REAL_D2S_DESCRIPTOR_NOISE,
            augment: crate::d2s::augment::AugmentConfig {
                copies: LAPTOP_REAL_AUGMENT_COPIES,
                ..self.augment
            },
            ..self
        }
    }
}

/// The SuperPoint weight file `--preset paper` names unless told otherwise (upstream's release name).
pub const PAPER_SUPERPOINT_WEIGHTS: &str = "superpoint_v1.pth";
/// The SuperPoint-LightGlue weight file `--preset paper` names unless told otherwise.
pub const PAPER_LIGHTGLUE_WEIGHTS: &str = "superpoint_lightglue.pth";

fn one_image() -> usize {
    1
}
