//! `descsynth oracle xfeat`: XFeat `detectAndCompute` on `image_rgb_u8` (HxWx3 uint8, used as
//! float in [0, 255]) of an npz, writing `keypoints` (Kx2), `scores` (K), `descriptors` (Kx64)
//! (contract in `descsynth::oracle::xfeat`).

use descsynth::features::xfeat::XFeatConfig;
use descsynth::oracle::xfeat::run_oracle;

/// Arguments of `descsynth oracle xfeat`.
#[derive(clap::Args, Debug)]
#[command(mut_arg("weights", |a| a.help("Weight file with the names of upstream's xfeat.pt (e.g. fixtures/weights/xfeat.npz)")))]
#[command(mut_arg("input", |a| a.help("Input npz with `image_rgb_u8` (HxWx3 uint8)")))]
#[command(mut_arg("output", |a| a.help("Output npz")))]
pub struct Args {
    #[command(flatten)]
    pub net: super::NetworkFiles,
    /// Maximum number of keypoints.
    #[arg(long, default_value_t = 4096)]
    pub top_k: usize,
    /// Heatmap threshold of the NMS.
    #[arg(long, default_value_t = 0.05)]
    pub detection_threshold: f64,
}

/// Runs `descsynth oracle xfeat`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let config = XFeatConfig {
        top_k: args.top_k,
        detection_threshold: args.detection_threshold,
    };
    super::run_network(&args.net, |weights, input, precision| {
        run_oracle(weights, config, input, precision)
    })
}
