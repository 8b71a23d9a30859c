"""How to use two cores for the book's two live PushT policies: one after the other on two intra-op threads each,
or side by side on one thread each. Prints samples per second of each layout and their ratio.

    python benchmarks/pusht_train_layout.py [--steps 200] [--arms white-mse colored-cm]

Each layout trains the `book` network (1.0M parameters, batch 256) for `--steps` steps per policy from scratch in
fresh processes, so nothing is cached or warm.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

TRAIN = r"""
import json, sys, time, torch
threads, arm, steps, out = int(sys.argv[1]), sys.argv[2], int(sys.argv[3]), sys.argv[4]
torch.set_num_threads(threads)
from bkediff_minimal.pusht.train import PolicyTrainConfig, train_policy
cfg = PolicyTrainConfig.for_profile("book", arm=arm, steps=steps, warmup_steps=min(100, steps // 4),
                                    checkpoint_every=10**9)
t0 = time.perf_counter()
r = train_policy(cfg, out, show_progress=False, log=lambda s: None)
print(json.dumps({"wall_s": time.perf_counter() - t0, "samples": steps * cfg.batch_size}))
"""


def _start(threads: int, arm: str, steps: int, folder: str) -> subprocess.Popen:
    env = dict(os.environ, BKEDIFF_PROGRESS="0", OMP_NUM_THREADS=str(threads))
    return subprocess.Popen([sys.executable, "-c", TRAIN, str(threads), arm, str(steps), folder], env=env,
                            stdout=subprocess.PIPE, text=True)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--arms", nargs=2, default=["white-mse", "colored-cm"])
    a = p.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        for i, arm in enumerate(a.arms):  # one after the other, two threads each
            _start(2, arm, a.steps, f"{tmp}/seq{i}").communicate()
        seq = time.perf_counter() - t0
        t0 = time.perf_counter()
        procs = [_start(1, arm, a.steps, f"{tmp}/par{i}") for i, arm in enumerate(a.arms)]
        outs = [json.loads(pr.communicate()[0].strip().splitlines()[-1]) for pr in procs]
        par = time.perf_counter() - t0
    samples = sum(o["samples"] for o in outs)
    print(f"two book policies x {a.steps} steps x 256 samples, load before: {os.getloadavg()[0]:.1f}")
    print(f"one after the other, 2 threads each: {seq:6.1f} s, {samples / seq:7.0f} samples/s")
    print(f"side by side, 1 thread each:         {par:6.1f} s, {samples / par:7.0f} samples/s")
    print(f"side by side / one after the other: {seq / par:.2f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
