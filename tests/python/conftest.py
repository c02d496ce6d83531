"""Shared helpers of the Python suite: the command-line binary, golden sets, fixtures."""

from __future__ import annotations

import json
import os
import shlex
import subprocess
from pathlib import Path
from typing import Any, Dict, Iterator, List, Mapping, Tuple

import numpy as np
import pytest

import descsynth

ROOT = Path(__file__).resolve().parents[2]
UPSTREAM = ROOT / "fixtures" / "upstream"


def cli_path() -> Path:
    """The `descsynth` binary: $DESCSYNTH_CLI, else target/release/descsynth of the cargo target
    directory ($CARGO_TARGET_DIR or target/)."""
    if os.environ.get("DESCSYNTH_CLI"):
        return Path(os.environ["DESCSYNTH_CLI"])
    target = Path(os.environ.get("CARGO_TARGET_DIR", ROOT / "target"))
    return target / "release" / "descsynth"


@pytest.fixture(scope="session")
def cli() -> Path:
    p = cli_path()
    if not p.exists():
        pytest.fail(f"{p} is missing: build it with `cargo build --release` (or set DESCSYNTH_CLI)")
    return p


def run_cli(cli: Path, args: List[str], cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([str(cli), *args], cwd=cwd, capture_output=True, text=True)


def write_npz(path: Path, arrays: Mapping[str, np.ndarray]) -> None:
    np.savez(path, **{k: np.asarray(v) for k, v in arrays.items()})


def load_npz(path: Path) -> Dict[str, np.ndarray]:
    with np.load(path) as z:
        return {k: z[k] for k in z.files}


def assert_bits_equal(actual: Mapping[str, np.ndarray], expected: Mapping[str, np.ndarray]) -> None:
    """Same names, dtypes, shapes and bytes (NaN payloads included)."""
    assert sorted(actual) == sorted(expected)
    for k in expected:
        a, e = np.asarray(actual[k]), np.asarray(expected[k])
        assert a.dtype == e.dtype, f"{k}: dtype {a.dtype} vs {e.dtype}"
        assert a.shape == e.shape, f"{k}: shape {a.shape} vs {e.shape}"
        assert np.ascontiguousarray(a).tobytes() == np.ascontiguousarray(e).tobytes(), f"{k}: values differ"


def flags(command: str) -> Tuple[List[str], Dict[str, Any]]:
    """A manifest's command line as (its arguments after `descsynth`, the keyword arguments of
    the Python function: flags without the file ones, numbers parsed)."""
    words = shlex.split(command)
    assert words[0] == "descsynth"
    args = words[1:]
    kwargs: Dict[str, Any] = {}
    i = 2  # after `oracle <component>`
    while i < len(args):
        key = args[i][2:].replace("-", "_")
        if i + 1 < len(args) and not (args[i + 1].startswith("--") and not _number(args[i + 1])):
            value: Any = args[i + 1]
            i += 2
        else:
            value, i = True, i + 1
        if key in ("weights", "input", "output"):
            continue
        if isinstance(value, str) and _number(value) and key != "camera":
            value = int(value) if value.lstrip("-").isdigit() else float(value)
        kwargs[key] = value
    return args, kwargs


def _number(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False


def call(component: str, weights: Any, inputs: Mapping[str, np.ndarray], kwargs: Dict[str, Any]) -> Dict[str, np.ndarray]:
    """The binding of `component` on the arrays of its input archive."""
    kw = dict(kwargs)
    if component == "pnp":
        return descsynth.pnp(dict(inputs), **kw)
    if component == "camera-opt":
        return descsynth.camera_opt(**inputs, **kw)
    fn = getattr(descsynth, component)
    if weights is None:
        return fn(**inputs, **kw)
    return fn(weights, **inputs, **kw)


def sources(name: str) -> List[Any]:
    """The folders with upstream outputs named `name`, as pytest parameters: fixtures/upstream/<name>
    (the committed outputs on the crate's own inputs, always there) and $DESCSYNTH_REFERENCE/<name>
    (the shared reference folders, same layout, larger), which is skipped visibly where the variable
    is unset or the folder is absent. The Rust suite reads the same folders (tests/common/mod.rs).
    """
    params = [pytest.param(UPSTREAM / name, id="fixture")]
    ref = os.environ.get("DESCSYNTH_REFERENCE")
    if not ref:
        skip = "DESCSYNTH_REFERENCE is unset"
    elif not (Path(ref) / name).is_dir():
        skip = f"$DESCSYNTH_REFERENCE has no {name}/"
    else:
        params.append(pytest.param((ROOT / ref / name).resolve(), id="reference"))
        return params
    params.append(pytest.param(None, id="reference", marks=pytest.mark.skip(reason=f"{name}: {skip}")))
    return params


def is_fixture(d: Path) -> bool:
    return d == UPSTREAM / d.name


def weights(d: Path, file: str) -> Any:
    """A source's weight file `file`: the stored one, or what its config.json names under
    `seeded_weights.<file>`: released weights of fixtures/weights/ ("component": "shipped") or the
    crate's seeded random weights rounded to float32 (`descsynth.seeded_weights`), which the
    fixture script ran upstream on."""
    p = d / file
    if p.exists():
        return p
    spec = config(d).get("seeded_weights", {}).get(file)
    assert spec is not None, f"{d}: neither {file} nor seeded_weights.{file} in its config.json"
    if spec["component"] == "shipped":
        return ROOT / spec["path"]
    return descsynth.seeded_weights(spec)


def rel_to_max(actual: Any, expected: Any) -> float:
    """max |a - e| / max |e| over the array (the Rust parity tests' measure)."""
    a = np.asarray(actual, dtype=np.float64)
    e = np.asarray(expected, dtype=np.float64)
    assert a.shape == e.shape, f"shape {a.shape} vs {e.shape}"
    return float(np.max(np.abs(a - e)) / max(np.max(np.abs(e)), 1e-300))


def config(d: Path) -> Dict[str, Any]:
    return json.loads((d / "config.json").read_text())
