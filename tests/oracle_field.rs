//! The contract of `descsynth oracle field` (`oracle::field`): its backward pass against central
//! differences of its own forward pass in float64, float32 within docs/ORACLE.md's tolerance of
//! float64, the command's bits, and bad inputs named.

mod common;

use descsynth::io::npz::{NdArray, Npz};
use descsynth::nerf::hashgrid::{HashGridConfig, HashVariant};
use descsynth::nerf::sh::ShConvention;
use descsynth::oracle::compare::compare_npz;
use descsynth::oracle::field::{example_input, run_oracle, ExampleShape, LAYERS};
use descsynth::oracle::Precision;

fn grid(variant: HashVariant) -> HashGridConfig {
    HashGridConfig {
        variant,
        levels: 3,
        min_res: 2.0,
        max_res: 8.0,
        log2_table: 5,
        features: 2,
    }
}

const SHAPE: ExampleShape = ExampleShape {
    hidden: 8,
    geo: 3,
    appearance_dim: 2,
    images: 3,
    samples: 7,
    scale: 0.5,
};

/// `<g_density, density> + <g_rgb, rgb>` of the contract on `z`.
fn loss(g: HashGridConfig, z: &Npz) -> f64 {
    let o = run_oracle(g, ShConvention::Tcnn, z, Precision::F64).unwrap();
    let dot = |a: &str, b: &str| {
        let x = o.get(a).unwrap().to_f64_vec();
        let y = z.get(b).unwrap().to_f64_vec();
        x.iter().zip(&y).map(|(p, q)| p * q).sum::<f64>()
    };
    dot("density", "upstream_grad_density") + dot("rgb", "upstream_grad_rgb")
}

fn with_value(z: &Npz, name: &str, i: usize, dx: f64) -> Npz {
    let a = z.get(name).unwrap();
    let mut v = a.to_f64_vec();
    v[i] += dx;
    let mut z = z.clone();
    z.insert(name, NdArray::f64(a.shape(), v));
    z
}

#[test]
fn backward_matches_central_differences_in_f64() {
    for variant in [HashVariant::Tcnn, HashVariant::Nerfstudio] {
        let g = grid(variant);
        let z = example_input(g, SHAPE, 3).unwrap();
        let out = run_oracle(g, ShConvention::Tcnn, &z, Precision::F64).unwrap();
        let h = 1e-6;
        let mut checked = 0;
        let mut names: Vec<&str> = vec!["hash_table"];
        names.extend(LAYERS);
        names.extend(["appearance_embedding", "positions", "directions"]);
        for name in names {
            let grad = out.get(&format!("grad_{name}")).unwrap();
            assert_eq!(grad.shape(), z.get(name).unwrap().shape(), "grad_{name}");
            let grad = grad.to_f64_vec();
            let len = grad.len();
            // every value of the small arrays; a stride through the table, whose rows the
            // samples touch sparsely (the touched ones are the nonzero gradients)
            let step = if name == "hash_table" {
                1
            } else {
                1 + len / 64
            };
            for i in (0..len).step_by(step) {
                let fd = (loss(g, &with_value(&z, name, i, h))
                    - loss(g, &with_value(&z, name, i, -h)))
                    / (2.0 * h);
                assert!(
                    (fd - grad[i]).abs() <= 1e-6 * (1.0 + fd.abs()),
                    "{variant:?} grad_{name}[{i}]: analytic {} vs central difference {fd}",
                    grad[i]
                );
                checked += 1;
            }
        }
        assert!(checked > 300, "{checked} values checked");
    }
}

#[test]
fn without_embeddings_the_colour_ignores_the_image() {
    let g = grid(HashVariant::Tcnn);
    let shape = ExampleShape {
        appearance_dim: 0,
        ..SHAPE
    };
    let z = example_input(g, shape, 4).unwrap();
    assert!(!z.arrays.contains_key("camera_indices"));
    let out = run_oracle(g, ShConvention::Nerfstudio, &z, Precision::F64).unwrap();
    assert!(!out.arrays.contains_key("grad_appearance_embedding"));
    assert_eq!(out.get("rgb").unwrap().shape(), vec![SHAPE.samples, 3]);
    assert!(out
        .get("density")
        .unwrap()
        .to_f64_vec()
        .iter()
        .all(|d| *d > 0.0));
}

