//! The contract of `descsynth oracle field`: the NeRF's radiance field with its per-image
//! appearance embedding, forward and backward, on given parameters and samples (nerfstudio
//! `fields/nerfacto_field.py::NerfactoField.get_density` / `get_outputs`; equations in
//! [`crate::nerf::field`]). The gradients w.r.t. the directions are what the pose refinement
//! (`oracle camera-opt`, [`crate::nerf::camera_opt`]) receives from the field.
//!
//! Input arrays (float64): `hash_table` (`L 2^T x F`), `density_mlp_0` (`H x L F`),
//! `density_mlp_1` (`1 + G x H`), `color_mlp_0` (`H x 16 + G + A`), `color_mlp_1` (`H x H`),
//! `color_mlp_2` (`3 x H`) (each `out x in`, as a torch `Linear.weight`; bias-free as tcnn's
//! networks), optionally `appearance_embedding` (`I x A`) with `camera_indices` (N, whole numbers
//! below I), `positions` (N x 3, normalised to the unit cube), `directions` (N x 3, unit),
//! `upstream_grad_density` (N x 1), `upstream_grad_rgb` (N x 3). Output arrays: `density`
//! (N x 1), `rgb` (N x 3), and the gradients of `<g_density, density> + <g_rgb, rgb>`:
//! `grad_hash_table`, `grad_density_mlp_{0,1}`, `grad_color_mlp_{0,1,2}`,
//! `grad_appearance_embedding` (when given), `grad_positions`, `grad_directions` (N x 3 each).

use super::{check_finite, real_array, to_real, OracleError, Precision};
use crate::io::npz::{NdArray, Npz};
use crate::nerf::field::{DenseGrads, FieldCache, FieldConfig, NerfField};
use crate::nerf::hashgrid::HashGridConfig;
use crate::nerf::sh::{ShConvention, SH_DIM};
use crate::util::rng::Rng;
use crate::Real;

/// The names of the two MLPs' layer weights, density MLP first.
pub const LAYERS: [&str; 5] = [
    "density_mlp_0",
    "density_mlp_1",
    "color_mlp_0",
    "color_mlp_1",
    "color_mlp_2",
];

/// Evaluates the field of the given parameters at `positions` in `precision`:
/// `h = W_d1 relu(W_d0 enc(x))` with `enc` the hash encoding of `grid`, `density = exp(h_0)`,
/// `rgb = sigmoid(W_c2 relu(W_c1 relu(W_c0 [SH(d), h_1..G, a_i])))` with `SH` the degree-4
/// spherical harmonics of `sh` and `a_i` row `camera_indices[n]` of `appearance_embedding`
/// ([`NerfField::forward`]); and the backward pass of `<g_density, density> + <g_rgb, rgb>`
/// ([`NerfField::backward`], `trunc_exp`'s gradient `g exp(min(h_0, 15))`), to the hash table
/// ([`crate::nerf::hashgrid::HashGrid::backward_table`]), the layer weights, the embeddings, the
/// positions ([`crate::nerf::hashgrid::HashGrid::backward_positions`]) and the directions as given
/// ([`NerfField::backward_directions`]).
///
/// The widths `H`, `G`, `A` and the image count `I` are read from the arrays' shapes. Errors: an
/// invalid grid, a missing or mis-shaped array (the error names it and the shape expected), an
/// empty batch, a non-finite value, a camera index that is not a whole number below `I`.
pub fn run_oracle(
    grid: HashGridConfig,
    sh: ShConvention,
    input: &Npz,
    precision: Precision,
) -> Result<Npz, OracleError> {
    let arrays = Arrays::read(grid, sh, input)?;
    Ok(match precision {
        Precision::F64 => field::<f64>(&arrays)?,
        Precision::F32 => field::<f32>(&arrays)?,
    })
}

/// The checked float64 inputs and the configuration they describe.
struct Arrays {
    config: FieldConfig,
    n: usize,
    table: Vec<f64>,
    layers: Vec<Vec<f64>>,
    appearance: Option<Vec<f64>>,
    indices: Vec<u32>,
    positions: Vec<f64>,
    directions: Vec<f64>,
    grad_density: Vec<f64>,
    grad_rgb: Vec<f64>,
}

