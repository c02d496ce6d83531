//! `descsynth d2s train` and `descsynth d2s localize`.

use anyhow::Context;
use clap::Subcommand;
use descsynth::d2s::localize::{localize, MIN_RELIABILITY};
use descsynth::d2s::{train, D2s, MappingInit, OutputInit, Preset, TrainingSet};
use descsynth::io::poselist::write_pose_list;
use descsynth::pnp::metrics::write_reports;
use descsynth::pnp::RansacOptions;
use std::path::PathBuf;

/// Subcommands of `descsynth d2s`.
#[derive(Subcommand, Debug)]
pub enum Cmd {
    /// Train D2S on a training-data directory (index.json + images/*.npz).
    Train(TrainArgs),
    /// Localise query images (same format, ground-truth poses inside) with a trained model.
    Localize(LocalizeArgs),
}

/// Arguments of `descsynth d2s train`.
#[derive(clap::Args, Debug)]
pub struct TrainArgs {
    #[arg(long)]
    pub data: PathBuf,
    /// Output directory: checkpoint.npz, model.npz, report.json.
    #[arg(long)]
    pub out: PathBuf,
    #[arg(long, value_enum, default_value = "ci")]
    pub preset: Preset,
    /// Override the preset's iteration count.
    #[arg(long)]
    pub iterations: Option<u64>,
    /// Base learning rate (upstream 5e-4).
    #[arg(long)]
    pub lr: Option<f64>,
    #[arg(long)]
    pub checkpoint_every: Option<u64>,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// GNN layers (upstream 5).
    #[arg(long)]
    pub layers: Option<usize>,
    /// Number of learning-rate halvings (upstream 7).
    #[arg(long)]
    pub lr_halvings: Option<u64>,
    /// Fraction of the run at the base learning rate before the halvings start (upstream 0).
    #[arg(long)]
    pub lr_hold: Option<f64>,
    /// Images per step (the paper: 4); their gradients are averaged.
    #[arg(long)]
    pub batch: Option<usize>,
    /// Standard deviation of the Gaussian noise added to each training descriptor component
    /// before renormalising to unit length (0: none, upstream).
    #[arg(long)]
    pub descriptor_noise: Option<f64>,
    /// Write (and return) the exponential moving average of the weights, of this decay in
    /// (0, 1), e.g. 0.999, instead of the last step's weights (0: off, upstream).
    #[arg(long)]
    pub weight_average: Option<f64>,
    /// Initial xyz bias of the last layer: torch (upstream) or label-mean.
    #[arg(long, value_enum)]
    pub output_init: Option<OutputInit>,
    /// Initialisation of the regression MLP: torch (upstream) or he-normal.
    #[arg(long, value_enum)]
    pub mapping_init: Option<MappingInit>,
    /// Disable the reprojection term.
    #[arg(long)]
    pub no_reprojection: bool,
    /// Continue from OUT/checkpoint.npz (bit-identical to an uninterrupted run).
    #[arg(long)]
    pub resume: bool,
    /// Compute in float64 instead of float32.
    #[arg(long)]
    pub f64: bool,
}

/// Arguments of `descsynth d2s localize`.
#[derive(clap::Args, Debug)]
pub struct LocalizeArgs {
    /// Trained model (model.npz or an upstream state dict).
    #[arg(long)]
    pub model: PathBuf,
    /// Query directory in the training-data format.
    #[arg(long)]
    pub data: PathBuf,
    /// Output: poses.txt, errors.csv, summary.json, cdf.png.
    #[arg(long)]
    pub out: PathBuf,
    /// Reliability filter: keypoints with r below this (in [0, 1]) are not used for PnP.
    #[arg(long, default_value_t = MIN_RELIABILITY)]
    pub min_reliability: f64,
    /// PnP-RANSAC reprojection threshold in pixels (positive).
    #[arg(long, default_value_t = 12.0)]
    pub threshold: f64,
    /// Attention heads of the model (not stored in a state dict). Default: the count in the
    /// `report.json` that `d2s train` writes beside the model, else 4 (upstream); a count that
    /// differs from that report's is an error.
    #[arg(long)]
    pub heads: Option<usize>,
}

/// Runs `descsynth d2s`.
pub fn run(cmd: Cmd) -> anyhow::Result<()> {
    match cmd {
        Cmd::Train(a) => run_train(a),
        Cmd::Localize(a) => run_localize(a),
    }
}

