"""Each binding against `descsynth oracle <component>` on the same inputs: the same bits."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import descsynth
from conftest import assert_bits_equal, call, flags, load_npz, run_cli, write_npz

COMPONENTS = ["superpoint", "xfeat", "lightglue", "d2s", "hashgrid", "render", "pnp", "poses"]
_golden = {}


def golden(component: str) -> descsynth.Golden:
    if component not in _golden:
        _golden[component] = descsynth.export(component, seed=0)
    return _golden[component]


def cli_output(cli: Path, tmp_path: Path, command: str, weights, inputs) -> dict:
    """Writes weights.npz and input.npz into tmp_path and runs the manifest's command there."""
    if weights is not None:
        write_npz(tmp_path / "weights.npz", weights)
    write_npz(tmp_path / "input.npz", inputs)
    args, _ = flags(command)
    out = args[args.index("--output") + 1]
    r = run_cli(cli, args, tmp_path)
    assert r.returncode == 0, r.stderr
    return load_npz(tmp_path / out)


# every manifest command: float64 and float32 (pnp is float64 only)
CASES = [(c, p) for c in COMPONENTS for p in ("f64", "f32") if (c, p) != ("pnp", "f32")]


@pytest.mark.parametrize("component,precision", CASES)
def test_binding_gives_the_cli_bits(cli, tmp_path, component, precision):
    g = golden(component)
    command = g.manifest["command" if precision == "f64" else "command_f32"]
    assert command is not None
    expected = cli_output(cli, tmp_path, command, g.weights, g.input)
    _, kwargs = flags(command)
    actual = call(component, g.weights, g.input, kwargs)
    assert_bits_equal(actual, expected)
    if precision == "f64":
        # and the golden output the manifest's command re-creates
        assert_bits_equal(actual, g.output)


def test_weights_by_path_equal_weights_by_dict(tmp_path):
    g = golden("superpoint")
    write_npz(tmp_path / "w.npz", g.weights)
    a = descsynth.superpoint(tmp_path / "w.npz", g.input["image"])
    b = descsynth.superpoint(str(tmp_path / "w.npz"), g.input["image"])
    assert_bits_equal(a, g.output)
    assert_bits_equal(b, g.output)


def test_d2s_without_labels_matches_cli(cli, tmp_path):
    g = golden("d2s")
    inputs = {"descriptors": g.input["descriptors"]}
    expected = cli_output(cli, tmp_path, g.manifest["command"], g.weights, inputs)
    actual = descsynth.d2s(g.weights, **inputs)
    assert sorted(actual) == ["points3D", "reliability"]
    assert_bits_equal(actual, expected)


def test_hashgrid_nerfstudio_variant_matches_cli(cli, tmp_path):
    g = golden("hashgrid")
    command = g.manifest["command"].replace("--variant tcnn", "--variant nerfstudio")
    expected = cli_output(cli, tmp_path, command, None, g.input)
    _, kwargs = flags(command)
    assert kwargs["variant"] == "nerfstudio"
    assert_bits_equal(descsynth.hashgrid(**g.input, **kwargs), expected)


@pytest.mark.parametrize("precision", ["f64", "f32"])
def test_poses_upstream_convention_matches_cli(cli, tmp_path, precision):
    g = golden("poses")
    command = (
        "descsynth oracle poses --input input.npz --output out.npz --k 3 --n 5 --convention upstream"
        f" --precision {precision}"
    )
    expected = cli_output(cli, tmp_path, command, None, g.input)
    actual = descsynth.poses(**g.input, k=3, n=5, convention="upstream", precision=precision)
    assert "dropped_reason" in actual
    assert_bits_equal(actual, expected)


def camera_opt_input(seed: int = 3) -> dict:
    rng = np.random.default_rng(seed)
    c, r = 4, 50
    d = rng.normal(size=(r, 3))
    return {
        "pose_adjustment": rng.normal(scale=0.05, size=(c, 6)),
        "camera_indices": rng.integers(0, c, size=r).astype(np.int64),
        "origins": rng.normal(size=(r, 3)),
        "directions": d / np.linalg.norm(d, axis=1, keepdims=True),
        "upstream_grad_origins": rng.normal(size=(r, 3)),
        "upstream_grad_directions": rng.normal(size=(r, 3)),
    }


@pytest.mark.parametrize("precision", ["f64", "f32"])
def test_camera_opt_matches_cli(cli, tmp_path, precision):
    inputs = camera_opt_input()
    command = f"descsynth oracle camera-opt --input input.npz --output out.npz --precision {precision}"
    expected = cli_output(cli, tmp_path, command, None, inputs)
    actual = descsynth.camera_opt(**inputs, precision=precision)
    assert_bits_equal(actual, expected)


def test_compare_matches_cli_table(cli, tmp_path):
    g = golden("lightglue")
    actual = {k: (v.astype(np.float32) if v.dtype == np.float64 else v) for k, v in g.output.items()}
    write_npz(tmp_path / "expected.npz", g.output)
    write_npz(tmp_path / "actual.npz", actual)
    r = run_cli(cli, ["oracle", "compare", "--expected", "expected.npz", "--actual", "actual.npz",
                      "--rtol", "1e-4", "--atol", "1e-5"], tmp_path)
    assert r.returncode == 0, r.stderr
    c = descsynth.compare(g.output, actual, rtol=1e-4, atol=1e-5)
    assert c.passed
    # the same rows; only the file names of the summary line differ
    cli_rows = r.stdout.splitlines()[:-1]
    assert c.table.splitlines()[:-1] == cli_rows
    assert c.table.splitlines()[-1].startswith("compare: PASS")
    assert c.report["summary"]["arrays"] == len(g.output)
