//! `descsynth oracle lightglue` on upstream's input (committed fixture and, when set,
//! `$DESCSYNTH_REFERENCE`): the written arrays agree with upstream's.

mod common;

use descsynth::io::npz::Npz;

fn max_rel(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs() / y.abs().max(1.0))
        .fold(0.0, f64::max)
}

#[test]
fn oracle_lightglue_reproduces_reference_files() {
    for src in common::sources("superpoint_lightglue") {
        let tmp = common::tmp_dir("lg-cli");
        let weights = src.weights_file("lightglue_weights_f32.npz", &tmp);
        let io = src.path("lightglue_io_f64.npz");
        let layers = src.config()["lightglue"]["n_layers"].as_u64().unwrap();
        let lightglue = |out: &std::path::Path, layers: u64| {
            let mut c = common::descsynth();
            c.args(["--quiet", "oracle", "lightglue", "--weights"])
                .arg(&weights)
                .arg("--input")
                .arg(&io)
                .arg("--output")
                .arg(out)
                .args(["--input-dim", "256", "--descriptor-dim", "256", "--layers"])
                .arg(layers.to_string())
                .args(["--heads", "4", "--filter-threshold", "0.0"]);
            c
        };
        let out = tmp.join("out.npz");
        common::run_ok(&mut lightglue(&out, layers));
        let got = Npz::read(&out).unwrap();
        let want = src.npz("lightglue_io_f64.npz");
        for name in ["log_assignment", "matching_scores0", "matching_scores1"] {
            let (g, w) = (got.get(name).unwrap(), want.get(name).unwrap());
            assert_eq!(g.shape(), w.shape(), "{src}: {name}");
            let e = max_rel(&g.to_f64_vec(), &w.to_f64_vec());
            assert!(e < 1e-7, "{src}: {name}: {e}");
        }
        for name in ["matches0", "matches1"] {
            let (g, w) = (got.get(name).unwrap(), want.get(name).unwrap());
            assert_eq!(g.shape(), w.shape(), "{src}: {name}");
            assert_eq!(g.to_i64_vec(), w.to_i64_vec(), "{src}: {name}");
        }
        // a wrong layer count names the missing tensor, one line, exit code 1
        let msg = common::run_fails(&mut lightglue(&tmp.join("bad.npz"), layers + 1));
        assert!(
            msg.contains("missing tensor") && msg.lines().count() == 1,
            "{msg}"
        );
        std::fs::remove_dir_all(&tmp).ok();
    }
}
