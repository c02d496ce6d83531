"""Writes the tiny PyTorch checkpoints under fixtures/weights_tiny/ that tests/weights_*.rs read.

Run from the repository root with the project venv:  target/peer-venv/bin/python benches/peer/make_tiny_pt.py
The values are stated in the tests; this script only has to be re-run if the fixture design changes.
"""
import collections
import os

import torch

OUT = os.path.join(os.path.dirname(__file__), "..", "..", "fixtures", "weights_tiny")
os.makedirs(OUT, exist_ok=True)

w = torch.arange(6, dtype=torch.float64).reshape(2, 3)
base = torch.arange(10, dtype=torch.float32)
model = collections.OrderedDict()
model["dense.weight"] = w
model["dense.weight_t"] = w.t()  # a view: same storage, stride (1, 3)
model["offset_slice"] = base[3:7]  # storage offset 3
model["half"] = torch.tensor([0.5, -2.0, 65504.0], dtype=torch.float16)
model["bf16"] = torch.tensor([1.0, -2.5, 256.0], dtype=torch.bfloat16)
model["steps"] = torch.tensor([7], dtype=torch.int64)
model["mask"] = torch.tensor([True, False, True])
model["scalar"] = torch.tensor(1.25, dtype=torch.float32)

checkpoint = {
    "model": model,
    "optimizer": {
        "state": {0: {"exp_avg": torch.zeros(2, 3), "step": torch.tensor(3.0)}},
        "param_groups": [{"lr": 0.1, "params": [0], "betas": (0.9, 0.999), "amsgrad": False}],
    },
    "epoch": 3,
    "name": "tiny",
}
torch.save(checkpoint, os.path.join(OUT, "tiny_nested.pt"))

# a plain state dict (what most released weights are), small enough for byte-mutation fuzzing
plain = collections.OrderedDict()
plain["conv.weight"] = torch.linspace(-1.0, 1.0, 2 * 1 * 3 * 3).reshape(2, 1, 3, 3)
plain["conv.bias"] = torch.tensor([0.25, -0.75])
plain["bn.num_batches_tracked"] = torch.tensor(5)
torch.save(plain, os.path.join(OUT, "tiny_state_dict.pt"))
print("wrote", sorted(os.listdir(OUT)))
