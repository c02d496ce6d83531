//! The contract of `descsynth oracle superpoint`: SuperPoint's forward pass (detector, NMS,
//! descriptors) on one grey image ([`crate::features::superpoint`]; upstream
//! `lightglue/superpoint.py`, docs/components/features.md).
//!
//! Input array: `image` (1 x 1 x H x W, float, values in [0, 1]). Output arrays, in the working
//! precision: `keypoints` (1 x K x 2, x then y in pixels), `keypoint_scores` (1 x K) and
//! `descriptors` (1 x K x 256, unit length), K the keypoints kept by the detector.

use super::{real_array, OracleError};
use crate::features::superpoint::{SuperPoint, SuperPointConfig};
use crate::features::KeypointSet;
use crate::io::npz::Npz;
use crate::io::weights::Weights;
use crate::Real;

super::network_contract!(
    /// Runs SuperPoint built from `weights` (names of `superpoint_v1.pth`) with the detection
    /// settings `config` on the `image` of `input`, in `precision`: the score map `softmax(convPb)`
    /// without its dustbin, reshaped to full resolution, `simple_nms` with radius
    /// `config.nms_radius`, border removal, threshold and top-k, then the descriptors
    /// `normalize(grid_sample(convDb))` at the kept keypoints ([`SuperPoint::detect`]).
    ///
    /// Errors: a missing, wrongly named or wrongly shaped weight, an `image` not 1 x 1 x H x W, a
    /// non-finite pixel.
    SuperPointConfig
);

fn run_t<T: Real>(
    weights: &Weights,
    config: SuperPointConfig,
    input: &Npz,
) -> Result<Npz, OracleError> {
    let net = SuperPoint::<T>::from_weights(weights, config)?;
    let (v, shape) = input.get_f64("image", &[Some(1), Some(1), None, None])?;
    let img = ndarray::Array4::from_shape_vec(
        (1, 1, shape[2], shape[3]),
        v.into_iter().map(T::of).collect(),
    )
    .map_err(|e| OracleError::Invalid(format!("image: {e}")))?;
    let kp = net.detect(&img)?;
    Ok(keypoint_arrays(&kp, 256, true, "keypoint_scores"))
}

/// The arrays of a keypoint set: `keypoints` (K x 2), `<scores>` (K), `descriptors` (K x `d`),
/// each with a leading batch axis of 1 when `batch`.
pub(crate) fn keypoint_arrays<T: Real>(
    kp: &KeypointSet<T>,
    d: usize,
    batch: bool,
    scores: &str,
) -> Npz {
    let k = kp.len();
    let shape = |s: &[usize]| -> Vec<usize> {
        if batch {
            std::iter::once(1).chain(s.iter().copied()).collect()
        } else {
            s.to_vec()
        }
    };
    let flat = |a: &ndarray::Array2<T>| -> Vec<T> { a.iter().copied().collect() };
    let mut out = Npz::new();
    out.insert(
        "keypoints",
        real_array(&shape(&[k, 2]), &flat(&kp.keypoints)),
    );
    out.insert(scores, real_array(&shape(&[k]), &kp.scores.to_vec()));
    out.insert(
        "descriptors",
        real_array(&shape(&[k, d]), &flat(&kp.descriptors)),
    );
    out
}
