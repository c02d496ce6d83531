//! The trainer: a fresh model for the views, and the training loop (occupancy refreshes, batch
//! gradients, the sparse table update and the dense Adam update, logging, checkpoints).

// Numeric kernels index several arrays with one loop variable (corners, axes, features, layers);
// index loops state that correspondence more plainly than zipped iterators.
#![allow(clippy::needless_range_loop, clippy::too_many_arguments)]

use super::batch::draw_rays;
use super::checkpoint::AdamState;
use super::checkpoint::TrainProgress;
use super::checkpoint::{resume, write_checkpoint};
use super::evaluation::heldout_psnr_supersampled;
use super::evaluation::HistoryPoint;
use super::evaluation::TrainReport;
use super::gradients::batch_gradients;
use super::options::TrainOptions;
use super::schedule::learning_rate_at;
use super::schedule::occupancy_density_threshold;
use super::schedule::schedule_fraction;
use super::views::check_views;
use super::views::depth_points;
use super::views::hole_and_depth_rays;
use super::views::scene_box_padded;
use super::views::TrainingView;
use crate::nerf::field::DenseGrads;
use crate::nerf::field::NerfField;
use crate::nerf::model::{ModelMeta, NerfModel};
use crate::nerf::occupancy::OccupancyGrid;
use crate::nerf::NerfError;
use crate::nn::optim::SparseAdam;
use crate::util::rng::Rng;
use crate::Real;
use rayon::prelude::*;
use std::time::Instant;

pub(super) fn dense_params_mut<T: Real>(f: &mut NerfField<T>) -> Vec<&mut Vec<T>> {
    let mut v: Vec<&mut Vec<T>> = Vec::new();
    for w in f.density_mlp.weights.iter_mut() {
        v.push(w);
    }
    for w in f.color_mlp.weights.iter_mut() {
        v.push(w);
    }
    v.push(&mut f.appearance);
    v
}

pub(super) fn dense_grads_list<T: Real>(g: &DenseGrads<T>) -> Vec<&Vec<T>> {
    let mut v: Vec<&Vec<T>> = g.density_mlp.iter().chain(g.color_mlp.iter()).collect();
    v.push(&g.appearance);
    v
}

/// A level whose touched rows number at least `1 / SCAN_ROWS_AT` of its size is updated by
/// walking its row marks in order instead of sorting its list of rows (the same rows in the same
/// order; a sort of `n` rows costs about `n log n`, the walk the level's size).
const SCAN_ROWS_AT: usize = 16;

/// The sparse Adam step of one hash-grid level's touched rows (`list`: their table rows, each
/// once; `mark`: one flag per row of the level, set for the listed rows, level row `r` is table
/// row `first + r`), in ascending row order so that the parameter, gradient and moment arrays
/// (`[params, grads, m, v]` of the level, `features` values per row) are walked forward; the
/// order does not change the result, since each row is updated once. Leaves `list` empty and
/// `mark` clear.
fn update_touched_rows<T: Real>(
    c: &SparseAdam<T>,
    [p, g, m, v]: [&mut [T]; 4],
    list: &mut Vec<u32>,
    mark: &mut [bool],
    first: usize,
    features: usize,
) {
    if list.len() * SCAN_ROWS_AT >= mark.len() {
        // most of the level's rows: its marks in row order are the sorted list, and walking
        // them costs less than sorting it
        let rows = mark.iter().enumerate().filter(|(_, t)| **t).map(|(r, _)| r);
        c.update_rows(p, g, m, v, rows, features);
        mark.iter_mut().for_each(|t| *t = false);
    } else {
        list.sort_unstable();
        let local = |row: &u32| *row as usize - first;
        c.update_rows(p, g, m, v, list.iter().map(local), features);
        for row in list.iter() {
            mark[local(row)] = false;
        }
    }
    list.clear();
}

