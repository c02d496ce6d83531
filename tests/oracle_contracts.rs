//! The oracle contracts of the library (`descsynth::oracle::<component>::run_oracle`), called
//! directly as the command line, the Python bindings and other tests call them: output names,
//! shapes and precision, the committed golden outputs reproduced bit for bit, and bad inputs
//! named.

use descsynth::io::npz::{NdArray, Npz};
use descsynth::nerf::hashgrid::{HashGridConfig, HashVariant};
use descsynth::oracle::compare::{compare_npz, Tolerance};
use descsynth::oracle::{camera_opt, hashgrid, render, OracleError, Precision};
use std::path::{Path, PathBuf};

fn golden(component: &str, file: &str) -> Npz {
    let p: PathBuf = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("fixtures/golden/seed0")
        .join(component)
        .join(file);
    Npz::read(&p).unwrap_or_else(|e| panic!("{e}"))
}

fn manifest(component: &str) -> serde_json::Value {
    let p = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("fixtures/golden/seed0")
        .join(component)
        .join("manifest.json");
    serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
}

/// `got` has exactly the arrays of `want`, bit for bit.
fn assert_identical(label: &str, want: &Npz, got: &Npz) {
    let r = compare_npz(
        want,
        got,
        Tolerance {
            rtol: 0.0,
            atol: 0.0,
        },
    );
    assert!(r.passed(), "{label}:\n{}", r.table());
    for (name, a) in &want.arrays {
        let b = &got.arrays[name];
        let same = a
            .to_f64_vec()
            .iter()
            .zip(b.to_f64_vec())
            .all(|(x, y)| x.to_bits() == y.to_bits());
        assert!(
            same && a.data.dtype_name() == b.data.dtype_name(),
            "{label} {name}"
        );
    }
}

fn render_input(r: usize, s: usize) -> Npz {
    let mut z = Npz::new();
    let st: Vec<f64> = (0..r * s).map(|i| (i % s) as f64 * 0.1).collect();
    let en: Vec<f64> = st.iter().map(|x| x + 0.1).collect();
    z.insert("starts", NdArray::f64(&[r, s, 1], st));
    z.insert("ends", NdArray::f64(&[r, s, 1], en));
    z.insert("densities", NdArray::f64(&[r, s, 1], vec![2.0; r * s]));
    z.insert("rgb", NdArray::f64(&[r, s, 3], vec![0.5; r * s * 3]));
    z.insert("background", NdArray::f64(&[3], vec![1.0, 0.0, 0.0]));
    z.insert(
        "upstream_grad_color",
        NdArray::f64(&[r, 3], vec![1.0; r * 3]),
    );
    z.insert("upstream_grad_depth", NdArray::f64(&[r, 1], vec![1.0; r]));
    z.insert(
        "upstream_grad_accumulation",
        NdArray::f64(&[r, 1], vec![1.0; r]),
    );
    z
}

#[test]
fn render_reproduces_the_golden_output() {
    let out = render::run_oracle(&golden("render", "input.npz"), Precision::F64).unwrap();
    assert_identical("render", &golden("render", "output.npz"), &out);
}

#[test]
fn render_outputs_have_the_contract_names_shapes_and_values() {
    let z = render_input(2, 4);
    let o = render::run_oracle(&z, Precision::F64).unwrap();
    for (name, shape) in [
        ("weights", vec![2, 4, 1]),
        ("color", vec![2, 3]),
        ("depth_expected", vec![2, 1]),
        ("depth_median", vec![2, 1]),
        ("accumulation", vec![2, 1]),
        ("grad_densities", vec![2, 4, 1]),
        ("grad_rgb", vec![2, 4, 3]),
    ] {
        let a = o.get(name).unwrap();
        assert_eq!(a.shape, shape, "{name}");
        assert_eq!(a.data.dtype_name(), "float64", "{name}");
    }
    assert_eq!(o.arrays.len(), 7);
    // uniform density 2 over a length of 0.4: accumulation 1 - exp(-0.8), the rest red background
    let acc = o.get("accumulation").unwrap().to_f64_vec();
    assert!((acc[0] - (1.0 - (-0.8f64).exp())).abs() < 1e-15, "{acc:?}");
    let col = o.get("color").unwrap().to_f64_vec();
    assert!((col[0] - (0.5 * acc[0] + 1.0 - acc[0])).abs() < 1e-15);
    assert!((col[1] - 0.5 * acc[0]).abs() < 1e-15);
    let o32 = render::run_oracle(&z, Precision::F32).unwrap();
    assert_eq!(o32.get("color").unwrap().data.dtype_name(), "float32");
    let c32 = o32.get("color").unwrap().to_f64_vec();
    assert!((c32[0] - col[0]).abs() < 1e-6);
}

