//! Keypoint extractors and matchers: SuperPoint, XFeat, LightGlue / LighterGlue forward passes from
//! weight files, and the synthetic-view match filter (paper III-D).
//!
//! Extractors produce a [`KeypointSet`]; matchers take two and produce [`Matches`]. Keypoints are in
//! pixels of the input image, pixel centres at integer coordinates (docs/CONVENTIONS.md).

pub mod lightglue;
pub mod matching;
pub mod superpoint;
pub mod xfeat;

use crate::nn::NnResult;
use crate::Real;

/// Path of the shipped XFeat weights (Apache-2.0, fixtures/weights/NOTICE).
pub const XFEAT_WEIGHTS: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/fixtures/weights/xfeat.npz");
/// Path of the shipped LighterGlue weights for XFeat.
pub const XFEAT_LIGHTERGLUE_WEIGHTS: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/fixtures/weights/xfeat-lighterglue.npz"
);

/// Keypoints of one image with their scores and descriptors.
#[derive(Clone, Debug, PartialEq)]
pub struct KeypointSet<T> {
    /// (width, height) of the image the keypoints were detected in.
    pub image_size: (usize, usize),
    /// K x 2, (x, y) in pixels.
    pub keypoints: ndarray::Array2<T>,
    /// K detection scores.
    pub scores: ndarray::Array1<T>,
    /// K x D descriptors (unit length for SuperPoint and XFeat).
    pub descriptors: ndarray::Array2<T>,
}

impl<T: Real> KeypointSet<T> {
    /// Number of keypoints.
    pub fn len(&self) -> usize {
        self.keypoints.nrows()
    }
    /// Whether there are no keypoints.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// Descriptor dimension.
    pub fn dim(&self) -> usize {
        self.descriptors.ncols()
    }
}

/// The result of matching keypoint set 0 against keypoint set 1 (LightGlue's output).
#[derive(Clone, Debug, PartialEq)]
pub struct Matches<T> {
    /// For each keypoint of set 0, the index of its match in set 1 or -1.
    pub matches0: Vec<i64>,
    /// For each keypoint of set 1, the index of its match in set 0 or -1.
    pub matches1: Vec<i64>,
    /// Matching score of each keypoint of set 0 (0 where it has no mutual nearest neighbour).
    pub scores0: Vec<T>,
    /// Matching score of each keypoint of set 1.
    pub scores1: Vec<T>,
}

impl<T: Real> Matches<T> {
    /// The accepted pairs (i in set 0, j in set 1, score), in increasing i.
    pub fn pairs(&self) -> Vec<(usize, usize, T)> {
        self.matches0
            .iter()
            .enumerate()
            .filter(|(_, &j)| j >= 0)
            .map(|(i, &j)| (i, j as usize, self.scores0[i]))
            .collect()
    }
    /// Number of accepted matches.
    pub fn count(&self) -> usize {
        self.matches0.iter().filter(|&&j| j >= 0).count()
    }
}

/// A keypoint detector + descriptor (SuperPoint, XFeat).
pub trait Extractor<T: Real>: Send + Sync {
    /// Detects and describes keypoints in an RGB image.
    fn extract(&self, image: &image::RgbImage) -> NnResult<KeypointSet<T>>;
    /// Describes given keypoints (`K x 2`, pixels of `image`) with the extractor's dense descriptor
    /// map sampled exactly as [`Extractor::extract`] samples it at detected keypoints: `K x D`.
    /// Used to describe keypoints carried into a warped image (DSAC*-style training augmentation,
    /// ais-lab/d2s `datasets/augmentation.py`), where detection would give other points.
    fn describe(
        &self,
        image: &image::RgbImage,
        keypoints: &ndarray::Array2<T>,
    ) -> NnResult<ndarray::Array2<T>>;
    /// Descriptor dimension (256 for SuperPoint, 64 for XFeat).
    fn descriptor_dim(&self) -> usize;
    /// A short name for reports ("superpoint", "xfeat").
    fn name(&self) -> &'static str;
}

/// A keypoint matcher (LightGlue, LighterGlue).
pub trait Matcher<T: Real>: Send + Sync {
    /// Matches set 0 against set 1.
    fn match_pair(&self, a: &KeypointSet<T>, b: &KeypointSet<T>) -> NnResult<Matches<T>>;
    /// A short name for reports.
    fn name(&self) -> &'static str;
}
