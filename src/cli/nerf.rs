//! `descsynth nerf train | render | eval`: train the hash-grid NeRF on frames of a 7-Scenes-layout
//! scene, render colour and depth for any pose list, evaluate PSNR / SSIM on held-out frames.

use anyhow::{bail, Context};
use clap::Subcommand;
use descsynth::dataset::sevenscenes::{open_7scenes, SevenScenesOptions};
use descsynth::dataset::Dataset;
use descsynth::geometry::camera::Camera;
use descsynth::io::image::{write_depth_npy, write_depth_png_mm, write_rgb, DepthMap};
use descsynth::io::poselist::read_pose_list;
use descsynth::nerf::{
    train_with_eval, NerfModel, Preset, TrainOptions, TrainReport, TrainingView,
};
use descsynth::report::{LegendPos, LinePlot, Marker};
use descsynth::util::progress;
use std::path::{Path, PathBuf};

/// Subcommands of `descsynth nerf`.
#[derive(Subcommand, Debug)]
pub enum Cmd {
    /// Train on the listed frames of a scene; writes model.json, model.npz, train_report.json.
    Train(Box<TrainArgs>),
    /// Render colour PNG, depth PNG (mm) and depth .npy (m) for every pose of a pose list.
    Render(RenderArgs),
    /// PSNR / SSIM on held-out frames with side-by-side PNGs (rendered | real | error).
    Eval(EvalArgs),
}

/// A scene, a list of its frames and an output folder (`nerf train`, `nerf eval`); each command
/// gives `--frames` and `--out` its own help text.
#[derive(clap::Args, Debug)]
pub struct SceneFrames {
    /// Scene root in the 7-Scenes layout.
    #[arg(long)]
    pub scene: PathBuf,
    #[arg(long)]
    pub frames: PathBuf,
    #[arg(long)]
    pub out: PathBuf,
    /// Poses of the frames: `dataset` (the scene's own, 7-Scenes: KinectFusion's pose.txt) or a
    /// pose file (`name qw qx qy qz tx ty tz [f]`, colour camera, camera-from-world, e.g. the SfM
    /// pseudo ground truth of Brachmann et al. 2021), mapped into the scene's metric world frame
    /// by a similarity fitted to the scene's own camera centres. Default: the scene's
    /// `pgt_sfm.txt` where it has one (real data), else `dataset`. Give the same to `nerf train`
    /// and `nerf eval`.
    #[arg(long)]
    pub scene_poses: Option<String>,
}

/// File name of the SfM pseudo ground truth in a scene folder, used by default where present.
pub const SFM_POSE_FILE: &str = "pgt_sfm.txt";

impl SceneFrames {
    /// Whether the scene holds real Kinect frames (no `intrinsics.txt`, which generated rooms
    /// carry): they get the real-data defaults and the scene's SfM poses.
    fn is_real_data(&self) -> bool {
        !self
            .scene
            .join(descsynth::dataset::sevenscenes::INTRINSICS_FILE)
            .exists()
    }

    /// The scene (with the chosen poses) and the names of the listed frames.
    fn open(&self) -> anyhow::Result<(Dataset, Vec<String>)> {
        let mut ds = open_7scenes(&self.scene, &SevenScenesOptions::default())?;
        let file = match self.scene_poses.as_deref() {
            Some("dataset") => None,
            Some(f) => Some(PathBuf::from(f)),
            None => {
                let f = self.scene.join(SFM_POSE_FILE);
                (self.is_real_data() && f.exists()).then_some(f)
            }
        };
        if let Some(f) = file {
            let fit = ds
                .use_pose_file(&f)
                .with_context(|| format!("--scene-poses {}", f.display()))?;
            progress::status(&fit.describe(&f));
        }
        Ok((ds, read_frame_names(&self.frames)?))
    }
}

