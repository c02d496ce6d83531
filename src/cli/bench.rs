//! `descsynth bench`: times the components at the sizes the issues benchmark them at, on this
//! machine, in float32, without criterion (one warm-up run, then the median of `--repeats`).
//!
//! The criterion benchmarks in `benches/` are the measurements docs/PERFORMANCE.md quotes (with
//! their PyTorch peers in `benches/peer/`); this command is the quick check a user runs to see what
//! a machine gives before starting a long pipeline run. Inputs are seeded: the same command times
//! the same work on every run.

use anyhow::Context;
use descsynth::d2s::train::{train_step, TrainState};
use descsynth::d2s::{D2s, D2sConfig, Preset};
use descsynth::features::lightglue::{LightGlue, LightGlueConfig};
use descsynth::features::superpoint::{SuperPoint, SuperPointConfig};
use descsynth::features::xfeat::{XFeat, XFeatConfig};
use descsynth::features::{XFEAT_LIGHTERGLUE_WEIGHTS, XFEAT_WEIGHTS};
use descsynth::geometry::camera::Camera;
use descsynth::io::weights::Weights;
use descsynth::isa::Isa;
use descsynth::nerf::hashgrid::HashVariant;
use descsynth::nn::dense::linear::linear;
use descsynth::nn::optim::Adam;
use descsynth::oracle::export::{self, GlueShape, PinholeSpec};
use descsynth::pnp::{estimate_absolute_pose, RansacOptions};
use descsynth::util::rng::Rng;
use descsynth::util::workloads::{d2s_image, glue_input, glue_side, test_image, HashGridWorkload};
use nalgebra::{Vector2, Vector3};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// What `descsynth bench` can time.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Component {
    /// SuperPoint on a 640x480 image (seeded random weights unless `--superpoint-weights`).
    Superpoint,
    /// XFeat on a 640x480 image (shipped weights).
    Xfeat,
    /// LightGlue, 9 layers, 4 heads, 256 wide, seeded random weights, K x K keypoints.
    Lightglue,
    /// LighterGlue (shipped weights), K x K keypoints.
    Lighterglue,
    /// D2S forward on K keypoints, D = 256, 5 layers.
    D2sForward,
    /// D2S training step (forward, backward, Adam) on K keypoints, D = 256, 5 layers.
    D2sStep,
    /// Hash encoding forward + backward (tcnn, 16 levels, T = 2^19, F = 2, 2^16 points).
    Hashgrid,
    /// PnP-RANSAC on 2048 correspondences with 50 % outliers and 1 px noise.
    Pnp,
    /// GEMM-bound layers (`linear`, x W^T + b) at the shapes LightGlue, D2S and the NeRF run, in
    /// GFLOP/s and as a share of the measured f32 FMA peak of the cores used.
    Gemm,
}

/// Arguments of `descsynth bench`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Components to time (repeatable; default: all).
    #[arg(long = "component", value_enum)]
    pub components: Vec<Component>,
    /// Timed runs per component after one warm-up run; the median is reported.
    #[arg(long, default_value_t = 3)]
    pub repeats: usize,
    /// Keypoints per image for LightGlue, LighterGlue and D2S.
    #[arg(long, default_value_t = 2048)]
    pub keypoints: usize,
    /// SuperPoint weights to time instead of seeded random ones (the time does not depend on
    /// the values; this checks that a given file loads).
    #[arg(long)]
    pub superpoint_weights: Option<PathBuf>,
    /// Instruction set of the float kernels (scalar, avx2, avx512; default: `DESCSYNTH_ISA`, else
    /// the widest this CPU has). One the CPU lacks is an error.
    #[arg(long)]
    pub isa: Option<Isa>,
    /// Also write the figures as JSON to this file.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

/// One timed component.
#[derive(Debug, serde::Serialize)]
pub struct Timing {
    pub component: Component,
    pub workload: String,
    /// Seconds of each timed run, in order.
    pub seconds: Vec<f64>,
    pub median_seconds: f64,
    /// Rate of the median run (GEMM-bound layers only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub gflops: Option<f64>,
    /// `gflops` over the measured peak of the cores used (GEMM-bound layers only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub peak_share: Option<f64>,
}

