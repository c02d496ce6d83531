//! `descsynth oracle superpoint`: SuperPoint forward pass on `image` (1x1xHxW in [0, 1]) of an npz,
//! writing `keypoints` (1xKx2, x then y), `keypoint_scores` (1xK), `descriptors` (1xKx256)
//! (contract in `descsynth::oracle::superpoint`).

use descsynth::features::superpoint::SuperPointConfig;
use descsynth::oracle::superpoint::run_oracle;

/// Arguments of `descsynth oracle superpoint`.
#[derive(clap::Args, Debug)]
#[command(mut_arg("weights", |a| a.help("Weight file (.npz, or any format `Weights::load` reads) with superpoint_v1.pth names")))]
#[command(mut_arg("input", |a| a.help("Input npz with `image` (1x1xHxW, values in [0, 1])")))]
#[command(mut_arg("output", |a| a.help("Output npz")))]
pub struct Args {
    #[command(flatten)]
    pub net: super::NetworkFiles,
    /// NMS radius.
    #[arg(long, default_value_t = 4)]
    pub nms_radius: usize,
    /// Border pixels removed.
    #[arg(long, default_value_t = 4)]
    pub remove_borders: usize,
    /// Detection threshold.
    #[arg(long, default_value_t = 0.0005)]
    pub detection_threshold: f64,
    /// Maximum number of keypoints (default: all).
    #[arg(long)]
    pub max_keypoints: Option<usize>,
}

/// Runs `descsynth oracle superpoint`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let config = SuperPointConfig {
        nms_radius: args.nms_radius,
        remove_borders: args.remove_borders,
        detection_threshold: args.detection_threshold,
        max_num_keypoints: args.max_keypoints,
    };
    super::run_network(&args.net, |weights, input, precision| {
        run_oracle(weights, config, input, precision)
    })
}
