"""Array conversion: dtypes, strides, torch tensors, helpers, weights and the GIL."""

from __future__ import annotations

import threading

import numpy as np
import pytest

import descsynth
from conftest import ROOT, assert_bits_equal, load_npz, write_npz


def render_input():
    g = descsynth.export("render")
    return g.input, g.output


def test_float32_and_non_contiguous_inputs_give_the_same_bits_as_their_float64_copies():
    inp, _ = render_input()
    # float32 inputs are read as float64 (exactly), so a float32 array equals its float64 widening
    f32 = {k: v.astype(np.float32) for k, v in inp.items()}
    assert_bits_equal(descsynth.render(**f32), descsynth.render(**{k: v.astype(np.float64) for k, v in f32.items()}))
    # a Fortran-ordered, a sliced and a transposed view read like their contiguous copies
    strided = {k: np.asfortranarray(v) for k, v in inp.items()}
    strided["rgb"] = np.ascontiguousarray(np.swapaxes(inp["rgb"], 0, 2)).swapaxes(0, 2)
    wide = np.zeros(inp["densities"].shape[:2] + (3,))
    wide[..., 1] = inp["densities"][..., 0]
    strided["densities"] = wide[..., 1:2]
    assert not strided["densities"].flags.c_contiguous
    assert_bits_equal(descsynth.render(**strided), descsynth.render(**inp))
    big_endian = {k: v.astype(">f8") for k, v in inp.items()}
    assert_bits_equal(descsynth.render(**big_endian), descsynth.render(**inp))


def test_outputs_are_writable_numpy_arrays():
    inp, expected = render_input()
    out = descsynth.render(**inp)
    for v in out.values():
        assert isinstance(v, np.ndarray) and v.flags.writeable
    out["color"][0, 0] = 5.0


def test_integer_and_bool_arrays_round_trip():
    g = descsynth.export("pnp")
    out = descsynth.pnp(g.input, camera=(525.0, 320.0, 240.0), threshold=12, seed=0)
    assert out["p0_inliers"].dtype == np.bool_
    assert out["p0_num_inliers"].dtype == np.int64 and out["p0_num_inliers"].shape == ()
    assert_bits_equal(out, g.output)
    pairs = [(g.input[f"p{i}_points2D"], g.input[f"p{i}_points3D"]) for i in range(3)]
    assert_bits_equal(descsynth.pnp(pairs, camera="525,320,240"), g.output)


def test_lists_are_arrays():
    q = [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]]
    r = descsynth.quat_to_rotation(q)
    assert r.shape == (2, 3, 3)
    np.testing.assert_array_equal(r[1], np.diag([1.0, -1.0, -1.0]))


def test_quaternion_helpers():
    rng = np.random.default_rng(1)
    q = rng.normal(size=(20, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 0] < 0] *= -1
    r = descsynth.quat_to_rotation(q)
    np.testing.assert_allclose(r @ np.swapaxes(r, 1, 2), np.broadcast_to(np.eye(3), r.shape), atol=1e-14)
    np.testing.assert_allclose(descsynth.rotation_to_quat(r), q, atol=1e-14)
    assert descsynth.rotation_to_quat(r[0]).shape == (4,)
    s = descsynth.slerp(q[:10], q[10:], np.linspace(0, 1, 10))
    # exact endpoints of the normalised inputs
    np.testing.assert_allclose(s[0], q[0], atol=3e-16)
    np.testing.assert_allclose(s[-1], q[19] if q[9] @ q[19] >= 0 else -q[19], atol=3e-16)
    np.testing.assert_allclose(np.linalg.norm(s, axis=1), 1.0, atol=1e-15)
    half = descsynth.slerp(q[0], q[1], 0.5)
    assert half.shape == (4,)
    with pytest.raises(ValueError, match="quaternions"):
        descsynth.quat_to_rotation(np.zeros((1, 4)))
    with pytest.raises(ValueError, match="Nx4"):
        descsynth.quat_to_rotation(np.zeros((2, 3)))


def test_load_weights_reads_npz_and_pytorch_checkpoints(tmp_path):
    w = descsynth.load_weights(ROOT / "fixtures" / "weights" / "xfeat.npz")
    assert_bits_equal(w, load_npz(ROOT / "fixtures" / "weights" / "xfeat.npz"))
    pt = descsynth.load_weights(ROOT / "fixtures" / "weights_tiny" / "tiny_state_dict.pt")
    assert pt and all(isinstance(v, np.ndarray) for v in pt.values())
    # and a dict of weights is what the networks take
    g = descsynth.export("xfeat")
    write_npz(tmp_path / "w.npz", g.weights)
    assert_bits_equal(descsynth.load_weights(tmp_path / "w.npz"), g.weights)


def test_the_gil_is_released_while_rust_runs():
    g = descsynth.export("d2s")
    ticks = []
    stop = threading.Event()

    def tick():
        while not stop.is_set():
            ticks.append(1)
            stop.wait(0.001)

    t = threading.Thread(target=tick)
    t.start()
    before = len(ticks)
    descsynth.d2s(g.weights, **g.input)
    during = len(ticks) - before
    stop.set()
    t.join()
    # a Python thread kept running while D2S's forward and backward pass ran in Rust
    assert during > 5


def test_torch_tensors_round_trip():
    torch = pytest.importorskip("torch", reason="torch is not installed: the torch round trip is skipped")
    inp, expected = render_input()
    tensors = {k: torch.from_numpy(v) for k, v in inp.items()}
    tensors["rgb"] = tensors["rgb"].clone().requires_grad_(True)
    out = descsynth.render(**tensors)
    assert_bits_equal(out, expected)
    back = torch.from_numpy(out["color"])
    assert torch.equal(back, torch.from_numpy(expected["color"]))
    f32 = {k: t.detach().float() for k, t in tensors.items()}
    assert_bits_equal(descsynth.render(**f32, precision="f32"),
                      descsynth.render(**{k: v.numpy() for k, v in f32.items()}, precision="f32"))
    # a non-contiguous tensor view
    t = tensors["densities"].detach().transpose(0, 1).contiguous().transpose(0, 1)
    assert not t.is_contiguous()
    assert_bits_equal(descsynth.render(**{**tensors, "densities": t}), expected)
