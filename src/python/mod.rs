//! Python bindings: the native module `descsynth._native` behind the `python` cargo feature
//! (docs/PYTHON.md). The Python package `descsynth` (`src/python/descsynth/`) wraps it.
//!
//! The bindings only convert arrays: each function takes the arrays of the component's input
//! archive by their npz names, builds the crate's [`Npz`], calls the same contract as
//! `descsynth oracle <component>` (`oracle::<component>::run_oracle`, `d2s::oracle::run_oracle`)
//! with the GIL released, and returns the output archive's arrays by name. So the results are
//! the command's bits for the same inputs.
//!
//! An array crosses the boundary as `(dtype, shape, data)`: a NumPy little-endian dtype string
//! (`"<f8"`, `"<f4"`, `"<i8"`, `"|u1"`, `"|b1"`, ...), the shape, and the C-order bytes (`bytes`
//! inward, `bytearray` outward, so that NumPy can wrap the result without a copy). The Python side
//! (`descsynth/__init__.py`) turns NumPy arrays, torch tensors and anything with `__array__` or
//! `__dlpack__` into that form and back.
//!
//! Errors: a contract's error (bad shape, missing array, non-finite value, bad setting) is a
//! `ValueError` with the command's message (the input archive is named `input`, the weights
//! `weights` when given as a dict); an I/O error (a weight file that cannot be read) is an
//! `OSError`, `FileNotFoundError` when the file does not exist.

