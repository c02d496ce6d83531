//! PyTorch zip checkpoints (`torch.save` since PyTorch 1.6, `_use_new_zipfile_serialization`).
//!
//! Layout of the archive (upstream: `torch/serialization.py`, `_save` / `_load`): a zip whose members
//! all sit under one folder `ARCHIVE/` (the file stem, or `archive`):
//! - `ARCHIVE/data.pkl`: a pickle (protocol 2) of the saved object, usually an `OrderedDict` of
//!   tensors (a state dict), possibly nested (`{"model": state_dict, "optimizer": ...}`);
//! - `ARCHIVE/data/KEY`: the raw bytes of each storage, referenced from the pickle by persistent ids
//!   `("storage", torch.FloatStorage, "KEY", "cpu", numel)`;
//! - `ARCHIVE/byteorder` (`little` or `big`, absent in older files: little) and `ARCHIVE/version`.
//!
//! Tensors are pickled as `torch._utils._rebuild_tensor_v2(storage, storage_offset, size, stride,
//! requires_grad, backward_hooks)`; element (i_0, ..., i_{n-1}) is storage element
//! `offset + sum_k i_k stride_k`, which [`read_pt`] honours (views, transposes, shared storages).
//!
//! The pickle machine here implements the opcodes such files use (see [`Op`]); objects are kept in a
//! flat arena, so aliasing through the memo behaves as in Python and malicious nesting or cycles
//! cannot overflow the stack. Anything outside this subset is a typed error, never a panic and never
//! code execution: only the known callables above are interpreted, every other `GLOBAL` becomes an
//! inert record.
//!
//! Files: `archive` (the zip members), `pickle` (the pickle machine), `select` (which dictionary
//! holds the weights, and their names), `gather` (a tensor from its storage bytes, contiguous or
//! strided); this file reads a checkpoint with them ([`read_pt`]).

mod archive;
mod gather;
mod pickle;
mod select;
#[cfg(test)]
mod tests;

pub use pickle::{Op, StorageDtype};
pub use select::{PtInfo, Select};

use crate::io::npz::NdArray;
use crate::io::weights::WeightsError;
use archive::Archive;
use gather::read_tensor;
use pickle::Machine;
use select::select_tensors;
use std::collections::{BTreeMap, HashMap};
use std::path::Path;

/// Reads the tensors of a PyTorch zip checkpoint, selecting the weights dictionary with `select`.
/// Tensor names are the dotted key paths relative to the selected dictionary.
pub fn read_pt(
    path: &Path,
    select: &Select,
) -> Result<(BTreeMap<String, NdArray>, PtInfo), WeightsError> {
    let (mut archive, pkl) = Archive::open(path)?;
    let mut m = Machine {
        path,
        data: &pkl,
        pos: 0,
        arena: Vec::new(),
        stack: Vec::new(),
        marks: Vec::new(),
        memo: HashMap::new(),
    };
    let root = m.run()?;
    let arena = m.arena;

    let (refs, info) = select_tensors(path, &arena, root, select)?;

    let mut storages: HashMap<String, Vec<u8>> = HashMap::new();
    let mut tensors = BTreeMap::new();
    for (name, t) in refs {
        let dtype = t
            .dtype
            .clone()
            .map_err(|cls| WeightsError::UnsupportedDtype {
                path: path.to_path_buf(),
                name: name.clone(),
                dtype: cls,
            })?;
        if !storages.contains_key(&t.key) {
            let bytes = archive.storage(path, &t.key, &name)?;
            storages.insert(t.key.clone(), bytes);
        }
        let arr = read_tensor(
            path,
            &name,
            &t,
            dtype,
            &storages[&t.key],
            archive.big_endian,
        )?;
        tensors.insert(name, arr);
    }
    Ok((tensors, info))
}
