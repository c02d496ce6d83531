//! DSAC*-style training augmentation of labelled images (ais-lab/d2s `datasets/augmentation.py`
//! `dsacstar_augmentation`, `cfgs/7scenes.yaml` `train.augmentation.dsacstar`; DSAC*, Brachmann &
//! Rother 2021, Sec. 4): the image is scaled by `s ~ U[2/3, 3/2]` and rotated in the image plane by
//! `theta ~ U[-30, 30]` degrees; the keypoints move with it and keep their 3D labels, the camera
//! and pose change so that the labels still project onto them, and the keypoints are described
//! again on the warped image. D2S, which sees only descriptors, learns that a point looks different
//! from nearer, farther and rolled viewpoints.
//!
//! The warp in pixels (pixel centres at integers, docs/CONVENTIONS.md) with the pinhole
//! `K = [fx 0 cx; 0 fy cy]`:
//!
//! ```text
//! n  = ((u - cx) / fx, (v - cy) / fy)             normalised image coordinates
//! n' = R2(theta) n                                 roll about the optical axis
//! u' = s fx n'_x + s (cx + 1/2) - 1/2              scaled camera K'
//! v' = s fy n'_y + s (cy + 1/2) - 1/2
//! size' = (round(s W), round(s H))
//! pose'  : R' = Rz(theta) R,  t' = Rz(theta) t     (CamFromWorld; Rz rolls camera x, y)
//! ```
//!
//! so `project(K', pose', X) = warp(project(K, pose, X))` for every world point `X` exactly, which is
//! what the reprojection loss needs. Upstream rotates about the image centre and scales the points
//! by `s` (`points2d * scale_factor`), which differs from its own `cv2.resize` by `(s - 1) / 2` px
//! and from its rotated pose where the principal point is off-centre; rotating about the principal
//! point in normalised coordinates makes the three agree (docs/DEVIATIONS.md).
//!
//! Photometric part (upstream `random_brightness_contrast`, `cv2.convertScaleAbs`):
//! `v' = saturate(|alpha v + beta|)` with `alpha ~ U[1, 1 + 2 c]`, `beta ~ U[-100 b, 100 b]`.
//!
//! The image is resampled bilinearly from the source; where `s < 1` each output pixel averages an
//! `n x n` grid of such samples, `n = ceil(1 / s)` (an area filter like upstream's `cv2_area`
//! resize). Keypoints that leave the warped image or come within `border` px of its edge are
//! dropped (upstream `correct_points_inside_image`, border 4).

use super::data::TrainingImage;
use super::D2sError;
use crate::features::Extractor;
use crate::geometry::pose::CamFromWorld;
use crate::util::rng::Rng;
use nalgebra::{Matrix3, Vector3};
use ndarray::Array2;

/// The ranges augmentation draws from (upstream `cfgs/7scenes.yaml`, `train.augmentation`).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct AugmentConfig {
    /// Augmented copies made of each image (0: no augmentation).
    pub copies: usize,
    /// Largest roll in degrees (`aug_rotation`, 30).
    pub max_rotation_deg: f64,
    /// Scale range (`aug_scale_min` 2/3, `aug_scale_max` 3/2).
    pub scale_min: f64,
    pub scale_max: f64,
    /// `brightness` b and `contrast` c rates (0.02 each).
    pub brightness: f64,
    pub contrast: f64,
    /// Keypoints closer than this to the warped image's edge are dropped (4 px).
    pub border: f64,
}

impl Default for AugmentConfig {
    fn default() -> Self {
        AugmentConfig {
            copies: 0,
            max_rotation_deg: 30.0,
            scale_min: 2.0 / 3.0,
            scale_max: 1.5,
            brightness: 0.02,
            contrast: 0.02,
            border: 4.0,
        }
    }
}

impl AugmentConfig {
    /// Checks the ranges: finite, scales positive and ordered, rates and angle non-negative.
    pub fn validate(&self) -> Result<(), D2sError> {
        let finite = [
            self.max_rotation_deg,
            self.scale_min,
            self.scale_max,
            self.brightness,
            self.contrast,
            self.border,
        ]
        .iter()
        .all(|v| v.is_finite());
        if !(finite && self.scale_min > 0.0 && self.scale_min <= self.scale_max)
            || self.max_rotation_deg < 0.0
            || self.brightness < 0.0
            || self.contrast < 0.0
            || self.border < 0.0
        {
            return Err(D2sError::Invalid(format!(
                "augmentation ranges must be finite with 0 < scale_min <= scale_max and non-negative \
                 rotation, brightness, contrast and border: {self:?}"
            )));
        }
        Ok(())
    }

    /// One draw: scale, roll and photometric factors, in that order from `rng`.
    pub fn draw(&self, rng: &mut Rng) -> Augmentation {
        let scale = rng.uniform_range(self.scale_min, self.scale_max);
        let deg = rng.uniform_range(-self.max_rotation_deg, self.max_rotation_deg);
        let alpha = rng.uniform_range(1.0, 1.0 + 2.0 * self.contrast);
        let beta = rng.uniform_range(-100.0 * self.brightness, 100.0 * self.brightness);
        Augmentation {
            scale,
            theta: deg.to_radians(),
            alpha,
            beta,
        }
    }
}

