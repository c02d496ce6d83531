//! The oracle contracts of the library (`descsynth::oracle::<component>::run_oracle`), called
//! directly as the command line, the Python bindings and other tests call them: output names,
//! shapes and precision, the committed golden outputs reproduced bit for bit, and bad inputs
//! named.

mod common;

use descsynth::d2s::D2s;
use descsynth::features::lightglue::LightGlueConfig;
use descsynth::features::superpoint::SuperPointConfig;
use descsynth::features::xfeat::XFeatConfig;
use descsynth::geometry::synthesis::SynthesisOptions;
use descsynth::geometry::upstream::UpstreamOptions;
use descsynth::io::npz::{NdArray, Npz};
use descsynth::io::weights::Weights;
use descsynth::nerf::hashgrid::{HashGridConfig, HashVariant};
use descsynth::oracle::compare::{compare_npz, Tolerance};
use descsynth::oracle::golden::{export_component, Component, GoldenFiles, GoldenSettings};
use descsynth::oracle::poses::PoseConvention;
use descsynth::oracle::{
    camera_opt, hashgrid, lightglue, pnp, poses, render, superpoint, xfeat, OracleError, Precision,
};
use descsynth::pnp::RansacOptions;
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
            same && a.data().dtype_name() == b.data().dtype_name(),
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
        assert_eq!(a.shape(), shape, "{name}");
        assert_eq!(a.data().dtype_name(), "float64", "{name}");
    }
    assert_eq!(o.arrays.len(), 7);
    // uniform density 2 over a length of 0.4: accumulation 1 - exp(-0.8), the rest red background
    let acc = o.get("accumulation").unwrap().to_f64_vec();
    assert!((acc[0] - (1.0 - (-0.8f64).exp())).abs() < 1e-15, "{acc:?}");
    let col = o.get("color").unwrap().to_f64_vec();
    assert!((col[0] - (0.5 * acc[0] + 1.0 - acc[0])).abs() < 1e-15);
    assert!((col[1] - 0.5 * acc[0]).abs() < 1e-15);
    let o32 = render::run_oracle(&z, Precision::F32).unwrap();
    assert_eq!(o32.get("color").unwrap().data().dtype_name(), "float32");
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
    assert_eq!(o32.get("encoded").unwrap().data().dtype_name(), "float32");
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
    assert_eq!(o.get("encoded").unwrap().shape(), vec![1, 4]);
    assert_eq!(o.get("grad_hash_table").unwrap().shape(), vec![32, 2]);
    assert_eq!(o.get("grad_positions").unwrap().shape(), vec![1, 3]);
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
        assert_eq!(a.shape(), shape, "{name}");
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
    assert_eq!(
        o32.get("directions").unwrap().data().dtype_name(),
        "float32"
    );
    assert_eq!(
        o32.get("regularizer").unwrap().data().dtype_name(),
        "float64"
    );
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

/// The library contract of `c` on a golden set's files, in `precision`, with the settings the
/// golden set was made with (those its manifest's command passes to the command line).
fn library_run(c: Component, s: &GoldenSettings, f: &GoldenFiles, precision: Precision) -> Npz {
    let weights = || {
        Weights::from_map(
            "weights.npz",
            f.weights.as_ref().expect("weights").arrays.clone(),
        )
    };
    let r = match c {
        Component::Superpoint => superpoint::run_oracle(
            &weights(),
            SuperPointConfig {
                nms_radius: s.nms_radius,
                remove_borders: s.remove_borders,
                detection_threshold: 0.0005,
                max_num_keypoints: s.max_keypoints,
            },
            &f.input,
            precision,
        ),
        Component::Xfeat => xfeat::run_oracle(
            &weights(),
            XFeatConfig {
                top_k: s.top_k,
                detection_threshold: 0.05,
            },
            &f.input,
            precision,
        ),
        Component::Lightglue => lightglue::run_oracle(
            &weights(),
            LightGlueConfig {
                input_dim: s.input_dim,
                descriptor_dim: s.descriptor_dim,
                n_layers: s.layers,
                num_heads: s.heads,
                add_scale_ori: false,
                depth_confidence: -1.0,
                width_confidence: -1.0,
                filter_threshold: s.filter_threshold,
            },
            &f.input,
            precision,
        ),
        Component::D2s => {
            return match precision {
                Precision::F64 => descsynth::d2s::oracle::run_oracle(
                    &D2s::<f64>::from_weights(&weights(), s.d2s_heads).unwrap(),
                    &f.input,
                ),
                Precision::F32 => descsynth::d2s::oracle::run_oracle(
                    &D2s::<f32>::from_weights(&weights(), s.d2s_heads).unwrap(),
                    &f.input,
                ),
            }
            .unwrap()
        }
        Component::Hashgrid => hashgrid::run_oracle(
            HashGridConfig {
                variant: s.variant.parse().unwrap(),
                levels: s.levels,
                min_res: s.min_res,
                max_res: s.max_res,
                log2_table: s.log2_table,
                features: s.features,
            },
            &f.input,
            precision,
        ),
        Component::Render => render::run_oracle(&f.input, precision),
        Component::Pnp => pnp::run_oracle(
            &f.input,
            &pnp::parse_camera(&s.camera).unwrap(),
            &RansacOptions {
                max_reproj_error: s.threshold,
                seed: s.seed,
                ..RansacOptions::default()
            },
        ),
        Component::Poses => poses::run_oracle(
            &f.input,
            &PoseConvention::Paper(SynthesisOptions {
                k: s.k,
                n: s.n,
                space: s.space,
                dedup: s.dedup,
            }),
            precision,
        ),
    };
    r.unwrap_or_else(|e| panic!("{}: {e}", c.name()))
}

