//! PyTorch zip checkpoints read by the crate's own pickle machine agree exactly with the `.npz`
//! exports of the same weights in `$DESCSYNTH_REFERENCE/xfeat_lighterglue/`, and the tiny fixtures
//! written by `benches/peer/make_tiny_pt.py` (views, dtypes, nesting) decode to their stated values.

use descsynth::io::npz::{Data, Npz};
use descsynth::io::pytorch::{read_pt, Select};
use descsynth::io::weights::{Weights, WeightsError};
use std::path::{Path, PathBuf};

mod common;

/// The released PyTorch checkpoints (6 and 11 MB) are too large for the committed fixtures, so the
/// checkpoint tests skip without `$DESCSYNTH_REFERENCE`; the tiny fixtures below run everywhere.
fn reference() -> Option<PathBuf> {
    common::reference_only("xfeat_lighterglue").map(|s| s.dir)
}

fn tiny(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("fixtures/weights_tiny")
        .join(name)
}

/// Every npz array (except `derived`, buffers the module computes rather than saves) is in the
/// checkpoint tensors `w` with the same name, shape and value bits (same dtype for floats; the npz
/// export stores integer counters such as `num_batches_tracked` as float32, so those compare by
/// value). Returns the checkpoint's extra names.
fn assert_same(
    label: &str,
    w: &std::collections::BTreeMap<String, descsynth::io::npz::NdArray>,
    npz: &Path,
    derived: &[&str],
) -> Vec<String> {
    let z = Npz::read(npz).unwrap();
    assert!(!z.arrays.is_empty());
    let mut retyped = Vec::new();
    for (name, a) in &z.arrays {
        if derived.contains(&name.as_str()) {
            assert!(
                !w.contains_key(name),
                "{name} was expected to be absent from {label}"
            );
            continue;
        }
        let t = w
            .get(name)
            .unwrap_or_else(|| panic!("{label}: '{name}' missing from the .pt"));
        assert_eq!(t.shape(), a.shape(), "{name}: shape");
        match (t.data(), a.data()) {
            (Data::F32(x), Data::F32(y)) => {
                let same = x.iter().zip(y).all(|(p, q)| p.to_bits() == q.to_bits());
                assert!(same && x.len() == y.len(), "{name}: values differ");
            }
            (x, y) if !t.is_float() => {
                assert_eq!(t.to_f64_vec(), a.to_f64_vec(), "{name}: values differ");
                retyped.push(format!(
                    "{name} ({} in .pt, {} in .npz)",
                    x.dtype_name(),
                    y.dtype_name()
                ));
            }
            (x, y) => assert_eq!(x, y, "{name}: dtype or values differ"),
        }
    }
    let extra: Vec<String> = w
        .keys()
        .filter(|k| !z.arrays.contains_key(*k))
        .cloned()
        .collect();
    eprintln!(
        "{label}: {} tensors bit-equal to {}; integer in the .pt only: {}; absent from the .pt: {:?}; extra in the .pt: {:?}",
        z.arrays.len() - derived.len(),
        npz.display(),
        retyped.len(),
        derived,
        extra
    );
    extra
}

#[test]
fn xfeat_checkpoint_equals_its_npz() {
    let Some(d) = reference() else { return };
    let w = Weights::load(&d.join("xfeat.pt")).unwrap();
    let extra = assert_same(
        "xfeat.pt",
        &w.tensors,
        &d.join("xfeat_weights_f32.npz"),
        &[],
    );
    assert!(extra.is_empty(), "extra tensors: {extra:?}");
}

#[test]
fn lighterglue_checkpoint_equals_its_npz() {
    let Some(d) = reference() else { return };
    let pt = d.join("xfeat-lighterglue.pt");
    // the checkpoint is a flat state dict of {extractor, matcher}; the npz holds the matcher
    let (m, info) = read_pt(&pt, &Select::Prefix("matcher".into())).unwrap();
    // kornia's LightGlue registers `confidence_thresholds` as a non-persistent buffer
    let extra = assert_same(
        "xfeat-lighterglue.pt [matcher]",
        &m,
        &d.join("lighterglue_weights_f32.npz"),
        &["confidence_thresholds"],
    );
    assert!(extra.is_empty(), "extra tensors: {extra:?}");
    // its extractor part has XFeat's names and shapes (a different training snapshot: values differ,
    // e.g. the batch-norm running statistics, so only the layout is compared)
    assert!(info
        .other_tensors
        .iter()
        .all(|n| n.starts_with("extractor.")));
    let (x, _) = read_pt(&pt, &Select::Prefix("extractor.model.net".into())).unwrap();
    let z = Npz::read(&d.join("xfeat_weights_f32.npz")).unwrap();
    assert_eq!(x.len(), z.arrays.len());
    for (name, a) in &z.arrays {
        assert_eq!(x.get(name).map(|t| t.shape()), Some(a.shape()), "{name}");
    }
}

