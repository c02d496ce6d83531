//! `descsynth oracle camera-opt`: nerfacto's camera optimizer (`SO3xR3`) applied to rays, with its
//! backward pass and regulariser, on given inputs (contract in
//! `descsynth::oracle::camera_opt`).

use descsynth::oracle::camera_opt::run_oracle;

/// Arguments of `descsynth oracle camera-opt`.
#[derive(clap::Args, Debug)]
#[command(mut_arg("input", |a| a.help("Input npz: pose_adjustment (C x 6: t, then w), camera_indices (R), origins (R x 3), directions (R x 3), upstream_grad_origins (R x 3), upstream_grad_directions (R x 3)")))]
#[command(mut_arg("output", |a| a.help("Output npz: correction_matrices (C x 3 x 4), origins, directions (R x 3), grad_pose_adjustment (C x 6), regularizer (1), grad_regularizer (C x 6)")))]
pub struct Args {
    #[command(flatten)]
    pub contract: super::NpzContract,
}

/// Runs `descsynth oracle camera-opt`.
pub fn run(args: Args) -> anyhow::Result<()> {
    args.contract.run(run_oracle)
}