impl Arrays {
    fn read(grid: HashGridConfig, sh: ShConvention, input: &Npz) -> Result<Self, OracleError> {
        grid.validate()?;
        let f = grid.features;
        let rows = grid.levels * grid.block();
        let (table, _) = input.get_f64("hash_table", &[Some(rows), Some(f)])?;
        let (d0, s) = input.get_f64("density_mlp_0", &[None, Some(grid.out_dim())])?;
        let hidden = s[0];
        let (d1, s) = input.get_f64("density_mlp_1", &[None, Some(hidden)])?;
        if hidden == 0 || s[0] < 2 {
            return Err(OracleError::Invalid(format!(
                "density_mlp_0 has {hidden} rows and density_mlp_1 {} rows: need a hidden width \
                 of at least 1 and at least one geometry feature (1 + G rows)",
                s[0]
            )));
        }
        let geo = s[0] - 1;
        let (appearance, num_images, ad) = match input.arrays.contains_key("appearance_embedding") {
            true => {
                let (a, s) = input.get_f64("appearance_embedding", &[None, None])?;
                (Some(a), s[0], s[1])
            }
            false => (None, 0, 0),
        };
        let (c0, _) = input.get_f64("color_mlp_0", &[Some(hidden), Some(SH_DIM + geo + ad)])?;
        let (c1, _) = input.get_f64("color_mlp_1", &[Some(hidden), Some(hidden)])?;
        let (c2, _) = input.get_f64("color_mlp_2", &[Some(3), Some(hidden)])?;
        let (positions, s) = input.get_f64("positions", &[None, Some(3)])?;
        let n = s[0];
        if n == 0 {
            return Err(OracleError::Invalid(
                "positions has no rows: need at least one sample".into(),
            ));
        }
        let (directions, _) = input.get_f64("directions", &[Some(n), Some(3)])?;
        let (grad_density, _) = input.get_f64("upstream_grad_density", &[Some(n), Some(1)])?;
        let (grad_rgb, _) = input.get_f64("upstream_grad_rgb", &[Some(n), Some(3)])?;
        let indices = match &appearance {
            Some(_) => {
                let (idx, _) = input.get_f64("camera_indices", &[Some(n)])?;
                let mut out = Vec::with_capacity(n);
                for (i, v) in idx.iter().enumerate() {
                    if !(v.is_finite() && *v >= 0.0 && v.fract() == 0.0 && *v < num_images as f64) {
                        return Err(OracleError::Invalid(format!(
                            "camera_indices[{i}] = {v} is not an image index below {num_images} \
                             (rows of appearance_embedding)"
                        )));
                    }
                    out.push(*v as u32);
                }
                out
            }
            None => Vec::new(),
        };
        let layers = vec![d0, d1, c0, c1, c2];
        let mut finite: Vec<(&'static str, &[f64])> = vec![("hash_table", &table)];
        finite.extend(LAYERS.iter().zip(&layers).map(|(n, v)| (*n, v.as_slice())));
        if let Some(a) = &appearance {
            finite.push(("appearance_embedding", a));
        }
        finite.extend([
            ("positions", positions.as_slice()),
            ("directions", &directions),
            ("upstream_grad_density", &grad_density),
            ("upstream_grad_rgb", &grad_rgb),
        ]);
        check_finite(&finite)?;
        let config = FieldConfig {
            grid,
            hidden,
            geo_features: geo,
            appearance_dim: ad,
            num_images,
            sh,
            sh_degree: 4,
            table_init: 0.0,
        };
        Ok(Arrays {
            config,
            n,
            table,
            layers,
            appearance,
            indices,
            positions,
            directions,
            grad_density,
            grad_rgb,
        })
    }
}

fn field<T: Real>(a: &Arrays) -> Result<Npz, OracleError> {
    let n = a.n;
    let mut field = NerfField::<T>::new(a.config, &mut Rng::new(0))?;
    {
        let p = field.params_mut();
        p.table.copy_from_slice(&to_real::<T>(&a.table));
        for (dst, src) in p.density_mlp.into_iter().chain(p.color_mlp).zip(&a.layers) {
            dst.copy_from_slice(&to_real::<T>(src));
        }
        if let Some(e) = &a.appearance {
            p.appearance.copy_from_slice(&to_real::<T>(e));
        }
    }
    let images = a.appearance.as_ref().map(|_| a.indices.as_slice());
    let pos: Vec<T> = to_real(&a.positions);
    let dirs: Vec<T> = to_real(&a.directions);
    let gd: Vec<T> = to_real(&a.grad_density);
    let gr: Vec<T> = to_real(&a.grad_rgb);
    let mut cache = FieldCache::default();
    let (mut density, mut rgb) = (vec![T::zero(); n], vec![T::zero(); 3 * n]);
    field.forward(&pos, &dirs, images, &mut cache, &mut density, &mut rgb);
    let mut grads = DenseGrads::zeros(&field);
    let dim = a.config.grid.out_dim();
    let mut grad_enc = vec![T::zero(); n * dim];
    field.backward(
        images,
        &mut cache,
        &density,
        &gd,
        &gr,
        &mut grads,
        &mut grad_enc,
    );
    let grid = field.grid();
    let mut grad_table = vec![T::zero(); grid.table().len()];
    grid.backward_table(&pos, &grad_enc, &mut grad_table, None);
    let mut grad_pos = vec![T::zero(); 3 * n];
    grid.backward_positions(&pos, &grad_enc, &mut grad_pos);
    let mut grad_dirs = vec![T::zero(); 3 * n];
    field.backward_directions(&dirs, &cache, &mut grad_dirs);

    let mut out = Npz::new();
    out.insert("density", real_array(&[n, 1], &density));
    out.insert("rgb", real_array(&[n, 3], &rgb));
    let f = a.config.grid.features;
    out.insert(
        "grad_hash_table",
        real_array(&[grad_table.len() / f, f], &grad_table),
    );
    let dims = field
        .density_mlp()
        .dims()
        .windows(2)
        .chain(field.color_mlp().dims().windows(2))
        .map(|w| [w[1], w[0]]);
    for ((name, g), shape) in LAYERS
        .iter()
        .zip(grads.density_mlp.iter().chain(&grads.color_mlp))
        .zip(dims)
    {
        out.insert(&format!("grad_{name}"), real_array(&shape, g));
    }
    if a.appearance.is_some() {
        let shape = [a.config.num_images, a.config.appearance_dim];
        out.insert(
            "grad_appearance_embedding",
            real_array(&shape, &grads.appearance),
        );
    }
    out.insert("grad_positions", real_array(&[n, 3], &grad_pos));
    out.insert("grad_directions", real_array(&[n, 3], &grad_dirs));
    Ok(out)
}

/// A seeded random input of the contract for `grid` and `shape`: the hash table and the
/// embeddings uniform in `[-scale, scale]`, each layer Xavier-uniform
/// `U(-sqrt(6 / (in + out)), +)` as [`crate::nerf::mlp::Mlp::new`], positions uniform in the unit
/// cube, unit directions (normalised standard normal vectors), camera indices `n mod I`, upstream
/// gradients standard normal. For tests and examples of the contract.
pub fn example_input(
    grid: HashGridConfig,
    shape: ExampleShape,
    seed: u64,
) -> Result<Npz, OracleError> {
    grid.validate()?;
    let mut rng = Rng::new(seed);
    let ExampleShape {
        hidden,
        geo,
        appearance_dim,
        images,
        samples: n,
        scale,
    } = shape;
    let mut uniform =
        |len: usize, s: f64| -> Vec<f64> { (0..len).map(|_| rng.uniform_range(-s, s)).collect() };
    let mut z = Npz::new();
    let rows = grid.levels * grid.block();
    let f = grid.features;
    z.insert(
        "hash_table",
        NdArray::f64(&[rows, f], uniform(rows * f, scale)),
    );
    let cin = SH_DIM + geo + appearance_dim;
    let shapes = [
        [hidden, grid.out_dim()],
        [1 + geo, hidden],
        [hidden, cin],
        [hidden, hidden],
        [3, hidden],
    ];
    for (name, s) in LAYERS.iter().zip(shapes) {
        let bound = (6.0 / (s[0] + s[1]) as f64).sqrt();
        z.insert(name, NdArray::f64(&s, uniform(s[0] * s[1], bound)));
    }
    if appearance_dim > 0 {
        z.insert(
            "appearance_embedding",
            NdArray::f64(
                &[images, appearance_dim],
                uniform(images * appearance_dim, scale),
            ),
        );
    }
    let positions: Vec<f64> = (0..3 * n).map(|_| rng.uniform()).collect();
    let directions: Vec<f64> = (0..n)
        .flat_map(|_| {
            let v = [rng.normal(), rng.normal(), rng.normal()];
            let r = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt().max(1e-12);
            [v[0] / r, v[1] / r, v[2] / r]
        })
        .collect();
    let indices: Vec<f64> = (0..n).map(|i| (i % images.max(1)) as f64).collect();
    let gd: Vec<f64> = (0..n).map(|_| rng.normal()).collect();
    let gr: Vec<f64> = (0..3 * n).map(|_| rng.normal()).collect();
    z.insert("positions", NdArray::f64(&[n, 3], positions));
    z.insert("directions", NdArray::f64(&[n, 3], directions));
    if appearance_dim > 0 {
        z.insert("camera_indices", NdArray::f64(&[n], indices));
    }
    z.insert("upstream_grad_density", NdArray::f64(&[n, 1], gd));
    z.insert("upstream_grad_rgb", NdArray::f64(&[n, 3], gr));
    Ok(z)
}

/// The shapes of [`example_input`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ExampleShape {
    /// Hidden width `H` of both MLPs.
    pub hidden: usize,
    /// Geometry features `G`.
    pub geo: usize,
    /// Appearance embedding width `A` (0: no `appearance_embedding`, no `camera_indices`).
    pub appearance_dim: usize,
    /// Rows `I` of the appearance table.
    pub images: usize,
    /// Samples `N`.
    pub samples: usize,
    /// Half-width of the table's and the embeddings' uniform values.
    pub scale: f64,
}
