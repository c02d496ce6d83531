"""docs/PYTHON.md's worked example: a hash grid checked against descsynth in float32.

The example itself (PyTorch) runs when torch is installed; a NumPy transcription of the same
implementation, with the backward pass by hand, runs always at the same tolerance."""

from __future__ import annotations

import re
import subprocess
import sys

import numpy as np
import pytest

import descsynth
from conftest import ROOT
from descsynth.testing import assert_close

LEVELS, MIN_RES, MAX_RES, LOG2_T, F = 8, 16, 128, 12, 2
PRIMES = (1, 2654435761, 805459861)


def example_source() -> str:
    text = (ROOT / "docs" / "PYTHON.md").read_text()
    m = re.search(r"```python\n(# test_my_hashgrid\.py\n.*?)```", text, re.S)
    assert m, "docs/PYTHON.md: the worked example is missing"
    return m.group(1)


def test_the_example_uses_the_settings_checked_here():
    src = example_source()
    assert f"LEVELS, MIN_RES, MAX_RES, LOG2_T, F = {LEVELS}, {MIN_RES}, {MAX_RES}, {LOG2_T}, {F}" in src
    assert 'component="hashgrid", precision="f32"' in src


def test_the_pytorch_example_passes(tmp_path):
    pytest.importorskip("torch", reason="torch is not installed: docs/PYTHON.md's PyTorch example is skipped")
    (tmp_path / "test_my_hashgrid.py").write_text(example_source())
    r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(tmp_path)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr


def scalings():
    """The example's `torch.floor(MIN_RES * growth ** torch.arange(LEVELS))` as torch evaluates
    it: the growth factor rounded to float32, its powers rounded to float32, the product in
    float32."""
    growth = np.float32(np.exp((np.log(MAX_RES) - np.log(MIN_RES)) / (LEVELS - 1)))
    power = (np.float64(growth) ** np.arange(LEVELS)).astype(np.float32)
    return np.floor(np.float32(MIN_RES) * power).astype(np.float64)


def hash_encode_numpy(table, x, g):
    """The example's implementation in NumPy (dtype of table and x), with its backward pass."""
    dt = x.dtype
    size = 2**LOG2_T
    scaled = x[:, None, :] * scalings().astype(dt)[None, :, None]
    lo, hi = np.floor(scaled).astype(np.int64), np.ceil(scaled).astype(np.int64)
    frac = scaled - np.floor(scaled)
    n = x.shape[0]
    out = np.zeros((n, LEVELS, F), dt)
    gl = g.reshape(n, LEVELS, F).astype(dt)
    grad_table = np.zeros_like(table)
    grad_x = np.zeros((n, LEVELS, 3), dt)
    for corner in range(8):
        bits = [(corner >> d) & 1 for d in range(3)]
        idx = np.stack([hi[..., d] if b else lo[..., d] for d, b in enumerate(bits)], -1)
        h = (idx[..., 0] * PRIMES[0]) ^ (idx[..., 1] * PRIMES[1]) ^ (idx[..., 2] * PRIMES[2])
        h = h % size + np.arange(LEVELS) * size
        factors = [frac[..., d] if b else 1 - frac[..., d] for d, b in enumerate(bits)]
        w = factors[0] * factors[1] * factors[2]
        f = table[h]
        out += w[..., None] * f
        np.add.at(grad_table, h.reshape(-1), (w[..., None] * gl).reshape(-1, F))
        dot = (f * gl).sum(-1)
        for d, b in enumerate(bits):
            others = np.prod([factors[e] for e in range(3) if e != d], axis=0)
            grad_x[..., d] += dot * others * (1 if b else -1)
    grad_x = (grad_x * scalings().astype(dt)[None, :, None]).sum(1)
    return {"encoded": out.reshape(n, LEVELS * F), "grad_hash_table": grad_table, "grad_positions": grad_x}


def inputs():
    rng = np.random.default_rng(0)
    table = rng.uniform(-1, 1, size=(LEVELS * 2**LOG2_T, F))
    x = rng.uniform(0, 1, size=(2000, 3)).astype(np.float32).astype(np.float64)
    scaled = x[:, None, :] * scalings()[None, :, None]
    x = x[(np.abs(scaled - np.round(scaled)) > 1e-3).all(axis=(1, 2))]
    g = rng.normal(size=(x.shape[0], LEVELS * F))
    return table, x, g


def expected(table, x, g):
    return descsynth.hashgrid(table, x, g, variant="nerfstudio", levels=LEVELS, min_res=MIN_RES,
                              max_res=MAX_RES, log2_table=LOG2_T, features=F)


def test_the_numpy_transcription_passes_in_float64_and_float32():
    table, x, g = inputs()
    e = expected(table, x, g)
    assert_close(hash_encode_numpy(table, x, g), e, component="hashgrid", precision="f64")
    f32 = hash_encode_numpy(table.astype(np.float32), x.astype(np.float32), g.astype(np.float32))
    assert_close(f32, e, component="hashgrid", precision="f32")


def test_a_wrong_level_offset_is_caught_with_the_worst_element():
    table, x, g = inputs()
    e = expected(table, x, g)
    bad = hash_encode_numpy(table.astype(np.float32), x.astype(np.float32), g.astype(np.float32))
    size = 2**LOG2_T
    # the gradient of level 2 accumulated into level 3's rows
    bad["grad_hash_table"][3 * size:4 * size] += bad["grad_hash_table"][2 * size:3 * size]
    bad["grad_hash_table"][2 * size:3 * size] = 0
    with pytest.raises(AssertionError) as err:
        assert_close(bad, e, component="hashgrid", precision="f32")
    msg = str(err.value)
    print(msg)
    assert "FAIL    grad_hash_table" in msg and "compare: FAIL 2/3 arrays pass" in msg
