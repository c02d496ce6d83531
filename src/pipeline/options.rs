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
    /// Every round(100/p)-th frame of each training sequence from frame 0 (the upstream protocol).
    Fraction { percent: f64 },
    /// Frame names listed in a file.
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
    /// Frame names listed in a file.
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
    /// (`--renderer nerf` trains the NeRF first, docs/PERFORMANCE.md has its cost).
    Laptop,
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
    /// D2S: iterations, learning rate, layers, heads, seed.
    pub d2s_iterations: u64,
    pub d2s_lr: f64,
    pub d2s_layers: usize,
    pub d2s_heads: usize,
    /// PnP: reprojection threshold (px) and reliability filter.
    pub pnp_threshold: f64,
    pub min_reliability: f64,
    pub seed: u64,
}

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
            (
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
            )
        };
        match preset {
            PipelinePreset::Ci => PipelineOptions {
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
                d2s_iterations: 300,
                d2s_lr: 5e-4,
                d2s_layers: 2,
                d2s_heads: 4,
                pnp_threshold: 12.0,
                min_reliability: 0.6,
                seed: 0,
            },
            PipelinePreset::Laptop => PipelineOptions {
                source,
                train,
                test,
                width: 320,
                height: 240,
                features: FeatureKind::XFeat,
                max_keypoints: 512,
                renderer: RendererKind::Points,
                nerf_preset: "laptop".into(),
                nerf_iterations: 2000,
                nerf_width: 320,
                nerf_height: 240,
                nerf_depth_weight: 0.1,
                k: 3,
                n: 4,
                space: SynthSpace::Extrinsic,
                dedup: false,
                eta: 250,
                label_from: LabelFrom::Reference,
                d2s_iterations: 2500,
                d2s_lr: 5e-4,
                d2s_layers: 2,
                d2s_heads: 4,
                pnp_threshold: 12.0,
                min_reliability: 0.6,
                seed: 0,
            },
        }
    }
}