#[test]
fn render_bad_inputs_are_named() {
    let mut z = render_input(1, 3);
    z.insert(
        "densities",
        NdArray::f64(&[1, 3, 1], vec![1.0, f64::NAN, 1.0]),
    );
    let e = render::run_oracle(&z, Precision::F64).unwrap_err();
    assert!(matches!(
        e,
        OracleError::NonFinite {
            name: "densities",
            index: 1
        }
    ));
    assert_eq!(
        e.to_string(),
        "densities has a non-finite value at flat index 1"
    );
    z.insert("densities", NdArray::f64(&[1, 3, 1], vec![1.0, -1.0, 1.0]));
    let e = render::run_oracle(&z, Precision::F64)
        .unwrap_err()
        .to_string();
    assert!(e.contains("non-negative (index 1)"), "{e}");
    z.insert("densities", NdArray::f64(&[1, 2, 1], vec![1.0; 2]));
    let e = render::run_oracle(&z, Precision::F64).unwrap_err();
    assert!(matches!(e, OracleError::Npz(_)), "{e}");
    assert!(e.to_string().contains("densities"), "{e}");
    z.arrays.remove("densities");
    let e = render::run_oracle(&z, Precision::F64)
        .unwrap_err()
        .to_string();
    assert!(e.contains("densities"), "{e}");
    let mut z = render_input(1, 3);
    z.insert("ends", NdArray::f64(&[1, 3, 1], vec![0.1, 0.05, 0.3]));
    let e = render::run_oracle(&z, Precision::F64)
        .unwrap_err()
        .to_string();
    assert!(e.contains("sample 1 has end < start"), "{e}");
    let e = "f16".parse::<Precision>().unwrap_err().to_string();
    assert!(e.contains("'f16'"), "{e}");
}

fn golden_hashgrid_config() -> HashGridConfig {
    let c = &manifest("hashgrid")["config"];
    HashGridConfig {
        variant: c["variant"].as_str().unwrap().parse().unwrap(),
        levels: c["levels"].as_u64().unwrap() as usize,
        min_res: c["min_res"].as_f64().unwrap(),
        max_res: c["max_res"].as_f64().unwrap(),
        log2_table: c["log2_table"].as_u64().unwrap() as u32,
        features: c["features"].as_u64().unwrap() as usize,
    }
}

#[test]
fn hashgrid_reproduces_the_golden_output() {
    let out = hashgrid::run_oracle(
        golden_hashgrid_config(),
        &golden("hashgrid", "input.npz"),
        Precision::F64,
    )
    .unwrap();
    assert_identical("hashgrid", &golden("hashgrid", "output.npz"), &out);
    let o32 = hashgrid::run_oracle(
        golden_hashgrid_config(),
        &golden("hashgrid", "input.npz"),
        Precision::F32,
    )
    .unwrap();
    assert_eq!(o32.get("encoded").unwrap().data.dtype_name(), "float32");
}

#[test]
fn hashgrid_bad_inputs_are_named() {
    let config = HashGridConfig {
        variant: HashVariant::Nerfstudio,
        levels: 2,
        min_res: 4.0,
        max_res: 8.0,
        log2_table: 4,
        features: 2,
    };
    let mut z = Npz::new();
    z.insert("hash_table", NdArray::f64(&[32, 2], vec![0.1; 64]));
    z.insert("positions", NdArray::f64(&[1, 3], vec![0.5; 3]));
    z.insert("upstream_grad", NdArray::f64(&[1, 4], vec![1.0; 4]));
    let o = hashgrid::run_oracle(config, &z, Precision::F64).unwrap();
    assert_eq!(o.get("encoded").unwrap().shape, vec![1, 4]);
    assert_eq!(o.get("grad_hash_table").unwrap().shape, vec![32, 2]);
    assert_eq!(o.get("grad_positions").unwrap().shape, vec![1, 3]);
    // every level interpolates a constant table: the encoding is that constant
    assert!(o
        .get("encoded")
        .unwrap()
        .to_f64_vec()
        .iter()
        .all(|v| (v - 0.1).abs() < 1e-15));
    let mut bad = z.clone();
    bad.insert("hash_table", NdArray::f64(&[10, 2], vec![0.0; 20]));
    let e = hashgrid::run_oracle(config, &bad, Precision::F64)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("hash_table has 10 rows; expected L*2^T = 32"),
        "{e}"
    );
    let mut bad = z.clone();
    bad.insert("positions", NdArray::f64(&[1, 3], vec![0.5, f64::NAN, 0.5]));
    let e = hashgrid::run_oracle(config, &bad, Precision::F64)
        .unwrap_err()
        .to_string();
    assert!(e.contains("non-finite"), "{e}");
    let e = hashgrid::run_oracle(
        HashGridConfig {
            levels: 0,
            ..config
        },
        &z,
        Precision::F64,
    )
    .unwrap_err();
    assert!(matches!(e, OracleError::Nerf(_)), "{e}");
}

