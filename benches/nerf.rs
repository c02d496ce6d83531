//! Criterion benchmarks of the NeRF: hash encoding forward + backward (16 levels, T = 2^19, F = 2,
//! batch 2^16; compare with benches/peer/nerf_hashgrid.py), a training step, a 640x480 render.
//!
//! `cargo bench --bench nerf -- --warm-up-time 1 --measurement-time 3`
use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use descsynth::nerf::hashgrid::HashVariant;
use descsynth::nerf::train::{batch_gradients, draw_rays, init_model, train_with_report};
use descsynth::nerf::{Preset, TrainOptions};
use descsynth::util::workloads::{room_views, HashGridWorkload, RoomPath};

fn hashgrid(c: &mut Criterion) {
    for variant in [HashVariant::Tcnn, HashVariant::Nerfstudio] {
        let mut w = HashGridWorkload::new(variant).unwrap();
        let mut g = c.benchmark_group("nerf/hashgrid");
        g.throughput(Throughput::Elements(HashGridWorkload::POINTS as u64));
        g.sample_size(10);
        g.bench_function(format!("{variant:?}/fwd+bwd/2^16"), |b| {
            b.iter(|| w.forward_backward())
        });
        // the three parts of fwd+bwd on their own
        g.bench_function(format!("{variant:?}/forward/2^16"), |b| {
            b.iter(|| w.grid.forward(&w.positions, &mut w.encoded))
        });
        g.bench_function(format!("{variant:?}/backward_table/2^16"), |b| {
            b.iter(|| {
                w.grid
                    .backward_table(&w.positions, &w.upstream, &mut w.grad_table, None)
            })
        });
        g.bench_function(format!("{variant:?}/backward_positions/2^16"), |b| {
            b.iter(|| {
                w.grid
                    .backward_positions(&w.positions, &w.upstream, &mut w.grad_positions)
            })
        });
        g.finish();
    }
}

fn training_and_render(c: &mut Criterion) {
    let views = room_views(RoomPath::Training, 20, 20, 160, 120).unwrap();
    let mut opts = TrainOptions::preset(Preset::Laptop);
    opts.progress = false;
    // a short run so that the occupancy grid has pruned empty space
    opts.iterations = 200;
    let (model, report) = train_with_report::<f32>(&views, &opts).unwrap();
    eprintln!(
        "after 200 laptop steps: {:.0} rays/s, {:.1} samples/ray, occupied {:.3}",
        report.rays_per_second, report.samples_per_ray, report.occupied_fraction
    );
    let mut g = c.benchmark_group("nerf/train");
    g.sample_size(10);
    g.throughput(Throughput::Elements(opts.rays_per_batch as u64));
    let rays = draw_rays(&views, opts.rays_per_batch, 0, 7);
    g.bench_function("laptop/batch_gradients/2048 rays", |b| {
        b.iter(|| {
            batch_gradients(&model, &views, &rays, &opts, 7)
                .unwrap()
                .loss
        })
    });
    let fresh = init_model::<f32>(&views, &opts).unwrap();
    g.bench_function("laptop/batch_gradients/2048 rays/untrained grid", |b| {
        b.iter(|| {
            batch_gradients(&fresh, &views, &rays, &opts, 7)
                .unwrap()
                .loss
        })
    });
    g.finish();
    let cam = views[0].camera.scaled(640, 480);
    let mut g = c.benchmark_group("nerf/render");
    g.sample_size(10);
    g.bench_function("640x480", |b| {
        b.iter(|| model.render(&cam, &views[0].pose).unwrap().depth.len())
    });
    g.finish();
}

criterion_group!(benches, hashgrid, training_and_render);
criterion_main!(benches);