use crate::d2s::D2s;
use crate::features::lightglue::LightGlueConfig;
use crate::features::superpoint::SuperPointConfig;
use crate::features::xfeat::XFeatConfig;
use crate::geometry::quaternion::Quat;
use crate::geometry::synthesis::{InterpolationSpace, SynthesisOptions};
use crate::geometry::upstream::UpstreamOptions;
use crate::io::npz::{decode_elements, Data, NdArray, Npz};
use crate::io::weights::{Weights, WeightsError};
use crate::nerf::hashgrid::{HashGridConfig, HashVariant};
use crate::nerf::sh::ShConvention;
use crate::oracle::compare::{compare_npz, Tolerance};
use crate::oracle::golden::{export_component, Component, GoldenSettings};
use crate::oracle::poses::PoseConvention;
use crate::oracle::{self, OracleError, Precision};
use crate::pnp::RansacOptions;
use pyo3::exceptions::{PyFileNotFoundError, PyOSError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyByteArray, PyBytes, PyDict, PyString, PyTuple};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The Python exception of a library error: `FileNotFoundError` / `OSError` when an I/O error
/// is among its causes, `ValueError` otherwise; the message is the error's display, as the
/// command line prints it after `error: `.
fn to_py_err(e: &(dyn std::error::Error + 'static)) -> PyErr {
    let msg = e.to_string();
    let mut cause: Option<&(dyn std::error::Error + 'static)> = Some(e);
    while let Some(c) = cause {
        // the weight loaders keep the I/O error's text only
        if let Some(WeightsError::Read { path, .. }) = c.downcast_ref::<WeightsError>() {
            return if path.exists() {
                PyOSError::new_err(msg)
            } else {
                PyFileNotFoundError::new_err(msg)
            };
        }
        if let Some(io) = c.downcast_ref::<std::io::Error>() {
            return if io.kind() == std::io::ErrorKind::NotFound {
                PyFileNotFoundError::new_err(msg)
            } else {
                PyOSError::new_err(msg)
            };
        }
        cause = c.source();
    }
    PyValueError::new_err(msg)
}

/// The crate's array of a `(dtype, shape, data)` triple; `name` labels the errors.
fn decode(name: &str, dtype: &str, shape: Vec<usize>, b: &[u8]) -> PyResult<NdArray> {
    let size = |n: usize| -> PyResult<()> {
        let count = shape.iter().try_fold(1usize, |a, &s| a.checked_mul(s));
        match count.and_then(|c| c.checked_mul(n)) {
            Some(bytes) if bytes == b.len() => Ok(()),
            _ => Err(PyValueError::new_err(format!(
                "array '{name}': {} bytes do not hold shape {shape:?} of dtype {dtype}",
                b.len()
            ))),
        }
    };
    let data = match dtype {
        "<f8" => size(8).map(|_| Data::F64(decode_elements(b, f64::from_le_bytes)))?,
        "<f4" => size(4).map(|_| Data::F32(decode_elements(b, f32::from_le_bytes)))?,
        "<f2" => size(2).map(|_| Data::F16(decode_elements(b, u16::from_le_bytes)))?,
        "<i8" => size(8).map(|_| Data::I64(decode_elements(b, i64::from_le_bytes)))?,
        "<i4" => size(4).map(|_| Data::I32(decode_elements(b, i32::from_le_bytes)))?,
        "<i2" => size(2).map(|_| Data::I16(decode_elements(b, i16::from_le_bytes)))?,
        "|i1" => size(1).map(|_| Data::I8(b.iter().map(|&x| x as i8).collect()))?,
        "|u1" => size(1).map(|_| Data::U8(b.to_vec()))?,
        "<u2" => size(2).map(|_| Data::U16(decode_elements(b, u16::from_le_bytes)))?,
        "<u4" => size(4).map(|_| Data::U32(decode_elements(b, u32::from_le_bytes)))?,
        "<u8" => size(8).map(|_| Data::U64(decode_elements(b, u64::from_le_bytes)))?,
        "|b1" => size(1).map(|_| Data::Bool(b.iter().map(|&x| x != 0).collect()))?,
        other => {
            return Err(PyValueError::new_err(format!(
            "array '{name}': unsupported dtype {other} (expected a float, integer or bool array)"
        )))
        }
    };
    Ok(NdArray { shape, data })
}

/// The `(dtype, shape, data)` triple of an array, its data a `bytearray`.
fn encode<'py>(py: Python<'py>, a: &NdArray) -> PyResult<Bound<'py, PyTuple>> {
    fn bytes<T, const N: usize>(v: &[T], f: fn(&T) -> [u8; N]) -> Vec<u8> {
        v.iter().flat_map(f).collect()
    }
    let (dtype, b): (&str, Vec<u8>) = match &a.data {
        Data::F64(v) => ("<f8", bytes(v, |x| x.to_le_bytes())),
        Data::F32(v) => ("<f4", bytes(v, |x| x.to_le_bytes())),
        Data::F16(v) => ("<f2", bytes(v, |x| x.to_le_bytes())),
        Data::I64(v) => ("<i8", bytes(v, |x| x.to_le_bytes())),
        Data::I32(v) => ("<i4", bytes(v, |x| x.to_le_bytes())),
        Data::I16(v) => ("<i2", bytes(v, |x| x.to_le_bytes())),
        Data::I8(v) => ("|i1", bytes(v, |x| x.to_le_bytes())),
        Data::U8(v) => ("|u1", v.clone()),
        Data::U16(v) => ("<u2", bytes(v, |x| x.to_le_bytes())),
        Data::U32(v) => ("<u4", bytes(v, |x| x.to_le_bytes())),
        Data::U64(v) => ("<u8", bytes(v, |x| x.to_le_bytes())),
        Data::Bool(v) => ("|b1", v.iter().map(|&x| u8::from(x)).collect()),
    };
    let shape = PyTuple::new(py, a.shape.iter().copied())?;
    PyTuple::new(
        py,
        [
            PyString::new(py, dtype).into_any(),
            shape.into_any(),
            PyByteArray::new(py, &b).into_any(),
        ],
    )
}

/// An archive labelled `label` (the path its errors name) from a dict `name -> (dtype, shape,
/// data)`.
fn npz_of(label: &str, arrays: &Bound<'_, PyDict>) -> PyResult<Npz> {
    let mut z = Npz {
        path: PathBuf::from(label),
        arrays: BTreeMap::new(),
    };
    for (k, v) in arrays.iter() {
        let name: String = k.extract()?;
        let (dtype, shape, data): (String, Vec<usize>, Bound<'_, PyBytes>) = v.extract()?;
        let a = decode(&name, &dtype, shape, data.as_bytes())?;
        z.insert(&name, a);
    }
    Ok(z)
}

/// The dict `name -> (dtype, shape, data)` of an archive.
fn dict_of<'py>(py: Python<'py>, z: &Npz) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    for (name, a) in &z.arrays {
        d.set_item(name, encode(py, a)?)?;
    }
    Ok(d)
}

/// Weights from a path (any format `Weights::load` reads) or a dict of arrays.
fn weights_of(w: &Bound<'_, PyAny>) -> PyResult<Weights> {
    if let Ok(path) = w.extract::<PathBuf>() {
        return Weights::load(&path).map_err(|e| to_py_err(&e));
    }
    let d = w.cast::<PyDict>().map_err(|_| {
        PyValueError::new_err("weights must be a path or a dict of arrays by state-dict name")
    })?;
    Ok(Weights::from_map("weights", npz_of("weights", d)?.arrays))
}

