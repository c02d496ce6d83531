//! Numpy `.npz` archives (a zip of `.npy` files), read and written.
//!
//! Reading uses npyz's `.npy` parser for each member; writing emits `.npy` format 1.0 (little-endian,
//! C order) members into a stored (uncompressed) zip, which `numpy.load` reads. Fortran-order arrays
//! are transposed to C order on read, so every [`NdArray`] is row-major.

use std::collections::BTreeMap;
use std::io::{Read, Write};
use std::path::{Path, PathBuf};

/// Errors of the npz reader and writer; each names the file and, where known, the array.
#[derive(Debug, thiserror::Error)]
pub enum NpzError {
    #[error("{path}: cannot open: {source}")]
    Open {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: not a valid zip archive: {msg}")]
    Zip { path: PathBuf, msg: String },
    #[error("{path}: array '{name}': malformed .npy member: {msg}")]
    Npy {
        path: PathBuf,
        name: String,
        msg: String,
    },
    #[error("{path}: array '{name}': unsupported dtype {dtype}")]
    DType {
        path: PathBuf,
        name: String,
        dtype: String,
    },
    #[error("{path}: missing array '{name}' (present: {present})")]
    Missing {
        path: PathBuf,
        name: String,
        present: String,
    },
    #[error("{path}: array '{name}' has shape {got:?}, expected {expected}")]
    Shape {
        path: PathBuf,
        name: String,
        got: Vec<usize>,
        expected: String,
    },
    #[error("{path}: array '{name}' holds {got}, expected {expected}")]
    Kind {
        path: PathBuf,
        name: String,
        got: &'static str,
        expected: &'static str,
    },
    #[error("an array of shape {shape:?} holds {expected} values, not {got}")]
    Length {
        shape: Vec<usize>,
        expected: usize,
        got: usize,
    },
    #[error("{path}: cannot write: {source}")]
    Write {
        path: PathBuf,
        source: std::io::Error,
    },
}

/// The elements of `b` as consecutive `N`-byte groups, each decoded by `f` (e.g.
/// `f32::from_le_bytes`); a trailing partial group is ignored.
pub fn decode_elements<const N: usize, T>(b: &[u8], f: fn([u8; N]) -> T) -> Vec<T> {
    b.chunks_exact(N)
        .map(|c| {
            let mut a = [0u8; N];
            a.copy_from_slice(c);
            f(a)
        })
        .collect()
}

/// The element data of an array, in the dtype it was stored with.
#[derive(Clone, Debug, PartialEq)]
pub enum Data {
    F64(Vec<f64>),
    F32(Vec<f32>),
    F16(Vec<u16>),
    I64(Vec<i64>),
    I32(Vec<i32>),
    I16(Vec<i16>),
    I8(Vec<i8>),
    U8(Vec<u8>),
    U16(Vec<u16>),
    U32(Vec<u32>),
    U64(Vec<u64>),
    Bool(Vec<bool>),
}

impl Data {
    /// The numpy name of the dtype ("float64", ...).
    pub fn dtype_name(&self) -> &'static str {
        match self {
            Data::F64(_) => "float64",
            Data::F32(_) => "float32",
            Data::F16(_) => "float16",
            Data::I64(_) => "int64",
            Data::I32(_) => "int32",
            Data::I16(_) => "int16",
            Data::I8(_) => "int8",
            Data::U8(_) => "uint8",
            Data::U16(_) => "uint16",
            Data::U32(_) => "uint32",
            Data::U64(_) => "uint64",
            Data::Bool(_) => "bool",
        }
    }

    /// Appends the elements to `out` as little-endian bytes (`bool` as 0 / 1), the layout of npy
    /// and safetensors data.
    pub fn extend_le_bytes(&self, out: &mut Vec<u8>) {
        macro_rules! le {
            ($v:expr) => {
                $v.iter()
                    .for_each(|x| out.extend_from_slice(&x.to_le_bytes()))
            };
        }
        match self {
            Data::F64(v) => le!(v),
            Data::F32(v) => le!(v),
            Data::F16(v) | Data::U16(v) => le!(v),
            Data::I64(v) => le!(v),
            Data::I32(v) => le!(v),
            Data::I16(v) => le!(v),
            Data::I8(v) => le!(v),
            Data::U8(v) => out.extend_from_slice(v),
            Data::U32(v) => le!(v),
            Data::U64(v) => le!(v),
            Data::Bool(v) => out.extend(v.iter().map(|&x| x as u8)),
        }
    }