#[test]
fn f32_is_within_the_documented_tolerance_of_f64() {
    let g = grid(HashVariant::Tcnn);
    let z = example_input(g, SHAPE, 5).unwrap();
    let e = run_oracle(g, ShConvention::Tcnn, &z, Precision::F64).unwrap();
    let a = run_oracle(g, ShConvention::Tcnn, &z, Precision::F32).unwrap();
    assert_eq!(a.get("rgb").unwrap().data().dtype_name(), "float32");
    let (_, f32_tol) = descsynth::oracle::export::tolerances("field");
    let report = compare_npz(&e, &a, f32_tol.unwrap());
    assert!(report.passed(), "{}", report.table());
}

#[test]
fn the_command_gives_the_contracts_bits() {
    let g = grid(HashVariant::Nerfstudio);
    let z = example_input(g, SHAPE, 6).unwrap();
    let dir = common::tmp_dir("oracle_field_cli");
    z.write(&dir.join("in.npz")).unwrap();
    for precision in ["f64", "f32"] {
        let out = dir.join(format!("out_{precision}.npz"));
        common::run_ok(common::descsynth().args([
            "oracle",
            "field",
            "--variant",
            "nerfstudio",
            "--levels",
            "3",
            "--min-res",
            "2",
            "--max-res",
            "8",
            "--log2-table",
            "5",
            "--features",
            "2",
            "--sh",
            "tcnn",
            "--precision",
            precision,
            "--input",
            dir.join("in.npz").to_str().unwrap(),
            "--output",
            out.to_str().unwrap(),
        ]));
        let got = Npz::read(&out).unwrap();
        let want = run_oracle(g, ShConvention::Tcnn, &z, precision.parse().unwrap()).unwrap();
        assert_eq!(got.arrays.len(), want.arrays.len());
        for (name, a) in &want.arrays {
            let b = got.get(name).unwrap();
            assert_eq!(a.shape(), b.shape(), "{name}");
            assert_eq!(a.to_npy_bytes(), b.to_npy_bytes(), "{name} ({precision})");
        }
    }
}

#[test]
fn bad_inputs_are_named() {
    let g = grid(HashVariant::Tcnn);
    let z = example_input(g, SHAPE, 7).unwrap();
    let err = |z: &Npz| {
        run_oracle(g, ShConvention::Tcnn, z, Precision::F64)
            .unwrap_err()
            .to_string()
    };
    // a colour layer whose input width does not fit SH + geometry + appearance
    let mut bad = z.clone();
    bad.insert("color_mlp_0", NdArray::f64(&[8, 20], vec![0.0; 160]));
    let e = err(&bad);
    assert!(e.contains("'color_mlp_0'") && e.contains("8x21"), "{e}");
    // the table of another grid
    let mut bad = z.clone();
    bad.insert("hash_table", NdArray::f64(&[10, 2], vec![0.0; 20]));
    let e = err(&bad);
    assert!(e.contains("'hash_table'") && e.contains("96x2"), "{e}");
    // directions of another batch
    let mut bad = z.clone();
    bad.insert("directions", NdArray::f64(&[6, 3], vec![0.0; 18]));
    let e = err(&bad);
    assert!(e.contains("'directions'") && e.contains("7x3"), "{e}");
    // an embedding without indices, an index past the table, NaN
    let mut bad = z.clone();
    bad.arrays.remove("camera_indices");
    assert!(err(&bad).contains("camera_indices"), "{}", err(&bad));
    let mut bad = z.clone();
    bad.insert(
        "camera_indices",
        NdArray::f64(&[7], vec![0., 1., 2., 3., 0., 1., 2.]),
    );
    assert_eq!(
        err(&bad),
        "camera_indices[3] = 3 is not an image index below 3 (rows of appearance_embedding)"
    );
    let bad = with_value(&z, "positions", 4, f64::NAN);
    assert_eq!(
        err(&bad),
        "positions has a non-finite value at flat index 4"
    );
}
