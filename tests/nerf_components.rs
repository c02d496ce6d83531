//! Parity of the NeRF components with nerfstudio (`nerf_components/` of the committed fixture and,
//! when set, of `$DESCSYNTH_REFERENCE`; float64), through the library and through the
//! `descsynth oracle` entry points.

mod common;

use descsynth::io::npz::Npz;
use descsynth::nerf::hashgrid::{HashGrid, HashGridConfig, HashVariant};
use descsynth::nerf::render::render_batch;
use descsynth::nerf::sh::{self, ShConvention};
use std::path::PathBuf;

fn max_rel(got: &[f64], want: &[f64]) -> f64 {
    assert_eq!(got.len(), want.len());
    let scale = want.iter().fold(0.0f64, |m, v| m.max(v.abs())).max(1e-300);
    got.iter()
        .zip(want)
        .map(|(a, b)| (a - b).abs() / scale.max(b.abs()))
        .fold(0.0, f64::max)
}

/// The source's nerfstudio `HashEncoding` settings (`config.json`: `hash_encoding`).
fn ref_config(src: &common::Source) -> HashGridConfig {
    let c = &src.config()["hash_encoding"];
    let num = |k: &str| {
        c[k].as_f64()
            .unwrap_or_else(|| panic!("{src}: hash_encoding.{k}"))
    };
    HashGridConfig {
        variant: HashVariant::Nerfstudio,
        levels: num("num_levels") as usize,
        min_res: num("min_res"),
        max_res: num("max_res"),
        log2_table: num("log2_hashmap_size") as u32,
        features: num("features_per_level") as usize,
    }
}

#[test]
fn hashgrid_matches_nerfstudio_f64() {
    for src in common::sources("nerf_components") {
        let dir = &src.dir;
        let npz = Npz::read(&dir.join("hashgrid_f64.npz")).unwrap();
        let cfg = ref_config(&src);
        let rows = cfg.levels << cfg.log2_table;
        let (table, _) = npz
            .get_f64("hash_table", &[Some(rows), Some(cfg.features)])
            .unwrap();
        let (pos, _) = npz.get_f64("positions", &[None, Some(3)]).unwrap();
        let width = cfg.levels * cfg.features;
        let (up, _) = npz.get_f64("upstream_grad", &[None, Some(width)]).unwrap();
        let (scalings, _) = npz.get_f64("scalings", &[Some(cfg.levels)]).unwrap();
        let grid = HashGrid::<f64>::from_table(cfg, table).unwrap();
        let ours: Vec<f64> = grid.levels().iter().map(|l| l.scale).collect();
        assert_eq!(ours, scalings);
        let n = pos.len() / 3;
        let mut enc = vec![0.0; n * width];
        grid.forward(&pos, &mut enc);
        let mut gp = vec![0.0; n * 3];
        grid.backward_positions(&pos, &up, &mut gp);
        let mut gt = vec![0.0; grid.table().len()];
        grid.backward_table(&pos, &up, &mut gt, None);
        let want = |k: &str| npz.get(k).unwrap().to_f64_vec();
        let e = max_rel(&enc, &want("encoded"));
        let p = max_rel(&gp, &want("grad_positions"));
        let t = max_rel(&gt, &want("grad_hash_table"));
        eprintln!("{src}: hashgrid f64 max rel: encoded {e:.2e}, grad_positions {p:.2e}, grad_table {t:.2e}");
        assert!(e < 1e-10 && p < 1e-10 && t < 1e-10, "{src}");

        // f32 path within 1e-4 relative
        let g32 =
            HashGrid::<f32>::from_table(cfg, grid.table().iter().map(|v| *v as f32).collect())
                .unwrap();
        let p32: Vec<f32> = pos.iter().map(|v| *v as f32).collect();
        let mut e32 = vec![0.0f32; n * width];
        g32.forward(&p32, &mut e32);
        let e32: Vec<f64> = e32.iter().map(|v| *v as f64).collect();
        assert!(max_rel(&e32, &want("encoded")) < 1e-4);
    }
}

#[test]
fn sh_matches_nerfstudio() {
    for src in common::sources("nerf_components") {
        let dir = &src.dir;
        let npz = Npz::read(&dir.join("sh_encoding_f64.npz")).unwrap();
        let (dirs, _) = npz.get_f64("directions", &[None, Some(3)]).unwrap();
        // Upstream allocates the components with torch's default dtype (float32): the reference holds
        // the float64 polynomial rounded to float32. Our float64 value rounded to float32 must match to
        // within one float32 rounding step.
        let want = npz.get("encoded").unwrap().to_f64_vec();
        let n = dirs.len() / 3;
        let mut worst = 0.0f64;
        for i in 0..n {
            let mut o = [0.0f64; 16];
            sh::encode(
                ShConvention::Nerfstudio,
                &[dirs[3 * i], dirs[3 * i + 1], dirs[3 * i + 2]],
                &mut o,
            );
            for k in 0..16 {
                let w = want[i * 16 + k];
                let d = (o[k] - w).abs();
                worst = worst.max(d / w.abs().max(1e-3));
                assert!(
                    d <= 1.2e-7 * w.abs().max(1e-3),
                    "dir {i} comp {k}: {} vs {w}",
                    o[k]
                );
            }
        }
        eprintln!("sh: worst relative difference to the float32 reference {worst:.2e}");
    }
}

