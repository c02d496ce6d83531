//! Tensor selection: which dictionary of the unpickled object holds the weights ([`Select`]), the
//! dotted names of its tensors, and what the checkpoint holds besides them ([`PtInfo`]).

use super::pickle::Id;
use super::pickle::Node;
use super::pickle::StorageDtype;
use crate::io::weights::WeightsError;
use std::path::Path;

/// Nesting depth beyond which dictionaries are not walked for tensors.
pub(super) const MAX_DEPTH: usize = 64;

/// A tensor found in the pickle, not yet read from its storage.
#[derive(Clone, Debug)]
pub(super) struct TensorRef {
    pub(super) dtype: Result<StorageDtype, String>,
    pub(super) key: String,
    pub(super) offset: usize,
    pub(super) size: Vec<usize>,
    pub(super) stride: Vec<usize>,
}

/// Which dictionary of a checkpoint holds the weights.
#[derive(Clone, Debug, PartialEq, Eq, Default)]
pub enum Select {
    /// The root when it holds tensors directly; otherwise the sub-dictionary (at any depth) holding
    /// the most tensors (so `{"model": state_dict, "optimizer": ..., "epoch": 3}` gives the model).
    #[default]
    Auto,
    /// Every tensor of the whole object, named by the dotted path of dictionary keys.
    All,
    /// The sub-dictionary at this dotted key path (e.g. `"model"` or `"state_dict"`), or, when there is
    /// no such dictionary, the tensors whose dotted names start with `PREFIX.` (prefix removed), as in
    /// a flat state dict of a composite module (`matcher.input_proj.weight`).
    Prefix(String),
}

/// What a checkpoint holds besides the selected tensors (reported by tests and tools).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PtInfo {
    /// Dotted path of the selected dictionary ("" for the root).
    pub selected: String,
    /// Tensors outside the selected dictionary (names of the whole object).
    pub other_tensors: Vec<String>,
    /// Non-tensor entries of the selected dictionary (name and a short type).
    pub non_tensors: Vec<(String, String)>,
}

pub(super) fn key_string(arena: &[Node], k: Id) -> String {
    match &arena[k] {
        Node::Str(s) => s.clone(),
        Node::Int(i) => i.to_string(),
        Node::Bool(b) => b.to_string(),
        Node::Float(f) => f.to_string(),
        Node::None => "None".into(),
        _ => format!("<key {k}>"),
    }
}

pub(super) fn kind(n: &Node) -> String {
    match n {
        Node::None => "None".into(),
        Node::Bool(_) => "bool".into(),
        Node::Int(_) => "int".into(),
        Node::Float(_) => "float".into(),
        Node::Str(_) => "str".into(),
        Node::Bytes => "bytes".into(),
        Node::Tuple(_) => "tuple".into(),
        Node::List(_) => "list".into(),
        Node::Dict(_) => "dict".into(),
        Node::Global(m, n) => format!("{m}.{n}"),
        Node::Storage { .. } => "storage".into(),
        Node::Tensor { .. } => "tensor".into(),
        Node::Object { class } => class.clone(),
    }
}

/// Walks dictionaries (and lists/tuples by index) from `id`, collecting tensors and other leaves by
/// dotted name; bounded depth, each container visited once (cycles are cut).
pub(super) fn walk(
    arena: &[Node],
    id: Id,
    name: &str,
    depth: usize,
    seen: &mut Vec<bool>,
    out: &mut Vec<(String, Id)>,
) {
    if depth > MAX_DEPTH || seen[id] {
        return;
    }
    let join = |k: &str| {
        if name.is_empty() {
            k.to_string()
        } else {
            format!("{name}.{k}")
        }
    };
    match &arena[id] {
        Node::Dict(items) => {
            seen[id] = true;
            for &(k, v) in items {
                walk(arena, v, &join(&key_string(arena, k)), depth + 1, seen, out);
            }
        }
        Node::List(items) | Node::Tuple(items) if depth > 0 => {
            seen[id] = true;
            for (i, &v) in items.iter().enumerate() {
                walk(arena, v, &join(&i.to_string()), depth + 1, seen, out);
            }
        }
        _ => out.push((name.to_string(), id)),
    }
}

/// Finds the dictionary at a dotted key path.
pub(super) fn find_dict(arena: &[Node], root: Id, path: &str) -> Option<Id> {
    let mut cur = root;
    let mut rest = path;
    // keys may contain dots themselves: match the longest key that prefixes the remaining path
    for _ in 0..=MAX_DEPTH {
        if rest.is_empty() {
            return matches!(arena[cur], Node::Dict(_)).then_some(cur);
        }
        let Node::Dict(items) = &arena[cur] else {
            return None;
        };
        let mut best: Option<(usize, Id)> = None;
        for &(k, v) in items {
            let ks = key_string(arena, k);
            let fits = rest == ks
                || (rest.starts_with(&ks) && rest.as_bytes().get(ks.len()) == Some(&b'.'));
            if fits && best.is_none_or(|(l, _)| ks.len() > l) {
                best = Some((ks.len(), v));
            }
        }
        let (l, v) = best?;
        cur = v;
        rest = rest.get(l..).unwrap_or("").trim_start_matches('.');
    }
    None
}

