"""descsynth.field (``descsynth oracle field``): the NeRF's radiance field with its appearance
embedding, forward and backward: the command's bits, the gradients it documents, bad inputs."""

from __future__ import annotations

import numpy as np
import pytest

import descsynth
from conftest import assert_bits_equal, load_npz, run_cli, write_npz
from descsynth.testing import assert_close

GRID = dict(variant="nerfstudio", levels=3, min_res=2.0, max_res=8.0, log2_table=5, features=2)
H, G, A, I, N = 8, 3, 2, 3, 9


def field_input(seed: int = 0, appearance: bool = True) -> dict:
    """Seeded parameters and samples of a small field (3 levels of 2^5 rows, H 8, G 3, A 2)."""
    rng = np.random.default_rng(seed)
    dim = GRID["levels"] * GRID["features"]
    a = A if appearance else 0

    def xavier(o, i):
        b = np.sqrt(6.0 / (o + i))
        return rng.uniform(-b, b, size=(o, i))

    d = rng.normal(size=(N, 3))
    z = {
        "hash_table": rng.uniform(-0.5, 0.5, size=(GRID["levels"] * 2 ** GRID["log2_table"], GRID["features"])),
        "density_mlp_0": xavier(H, dim),
        "density_mlp_1": xavier(1 + G, H),
        "color_mlp_0": xavier(H, 16 + G + a),
        "color_mlp_1": xavier(H, H),
        "color_mlp_2": xavier(3, H),
        "positions": rng.uniform(0, 1, size=(N, 3)),
        "directions": d / np.linalg.norm(d, axis=1, keepdims=True),
        "upstream_grad_density": rng.normal(size=(N, 1)),
        "upstream_grad_rgb": rng.normal(size=(N, 3)),
    }
    if appearance:
        z["appearance_embedding"] = rng.uniform(-0.5, 0.5, size=(I, A))
        z["camera_indices"] = np.arange(N) % I
    return z


def cli_args(precision: str):
    args = ["oracle", "field", "--sh", "tcnn", "--precision", precision]
    for k, v in GRID.items():
        args += [f"--{k.replace('_', '-')}", str(v)]
    return args + ["--input", "input.npz", "--output", "out.npz"]


@pytest.mark.parametrize("precision", ["f64", "f32"])
@pytest.mark.parametrize("appearance", [True, False])
def test_field_gives_the_cli_bits(cli, tmp_path, precision, appearance):
    z = field_input(1, appearance)
    write_npz(tmp_path / "input.npz", z)
    r = run_cli(cli, cli_args(precision), tmp_path)
    assert r.returncode == 0, r.stderr
    out = descsynth.field(**z, **GRID, precision=precision)
    assert_bits_equal(out, load_npz(tmp_path / "out.npz"))
    names = {"density", "rgb", "grad_hash_table", "grad_positions", "grad_directions"}
    names |= {f"grad_{k}" for k in ("density_mlp_0", "density_mlp_1", "color_mlp_0", "color_mlp_1", "color_mlp_2")}
    if appearance:
        names.add("grad_appearance_embedding")
    assert set(out) == names
    for k in names - {"density", "rgb"}:
        assert out[k].shape == np.shape(z[k[len("grad_"):]]), k
    assert out["rgb"].dtype == (np.float64 if precision == "f64" else np.float32)


def test_field_f32_is_within_the_documented_tolerance():
    z = field_input(2)
    assert_close(descsynth.field(**z, **GRID, precision="f32"), descsynth.field(**z, **GRID),
                 component="field", precision="f32")


def test_field_gradients_are_the_derivatives_of_the_outputs():
    """Central differences of <g_density, density> + <g_rgb, rgb> in float64, for a few values of
    each input with a gradient."""
    z = field_input(3)

    def loss(zz):
        o = descsynth.field(**zz, **GRID)
        return float(np.sum(o["density"] * zz["upstream_grad_density"]) + np.sum(o["rgb"] * zz["upstream_grad_rgb"]))

    out = descsynth.field(**z, **GRID)
    rng = np.random.default_rng(0)
    h = 1e-6
    for name in ["density_mlp_0", "color_mlp_0", "color_mlp_2", "appearance_embedding", "positions", "directions"]:
        for i in rng.choice(z[name].size, size=5, replace=False):
            plus, minus = dict(z), dict(z)
            plus[name] = z[name].copy()
            minus[name] = z[name].copy()
            plus[name].flat[i] += h
            minus[name].flat[i] -= h
            fd = (loss(plus) - loss(minus)) / (2 * h)
            g = out[f"grad_{name}"].flat[i]
            assert abs(fd - g) <= 1e-6 * (1 + abs(fd)), (name, i, fd, g)
    # the table rows the samples touch have the nonzero gradients
    i = int(np.argmax(np.abs(out["grad_hash_table"])))
    plus, minus = dict(z), dict(z)
    plus["hash_table"] = z["hash_table"].copy()
    minus["hash_table"] = z["hash_table"].copy()
    plus["hash_table"].flat[i] += h
    minus["hash_table"].flat[i] -= h
    fd = (loss(plus) - loss(minus)) / (2 * h)
    assert abs(fd - out["grad_hash_table"].flat[i]) <= 1e-6 * (1 + abs(fd))


