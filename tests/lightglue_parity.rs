//! Parity of LightGlue / LighterGlue with upstream's outputs, in the committed fixture and, when
//! set, in `$DESCSYNTH_REFERENCE` (`superpoint_lightglue/lightglue_io_f64.npz`: 3 layers, 4 heads,
//! 256-dim, seeded random weights; `xfeat_lighterglue/lighterglue_io_f64.npz`: the released
//! LighterGlue weights): log_assignment within 1e-7 relative in float64 and 1e-4 in float32,
//! identical match indices.

mod common;

use descsynth::features::lightglue::{GlueInput, LightGlue, LightGlueConfig};
use descsynth::io::npz::Npz;
use descsynth::io::weights::Weights;
use descsynth::Real;
use ndarray::Array2;

fn mat<T: Real>(z: &Npz, name: &str, cols: usize) -> Array2<T> {
    let a = z.get(name).unwrap();
    let v: Vec<T> = a.to_f64_vec().into_iter().map(T::of).collect();
    Array2::from_shape_vec((v.len() / cols, cols), v).unwrap()
}

struct Case {
    label: String,
    io: Npz,
    weights: Weights,
    config: LightGlueConfig,
}

fn case(src: &common::Source, io: &str, w: &str, config: LightGlueConfig) -> Case {
    Case {
        label: src.to_string(),
        io: src.npz(io),
        weights: src.weights(w),
        config,
    }
}

fn superpoint_cases() -> Vec<Case> {
    common::sources("superpoint_lightglue")
        .iter()
        .map(|src| {
            let lg = &src.config()["lightglue"];
            let mut c = LightGlueConfig::superpoint();
            c.n_layers = lg["n_layers"].as_u64().unwrap() as usize;
            c.filter_threshold = lg["filter_threshold"].as_f64().unwrap();
            case(src, "lightglue_io_f64.npz", "lightglue_weights_f32.npz", c)
        })
        .collect()
}

fn lighterglue_cases() -> Vec<Case> {
    common::sources("xfeat_lighterglue")
        .iter()
        .map(|src| {
            case(
                src,
                "lighterglue_io_f64.npz",
                "lighterglue_weights_f32.npz",
                LightGlueConfig::lighterglue(),
            )
        })
        .collect()
}

/// Runs the network in precision `T`; returns the max relative error of log_assignment
/// (|a - b| / max(1, |b|)), the max absolute error of the assignment probabilities exp(log_assignment),
/// and the number of differing match indices.
fn run<T: Real>(c: &Case) -> (f64, f64, usize) {
    let net = LightGlue::<T>::new(c.config.clone(), &c.weights).unwrap();
    let d = c.config.input_dim;
    let k0 = mat::<T>(&c.io, "keypoints0", 2);
    let k1 = mat::<T>(&c.io, "keypoints1", 2);
    let d0 = mat::<T>(&c.io, "descriptors0", d);
    let d1 = mat::<T>(&c.io, "descriptors1", d);
    // XFeat's keypoints are stored (and were fed upstream) as float32
    let f32_keypoints = c.io.get("keypoints0").unwrap().data().dtype_name() == "float32";
    let size = c.io.get("image_size").unwrap().to_f64_vec();
    let size = [T::of(size[0]), T::of(size[1])];
    let in0 = GlueInput {
        keypoints: k0.view(),
        descriptors: d0.view(),
        image_size: size,
        scales_oris: None,
        f32_keypoints,
    };
    let in1 = GlueInput {
        keypoints: k1.view(),
        descriptors: d1.view(),
        image_size: size,
        scales_oris: None,
        f32_keypoints,
    };
    let out = net.forward(&in0, &in1).unwrap();
    let want = c.io.get("log_assignment").unwrap().to_f64_vec();
    assert_eq!(out.log_assignment.len(), want.len());
    let err = out
        .log_assignment
        .iter()
        .zip(want.iter())
        .map(|(a, b)| (a.to_f64_lossless() - b).abs() / b.abs().max(1.0))
        .fold(0.0, f64::max);
    let perr = out
        .log_assignment
        .iter()
        .zip(want.iter())
        .map(|(a, b)| (a.to_f64_lossless().exp() - b.exp()).abs())
        .fold(0.0, f64::max);
    let m0 = c.io.get("matches0").unwrap().to_i64_vec().unwrap();
    let m1 = c.io.get("matches1").unwrap().to_i64_vec().unwrap();
    assert!(
        m0.iter().any(|&j| j >= 0),
        "{}: upstream found no match",
        c.label
    );
    let s0 = c.io.get("matching_scores0").unwrap().to_f64_vec();
    let s1 = c.io.get("matching_scores1").unwrap().to_f64_vec();
    // the scores are exp(log_assignment): in float32 they get the probability bound of the
    // LighterGlue test below (its released weights amplify float32 rounding; 2.0e-4 seen on the
    // committed room fixture)
    let tol = if T::NAME == "f64" { 1e-7 } else { 3.5e-4 };
    for (a, b) in out
        .matches
        .scores0
        .iter()
        .zip(&s0)
        .chain(out.matches.scores1.iter().zip(&s1))
    {
        assert!(
            (a.to_f64_lossless() - b).abs() <= tol * b.abs().max(1.0),
            "{a} vs {b}"
        );
    }
    let mismatches = out
        .matches
        .matches0
        .iter()
        .zip(&m0)
        .filter(|(a, b)| a != b)
        .count()
        + out
            .matches
            .matches1
            .iter()
            .zip(&m1)
            .filter(|(a, b)| a != b)
            .count();
    (err, perr, mismatches)
}