/// The `d2s train` flag (without its `--`) that sets the [`TrainConfig`] field `field`; `run`
/// spells the same options with a `d2s-` prefix.
///
/// [`TrainConfig`]: descsynth::d2s::train::TrainConfig
pub fn flag_of(field: &str) -> String {
    match field {
        "batch_images" => "batch".into(),
        f => f.replace('_', "-"),
    }
}

fn run_train(a: TrainArgs) -> anyhow::Result<()> {
    let mut cfg = a.preset.config();
    cfg.seed = a.seed;
    // Each given flag overrides the preset's value of its field.
    macro_rules! set {
        ($flag:ident => $($field:ident).+) => {
            if let Some(v) = a.$flag {
                cfg.$($field).+ = v;
            }
        };
    }
    set!(iterations => iterations);
    set!(lr => lr);
    set!(lr => adam.lr);
    set!(checkpoint_every => checkpoint_every);
    set!(layers => num_layers);
    set!(lr_halvings => lr_halvings);
    set!(lr_hold => lr_hold);
    set!(batch => batch_images);
    set!(descriptor_noise => descriptor_noise);
    set!(weight_average => weight_average);
    set!(output_init => output_init);
    set!(mapping_init => mapping_init);
    if a.no_reprojection {
        cfg.reprojection.apply = false;
    }
    if let Err(p) = cfg.check() {
        anyhow::bail!("--{} {} is not {}", flag_of(p.field), p.value, p.expected);
    }
    let set = TrainingSet::read(&a.data)
        .with_context(|| format!("reading training data {}", a.data.display()))?;
    let report = if a.f64 {
        train::<f64>(&set, &a.out, &cfg, a.resume)?.1
    } else {
        train::<f32>(&set, &a.out, &cfg, a.resume)?.1
    };
    let last = report.loss_curve.last().copied().unwrap_or_default();
    descsynth::util::progress::status(&format!(
        "trained {} iterations in {:.1} s ({:.2} it/s); final coord {:.4} rel {:.4} repro {:.4}; wrote {}",
        report.iterations,
        report.seconds,
        report.iterations_per_second,
        last.coord,
        last.reliability,
        last.reprojection,
        a.out.join("model.npz").display()
    ));
    Ok(())
}

fn run_localize(a: LocalizeArgs) -> anyhow::Result<()> {
    anyhow::ensure!(
        a.threshold.is_finite() && a.threshold > 0.0,
        "--threshold {} is not a positive number",
        a.threshold
    );
    anyhow::ensure!(
        (0.0..=1.0).contains(&a.min_reliability),
        "--min-reliability {} is not in [0, 1]",
        a.min_reliability
    );
    let recorded = descsynth::d2s::train::recorded_heads(&a.model)?;
    let heads = match (a.heads, recorded) {
        (Some(given), Some(r)) if given != r => anyhow::bail!(
            "--heads {given}, but {} was trained with {r} attention heads (the report.json beside \
             it); pass --heads {r} or leave it out",
            a.model.display()
        ),
        (Some(given), _) => given,
        (None, r) => r.unwrap_or(4),
    };
    let model = D2s::<f32>::load(&a.model, heads)
        .with_context(|| format!("loading {}", a.model.display()))?;
    let queries = TrainingSet::read(&a.data)
        .with_context(|| format!("reading queries {}", a.data.display()))?;
    let options = RansacOptions {
        max_reproj_error: a.threshold,
        ..RansacOptions::default()
    };
    let results = localize(&model, &queries, &options, a.min_reliability)?;
    let poses: Vec<_> = results.iter().filter_map(|r| r.estimate.clone()).collect();
    std::fs::create_dir_all(&a.out)?;
    if !poses.is_empty() {
        write_pose_list(&a.out.join("poses.txt"), &poses)?;
    } else {
        descsynth::util::atomic::write_atomic(&a.out.join("poses.txt"), b"")?;
    }
    let errors: Vec<_> = results.iter().map(|r| r.error.clone()).collect();
    let summary = write_reports(&a.out, &errors)?;
    descsynth::util::progress::status(&format!(
        "localised {}/{} queries; {}",
        poses.len(),
        results.len(),
        serde_json::to_string(&summary)?
    ));
    Ok(())
}
