"""descsynth: the oracle contracts of the descsynth crate as Python functions over NumPy arrays.

Each function mirrors one ``descsynth oracle <component>`` command: its keyword arguments are the
command's flags, its array arguments the names of the command's input archive, and it returns
the output archive as a ``dict[str, numpy.ndarray]`` with the command's array names. The Rust
code is the same (``oracle::<component>::run_oracle``), so the results are the command's bits
for the same inputs. docs/ORACLE.md lists every array; docs/PYTHON.md shows a pytest check of a
PyTorch implementation.

Arrays may be NumPy arrays of any float, integer or bool dtype, C-contiguous or not, or anything
NumPy can take without a copy: torch CPU tensors (through DLPack or ``__array__``; tensors that
require grad are detached), lists. Inputs are read as float64 and rounded once to the working
``precision`` (``"f64"`` or ``"f32"``), as the command does. The GIL is released while the Rust
code runs.

Errors: ``ValueError`` with the command's message (a bad shape names the array and the shape
expected; the input archive is called ``input``), ``FileNotFoundError`` / ``OSError`` for weight
files that cannot be read.
"""

from __future__ import annotations

import json
import os
from typing import Any, Dict, Mapping, NamedTuple, Optional, Sequence, Tuple, Union

import numpy as np

from . import _native

__version__ = _native.__version__

Arrays = Dict[str, np.ndarray]
WeightsLike = Union[str, "os.PathLike[str]", Mapping[str, Any]]

__all__ = [
    "superpoint",
    "xfeat",
    "detect_and_describe",
    "lightglue",
    "match",
    "d2s",
    "hashgrid",
    "render",
    "camera_opt",
    "field",
    "poses",
    "pnp",
    "quat_to_rotation",
    "rotation_to_quat",
    "slerp",
    "load_weights",
    "read_npz",
    "seeded_weights",
    "export",
    "Golden",
    "tolerances",
    "compare",
    "Comparison",
    "as_numpy",
]


def as_numpy(x: Any, name: str = "array") -> np.ndarray:
    """``x`` as a NumPy array without a copy where possible.

    NumPy arrays pass through; objects with ``__dlpack__`` (torch CPU tensors, JAX arrays) are
    wrapped by ``numpy.from_dlpack``, others by ``numpy.asarray`` (``__array__``). A torch tensor
    that requires grad is detached first. Raises ``ValueError`` naming ``name`` for data that is
    not a float, integer or bool array (complex, object, strings) or lives on another device.
    """
    if not isinstance(x, np.ndarray):
        detach = getattr(x, "detach", None)
        if callable(detach) and getattr(x, "requires_grad", False):
            x = detach()
        a = None
        if hasattr(x, "__dlpack__"):
            try:
                a = np.from_dlpack(x)
            except (TypeError, RuntimeError, BufferError, ValueError):
                a = None
        if a is None:
            try:
                a = np.asarray(x)
            except (TypeError, RuntimeError, ValueError) as e:
                raise ValueError(f"array '{name}': cannot be read as a NumPy array on the CPU: {e}") from e
        x = a
    if x.dtype.kind not in "fiub":
        raise ValueError(
            f"array '{name}': unsupported dtype {x.dtype} (expected a float, integer or bool array)"
        )
    return x


def _triple(name: str, x: Any) -> Tuple[str, Tuple[int, ...], bytes]:
    """The ``(dtype, shape, bytes)`` form the native module reads: little-endian, C order."""
    a = as_numpy(x, name)
    a = np.ascontiguousarray(a, dtype=a.dtype.newbyteorder("<"))
    return (a.dtype.str, tuple(int(s) for s in a.shape), a.tobytes())


def _untriple(t: Tuple[str, Tuple[int, ...], bytearray]) -> np.ndarray:
    dtype, shape, data = t
    return np.frombuffer(data, dtype=np.dtype(dtype)).reshape(shape)


def _pack(arrays: Mapping[str, Any]) -> Dict[str, Tuple[str, Tuple[int, ...], bytes]]:
    return {str(k): _triple(str(k), v) for k, v in arrays.items() if v is not None}


def _unpack(d: Mapping[str, Any]) -> Arrays:
    return {k: _untriple(v) for k, v in d.items()}


def _weights(w: WeightsLike) -> Any:
    if isinstance(w, (str, os.PathLike)):
        return os.fspath(w)
    if isinstance(w, Mapping):
        return _pack(w)
    raise ValueError("weights must be a path or a dict of arrays by state-dict name")


