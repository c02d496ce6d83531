//! `descsynth oracle poses`: pose synthesis between neighbouring training poses (paper III-B) on
//! arrays of an npz (contract, array names and shapes in `descsynth::oracle::poses`).
//!
//! IN: `quaternions` (P x 4, w x y z, camera-from-world rotations) and `translations` (P x 3).
//! OUT (`--convention paper`): `neighbours`, `ref_i`, `ref_j`, `delta`, `quaternions`,
//! `rotations`, `translations` of the synthesised poses; `--convention upstream` (the published
//! script's behaviour) adds `sample` and the pairs that give no pose, `dropped_i`, `dropped_j`,
//! `dropped_reason`.

use crate::cli::poses::Convention;
use anyhow::{bail, Context};
use descsynth::geometry::synthesis::{InterpolationSpace, SynthesisOptions};
use descsynth::geometry::upstream::UpstreamOptions;
use descsynth::io::npz::Npz;
use descsynth::oracle::poses::{run_oracle, PoseConvention};
use descsynth::oracle::Precision;
use std::path::PathBuf;

/// Arguments of `descsynth oracle poses`.
#[derive(clap::Args, Debug, Clone)]
pub struct Args {
    /// Input npz: quaternions (P x 4, w x y z), translations (P x 3), camera-from-world.
    #[arg(long)]
    pub input: PathBuf,
    /// Output npz: neighbours, ref_i, ref_j, delta, quaternions, rotations, translations.
    #[arg(long)]
    pub output: PathBuf,
    /// Neighbours per training pose (upstream: `--topk_ref`, counting the frame itself).
    #[arg(long, default_value_t = 3)]
    pub k: usize,
    /// Poses per pair (upstream: `--num_samples`).
    #[arg(long, default_value_t = 40)]
    pub n: usize,
    /// Emit mutual-neighbour pairs once (paper convention only).
    #[arg(long)]
    pub dedup: bool,
    /// Where translations are measured and interpolated (paper convention only).
    #[arg(long, value_enum, default_value = "extrinsic")]
    pub space: InterpolationSpace,
    /// The paper's equations or the published script's behaviour.
    #[arg(long, value_enum, default_value = "paper")]
    pub convention: Convention,
    /// f64 (ground truth) or f32.
    #[arg(long, default_value = "f64", value_parser = ["f64", "f32"])]
    pub precision: String,
}

/// Runs `descsynth oracle poses`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let z = Npz::read(&args.input).with_context(|| "reading the input npz")?;
    let convention = match args.convention {
        Convention::Upstream => {
            if args.dedup || args.space != InterpolationSpace::Extrinsic {
                bail!("--dedup and --space center apply to --convention paper only (the script has neither)");
            }
            PoseConvention::Upstream(UpstreamOptions {
                top_k: args.k,
                num_samples: args.n,
            })
        }
        Convention::Paper => PoseConvention::Paper(SynthesisOptions {
            k: args.k,
            n: args.n,
            space: args.space,
            dedup: args.dedup,
        }),
    };
    let precision: Precision = args.precision.parse()?;
    run_oracle(&z, &convention, precision)?.write(&args.output)?;
    Ok(())
}
