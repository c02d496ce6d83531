//! `descsynth run`: the pipeline on a dataset (7-Scenes, 12-Scenes or a generated room).

use anyhow::{bail, Context};
use descsynth::pipeline::options::*;
use std::path::{Path, PathBuf};

/// Extractor / matcher pairs of the command line.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum FeatureChoice {
    /// XFeat + LighterGlue with the shipped weights.
    Xfeat,
    /// SuperPoint + LightGlue (needs --superpoint-weights and --lightglue-weights).
    Superpoint,
}

/// Options shared by `demo` and `run`: each overrides the preset's value.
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
    /// Leave a synthetic keypoint unlabelled when its two labellings (the reference keypoint's 3D
    /// point and the rendered depth's) lie farther apart than this many centimetres: a wrong
    /// match or a badly rendered part of the view (off by default: the paper keeps every label).
    #[arg(long)]
    pub label_agreement_cm: Option<f64>,
    /// Extractor / matcher (default: the preset's; `paper` uses SuperPoint + LightGlue).
    #[arg(long, value_enum)]
    pub features: Option<FeatureChoice>,
    /// SuperPoint weights (`superpoint_v1.pth` or converted).
    #[arg(long)]
    pub superpoint_weights: Option<PathBuf>,
    /// SuperPoint-LightGlue weights.
    #[arg(long)]
    pub lightglue_weights: Option<PathBuf>,
    /// Minimum matches with a reference for a synthetic view to be kept (paper: 500).
    #[arg(long)]
    pub eta: Option<usize>,
    /// Neighbours per training pose in pose synthesis (paper: 3).
    #[arg(long)]
    pub k: Option<usize>,
    /// Synthesised poses per pair (paper: 40).
    #[arg(long)]
    pub n: Option<usize>,
    /// D2S training preset: initialisation and learning-rate schedule of both models; also sets
    /// the iterations to the preset's unless --d2s-iterations is given.
    #[arg(long, value_enum)]
    pub d2s_preset: Option<descsynth::d2s::train::Preset>,
    /// D2S training iterations (both models).
    #[arg(long)]
    pub d2s_iterations: Option<u64>,
    /// D2S GNN layers (upstream 5).
    #[arg(long)]
    pub d2s_layers: Option<usize>,
    /// NeRF preset (ci, laptop, quality).
    #[arg(long)]
    pub nerf_preset: Option<String>,
    /// NeRF training iterations.
    #[arg(long)]
    pub nerf_iterations: Option<usize>,
    /// Resolution the NeRF trains at, `WxH` (it renders at --size).
    #[arg(long, value_parser = super::scene::parse_size)]
    pub nerf_size: Option<(usize, usize)>,
    /// Keypoints per image (paper: 2048).
    #[arg(long)]
    pub max_keypoints: Option<usize>,
    /// Resolution every stage works at, `WxH` (images are resized from the dataset's; the demo
    /// also renders its room at this size).
    #[arg(long, value_parser = super::scene::parse_size)]
    pub size: Option<(usize, usize)>,
    /// PnP-RANSAC reprojection threshold in pixels.
    #[arg(long)]
    pub pnp_threshold: Option<f64>,
    /// D2S reliability filter: keypoints with r below this are not used for PnP.
    #[arg(long)]
    pub min_reliability: Option<f64>,
    /// When fewer than 64 keypoints pass the reliability filter, use the 64 most reliable instead
    /// (`true` / `false`; each such query is named in the report).
    #[arg(long)]
    pub reliability_fallback: Option<bool>,
    /// D2S base learning rate (both models; upstream 5e-4).
    #[arg(long)]
    pub d2s_lr: Option<f64>,
    /// D2S images per training step (both models; the paper: 4). The images of a step run in
    /// parallel and their gradients are averaged.
    #[arg(long)]
    pub d2s_batch: Option<usize>,
    /// D2S training descriptor noise for both models: the standard deviation of the Gaussian noise
    /// added to each descriptor component before renormalising (0: none, upstream).
    #[arg(long)]
    pub d2s_descriptor_noise: Option<f64>,
    /// Halvings of the D2S learning rate, spread evenly over the run after the preset's hold at
    /// the base rate (both models; default: the preset's, 3 for ci and laptop, upstream's 7 for
    /// paper).
    #[arg(long)]
    pub d2s_lr_halvings: Option<u64>,
    /// Evaluate both D2S models with the exponential moving average of their weights, of this
    /// decay in (0, 1), e.g. 0.999 (0: the last step's weights, upstream).
    #[arg(long)]
    pub d2s_weight_average: Option<f64>,
    /// DSAC*-style augmented copies of each real training image for both D2S models (scale
    /// 2/3-3/2, roll +-30 deg, brightness and contrast 0.02; 0: none, upstream's 7-Scenes default).
    #[arg(long)]
    pub augment_copies: Option<usize>,
    /// Also localise the test frames structure-based (matched to every training frame, 3D points
    /// from registered depth, PnP-RANSAC): the reference D2S is measured against (`true` /
    /// `false`; default on except for the paper preset, where it costs a match per frame pair).
    #[arg(long)]
    pub structure_reference: Option<bool>,
    /// Localise the test frames every this many D2S iterations and plot loss and error against
    /// iterations (`d2s_curves.png`; 0: off). The models do not depend on it.
    #[arg(long)]
    pub d2s_eval_every: Option<u64>,
    /// Poses of the scene's frames from a pose file (`name qw qx qy qz tx ty tz [f]`, colour camera,
    /// camera-from-world; e.g. a 7-Scenes scene's `pgt_sfm.txt`, the SfM pseudo ground truth of
    /// Brachmann et al. 2021), mapped into the scene's metric frame by a similarity fitted to its
    /// own camera centres. Every stage uses them: the NeRF's training poses, the 3D labels from
    /// depth, and the test frames' ground truth. Default: the scene's own poses.
    #[arg(long)]
    pub scene_poses: Option<PathBuf>,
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
        if let Some(cm) = self.label_agreement_cm {
            if !(cm.is_finite() && cm > 0.0) {
                bail!("--label-agreement-cm {cm} is not a positive distance");
            }
            o.label_agreement_cm = Some(cm);
        }
        let choice = self.features.unwrap_or(match o.features {
            FeatureKind::XFeat => FeatureChoice::Xfeat,
            FeatureKind::SuperPoint { .. } => FeatureChoice::Superpoint,
        });
        o.features = match choice {
            FeatureChoice::Xfeat => FeatureKind::XFeat,
            FeatureChoice::Superpoint => {
                match (&self.superpoint_weights, &self.lightglue_weights) {
                    (Some(s), Some(l)) => FeatureKind::SuperPoint {
                        superpoint_weights: s.clone(),
                        lightglue_weights: l.clone(),
                    },
                    _ => bail!(
                    "SuperPoint + LightGlue (--features superpoint, or the paper preset) needs \
                     --superpoint-weights and --lightglue-weights"
                ),
                }
            }
        };
        if let Some(p) = self.d2s_preset {
            o.d2s_preset = p;
            o.d2s_iterations = p.config().iterations;
        }
        if let Some(p) = &self.nerf_preset {
            p.parse::<descsynth::nerf::train::Preset>()
                .map_err(|e| anyhow::anyhow!("--nerf-preset: {e}"))?;
            o.nerf_preset = p.clone();
        }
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
        set!(pnp_threshold);
        set!(min_reliability);
        set!(reliability_fallback);
        set!(seed);
        set!(d2s_lr);
        set!(d2s_batch);
        set!(d2s_descriptor_noise);
        set!(d2s_weight_average);
        if let Some(h) = self.d2s_lr_halvings {
            o.d2s_lr_halvings = Some(h);
        }
        set!(structure_reference);
        set!(d2s_eval_every);
        if let Some(c) = self.augment_copies {
            o.augment.copies = c;
        }
        if let Some(p) = &self.scene_poses {
            o.scene_poses = Some(p.clone());
        }
        if o.max_keypoints == 0 {
            bail!("--max-keypoints must be at least 1");
        }
        // the D2S stages would refuse these only after the NeRF, rendering and matching stages
        if let Err(p) = descsynth::pipeline::d2s::d2s_config(o).check() {
            match p.field {
                "lr_hold" => bail!("the D2S preset's {p}"),
                f => bail!(
                    "--d2s-{} {} is not {}",
                    super::d2s::flag_of(f),
                    p.value,
                    p.expected
                ),
            }
        }
        if let Some((w, h)) = self.size {
            o.width = w;
            o.height = h;
        }
        if let Some((w, h)) = self.nerf_size {
            o.nerf_width = w;
            o.nerf_height = h;
        }
        if !(o.min_reliability.is_finite() && (0.0..=1.0).contains(&o.min_reliability)) {
            bail!("--min-reliability {} is not in [0, 1]", o.min_reliability);
        }
        if !(o.pnp_threshold.is_finite() && o.pnp_threshold > 0.0) {
            bail!(
                "--pnp-threshold {} is not a positive number",
                o.pnp_threshold
            );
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
    /// A room written by `descsynth scene generate` (7-Scenes layout; trains on all its training
    /// frames unless --fraction is given).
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
    /// The training / test split. `paper` (default): the dataset's split files (7-Scenes
    /// `TrainSplit.txt` / `TestSplit.txt`, 12-Scenes `split.txt`); a scene without them is refused.
    /// `within-sequence`: for a folder holding one sequence, train on 2 % of frames 0-399 and test
    /// on every fifth of frames 400-499 of it.
    #[arg(long, value_enum, default_value = "paper")]
    pub split: SplitKind,
    /// Train on exactly this percentage of the frames of each training sequence, taken uniformly
    /// (every round(100/p)-th frame from the sequence's first). Default with the paper split: the
    /// paper's Table I (1 % for Chess, Fire, Office, RedKitchen; 2 % for Heads, Pumpkin, Stairs;
    /// 5 % for 12-Scenes).
    #[arg(long)]
    pub fraction: Option<f64>,
    /// Test on every m-th frame of the test sequences (default: all of them).
    #[arg(long)]
    pub test_every: Option<usize>,
    /// File listing the training frames (overrides --fraction): frame names as hloc writes them
    /// (`seq-01/frame-000000.color.png`), without the `.color.*` suffix, or the lines of a 7-Scenes
    /// `TrainSplit.txt` (`sequence1`: every frame of seq-01).
    #[arg(long)]
    pub train_list: Option<PathBuf>,
    /// File listing the test frames (same forms as --train-list).
    #[arg(long)]
    pub test_list: Option<PathBuf>,
    #[arg(long)]
    pub out: PathBuf,
    /// `laptop` (a CPU-sized run), `ci` (minutes) or `paper` (the paper's full configuration:
    /// SuperPoint 2048 keypoints at 640x480, eta 500, k 3, N 40, D2S 5 layers with upstream's
    /// schedule; days on a CPU).
    #[arg(long, value_enum, default_value = "laptop")]
    pub preset: PipelinePreset,
    /// Print the options of the run as JSON (as `options.json` would hold them) and stop.
    #[arg(long)]
    pub dry_run: bool,
    #[command(flatten)]
    pub common: Common,
}

