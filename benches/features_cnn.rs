//! Criterion benchmarks of the CNN extractors in float32 on 640x480 (run with
//! `RAYON_NUM_THREADS=2`): SuperPoint with seeded random weights (the official weights are not
//! shipped; speed does not depend on their values) and XFeat with the shipped weights, full
//! forward including keypoint selection and descriptor sampling.
//! Peer: benches/peer/superpoint_xfeat.py.
use criterion::{criterion_group, criterion_main, Criterion};
use descsynth::features::superpoint::{SuperPoint, SuperPointConfig};
use descsynth::features::xfeat::{XFeat, XFeatConfig};
use descsynth::features::XFEAT_WEIGHTS;
use descsynth::io::npz::NdArray;
use descsynth::io::weights::Weights;
use descsynth::util::rng::Rng;
use ndarray::Array4;
use std::collections::BTreeMap;
use std::path::Path;

fn superpoint_weights() -> Weights {
    let mut rng = Rng::new(7);
    let mut m = BTreeMap::new();
    let layers = descsynth::features::superpoint::LAYERS;
    for (name, ci, co, k) in layers {
        let std = (2.0 / (ci * k * k) as f64).sqrt();
        let w: Vec<f32> = (0..co * ci * k * k)
            .map(|_| (rng.normal() * std) as f32)
            .collect();
        m.insert(format!("{name}.weight"), NdArray::f32(&[co, ci, k, k], w));
        m.insert(format!("{name}.bias"), NdArray::f32(&[co], vec![0.01; co]));
    }
    Weights::from_map("random-superpoint", m)
}

fn image(c: usize) -> Array4<f32> {
    Array4::from_shape_fn((1, c, 480, 640), |(_, ch, i, j)| {
        let v = ((i as f32 * 0.05).sin() * (j as f32 * 0.07).cos() + 1.0) * 0.5;
        if c == 1 {
            v
        } else {
            v * 255.0 * (1.0 - 0.1 * ch as f32)
        }
    })
}

fn extractors(c: &mut Criterion) {
    let sp = SuperPoint::<f32>::from_weights(
        &superpoint_weights(),
        SuperPointConfig {
            max_num_keypoints: Some(2048),
            ..Default::default()
        },
    )
    .unwrap();
    let xf = XFeat::<f32>::load(Path::new(XFEAT_WEIGHTS), XFeatConfig::default()).unwrap();
    let grey = image(1);
    let rgb = image(3);
    let mut g = c.benchmark_group("features_cnn");
    g.sample_size(10);
    g.bench_function("superpoint_f32_640x480", |b| {
        b.iter(|| std::hint::black_box(sp.detect(&grey).unwrap()))
    });
    g.bench_function("xfeat_f32_640x480", |b| {
        b.iter(|| std::hint::black_box(xf.detect_and_compute(&rgb).unwrap()))
    });
    g.finish();
}

criterion_group!(benches, extractors);
criterion_main!(benches);
