//! Image files: colour PNG/JPEG as [`image::RgbImage`] (`H x W x 3` u8, row-major), 16-bit depth PNGs in
//! millimetres as [`DepthMap`] in metres, and float depth as `.npy`.
//!
//! Depth convention (docs/CONVENTIONS.md): 16-bit PNG in millimetres where 0 and 65535 mean "no depth";
//! in memory metres as `f32` with NaN for "no depth".

use super::npz::NdArray;
use crate::util::atomic::write_atomic;
use image::RgbImage;
use std::path::{Path, PathBuf};

/// Errors of image reading and writing; each names the file.
#[derive(Debug, thiserror::Error)]
pub enum ImageError {
    #[error("{path}: cannot read image: {cause}")]
    Read {
        path: PathBuf,
        cause: image::ImageError,
    },
    #[error("{path}: cannot write image: {why}")]
    Write { path: PathBuf, why: String },
    #[error("{path}: expected a {expected} image, found {found}")]
    Format {
        path: PathBuf,
        expected: &'static str,
        found: String,
    },
    #[error("depth map of {width}x{height} has {len} values")]
    Shape {
        width: usize,
        height: usize,
        len: usize,
    },
}

/// Depth of a 16-bit PNG meaning "no depth" besides 0 (Kinect's saturation value).
pub const DEPTH_PNG_INVALID: u16 = 65535;

/// A depth map in metres, row-major (`metres[v * width + u]`), NaN where there is no depth; it
/// always holds `width * height` values.
#[derive(Clone, Debug, PartialEq)]
pub struct DepthMap {
    width: usize,
    height: usize,
    metres: Vec<f32>,
}

impl DepthMap {
    /// A map from row-major values; errors when the length is not `width * height`.
    pub fn new(width: usize, height: usize, metres: Vec<f32>) -> Result<Self, ImageError> {
        if metres.len() != width * height {
            return Err(ImageError::Shape {
                width,
                height,
                len: metres.len(),
            });
        }
        Ok(DepthMap {
            width,
            height,
            metres,
        })
    }

    /// A map of the given size with no valid depth.
    pub fn invalid(width: usize, height: usize) -> Self {
        DepthMap {
            width,
            height,
            metres: vec![f32::NAN; width * height],
        }
    }

    /// Width in pixels.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Height in pixels.
    pub fn height(&self) -> usize {
        self.height
    }

    /// The depths, row-major (`metres()[v * width + u]`).
    pub fn metres(&self) -> &[f32] {
        &self.metres
    }

    /// The depths, to change in place (the length stays `width * height`).
    pub fn metres_mut(&mut self) -> &mut [f32] {
        &mut self.metres
    }

    /// The depths, row-major, taken out of the map.
    pub fn into_metres(self) -> Vec<f32> {
        self.metres
    }

    /// Depth at column `u`, row `v` (NaN when invalid); `None` outside the image.
    pub fn get(&self, u: usize, v: usize) -> Option<f32> {
        (u < self.width && v < self.height).then(|| self.metres[v * self.width + u])
    }

    /// Number of pixels with a finite, positive depth.
    pub fn valid_count(&self) -> usize {
        self.metres
            .iter()
            .filter(|d| d.is_finite() && **d > 0.0)
            .count()
    }
}

/// Opens and decodes an image file of any format the `image` crate knows (guessed from the bytes).
fn decode(path: &Path) -> Result<image::DynamicImage, ImageError> {
    let read = |cause| ImageError::Read {
        path: path.to_path_buf(),
        cause,
    };
    image::ImageReader::open(path)
        .map_err(|e| read(image::ImageError::IoError(e)))?
        .with_guessed_format()
        .map_err(|e| read(image::ImageError::IoError(e)))?
        .decode()
        .map_err(read)
}

/// Reads a colour image (PNG or JPEG, any bit depth or channel count is converted to 8-bit RGB).
pub fn read_rgb(path: &Path) -> Result<RgbImage, ImageError> {
    let img = decode(path)?;
    Ok(img.to_rgb8())
}

fn encode_err(path: &Path, e: impl std::fmt::Display) -> ImageError {
    ImageError::Write {
        path: path.to_path_buf(),
        why: e.to_string(),
    }
}

/// JPEG quality of [`write_rgb`].
pub const JPEG_QUALITY: u8 = 95;

/// Writes a colour image atomically; the format follows the extension (`.png`, `.jpg`/`.jpeg` at
/// quality [`JPEG_QUALITY`]).
pub fn write_rgb(path: &Path, img: &RgbImage) -> Result<(), ImageError> {
    let format = image::ImageFormat::from_path(path).map_err(|e| encode_err(path, e))?;
    let mut bytes = Vec::new();
    if format == image::ImageFormat::Jpeg {
        let enc = image::codecs::jpeg::JpegEncoder::new_with_quality(&mut bytes, JPEG_QUALITY);
        img.write_with_encoder(enc)
            .map_err(|e| encode_err(path, e))?;
    } else {
        img.write_to(&mut std::io::Cursor::new(&mut bytes), format)
            .map_err(|e| encode_err(path, e))?;
    }
    write_atomic(path, &bytes).map_err(|e| encode_err(path, e))
}

