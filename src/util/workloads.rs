//! Seeded benchmark inputs shared by the criterion benches (`benches/`) and `descsynth bench`, so
//! both time the same work at the sizes the issues benchmark (docs/PERFORMANCE.md).

use crate::d2s::{D2sError, TrainingImage};
use crate::features::lightglue::GlueInput;
use crate::geometry::pose::CamFromWorld;
use crate::nerf::hashgrid::{HashGrid, HashGridConfig, HashVariant};
use crate::nerf::{NerfError, TrainingView};
use crate::scene::{scene_camera, synthesis_test_path, test_path, training_path, Room, SceneError};
use crate::util::rng::Rng;
use nalgebra::{Vector2, Vector3};
use ndarray::{Array2, Array4};

/// Image width and height of every workload (640 x 480, the issues' benchmark size).
pub const WIDTH: usize = 640;
pub const HEIGHT: usize = 480;

/// A smooth `1 x c x 480 x 640` test image: `v = (sin(0.05 i) cos(0.07 j) + 1) / 2`, grey in
/// [0, 1] for `c = 1`, else `255 v (1 - 0.1 ch)` per channel (XFeat's [0, 255] input).
pub fn test_image(c: usize) -> Array4<f32> {
    Array4::from_shape_fn((1, c, HEIGHT, WIDTH), |(_, ch, i, j)| {
        let v = ((i as f32 * 0.05).sin() * (j as f32 * 0.07).cos() + 1.0) * 0.5;
        if c == 1 {
            v
        } else {
            v * 255.0 * (1.0 - 0.1 * ch as f32)
        }
    })
}

/// One side of a matcher input: `k` keypoints uniform in the 640 x 480 image (`k x 2`, x then y)
/// and unit-norm Gaussian descriptors `k x d`.
pub fn glue_side(rng: &mut Rng, k: usize, d: usize) -> (Array2<f32>, Array2<f32>) {
    let kp = Array2::from_shape_fn((k, 2), |(_, c)| {
        let extent = if c == 0 { WIDTH - 1 } else { HEIGHT - 1 };
        (rng.uniform() * extent as f64) as f32
    });
    let mut desc = Array2::from_shape_fn((k, d), |_| rng.normal() as f32);
    for mut row in desc.rows_mut() {
        let n = row.iter().map(|x| x * x).sum::<f32>().sqrt().max(1e-12);
        row.mapv_inplace(|x| x / n);
    }
    (kp, desc)
}

/// The matcher input of one side from [`glue_side`]'s arrays: a 640 x 480 image, float32
/// keypoints (as XFeat emits them), no scales / orientations.
pub fn glue_input<'a>(
    keypoints: &'a Array2<f32>,
    descriptors: &'a Array2<f32>,
) -> GlueInput<'a, f32> {
    GlueInput {
        keypoints: keypoints.view(),
        descriptors: descriptors.view(),
        image_size: [WIDTH as f32, HEIGHT as f32],
        scales_oris: None,
        f32_keypoints: true,
    }
}

/// The hash-encoding benchmark of issue 7: nerfacto's grid ([`HashGridConfig::default`]: 16
/// levels, 16 -> 2048, T = 2^19, F = 2) in `variant`, table `U(-1e-4, 1e-4)`, 2^16 positions
/// uniform in [0, 1]^3 and a `N(0, 1)` upstream gradient, all from `Rng::new(0)`, with the output
/// buffers of one forward + backward.
pub struct HashGridWorkload {
    pub grid: HashGrid<f32>,
    pub positions: Vec<f32>,
    pub upstream: Vec<f32>,
    pub encoded: Vec<f32>,
    pub grad_table: Vec<f32>,
    pub grad_positions: Vec<f32>,
}

impl HashGridWorkload {
    /// Points per batch (2^16).
    pub const POINTS: usize = 1 << 16;

    pub fn new(variant: HashVariant) -> Result<Self, NerfError> {
        let n = Self::POINTS;
        let cfg = HashGridConfig {
            variant,
            ..HashGridConfig::default()
        };
        let width = cfg.levels * cfg.features;
        let mut rng = Rng::new(0);
        let grid = HashGrid::<f32>::new(cfg, 1e-4, &mut rng)?;
        let positions = (0..3 * n).map(|_| rng.uniform() as f32).collect();
        let upstream = (0..n * width).map(|_| rng.normal() as f32).collect();
        let grad_table = vec![0.0; grid.table().len()];
        Ok(HashGridWorkload {
            grid,
            positions,
            upstream,
            encoded: vec![0.0; n * width],
            grad_table,
            grad_positions: vec![0.0; 3 * n],
        })
    }

    /// One forward, then the backward to the table (accumulated into `grad_table`) and to the
    /// positions.
    pub fn forward_backward(&mut self) {
        self.grid.forward(&self.positions, &mut self.encoded);
        self.grid
            .backward_table(&self.positions, &self.upstream, &mut self.grad_table, None);
        self.grid
            .backward_positions(&self.positions, &self.upstream, &mut self.grad_positions);
    }
}

