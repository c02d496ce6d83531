//! Reading a tensor from its storage bytes: a contiguous run decoded at once, or a strided view
//! (offset and strides, shared storages, stride-0 expansions up to a cap) gathered element by
//! element, in the storage's byte order.

use super::archive::storage_err;
use super::pickle::StorageDtype;
use super::select::TensorRef;
use crate::io::npz::NdArray;
use crate::io::npz::{decode_elements, Data};
use crate::io::weights::WeightsError;
use std::path::Path;

/// Cap on tensor elements relative to the storage (stride-0 expansions), against allocation bombs.
pub(super) const MAX_EXPANSION: usize = 64;

/// Decodes `n` elements at element indices `idx` of a storage's bytes into an [`NdArray`].
pub(super) fn gather(
    dtype: StorageDtype,
    bytes: &[u8],
    big_endian: bool,
    shape: &[usize],
    idx: &[usize],
) -> NdArray {
    let es = dtype.size();
    let el = |i: usize| -> [u8; 8] {
        let mut a = [0u8; 8];
        a[..es].copy_from_slice(&bytes[i * es..(i + 1) * es]);
        if big_endian {
            a[..es].reverse();
        }
        a
    };
    macro_rules! conv {
        ($t:ty, $n:expr) => {
            idx.iter()
                .map(|&i| {
                    let a = el(i);
                    let mut b = [0u8; $n];
                    b.copy_from_slice(&a[..$n]);
                    <$t>::from_le_bytes(b)
                })
                .collect()
        };
    }
    let data = match dtype {
        StorageDtype::F64 => Data::F64(conv!(f64, 8)),
        StorageDtype::F32 => Data::F32(conv!(f32, 4)),
        StorageDtype::F16 => Data::F16(conv!(u16, 2)),
        // bfloat16 is the upper half of an f32: widening is exact
        StorageDtype::BF16 => Data::F32(
            idx.iter()
                .map(|&i| {
                    let a = el(i);
                    f32::from_bits((u16::from_le_bytes([a[0], a[1]]) as u32) << 16)
                })
                .collect(),
        ),
        StorageDtype::I64 => Data::I64(conv!(i64, 8)),
        StorageDtype::I32 => Data::I32(conv!(i32, 4)),
        StorageDtype::I16 => Data::I16(conv!(i16, 2)),
        StorageDtype::I8 => Data::I8(conv!(i8, 1)),
        StorageDtype::U8 => Data::U8(conv!(u8, 1)),
        StorageDtype::Bool => Data::Bool(idx.iter().map(|&i| el(i)[0] != 0).collect()),
    };
    NdArray {
        shape: shape.to_vec(),
        data,
    }
}

/// Decodes a contiguous run of storage bytes (the common case: a tensor that owns its storage or a
/// contiguous slice of it) without building an index list.
pub(super) fn decode_run(
    dtype: StorageDtype,
    b: &[u8],
    big_endian: bool,
    shape: &[usize],
) -> NdArray {
    macro_rules! conv {
        ($t:ty, $n:expr) => {
            if big_endian {
                decode_elements(b, <$t>::from_be_bytes)
            } else {
                decode_elements(b, <$t>::from_le_bytes)
            }
        };
    }
    let data = match dtype {
        StorageDtype::F64 => Data::F64(conv!(f64, 8)),
        StorageDtype::F32 => Data::F32(conv!(f32, 4)),
        StorageDtype::F16 => Data::F16(conv!(u16, 2)),
        StorageDtype::BF16 => {
            let bits: Vec<u16> = conv!(u16, 2);
            Data::F32(
                bits.into_iter()
                    .map(|h| f32::from_bits((h as u32) << 16))
                    .collect(),
            )
        }
        StorageDtype::I64 => Data::I64(conv!(i64, 8)),
        StorageDtype::I32 => Data::I32(conv!(i32, 4)),
        StorageDtype::I16 => Data::I16(conv!(i16, 2)),
        StorageDtype::I8 => Data::I8(conv!(i8, 1)),
        StorageDtype::U8 => Data::U8(b.to_vec()),
        StorageDtype::Bool => Data::Bool(b.iter().map(|&x| x != 0).collect()),
    };
    NdArray {
        shape: shape.to_vec(),
        data,
    }
}