    fn len(&self) -> usize {
        match self {
            Data::F64(v) => v.len(),
            Data::F32(v) => v.len(),
            Data::F16(v) | Data::U16(v) => v.len(),
            Data::I64(v) => v.len(),
            Data::I32(v) => v.len(),
            Data::I16(v) => v.len(),
            Data::I8(v) => v.len(),
            Data::U8(v) => v.len(),
            Data::U32(v) => v.len(),
            Data::U64(v) => v.len(),
            Data::Bool(v) => v.len(),
        }
    }
}

/// IEEE half to f64 (exact).
pub fn f16_to_f64(h: u16) -> f64 {
    let sign = if h & 0x8000 != 0 { -1.0 } else { 1.0 };
    let exp = ((h >> 10) & 0x1f) as i32;
    let frac = (h & 0x3ff) as f64;
    match exp {
        0 => sign * frac * 2f64.powi(-24),
        31 => {
            if frac == 0.0 {
                sign * f64::INFINITY
            } else {
                f64::NAN
            }
        }
        e => sign * (1.0 + frac / 1024.0) * 2f64.powi(e - 15),
    }
}

/// A dense row-major n-dimensional array with its shape; the number of values always equals the
/// product of the shape (the constructors check it, the accessors cannot change it).
#[derive(Clone, Debug, PartialEq)]
pub struct NdArray {
    // `pub(crate)` for the Python bindings' zero-copy decode; everything else goes through the
    // checked constructors and the accessors.
    pub(crate) shape: Vec<usize>,
    pub(crate) data: Data,
}

/// `match $data` with every integer (and bool, as 0 / 1) variant of [`Data`] converted element by
/// element with `as $t`, and the given arms for the floating-point variants.
macro_rules! integers_as {
    ($data:expr, $t:ty, $($float_arms:tt)+) => {
        match $data {
            Data::I64(v) => v.iter().map(|&x| x as $t).collect(),
            Data::I32(v) => v.iter().map(|&x| x as $t).collect(),
            Data::I16(v) => v.iter().map(|&x| x as $t).collect(),
            Data::I8(v) => v.iter().map(|&x| x as $t).collect(),
            Data::U8(v) => v.iter().map(|&x| x as $t).collect(),
            Data::U16(v) => v.iter().map(|&x| x as $t).collect(),
            Data::U32(v) => v.iter().map(|&x| x as $t).collect(),
            Data::U64(v) => v.iter().map(|&x| x as $t).collect(),
            Data::Bool(v) => v.iter().map(|&x| u8::from(x) as $t).collect(),
            $($float_arms)+
        }
    };
}

impl NdArray {
    /// An array of `data` with `shape`; errors when `data` does not hold the product of `shape`
    /// values.
    pub fn new(shape: Vec<usize>, data: Data) -> Result<Self, NpzError> {
        let expected = shape.iter().product::<usize>();
        if expected != data.len() {
            return Err(NpzError::Length {
                shape,
                expected,
                got: data.len(),
            });
        }
        Ok(NdArray { shape, data })
    }

    /// The typed constructors' shared check: a length that does not match is the caller's bug.
    fn wrap(shape: &[usize], data: Data) -> Self {
        NdArray::new(shape.to_vec(), data).unwrap_or_else(|e| panic!("NdArray: {e}"))
    }

    /// Wraps `f64` data; `data.len()` must equal the product of `shape` (panics otherwise).
    pub fn f64(shape: &[usize], data: Vec<f64>) -> Self {
        NdArray::wrap(shape, Data::F64(data))
    }
    /// Wraps `f32` data (panics on a length that does not match `shape`).
    pub fn f32(shape: &[usize], data: Vec<f32>) -> Self {
        NdArray::wrap(shape, Data::F32(data))
    }
    /// Wraps `i64` data (panics on a length that does not match `shape`).
    pub fn i64(shape: &[usize], data: Vec<i64>) -> Self {
        NdArray::wrap(shape, Data::I64(data))
    }
    /// Wraps `u8` data (panics on a length that does not match `shape`).
    pub fn u8(shape: &[usize], data: Vec<u8>) -> Self {
        NdArray::wrap(shape, Data::U8(data))
    }
    /// Wraps `bool` data (panics on a length that does not match `shape`).
    pub fn bool(shape: &[usize], data: Vec<bool>) -> Self {
        NdArray::wrap(shape, Data::Bool(data))
    }

    /// The shape, outermost dimension first.
    pub fn shape(&self) -> &[usize] {
        &self.shape
    }

