//! Pseudo ground-truth poses from a pose file, brought into the dataset's metric world frame.
//!
//! 7-Scenes' own poses (`pose.txt`) come from KinectFusion tracking of the *depth* camera; moved to
//! the colour camera with a constant rig transform they are off by a few centimetres and about a
//! degree where the colour images are concerned (Brachmann et al., "On the Limits of Pseudo Ground
//! Truth in Visual Camera Re-localisation", ICCV 2021, who publish SfM poses of the colour images of
//! every 7-Scenes and 12-Scenes frame as `name qw qx qy qz tx ty tz f`, camera-from-world). Over 50
//! frames of RedKitchen seq-01 the relative rotations of the two disagree by 1.6 degrees (median):
//! 7 pixels at 320x240, the blur of a NeRF fitted to those images.
//!
//! An SfM reconstruction has its own world frame and scale, while the depth maps are metric in the
//! sensor's scale (which KinectFusion's poses share). [`fit_similarity`] finds the similarity
//! `x_dataset = s R x_file + t` that maps the file's camera centres onto the dataset's (Umeyama,
//! "Least-squares estimation of transformation parameters between two point patterns", PAMI 1991),
//! and [`Dataset::use_pose_file`](super::Dataset::use_pose_file) replaces every frame's pose by the
//! file's, mapped by it: relative poses are the file's, scale and world frame the dataset's.

use nalgebra::{Matrix3, Vector3};

/// `x_dataset = scale * rotation * x_file + translation`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Similarity {
    pub scale: f64,
    pub rotation: Matrix3<f64>,
    pub translation: Vector3<f64>,
}

impl Similarity {
    /// Applies the similarity to a point.
    pub fn apply(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.scale * (self.rotation * p) + self.translation
    }
}

/// What [`Dataset::use_pose_file`](super::Dataset::use_pose_file) fitted and changed.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct PoseFileFit {
    /// Number of frames (all of the dataset's).
    pub frames: usize,
    /// Scale from the file's world to the dataset's (`s`).
    pub scale: f64,
    /// Distance between each frame's mapped camera centre and the dataset's own: median and
    /// largest, metres.
    pub centre_residual_median_m: f64,
    pub centre_residual_max_m: f64,
}

impl PoseFileFit {
    /// One line for a status message: the file, the frames, the scale and the centre residuals.
    pub fn describe(&self, file: &std::path::Path) -> String {
        format!(
            "poses from {}: {} frames, scale {:.4} to the scene's, camera centres {:.1} cm from the scene's (median; largest {:.1} cm)",
            file.display(),
            self.frames,
            self.scale,
            100.0 * self.centre_residual_median_m,
            100.0 * self.centre_residual_max_m
        )
    }
}

