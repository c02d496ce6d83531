//! `descsynth scene generate`: writes the procedural room in the 7-Scenes layout.

use anyhow::Context;
use descsynth::scene::{generate, GenerateOptions};
use std::path::PathBuf;

/// Subcommands of `descsynth scene`.
#[derive(clap::Subcommand, Debug)]
pub enum SceneCommand {
    /// Render the synthetic room (training scan seq-01, test path seq-02) in the 7-Scenes layout.
    Generate {
        /// Output folder.
        #[arg(long)]
        out: PathBuf,
        /// Seed of the room's layout and textures.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Frames of the training scan.
        #[arg(long, default_value_t = 60)]
        train_frames: usize,
        /// Frames of the test path.
        #[arg(long, default_value_t = 20)]
        test_frames: usize,
        /// Frames of the synthesis test path (seq-03: halfway between consecutive training
        /// poses, the NeRF's held-out split); 0 writes none.
        #[arg(long, default_value_t = 0)]
        synthesis_frames: usize,
        /// Image size WxH.
        #[arg(long, default_value = "640x480", value_parser = parse_size)]
        size: (usize, usize),
    },
}

/// Parses `WxH` (each in 1..=8192), the `--size` of every command.
pub fn parse_size(s: &str) -> Result<(usize, usize), String> {
    let (w, h) = s
        .split_once(['x', 'X'])
        .ok_or_else(|| format!("expected WxH, got '{s}'"))?;
    let p = |v: &str| match v.trim().parse::<usize>() {
        Ok(n) if (1..=8192).contains(&n) => Ok(n),
        _ => Err(format!("'{v}' in '{s}' is not a size in 1..=8192")),
    };
    Ok((p(w)?, p(h)?))
}

/// Runs `descsynth scene`.
pub fn run(cmd: SceneCommand) -> anyhow::Result<()> {
    match cmd {
        SceneCommand::Generate {
            out,
            seed,
            train_frames,
            test_frames,
            synthesis_frames,
            size,
        } => {
            let opts = GenerateOptions {
                seed,
                train_frames,
                test_frames,
                synthesis_frames,
                width: size.0,
                height: size.1,
            };
            let t = std::time::Instant::now();
            generate(&out, &opts)
                .with_context(|| format!("generating the room in {}", out.display()))?;
            descsynth::util::progress::status(&format!(
                "wrote {} training, {} test and {} synthesis-path frames of the room (seed {seed}, {}x{}) to {} in {:.1} s",
                train_frames,
                test_frames,
                synthesis_frames,
                size.0,
                size.1,
                out.display(),
                t.elapsed().as_secs_f64()
            ));
            Ok(())
        }
    }
}
