"""PyTorch peer of benches/d2s.rs: our own short definition of the D2S architecture
(ais-lab/d2s models/d2s.py: 5-layer attentional GNN, 4 heads, MLP 256-512-1024-1024-512-4),
float32, torch.set_num_threads(2). Times one forward (no_grad) and one training step
(forward + coordinate/reliability/reprojection loss + backward + Adam) on 2048 keypoints.

Run: target/peer-venv/bin/python benches/peer/d2s.py [--repeats 10]
Prints JSON with median seconds; peak RSS of the process is reported as well.
"""
import argparse, json, resource, time
import torch
import torch.nn as nn


def mlp(ch):
    layers = []
    for i in range(1, len(ch)):
        layers.append(nn.Conv1d(ch[i - 1], ch[i], 1))
        if i < len(ch) - 1:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


class MHA(nn.Module):
    def __init__(self, h, d):
        super().__init__()
        self.h, self.dim = h, d // h
        self.merge = nn.Conv1d(d, d, 1)
        self.proj = nn.ModuleList([nn.Conv1d(d, d, 1) for _ in range(3)])

    def forward(self, x):
        b = x.size(0)
        q, k, v = [p(x).view(b, self.dim, self.h, -1) for p in self.proj]
        s = torch.einsum("bdhn,bdhm->bhnm", q, k) / self.dim ** 0.5
        p = s.softmax(-1)
        o = torch.einsum("bhnm,bdhm->bdhn", p, v)
        return self.merge(o.contiguous().view(b, self.dim * self.h, -1))


class Layer(nn.Module):
    def __init__(self, d):
        super().__init__()
        self.attn = MHA(4, d)
        self.mlp = mlp([2 * d, 2 * d, d])

    def forward(self, x):
        return x + self.mlp(torch.cat([x, self.attn(x)], 1))


class D2S(nn.Module):
    def __init__(self, d=256, L=5):
        super().__init__()
        self.layers = nn.ModuleList([Layer(d) for _ in range(L)])
        self.mapping = mlp([d, 512, 1024, 1024, 512, 4])

    def forward(self, x):
        for l in self.layers:
            x = l(x)
        return self.mapping(x)


def loss_fn(out, gt, valid, kp, w=23.0):
    coord = (valid * torch.norm(out[:, :3] - gt, dim=1)).sum()
    r = 1 / (1 + 100 * out[:, 3].abs())
    rel = torch.norm(valid - r, dim=1).sum()
    cam = out[0, :3] + torch.tensor([[0.0], [0.0], [0.0]])
    px = 525 * cam[0] / cam[2] + 320
    py = 525 * cam[1] / cam[2] + 240
    e = torch.sqrt((kp[:, 0] - px) ** 2 + (kp[:, 1] - py) ** 2)
    m = (valid[0] == 0) & (cam[2] >= 0.1) & (cam[2] <= 1000) & (e <= 1000)
    rep = (w * torch.tanh(e[m] / w)).mean() if m.any() else 0.0
    return coord + rel + rep


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=10)
    a = ap.parse_args()
    torch.set_num_threads(2)
    torch.manual_seed(0)
    n = 2048
    model = D2S()
    x = torch.randn(1, 256, n) * 0.0625
    gt = torch.randn(1, 3, n) + torch.tensor([0.0, 0.0, 3.0]).view(1, 3, 1)
    valid = (torch.arange(n) % 4 != 0).float().view(1, n)
    kp = torch.rand(n, 2) * torch.tensor([640.0, 480.0])
    opt = torch.optim.Adam(model.parameters(), lr=5e-4)

    def fwd():
        with torch.no_grad():
            model(x)

    def step():
        opt.zero_grad()
        loss_fn(model(x), gt, valid, kp).backward()
        opt.step()

    res = {}
    for name, f in [("forward_2048_d256_f32", fwd), ("train_step_2048_d256_f32", step)]:
        f()
        ts = []
        for _ in range(a.repeats):
            t0 = time.perf_counter()
            f()
            ts.append(time.perf_counter() - t0)
        ts.sort()
        res[name] = ts[len(ts) // 2]
    res["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    res["torch"] = torch.__version__
    print(json.dumps(res))


if __name__ == "__main__":
    main()
