//! safetensors: round trip of every dtype through the writer and reader, dispatch by extension,
//! and typed errors for inconsistent headers.

use descsynth::io::npz::{Data, NdArray};
use descsynth::io::safetensors::{
    parse_safetensors, read_safetensors, to_safetensors_bytes, write_safetensors,
};
use descsynth::io::weights::{Weights, WeightsError};
use proptest::prelude::*;
use std::collections::BTreeMap;
use std::path::Path;

fn all_dtypes() -> BTreeMap<String, NdArray> {
    let mut m = BTreeMap::new();
    let mut put = |n: &str, shape: &[usize], data: Data| {
        m.insert(n.to_string(), NdArray::new(shape.to_vec(), data).unwrap());
    };
    put("f64", &[2, 2], Data::F64(vec![1.0, -0.0, f64::MAX, 1e-300]));
    put("f32", &[3], Data::F32(vec![0.1, f32::MIN_POSITIVE, -7.5]));
    put("f16", &[2], Data::F16(vec![0x3c00, 0xc000]));
    put("i64", &[1], Data::I64(vec![i64::MIN]));
    put("i32", &[2], Data::I32(vec![-3, 4]));
    put("i16", &[1], Data::I16(vec![-300]));
    put("i8", &[1], Data::I8(vec![-8]));
    put("u8", &[2], Data::U8(vec![0, 255]));
    put("u16", &[1], Data::U16(vec![65535]));
    put("u32", &[1], Data::U32(vec![u32::MAX]));
    put("u64", &[1], Data::U64(vec![u64::MAX]));
    put("bool", &[3], Data::Bool(vec![true, false, true]));
    put("empty", &[0, 4], Data::F32(vec![]));
    put("scalar", &[], Data::F64(vec![2.5]));
    m
}

#[test]
fn every_dtype_round_trips_exactly() {
    let m = all_dtypes();
    let p = std::env::temp_dir().join(format!("descsynth-st-{}.safetensors", std::process::id()));
    write_safetensors(&p, &m).unwrap();
    let back = read_safetensors(&p).unwrap();
    assert_eq!(back, m);
    let w = Weights::load(&p).unwrap();
    let t: ndarray::ArrayD<f64> = w.get("f16", &[2]).unwrap();
    assert_eq!(t.as_slice().unwrap(), &[1.0, -2.0]);
    // header is 8-byte aligned as the reference writer does
    let b = std::fs::read(&p).unwrap();
    let n = u64::from_le_bytes(b[..8].try_into().unwrap());
    assert_eq!(n % 8, 0);
    std::fs::remove_file(&p).unwrap();
}

#[test]
fn inconsistent_headers_are_typed_errors() {
    let p = Path::new("bad.safetensors");
    let with_header = |h: &str, data: &[u8]| {
        let mut b = (h.len() as u64).to_le_bytes().to_vec();
        b.extend_from_slice(h.as_bytes());
        b.extend_from_slice(data);
        b
    };
    let e = parse_safetensors(
        &with_header(
            r#"{"w":{"dtype":"F32","shape":[2],"data_offsets":[0,4]}}"#,
            &[0; 4],
        ),
        p,
    );
    match e {
        Err(WeightsError::Storage { name, .. }) => assert_eq!(name, "w"),
        other => panic!("{other:?}"),
    }
    let e = parse_safetensors(
        &with_header(
            r#"{"w":{"dtype":"C64","shape":[1],"data_offsets":[0,8]}}"#,
            &[0; 8],
        ),
        p,
    );
    assert!(matches!(e, Err(WeightsError::UnsupportedDtype { .. })));
    let e = parse_safetensors(
        &with_header(
            r#"{"w":{"dtype":"F32","shape":[1],"data_offsets":[4,8]}}"#,
            &[0; 4],
        ),
        p,
    );
    assert!(matches!(e, Err(WeightsError::Storage { .. })));
    let e = parse_safetensors(&with_header("[1, 2]", &[]), p);
    assert!(matches!(e, Err(WeightsError::Corrupt { .. })));
    let mut b = with_header("{}", &[]);
    b[0] = 200;
    assert!(matches!(
        parse_safetensors(&b, p),
        Err(WeightsError::Corrupt { .. })
    ));
    let ok =
        parse_safetensors(&with_header(r#"{"__metadata__":{"format":"pt"}}"#, &[]), p).unwrap();
    assert!(ok.is_empty());
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, failure_persistence: None, ..ProptestConfig::default() })]
    #[test]
    fn random_f64_tensors_round_trip(shape in proptest::collection::vec(0usize..5, 0..4), seed in any::<u64>()) {
        let n: usize = shape.iter().product();
        let mut s = seed | 1;
        let v: Vec<f64> = (0..n).map(|_| { s ^= s << 13; s ^= s >> 7; s ^= s << 17; f64::from_bits(s) }).filter(|x| !x.is_nan()).collect();
        prop_assume!(v.len() == n);
        let mut m = BTreeMap::new();
        m.insert("t".to_string(), NdArray::f64(&shape, v));
        let back = parse_safetensors(&to_safetensors_bytes(&m), Path::new("mem")).unwrap();
        prop_assert_eq!(back, m);
    }
}