/// The precision named `f64` or `f32`.
fn precision_of(p: &str) -> PyResult<Precision> {
    p.parse::<Precision>().map_err(|e| to_py_err(&e))
}

/// Runs `f` with the GIL released and returns its archive as a dict.
fn run<'py, F>(py: Python<'py>, f: F) -> PyResult<Bound<'py, PyDict>>
where
    F: FnOnce() -> Result<Npz, OracleError> + Send,
{
    let out = py.detach(f).map_err(|e| to_py_err(&e))?;
    dict_of(py, &out)
}

/// The precision, input archive and weights of a network's contract, checked in that order.
fn network_inputs(
    precision: &str,
    arrays: &Bound<'_, PyDict>,
    weights: &Bound<'_, PyAny>,
) -> PyResult<(Precision, Npz, Weights)> {
    Ok((
        precision_of(precision)?,
        npz_of("input", arrays)?,
        weights_of(weights)?,
    ))
}

/// `descsynth oracle superpoint`: keypoints, scores and descriptors of `image` (1x1xHxW).
#[pyfunction]
#[pyo3(signature = (weights, arrays, precision, nms_radius, remove_borders, detection_threshold, max_keypoints))]
#[allow(clippy::too_many_arguments)]
fn superpoint<'py>(
    py: Python<'py>,
    weights: &Bound<'py, PyAny>,
    arrays: &Bound<'py, PyDict>,
    precision: &str,
    nms_radius: usize,
    remove_borders: usize,
    detection_threshold: f64,
    max_keypoints: Option<usize>,
) -> PyResult<Bound<'py, PyDict>> {
    let (precision, input, weights) = network_inputs(precision, arrays, weights)?;
    let config = SuperPointConfig {
        nms_radius,
        remove_borders,
        detection_threshold,
        max_num_keypoints: max_keypoints,
    };
    run(py, || {
        oracle::superpoint::run_oracle(&weights, config, &input, precision)
    })
}

/// `descsynth oracle xfeat`: `detectAndCompute` on `image_rgb_u8` (HxWx3).
#[pyfunction]
#[pyo3(signature = (weights, arrays, precision, top_k, detection_threshold))]
fn xfeat<'py>(
    py: Python<'py>,
    weights: &Bound<'py, PyAny>,
    arrays: &Bound<'py, PyDict>,
    precision: &str,
    top_k: usize,
    detection_threshold: f64,
) -> PyResult<Bound<'py, PyDict>> {
    let (precision, input, weights) = network_inputs(precision, arrays, weights)?;
    let config = XFeatConfig {
        top_k,
        detection_threshold,
    };
    run(py, || {
        oracle::xfeat::run_oracle(&weights, config, &input, precision)
    })
}

/// `descsynth oracle lightglue`: the LightGlue / LighterGlue forward pass.
#[pyfunction]
#[pyo3(signature = (weights, arrays, precision, input_dim, descriptor_dim, layers, heads, filter_threshold, depth_confidence, width_confidence, add_scale_ori))]
#[allow(clippy::too_many_arguments)]
fn lightglue<'py>(
    py: Python<'py>,
    weights: &Bound<'py, PyAny>,
    arrays: &Bound<'py, PyDict>,
    precision: &str,
    input_dim: usize,
    descriptor_dim: usize,
    layers: usize,
    heads: usize,
    filter_threshold: f64,
    depth_confidence: f64,
    width_confidence: f64,
    add_scale_ori: bool,
) -> PyResult<Bound<'py, PyDict>> {
    let (precision, input, weights) = network_inputs(precision, arrays, weights)?;
    let config = LightGlueConfig {
        input_dim,
        descriptor_dim,
        n_layers: layers,
        num_heads: heads,
        add_scale_ori,
        depth_confidence,
        width_confidence,
        filter_threshold,
    };
    run(py, || {
        oracle::lightglue::run_oracle(&weights, config, &input, precision)
    })
}