    /// The values, row-major, in their stored dtype.
    pub fn data(&self) -> &Data {
        &self.data
    }

    /// The values of a float64 array, to change in place (`None` for another dtype).
    pub fn f64_mut(&mut self) -> Option<&mut [f64]> {
        match &mut self.data {
            Data::F64(v) => Some(v),
            _ => None,
        }
    }

    /// The shape and the values, taken apart.
    pub fn into_parts(self) -> (Vec<usize>, Data) {
        (self.shape, self.data)
    }

    /// Number of elements.
    pub fn len(&self) -> usize {
        self.data.len()
    }

    /// Whether the array has no elements.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Whether the data are floating point (f16, f32, f64).
    pub fn is_float(&self) -> bool {
        matches!(self.data, Data::F64(_) | Data::F32(_) | Data::F16(_))
    }

    /// All elements widened to `f64` (exact for every stored type but 64-bit integers beyond 2^53).
    pub fn to_f64_vec(&self) -> Vec<f64> {
        integers_as!(&self.data, f64,
            Data::F64(v) => v.clone(),
            Data::F32(v) => v.iter().map(|&x| x as f64).collect(),
            Data::F16(v) => v.iter().map(|&x| f16_to_f64(x)).collect(),
        )
    }

    /// Integer elements as `i64`; `None` for floating-point data.
    pub fn to_i64_vec(&self) -> Option<Vec<i64>> {
        Some(integers_as!(&self.data, i64,
            Data::F64(_) | Data::F32(_) | Data::F16(_) => return None,
        ))
    }

    /// As an ndarray of `f64` with this shape.
    pub fn to_ndarray_f64(&self) -> ndarray::ArrayD<f64> {
        ndarray::ArrayD::from_shape_vec(ndarray::IxDyn(&self.shape), self.to_f64_vec())
            .expect("NdArray invariant: data length equals shape product")
    }

    /// From an ndarray of `f64` (any layout; stored row-major).
    pub fn from_ndarray_f64(a: &ndarray::ArrayD<f64>) -> Self {
        NdArray::f64(a.shape(), a.iter().copied().collect())
    }

    fn npy_descr(&self) -> &'static str {
        match self.data {
            Data::F64(_) => "<f8",
            Data::F32(_) => "<f4",
            Data::F16(_) => "<f2",
            Data::I64(_) => "<i8",
            Data::I32(_) => "<i4",
            Data::I16(_) => "<i2",
            Data::I8(_) => "|i1",
            Data::U8(_) => "|u1",
            Data::U16(_) => "<u2",
            Data::U32(_) => "<u4",
            Data::U64(_) => "<u8",
            Data::Bool(_) => "|b1",
        }
    }

    /// Serialises as a `.npy` (format 1.0) byte stream.
    pub fn to_npy_bytes(&self) -> Vec<u8> {
        let shape = match self.shape.len() {
            0 => "()".to_string(),
            1 => format!("({},)", self.shape[0]),
            _ => format!(
                "({})",
                self.shape
                    .iter()
                    .map(|s| s.to_string())
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        };
        let mut header = format!(
            "{{'descr': '{}', 'fortran_order': False, 'shape': {}, }}",
            self.npy_descr(),
            shape
        );
        // magic (6) + version (2) + header len (2) + header + '\n' must be a multiple of 64
        let unpadded = 10 + header.len() + 1;
        let pad = (64 - unpadded % 64) % 64;
        header.push_str(&" ".repeat(pad));
        header.push('\n');
        let mut out = Vec::with_capacity(10 + header.len() + self.len() * 8);
        out.extend_from_slice(b"\x93NUMPY\x01\x00");
        out.extend_from_slice(&(header.len() as u16).to_le_bytes());
        out.extend_from_slice(header.as_bytes());
        self.data.extend_le_bytes(&mut out);
        out
    }
}

fn c_order_from_fortran<T: Clone>(v: Vec<T>, shape: &[usize]) -> Vec<T> {
    if shape.len() < 2 {
        return v;
    }
    let n = v.len();
    let mut out = Vec::with_capacity(n);
    // Fortran strides: stride[0] = 1, stride[i] = stride[i-1] * shape[i-1]
    let mut fstride = vec![1usize; shape.len()];
    for i in 1..shape.len() {
        fstride[i] = fstride[i - 1] * shape[i - 1];
    }
    let mut idx = vec![0usize; shape.len()];
    for _ in 0..n {
        let off: usize = idx.iter().zip(&fstride).map(|(i, s)| i * s).sum();
        out.push(v[off].clone());
        for d in (0..shape.len()).rev() {
            idx[d] += 1;
            if idx[d] < shape[d] {
                break;
            }
            idx[d] = 0;
        }
    }
    out
}