#[derive(clap::Args, Debug)]
#[command(mut_arg("frames", |a| a.help("Frames to train on: a text file with one frame name per line (first column; a pose list works)")))]
#[command(mut_arg("out", |a| a.help("Output directory (also holds checkpoint.npz)")))]
pub struct TrainArgs {
    #[command(flatten)]
    pub data: SceneFrames,
    /// Training resolution WxH (default: the scene's).
    #[arg(long, value_parser = super::scene::parse_size)]
    pub size: Option<(usize, usize)>,
    /// ci | laptop | quality.
    #[arg(long, default_value = "laptop")]
    pub preset: String,
    /// Override the preset's iteration count.
    #[arg(long)]
    pub iterations: Option<usize>,
    /// Random seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Ignore the depth maps (no depth supervision, no depth-guided samples).
    #[arg(long)]
    pub no_depth: bool,
    /// Continue from out/checkpoint.npz when present.
    #[arg(long)]
    pub resume: bool,
    /// Held-out frames (one name per line): their PSNR is logged during training (every
    /// --eval-every seconds) and plotted in psnr_vs_time.png.
    #[arg(long)]
    pub heldout: Option<PathBuf>,
    /// Seconds of training between held-out evaluations.
    #[arg(long, default_value_t = 30.0)]
    pub eval_every: f64,
    /// Stop after this many seconds of training (wall time, evaluations excluded).
    #[arg(long)]
    pub time_budget: Option<f64>,
    /// Jitter each training ray uniformly inside its pixel (the pixel footprint; instant-ngp).
    #[arg(long)]
    pub pixel_jitter: bool,
    /// Give each supervised training pixel a random background colour (nerfstudio's "random"
    /// background), so that the field makes every ray it is trained on opaque: `--random-background`
    /// (or `=true`) turns it on, `--random-background=false` off. Default: the preset's choice
    /// for the data (on for real data).
    #[arg(long, num_args = 0..=1, default_missing_value = "true", require_equals = true)]
    pub random_background: Option<bool>,
    /// Background of renders after training (novel views, held-out evaluation): `mean` (the mean
    /// colour of the training pixels: what a ray gets where no training ray saw a surface) or
    /// `black`. Default: the preset's choice for the data.
    #[arg(long, value_parser = ["mean", "black"])]
    pub render_background: Option<String>,
    /// Rays per pixel side (k x k, 1..=8) of the held-out renders during training.
    #[arg(long, default_value_t = 1, value_parser = parse_supersample)]
    pub eval_supersample: usize,
    /// Rays per pixel side (k x k, 1..=8) of each supervised training pixel: the loss compares
    /// their mean colour with the pixel (a box-filtered pixel response).
    #[arg(long, default_value_t = 1, value_parser = parse_supersample)]
    pub train_supersample: usize,
    /// Per-image appearance embedding width (nerfacto: 32; 0 turns it off). Default: 32 on real
    /// data (a scene folder without `intrinsics.txt`: the Kinect colour camera adapts exposure and
    /// white balance between frames), 0 on the generated room. Novel views: `--novel-appearance`.
    #[arg(long)]
    pub appearance_dim: Option<usize>,
    /// Pose refinement of the training views: `so3xr3` (nerfacto's camera optimizer) or `off`.
    /// Default: the preset's choice for the data (see docs/components/nerf.md).
    #[arg(long, value_parser = ["off", "so3xr3"])]
    pub camera_opt: Option<String>,
    /// Initial learning rate of the pose corrections (nerfacto: 1e-3).
    #[arg(long)]
    pub camera_lr: Option<f64>,
    /// Cells seen through pixels without depth: `open` (learnable: surfaces the depth camera
    /// missed can appear) or `masked` (stay empty). Default: the preset's choice for the data.
    #[arg(long, value_parser = ["open", "masked"])]
    pub depth_holes: Option<String>,
    /// Weight of the distortion loss (mip-NeRF 360; 0 turns it off).
    #[arg(long)]
    pub distortion_weight: Option<f64>,
    /// Weight of the L1 depth loss (default 0.1).
    #[arg(long)]
    pub depth_weight: Option<f64>,
    /// Coarse-to-fine hash-grid levels, `START,FULL_AT`: START levels on from the first step,
    /// the others faded in (BARF's cosine window) until the fraction FULL_AT of the run (e.g.
    /// `4,0.5`; default off: every level from the start).
    #[arg(long, value_parser = parse_coarse_to_fine)]
    pub coarse_to_fine: Option<descsynth::nerf::train::CoarseToFine>,
    /// Padding of the scene cube around the camera centres and depth points, as a fraction of
    /// their extent on each side (default 0.05).
    #[arg(long)]
    pub scene_padding: Option<f64>,
    /// Appearance embedding of novel views: `mean` (nerfacto), `nearest` (the nearest training
    /// view's) or `blend` (the two nearest, mixed by linear interpolation). Default: the preset's
    /// choice for the data.
    #[arg(long)]
    pub novel_appearance: Option<String>,
    /// Degree of the SH direction encoding of the colour network, 1..=4 (nerfacto: 4; 1 makes the
    /// colour independent of the view direction). Default: the preset's choice for the data.
    #[arg(long)]
    pub sh_degree: Option<usize>,
    /// Finest resolution of the hash grid (overrides the preset's; laptop 512, quality 2048).
    #[arg(long)]
    pub grid_max_res: Option<f64>,
    /// log2 of the hash table size per level (overrides the preset's; laptop 16, quality 19).
    #[arg(long)]
    pub grid_log2_table: Option<u32>,
    /// Rays per training step (overrides the preset's; laptop 2048, quality 4096, nerfacto 4096).
    #[arg(long)]
    pub rays_per_batch: Option<usize>,
    /// Learning rate of the field at the first step (default 1e-2, nerfacto's); it decays
    /// exponentially to `--lr-final` at the last.
    #[arg(long)]
    pub lr: Option<f64>,
    /// Learning rate of the field at the last step (default 1e-3; nerfacto's schedule, 1e-2 to
    /// 1e-4 over 200k steps stopped at 30k, ends near 5e-3).
    #[arg(long)]
    pub lr_final: Option<f64>,
}

