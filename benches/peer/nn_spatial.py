"""Peer of benches/nn_spatial.rs: PyTorch CPU float32 GEMM 1024^3 and conv2d 3x3 64->64 on
1x64x480x640, 2 threads. Prints GFLOP/s (median of timed repetitions).

Run: target/peer-venv/bin/python benches/peer/nn_spatial.py
"""
import torch
import torch.nn.functional as F

from timing import bench

torch.set_num_threads(2)
torch.manual_seed(0)


with torch.inference_mode():
    a = torch.rand(1024, 1024)
    b = torch.rand(1024, 1024)
    t = bench(lambda: a @ b, 20)
    print(f"gemm_f32_1024: {t * 1e3:.2f} ms, {2 * 1024**3 / t / 1e9:.1f} GFLOP/s")
    x = torch.rand(1, 64, 480, 640)
    w = torch.rand(64, 64, 3, 3) * 0.01
    bias = torch.zeros(64)
    t = bench(lambda: F.conv2d(x, w, bias, padding=1), 10)
    fl = 2 * 64 * 576 * 480 * 640
    print(f"conv3x3_f32_64x64_480x640: {t * 1e3:.2f} ms, {fl / t / 1e9:.1f} GFLOP/s")
