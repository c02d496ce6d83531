//! `descsynth oracle ...`: per-component entry points whose names and file contracts are used by
//! external checks (docs/ORACLE.md). One file per component.

use anyhow::Context;
use clap::Subcommand;
use descsynth::io::npz::Npz;
use descsynth::io::weights::Weights;
use descsynth::oracle::{OracleError, Precision};
use std::path::PathBuf;

pub mod camera_opt;
pub mod compare;
pub mod d2s;
pub mod export;
pub mod field;
pub mod hashgrid;
pub mod lightglue;
pub mod pnp;
pub mod poses;
pub mod render;
pub mod superpoint;
pub mod xfeat;

/// `--input` and `--output` of an entry point (each command names its arrays in its help).
#[derive(clap::Args, Debug)]
pub struct Files {
    /// Input npz.
    #[arg(long)]
    pub input: PathBuf,
    /// Output file, written atomically.
    #[arg(long)]
    pub output: PathBuf,
}

/// The weight file, the input and output files and the precision of a network's entry point
/// (SuperPoint, XFeat, LightGlue, D2S); each command gives the files its own help texts.
#[derive(clap::Args, Debug)]
pub struct NetworkFiles {
    #[arg(long)]
    pub weights: PathBuf,
    #[command(flatten)]
    pub files: Files,
    /// Arithmetic precision.
    #[arg(long, value_enum, default_value = "f64")]
    pub precision: Precision,
}

/// The files and the `--precision` (a name the library parses: a bad one is a runtime error)
/// of the entry points whose contract is npz in, npz out.
#[derive(clap::Args, Debug)]
pub struct NpzContract {
    #[command(flatten)]
    pub files: Files,
    /// f64 (ground truth) or f32.
    #[arg(long, default_value = "f64")]
    pub precision: String,
}

impl NpzContract {
    /// Parses the precision, reads the input, runs `contract` and writes its output.
    pub fn run(
        &self,
        contract: impl FnOnce(&Npz, Precision) -> Result<Npz, OracleError>,
    ) -> anyhow::Result<()> {
        let precision: Precision = self.precision.parse()?;
        let out = contract(&Npz::read(&self.files.input)?, precision)?;
        out.write(&self.files.output)?;
        Ok(())
    }
}

/// Reads the input npz and the network's `weights`, runs `contract` in the precision and writes
/// its output (the detectors' entry points).
pub fn run_network(
    net: &NetworkFiles,
    contract: impl FnOnce(&Weights, &Npz, Precision) -> Result<Npz, OracleError>,
) -> anyhow::Result<()> {
    let z = Npz::read(&net.files.input).with_context(|| "reading the input npz")?;
    let weights = Weights::load(&net.weights)?;
    contract(&weights, &z, net.precision)?.write(&net.files.output)?;
    Ok(())
}

/// Subcommands of `descsynth oracle`: one entry point per component, the golden files and the
/// comparison.
#[derive(Subcommand, Debug)]
pub enum Cmd {
    /// PnP-RANSAC on problems p{i}_points2D / p{i}_points3D.
    Pnp(pnp::Args),
    /// SuperPoint forward pass.
    Superpoint(superpoint::Args),
    /// XFeat detectAndCompute.
    Xfeat(xfeat::Args),
    /// LightGlue / LighterGlue forward pass.
    Lightglue(lightglue::Args),
    /// D2S forward, losses and gradients.
    D2s(d2s::Args),
    /// Multiresolution hash encoding forward and backward.
    Hashgrid(hashgrid::Args),
    /// Volume rendering forward and backward.
    Render(render::Args),
    /// nerfacto's camera optimizer (SO3xR3) on rays, forward and backward.
    CameraOpt(camera_opt::Args),
    /// The NeRF's radiance field (hash grid, MLPs, appearance embedding), forward and backward.
    Field(field::Args),
    /// Pose synthesis between neighbouring training poses (slerp).
    Poses(poses::Args),
    /// Golden files for seeded random weights and inputs.
    Export(Box<export::Args>),
    /// Compare two npz files array by array.
    Compare(compare::Args),
}

/// Dispatches `descsynth oracle`.
pub fn run(cmd: Cmd) -> anyhow::Result<()> {
    match cmd {
        Cmd::Pnp(a) => pnp::run(a),
        Cmd::Superpoint(a) => superpoint::run(a),
        Cmd::Xfeat(a) => xfeat::run(a),
        Cmd::Lightglue(a) => lightglue::run(a),
        Cmd::D2s(a) => d2s::run(a),
        Cmd::Hashgrid(a) => hashgrid::run(a),
        Cmd::Render(a) => render::run(a),
        Cmd::CameraOpt(a) => camera_opt::run(a),
        Cmd::Field(a) => field::run(a),
        Cmd::Poses(a) => poses::run(a),
        Cmd::Export(a) => export::run(*a),
        Cmd::Compare(a) => compare::run(a),
    }
}
