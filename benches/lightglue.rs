//! Criterion benchmarks of LightGlue (9 layers, 4 heads, 256-dim, seeded random weights) and
//! LighterGlue (shipped weights) on 2048 x 2048 keypoints, float32, 2 threads. Peer:
//! benches/peer/lightglue.py (kornia's LightGlue, same architecture, torch.set_num_threads(2)).
//!
//! cargo bench --bench lightglue -- --sample-size 10 --warm-up-time 1 --measurement-time 3
//!
//! `LIGHTGLUE_BENCH_THREADS=1` (default 2) sets the pool size; with the peer's `--threads 1` this
//! gives the single-core comparison, which a loaded machine distorts least.

use criterion::{criterion_group, criterion_main, Criterion};
use descsynth::features::lightglue::{GlueInput, LightGlue, LightGlueConfig};
use descsynth::features::XFEAT_LIGHTERGLUE_WEIGHTS;
use descsynth::io::npz::NdArray;
use descsynth::io::weights::Weights;
use descsynth::util::rng::Rng;
use ndarray::Array2;
use std::collections::BTreeMap;

/// Seeded random weights under upstream names for a LightGlue of this configuration.
fn random_weights(c: &LightGlueConfig, seed: u64) -> Weights {
    let (e, l) = (c.descriptor_dim, c.n_layers);
    let mut shapes: Vec<(String, Vec<usize>)> =
        vec![("posenc.Wr.weight".into(), vec![c.head_dim() / 2, 2])];
    let lin = |s: &mut Vec<(String, Vec<usize>)>, n: String, i: usize, o: usize| {
        s.push((format!("{n}.weight"), vec![o, i]));
        s.push((format!("{n}.bias"), vec![o]));
    };
    for i in 0..l {
        let sp = format!("transformers.{i}.self_attn");
        let cp = format!("transformers.{i}.cross_attn");
        lin(&mut shapes, format!("{sp}.Wqkv"), e, 3 * e);
        lin(&mut shapes, format!("{sp}.out_proj"), e, e);
        lin(&mut shapes, format!("{cp}.to_qk"), e, e);
        lin(&mut shapes, format!("{cp}.to_v"), e, e);
        lin(&mut shapes, format!("{cp}.to_out"), e, e);
        for p in [&sp, &cp] {
            lin(&mut shapes, format!("{p}.ffn.0"), 2 * e, 2 * e);
            shapes.push((format!("{p}.ffn.1.weight"), vec![2 * e]));
            shapes.push((format!("{p}.ffn.1.bias"), vec![2 * e]));
            lin(&mut shapes, format!("{p}.ffn.3"), 2 * e, e);
        }
        lin(
            &mut shapes,
            format!("log_assignment.{i}.matchability"),
            e,
            1,
        );
        lin(&mut shapes, format!("log_assignment.{i}.final_proj"), e, e);
        if i + 1 < l {
            lin(&mut shapes, format!("token_confidence.{i}.token.0"), e, 1);
        }
    }
    let mut rng = Rng::new(seed);
    let mut m = BTreeMap::new();
    for (name, shape) in shapes {
        let fan_in = *shape.last().unwrap_or(&1) as f64;
        let n: usize = shape.iter().product();
        let std = if name.ends_with("ffn.1.weight") {
            0.0
        } else {
            1.0 / fan_in.sqrt()
        };
        let v: Vec<f32> = (0..n)
            .map(|_| {
                if std == 0.0 {
                    1.0
                } else {
                    (rng.normal() * std) as f32
                }
            })
            .collect();
        m.insert(name, NdArray::f32(&shape, v));
    }
    Weights::from_map("random", m)
}

fn inputs(rng: &mut Rng, k: usize, d: usize) -> (Array2<f32>, Array2<f32>) {
    let kp = Array2::from_shape_fn((k, 2), |(_, c)| {
        (rng.uniform() * if c == 0 { 639.0 } else { 479.0 }) as f32
    });
    let mut desc = Array2::from_shape_fn((k, d), |_| rng.normal() as f32);
    for mut row in desc.rows_mut() {
        let n = row.iter().map(|x| x * x).sum::<f32>().sqrt();
        row.mapv_inplace(|x| x / n);
    }
    (kp, desc)
}

fn bench(c: &mut Criterion) {
    let threads: usize = std::env::var("LIGHTGLUE_BENCH_THREADS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(2);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    let mut rng = Rng::new(0);
    let k = 2048;
    let mut lg_cfg = LightGlueConfig::superpoint();
    lg_cfg.n_layers = 9;
    let lg = LightGlue::<f32>::new(lg_cfg.clone(), &random_weights(&lg_cfg, 1)).unwrap();
    let lighter = LightGlue::<f32>::from_file(
        LightGlueConfig::lighterglue(),
        std::path::Path::new(XFEAT_LIGHTERGLUE_WEIGHTS),
    )
    .unwrap();
    for (name, net, d) in [
        ("lightglue_9x4x256_2048", &lg, 256),
        ("lighterglue_2048", &lighter, 64),
    ] {
        let (k0, d0) = inputs(&mut rng, k, d);
        let (k1, d1) = inputs(&mut rng, k, d);
        let in0 = GlueInput {
            keypoints: k0.view(),
            descriptors: d0.view(),
            image_size: [640.0, 480.0],
            scales_oris: None,
            f32_keypoints: true,
        };
        let in1 = GlueInput {
            keypoints: k1.view(),
            descriptors: d1.view(),
            ..in0.clone()
        };
        c.bench_function(&format!("lightglue/{name}_f32_{threads}threads"), |b| {
            b.iter(|| pool.install(|| net.forward(&in0, &in1).unwrap()))
        });
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
