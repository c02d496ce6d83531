//! Parity of the D2S forward pass, losses and gradients with upstream (ais-lab/d2s, float64) in
//! `d2s/` of the committed fixture (a 64-dimensional D2S) and, when set, of `$DESCSYNTH_REFERENCE`
//! (256-dimensional), through the library and through `descsynth oracle d2s`.

mod common;

use descsynth::d2s::{oracle::run_oracle, D2s};
use descsynth::io::npz::Npz;

/// max |a - b| / max(|b|_inf, tiny) over the array.
fn rel_err(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len());
    let scale = b.iter().fold(0.0f64, |m, v| m.max(v.abs())).max(1e-300);
    a.iter()
        .zip(b)
        .fold(0.0f64, |m, (x, y)| m.max((x - y).abs()))
        / scale
}

fn check(out: &Npz, want: &Npz, name: &str, tol: f64) {
    let a = out.get(name).unwrap();
    let b = want.get(name).unwrap();
    assert_eq!(a.shape(), b.shape(), "{name} shape");
    let e = rel_err(&a.to_f64_vec(), &b.to_f64_vec());
    assert!(e <= tol, "{name}: relative error {e:e} > {tol:e}");
}

#[test]
fn f64_outputs_losses_and_gradients_match_upstream() {
    for src in common::sources("d2s") {
        let model = D2s::<f64>::from_weights(&src.weights("weights_f32.npz"), 4).unwrap();
        let dim = if src.is_fixture() { 64 } else { 256 };
        assert_eq!(model.config().descriptor_dim, dim, "{src}");
        assert_eq!(model.config().num_layers, 5, "{src}");
        let io = src.npz("io_f64.npz");
        let mut input = Npz::new();
        for k in ["descriptors", "gt_points3D", "valid"] {
            input.insert(k, io.get(k).unwrap().clone());
        }
        let out = run_oracle(&model, &input).unwrap();
        for k in [
            "points3D",
            "reliability",
            "loss_coord",
            "loss_reliability",
            "loss_total",
        ] {
            check(&out, &io, k, 1e-9);
        }
        check(&out, &io, "grad_descriptors", 1e-8);
        let grads = src.npz("grads_subset_f64.npz");
        for (name, want) in &grads.arrays {
            let got = out.get(&format!("grad.{name}")).unwrap();
            assert_eq!(got.shape(), want.shape(), "{name}");
            let (g, w) = (got.to_f64_vec(), want.to_f64_vec());
            let wmax = w.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            if wmax < 1e-15 {
                // the key-projection bias (proj.1.bias): softmax is invariant to q^T b_k, constant
                // along each score row, so the exact gradient is 0; upstream holds rounding noise
                let gmax = g.iter().fold(0.0f64, |m, v| m.max(v.abs()));
                assert!(gmax < 1e-12, "grad.{name}: should vanish, max {gmax:e}");
                continue;
            }
            let e = rel_err(&g, &w);
            assert!(e <= 1e-8, "grad.{name}: relative error {e:e}");
        }
        assert_eq!(grads.arrays.len(), 14, "{src}");
    }
}

#[test]
fn f32_outputs_match_upstream_within_1e4() {
    for src in common::sources("d2s") {
        let model = D2s::<f32>::from_weights(&src.weights("weights_f32.npz"), 4).unwrap();
        let io = src.npz("io_f64.npz");
        let mut input = Npz::new();
        input.insert("descriptors", io.get("descriptors").unwrap().clone());
        let out = run_oracle(&model, &input).unwrap();
        check(&out, &io, "points3D", 1e-4);
        check(&out, &io, "reliability", 1e-4);
        assert!(out.get("loss_total").is_err(), "no labels, no losses");
    }
}

#[test]
fn cli_oracle_writes_the_contract() {
    for src in common::sources("d2s") {
        let tmp = common::tmp_dir("d2s-oracle");
        let weights = src.weights_file("weights_f32.npz", &tmp);
        let out = tmp.join("out.npz");
        let oracle = |weights: &std::path::Path| {
            let mut c = common::descsynth();
            c.args(["--quiet", "oracle", "d2s", "--weights"])
                .arg(weights)
                .arg("--input")
                .arg(src.path("io_f64.npz"))
                .arg("--output")
                .arg(&out)
                .args(["--precision", "f64"]);
            c
        };
        common::run_ok(&mut oracle(&weights));
        let got = Npz::read(&out).unwrap();
        let io = src.npz("io_f64.npz");
        check(&got, &io, "loss_total", 1e-9);
        assert!(got.get("grad.mapping.8.bias").is_ok());
        // a missing weight file is one clear error line, exit code 1
        let err = common::run_fails(&mut oracle(std::path::Path::new("/nonexistent.npz")));
        assert!(
            err.starts_with("error:") && err.contains("nonexistent"),
            "{err}"
        );
        std::fs::remove_dir_all(&tmp).unwrap();
    }
}

#[test]
fn bad_weights_and_inputs_are_typed_errors() {
    use descsynth::io::npz::NdArray;
    use descsynth::io::weights::Weights;
    let model = D2s::<f64>::new_random(
        descsynth::d2s::D2sConfig {
            descriptor_dim: 8,
            num_layers: 1,
            num_heads: 4,
        },
        1,
    )
    .unwrap();
    let z = model.to_npz();
    // nested under model_state_dict with optimiser state: loads
    let mut nested = std::collections::BTreeMap::new();
    for (k, v) in &z.arrays {
        nested.insert(format!("model_state_dict.{k}"), v.clone());
    }
    nested.insert(
        "optimizer_state_dict.state.0.exp_avg".into(),
        NdArray::f32(&[2], vec![0.0, 0.0]),
    );
    nested.insert("epoch".into(), NdArray::i64(&[1], vec![3]));
    let m2 = D2s::<f64>::from_weights(&Weights::from_map("mem", nested.clone()), 4).unwrap();
    assert_eq!(m2.params(), model.params());
    // a wrongly shaped tensor names itself
    nested.insert(
        "model_state_dict.mapping.8.bias".into(),
        NdArray::f32(&[5], vec![0.0; 5]),
    );
    let e = D2s::<f64>::from_weights(&Weights::from_map("mem", nested.clone()), 4).unwrap_err();
    assert!(e.to_string().contains("mapping.8.bias"), "{e}");
    // an unexpected tensor inside the model dict is reported
    let mut extra = z.arrays.clone();
    extra.insert(
        "gnn.layers.0.attn.extra".into(),
        NdArray::f32(&[1], vec![0.0]),
    );
    let e = D2s::<f64>::from_weights(&Weights::from_map("mem", extra), 4).unwrap_err();
    assert!(e.to_string().contains("extra"), "{e}");
    // NaN / empty / wrong-D inputs
    let mut input = Npz::new();
    input.insert("descriptors", NdArray::f64(&[1, 8, 2], vec![f64::NAN; 16]));
    assert!(run_oracle(&model, &input)
        .unwrap_err()
        .to_string()
        .contains("NaN"));
    input.insert("descriptors", NdArray::f64(&[1, 8, 0], vec![]));
    assert!(run_oracle(&model, &input)
        .unwrap_err()
        .to_string()
        .contains("empty"));
    input.insert("descriptors", NdArray::f64(&[1, 7, 1], vec![0.0; 7]));
    assert!(run_oracle(&model, &input).is_err());
}