#[derive(clap::Args, Debug)]
pub struct RenderArgs {
    /// Model directory written by `nerf train`.
    #[arg(long)]
    pub model: PathBuf,
    /// Pose list (name qw qx qy qz tx ty tz [f], camera-from-world).
    #[arg(long)]
    pub poses: PathBuf,
    /// Output directory.
    #[arg(long)]
    pub out: PathBuf,
    /// Render size WxH (default: the training size).
    #[arg(long, value_parser = super::scene::parse_size)]
    pub size: Option<(usize, usize)>,
    /// Rays per pixel side (k x k stratified sub-pixel rays averaged, 1..=8; 1 = pixel centre).
    #[arg(long, default_value_t = 1, value_parser = parse_supersample)]
    pub supersample: usize,
    /// Rendering steps across the scene cube's diagonal, overriding the model's (the real-data
    /// and laptop presets train with 512): fewer steps render faster and coarser (RedKitchen,
    /// docs/components/nerf.md: 384 and 320 steps cost about 0.05 and 0.1 dB).
    #[arg(long, value_parser = parse_render_steps)]
    pub render_steps: Option<usize>,
}

#[derive(clap::Args, Debug)]
#[command(mut_arg("frames", |a| a.help("Held-out frames (one name per line)")))]
#[command(mut_arg("out", |a| a.help("Output directory: eval.json and one side-by-side PNG per frame")))]
pub struct EvalArgs {
    /// Model directory written by `nerf train` (or `--points-from` for the no-learning baseline).
    #[arg(
        long,
        required_unless_present = "points_from",
        conflicts_with = "points_from"
    )]
    pub model: Option<PathBuf>,
    /// The no-learning baseline instead of a model: re-project the RGB-D points of these frames
    /// (one name per line, e.g. the training list) into each held-out frame with the
    /// point-splatting renderer of the pipeline.
    #[arg(long)]
    pub points_from: Option<PathBuf>,
    /// Evaluation size WxH for `--points-from` (a model evaluates at its training size).
    #[arg(long, value_parser = super::scene::parse_size)]
    pub size: Option<(usize, usize)>,
    #[command(flatten)]
    pub data: SceneFrames,
    /// Rays per pixel side (k x k stratified sub-pixel rays averaged, 1..=8; 1 = pixel centre).
    #[arg(long, default_value_t = 1, value_parser = parse_supersample)]
    pub supersample: usize,
    /// Override the model's novel-view appearance (`mean`, `nearest` or `blend`).
    #[arg(long)]
    pub novel_appearance: Option<String>,
    /// Rendering steps across the scene cube's diagonal, overriding the model's (the real-data
    /// and laptop presets train with 512): fewer steps render faster and coarser (RedKitchen,
    /// docs/components/nerf.md: 384 and 320 steps cost about 0.05 and 0.1 dB).
    #[arg(long, value_parser = parse_render_steps)]
    pub render_steps: Option<usize>,
}

/// The most rendering steps `--render-steps` takes: 32 times the presets' 512, a step of about
/// 0.1 mm in a 3 m scene (the render's time grows with the steps; 10^8 ran for minutes).
const MAX_RENDER_STEPS: usize = 16_384;

/// Parses a number of rendering steps: a whole number in `1..=MAX_RENDER_STEPS`.
fn parse_render_steps(s: &str) -> Result<usize, String> {
    match s.trim().parse::<usize>() {
        Ok(n) if (1..=MAX_RENDER_STEPS).contains(&n) => Ok(n),
        _ => Err(format!(
            "'{s}' is not a whole number of steps in 1..={MAX_RENDER_STEPS}"
        )),
    }
}

