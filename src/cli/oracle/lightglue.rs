//! `descsynth oracle lightglue`: the LightGlue / LighterGlue forward pass on arrays from an `.npz`
//! (contract, array names and shapes in `descsynth::oracle::lightglue`).
//!
//! IN: `keypoints0` (1xMx2 or Mx2, x then y), `keypoints1` (1xNx2), `descriptors0` (1xMxD),
//! `descriptors1` (1xNxD), `image_size` (1x2 or 2x2, width then height); with `--add-scale-ori`
//! also `scales0/1`, `oris0/1` (1xM). OUT: `log_assignment` (1x(M+1)x(N+1)), `matches0` (1xM,
//! int64, -1 = none), `matches1` (1xN), `matching_scores0` (1xM), `matching_scores1` (1xN), `stop`
//! (1, layers run). Float outputs are float64.

use anyhow::Context;
use descsynth::features::lightglue::LightGlueConfig;
use descsynth::io::npz::Npz;
use descsynth::io::weights::Weights;
use descsynth::oracle::lightglue::run_oracle;

/// Arguments of `descsynth oracle lightglue`.
#[derive(clap::Args, Debug)]
#[command(mut_arg("weights", |a| a.help("Weight file (.npz, or any format `Weights::load` reads) with upstream state-dict names")))]
#[command(mut_arg("input", |a| a.help("Input arrays (.npz)")))]
#[command(mut_arg("output", |a| a.help("Output arrays (.npz), written atomically")))]
pub struct Args {
    #[command(flatten)]
    pub net: super::NetworkFiles,
    /// Input descriptor dimension (256 SuperPoint, 64 XFeat).
    #[arg(long)]
    pub input_dim: usize,
    /// Transformer width (256 LightGlue, 96 LighterGlue).
    #[arg(long)]
    pub descriptor_dim: usize,
    /// Number of transformer layers.
    #[arg(long)]
    pub layers: usize,
    /// Number of attention heads.
    #[arg(long)]
    pub heads: usize,
    /// Match threshold on the mutual-nearest-neighbour score.
    #[arg(long, default_value_t = 0.1)]
    pub filter_threshold: f64,
    /// Early stopping confidence (upstream depth_confidence; -1 disables).
    #[arg(long, default_value_t = -1.0, allow_hyphen_values = true)]
    pub depth_confidence: f64,
    /// Point pruning confidence (upstream width_confidence; -1 disables).
    #[arg(long, default_value_t = -1.0, allow_hyphen_values = true)]
    pub width_confidence: f64,
    /// Add keypoint scales and orientations (arrays scales0/1, oris0/1) to the positional encoding.
    #[arg(long)]
    pub add_scale_ori: bool,
}

/// Runs `descsynth oracle lightglue`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let config = LightGlueConfig {
        input_dim: args.input_dim,
        descriptor_dim: args.descriptor_dim,
        n_layers: args.layers,
        num_heads: args.heads,
        add_scale_ori: args.add_scale_ori,
        depth_confidence: args.depth_confidence,
        width_confidence: args.width_confidence,
        filter_threshold: args.filter_threshold,
    };
    let input = Npz::read(&args.net.files.input)?;
    let weights = Weights::load(&args.net.weights)
        .with_context(|| format!("loading LightGlue weights {}", args.net.weights.display()))?;
    let out = run_oracle(&weights, config, &input, args.net.precision)?;
    out.write(&args.net.files.output)?;
    Ok(())
}