/// The options `descsynth run` runs with.
pub fn options(args: &Args) -> anyhow::Result<PipelineOptions> {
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
    let mut o = PipelineOptions::preset(args.preset, source);
    let (train, test) = split_selections(args.split, &o.source);
    o.train = train;
    o.test = test;
    let synthetic_layout = matches!(args.dataset, DatasetKind::Synthetic);
    match args.split {
        SplitKind::Paper => {
            if let Some(p) = args.fraction {
                o.train = TrainSelection::Fraction { percent: p };
            } else if synthetic_layout {
                o.train = TrainSelection::TrainSplit;
            } else if paper_train_percent(&o.source).is_none() && args.train_list.is_none() {
                bail!(
                    "{} is not one of the 7-Scenes scenes, so the paper's training fraction is \
                     unknown: give --fraction (percent of each training sequence)",
                    root_of(&o.source).display()
                );
            }
            if let Some(m) = args.test_every {
                if m == 0 {
                    bail!("--test-every must be at least 1");
                }
                o.test = TestSelection::TestSplit { every: m };
            }
        }
        SplitKind::WithinSequence => {
            if let Some(p) = args.fraction {
                o.train = TrainSelection::RangeFraction {
                    start: 0,
                    end: 400,
                    percent: p,
                };
            }
            if let Some(m) = args.test_every {
                if m == 0 {
                    bail!("--test-every must be at least 1");
                }
                o.test = TestSelection::Range {
                    start: 400,
                    end: 500,
                    every: m,
                };
            }
        }
    }
    if let Some(l) = &args.train_list {
        o.train = TrainSelection::List(l.clone());
    }
    if let Some(l) = &args.test_list {
        o.test = TestSelection::List(l.clone());
    }
    args.common.apply(&mut o)?;
    Ok(o)
}

