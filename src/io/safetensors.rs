//! `.safetensors` files (huggingface/safetensors format, read and written).
//!
//! Layout: an 8-byte little-endian unsigned header length `n`, then `n` bytes of JSON mapping each
//! tensor name to `{"dtype": "F32", "shape": [..], "data_offsets": [begin, end]}` (plus an optional
//! `"__metadata__"` map of strings), then the data: each tensor's row-major little-endian bytes at
//! `[begin, end)` relative to the start of the data section. Dtypes read: F64, F32, F16, BF16
//! (widened exactly to f32), I64, I32, I16, I8, U8, U16, U32, U64, BOOL.
//!
//! Checks on read: header length within the file, valid JSON object, known dtype, `end - begin` equal
//! to the element count times the element size, offsets inside the data section.

use super::npz::{decode_elements, Data, NdArray};
use super::weights::WeightsError;
use std::collections::BTreeMap;
use std::path::Path;

fn corrupt(path: &Path, msg: impl Into<String>) -> WeightsError {
    WeightsError::Corrupt {
        path: path.to_path_buf(),
        format: "safetensors",
        msg: msg.into(),
    }
}

fn elem_size(dtype: &str) -> Option<usize> {
    Some(match dtype {
        "F64" | "I64" | "U64" => 8,
        "F32" | "I32" | "U32" => 4,
        "F16" | "BF16" | "I16" | "U16" => 2,
        "I8" | "U8" | "BOOL" => 1,
        _ => return None,
    })
}

fn decode(dtype: &str, b: &[u8]) -> Data {
    match dtype {
        "F64" => Data::F64(decode_elements(b, f64::from_le_bytes)),
        "F32" => Data::F32(decode_elements(b, f32::from_le_bytes)),
        "F16" => Data::F16(decode_elements(b, u16::from_le_bytes)),
        "BF16" => Data::F32(
            b.chunks_exact(2)
                .map(|c| f32::from_bits((u16::from_le_bytes([c[0], c[1]]) as u32) << 16))
                .collect(),
        ),
        "I64" => Data::I64(decode_elements(b, i64::from_le_bytes)),
        "I32" => Data::I32(decode_elements(b, i32::from_le_bytes)),
        "I16" => Data::I16(decode_elements(b, i16::from_le_bytes)),
        "I8" => Data::I8(decode_elements(b, i8::from_le_bytes)),
        "U8" => Data::U8(b.to_vec()),
        "U16" => Data::U16(decode_elements(b, u16::from_le_bytes)),
        "U32" => Data::U32(decode_elements(b, u32::from_le_bytes)),
        "U64" => Data::U64(decode_elements(b, u64::from_le_bytes)),
        _ => Data::Bool(b.iter().map(|&x| x != 0).collect()),
    }
}

/// Parses safetensors bytes; `path` labels errors.
pub fn parse_safetensors(
    bytes: &[u8],
    path: &Path,
) -> Result<BTreeMap<String, NdArray>, WeightsError> {
    if bytes.len() < 8 {
        return Err(corrupt(
            path,
            format!(
                "{} bytes: shorter than the 8-byte header length",
                bytes.len()
            ),
        ));
    }
    let mut l = [0u8; 8];
    l.copy_from_slice(&bytes[..8]);
    let n = u64::from_le_bytes(l);
    let rest = (bytes.len() - 8) as u64;
    if n > rest {
        return Err(corrupt(
            path,
            format!("header length {n} exceeds the {rest} bytes after it"),
        ));
    }
    let n = n as usize;
    let header: serde_json::Value = serde_json::from_slice(&bytes[8..8 + n])
        .map_err(|e| corrupt(path, format!("header is not valid JSON: {e}")))?;
    let obj = header
        .as_object()
        .ok_or_else(|| corrupt(path, "header is not a JSON object"))?;
    let data = &bytes[8 + n..];
    let mut out = BTreeMap::new();
    for (name, entry) in obj {
        if name == "__metadata__" {
            continue;
        }
        let bad = |msg: String| WeightsError::Storage {
            path: path.to_path_buf(),
            name: name.clone(),
            msg,
        };
        let dtype = entry
            .get("dtype")
            .and_then(|d| d.as_str())
            .ok_or_else(|| bad("no dtype".into()))?;
        let es = elem_size(dtype).ok_or_else(|| WeightsError::UnsupportedDtype {
            path: path.to_path_buf(),
            name: name.clone(),
            dtype: dtype.to_string(),
        })?;
        let shape: Vec<usize> = entry
            .get("shape")
            .and_then(|s| s.as_array())
            .ok_or_else(|| bad("no shape".into()))?
            .iter()
            .map(|v| v.as_u64().and_then(|v| usize::try_from(v).ok()))
            .collect::<Option<Vec<usize>>>()
            .ok_or_else(|| bad("shape entries must be non-negative integers".into()))?;
        let offs: Vec<usize> = entry
            .get("data_offsets")
            .and_then(|s| s.as_array())
            .filter(|a| a.len() == 2)
            .ok_or_else(|| bad("data_offsets must be [begin, end]".into()))?
            .iter()
            .map(|v| v.as_u64().and_then(|v| usize::try_from(v).ok()))
            .collect::<Option<Vec<usize>>>()
            .ok_or_else(|| bad("data_offsets must be non-negative integers".into()))?;
        let (b, e) = (offs[0], offs[1]);
        let count = shape
            .iter()
            .try_fold(1usize, |a, &s| a.checked_mul(s))
            .ok_or_else(|| bad("element count overflows".into()))?;
        if e < b || e > data.len() {
            return Err(bad(format!(
                "data [{b}, {e}) outside the {} data bytes",
                data.len()
            )));
        }
        if Some(e - b) != count.checked_mul(es) {
            return Err(bad(format!(
                "{} bytes for shape {shape:?} of {dtype} ({es} bytes each)",
                e - b
            )));
        }
        out.insert(
            name.clone(),
            NdArray {
                shape,
                data: decode(dtype, &data[b..e]),
            },
        );
    }
    Ok(out)
}

