//! `descsynth run`: the pipeline on a dataset (7-Scenes, 12-Scenes or a generated room).

use anyhow::{bail, Context};
use descsynth::pipeline::options::*;
use std::path::{Path, PathBuf};

/// Options shared by `demo` and `run`.
#[derive(clap::Args, Debug)]
pub struct Common {
    /// Redo every stage even when its outputs exist.
    #[arg(long)]
    pub force: bool,
    /// Renderer of the synthetic views.
    #[arg(long, value_enum)]
    pub renderer: Option<RendererKind>,
    /// Source of the synthetic keypoints' 3D labels.
    #[arg(long, value_enum)]
    pub label_from: Option<LabelFrom>,
    /// Extractor / matcher: `xfeat` (shipped weights) or `superpoint` (needs both weight paths).
    #[arg(long, default_value = "xfeat")]
    pub features: String,
    /// SuperPoint weights (`superpoint_v1.pth` or converted).
    #[arg(long)]
    pub superpoint_weights: Option<PathBuf>,
    /// SuperPoint-LightGlue weights.
    #[arg(long)]
    pub lightglue_weights: Option<PathBuf>,
    /// Minimum matches with a reference for a synthetic view to be kept.
    #[arg(long)]
    pub eta: Option<usize>,
    /// Neighbours per training pose in pose synthesis.
    #[arg(long)]
    pub k: Option<usize>,
    /// Synthesised poses per pair.
    #[arg(long)]
    pub n: Option<usize>,
    /// D2S training iterations.
    #[arg(long)]
    pub d2s_iterations: Option<u64>,
    /// NeRF training iterations.
    #[arg(long)]
    pub nerf_iterations: Option<usize>,
    /// Keypoints per image.
    #[arg(long)]
    pub max_keypoints: Option<usize>,
    /// Resolution every stage works at, `WxH` (images are resized from the dataset's; the demo
    /// also renders its room at this size).
    #[arg(long, value_parser = super::scene::parse_size)]
    pub size: Option<(usize, usize)>,
    /// D2S GNN layers (upstream 5).
    #[arg(long)]
    pub d2s_layers: Option<usize>,
    /// Seed of every random choice.
    #[arg(long)]
    pub seed: Option<u64>,
}

impl Common {
    /// Applies the overrides to `o`.
    pub fn apply(&self, o: &mut PipelineOptions) -> anyhow::Result<()> {
        if let Some(r) = self.renderer {
            o.renderer = r;
        }
        if let Some(l) = self.label_from {
            o.label_from = l;
        }
        o.features = match self.features.as_str() {
            "xfeat" => FeatureKind::XFeat,
            "superpoint" => match (&self.superpoint_weights, &self.lightglue_weights) {
                (Some(s), Some(l)) => FeatureKind::SuperPoint {
                    superpoint_weights: s.clone(),
                    lightglue_weights: l.clone(),
                },
                _ => bail!(
                    "--features superpoint needs --superpoint-weights and --lightglue-weights"
                ),
            },
            other => bail!("unknown --features '{other}' (xfeat, superpoint)"),
        };
        macro_rules! set {
            ($f:ident) => {
                if let Some(v) = self.$f {
                    o.$f = v;
                }
            };
        }
        set!(eta);
        set!(k);
        set!(n);
        set!(d2s_iterations);
        set!(nerf_iterations);
        set!(max_keypoints);
        set!(d2s_layers);
        set!(seed);
        if let Some((w, h)) = self.size {
            o.width = w;
            o.height = h;
        }
        Ok(())
    }
}

/// Dataset kinds of `descsynth run`.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum DatasetKind {
    #[value(name = "7scenes")]
    SevenScenes,
    #[value(name = "12scenes")]
    TwelveScenes,
    Synthetic,
}

/// Arguments of `descsynth run`.
#[derive(clap::Args, Debug)]
pub struct Args {
    #[arg(long, value_enum)]
    pub dataset: DatasetKind,
    /// Dataset root (holds the scene folders), or the scene folder itself without --scene.
    #[arg(long)]
    pub root: PathBuf,
    /// Scene folder name under the root.
    #[arg(long)]
    pub scene: Option<String>,
    /// Percent of training frames (uniform subsampling per sequence, upstream protocol).
    #[arg(long)]
    pub fraction: Option<f64>,
    /// File listing the training frames (overrides --fraction).
    #[arg(long)]
    pub train_list: Option<PathBuf>,
    /// File listing the test frames.
    #[arg(long)]
    pub test_list: Option<PathBuf>,
    #[arg(long)]
    pub out: PathBuf,
    #[arg(long, value_enum, default_value = "laptop")]
    pub preset: PipelinePreset,
    #[command(flatten)]
    pub common: Common,
}

/// Runs `descsynth run`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let root = match &args.scene {
        Some(s) => args.root.join(s),
        None => args.root.clone(),
    };
    if !root.is_dir() {
        bail!("{}: not a folder", root.display());
    }
    let source = match args.dataset {
        DatasetKind::SevenScenes | DatasetKind::Synthetic => DataSource::SevenScenes { root },
        DatasetKind::TwelveScenes => DataSource::TwelveScenes { root },
    };
    let synthetic_layout = matches!(args.dataset, DatasetKind::Synthetic);
    let mut o = PipelineOptions::preset(args.preset, source);
    if synthetic_layout {
        o.train = TrainSelection::TrainSplit;
        o.test = TestSelection::TestSplit { every: 1 };
    }
    if let Some(p) = args.fraction {
        o.train = match o.train {
            TrainSelection::RangeFraction { start, end, .. } => TrainSelection::RangeFraction {
                start,
                end,
                percent: p,
            },
            _ => TrainSelection::Fraction { percent: p },
        };
    }
    if let Some(l) = &args.train_list {
        o.train = TrainSelection::List(l.clone());
    }
    if let Some(l) = &args.test_list {
        o.test = TestSelection::List(l.clone());
    }
    args.common.apply(&mut o)?;
    execute(&o, &args.out, args.common.force)
}

/// Runs the pipeline and prints the result table.
pub fn execute(o: &PipelineOptions, out: &Path, force: bool) -> anyhow::Result<()> {
    let rep = descsynth::pipeline::run::run_pipeline(o, out, force)
        .with_context(|| format!("pipeline run in {}", out.display()))?;
    let c = &rep.counts;
    println!(
        "training frames {}, synthesised poses {}, kept views {} (eta {}), labelled keypoints real {} / synthetic {}",
        c.training_frames, c.synthesised_poses, c.kept_views, o.eta, c.real_labelled_keypoints, c.synthetic_labelled_keypoints
    );
    print!("{}", rep.table());
    println!("report: {}", out.join("report.md").display());
    Ok(())
}