/// `descsynth oracle d2s`: D2S forward, losses and gradients.
#[pyfunction]
#[pyo3(signature = (weights, arrays, precision, heads))]
fn d2s<'py>(
    py: Python<'py>,
    weights: &Bound<'py, PyAny>,
    arrays: &Bound<'py, PyDict>,
    precision: &str,
    heads: usize,
) -> PyResult<Bound<'py, PyDict>> {
    let (precision, input, weights) = network_inputs(precision, arrays, weights)?;
    run(py, || match precision {
        Precision::F64 => {
            let model = D2s::<f64>::from_weights(&weights, heads)?;
            Ok(crate::d2s::oracle::run_oracle(&model, &input)?)
        }
        Precision::F32 => {
            let model = D2s::<f32>::from_weights(&weights, heads)?;
            Ok(crate::d2s::oracle::run_oracle(&model, &input)?)
        }
    })
}

/// The hash grid of the `hashgrid` and `field` flags.
fn grid_of(
    variant: &str,
    levels: usize,
    min_res: f64,
    max_res: f64,
    log2_table: u32,
    features: usize,
) -> PyResult<HashGridConfig> {
    let variant: HashVariant = variant.parse().map_err(|e| to_py_err(&e))?;
    Ok(HashGridConfig {
        variant,
        levels,
        min_res,
        max_res,
        log2_table,
        features,
    })
}

/// `descsynth oracle hashgrid`: the hash encoding, forward and backward.
#[pyfunction]
#[pyo3(signature = (arrays, precision, variant, levels, min_res, max_res, log2_table, features))]
#[allow(clippy::too_many_arguments)]
fn hashgrid<'py>(
    py: Python<'py>,
    arrays: &Bound<'py, PyDict>,
    precision: &str,
    variant: &str,
    levels: usize,
    min_res: f64,
    max_res: f64,
    log2_table: u32,
    features: usize,
) -> PyResult<Bound<'py, PyDict>> {
    let precision = precision_of(precision)?;
    let config = grid_of(variant, levels, min_res, max_res, log2_table, features)?;
    let input = npz_of("input", arrays)?;
    run(py, || {
        oracle::hashgrid::run_oracle(config, &input, precision)
    })
}

/// `descsynth oracle field`: the NeRF's radiance field with its appearance embedding, forward
/// and backward.
#[pyfunction]
#[pyo3(signature = (arrays, precision, variant, levels, min_res, max_res, log2_table, features, sh))]
#[allow(clippy::too_many_arguments)]
fn field<'py>(
    py: Python<'py>,
    arrays: &Bound<'py, PyDict>,
    precision: &str,
    variant: &str,
    levels: usize,
    min_res: f64,
    max_res: f64,
    log2_table: u32,
    features: usize,
    sh: &str,
) -> PyResult<Bound<'py, PyDict>> {
    let precision = precision_of(precision)?;
    let grid = grid_of(variant, levels, min_res, max_res, log2_table, features)?;
    let sh: ShConvention = sh.parse().map_err(|e| to_py_err(&e))?;
    let input = npz_of("input", arrays)?;
    run(py, || {
        oracle::field::run_oracle(grid, sh, &input, precision)
    })
}

/// An npz-in, npz-out contract without settings (`render`, `camera-opt`) on `arrays`.
fn run_contract<'py>(
    py: Python<'py>,
    arrays: &Bound<'py, PyDict>,
    precision: &str,
    contract: fn(&Npz, Precision) -> Result<Npz, OracleError>,
) -> PyResult<Bound<'py, PyDict>> {
    let precision = precision_of(precision)?;
    let input = npz_of("input", arrays)?;
    run(py, || contract(&input, precision))
}

/// The Python function `name(arrays, precision)` of a contract without settings.
macro_rules! settingless_contract {
    ($(#[$doc:meta])* $name:ident => $contract:path) => {
        $(#[$doc])*
        #[pyfunction]
        fn $name<'py>(
            py: Python<'py>,
            arrays: &Bound<'py, PyDict>,
            precision: &str,
        ) -> PyResult<Bound<'py, PyDict>> {
            run_contract(py, arrays, precision, $contract)
        }
    };
}

settingless_contract!(
    /// `descsynth oracle render`: volume rendering, forward and backward.
    render => oracle::render::run_oracle
);
settingless_contract!(
    /// `descsynth oracle camera-opt`: nerfacto's SO3xR3 camera optimizer on rays, forward and
    /// backward.
    camera_opt => oracle::camera_opt::run_oracle
);