fn camera_opt_input() -> Npz {
    let mut z = Npz::new();
    let v = |k: usize, s: f64| -> Vec<f64> {
        (0..12).map(|i| ((i * k % 7) as f64 - 3.0) * s).collect()
    };
    z.insert(
        "pose_adjustment",
        NdArray::f64(
            &[2, 6],
            vec![
                0.01, -0.02, 0.03, 0.2, -0.1, 0.05, 0.0, 0.0, 0.0, 0.004, 0.0, -0.003,
            ],
        ),
    );
    z.insert("camera_indices", NdArray::i64(&[4], vec![0, 1, 1, 0]));
    z.insert("origins", NdArray::f64(&[4, 3], v(3, 0.2)));
    z.insert("directions", NdArray::f64(&[4, 3], v(5, 0.3)));
    z.insert("upstream_grad_origins", NdArray::f64(&[4, 3], v(2, 0.1)));
    z.insert(
        "upstream_grad_directions",
        NdArray::f64(&[4, 3], v(4, 0.15)),
    );
    z
}

#[test]
fn camera_opt_is_the_library_kernel_with_the_contract_names() {
    use descsynth::nerf::camera_opt::{apply_to_rays, CameraOptConfig};
    let z = camera_opt_input();
    let o = camera_opt::run_oracle(&z, Precision::F64).unwrap();
    let f = |n: &str| z.get(n).unwrap().to_f64_vec();
    let lib = apply_to_rays(
        &f("pose_adjustment"),
        &CameraOptConfig::so3xr3(),
        &[0, 1, 1, 0],
        &f("origins"),
        &f("directions"),
        &f("upstream_grad_origins"),
        &f("upstream_grad_directions"),
    )
    .unwrap();
    for (name, shape, want) in [
        (
            "correction_matrices",
            vec![2, 3, 4],
            &lib.correction_matrices,
        ),
        ("origins", vec![4, 3], &lib.origins),
        ("directions", vec![4, 3], &lib.directions),
        (
            "grad_pose_adjustment",
            vec![2, 6],
            &lib.grad_pose_adjustment,
        ),
        ("grad_regularizer", vec![2, 6], &lib.grad_regularizer),
    ] {
        let a = o.get(name).unwrap();
        assert_eq!(a.shape, shape, "{name}");
        let same = a
            .to_f64_vec()
            .iter()
            .zip(want.iter())
            .all(|(x, y)| x.to_bits() == y.to_bits());
        assert!(same, "{name}");
    }
    assert_eq!(
        o.get("regularizer").unwrap().to_f64_vec(),
        vec![lib.regularizer]
    );
    assert_eq!(o.arrays.len(), 6);
    // camera 0 moves its rays' origins by t_0
    let (o0, oz) = (
        o.get("origins").unwrap().to_f64_vec(),
        z.get("origins").unwrap().to_f64_vec(),
    );
    assert!((o0[0] - oz[0] - 0.01).abs() < 1e-15);
    let o32 = camera_opt::run_oracle(&z, Precision::F32).unwrap();
    assert_eq!(o32.get("directions").unwrap().data.dtype_name(), "float32");
    assert_eq!(o32.get("regularizer").unwrap().data.dtype_name(), "float64");
}

#[test]
fn camera_opt_bad_inputs_are_named() {
    let mut z = camera_opt_input();
    z.insert(
        "camera_indices",
        NdArray::f64(&[4], vec![0.0, 1.0, 0.5, 0.0]),
    );
    let e = camera_opt::run_oracle(&z, Precision::F64)
        .unwrap_err()
        .to_string();
    assert_eq!(e, "camera_indices[2] = 0.5 is not a camera index");
    let mut z = camera_opt_input();
    z.insert("camera_indices", NdArray::i64(&[4], vec![0, 1, 2, 0]));
    let e = camera_opt::run_oracle(&z, Precision::F64).unwrap_err();
    assert!(matches!(e, OracleError::Nerf(_)), "{e}");
    let mut z = camera_opt_input();
    z.insert("directions", NdArray::f64(&[4, 3], vec![f64::INFINITY; 12]));
    let e = camera_opt::run_oracle(&z, Precision::F64).unwrap_err();
    assert!(
        matches!(
            e,
            OracleError::NonFinite {
                name: "directions",
                index: 0
            }
        ),
        "{e}"
    );
    let mut z = camera_opt_input();
    z.arrays.remove("upstream_grad_origins");
    let e = camera_opt::run_oracle(&z, Precision::F64)
        .unwrap_err()
        .to_string();
    assert!(e.contains("upstream_grad_origins"), "{e}");
}
