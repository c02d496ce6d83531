//! SuperPoint (DeTone et al. 2018) forward pass exactly as cvg/LightGlue `lightglue/superpoint.py`
//! (class `SuperPoint`, functions `simple_nms`, `top_k_keypoints`, `sample_descriptors`), with the
//! weight names of Magic Leap's `superpoint_v1.pth` (`conv1a` .. `conv4b`, `convPa`, `convPb`,
//! `convDa`, `convDb`).
//!
//! Pipeline on a `1 x 1 x H x W` greyscale image in [0, 1]:
//! 1. encoder: `relu(conv 3x3)` pairs 1a/1b, 2a/2b, 3a/3b with a 2x2 max pool after each pair, then
//!    4a/4b (all ReLU) -> `conv4b`, `128 x H/8 x W/8`;
//! 2. detector: `logits = convPb(relu(convPa(x)))` (65 channels), `softmax` over channels, drop the
//!    dustbin, depth-to-space 8 -> `H x W` score map;
//! 3. [`simple_nms`] with radius r, border removal (`remove_borders` pixels set to -1), keep
//!    `score > detection_threshold` in row-major (y, x) order, optional top-k by score;
//! 4. descriptor: `convDb(relu(convDa(x)))` (256 channels, `dense_desc_raw`), L2-normalised over
//!    channels, sampled at the keypoints by [`sample_descriptors`].

use super::{Extractor, KeypointSet};
use crate::io::weights::Weights;
use crate::nn::spatial::{
    l2_normalize_channels, l2_normalize_rows, max_pool2d, pixel_shuffle, sample_points, Activation,
    Conv2d, GridMode, Pool2d,
};
use crate::nn::{NnError, NnResult};
use crate::Real;
use ndarray::{s, Array1, Array2, Array4};
use std::path::Path;

/// Detection settings (upstream `SuperPoint.default_conf`).
#[derive(Clone, Debug, PartialEq)]
pub struct SuperPointConfig {
    /// Radius r of the NMS window `2 r + 1` (upstream default 4).
    pub nms_radius: usize,
    /// Pixels at each border whose scores are discarded (default 4; 0 disables).
    pub remove_borders: usize,
    /// Keep scores strictly above this (default 0.0005).
    pub detection_threshold: f64,
    /// Keep at most this many keypoints by score (`None` = all).
    pub max_num_keypoints: Option<usize>,
}

impl Default for SuperPointConfig {
    fn default() -> Self {
        SuperPointConfig {
            nms_radius: 4,
            remove_borders: 4,
            detection_threshold: 0.0005,
            max_num_keypoints: None,
        }
    }
}

/// Dense outputs of the network for one image (the arrays the reference stores).
#[derive(Clone, Debug)]
pub struct SuperPointDense<T> {
    /// `relu(conv4b(.))`, `1 x 128 x H/8 x W/8`.
    pub conv4b: Array4<T>,
    /// Detector logits `convPb(.)`, `1 x 65 x H/8 x W/8`.
    pub logits: Array4<T>,
    /// Raw descriptors `convDb(.)` before normalisation, `1 x 256 x H/8 x W/8`.
    pub desc_raw: Array4<T>,
}

/// The SuperPoint network with its configuration.
#[derive(Clone, Debug)]
pub struct SuperPoint<T> {
    encoder: Vec<Conv2d<T>>,
    conv_pa: Conv2d<T>,
    conv_pb: Conv2d<T>,
    conv_da: Conv2d<T>,
    conv_db: Conv2d<T>,
    /// Detection settings.
    pub config: SuperPointConfig,
}

/// The convolutions of `superpoint_v1.pth` in state-dict order: (name, input channels, output
/// channels, kernel size); the first 8 are the encoder, then the detector head (`convPa`, `convPb`)
/// and the descriptor head (`convDa`, `convDb`). Padding is `kernel / 2`, stride 1, with bias.
pub const LAYERS: [(&str, usize, usize, usize); 12] = [
    ("conv1a", 1, 64, 3),
    ("conv1b", 64, 64, 3),
    ("conv2a", 64, 64, 3),
    ("conv2b", 64, 64, 3),
    ("conv3a", 64, 128, 3),
    ("conv3b", 128, 128, 3),
    ("conv4a", 128, 128, 3),
    ("conv4b", 128, 128, 3),
    ("convPa", 128, 256, 3),
    ("convPb", 256, 65, 1),
    ("convDa", 128, 256, 3),
    ("convDb", 256, 256, 1),
];

