//! The pickle machine on hand-written opcodes and strided reads of storages.

use super::gather::{decode_run, is_contiguous, strided_indices};
use super::pickle::{Id, Machine, Node, StorageDtype};
use crate::io::weights::WeightsError;
use std::collections::HashMap;
use std::path::PathBuf;

fn run(bytes: &[u8]) -> Result<(Vec<Node>, Id), WeightsError> {
    let p = PathBuf::from("mem.pkl");
    let mut m = Machine {
        path: &p,
        data: bytes,
        pos: 0,
        arena: Vec::new(),
        stack: Vec::new(),
        marks: Vec::new(),
        memo: HashMap::new(),
    };
    let r = m.run()?;
    Ok((m.arena, r))
}

#[test]
fn integers_strings_and_memo_aliasing() {
    // {'a': -2 (LONG1), 'b': 300 (BININT2)}, then BINGET of the dict after filling it
    let mut p = vec![0x80, 2, b'}', b'q', 0, b'('];
    p.extend([0x8c, 1, b'a', 0x8a, 1, 0xfe]);
    p.extend([0x8c, 1, b'b', b'M', 0x2c, 0x01]);
    p.extend([b'u', b'0', b'h', 0, b'.']);
    let (arena, root) = run(&p).unwrap();
    let Node::Dict(items) = &arena[root] else {
        panic!()
    };
    assert_eq!(
        items.len(),
        2,
        "the memo holds the same dict that was filled"
    );
    assert!(matches!(arena[items[0].1], Node::Int(-2)));
    assert!(matches!(arena[items[1].1], Node::Int(300)));
}

#[test]
fn unknown_opcode_and_truncation_are_typed_errors() {
    assert!(matches!(
        run(&[0x80, 2, 0xff]),
        Err(WeightsError::UnknownOpcode {
            opcode: 0xff,
            offset: 2,
            ..
        })
    ));
    assert!(matches!(
        run(&[0x80, 2, b'X', 9, 0, 0, 0, b'a']),
        Err(WeightsError::Corrupt { .. })
    ));
    assert!(matches!(run(b"."), Err(WeightsError::Corrupt { .. })));
    assert!(matches!(run(b"h\x07."), Err(WeightsError::Corrupt { .. })));
}

#[test]
fn strided_views_follow_offset_and_strides() {
    // a 2x3 transpose view of a 3x2 storage, offset 1 in a storage of 7
    let idx = strided_indices(1, &[2, 3], &[1, 2], 7).unwrap();
    assert_eq!(idx, vec![1, 3, 5, 2, 4, 6]);
    assert!(strided_indices(2, &[2, 3], &[1, 2], 7).is_err());
    assert_eq!(
        strided_indices(0, &[0, 5], &[5, 1], 0).unwrap(),
        Vec::<usize>::new()
    );
    assert!(strided_indices(0, &[usize::MAX, 2], &[1, 1], 10).is_err());
    assert!(
        strided_indices(0, &[1000], &[0], 1).is_err(),
        "expansion cap"
    );
    assert!(is_contiguous(&[2, 3], &[3, 1]) && is_contiguous(&[2, 1, 3], &[3, 99, 1]));
    assert!(!is_contiguous(&[3, 2], &[1, 3]) && !is_contiguous(&[4], &[0]));
    assert!(is_contiguous(&[], &[]));
    let big = decode_run(StorageDtype::F32, &1.5f32.to_be_bytes(), true, &[1]);
    assert_eq!(big.to_f64_vec(), vec![1.5]);
}