/// Reads a 16-bit single-channel depth PNG in millimetres into metres: d = mm / 1000, and
/// 0 or 65535 -> NaN. Any other kind of image is a [`ImageError::Format`] error.
pub fn read_depth_png_mm(path: &Path) -> Result<DepthMap, ImageError> {
    let img = decode(path)?;
    let luma = match img {
        image::DynamicImage::ImageLuma16(l) => l,
        other => {
            return Err(ImageError::Format {
                path: path.to_path_buf(),
                expected: "16-bit greyscale",
                found: format!("{:?}", other.color()),
            })
        }
    };
    let (w, h) = (luma.width() as usize, luma.height() as usize);
    let metres = luma
        .as_raw()
        .iter()
        .map(|&mm| {
            if mm == 0 || mm == DEPTH_PNG_INVALID {
                f32::NAN
            } else {
                mm as f32 / 1000.0
            }
        })
        .collect();
    Ok(DepthMap {
        width: w,
        height: h,
        metres,
    })
}

/// Metres to the millimetre code of a depth PNG: round(d * 1000); NaN, non-positive and
/// unrepresentable depths (>= 65.5345 m) become 0 ("no depth").
pub fn depth_to_mm(d: f32) -> u16 {
    if !d.is_finite() || d <= 0.0 {
        return 0;
    }
    let mm = (d as f64 * 1000.0).round();
    if mm < 1.0 || mm >= DEPTH_PNG_INVALID as f64 {
        0
    } else {
        mm as u16
    }
}

/// Writes a depth map as a 16-bit PNG in millimetres (see [`depth_to_mm`]), atomically.
pub fn write_depth_png_mm(path: &Path, depth: &DepthMap) -> Result<(), ImageError> {
    let mm: Vec<u16> = depth.metres.iter().map(|&d| depth_to_mm(d)).collect();
    let img = image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_raw(
        depth.width as u32,
        depth.height as u32,
        mm,
    )
    .ok_or_else(|| encode_err(path, "buffer size"))?;
    let mut bytes = Vec::new();
    img.write_to(
        &mut std::io::Cursor::new(&mut bytes),
        image::ImageFormat::Png,
    )
    .map_err(|e| encode_err(path, e))?;
    write_atomic(path, &bytes).map_err(|e| encode_err(path, e))
}

/// Writes a depth map as a float32 `.npy` array of shape `H x W` in metres (NaN kept), atomically.
pub fn write_depth_npy(path: &Path, depth: &DepthMap) -> Result<(), ImageError> {
    let a = NdArray::f32(&[depth.height, depth.width], depth.metres.clone());
    write_atomic(path, &a.to_npy_bytes()).map_err(|e| encode_err(path, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmp(name: &str) -> PathBuf {
        std::env::temp_dir().join(format!("descsynth-img-{}-{name}", std::process::id()))
    }

    #[test]
    fn depth_png_round_trip_and_invalid_codes() {
        let d = DepthMap::new(3, 2, vec![0.0, 1.2345, f32::NAN, 65.534, 100.0, 0.0004]).unwrap();
        let p = tmp("d.png");
        write_depth_png_mm(&p, &d).unwrap();
        let back = read_depth_png_mm(&p).unwrap();
        assert_eq!((back.width, back.height), (3, 2));
        assert!(back.metres[0].is_nan());
        assert_eq!(back.metres[1], 1.235f32 * 1.0);
        assert!(back.metres[2].is_nan());
        assert_eq!(back.metres[3], 65.534);
        assert!(back.metres[4].is_nan(), "beyond 65.5 m is invalid");
        assert!(back.metres[5].is_nan(), "rounds to 0 mm");
        // a raw 65535 reads as invalid
        let raw = image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_raw(2, 1, vec![65535, 7])
            .unwrap();
        raw.save(&p).unwrap();
        let back = read_depth_png_mm(&p).unwrap();
        assert!(back.metres[0].is_nan());
        assert_eq!(back.metres[1], 0.007);
        std::fs::remove_file(&p).unwrap();
    }

    #[test]
    fn colour_round_trip_and_wrong_kinds() {
        let mut img = RgbImage::new(4, 3);
        for (i, p) in img.pixels_mut().enumerate() {
            *p = image::Rgb([i as u8 * 20, 255 - i as u8, 7]);
        }
        let p = tmp("c.png");
        write_rgb(&p, &img).unwrap();
        assert_eq!(read_rgb(&p).unwrap(), img);
        // a colour PNG is not a depth map
        assert!(matches!(
            read_depth_png_mm(&p),
            Err(ImageError::Format { .. })
        ));
        std::fs::write(&p, b"not a png").unwrap();
        assert!(matches!(read_rgb(&p), Err(ImageError::Read { .. })));
        std::fs::remove_file(&p).unwrap();
        assert!(matches!(read_rgb(&p), Err(ImageError::Read { .. })));
        assert!(DepthMap::new(2, 2, vec![0.0; 3]).is_err());
    }

    #[test]
    fn depth_npy_is_float32_hw() {
        let d = DepthMap::new(2, 3, vec![1.0, f32::NAN, 2.0, 3.0, 4.0, 5.5]).unwrap();
        let p = tmp("d.npy");
        write_depth_npy(&p, &d).unwrap();
        let bytes = std::fs::read(&p).unwrap();
        let a = crate::io::npz::parse_npy(&bytes, &p, "depth").unwrap();
        assert_eq!(a.shape, vec![3, 2]);
        let v = a.to_f64_vec();
        assert!(v[1].is_nan());
        assert_eq!(v[5], 5.5);
        std::fs::remove_file(&p).unwrap();
    }
}
