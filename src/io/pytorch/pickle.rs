//! The pickle machine: the opcodes of protocol 2 that `torch.save` writes ([`Op`]), run over a flat
//! arena of objects so that aliasing through the memo behaves as in Python and malicious nesting or
//! cycles cannot overflow the stack; only the known callables are interpreted (tensors, storages,
//! ordered dicts), every other `GLOBAL` is an inert record.

use crate::io::weights::WeightsError;
use std::collections::HashMap;
use std::path::Path;

/// Index of an object in the pickle arena.
pub(super) type Id = usize;

/// Element type of a torch storage.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StorageDtype {
    F64,
    F32,
    F16,
    BF16,
    I64,
    I32,
    I16,
    I8,
    U8,
    Bool,
}

impl StorageDtype {
    /// From the storage class name (`FloatStorage`, ...) as pickled by torch.
    pub(super) fn from_class(name: &str) -> Option<StorageDtype> {
        Some(match name {
            "DoubleStorage" => StorageDtype::F64,
            "FloatStorage" => StorageDtype::F32,
            "HalfStorage" => StorageDtype::F16,
            "BFloat16Storage" => StorageDtype::BF16,
            "LongStorage" => StorageDtype::I64,
            "IntStorage" => StorageDtype::I32,
            "ShortStorage" => StorageDtype::I16,
            "CharStorage" => StorageDtype::I8,
            "ByteStorage" => StorageDtype::U8,
            "BoolStorage" => StorageDtype::Bool,
            _ => return None,
        })
    }

    /// Bytes per element.
    pub fn size(&self) -> usize {
        match self {
            StorageDtype::F64 | StorageDtype::I64 => 8,
            StorageDtype::F32 | StorageDtype::I32 => 4,
            StorageDtype::F16 | StorageDtype::BF16 | StorageDtype::I16 => 2,
            StorageDtype::I8 | StorageDtype::U8 | StorageDtype::Bool => 1,
        }
    }
}

/// One object built by the pickle machine.
#[derive(Clone, Debug)]
pub(super) enum Node {
    None,
    Bool(bool),
    Int(i64),
    Float(f64),
    Str(String),
    /// A bytes object (content not kept: never part of a tensor).
    Bytes,
    Tuple(Vec<Id>),
    List(Vec<Id>),
    Dict(Vec<(Id, Id)>),
    /// A `GLOBAL module name` reference (not resolved to code).
    Global(String, String),
    /// A storage reference from a persistent id.
    Storage {
        dtype: Result<StorageDtype, String>,
        key: String,
    },
    /// `_rebuild_tensor_v2(storage, offset, size, stride, ...)`.
    Tensor {
        storage: Id,
        offset: usize,
        size: Vec<usize>,
        stride: Vec<usize>,
    },
    /// Any other `REDUCE` / `NEWOBJ` result, kept inert.
    Object {
        class: String,
    },
}

