//! `descsynth oracle render`: nerfstudio's volume rendering (weights, colour with background,
//! expected and median depth, accumulation) and its backward pass on given inputs (contract in
//! `descsynth::oracle::render`).

use descsynth::oracle::render::run_oracle;

/// Arguments of `descsynth oracle render`.
#[derive(clap::Args, Debug)]
#[command(mut_arg("input", |a| a.help("Input npz: starts, ends, densities (R x S x 1), rgb (R x S x 3), background (3), upstream_grad_color (R x 3), upstream_grad_depth (R x 1), upstream_grad_accumulation (R x 1)")))]
#[command(mut_arg("output", |a| a.help("Output npz: weights, color, depth_expected, depth_median, accumulation, grad_densities, grad_rgb")))]
pub struct Args {
    #[command(flatten)]
    pub contract: super::NpzContract,
}

/// Runs `descsynth oracle render`.
pub fn run(args: Args) -> anyhow::Result<()> {
    args.contract.run(run_oracle)
}
