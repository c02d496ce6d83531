"""Peer for benches/nerf.rs `nerf/hashgrid`: nerfstudio's pure-torch HashEncoding
(field_components/encodings.py, implementation="torch"), re-defined here in a few lines of PyTorch,
forward + backward on the CPU: 16 levels, T = 2^19, F = 2, batch 2^16. Prints the median of
`--repeats` runs after one warm-up, and the forward's share of it.

    target/peer-venv/bin/python benches/peer/nerf_hashgrid.py [--threads 2]
"""
import argparse
import time

import numpy as np
import torch


class HashEncoding(torch.nn.Module):
    def __init__(self, num_levels=16, min_res=16, max_res=2048, log2_hashmap_size=19, features_per_level=2):
        super().__init__()
        self.table_size = 2**log2_hashmap_size
        levels = torch.arange(num_levels)
        growth = np.exp((np.log(max_res) - np.log(min_res)) / (num_levels - 1))
        self.register_buffer("scalings", torch.floor(min_res * growth**levels))
        self.register_buffer("offset", levels * self.table_size)
        self.table = torch.nn.Parameter((torch.rand(self.table_size * num_levels, features_per_level) * 2 - 1) * 1e-4)
        self.register_buffer("primes", torch.tensor([1, 2654435761, 805459861]))

    def hash(self, c):
        c = c * self.primes
        x = torch.bitwise_xor(torch.bitwise_xor(c[..., 0], c[..., 1]), c[..., 2])
        return x % self.table_size + self.offset

    def forward(self, x):
        s = x[..., None, :] * self.scalings.view(-1, 1)
        c = torch.ceil(s).type(torch.int32)
        f = torch.floor(s).type(torch.int32)
        o = s - f

        def corner(a, b, d):
            return self.table[self.hash(torch.stack([a[..., 0], b[..., 1], d[..., 2]], -1))]

        f0, f1, f2, f3 = corner(c, c, c), corner(c, f, c), corner(f, f, c), corner(f, c, c)
        f4, f5, f6, f7 = corner(c, c, f), corner(c, f, f), corner(f, f, f), corner(f, c, f)
        ox, oy, oz = o[..., 0:1], o[..., 1:2], o[..., 2:3]
        f03 = f0 * ox + f3 * (1 - ox)
        f12 = f1 * ox + f2 * (1 - ox)
        f56 = f5 * ox + f6 * (1 - ox)
        f47 = f4 * ox + f7 * (1 - ox)
        f0312 = f03 * oy + f12 * (1 - oy)
        f4756 = f47 * oy + f56 * (1 - oy)
        return torch.flatten(f0312 * oz + f4756 * (1 - oz), start_dim=-2)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=5)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    enc = HashEncoding()
    n = 2**16
    x = torch.rand(n, 3, requires_grad=True)
    up = torch.randn(n, 32)
    times, fwd_times = [], []
    for i in range(a.repeats + 1):
        enc.table.grad = None
        x.grad = None
        t0 = time.perf_counter()
        y = enc(x)
        t1 = time.perf_counter()
        (y * up).sum().backward()
        dt = time.perf_counter() - t0
        if i > 0:
            times.append(dt)
            fwd_times.append(t1 - t0)
    med = float(np.median(times))
    print(f"nerfstudio torch HashEncoding fwd+bwd, batch 2^16, {a.threads} threads: "
          f"median {med * 1e3:.1f} ms, {n / med:.3e} samples/s "
          f"(forward alone {float(np.median(fwd_times)) * 1e3:.1f} ms)")


if __name__ == "__main__":
    main()
