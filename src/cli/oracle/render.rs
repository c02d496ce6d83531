//! `descsynth oracle render`: nerfstudio's volume rendering (weights, colour with background,
//! expected and median depth, accumulation) and its backward pass on given inputs (contract in
//! `descsynth::oracle::render`).

use descsynth::io::npz::Npz;
use descsynth::oracle::{render::run_oracle, Precision};
use std::path::PathBuf;

/// Arguments of `descsynth oracle render`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Input npz: starts, ends, densities (R x S x 1), rgb (R x S x 3), background (3),
    /// upstream_grad_color (R x 3), upstream_grad_depth (R x 1), upstream_grad_accumulation (R x 1).
    #[arg(long)]
    pub input: PathBuf,
    /// Output npz: weights, color, depth_expected, depth_median, accumulation, grad_densities, grad_rgb.
    #[arg(long)]
    pub output: PathBuf,
    /// f64 (ground truth) or f32.
    #[arg(long, default_value = "f64")]
    pub precision: String,
}

/// Runs `descsynth oracle render`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let precision: Precision = args.precision.parse()?;
    let out = run_oracle(&Npz::read(&args.input)?, precision)?;
    out.write(&args.output)?;
    Ok(())
}
