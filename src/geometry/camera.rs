//! Camera intrinsics: pinhole and COLMAP's SIMPLE_RADIAL; projection, back-projection and rays.
//!
//! Pixel convention (docs/CONVENTIONS.md): the centre of pixel (column i, row j) is at (u, v) = (i, j);
//! u grows to the right, v downwards; the camera looks along +z with x right and y down.

use super::pose::CamFromWorld;
use super::GeometryError;
use nalgebra::{RealField, Vector2, Vector3};

/// Intrinsic model.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum CameraModel {
    /// u = fx x/z + cx, v = fy y/z + cy.
    Pinhole { fx: f64, fy: f64, cx: f64, cy: f64 },
    /// COLMAP SIMPLE_RADIAL: with (a, b) = (x/z, y/z) and r² = a² + b², u = f a (1 + k r²) + cx,
    /// v = f b (1 + k r²) + cy.
    SimpleRadial { f: f64, cx: f64, cy: f64, k: f64 },
}

/// A camera: image size and intrinsics.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Camera {
    pub width: usize,
    pub height: usize,
    pub model: CameraModel,
}

impl Camera {
    /// A pinhole camera; errors on non-finite or non-positive focal lengths or an empty image.
    pub fn pinhole(
        width: usize,
        height: usize,
        fx: f64,
        fy: f64,
        cx: f64,
        cy: f64,
    ) -> Result<Self, GeometryError> {
        Camera::new(width, height, CameraModel::Pinhole { fx, fy, cx, cy })
    }

    /// A SIMPLE_RADIAL camera; same checks as [`Camera::pinhole`].
    pub fn simple_radial(
        width: usize,
        height: usize,
        f: f64,
        cx: f64,
        cy: f64,
        k: f64,
    ) -> Result<Self, GeometryError> {
        Camera::new(width, height, CameraModel::SimpleRadial { f, cx, cy, k })
    }

    /// A camera of any model; same checks as [`Camera::pinhole`] ([`Camera::validate`]).
    pub fn new(width: usize, height: usize, model: CameraModel) -> Result<Self, GeometryError> {
        let c = Camera {
            width,
            height,
            model,
        };
        c.validate()?;
        Ok(c)
    }

    /// Checks the parameters.
    pub fn validate(&self) -> Result<(), GeometryError> {
        if self.width == 0 || self.height == 0 {
            return Err(GeometryError::BadCamera(format!(
                "image size {}x{}",
                self.width, self.height
            )));
        }
        let (fs, others): (Vec<f64>, Vec<f64>) = match self.model {
            CameraModel::Pinhole { fx, fy, cx, cy } => (vec![fx, fy], vec![cx, cy]),
            CameraModel::SimpleRadial { f, cx, cy, k } => (vec![f], vec![cx, cy, k]),
        };
        if fs.iter().any(|f| !f.is_finite() || *f <= 0.0) {
            return Err(GeometryError::BadCamera(format!(
                "focal length must be finite and positive, got {fs:?}"
            )));
        }
        if others.iter().any(|v| !v.is_finite()) {
            return Err(GeometryError::BadCamera(format!(
                "non-finite principal point or distortion {others:?}"
            )));
        }
        Ok(())
    }

    /// The same camera for an image scaled by `s` (e.g. 0.25 for 640x480 -> 160x120): focal lengths and
    /// principal point scale as in the half-pixel-consistent form c' = (c + 0.5) s - 0.5.
    pub fn scaled(&self, new_width: usize, new_height: usize) -> Camera {
        let sx = new_width as f64 / self.width as f64;
        let sy = new_height as f64 / self.height as f64;
        let model = match self.model {
            CameraModel::Pinhole { fx, fy, cx, cy } => CameraModel::Pinhole {
                fx: fx * sx,
                fy: fy * sy,
                cx: (cx + 0.5) * sx - 0.5,
                cy: (cy + 0.5) * sy - 0.5,
            },
            CameraModel::SimpleRadial { f, cx, cy, k } => CameraModel::SimpleRadial {
                f: f * sx,
                cx: (cx + 0.5) * sx - 0.5,
                cy: (cy + 0.5) * sy - 0.5,
                k,
            },
        };
        Camera {
            width: new_width,
            height: new_height,
            model,
        }
    }

    /// (fx, fy, cx, cy) of the linear part.
    pub fn linear_params(&self) -> (f64, f64, f64, f64) {
        match self.model {
            CameraModel::Pinhole { fx, fy, cx, cy } => (fx, fy, cx, cy),
            CameraModel::SimpleRadial { f, cx, cy, .. } => (f, f, cx, cy),
        }
    }

    /// Distorts normalised coordinates (x/z, y/z) (identity for pinhole).
    pub fn distort<T: RealField + Copy>(&self, n: Vector2<T>) -> Vector2<T> {
        match self.model {
            CameraModel::Pinhole { .. } => n,
            CameraModel::SimpleRadial { k, .. } => {
                let r2 = n.norm_squared();
                n * (T::one() + T::from_subset(&k) * r2)
            }
        }
    }

