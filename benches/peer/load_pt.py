"""Peer for the weight reader: torch.load of the released XFeat checkpoints (best of 5, CPU, 1 thread).

Run: DESCSYNTH_REFERENCE=../shared/reference target/peer-venv/bin/python benches/peer/load_pt.py
Compare with: cargo test --release --test weights_pytorch -- --ignored --nocapture
"""
import os
import time

import torch

torch.set_num_threads(1)
d = os.path.join(os.environ["DESCSYNTH_REFERENCE"], "xfeat_lighterglue")
for f in ["xfeat.pt", "xfeat-lighterglue.pt"]:
    best = float("inf")
    for _ in range(5):
        t = time.perf_counter()
        sd = torch.load(os.path.join(d, f), map_location="cpu", weights_only=True)
        assert len(sd) > 0
        best = min(best, time.perf_counter() - t)
    print(f"torch.load {f}: {best * 1e3:.2f} ms")
