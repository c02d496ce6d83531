//! The nerfacto-like radiance field: hash encoding -> density MLP -> (density, geometry features),
//! then SH(direction) + geometry features (+ per-image appearance embedding) -> colour MLP -> RGB.
//!
//! Upstream: nerfstudio `fields/nerfacto_field.py::NerfactoField` (`get_density`, `get_outputs`):
//! `h = MLP_base(hash(x))` (num_layers 2: hash -> 64 -> 1 + 15), `sigma = trunc_exp(h_0)`
//! (`field_components/activations.py::_TruncExp`: forward `exp(x)`, backward `g exp(min(x, 15))`),
//! `rgb = sigmoid(MLP_head([SH(d), h_1..15, a_image]))` (64 -> 64 -> 3). nerfacto also scales
//! densities by `average_init_density` (1.0 by default, omitted here). The MLPs are bias-free as
//! tcnn's fully fused networks that nerfacto uses on a GPU ([`crate::nerf::mlp`]).

// Numeric kernels index several arrays with one loop variable (corners, axes, features, layers);
// index loops state that correspondence more plainly than zipped iterators.
#![allow(clippy::needless_range_loop, clippy::too_many_arguments)]

use crate::nerf::hashgrid::{HashGrid, HashGridConfig};
use crate::nerf::mlp::{fill_prefix, grow, Activation, Mlp};
use crate::nerf::sh::{self, ShConvention, SH_DIM};
use crate::nerf::NerfError;
use crate::util::rng::Rng;
use crate::Real;

/// trunc_exp's clamp of the backward pass.
pub const TRUNC_EXP_MAX: f64 = 15.0;

/// Shape of the field.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FieldConfig {
    pub grid: HashGridConfig,
    /// Hidden width of both MLPs (nerfacto: 64).
    pub hidden: usize,
    /// Geometry features passed to the colour MLP (nerfacto: 15).
    pub geo_features: usize,
    /// Per-image appearance embedding width (nerfacto: 32; 0 disables it).
    pub appearance_dim: usize,
    /// Number of training images (rows of the appearance table).
    pub num_images: usize,
    pub sh: ShConvention,
    /// Degree of the direction encoding, 1..=4 (nerfstudio `SHEncoding(levels)`, tcnn's
    /// `degree`; nerfacto: 4): the colour network sees the first `degree^2` of the 16 SH
    /// components and the rest are held at zero (so the layout of the colour network does not
    /// depend on it). 1 makes the colour independent of the view direction.
    #[serde(default = "default_sh_degree")]
    pub sh_degree: usize,
    /// Initial table values are uniform in `[-init, init]`.
    pub table_init: f64,
}

fn default_sh_degree() -> usize {
    4
}

impl Default for FieldConfig {
    fn default() -> Self {
        FieldConfig {
            grid: HashGridConfig::default(),
            hidden: 64,
            geo_features: 15,
            appearance_dim: 0,
            num_images: 0,
            sh: ShConvention::Tcnn,
            sh_degree: 4,
            table_init: 1e-4,
        }
    }
}

/// The field's parameters.
#[derive(Clone, Debug)]
///
/// The fields are private: the grid and both MLPs are shaped by the configuration and the
/// appearance table has `num_images x appearance_dim` values, so a field is made by
/// [`NerfField::new`] and its values change through [`NerfField::params_mut`].
pub struct NerfField<T: Real> {
    pub(in crate::nerf) config: FieldConfig,
    pub(in crate::nerf) grid: HashGrid<T>,
    pub(in crate::nerf) density_mlp: Mlp<T>,
    pub(in crate::nerf) color_mlp: Mlp<T>,
    /// `num_images x appearance_dim`.
    pub(in crate::nerf) appearance: Vec<T>,
    /// Per-level factors of the encoding during a coarse-to-fine schedule
    /// ([`NerfField::set_level_weights`]; empty: every level as encoded).
    level_weights: Vec<T>,
}

/// The parameter values of a [`NerfField`] for in-place changes (shapes fixed): the hash table,
/// each layer of both MLPs and the appearance table.
#[derive(Debug)]
pub struct FieldParamsMut<'a, T> {
    /// The hash table, `L * 2^T` rows of `F`.
    pub table: &'a mut [T],
    /// The density MLP's layers (`out x in` each).
    pub density_mlp: Vec<&'a mut [T]>,
    /// The colour MLP's layers (`out x in` each).
    pub color_mlp: Vec<&'a mut [T]>,
    /// `num_images x appearance_dim`.
    pub appearance: &'a mut [T],
}

/// Activations kept from the forward pass of one chunk.
#[derive(Clone, Debug, Default)]
pub struct FieldCache<T> {
    pub enc: Vec<T>,
    pub density_acts: Vec<Vec<T>>,
    pub color_in: Vec<T>,
    pub color_acts: Vec<Vec<T>>,
    /// The backward passes' gradient buffers: only lengthened, never shortened
    /// ([`super::mlp::grow`]), so that they are not zero-filled again for every chunk.
    scratch_a: Vec<T>,
    scratch_b: Vec<T>,
    /// The geometry columns of the first colour layer (`hidden x geo`) in the forward pass.
    w_geo: Vec<T>,
    grad_color_in: Vec<T>,
    /// [`NerfField::forward_rays`]: geometry features (`n x geo`), per-ray SH values
    /// (`rays x 16`) and per-ray first-layer terms (`rays x hidden`).
    geo: Vec<T>,
    ray_sh: Vec<T>,
    ray_terms: Vec<T>,
}

/// Field caches kept for reuse between evaluations (one per task that is running), so that
/// the activation buffers of a chunk are neither allocated nor zero-filled again for every chunk
/// and step. What a cache holds never reaches a result: every evaluation writes the rows it reads.
/// Cloning gives an empty pool.
#[derive(Debug, Default)]
pub struct CachePool<T>(std::sync::Mutex<Vec<FieldCache<T>>>);

impl<T: Default> CachePool<T> {
    /// A cache from the pool (an empty one when none is free).
    pub fn take(&self) -> FieldCache<T> {
        let mut free = self.0.lock().unwrap_or_else(|e| e.into_inner());
        free.pop().unwrap_or_default()
    }

    /// Returns a cache to the pool.
    pub fn put(&self, cache: FieldCache<T>) {
        self.0.lock().unwrap_or_else(|e| e.into_inner()).push(cache);
    }