fn root_of(source: &DataSource) -> &Path {
    match source {
        DataSource::SevenScenes { root } | DataSource::TwelveScenes { root } => root,
        DataSource::Synthetic { .. } => Path::new("scene"),
    }
}

/// Runs `descsynth run`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let o = options(&args)?;
    if args.dry_run {
        println!("{}", serde_json::to_string_pretty(&o)?);
        return Ok(());
    }
    execute(&o, &args.out, args.common.force)
}

/// Runs the pipeline and prints the result table, and every warning of the report to stderr.
pub fn execute(o: &PipelineOptions, out: &Path, force: bool) -> anyhow::Result<()> {
    let rep = descsynth::pipeline::run::run_pipeline(o, out, force)
        .with_context(|| format!("pipeline run in {}", out.display()))?;
    let c = &rep.counts;
    println!(
        "training frames {}, synthesised poses {}, kept views {} (eta {}), labelled keypoints real {} / synthetic {}",
        c.training_frames, c.synthesised_poses, c.kept_views, o.eta, c.real_labelled_keypoints, c.synthetic_labelled_keypoints
    );
    print!("{}", rep.table());
    println!("{}", rep.d2s_budget);
    for w in &rep.warnings {
        eprintln!("WARNING: {w}");
    }
    println!("report: {}", out.join("report.md").display());
    Ok(())
}
