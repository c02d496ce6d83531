//! The posed training images: their checks, the scene cube around them and their depth points.

// Numeric kernels index several arrays with one loop variable (corners, axes, features, layers);
// index loops state that correspondence more plainly than zipped iterators.
#![allow(clippy::needless_range_loop, clippy::too_many_arguments)]

use crate::geometry::camera::Camera;
use crate::geometry::pose::CamFromWorld;
use crate::nerf::model::pixel_ray;
use crate::nerf::sampler::SceneBox;
use crate::nerf::NerfError;

/// One posed training image.
#[derive(Clone, Debug)]
pub struct TrainingView {
    pub image: image::RgbImage,
    /// z-depth in metres per pixel (`H x W`), NaN or 0 where invalid.
    pub depth: Option<Vec<f32>>,
    pub camera: Camera,
    pub pose: CamFromWorld<f64>,
}

/// Scene cube from the camera centres and (where present) the back-projected depth, enlarged by 5%;
/// without any depth, the centres' box padded by its extent plus one metre (an indoor-scale guess).
pub fn scene_box(views: &[TrainingView]) -> Result<SceneBox, NerfError> {
    scene_box_padded(views, 0.05)
}

/// [`scene_box`] with the cube enlarged by `padding` of its extent on every side where depth
/// exists (real scenes: the depth camera's field of view is narrower than the colour camera's,
/// so surfaces seen only by colour pixels can lie outside the depth points' box).
pub fn scene_box_padded(views: &[TrainingView], padding: f64) -> Result<SceneBox, NerfError> {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    let mut grow = |p: &[f64; 3]| {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    };
    let mut any_depth = false;
    for v in views {
        let c = v.pose.center();
        grow(&[c.x, c.y, c.z]);
        if let Some(d) = &v.depth {
            let (w, h) = (v.camera.width, v.camera.height);
            for y in (0..h).step_by(4) {
                for x in (0..w).step_by(4) {
                    let z = d[y * w + x] as f64;
                    if z.is_finite() && z > 0.0 {
                        let (o, dir, dz) = pixel_ray(&v.camera, &v.pose, x as f64, y as f64)?;
                        let t = z / dz;
                        grow(&[o[0] + t * dir[0], o[1] + t * dir[1], o[2] + t * dir[2]]);
                        any_depth = true;
                    }
                }
            }
        }
    }
    let ext = (0..3).map(|k| hi[k] - lo[k]).fold(0.0, f64::max);
    if !ext.is_finite() {
        return Err(NerfError::Input("no finite camera centres".into()));
    }
    let pad = if any_depth { padding * ext } else { ext + 1.0 };
    let size = ext + 2.0 * pad;
    let centre: Vec<f64> = (0..3).map(|k| 0.5 * (lo[k] + hi[k])).collect();
    Ok(SceneBox {
        lo: [
            centre[0] - size / 2.0,
            centre[1] - size / 2.0,
            centre[2] - size / 2.0,
        ],
        size: size.max(1e-3),
    })
}

/// Back-projected depth points of every `stride`-th pixel, in normalised scene coordinates.
pub fn depth_points(
    views: &[TrainingView],
    scene: &SceneBox,
    stride: usize,
) -> Result<Vec<[f64; 3]>, NerfError> {
    let mut out = Vec::new();
    for v in views {
        if let Some(d) = &v.depth {
            let (w, h) = (v.camera.width, v.camera.height);
            for y in (0..h).step_by(stride.max(1)) {
                for x in (0..w).step_by(stride.max(1)) {
                    let z = d[y * w + x] as f64;
                    if z.is_finite() && z > 0.0 {
                        let (o, dir, dz) = pixel_ray(&v.camera, &v.pose, x as f64, y as f64)?;
                        let t = z / dz;
                        out.push(scene.normalise(&[
                            o[0] + t * dir[0],
                            o[1] + t * dir[1],
                            o[2] + t * dir[2],
                        ]));
                    }
                }
            }
        }
    }
    Ok(out)
}

/// Normalised rays of every `stride`-th pixel of every view: those without a depth measurement
/// (origin, unit direction) and those with one (origin, unit direction, distance to the surface),
/// for [`OccupancyGrid::open_depth_holes`](crate::nerf::occupancy::OccupancyGrid::open_depth_holes).
#[allow(clippy::type_complexity)]
pub fn hole_and_depth_rays(
    views: &[TrainingView],
    scene: &SceneBox,
    stride: usize,
) -> Result<(Vec<([f64; 3], [f64; 3])>, Vec<([f64; 3], [f64; 3], f64)>), NerfError> {
    let (mut holes, mut depths) = (Vec::new(), Vec::new());
    for v in views {
        let (w, h) = (v.camera.width, v.camera.height);
        for y in (0..h).step_by(stride.max(1)) {
            for x in (0..w).step_by(stride.max(1)) {
                let (o, dir, dz) = pixel_ray(&v.camera, &v.pose, x as f64, y as f64)?;
                let on = scene.normalise(&o);
                // a view without a depth map is all hole
                let z = v.depth.as_ref().map_or(f64::NAN, |d| d[y * w + x] as f64);
                if z.is_finite() && z > 0.0 {
                    depths.push((on, dir, z / dz / scene.size));
                } else {
                    holes.push((on, dir));
                }
            }
        }
    }
    Ok((holes, depths))
}

pub(super) fn check_views(views: &[TrainingView]) -> Result<(), NerfError> {
    if views.is_empty() {
        return Err(NerfError::Input("no training views".into()));
    }
    for (i, v) in views.iter().enumerate() {
        v.camera
            .validate()
            .map_err(|e| NerfError::Input(format!("view {i}: {e}")))?;
        if v.image.width() as usize != v.camera.width
            || v.image.height() as usize != v.camera.height
        {
            return Err(NerfError::Shape(format!(
                "view {i}: image {}x{} but camera {}x{}",
                v.image.width(),
                v.image.height(),
                v.camera.width,
                v.camera.height
            )));
        }
        if let Some(d) = &v.depth {
            if d.len() != v.camera.width * v.camera.height {
                return Err(NerfError::Shape(format!(
                    "view {i}: depth has {} values, expected {}",
                    d.len(),
                    v.camera.width * v.camera.height
                )));
            }
        }
        let t = v.pose.translation;
        if !(t.x.is_finite() && t.y.is_finite() && t.z.is_finite()) {
            return Err(NerfError::Input(format!("view {i}: non-finite pose")));
        }
        let r = v.pose.rotation;
        if r.iter().any(|x| !x.is_finite()) {
            return Err(NerfError::Input(format!(
                "view {i}: non-finite rotation in the pose"
            )));
        }
        let err = (r.transpose() * r - nalgebra::Matrix3::identity())
            .abs()
            .max();
        if err > 1e-6 || r.determinant() < 0.0 {
            return Err(NerfError::Input(format!(
                "view {i}: the pose's rotation is not orthonormal (|R^T R - I| = {err:.2e}, det {:.6})",
                r.determinant()
            )));
        }
    }
    let with_depth: Vec<&Vec<f32>> = views.iter().filter_map(|v| v.depth.as_ref()).collect();
    if !with_depth.is_empty()
        && with_depth
            .iter()
            .all(|d| d.iter().all(|z| !(z.is_finite() && *z > 0.0)))
    {
        return Err(NerfError::Input(format!(
            "{} view(s) carry depth maps but no valid depth value (0, NaN or negative everywhere); \
             train without depth (--no-depth) or check the depth files",
            with_depth.len()
        )));
    }
    Ok(())
}