    /// Runs `f` with a cache of the pool and returns the cache afterwards.
    pub fn with<R>(&self, f: impl FnOnce(&mut FieldCache<T>) -> R) -> R {
        let mut c = self.take();
        let r = f(&mut c);
        self.put(c);
        r
    }
}

impl<T> Clone for CachePool<T> {
    fn clone(&self) -> Self {
        CachePool(std::sync::Mutex::new(Vec::new()))
    }
}

/// The samples of a chunk grouped by ray: samples `offsets[r]..offsets[r + 1]` lie on ray `r`,
/// whose unit direction is `dirs[r]` and whose training image is `images[r]`.
#[derive(Clone, Copy, Debug)]
pub struct RayGroups<'a> {
    pub offsets: &'a [usize],
    pub dirs: &'a [[f64; 3]],
    pub images: &'a [u32],
}

/// Gradients of the dense (non-table) parameters.
#[derive(Clone, Debug, PartialEq)]
pub struct DenseGrads<T> {
    pub density_mlp: Vec<Vec<T>>,
    pub color_mlp: Vec<Vec<T>>,
    pub appearance: Vec<T>,
}

impl<T: Real> DenseGrads<T> {
    /// Zero gradients shaped like `field`.
    pub fn zeros(field: &NerfField<T>) -> Self {
        DenseGrads {
            density_mlp: field
                .density_mlp
                .weights
                .iter()
                .map(|w| vec![T::zero(); w.len()])
                .collect(),
            color_mlp: field
                .color_mlp
                .weights
                .iter()
                .map(|w| vec![T::zero(); w.len()])
                .collect(),
            appearance: vec![T::zero(); field.appearance.len()],
        }
    }
    /// `self += other`, element by element.
    pub fn add(&mut self, other: &Self) {
        for (a, b) in self
            .density_mlp
            .iter_mut()
            .chain(self.color_mlp.iter_mut())
            .zip(other.density_mlp.iter().chain(other.color_mlp.iter()))
        {
            a.iter_mut().zip(b).for_each(|(x, y)| *x += *y);
        }
        self.appearance
            .iter_mut()
            .zip(&other.appearance)
            .for_each(|(x, y)| *x += *y);
    }
    /// Sets every gradient to zero.
    pub fn clear(&mut self) {
        for a in self.density_mlp.iter_mut().chain(self.color_mlp.iter_mut()) {
            a.iter_mut().for_each(|x| *x = T::zero());
        }
        self.appearance.iter_mut().for_each(|x| *x = T::zero());
    }
}

impl<T: Real> NerfField<T> {
    /// A freshly initialised field.
    pub fn new(config: FieldConfig, rng: &mut Rng) -> Result<Self, NerfError> {
        if config.hidden == 0 || config.geo_features == 0 {
            return Err(NerfError::Config(
                "hidden width and geometry features must be positive".into(),
            ));
        }
        if !(1..=4).contains(&config.sh_degree) {
            return Err(NerfError::Config(format!(
                "the SH degree of the direction encoding must be 1..=4, got {}",
                config.sh_degree
            )));
        }
        let grid = HashGrid::new(config.grid, config.table_init, &mut rng.fork(1))?;
        let density_mlp = Mlp::new(
            &[
                config.grid.out_dim(),
                config.hidden,
                1 + config.geo_features,
            ],
            Activation::Relu,
            Activation::None,
            &mut rng.fork(2),
        );
        let color_mlp = Mlp::new(
            &[
                SH_DIM + config.geo_features + config.appearance_dim,
                config.hidden,
                config.hidden,
                3,
            ],
            Activation::Relu,
            Activation::Sigmoid,
            &mut rng.fork(3),
        );
        let mut ar = rng.fork(4);
        let appearance = (0..config.num_images * config.appearance_dim)
            .map(|_| T::of(ar.normal() * 0.1))
            .collect();
        Ok(NerfField {
            config,
            grid,
            density_mlp,
            color_mlp,
            appearance,
            level_weights: Vec::new(),
        })
    }

    /// Scales the encoding of level `l` by `w[l]` in every later forward (`enc_l <- w_l enc_l`)
    /// and its gradient in every backward (`dL/d enc_l <- w_l dL/d (w_l enc_l)`), the
    /// coarse-to-fine window of training (`TrainOptions::coarse_to_fine`); an empty slice, or one
    /// of all ones, turns it off (the field as encoded, bit for bit).
    pub fn set_level_weights(&mut self, w: &[T]) {
        if w.iter().all(|x| *x == T::one()) {
            self.level_weights.clear();
        } else {
            assert_eq!(
                w.len(),
                self.grid.config.levels,
                "one weight per hash-grid level"
            );
            self.level_weights = w.to_vec();
        }
    }

    /// `x[i L F + l F + f] *= level_weights[l]` over the rows of `x` (no-op when off).
    fn scale_levels(&self, x: &mut [T]) {
        if self.level_weights.is_empty() {
            return;
        }
        let f = self.grid.config.features;
        for row in x.chunks_exact_mut(self.grid.config.out_dim()) {
            for (lv, &w) in row.chunks_exact_mut(f).zip(&self.level_weights) {
                lv.iter_mut().for_each(|v| *v *= w);
            }
        }
    }

    /// Densities only (for the occupancy grid): `sigma = exp(h_0)` at `n` normalised positions.
    pub fn density_only(&self, pos: &[T], cache: &mut FieldCache<T>, out: &mut [T]) {
        let n = pos.len() / 3;
        self.encode(pos, cache);
        self.density_mlp
            .forward(&cache.enc, n, &mut cache.density_acts);
        let dout = self.density_mlp.out_dim();
        let h = &cache.density_acts[cache.density_acts.len() - 1];
        for i in 0..n {
            out[i] = h[i * dout].exp();
        }
    }

    /// Hash-encodes `n` normalised positions into `cache.enc` (`n x L F`, levels outermost: see
    /// [`HashGrid::forward_batch`]).
    pub fn encode(&self, pos: &[T], cache: &mut FieldCache<T>) {
        let n = pos.len() / 3;
        let dim = self.grid.config.out_dim();
        cache.enc.resize(n * dim, T::zero());
        self.grid.forward_batch(pos, &mut cache.enc);
        self.scale_levels(&mut cache.enc);
    }

