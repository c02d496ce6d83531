"""Paired, interleaved timing of descsynth against its peer, for hosts whose speed drifts.

    target/peer-venv/bin/python benches/peer/interleave.py --component lightglue [--rounds 8] [--repeats 3]
        [--descsynth target/release/descsynth] [--isa avx2|avx512|scalar]

Each round runs `descsynth bench --component C --repeats R --json ...` and then the peer script
for the same workload with the same repeats, back to back, so both see the machine in the same
state. It prints each round's minimum and median of both sides and their ratio (peer / ours,
above 1 means descsynth is faster), then over all rounds: the median of the per-round ratios of
the minima, the range of those ratios, and the ratio of the overall minima. The minimum of a
few runs is the figure least disturbed by a noisy host (noise only adds time).

With `--isa`, descsynth runs with `bench --isa ISA` and the peer with `ATEN_CPU_CAPABILITY`
set to the same level (`avx2`, `avx512`, or `default` for scalar), so that on an AVX-512 host the
AVX2 paths of both sides are compared like with like.

Components: lightglue (9 x 4 x 256, 2048 x 2048), lighterglue, superpoint, xfeat (640 x 480).
Standard library only besides the peer scripts' own requirements.
"""
import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile

HERE = os.path.dirname(os.path.abspath(__file__))

# component -> (peer script and arguments, name of its output line)
PEERS = {
    "lightglue": (["lightglue.py", "--only", "lightglue"], "lightglue_9x4x256_2048"),
    "lighterglue": (["lightglue.py", "--only", "lighterglue"], "lighterglue_2048"),
    "superpoint": (["superpoint_xfeat.py", "--only", "superpoint"], "superpoint_f32_640x480"),
    "xfeat": (["superpoint_xfeat.py", "--only", "xfeat"], "xfeat_f32_640x480"),
}


# descsynth's --isa -> torch's ATEN_CPU_CAPABILITY
ATEN = {"scalar": "default", "avx2": "avx2", "avx512": "avx512"}


def ours(binary, component, repeats, threads, isa):
    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "bench.json")
        extra = ["--isa", isa] if isa else []
        subprocess.run([binary, "--quiet", "bench", "--component", component, "--repeats",
                        str(repeats), "--threads", str(threads), *extra, "--json", path],
                       check=True, stdout=subprocess.DEVNULL)
        with open(path) as f:
            report = json.load(f)
    secs = report["timings"][0]["seconds"]
    return min(secs), statistics.median(secs), report.get("isa", "?"), report.get("cpu", "?")


def peer(component, repeats, threads, isa):
    script, name = PEERS[component]
    reps_flag = "--reps" if script[0] == "superpoint_xfeat.py" else "--repeats"
    cmd = [sys.executable, os.path.join(HERE, script[0]), *script[1:], "--threads", str(threads),
           reps_flag, str(repeats)]
    env = dict(os.environ)
    if isa:
        env["ATEN_CPU_CAPABILITY"] = ATEN[isa]
    out = subprocess.run(cmd, check=True, capture_output=True, text=True, env=env).stdout
    for line in out.splitlines():
        if line.startswith(name + ":"):
            # "median X ms (min Y, ...)" or a single "X ms" (the figure it reports)
            med = re.search(r"median ([0-9.]+) ms", line) or re.search(r": ([0-9.]+) ms", line)
            mn = re.search(r"min ([0-9.]+)", line) or med
            return float(mn.group(1)) / 1e3, float(med.group(1)) / 1e3
    raise RuntimeError(f"no line '{name}:' in the output of {' '.join(cmd)}:\n{out}")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--component", choices=sorted(PEERS), required=True)
    ap.add_argument("--rounds", type=int, default=8)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--descsynth", default="target/release/descsynth")
    ap.add_argument("--isa", choices=sorted(ATEN), default=None,
                    help="instruction set of both sides (default: each picks the widest)")
    a = ap.parse_args()
    ratios, our_mins, peer_mins = [], [], []
    for r in range(a.rounds):
        o_min, o_med, isa, cpu = ours(a.descsynth, a.component, a.repeats, a.threads, a.isa)
        p_min, p_med = peer(a.component, a.repeats, a.threads, a.isa)
        if r == 0:
            print(f"cpu: {cpu}; descsynth kernels: {isa}; torch ATEN_CPU_CAPABILITY: "
                  f"{ATEN[a.isa] if a.isa else '(unset)'}", flush=True)
        ratios.append(p_min / o_min)
        our_mins.append(o_min)
        peer_mins.append(p_min)
        print(f"round {r + 1}: descsynth min {o_min:.3f} s med {o_med:.3f} s | peer min {p_min:.3f} s "
              f"med {p_med:.3f} s | ratio of minima {p_min / o_min:.2f}", flush=True)
    print(f"{a.component}: median ratio {statistics.median(ratios):.2f} "
          f"(range {min(ratios):.2f}-{max(ratios):.2f}, {a.rounds} rounds of {a.repeats}); "
          f"overall minima {min(our_mins):.3f} s vs {min(peer_mins):.3f} s, "
          f"ratio {min(peer_mins) / min(our_mins):.2f}")


if __name__ == "__main__":
    main()
