//! Stage `poses` (paper Fig. 2 b, III-B): poses synthesised between each training pose and its k
//! nearest neighbours, N per pair, by slerp of the rotation and linear interpolation of the
//! translation ([`crate::geometry::synthesis::synthesize_poses`]); written as a visloc pose list
//! with the reference frames of each pose beside it.

use super::error::Result;
use super::frames::Frames;
use super::options::{PipelineOptions, SynthSpace};
use super::report::StageReport;
use super::stage::Stage;
use crate::geometry::pose::CamFromWorld;
use crate::geometry::synthesis::{
    synthesize_poses, InterpolationSpace, SynthPose, SynthesisOptions,
};
use crate::io::poselist::{synth_entries, write_pose_list};
use crate::report::csv::CsvWriter;
use std::path::Path;
use std::time::Instant;

/// What the `poses` stage hands on.
pub struct Poses {
    /// The synthesised poses with their reference frames (indices into [`Frames::train`]).
    pub synth: Vec<SynthPose<f64>>,
    pub report: StageReport,
}

/// Runs the `poses` stage (the poses are recomputed every run; they are cheap and deterministic).
pub fn run(o: &PipelineOptions, out: &Path, frames: &Frames) -> Result<Poses> {
    let train_poses: Vec<CamFromWorld<f64>> = frames.train.iter().map(|f| f.pose).collect();
    let synth = synthesize_poses(
        &train_poses,
        &SynthesisOptions {
            k: o.k.min(train_poses.len() - 1),
            n: o.n,
            space: if o.space == SynthSpace::Center {
                InterpolationSpace::Center
            } else {
                InterpolationSpace::Extrinsic
            },
            dedup: o.dedup,
        },
    )?;
    let key =
        serde_json::json!({"k": o.k, "n": o.n, "space": o.space, "dedup": o.dedup}).to_string();
    let stage = Stage::new(out, "poses", &format!("{} {key}", frames.key));
    if stage.finished().is_none() {
        let t = Instant::now();
        stage.begin()?;
        let entries = synth_entries(synth.iter().map(|s| s.pose), None);
        write_pose_list(&stage.dir.join("synth.txt"), &entries)?;
        let mut csv = CsvWriter::new(&["name", "ref_i", "ref_j", "delta"]);
        for (e, s) in entries.iter().zip(&synth) {
            csv.row(&[
                e.name.clone(),
                frames.train[s.ref_i].name.clone(),
                frames.train[s.ref_j].name.clone(),
                s.delta.to_string(),
            ])?;
        }
        csv.save(&stage.dir.join("synth.txt.refs.csv"))?;
        stage.finish(
            t.elapsed().as_secs_f64(),
            serde_json::json!({"synthesised_poses": synth.len(), "k": o.k, "n": o.n}),
        )?;
    }
    Ok(Poses {
        synth,
        report: StageReport::from_marker(&stage)?,
    })
}
