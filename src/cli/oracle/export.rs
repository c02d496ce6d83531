//! `descsynth oracle export --component C|all --seed S --out DIR [component flags]`: golden files
//! for checking another implementation without this crate (docs/ORACLE.md, "Golden files").
//!
//! For each component it writes into `DIR/<component>/` the golden set of
//! `descsynth::oracle::golden::export_component`: `weights.npz` (SuperPoint, XFeat, LightGlue,
//! D2S), `input.npz`, `output.npz` (what `descsynth oracle <component>` writes for them in
//! float64) and `manifest.json`.
//!
//! Everything is a function of the flags: the same flags give byte-identical files.

use anyhow::Context;
use descsynth::oracle::golden::{self, export_component, GoldenSettings};
use std::path::PathBuf;

/// The values `--component` accepts: every component's name and `all`.
fn component_values() -> clap::builder::PossibleValuesParser {
    let names = golden::Component::ALL.iter().map(|c| c.name());
    clap::builder::PossibleValuesParser::new(names.chain(["all"]))
}

/// Arguments of `descsynth oracle export`.
#[derive(clap::Args, Debug, Clone)]
pub struct Args {
    /// Which component's golden files to write (`all`: every component).
    #[arg(long, value_parser = component_values())]
    pub component: String,
    /// Output directory (DIR/<component>/ is created).
    #[arg(long)]
    pub out: PathBuf,
    #[command(flatten)]
    pub settings: GoldenSettings,
}

/// Runs `descsynth oracle export`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let settings = &args.settings;
    for c in golden::Component::select(&args.component)? {
        let dir = args.out.join(c.name());
        std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
        let files = export_component(c, settings)
            .with_context(|| format!("exporting golden files of {}", c.name()))?;
        let weights = dir.join("weights.npz");
        match &files.weights {
            Some(w) => w.write(&weights)?,
            // a previous run's weights would mislead for components without weights
            None if weights.exists() => std::fs::remove_file(&weights)
                .with_context(|| format!("removing {}", weights.display()))?,
            None => {}
        }
        files.input.write(&dir.join("input.npz"))?;
        files.output.write(&dir.join("output.npz"))?;
        let text = serde_json::to_string_pretty(&files.manifest)? + "\n";
        let path = dir.join("manifest.json");
        descsynth::util::atomic::write_atomic(&path, text.as_bytes())
            .with_context(|| format!("writing {}", path.display()))?;
        descsynth::util::progress::status(&format!(
            "oracle export: {} -> {}",
            c.name(),
            dir.display()
        ));
    }
    Ok(())
}
