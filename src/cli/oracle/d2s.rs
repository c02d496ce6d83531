//! `descsynth oracle d2s`: D2S forward, losses and gradients (contract in `descsynth::d2s::oracle`).

use super::PrecisionArg;
use anyhow::Context;
use descsynth::d2s::{oracle::run_oracle, D2s};
use descsynth::io::npz::Npz;
use std::path::PathBuf;

/// Arguments of `descsynth oracle d2s`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// State dict (.npz) with upstream names (optionally under `model_state_dict.`).
    #[arg(long)]
    pub weights: PathBuf,
    /// Input archive: descriptors 1xDxN [, gt_points3D 1x3xN, valid 1xN].
    #[arg(long)]
    pub input: PathBuf,
    /// Output archive: points3D, reliability [, losses and gradients].
    #[arg(long)]
    pub output: PathBuf,
    #[arg(long, value_enum, default_value = "f64")]
    pub precision: PrecisionArg,
    /// Attention heads (not stored in checkpoints; upstream uses 4).
    #[arg(long, default_value_t = 4)]
    pub heads: usize,
}

fn go<T: descsynth::Real>(args: &Args) -> anyhow::Result<()> {
    let model = D2s::<T>::load(&args.weights, args.heads)
        .with_context(|| format!("loading D2S weights {}", args.weights.display()))?;
    let input = Npz::read(&args.input)?;
    let out = run_oracle(&model, &input)?;
    out.write(&args.output)?;
    Ok(())
}

/// Runs `descsynth oracle d2s`.
pub fn run(args: Args) -> anyhow::Result<()> {
    match args.precision {
        PrecisionArg::F64 => go::<f64>(&args),
        PrecisionArg::F32 => go::<f32>(&args),
    }
}
