//! Which build of the blocked kernels runs on this CPU ([`crate::isa::current`]), and the
//! AVX2 + FMA builds themselves.

/// Which build of the blocked kernels runs: x86-64 with AVX2 and FMA (hardware `fma` and `floor`
/// vectorised), a target whose baseline has both (aarch64), or the exact software forms.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Build {
    #[cfg(target_arch = "x86_64")]
    Avx2,
    #[cfg_attr(not(target_arch = "aarch64"), allow(dead_code))]
    Hw,
    #[cfg_attr(target_arch = "aarch64", allow(dead_code))]
    Soft,
}

/// The kernel build of [`crate::isa::current`]: `avx2` and `avx512` the AVX2 + FMA build (checked
/// against the CPU here too), `scalar` the software forms (the hardware ones on aarch64, whose
/// baseline has `fma` and `floor`). All give the same bits (tested).
pub(super) fn build() -> Build {
    #[cfg(target_arch = "x86_64")]
    {
        if crate::isa::current() != crate::isa::Isa::Scalar
            && std::arch::is_x86_feature_detected!("avx2")
            && std::arch::is_x86_feature_detected!("fma")
        {
            return Build::Avx2;
        }
    }
    #[cfg(target_arch = "aarch64")]
    {
        return Build::Hw;
    }
    #[allow(unreachable_code)]
    Build::Soft
}

/// The AVX2 + FMA builds of the blocked kernels: the generic bodies compiled with
/// those features, so that `mul_add`, `floor` and `ceil` become single (correctly rounded, hence
/// bit-identical) instructions and the lane loops vectorise.
#[cfg(target_arch = "x86_64")]
pub(super) mod x86 {
    use super::super::HashGrid;
    use crate::Real;

    macro_rules! builds {
        ($features:literal, $fwd:ident, $pos:ident, $tab:ident) => {
            #[target_feature(enable = $features)]
            pub(in crate::nerf::hashgrid) fn $fwd<T: Real>(
                g: &HashGrid<T>,
                l: usize,
                pos: &[T],
                out: &mut [T],
                stride: usize,
                off: usize,
            ) {
                g.forward_level_impl::<true>(l, pos, out, stride, off)
            }

            #[target_feature(enable = $features)]
            pub(in crate::nerf::hashgrid) fn $pos<T: Real>(
                g: &HashGrid<T>,
                l: usize,
                pos: &[T],
                grad: &[T],
                stride: usize,
                off: usize,
                gp: &mut [T],
            ) {
                g.backward_positions_level_impl::<true>(l, pos, grad, stride, off, gp)
            }

            #[target_feature(enable = $features)]
            pub(in crate::nerf::hashgrid) fn $tab<T: Real>(
                g: &HashGrid<T>,
                l: usize,
                pos: &[T],
                grad: &[T],
                gt: &mut [T],
                tm: Option<(&mut Vec<u32>, &mut [bool])>,
            ) {
                g.backward_table_level_impl::<true>(l, pos, grad, gt, tm)
            }
        };
    }

    builds!(
        "avx2,fma",
        forward_level_avx2,
        backward_positions_level_avx2,
        backward_table_level_avx2
    );
}
