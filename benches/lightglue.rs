//! Criterion benchmarks of LightGlue (9 layers, 4 heads, 256-dim, seeded random weights) and
//! LighterGlue (shipped weights) on 2048 x 2048 keypoints, float32, 2 threads. Peer:
//! benches/peer/lightglue.py (kornia's LightGlue, same architecture, torch.set_num_threads(2)).
//!
//! cargo bench --bench lightglue -- --sample-size 10 --warm-up-time 1 --measurement-time 3
//!
//! `LIGHTGLUE_BENCH_THREADS=1` (default 2) sets the pool size; with the peer's `--threads 1` this
//! gives the single-core comparison, which a loaded machine distorts least.

use criterion::{criterion_group, criterion_main, Criterion};
use descsynth::features::lightglue::{LightGlue, LightGlueConfig};
use descsynth::features::XFEAT_LIGHTERGLUE_WEIGHTS;
use descsynth::io::weights::Weights;
use descsynth::oracle::export::{lightglue_weights, GlueShape};
use descsynth::util::rng::Rng;
use descsynth::util::workloads::{glue_input, glue_side};

/// Seeded random weights under upstream names for a LightGlue of this configuration.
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
    let shape = GlueShape {
        input_dim: 256,
        descriptor_dim: 256,
        layers: 9,
        heads: 4,
    };
    let weights = Weights::from_map("random", lightglue_weights(shape, 1).unwrap());
    let lg = LightGlue::<f32>::new(lg_cfg.clone(), &weights).unwrap();
    let lighter = LightGlue::<f32>::from_file(
        LightGlueConfig::lighterglue(),
        std::path::Path::new(XFEAT_LIGHTERGLUE_WEIGHTS),
    )
    .unwrap();
    for (name, net, d) in [
        ("lightglue_9x4x256_2048", &lg, 256),
        ("lighterglue_2048", &lighter, 64),
    ] {
        let (k0, d0) = glue_side(&mut rng, k, d);
        let (k1, d1) = glue_side(&mut rng, k, d);
        let (in0, in1) = (glue_input(&k0, &d0), glue_input(&k1, &d1));
        c.bench_function(&format!("lightglue/{name}_f32_{threads}threads"), |b| {
            b.iter(|| pool.install(|| net.forward(&in0, &in1).unwrap()))
        });
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
