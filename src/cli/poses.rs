//! `descsynth poses`: pose synthesis between neighbouring training poses, pose lists from a 7-Scenes
//! folder, and uniform subsampling lists.

use anyhow::Context;
use descsynth::dataset::sevenscenes::{open_7scenes, SevenScenesOptions, Split};
use descsynth::dataset::subsample::{uniform_subsample, write_name_list};
use descsynth::geometry::pose::CamFromWorld;
use descsynth::geometry::quaternion::Quat;
use descsynth::geometry::synthesis::{synthesize_poses, InterpolationSpace, SynthesisOptions};
use descsynth::geometry::upstream::{synthesize_poses_upstream, DropReason, UpstreamOptions};
use descsynth::io::poselist::{read_pose_list, synth_entries, write_pose_list, PoseEntry};
use descsynth::report::csv::CsvWriter;
use std::path::{Path, PathBuf};

/// Whose equations synthesise the poses.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum Convention {
    /// The paper's equations (section III-B): k nearest other poses, N interior points of each
    /// segment, Shoemake's slerp.
    Paper,
    /// DescriptorSynthesis4Feat2Map's `create_novel_pose.py` as published: k counts the frame
    /// itself, per-axis `arange` translations, slerp without the division by sin w (unnormalised
    /// quaternions), pairs sharing a coordinate dropped (docs/components/foundation.md).
    Upstream,
}

/// Subcommands of `descsynth poses`.
#[derive(clap::Subcommand, Debug)]
pub enum PosesCommand {
    /// Synthesise N poses between each training pose and its k nearest neighbours (paper III-B);
    /// writes OUT (pose list, names synth_XXXXXX) and OUT.refs.csv (name, ref_i, ref_j, delta).
    /// With `--convention upstream` also OUT.upstream.csv (the script's names and unnormalised
    /// quaternions) and OUT.dropped.csv (the pairs the script drops).
    Synth {
        /// Training poses (`name qw qx qy qz tx ty tz [f]`, camera-from-world).
        #[arg(long)]
        poses: PathBuf,
        /// Neighbours per training pose (upstream: `--topk_ref`, counting the frame itself; the
        /// script's default is 2).
        #[arg(long, default_value_t = 3)]
        k: usize,
        /// Poses per pair (upstream: `--num_samples`, the script's default is 10).
        #[arg(long, default_value_t = 40)]
        n: usize,
        /// Emit mutual-neighbour pairs once (paper convention only).
        #[arg(long)]
        dedup: bool,
        /// Where translations are measured and interpolated (paper convention only).
        #[arg(long, value_enum, default_value = "extrinsic")]
        space: InterpolationSpace,
        /// The paper's equations or the published script's behaviour.
        #[arg(long, value_enum, default_value = "paper")]
        convention: Convention,
        /// Output pose list.
        #[arg(long)]
        out: PathBuf,
    },
    /// Write the colour-camera poses of a 7-Scenes sequence as a pose list (with the focal length).
    #[command(name = "from-7scenes")]
    From7Scenes {
        /// Scene folder (containing seq-XX/).
        #[arg(long)]
        root: PathBuf,
        /// Sequence folder.
        #[arg(long, default_value = "seq-01")]
        seq: String,
        /// Keep every M-th frame, starting at the first.
        #[arg(long, default_value_t = 1)]
        every: usize,
        /// Output pose list.
        #[arg(long)]
        out: PathBuf,
    },
    /// Write the uniform p-percent subsample (every round(100/p)-th frame of each sequence from
    /// frame 0) of a 7-Scenes folder as a list of frame names.
    Subsample {
        /// Scene folder.
        #[arg(long)]
        root: PathBuf,
        /// Percentage p of frames to keep (1, 2, 5, ...).
        #[arg(long)]
        percent: f64,
        /// Sequences: all (default), train or test (from TrainSplit.txt / TestSplit.txt).
        #[arg(long, default_value = "all")]
        split: String,
        /// Output list.
        #[arg(long)]
        out: PathBuf,
    },
}

