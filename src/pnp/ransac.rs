//! LO-RANSAC with MSAC scoring and adaptive stopping, over any [`Estimator`] (the structure of
//! poselib's `PoseLib/robust/ransac_impl.h`, itself after Sattler's RansacLib; LO after Chum et al.,
//! "Locally Optimized RANSAC", DAGM 2003). Knows nothing of poses or cameras.
//!
//! Each iteration draws a minimal sample, asks the estimator for its models and scores them with
//! the MSAC cost `Σ_i min(e_i², τ²)` (Torr & Zisserman 2000). A model that beats the best minimal
//! model so far is locally optimised (the estimator's `refine`, non-linear on its inliers) and kept
//! when it, or its refinement, beats the best model. The iteration count needed for `confidence`
//! is `N = log(1 − confidence) / log(1 − w^s)` with the inlier ratio w of the best model and the
//! sample size s; the loop stops once it has run more than `max(min_iterations, N)` iterations (or
//! `max_iterations`), then refines the best model once more.

use crate::util::rng::Rng;

/// MSAC score (lower is better) and inlier count of a model.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Score {
    pub cost: f64,
    pub inliers: usize,
}

/// What RANSAC needs from a problem: minimal solver, scoring, local optimisation.
pub trait Estimator {
    /// The hypothesis type (e.g. a pose).
    type Model: Clone;
    /// Points in a minimal sample.
    fn sample_size(&self) -> usize;
    /// Number of data points.
    fn num_data(&self) -> usize;
    /// Appends the models of the minimal sample `sample` (indices) to `models` (cleared first).
    fn generate_models(&mut self, sample: &[usize], models: &mut Vec<Self::Model>);
    /// MSAC score of `model`. May stop early and return any cost `> bound` once the partial cost
    /// exceeds `bound` (the caller then discards the model).
    fn score(&self, model: &Self::Model, bound: f64) -> Score;
    /// Local optimisation of a promising model; returns the number of optimiser steps.
    fn refine(&mut self, model: &mut Self::Model) -> usize;
}

/// Options of [`ransac`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RansacConfig {
    pub confidence: f64,
    pub min_iterations: usize,
    pub max_iterations: usize,
    /// Factor on the adaptive iteration bound (poselib's `dyn_num_trials_mult`, default 3).
    pub iterations_factor: f64,
    /// Locally optimise each new best minimal model.
    pub lo: bool,
    /// Refine the best model once more after the loop.
    pub final_lo: bool,
}

/// The outcome of [`ransac`].
#[derive(Clone, Debug)]
pub struct RansacOutput<M> {
    /// The best model, `None` when no sample produced one.
    pub model: Option<M>,
    pub score: Score,
    /// Samples drawn.
    pub iterations: usize,
    /// Local optimisations run.
    pub lo_runs: usize,
    /// Optimiser steps summed over the local optimisations.
    pub lo_steps: usize,
}

/// Iterations needed to draw one all-inlier sample of size `s` with probability `confidence` at
/// inlier ratio `w`, times `factor`: `⌈factor · log(1 − confidence) / log(1 − w^s)⌉`, capped.
pub fn required_iterations(
    w: f64,
    s: usize,
    confidence: f64,
    factor: f64,
    max_iterations: usize,
) -> usize {
    if w >= 0.9999 {
        return 0;
    }
    if w <= 1e-4 {
        return max_iterations;
    }
    let p_fail = 1.0 - w.powi(s as i32);
    let n = (1.0 - confidence).ln() / p_fail.ln() * factor;
    if n.is_finite() && n >= 0.0 {
        (n.ceil() as usize).min(max_iterations)
    } else {
        max_iterations
    }
}

/// Refines `model` (one local optimisation) and keeps it when it scores better than the best.
fn local_optimisation<E: Estimator>(
    est: &mut E,
    mut model: E::Model,
    out: &mut RansacOutput<E::Model>,
) {
    out.lo_steps += est.refine(&mut model);
    out.lo_runs += 1;
    let sc = est.score(&model, out.score.cost);
    if sc.cost < out.score.cost {
        out.score = sc;
        out.model = Some(model);
    }
}