/// The machine-readable report (`--json`).
#[derive(Debug, serde::Serialize)]
struct Report {
    threads: usize,
    isa: &'static str,
    cpu: String,
    precision: &'static str,
    repeats: usize,
    /// Measured f32 FMA peak of one core with this ISA's vectors, GFLOP/s (`None` for scalar, or
    /// when the GEMM layers are not timed).
    fma_peak_gflops_per_core: Option<f64>,
    timings: Vec<Timing>,
}

const ALL: [Component; 9] = [
    Component::Superpoint,
    Component::Xfeat,
    Component::Lightglue,
    Component::Lighterglue,
    Component::D2sForward,
    Component::D2sStep,
    Component::Hashgrid,
    Component::Pnp,
    Component::Gemm,
];

/// The GEMM-bound layers `bench` times: (rows, in, out, what runs it).
const GEMM_LAYERS: [(usize, usize, usize, &str); 5] = [
    (2048, 256, 256, "attention projection (LightGlue, D2S)"),
    (2048, 256, 768, "LightGlue q, k, v together"),
    (2048, 512, 512, "FFN first layer (LightGlue, D2S)"),
    (2048, 512, 256, "FFN second layer (LightGlue, D2S)"),
    (4096, 64, 64, "NeRF MLP hidden layer"),
];

/// Runs `descsynth bench`.
pub fn run(args: Args) -> anyhow::Result<()> {
    if args.repeats == 0 {
        anyhow::bail!("--repeats must be at least 1");
    }
    if args.keypoints == 0 {
        anyhow::bail!("--keypoints must be at least 1");
    }
    let components = if args.components.is_empty() {
        ALL.to_vec()
    } else {
        args.components.clone()
    };
    if let Some(isa) = args.isa {
        descsynth::isa::force(isa)?;
    }
    let isa = descsynth::isa::configured()?;
    let cpu = descsynth::isa::cpu_model().unwrap_or_else(|| "unknown CPU".to_string());
    let threads = rayon::current_num_threads();
    println!(
        "descsynth bench: float32, {threads} threads, median of {} runs after one warm-up",
        args.repeats
    );
    println!("cpu: {cpu}; kernels: {isa} (GEMM: faer's own choice for this CPU)");
    println!("{:<14} {:<52} {:>12}", "component", "workload", "median");
    // measured only for the GEMM layers (the FMA burst is not run ahead of other components)
    let peak = if components.contains(&Component::Gemm) {
        let p = descsynth::util::peak::fma_peak_flops(isa, 20_000_000, 5).map(|f| f * 1e-9);
        match p {
            Some(p) => println!(
                "f32 peak: {p:.1} GFLOP/s per core, measured ({} independent {isa} FMA chains)",
                descsynth::util::peak::CHAINS
            ),
            None => println!("f32 peak: not measured for the {isa} kernels"),
        }
        p
    } else {
        None
    };
    let mut timings = Vec::new();
    for c in components {
        let ts = time_component(c, &args, peak.map(|p| p * threads as f64))
            .with_context(|| format!("benchmark {c:?}"))?;
        let name = clap::ValueEnum::to_possible_value(&c)
            .map(|v| v.get_name().to_string())
            .unwrap_or_default();
        for t in ts {
            println!(
                "{:<14} {:<52} {:>12}",
                name,
                t.workload,
                seconds_text(t.median_seconds)
            );
            timings.push(t);
        }
    }
    if let Some(path) = &args.json {
        let rep = Report {
            threads,
            isa: isa.name(),
            cpu,
            precision: "f32",
            repeats: args.repeats,
            fma_peak_gflops_per_core: peak,
            timings,
        };
        let bytes = serde_json::to_vec_pretty(&rep)?;
        descsynth::util::atomic::write_atomic(path, &bytes)
            .with_context(|| format!("writing {}", path.display()))?;
        println!("wrote {}", path.display());
    }
    Ok(())
}

