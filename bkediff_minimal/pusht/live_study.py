"""The PushT study of a plan run live through the artifact cache: what a chapter trains in its own build."""
from __future__ import annotations

import multiprocessing as mp

import torch

from ..experiments.chapter import cores_in_use
from .study import PushTStudyConfig, parse_unit, run_unit_cached, unit_name


def _live_unit(args) -> str:
    torch.set_num_threads(1)
    cfg, arm, seed = args
    return run_unit_cached(cfg, arm, seed, show_progress=False)["name"]


def live_study(cfg: PushTStudyConfig, show_progress: bool = False, jobs: int = 1) -> dict:
    """The study of `cfg`'s plan run live through the artifact cache (`study.run_unit_cached`), as a `collect`-like
    dict: what a chapter trains in its own build (cached after the first). With ``jobs > 1`` the units train side
    by side in that many processes of one torch thread each (on 2 cores, two policies on one thread each beat one
    policy on two threads: `benchmarks/pusht_train_layout.py`)."""
    todo = [parse_unit(u) for u in cfg.plan]
    if jobs > 1 and len(todo) > 1:
        ctx = mp.get_context("spawn")  # a fresh interpreter per unit: no inherited torch thread pool
        with ctx.Pool(min(jobs, len(todo))) as pool:
            left = len(todo)
            for _ in pool.imap_unordered(_live_unit, [(cfg, a, s) for a, s in todo]):
                left -= 1
                if left < jobs:  # a core has nothing left to train: the book's scheduler may use it
                    cores_in_use(max(1, left))
    cores_in_use(1)  # what follows runs in this process (evaluations spread over workers of their own)
    units = []
    for unit in cfg.plan:
        arm, seed = parse_unit(unit)
        u = run_unit_cached(cfg, arm, seed, show_progress=show_progress)
        u.update(name=unit_name(arm, seed), arm=arm, seed=seed)
        units.append(u)
    return {"units": units, "planned": list(cfg.plan), "complete": True, "sampler": cfg.samplers[0],
            "samplers": list(cfg.samplers), "score_steps": cfg.score_steps, "max_steps": cfg.max_steps}