impl<T: Real> SuperPoint<T> {
    /// Loads the weights from a file ([`Weights::load`]: `.npz`, and the formats it supports).
    pub fn load(path: &Path, config: SuperPointConfig) -> NnResult<Self> {
        Self::from_weights(&Weights::load(path)?, config)
    }

    /// Builds the network from tensors named as in `superpoint_v1.pth`; any missing, unexpected or
    /// wrongly shaped tensor is an error naming it.
    pub fn from_weights(w: &Weights, config: SuperPointConfig) -> NnResult<Self> {
        let mut r = w.reader();
        let mut convs = Vec::with_capacity(LAYERS.len());
        for (name, ci, co, k) in LAYERS {
            convs.push(Conv2d::from_reader(
                &mut r,
                name,
                ci,
                co,
                k,
                1,
                k / 2,
                true,
            )?);
        }
        let conv_db = convs.pop().expect("LAYERS has 12 entries");
        let conv_da = convs.pop().expect("LAYERS has 12 entries");
        let conv_pb = convs.pop().expect("LAYERS has 12 entries");
        let conv_pa = convs.pop().expect("LAYERS has 12 entries");
        let encoder = convs;
        r.finish()?;
        if !config.detection_threshold.is_finite() {
            return Err(NnError::InvalidArgument {
                op: "superpoint",
                why: "detection_threshold must be finite".into(),
            });
        }
        Ok(SuperPoint {
            encoder,
            conv_pa,
            conv_pb,
            conv_da,
            conv_db,
            config,
        })
    }

    /// Encoder and both heads on `1 x 1 x H x W` (H and W multiples of 8 give the reference's
    /// shapes; other sizes follow torch's floor rounding of the pools).
    pub fn dense(&self, image: &Array4<T>) -> NnResult<SuperPointDense<T>> {
        let (n, c, h, w) = image.dim();
        if n != 1 || c != 1 {
            return Err(NnError::BadShape {
                op: "superpoint",
                shape: image.shape().to_vec(),
                why: "expected a 1 x 1 x H x W greyscale image".into(),
            });
        }
        if h < 8 || w < 8 {
            return Err(NnError::BadShape {
                op: "superpoint",
                shape: image.shape().to_vec(),
                why: "image must be at least 8 x 8".into(),
            });
        }
        crate::nn::spatial::check_finite(
            "superpoint",
            image.as_standard_layout().as_slice().unwrap_or(&[]),
        )?;
        let pool = Pool2d::square(2, 2, 0);
        let mut x = image.to_owned();
        for (i, conv) in self.encoder.iter().enumerate() {
            x = conv.forward(&x, Activation::Relu)?;
            if i % 2 == 1 && i < 6 {
                x = max_pool2d(&x, pool)?;
            }
        }
        let cpa = self.conv_pa.forward(&x, Activation::Relu)?;
        let logits = self.conv_pb.forward(&cpa, Activation::Identity)?;
        let cda = self.conv_da.forward(&x, Activation::Relu)?;
        let desc_raw = self.conv_db.forward(&cda, Activation::Identity)?;
        Ok(SuperPointDense {
            conv4b: x,
            logits,
            desc_raw,
        })
    }

    /// The full forward pass on `1 x 1 x H x W` in [0, 1]: keypoints (x, y), scores, descriptors.
    pub fn detect(&self, image: &Array4<T>) -> NnResult<KeypointSet<T>> {
        let (_, _, h, w) = image.dim();
        let dense = self.dense(image)?;
        self.keypoints_from_dense(&dense, (w, h))
    }

