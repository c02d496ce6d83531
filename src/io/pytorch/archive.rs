//! The zip archive around the pickle: reading one member with a size cap, and the errors that name
//! the file, the member or the tensor.

use crate::io::weights::WeightsError;
use std::io::Read;
use std::path::Path;

pub(super) fn zip_err(path: &Path, msg: impl std::fmt::Display) -> WeightsError {
    WeightsError::Corrupt {
        path: path.to_path_buf(),
        format: "pytorch zip",
        msg: msg.to_string(),
    }
}

pub(super) fn storage_err(path: &Path, name: &str, msg: impl std::fmt::Display) -> WeightsError {
    WeightsError::Storage {
        path: path.to_path_buf(),
        name: name.to_string(),
        msg: msg.to_string(),
    }
}

/// Reads a member fully, refusing members larger than `limit` bytes.
pub(super) fn read_member<R: Read + std::io::Seek>(
    zip: &mut zip::ZipArchive<R>,
    path: &Path,
    member: &str,
    limit: u64,
) -> Result<Option<Vec<u8>>, WeightsError> {
    let f = match zip.by_name(member) {
        Ok(f) => f,
        Err(zip::result::ZipError::FileNotFound) => return Ok(None),
        Err(e) => return Err(zip_err(path, format!("member {member}: {e}"))),
    };
    let mut buf = Vec::new();
    f.take(limit + 1)
        .read_to_end(&mut buf)
        .map_err(|e| zip_err(path, format!("member {member}: {e}")))?;
    if buf.len() as u64 > limit {
        return Err(zip_err(
            path,
            format!("member {member} larger than the archive allows"),
        ));
    }
    Ok(Some(buf))
}

/// An opened checkpoint: its zip, the folder its members sit under and its byte order.
pub(super) struct Archive {
    zip: zip::ZipArchive<std::io::BufReader<std::fs::File>>,
    /// `ARCHIVE/` of `ARCHIVE/data.pkl` ("" for members at the root).
    prefix: String,
    /// The file's size in bytes (members are capped at 1024 times it).
    file_len: u64,
    /// The storages are big-endian (`ARCHIVE/byteorder` is `big`).
    pub(super) big_endian: bool,
}

impl Archive {
    /// Opens the checkpoint `path` and reads its pickle (the shortest `data.pkl` member) and its
    /// byte order.
    pub(super) fn open(path: &Path) -> Result<(Archive, Vec<u8>), WeightsError> {
        let file = std::fs::File::open(path).map_err(|e| WeightsError::Read {
            path: path.to_path_buf(),
            msg: e.to_string(),
        })?;
        let file_len = file.metadata().map(|m| m.len()).unwrap_or(u64::MAX);
        let mut zip =
            zip::ZipArchive::new(std::io::BufReader::new(file)).map_err(|e| zip_err(path, e))?;
        let mut names: Vec<String> = Vec::new();
        for n in zip.file_names() {
            names.push(n.map_err(|e| zip_err(path, e))?.to_string());
        }
        let pkl_name = names
            .into_iter()
            .filter(|n| n == "data.pkl" || n.ends_with("/data.pkl"))
            .min_by_key(|n| n.len())
            .ok_or_else(|| {
                zip_err(
                    path,
                    "no data.pkl member (not a torch.save zip checkpoint; legacy non-zip .pt files are not supported)",
                )
            })?;
        let prefix = pkl_name.strip_suffix("data.pkl").unwrap_or("").to_string();
        let pkl = read_member(&mut zip, path, &pkl_name, file_len.saturating_mul(1024))?
            .ok_or_else(|| zip_err(path, "data.pkl vanished"))?;
        let big_endian = match read_member(&mut zip, path, &format!("{prefix}byteorder"), 64)? {
            None => false,
            Some(b) => match std::str::from_utf8(&b).map(|s| s.trim()) {
                Ok("little") => false,
                Ok("big") => true,
                _ => return Err(zip_err(path, "byteorder is neither 'little' nor 'big'")),
            },
        };
        Ok((
            Archive {
                zip,
                prefix,
                file_len,
                big_endian,
            },
            pkl,
        ))
    }

    /// The bytes of storage `key` (member `ARCHIVE/data/KEY`), read for tensor `name`.
    pub(super) fn storage(
        &mut self,
        path: &Path,
        key: &str,
        name: &str,
    ) -> Result<Vec<u8>, WeightsError> {
        let member = format!("{}data/{}", self.prefix, key);
        read_member(
            &mut self.zip,
            path,
            &member,
            self.file_len.saturating_mul(1024),
        )?
        .ok_or_else(|| storage_err(path, name, format!("storage member {member} is missing")))
    }
}