/// Reads a `.safetensors` file.
pub fn read_safetensors(path: &Path) -> Result<BTreeMap<String, NdArray>, WeightsError> {
    let bytes = std::fs::read(path).map_err(|e| WeightsError::Read {
        path: path.to_path_buf(),
        msg: e.to_string(),
    })?;
    parse_safetensors(&bytes, path)
}

/// Serialises tensors (sorted by name, data in that order, header padded with spaces to a multiple
/// of 8 bytes as the reference writer does). F16 data are written as F16.
pub fn to_safetensors_bytes(tensors: &BTreeMap<String, NdArray>) -> Vec<u8> {
    let mut header = serde_json::Map::new();
    let mut body: Vec<u8> = Vec::new();
    for (name, a) in tensors {
        let begin = body.len();
        a.data.extend_le_bytes(&mut body);
        let dtype = match &a.data {
            Data::F64(_) => "F64",
            Data::F32(_) => "F32",
            Data::F16(_) => "F16",
            Data::U16(_) => "U16",
            Data::I64(_) => "I64",
            Data::I32(_) => "I32",
            Data::I16(_) => "I16",
            Data::I8(_) => "I8",
            Data::U8(_) => "U8",
            Data::U32(_) => "U32",
            Data::U64(_) => "U64",
            Data::Bool(_) => "BOOL",
        };
        header.insert(
            name.clone(),
            serde_json::json!({"dtype": dtype, "shape": a.shape, "data_offsets": [begin, body.len()]}),
        );
    }
    let mut h = serde_json::Value::Object(header).to_string().into_bytes();
    while !h.len().is_multiple_of(8) {
        h.push(b' ');
    }
    let mut out = Vec::with_capacity(8 + h.len() + body.len());
    out.extend_from_slice(&(h.len() as u64).to_le_bytes());
    out.extend_from_slice(&h);
    out.extend_from_slice(&body);
    out
}

/// Writes tensors as a `.safetensors` file atomically.
pub fn write_safetensors(
    path: &Path,
    tensors: &BTreeMap<String, NdArray>,
) -> Result<(), WeightsError> {
    crate::util::atomic::write_atomic(path, &to_safetensors_bytes(tensors)).map_err(|e| {
        WeightsError::Read {
            path: path.to_path_buf(),
            msg: format!("cannot write: {e}"),
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bf16_widens_exactly_and_bad_lengths_are_errors() {
        let p = Path::new("mem.safetensors");
        let mut h = br#"{"x":{"dtype":"BF16","shape":[2],"data_offsets":[0,4]}}"#.to_vec();
        while !h.len().is_multiple_of(8) {
            h.push(b' ');
        }
        let mut b = (h.len() as u64).to_le_bytes().to_vec();
        b.extend_from_slice(&h);
        // 1.0 = 0x3f80, -2.5 = 0xc020 in bfloat16
        b.extend_from_slice(&[0x80, 0x3f, 0x20, 0xc0]);
        let t = parse_safetensors(&b, p).unwrap();
        assert_eq!(t["x"].to_f64_vec(), vec![1.0, -2.5]);
        b.pop();
        assert!(matches!(
            parse_safetensors(&b, p),
            Err(WeightsError::Storage { .. })
        ));
        assert!(matches!(
            parse_safetensors(&b[..5], p),
            Err(WeightsError::Corrupt { .. })
        ));
    }
}
