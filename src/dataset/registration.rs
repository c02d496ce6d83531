//! Registration of a depth map to the colour camera, and scene coordinates from depth.
//!
//! 7-Scenes' Kinect has two cameras: depth (f = 585, c = (320, 240)) and colour (f = 525,
//! c = (320, 240)). A colour pixel's depth is found by back-projecting every depth pixel with the depth
//! intrinsics, moving the point into the colour frame with the constant rig transform, projecting it
//! with the colour intrinsics and keeping the nearest depth per colour pixel (a z-buffer). Reading the
//! depth image at the colour pixel's own coordinates would be wrong by the 585/525 scale.

use super::nearest_pixel;
use crate::geometry::camera::Camera;
use crate::geometry::pose::WorldFromCam;
use crate::geometry::GeometryError;
use crate::io::image::DepthMap;
use nalgebra::{Matrix3, Rotation3, Vector2, Vector3};

/// The rigid transform from the colour camera frame to the depth camera frame of an RGB-D rig:
/// x_depth = R x_colour + t.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DepthFromColour {
    pub rotation: Matrix3<f64>,
    pub translation: Vector3<f64>,
}

/// Rotation vector (degrees) of 7-Scenes' depth-from-colour transform.
pub const SEVEN_SCENES_ROTVEC_DEG: [f64; 3] = [-0.467_522_3, 0.451_944_2, 0.155_014_4];
/// Translation (metres) of 7-Scenes' depth-from-colour transform.
pub const SEVEN_SCENES_TRANSLATION_M: [f64; 3] = [0.025_554_556, -0.000_060_548, -0.002_171_344];

impl DepthFromColour {
    /// One camera for both (the synthetic room, or data already registered).
    pub fn identity() -> Self {
        DepthFromColour {
            rotation: Matrix3::identity(),
            translation: Vector3::zeros(),
        }
    }

    /// 7-Scenes' constant transform, estimated by this project as the mean over the 250 RedKitchen
    /// seq-01 frames of pose.txt^-1 * (colour pose of `pgt_dslam_rgb.txt`)^-1 (entry-wise std below
    /// 5e-5): translation (2.555, -0.006, -0.217) cm, rotation vector (-0.468, 0.452, 0.155) degrees
    /// (0.67 degrees). See $DESCSYNTH_DATA/README.md.
    pub fn seven_scenes() -> Self {
        let rv = Vector3::from(SEVEN_SCENES_ROTVEC_DEG).map(f64::to_radians);
        DepthFromColour {
            rotation: *Rotation3::from_scaled_axis(rv).matrix(),
            translation: Vector3::from(SEVEN_SCENES_TRANSLATION_M),
        }
    }

    /// Whether this is exactly the identity.
    pub fn is_identity(&self) -> bool {
        self.rotation == Matrix3::identity() && self.translation == Vector3::zeros()
    }

    /// x_depth = R x_colour + t.
    pub fn colour_to_depth(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.rotation * p + self.translation
    }

    /// x_colour = R^T (x_depth - t).
    pub fn depth_to_colour(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.rotation.transpose() * (p - self.translation)
    }

    /// The colour camera's pose from the depth camera's: world_from_colour = world_from_depth *
    /// depth_from_colour.
    pub fn colour_pose(&self, world_from_depth: &WorldFromCam<f64>) -> WorldFromCam<f64> {
        WorldFromCam::new(
            world_from_depth.rotation * self.rotation,
            world_from_depth.rotation * self.translation + world_from_depth.translation,
        )
    }
}

/// The depth map has the size of `camera` (named `what` in the error).
fn check_size(depth: &DepthMap, camera: &Camera, what: &str) -> Result<(), GeometryError> {
    if depth.width() != camera.width || depth.height() != camera.height {
        return Err(GeometryError::Invalid(format!(
            "depth map {}x{} does not match the {what} {}x{}",
            depth.width(),
            depth.height(),
            camera.width,
            camera.height
        )));
    }
    Ok(())
}

/// Registers `depth` (metres, NaN = none, in `depth_camera`) to `colour_camera`: for each valid depth
/// pixel (u, v, d), X_d = unproject(u, v, d), X_c = R^T (X_d - t), (u', v') = project_colour(X_c);
/// the colour pixel nearest to (u', v') keeps the smallest X_c.z (z-buffer). Colour pixels no depth
/// pixel lands on are NaN (no hole filling). With the identity transform and equal cameras the
/// output equals the input. Deterministic (the minimum does not depend on order).
pub fn register_depth(
    depth: &DepthMap,
    depth_camera: &Camera,
    colour_camera: &Camera,
    depth_from_colour: &DepthFromColour,
) -> Result<DepthMap, GeometryError> {
    check_size(depth, depth_camera, "depth camera")?;
    let (w, h) = (colour_camera.width, colour_camera.height);
    if depth_from_colour.is_identity() && depth_camera == colour_camera {
        return Ok(depth.clone());
    }
    let mut out = vec![f32::INFINITY; w * h];
    for v in 0..depth.height() {
        for u in 0..depth.width() {
            let d = depth.metres()[v * depth.width() + u];
            if !(d.is_finite() && d > 0.0) {
                continue;
            }
            let xd = depth_camera.unproject(&Vector2::new(u as f64, v as f64), d as f64)?;
            let xc = depth_from_colour.depth_to_colour(&xd);
            let Some(uv) = colour_camera.project(&xc) else {
                continue;
            };
            if let Some((cu, cv)) = nearest_pixel(&uv, w, h) {
                let z = xc.z as f32;
                let slot = &mut out[cv * w + cu];
                if z < *slot {
                    *slot = z;
                }
            }
        }
    }
    for z in out.iter_mut() {
        if !z.is_finite() {
            *z = f32::NAN;
        }
    }
    Ok(DepthMap::new(w, h, out).expect("w * h values"))
}