/// The least-squares similarity with `dst_i ~ s R src_i + t` (Umeyama 1991, eqs. 40-42: the SVD of
/// the cross-covariance `Sigma = 1/n sum (dst_i - mu_d)(src_i - mu_s)^T = U D V^T`, `R = U S V^T`
/// with `S = diag(1, 1, det(U) det(V))`, `s = tr(D S) / sigma_s^2`, `t = mu_d - s R mu_s`). `None`
/// when the lengths differ, there are fewer than 3 points, or the source points are (nearly)
/// collinear, so that the rotation about their line is not determined.
pub fn fit_similarity(src: &[Vector3<f64>], dst: &[Vector3<f64>]) -> Option<Similarity> {
    let n = src.len();
    if n < 3 || dst.len() != n {
        return None;
    }
    let nf = n as f64;
    let mu_s = src.iter().fold(Vector3::zeros(), |a, p| a + p) / nf;
    let mu_d = dst.iter().fold(Vector3::zeros(), |a, p| a + p) / nf;
    let mut cov = Matrix3::zeros();
    let mut var_s = 0.0;
    for (s, d) in src.iter().zip(dst) {
        let (a, b) = (s - mu_s, d - mu_d);
        cov += b * a.transpose();
        var_s += a.norm_squared();
    }
    cov /= nf;
    var_s /= nf;
    let svd = cov.svd(true, true);
    let (u, v_t) = (svd.u?, svd.v_t?);
    // nalgebra's `svd` returns the singular values in descending order
    let mut sv = svd.singular_values;
    if var_s.is_nan() || var_s <= 0.0 || sv[1] <= 1e-9 * sv[0].max(f64::MIN_POSITIVE) {
        return None;
    }
    // Umeyama's S: flip the axis of the smallest singular value when U V^T is a reflection
    let mut s_diag = Vector3::new(1.0, 1.0, 1.0);
    if u.determinant() * v_t.determinant() < 0.0 {
        s_diag[2] = -1.0;
    }
    let rotation = u * Matrix3::from_diagonal(&s_diag) * v_t;
    sv.component_mul_assign(&s_diag);
    let scale = sv.sum() / var_s;
    let translation = mu_d - scale * (rotation * mu_s);
    Some(Similarity {
        scale,
        rotation,
        translation,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::util::rng::Rng;
    use nalgebra::Rotation3;

    #[test]
    fn recovers_a_known_similarity_and_refuses_degenerate_points() {
        let mut rng = Rng::new(5);
        for _ in 0..20 {
            let r = *Rotation3::from_scaled_axis(Vector3::new(
                rng.normal(),
                rng.normal(),
                rng.normal(),
            ))
            .matrix();
            let truth = Similarity {
                scale: 0.5 + rng.uniform() * 2.0,
                rotation: r,
                translation: Vector3::new(rng.normal(), rng.normal(), rng.normal()),
            };
            let src: Vec<Vector3<f64>> = (0..12)
                .map(|_| Vector3::new(rng.normal(), rng.normal(), rng.normal()))
                .collect();
            let dst: Vec<Vector3<f64>> = src.iter().map(|p| truth.apply(p)).collect();
            let fit = fit_similarity(&src, &dst).unwrap();
            assert!((fit.scale - truth.scale).abs() < 1e-12);
            assert!((fit.rotation - truth.rotation).abs().max() < 1e-12);
            assert!((fit.translation - truth.translation).abs().max() < 1e-12);
            assert!((fit.rotation.determinant() - 1.0).abs() < 1e-12);
        }
        // collinear, too few, mismatched
        let line: Vec<Vector3<f64>> = (0..5).map(|i| Vector3::new(i as f64, 0.0, 0.0)).collect();
        assert!(fit_similarity(&line, &line).is_none());
        let few = [Vector3::zeros(), Vector3::x()];
        assert!(fit_similarity(&few, &few).is_none());
        let pts: Vec<Vector3<f64>> = (0..4)
            .map(|i| Vector3::new(i as f64, (i * i) as f64, 1.0))
            .collect();
        assert!(fit_similarity(&pts, &pts[..3]).is_none());
        assert!(fit_similarity(&pts, &pts).is_some());
    }

    /// `use_pose_file` maps a file written in another world frame and scale back onto the
    /// dataset's poses, keeps the relative poses of the file, and refuses a file that misses a
    /// frame (leaving the poses as they were).
    #[test]
    fn pose_file_is_mapped_into_the_dataset_frame() {
        use crate::dataset::{sevenscenes::default_colour_camera, Dataset, DepthFromColour, Frame};
        use crate::geometry::pose::WorldFromCam;
        use crate::io::poselist::{write_pose_list, PoseEntry};
        let mut rng = Rng::new(9);
        let rot = |rng: &mut Rng, s: f64| {
            *Rotation3::from_scaled_axis(Vector3::new(rng.normal(), rng.normal(), rng.normal()) * s)
                .matrix()
        };
        let frames: Vec<Frame> = (0..6)
            .map(|i| Frame {
                name: format!("seq-01/frame-{:06}.color.png", 2 * i),
                sequence: "seq-01".into(),
                colour_path: "unused.png".into(),
                depth_path: None,
                pose: WorldFromCam::new(
                    rot(&mut rng, 0.5),
                    Vector3::new(rng.normal(), rng.normal(), rng.normal()),
                ),
                camera: default_colour_camera(),
            })
            .collect();
        let mut ds = Dataset {
            root: "scene".into(),
            frames: frames.clone(),
            colour_camera: default_colour_camera(),
            depth_camera: default_colour_camera(),
            depth_from_colour: DepthFromColour::identity(),
            depth_scale: 1000.0,
        };
        // the file's world: x_file = s R x_dataset + t, with a small per-frame rotation error
        let (s, r, t) = (1.047, rot(&mut rng, 1.0), Vector3::new(0.3, -1.0, 2.0));
        let wobble = rot(&mut rng, 0.01);
        let entries: Vec<PoseEntry> = frames
            .iter()
            .enumerate()
            .map(|(i, f)| {
                let w = if i == 3 { wobble } else { Matrix3::identity() };
                let p =
                    WorldFromCam::new(r * f.pose.rotation * w, s * (r * f.pose.translation) + t);
                PoseEntry {
                    // names as other tools write them: another extension, no suffix
                    name: if i % 2 == 0 {
                        f.name.replace(".png", ".jpg")
                    } else {
                        f.name.trim_end_matches(".color.png").to_string()
                    },
                    pose: p.inverse(),
                    focal: Some(525.5),
                }
            })
            .collect();
        let dir = std::env::temp_dir().join(format!("descsynth-pgt-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("pgt.txt");
        write_pose_list(&file, &entries).unwrap();
        let fit = ds.use_pose_file(&file).unwrap();
        assert_eq!(fit.frames, 6);
        assert!((fit.scale - 1.0 / s).abs() < 1e-9, "{}", fit.scale);
        assert!(fit.centre_residual_max_m < 1e-9);
        for (i, (a, b)) in ds.frames.iter().zip(&frames).enumerate() {
            let w = if i == 3 { wobble } else { Matrix3::identity() };
            assert!(
                (a.pose.rotation - b.pose.rotation * w).abs().max() < 1e-6,
                "frame {i}"
            );
            assert!((a.pose.translation - b.pose.translation).abs().max() < 1e-6);
        }
        // a frame without a pose in the file: an error naming it, poses unchanged
        write_pose_list(&file, &entries[..5]).unwrap();
        let before = ds.frames.clone();
        let e = ds.use_pose_file(&file).unwrap_err().to_string();
        assert!(e.contains("no pose for frame seq-01/frame-000010"), "{e}");
        assert_eq!(ds.frames, before);
        std::fs::remove_dir_all(&dir).ok();
    }
}
