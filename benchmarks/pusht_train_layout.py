"""How to use two cores to train PushT policies: samples per second of four layouts, as ratios against one policy
on one thread (the layout the book used before it trained its policies side by side).

    python benchmarks/pusht_train_layout.py [--steps 120] [--arms white-mse colored-cm] [--repeats 1]

Layouts, each training the `book` network (1.0M parameters, batch 256) for `--steps` steps per policy from scratch
in fresh processes (nothing cached or warm; the first steps' warm-up counts, as it does in the book):

- ``one thread``: one policy, one torch thread (the baseline);
- ``two threads``: one policy, two intra-op threads;
- ``side by side``: two policies at once, one thread each (what the book's live run does, `live_study(jobs=2)`);
- ``data parallel``: one policy on two ranks of one thread each under ``torchrun`` (`experiments.distributed`:
  each rank computes half of every batch of 256, the gradients are averaged; the same steps as one process).

Throughput is the samples of all policies of a layout over its wall time. The load average before each layout is
printed: on a machine busy with other work two-thread layouts collapse (docs/DESIGN.md, "Profiles"), so compare
layouts measured at the same load.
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
                                    down_dims=(32, 64, 128), diffusion_step_embed_dim=32, batch_size=256,
                                    checkpoint_every=10**9)
t0 = time.perf_counter()
r = train_policy(cfg, out, show_progress=False, log=lambda s: None)
if int(__import__("os").environ.get("RANK", "0")) == 0:
    print(json.dumps({"wall_s": time.perf_counter() - t0, "samples": steps * cfg.batch_size}))
"""


def _env(threads: int) -> dict:
    return dict(os.environ, BKEDIFF_PROGRESS="0", OMP_NUM_THREADS=str(threads), OPENBLAS_NUM_THREADS="1")


def _start(threads: int, arm: str, steps: int, folder: str, ranks: int = 1) -> subprocess.Popen:
    cmd = [sys.executable, "-c", TRAIN]
    if ranks > 1:
        script = os.path.join(folder + "_script.py")
        with open(script, "w") as f:
            f.write(TRAIN)
        cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc_per_node={ranks}", script]
    return subprocess.Popen(cmd + [str(threads), arm, str(steps), folder], env=_env(threads),
                            stdout=subprocess.PIPE, text=True)


def _samples(procs: list[subprocess.Popen]) -> int:
    total = 0
    for pr in procs:
        out, _ = pr.communicate()
        if pr.returncode:
            raise SystemExit(f"error: a training process failed (exit {pr.returncode})")
        total += json.loads(out.strip().splitlines()[-1])["samples"]
    return total


def measure(layout: str, arms: list[str], steps: int, tmp: str) -> tuple[float, int, float]:
    """(wall seconds, samples, load average before) of one layout."""
    load = os.getloadavg()[0]
    t0 = time.perf_counter()
    if layout == "one thread":
        samples = _samples([_start(1, arms[0], steps, f"{tmp}/one")])
    elif layout == "two threads":
        samples = _samples([_start(2, arms[0], steps, f"{tmp}/two")])
    elif layout == "side by side":
        samples = _samples([_start(1, arm, steps, f"{tmp}/par{i}") for i, arm in enumerate(arms)])
    elif layout == "data parallel":
        samples = _samples([_start(1, arms[0], steps, f"{tmp}/ddp", ranks=2)])
    else:
        raise ValueError(layout)
    return time.perf_counter() - t0, samples, load


LAYOUTS = ("one thread", "two threads", "side by side", "data parallel")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=120, help="training steps per policy (>= 8)")
    p.add_argument("--arms", nargs=2, default=["white-mse", "colored-cm"])
    p.add_argument("--repeats", type=int, default=1, help="rounds over the layouts (>= 1); the best of each is kept")
    p.add_argument("--layouts", nargs="+", default=list(LAYOUTS), choices=LAYOUTS)
    a = p.parse_args(argv)
    if a.steps < 8:
        p.error(f"argument --steps: {a.steps} is too small (expected >= 8)")
    if a.repeats < 1:
        p.error(f"argument --repeats: {a.repeats} (expected >= 1)")
    best: dict[str, tuple[float, int, float]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(a.repeats):
            for layout in a.layouts:
                wall, samples, load = measure(layout, a.arms, a.steps, f"{tmp}/r{r}")
                if layout not in best or samples / wall > best[layout][1] / best[layout][0]:
                    best[layout] = (wall, samples, load)
    print(f"book network (1.0M parameters, batch 256), {a.steps} steps per policy, best of {a.repeats}; "
          f"{os.cpu_count()} cores")
    base = best.get("one thread")
    print("| layout | wall s | samples/s | load before | vs one thread |\n|---|---|---|---|---|")
    for layout, (wall, samples, load) in best.items():
        ratio = f"{(samples / wall) / (base[1] / base[0]):.2f}x" if base else "-"
        print(f"| {layout} | {wall:.1f} | {samples / wall:.0f} | {load:.1f} | {ratio} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
