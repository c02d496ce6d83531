//! `descsynth oracle hashgrid`: the multiresolution hash encoding, forward and backward, on given
//! inputs (contract in `descsynth::oracle::hashgrid`, docs/components/nerf.md and docs/ORACLE.md).

use descsynth::nerf::hashgrid::{HashGridConfig, HashVariant};
use descsynth::oracle::hashgrid::run_oracle;

/// Arguments of `descsynth oracle hashgrid`.
#[derive(clap::Args, Debug)]
#[command(mut_arg("input", |a| a.help("Input npz: hash_table (L*2^T x F, or tcnn's packed rows x F), positions (N x 3), upstream_grad (N x L*F)")))]
#[command(mut_arg("output", |a| a.help("Output npz: encoded, grad_hash_table, grad_positions")))]
pub struct Args {
    #[command(flatten)]
    pub grid: GridArgs,
    #[command(flatten)]
    pub contract: super::NpzContract,
}

/// The hash grid's flags, shared by `oracle hashgrid` and `oracle field`.
#[derive(clap::Args, Debug)]
pub struct GridArgs {
    /// Hash encoding: tcnn (tiny-cuda-nn HashGrid) or nerfstudio (torch HashEncoding).
    #[arg(long, default_value = "tcnn")]
    pub variant: String,
    /// Number of levels L.
    #[arg(long, default_value_t = 16)]
    pub levels: usize,
    /// Coarsest resolution.
    #[arg(long, default_value_t = 16.0)]
    pub min_res: f64,
    /// Finest resolution.
    #[arg(long, default_value_t = 2048.0)]
    pub max_res: f64,
    /// log2 of the per-level table size T.
    #[arg(long, default_value_t = 19)]
    pub log2_table: u32,
    /// Features per level F.
    #[arg(long, default_value_t = 2)]
    pub features: usize,
}

impl GridArgs {
    /// The grid these flags name (an unknown variant is an error).
    pub fn config(&self) -> anyhow::Result<HashGridConfig> {
        let variant: HashVariant = self.variant.parse()?;
        Ok(HashGridConfig {
            variant,
            levels: self.levels,
            min_res: self.min_res,
            max_res: self.max_res,
            log2_table: self.log2_table,
            features: self.features,
        })
    }
}

/// Runs `descsynth oracle hashgrid`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let config = args.grid.config()?;
    args.contract
        .run(|input, precision| run_oracle(config, input, precision))
}
