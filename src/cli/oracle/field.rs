//! `descsynth oracle field`: the NeRF's radiance field with its appearance embedding, forward and
//! backward, on given parameters and samples (contract in `descsynth::oracle::field`,
//! docs/ORACLE.md).

use descsynth::nerf::sh::ShConvention;
use descsynth::oracle::field::run_oracle;

/// Arguments of `descsynth oracle field`.
#[derive(clap::Args, Debug)]
#[command(mut_arg("input", |a| a.help("Input npz: hash_table (L*2^T x F), density_mlp_0 (H x L*F), density_mlp_1 (1+G x H), color_mlp_0 (H x 16+G+A), color_mlp_1 (H x H), color_mlp_2 (3 x H), [appearance_embedding (I x A), camera_indices (N)], positions (N x 3), directions (N x 3), upstream_grad_density (N x 1), upstream_grad_rgb (N x 3)")))]
#[command(mut_arg("output", |a| a.help("Output npz: density (N x 1), rgb (N x 3), grad_hash_table, grad_density_mlp_{0,1}, grad_color_mlp_{0,1,2}, [grad_appearance_embedding], grad_positions, grad_directions (N x 3)")))]
pub struct Args {
    #[command(flatten)]
    pub grid: super::hashgrid::GridArgs,
    /// Spherical-harmonics signs: tcnn (tiny-cuda-nn, nerfacto on a GPU) or nerfstudio (torch).
    #[arg(long, default_value = "tcnn")]
    pub sh: String,
    #[command(flatten)]
    pub contract: super::NpzContract,
}

/// Runs `descsynth oracle field`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let grid = args.grid.config()?;
    let sh: ShConvention = args.sh.parse()?;
    args.contract
        .run(|input, precision| run_oracle(grid, sh, input, precision))
}
