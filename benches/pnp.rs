//! Criterion benchmarks of PnP-RANSAC (issue 4's speed target): 2048 correspondences, 50% outliers,
//! 1 px noise, D2S's settings (12 px, confidence 0.9999, 1000..100000 iterations, LO, final LM).
//!
//! The problem is also written to `target/pnp_bench_problem.npz` so that the peer
//! (`benches/peer/pnp_poselib.py`, poselib 2.x) times exactly the same input in the same session:
//!     cargo bench --bench pnp -- --warm-up-time 1 --measurement-time 3
//!     target/peer-venv/bin/python benches/peer/pnp_poselib.py
use criterion::{criterion_group, criterion_main, Criterion};
use descsynth::geometry::camera::Camera;
use descsynth::geometry::pose::CamFromWorld;
use descsynth::geometry::quaternion::Quat;
use descsynth::io::npz::{NdArray, Npz};
use descsynth::pnp::{estimate_absolute_pose, p3p::p3p, RansacOptions};
use descsynth::util::rng::Rng;
use descsynth::util::workloads::pnp_correspondences;
use nalgebra::{Vector2, Vector3};

/// A synthetic query: points 1..6 m in front of a 640x480, f = 525 camera.
fn problem(
    n: usize,
    outliers: f64,
    noise: f64,
    seed: u64,
) -> (Vec<Vector2<f64>>, Vec<Vector3<f64>>, CamFromWorld<f64>) {
    let mut rng = Rng::new(seed);
    let q = Quat::new(rng.normal(), rng.normal(), rng.normal(), rng.normal())
        .normalized()
        .unwrap();
    let gt = CamFromWorld::from_quat(&q, Vector3::new(rng.normal(), rng.normal(), rng.normal()));
    let (p2, p3) = pnp_correspondences(&mut rng, &gt, n, (1.0, 6.0), outliers, noise);
    (p2, p3, gt)
}

fn write_problem(p2: &[Vector2<f64>], p3: &[Vector3<f64>]) {
    let mut npz = Npz::new();
    npz.insert(
        "points2D",
        NdArray::f64(&[p2.len(), 2], p2.iter().flat_map(|p| [p.x, p.y]).collect()),
    );
    npz.insert(
        "points3D",
        NdArray::f64(
            &[p3.len(), 3],
            p3.iter().flat_map(|p| [p.x, p.y, p.z]).collect(),
        ),
    );
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("target");
    if let Err(e) = npz.write(&dir.join("pnp_bench_problem.npz")) {
        eprintln!("could not write the peer's problem file: {e}");
    }
}

fn bench(c: &mut Criterion) {
    let camera = Camera::pinhole(640, 480, 525.0, 525.0, 320.0, 240.0).unwrap();
    let (p2, p3, _) = problem(2048, 0.5, 1.0, 2048);
    write_problem(&p2, &p3);
    let opts = RansacOptions::default();
    c.bench_function("pnp/ransac_2048_50pct_1px", |b| {
        b.iter(|| estimate_absolute_pose(&p2, &p3, &camera, &opts).unwrap())
    });
    let (q2, q3, _) = problem(300, 0.3, 0.5, 300);
    c.bench_function("pnp/ransac_300_30pct_0.5px", |b| {
        b.iter(|| estimate_absolute_pose(&q2, &q3, &camera, &opts).unwrap())
    });
    let y = [0, 1, 2].map(|i| Vector3::new(p3[i].x, p3[i].y, 1.0 + p3[i].z.abs()));
    let x = [p3[0], p3[1], p3[2]];
    let mut out = Vec::new();
    c.bench_function("pnp/p3p", |b| {
        b.iter(|| p3p(std::hint::black_box(&y), &x, &mut out))
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