/// Scene coordinates: for each pixel (u, v) of a depth map registered to `camera`, the world point
/// X = R (d * n(u, v)) + t with n the normalised ray (x/z, y/z, 1) and (R, t) = `pose`
/// (world-from-camera); NaN where the depth is invalid. Row-major, `H x W`.
pub fn scene_coordinates(
    depth: &DepthMap,
    camera: &Camera,
    pose: &WorldFromCam<f64>,
) -> Result<Vec<Vector3<f64>>, GeometryError> {
    check_size(depth, camera, "camera")?;
    let nan = Vector3::repeat(f64::NAN);
    let mut out = Vec::with_capacity(depth.metres().len());
    for v in 0..depth.height() {
        for u in 0..depth.width() {
            let d = depth.metres()[v * depth.width() + u];
            if !(d.is_finite() && d > 0.0) {
                out.push(nan);
                continue;
            }
            let xc = camera.unproject(&Vector2::new(u as f64, v as f64), d as f64)?;
            out.push(pose.transform_point(&xc));
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn constant_matches_its_description() {
        let t = DepthFromColour::seven_scenes();
        let ang = crate::geometry::quaternion::rotation_angle(&t.rotation).to_degrees();
        assert!((ang - 0.67).abs() < 0.005, "{ang}");
        assert!((t.translation.norm() * 100.0 - 2.564).abs() < 0.01);
        let p = Vector3::new(0.3, -0.2, 1.7);
        assert!((t.depth_to_colour(&t.colour_to_depth(&p)) - p).norm() < 1e-15);
    }

    #[test]
    fn registration_of_a_plane_keeps_it_a_plane() {
        // fronto-parallel plane at 2 m seen by the depth camera; after registration every valid
        // colour pixel's point lies on the same plane (moved into the colour frame)
        let dc = Camera::pinhole(64, 48, 58.5, 58.5, 32.0, 24.0).unwrap();
        let cc = Camera::pinhole(64, 48, 52.5, 52.5, 32.0, 24.0).unwrap();
        let t = DepthFromColour::seven_scenes();
        let depth = DepthMap::new(64, 48, vec![2.0; 64 * 48]).unwrap();
        let reg = register_depth(&depth, &dc, &cc, &t).unwrap();
        let valid = reg.valid_count();
        assert!(valid > 64 * 48 * 8 / 10, "{valid}");
        for v in 0..48 {
            for u in 0..64 {
                let z = reg.metres()[v * 64 + u];
                if z.is_nan() {
                    continue;
                }
                let xc = cc
                    .unproject(&Vector2::new(u as f64, v as f64), z as f64)
                    .unwrap();
                let xd = t.colour_to_depth(&xc);
                // nearest-pixel rounding moves the sample by at most half a colour pixel along
                // the plane; the depth itself is exact at the splatted sample, so allow the
                // plane's tilt times that shift
                assert!((xd.z - 2.0).abs() < 2e-3, "{u} {v} {}", xd.z);
            }
        }
        let same = register_depth(&depth, &dc, &dc, &DepthFromColour::identity()).unwrap();
        assert_eq!(same, depth);
        assert!(register_depth(&depth, &cc.scaled(32, 24), &cc, &t).is_err());
    }

    #[test]
    fn scene_coordinates_invert_projection() {
        let cam = Camera::pinhole(8, 6, 10.0, 11.0, 3.5, 2.5).unwrap();
        let q = crate::geometry::quaternion::Quat::new(0.8, 0.2, -0.1, 0.3)
            .normalized()
            .unwrap();
        let pose = WorldFromCam::from_quat(&q, Vector3::new(1.0, 2.0, -0.5));
        let mut m = vec![1.5f32; 48];
        m[7] = f32::NAN;
        let d = DepthMap::new(8, 6, m).unwrap();
        let sc = scene_coordinates(&d, &cam, &pose).unwrap();
        assert!(sc[7].x.is_nan());
        let cfw = pose.inverse();
        for (i, x) in sc.iter().enumerate() {
            if i == 7 {
                continue;
            }
            let uv = cam.project(&cfw.transform_point(x)).unwrap();
            assert!((uv - Vector2::new((i % 8) as f64, (i / 8) as f64)).norm() < 1e-12);
            assert!((cfw.transform_point(x).z - 1.5).abs() < 1e-12);
        }
    }
}
