//! The contract of `descsynth oracle hashgrid`: the multiresolution hash encoding, forward and
//! backward, on a given table and positions (equations and upstream sources in
//! [`crate::nerf::hashgrid`]; docs/components/nerf.md, "Table layout").
//!
//! Input arrays (float64): `hash_table` (`L 2^T x F`, or for `tcnn` tiny-cuda-nn's packed
//! parameter layout of [`HashGrid::tcnn_packed_offsets`] rows), `positions` (N x 3),
//! `upstream_grad` (N x L F). Output arrays: `encoded` (N x L F), `grad_hash_table` (the table's
//! shape and layout) and `grad_positions` (N x 3), the gradients of `<upstream_grad, encoded>`.

use super::{real_array, to_real, OracleError, Precision};
use crate::io::npz::Npz;
use crate::nerf::hashgrid::{HashGrid, HashGridConfig, HashVariant};
use crate::Real;

/// Encodes `positions` with the grid of `config` and the table of `input`, in `precision`:
/// per level `l` the trilinear interpolation `enc_l(x) = sum_c w_c(x) table[idx_l(c)]` of the
/// eight corners `c` around `x` scaled to level `l` ([`HashGrid::forward`]), and the backward
/// passes `d<g, enc>/d table` (scatter of `w_c g_l`) and `d<g, enc>/dx` (the weights' derivatives,
/// times the level scale).
///
/// Errors: an invalid configuration, a missing or mis-shaped array, a non-finite position or
/// upstream gradient, a table of neither layout.
pub fn run_oracle(
    config: HashGridConfig,
    input: &Npz,
    precision: Precision,
) -> Result<Npz, OracleError> {
    super::by_precision!(precision, run_t(config, input))
}

fn run_t<T: Real>(config: HashGridConfig, input: &Npz) -> Result<Npz, OracleError> {
    config.validate()?;
    let f = config.features;
    let dim = config.out_dim();
    let (table, tshape) = input.get_f64("hash_table", &[None, Some(f)])?;
    let (pos, pshape) = input.get_f64("positions", &[None, Some(3)])?;
    let n = pshape[0];
    let (up, _) = input.get_f64("upstream_grad", &[Some(n), Some(dim)])?;
    if let Some(i) = pos.iter().chain(&up).position(|v| !v.is_finite()) {
        return Err(OracleError::Invalid(format!(
            "input has a non-finite value in positions / upstream_grad (index {i})"
        )));
    }
    let padded_rows = config.levels * config.block();
    // Accept the padded layout (L blocks of 2^T rows) or tcnn's packed parameter layout.
    let probe = HashGrid::<T>::from_table(config, vec![T::zero(); padded_rows * f])?;
    let packed = probe.tcnn_packed_offsets();
    let packed_rows = packed[config.levels];
    let rows = tshape[0];
    let (padded_table, packed_layout) = if rows == padded_rows {
        (table, false)
    } else if config.variant == HashVariant::Tcnn && rows == packed_rows {
        let mut t = vec![0.0; padded_rows * f];
        for (l, lv) in probe.levels().iter().enumerate() {
            let src = &table[packed[l] * f..(packed[l] + lv.size) * f];
            t[lv.offset * f..(lv.offset + lv.size) * f].copy_from_slice(src);
        }
        (t, true)
    } else {
        return Err(OracleError::Invalid(format!(
            "hash_table has {rows} rows; expected L*2^T = {padded_rows}{}",
            if config.variant == HashVariant::Tcnn {
                format!(" or tcnn's packed {packed_rows}")
            } else {
                String::new()
            }
        )));
    };
    let grid = HashGrid::<T>::from_table(config, to_real(&padded_table))
        .map_err(|e| OracleError::Invalid(format!("hash_table: {e}")))?;
    let pos_t: Vec<T> = to_real(&pos);
    let up_t: Vec<T> = to_real(&up);
    let mut enc = vec![T::zero(); n * dim];
    grid.forward(&pos_t, &mut enc);
    let mut gpos = vec![T::zero(); n * 3];
    grid.backward_positions(&pos_t, &up_t, &mut gpos);
    let mut gt = vec![T::zero(); grid.table().len()];
    grid.backward_table(&pos_t, &up_t, &mut gt, None);
    let gt_out = if packed_layout {
        let mut o = vec![T::zero(); packed_rows * f];
        for (l, lv) in grid.levels().iter().enumerate() {
            o[packed[l] * f..(packed[l] + lv.size) * f]
                .copy_from_slice(&gt[lv.offset * f..(lv.offset + lv.size) * f]);
        }
        o
    } else {
        gt
    };
    let mut out = Npz::new();
    out.insert("encoded", real_array(&[n, dim], &enc));
    out.insert("grad_hash_table", real_array(&[rows, f], &gt_out));
    out.insert("grad_positions", real_array(&[n, 3], &gpos));
    Ok(out)
}