/// Runs a manifest command line (`descsynth oracle ...`) in `dir`.
fn run_manifest_command(dir: &Path, cmd: &str) {
    let mut parts = cmd.split_whitespace();
    assert_eq!(parts.next(), Some("descsynth"), "{cmd}");
    common::run_ok(
        common::descsynth()
            .arg("--quiet")
            .args(parts)
            .current_dir(dir),
    );
}

#[test]
fn every_contract_gives_the_command_lines_bits() {
    let settings = GoldenSettings::default();
    let tmp = common::tmp_dir("contracts-cli");
    for c in Component::ALL {
        let f = export_component(c, &settings).unwrap_or_else(|e| panic!("{}: {e}", c.name()));
        let dir = tmp.join(c.name());
        std::fs::create_dir_all(&dir).unwrap();
        if let Some(w) = &f.weights {
            w.write(&dir.join("weights.npz")).unwrap();
        }
        f.input.write(&dir.join("input.npz")).unwrap();
        // the golden output is the library's float64 run
        let lib64 = library_run(c, &settings, &f, Precision::F64);
        assert_identical(c.name(), &f.output, &lib64);
        let m = &f.manifest;
        run_manifest_command(&dir, m["command"].as_str().unwrap());
        let cli64 = Npz::read(&dir.join("actual.npz")).unwrap();
        assert_identical(&format!("{} cli f64", c.name()), &lib64, &cli64);
        if let Some(cmd32) = m["command_f32"].as_str() {
            run_manifest_command(&dir, cmd32);
            let cli32 = Npz::read(&dir.join("actual_f32.npz")).unwrap();
            let lib32 = library_run(c, &settings, &f, Precision::F32);
            assert_identical(&format!("{} cli f32", c.name()), &lib32, &cli32);
        } else {
            assert_eq!(c, Component::Pnp, "only PnP has no float32 path");
        }
    }
    std::fs::remove_dir_all(&tmp).ok();
}

#[test]
fn exact_kernel_contracts_reproduce_the_golden_outputs() {
    // PnP and pose synthesis have no GEMM: the committed outputs are bit-exact on every host
    let settings = GoldenSettings::default();
    for (c, name) in [(Component::Pnp, "pnp"), (Component::Poses, "poses")] {
        let f = export_component(c, &settings).unwrap();
        assert_identical(name, &golden(name, "input.npz"), &f.input);
        assert_identical(name, &golden(name, "output.npz"), &f.output);
        assert_eq!(f.manifest["command"], manifest(name)["command"]);
    }
}

#[test]
fn superpoint_and_xfeat_outputs_have_the_contract_names_and_shapes() {
    let settings = GoldenSettings::default();
    for (c, scores, batch, dim) in [
        (Component::Superpoint, "keypoint_scores", true, 256),
        (Component::Xfeat, "scores", false, 64),
    ] {
        let f = export_component(c, &settings).unwrap();
        let o = &f.output;
        assert_eq!(o.arrays.len(), 3, "{}", c.name());
        let k = o.get(scores).unwrap().len();
        assert!(k > 0, "{}", c.name());
        let lead: Vec<usize> = if batch { vec![1] } else { vec![] };
        let with = |s: &[usize]| [lead.clone(), s.to_vec()].concat();
        assert_eq!(o.get("keypoints").unwrap().shape(), with(&[k, 2]));
        assert_eq!(o.get(scores).unwrap().shape(), with(&[k]));
        assert_eq!(o.get("descriptors").unwrap().shape(), with(&[k, dim]));
        // unit descriptors
        let d = o.get("descriptors").unwrap().to_f64_vec();
        for row in d.chunks(dim) {
            let n: f64 = row.iter().map(|x| x * x).sum();
            assert!((n - 1.0).abs() < 1e-9, "{}: |d|^2 = {n}", c.name());
        }
        let o32 = library_run(c, &settings, &f, Precision::F32);
        assert_eq!(
            o32.get("descriptors").unwrap().data().dtype_name(),
            "float32"
        );
    }
}

