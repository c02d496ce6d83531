//! `descsynth oracle hashgrid`: the multiresolution hash encoding, forward and backward, on given
//! inputs (contract in `descsynth::oracle::hashgrid`, docs/components/nerf.md and docs/ORACLE.md).

use descsynth::io::npz::Npz;
use descsynth::nerf::hashgrid::{HashGridConfig, HashVariant};
use descsynth::oracle::{hashgrid::run_oracle, Precision};
use std::path::PathBuf;

/// Arguments of `descsynth oracle hashgrid`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// tcnn (tiny-cuda-nn HashGrid) or nerfstudio (torch HashEncoding).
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
    /// Input npz: hash_table (L*2^T x F, or tcnn's packed rows x F), positions (N x 3),
    /// upstream_grad (N x L*F).
    #[arg(long)]
    pub input: PathBuf,
    /// Output npz: encoded, grad_hash_table, grad_positions.
    #[arg(long)]
    pub output: PathBuf,
    /// f64 (ground truth) or f32.
    #[arg(long, default_value = "f64")]
    pub precision: String,
}

/// Runs `descsynth oracle hashgrid`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let precision: Precision = args.precision.parse()?;
    let variant: HashVariant = args.variant.parse()?;
    let config = HashGridConfig {
        variant,
        levels: args.levels,
        min_res: args.min_res,
        max_res: args.max_res,
        log2_table: args.log2_table,
        features: args.features,
    };
    let out = run_oracle(config, &Npz::read(&args.input)?, precision)?;
    out.write(&args.output)?;
    Ok(())
}