pub(super) fn direct_tensors(arena: &[Node], id: Id) -> usize {
    match &arena[id] {
        Node::Dict(items) => items
            .iter()
            .filter(|(_, v)| matches!(arena[*v], Node::Tensor { .. }))
            .count(),
        _ => 0,
    }
}

/// The dictionary (and its dotted path) holding the most tensors directly, searched breadth-first.
pub(super) fn largest_dict(arena: &[Node], root: Id) -> (Id, String) {
    let mut best = (root, String::new(), direct_tensors(arena, root));
    let mut queue = vec![(root, String::new(), 0usize)];
    let mut seen = vec![false; arena.len()];
    while let Some((id, path, depth)) = queue.pop() {
        if depth > MAX_DEPTH || seen[id] {
            continue;
        }
        seen[id] = true;
        if let Node::Dict(items) = &arena[id] {
            let n = direct_tensors(arena, id);
            if n > best.2 || (n == best.2 && path.len() < best.1.len()) {
                best = (id, path.clone(), n);
            }
            for &(k, v) in items {
                if matches!(arena[v], Node::Dict(_)) {
                    let ks = key_string(arena, k);
                    let p = if path.is_empty() {
                        ks
                    } else {
                        format!("{path}.{ks}")
                    };
                    queue.push((v, p, depth + 1));
                }
            }
        }
    }
    (best.0, best.1)
}

/// The tensors of the dictionary that `select` picks in the unpickled object (`arena`, root
/// `root`), with their dotted names relative to it, and what the checkpoint holds besides them.
pub(super) fn select_tensors(
    path: &Path,
    arena: &[Node],
    root: Id,
    select: &Select,
) -> Result<(Vec<(String, TensorRef)>, PtInfo), WeightsError> {
    // a prefix of flat dotted names (`matcher.` in `{"matcher.x.weight": ...}`) rather than a nested dict
    let mut strip: Option<String> = None;
    let (sel_id, sel_path) = match select {
        Select::All => (root, String::new()),
        Select::Prefix(p) => match find_dict(arena, root, p) {
            Some(id) => (id, p.clone()),
            None => {
                strip = Some(format!("{p}."));
                (root, p.clone())
            }
        },
        Select::Auto => {
            if !matches!(arena[root], Node::Dict(_)) {
                return Err(WeightsError::Corrupt {
                    path: path.to_path_buf(),
                    format: "pytorch pickle",
                    msg: format!(
                        "the checkpoint holds a {}, not a dictionary of tensors",
                        kind(&arena[root])
                    ),
                });
            }
            if direct_tensors(arena, root) > 0 {
                (root, String::new())
            } else {
                largest_dict(arena, root)
            }
        }
    };

    let mut seen = vec![false; arena.len()];
    let mut leaves = Vec::new();
    walk(arena, sel_id, "", 0, &mut seen, &mut leaves);
    let mut outside = Vec::new();
    if let Some(pre) = &strip {
        let (inside, rest): (Vec<_>, Vec<_>) = leaves
            .into_iter()
            .partition(|(n, _)| n.starts_with(pre.as_str()));
        if inside.is_empty() {
            return Err(WeightsError::Missing {
                path: path.to_path_buf(),
                name: format!("{sel_path} (dictionary or name prefix of tensors)"),
            });
        }
        leaves = inside
            .into_iter()
            .map(|(n, i)| (n[pre.len()..].to_string(), i))
            .collect();
        outside = rest
            .into_iter()
            .filter(|(_, i)| matches!(arena[*i], Node::Tensor { .. }))
            .map(|(n, _)| n)
            .collect();
    }
    let mut info = PtInfo {
        selected: sel_path.clone(),
        other_tensors: outside,
        ..PtInfo::default()
    };
    let mut refs: Vec<(String, TensorRef)> = Vec::new();
    for (name, id) in leaves {
        match &arena[id] {
            Node::Tensor {
                storage,
                offset,
                size,
                stride,
            } => {
                let Node::Storage { dtype, key } = &arena[*storage] else {
                    continue;
                };
                refs.push((
                    name,
                    TensorRef {
                        dtype: dtype.clone(),
                        key: key.clone(),
                        offset: *offset,
                        size: size.clone(),
                        stride: stride.clone(),
                    },
                ));
            }
            other => info.non_tensors.push((name, kind(other))),
        }
    }
    if sel_id != root {
        let mut seen = vec![false; arena.len()];
        seen[sel_id] = true;
        let mut all = Vec::new();
        walk(arena, root, "", 0, &mut seen, &mut all);
        info.other_tensors = all
            .into_iter()
            .filter(|(_, i)| matches!(arena[*i], Node::Tensor { .. }))
            .map(|(n, _)| n)
            .collect();
    }
    Ok((refs, info))
}
