//! Stage `renderer` (paper Fig. 2 a) and the swappable view renderer (paper III-C: "its modular
//! design allows for the integration of multiple NeRFs"): anything that renders colour and depth for
//! a camera and a pose. Two implementations sit side by side: the hash-grid NeRF trained on the
//! training frames ([`nerf::NerfRenderer`], the paper) and the point splatter
//! ([`points::PointSplatRenderer`], no training) against which the NeRF's benefit is measured.

pub mod nerf;
pub mod points;

pub use self::nerf::NerfRenderer;
pub use points::{PointSplatRenderer, SourceView};

use super::error::Result;
use super::frames::Frames;
use super::options::{PipelineOptions, RendererKind};
use super::report::StageReport;
use super::stage::Stage;
use crate::geometry::camera::Camera;
use crate::geometry::pose::CamFromWorld;
use image::RgbImage;
use std::path::Path;

/// A rendered view: colour and depth in metres along the camera z axis (NaN where nothing was hit).
#[derive(Clone, Debug)]
pub struct RenderedView {
    pub color: RgbImage,
    pub depth: Vec<f32>,
}

/// Renders novel views of a scene.
pub trait ViewRenderer: Send + Sync {
    /// Renders the view of `camera` at `pose`; an error when the view cannot be rendered (never a
    /// made-up image).
    fn render(&self, camera: &Camera, pose: &CamFromWorld<f64>) -> Result<RenderedView>;
    /// A short name for reports ("nerf", "points").
    fn name(&self) -> &'static str;
}

/// What the `renderer` stage hands on.
pub struct Renderer {
    pub renderer: Box<dyn ViewRenderer>,
    /// The canonical key of the renderer and the frames it was built from (part of the synthetic
    /// stage's key).
    pub key: String,
    pub report: StageReport,
}

/// Runs the `renderer` stage: trains the NeRF (or reuses it) or collects the points of the
/// training views.
pub fn run(o: &PipelineOptions, out: &Path, frames: &Frames) -> Result<Renderer> {
    let key = match o.renderer {
        RendererKind::Points => serde_json::json!({"renderer": o.renderer}).to_string(),
        RendererKind::Nerf => serde_json::json!({
            "renderer": o.renderer, "preset": o.nerf_preset, "iterations": o.nerf_iterations,
            "width": o.nerf_width, "height": o.nerf_height, "depth_weight": o.nerf_depth_weight,
            "seed": o.seed, "real_data_defaults": crate::pipeline::options::is_real_data(&o.source),
        })
        .to_string(),
    };
    let key = format!("{} {key}", frames.key);
    let stage = Stage::new(out, "renderer", &key);
    let renderer: Box<dyn ViewRenderer> = match o.renderer {
        RendererKind::Points => {
            if stage.finished().is_none() {
                stage.begin()?;
                stage.finish(0.0, serde_json::json!({"renderer": "points"}))?;
            }
            let views: Vec<SourceView> = frames
                .train
                .iter()
                .filter_map(|f| {
                    f.depth.as_ref().map(|d| SourceView {
                        color: f.image.clone(),
                        depth: d.metres().to_vec(),
                        camera: f.camera,
                        pose: f.pose,
                    })
                })
                .collect();
            Box::new(PointSplatRenderer::new(&views, 1))
        }
        RendererKind::Nerf => Box::new(nerf::train_or_load(o, &stage, frames)?),
    };
    Ok(Renderer {
        renderer,
        key,
        report: StageReport::from_marker(&stage)?,
    })
}