#[test]
fn feature_contracts_name_bad_inputs() {
    let settings = GoldenSettings::default();
    let f = export_component(Component::Superpoint, &settings).unwrap();
    let w = Weights::from_map("w", f.weights.clone().unwrap().arrays);
    let mut z = Npz::new();
    z.insert("image", NdArray::f64(&[1, 3, 8, 8], vec![0.5; 192]));
    let e =
        superpoint::run_oracle(&w, SuperPointConfig::default(), &z, Precision::F64).unwrap_err();
    assert!(matches!(e, OracleError::Npz(_)), "{e}");
    assert!(e.to_string().contains("image"), "{e}");
    let mut w2 = w.clone();
    w2.tensors.remove("convPb.weight");
    let e = superpoint::run_oracle(&w2, SuperPointConfig::default(), &f.input, Precision::F64)
        .unwrap_err();
    assert!(matches!(e, OracleError::Nn(_)), "{e}");
    assert!(e.to_string().contains("convPb.weight"), "{e}");

    let f = export_component(Component::Xfeat, &settings).unwrap();
    let w = Weights::from_map("w", f.weights.clone().unwrap().arrays);
    let e = xfeat::run_oracle(&w, XFeatConfig::default(), &Npz::new(), Precision::F64)
        .unwrap_err()
        .to_string();
    assert!(e.contains("image_rgb_u8"), "{e}");

    let f = export_component(Component::Lightglue, &settings).unwrap();
    let w = Weights::from_map("w", f.weights.clone().unwrap().arrays);
    let config = LightGlueConfig {
        input_dim: settings.input_dim,
        descriptor_dim: settings.descriptor_dim,
        n_layers: settings.layers,
        num_heads: settings.heads,
        add_scale_ori: false,
        depth_confidence: -1.0,
        width_confidence: -1.0,
        filter_threshold: settings.filter_threshold,
    };
    let mut z = f.input.clone();
    z.insert("image_size", NdArray::f64(&[3], vec![640.0, 480.0, 1.0]));
    let e = lightglue::run_oracle(&w, config.clone(), &z, Precision::F64)
        .unwrap_err()
        .to_string();
    assert!(e.contains("image_size has shape [3]"), "{e}");
    let mut z = f.input.clone();
    z.insert("descriptors0", NdArray::f64(&[1, 2, 5], vec![0.1; 10]));
    let e = lightglue::run_oracle(&w, config.clone(), &z, Precision::F64)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("'descriptors0' has shape [1, 2, 5], expected 1xKx256 or Kx256"),
        "{e}"
    );
    let mut z = f.input.clone();
    z.arrays.remove("keypoints1");
    let e = lightglue::run_oracle(&w, config, &z, Precision::F64).unwrap_err();
    assert!(matches!(e, OracleError::Npz(_)), "{e}");
    assert!(e.to_string().contains("keypoints1"), "{e}");
}

#[test]
fn pnp_contract_solves_reports_and_names_bad_inputs() {
    let camera = pnp::parse_camera("525,320,240").unwrap();
    let (f, _, cx, cy) = camera.linear_params();
    assert_eq!((f, cx, cy), (525.0, 320.0, 240.0));
    for bad in ["1,2", "a,b,c", "525,320,240,1"] {
        let e = pnp::parse_camera(bad).unwrap_err().to_string();
        assert!(e.contains("f,cx,cy") && e.contains(bad), "{e}");
    }
    let options = RansacOptions::default();
    let mut z = golden("pnp", "input.npz");
    // a problem of three correspondences cannot be solved: NaN pose, no inliers, an error in JSON
    z.insert("p3_points2D", NdArray::f64(&[3, 2], vec![1.0; 6]));
    z.insert("p3_points3D", NdArray::f64(&[3, 3], vec![1.0; 9]));
    let problems = pnp::solve_problems(&z, &camera, &options).unwrap();
    assert_eq!(problems.len(), 4);
    let o = pnp::to_npz(&problems);
    assert_eq!(o.arrays.len(), 4 * 5);
    assert!(o
        .get("p3_R")
        .unwrap()
        .to_f64_vec()
        .iter()
        .all(|v| v.is_nan()));
    assert_eq!(o.get("p3_num_inliers").unwrap().to_i64_vec(), Some(vec![0]));
    assert_eq!(o.get("p3_inliers").unwrap().shape(), vec![3]);
    let j = pnp::to_json(&problems);
    assert_eq!(j.as_array().unwrap().len(), 4);
    assert!(j[3]["R"].is_null());
    assert!(j[3]["error"].as_str().unwrap().contains("at least"), "{j}");
    assert_eq!(
        j[0]["num_inliers"].as_i64(),
        o.get("p0_num_inliers").unwrap().to_i64_vec().map(|v| v[0])
    );
    // the found rotations are rotations
    let r = o.get("p0_R").unwrap().to_f64_vec();
    let det = r[0] * (r[4] * r[8] - r[5] * r[7]) - r[1] * (r[3] * r[8] - r[5] * r[6])
        + r[2] * (r[3] * r[7] - r[4] * r[6]);
    assert!((det - 1.0).abs() < 1e-9, "{det}");
    let e = pnp::run_oracle(&Npz::new(), &camera, &options)
        .unwrap_err()
        .to_string();
    assert!(e.contains("no problem p0_points2D"), "{e}");
    z.insert("p3_points3D", NdArray::f64(&[2, 3], vec![1.0; 6]));
    let e = pnp::run_oracle(&z, &camera, &options)
        .unwrap_err()
        .to_string();
    assert_eq!(e, "problem 3: 3 2D points but 2 3D points");
}