/// Runs LO-RANSAC; deterministic for the state of `rng`.
pub fn ransac<E: Estimator>(
    est: &mut E,
    cfg: &RansacConfig,
    rng: &mut Rng,
) -> RansacOutput<E::Model> {
    let n = est.num_data();
    let s = est.sample_size();
    let mut out = RansacOutput {
        model: None,
        score: Score {
            cost: f64::INFINITY,
            inliers: 0,
        },
        iterations: 0,
        lo_runs: 0,
        lo_steps: 0,
    };
    if n < s || s == 0 {
        return out;
    }
    let mut best_minimal = f64::INFINITY;
    let mut dynamic_max = cfg.max_iterations;
    let mut models = Vec::new();
    let mut scratch = Vec::new();
    let mut sample = Vec::with_capacity(s);
    let mut it = 0;
    while it < cfg.max_iterations {
        if it > cfg.min_iterations && it > dynamic_max {
            break;
        }
        it += 1;
        rng.sample_distinct(n, s, &mut scratch, &mut sample);
        est.generate_models(&sample, &mut models);
        let mut best_idx = None;
        for (i, m) in models.iter().enumerate() {
            let sc = est.score(m, best_minimal);
            if sc.cost < best_minimal {
                best_minimal = sc.cost;
                best_idx = Some(i);
                if sc.cost < out.score.cost {
                    out.score = sc;
                    out.model = Some(m.clone());
                }
            }
        }
        let Some(bi) = best_idx else {
            continue;
        };
        if cfg.lo {
            local_optimisation(est, models[bi].clone(), &mut out);
        }
        let w = out.score.inliers as f64 / n as f64;
        dynamic_max = required_iterations(
            w,
            s,
            cfg.confidence,
            cfg.iterations_factor,
            cfg.max_iterations,
        );
    }
    out.iterations = it;
    if cfg.final_lo {
        if let Some(m) = out.model.clone() {
            local_optimisation(est, m, &mut out);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 1D line-fit estimator y = a x + b, to test RANSAC without any geometry.
    struct Line {
        x: Vec<f64>,
        y: Vec<f64>,
        thr: f64,
    }

    impl Estimator for Line {
        type Model = (f64, f64);
        fn sample_size(&self) -> usize {
            2
        }
        fn num_data(&self) -> usize {
            self.x.len()
        }
        fn generate_models(&mut self, s: &[usize], models: &mut Vec<(f64, f64)>) {
            models.clear();
            let (i, j) = (s[0], s[1]);
            if self.x[i] != self.x[j] {
                let a = (self.y[j] - self.y[i]) / (self.x[j] - self.x[i]);
                models.push((a, self.y[i] - a * self.x[i]));
            }
        }
        fn score(&self, m: &(f64, f64), _bound: f64) -> Score {
            let t2 = self.thr * self.thr;
            let mut cost = 0.0;
            let mut inliers = 0;
            for (x, y) in self.x.iter().zip(&self.y) {
                let r = y - (m.0 * x + m.1);
                if r * r < t2 {
                    inliers += 1;
                }
                cost += (r * r).min(t2);
            }
            Score { cost, inliers }
        }
        fn refine(&mut self, _m: &mut (f64, f64)) -> usize {
            0
        }
    }

    #[test]
    fn finds_the_line_among_outliers_and_is_deterministic() {
        let mut rng = Rng::new(5);
        let mut est = Line {
            x: vec![],
            y: vec![],
            thr: 0.1,
        };
        for i in 0..200 {
            let x = i as f64 / 10.0;
            est.x.push(x);
            if i % 2 == 0 {
                est.y.push(2.0 * x - 1.0);
            } else {
                est.y.push(rng.uniform_range(-50.0, 50.0));
            }
        }
        let cfg = RansacConfig {
            confidence: 0.9999,
            min_iterations: 10,
            max_iterations: 10000,
            iterations_factor: 1.0,
            lo: true,
            final_lo: true,
        };
        let a = ransac(&mut est, &cfg, &mut Rng::new(1));
        let b = ransac(&mut est, &cfg, &mut Rng::new(1));
        let m = a.model.unwrap();
        assert!(
            (m.0 - 2.0).abs() < 1e-12 && (m.1 + 1.0).abs() < 1e-12,
            "{m:?}"
        );
        assert!(a.score.inliers >= 100);
        assert_eq!(a.model, b.model);
        assert_eq!(a.iterations, b.iterations);
        // 50% inliers, s = 2: N = log(1e-4) / log(0.75) = 32.02 -> 33; stops after 34 samples.
        assert!(a.iterations <= 40 && a.iterations > 10, "{}", a.iterations);
    }

    #[test]
    fn required_iterations_formula() {
        assert_eq!(required_iterations(0.5, 3, 0.9999, 1.0, 100000), 69);
        assert_eq!(required_iterations(0.5, 3, 0.9999, 3.0, 100000), 207);
        assert_eq!(required_iterations(1.0, 3, 0.9999, 3.0, 100000), 0);
        assert_eq!(required_iterations(0.0, 3, 0.9999, 3.0, 100000), 100000);
    }
}