    /// Steps 2-4 of the module doc from the dense maps; `image_size` is (W, H) of the input.
    pub fn keypoints_from_dense(
        &self,
        dense: &SuperPointDense<T>,
        image_size: (usize, usize),
    ) -> NnResult<KeypointSet<T>> {
        let scores = score_map(&dense.logits)?;
        let mut scores = simple_nms(&scores, self.config.nms_radius)?;
        remove_borders(&mut scores, self.config.remove_borders);
        let thr = T::of(self.config.detection_threshold);
        let (hs, ws) = scores.dim();
        let mut cand: Vec<(usize, usize, T)> = Vec::new();
        for y in 0..hs {
            for x in 0..ws {
                let v = scores[[y, x]];
                if v > thr {
                    cand.push((x, y, v));
                }
            }
        }
        if let Some(k) = self.config.max_num_keypoints {
            if k < cand.len() {
                // torch.topk(sorted=True): descending score; equal scores keep row-major order
                let mut idx: Vec<usize> = (0..cand.len()).collect();
                idx.sort_by(|&a, &b| {
                    cand[b]
                        .2
                        .partial_cmp(&cand[a].2)
                        .unwrap_or(std::cmp::Ordering::Equal)
                });
                cand = idx[..k].iter().map(|&i| cand[i]).collect();
            }
        }
        let kn = cand.len();
        let mut keypoints = Array2::<T>::zeros((kn, 2));
        let mut sc = Array1::<T>::zeros(kn);
        for (i, &(x, y, v)) in cand.iter().enumerate() {
            keypoints[[i, 0]] = T::of(x as f64);
            keypoints[[i, 1]] = T::of(y as f64);
            sc[i] = v;
        }
        let desc = l2_normalize_channels(&dense.desc_raw, 1e-12);
        let descriptors = sample_descriptors(&keypoints, &desc, 8)?;
        Ok(KeypointSet {
            image_size,
            keypoints,
            scores: sc,
            descriptors,
        })
    }
}

/// Channel softmax of `1 x 65 x h x w` logits without the dustbin, depth-to-space 8: the
/// `H x W` score map (`softmax(scores, 1)[:, :-1]`, then the permute/reshape of upstream).
///
/// The softmax is `exp(x - max) / sum exp(x - max)` over the 65 channels ([`crate::nn::dense::softmax`](fn@crate::nn::dense::softmax)).
pub fn score_map<T: Real>(logits: &Array4<T>) -> NnResult<Array2<T>> {
    let (n, c, _, _) = logits.dim();
    if n != 1 || c != 65 {
        return Err(NnError::BadShape {
            op: "superpoint.score_map",
            shape: logits.shape().to_vec(),
            why: "expected 1 x 65 x h x w logits".into(),
        });
    }
    let probs = crate::nn::dense::softmax::softmax(logits, 1)?;
    let cells = probs.slice(s![.., ..64, .., ..]).to_owned();
    let full = pixel_shuffle(&cells, 8)?;
    Ok(full.slice(s![0, 0, .., ..]).to_owned())
}

/// Upstream `simple_nms(scores, r)`: with `P` a `(2r+1)^2` max pool (stride 1, padding r),
/// `M = (s == P(s))`; twice: `S = P(M) > 0`, `s' = where(S, 0, s)`, `M |= (s' == P(s')) & !S`;
/// returns `where(M, s, 0)`.
pub fn simple_nms<T: Real>(scores: &Array2<T>, radius: usize) -> NnResult<Array2<T>> {
    let (h, w) = scores.dim();
    let pool = Pool2d::square(2 * radius + 1, 1, radius);
    let mp = |a: &Array2<T>| -> NnResult<Array2<T>> {
        let a4 = a
            .view()
            .into_shape_with_order((1, 1, h, w))
            .map_err(|e| NnError::Input(e.to_string()))?;
        let p = max_pool2d(&a4.to_owned(), pool)?;
        p.into_shape_with_order((h, w))
            .map_err(|e| NnError::Input(e.to_string()))
    };
    let zero = T::zero();
    let pooled = mp(scores)?;
    let mut max_mask: Array2<bool> = ndarray::Zip::from(scores)
        .and(&pooled)
        .map_collect(|&a, &b| a == b);
    for _ in 0..2 {
        let mf = max_mask.mapv(|m| if m { T::one() } else { zero });
        let supp_mask = mp(&mf)?.mapv(|v| v > zero);
        let supp_scores = ndarray::Zip::from(&supp_mask)
            .and(scores)
            .map_collect(|&s, &v| if s { zero } else { v });
        let ps = mp(&supp_scores)?;
        ndarray::Zip::from(&mut max_mask)
            .and(&supp_scores)
            .and(&ps)
            .and(&supp_mask)
            .for_each(|m, &s, &p, &sm| *m = *m || (s == p && !sm));
    }
    Ok(ndarray::Zip::from(&max_mask)
        .and(scores)
        .map_collect(|&m, &v| if m { v } else { zero }))
}