    /// Forward over one chunk of `n` samples: normalised positions (`n x 3`, in `[0, 1]`), unit
    /// directions (`n x 3`), image ids (for the appearance embedding; `None` uses the mean
    /// embedding). Writes densities (`n`) and colours (`n x 3`).
    pub fn forward(
        &self,
        pos: &[T],
        dirs: &[T],
        images: Option<&[u32]>,
        cache: &mut FieldCache<T>,
        density: &mut [T],
        rgb: &mut [T],
    ) {
        self.encode(pos, cache);
        self.forward_encoded(dirs, images, cache, density, rgb);
    }

    /// [`NerfField::forward`] from an encoding already in `cache.enc` (`n x L F`, one row per
    /// direction in `dirs`): the density MLP, SH and the colour MLP. Used where the encoding was
    /// computed by a density-only pass (early ray termination) and only a subset of rows is kept.
    pub fn forward_encoded(
        &self,
        dirs: &[T],
        images: Option<&[u32]>,
        cache: &mut FieldCache<T>,
        density: &mut [T],
        rgb: &mut [T],
    ) {
        self.forward_encoded_with(dirs, images, None, cache, density, rgb)
    }

    /// [`NerfField::forward_encoded`] where samples without an image id (`images = None`) use the
    /// embedding `novel` instead of the mean embedding (when given).
    pub fn forward_encoded_with(
        &self,
        dirs: &[T],
        images: Option<&[u32]>,
        novel: Option<&[T]>,
        cache: &mut FieldCache<T>,
        density: &mut [T],
        rgb: &mut [T],
    ) {
        let n = dirs.len() / 3;
        debug_assert_eq!(cache.enc.len(), n * self.grid.config.out_dim());
        self.density_mlp
            .forward(&cache.enc, n, &mut cache.density_acts);
        let dout = self.density_mlp.out_dim();
        let geo = self.config.geo_features;
        let ad = self.config.appearance_dim;
        let cin = self.color_mlp.in_dim();
        let sh_used = self.config.sh_degree * self.config.sh_degree;
        cache.color_in.resize(n * cin, T::zero());
        let mean_app = match novel {
            Some(a) if a.len() == self.config.appearance_dim => a.to_vec(),
            _ => self.mean_appearance(),
        };
        {
            let h = &cache.density_acts[cache.density_acts.len() - 1];
            for i in 0..n {
                density[i] = h[i * dout].exp();
                let row = &mut cache.color_in[i * cin..(i + 1) * cin];
                sh::encode(
                    self.config.sh,
                    &[dirs[3 * i], dirs[3 * i + 1], dirs[3 * i + 2]],
                    &mut row[..SH_DIM],
                );
                row[sh_used..SH_DIM].fill(T::zero());
                row[SH_DIM..SH_DIM + geo].copy_from_slice(&h[i * dout + 1..i * dout + 1 + geo]);
                if ad > 0 {
                    let emb = match images {
                        Some(ids) => {
                            let id = ids[i] as usize;
                            &self.appearance[id * ad..(id + 1) * ad]
                        }
                        None => &mean_app[..],
                    };
                    row[SH_DIM + geo..].copy_from_slice(emb);
                }
            }
        }
        self.color_mlp
            .forward(&cache.color_in, n, &mut cache.color_acts);
        rgb[..n * 3].copy_from_slice(&cache.color_acts[cache.color_acts.len() - 1]);
    }