def superpoint(
    weights: WeightsLike,
    image: Any,
    *,
    precision: str = "f64",
    nms_radius: int = 4,
    remove_borders: int = 4,
    detection_threshold: float = 0.0005,
    max_keypoints: Optional[int] = None,
) -> Arrays:
    """SuperPoint's forward pass (``descsynth oracle superpoint``).

    ``image``: 1x1xHxW grey values in [0, 1]. ``weights``: a file (.npz, .safetensors, .pt/.pth)
    or a dict with ``superpoint_v1.pth``'s names. Returns ``keypoints`` (1xKx2, x then y),
    ``keypoint_scores`` (1xK), ``descriptors`` (1xKx256).
    """
    return _unpack(
        _native.superpoint(
            _weights(weights),
            _pack({"image": image}),
            precision,
            nms_radius,
            remove_borders,
            float(detection_threshold),
            max_keypoints,
        )
    )


def xfeat(
    weights: WeightsLike,
    image_rgb_u8: Any,
    *,
    precision: str = "f64",
    top_k: int = 4096,
    detection_threshold: float = 0.05,
) -> Arrays:
    """XFeat's ``detectAndCompute`` (``descsynth oracle xfeat``).

    ``image_rgb_u8``: HxWx3 RGB (uint8, or any numeric type used as values in [0, 255]).
    Returns ``keypoints`` (Kx2), ``scores`` (K), ``descriptors`` (Kx64).
    """
    return _unpack(
        _native.xfeat(
            _weights(weights),
            _pack({"image_rgb_u8": image_rgb_u8}),
            precision,
            top_k,
            float(detection_threshold),
        )
    )


def detect_and_describe(extractor: str, weights: WeightsLike, image: Any, **settings: Any) -> Arrays:
    """``superpoint`` or ``xfeat`` by name (``extractor``), the image as that function takes it."""
    if extractor == "superpoint":
        return superpoint(weights, image, **settings)
    if extractor == "xfeat":
        return xfeat(weights, image, **settings)
    raise ValueError(f"extractor must be 'superpoint' or 'xfeat', got '{extractor}'")


def lightglue(
    weights: WeightsLike,
    keypoints0: Any,
    keypoints1: Any,
    descriptors0: Any,
    descriptors1: Any,
    image_size: Any,
    *,
    descriptor_dim: int,
    layers: int,
    heads: int,
    input_dim: Optional[int] = None,
    filter_threshold: float = 0.1,
    depth_confidence: float = -1.0,
    width_confidence: float = -1.0,
    scales0: Any = None,
    oris0: Any = None,
    scales1: Any = None,
    oris1: Any = None,
    precision: str = "f64",
) -> Arrays:
    """The LightGlue / LighterGlue forward pass (``descsynth oracle lightglue``).

    ``keypoints{0,1}``: (1x)Kx2, ``descriptors{0,1}``: (1x)KxD, ``image_size``: 1x2 or 2x2
    (width, height). ``input_dim`` defaults to D of ``descriptors0``; giving ``scales0`` (and
    ``oris0``, ``scales1``, ``oris1``) turns on ``--add-scale-ori``. Returns ``log_assignment``,
    ``matches0``, ``matches1``, ``matching_scores0``, ``matching_scores1``, ``stop``.
    """
    arrays = {
        "keypoints0": keypoints0,
        "keypoints1": keypoints1,
        "descriptors0": descriptors0,
        "descriptors1": descriptors1,
        "image_size": image_size,
        "scales0": scales0,
        "oris0": oris0,
        "scales1": scales1,
        "oris1": oris1,
    }
    packed = _pack(arrays)
    if input_dim is None:
        shape = packed["descriptors0"][1]
        if not shape:
            raise ValueError("array 'descriptors0' is 0-d; expected 1xMxD or MxD")
        input_dim = shape[-1]
    add_scale_ori = any(arrays[k] is not None for k in ("scales0", "oris0", "scales1", "oris1"))
    return _unpack(
        _native.lightglue(
            _weights(weights),
            packed,
            precision,
            int(input_dim),
            descriptor_dim,
            layers,
            heads,
            float(filter_threshold),
            float(depth_confidence),
            float(width_confidence),
            add_scale_ori,
        )
    )


match = lightglue
"""Alias of :func:`lightglue` (LightGlue's ``match``)."""


