//! The procedural room: an axis-aligned room of about 4 x 3 x 2.5 m (world z up, floor at z = 0)
//! with textured floor, walls and ceiling, and furniture-like blocks (a table with legs and objects,
//! a cabinet, a shelf, stacked boxes, a bench, pictures on the walls), all axis-aligned boxes.
//! Rendering is exact ray casting against these boxes (slab test), Lambertian shading with one fixed
//! point light plus ambient, and 5 deterministic sub-pixel samples per pixel (centre and a rotated
//! 2x2 grid) averaged for colour; depth is the camera-frame z of the centre sample.

use super::texture::{GlyphFont, Texture};
use crate::geometry::camera::Camera;
use crate::geometry::pose::CamFromWorld;
use crate::util::rng::Rng;
use image::RgbImage;
use nalgebra::{Vector2, Vector3};
use rayon::prelude::*;

/// An axis-aligned box.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Aabb {
    pub min: Vector3<f64>,
    pub max: Vector3<f64>,
}

/// A ray hit.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hit {
    /// Ray parameter: the point is origin + t dir.
    pub t: f64,
    /// The hit point in world coordinates.
    pub point: Vector3<f64>,
    /// Unit surface normal facing the ray's side.
    pub normal: Vector3<f64>,
    /// Surface albedo in [0, 1].
    pub albedo: [f64; 3],
    /// Shaded colour in [0, 1] (what the camera sees; view-independent).
    pub colour: [f64; 3],
}

struct Solid {
    aabb: Aabb,
    /// Textures of the faces (-x, +x, -y, +y, -z, +z).
    faces: [Texture; 6],
}

/// The synthetic room, fixed by its seed.
pub struct Room {
    seed: u64,
    /// The room's interior (walls, floor, ceiling are its faces seen from inside).
    shell: Solid,
    solids: Vec<Solid>,
    /// Bounding boxes of consecutive runs of solids (tested before their members).
    groups: Vec<(Aabb, std::ops::Range<usize>)>,
    light: Vector3<f64>,
}

/// The ray parameters where the ray (`inv`: the reciprocal of its direction) meets the planes
/// `min[k]` and `max[k]` of `a`: one axis of [`slab`] and of the shell's exit face.
#[inline(always)]
fn slab_axis(a: &Aabb, origin: &Vector3<f64>, inv: &Vector3<f64>, k: usize) -> (f64, f64) {
    (
        (a.min[k] - origin[k]) * inv[k],
        (a.max[k] - origin[k]) * inv[k],
    )
}

/// The ray parameters (t_enter, t_exit, entry face) of a slab test against `a`.
#[inline]
fn slab(a: &Aabb, origin: &Vector3<f64>, inv: &Vector3<f64>) -> (f64, f64, usize) {
    let mut t0 = f64::NEG_INFINITY;
    let mut t1 = f64::INFINITY;
    let mut face = 0;
    for k in 0..3 {
        let (ta, tb) = slab_axis(a, origin, inv, k);
        let (lo, hi, f) = if ta <= tb {
            (ta, tb, 2 * k)
        } else {
            (tb, ta, 2 * k + 1)
        };
        if lo > t0 {
            t0 = lo;
            face = f;
        }
        t1 = t1.min(hi);
    }
    (t0, t1, face)
}

/// Ambient fraction of the shading.
pub const AMBIENT: f64 = 0.35;

/// Sub-pixel sample offsets (pixel units): the centre and a rotated 2x2 grid.
pub const SAMPLES: [(f64, f64); 5] = [
    (0.0, 0.0),
    (-0.125, -0.375),
    (0.375, -0.125),
    (0.125, 0.375),
    (-0.375, 0.125),
];

fn face_dims(a: &Aabb, face: usize) -> (f64, f64) {
    let e = a.max - a.min;
    match face / 2 {
        0 => (e.y, e.z),
        1 => (e.x, e.z),
        _ => (e.x, e.y),
    }
}

fn face_coords(a: &Aabb, face: usize, p: &Vector3<f64>) -> (f64, f64) {
    let d = p - a.min;
    match face / 2 {
        0 => (d.y, d.z),
        1 => (d.x, d.z),
        _ => (d.x, d.y),
    }
}