#[test]
fn weight_reader_takes_xfeat_tensors_from_the_checkpoint() {
    let Some(d) = reference() else { return };
    let w = Weights::load(&d.join("xfeat.pt")).unwrap();
    let (name, shape) = w
        .tensors
        .iter()
        .find(|(_, a)| a.shape().len() == 4)
        .map(|(n, a)| (n.clone(), a.shape().to_vec()))
        .unwrap();
    let mut r = w.reader();
    let t: ndarray::ArrayD<f64> = r.take(&name, &shape).unwrap();
    assert_eq!(t.shape(), shape.as_slice());
    let mut wrong = shape.clone();
    wrong[0] += 1;
    match r.take::<f64>(&name, &wrong) {
        Err(WeightsError::Shape { name: n, path, .. }) => {
            assert_eq!(n, name);
            assert!(path.ends_with("xfeat.pt"));
        }
        other => panic!("expected a shape error, got {other:?}"),
    }
    match r.take::<f64>("no.such.tensor", &[1]) {
        Err(e @ WeightsError::Missing { .. }) => assert!(e.to_string().contains("no.such.tensor")),
        other => panic!("expected missing, got {other:?}"),
    }
}

#[test]
fn tiny_fixture_views_dtypes_and_nesting() {
    let p = tiny("tiny_nested.pt");
    let (t, info) = read_pt(&p, &Select::Auto).unwrap();
    assert_eq!(info.selected, "model");
    assert!(
        info.other_tensors
            .iter()
            .any(|n| n.starts_with("optimizer")),
        "{info:?}"
    );
    // arange(6).reshape(2,3) in float64
    assert_eq!(t["dense.weight"].shape(), vec![2, 3]);
    assert_eq!(
        t["dense.weight"].to_f64_vec(),
        vec![0.0, 1.0, 2.0, 3.0, 4.0, 5.0]
    );
    // its transpose, saved as a view sharing the storage: stride (1, 3)
    assert_eq!(t["dense.weight_t"].shape(), vec![3, 2]);
    assert_eq!(
        t["dense.weight_t"].to_f64_vec(),
        vec![0.0, 3.0, 1.0, 4.0, 2.0, 5.0]
    );
    // a slice with a storage offset: arange(10)[3:7] as float32
    assert_eq!(t["offset_slice"].to_f64_vec(), vec![3.0, 4.0, 5.0, 6.0]);
    assert!(matches!(t["offset_slice"].data(), Data::F32(_)));
    // half, bfloat16 (widened to f32), int64 and bool
    assert_eq!(t["half"].to_f64_vec(), vec![0.5, -2.0, 65504.0]);
    assert!(matches!(t["half"].data(), Data::F16(_)));
    assert_eq!(t["bf16"].to_f64_vec(), vec![1.0, -2.5, 256.0]);
    assert_eq!(t["steps"].to_i64_vec().unwrap(), vec![7]);
    assert_eq!(t["mask"].data(), &Data::Bool(vec![true, false, true]));
    assert_eq!(t["scalar"].shape(), Vec::<usize>::new());
    assert_eq!(t["scalar"].to_f64_vec(), vec![1.25]);
    // selecting by prefix and taking everything
    let (opt, _) = read_pt(&p, &Select::Prefix("optimizer".into())).unwrap();
    assert!(
        opt.keys().all(|k| !k.starts_with("dense")),
        "{:?}",
        opt.keys()
    );
    let (all, _) = read_pt(&p, &Select::All).unwrap();
    assert!(all.contains_key("model.dense.weight") && all.len() > t.len());
    assert!(matches!(
        read_pt(&p, &Select::Prefix("nope".into())),
        Err(WeightsError::Missing { .. })
    ));
    // an integer tensor asked for as float names the tensor
    let w = Weights::load(&p).unwrap();
    match w.get::<f64>("steps", &[1]) {
        Err(WeightsError::NonFloat { name, .. }) => assert_eq!(name, "steps"),
        other => panic!("{other:?}"),
    }
}

/// Load time of the released XFeat checkpoint (best of 5), for the peer comparison with
/// `benches/peer/load_pt.py` (torch.load). Run with
/// `DESCSYNTH_REFERENCE=... cargo test --release --test weights_pytorch -- --ignored --nocapture`.
#[test]
#[ignore]
fn time_loading_checkpoints() {
    let Some(d) = reference() else { return };
    for f in ["xfeat.pt", "xfeat-lighterglue.pt", "xfeat_weights_f32.npz"] {
        let p = d.join(f);
        let best = (0..5)
            .map(|_| {
                let t = std::time::Instant::now();
                let w = Weights::load(&p).unwrap();
                assert!(!w.tensors.is_empty());
                t.elapsed().as_secs_f64()
            })
            .fold(f64::INFINITY, f64::min);
        eprintln!("descsynth Weights::load {f}: {:.2} ms", best * 1e3);
    }
}