/// A duration for the table: seconds, or milliseconds below a tenth of a second.
fn seconds_text(s: f64) -> String {
    if s < 0.1 {
        format!("{:.3} ms", s * 1e3)
    } else {
        format!("{s:.3} s")
    }
}

/// One warm-up call of `f`, then `repeats` timed calls.
fn measure(repeats: usize, mut f: impl FnMut() -> anyhow::Result<()>) -> anyhow::Result<Vec<f64>> {
    f()?;
    let mut s = Vec::with_capacity(repeats);
    for _ in 0..repeats {
        let t0 = Instant::now();
        f()?;
        s.push(t0.elapsed().as_secs_f64());
    }
    Ok(s)
}

fn time_glue(net: &LightGlue<f32>, k: usize, d: usize, repeats: usize) -> anyhow::Result<Vec<f64>> {
    let mut rng = Rng::new(0);
    let (k0, d0) = glue_side(&mut rng, k, d);
    let (k1, d1) = glue_side(&mut rng, k, d);
    let (in0, in1) = (glue_input(&k0, &d0), glue_input(&k1, &d1));
    measure(repeats, || {
        std::hint::black_box(net.forward(&in0, &in1)?);
        Ok(())
    })
}

/// Times each of [`GEMM_LAYERS`] as `nn::dense::linear` runs it (seeded inputs, one faer product
/// on the rayon pool, bias added) and states its rate against `peak` (GFLOP/s of the cores used).
fn time_gemm_layers(repeats: usize, peak: Option<f64>) -> anyhow::Result<Vec<Timing>> {
    let mut rng = Rng::new(0);
    let mut out = Vec::new();
    for (n, k, m, what) in GEMM_LAYERS {
        let mut fill =
            |len: usize| -> Vec<f32> { (0..len).map(|_| rng.uniform() as f32 - 0.5).collect() };
        let x = ndarray::Array2::from_shape_vec((n, k), fill(n * k))?;
        let w = ndarray::Array2::from_shape_vec((m, k), fill(m * k))?;
        let b = ndarray::Array1::from_vec(fill(m));
        let seconds = measure(repeats, || {
            std::hint::black_box(linear(x.view(), w.view(), Some(b.view()))?);
            Ok(())
        })?;
        let median = descsynth::pnp::metrics::median(&seconds).unwrap_or(f64::NAN);
        let gflops = 2.0 * (n * k * m) as f64 / median * 1e-9;
        let share = peak.map(|p| gflops / p);
        let rate = match share {
            Some(s) => format!("{gflops:.0} GFLOP/s, {:.0} % of peak", 100.0 * s),
            None => format!("{gflops:.0} GFLOP/s"),
        };
        out.push(Timing {
            component: Component::Gemm,
            workload: format!("{n} x {k} -> {m}, {what}: {rate}"),
            median_seconds: median,
            seconds,
            gflops: Some(gflops),
            peak_share: share,
        });
    }
    Ok(out)
}