/// Parses a supersampling factor: an integer in `1..=MAX_SUPERSAMPLE`.
fn parse_supersample(s: &str) -> Result<usize, String> {
    let k: usize = s
        .trim()
        .parse()
        .map_err(|_| format!("'{s}' is not a whole number of rays per pixel side"))?;
    descsynth::nerf::model::check_supersample(k).map_err(|e| e.to_string())?;
    Ok(k)
}

/// Runs `descsynth nerf`.
pub fn run(cmd: Cmd) -> anyhow::Result<()> {
    match cmd {
        Cmd::Train(a) => train(*a),
        Cmd::Render(a) => render(a),
        Cmd::Eval(a) => eval(a),
    }
}

fn read_frame_names(path: &Path) -> anyhow::Result<Vec<String>> {
    // the dataset's list reader (blank lines and `#` comments skipped), first column of each line
    let names: Vec<String> = descsynth::dataset::subsample::read_name_list(path)?
        .iter()
        .filter_map(|l| l.split_whitespace().next().map(str::to_string))
        .collect();
    if names.is_empty() {
        bail!("{}: no frame names", path.display());
    }
    Ok(names)
}

/// Loads the listed frames, resized to `size` (colour: triangle filter; depth: nearest pixel).
fn load_views(
    ds: &Dataset,
    names: &[String],
    size: Option<(usize, usize)>,
    with_depth: bool,
) -> anyhow::Result<Vec<TrainingView>> {
    let mut out = Vec::with_capacity(names.len());
    let mut seen = std::collections::HashMap::new();
    for name in names {
        // the names frame lists hold: exact, another colour extension, or no `.color.*` suffix
        let i = ds.resolve(name)?;
        // a frame named twice would be trained (or counted) twice
        if let Some(first) = seen.insert(i, name) {
            bail!("frame {name} is listed twice (first as {first})");
        }
        let f = ds.frame(i)?;
        let mut image = ds.load_colour(i)?;
        let mut depth = if with_depth && f.depth_path.is_some() {
            Some(ds.load_depth(i)?.into_metres())
        } else {
            None
        };
        let mut camera = f.camera;
        if let Some((w, h)) = size {
            if (w, h) != (camera.width, camera.height) {
                let (w0, h0) = (camera.width, camera.height);
                image = image::imageops::resize(
                    &image,
                    w as u32,
                    h as u32,
                    image::imageops::FilterType::Triangle,
                );
                depth = depth.map(|d| {
                    let mut o = vec![f32::NAN; w * h];
                    for y in 0..h {
                        for x in 0..w {
                            let sx =
                                (((x as f64 + 0.5) * w0 as f64 / w as f64) as usize).min(w0 - 1);
                            let sy =
                                (((y as f64 + 0.5) * h0 as f64 / h as f64) as usize).min(h0 - 1);
                            o[y * w + x] = d[sy * w0 + sx];
                        }
                    }
                    o
                });
                camera = camera.scaled(w, h);
            }
        }
        out.push(TrainingView {
            image,
            depth,
            camera,
            pose: f.pose.inverse(),
        });
    }
    Ok(out)
}