#[test]
fn volume_render_matches_nerfstudio_f64() {
    for src in common::sources("nerf_components") {
        let dir = &src.dir;
        let npz = Npz::read(&dir.join("volume_render_f64.npz")).unwrap();
        let (starts, sh) = npz.get_f64("starts", &[None, None, Some(1)]).unwrap();
        let (r, s) = (sh[0], sh[1]);
        let g = |k: &str| npz.get(k).unwrap().to_f64_vec();
        let bg = g("background");
        let (w, col, dep, med, acc, gd, gr) = render_batch::<f64>(
            r,
            s,
            &starts,
            &g("ends"),
            &g("densities"),
            &g("rgb"),
            &[bg[0], bg[1], bg[2]],
            &g("upstream_grad_color"),
            &g("upstream_grad_depth"),
            &g("upstream_grad_accumulation"),
        );
        for (name, got) in [
            ("weights", &w),
            ("color", &col),
            ("depth_expected", &dep),
            ("depth_median", &med),
            ("accumulation", &acc),
            ("grad_densities", &gd),
            ("grad_rgb", &gr),
        ] {
            let e = max_rel(got, &g(name));
            eprintln!("render {name}: max rel {e:.2e}");
            assert!(e < 1e-10, "{name}: {e}");
        }
    }
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("descsynth-nerf-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d.join(name)
}

/// Every array `keys` of the npz `got` within 1e-10 (relative, [`max_rel`]) of `want`'s.
fn assert_arrays_close(got: &std::path::Path, want: &std::path::Path, keys: &[&str]) {
    let (got, want) = (Npz::read(got).unwrap(), Npz::read(want).unwrap());
    for k in keys {
        let e = max_rel(
            &got.get(k).unwrap().to_f64_vec(),
            &want.get(k).unwrap().to_f64_vec(),
        );
        assert!(e < 1e-10, "{k}: {e}");
    }
}

/// The `oracle hashgrid` flags of a grid.
fn hashgrid_args(
    variant: &str,
    levels: impl ToString,
    min_res: impl ToString,
    max_res: impl ToString,
    log2_table: impl ToString,
    features: impl ToString,
) -> Vec<String> {
    let mut v = vec!["hashgrid".to_string(), "--variant".into(), variant.into()];
    for (flag, value) in [
        ("--levels", levels.to_string()),
        ("--min-res", min_res.to_string()),
        ("--max-res", max_res.to_string()),
        ("--log2-table", log2_table.to_string()),
        ("--features", features.to_string()),
    ] {
        v.push(flag.into());
        v.push(value);
    }
    v
}

#[test]
fn oracle_hashgrid_cli_matches_reference() {
    for src in common::sources("nerf_components") {
        let dir = &src.dir;
        let out = tmp("hash_out.npz");
        let cfg = ref_config(&src);
        common::run_ok(&mut common::oracle(
            true,
            hashgrid_args(
                "nerfstudio",
                cfg.levels,
                cfg.min_res,
                cfg.max_res,
                cfg.log2_table,
                cfg.features,
            ),
            &dir.join("hashgrid_f64.npz"),
            &out,
        ));
        assert_arrays_close(
            &out,
            &dir.join("hashgrid_f64.npz"),
            &["encoded", "grad_hash_table", "grad_positions"],
        );
    }
}

#[test]
fn oracle_render_cli_matches_reference() {
    for src in common::sources("nerf_components") {
        let dir = &src.dir;
        let out = tmp("render_out.npz");
        common::run_ok(&mut common::oracle(
            true,
            ["render"],
            &dir.join("volume_render_f64.npz"),
            &out,
        ));
        assert_arrays_close(
            &out,
            &dir.join("volume_render_f64.npz"),
            &[
                "weights",
                "color",
                "depth_expected",
                "depth_median",
                "accumulation",
                "grad_densities",
                "grad_rgb",
            ],
        );
    }
}

#[test]
fn oracle_hashgrid_rejects_bad_input_with_one_line() {
    let p = tmp("bad_hash_in.npz");
    let mut npz = Npz::new();
    npz.insert(
        "hash_table",
        descsynth::io::npz::NdArray::f64(&[10, 2], vec![0.0; 20]),
    );
    npz.insert(
        "positions",
        descsynth::io::npz::NdArray::f64(&[1, 3], vec![0.5; 3]),
    );
    npz.insert(
        "upstream_grad",
        descsynth::io::npz::NdArray::f64(&[1, 16], vec![1.0; 16]),
    );
    npz.write(&p).unwrap();
    let err = common::run_err(&mut common::oracle(
        true,
        hashgrid_args("nerfstudio", 8, 4, 128, 10, 2),
        &p,
        &tmp("bad_out.npz"),
    ));
    assert!(err.contains("hash_table has 10 rows"), "{err}");
    let err = common::run_err(&mut common::oracle(
        true,
        ["render"],
        &tmp("does_not_exist.npz"),
        &tmp("x.npz"),
    ));
    assert!(err.contains("does_not_exist"), "{err}");
}

#[test]
fn tcnn_packed_and_padded_layouts_agree_through_the_cli() {
    // a small tcnn grid with dense coarse levels: the packed table (tcnn's own parameter buffer)
    // and the padded table must give the same encoding and the same gradients, re-laid out.
    let cfg = HashGridConfig {
        variant: HashVariant::Tcnn,
        levels: 4,
        min_res: 2.0,
        max_res: 32.0,
        log2_table: 8,
        features: 2,
    };
    let mut rng = descsynth::util::rng::Rng::new(1);
    let grid = HashGrid::<f64>::new(cfg, 0.5, &mut rng).unwrap();
    let offs = grid.tcnn_packed_offsets();
    let mut packed = vec![0.0; offs[4] * 2];
    for (l, lv) in grid.levels().iter().enumerate() {
        packed[offs[l] * 2..(offs[l] + lv.size) * 2]
            .copy_from_slice(&grid.table()[lv.offset * 2..(lv.offset + lv.size) * 2]);
    }
    let n = 20;
    let pos: Vec<f64> = (0..n * 3).map(|_| rng.uniform()).collect();
    let up: Vec<f64> = (0..n * 8).map(|_| rng.normal()).collect();
    let run = |table: Vec<f64>, rows: usize, name: &str| {
        let p = tmp(&format!("{name}_in.npz"));
        let o = tmp(&format!("{name}_out.npz"));
        let mut npz = Npz::new();
        npz.insert(
            "hash_table",
            descsynth::io::npz::NdArray::f64(&[rows, 2], table),
        );
        npz.insert(
            "positions",
            descsynth::io::npz::NdArray::f64(&[n, 3], pos.clone()),
        );
        npz.insert(
            "upstream_grad",
            descsynth::io::npz::NdArray::f64(&[n, 8], up.clone()),
        );
        npz.write(&p).unwrap();
        common::run_ok(&mut common::oracle(
            true,
            hashgrid_args("tcnn", 4, 2, 32, 8, 2),
            &p,
            &o,
        ));
        Npz::read(&o).unwrap()
    };
    let a = run(grid.table().to_vec(), 4 * 256, "padded");
    let b = run(packed, offs[4], "packed");
    assert_eq!(
        a.get("encoded").unwrap().to_f64_vec(),
        b.get("encoded").unwrap().to_f64_vec()
    );
    let ga = a.get("grad_hash_table").unwrap().to_f64_vec();
    let gb = b.get("grad_hash_table").unwrap().to_f64_vec();
    for (l, lv) in grid.levels().iter().enumerate() {
        assert_eq!(
            &ga[lv.offset * 2..(lv.offset + lv.size) * 2],
            &gb[offs[l] * 2..(offs[l] + lv.size) * 2]
        );
    }
    assert!(
        offs[4] < 4 * 256,
        "the coarse levels are dense and smaller than 2^T"
    );
}

/// nerfstudio's `scalings = torch.floor(min_res * growth_factor**torch.arange(L))`, as torch 2.15
/// computes it (the numpy float64 growth factor rounded to float32), for configurations where a
/// float64 power floors differently at some level (2048, 63, 255, 1023 and 63 in float64).
#[test]
fn nerfstudio_scalings_follow_torch() {
    let torch: [(usize, f64, f64, &[f64]); 3] = [
        (
            16,
            16.0,
            2048.0,
            &[
                16.0, 22.0, 30.0, 42.0, 58.0, 80.0, 111.0, 153.0, 212.0, 294.0, 406.0, 561.0,
                776.0, 1072.0, 1482.0, 2047.0,
            ],
        ),
        (
            16,
            16.0,
            1024.0,
            &[
                16.0, 21.0, 27.0, 36.0, 48.0, 64.0, 84.0, 111.0, 147.0, 194.0, 256.0, 337.0, 445.0,
                588.0, 776.0, 1024.0,
            ],
        ),
        (8, 4.0, 64.0, &[4.0, 5.0, 8.0, 13.0, 19.0, 28.0, 43.0, 64.0]),
    ];
    for (levels, min_res, max_res, want) in torch {
        let c = HashGridConfig {
            variant: HashVariant::Nerfstudio,
            levels,
            min_res,
            max_res,
            log2_table: 10,
            features: 2,
        };
        let got: Vec<f64> = c.levels().iter().map(|l| l.scale).collect();
        assert_eq!(got, want, "{levels} levels, {min_res} to {max_res}");
    }
}
