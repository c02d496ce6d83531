//! Shared helpers of the integration tests: where the upstream parity data lives, the seeded
//! weights the committed fixtures were made with, and running the `descsynth` binary.
//!
//! Upstream parity runs on every clone against `fixtures/upstream/<folder>/` (small outputs of the
//! upstream packages, made by `benches/peer/make_upstream_fixtures.py`), and additionally against
//! `$DESCSYNTH_REFERENCE/<folder>/` when that variable is set. Both hold the same file names and
//! array layouts, so a parity test runs one comparison per [`Source`]. A committed fixture that is
//! missing fails the test; only data that cannot ship (real 7-Scenes frames) may skip.
// Each test binary compiles its own copy of this module and uses a part of it.
#![allow(dead_code)]

use descsynth::io::npz::{NdArray, Npz};
use descsynth::io::weights::Weights;
use std::collections::BTreeMap;
use std::fmt;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// One place holding upstream outputs for a component folder.
#[derive(Clone, Debug)]
pub struct Source {
    /// `fixture` or `reference`, for messages.
    pub kind: &'static str,
    /// The component folder (e.g. `.../superpoint_lightglue`).
    pub dir: PathBuf,
}

impl Source {
    /// `self.dir.join(name)`.
    pub fn path(&self, name: &str) -> PathBuf {
        self.dir.join(name)
    }

    /// Whether this is the committed fixture (whose weights are seeded, see [`Source::weights`]).
    pub fn is_fixture(&self) -> bool {
        self.kind == "fixture"
    }

    /// Reads `name` from this source; panics naming the file when it is absent or unreadable.
    pub fn npz(&self, name: &str) -> Npz {
        let p = self.path(name);
        Npz::read(&p).unwrap_or_else(|e| panic!("{self}: cannot read {}: {e}", p.display()))
    }

    /// `config.json` of this source (`Null` when the folder has none).
    pub fn config(&self) -> serde_json::Value {
        let p = self.path("config.json");
        match std::fs::read_to_string(&p) {
            Ok(s) => serde_json::from_str(&s)
                .unwrap_or_else(|e| panic!("{self}: {} is not JSON: {e}", p.display())),
            Err(_) => serde_json::Value::Null,
        }
    }

    /// The weights stored as `file` in this source; for the committed fixture, which ships no
    /// weight files, what its `config.json` names under `seeded_weights.<file>`: the crate's
    /// seeded random weights, rounded to float32 as the fixture script did before running
    /// upstream on them, or (`"component": "shipped"`) released weights in `fixtures/weights/`.
    pub fn weights(&self, file: &str) -> Weights {
        let p = self.path(file);
        if p.exists() {
            return Weights::load(&p).unwrap_or_else(|e| panic!("{self}: {e}"));
        }
        let spec = &self.config()["seeded_weights"][file];
        assert!(
            !spec.is_null(),
            "{self}: neither {} nor seeded_weights.{file} in its config.json",
            p.display()
        );
        if spec["component"] == "shipped" {
            // released weights the crate ships (fixtures/weights/)
            let p = manifest_dir().join(spec["path"].as_str().expect("seeded_weights: path"));
            return Weights::load(&p).unwrap_or_else(|e| panic!("{self}: {e}"));
        }
        Weights::from_map(&format!("{file} (seeded)"), seeded_weights(spec))
    }

    /// [`Source::weights`] as a file the CLI can read: the stored or shipped one, or the seeded
    /// weights written into `tmp`.
    pub fn weights_file(&self, file: &str, tmp: &Path) -> PathBuf {
        let p = self.path(file);
        if p.exists() {
            return p;
        }
        let spec = &self.config()["seeded_weights"][file];
        if spec["component"] == "shipped" {
            return manifest_dir().join(spec["path"].as_str().expect("seeded_weights: path"));
        }
        let w = self.weights(file);
        let mut z = Npz::new();
        for (k, v) in w.tensors {
            z.insert(&k, v);
        }
        let out = tmp.join(file);
        z.write(&out).unwrap();
        out
    }
}

impl fmt::Display for Source {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} {}", self.kind, self.dir.display())
    }
}

/// The seeded weights described by a fixture's `seeded_weights` entry
/// ([`descsynth::oracle::seeded::weights`]: `component` with `seed` and the component's shape
/// parameters, every float tensor rounded to float32).
fn seeded_weights(spec: &serde_json::Value) -> BTreeMap<String, NdArray> {
    descsynth::oracle::seeded::weights(spec).unwrap_or_else(|e| panic!("{e}"))
}