impl Solid {
    fn new(aabb: Aabb, rng: &mut Rng, font: &GlyphFont) -> Self {
        // one RNG stream per face, so the parallel build is thread-count independent
        let v: Vec<Texture> = (0..6)
            .into_par_iter()
            .map(|f| {
                let (w, h) = face_dims(&aabb, f);
                Texture::generate(w, h, &mut rng.fork(f as u64), font)
            })
            .collect();
        let mut it = v.into_iter();
        let faces = std::array::from_fn(|_| it.next().unwrap_or_else(|| Texture::flat(2, 2)));
        Solid { aabb, faces }
    }
}

fn bx(x0: f64, y0: f64, z0: f64, x1: f64, y1: f64, z1: f64) -> Aabb {
    Aabb {
        min: Vector3::new(x0, y0, z0),
        max: Vector3::new(x1, y1, z1),
    }
}

impl Room {
    /// The room of `seed`: layout jittered by a few centimetres and all textures from the seed.
    pub fn new(seed: u64) -> Self {
        let root = Rng::new(seed);
        let mut lay = root.fork(0);
        let mut j = |s: f64| lay.uniform_range(-s, s);
        let (w, d, h) = (4.0 + j(0.1), 3.0 + j(0.1), 2.5 + j(0.05));
        let (tx, ty) = (1.45 + j(0.08), 1.05 + j(0.08));
        let (tw, td, th) = (1.15, 0.8, 0.74);
        let leg = 0.05;
        let mut boxes = vec![
            // table top and legs
            bx(tx, ty, th - 0.04, tx + tw, ty + td, th),
            bx(
                tx + 0.03,
                ty + 0.03,
                0.0,
                tx + 0.03 + leg,
                ty + 0.03 + leg,
                th - 0.04,
            ),
            bx(
                tx + tw - 0.03 - leg,
                ty + 0.03,
                0.0,
                tx + tw - 0.03,
                ty + 0.03 + leg,
                th - 0.04,
            ),
            bx(
                tx + 0.03,
                ty + td - 0.03 - leg,
                0.0,
                tx + 0.03 + leg,
                ty + td - 0.03,
                th - 0.04,
            ),
            bx(
                tx + tw - 0.03 - leg,
                ty + td - 0.03 - leg,
                0.0,
                tx + tw - 0.03,
                ty + td - 0.03,
                th - 0.04,
            ),
            // objects on the table
            bx(
                tx + 0.15,
                ty + 0.2,
                th,
                tx + 0.45,
                ty + 0.42,
                th + 0.2 + j(0.03),
            ),
            bx(
                tx + 0.75,
                ty + 0.35,
                th,
                tx + 0.9,
                ty + 0.55,
                th + 0.32 + j(0.03),
            ),
            bx(tx + 0.5, ty + 0.55, th, tx + 0.68, ty + 0.7, th + 0.1),
            // cabinet against the +x wall
            bx(w - 0.5, 0.3 + j(0.05), 0.0, w, 1.3, 1.1 + j(0.05)),
            // shelf against the +y wall, with a middle board sticking out
            bx(0.5 + j(0.05), d - 0.32, 0.0, 1.75, d, 1.8 + j(0.05)),
            bx(0.45, d - 0.4, 0.9, 1.8, d - 0.32, 0.95),
            // stacked boxes in the corner
            bx(0.35, 0.35, 0.0, 0.9 + j(0.03), 0.85 + j(0.03), 0.5),
            bx(0.45, 0.45, 0.5, 0.78, 0.76, 0.8 + j(0.03)),
            // a low bench
            bx(2.75, d - 0.65, 0.0, 3.45 + j(0.05), d - 0.2, 0.45),
            // pictures on the walls (thin boxes)
            bx(0.0, 1.0 + j(0.1), 1.2, 0.03, 2.0, 1.9),
            bx(2.2 + j(0.1), 0.0, 1.1, 3.3, 0.03, 1.8),
            bx(w - 0.03, 1.6, 1.3, w, 2.6 + j(0.05), 2.0),
            bx(2.3, d - 0.03, 1.0, 3.6, d, 1.7 + j(0.05)),
        ];
        for b in boxes.iter_mut() {
            b.min.z = b.min.z.max(0.0);
        }
        let mut font_rng = root.fork(1);
        let font = GlyphFont::new(&mut font_rng);
        let tex_root = root.fork(2);
        let shell = Solid::new(bx(0.0, 0.0, 0.0, w, d, h), &mut tex_root.fork(0), &font);
        let solids: Vec<Solid> = boxes
            .par_iter()
            .enumerate()
            .map(|(i, b)| Solid::new(*b, &mut tex_root.fork(1 + i as u64), &font))
            .collect();
        // table with legs and objects, shelf, stacked boxes; the rest alone
        let runs = [
            0..8,
            8..9,
            9..11,
            11..13,
            13..14,
            14..15,
            15..16,
            16..17,
            17..18,
        ];
        let groups = runs
            .into_iter()
            .map(|r| {
                let mut g = boxes[r.start];
                for b in &boxes[r.clone()] {
                    g.min = g.min.inf(&b.min);
                    g.max = g.max.sup(&b.max);
                }
                (g, r)
            })
            .collect();
        Room {
            seed,
            shell,
            solids,
            groups,
            light: Vector3::new(w * 0.45, d * 0.4, h - 0.35),
        }
    }