def d2s(
    weights: WeightsLike,
    descriptors: Any,
    gt_points3D: Any = None,
    valid: Any = None,
    *,
    heads: int = 4,
    precision: str = "f64",
) -> Arrays:
    """D2S forward, losses and gradients (``descsynth oracle d2s``).

    ``descriptors``: 1xDxN; with ``gt_points3D`` (1x3xN) and optionally ``valid`` (1xN) also the
    losses ``loss_coord``, ``loss_reliability``, ``loss_total``, ``grad_descriptors`` and
    ``grad.<param>`` per state-dict entry. Always ``points3D`` (1x4xN) and ``reliability`` (1xN).
    """
    return _unpack(
        _native.d2s(
            _weights(weights),
            _pack({"descriptors": descriptors, "gt_points3D": gt_points3D, "valid": valid}),
            precision,
            heads,
        )
    )


def hashgrid(
    hash_table: Any,
    positions: Any,
    upstream_grad: Any,
    *,
    variant: str = "tcnn",
    levels: int = 16,
    min_res: float = 16.0,
    max_res: float = 2048.0,
    log2_table: int = 19,
    features: int = 2,
    precision: str = "f64",
) -> Arrays:
    """The multiresolution hash encoding, forward and backward (``descsynth oracle hashgrid``).

    ``variant``: ``"tcnn"`` (tiny-cuda-nn) or ``"nerfstudio"``. ``hash_table``: (L 2^T)xF, or for
    tcnn its packed parameter layout; ``positions``: Nx3; ``upstream_grad``: Nx(L F). Returns
    ``encoded``, ``grad_hash_table`` (the table's layout), ``grad_positions``.
    """
    return _unpack(
        _native.hashgrid(
            _pack({"hash_table": hash_table, "positions": positions, "upstream_grad": upstream_grad}),
            precision,
            variant,
            levels,
            float(min_res),
            float(max_res),
            log2_table,
            features,
        )
    )


def render(
    starts: Any,
    ends: Any,
    densities: Any,
    rgb: Any,
    background: Any,
    upstream_grad_color: Any,
    upstream_grad_depth: Any,
    upstream_grad_accumulation: Any,
    *,
    precision: str = "f64",
) -> Arrays:
    """nerfstudio's volume rendering, forward and backward (``descsynth oracle render``).

    ``starts``, ``ends``, ``densities``: RxSx1; ``rgb``: RxSx3; ``background``: 3; upstream
    gradients Rx3, Rx1, Rx1. Returns ``weights``, ``color``, ``depth_expected``,
    ``depth_median``, ``accumulation``, ``grad_densities``, ``grad_rgb``.
    """
    arrays = {
        "starts": starts,
        "ends": ends,
        "densities": densities,
        "rgb": rgb,
        "background": background,
        "upstream_grad_color": upstream_grad_color,
        "upstream_grad_depth": upstream_grad_depth,
        "upstream_grad_accumulation": upstream_grad_accumulation,
    }
    return _unpack(_native.render(_pack(arrays), precision))


def camera_opt(
    pose_adjustment: Any,
    camera_indices: Any,
    origins: Any,
    directions: Any,
    upstream_grad_origins: Any,
    upstream_grad_directions: Any,
    *,
    precision: str = "f64",
) -> Arrays:
    """nerfacto's SO3xR3 camera optimizer on rays, forward and backward
    (``descsynth oracle camera-opt``): the NeRF field's pose part.

    ``pose_adjustment``: Cx6 (t, then w); ``camera_indices``: R; rays and their upstream
    gradients Rx3. Returns ``correction_matrices``, ``origins``, ``directions``,
    ``grad_pose_adjustment``, ``regularizer``, ``grad_regularizer``.
    """
    arrays = {
        "pose_adjustment": pose_adjustment,
        "camera_indices": camera_indices,
        "origins": origins,
        "directions": directions,
        "upstream_grad_origins": upstream_grad_origins,
        "upstream_grad_directions": upstream_grad_directions,
    }
    return _unpack(_native.camera_opt(_pack(arrays), precision))