/// The quaternions of a pose list exactly as written (w x y z), which the script uses unchanged;
/// `read_pose_list` has already validated every line, so only the same lines are taken here.
fn raw_quaternions(path: &Path) -> anyhow::Result<Vec<Quat<f64>>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut out = Vec::new();
    for (i, raw) in text.lines().enumerate() {
        let line = raw.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let v: Vec<f64> = line
            .split_whitespace()
            .skip(1)
            .take(4)
            .map(str::parse)
            .collect::<Result<_, _>>()
            .with_context(|| format!("{}:{}: quaternion", path.display(), i + 1))?;
        anyhow::ensure!(v.len() == 4, "{}:{}: quaternion", path.display(), i + 1);
        out.push(Quat::new(v[0], v[1], v[2], v[3]));
    }
    Ok(out)
}

/// `poses synth --convention upstream`.
fn synth_upstream(poses: &Path, k: usize, n: usize, out: &Path) -> anyhow::Result<()> {
    let train = read_pose_list(poses)?;
    let qvecs = raw_quaternions(poses)?;
    anyhow::ensure!(
        qvecs.len() == train.len(),
        "{}: {} quaternions for {} poses",
        poses.display(),
        qvecs.len(),
        train.len()
    );
    let tvecs: Vec<_> = train.iter().map(|e| e.pose.translation).collect();
    let opts = UpstreamOptions {
        top_k: k,
        num_samples: n,
    };
    let synth = synthesize_poses_upstream(&qvecs, &tvecs, &opts).with_context(|| {
        format!(
            "synthesising poses from {} (upstream convention)",
            poses.display()
        )
    })?;
    let focal = train[0].focal;
    let mut entries = Vec::with_capacity(synth.poses.len());
    for (i, s) in synth.poses.iter().enumerate() {
        // the pose list holds rotations: the rotation of the normalised quaternion
        let q = s
            .qvec
            .normalized()
            .with_context(|| format!("synthesised pose {i}"))?;
        entries.push(PoseEntry {
            name: format!("synth_{i:06}"),
            pose: CamFromWorld::from_quat(&q, s.tvec),
            focal,
        });
    }
    write_pose_list(out, &entries)?;
    let with_suffix = |suffix: &str| PathBuf::from(format!("{}{suffix}", out.display()));
    let refs = with_suffix(".refs.csv");
    refs_csv(
        entries
            .iter()
            .zip(&synth.poses)
            .map(|(e, s)| (&e.name, s.ref_i, s.ref_j, s.t)),
        &train,
    )?
    .save(&refs)?;
    let up = with_suffix(".upstream.csv");
    let mut csv = CsvWriter::new(&[
        "name",
        "qw",
        "qx",
        "qy",
        "qz",
        "tx",
        "ty",
        "tz",
        "ref_name",
        "ref_name2",
    ]);
    for s in &synth.poses {
        let (a, b) = (&train[s.ref_i].name, &train[s.ref_j].name);
        let (q, t) = (s.qvec, s.tvec);
        let mut row = vec![format!("synthetic_{}from_{a}_{b}", s.sample)];
        row.extend([q.w, q.x, q.y, q.z, t.x, t.y, t.z].map(|v| v.to_string()));
        row.extend([a.clone(), b.clone()]);
        csv.row(&row)?;
    }
    csv.save(&up)?;
    let dropped = with_suffix(".dropped.csv");
    let mut csv = CsvWriter::new(&["ref_name", "ref_name2", "reason"]);
    for d in &synth.dropped {
        let why = match d.reason {
            DropReason::SameComponentSet => "same component set".to_string(),
            DropReason::ArangeFailed { axis } => {
                format!("arange failed on {}", ["x", "y", "z"][axis])
            }
        };
        csv.row(&[
            train[d.ref_i].name.clone(),
            train[d.ref_j].name.clone(),
            why,
        ])?;
    }
    csv.save(&dropped)?;
    descsynth::util::progress::status(&format!(
        "{} training poses -> {} synthesised poses (upstream convention, {} pairs dropped) in {} (also {}, {}, {})",
        train.len(),
        entries.len(),
        synth.dropped.len(),
        out.display(),
        refs.display(),
        up.display(),
        dropped.display()
    ));
    Ok(())
}

