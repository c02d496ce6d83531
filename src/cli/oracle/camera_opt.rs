//! `descsynth oracle camera-opt`: nerfacto's camera optimizer (`SO3xR3`) applied to rays, with its
//! backward pass and regulariser, on given inputs (contract in
//! `descsynth::oracle::camera_opt`).

use descsynth::io::npz::Npz;
use descsynth::oracle::{camera_opt::run_oracle, Precision};
use std::path::PathBuf;

/// Arguments of `descsynth oracle camera-opt`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Input npz: pose_adjustment (C x 6: t, then w), camera_indices (R), origins (R x 3),
    /// directions (R x 3), upstream_grad_origins (R x 3), upstream_grad_directions (R x 3).
    #[arg(long)]
    pub input: PathBuf,
    /// Output npz: correction_matrices (C x 3 x 4), origins, directions (R x 3),
    /// grad_pose_adjustment (C x 6), regularizer (1), grad_regularizer (C x 6).
    #[arg(long)]
    pub output: PathBuf,
    /// f64 (ground truth) or f32.
    #[arg(long, default_value = "f64")]
    pub precision: String,
}

/// Runs `descsynth oracle camera-opt`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let precision: Precision = args.precision.parse()?;
    let out = run_oracle(&Npz::read(&args.input)?, precision)?;
    out.write(&args.output)?;
    Ok(())
}
