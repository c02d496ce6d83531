//! The contract of `descsynth oracle xfeat`: XFeat's `detectAndCompute` on one colour image
//! ([`crate::features::xfeat`]; upstream `modules/xfeat.py`, docs/components/features.md).
//!
//! Input array: `image_rgb_u8` (H x W x 3, uint8 or any numeric type, used as float values in
//! [0, 255]). Output arrays, in the working precision: `keypoints` (K x 2, x then y in pixels),
//! `scores` (K) and `descriptors` (K x 64, unit length).

use super::superpoint::keypoint_arrays;
use super::OracleError;
use crate::features::xfeat::{XFeat, XFeatConfig};
use crate::io::npz::Npz;
use crate::io::weights::Weights;
use crate::Real;

super::network_contract!(
    /// Runs XFeat built from `weights` (names of upstream's `xfeat.pt`) with `config` on the image
    /// of `input`, in `precision`: the channel mean of the image normalised by instance norm, the
    /// backbone, the keypoint heatmap `softmax(keypoint_head)` reshaped to full resolution, NMS
    /// with `config.detection_threshold`, the top `config.top_k` by `heatmap * reliability`, and
    /// descriptors bicubically sampled and normalised ([`XFeat::detect_and_compute`]).
    ///
    /// Errors: a missing, wrongly named or wrongly shaped weight, an image not H x W x 3, a
    /// non-finite threshold.
    XFeatConfig
);

fn run_t<T: Real>(weights: &Weights, config: XFeatConfig, input: &Npz) -> Result<Npz, OracleError> {
    let net = XFeat::<T>::from_weights(weights, config)?;
    let (v, shape) = input.get_f64("image_rgb_u8", &[None, None, Some(3)])?;
    let (h, w) = (shape[0], shape[1]);
    let img =
        ndarray::Array4::from_shape_fn((1, 3, h, w), |(_, c, y, x)| T::of(v[(y * w + x) * 3 + c]));
    let kp = net.detect_and_compute(&img)?;
    Ok(keypoint_arrays(&kp, 64, false, "scores"))
}
