//! `descsynth oracle d2s`: D2S forward, losses and gradients (contract in `descsynth::d2s::oracle`).

use anyhow::Context;
use descsynth::d2s::{oracle::run_oracle, D2s};
use descsynth::io::npz::Npz;
use descsynth::oracle::Precision;

/// Arguments of `descsynth oracle d2s`.
#[derive(clap::Args, Debug)]
#[command(mut_arg("weights", |a| a.help("State dict (.npz) with upstream names (optionally under `model_state_dict.`)")))]
#[command(mut_arg("input", |a| a.help("Input archive: descriptors 1xDxN [, gt_points3D 1x3xN, valid 1xN]")))]
#[command(mut_arg("output", |a| a.help("Output archive: points3D, reliability [, losses and gradients]")))]
pub struct Args {
    #[command(flatten)]
    pub net: super::NetworkFiles,
    /// Attention heads (not stored in checkpoints; upstream uses 4).
    #[arg(long, default_value_t = 4)]
    pub heads: usize,
}

fn go<T: descsynth::Real>(args: &Args) -> anyhow::Result<()> {
    let model = D2s::<T>::load(&args.net.weights, args.heads)
        .with_context(|| format!("loading D2S weights {}", args.net.weights.display()))?;
    let input = Npz::read(&args.net.files.input)?;
    let out = run_oracle(&model, &input)?;
    out.write(&args.net.files.output)?;
    Ok(())
}

/// Runs `descsynth oracle d2s`.
pub fn run(args: Args) -> anyhow::Result<()> {
    match args.net.precision {
        Precision::F64 => go::<f64>(&args),
        Precision::F32 => go::<f32>(&args),
    }
}