    /// The geometry features of sample `i` of the last density pass on `cache` (the density
    /// network's outputs `h_1..h_15`, what the colour network sees besides the direction and the
    /// embedding).
    pub fn geometry_features<'a>(&self, cache: &'a FieldCache<T>, i: usize) -> &'a [T] {
        let dout = self.density_mlp.out_dim();
        let h = &cache.density_acts[cache.density_acts.len() - 1];
        &h[i * dout + 1..i * dout + 1 + self.config.geo_features]
    }

    /// The part of the colour network's first pre-activation that is constant along a ray, one
    /// row of `hidden` values per direction in `dirs` (written to `out`).
    ///
    /// With the first layer's weights split by input block, `W_1 = [W_s | W_g | W_a]`,
    /// `z_1 = [SH(d), g, a] W_1^T = g W_g^T + (SH(d) W_s^T + a W_a^T)`. Along one ray of a render
    /// the direction `d` and the embedding `a` are fixed, so the bracket is computed once per ray
    /// here and [`NerfField::colors_from_geometry`] adds it to the per-sample product (the same
    /// sum as [`NerfField::forward_encoded_with`] in another order: equal up to rounding).
    /// `novel` is the embedding (`None` or a wrong length: the mean embedding).
    pub fn color_ray_terms(&self, dirs: &[[f64; 3]], novel: Option<&[T]>, out: &mut Vec<T>) {
        let hidden = self.color_mlp.dims[1];
        let cin = self.color_mlp.in_dim();
        let geo = self.config.geo_features;
        let ad = self.config.appearance_dim;
        let sh_used = self.config.sh_degree * self.config.sh_degree;
        let w1 = &self.color_mlp.weights[0];
        let mut app_term = vec![T::zero(); hidden];
        if ad > 0 {
            let app = match novel {
                Some(a) if a.len() == ad => a.to_vec(),
                _ => self.mean_appearance(),
            };
            for j in 0..hidden {
                let row = &w1[j * cin + SH_DIM + geo..(j + 1) * cin];
                app_term[j] = row
                    .iter()
                    .zip(&app)
                    .fold(T::zero(), |s, (w, a)| s + *w * *a);
            }
        }
        out.resize(dirs.len() * hidden, T::zero());
        let mut shv = [T::zero(); SH_DIM];
        for (r, d) in dirs.iter().enumerate() {
            sh::encode(
                self.config.sh,
                &[T::of(d[0]), T::of(d[1]), T::of(d[2])],
                &mut shv,
            );
            let o = &mut out[r * hidden..(r + 1) * hidden];
            for j in 0..hidden {
                let row = &w1[j * cin..j * cin + sh_used];
                o[j] = row
                    .iter()
                    .zip(&shv[..sh_used])
                    .fold(app_term[j], |s, (w, v)| s + *w * *v);
            }
        }
    }

    /// Colours (`k x 3`, into `rgb`) of `k` samples from their geometry features `geo`
    /// (`k x geo_features`, [`NerfField::geometry_features`]) and the per-ray terms of
    /// [`NerfField::color_ray_terms`] (`ray_of[i]`: the row of sample `i`):
    /// `rgb = MLP_head(relu(g W_g^T + term_ray))` from the second layer on.
    pub fn colors_from_geometry(
        &self,
        geo: &[T],
        ray_of: &[usize],
        ray_terms: &[T],
        cache: &mut FieldCache<T>,
        rgb: &mut [T],
    ) {
        let k = ray_of.len();
        let hidden = self.color_mlp.dims[1];
        self.geometry_product(geo, k, &mut cache.w_geo, &mut cache.color_acts);
        let z = &mut cache.color_acts[0];
        for (i, &r) in ray_of.iter().enumerate() {
            let zi = &mut z[i * hidden..(i + 1) * hidden];
            for (a, b) in zi.iter_mut().zip(&ray_terms[r * hidden..(r + 1) * hidden]) {
                *a += *b;
            }
        }
        self.color_tail(k, &mut cache.color_acts, rgb);
    }

    /// The per-sample part of the first colour pre-activation, `g W_g^T` for the `n` rows of
    /// `geo`, into `acts[0]` (sized for the colour network's layers); `w_geo` is scratch for `W_g`.
    fn geometry_product(&self, geo: &[T], n: usize, w_geo: &mut Vec<T>, acts: &mut Vec<Vec<T>>) {
        let hidden = self.color_mlp.dims[1];
        self.geometry_block_weights(w_geo);
        acts.resize_with(self.color_mlp.weights.len(), Vec::new);
        let z = &mut acts[0];
        z.resize(n * hidden, T::zero());
        T::gemm(
            n,
            hidden,
            self.config.geo_features,
            T::one(),
            geo,
            false,
            w_geo,
            true,
            false,
            z,
            false,
        );
    }

    /// The colour network from its first pre-activation in `acts[0]` on: the colours of the `n`
    /// rows into `rgb`.
    fn color_tail(&self, n: usize, acts: &mut Vec<Vec<T>>, rgb: &mut [T]) {
        self.color_mlp.forward_from_first_preactivation(n, acts);
        rgb[..3 * n].copy_from_slice(&acts[acts.len() - 1][..3 * n]);
    }

    /// The columns of the first colour layer that multiply the geometry features, `W_g`
    /// (`hidden x geo_features`, row-major), into `out`.
    fn geometry_block_weights(&self, out: &mut Vec<T>) {
        let gd = self.config.geo_features;
        self.first_layer_columns(std::slice::from_ref(&(SH_DIM..SH_DIM + gd)), out);
    }

    /// The columns `ranges` (in order) of every row of the first colour layer's weights
    /// (`hidden x in`, row-major), one row after the other, into `out`.
    fn first_layer_columns(&self, ranges: &[std::ops::Range<usize>], out: &mut Vec<T>) {
        let hidden = self.color_mlp.dims[1];
        let cin = self.color_mlp.in_dim();
        let w1 = &self.color_mlp.weights[0];
        out.clear();
        for row in w1.chunks_exact(cin).take(hidden) {
            for r in ranges {
                out.extend_from_slice(&row[r.clone()]);
            }
        }
    }

    /// The density network over the encodings in `cache.enc` (`n` rows): its activations go to
    /// `cache.density_acts`.
    pub fn density_network(&self, n: usize, cache: &mut FieldCache<T>) {
        self.density_mlp
            .forward(&cache.enc, n, &mut cache.density_acts);
    }

    /// [`NerfField::forward_encoded_with`] after the density network, for samples grouped by ray
    /// (training): the same densities and colours, with the first colour layer split as in
    /// [`NerfField::color_ray_terms`], `z_1 = g W_g^T + (SH(d_r) W_s^T + a_{image(r)} W_a^T)`, so
    /// that the direction and embedding blocks are multiplied once per ray instead of once per
    /// sample (equal up to rounding). `cache.density_acts` must hold the density network's
    /// activations of the samples. Keeps what [`NerfField::backward_rays`] needs.
    pub fn forward_rays(
        &self,
        rays: &RayGroups,
        cache: &mut FieldCache<T>,
        density: &mut [T],
        rgb: &mut [T],
    ) {
        let n = rays.offsets.last().copied().unwrap_or(0);
        let nr = rays.dirs.len();
        let dout = self.density_mlp.out_dim();
        let gd = self.config.geo_features;
        let ad = self.config.appearance_dim;
        let hidden = self.color_mlp.dims[1];
        let sh_used = self.config.sh_degree * self.config.sh_degree;
        {
            let h = &cache.density_acts[cache.density_acts.len() - 1];
            cache.geo.resize(n * gd, T::zero());
            for i in 0..n {
                density[i] = h[i * dout].exp();
                cache.geo[i * gd..(i + 1) * gd]
                    .copy_from_slice(&h[i * dout + 1..i * dout + 1 + gd]);
            }
        }
        // per ray [SH(d_r) | a_image(r)], times the matching columns of W_1
        let ri = SH_DIM + ad;
        cache.ray_sh.resize(nr * ri, T::zero());
        for r in 0..nr {
            let d = rays.dirs[r];
            let row = &mut cache.ray_sh[r * ri..(r + 1) * ri];
            sh::encode(
                self.config.sh,
                &[T::of(d[0]), T::of(d[1]), T::of(d[2])],
                &mut row[..SH_DIM],
            );
            row[sh_used..SH_DIM].fill(T::zero());
            let id = rays.images[r] as usize;
            row[SH_DIM..].copy_from_slice(&self.appearance[id * ad..(id + 1) * ad]);
        }
        self.ray_block_weights(&mut cache.grad_color_in);
        cache.ray_terms.resize(nr * hidden, T::zero());
        T::gemm(
            nr,
            hidden,
            ri,
            T::one(),
            &cache.ray_sh,
            false,
            &cache.grad_color_in,
            true,
            false,
            &mut cache.ray_terms,
            false,
        );
        self.geometry_product(&cache.geo, n, &mut cache.w_geo, &mut cache.color_acts);
        let z = &mut cache.color_acts[0];
        for r in 0..nr {
            let t = &cache.ray_terms[r * hidden..(r + 1) * hidden];
            for i in rays.offsets[r]..rays.offsets[r + 1] {
                for (a, b) in z[i * hidden..(i + 1) * hidden].iter_mut().zip(t) {
                    *a += *b;
                }
            }
        }
        self.color_tail(n, &mut cache.color_acts, rgb);
    }

    /// The columns of the first colour layer that multiply the direction and the embedding,
    /// `[W_s | W_a]` (`hidden x (16 + appearance_dim)`, row-major), into `out`.
    fn ray_block_weights(&self, out: &mut Vec<T>) {
        let cin = self.color_mlp.in_dim();
        let gd = self.config.geo_features;
        self.first_layer_columns(&[0..SH_DIM, SH_DIM + gd..cin], out);
    }

    /// Backward of [`NerfField::forward_rays`] (the same gradients as [`NerfField::backward`] up
    /// to rounding): with `dz_1` the gradient of the first colour pre-activation and
    /// `S_r = sum_{s in r} dz_1,s`, `dW_g = dz_1^T g`, `dW_s = S_r^T SH(d_r)`, `dW_a = S_r^T a`,
    /// `dL/da_image += S_r W_a`, `dL/dg = dz_1 W_g`; the density network's backward as in
    /// [`NerfField::backward`]. `grad_dirs` (`rays x 3`), when given, receives `dL/dd_r` through
    /// the SH encoding (for the pose refinement).
    #[allow(clippy::too_many_arguments)]
    pub fn backward_rays(
        &self,
        rays: &RayGroups,
        cache: &mut FieldCache<T>,
        grad_density: &[T],
        grad_rgb: &[T],
        grads: &mut DenseGrads<T>,
        grad_enc: &mut [T],
        mut grad_dirs: Option<&mut [T]>,
    ) {
        let n = rays.offsets.last().copied().unwrap_or(0);
        let nr = rays.dirs.len();
        let gd = self.config.geo_features;
        let ad = self.config.appearance_dim;
        let hidden = self.color_mlp.dims[1];
        let cin = self.color_mlp.in_dim();
        let sh_used = self.config.sh_degree * self.config.sh_degree;
        let mut g = std::mem::take(&mut cache.scratch_a);
        fill_prefix(&mut g, &grad_rgb[..n * 3]);
        self.color_mlp.backward_to_first_preactivation(
            n,
            &cache.color_acts,
            &mut g,
            &mut cache.scratch_b,
            &mut grads.color_mlp,
        );
        // g = dz_1 (n x hidden). dW_g into a block, then into its columns of dW_1
        let mut block = std::mem::take(&mut cache.grad_color_in);
        block.clear();
        block.resize(hidden * gd, T::zero());
        T::gemm(
            hidden,
            gd,
            n,
            T::one(),
            &g[..n * hidden],
            true,
            &cache.geo,
            false,
            false,
            &mut block,
            false,
        );
        let gw1 = &mut grads.color_mlp[0];
        for j in 0..hidden {
            for k in 0..gd {
                gw1[j * cin + SH_DIM + k] += block[j * gd + k];
            }
        }
        // S_r = sum of dz_1 over the ray's samples; dW_[s|a] = S^T [SH | a], d[SH | a] = S W_[s|a]
        let ri = SH_DIM + ad;
        let mut sums = std::mem::take(&mut cache.ray_terms);
        sums.clear();
        sums.resize(nr * hidden, T::zero());
        for r in 0..nr {
            let acc = &mut sums[r * hidden..(r + 1) * hidden];
            for i in rays.offsets[r]..rays.offsets[r + 1] {
                for (a, b) in acc.iter_mut().zip(&g[i * hidden..(i + 1) * hidden]) {
                    *a += *b;
                }
            }
        }
        block.clear();
        block.resize(hidden * ri, T::zero());
        T::gemm(
            hidden,
            ri,
            nr,
            T::one(),
            &sums,
            true,
            &cache.ray_sh,
            false,
            false,
            &mut block,
            false,
        );
        for j in 0..hidden {
            let row = &mut gw1[j * cin..(j + 1) * cin];
            for k in 0..SH_DIM {
                row[k] += block[j * ri + k];
            }
            for k in 0..ad {
                row[SH_DIM + gd + k] += block[j * ri + SH_DIM + k];
            }
        }
        self.ray_block_weights(&mut block);
        let mut gin = std::mem::take(&mut cache.scratch_b);
        grow(&mut gin, nr * ri);
        T::gemm(
            nr,
            ri,
            hidden,
            T::one(),
            &sums,
            false,
            &block,
            false,
            false,
            &mut gin[..nr * ri],
            false,
        );
        let mut gsh = [T::zero(); SH_DIM];
        for r in 0..nr {
            let gr = &gin[r * ri..(r + 1) * ri];
            let id = rays.images[r] as usize;
            for k in 0..ad {
                grads.appearance[id * ad + k] += gr[SH_DIM + k];
            }
            if let Some(gdir) = grad_dirs.as_deref_mut() {
                // the components held at zero do not depend on the direction
                gsh[..sh_used].copy_from_slice(&gr[..sh_used]);
                gsh[sh_used..].fill(T::zero());
                let d = rays.dirs[r];
                let mut g3 = [T::zero(); 3];
                sh::backward(
                    self.config.sh,
                    &[T::of(d[0]), T::of(d[1]), T::of(d[2])],
                    &gsh,
                    &mut g3,
                );
                gdir[3 * r..3 * r + 3].copy_from_slice(&g3);
            }
        }
        cache.scratch_b = gin;
        cache.ray_terms = sums;
        // dL/dg = dz_1 W_g, into the density network's output gradient
        self.geometry_block_weights(&mut block);
        let mut dg = std::mem::take(&mut cache.color_in);
        dg.resize(n * gd, T::zero());
        T::gemm(
            n,
            gd,
            hidden,
            T::one(),
            &g[..n * hidden],
            false,
            &block,
            false,
            false,
            &mut dg,
            false,
        );
        self.density_backward(
            cache,
            &mut g,
            &grad_density[..n],
            (&dg, gd, 0),
            grads,
            grad_enc,
        );
        cache.scratch_a = g;
        cache.grad_color_in = block;
        cache.color_in = dg;
    }

    /// The mean appearance embedding (used for novel views).
    pub fn mean_appearance(&self) -> Vec<T> {
        let ad = self.config.appearance_dim;
        let ni = self.config.num_images.max(1);
        let mut m = vec![T::zero(); ad];
        for i in 0..self.config.num_images {
            for k in 0..ad {
                m[k] += self.appearance[i * ad + k];
            }
        }
        m.iter_mut().for_each(|v| *v /= T::of(ni as f64));
        m
    }

    /// Backward of [`NerfField::forward`] for the same chunk: adds the dense gradients into
    /// `grads` and writes `dL/d encoding` (`n x L F`) into `grad_enc` for the table pass.
    #[allow(clippy::too_many_arguments)]
    pub fn backward(
        &self,
        images: Option<&[u32]>,
        cache: &mut FieldCache<T>,
        density: &[T],
        grad_density: &[T],
        grad_rgb: &[T],
        grads: &mut DenseGrads<T>,
        grad_enc: &mut [T],
    ) {
        let n = density.len();
        let geo = self.config.geo_features;
        let ad = self.config.appearance_dim;
        let cin = self.color_mlp.in_dim();
        let mut g = std::mem::take(&mut cache.scratch_a);
        fill_prefix(&mut g, &grad_rgb[..n * 3]);
        let mut gin = std::mem::take(&mut cache.grad_color_in);
        gin.resize(n * cin, T::zero());
        self.color_mlp.backward(
            &cache.color_in,
            n,
            &cache.color_acts,
            &mut g,
            &mut cache.scratch_b,
            &mut grads.color_mlp,
            Some(&mut gin),
        );
        if ad > 0 {
            if let Some(ids) = images {
                for i in 0..n {
                    let id = ids[i] as usize;
                    for k in 0..ad {
                        grads.appearance[id * ad + k] += gin[i * cin + SH_DIM + geo + k];
                    }
                }
            }
        }
        self.density_backward(
            cache,
            &mut g,
            &grad_density[..n],
            (&gin, cin, SH_DIM),
            grads,
            grad_enc,
        );
        cache.scratch_a = g;
        cache.grad_color_in = gin;
    }

    /// The density network's backward from `dL/d sigma` (`grad_density`, one per sample of the
    /// chunk) and
    /// `dL/d g` of the geometry features (`geo = (values, stride, offset)`: sample `i`'s at
    /// `values[i stride + offset..]`). The gradient at the network's output is
    /// `[dL/d sigma exp(min(h_0, TRUNC_EXP_MAX)), dL/d g]` (`sigma = trunc_exp(h_0)`), written into
    /// `g` (`n x out`); adds the weight gradients into `grads` and writes `dL/d encoding` into
    /// `grad_enc`.
    fn density_backward(
        &self,
        cache: &mut FieldCache<T>,
        g: &mut Vec<T>,
        grad_density: &[T],
        geo: (&[T], usize, usize),
        grads: &mut DenseGrads<T>,
        grad_enc: &mut [T],
    ) {
        let n = grad_density.len();
        let dout = self.density_mlp.out_dim();
        let gd = self.config.geo_features;
        let (values, stride, offset) = geo;
        // every one of the first n dout values is written below
        assert_eq!(
            dout,
            1 + gd,
            "the density network outputs sigma and the geometry features"
        );
        grow(g, n * dout);
        let clamp = T::of(TRUNC_EXP_MAX);
        let h = &cache.density_acts[cache.density_acts.len() - 1];
        for i in 0..n {
            g[i * dout] = grad_density[i] * h[i * dout].min(clamp).exp();
            let at = i * stride + offset;
            g[i * dout + 1..i * dout + 1 + gd].copy_from_slice(&values[at..at + gd]);
        }
        self.density_mlp.backward(
            &cache.enc,
            n,
            &cache.density_acts,
            g,
            &mut cache.scratch_b,
            &mut grads.density_mlp,
            Some(&mut *grad_enc),
        );
        self.scale_levels(&mut grad_enc[..n * self.grid.config.out_dim()]);
    }

    /// `dL/d direction` of each sample of the last [`NerfField::backward`] on this `cache`
    /// (through the SH encoding; the directions as given, not re-normalised), `n x 3`. Used by the
    /// pose refinement, whose rotation moves the ray directions.
    pub fn backward_directions(&self, dirs: &[T], cache: &FieldCache<T>, grad_dirs: &mut [T]) {
        let cin = self.color_mlp.in_dim();
        let n = dirs.len() / 3;
        let sh_used = self.config.sh_degree * self.config.sh_degree;
        let mut gsh = [T::zero(); SH_DIM];
        for i in 0..n {
            let mut g = [T::zero(); 3];
            // the components held at zero do not depend on the direction
            gsh[..sh_used].copy_from_slice(&cache.grad_color_in[i * cin..i * cin + sh_used]);
            sh::backward(
                self.config.sh,
                &[dirs[3 * i], dirs[3 * i + 1], dirs[3 * i + 2]],
                &gsh,
                &mut g,
            );
            grad_dirs[3 * i..3 * i + 3].copy_from_slice(&g);
        }
    }

    /// Number of parameters (table + MLPs + embeddings).
    pub fn num_params(&self) -> usize {
        self.grid.table.len()
            + self.density_mlp.num_params()
            + self.color_mlp.num_params()
            + self.appearance.len()
    }

    /// The field's configuration.
    pub fn config(&self) -> &FieldConfig {
        &self.config
    }

    /// The hash grid.
    pub fn grid(&self) -> &HashGrid<T> {
        &self.grid
    }

    /// The density MLP (hash encoding -> density and geometry features).
    pub fn density_mlp(&self) -> &Mlp<T> {
        &self.density_mlp
    }

    /// The colour MLP (SH, geometry features, appearance -> RGB).
    pub fn color_mlp(&self) -> &Mlp<T> {
        &self.color_mlp
    }

    /// The per-image appearance embeddings, `num_images x appearance_dim`.
    pub fn appearance(&self) -> &[T] {
        &self.appearance
    }

    /// Every parameter value for in-place changes; no shape can change through it.
    pub fn params_mut(&mut self) -> FieldParamsMut<'_, T> {
        FieldParamsMut {
            table: self.grid.table_mut(),
            density_mlp: self.density_mlp.weights_mut(),
            color_mlp: self.color_mlp.weights_mut(),
            appearance: &mut self.appearance,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nerf::hashgrid::HashVariant;

    fn tiny(rng: &mut Rng) -> NerfField<f64> {
        let cfg = FieldConfig {
            grid: HashGridConfig {
                variant: HashVariant::Tcnn,
                levels: 3,
                min_res: 2.0,
                max_res: 8.0,
                log2_table: 5,
                features: 2,
            },
            hidden: 8,
            geo_features: 3,
            appearance_dim: 2,
            num_images: 3,
            sh: ShConvention::Tcnn,
            sh_degree: 4,
            table_init: 0.5,
        };
        NerfField::new(cfg, rng).unwrap()
    }

    /// The render's colour path (per-ray first-layer terms plus the per-sample product of the
    /// geometry features) gives the colours of the full forward, for each SH degree and for the
    /// mean and a given embedding.
    #[test]
    fn colors_from_geometry_equal_the_full_forward() {
        let mut rng = Rng::new(5);
        for degree in [1, 2, 4] {
            let mut f = tiny(&mut rng);
            f.config.sh_degree = degree;
            let rays = 4;
            let per_ray = 3;
            let n = rays * per_ray;
            let pos: Vec<f64> = (0..3 * n).map(|_| rng.uniform()).collect();
            let ray_dirs: Vec<[f64; 3]> = (0..rays)
                .map(|_| {
                    let v = [rng.normal(), rng.normal(), rng.normal()];
                    let r = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
                    [v[0] / r, v[1] / r, v[2] / r]
                })
                .collect();
            let ray_of: Vec<usize> = (0..n).map(|i| i / per_ray).collect();
            let dirs: Vec<f64> = ray_of.iter().flat_map(|&r| ray_dirs[r]).collect();
            let novel = [0.3, -0.7];
            for emb in [None, Some(&novel[..])] {
                let mut cache = FieldCache::default();
                let (mut sig, mut rgb) = (vec![0.0; n], vec![0.0; 3 * n]);
                f.encode(&pos, &mut cache);
                f.forward_encoded_with(&dirs, None, emb, &mut cache, &mut sig, &mut rgb);
                let mut c2 = FieldCache::default();
                let mut dens = vec![0.0; n];
                f.density_only(&pos, &mut c2, &mut dens);
                let geo: Vec<f64> = (0..n)
                    .flat_map(|i| f.geometry_features(&c2, i).to_vec())
                    .collect();
                let mut terms = Vec::new();
                f.color_ray_terms(&ray_dirs, emb, &mut terms);
                let mut rgb2 = vec![0.0; 3 * n];
                f.colors_from_geometry(&geo, &ray_of, &terms, &mut c2, &mut rgb2);
                for (a, b) in rgb.iter().zip(&rgb2) {
                    assert!((a - b).abs() < 1e-14, "degree {degree}: {a} vs {b}");
                }
                assert_eq!(sig, dens);
            }
        }
    }

    /// The training path grouped by ray gives the per-sample path's densities, colours, dense
    /// gradients, encoding gradients and (summed over each ray's samples) direction gradients.
    #[test]
    fn ray_grouped_forward_and_backward_equal_the_per_sample_path() {
        let mut rng = Rng::new(9);
        for degree in [1, 4] {
            let mut f = tiny(&mut rng);
            f.config.sh_degree = degree;
            let counts = [2usize, 0, 3, 1];
            let mut offsets = vec![0usize];
            for c in counts {
                offsets.push(offsets.last().unwrap() + c);
            }
            let n = offsets[counts.len()];
            let ray_dirs: Vec<[f64; 3]> = counts
                .iter()
                .map(|_| {
                    let v = [rng.normal(), rng.normal(), rng.normal()];
                    let r = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
                    [v[0] / r, v[1] / r, v[2] / r]
                })
                .collect();
            let images: Vec<u32> = vec![2, 0, 1, 2];
            let pos: Vec<f64> = (0..3 * n).map(|_| rng.uniform()).collect();
            let mut dirs = Vec::new();
            let mut ids = Vec::new();
            for r in 0..counts.len() {
                for _ in offsets[r]..offsets[r + 1] {
                    dirs.extend(ray_dirs[r]);
                    ids.push(images[r]);
                }
            }
            let gsig: Vec<f64> = (0..n).map(|_| rng.normal()).collect();
            let grgb: Vec<f64> = (0..3 * n).map(|_| rng.normal()).collect();
            let dim = f.grid.config.out_dim();
            // per sample
            let mut c1 = FieldCache::default();
            let (mut s1, mut rgb1) = (vec![0.0; n], vec![0.0; 3 * n]);
            f.forward(&pos, &dirs, Some(&ids), &mut c1, &mut s1, &mut rgb1);
            let mut g1 = DenseGrads::zeros(&f);
            let mut e1 = vec![0.0; n * dim];
            f.backward(Some(&ids), &mut c1, &s1, &gsig, &grgb, &mut g1, &mut e1);
            let mut d1 = vec![0.0; 3 * n];
            f.backward_directions(&dirs, &c1, &mut d1);
            // per ray
            let groups = RayGroups {
                offsets: &offsets,
                dirs: &ray_dirs,
                images: &images,
            };
            let mut c2 = FieldCache::default();
            f.encode(&pos, &mut c2);
            f.density_network(n, &mut c2);
            let (mut s2, mut rgb2) = (vec![0.0; n], vec![0.0; 3 * n]);
            f.forward_rays(&groups, &mut c2, &mut s2, &mut rgb2);
            let mut g2 = DenseGrads::zeros(&f);
            let mut e2 = vec![0.0; n * dim];
            let mut d2 = vec![0.0; 3 * counts.len()];
            f.backward_rays(
                &groups,
                &mut c2,
                &gsig,
                &grgb,
                &mut g2,
                &mut e2,
                Some(&mut d2),
            );
            let close = |a: &[f64], b: &[f64], what: &str| {
                assert_eq!(a.len(), b.len(), "{what}");
                for (x, y) in a.iter().zip(b) {
                    assert!(
                        (x - y).abs() < 1e-12 * (1.0 + x.abs()),
                        "{what}: {x} vs {y}"
                    );
                }
            };
            close(&s1, &s2, "density");
            close(&rgb1, &rgb2, "rgb");
            for l in 0..g1.color_mlp.len() {
                close(&g1.color_mlp[l], &g2.color_mlp[l], "colour weights");
            }
            for l in 0..g1.density_mlp.len() {
                close(&g1.density_mlp[l], &g2.density_mlp[l], "density weights");
            }
            close(&g1.appearance, &g2.appearance, "appearance");
            close(&e1, &e2, "encoding");
            let mut d1r = vec![0.0; 3 * counts.len()];
            for r in 0..counts.len() {
                for i in offsets[r]..offsets[r + 1] {
                    for a in 0..3 {
                        d1r[3 * r + a] += d1[3 * i + a];
                    }
                }
            }
            close(&d1r, &d2, "directions");
            assert!(g2.appearance.iter().any(|v| *v != 0.0));
        }
    }

    #[test]
    fn backward_matches_finite_differences() {
        // as encoded, and with a coarse-to-fine window over the three levels
        for weights in [None, Some([1.0, 0.6, 0.0])] {
            let mut rng = Rng::new(21);
            let mut f = tiny(&mut rng);
            if let Some(w) = weights {
                f.set_level_weights(&w);
            }
            backward_matches_finite_differences_for(&f, &mut rng);
        }
    }

    fn backward_matches_finite_differences_for(f: &NerfField<f64>, rng: &mut Rng) {
        let n = 6;
        let pos: Vec<f64> = (0..3 * n).map(|_| rng.uniform()).collect();
        let dirs: Vec<f64> = (0..n)
            .flat_map(|_| {
                let v = [rng.normal(), rng.normal(), rng.normal()];
                let r = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
                [v[0] / r, v[1] / r, v[2] / r]
            })
            .collect();
        let ids: Vec<u32> = (0..n as u32).map(|i| i % 3).collect();
        let gd: Vec<f64> = (0..n).map(|_| rng.normal()).collect();
        let gr: Vec<f64> = (0..3 * n).map(|_| rng.normal()).collect();
        let loss = |f: &NerfField<f64>| {
            let mut c = FieldCache::default();
            let (mut d, mut r) = (vec![0.0; n], vec![0.0; 3 * n]);
            f.forward(&pos, &dirs, Some(&ids), &mut c, &mut d, &mut r);
            d.iter().zip(&gd).map(|(a, b)| a * b).sum::<f64>()
                + r.iter().zip(&gr).map(|(a, b)| a * b).sum::<f64>()
        };
        let mut c = FieldCache::default();
        let (mut d, mut r) = (vec![0.0; n], vec![0.0; 3 * n]);
        f.forward(&pos, &dirs, Some(&ids), &mut c, &mut d, &mut r);
        let mut grads = DenseGrads::zeros(f);
        let mut ge = vec![0.0; n * f.grid.config.out_dim()];
        f.backward(Some(&ids), &mut c, &d, &gd, &gr, &mut grads, &mut ge);
        let mut gt = vec![0.0; f.grid.table.len()];
        f.grid.backward_table(&pos, &ge, &mut gt, None);
        let h = 1e-6;
        // the central difference of the loss in the parameter `at` reaches, against `an`
        let check = |at: &dyn Fn(&mut NerfField<f64>) -> &mut f64, an: f64, what: &str| {
            let (mut a, mut b) = (f.clone(), f.clone());
            *at(&mut a) += h;
            *at(&mut b) -= h;
            let fd = (loss(&a) - loss(&b)) / (2.0 * h);
            assert!(
                (fd - an).abs() < 1e-6 * (1.0 + fd.abs()),
                "{what}: {fd} vs {an}"
            );
        };
        for i in (0..f.grid.table.len()).step_by(5) {
            check(&|g| &mut g.grid.table[i], gt[i], "table");
        }
        for l in 0..2 {
            for i in (0..f.density_mlp.weights[l].len()).step_by(3) {
                let an = grads.density_mlp[l][i];
                check(&|g| &mut g.density_mlp.weights[l][i], an, "density");
            }
        }
        for l in 0..3 {
            for i in (0..f.color_mlp.weights[l].len()).step_by(3) {
                check(
                    &|g| &mut g.color_mlp.weights[l][i],
                    grads.color_mlp[l][i],
                    "color",
                );
            }
        }
        for i in 0..f.appearance.len() {
            check(&|g| &mut g.appearance[i], grads.appearance[i], "appearance");
        }
    }

    #[test]
    fn sh_degree_limits_the_view_dependence_and_its_direction_gradient_matches() {
        let mut rng = Rng::new(22);
        let n = 5;
        let pos: Vec<f64> = (0..3 * n).map(|_| rng.uniform()).collect();
        let unit = |rng: &mut Rng| {
            let v = [rng.normal(), rng.normal(), rng.normal()];
            let r = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
            [v[0] / r, v[1] / r, v[2] / r]
        };
        let dirs: Vec<f64> = (0..n).flat_map(|_| unit(&mut rng)).collect();
        let other: Vec<f64> = (0..n).flat_map(|_| unit(&mut rng)).collect();
        let gr: Vec<f64> = (0..3 * n).map(|_| rng.normal()).collect();
        let ids: Vec<u32> = (0..n as u32).map(|i| i % 3).collect();
        let base = tiny(&mut rng);
        let with_degree = |deg: usize| {
            let mut cfg = *base.config();
            cfg.sh_degree = deg;
            let mut f = NerfField::<f64>::new(cfg, &mut Rng::new(23)).unwrap();
            f.grid.table.clone_from(&base.grid.table);
            f
        };
        let rgb = |f: &NerfField<f64>, dirs: &[f64]| {
            let mut c = FieldCache::default();
            let (mut d, mut r) = (vec![0.0; n], vec![0.0; 3 * n]);
            f.forward(&pos, dirs, Some(&ids), &mut c, &mut d, &mut r);
            (r, d, c)
        };
        // degree 1: the colour does not depend on the direction; degree 4 does
        let f1 = with_degree(1);
        assert_eq!(rgb(&f1, &dirs).0, rgb(&f1, &other).0);
        let f4 = with_degree(4);
        assert_ne!(rgb(&f4, &dirs).0, rgb(&f4, &other).0);
        assert!(NerfField::<f64>::new(
            FieldConfig {
                sh_degree: 5,
                ..*base.config()
            },
            &mut rng
        )
        .is_err());
        // degree 2: backward_directions against central differences of sum(g * rgb)
        for deg in [1, 2] {
            let f = with_degree(deg);
            let (_, d, mut c) = rgb(&f, &dirs);
            let mut grads = DenseGrads::zeros(&f);
            let mut ge = vec![0.0; n * f.grid.config.out_dim()];
            f.backward(
                Some(&ids),
                &mut c,
                &d,
                &vec![0.0; n],
                &gr,
                &mut grads,
                &mut ge,
            );
            let mut gd = vec![0.0; 3 * n];
            f.backward_directions(&dirs, &c, &mut gd);
            let loss = |dirs: &[f64]| {
                rgb(&f, dirs)
                    .0
                    .iter()
                    .zip(&gr)
                    .map(|(a, b)| a * b)
                    .sum::<f64>()
            };
            crate::util::assert_gradient(&format!("degree {deg}"), &dirs, &gd, 1e-6, 1e-6, loss);
            if deg == 1 {
                assert!(gd.iter().all(|&g| g == 0.0), "{gd:?}");
            }
        }
    }
}