/// Parses one `.npy` byte stream. `path` and `name` only label errors.
pub fn parse_npy(bytes: &[u8], path: &Path, name: &str) -> Result<NdArray, NpzError> {
    let npy_err = |msg: String| NpzError::Npy {
        path: path.to_path_buf(),
        name: name.to_string(),
        msg,
    };
    let file = npyz::NpyFile::new(bytes).map_err(|e| npy_err(e.to_string()))?;
    let shape: Vec<usize> = file.shape().iter().map(|&s| s as usize).collect();
    let fortran = matches!(file.order(), npyz::Order::Fortran);
    let dtype = file.dtype();
    let descr = dtype.descr();
    let expected: usize = shape.iter().product();
    macro_rules! read {
        ($t:ty, $variant:ident) => {{
            let v: Vec<$t> = file.into_vec::<$t>().map_err(|e| npy_err(e.to_string()))?;
            if v.len() != expected {
                return Err(npy_err(format!("{} values for shape {:?}", v.len(), shape)));
            }
            let v = if fortran {
                c_order_from_fortran(v, &shape)
            } else {
                v
            };
            Data::$variant(v)
        }};
    }
    let data = match descr.trim_matches('\'').trim_start_matches(['<', '|', '=']) {
        "f8" => read!(f64, F64),
        "f4" => read!(f32, F32),
        "f2" => {
            // npyz has no half type: read the raw little-endian words
            let v: Vec<u16> = {
                let hdr_len = bytes.len().saturating_sub(expected * 2);
                let body = &bytes[hdr_len..];
                if body.len() != expected * 2 {
                    return Err(npy_err("truncated float16 data".into()));
                }
                body.chunks_exact(2)
                    .map(|c| u16::from_le_bytes([c[0], c[1]]))
                    .collect()
            };
            let v = if fortran {
                c_order_from_fortran(v, &shape)
            } else {
                v
            };
            Data::F16(v)
        }
        "i8" => read!(i64, I64),
        "i4" => read!(i32, I32),
        "i2" => read!(i16, I16),
        "i1" => read!(i8, I8),
        "u1" => read!(u8, U8),
        "u2" => read!(u16, U16),
        "u4" => read!(u32, U32),
        "u8" => read!(u64, U64),
        "b1" => read!(bool, Bool),
        _ => {
            return Err(NpzError::DType {
                path: path.to_path_buf(),
                name: name.to_string(),
                dtype: descr,
            })
        }
    };
    Ok(NdArray { shape, data })
}

/// A whole `.npz` archive in memory, by array name (member name without `.npy`), sorted by name.
#[derive(Clone, Debug, Default)]
pub struct Npz {
    pub path: PathBuf,
    pub arrays: BTreeMap<String, NdArray>,
}

impl Npz {
    /// Reads every array of the archive at `path`.
    pub fn read(path: &Path) -> Result<Npz, NpzError> {
        let file = std::fs::File::open(path).map_err(|source| NpzError::Open {
            path: path.to_path_buf(),
            source,
        })?;
        let mut zip =
            zip::ZipArchive::new(std::io::BufReader::new(file)).map_err(|e| NpzError::Zip {
                path: path.to_path_buf(),
                msg: e.to_string(),
            })?;
        let mut arrays = BTreeMap::new();
        for i in 0..zip.len() {
            let mut member = zip.by_index(i).map_err(|e| NpzError::Zip {
                path: path.to_path_buf(),
                msg: e.to_string(),
            })?;
            let member_name = member
                .name()
                .map_err(|e| NpzError::Zip {
                    path: path.to_path_buf(),
                    msg: e.to_string(),
                })?
                .to_string();
            let name = member_name
                .strip_suffix(".npy")
                .unwrap_or(&member_name)
                .to_string();
            let mut bytes = Vec::with_capacity(member.size().min(1 << 32) as usize);
            member.read_to_end(&mut bytes).map_err(|e| NpzError::Zip {
                path: path.to_path_buf(),
                msg: format!("member {member_name}: {e}"),
            })?;
            let arr = parse_npy(&bytes, path, &name)?;
            arrays.insert(name, arr);
        }
        Ok(Npz {
            path: path.to_path_buf(),
            arrays,
        })
    }

    /// An empty archive to be filled and written.
    pub fn new() -> Npz {
        Npz::default()
    }