fn train(a: TrainArgs) -> anyhow::Result<()> {
    let preset: Preset = a.preset.parse()?;
    let mut opts = TrainOptions::preset(preset);
    opts.seed = a.seed;
    if let Some(n) = a.iterations {
        opts.iterations = n;
    }
    if a.no_depth {
        opts.depth_weight = 0.0;
        opts.sampler.depth_samples = 0;
    }
    opts.checkpoint = Some(a.data.out.clone());
    opts.resume = a.resume;
    opts.progress = !progress::is_quiet();
    let (ds, names) = a.data.open()?;
    let views = load_views(&ds, &names, a.size, !a.no_depth)?;
    let with_depth = views.iter().filter(|v| v.depth.is_some()).count();
    progress::status(&format!(
        "nerf train: {} views at {}x{}, preset {}, {} iterations, {}",
        views.len(),
        views[0].camera.width,
        views[0].camera.height,
        a.preset,
        opts.iterations,
        if a.no_depth {
            "without depth (--no-depth)".to_string()
        } else if with_depth == 0 {
            "without depth: none of the frames has a depth map (.depth.png)".to_string()
        } else {
            format!("{with_depth} with depth maps")
        }
    ));
    let heldout = match &a.heldout {
        Some(p) => {
            let size = Some((views[0].camera.width, views[0].camera.height));
            load_views(&ds, &read_frame_names(p)?, size, false)?
        }
        None => Vec::new(),
    };
    if !heldout.is_empty() {
        if !(a.eval_every.is_finite() && a.eval_every > 0.0) {
            bail!("--eval-every must be positive, got {}", a.eval_every);
        }
        opts.eval_every_s = Some(a.eval_every);
    }
    opts.time_budget_s = a.time_budget;
    opts.pixel_jitter |= a.pixel_jitter;
    opts.eval_supersample = a.eval_supersample;
    opts.train_supersample = a.train_supersample;
    if a.data.is_real_data() {
        opts.apply_real_data_defaults();
    }
    if let Some(d) = a.appearance_dim {
        opts.field.appearance_dim = d;
    }
    if let Some(b) = a.random_background {
        opts.random_background = b;
    }
    if let Some(b) = &a.render_background {
        opts.mean_render_background = b == "mean";
    }
    if let Some(d) = a.sh_degree {
        if !(1..=4).contains(&d) {
            bail!("--sh-degree must be 1, 2, 3 or 4, got {d}");
        }
        opts.field.sh_degree = d;
    }
    if let Some(r) = a.grid_max_res {
        if !(r.is_finite() && r >= opts.field.grid.min_res) {
            bail!(
                "--grid-max-res must be at least the coarsest resolution {}, got {r}",
                opts.field.grid.min_res
            );
        }
        opts.field.grid.max_res = r;
    }
    if let Some(t) = a.grid_log2_table {
        if !(4..=24).contains(&t) {
            bail!("--grid-log2-table must be in 4..=24, got {t}");
        }
        opts.field.grid.log2_table = t;
    }
    if let Some(r) = a.rays_per_batch {
        if !(1..=1 << 20).contains(&r) {
            bail!("--rays-per-batch must be in 1..=1048576, got {r}");
        }
        opts.rays_per_batch = r;
    }
    for (flag, value, field) in [
        ("--lr", a.lr, &mut opts.lr),
        ("--lr-final", a.lr_final, &mut opts.lr_final),
    ] {
        if let Some(v) = value {
            if !(v.is_finite() && v > 0.0) {
                bail!("{flag} must be finite and positive, got {v}");
            }
            *field = v;
        }
    }
    if let Some(m) = &a.camera_opt {
        opts.camera_opt.mode = match m.as_str() {
            "so3xr3" => descsynth::nerf::camera_opt::CameraOptMode::So3xR3,
            _ => descsynth::nerf::camera_opt::CameraOptMode::Off,
        };
    }
    if let Some(lr) = a.camera_lr {
        if !(lr.is_finite() && lr > 0.0) {
            bail!("--camera-lr must be positive, got {lr}");
        }
        opts.camera_opt.lr = lr;
        opts.camera_opt.lr_final = opts.camera_opt.lr_final.min(lr);
    }
    if let Some(h) = &a.depth_holes {
        opts.occupancy_open_holes = h == "open";
    }
    if let Some(na) = &a.novel_appearance {
        opts.novel_appearance = na.parse()?;
    }
    if let Some(p) = a.scene_padding {
        if !(p.is_finite() && (0.0..=2.0).contains(&p)) {
            bail!("--scene-padding must be in [0, 2], got {p}");
        }
        opts.scene_padding = p;
    }
    if let Some(w) = a.depth_weight {
        if !(w.is_finite() && w >= 0.0) {
            bail!("--depth-weight must be >= 0, got {w}");
        }
        opts.depth_weight = w;
    }
    if let Some(w) = a.distortion_weight {
        if !(w.is_finite() && w >= 0.0) {
            bail!("--distortion-weight must be >= 0, got {w}");
        }
        opts.distortion_weight = w;
    }
    if let Some(c) = a.coarse_to_fine {
        opts.coarse_to_fine = Some(c);
    }
    progress::status(&format!(
        "nerf train: appearance {}, pose refinement {}, depth holes {}",
        opts.field.appearance_dim,
        if opts.camera_opt.enabled() {
            "so3xr3"
        } else {
            "off"
        },
        if opts.occupancy_open_holes {
            "open"
        } else {
            "masked"
        }
    ));
    let (model, report) = train_with_eval::<f32>(&views, &heldout, &opts)?;
    model.save(&a.data.out)?;
    if !model.camera_adjust().is_empty() {
        let entries: Vec<descsynth::io::poselist::PoseEntry> = names
            .iter()
            .zip(&views)
            .enumerate()
            .filter_map(|(i, (n, v))| {
                model
                    .refined_pose(i, &v.pose)
                    .map(|pose| descsynth::io::poselist::PoseEntry {
                        name: n.clone(),
                        pose,
                        focal: None,
                    })
            })
            .collect();
        descsynth::io::poselist::write_pose_list(&a.data.out.join("refined_poses.txt"), &entries)?;
    }
    let json = serde_json::to_vec_pretty(&report)?;
    descsynth::util::atomic::write_atomic(&a.data.out.join("train_report.json"), &json)?;
    psnr_plot(&report, &a.data.out.join("psnr_vs_time.png"))?;
    progress::status(&format!(
        "nerf train: {:.0} s, {:.0} rays/s, final training PSNR {:.2} dB -> {}",
        report.seconds,
        report.rays_per_second,
        report.final_psnr,
        a.data.out.display()
    ));
    Ok(())
}