/// Sets the `pad` outermost rows and columns to -1 (upstream `scores[:, :pad] = -1` etc.).
pub fn remove_borders<T: Real>(scores: &mut Array2<T>, pad: usize) {
    if pad == 0 {
        return;
    }
    let (h, w) = scores.dim();
    let m1 = -T::one();
    for y in 0..h {
        for x in 0..w {
            if y < pad || x < pad || y + pad >= h || x + pad >= w {
                scores[[y, x]] = m1;
            }
        }
    }
}

/// Upstream `sample_descriptors(keypoints, descriptors, s)`: keypoints in pixels of the full image
/// are mapped to `g = 2 (k - s/2 + 0.5) / (w s - s/2 - 0.5, h s - s/2 - 0.5) - 1`, the (already
/// normalised) `1 x C x h x w` map is sampled bilinearly with `align_corners=True`, and each
/// sampled descriptor is L2-normalised again. Returns `K x C`.
pub fn sample_descriptors<T: Real>(
    keypoints: &Array2<T>,
    descriptors: &Array4<T>,
    s: usize,
) -> NnResult<Array2<T>> {
    let (_, _, h, w) = descriptors.dim();
    let sf = T::of(s as f64);
    let half = sf / T::of(2.0);
    let half_px = T::of(0.5);
    let dx = T::of(w as f64) * sf - half - half_px;
    let dy = T::of(h as f64) * sf - half - half_px;
    let two = T::of(2.0);
    let grid: Vec<[T; 2]> = keypoints
        .rows()
        .into_iter()
        .map(|k| {
            [
                (k[0] - half + half_px) / dx * two - T::one(),
                (k[1] - half + half_px) / dy * two - T::one(),
            ]
        })
        .collect();
    let d = sample_points(
        descriptors.slice(s![0, .., .., ..]),
        &grid,
        GridMode::Bilinear,
        true,
    )?;
    Ok(l2_normalize_rows(&d, 1e-12))
}

/// Greyscale `1 x 1 x H x W` in [0, 1] from an RGB image: `(0.299 r + 0.587 g + 0.114 b)` of the
/// values divided by 255 (kornia `rgb_to_grayscale`, as upstream's `SuperPoint.forward`).
pub fn grayscale_from_rgb<T: Real>(img: &image::RgbImage) -> Array4<T> {
    let (w, h) = img.dimensions();
    let mut out = Array4::<T>::zeros((1, 1, h as usize, w as usize));
    let k = T::of(255.0);
    let (wr, wg, wb) = (T::of(0.299), T::of(0.587), T::of(0.114));
    for (x, y, p) in img.enumerate_pixels() {
        let r = T::of(p[0] as f64) / k;
        let g = T::of(p[1] as f64) / k;
        let b = T::of(p[2] as f64) / k;
        out[[0, 0, y as usize, x as usize]] = wr * r + wg * g + wb * b;
    }
    out
}

impl<T: Real> Extractor<T> for SuperPoint<T> {
    fn extract(&self, image: &image::RgbImage) -> NnResult<KeypointSet<T>> {
        self.detect(&grayscale_from_rgb(image))
    }
    fn describe(&self, image: &image::RgbImage, keypoints: &Array2<T>) -> NnResult<Array2<T>> {
        check_keypoint_array("superpoint.describe", keypoints)?;
        let dense = self.dense(&grayscale_from_rgb(image))?;
        let desc = l2_normalize_channels(&dense.desc_raw, 1e-12);
        sample_descriptors(keypoints, &desc, 8)
    }
    fn descriptor_dim(&self) -> usize {
        256
    }
    fn name(&self) -> &'static str {
        "superpoint"
    }
}

/// `K x 2` with finite entries, or a typed error naming `op`.
pub(crate) fn check_keypoint_array<T: Real>(
    op: &'static str,
    keypoints: &Array2<T>,
) -> NnResult<()> {
    if keypoints.ncols() != 2 {
        return Err(NnError::BadShape {
            op,
            shape: keypoints.shape().to_vec(),
            why: "keypoints must be K x 2 (x, y)".into(),
        });
    }
    if keypoints.iter().any(|v| !v.is_finite()) {
        return Err(NnError::InvalidArgument {
            op,
            why: "keypoints hold NaN or infinite values".into(),
        });
    }
    Ok(())
}