/// A D2S training image of `n` keypoints with D = 256 descriptors `N(0, 1/16^2)`, keypoints
/// uniform in the image and three in four labelled with points `N((0, 0, 3), I)` (every fourth is
/// unlabelled, so the reliability loss sees negatives), identity pose, f = 525.
pub fn d2s_image(n: usize) -> Result<TrainingImage, D2sError> {
    let mut rng = Rng::new(1);
    let desc = Array2::from_shape_fn((n, 256), |_| rng.normal() as f32 * 0.0625);
    let kps: Vec<[f64; 2]> = (0..n)
        .map(|_| {
            [
                rng.uniform_range(0.0, WIDTH as f64),
                rng.uniform_range(0.0, HEIGHT as f64),
            ]
        })
        .collect();
    let labels: Vec<[f64; 3]> = (0..n)
        .map(|i| {
            if i % 4 == 0 {
                [f64::NAN; 3]
            } else {
                [rng.normal(), rng.normal(), rng.normal() + 3.0]
            }
        })
        .collect();
    TrainingImage::from_labels(
        "bench",
        kps,
        desc,
        labels,
        [525.0, 525.0, 320.0, 240.0, WIDTH as f64, HEIGHT as f64],
        CamFromWorld::identity(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn workloads_are_seeded_and_shaped() {
        let a = d2s_image(32).unwrap();
        let b = d2s_image(32).unwrap();
        assert_eq!(a.descriptors, b.descriptors);
        assert_eq!(a.len(), 32);
        assert_eq!(a.num_labelled(), 24);
        let (k, d) = glue_side(&mut Rng::new(3), 10, 64);
        assert_eq!((k.dim(), d.dim()), ((10, 2), (10, 64)));
        for row in d.rows() {
            let n: f32 = row.iter().map(|x| x * x).sum();
            assert!((n - 1.0).abs() < 1e-5);
        }
        assert!(k.column(0).iter().all(|&x| (0.0..640.0).contains(&x)));
        assert_eq!(test_image(3).dim(), (1, 3, 480, 640));
    }
}

/// Which camera path of the procedural room ([`room_views`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RoomPath {
    /// The training scan ([`crate::scene::training_path`]).
    Training,
    /// The test path, further out and higher ([`crate::scene::test_path`]).
    Test,
    /// Halfway between consecutive training poses ([`crate::scene::synthesis_test_path`]).
    Synthesis,
}

/// `n` views of the room of seed 0 along `path` at `w x h` with their true depth, for a training
/// scan of `n_train` poses: what `descsynth scene generate --train-frames n_train --test-frames n
/// --synthesis-frames n --size WxH` writes. The NeRF tests, the tuning harness and the NeRF bench
/// use these views.
pub fn room_views(
    path: RoomPath,
    n: usize,
    n_train: usize,
    w: usize,
    h: usize,
) -> Result<Vec<TrainingView>, SceneError> {
    let room = Room::new(0);
    let camera = scene_camera(w, h)?;
    let poses = match path {
        RoomPath::Training => training_path(&room, n),
        RoomPath::Test => test_path(&room, n, n_train),
        RoomPath::Synthesis => synthesis_test_path(&room, n, n_train),
    };
    Ok(poses
        .into_iter()
        .map(|pose| {
            let (image, depth) = room.render(&camera, &pose);
            TrainingView {
                image,
                depth: Some(depth),
                camera,
                pose,
            }
        })
        .collect())
}

/// `n` 2D-3D correspondences of points seen by `pose`'s 640x480 pinhole camera (f 525, principal
/// point at the image centre) at depths uniform in `depth` (metres): the first `outliers` share
/// of them with a uniformly random pixel, the others with Gaussian pixel noise `noise` (the PnP
/// benchmark's and property tests' queries).
pub fn pnp_correspondences(
    rng: &mut Rng,
    pose: &CamFromWorld<f64>,
    n: usize,
    depth: (f64, f64),
    outliers: f64,
    noise: f64,
) -> (Vec<Vector2<f64>>, Vec<Vector3<f64>>) {
    let inv = pose.inverse();
    let (mut p2, mut p3) = (Vec::new(), Vec::new());
    for i in 0..n {
        let (u, v) = (rng.uniform_range(0.0, 640.0), rng.uniform_range(0.0, 480.0));
        let d = rng.uniform_range(depth.0, depth.1);
        let pc = Vector3::new((u - 320.0) / 525.0 * d, (v - 240.0) / 525.0 * d, d);
        p3.push(inv.transform_point(&pc));
        if (i as f64) < outliers * n as f64 {
            p2.push(Vector2::new(
                rng.uniform_range(0.0, 640.0),
                rng.uniform_range(0.0, 480.0),
            ));
        } else {
            p2.push(Vector2::new(
                u + noise * rng.normal(),
                v + noise * rng.normal(),
            ));
        }
    }
    (p2, p3)
}