    /// The seed the room was built from.
    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// The room's interior box (min, max corners).
    pub fn bounds(&self) -> Aabb {
        self.shell.aabb
    }

    /// The furniture boxes.
    pub fn solids(&self) -> Vec<Aabb> {
        self.solids.iter().map(|s| s.aabb).collect()
    }

    /// The point light's position.
    pub fn light(&self) -> Vector3<f64> {
        self.light
    }

    /// Whether `p` lies inside the room and outside every furniture box (with `margin`).
    pub fn is_free(&self, p: &Vector3<f64>, margin: f64) -> bool {
        let inside = |a: &Aabb, m: f64| (0..3).all(|k| p[k] > a.min[k] - m && p[k] < a.max[k] + m);
        inside(&self.shell.aabb, -margin) && !self.solids.iter().any(|s| inside(&s.aabb, margin))
    }

    /// Lambertian shading: albedo * (AMBIENT + (1 - AMBIENT) * 1.6 max(0, n.l) / (1 + 0.12 r²)),
    /// clamped to [0, 1], with l the unit direction and r the distance to the light.
    pub fn shade(&self, p: &Vector3<f64>, n: &Vector3<f64>, albedo: [f64; 3]) -> [f64; 3] {
        let to = self.light - p;
        let r2 = to.norm_squared();
        let ndl = (n.dot(&to) / r2.sqrt()).max(0.0);
        let s = AMBIENT + (1.0 - AMBIENT) * 1.6 * ndl / (1.0 + 0.12 * r2);
        albedo.map(|a| (a * s).clamp(0.0, 1.0))
    }

    /// The nearest intersection of the ray origin + t dir (t > 1e-9, `dir` need not be unit) with the
    /// room: exact geometry, for rendering and for checking labels.
    pub fn intersect(&self, origin: &Vector3<f64>, dir: &Vector3<f64>) -> Option<Hit> {
        let inv = dir.map(|v| 1.0 / v);
        let mut best_t = f64::INFINITY;
        let mut best: Option<(usize, usize)> = None; // (solid index + 1 or 0 for shell, face)
                                                     // furniture: entry face
        for (g, run) in &self.groups {
            let (g0, g1, _) = slab(g, origin, &inv);
            if g0 > g1 || g1 <= 1e-9 || g0 >= best_t {
                continue;
            }
            for si in run.clone() {
                let (t0, t1, face) = slab(&self.solids[si].aabb, origin, &inv);
                if t0 <= t1 && t0 > 1e-9 && t0 < best_t {
                    best_t = t0;
                    best = Some((si + 1, face));
                }
            }
        }
        if best.is_none() {
            // the shell from inside: exit face
            let a = &self.shell.aabb;
            let mut t1 = f64::INFINITY;
            let mut face = 0;
            for k in 0..3 {
                let (ta, tb) = slab_axis(a, origin, &inv, k);
                let (hi, f) = if ta >= tb {
                    (ta, 2 * k)
                } else {
                    (tb, 2 * k + 1)
                };
                if hi < t1 {
                    t1 = hi;
                    face = f;
                }
            }
            if t1.is_finite() && t1 > 1e-9 {
                best_t = t1;
                best = Some((0, face));
            }
        }
        let (si, face) = best?;
        let solid = if si == 0 {
            &self.shell
        } else {
            &self.solids[si - 1]
        };
        let point = origin + dir * best_t;
        let axis = face / 2;
        let mut normal = Vector3::zeros();
        // furniture faces point outwards, shell faces inwards
        let outward = if face % 2 == 0 { -1.0 } else { 1.0 };
        normal[axis] = if si == 0 { -outward } else { outward };
        let (s, t) = face_coords(&solid.aabb, face, &point);
        let albedo = solid.faces[face].sample(s, t);
        let colour = self.shade(&point, &normal, albedo);
        Some(Hit {
            t: best_t,
            point,
            normal,
            albedo,
            colour,
        })
    }