/// One augmentation: scale `s`, roll `theta` (radians), contrast `alpha`, brightness `beta`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Augmentation {
    pub scale: f64,
    pub theta: f64,
    pub alpha: f64,
    pub beta: f64,
}

impl Augmentation {
    /// The identity (no change at all).
    pub fn identity() -> Self {
        Augmentation {
            scale: 1.0,
            theta: 0.0,
            alpha: 1.0,
            beta: 0.0,
        }
    }
}

/// The geometric part of an augmentation for one camera `[fx, fy, cx, cy, W, H]` (module docs).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct InPlaneWarp {
    camera: [f64; 6],
    camera_out: [f64; 6],
    cos: f64,
    sin: f64,
}

impl InPlaneWarp {
    /// The warp of `camera` by scale `scale` and roll `theta`.
    pub fn new(camera: [f64; 6], scale: f64, theta: f64) -> Result<Self, D2sError> {
        let [fx, fy, cx, cy, w, h] = camera;
        if !(camera.iter().all(|v| v.is_finite()) && fx > 0.0 && fy > 0.0 && w >= 1.0 && h >= 1.0)
            || !(scale.is_finite() && scale > 0.0 && theta.is_finite())
        {
            return Err(D2sError::Invalid(format!(
                "augmentation of camera {camera:?} by scale {scale}, roll {theta}: needs positive \
                 focal lengths and size and a finite positive scale"
            )));
        }
        let wo = (scale * w).round().max(1.0);
        let ho = (scale * h).round().max(1.0);
        let camera_out = [
            scale * fx,
            scale * fy,
            scale * (cx + 0.5) - 0.5,
            scale * (cy + 0.5) - 0.5,
            wo,
            ho,
        ];
        Ok(InPlaneWarp {
            camera,
            camera_out,
            cos: theta.cos(),
            sin: theta.sin(),
        })
    }

    /// `[fx', fy', cx', cy', W', H']` of the warped image.
    pub fn camera_out(&self) -> [f64; 6] {
        self.camera_out
    }

    /// Size `(W', H')` of the warped image.
    pub fn size_out(&self) -> (usize, usize) {
        (self.camera_out[4] as usize, self.camera_out[5] as usize)
    }

    /// Source pixel -> warped pixel.
    pub fn forward(&self, p: [f64; 2]) -> [f64; 2] {
        let [fx, fy, cx, cy, ..] = self.camera;
        let [gx, gy, ex, ey, ..] = self.camera_out;
        let (nx, ny) = ((p[0] - cx) / fx, (p[1] - cy) / fy);
        let (rx, ry) = (self.cos * nx - self.sin * ny, self.sin * nx + self.cos * ny);
        [gx * rx + ex, gy * ry + ey]
    }

    /// Warped pixel -> source pixel (the inverse of [`InPlaneWarp::forward`]).
    pub fn inverse(&self, p: [f64; 2]) -> [f64; 2] {
        let [fx, fy, cx, cy, ..] = self.camera;
        let [gx, gy, ex, ey, ..] = self.camera_out;
        let (rx, ry) = ((p[0] - ex) / gx, (p[1] - ey) / gy);
        let (nx, ny) = (
            self.cos * rx + self.sin * ry,
            -self.sin * rx + self.cos * ry,
        );
        [fx * nx + cx, fy * ny + cy]
    }

    /// The pose of the warped image: the camera rolled about its optical axis by the same angle.
    pub fn pose_out(&self, pose: &CamFromWorld<f64>) -> CamFromWorld<f64> {
        let rz = Matrix3::new(
            self.cos, -self.sin, 0.0, self.sin, self.cos, 0.0, 0.0, 0.0, 1.0,
        );
        let t: Vector3<f64> = rz * pose.translation;
        CamFromWorld::new(rz * pose.rotation, t)
    }
}

/// The image warped by `warp` (bilinear, area-averaged where it shrinks, black outside the
/// source) with contrast `alpha` and brightness `beta` applied: `saturate(|alpha v + beta|)`.
pub fn warp_image(
    image: &image::RgbImage,
    warp: &InPlaneWarp,
    alpha: f64,
    beta: f64,
) -> image::RgbImage {
    let (w, h) = (image.width() as usize, image.height() as usize);
    let (wo, ho) = warp.size_out();
    let scale = warp.camera_out[0] / warp.camera[0];
    let n = if scale < 1.0 {
        (1.0 / scale).ceil() as usize
    } else {
        1
    };
    let raw = image.as_raw();
    let mut warped = image::RgbImage::new(wo as u32, ho as u32);
    let out: &mut [u8] = &mut warped;
    let inv_n2 = 1.0 / (n * n) as f64;
    for (y, row) in out.chunks_mut(wo * 3).enumerate() {
        for x in 0..wo {
            let mut acc = [0.0f64; 3];
            for sy in 0..n {
                for sx in 0..n {
                    // sub-sample positions centred on the output pixel
                    let ox = x as f64 + (sx as f64 + 0.5) / n as f64 - 0.5;
                    let oy = y as f64 + (sy as f64 + 0.5) / n as f64 - 0.5;
                    let [u, v] = warp.inverse([ox, oy]);
                    let px = bilinear_rgb(raw, w, h, u, v);
                    for c in 0..3 {
                        acc[c] += px[c];
                    }
                }
            }
            for c in 0..3 {
                let v = (alpha * acc[c] * inv_n2 + beta).abs().round();
                row[x * 3 + c] = v.min(255.0) as u8;
            }
        }
    }
    warped
}

