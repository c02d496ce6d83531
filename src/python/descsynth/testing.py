"""Assertions for tests of other implementations against descsynth (docs/PYTHON.md)."""

from __future__ import annotations

from typing import Any, Mapping, Optional

import numpy as np

from . import compare, tolerances

__all__ = ["assert_close"]


def _as_dict(x: Any) -> Mapping[str, Any]:
    if isinstance(x, Mapping):
        return x
    return {"value": x}


def assert_close(
    actual: Any,
    expected: Any,
    component: Optional[str] = None,
    precision: str = "f64",
    *,
    rtol: Optional[float] = None,
    atol: Optional[float] = None,
) -> None:
    """Asserts that ``actual`` matches ``expected`` as ``descsynth oracle compare`` would.

    ``actual`` and ``expected`` are dicts of arrays by name (every name of either must be in
    both) or two single arrays (NumPy, torch CPU tensors, anything ``descsynth.as_numpy``
    takes). The tolerance is docs/ORACLE.md's for ``component`` and ``precision`` (``"f64"`` or
    ``"f32"``: what an implementation computing in that precision should meet against the
    float64 output), unless ``rtol`` and ``atol`` are given. An element passes when
    ``|a - e| <= atol + rtol |e|``; integer and bool arrays must be equal, shapes must agree, NaN
    passes only where NaN is expected, a float32 result against float64 is fine.

    On failure raises ``AssertionError`` whose message is the table of ``oracle compare``: per
    array its status, maximum absolute and relative error and the worst element (index, both
    values, its errors), then the ``compare: FAIL`` summary line.
    """
    if rtol is None or atol is None:
        if component is None:
            raise ValueError("give component= (for docs/ORACLE.md's tolerances) or both rtol and atol")
        r, a = tolerances(component, precision)
        rtol = r if rtol is None else rtol
        atol = a if atol is None else atol
    e = {k: np.asarray(v) if isinstance(v, (int, float, bool)) else v for k, v in _as_dict(expected).items()}
    act = {k: np.asarray(v) if isinstance(v, (int, float, bool)) else v for k, v in _as_dict(actual).items()}
    result = compare(e, act, rtol=rtol, atol=atol)
    if not result.passed:
        label = f" ({component}, {precision})" if component else ""
        raise AssertionError(f"arrays differ from descsynth{label}:\n{result.table}")