#[test]
fn poses_contract_conventions_and_bad_inputs() {
    let z = golden("poses", "input.npz");
    let p = z.get("quaternions").unwrap().shape()[0];
    let paper = PoseConvention::Paper(SynthesisOptions {
        k: 2,
        n: 3,
        ..SynthesisOptions::default()
    });
    let o = poses::run_oracle(&z, &paper, Precision::F64).unwrap();
    let m = o.get("delta").unwrap().len();
    assert_eq!(m, p * 2 * 3);
    assert_eq!(o.get("neighbours").unwrap().shape(), vec![p, 2]);
    assert_eq!(o.get("rotations").unwrap().shape(), vec![m, 3, 3]);
    assert_eq!(o.arrays.len(), 7);
    let d = o.get("delta").unwrap().to_f64_vec();
    assert_eq!(&d[..3], &[0.25, 0.5, 0.75]);
    let o32 = poses::run_oracle(&z, &paper, Precision::F32).unwrap();
    assert_eq!(
        o32.get("quaternions").unwrap().data().dtype_name(),
        "float32"
    );
    let up = PoseConvention::Upstream(UpstreamOptions {
        top_k: 3,
        num_samples: 4,
    });
    let u = poses::run_oracle(&z, &up, Precision::F64).unwrap();
    assert_eq!(u.get("neighbours").unwrap().shape(), vec![p, 3]);
    for name in ["sample", "dropped_i", "dropped_j", "dropped_reason"] {
        assert!(u.arrays.contains_key(name), "{name}");
    }
    // each frame is its own nearest pose in the script's convention
    let nb = u.get("neighbours").unwrap().to_i64_vec().unwrap();
    for i in 0..p {
        assert_eq!(nb[3 * i], i as i64);
    }
    let mut bad = z.clone();
    let mut q = z.get("quaternions").unwrap().to_f64_vec();
    q[5] = f64::NAN;
    bad.insert("quaternions", NdArray::f64(&[p, 4], q.clone()));
    let e = poses::run_oracle(&bad, &paper, Precision::F64)
        .unwrap_err()
        .to_string();
    assert!(e.contains("non-finite value (flat index 5)"), "{e}");
    q[5] = 0.0;
    q[4..8].copy_from_slice(&[0.0; 4]);
    bad.insert("quaternions", NdArray::f64(&[p, 4], q));
    let e = poses::run_oracle(&bad, &paper, Precision::F64)
        .unwrap_err()
        .to_string();
    assert!(e.starts_with("quaternion 1:"), "{e}");
    bad.insert(
        "translations",
        NdArray::f64(&[p + 1, 3], vec![0.0; 3 * p + 3]),
    );
    let e = poses::run_oracle(&bad, &paper, Precision::F64).unwrap_err();
    assert!(matches!(e, OracleError::Npz(_)), "{e}");
    let one = {
        let mut o = Npz::new();
        o.insert(
            "quaternions",
            NdArray::f64(&[1, 4], vec![1.0, 0.0, 0.0, 0.0]),
        );
        o.insert("translations", NdArray::f64(&[1, 3], vec![0.0; 3]));
        o
    };
    let e = poses::run_oracle(&one, &paper, Precision::F64).unwrap_err();
    assert!(matches!(e, OracleError::Geometry(_)), "{e}");
}
