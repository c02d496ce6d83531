//! Bad input to the extractors: wrongly shaped, missing or unexpected weight tensors are errors
//! naming the tensor; NaN or too small images are typed errors, never panics.

use descsynth::features::superpoint::{SuperPoint, SuperPointConfig};
use descsynth::features::xfeat::{XFeat, XFeatConfig};
use descsynth::features::XFEAT_WEIGHTS;
use descsynth::io::npz::NdArray;
use descsynth::io::weights::Weights;
use descsynth::nn::NnError;
use ndarray::Array4;
use std::collections::BTreeMap;
use std::path::Path;

fn sp_tensors() -> BTreeMap<String, NdArray> {
    let layers = descsynth::features::superpoint::LAYERS;
    let mut m = BTreeMap::new();
    for (i, (name, ci, co, k)) in layers.into_iter().enumerate() {
        let n = co * ci * k * k;
        let w: Vec<f32> = (0..n)
            .map(|j| (((j * 7 + i) % 13) as f32 - 6.0) * 0.01)
            .collect();
        m.insert(format!("{name}.weight"), NdArray::f32(&[co, ci, k, k], w));
        m.insert(format!("{name}.bias"), NdArray::f32(&[co], vec![0.0; co]));
    }
    m
}

#[test]
fn superpoint_weight_errors_name_the_tensor() {
    let ok = Weights::from_map("mem", sp_tensors());
    assert!(SuperPoint::<f64>::from_weights(&ok, SuperPointConfig::default()).is_ok());

    let mut m = sp_tensors();
    m.insert(
        "convPb.weight".into(),
        NdArray::f32(&[64, 256, 1, 1], vec![0.0; 64 * 256]),
    );
    let e =
        SuperPoint::<f64>::from_weights(&Weights::from_map("mem", m), SuperPointConfig::default())
            .unwrap_err();
    assert!(
        e.to_string().contains("convPb.weight") && e.to_string().contains("[64, 256, 1, 1]"),
        "{e}"
    );

    let mut m = sp_tensors();
    m.remove("conv3b.bias");
    let e =
        SuperPoint::<f32>::from_weights(&Weights::from_map("mem", m), SuperPointConfig::default())
            .unwrap_err();
    assert!(e.to_string().contains("conv3b.bias"), "{e}");

    let mut m = sp_tensors();
    m.insert("extra.weight".into(), NdArray::f32(&[1], vec![0.0]));
    let e =
        SuperPoint::<f32>::from_weights(&Weights::from_map("mem", m), SuperPointConfig::default())
            .unwrap_err();
    assert!(e.to_string().contains("extra.weight"), "{e}");
}

#[test]
fn superpoint_bad_images_are_errors() {
    let net = SuperPoint::<f64>::from_weights(
        &Weights::from_map("mem", sp_tensors()),
        SuperPointConfig::default(),
    )
    .unwrap();
    let mut img = Array4::<f64>::from_elem((1, 1, 16, 16), 0.5);
    img[[0, 0, 3, 4]] = f64::NAN;
    assert!(matches!(net.detect(&img), Err(NnError::Input(_))));
    assert!(net.detect(&Array4::zeros((1, 1, 4, 16))).is_err());
    assert!(net.detect(&Array4::zeros((1, 3, 16, 16))).is_err());
    // a flat image has no keypoint above threshold after border removal: an empty, valid set
    let none = net.detect(&Array4::from_elem((1, 1, 32, 32), 0.5)).unwrap();
    assert_eq!(none.descriptors.dim().1, 256);
}

#[test]
fn xfeat_bad_input_is_an_error() {
    let net = XFeat::<f32>::load(Path::new(XFEAT_WEIGHTS), XFeatConfig::default()).unwrap();
    assert!(net
        .detect_and_compute(&Array4::zeros((1, 3, 16, 64)))
        .is_err());
    let mut img = Array4::<f32>::from_elem((1, 3, 32, 32), 10.0);
    img[[0, 1, 5, 5]] = f32::INFINITY;
    assert!(net.detect_and_compute(&img).is_err());
    let w = Weights::load(Path::new(XFEAT_WEIGHTS)).unwrap();
    let mut t = w.tensors.clone();
    t.remove("block3.1.layer.1.running_var");
    let e = XFeat::<f32>::from_weights(&Weights::from_map("mem", t), XFeatConfig::default())
        .unwrap_err();
    assert!(
        e.to_string().contains("block3.1.layer.1.running_var"),
        "{e}"
    );
    // a non-multiple-of-32 image is resized as upstream and keypoints come back in its pixels
    let img = Array4::<f32>::from_shape_fn((1, 3, 70, 100), |(_, c, y, x)| {
        ((x * 37 + y * 11 + c * 5) % 255) as f32
    });
    let k = net.detect_and_compute(&img).unwrap();
    assert_eq!(k.image_size, (100, 70));
    assert!(k.keypoints.iter().all(|v| *v >= 0.0 && *v < 100.0));
}