/// Runs `descsynth poses`.
pub fn run(cmd: PosesCommand) -> anyhow::Result<()> {
    match cmd {
        PosesCommand::Synth {
            poses,
            k,
            n,
            dedup,
            space,
            convention,
            out,
        } => {
            if convention == Convention::Upstream {
                anyhow::ensure!(
                    !dedup && space == InterpolationSpace::Extrinsic,
                    "--dedup and --space center apply to --convention paper only (the script has neither)"
                );
                return synth_upstream(&poses, k, n, &out);
            }
            let train = read_pose_list(&poses)?;
            let opts = SynthesisOptions { k, n, dedup, space };
            let extrinsics: Vec<_> = train.iter().map(|e| e.pose).collect();
            let synth = synthesize_poses(&extrinsics, &opts)
                .with_context(|| format!("synthesising poses from {}", poses.display()))?;
            let focal = train[0].focal;
            let entries = synth_entries(synth.iter().map(|s| s.pose), focal);
            write_pose_list(&out, &entries)?;
            let refs = PathBuf::from(format!("{}.refs.csv", out.display()));
            refs_csv(
                entries
                    .iter()
                    .zip(&synth)
                    .map(|(e, s)| (&e.name, s.ref_i, s.ref_j, s.delta)),
                &train,
            )?
            .save(&refs)?;
            descsynth::util::progress::status(&format!(
                "{} training poses -> {} synthesised poses in {} (references in {})",
                train.len(),
                entries.len(),
                out.display(),
                refs.display()
            ));
            Ok(())
        }
        PosesCommand::From7Scenes {
            root,
            seq,
            every,
            out,
        } => {
            anyhow::ensure!(every >= 1, "--every must be at least 1");
            let ds = open_7scenes(
                &root,
                &SevenScenesOptions {
                    split: Split::Sequences(vec![seq.clone()]),
                    ..Default::default()
                },
            )?;
            let entries: Vec<PoseEntry> = ds
                .frames
                .iter()
                .step_by(every)
                .map(|f| PoseEntry {
                    name: f.name.clone(),
                    pose: f.pose.inverse(),
                    focal: Some(f.camera.linear_params().0),
                })
                .collect();
            write_pose_list(&out, &entries)?;
            descsynth::util::progress::status(&format!(
                "wrote {} poses of {}/{seq} to {}",
                entries.len(),
                root.display(),
                out.display()
            ));
            Ok(())
        }
        PosesCommand::Subsample {
            root,
            percent,
            split,
            out,
        } => {
            let split = match split.as_str() {
                "all" => Split::All,
                "train" => Split::Train,
                "test" => Split::Test,
                other => anyhow::bail!("--split must be all, train or test, not '{other}'"),
            };
            let ds = open_7scenes(
                &root,
                &SevenScenesOptions {
                    split,
                    ..Default::default()
                },
            )?;
            let names = uniform_subsample(&ds.sequences(), percent)?;
            write_name_list(&out, &names)?;
            descsynth::util::progress::status(&format!(
                "kept {} of {} frames ({percent} %) in {}",
                names.len(),
                ds.len(),
                out.display()
            ));
            Ok(())
        }
    }
}

/// `OUT.refs.csv`: one row per synthesised pose, `name,ref_i,ref_j,delta`, the two reference
/// frames by name.
fn refs_csv<'a>(
    rows: impl Iterator<Item = (&'a String, usize, usize, f64)>,
    train: &[PoseEntry],
) -> anyhow::Result<CsvWriter> {
    let mut csv = CsvWriter::new(&["name", "ref_i", "ref_j", "delta"]);
    for (name, i, j, delta) in rows {
        csv.row(&[
            name.clone(),
            train[i].name.clone(),
            train[j].name.clone(),
            delta.to_string(),
        ])?;
    }
    Ok(csv)
}