    /// Adds or replaces an array.
    pub fn insert(&mut self, name: &str, a: NdArray) {
        self.arrays.insert(name.to_string(), a);
    }

    /// The array `name`, or an error listing what is present.
    pub fn get(&self, name: &str) -> Result<&NdArray, NpzError> {
        self.arrays.get(name).ok_or_else(|| NpzError::Missing {
            path: self.path.clone(),
            name: name.to_string(),
            present: self.arrays.keys().cloned().collect::<Vec<_>>().join(", "),
        })
    }

    /// The array `name` as `f64` values, checking its shape against `expected` (`None` entries match
    /// any length). Returns the values and the actual shape.
    pub fn get_f64(
        &self,
        name: &str,
        expected: &[Option<usize>],
    ) -> Result<(Vec<f64>, Vec<usize>), NpzError> {
        let a = self.get(name)?;
        let ok = a.shape.len() == expected.len()
            && a.shape
                .iter()
                .zip(expected)
                .all(|(s, e)| e.is_none_or(|e| e == *s));
        if !ok {
            let exp = expected
                .iter()
                .map(|e| e.map(|v| v.to_string()).unwrap_or_else(|| "*".into()))
                .collect::<Vec<_>>()
                .join("x");
            return Err(NpzError::Shape {
                path: self.path.clone(),
                name: name.to_string(),
                got: a.shape.clone(),
                expected: exp,
            });
        }
        Ok((a.to_f64_vec(), a.shape.clone()))
    }

    /// Writes the archive atomically to `path` (stored, uncompressed members `NAME.npy`).
    pub fn write(&self, path: &Path) -> Result<(), NpzError> {
        let werr = |source: std::io::Error| NpzError::Write {
            path: path.to_path_buf(),
            source,
        };
        crate::util::atomic::write_atomic_with(path, |w| {
            let mut zw = zip::ZipWriter::new(std::io::Cursor::new(Vec::new()));
            let opts = zip::write::SimpleFileOptions::default()
                .compression_method(zip::CompressionMethod::Stored)
                .large_file(true);
            for (name, arr) in &self.arrays {
                zw.start_file(format!("{name}.npy"), opts)
                    .map_err(std::io::Error::other)?;
                zw.write_all(&arr.to_npy_bytes())?;
            }
            let cursor = zw.finish().map_err(std::io::Error::other)?;
            w.write_all(cursor.get_ref())
        })
        .map_err(werr)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_all_common_dtypes() {
        let dir = std::env::temp_dir().join(format!("descsynth-npz-{}", std::process::id()));
        let p = dir.join("a.npz");
        let mut z = Npz::new();
        z.insert(
            "x",
            NdArray::f64(&[2, 3], vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.5]),
        );
        z.insert("y", NdArray::f32(&[3], vec![1.5, -2.0, 3.25]));
        z.insert("i", NdArray::i64(&[2, 1, 2], vec![1, -2, 3, 4]));
        z.insert("b", NdArray::bool(&[2], vec![true, false]));
        z.insert("s", NdArray::f64(&[], vec![7.0]));
        z.write(&p).unwrap();
        let r = Npz::read(&p).unwrap();
        assert_eq!(r.arrays, z.arrays);
        let (v, shape) = r.get_f64("x", &[Some(2), None]).unwrap();
        assert_eq!(shape, vec![2, 3]);
        assert_eq!(v[5], 6.5);
        assert!(matches!(
            r.get_f64("x", &[Some(3), None]),
            Err(NpzError::Shape { .. })
        ));
        assert!(matches!(r.get("nope"), Err(NpzError::Missing { .. })));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn fortran_order_is_transposed() {
        let v = c_order_from_fortran(vec![1, 4, 2, 5, 3, 6], &[2, 3]);
        assert_eq!(v, vec![1, 2, 3, 4, 5, 6]);
    }

    #[test]
    fn garbage_is_an_error_not_a_panic() {
        let dir = std::env::temp_dir().join(format!("descsynth-npz-bad-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("bad.npz");
        std::fs::write(&p, b"PK\x03\x04 not really a zip").unwrap();
        assert!(matches!(Npz::read(&p), Err(NpzError::Zip { .. })));
        assert!(matches!(
            Npz::read(&dir.join("missing.npz")),
            Err(NpzError::Open { .. })
        ));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn half_conversion() {
        assert_eq!(f16_to_f64(0x3c00), 1.0);
        assert_eq!(f16_to_f64(0xc000), -2.0);
        assert_eq!(f16_to_f64(0x0001), 2f64.powi(-24));
    }
}
