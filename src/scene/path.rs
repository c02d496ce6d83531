//! Camera paths through the synthetic room: a smooth hand-held-like training scan around the room
//! centre looking into the room, and a test path between and near the training views (as 7-Scenes
//! test sequences revisit the training area).
//!
//! The centre follows an ellipse around the table, c(s) = m + (a cos 2 pi s, b sin 2 pi s, h(s)); the
//! camera looks at a target near the room's middle, jittered by smooth sums of sinusoids with seeded
//! phases (hand-held wobble in position, gaze and roll).

use super::room::Room;
use crate::geometry::pose::{CamFromWorld, WorldFromCam};
use crate::geometry::synthesis::{interpolate_pose, InterpolationSpace};
use crate::util::rng::Rng;
use nalgebra::{Matrix3, Vector3};
use std::f64::consts::TAU;

/// The world-from-camera pose at `centre` looking at `target` with world z up, rolled by `roll`
/// radians about the viewing direction (camera x right, y down, z forward).
pub fn look_at(centre: Vector3<f64>, target: Vector3<f64>, roll: f64) -> WorldFromCam<f64> {
    let f = (target - centre).normalize();
    let up = Vector3::new(0.0, 0.0, 1.0);
    let r = f.cross(&up).normalize();
    let d = f.cross(&r);
    let (c, s) = (roll.cos(), roll.sin());
    let (r2, d2) = (r * c + d * s, d * c - r * s);
    WorldFromCam::new(Matrix3::from_columns(&[r2, d2, f]), centre)
}

struct Wobble {
    phases: [f64; 12],
}

impl Wobble {
    fn new(rng: &mut Rng) -> Self {
        Wobble {
            phases: std::array::from_fn(|_| rng.uniform_range(0.0, TAU)),
        }
    }
    /// Smooth in s: two harmonics per channel.
    fn at(&self, ch: usize, s: f64) -> f64 {
        let p = &self.phases[ch * 2..ch * 2 + 2];
        0.7 * (TAU * 3.0 * s + p[0]).sin() + 0.3 * (TAU * 7.0 * s + p[1]).sin()
    }
}

fn pose_at(
    room: &Room,
    wob: &Wobble,
    s: f64,
    radius_offset: f64,
    height_offset: f64,
) -> CamFromWorld<f64> {
    let b = room.bounds();
    let m = (b.min + b.max) / 2.0;
    let e = b.max - b.min;
    let (a, bb) = (e.x * 0.3 + radius_offset, e.y * 0.27 + radius_offset);
    let ang = TAU * s;
    let centre = Vector3::new(
        m.x + a * ang.cos() + 0.06 * wob.at(0, s),
        m.y + bb * ang.sin() + 0.06 * wob.at(1, s),
        1.3 + height_offset + 0.08 * wob.at(2, s),
    );
    // look across the room: at a point beyond the middle, on the far side of the ellipse
    let target = Vector3::new(
        m.x - 0.35 * a * ang.cos() + 0.25 * wob.at(3, s),
        m.y - 0.35 * bb * ang.sin() + 0.25 * wob.at(4, s),
        0.75 + 0.2 * wob.at(5, s),
    );
    let roll = 0.05 * wob.at(0, s + 0.37);
    look_at(centre, target, roll).inverse()
}

/// The training scan: `n` poses evenly spaced along one loop (s = i / n).
pub fn training_path(room: &Room, n: usize) -> Vec<CamFromWorld<f64>> {
    let wob = Wobble::new(&mut Rng::new(room.seed()).fork(10));
    (0..n)
        .map(|i| pose_at(room, &wob, i as f64 / n as f64, 0.0, 0.0))
        .collect()
}

/// The test path: `m` poses on the same loop at parameters offset from the training samples (a
/// third of the way between training frames when m = n), 8 cm further out and 6 cm higher, with the
/// same wobble (so it stays near the training views).
pub fn test_path(room: &Room, m: usize, n_train: usize) -> Vec<CamFromWorld<f64>> {
    let wob = Wobble::new(&mut Rng::new(room.seed()).fork(10));
    let shift = 1.0 / (3.0 * n_train.max(1) as f64) + 0.0123;
    (0..m)
        .map(|i| pose_at(room, &wob, i as f64 / m as f64 + shift, 0.08, 0.06))
        .collect()
}

/// The synthesis test path: `m` poses halfway between consecutive training poses `i` and `i + 1`
/// (`i = floor(k n_train / m)`, `k = 0..m`), interpolated as the method synthesises its novel
/// poses ([`interpolate_pose`] with `delta = 1/2` in the paper's extrinsic space, section III-B:
/// the rotation is halfway, the centre near but not at the pair's midpoint; the farthest a
/// synthesised pose gets from both references). This is where the pipeline asks the NeRF for views, so it is
/// the held-out split for the NeRF's quality; [`test_path`] (further out, higher) also shows
/// surfaces no training view sees.
pub fn synthesis_test_path(room: &Room, m: usize, n_train: usize) -> Vec<CamFromWorld<f64>> {
    let train = training_path(room, n_train.max(2));
    let n = train.len();
    (0..m)
        .map(|k| {
            let i = (k * n / m.max(1)) % n;
            interpolate_pose(
                &train[i],
                &train[(i + 1) % n],
                0.5,
                InterpolationSpace::Extrinsic,
            )
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn look_at_axes() {
        let p = look_at(
            Vector3::new(0.0, 0.0, 1.0),
            Vector3::new(1.0, 0.0, 1.0),
            0.0,
        );
        assert!((p.rotation.column(2) - Vector3::new(1.0, 0.0, 0.0)).norm() < 1e-15);
        assert!(
            (p.rotation.column(1) - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-15,
            "y down"
        );
        assert!((p.rotation.determinant() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn paths_stay_free_and_smooth() {
        let room = Room::new(0);
        let tr = training_path(&room, 60);
        let te = test_path(&room, 20, 60);
        for p in tr.iter().chain(&te) {
            assert!(room.is_free(&p.center(), 0.2), "{:?}", p.center());
        }
        for w in tr.windows(2) {
            let step = (w[0].center() - w[1].center()).norm();
            assert!(step < 0.2, "{step}");
            let rot = crate::geometry::pose::rotation_error(&w[0], &w[1]).to_degrees();
            assert!(rot < 15.0, "{rot}");
        }
        // the synthesis test path: rotations halfway between consecutive training poses
        let mid = synthesis_test_path(&room, 5, 20);
        let tr20 = training_path(&room, 20);
        for (k, p) in mid.iter().enumerate() {
            let i = k * 4;
            let (a, b) = (&tr20[i], &tr20[i + 1]);
            let (da, db) = (
                (p.center() - a.center()).norm(),
                (p.center() - b.center()).norm(),
            );
            // interpolating t = -R C with a slerped R (the paper's extrinsic space) keeps the
            // centre near the pair but not at its midpoint
            let ab = (a.center() - b.center()).norm();
            assert!(da < ab && db < ab, "{da} {db} {ab}");
            assert!(room.is_free(&p.center(), 0.2), "{:?}", p.center());
            let (ra, rb) = (
                crate::geometry::pose::rotation_error(p, a),
                crate::geometry::pose::rotation_error(p, b),
            );
            assert!((ra - rb).abs() < 1e-9, "{ra} {rb}");
        }
        // every test pose is near some training pose
        for p in &te {
            let near = tr
                .iter()
                .map(|q| (p.center() - q.center()).norm())
                .fold(f64::MAX, f64::min);
            assert!(near < 0.25, "{near}");
        }
    }
}