/// Writes the PSNR-against-wall-time plot of a training report: the training batches' PSNR and,
/// when the run evaluated held-out views, their mean PSNR.
pub fn psnr_plot(report: &TrainReport, path: &Path) -> anyhow::Result<()> {
    let train: Vec<(f64, f64)> = report.history.iter().map(|h| (h.seconds, h.psnr)).collect();
    let held: Vec<(f64, f64)> = report
        .history
        .iter()
        .filter_map(|h| h.heldout_psnr.map(|p| (h.seconds, p)))
        .collect();
    let mut plot = LinePlot::new("NeRF: PSNR against training wall time")
        .x_label("training wall time (s)")
        .y_label("PSNR (dB)")
        .legend(LegendPos::BottomRight)
        .series("training batch", &train);
    if !held.is_empty() {
        plot = plot.series_styled(
            "held-out views",
            &held,
            descsynth::report::colors::series(1),
            Some(Marker::Disc),
        );
    }
    plot.save_png(path)
        .with_context(|| format!("writing {}", path.display()))
}

fn model_camera(model: &NerfModel<f32>, size: Option<(usize, usize)>) -> anyhow::Result<Camera> {
    let cam = model
        .meta()
        .camera
        .context("the model stores no camera; it was not written by `nerf train`")?;
    Ok(match size {
        Some((w, h)) => cam.scaled(w, h),
        None => cam,
    })
}

fn stem(name: &str) -> String {
    let mut s = name.to_string();
    for suf in [".color.png", ".color.jpg", ".png", ".jpg"] {
        if let Some(t) = s.strip_suffix(suf) {
            s = t.to_string();
            break;
        }
    }
    s
}

fn render(a: RenderArgs) -> anyhow::Result<()> {
    let mut model = NerfModel::<f32>::load(&a.model)?;
    if let Some(n) = a.render_steps {
        model.sampler_mut().render_steps = n;
    }
    let cam = model_camera(&model, a.size)?;
    let poses = read_pose_list(&a.poses)?;
    let pb = progress::bar(poses.len() as u64, "nerf render");
    let t0 = std::time::Instant::now();
    let mut counts = descsynth::nerf::model::RenderCounts::default();
    for p in &poses {
        let r = model.render_supersampled(&cam, &p.pose, a.supersample)?;
        counts.add(&r.counts);
        let base = a.out.join(stem(&p.name));
        let with = |ext: &str| PathBuf::from(format!("{}{ext}", base.display()));
        write_rgb(&with(".color.png"), &r.image)?;
        let d = DepthMap::new(cam.width, cam.height, r.depth)?;
        write_depth_png_mm(&with(".depth.png"), &d)?;
        write_depth_npy(&with(".depth.npy"), &d)?;
        pb.inc(1);
    }
    pb.finish_and_clear();
    let rays = counts.rays.max(1) as f64;
    progress::status(&format!(
        "nerf render: {} views ({}x{}) in {:.1} s, {:.1} density / {:.1} colour samples per ray -> {}",
        poses.len(),
        cam.width,
        cam.height,
        t0.elapsed().as_secs_f64(),
        counts.density_samples as f64 / rays,
        counts.color_samples as f64 / rays,
        a.out.display()
    ));
    Ok(())
}

/// Mean SSIM (Wang et al. 2004) over the three channels, Gaussian window 11x11, sigma 1.5,
/// K1 = 0.01, K2 = 0.03, data range 1, over the valid (fully inside) windows.
pub fn ssim(a: &[f32], b: &[f32], w: usize, h: usize) -> f64 {
    ssim_masked(a, b, w, h, None)
}