/// Declares [`Op`] and its byte lookup from one list of opcode names and bytes.
macro_rules! opcodes {
    ($(#[$doc:meta])* $($name:ident = $byte:expr,)*) => {
        $(#[$doc])*
        #[derive(Clone, Copy, Debug, PartialEq, Eq)]
        #[repr(u8)]
        pub enum Op {
            $($name = $byte,)*
        }

        impl Op {
            fn from_byte(b: u8) -> Option<Op> {
                [$(Op::$name),*].into_iter().find(|o| *o as u8 == b)
            }
        }
    };
}

opcodes! {
    /// The pickle opcodes this reader understands (protocol 0-2 subset plus the protocol-4 framing
    /// and `STACK_GLOBAL` / `MEMOIZE` / `SHORT_BINUNICODE` that newer torch versions may emit).
    Proto = 0x80,
    Frame = 0x95,
    Stop = b'.',
    Mark = b'(',
    Pop = b'0',
    PopMark = b'1',
    Dup = b'2',
    None = b'N',
    NewTrue = 0x88,
    NewFalse = 0x89,
    BinInt = b'J',
    BinInt1 = b'K',
    BinInt2 = b'M',
    Long1 = 0x8a,
    BinFloat = b'G',
    BinUnicode = b'X',
    ShortBinUnicode = 0x8c,
    BinUnicode8 = 0x8d,
    BinBytes = b'B',
    ShortBinBytes = b'C',
    EmptyTuple = b')',
    Tuple = b't',
    Tuple1 = 0x85,
    Tuple2 = 0x86,
    Tuple3 = 0x87,
    EmptyList = b']',
    List = b'l',
    Append = b'a',
    Appends = b'e',
    EmptyDict = b'}',
    Dict = b'd',
    SetItem = b's',
    SetItems = b'u',
    Global = b'c',
    StackGlobal = 0x93,
    Reduce = b'R',
    Build = b'b',
    NewObj = 0x81,
    BinPersId = b'Q',
    BinPut = b'q',
    LongBinPut = b'r',
    Memoize = 0x94,
    BinGet = b'h',
    LongBinGet = b'j',
}

pub(super) struct Machine<'a> {
    pub(super) path: &'a Path,
    pub(super) data: &'a [u8],
    pub(super) pos: usize,
    pub(super) arena: Vec<Node>,
    pub(super) stack: Vec<Id>,
    pub(super) marks: Vec<usize>,
    pub(super) memo: HashMap<u32, Id>,
}

impl<'a> Machine<'a> {
    fn corrupt(&self, msg: impl Into<String>) -> WeightsError {
        WeightsError::Corrupt {
            path: self.path.to_path_buf(),
            format: "pytorch pickle",
            msg: format!("{} (at byte {})", msg.into(), self.pos),
        }
    }

    fn take(&mut self, n: usize) -> Result<&'a [u8], WeightsError> {
        let end = self.pos.checked_add(n).filter(|&e| e <= self.data.len());
        match end {
            Some(e) => {
                let s = &self.data[self.pos..e];
                self.pos = e;
                Ok(s)
            }
            None => Err(self.corrupt(format!("truncated: need {n} more bytes"))),
        }
    }

    fn u8(&mut self) -> Result<u8, WeightsError> {
        Ok(self.take(1)?[0])
    }
    fn u16(&mut self) -> Result<u16, WeightsError> {
        let b = self.take(2)?;
        Ok(u16::from_le_bytes([b[0], b[1]]))
    }
    fn u32(&mut self) -> Result<u32, WeightsError> {
        let b = self.take(4)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }
    fn u64(&mut self) -> Result<u64, WeightsError> {
        let b = self.take(8)?;
        let mut a = [0u8; 8];
        a.copy_from_slice(b);
        Ok(u64::from_le_bytes(a))
    }

    fn line(&mut self) -> Result<String, WeightsError> {
        let rest = &self.data[self.pos..];
        let n = rest
            .iter()
            .position(|&b| b == b'\n')
            .ok_or_else(|| self.corrupt("unterminated GLOBAL line"))?;
        let s = std::str::from_utf8(&rest[..n])
            .map_err(|_| self.corrupt("GLOBAL name is not UTF-8"))?
            .to_string();
        self.pos += n + 1;
        Ok(s)
    }

    fn push(&mut self, n: Node) {
        self.arena.push(n);
        self.stack.push(self.arena.len() - 1);
    }

    fn pop(&mut self) -> Result<Id, WeightsError> {
        let floor = self.marks.last().copied().unwrap_or(0);
        if self.stack.len() <= floor {
            return Err(self.corrupt("stack underflow"));
        }
        self.stack
            .pop()
            .ok_or_else(|| self.corrupt("stack underflow"))
    }

    fn top(&self) -> Result<Id, WeightsError> {
        self.stack
            .last()
            .copied()
            .ok_or_else(|| self.corrupt("empty stack"))
    }

    fn pop_mark(&mut self) -> Result<Vec<Id>, WeightsError> {
        let m = self
            .marks
            .pop()
            .ok_or_else(|| self.corrupt("no MARK on the stack"))?;
        if m > self.stack.len() {
            return Err(self.corrupt("MARK beyond the stack"));
        }
        Ok(self.stack.split_off(m))
    }

    fn as_usize(&self, id: Id, what: &str) -> Result<usize, WeightsError> {
        match self.arena[id] {
            Node::Int(v) if v >= 0 => Ok(v as usize),
            _ => Err(self.corrupt(format!("{what}: expected a non-negative integer"))),
        }
    }

    fn usize_tuple(&self, id: Id, what: &str) -> Result<Vec<usize>, WeightsError> {
        match &self.arena[id] {
            Node::Tuple(v) | Node::List(v) => v.iter().map(|&i| self.as_usize(i, what)).collect(),
            _ => Err(self.corrupt(format!("{what}: expected a tuple of integers"))),
        }
    }

    fn tuple_items(&self, id: Id) -> Result<Vec<Id>, WeightsError> {
        match &self.arena[id] {
            Node::Tuple(v) => Ok(v.clone()),
            _ => Err(self.corrupt("expected an argument tuple")),
        }
    }

    fn set_items(&mut self, target: Id, items: Vec<Id>) -> Result<(), WeightsError> {
        if !items.len().is_multiple_of(2) {
            return Err(self.corrupt("SETITEMS with an odd number of items"));
        }
        match &mut self.arena[target] {
            Node::Dict(d) => {
                d.extend(items.chunks_exact(2).map(|c| (c[0], c[1])));
                Ok(())
            }
            // items set on other objects (e.g. inert records) are accepted and dropped
            Node::Object { .. } => Ok(()),
            _ => Err(self.corrupt("SETITEM(S) on a non-dictionary")),
        }
    }

    fn append(&mut self, target: Id, items: Vec<Id>) -> Result<(), WeightsError> {
        match &mut self.arena[target] {
            Node::List(l) => {
                l.extend(items);
                Ok(())
            }
            Node::Object { .. } => Ok(()),
            _ => Err(self.corrupt("APPEND(S) on a non-list")),
        }
    }

    fn reduce(&mut self, func: Id, args: Id) -> Result<Node, WeightsError> {
        let (module, name) = match &self.arena[func] {
            Node::Global(m, n) => (m.clone(), n.clone()),
            _ => return Err(self.corrupt("REDUCE of a non-global callable")),
        };
        let a = self.tuple_items(args)?;
        Ok(match (module.as_str(), name.as_str()) {
            ("collections", "OrderedDict") | ("builtins", "dict") | ("__builtin__", "dict") => {
                Node::Dict(Vec::new())
            }
            ("torch._utils", "_rebuild_tensor_v2") | ("torch._utils", "_rebuild_tensor") => {
                if a.len() < 4 {
                    return Err(self.corrupt("_rebuild_tensor_v2 with fewer than 4 arguments"));
                }
                if !matches!(self.arena[a[0]], Node::Storage { .. }) {
                    return Err(self.corrupt("_rebuild_tensor_v2: first argument is not a storage"));
                }
                let offset = self.as_usize(a[1], "storage offset")?;
                let size = self.usize_tuple(a[2], "tensor size")?;
                let stride = self.usize_tuple(a[3], "tensor stride")?;
                if size.len() != stride.len() {
                    return Err(self.corrupt("tensor size and stride differ in length"));
                }
                Node::Tensor {
                    storage: a[0],
                    offset,
                    size,
                    stride,
                }
            }
            ("torch._utils", "_rebuild_parameter")
            | ("torch._utils", "_rebuild_parameter_with_state") => match a.first() {
                Some(&t) if matches!(self.arena[t], Node::Tensor { .. }) => self.arena[t].clone(),
                _ => return Err(self.corrupt("_rebuild_parameter without a tensor")),
            },
            _ => Node::Object {
                class: format!("{module}.{name}"),
            },
        })
    }

    fn persistent(&mut self, pid: Id) -> Result<Node, WeightsError> {
        let items = self.tuple_items(pid)?;
        let tag = items.first().map(|&i| &self.arena[i]);
        if !matches!(tag, Some(Node::Str(s)) if s == "storage") || items.len() < 3 {
            return Err(self.corrupt("persistent id is not ('storage', type, key, ...)"));
        }
        let dtype = match &self.arena[items[1]] {
            Node::Global(_, name) => StorageDtype::from_class(name).ok_or_else(|| name.clone()),
            _ => return Err(self.corrupt("storage type is not a class reference")),
        };
        let key = match &self.arena[items[2]] {
            Node::Str(s) => s.clone(),
            Node::Int(i) => i.to_string(),
            _ => return Err(self.corrupt("storage key is not a string")),
        };
        if key.is_empty() || !key.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_') {
            return Err(self.corrupt(format!("storage key '{key}' is not a plain name")));
        }
        Ok(Node::Storage { dtype, key })
    }

    /// Runs the machine to `STOP` and returns the root object.
    pub(super) fn run(&mut self) -> Result<Id, WeightsError> {
        loop {
            let at = self.pos;
            let byte = self.u8()?;
            let op = Op::from_byte(byte).ok_or_else(|| WeightsError::UnknownOpcode {
                path: self.path.to_path_buf(),
                opcode: byte,
                offset: at,
            })?;
            match op {
                Op::Proto => {
                    let v = self.u8()?;
                    if v > 5 {
                        return Err(self.corrupt(format!("unsupported pickle protocol {v}")));
                    }
                }
                Op::Frame => {
                    self.u64()?;
                }
                Op::Stop => {
                    let root = self.pop()?;
                    return Ok(root);
                }
                Op::Mark => self.marks.push(self.stack.len()),
                Op::Pop => {
                    self.pop()?;
                }
                Op::PopMark => {
                    self.pop_mark()?;
                }
                Op::Dup => {
                    let t = self.top()?;
                    self.stack.push(t);
                }
                Op::None => self.push(Node::None),
                Op::NewTrue => self.push(Node::Bool(true)),
                Op::NewFalse => self.push(Node::Bool(false)),
                Op::BinInt => {
                    let v = self.u32()? as i32;
                    self.push(Node::Int(v as i64))
                }
                Op::BinInt1 => {
                    let v = self.u8()?;
                    self.push(Node::Int(v as i64))
                }
                Op::BinInt2 => {
                    let v = self.u16()?;
                    self.push(Node::Int(v as i64))
                }
                Op::Long1 => {
                    let n = self.u8()? as usize;
                    let b = self.take(n)?;
                    if n > 8 {
                        return Err(self.corrupt("LONG1 wider than 64 bits"));
                    }
                    // little-endian two's complement
                    let mut v: i64 = 0;
                    for (i, &x) in b.iter().enumerate() {
                        v |= (x as i64) << (8 * i);
                    }
                    if n > 0 && n < 8 && b[n - 1] & 0x80 != 0 {
                        v -= 1i64 << (8 * n);
                    }
                    self.push(Node::Int(v))
                }
                Op::BinFloat => {
                    let b = self.take(8)?;
                    let mut a = [0u8; 8];
                    a.copy_from_slice(b);
                    self.push(Node::Float(f64::from_be_bytes(a)))
                }
                Op::BinUnicode | Op::ShortBinUnicode | Op::BinUnicode8 => {
                    let n = match op {
                        Op::BinUnicode => self.u32()? as u64,
                        Op::ShortBinUnicode => self.u8()? as u64,
                        _ => self.u64()?,
                    };
                    let n = usize::try_from(n).map_err(|_| self.corrupt("string too long"))?;
                    let b = self.take(n)?;
                    let s = std::str::from_utf8(b)
                        .map_err(|_| self.corrupt("string is not UTF-8"))?
                        .to_string();
                    self.push(Node::Str(s))
                }
                Op::BinBytes | Op::ShortBinBytes => {
                    let n = if op == Op::BinBytes {
                        self.u32()? as usize
                    } else {
                        self.u8()? as usize
                    };
                    self.take(n)?;
                    self.push(Node::Bytes)
                }
                Op::EmptyTuple => self.push(Node::Tuple(Vec::new())),
                Op::Tuple => {
                    let items = self.pop_mark()?;
                    self.push(Node::Tuple(items))
                }
                Op::Tuple1 | Op::Tuple2 | Op::Tuple3 => {
                    let n = (byte - Op::Tuple1 as u8 + 1) as usize;
                    let mut items = vec![0; n];
                    for k in (0..n).rev() {
                        items[k] = self.pop()?;
                    }
                    self.push(Node::Tuple(items))
                }
                Op::EmptyList => self.push(Node::List(Vec::new())),
                Op::List => {
                    let items = self.pop_mark()?;
                    self.push(Node::List(items))
                }
                Op::Append => {
                    let v = self.pop()?;
                    let l = self.top()?;
                    self.append(l, vec![v])?;
                }
                Op::Appends => {
                    let items = self.pop_mark()?;
                    let l = self.top()?;
                    self.append(l, items)?;
                }
                Op::EmptyDict => self.push(Node::Dict(Vec::new())),
                Op::Dict => {
                    let items = self.pop_mark()?;
                    self.arena.push(Node::Dict(Vec::new()));
                    let d = self.arena.len() - 1;
                    self.set_items(d, items)?;
                    self.stack.push(d);
                }
                Op::SetItem => {
                    let v = self.pop()?;
                    let k = self.pop()?;
                    let d = self.top()?;
                    self.set_items(d, vec![k, v])?;
                }
                Op::SetItems => {
                    let items = self.pop_mark()?;
                    let d = self.top()?;
                    self.set_items(d, items)?;
                }
                Op::Global => {
                    let module = self.line()?;
                    let name = self.line()?;
                    self.push(Node::Global(module, name))
                }
                Op::StackGlobal => {
                    let name = self.pop()?;
                    let module = self.pop()?;
                    match (&self.arena[module], &self.arena[name]) {
                        (Node::Str(m), Node::Str(n)) => {
                            let g = Node::Global(m.clone(), n.clone());
                            self.push(g)
                        }
                        _ => return Err(self.corrupt("STACK_GLOBAL of non-strings")),
                    }
                }
                Op::Reduce => {
                    let args = self.pop()?;
                    let func = self.pop()?;
                    let n = self.reduce(func, args)?;
                    self.push(n)
                }
                Op::NewObj => {
                    let _args = self.pop()?;
                    let cls = self.pop()?;
                    let class = match &self.arena[cls] {
                        Node::Global(m, n) => format!("{m}.{n}"),
                        _ => return Err(self.corrupt("NEWOBJ of a non-class")),
                    };
                    self.push(Node::Object { class })
                }
                Op::Build => {
                    // state of OrderedDict / objects (e.g. `_metadata`): not tensors, dropped
                    let _state = self.pop()?;
                    self.top()?;
                }
                Op::BinPersId => {
                    let pid = self.pop()?;
                    let n = self.persistent(pid)?;
                    self.push(n)
                }
                Op::BinPut | Op::LongBinPut => {
                    let k = if op == Op::BinPut {
                        self.u8()? as u32
                    } else {
                        self.u32()?
                    };
                    let t = self.top()?;
                    self.memo.insert(k, t);
                }
                Op::Memoize => {
                    let t = self.top()?;
                    let k = self.memo.len() as u32;
                    self.memo.insert(k, t);
                }
                Op::BinGet | Op::LongBinGet => {
                    let k = if op == Op::BinGet {
                        self.u8()? as u32
                    } else {
                        self.u32()?
                    };
                    let id = *self
                        .memo
                        .get(&k)
                        .ok_or_else(|| self.corrupt(format!("memo key {k} was never stored")))?;
                    self.stack.push(id);
                }
            }
        }
    }
}
