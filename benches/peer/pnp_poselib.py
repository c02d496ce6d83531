"""Peer timing for benches/pnp.rs: poselib's estimate_absolute_pose (what D2S's evaluation calls).

Times exactly the problem that `cargo bench --bench pnp` wrote to target/pnp_bench_problem.npz
(2048 correspondences, 50% outliers, 1 px noise), with D2S's setting max_reproj_error = 12 and
poselib's defaults otherwise, single-threaded. Prints `name: value unit` lines.

    cargo bench --bench pnp -- --warm-up-time 1 --measurement-time 3
    target/peer-venv/bin/python benches/peer/pnp_poselib.py [path/to/problem.npz]
"""
import pathlib
import sys
import time

import numpy as np
import poselib


def main():
    root = pathlib.Path(__file__).resolve().parents[2]
    path = pathlib.Path(sys.argv[1]) if len(sys.argv) > 1 else root / "target" / "pnp_bench_problem.npz"
    if not path.exists():
        sys.exit(f"{path} missing: run `cargo bench --bench pnp` first (it writes the shared problem)")
    z = np.load(path)
    p2, p3 = z["points2D"], z["points3D"]
    camera = {"model": "SIMPLE_PINHOLE", "width": 640, "height": 480, "params": [525.0, 320.0, 240.0]}
    opts = {"max_reproj_error": 12.0}
    for _ in range(5):  # warm-up
        poselib.estimate_absolute_pose(p2, p3, camera, opts, {})
    times = []
    deadline = time.perf_counter() + 3.0
    while time.perf_counter() < deadline or len(times) < 20:
        t0 = time.perf_counter()
        pose, info = poselib.estimate_absolute_pose(p2, p3, camera, opts, {})
        times.append(time.perf_counter() - t0)
    times = np.array(times) * 1e3
    print(f"poselib {poselib.__version__}: {len(times)} runs, {info['iterations']} iterations, "
          f"{info['num_inliers']} inliers")
    print(f"pnp/ransac_2048_50pct_1px: {np.median(times):.3f} ms (median; mean {times.mean():.3f} ms)")


if __name__ == "__main__":
    main()