/// `descsynth oracle poses`: pose synthesis, the paper's or the published script's convention.
#[pyfunction]
#[pyo3(signature = (arrays, precision, k, n, dedup, space, convention))]
#[allow(clippy::too_many_arguments)]
fn poses<'py>(
    py: Python<'py>,
    arrays: &Bound<'py, PyDict>,
    precision: &str,
    k: usize,
    n: usize,
    dedup: bool,
    space: &str,
    convention: &str,
) -> PyResult<Bound<'py, PyDict>> {
    let precision = precision_of(precision)?;
    let space = match space {
        "extrinsic" => InterpolationSpace::Extrinsic,
        "center" => InterpolationSpace::Center,
        other => {
            return Err(PyValueError::new_err(format!(
                "space must be 'extrinsic' or 'center', got '{other}'"
            )))
        }
    };
    let convention = match convention {
        "paper" => PoseConvention::Paper(SynthesisOptions { k, n, space, dedup }),
        "upstream" => {
            if dedup || space != InterpolationSpace::Extrinsic {
                return Err(PyValueError::new_err(
                    "--dedup and --space center apply to --convention paper only (the script has neither)",
                ));
            }
            PoseConvention::Upstream(UpstreamOptions {
                top_k: k,
                num_samples: n,
            })
        }
        other => {
            return Err(PyValueError::new_err(format!(
                "convention must be 'paper' or 'upstream', got '{other}'"
            )))
        }
    };
    let input = npz_of("input", arrays)?;
    run(py, || {
        oracle::poses::run_oracle(&input, &convention, precision)
    })
}

/// `descsynth oracle pnp` with an `.npz` output: PnP-RANSAC on problems `p{i}_points2D` /
/// `p{i}_points3D`.
#[pyfunction]
#[pyo3(signature = (arrays, camera, threshold, seed))]
fn pnp<'py>(
    py: Python<'py>,
    arrays: &Bound<'py, PyDict>,
    camera: &str,
    threshold: f64,
    seed: u64,
) -> PyResult<Bound<'py, PyDict>> {
    let camera = oracle::pnp::parse_camera(camera).map_err(|e| to_py_err(&e))?;
    let input = npz_of("input", arrays)?;
    let options = RansacOptions {
        max_reproj_error: threshold,
        seed,
        ..RansacOptions::default()
    };
    run(py, || oracle::pnp::run_oracle(&input, &camera, &options))
}

/// Every tensor of a weight file (`.npz`, `.safetensors`, PyTorch `.pt` / `.pth` zip
/// checkpoints; no torch needed) by name.
#[pyfunction]
fn load_weights<'py>(py: Python<'py>, path: PathBuf) -> PyResult<Bound<'py, PyDict>> {
    let w = py
        .detach(|| Weights::load(&path))
        .map_err(|e| to_py_err(&e))?;
    let z = Npz {
        path,
        arrays: w.tensors,
    };
    dict_of(py, &z)
}

/// The seeded weights of an upstream fixture's `seeded_weights` entry, given as JSON
/// (`oracle::seeded::weights`).
#[pyfunction]
fn seeded_weights<'py>(py: Python<'py>, spec: &str) -> PyResult<Bound<'py, PyDict>> {
    let spec: serde_json::Value = serde_json::from_str(spec)
        .map_err(|e| PyValueError::new_err(format!("seeded_weights: not JSON: {e}")))?;
    let z = Npz {
        path: PathBuf::from("seeded_weights"),
        arrays: py
            .detach(|| oracle::seeded::weights(&spec))
            .map_err(|e| to_py_err(&e))?,
    };
    dict_of(py, &z)
}

/// Every array of an `.npz` file by name, read by the crate's reader.
#[pyfunction]
fn read_npz<'py>(py: Python<'py>, path: PathBuf) -> PyResult<Bound<'py, PyDict>> {
    let z = py
        .detach(|| Npz::read(Path::new(&path)))
        .map_err(|e| to_py_err(&e))?;
    dict_of(py, &z)
}

/// `(rtol, atol)` of a tolerance.
type RtolAtol = (f64, f64);

/// A golden set as Python objects: weights (or None), input, output, manifest as JSON.
type GoldenTuple<'py> = (
    Option<Bound<'py, PyDict>>,
    Bound<'py, PyDict>,
    Bound<'py, PyDict>,
    String,
);

