"""descsynth.testing.assert_close and the tolerances of docs/ORACLE.md."""

from __future__ import annotations

import numpy as np
import pytest

import descsynth
from descsynth.testing import assert_close

COMPONENTS = ["superpoint", "xfeat", "lightglue", "d2s", "hashgrid", "render", "pnp", "poses"]


@pytest.mark.parametrize("component", COMPONENTS)
def test_tolerances_are_the_manifests(component):
    m = descsynth.export(component).manifest
    f64 = m["tolerances"]["f64"]
    assert descsynth.tolerances(component, "f64") == (f64["rtol"], f64["atol"])
    if m["tolerances"]["f32"] is None:
        with pytest.raises(ValueError):
            descsynth.tolerances(component, "f32")
    else:
        f32 = m["tolerances"]["f32"]
        assert descsynth.tolerances(component, "f32") == (f32["rtol"], f32["atol"])


def test_the_crates_float32_path_passes_at_the_f32_tolerance():
    g = descsynth.export("render")
    assert_close(descsynth.render(**g.input, precision="f32"), g.output, component="render", precision="f32")
    with pytest.raises(AssertionError):
        assert_close(descsynth.render(**g.input, precision="f32"), g.output, component="render", precision="f64")


def test_failure_prints_the_worst_element_as_oracle_compare_does():
    g = descsynth.export("render")
    out = descsynth.render(**g.input)
    bad = dict(out)
    bad["color"] = out["color"].copy()
    bad["color"][2, 1] += 1e-3
    bad["weights"] = out["weights"].copy()
    bad["weights"][0, 0, 0] = np.nan
    del bad["depth_median"]
    with pytest.raises(AssertionError) as e:
        assert_close(bad, g.output, component="render", precision="f32")
    msg = str(e.value)
    rows = {line.split()[1]: line for line in msg.splitlines() if line and line.split()[0] in ("FAIL", "NAN", "MISSING", "ok")}
    assert rows["color"].startswith("FAIL") and "[2,1]" in rows["color"]
    assert rows["weights"].startswith("NAN")
    assert rows["depth_median"].startswith("MISSING")
    assert "compare: FAIL" in msg and "rtol 1e-4 atol 1e-5" in msg


def test_single_arrays_and_explicit_tolerances():
    a = np.array([1.0, 2.0, 3.0])
    assert_close(a + 1e-7, a, rtol=0, atol=1e-6)
    with pytest.raises(AssertionError, match="value"):
        assert_close(a + 1e-5, a, rtol=0, atol=1e-6)
    with pytest.raises(ValueError, match="component="):
        assert_close(a, a)
    # integers exactly, shapes must agree
    with pytest.raises(AssertionError, match="SHAPE"):
        assert_close(np.zeros(3), np.zeros(4), component="render")
    with pytest.raises(AssertionError):
        assert_close(np.array([1, 2], dtype=np.int64), np.array([1, 3], dtype=np.int64), component="lightglue", precision="f32")
