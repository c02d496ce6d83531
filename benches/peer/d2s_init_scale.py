"""How much D2S's xyz output varies across the keypoints of one image at initialisation, with
torch's default Conv1d init (upstream) and with He init of the regression MLP (the CPU-budget
recipe, docs/components/d2s.md). Uses the PyTorch definition of benches/peer/d2s.py.

Data: a training set written by `tests/d2s_room.rs` (`write_room_sets`, ignored test), e.g.
  D2S_ROOM_DIR=/tmp/d2s-room-320 cargo test --release --test d2s_room -- --ignored write_room_sets
Run: target/peer-venv/bin/python benches/peer/d2s_init_scale.py /tmp/d2s-room-320/train
Prints, per configuration, std/mean across keypoints of each hidden ReLU layer and the std (m) of
the x, y, z outputs across keypoints (measured: ~0.0013 m torch init, ~0.1 m He init).
"""
import os, sys
import numpy as np
import torch
import torch.nn as nn

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from d2s import D2S  # noqa: E402

z = np.load(os.path.join(sys.argv[1], "images", "000000.npz"))
x = torch.tensor(z["descriptors"].T[None].copy())
d = x.shape[1]
dm = z["descriptors"].mean(0)
print("descriptor mean norm", float(np.linalg.norm(dm)),
      "mean per-keypoint deviation", float(np.linalg.norm(z["descriptors"] - dm, axis=1).mean()))
for he in [False, True]:
    for layers in [2, 5]:
        torch.manual_seed(0)
        m = D2S(d, layers)
        if he:
            for mod in m.mapping:
                if isinstance(mod, nn.Conv1d):
                    nn.init.kaiming_normal_(mod.weight, nonlinearity="relu")
                    nn.init.zeros_(mod.bias)
        with torch.no_grad():
            h = x
            for l in m.layers:
                h = l(h)
            ratios = []
            for mod in m.mapping:
                h = mod(h)
                if isinstance(mod, nn.ReLU):
                    ratios.append(round(float(h.std(2).mean() / h.mean()), 3))
        print("he" if he else "torch", "L", layers, "std/mean per hidden layer", ratios,
              "xyz std across keypoints", h[0, :3].std(1).numpy().round(4).tolist())
