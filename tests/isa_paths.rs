//! Every instruction-set path the host supports (`descsynth::isa`), run through the public API:
//! the results agree bit for bit where docs/components/cnn.md and the `isa` module say so (hash
//! grid, softmax kernels, the fused direct-convolution kernels, a whole XFeat forward between
//! `avx2` and `avx512`, the unfused attention under `scalar` and `avx512`) and within float32
//! rounding elsewhere (the `scalar` direct convolution, the fused attention under `avx2`).

use descsynth::features::xfeat::{XFeat, XFeatConfig};
use descsynth::features::XFEAT_WEIGHTS;
use descsynth::isa::{self, Isa};
use descsynth::nerf::hashgrid::{HashGrid, HashGridConfig, HashVariant};
use descsynth::nn::dense::attention::{bidirectional_attention, scaled_dot_product_attention};
use descsynth::nn::spatial::conv::{Activation, Conv2d};
use descsynth::util::rng::Rng;
use ndarray::{Array1, Array3, Array4};
use std::path::Path;

fn bits(v: impl IntoIterator<Item = f32>) -> Vec<u32> {
    v.into_iter().map(f32::to_bits).collect()
}

/// `f` under every supported ISA (two threads each), narrowest first.
fn under_each<R: Send>(f: impl Fn() -> R + Sync) -> Vec<(Isa, R)> {
    isa::supported()
        .into_iter()
        .map(|i| (i, isa::run_with(i, 2, &f).expect("a supported ISA")))
        .collect()
}

#[test]
fn direct_convolution_layers_agree_across_isas() {
    let mut rng = Rng::new(5);
    // XFeat-like small-channel layers that take the direct kernel: the stem, a strided 3x3, a
    // strided 1x1 (a 1x1 stride-1 unpadded layer is a GEMM instead)
    for (ci, co, k, s, p, h, w) in [
        (1usize, 4usize, 3usize, 1usize, 1usize, 30usize, 41usize),
        (8, 24, 3, 2, 1, 23, 37),
        (24, 64, 1, 2, 0, 9, 13),
    ] {
        let wt = Array4::from_shape_fn((co, ci, k, k), |_| (rng.normal() * 0.4) as f32);
        let bias = Array1::from_shape_fn(co, |_| rng.normal() as f32);
        let conv = Conv2d::new(wt, Some(bias), (s, s), (p, p), (1, 1)).unwrap();
        let x = Array4::from_shape_fn((1, ci, h, w), |_| rng.normal() as f32);
        let runs = under_each(|| conv.forward(&x, Activation::Relu).unwrap());
        let widest = &runs.last().unwrap().1;
        let scale = widest.iter().fold(1.0f32, |m, v| m.max(v.abs()));
        for (i, y) in &runs {
            match i {
                // fused kernels: the same bits
                Isa::Avx2 | Isa::Avx512 => assert_eq!(
                    bits(y.iter().copied()),
                    bits(widest.iter().copied()),
                    "{i} ({ci}->{co}, k {k}, s {s})"
                ),
                // multiply and add rounded separately: float32 rounding of a sum of ci k^2 terms
                Isa::Scalar => {
                    let worst = y
                        .iter()
                        .zip(widest.iter())
                        .map(|(a, b)| (a - b).abs())
                        .fold(0.0f32, f32::max);
                    let bound = (ci * k * k) as f32 * f32::EPSILON * 4.0 * scale;
                    assert!(worst <= bound, "scalar off by {worst} (> {bound})");
                }
            }
        }
    }
}