/// A freshly initialised model for `views` (scene cube from the views, all-occupied grid).
pub fn init_model<T: Real>(
    views: &[TrainingView],
    opts: &TrainOptions,
) -> Result<NerfModel<T>, NerfError> {
    check_views(views)?;
    if let Some(c) = &opts.coarse_to_fine {
        c.validate()?;
    }
    if opts.iterations == 0 || opts.rays_per_batch == 0 {
        return Err(NerfError::Config(
            "iterations and rays per batch must be positive".into(),
        ));
    }
    if !(opts.lr.is_finite() && opts.lr > 0.0 && opts.lr_final.is_finite() && opts.lr_final > 0.0) {
        return Err(NerfError::Config(format!(
            "the learning rates must be finite and positive, got lr {} and lr_final {}",
            opts.lr, opts.lr_final
        )));
    }
    crate::nerf::model::check_supersample(opts.eval_supersample)?;
    crate::nerf::model::check_supersample(opts.train_supersample)?;
    let mut fcfg = opts.field;
    if fcfg.appearance_dim > 0 {
        fcfg.num_images = views.len();
    } else {
        fcfg.num_images = 0;
    }
    let scene = scene_box_padded(views, opts.scene_padding)?;
    let occ_thr = occupancy_density_threshold(opts, &scene);
    let mut rng = Rng::new(opts.seed);
    let field = NerfField::<T>::new(fcfg, &mut rng)?;
    let train_poses = if fcfg.appearance_dim > 0 {
        views
            .iter()
            .map(|v| {
                let q = v.pose.quat();
                let t = v.pose.translation;
                [q.w, q.x, q.y, q.z, t.x, t.y, t.z]
            })
            .collect()
    } else {
        Vec::new()
    };
    let meta = ModelMeta {
        train_poses,
        novel_appearance: opts.novel_appearance,
        camera_opt: opts.camera_opt,
        field: fcfg,
        scene,
        sampler: opts.sampler,
        occupancy_res: opts.occupancy_res,
        occupancy_threshold: occ_thr,
        background: if opts.mean_render_background {
            mean_colour(views)
        } else {
            opts.background
        },
        step: 0,
        camera: Some(views[0].camera),
    };
    let points = depth_points(views, &scene, 2)?;
    let mut occupancy = if points.is_empty() || !opts.occupancy_from_depth {
        OccupancyGrid::new(opts.occupancy_res)
    } else {
        OccupancyGrid::from_points(opts.occupancy_res, &points, 1, 1.0, occ_thr)
    };
    if opts.occupancy_open_holes && occupancy.mask.is_some() {
        let (holes, depths) = hole_and_depth_rays(views, &scene, 4)?;
        occupancy.open_depth_holes(&holes, &depths, 1.0);
    }
    let camera_adjust = if opts.camera_opt.enabled() {
        vec![T::zero(); 6 * views.len()]
    } else {
        Vec::new()
    };
    let model = NerfModel {
        meta,
        occupancy,
        field,
        camera_adjust,
        caches: Default::default(),
    };
    Ok(model)
}

/// The mean colour of all pixels of `views`, in `[0, 1]` (8-bit values / 255), summed per view in
/// row order and then over views in order (a fixed order: the same bits on every run).
fn mean_colour(views: &[TrainingView]) -> [f64; 3] {
    let mut sum = [0.0f64; 3];
    let mut count = 0usize;
    for v in views {
        let mut s = [0u64; 3];
        for p in v.image.pixels() {
            for c in 0..3 {
                s[c] += u64::from(p.0[c]);
            }
        }
        for c in 0..3 {
            sum[c] += s[c] as f64;
        }
        count += v.image.pixels().len();
    }
    let n = (count.max(1) as f64) * 255.0;
    [sum[0] / n, sum[1] / n, sum[2] / n]
}

/// Trains a NeRF on `views` (see [`train_with_report`]).
pub fn train(views: &[TrainingView], opts: &TrainOptions) -> Result<NerfModel<f32>, NerfError> {
    Ok(train_with_report::<f32>(views, opts)?.0)
}

/// Trains a NeRF on `views` and returns the model with its training report.
pub fn train_with_report<T: Real>(
    views: &[TrainingView],
    opts: &TrainOptions,
) -> Result<(NerfModel<T>, TrainReport), NerfError> {
    train_with_eval(views, &[], opts)
}

