//! D2S speed (float32, 2 threads): one forward and one training step (forward + backward + Adam)
//! on 2048 keypoints with D = 256, L = 5, 4 heads (the upstream 7-Scenes configuration).
//! Peer: benches/peer/d2s.py (PyTorch, torch.set_num_threads(2)). Run:
//! `cargo bench --bench d2s -- --warm-up-time 1 --measurement-time 3`.

use criterion::{criterion_group, criterion_main, Criterion};
use descsynth::d2s::train::{train_step, TrainState};
use descsynth::d2s::{D2s, D2sConfig, Preset};
use descsynth::nn::optim::Adam;

const N: usize = 2048;

fn bench(c: &mut Criterion) {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    let img = descsynth::util::workloads::d2s_image(N).unwrap();
    let model = D2s::<f32>::new_random(D2sConfig::default(), 0).unwrap();
    let desc = img.descriptors.t().to_owned();
    let mut g = c.benchmark_group("d2s");
    g.sample_size(10);
    g.bench_function("forward_2048_d256_f32", |b| {
        b.iter(|| pool.install(|| model.predict(&desc).unwrap()))
    });
    let cfg = Preset::Paper.config();
    let adam = Adam::new(model.params(), cfg.adam);
    // iteration 0.9 * total: the reprojection term is active, as in the last 20% of a run
    let mut st = TrainState {
        model: model.clone(),
        adam,
        iteration: 900_000,
    };
    g.bench_function("train_step_2048_d256_f32", |b| {
        b.iter(|| {
            pool.install(|| {
                st.iteration = 900_000;
                train_step(&mut st, &img, &cfg, 5e-4).unwrap()
            })
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