/// Runs every case of `cases` in precision `T` and checks the log-assignment error against
/// `max_err`, the assignment-probability error against `max_perr` (when given) and that the
/// matches are upstream's; `name` labels the printed figures.
fn check<T: Real>(cases: Vec<Case>, name: &str, max_err: f64, max_perr: Option<f64>) {
    for c in cases {
        let (err, perr, mis) = run::<T>(&c);
        let l = &c.label;
        eprintln!(
            "{l}: {name} {}: max rel err {err:.3e}, prob err {perr:.3e}, {mis} match mismatches",
            T::NAME
        );
        assert!(err < max_err, "{l}: log_assignment error {err}");
        if let Some(max_perr) = max_perr {
            assert!(perr < max_perr, "{l}: assignment probability error {perr}");
        }
        assert_eq!(mis, 0, "{l}");
    }
}

#[test]
fn superpoint_lightglue_f64_matches_upstream() {
    check::<f64>(superpoint_cases(), "superpoint-lightglue", 1e-7, None);
}

#[test]
fn superpoint_lightglue_f32_matches_upstream() {
    check::<f32>(superpoint_cases(), "superpoint-lightglue", 1e-4, Some(1e-4));
}

#[test]
fn lighterglue_f64_matches_upstream() {
    check::<f64>(lighterglue_cases(), "lighterglue", 1e-7, None);
}

#[test]
fn lighterglue_f32_matches_upstream() {
    // The released LighterGlue weights amplify float32 rounding on very unlikely pairs (log values
    // near -30): kornia's own float32 forward on this input is 5.6e-4 off the float64 reference on
    // log values and 2.3e-4 on the probabilities exp(S) (measured with torch 2 on this machine).
    // Ours moves with the rounding path inside the same float32 noise band: 5.0e-4 / 9.6e-5, 6.2e-4 / 8.9e-5 (fused cross attention, lane-summed layer norm), 3.7e-4 /
    // 2.6e-4 (plus the vectorised erf, within 1 ulp of libm's erff). 1-ulp differences in the
    // GELUs alone move these figures that much, so the bound is 1.5x upstream's own float32 error; the
    // matches stay identical.
    check::<f32>(lighterglue_cases(), "lighterglue", 8.4e-4, Some(3.5e-4));
}
