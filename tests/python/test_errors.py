"""Bad inputs raise ValueError with the command's message; I/O errors raise OSError."""

from __future__ import annotations

import numpy as np
import pytest

import descsynth
from conftest import run_cli, write_npz


def render_input(r=3, s=4):
    rng = np.random.default_rng(0)
    starts = np.sort(rng.uniform(0, 1, size=(r, s, 1)), axis=1)
    return {
        "starts": starts,
        "ends": starts + 0.1,
        "densities": rng.uniform(0, 2, size=(r, s, 1)),
        "rgb": rng.uniform(0, 1, size=(r, s, 3)),
        "background": np.array([0.1, 0.2, 0.3]),
        "upstream_grad_color": np.ones((r, 3)),
        "upstream_grad_depth": np.ones((r, 1)),
        "upstream_grad_accumulation": np.ones((r, 1)),
    }


def cli_error(cli, tmp_path, args, inputs):
    write_npz(tmp_path / "input.npz", inputs)
    r = run_cli(cli, ["oracle", *args, "--input", "input.npz", "--output", "out.npz"], tmp_path)
    assert r.returncode == 1
    line = r.stderr.strip().splitlines()[-1]
    assert line.startswith("error: ")
    return line[len("error: "):]


def test_wrong_rank_names_the_array_and_the_shape_like_the_cli(cli, tmp_path):
    bad = render_input()
    bad["rgb"] = bad["rgb"][0]  # S x 3 instead of R x S x 3
    with pytest.raises(ValueError) as e:
        descsynth.render(**bad)
    msg = str(e.value)
    assert "'rgb'" in msg and "expected 3x4x3" in msg
    # the command's message, with the file name `input.npz` where the binding says `input`
    assert cli_error(cli, tmp_path, ["render"], bad) == msg.replace("input:", "input.npz:", 1)


def test_nan_where_forbidden(cli, tmp_path):
    bad = render_input()
    bad["densities"][1, 2, 0] = np.nan
    with pytest.raises(ValueError, match="densities has a non-finite value at flat index 6"):
        descsynth.render(**bad)
    assert cli_error(cli, tmp_path, ["render"], bad) == "densities has a non-finite value at flat index 6"


def test_negative_density_message_equals_the_cli(cli, tmp_path):
    bad = render_input()
    bad["densities"][0, 1, 0] = -1.0
    with pytest.raises(ValueError) as e:
        descsynth.render(**bad)
    assert str(e.value) == cli_error(cli, tmp_path, ["render"], bad)


def test_wrong_dtype():
    bad = render_input()
    bad["rgb"] = bad["rgb"].astype(np.complex128)
    with pytest.raises(ValueError, match="array 'rgb': unsupported dtype complex128"):
        descsynth.render(**bad)
    bad["rgb"] = np.array([["a", "b", "c"]] * 3)
    with pytest.raises(ValueError, match="array 'rgb': unsupported dtype"):
        descsynth.render(**bad)


def test_missing_array_and_bad_precision():
    g = descsynth.export("hashgrid")
    kw = dict(variant="tcnn", levels=4, min_res=16, max_res=128, log2_table=10, features=2)
    with pytest.raises(ValueError, match="--precision must be f64 or f32, got 'f16'"):
        descsynth.hashgrid(**g.input, **kw, precision="f16")
    with pytest.raises(ValueError, match="hash_table has 10 rows"):
        descsynth.hashgrid(g.input["hash_table"][:10], g.input["positions"], g.input["upstream_grad"], **kw)
    with pytest.raises(ValueError, match="upstream_grad"):
        descsynth.hashgrid(g.input["hash_table"], g.input["positions"], g.input["upstream_grad"][:, :3], **kw)


def test_bad_weights():
    g = descsynth.export("superpoint")
    w = dict(g.weights)
    name = sorted(w)[0]
    w[name] = w[name][..., :1]
    with pytest.raises(ValueError, match=name.replace(".", r"\.")):
        descsynth.superpoint(w, g.input["image"])
    with pytest.raises(ValueError, match="weights must be a path or a dict"):
        descsynth.superpoint(42, g.input["image"])


def test_missing_weight_file_is_file_not_found(tmp_path):
    with pytest.raises(FileNotFoundError, match="missing.npz"):
        descsynth.load_weights(tmp_path / "missing.npz")
    with pytest.raises(FileNotFoundError):
        descsynth.xfeat(tmp_path / "missing.npz", np.zeros((64, 64, 3), np.uint8))
    with pytest.raises(ValueError, match="unknown|format|extension"):
        descsynth.load_weights(tmp_path / "weights.bin")


def test_unreadable_weight_file_is_a_value_error_naming_it(tmp_path):
    p = tmp_path / "broken.npz"
    p.write_bytes(b"not a zip")
    with pytest.raises((ValueError, OSError), match="broken.npz"):
        descsynth.load_weights(p)


def test_bad_settings():
    g = descsynth.export("poses")
    with pytest.raises(ValueError, match="apply to --convention paper only"):
        descsynth.poses(**g.input, convention="upstream", dedup=True)
    with pytest.raises(ValueError, match="convention must be"):
        descsynth.poses(**g.input, convention="nope")
    with pytest.raises(ValueError, match="--camera"):
        descsynth.pnp(descsynth.export("pnp").input, camera="1,2")
    with pytest.raises(ValueError, match="unknown component"):
        descsynth.tolerances("nerf")
    with pytest.raises(ValueError, match="float64 only"):
        descsynth.tolerances("pnp", "f32")
