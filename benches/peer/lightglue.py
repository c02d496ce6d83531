"""Peer for benches/lightglue.rs: kornia's LightGlue (PyPI kornia, the port LighterGlue uses) on
2048 x 2048 random keypoints, float32, torch.set_num_threads(2), no early stopping or pruning.

    target/peer-venv/bin/python benches/peer/lightglue.py [--repeats 5] [--threads 2] [--only lightglue|lighterglue]

Prints the median wall time per forward pass of LightGlue (9 layers, 4 heads, 256-dim, random
weights) and LighterGlue (6 layers, 1 head, input 64, width 96).
"""
import argparse
import statistics
import time

import torch
from kornia.feature.lightglue import LightGlue


def make(input_dim, dim, layers, heads):
    conf = dict(name="bench", input_dim=input_dim, descriptor_dim=dim, add_scale_ori=False,
                add_laf=False, scale_coef=1.0, n_layers=layers, num_heads=heads, flash=True,
                mp=False, depth_confidence=-1, width_confidence=-1, filter_threshold=0.1,
                weights=None)
    LightGlue.default_conf = conf
    return LightGlue(None).eval()


def inputs(g, k, d):
    kp = torch.rand(1, k, 2, generator=g) * torch.tensor([639.0, 479.0])
    desc = torch.nn.functional.normalize(torch.randn(1, k, d, generator=g), dim=-1)
    return {"keypoints": kp, "descriptors": desc, "image_size": torch.tensor([[640.0, 480.0]])}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--keypoints", type=int, default=2048)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--only", choices=["lightglue", "lighterglue"], default=None,
                    help="time one of the two networks")
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    g = torch.Generator().manual_seed(0)
    for name, (i, d, l, h) in {"lightglue_9x4x256": (256, 256, 9, 4),
                               "lighterglue": (64, 96, 6, 1)}.items():
        if a.only is not None and not name.startswith(a.only + "_") and name != a.only:
            continue
        net = make(i, d, l, h)
        data = {"image0": inputs(g, a.keypoints, i), "image1": inputs(g, a.keypoints, i)}
        times = []
        with torch.inference_mode():
            net(data)  # warm-up
            for _ in range(a.repeats):
                t = time.perf_counter()
                net(data)
                times.append(time.perf_counter() - t)
        print(f"{name}_{a.keypoints}: median {statistics.median(times) * 1e3:.1f} ms "
              f"(min {min(times) * 1e3:.1f}, {a.repeats} runs, torch {torch.__version__}, {a.threads} threads)")


if __name__ == "__main__":
    main()