def field(
    hash_table: Any,
    density_mlp_0: Any,
    density_mlp_1: Any,
    color_mlp_0: Any,
    color_mlp_1: Any,
    color_mlp_2: Any,
    positions: Any,
    directions: Any,
    upstream_grad_density: Any,
    upstream_grad_rgb: Any,
    appearance_embedding: Any = None,
    camera_indices: Any = None,
    *,
    variant: str = "tcnn",
    levels: int = 16,
    min_res: float = 16.0,
    max_res: float = 2048.0,
    log2_table: int = 19,
    features: int = 2,
    sh: str = "tcnn",
    precision: str = "f64",
) -> Arrays:
    """The NeRF's radiance field (nerfacto's ``NerfactoField``: hash grid, density MLP,
    spherical harmonics, per-image appearance embedding, colour MLP), forward and backward
    (``descsynth oracle field``).

    ``hash_table``: (L 2^T)xF of the grid given by ``variant``, ``levels``, ``min_res``,
    ``max_res``, ``log2_table``, ``features``; layer weights ``out x in`` (torch's
    ``Linear.weight``, bias-free): ``density_mlp_0`` Hx(L F), ``density_mlp_1`` (1+G)xH,
    ``color_mlp_0`` Hx(16+G+A), ``color_mlp_1`` HxH, ``color_mlp_2`` 3xH;
    ``appearance_embedding`` IxA with ``camera_indices`` (N) or neither; ``positions`` Nx3 in
    the unit cube, unit ``directions`` Nx3, upstream gradients Nx1 and Nx3. ``sh``: ``"tcnn"`` or
    ``"nerfstudio"`` signs. Returns ``density`` (Nx1), ``rgb`` (Nx3) and the gradients
    ``grad_<input>`` of every parameter, the positions and the directions.
    """
    arrays = {
        "hash_table": hash_table,
        "density_mlp_0": density_mlp_0,
        "density_mlp_1": density_mlp_1,
        "color_mlp_0": color_mlp_0,
        "color_mlp_1": color_mlp_1,
        "color_mlp_2": color_mlp_2,
        "appearance_embedding": appearance_embedding,
        "camera_indices": camera_indices,
        "positions": positions,
        "directions": directions,
        "upstream_grad_density": upstream_grad_density,
        "upstream_grad_rgb": upstream_grad_rgb,
    }
    return _unpack(
        _native.field(
            _pack(arrays),
            precision,
            variant,
            levels,
            float(min_res),
            float(max_res),
            log2_table,
            features,
            sh,
        )
    )


def poses(
    quaternions: Any,
    translations: Any,
    *,
    k: int = 3,
    n: int = 40,
    dedup: bool = False,
    space: str = "extrinsic",
    convention: str = "paper",
    precision: str = "f64",
) -> Arrays:
    """Pose synthesis between neighbouring training poses (``descsynth oracle poses``).

    ``quaternions``: Px4 (w x y z), ``translations``: Px3, camera-from-world. ``convention``:
    ``"paper"`` (section III-B) or ``"upstream"`` (the published script). Returns the arrays of
    docs/ORACLE.md (``neighbours``, ``ref_i``, ``ref_j``, ``delta``, ``quaternions``,
    ``rotations``, ``translations``; upstream also ``sample`` and ``dropped_*``).
    """
    return _unpack(
        _native.poses(
            _pack({"quaternions": quaternions, "translations": translations}),
            precision,
            k,
            n,
            bool(dedup),
            space,
            convention,
        )
    )


def pnp(
    problems: Union[Mapping[str, Any], Sequence[Tuple[Any, Any]]],
    *,
    camera: Union[str, Sequence[float]],
    threshold: float = 12.0,
    seed: int = 0,
) -> Arrays:
    """PnP-RANSAC (``descsynth oracle pnp`` with an ``.npz`` output).

    ``problems``: a dict with ``p{i}_points2D`` (Nx2) and ``p{i}_points3D`` (Nx3), or a list of
    ``(points2D, points3D)`` pairs. ``camera``: SIMPLE_PINHOLE ``(f, cx, cy)`` or ``"f,cx,cy"``.
    Returns ``p{i}_R``, ``p{i}_t`` (``x_cam = R X + t``), ``p{i}_num_inliers``,
    ``p{i}_iterations``, ``p{i}_inliers``.
    """
    if not isinstance(problems, Mapping):
        d: Dict[str, Any] = {}
        for i, (p2, p3) in enumerate(problems):
            d[f"p{i}_points2D"] = p2
            d[f"p{i}_points3D"] = p3
        problems = d
    if not isinstance(camera, str):
        camera = ",".join(repr(float(c)) for c in camera)
    return _unpack(_native.pnp(_pack(problems), camera, float(threshold), int(seed)))


def quat_to_rotation(quaternions: Any) -> np.ndarray:
    """Rotation matrices (Nx3x3, or 3x3 for one) of quaternions (Nx4 or 4, w x y z, normalised
    first; Hamilton convention, column vectors)."""
    q = as_numpy(quaternions, "quaternions")
    one = q.ndim == 1
    r = _untriple(_native.quat_to_rotation(_triple("quaternions", q.reshape(-1, 4) if one else q)))
    return r[0] if one else r