/// [`train_with_report`], also rendering the `heldout` views every `opts.eval_every_s` seconds of
/// training (and at the end) and logging their mean PSNR in the history (`heldout_psnr`). The
/// evaluation time is excluded from the training clock and from the time budget.
pub fn train_with_eval<T: Real>(
    views: &[TrainingView],
    heldout: &[TrainingView],
    opts: &TrainOptions,
) -> Result<(NerfModel<T>, TrainReport), NerfError> {
    let mut model = init_model::<T>(views, opts)?;
    let dense_len: usize = dense_params_mut(&mut model.field)
        .iter()
        .map(|v| v.len())
        .sum();
    let mut adam = AdamState {
        table_m: vec![T::zero(); model.field.grid.table.len()],
        table_v: vec![T::zero(); model.field.grid.table.len()],
        dense_m: vec![T::zero(); dense_len],
        dense_v: vec![T::zero(); dense_len],
        camera_m: vec![T::zero(); model.camera_adjust.len()],
        camera_v: vec![T::zero(); model.camera_adjust.len()],
    };
    let mut start = 0usize;
    let mut progress = TrainProgress::default();
    let ckpt_path = opts.checkpoint.as_ref().map(|d| d.join("checkpoint.npz"));
    let ckpt_meta = opts.checkpoint.as_ref().map(|d| d.join("checkpoint.json"));
    if opts.resume {
        if let (Some(p), Some(j)) = (&ckpt_path, &ckpt_meta) {
            if let Some((step, prog)) = resume(&mut model, &mut adam, dense_len, p, j)? {
                start = step;
                progress = prog;
            }
        }
    }
    let block = model.field.grid.config.block();
    let levels = model.field.grid.config.levels;
    let nf = model.field.grid.config.features;
    let mut grad_table = vec![T::zero(); model.field.grid.table.len()];
    let mut touched: Vec<Vec<u32>> = vec![Vec::new(); levels];
    let mut marks = vec![false; levels * block];
    let pb = crate::util::progress::bar(opts.iterations as u64, "nerf train");
    if !opts.progress {
        pb.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    pb.set_position(start as u64);
    let t0 = Instant::now();
    // seconds spent on held-out evaluations, subtracted from the training clock
    let mut eval_secs = 0.0f64;
    let mut next_eval = opts
        .eval_every_s
        .filter(|e| *e > 0.0 && !heldout.is_empty());
    let prior_secs = progress.seconds;
    let mut history: Vec<HistoryPoint> = std::mem::take(&mut progress.history);
    let (mut last_loss, mut last_mse) = (
        progress.last_loss.unwrap_or(f64::NAN),
        progress.last_mse.unwrap_or(f64::NAN),
    );
    let mut total_samples = progress.total_samples;
    let mut rays_done = progress.rays_done;
    let end = opts
        .stop_at
        .map_or(opts.iterations, |s| s.min(opts.iterations));
    let mut end = end;
    // Writes the checkpoint (when one is kept) of the state after `secs` seconds of training.
    macro_rules! checkpoint {
        ($secs:expr) => {
            if let (Some(p), Some(j)) = (&ckpt_path, &ckpt_meta) {
                let prog = TrainProgress::of(
                    &history,
                    last_loss,
                    last_mse,
                    total_samples,
                    rays_done,
                    $secs,
                );
                write_checkpoint(&model, &adam, &prog, p, j)?;
            }
        };
    }
    for step in start..end {
        if opts
            .time_budget_s
            .is_some_and(|b| prior_secs + t0.elapsed().as_secs_f64() - eval_secs > b)
        {
            end = step;
            break;
        }
        if let Some(c2f) = &opts.coarse_to_fine {
            let p = schedule_fraction(opts, step, t0.elapsed().as_secs_f64() - eval_secs);
            let w: Vec<T> = c2f
                .weights(model.field.config().grid.levels, p)
                .into_iter()
                .map(T::of)
                .collect();
            model.field.set_level_weights(&w);
        }
        if step >= opts.occupancy_warmup && step.is_multiple_of(opts.occupancy_every.max(1)) {
            let occ_rng = Rng::new(opts.seed ^ 0x0CC0_0CC0).fork(step as u64);
            model.occupancy.update(
                &model.field,
                &occ_rng,
                opts.occupancy_decay,
                model.meta.occupancy_threshold,
            );
        }
        let pixels = (opts.rays_per_batch / opts.rays_per_pixel()).max(1);
        let rays = draw_rays(views, pixels, opts.seed, step);
        let bgrad = batch_gradients(&model, views, &rays, opts, step)?;
        if !bgrad.loss.is_finite() {
            return Err(NerfError::Input(format!(
                "training diverged at step {step} (loss {})",
                bgrad.loss
            )));
        }
        last_loss = bgrad.loss;
        last_mse = bgrad.mse;
        total_samples += bgrad.samples;
        rays_done += rays.len() * opts.rays_per_pixel();
        model.field.grid.backward_table(
            &bgrad.positions,
            &bgrad.grad_enc,
            &mut grad_table,
            Some((&mut touched, &mut marks)),
        );
        let t = step + 1;
        let c = SparseAdam::<T>::new(
            opts.beta1,
            opts.beta2,
            opts.eps,
            learning_rate_at(
                opts,
                schedule_fraction(opts, step, t0.elapsed().as_secs_f64() - eval_secs),
            ),
            t,
        );
        // sparse table update, levels in parallel
        model
            .field
            .grid
            .table
            .par_chunks_mut(block * nf)
            .zip(grad_table.par_chunks_mut(block * nf))
            .zip(adam.table_m.par_chunks_mut(block * nf))
            .zip(adam.table_v.par_chunks_mut(block * nf))
            .zip(touched.par_iter_mut())
            .zip(marks.par_chunks_mut(block))
            .enumerate()
            .for_each(|(l, (((((p, g), m), v), list), mark))| {
                update_touched_rows(&c, [p, g, m, v], list, mark, l * block, nf);
            });
        // dense update
        {
            let grads = dense_grads_list(&bgrad.dense);
            let mut off = 0;
            for (p, g) in dense_params_mut(&mut model.field).into_iter().zip(grads) {
                for (i, (pv, gv)) in p.iter_mut().zip(g).enumerate() {
                    c.update(
                        pv,
                        *gv,
                        &mut adam.dense_m[off + i],
                        &mut adam.dense_v[off + i],
                    );
                }
                off += p.len();
            }
        }
        // pose corrections: Adam with their own learning rate, on the same schedule fraction
        if !model.camera_adjust.is_empty() {
            let frac = schedule_fraction(opts, step, t0.elapsed().as_secs_f64() - eval_secs);
            let cam = &opts.camera_opt;
            let cc = c.with_lr(cam.lr * (cam.lr_final / cam.lr).powf(frac.clamp(0.0, 1.0)));
            let first = if cam.fix_first { 6 } else { 0 };
            for (i, p) in model.camera_adjust.iter_mut().enumerate().skip(first) {
                cc.update(
                    p,
                    bgrad.camera[i],
                    &mut adam.camera_m[i],
                    &mut adam.camera_v[i],
                );
            }
        }
        model.meta.step = t;
        let secs = prior_secs + t0.elapsed().as_secs_f64() - eval_secs;
        let psnr = crate::nerf::eval::psnr_of_mse(last_mse);
        let eval_now = next_eval.is_some_and(|e| secs >= e);
        if t.is_multiple_of(10) || t == opts.iterations || eval_now {
            let mut heldout_psnr = None;
            if eval_now {
                let te = Instant::now();
                heldout_psnr = Some(heldout_psnr_supersampled(
                    &model,
                    heldout,
                    opts.eval_supersample,
                )?);
                eval_secs += te.elapsed().as_secs_f64();
                if let (Some(e), Some(every)) = (next_eval.as_mut(), opts.eval_every_s) {
                    while *e <= secs {
                        *e += every;
                    }
                }
            }
            history.push(HistoryPoint {
                step: t,
                seconds: secs,
                loss: last_loss,
                psnr,
                heldout_psnr,
            });
            pb.set_message(format!(
                "loss {last_loss:.5} psnr {psnr:.2} rays/s {:.0}",
                rays_done as f64 / secs.max(1e-9)
            ));
        }
        pb.set_position(t as u64);
        if t.is_multiple_of(opts.checkpoint_every.max(1)) || t == end {
            checkpoint!(secs);
        }
    }
    pb.finish_and_clear();
    // the model as trained: every level as encoded (what `model.npz` holds and a render uses)
    model.field.set_level_weights(&[]);
    if end > start && !end.is_multiple_of(opts.checkpoint_every.max(1)) {
        checkpoint!(prior_secs + t0.elapsed().as_secs_f64() - eval_secs);
    }
    let secs = prior_secs + t0.elapsed().as_secs_f64() - eval_secs;
    if !heldout.is_empty() && opts.eval_every_s.is_some() {
        let p = heldout_psnr_supersampled(&model, heldout, opts.eval_supersample)?;
        match history.last_mut() {
            Some(h) if h.step == end => h.heldout_psnr = Some(p),
            _ => history.push(HistoryPoint {
                step: end,
                seconds: secs,
                loss: last_loss,
                psnr: -10.0 * last_mse.max(1e-12).log10(),
                heldout_psnr: Some(p),
            }),
        }
    }
    let report = TrainReport {
        iterations: end,
        seconds: secs,
        rays_per_second: rays_done as f64 / secs.max(1e-9),
        samples_per_ray: total_samples as f64 / rays_done.max(1) as f64,
        final_loss: last_loss,
        final_psnr: -10.0 * last_mse.max(1e-12).log10(),
        occupied_fraction: model.occupancy.occupied_fraction(),
        parameters: model.field.num_params(),
        history,
    };
    Ok((model, report))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Walking the marks (many rows) and sorting the list (few rows) update the same rows to the
    /// same bits as one ascending pass, and leave the list empty and the marks clear.
    #[test]
    fn touched_rows_update_alike_by_walk_and_by_sort() {
        let (rows, nf, first) = (512usize, 2usize, 3 * 512usize);
        let c = SparseAdam::<f64>::new(0.9, 0.99, 1e-15, 1e-2, 7);
        for count in [3usize, 20, 31, 32, 33, 200, 512] {
            let mut rng = Rng::new(count as u64);
            let start: Vec<f64> = (0..rows * nf).map(|_| rng.normal()).collect();
            let grads: Vec<f64> = (0..rows * nf).map(|_| rng.normal()).collect();
            let mut order: Vec<u32> = (0..rows as u32).collect();
            rng.shuffle(&mut order);
            let touched: Vec<u32> = order[..count].iter().map(|r| r + first as u32).collect();
            let (mut p, mut g) = (start.clone(), grads.clone());
            let (mut m, mut v) = (vec![0.1; rows * nf], vec![0.2; rows * nf]);
            let mut list = touched.clone();
            let mut mark = vec![false; rows];
            for r in &touched {
                mark[*r as usize - first] = true;
            }
            update_touched_rows(
                &c,
                [&mut p, &mut g, &mut m, &mut v],
                &mut list,
                &mut mark,
                first,
                nf,
            );
            // the reference: one update per touched row, ascending
            let (mut p2, mut g2) = (start.clone(), grads.clone());
            let (mut m2, mut v2) = (vec![0.1; rows * nf], vec![0.2; rows * nf]);
            let mut asc: Vec<usize> = touched.iter().map(|r| *r as usize - first).collect();
            asc.sort_unstable();
            c.update_rows(&mut p2, &mut g2, &mut m2, &mut v2, asc.iter().copied(), nf);
            let bits = |x: &[f64]| x.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&p), bits(&p2), "{count} rows");
            assert_eq!(bits(&m), bits(&m2));
            assert_eq!(bits(&v), bits(&v2));
            assert_eq!(bits(&g), bits(&g2));
            assert!(list.is_empty() && mark.iter().all(|t| !*t));
            assert_ne!(bits(&p), bits(&start));
        }
    }
}
