//! LightGlue on bad weights and bad input: typed errors naming the tensor or the problem; and
//! bit-identical outputs for 1 and 2 threads.

mod common;

use descsynth::features::lightglue::{GlueInput, LightGlue, LightGlueConfig};
use descsynth::features::{KeypointSet, Matcher, XFEAT_LIGHTERGLUE_WEIGHTS};
use descsynth::io::npz::NdArray;
use descsynth::io::weights::{Weights, WeightsError};
use descsynth::nn::NnError;
use descsynth::util::rng::Rng;
use ndarray::{Array1, Array2};
use std::path::Path;

fn shipped() -> Weights {
    Weights::load(Path::new(XFEAT_LIGHTERGLUE_WEIGHTS)).unwrap()
}

#[test]
fn missing_unexpected_and_misshapen_tensors_are_named() {
    let w = shipped();
    let cfg = LightGlueConfig::lighterglue();
    assert!(LightGlue::<f32>::new(cfg.clone(), &w).is_ok());

    let mut m = w.tensors.clone();
    m.remove("transformers.2.cross_attn.to_v.bias");
    let e = LightGlue::<f32>::new(cfg.clone(), &Weights::from_map("mem", m)).unwrap_err();
    assert!(
        matches!(&e, NnError::Weights(WeightsError::Missing { name, .. }) if name == "transformers.2.cross_attn.to_v.bias"),
        "{e}"
    );

    let mut m = w.tensors.clone();
    m.insert("extra.weight".into(), NdArray::f32(&[1], vec![0.0]));
    let e = LightGlue::<f32>::new(cfg.clone(), &Weights::from_map("mem", m)).unwrap_err();
    assert!(e.to_string().contains("extra.weight"), "{e}");

    let mut m = w.tensors.clone();
    m.insert(
        "posenc.Wr.weight".into(),
        NdArray::f32(&[4, 2], vec![0.0; 8]),
    );
    let e = LightGlue::<f32>::new(cfg.clone(), &Weights::from_map("mem", m)).unwrap_err();
    assert!(
        matches!(&e, NnError::Weights(WeightsError::Shape { name, .. }) if name == "posenc.Wr.weight"),
        "{e}"
    );

    let mut bad = cfg.clone();
    bad.num_heads = 5;
    assert!(matches!(
        LightGlue::<f32>::new(bad, &w),
        Err(NnError::InvalidArgument { .. })
    ));
}

fn random_set(rng: &mut Rng, k: usize) -> KeypointSet<f64> {
    KeypointSet {
        image_size: (320, 240),
        keypoints: Array2::from_shape_fn((k, 2), |(_, c)| {
            rng.uniform() * if c == 0 { 319.0 } else { 239.0 }
        }),
        scores: Array1::ones(k),
        descriptors: Array2::from_shape_fn((k, 64), |_| rng.normal() * 0.125),
    }
}

#[test]
fn bad_input_is_a_typed_error() {
    let net = LightGlue::<f64>::new(LightGlueConfig::lighterglue(), &shipped()).unwrap();
    let mut rng = Rng::new(1);
    let a = random_set(&mut rng, 20);
    let empty = random_set(&mut rng, 0);
    assert!(matches!(net.match_pair(&a, &empty), Err(NnError::Input(_))));
    let mut nan = a.clone();
    nan.descriptors[[3, 5]] = f64::NAN;
    let e = net.match_pair(&a, &nan).unwrap_err();
    assert!(e.to_string().contains("NaN"), "{e}");
    let mut wrong = a.clone();
    wrong.descriptors = Array2::zeros((20, 32));
    assert!(matches!(
        net.match_pair(&a, &wrong),
        Err(NnError::ShapeMismatch { .. })
    ));
    let mut zero = a.clone();
    zero.image_size = (0, 240);
    assert!(net.match_pair(&a, &zero).is_err());
    // add_scale_ori without scales
    let so = LightGlueConfig {
        add_scale_ori: true,
        ..LightGlueConfig::lighterglue()
    };
    let mut m = shipped().tensors;
    m.insert(
        "posenc.Wr.weight".into(),
        NdArray::f32(&[48, 4], vec![0.1; 192]),
    );
    let net = LightGlue::<f64>::new(so, &Weights::from_map("mem", m)).unwrap();
    let e = net.match_pair(&a, &a).unwrap_err();
    assert!(e.to_string().contains("scales"), "{e}");
}

#[test]
fn bit_identical_for_one_and_two_threads_with_pruning_and_early_stop() {
    let net = LightGlue::<f32>::new(LightGlueConfig::lighterglue(), &shipped())
        .unwrap()
        .with_adaptivity(0.95, 0.99);
    let mut rng = Rng::new(5);
    let a = random_set(&mut rng, 150);
    let b = random_set(&mut rng, 130);
    let to32 = |s: &KeypointSet<f64>| KeypointSet {
        image_size: s.image_size,
        keypoints: s.keypoints.mapv(|x| x as f32),
        scores: s.scores.mapv(|x| x as f32),
        descriptors: s.descriptors.mapv(|x| x as f32),
    };
    let (a, b) = (to32(&a), to32(&b));
    let run = |t: usize| {
        common::with_threads(t, || {
            let in0 = GlueInput {
                keypoints: a.keypoints.view(),
                descriptors: a.descriptors.view(),
                image_size: [320.0, 240.0],
                scales_oris: None,
                f32_keypoints: true,
            };
            let in1 = GlueInput {
                keypoints: b.keypoints.view(),
                descriptors: b.descriptors.view(),
                ..in0.clone()
            };
            net.forward(&in0, &in1).unwrap()
        })
    };
    let (o1, o2) = (run(1), run(2));
    assert_eq!(o1.matches.matches0, o2.matches.matches0);
    assert_eq!(o1.stop, o2.stop);
    assert_eq!(o1.kept0, o2.kept0);
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&o1.matches.scores0), bits(&o2.matches.scores0));
    assert_eq!(
        bits(o1.log_assignment.as_slice().unwrap()),
        bits(o2.log_assignment.as_slice().unwrap())
    );
    // every index maps back into the original sets
    assert_eq!(o1.matches.matches0.len(), 150);
    assert!(o1.matches.matches0.iter().all(|&j| j < 130));
}