    /// Undistorts distorted normalised coordinates by Newton iterations on the radius
    /// (r_d = r (1 + k r²)); exact for pinhole. Returns an error where the inverse does not converge
    /// (beyond the distortion's fold-over radius).
    pub fn undistort<T: RealField + Copy>(
        &self,
        d: Vector2<T>,
    ) -> Result<Vector2<T>, GeometryError> {
        match self.model {
            CameraModel::Pinhole { .. } => Ok(d),
            CameraModel::SimpleRadial { k, .. } => {
                let k = T::from_subset(&k);
                let rd = d.norm();
                if rd == T::zero() {
                    return Ok(d);
                }
                let mut r = rd;
                let three = T::from_subset(&3.0);
                for _ in 0..50 {
                    let f = r * (T::one() + k * r * r) - rd;
                    let df = T::one() + three * k * r * r;
                    if df <= T::zero() {
                        return Err(GeometryError::Invalid(
                            "undistortion beyond the fold-over radius".into(),
                        ));
                    }
                    let step = f / df;
                    r -= step;
                    if step.abs() <= T::default_epsilon() * (T::one() + r.abs()) {
                        break;
                    }
                }
                let resid = (r * (T::one() + k * r * r) - rd).abs();
                if !r.is_finite() || resid > T::from_subset(&1e-6) * (T::one() + rd) {
                    return Err(GeometryError::Invalid(
                        "undistortion did not converge".into(),
                    ));
                }
                Ok(d * (r / rd))
            }
        }
    }

    /// Projects a point in camera coordinates to a pixel; `None` when z <= 0.
    pub fn project<T: RealField + Copy>(&self, p: &Vector3<T>) -> Option<Vector2<T>> {
        if p.z <= T::zero() {
            return None;
        }
        let n = Vector2::new(p.x / p.z, p.y / p.z);
        let d = self.distort(n);
        let (fx, fy, cx, cy) = self.linear_params();
        Some(Vector2::new(
            T::from_subset(&fx) * d.x + T::from_subset(&cx),
            T::from_subset(&fy) * d.y + T::from_subset(&cy),
        ))
    }

    /// The normalised (undistorted) image coordinates (x/z, y/z) of a pixel.
    pub fn pixel_to_normalized<T: RealField + Copy>(
        &self,
        uv: &Vector2<T>,
    ) -> Result<Vector2<T>, GeometryError> {
        let (fx, fy, cx, cy) = self.linear_params();
        let d = Vector2::new(
            (uv.x - T::from_subset(&cx)) / T::from_subset(&fx),
            (uv.y - T::from_subset(&cy)) / T::from_subset(&fy),
        );
        self.undistort(d)
    }

    /// The camera-frame point at `depth` (its z coordinate, as depth maps store it) behind pixel `uv`.
    pub fn unproject<T: RealField + Copy>(
        &self,
        uv: &Vector2<T>,
        depth: T,
    ) -> Result<Vector3<T>, GeometryError> {
        let n = self.pixel_to_normalized(uv)?;
        Ok(Vector3::new(n.x * depth, n.y * depth, depth))
    }

    /// The world-frame ray through pixel `uv`: origin = camera centre, unit direction.
    pub fn ray<T: RealField + Copy>(
        &self,
        pose: &CamFromWorld<T>,
        uv: &Vector2<T>,
    ) -> Result<(Vector3<T>, Vector3<T>), GeometryError> {
        let n = self.pixel_to_normalized(uv)?;
        let d_cam = Vector3::new(n.x, n.y, T::one());
        let d_world = pose.rotation.transpose() * d_cam;
        Ok((pose.center(), d_world.normalize()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn project_unproject_round_trip() {
        for cam in [
            Camera::pinhole(640, 480, 525.0, 520.0, 320.0, 240.0).unwrap(),
            Camera::simple_radial(640, 480, 500.0, 319.5, 239.5, -0.08).unwrap(),
        ] {
            for &(u, v, d) in &[
                (10.0f64, 20.0f64, 1.5f64),
                (320.0, 240.0, 0.4),
                (630.0, 470.0, 3.0),
            ] {
                let p = cam.unproject(&Vector2::new(u, v), d).unwrap();
                let back = cam.project(&p).unwrap();
                assert!(
                    (back - Vector2::new(u, v)).norm() < 1e-9,
                    "{cam:?} {back:?}"
                );
                assert!((p.z - d).abs() < 1e-15);
            }
        }
    }

    #[test]
    fn bad_cameras_are_rejected() {
        assert!(Camera::pinhole(640, 480, 0.0, 1.0, 0.0, 0.0).is_err());
        assert!(Camera::pinhole(640, 480, -1.0, 1.0, 0.0, 0.0).is_err());
        assert!(Camera::pinhole(0, 480, 1.0, 1.0, 0.0, 0.0).is_err());
        assert!(Camera::simple_radial(640, 480, f64::NAN, 0.0, 0.0, 0.0).is_err());
    }

    #[test]
    fn behind_camera_does_not_project() {
        let cam = Camera::pinhole(640, 480, 525.0, 525.0, 320.0, 240.0).unwrap();
        assert!(cam.project(&Vector3::new(0.0, 0.0, -1.0)).is_none());
    }
}
