//! Softmax and log-softmax over any axis, max-subtracted as torch computes them.

use crate::nn::{NnError, NnResult};
use crate::Real;
use ndarray::{Array, ArrayViewMut1, Axis, Dimension};

/// Softmax of one lane in place: `y_i = exp(x_i - max x) / sum_j exp(x_j - max x)`.
///
/// A lane that is entirely `-inf` gives NaN, as in torch.
pub fn softmax_lane<T: Real>(mut x: ArrayViewMut1<T>) {
    let max = x.iter().fold(T::neg_infinity(), |m, &v| m.max(v));
    let mut sum = T::zero();
    for v in x.iter_mut() {
        *v = (*v - max).exp();
        sum += *v;
    }
    for v in x.iter_mut() {
        *v /= sum;
    }
}

/// Log-softmax of one lane in place: `y_i = x_i - max x - ln sum_j exp(x_j - max x)`.
pub fn log_softmax_lane<T: Real>(mut x: ArrayViewMut1<T>) {
    let max = x.iter().fold(T::neg_infinity(), |m, &v| m.max(v));
    let mut sum = T::zero();
    for &v in x.iter() {
        sum += (v - max).exp();
    }
    let lse = sum.ln();
    for v in x.iter_mut() {
        *v = *v - max - lse;
    }
}

/// A copy of `x` with `f` applied to every lane along `axis` (`op` names an out-of-range axis).
fn map_lanes<T: Real, D: Dimension>(
    op: &'static str,
    x: &Array<T, D>,
    axis: usize,
    f: fn(ArrayViewMut1<T>),
) -> NnResult<Array<T, D>> {
    if axis >= x.ndim() {
        return Err(NnError::InvalidArgument {
            op,
            why: format!("axis {axis} out of range for shape {:?}", x.shape()),
        });
    }
    let mut y = x.clone();
    for lane in y.lanes_mut(Axis(axis)) {
        f(lane);
    }
    Ok(y)
}

/// `torch.softmax(x, dim=axis)`: every lane along `axis` normalised to sum 1.
pub fn softmax<T: Real, D: Dimension>(x: &Array<T, D>, axis: usize) -> NnResult<Array<T, D>> {
    map_lanes("softmax", x, axis, softmax_lane)
}

/// `torch.log_softmax(x, dim=axis)`.
pub fn log_softmax<T: Real, D: Dimension>(x: &Array<T, D>, axis: usize) -> NnResult<Array<T, D>> {
    map_lanes("log_softmax", x, axis, log_softmax_lane)
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::array;

    #[test]
    fn hand_computed_rows_and_columns() {
        let x = array![[1.0f64, 2.0, 3.0], [0.0, 0.0, 0.0]];
        let y = softmax(&x, 1).unwrap();
        // e^-2, e^-1, 1 over their sum
        let s = (-2.0f64).exp() + (-1.0f64).exp() + 1.0;
        assert!((y[[0, 2]] - 1.0 / s).abs() < 1e-16);
        assert!((y[[0, 0]] - (-2.0f64).exp() / s).abs() < 1e-16);
        assert!((y[[1, 1]] - 1.0 / 3.0).abs() < 1e-16);
        let y = softmax(&x, 0).unwrap();
        assert!((y[[0, 0]] - 1.0 / (1.0 + (-1.0f64).exp())).abs() < 1e-16);
        let l = log_softmax(&x, 1).unwrap();
        assert!((l[[0, 2]] + s.ln()).abs() < 1e-15);
        assert!((l[[1, 0]] + 3.0f64.ln()).abs() < 1e-15);
        assert!(softmax(&x, 2).is_err());
    }

    #[test]
    fn stable_for_large_logits() {
        let x = array![1000.0f64, 1000.0, -1000.0];
        let y = softmax(&x, 0).unwrap();
        assert_eq!(y[0], 0.5);
        assert_eq!(y[2], 0.0);
        let l = log_softmax(&x, 0).unwrap();
        assert!((l[0] + std::f64::consts::LN_2).abs() < 1e-15);
        assert!((l[2] + 2000.0 + std::f64::consts::LN_2).abs() < 1e-9);
        let x = array![1e4f32, 0.0];
        let y = softmax(&x, 0).unwrap();
        assert_eq!(y[0], 1.0);
    }

    proptest::proptest! {
        #[test]
        fn sums_to_one_and_log_agrees(v in proptest::collection::vec(-50.0f64..50.0, 1..20)) {
            let x = Array::from(v);
            let y = softmax(&x, 0).unwrap();
            let l = log_softmax(&x, 0).unwrap();
            proptest::prop_assert!((y.sum() - 1.0).abs() < 1e-12);
            for (a, b) in y.iter().zip(l.iter()) {
                proptest::prop_assert!((a.ln() - b).abs() < 1e-9 * (1.0 + b.abs()));
            }
            // shift invariance
            let shifted = softmax(&x.mapv(|t| t + 7.25), 0).unwrap();
            for (a, b) in y.iter().zip(shifted.iter()) {
                proptest::prop_assert!((a - b).abs() < 1e-12);
            }
        }
    }
}
