//! Reusable float buffers for the inference paths of the transformer layers (LightGlue).
//!
//! A LightGlue forward on 2048 x 2048 keypoints allocates about 60 MB of intermediate matrices
//! per layer (projections, heads, attention outputs, FFN activations). Fresh allocations of that
//! size cost twice: glibc hands them out zeroed (`vec![0; n]` is `calloc`, a `memset` of a reused
//! chunk) or as new pages (page faults, and a TLB shoot-down when they are unmapped again);
//! measured on the 2-core machine, 5-7 % of the forward. [`take`] returns a buffer from a small
//! per-thread free list instead, *with stale contents*, and [`recycle`] gives it back.
//!
//! Contract: a caller of [`take`] overwrites every element before reading any (a product with
//! `beta = 0`, which never reads its destination — tested in `crate::real` — or an explicit copy
//! or fill). Results therefore never depend on which buffer was reused, so they stay
//! bit-identical for any thread count and any history. Safe code only: buffers are kept as
//! `Box<dyn Any>` and found again by downcasting to `Vec<T>`.

use crate::Real;
use std::any::Any;
use std::cell::RefCell;

/// Buffers a thread keeps at most.
const MAX_BUFFERS: usize = 24;
/// Bytes a thread keeps at most (beyond this, returned buffers are freed).
const MAX_BYTES: usize = 96 << 20;
/// Smaller buffers are not worth keeping (the allocator serves them from its bins).
const MIN_BYTES: usize = 64 << 10;

struct FreeList {
    buffers: Vec<(usize, Box<dyn Any>)>,
    bytes: usize,
}

thread_local! {
    static FREE: RefCell<FreeList> = const {
        RefCell::new(FreeList {
            buffers: Vec::new(),
            bytes: 0,
        })
    };
}

/// A buffer of `len` elements whose contents are unspecified (earlier values, or zeros when it
/// is newly allocated): the smallest kept buffer of this type that holds `len`, else a new one.
/// The caller must overwrite every element before reading it (see the module docs).
pub fn take<T: Real>(len: usize) -> Vec<T> {
    let bytes = len * std::mem::size_of::<T>();
    if bytes < MIN_BYTES {
        return vec![T::zero(); len];
    }
    let found = FREE.with(|f| {
        let mut f = f.borrow_mut();
        let mut best: Option<(usize, usize)> = None;
        for (i, (cap_bytes, b)) in f.buffers.iter().enumerate() {
            if *cap_bytes >= bytes && b.is::<Vec<T>>() && best.is_none_or(|(_, c)| *cap_bytes < c) {
                best = Some((i, *cap_bytes));
            }
        }
        best.map(|(i, c)| {
            f.bytes -= c;
            f.buffers.swap_remove(i).1
        })
    });
    match found.and_then(|b| b.downcast::<Vec<T>>().ok()) {
        Some(v) => {
            let mut v = *v;
            // within capacity: no reallocation; a longer request fills only the new tail
            v.resize(len, T::zero());
            v
        }
        None => vec![T::zero(); len],
    }
}

/// Gives `v` back for a later [`take`] on this thread (freed instead when it is small or the
/// thread already keeps `MAX_BUFFERS` buffers or `MAX_BYTES` bytes).
pub fn recycle<T: Real>(v: Vec<T>) {
    let cap_bytes = v.capacity() * std::mem::size_of::<T>();
    if cap_bytes < MIN_BYTES {
        return;
    }
    FREE.with(|f| {
        let mut f = f.borrow_mut();
        if f.buffers.len() < MAX_BUFFERS && f.bytes + cap_bytes <= MAX_BYTES {
            f.bytes += cap_bytes;
            f.buffers.push((cap_bytes, Box::new(v)));
        }
    });
}

/// [`recycle`] for the buffer of an owned array (any dimension; standard or not, the storage is
/// reused as it is).
pub fn recycle_array<T: Real, D: ndarray::Dimension>(a: ndarray::Array<T, D>) {
    let (v, _) = a.into_raw_vec_and_offset();
    recycle(v);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reuses_the_smallest_fitting_buffer_of_the_same_type() {
        let big = 1 << 16;
        let mut a: Vec<f32> = take(big);
        assert_eq!(a.len(), big);
        assert!(a.iter().all(|&x| x == 0.0), "a new buffer is zeroed");
        a.iter_mut().for_each(|x| *x = 7.0);
        let pa = a.as_ptr();
        recycle(a);
        // another type never gets it
        let b: Vec<f64> = take(big / 2);
        assert_ne!(b.as_ptr() as usize, pa as usize);
        // the same type does, shortened, with its stale contents
        let c: Vec<f32> = take(big / 2);
        assert_eq!(c.as_ptr(), pa);
        assert_eq!(c.len(), big / 2);
        assert!(c.iter().all(|&x| x == 7.0));
        // growing within capacity fills the new tail with zeros
        recycle(c);
        let d: Vec<f32> = take(big);
        assert_eq!(d.as_ptr(), pa);
        assert_eq!(d[big / 2 - 1], 7.0);
        assert_eq!(d[big / 2], 0.0);
        // a request larger than every kept buffer allocates
        recycle(d);
        let e: Vec<f32> = take(2 * big);
        assert_ne!(e.as_ptr(), pa);
        assert!(e.iter().all(|&x| x == 0.0));
    }

    #[test]
    fn small_buffers_and_overflow_are_freed() {
        let tiny: Vec<f64> = take(10);
        assert_eq!(tiny, vec![0.0; 10]);
        recycle(tiny);
        FREE.with(|f| assert!(f.borrow().buffers.iter().all(|(c, _)| *c >= MIN_BYTES)));
        for _ in 0..(MAX_BUFFERS + 4) {
            recycle(vec![1.0f32; MIN_BYTES]);
        }
        FREE.with(|f| {
            let f = f.borrow();
            assert!(f.buffers.len() <= MAX_BUFFERS && f.bytes <= MAX_BYTES);
        });
    }
}