fn manifest_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The committed fixture folder `fixtures/upstream/<folder>`; panics when it is missing.
pub fn fixture(folder: &str) -> Source {
    let dir = manifest_dir().join("fixtures/upstream").join(folder);
    assert!(
        dir.is_dir(),
        "committed fixture {} is missing (re-create it with benches/peer/make_upstream_fixtures.py)",
        dir.display()
    );
    Source {
        kind: "fixture",
        dir,
    }
}

/// `$DESCSYNTH_REFERENCE/<folder>` when the variable is set (panics when it is set but the
/// folder is missing); `None` otherwise.
pub fn reference(folder: &str) -> Option<Source> {
    let root = std::env::var_os("DESCSYNTH_REFERENCE")?;
    let dir = PathBuf::from(root).join(folder);
    assert!(
        dir.is_dir(),
        "DESCSYNTH_REFERENCE is set but {} is missing",
        dir.display()
    );
    Some(Source {
        kind: "reference",
        dir,
    })
}

/// Every source of upstream outputs for `folder`: the committed fixture, then the reference
/// folder when `DESCSYNTH_REFERENCE` is set.
pub fn sources(folder: &str) -> Vec<Source> {
    let mut v = vec![fixture(folder)];
    match reference(folder) {
        Some(r) => v.push(r),
        None => {
            eprintln!("DESCSYNTH_REFERENCE unset: {folder} checked on the committed fixture only")
        }
    }
    v
}

/// The reference folder for data that cannot ship (released checkpoints too large to commit):
/// `None`, with a "skipping" line, when `DESCSYNTH_REFERENCE` is unset.
pub fn reference_only(folder: &str) -> Option<Source> {
    let r = reference(folder);
    if r.is_none() {
        eprintln!("skipping: DESCSYNTH_REFERENCE unset ({folder} cannot ship)");
    }
    r
}

/// `$DESCSYNTH_DATA` (real datasets, whose licence keeps them out of the repository), with a
/// "skipping" line when unset.
pub fn data_root() -> Option<PathBuf> {
    match std::env::var_os("DESCSYNTH_DATA") {
        Some(p) => Some(PathBuf::from(p)),
        None => {
            eprintln!("skipping: DESCSYNTH_DATA unset");
            None
        }
    }
}

