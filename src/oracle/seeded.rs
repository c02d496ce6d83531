//! The seeded random weights of the upstream fixtures (`fixtures/upstream/*/config.json`,
//! `seeded_weights`): the fixture script took each weight file from `descsynth oracle export`'s
//! generator ([`super::export`]) with a seed and shape, rounded every float tensor to float32 and
//! ran the upstream implementation in float64 on those weights. The weights are not stored (tens
//! of MB); this module re-creates them from the entry, for the Rust and the Python tests alike.

use super::export::{self, GlueShape};
use super::OracleError;
use crate::io::npz::{Data, NdArray};
use std::collections::BTreeMap;

/// The weights of one `seeded_weights` entry: `{"component": "superpoint" | "lightglue" | "d2s",
/// "seed": S, ...}` with the generator's shape parameters (`logit_gain`; `input_dim`,
/// `descriptor_dim`, `layers`, `heads`; `descriptor_dim`, `num_layers`, `num_heads`), by
/// state-dict name, each float tensor rounded once to float32 (`x as f32`, round to nearest).
///
/// Errors: an entry that is not an object with a known `component`, a missing or non-numeric
/// parameter (named), a shape the generator rejects. The entry `"component": "shipped"` names
/// released weights in `fixtures/weights/` (its `path`), which this function does not read.
pub fn weights(spec: &serde_json::Value) -> Result<BTreeMap<String, NdArray>, OracleError> {
    let bad = |m: String| OracleError::Invalid(format!("seeded_weights: {m}"));
    let num = |k: &str| {
        spec.get(k)
            .and_then(|v| v.as_f64())
            .ok_or_else(|| bad(format!("no number '{k}' in {spec}")))
    };
    let int = |k: &str| -> Result<usize, OracleError> {
        spec.get(k)
            .and_then(|v| v.as_u64())
            .and_then(|v| usize::try_from(v).ok())
            .ok_or_else(|| bad(format!("no whole number '{k}' in {spec}")))
    };
    let seed = spec
        .get("seed")
        .and_then(|v| v.as_u64())
        .ok_or_else(|| bad(format!("no whole number 'seed' in {spec}")))?;
    let component = spec
        .get("component")
        .and_then(|v| v.as_str())
        .ok_or_else(|| bad(format!("no 'component' in {spec}")))?;
    let map = match component {
        "superpoint" => export::superpoint_weights(seed, num("logit_gain")?),
        "lightglue" => export::lightglue_weights(
            GlueShape {
                input_dim: int("input_dim")?,
                descriptor_dim: int("descriptor_dim")?,
                layers: int("layers")?,
                heads: int("heads")?,
            },
            seed,
        )?,
        "d2s" => {
            export::d2s_weights(
                crate::d2s::D2sConfig {
                    descriptor_dim: int("descriptor_dim")?,
                    num_layers: int("num_layers")?,
                    num_heads: int("num_heads")?,
                },
                seed,
            )?
            .arrays
        }
        other => {
            return Err(bad(format!(
                "unknown component '{other}' (superpoint, lightglue or d2s; 'shipped' weights are \
                 files)"
            )))
        }
    };
    Ok(map
        .into_iter()
        .map(|(k, v)| {
            let v = match &v.data {
                Data::F64(x) => NdArray::f32(&v.shape, x.iter().map(|&a| a as f32).collect()),
                _ => v,
            };
            (k, v)
        })
        .collect())
}