def test_field_bad_inputs_raise_value_error_with_the_cli_message(cli, tmp_path):
    z = field_input(4)
    z["color_mlp_0"] = z["color_mlp_0"][:, :-1]
    with pytest.raises(ValueError) as e:
        descsynth.field(**z, **GRID)
    msg = str(e.value)
    assert "'color_mlp_0'" in msg and f"expected {H}x{16 + G + A}" in msg
    write_npz(tmp_path / "input.npz", z)
    r = run_cli(cli, cli_args("f64"), tmp_path)
    assert r.returncode == 1
    assert r.stderr.strip().splitlines()[-1] == "error: " + msg.replace("input:", "input.npz:", 1)

    z = field_input(4)
    z["camera_indices"] = z["camera_indices"] + 1
    with pytest.raises(ValueError, match=r"camera_indices\[2\] = 3 is not an image index below 3"):
        descsynth.field(**z, **GRID)
    z = field_input(4)
    z["directions"][1, 1] = np.nan
    with pytest.raises(ValueError, match="directions has a non-finite value at flat index 4"):
        descsynth.field(**z, **GRID)
    with pytest.raises(ValueError, match="SH convention"):
        descsynth.field(**field_input(4), **GRID, sh="other")


def test_torch_tensors_and_a_torch_field_check_against_descsynth():
    """Torch tensors go in as they are; a PyTorch transcription of nerfacto's field after the hash
    encoding (MLPs, nerfstudio's SH, the appearance embedding; its backward by autograd) matches
    descsynth in float64 and, at docs/ORACLE.md's f32 tolerance, in float32."""
    torch = pytest.importorskip("torch", reason="torch is not installed: the torch field check is skipped")
    z = field_input(5)
    grid = dict(GRID, variant="nerfstudio")
    expected = descsynth.field(**z, **grid, sh="nerfstudio")
    as_torch = {k: torch.from_numpy(np.asarray(v)) for k, v in z.items()}
    assert_bits_equal(descsynth.field(**as_torch, **grid, sh="nerfstudio"), expected)

    dim = grid["levels"] * grid["features"]
    enc = descsynth.hashgrid(z["hash_table"], z["positions"], np.zeros((N, dim)), **grid)["encoded"]

    def sh(d):
        x, y, w = d[:, 0], d[:, 1], d[:, 2]
        xx, yy, ww = x * x, y * y, w * w
        return torch.stack([
            torch.full_like(x, 0.28209479177387814), 0.4886025119029199 * y, 0.4886025119029199 * w,
            0.4886025119029199 * x, 1.0925484305920792 * x * y, 1.0925484305920792 * y * w,
            0.9461746957575601 * ww - 0.31539156525252, 1.0925484305920792 * x * w,
            0.5462742152960396 * (xx - yy), 0.5900435899266435 * y * (3 * xx - yy),
            2.890611442640554 * x * y * w, 0.4570457994644658 * y * (5 * ww - 1),
            0.3731763325901154 * w * (5 * ww - 3), 0.4570457994644658 * x * (5 * ww - 1),
            1.445305721320277 * w * (xx - yy), 0.5900435899266435 * x * (xx - 3 * yy),
        ], dim=1)

    params = ["density_mlp_0", "density_mlp_1", "color_mlp_0", "color_mlp_1", "color_mlp_2", "appearance_embedding"]
    for dtype, precision in ((torch.float64, "f64"), (torch.float32, "f32")):
        p = {k: torch.tensor(z[k], dtype=dtype, requires_grad=True) for k in params}
        h = torch.relu(torch.tensor(enc, dtype=dtype) @ p["density_mlp_0"].T) @ p["density_mlp_1"].T
        density = torch.exp(h[:, :1])
        d = torch.tensor(z["directions"], dtype=dtype)
        x = torch.cat([sh(d), h[:, 1:], p["appearance_embedding"][torch.from_numpy(z["camera_indices"])]], dim=1)
        rgb = torch.sigmoid(torch.relu(torch.relu(x @ p["color_mlp_0"].T) @ p["color_mlp_1"].T) @ p["color_mlp_2"].T)
        loss = (density * torch.tensor(z["upstream_grad_density"], dtype=dtype)).sum() + (
            rgb * torch.tensor(z["upstream_grad_rgb"], dtype=dtype)).sum()
        loss.backward()
        actual = {"density": density.detach(), "rgb": rgb.detach()}
        actual.update({f"grad_{k}": v.grad for k, v in p.items()})
        assert_close(actual, {k: expected[k] for k in actual}, component="field", precision=precision)