/// The float64 and float32 tolerances `((rtol, atol), (rtol, atol) or None)` of a component
/// (docs/ORACLE.md; `oracle::export::tolerances`).
#[pyfunction]
fn tolerances(component: &str) -> PyResult<(RtolAtol, Option<RtolAtol>)> {
    let known = Component::ALL
        .map(|c| c.name())
        .into_iter()
        .chain(oracle::export::UNEXPORTED_TOLERANCES)
        .collect::<Vec<_>>();
    if !known.contains(&component) {
        return Err(PyValueError::new_err(format!(
            "unknown component '{component}' (one of {})",
            known.join(", ")
        )));
    }
    let (f64_tol, f32_tol) = oracle::export::tolerances(component);
    Ok((
        (f64_tol.rtol, f64_tol.atol),
        f32_tol.map(|t| (t.rtol, t.atol)),
    ))
}

/// `oracle compare` of two sets of arrays: `(passed, table, json)`, the table as the command
/// prints it (ending in the `compare: PASS|FAIL` line), the report as JSON.
#[pyfunction]
fn compare(
    py: Python<'_>,
    expected: &Bound<'_, PyDict>,
    actual: &Bound<'_, PyDict>,
    rtol: f64,
    atol: f64,
) -> PyResult<(bool, String, String)> {
    if !(rtol >= 0.0 && atol >= 0.0) {
        return Err(PyValueError::new_err(
            "--rtol and --atol must be non-negative numbers",
        ));
    }
    let e = npz_of("expected", expected)?;
    let a = npz_of("actual", actual)?;
    let report = py.detach(|| compare_npz(&e, &a, Tolerance { rtol, atol }));
    let json =
        serde_json::to_string_pretty(&report).map_err(|e| PyValueError::new_err(e.to_string()))?;
    Ok((report.passed(), report.table(), json))
}

/// `descsynth oracle export --component C --seed S` at the default flags, in memory:
/// `(weights or None, input, output, manifest as JSON)`.
#[pyfunction]
#[pyo3(signature = (component, seed=0))]
fn export<'py>(py: Python<'py>, component: &str, seed: u64) -> PyResult<GoldenTuple<'py>> {
    let c = Component::ALL
        .into_iter()
        .find(|c| c.name() == component)
        .ok_or_else(|| {
            PyValueError::new_err(format!(
                "unknown component '{component}' (one of {})",
                Component::ALL.map(|c| c.name()).join(", ")
            ))
        })?;
    let settings = GoldenSettings {
        seed,
        ..GoldenSettings::default()
    };
    let files = py
        .detach(|| export_component(c, &settings))
        .map_err(|e| to_py_err(&e))?;
    let weights = match &files.weights {
        Some(w) => Some(dict_of(py, w)?),
        None => None,
    };
    let manifest = serde_json::to_string_pretty(&files.manifest)
        .map_err(|e| PyValueError::new_err(e.to_string()))?;
    Ok((
        weights,
        dict_of(py, &files.input)?,
        dict_of(py, &files.output)?,
        manifest,
    ))
}

/// The float64 values of an `Nx<cols>` array given as `(dtype, shape, data)`.
fn rows_of(name: &str, a: &Bound<'_, PyAny>, cols: &[usize]) -> PyResult<(Vec<f64>, usize)> {
    let (dtype, shape, data): (String, Vec<usize>, Bound<'_, PyBytes>) = a.extract()?;
    let arr = decode(name, &dtype, shape.clone(), data.as_bytes())?;
    if !arr.is_float() || shape.len() != cols.len() + 1 || shape[1..] != *cols {
        let want = cols
            .iter()
            .map(|c| c.to_string())
            .collect::<Vec<_>>()
            .join("x");
        return Err(PyValueError::new_err(format!(
            "{name} must be a float array of shape Nx{want}, got {shape:?} of {dtype}"
        )));
    }
    let v = arr.to_f64_vec();
    if let Some(i) = v.iter().position(|x| !x.is_finite()) {
        return Err(PyValueError::new_err(format!(
            "{name} has a non-finite value at flat index {i}"
        )));
    }
    Ok((v, shape[0]))
}

/// The unit quaternion of row `i` of an `Nx4` array (w, x, y, z).
fn unit_quat(name: &str, v: &[f64], i: usize) -> PyResult<Quat<f64>> {
    let c = &v[4 * i..4 * i + 4];
    Quat::new(c[0], c[1], c[2], c[3])
        .normalized()
        .map_err(|e| PyValueError::new_err(format!("{name}[{i}]: {e}")))
}

/// An `f64` array of `shape` as `(dtype, shape, data)`.
fn f64_triple<'py>(py: Python<'py>, shape: &[usize], v: Vec<f64>) -> PyResult<Bound<'py, PyTuple>> {
    encode(py, &NdArray::f64(shape, v))
}