/// Times component `c`: one timing, or one per layer for [`Component::Gemm`] (against `peak`,
/// GFLOP/s of the cores used).
fn time_component(c: Component, a: &Args, peak: Option<f64>) -> anyhow::Result<Vec<Timing>> {
    let r = a.repeats;
    let k = a.keypoints;
    let (workload, seconds) = match c {
        Component::Superpoint => {
            let cfg = SuperPointConfig {
                max_num_keypoints: Some(2048),
                ..Default::default()
            };
            let (net, what) = match &a.superpoint_weights {
                Some(p) => (SuperPoint::<f32>::load(p, cfg)?, p.display().to_string()),
                None => (
                    SuperPoint::<f32>::from_weights(
                        &Weights::from_map("random", export::superpoint_weights(0, 1.0)),
                        cfg,
                    )?,
                    "random weights".to_string(),
                ),
            };
            let img = test_image(1);
            let s = measure(r, || {
                std::hint::black_box(net.detect(&img)?);
                Ok(())
            })?;
            (format!("640x480, top 2048, {what}"), s)
        }
        Component::Xfeat => {
            let net = XFeat::<f32>::load(Path::new(XFEAT_WEIGHTS), XFeatConfig::default())?;
            let img = test_image(3);
            let s = measure(r, || {
                std::hint::black_box(net.detect_and_compute(&img)?);
                Ok(())
            })?;
            ("640x480, top 4096, shipped weights".to_string(), s)
        }
        Component::Lightglue => {
            let shape = GlueShape {
                input_dim: 256,
                descriptor_dim: 256,
                layers: 9,
                heads: 4,
            };
            let mut cfg = LightGlueConfig::superpoint();
            cfg.n_layers = 9;
            let w = Weights::from_map("random", export::lightglue_weights(shape, 0)?);
            let net = LightGlue::<f32>::new(cfg, &w)?;
            let s = time_glue(&net, k, 256, r)?;
            (format!("9 layers x 4 heads x 256, {k} x {k} keypoints"), s)
        }
        Component::Lighterglue => {
            let net = LightGlue::<f32>::from_file(
                LightGlueConfig::lighterglue(),
                Path::new(XFEAT_LIGHTERGLUE_WEIGHTS),
            )?;
            let s = time_glue(&net, k, 64, r)?;
            (format!("shipped weights, {k} x {k} keypoints"), s)
        }
        Component::D2sForward | Component::D2sStep => {
            let img = d2s_image(k)?;
            let model = D2s::<f32>::new_random(D2sConfig::default(), 0)?;
            if c == Component::D2sForward {
                let desc = img.descriptors.t().to_owned();
                let s = measure(r, || {
                    std::hint::black_box(model.predict(&desc)?);
                    Ok(())
                })?;
                (format!("{k} keypoints, D 256, 5 layers"), s)
            } else {
                let cfg = Preset::Paper.config();
                let adam = Adam::new(model.params(), cfg.adam);
                // iteration 0.9 T: the reprojection term is active, as in the last 20 % of a run
                let at = cfg.iterations * 9 / 10;
                let mut st = TrainState {
                    model,
                    adam,
                    iteration: at,
                };
                let s = measure(r, || {
                    st.iteration = at;
                    std::hint::black_box(train_step(&mut st, &img, &cfg, 5e-4)?);
                    Ok(())
                })?;
                (
                    format!("{k} keypoints, D 256, 5 layers, fwd + bwd + Adam"),
                    s,
                )
            }
        }
        Component::Hashgrid => {
            let mut w = HashGridWorkload::new(HashVariant::Tcnn)?;
            let s = measure(r, || {
                w.forward_backward();
                Ok(())
            })?;
            (
                "tcnn, 16 levels, T 2^19, F 2, 2^16 points, fwd + bwd".to_string(),
                s,
            )
        }
        Component::Gemm => return time_gemm_layers(r, peak),
        Component::Pnp => {
            let spec = PinholeSpec {
                f: 525.0,
                cx: 320.0,
                cy: 240.0,
            };
            let (z, _) = export::pnp_input(2048, 1, 2048, spec, 0.5, 1.0)?;
            let p2 = z.get("p0_points2D")?.to_f64_vec();
            let p3 = z.get("p0_points3D")?.to_f64_vec();
            let p2: Vec<Vector2<f64>> = p2.chunks(2).map(|c| Vector2::new(c[0], c[1])).collect();
            let p3: Vec<Vector3<f64>> = p3
                .chunks(3)
                .map(|c| Vector3::new(c[0], c[1], c[2]))
                .collect();
            let camera = Camera::pinhole(640, 480, 525.0, 525.0, 320.0, 240.0)?;
            let opts = RansacOptions::default();
            let s = measure(r, || {
                std::hint::black_box(estimate_absolute_pose(&p2, &p3, &camera, &opts)?);
                Ok(())
            })?;
            (
                "2048 correspondences, 50 % outliers, 1 px noise".to_string(),
                s,
            )
        }
    };
    Ok(vec![Timing {
        component: c,
        workload,
        median_seconds: descsynth::pnp::metrics::median(&seconds).unwrap_or(f64::NAN),
        seconds,
        gflops: None,
        peak_share: None,
    }])
}