/// A fresh, empty temporary folder unique to this process and `tag`.
pub fn tmp_dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("descsynth-{tag}-{}", std::process::id()));
    std::fs::remove_dir_all(&d).ok();
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Writes the generated room (seed 0, no synthesis path: `descsynth scene generate`'s defaults)
/// with `train` training and `test` test frames of `size` to `dir`.
pub fn generate_room(dir: &Path, train: usize, test: usize, size: (usize, usize)) {
    descsynth::scene::generate(
        dir,
        &descsynth::scene::GenerateOptions {
            seed: 0,
            train_frames: train,
            test_frames: test,
            synthesis_frames: 0,
            width: size.0,
            height: size.1,
        },
    )
    .unwrap();
}

/// The `descsynth` binary under test.
pub fn descsynth() -> Command {
    Command::new(env!("CARGO_BIN_EXE_descsynth"))
}

/// Runs `cmd`; panics with its stderr unless it exits 0.
pub fn run_ok(cmd: &mut Command) -> Output {
    let o = cmd.output().expect("cannot start descsynth");
    assert!(
        o.status.success(),
        "{cmd:?} failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    o
}

/// Runs `cmd`; panics unless it exits with a failure (any non-zero code); returns its stderr.
pub fn run_err(cmd: &mut Command) -> String {
    let o = cmd.output().expect("cannot start descsynth");
    assert!(!o.status.success(), "{cmd:?} should fail");
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// `descsynth [--quiet] oracle ARGS --input IN --output OUT`, not yet run: the call shape every
/// oracle contract shares. `quiet` passes the global `--quiet` first.
pub fn oracle<S: AsRef<std::ffi::OsStr>>(
    quiet: bool,
    args: impl IntoIterator<Item = S>,
    input: &Path,
    output: &Path,
) -> Command {
    let mut c = descsynth();
    if quiet {
        c.arg("--quiet");
    }
    c.arg("oracle")
        .args(args)
        .arg("--input")
        .arg(input)
        .arg("--output")
        .arg(output);
    c
}

/// The standard output of `o` as text.
pub fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// Runs `cmd`; panics unless it exits with code 1; returns its stderr.
pub fn run_fails(cmd: &mut Command) -> String {
    let o = cmd.output().expect("cannot start descsynth");
    assert_eq!(
        o.status.code(),
        Some(1),
        "{cmd:?} should fail with exit code 1"
    );
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// max |a - b| / max |b| (the reference README's "relative" on dense maps).
pub fn rel_to_max(a: impl IntoIterator<Item = f64>, b: &[f64]) -> f64 {
    let scale = b.iter().fold(0.0f64, |m, v| m.max(v.abs())).max(1e-300);
    let mut e = 0.0f64;
    let mut n = 0;
    for (x, y) in a.into_iter().zip(b) {
        e = e.max((x - y).abs());
        n += 1;
    }
    assert_eq!(n, b.len(), "length differs");
    e / scale
}

/// Array `name` of `z` as float64 (panics naming it when absent).
pub fn arr(z: &Npz, name: &str) -> ndarray::ArrayD<f64> {
    z.get(name).expect(name).to_ndarray_f64()
}

/// [`rel_to_max`] of a result in either precision against float64 reference values.
pub fn rel_err<T: descsynth::Real>(
    a: impl IntoIterator<Item = T>,
    b: &ndarray::ArrayD<f64>,
) -> f64 {
    let b: Vec<f64> = b.iter().copied().collect();
    rel_to_max(a.into_iter().map(|x| x.to_f64_lossless()), &b)
}

/// Checks each dense map of `got` against the array of the same name in `z`: the same shape and
/// a [`rel_err`] of at most `tol` (printed).
pub fn check_dense<T: descsynth::Real>(
    src: &Source,
    z: &Npz,
    got: &[(&str, &ndarray::Array4<T>)],
    tol: f64,
) {
    for &(name, got) in got {
        let want = arr(z, name);
        assert_eq!(got.shape(), want.shape(), "{src}: {name}");
        let e = rel_err(got.iter().copied(), &want);
        eprintln!("{src}: {} {name}: rel err {e:.3e}", T::NAME);
        assert!(e <= tol, "{src}: {name}: {e:e}");
    }
}

/// How many of the PnP reference problems (`pnp_problems.json`'s `problems`) poselib itself
/// solved within 5 cm and 1 degree, as recorded beside its poses.
pub fn poselib_within_5cm_1deg(problems: &[serde_json::Value]) -> usize {
    problems
        .iter()
        .filter(|m| {
            m["poselib_center_err_m"].as_f64().unwrap() < 0.05
                && m["poselib_rot_err_deg"].as_f64().unwrap() < 1.0
        })
        .count()
}

/// Runs `f` inside a fresh rayon pool of `threads` threads (the determinism tests run the same
/// work under 1 and 2 threads and compare bits).
pub fn with_threads<R: Send>(threads: usize, f: impl FnOnce() -> R + Send) -> R {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("cannot build a rayon pool")
        .install(f)
}

/// The bit patterns of `x` (to compare float results exactly, NaN included).
pub fn bits(x: &[f64]) -> Vec<u64> {
    x.iter().map(|v| v.to_bits()).collect()
}

/// The components with a golden set, by name (folder and `descsynth oracle` subcommand), in the
/// order of `oracle export --component all`.
pub const COMPONENTS: [&str; 8] = descsynth::oracle::export::COMPONENTS;

/// XFeat with the shipped weights, keeping at most `top_k` keypoints.
pub fn shipped_xfeat(top_k: usize) -> descsynth::features::xfeat::XFeat<f32> {
    use descsynth::features::xfeat::{XFeat, XFeatConfig};
    XFeat::<f32>::load(
        Path::new(descsynth::features::XFEAT_WEIGHTS),
        XFeatConfig {
            top_k,
            ..XFeatConfig::default()
        },
    )
    .unwrap()
}

/// The room's view from `pose` (ray-traced, exact depth) and the D2S training image `name` of it:
/// XFeat keypoints labelled from the exact depth, as the pipeline's `labels_real` stage labels
/// real frames.
pub fn room_training_image(
    room: &descsynth::scene::Room,
    camera: &descsynth::geometry::camera::Camera,
    pose: &descsynth::geometry::pose::CamFromWorld<f64>,
    xfeat: &descsynth::features::xfeat::XFeat<f32>,
    name: &str,
) -> (image::RgbImage, descsynth::d2s::TrainingImage) {
    use descsynth::features::Extractor;
    let (rgb, depth) = room.render(camera, pose);
    let depth = descsynth::io::image::DepthMap::new(camera.width, camera.height, depth).unwrap();
    let k = xfeat.extract(&rgb).unwrap();
    let kps: Vec<[f64; 2]> = k
        .keypoints
        .rows()
        .into_iter()
        .map(|r| [r[0] as f64, r[1] as f64])
        .collect();
    let labels = descsynth::pipeline::labels::labels_from_depth(&kps, &depth, camera, pose);
    let (fx, fy, cx, cy) = camera.linear_params();
    let (w, h) = (camera.width as f64, camera.height as f64);
    let img = descsynth::d2s::TrainingImage::from_labels(
        name,
        kps,
        k.descriptors.clone(),
        labels,
        [fx, fy, cx, cy, w, h],
        *pose,
    )
    .unwrap();
    (rgb, img)
}
