//! The synthetic room: determinism, depth consistency between views, and the 7-Scenes loader on it.

mod common;

use descsynth::dataset::sevenscenes::{open_7scenes, SevenScenesOptions, Split};
use descsynth::scene::{generate, scene_camera, training_path, GenerateOptions, Room};
use nalgebra::Vector2;
use std::path::PathBuf;

fn tmp(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("descsynth-scene-{}-{name}", std::process::id()))
}

fn opts(seed: u64) -> GenerateOptions {
    GenerateOptions {
        seed,
        train_frames: 4,
        test_frames: 2,
        synthesis_frames: 2,
        width: 96,
        height: 72,
    }
}

fn files(dir: &std::path::Path) -> Vec<(String, Vec<u8>)> {
    let mut out = Vec::new();
    for seq in ["", "seq-01", "seq-02", "seq-03"] {
        let d = dir.join(seq);
        let mut names: Vec<_> = std::fs::read_dir(&d)
            .unwrap()
            .filter_map(|e| e.ok())
            .filter(|e| e.path().is_file())
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .collect();
        names.sort();
        for n in names {
            out.push((format!("{seq}/{n}"), std::fs::read(d.join(&n)).unwrap()));
        }
    }
    out
}

#[test]
fn same_seed_gives_identical_bytes_for_any_thread_count() {
    let (a, b, c) = (tmp("a"), tmp("b"), tmp("c"));
    common::with_threads(1, || generate(&a, &opts(5))).unwrap();
    common::with_threads(2, || generate(&b, &opts(5))).unwrap();
    common::with_threads(2, || generate(&c, &opts(6))).unwrap();
    let (fa, fb, fc) = (files(&a), files(&b), files(&c));
    assert_eq!(fa.len(), 3 + 3 * 8);
    assert_eq!(fa, fb, "same seed, different thread counts");
    assert_ne!(fa, fc, "different seeds differ");
    for d in [a, b, c] {
        std::fs::remove_dir_all(d).unwrap();
    }
}

#[test]
fn loader_reads_the_generated_layout() {
    let dir = tmp("load");
    let cam = generate(&dir, &opts(1)).unwrap();
    let all = open_7scenes(&dir, &SevenScenesOptions::default()).unwrap();
    // every sequence folder: training (4), test (2) and synthesis test path (2)
    assert_eq!(all.len(), 8);
    assert_eq!(all.colour_camera, cam);
    assert!(all.depth_from_colour.is_identity());
    let open = |split| {
        open_7scenes(
            &dir,
            &SevenScenesOptions {
                split,
                ..Default::default()
            },
        )
        .unwrap()
    };
    let (train, test) = (open(Split::Train), open(Split::Test));
    assert_eq!((train.len(), test.len()), (4, 2));
    assert_eq!(train.frames[0].name, "seq-01/frame-000000.color.png");
    // poses read back match the path, and the loaded images match a fresh render
    let room = Room::new(1);
    let path = training_path(&room, 4);
    for (f, p) in train.frames.iter().zip(&path) {
        let back = f.pose.inverse();
        assert!((back.rotation - p.rotation).abs().max() < 1e-12);
        assert!((back.translation - p.translation).norm() < 1e-12);
    }
    let (img, depth) = room.render(&cam, &path[2]);
    assert_eq!(train.load_colour(2).unwrap(), img);
    let d = train.load_depth(2).unwrap();
    for (a, b) in d.metres().iter().zip(&depth) {
        assert!((a - b).abs() <= 0.0005 + 1e-6, "mm rounding only: {a} {b}");
    }
    // scene coordinates are points of the room's surface: the ray to them hits them
    let sc = train.scene_coordinates(2).unwrap();
    let c = path[2].center();
    let mut checked = 0;
    for x in sc.iter().step_by(13).filter(|x| x.x.is_finite()) {
        let hit = room.intersect(&c, &(x - c)).unwrap();
        // depth is quantised to 1 mm, so the point sits within ~1 mm of the surface along the ray
        assert!((hit.t - 1.0).abs() * (x - c).norm() < 2e-3, "{}", hit.t);
        checked += 1;
    }
    assert!(checked > 300);
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn depth_and_colour_agree_between_views() {
    // back-project frame A with its depth, project into frame B: where the point is visible in B
    // (B's depth agrees), the colours agree too (Lambertian, view-independent shading)
    let room = Room::new(3);
    let cam = scene_camera(160, 120).unwrap();
    let path = training_path(&room, 40);
    let (a, b) = (path[10], path[11]);
    let (img_a, depth_a) = room.render(&cam, &a);
    let (img_b, depth_b) = room.render(&cam, &b);
    let world_from_a = a.inverse();
    let (mut visible, mut depth_ok, mut colour_ok) = (0, 0, 0);
    for v in 0..120 {
        for u in 0..160 {
            let d = depth_a[v * 160 + u] as f64;
            assert!(
                d.is_finite() && d > 0.05,
                "closed room: every pixel has depth"
            );
            let xa = cam.unproject(&Vector2::new(u as f64, v as f64), d).unwrap();
            let xb = b.transform_point(&world_from_a.transform_point(&xa));
            let Some(uv) = cam.project(&xb) else { continue };
            let (ub, vb) = (uv.x.round(), uv.y.round());
            if ub < 1.0 || vb < 1.0 || ub > 158.0 || vb > 118.0 {
                continue;
            }
            let (ub, vb) = (ub as usize, vb as usize);
            let db = depth_b[vb * 160 + ub] as f64;
            // sub-pixel offset from rounding: compare through a tolerance growing with depth slope
            if (db - xb.z).abs() > 0.02 * xb.z {
                continue; // occluded in B or at a depth edge
            }
            visible += 1;
            if (db - xb.z).abs() < 0.01 * xb.z {
                depth_ok += 1;
            }
            let pa = img_a.get_pixel(u as u32, v as u32).0;
            let pb = img_b.get_pixel(ub as u32, vb as u32).0;
            let diff: i32 = (0..3)
                .map(|c| (pa[c] as i32 - pb[c] as i32).abs())
                .max()
                .unwrap();
            if diff < 40 {
                colour_ok += 1;
            }
        }
    }
    let n = 160 * 120;
    assert!(visible > n / 2, "{visible} of {n} visible");
    assert!(
        depth_ok as f64 > 0.9 * visible as f64,
        "{depth_ok}/{visible}"
    );
    // textures are busy, so half-pixel rounding changes some colours; most agree
    assert!(
        colour_ok as f64 > 0.7 * visible as f64,
        "{colour_ok}/{visible}"
    );
}