/// [`ssim`] averaged over the windows whose centre pixel is in `mask` (all windows without one).
pub fn ssim_masked(a: &[f32], b: &[f32], w: usize, h: usize, mask: Option<&[bool]>) -> f64 {
    let g: Vec<f64> = (0..11)
        .map(|i| (-((i as f64 - 5.0).powi(2)) / (2.0 * 1.5 * 1.5)).exp())
        .collect();
    let gs: f64 = g.iter().sum();
    let g: Vec<f64> = g.iter().map(|v| v / gs).collect();
    let (c1, c2) = (0.01f64.powi(2), 0.03f64.powi(2));
    if w < 11 || h < 11 {
        return f64::NAN;
    }
    let mut total = 0.0;
    let mut count = 0usize;
    for c in 0..3 {
        for y in 0..=h - 11 {
            for x in 0..=w - 11 {
                if mask.is_some_and(|m| !m[(y + 5) * w + x + 5]) {
                    continue;
                }
                let (mut ma, mut mb, mut saa, mut sbb, mut sab) = (0.0, 0.0, 0.0, 0.0, 0.0);
                for j in 0..11 {
                    for i in 0..11 {
                        let wt = g[i] * g[j];
                        let idx = ((y + j) * w + x + i) * 3 + c;
                        let (va, vb) = (a[idx] as f64, b[idx] as f64);
                        ma += wt * va;
                        mb += wt * vb;
                        saa += wt * va * va;
                        sbb += wt * vb * vb;
                        sab += wt * va * vb;
                    }
                }
                let (va, vb, cov) = (saa - ma * ma, sbb - mb * mb, sab - ma * mb);
                total += ((2.0 * ma * mb + c1) * (2.0 * cov + c2))
                    / ((ma * ma + mb * mb + c1) * (va + vb + c2));
                count += 1;
            }
        }
    }
    if count == 0 {
        return f64::NAN;
    }
    total / count as f64
}

#[derive(serde::Serialize)]
struct FrameEval {
    name: String,
    psnr: f64,
    ssim: f64,
    /// Share of the frame's pixels with a valid registered depth (NaN without depth).
    valid_depth_share: f64,
    /// PSNR / SSIM over the pixels with a valid depth (NaN without depth).
    psnr_valid_depth: f64,
    ssim_valid_depth: f64,
}

#[derive(serde::Serialize)]
struct EvalReport {
    /// Rays per pixel side of the renders.
    supersample: usize,
    /// Rendering steps across the cube's diagonal (`None` for `--points-from`).
    render_steps: Option<usize>,
    frames: Vec<FrameEval>,
    mean_psnr: f64,
    mean_ssim: f64,
    /// Over the pixels with a valid registered depth (NaN where the frames have no depth).
    mean_psnr_valid_depth: f64,
    mean_ssim_valid_depth: f64,
    min_psnr: f64,
}