    /// Renders a view: colour (5 sub-pixel samples averaged, rounded to u8) and depth (metres, the
    /// camera-frame z of the pixel-centre ray, NaN if nothing is hit), row-major. Rows in parallel;
    /// the output does not depend on the thread count.
    pub fn render(&self, camera: &Camera, pose: &CamFromWorld<f64>) -> (RgbImage, Vec<f32>) {
        let (w, h) = (camera.width, camera.height);
        let mut rgb = vec![0u8; w * h * 3];
        let mut depth = vec![f32::NAN; w * h];
        let origin = pose.center();
        let world_from_cam = pose.rotation.transpose();
        rgb.par_chunks_mut(w * 3)
            .zip(depth.par_chunks_mut(w))
            .enumerate()
            .for_each(|(v, (row, drow))| {
                for u in 0..w {
                    let mut acc = [0.0f64; 3];
                    for (si, (du, dv)) in SAMPLES.iter().enumerate() {
                        let uv = Vector2::new(u as f64 + du, v as f64 + dv);
                        let Ok(n) = camera.pixel_to_normalized(&uv) else {
                            continue;
                        };
                        let dcam = Vector3::new(n.x, n.y, 1.0);
                        let dir = world_from_cam * dcam;
                        if let Some(hit) = self.intersect(&origin, &dir) {
                            for (a, c) in acc.iter_mut().zip(hit.colour) {
                                *a += c;
                            }
                            if si == 0 {
                                // dir has camera z = 1, so t is the depth
                                drow[u] = hit.t as f32;
                            }
                        }
                    }
                    for c in 0..3 {
                        row[u * 3 + c] = (acc[c] / SAMPLES.len() as f64 * 255.0).round() as u8;
                    }
                }
            });
        let img =
            RgbImage::from_raw(w as u32, h as u32, rgb).unwrap_or_else(|| RgbImage::new(1, 1));
        (img, depth)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn intersections_are_exact() {
        let room = Room::new(7);
        let b = room.bounds();
        assert!((b.max.x - 4.0).abs() < 0.11 && (b.max.y - 3.0).abs() < 0.11);
        // straight down from a free point hits the floor (or furniture top) with normal +z
        let o = Vector3::new(0.2, 2.0, 1.2);
        assert!(room.is_free(&o, 0.01));
        let hit = room.intersect(&o, &Vector3::new(0.0, 0.0, -2.0)).unwrap();
        assert!((hit.point.z - 0.0).abs() < 1e-12 && (hit.t - 0.6).abs() < 1e-12);
        assert_eq!(hit.normal, Vector3::new(0.0, 0.0, 1.0));
        // up: the ceiling, normal -z
        let hit = room.intersect(&o, &Vector3::new(0.0, 0.0, 1.0)).unwrap();
        assert!((hit.point.z - b.max.z).abs() < 1e-12);
        assert_eq!(hit.normal, Vector3::new(0.0, 0.0, -1.0));
        // onto the table top from above
        let top = room.solids()[0];
        let c = (top.min + top.max) / 2.0;
        let o2 = Vector3::new(c.x + 0.01, c.y + 0.37, 1.6);
        let hit = room.intersect(&o2, &Vector3::new(0.0, 0.0, -1.0)).unwrap();
        assert!((hit.point.z - top.max.z).abs() < 1e-12, "{hit:?}");
        assert_eq!(hit.normal, Vector3::new(0.0, 0.0, 1.0));
        // every hit point lies on a box surface
        let mut rng = Rng::new(3);
        for _ in 0..500 {
            let d = Vector3::new(rng.normal(), rng.normal(), rng.normal());
            let h = room.intersect(&o, &d).unwrap();
            assert!((o + d * h.t - h.point).norm() < 1e-12);
            let on_face = room.solids().iter().chain([b].iter()).any(|a| {
                (0..3).any(|k| {
                    (h.point[k] - a.min[k]).abs() < 1e-9 || (h.point[k] - a.max[k]).abs() < 1e-9
                }) && (0..3).all(|k| h.point[k] >= a.min[k] - 1e-9 && h.point[k] <= a.max[k] + 1e-9)
            });
            assert!(on_face);
            assert!(h.normal.dot(&d) < 0.0, "normal faces the ray");
        }
    }
}