/// Rotation matrices (Nx3x3) of quaternions (Nx4, w x y z, normalised first), Hamilton
/// convention (`geometry::quaternion::Quat::to_rotation_matrix`).
#[pyfunction]
fn quat_to_rotation<'py>(
    py: Python<'py>,
    quaternions: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyTuple>> {
    let (q, n) = rows_of("quaternions", quaternions, &[4])?;
    let mut out = Vec::with_capacity(9 * n);
    for i in 0..n {
        let r = unit_quat("quaternions", &q, i)?.to_rotation_matrix();
        out.extend((0..9).map(|k| r[(k / 3, k % 3)]));
    }
    f64_triple(py, &[n, 3, 3], out)
}

/// Unit quaternions (Nx4, w x y z, w >= 0) of rotation matrices (Nx3x3), Shepperd's method
/// (`geometry::quaternion::Quat::from_rotation_matrix`).
#[pyfunction]
fn rotation_to_quat<'py>(
    py: Python<'py>,
    rotations: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyTuple>> {
    let (r, n) = rows_of("rotations", rotations, &[3, 3])?;
    let mut out = Vec::with_capacity(4 * n);
    for i in 0..n {
        let m = nalgebra::Matrix3::from_row_slice(&r[9 * i..9 * i + 9]);
        out.extend(Quat::from_rotation_matrix(&m).to_array());
    }
    f64_triple(py, &[n, 4], out)
}

/// Slerp on the shortest arc from `q0` (delta 0) to `q1` (delta 1), row by row (Nx4 each,
/// normalised first; `delta` N values; `geometry::slerp::slerp`).
#[pyfunction]
fn slerp<'py>(
    py: Python<'py>,
    q0: &Bound<'py, PyAny>,
    q1: &Bound<'py, PyAny>,
    delta: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyTuple>> {
    let (a, n) = rows_of("q0", q0, &[4])?;
    let (b, m) = rows_of("q1", q1, &[4])?;
    let (d, k) = rows_of("delta", delta, &[])?;
    if m != n || k != n {
        return Err(PyValueError::new_err(format!(
            "q0, q1 and delta must have the same length, got {n}, {m} and {k}"
        )));
    }
    let mut out = Vec::with_capacity(4 * n);
    for (i, &delta) in d.iter().enumerate() {
        let q0 = unit_quat("q0", &a, i)?;
        let q1 = unit_quat("q1", &b, i)?;
        out.extend(crate::geometry::slerp::slerp(&q0, &q1, delta).to_array());
    }
    f64_triple(py, &[n, 4], out)
}

/// The native module `descsynth._native`.
#[pymodule]
#[pyo3(name = "_native")]
fn native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add_function(wrap_pyfunction!(superpoint, m)?)?;
    m.add_function(wrap_pyfunction!(xfeat, m)?)?;
    m.add_function(wrap_pyfunction!(lightglue, m)?)?;
    m.add_function(wrap_pyfunction!(d2s, m)?)?;
    m.add_function(wrap_pyfunction!(hashgrid, m)?)?;
    m.add_function(wrap_pyfunction!(render, m)?)?;
    m.add_function(wrap_pyfunction!(camera_opt, m)?)?;
    m.add_function(wrap_pyfunction!(field, m)?)?;
    m.add_function(wrap_pyfunction!(poses, m)?)?;
    m.add_function(wrap_pyfunction!(pnp, m)?)?;
    m.add_function(wrap_pyfunction!(load_weights, m)?)?;
    m.add_function(wrap_pyfunction!(read_npz, m)?)?;
    m.add_function(wrap_pyfunction!(seeded_weights, m)?)?;
    m.add_function(wrap_pyfunction!(tolerances, m)?)?;
    m.add_function(wrap_pyfunction!(compare, m)?)?;
    m.add_function(wrap_pyfunction!(export, m)?)?;
    m.add_function(wrap_pyfunction!(quat_to_rotation, m)?)?;
    m.add_function(wrap_pyfunction!(rotation_to_quat, m)?)?;
    m.add_function(wrap_pyfunction!(slerp, m)?)?;
    Ok(())
}