fn eval(a: EvalArgs) -> anyhow::Result<()> {
    let (ds, names) = a.data.open()?;
    enum Source {
        Nerf(Box<NerfModel<f32>>),
        Points(descsynth::pipeline::renderer::PointSplatRenderer),
    }
    let (source, cam) = match (&a.model, &a.points_from) {
        (Some(m), _) => {
            let mut model = NerfModel::<f32>::load(m)?;
            if let Some(na) = &a.novel_appearance {
                model.set_novel_appearance(na.parse()?);
            }
            if let Some(n) = a.render_steps {
                model.sampler_mut().render_steps = n;
            }
            let cam = model_camera(&model, None)?;
            (Source::Nerf(Box::new(model)), cam)
        }
        (None, Some(list)) => {
            let train = load_views(&ds, &read_frame_names(list)?, a.size, true)?;
            let sources: Vec<descsynth::pipeline::renderer::SourceView> = train
                .into_iter()
                .map(|v| -> anyhow::Result<_> {
                    Ok(descsynth::pipeline::renderer::SourceView {
                        color: v.image,
                        depth: v.depth.context("a --points-from frame has no depth map")?,
                        camera: v.camera,
                        pose: v.pose,
                    })
                })
                .collect::<anyhow::Result<_>>()?;
            let cam = sources[0].camera;
            (
                Source::Points(descsynth::pipeline::renderer::PointSplatRenderer::new(
                    &sources, 1,
                )),
                cam,
            )
        }
        (None, None) => bail!("give --model or --points-from"),
    };
    let views = load_views(&ds, &names, Some((cam.width, cam.height)), true)?;
    let mut frames = Vec::new();
    let pb = progress::bar(views.len() as u64, "nerf eval");
    for (name, v) in names.iter().zip(&views) {
        let r = match &source {
            Source::Nerf(model) => model.render_supersampled(&v.camera, &v.pose, a.supersample)?,
            Source::Points(p) => {
                use descsynth::pipeline::renderer::ViewRenderer;
                let rv = p.render(&v.camera, &v.pose)?;
                descsynth::nerf::RenderOutput {
                    rgb: rv
                        .color
                        .as_raw()
                        .iter()
                        .map(|x| *x as f32 / 255.0)
                        .collect(),
                    image: rv.color,
                    depth: rv.depth,
                    counts: Default::default(),
                }
            }
        };
        let real: Vec<f32> = v.image.as_raw().iter().map(|x| *x as f32 / 255.0).collect();
        let psnr = descsynth::nerf::eval::psnr(&r.rgb, &v.image, None)?;
        let s = ssim(&r.rgb, &real, cam.width, cam.height);
        let mask: Option<Vec<bool>> = v
            .depth
            .as_ref()
            .map(|d| d.iter().map(|z| z.is_finite() && *z > 0.0).collect());
        let (share, psnr_v, ssim_v) = match &mask {
            Some(m) => {
                let nv = m.iter().filter(|b| **b).count();
                // no pixel with a valid depth: no figure for them (NaN), not an error
                let p = if nv > 0 {
                    descsynth::nerf::eval::psnr(&r.rgb, &v.image, Some(m))?
                } else {
                    f64::NAN
                };
                (
                    nv as f64 / m.len() as f64,
                    p,
                    ssim_masked(&r.rgb, &real, cam.width, cam.height, Some(m)),
                )
            }
            None => (f64::NAN, f64::NAN, f64::NAN),
        };
        let (w, h) = (cam.width as u32, cam.height as u32);
        let mut side = image::RgbImage::new(3 * w, h);
        for y in 0..h {
            for x in 0..w {
                let rp = *r.image.get_pixel(x, y);
                let tp = *v.image.get_pixel(x, y);
                side.put_pixel(x, y, rp);
                side.put_pixel(w + x, y, tp);
                let e = (0..3)
                    .map(|k| (rp.0[k] as i32 - tp.0[k] as i32).unsigned_abs())
                    .max()
                    .unwrap_or(0);
                let e = (e * 4).min(255) as u8;
                side.put_pixel(2 * w + x, y, image::Rgb([e, e, e]));
            }
        }
        write_rgb(&a.data.out.join(format!("{}.side.png", stem(name))), &side)?;
        frames.push(FrameEval {
            name: name.clone(),
            psnr,
            ssim: s,
            valid_depth_share: share,
            psnr_valid_depth: psnr_v,
            ssim_valid_depth: ssim_v,
        });
        pb.inc(1);
    }
    pb.finish_and_clear();
    let n = frames.len() as f64;
    let mean = |f: &dyn Fn(&FrameEval) -> f64| frames.iter().map(f).sum::<f64>() / n;
    let report = EvalReport {
        supersample: a.supersample,
        render_steps: match &source {
            Source::Nerf(model) => Some(model.meta().sampler.effective_render_steps()),
            Source::Points(_) => None,
        },
        mean_psnr: mean(&|f| f.psnr),
        mean_ssim: mean(&|f| f.ssim),
        mean_psnr_valid_depth: mean(&|f| f.psnr_valid_depth),
        mean_ssim_valid_depth: mean(&|f| f.ssim_valid_depth),
        min_psnr: frames.iter().map(|f| f.psnr).fold(f64::INFINITY, f64::min),
        frames,
    };
    descsynth::util::atomic::write_atomic(
        &a.data.out.join("eval.json"),
        &serde_json::to_vec_pretty(&report)?,
    )?;
    println!(
        "nerf eval: {} frames, PSNR {:.2} dB (lowest {:.2}), SSIM {:.4}; valid-depth pixels: PSNR {:.2} dB, SSIM {:.4}",
        report.frames.len(),
        report.mean_psnr,
        report.min_psnr,
        report.mean_ssim,
        report.mean_psnr_valid_depth,
        report.mean_ssim_valid_depth
    );
    Ok(())
}

/// `START,FULL_AT` of `--coarse-to-fine`.
fn parse_coarse_to_fine(s: &str) -> Result<descsynth::nerf::train::CoarseToFine, String> {
    let (a, b) = s
        .split_once(',')
        .ok_or_else(|| format!("expected START,FULL_AT (e.g. 4,0.5), got '{s}'"))?;
    let num = |x: &str| {
        x.trim()
            .parse::<f64>()
            .map_err(|_| format!("'{x}' is not a number"))
    };
    let c = descsynth::nerf::train::CoarseToFine {
        start: num(a)?,
        full_at: num(b)?,
    };
    c.validate().map_err(|e| e.to_string())?;
    Ok(c)
}