#[test]
fn attention_is_fused_under_avx2_and_the_same_bits_elsewhere() {
    // scalar and avx512 run the unfused path (faer products, softmax kernels with fixed
    // rounding): the same bits; avx2 the fused kernel (nn::dense::fused), another summation
    // order: within float32 rounding of a softmax-weighted mean of values of size ~1
    let mut rng = Rng::new(9);
    let (h, n, m, d) = (2, 70, 131, 32);
    let q = Array3::from_shape_fn((h, n, d), |_| rng.normal() as f32);
    let k = Array3::from_shape_fn((h, m, d), |_| rng.normal() as f32);
    let v = Array3::from_shape_fn((h, m, d), |_| rng.normal() as f32);
    let va = Array3::from_shape_fn((h, n, d), |_| rng.normal() as f32);
    let runs = under_each(|| {
        let o = scaled_dot_product_attention(q.view(), k.view(), v.view(), None, None).unwrap();
        let (x0, x1) = bidirectional_attention(q.view(), k.view(), va.view(), v.view()).unwrap();
        (o, x0, x1)
    });
    let unfused = &runs[0].1;
    for (i, (o, x0, x1)) in &runs {
        let pairs = [(o, &unfused.0), (x0, &unfused.1), (x1, &unfused.2)];
        match i {
            Isa::Scalar | Isa::Avx512 => {
                for (a, b) in pairs {
                    assert_eq!(bits(a.iter().copied()), bits(b.iter().copied()), "{i}");
                }
            }
            Isa::Avx2 => {
                for (t, (a, b)) in pairs.into_iter().enumerate() {
                    let worst = a
                        .iter()
                        .zip(b.iter())
                        .map(|(x, y)| (x - y).abs())
                        .fold(0.0f32, f32::max);
                    assert!(worst <= 2e-6, "output {t}: avx2 (fused) off by {worst}");
                    // the self attention rounds otherwise when fused (the cross attention's
                    // column direction can agree bit for bit: same FMA order, one block per
                    // chunk here, hence no rescaling)
                    assert!(t > 0 || worst > 0.0, "self attention not fused under avx2?");
                }
            }
        }
    }
}

#[test]
fn hash_grid_gives_the_same_bits_under_every_isa() {
    let mut rng = Rng::new(9);
    let cfg = HashGridConfig {
        variant: HashVariant::Tcnn,
        levels: 8,
        log2_table: 12,
        ..HashGridConfig::default()
    };
    let grid = HashGrid::<f32>::new(cfg, 0.1, &mut rng).unwrap();
    let pts = 3001;
    let pos: Vec<f32> = (0..3 * pts)
        .map(|_| rng.uniform_range(-0.1, 1.1) as f32)
        .collect();
    let up: Vec<f32> = (0..pts * cfg.out_dim())
        .map(|_| rng.normal() as f32)
        .collect();
    let hg = under_each(|| {
        let mut enc = vec![0.0f32; pts * cfg.out_dim()];
        grid.forward_batch(&pos, &mut enc);
        let mut gt = vec![0.0f32; grid.table().len()];
        grid.backward_table(&pos, &up, &mut gt, None);
        let mut gp = vec![0.0f32; 3 * pts];
        grid.backward_positions(&pos, &up, &mut gp);
        (bits(enc), bits(gt), bits(gp))
    });
    for (i, r) in &hg {
        assert!(*r == hg[0].1, "hash grid under {i} differs from scalar");
    }
}

#[test]
fn xfeat_gives_the_same_bits_under_avx2_and_avx512() {
    let fused: Vec<Isa> = isa::supported()
        .into_iter()
        .filter(|i| *i != Isa::Scalar)
        .collect();
    if fused.len() < 2 {
        eprintln!("skipped: the host runs fewer than two vector ISAs ({fused:?})");
        return;
    }
    let net = XFeat::<f32>::load(Path::new(XFEAT_WEIGHTS), XFeatConfig::default()).unwrap();
    let img = Array4::from_shape_fn((1, 3, 96, 128), |(_, c, i, j)| {
        (((i * 7 + j * 3 + c * 11) % 29) as f32 / 29.0 + (i as f32 * 0.2).sin()) * 0.5
    });
    let runs: Vec<_> = fused
        .iter()
        .map(|&i| {
            isa::run_with(i, 2, || {
                let k = net.detect_and_compute(&img).unwrap();
                (
                    bits(k.keypoints.iter().copied()),
                    bits(k.scores.iter().copied()),
                    bits(k.descriptors.iter().copied()),
                )
            })
            .unwrap()
        })
        .collect();
    assert!(!runs[0].1.is_empty());
    assert!(runs[0] == runs[1], "XFeat differs between avx2 and avx512");
}

#[test]
fn an_isa_the_host_lacks_is_refused() {
    for i in isa::ALL {
        let r = isa::run_with(i, 1, || 7);
        assert_eq!(r.is_ok(), i.is_supported(), "{i}");
        if let Err(e) = r {
            assert!(e.to_string().contains("not supported by this CPU"), "{e}");
        }
    }
}
