//! Float64 gradient check of the whole D2S loss, reprojection term included, on a reduced
//! configuration (D = 16, L = 2, 4 heads): autograd vs central finite differences for every
//! descriptor entry and a sample of entries of every parameter tensor.

use descsynth::d2s::loss::{
    d2s_loss, reprojection_selection, Labels, LossVars, ReprojectionConfig, ReprojectionTarget,
};
use descsynth::d2s::model::ForwardVars;
use descsynth::d2s::{D2s, D2sConfig};
use descsynth::geometry::pose::CamFromWorld;
use descsynth::geometry::quaternion::Quat;
use descsynth::nn::autograd::{Tape, Var};
use descsynth::util::rng::Rng;
use nalgebra::Vector3;
use ndarray::Array2;

struct Problem {
    labels: Labels<f64>,
    target: ReprojectionTarget,
    cfg: ReprojectionConfig,
}

/// The descriptors' variable, the forward outputs and the loss (reprojection term at 90 % of
/// the run) of `m` on `desc`, recorded on `tape`.
fn record(
    tape: &mut Tape<f64>,
    m: &D2s<f64>,
    p: &Problem,
    desc: &Array2<f64>,
) -> (Var, ForwardVars, LossVars) {
    let dv = tape.input(desc.clone().into_dyn());
    let fwd = m.forward(tape, dv).unwrap();
    let l = d2s_loss(tape, &fwd, &p.labels, Some((&p.target, &p.cfg, 90, 100))).unwrap();
    (dv, fwd, l)
}

fn loss(m: &D2s<f64>, p: &Problem, desc: &Array2<f64>) -> f64 {
    let mut tape = Tape::new();
    let (_, _, l) = record(&mut tape, m, p, desc);
    tape.scalar(l.total).unwrap()
}

#[test]
fn whole_loss_with_reprojection_matches_finite_differences() {
    let cfg = D2sConfig {
        descriptor_dim: 16,
        num_layers: 2,
        num_heads: 4,
    };
    let model = D2s::<f64>::new_random(cfg, 7).unwrap();
    let n = 6;
    let mut rng = Rng::new(3);
    let desc = Array2::from_shape_fn((16, n), |_| rng.normal() * 0.5);
    let valid = vec![true, false, true, false, false, true];
    let points3d = Array2::from_shape_fn((3, n), |_| rng.normal());
    let keypoints: Vec<[f64; 2]> = (0..n)
        .map(|_| [rng.uniform_range(0.0, 64.0), rng.uniform_range(0.0, 48.0)])
        .collect();
    let q = Quat::new(0.95, 0.1, -0.2, 0.15).normalized().unwrap();
    let target = ReprojectionTarget {
        keypoints,
        intrinsics: [60.0, 55.0, 32.0, 24.0],
        pose: CamFromWorld::from_quat(&q, Vector3::new(0.1, -0.2, 2.0)),
    };
    let p = Problem {
        labels: Labels {
            points3d,
            valid: valid.clone(),
        },
        target,
        cfg: ReprojectionConfig::default(),
    };

    // analytic gradients
    let mut tape = Tape::new();
    let (dv, fwd, l) = record(&mut tape, &model, &p, &desc);
    let repro = l
        .reprojection
        .expect("the reprojection term must be active at 90% and select keypoints");
    assert!(tape.scalar(repro).unwrap() > 0.0);
    let xyz = tape
        .value(fwd.points)
        .slice(ndarray::s![0..3, ..])
        .to_owned()
        .into_dyn();
    let sel = reprojection_selection(&xyz, &valid, &p.target);
    assert_eq!(
        sel,
        vec![1, 3, 4],
        "all unlabelled keypoints (in front of the camera) are selected"
    );
    let g = tape.backward(l.total).unwrap();
    let gd = g.of(dv).unwrap().clone();
    let gp = g.params(model.params().len());

    let h = 1e-6;
    let mut pairs: Vec<(String, f64, f64)> = Vec::new();
    for j in 0..desc.len() {
        let (mut dp, mut dm) = (desc.clone(), desc.clone());
        dp.as_slice_mut().unwrap()[j] += h;
        dm.as_slice_mut().unwrap()[j] -= h;
        let fd = (loss(&model, &p, &dp) - loss(&model, &p, &dm)) / (2.0 * h);
        pairs.push(("descriptors".into(), gd.as_slice().unwrap()[j], fd));
    }
    let mut prng = Rng::new(11);
    let mut work = model.clone();
    for (id, g_id) in gp.iter().enumerate() {
        let len = model.params().value(id).len();
        for _ in 0..3 {
            let j = prng.below(len);
            let x0 = work.params().value(id).as_slice().unwrap()[j];
            work.params_mut().value_mut(id).as_slice_mut().unwrap()[j] = x0 + h;
            let lp = loss(&work, &p, &desc);
            work.params_mut().value_mut(id).as_slice_mut().unwrap()[j] = x0 - h;
            let lm = loss(&work, &p, &desc);
            work.params_mut().value_mut(id).as_slice_mut().unwrap()[j] = x0;
            let fd = (lp - lm) / (2.0 * h);
            let a = g_id
                .as_ref()
                .map(|g| g.as_slice().unwrap()[j])
                .unwrap_or(0.0);
            pairs.push((model.params().name(id).to_string(), a, fd));
        }
    }
    let diff: f64 = pairs
        .iter()
        .map(|(_, a, f)| (a - f).powi(2))
        .sum::<f64>()
        .sqrt();
    let na: f64 = pairs.iter().map(|(_, a, _)| a * a).sum::<f64>().sqrt();
    let nf: f64 = pairs.iter().map(|(_, _, f)| f * f).sum::<f64>().sqrt();
    let rel = diff / na.max(nf);
    let worst = pairs
        .iter()
        .max_by(|x, y| (x.1 - x.2).abs().total_cmp(&(y.1 - y.2).abs()))
        .unwrap();
    assert!(rel <= 1e-6, "relative error {rel:e}; worst {worst:?}");
    // and the descriptor gradient alone
    let dd: f64 = pairs
        .iter()
        .filter(|p| p.0 == "descriptors")
        .map(|(_, a, f)| (a - f).powi(2))
        .sum::<f64>()
        .sqrt();
    let dn: f64 = pairs
        .iter()
        .filter(|p| p.0 == "descriptors")
        .map(|(_, a, _)| a * a)
        .sum::<f64>()
        .sqrt();
    assert!(
        dd / dn <= 1e-6,
        "descriptor gradient relative error {:e}",
        dd / dn
    );
}