/// Whether a view with these sizes and strides is row-major contiguous (dimensions of size 1 may
/// have any stride).
pub(super) fn is_contiguous(size: &[usize], stride: &[usize]) -> bool {
    let mut expect = 1usize;
    for (&s, &st) in size.iter().zip(stride).rev() {
        if s != 1 && st != expect {
            return false;
        }
        expect = expect.saturating_mul(s);
    }
    true
}

/// Storage element indices of a strided view, in row-major order of `size`; checked against the
/// storage length and the expansion cap.
pub(super) fn strided_indices(
    offset: usize,
    size: &[usize],
    stride: &[usize],
    storage_len: usize,
) -> Result<Vec<usize>, String> {
    let mut n: usize = 1;
    for &s in size {
        n = n.checked_mul(s).ok_or("element count overflows")?;
    }
    if n == 0 {
        return Ok(Vec::new());
    }
    let mut last = offset;
    for (&s, &st) in size.iter().zip(stride) {
        last = (s - 1)
            .checked_mul(st)
            .and_then(|v| last.checked_add(v))
            .ok_or("strided extent overflows")?;
    }
    if last >= storage_len {
        return Err(format!(
            "view (offset {offset}, size {size:?}, stride {stride:?}) reaches element {last} of a storage of {storage_len}"
        ));
    }
    if n > storage_len.max(1).saturating_mul(MAX_EXPANSION) {
        return Err(format!("{n} elements from a storage of {storage_len}"));
    }
    let mut out = Vec::with_capacity(n);
    let mut ix = vec![0usize; size.len()];
    let mut cur = offset;
    for _ in 0..n {
        out.push(cur);
        for d in (0..size.len()).rev() {
            ix[d] += 1;
            cur += stride[d];
            if ix[d] < size[d] {
                break;
            }
            cur -= stride[d] * size[d];
            ix[d] = 0;
        }
    }
    Ok(out)
}

/// Tensor `name` (the view `t`, of element type `dtype`) from the bytes of its storage.
pub(super) fn read_tensor(
    path: &Path,
    name: &str,
    t: &TensorRef,
    dtype: StorageDtype,
    bytes: &[u8],
    big_endian: bool,
) -> Result<NdArray, WeightsError> {
    if !bytes.len().is_multiple_of(dtype.size()) {
        return Err(storage_err(
            path,
            name,
            format!(
                "storage {} has {} bytes, not a multiple of {}",
                t.key,
                bytes.len(),
                dtype.size()
            ),
        ));
    }
    let storage_len = bytes.len() / dtype.size();
    let arr = if is_contiguous(&t.size, &t.stride) {
        let n = t.size.iter().try_fold(1usize, |a, &s| a.checked_mul(s));
        let range = n
            .and_then(|n| t.offset.checked_add(n))
            .filter(|&end| end <= storage_len)
            .map(|end| (t.offset * dtype.size(), end * dtype.size()));
        let (b, e) = range.ok_or_else(|| {
            storage_err(
                path,
                name,
                format!(
                    "contiguous view (offset {}, size {:?}) beyond a storage of {storage_len}",
                    t.offset, t.size
                ),
            )
        })?;
        decode_run(dtype, &bytes[b..e], big_endian, &t.size)
    } else {
        let idx = strided_indices(t.offset, &t.size, &t.stride, storage_len)
            .map_err(|msg| storage_err(path, name, msg))?;
        gather(dtype, bytes, big_endian, &t.size, &idx)
    };
    Ok(arr)
}
