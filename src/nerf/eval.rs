//! Image metrics of rendered views against real frames, defined once for `nerf eval`, the
//! trainer's held-out curve and the pipeline's renderer stage, so that their figures compare.

use super::NerfError;
use image::RgbImage;

/// PSNR in dB of a rendered image `rgb` (linear colours in [0, 1], `3 w h` values in the frame's
/// RGB order) against an 8-bit frame `truth` read as `truth / 255`, over the pixels `mask` keeps
/// (all of them when `None`):
///
/// `PSNR = -10 log10(MSE)`, `MSE = 1 / (3 n) sum_{kept pixels p, channels c} (rgb[p, c] - truth[p, c] / 255)^2`,
///
/// i.e. a peak of 1 on float images. This is nerfstudio's evaluation: `NerfactoModel.
/// get_image_metrics_and_images` (`nerfstudio/models/nerfacto.py`) scores the float render
/// `outputs["rgb"]` against the float ground truth with torchmetrics'
/// `PeakSignalNoiseRatio(data_range=1.0)`. The render is not quantised to 8 bits first. The MSE
/// is floored at 1e-12, so identical images give 120 dB rather than infinity. Accumulated in
/// float64 in pixel order (deterministic).
///
/// Errors: `rgb` or `mask` not the frame's size, a mask that keeps no pixel, a non-finite value.
pub fn psnr(rgb: &[f32], truth: &RgbImage, mask: Option<&[bool]>) -> Result<f64, NerfError> {
    let raw = truth.as_raw();
    if rgb.len() != raw.len() {
        return Err(NerfError::Shape(format!(
            "psnr: {} rendered values for a {}x{} frame ({} values)",
            rgb.len(),
            truth.width(),
            truth.height(),
            raw.len()
        )));
    }
    if let Some(m) = mask {
        if 3 * m.len() != raw.len() {
            return Err(NerfError::Shape(format!(
                "psnr: a mask of {} pixels for a {}x{} frame",
                m.len(),
                truth.width(),
                truth.height()
            )));
        }
    }
    let (mut se, mut n) = (0.0f64, 0usize);
    for (p, (x, y)) in rgb.chunks_exact(3).zip(raw.chunks_exact(3)).enumerate() {
        if mask.is_some_and(|m| !m[p]) {
            continue;
        }
        for c in 0..3 {
            let d = x[c] as f64 - y[c] as f64 / 255.0;
            se += d * d;
        }
        n += 3;
    }
    if n == 0 {
        return Err(NerfError::Input("psnr: the mask keeps no pixel".into()));
    }
    if !se.is_finite() {
        return Err(NerfError::Input(
            "psnr: the render holds a non-finite value".into(),
        ));
    }
    Ok(psnr_of_mse(se / n as f64))
}

/// `PSNR = -10 log10(max(MSE, 1e-12))` in dB for colours with a peak of 1: the one conversion
/// behind [`psnr`] and the trainer's batch PSNR (whose MSE is the colour loss of a batch).
pub fn psnr_of_mse(mse: f64) -> f64 {
    -10.0 * mse.max(1e-12).log10()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn psnr_of_a_hand_computed_case() {
        // a 2 x 1 frame of grey 128 against a render of 0.5 everywhere: every difference is
        // 0.5 - 128/255 = -1/510, MSE = 1/260100, PSNR = 10 log10(260100) = 54.151403521958725 dB
        let truth = RgbImage::from_pixel(2, 1, image::Rgb([128, 128, 128]));
        let p = psnr(&[0.5; 6], &truth, None).unwrap();
        assert!((p - 54.151_403_521_958_73).abs() < 1e-9, "{p}");
        // one pixel exact, the other off by 0.1 in red only: MSE = 0.01 / 6
        let truth = RgbImage::from_raw(2, 1, vec![0, 255, 51, 0, 255, 51]).unwrap();
        let rgb = [0.0, 1.0, 0.2, 0.1, 1.0, 0.2];
        let p = psnr(&rgb, &truth, None).unwrap();
        let want = -10.0 * ((0.1f32 as f64).powi(2) / 6.0).log10();
        assert!((p - want).abs() < 1e-9, "{p} vs {want}");
        // the mask drops the pixel that differs: identical images, the 120 dB floor
        assert_eq!(psnr(&rgb, &truth, Some(&[true, false])).unwrap(), 120.0);
        let only = psnr(&rgb, &truth, Some(&[false, true])).unwrap();
        assert!((only - (-10.0 * ((0.1f32 as f64).powi(2) / 3.0).log10())).abs() < 1e-9);
    }

    #[test]
    fn psnr_refuses_bad_input() {
        let truth = RgbImage::new(2, 1);
        assert!(matches!(
            psnr(&[0.0; 5], &truth, None),
            Err(NerfError::Shape(_))
        ));
        assert!(matches!(
            psnr(&[0.0; 6], &truth, Some(&[true])),
            Err(NerfError::Shape(_))
        ));
        assert!(matches!(
            psnr(&[0.0; 6], &truth, Some(&[false, false])),
            Err(NerfError::Input(_))
        ));
        let mut nan = [0.0; 6];
        nan[2] = f32::NAN;
        assert!(matches!(psnr(&nan, &truth, None), Err(NerfError::Input(_))));
    }
}