def rotation_to_quat(rotations: Any) -> np.ndarray:
    """Unit quaternions (Nx4, or 4 for one; w x y z with w >= 0) of rotation matrices (Nx3x3 or
    3x3), by Shepperd's method."""
    r = as_numpy(rotations, "rotations")
    one = r.ndim == 2
    q = _untriple(_native.rotation_to_quat(_triple("rotations", r.reshape(-1, 3, 3) if one else r)))
    return q[0] if one else q


def slerp(q0: Any, q1: Any, delta: Any) -> np.ndarray:
    """Slerp on the shortest arc from ``q0`` (delta 0) to ``q1`` (delta 1), row by row: Nx4
    quaternions (or 4 for one, normalised first) and N deltas (or a scalar)."""
    a = as_numpy(q0, "q0")
    b = as_numpy(q1, "q1")
    d = as_numpy(delta, "delta")
    one = a.ndim == 1
    a2, b2 = a.reshape(-1, 4), b.reshape(-1, 4)
    d2 = np.broadcast_to(d.astype(np.float64), (a2.shape[0],)) if d.ndim == 0 else d
    out = _untriple(_native.slerp(_triple("q0", a2), _triple("q1", b2), _triple("delta", d2)))
    return out[0] if one else out


def load_weights(path: Union[str, "os.PathLike[str]"]) -> Arrays:
    """Every tensor of a weight file by name: ``.npz``, ``.safetensors``, PyTorch ``.pt`` /
    ``.pth`` zip checkpoints (read without torch)."""
    return _unpack(_native.load_weights(os.fspath(path)))


def seeded_weights(spec: Mapping[str, Any]) -> Arrays:
    """The seeded random weights of one ``seeded_weights`` entry of an upstream fixture's
    ``config.json`` (``fixtures/upstream/``: ``component`` ``superpoint``, ``lightglue`` or
    ``d2s``, its ``seed`` and shape), by state-dict name, each float tensor rounded to float32 as
    the fixture script did: the weights the upstream outputs were computed with."""
    return _unpack(_native.seeded_weights(json.dumps(dict(spec))))


def read_npz(path: Union[str, "os.PathLike[str]"]) -> Arrays:
    """Every array of an ``.npz`` file, read by the crate's reader."""
    return _unpack(_native.read_npz(os.fspath(path)))


class Golden(NamedTuple):
    """A component's golden set as ``descsynth oracle export`` writes it."""

    weights: Optional[Arrays]
    input: Arrays
    output: Arrays
    manifest: Dict[str, Any]


def export(component: str, seed: int = 0) -> Golden:
    """``descsynth oracle export --component <component> --seed <seed>`` at the default flags,
    in memory: seeded weights (None for components without), inputs, the float64 output of the
    contract and the manifest (its ``config`` holds the flags to call the function with)."""
    w, i, o, m = _native.export(component, int(seed))
    return Golden(None if w is None else _unpack(w), _unpack(i), _unpack(o), json.loads(m))


def tolerances(component: str, precision: str = "f64") -> Tuple[float, float]:
    """``(rtol, atol)`` of docs/ORACLE.md for ``component`` (``superpoint``, ``xfeat``,
    ``lightglue``, ``d2s``, ``hashgrid``, ``render``, ``camera-opt``, ``field``, ``pnp``,
    ``poses``) and an implementation computing in ``precision``: ``|actual - expected| <= atol + rtol |expected|``."""
    f64, f32 = _native.tolerances(component)
    if precision == "f64":
        return f64
    if precision == "f32":
        if f32 is None:
            raise ValueError(f"{component} has no float32 tolerance (float64 only)")
        return f32
    raise ValueError(f"precision must be 'f64' or 'f32', got '{precision}'")


class Comparison(NamedTuple):
    """The outcome of :func:`compare`: ``passed``, the ``oracle compare`` table (ending in its
    ``compare: PASS|FAIL`` line) and the report as the command's ``--json`` gives it."""

    passed: bool
    table: str
    report: Dict[str, Any]


def compare(expected: Mapping[str, Any], actual: Mapping[str, Any], *, rtol: float, atol: float) -> Comparison:
    """``descsynth oracle compare`` of two dicts of arrays (``|a - e| <= atol + rtol |e|``,
    integers and bools exactly, NaN only where expected)."""
    passed, table, report = _native.compare(_pack(expected), _pack(actual), float(rtol), float(atol))
    return Comparison(passed, table, json.loads(report))