/// Bilinear RGB sample at (u, v), pixel centres at integers; pixels outside the image are black.
fn bilinear_rgb(raw: &[u8], w: usize, h: usize, u: f64, v: f64) -> [f64; 3] {
    let (x0, y0) = (u.floor(), v.floor());
    let (fx, fy) = (u - x0, v - y0);
    let mut out = [0.0; 3];
    for (dy, wy) in [(0.0, 1.0 - fy), (1.0, fy)] {
        for (dx, wx) in [(0.0, 1.0 - fx), (1.0, fx)] {
            let (xi, yi) = (x0 + dx, y0 + dy);
            let wgt = wx * wy;
            if wgt == 0.0 || xi < 0.0 || yi < 0.0 || xi >= w as f64 || yi >= h as f64 {
                continue;
            }
            let o = (yi as usize * w + xi as usize) * 3;
            for c in 0..3 {
                out[c] += wgt * raw[o + c] as f64;
            }
        }
    }
    out
}

/// An augmented copy of `sample` (whose keypoints were detected in `image`): the image warped by
/// `aug`, the keypoints carried along (those within `border` px of the new edge dropped) and
/// described again by `extractor` on the warped image, labels kept, camera and pose of the warp.
/// Errors when no keypoint stays inside.
pub fn augment(
    sample: &TrainingImage,
    image: &image::RgbImage,
    extractor: &dyn Extractor<f32>,
    aug: &Augmentation,
    border: f64,
    name: &str,
) -> Result<TrainingImage, D2sError> {
    let warp = InPlaneWarp::new(sample.camera, aug.scale, aug.theta)?;
    if (image.width() as f64, image.height() as f64) != (sample.camera[4], sample.camera[5]) {
        return Err(D2sError::Invalid(format!(
            "{}: image is {}x{} but the camera says {}x{}",
            sample.name,
            image.width(),
            image.height(),
            sample.camera[4],
            sample.camera[5]
        )));
    }
    let warped = warp_image(image, &warp, aug.alpha, aug.beta);
    let (wo, ho) = warp.size_out();
    let mut keep = Vec::new();
    let mut moved = Vec::new();
    for (i, &p) in sample.keypoints.iter().enumerate() {
        let q = warp.forward(p);
        if q[0] >= border
            && q[1] >= border
            && q[0] < wo as f64 - border
            && q[1] < ho as f64 - border
        {
            keep.push(i);
            moved.push(q);
        }
    }
    if keep.is_empty() {
        return Err(D2sError::Invalid(format!(
            "{name}: no keypoint of {} stays inside the augmented image",
            sample.name
        )));
    }
    let kp = Array2::from_shape_fn((moved.len(), 2), |(i, c)| moved[i][c] as f32);
    let descriptors = extractor.describe(&warped, &kp)?;
    let labels: Vec<[f64; 3]> = keep.iter().map(|&i| sample.points3d[i]).collect();
    TrainingImage::from_labels(
        name,
        moved,
        descriptors,
        labels,
        warp.camera_out(),
        warp.pose_out(&sample.pose),
    )
}

/// `cfg.copies` augmented copies of each `(sample, image)`, drawn from
/// `Rng::new(seed).fork(AUGMENT_STREAM).fork(i).fork(c)` for copy `c` of image `i` (so a copy does
/// not depend on the others), named `<name>#aug<c>`.
pub fn augment_all(
    samples: &[(&TrainingImage, &image::RgbImage)],
    extractor: &dyn Extractor<f32>,
    cfg: &AugmentConfig,
    seed: u64,
    mut progress: impl FnMut(),
) -> Result<Vec<TrainingImage>, D2sError> {
    cfg.validate()?;
    let root = Rng::new(seed).fork(AUGMENT_STREAM);
    let mut out = Vec::with_capacity(samples.len() * cfg.copies);
    for (i, (sample, image)) in samples.iter().enumerate() {
        for c in 0..cfg.copies {
            let mut rng = root.fork(i as u64).fork(c as u64);
            let aug = cfg.draw(&mut rng);
            let name = format!("{}#aug{c}", sample.name);
            out.push(augment(sample, image, extractor, &aug, cfg.border, &name)?);
            progress();
        }
    }
    Ok(out)
}

/// RNG stream of [`augment_all`].
pub const AUGMENT_STREAM: u64 = 0x6175_6776;
