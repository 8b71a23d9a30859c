"""The PushT demonstration dataset: successful episodes of the scripted expert, stored like Diffusion Policy's.

Diffusion Policy keeps its demonstrations in a zarr replay buffer: all steps of all episodes concatenated, with
``episode_ends`` the cumulative episode lengths. The same layout is stored here as one compressed ``.npz``:

* ``states`` (N, 5): the state observation from which each action was taken, [ax, ay, bx, by, angle mod 2 pi];
* ``actions`` (N, 2): the commanded agent target;
* ``coverage`` (N,): the coverage reached after the action;
* ``episode_ends`` (E,): cumulative lengths (episode e is rows ``episode_ends[e-1]:episode_ends[e]``);
* ``seeds`` (E,): the start-state seed of each episode (Diffusion Policy's legacy sampler);
* ``attempt_*``: every episode tried (successes and failures), so the expert's success rate is in the file;
* ``meta``: JSON with the generator version, the source hash of the expert and the environment, the expert's
  parameters and the machine that generated it (files from before it was recorded came from an Intel Xeon).

Only successful episodes (coverage > 0.95 within 300 steps) are kept. Demonstration seeds start at
``DEMO_SEED_START = 0`` and are tried in order until enough episodes succeeded; they are disjoint from the
evaluation seeds (``evaluate.EVAL_SEED_START = 100000``, Diffusion Policy's test seeds).

Regenerate the shipped file with ``python -m bkediff_minimal pusht-dataset --out
bkediff_minimal/pusht/data/pusht_expert_demos.npz`` (parallel on 2 cores; without ``--out`` nothing is written).
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import multiprocessing as mp
import time
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import BudgetExhausted, InputFileError, check_int
from ..experiments.artifacts import atomic_savez, source_hash
from ..experiments.machine import machine_description
from ..experiments.progress import progress
from .expert import ExpertParams, run_expert_episode

GENERATOR_VERSION = "pusht-expert-1"
DEMO_SEED_START = 0
DATA_DIR = Path(__file__).resolve().parent / "data"
DEFAULT_PATH = DATA_DIR / "pusht_expert_demos.npz"
def generator_source_hash() -> str:
    """Fingerprint of the code that determines the demonstrations: the import closure of the expert's episode
    (environment, geometry, expert)."""
    return source_hash(run_expert_episode)


def expert_episode(seed: int, max_steps: int = 300) -> dict:
    """One expert episode from Diffusion Policy's start state of `seed` (the unit of the dataset)."""
    r = run_expert_episode(seed=seed, max_steps=max_steps)
    return dict(seed=int(seed), states=r["states"][:-1], actions=r["actions"], coverage=r["coverage"],
                success=bool(r["success"]), max_reward=r["max_reward"], length=r["length"])


def _episode_job(args):
    seed, max_steps = args
    return expert_episode(seed, max_steps)


def generate(n_episodes: int = 200, max_steps: int = 300, seed_start: int = DEMO_SEED_START, n_workers: int = 2,
             path: str | Path | None = DEFAULT_PATH, desc: str = "pusht-dataset",
             max_failures: int | None = None) -> dict:
    """Run the expert on seeds ``seed_start, seed_start + 1, ...`` until `n_episodes` succeeded; save to `path`.

    Returns the dataset dict (what `load` returns). Deterministic: the kept episodes are the first `n_episodes`
    successes in seed order, whatever the number of workers. The expert succeeds on every one of the first 202
    seeds at the default 300 steps; after `max_failures` failed episodes (default ``max(20, n_episodes)``) it gives
    up with `BudgetExhausted` (the step limit is too small for it), writing nothing.
    """
    n_episodes = check_int("n_episodes", n_episodes, 1, 100_000)
    n_workers = check_int("n_workers", n_workers, 1, 64)
    max_steps = check_int("max_steps", max_steps, 1, 100_000)
    seed_start = check_int("seed_start", seed_start, 0, 2**32 - 1)
    max_failures = max(20, n_episodes) if max_failures is None else check_int("max_failures", max_failures, 0)

    t0 = time.perf_counter()
    results: list[dict] = []
    next_seed = seed_start
    ctx = mp.get_context("fork") if "fork" in mp.get_all_start_methods() else mp.get_context()
    bar = progress(total=n_episodes, desc=desc)
    pool = ctx.Pool(n_workers) if n_workers > 1 else None
    try:
        while sum(r["success"] for r in results) < n_episodes:
            need = n_episodes - sum(r["success"] for r in results)
            batch = [(s, max_steps) for s in range(next_seed, next_seed + need + (2 if need > 4 else 0))]
            next_seed += len(batch)
            it = pool.imap(_episode_job, batch) if pool else map(_episode_job, batch)
            for r in it:
                results.append(r)
                failed = sum(not q["success"] for q in results)
                if failed > max_failures:
                    raise BudgetExhausted(f"the expert failed {failed} of {len(results)} episodes (no success within "
                                          f"max_steps); gave up after max_failures = {max_failures}", "max_steps",
                                          max_steps, "a step limit the expert meets (300 by default)")
                bar.set_postfix(tried=len(results), failed=sum(not q["success"] for q in results), refresh=False)
                if r["success"] and bar.n < n_episodes:
                    bar.update(1)
    except BaseException:
        if pool:
            pool.terminate()
        raise
    finally:
        if pool:
            pool.close()
            pool.join()
        bar.close()
    results.sort(key=lambda r: r["seed"])
    kept = [r for r in results if r["success"]][:n_episodes]
    wall = time.perf_counter() - t0
    meta = dict(generator_version=GENERATOR_VERSION, source_hash=generator_source_hash(),
                expert_params=dataclasses.asdict(ExpertParams()), max_steps=max_steps, seed_start=seed_start,
                n_workers=n_workers, wall_s=wall, convention="Diffusion Policy legacy reset (RandomState(seed))",
                machine=machine_description())
    data = dict(
        states=np.concatenate([r["states"] for r in kept]),
        actions=np.concatenate([r["actions"] for r in kept]),
        coverage=np.concatenate([r["coverage"] for r in kept]),
        episode_ends=np.cumsum([r["length"] for r in kept]).astype(np.int64),
        seeds=np.array([r["seed"] for r in kept], dtype=np.int64),
        attempt_seeds=np.array([r["seed"] for r in results], dtype=np.int64),
        attempt_success=np.array([r["success"] for r in results]),
        attempt_max_reward=np.array([r["max_reward"] for r in results]),
        attempt_length=np.array([r["length"] for r in results], dtype=np.int64),
        meta=np.array(json.dumps(meta)),
    )
    if path is not None:
        path = Path(path)
        atomic_savez(path, **data)  # a unique temporary name, renamed when complete
    out = {k: v for k, v in data.items() if k != "meta"}
    out["meta"] = meta
    return out


def load(path: str | Path | None = None) -> dict:
    """Load a dataset written by `generate` (default: the shipped one). ``meta`` comes back as a dict."""
    path = Path(path) if path is not None else DEFAULT_PATH
    if not path.exists():
        raise FileNotFoundError(f"path={str(path)!r} does not exist; generate it with "
                                "`python -m bkediff_minimal pusht-dataset`")
    expected = "an .npz of states, actions and episode_ends written by pusht-dataset"
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
        data["meta"] = json.loads(str(data["meta"])) if "meta" in data else {}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, AttributeError) as e:
        raise InputFileError(f"not a readable demonstration file ({type(e).__name__})", "path", str(path),
                             expected) from None
    missing = [k for k in ("states", "actions", "episode_ends") if k not in data]
    if missing or not isinstance(data["meta"], dict):
        raise InputFileError(f"not a demonstration file (missing {', '.join(missing) or 'a meta dict'})", "path",
                             str(path), expected)
    bad = contents_problem(data)
    if bad:  # refused where it is read, before any training prints its config
        raise InputFileError(f"not a usable demonstration file: {bad}", "path", str(path), expected)
    return data


def subset(data: dict, episodes) -> dict:
    """The demonstration buffer of `episodes` only (indices into episode_ends), in the same layout: states, actions,
    coverage, seeds and episode_ends (re-cumulated); meta kept."""
    ends = np.asarray(data["episode_ends"])
    starts = np.concatenate([[0], ends[:-1]])
    episodes = [int(e) for e in episodes]
    rows = np.concatenate([np.arange(starts[e], ends[e]) for e in episodes])
    out = {k: np.asarray(data[k])[rows] for k in ("states", "actions", "coverage") if k in data}
    out["episode_ends"] = np.cumsum([ends[e] - starts[e] for e in episodes])
    if "seeds" in data:
        out["seeds"] = np.asarray(data["seeds"])[episodes]
    out["meta"] = dict(data.get("meta", {}))
    return out


def fingerprint(data: dict) -> str:
    """SHA-256 (16 hex) of the arrays a policy trains on (states, actions, episode_ends; part of artifact keys)."""
    h = hashlib.sha256()
    for k in ("states", "actions", "episode_ends"):
        h.update(np.ascontiguousarray(data[k]).tobytes())
    return h.hexdigest()[:16]


def contents_problem(data: dict) -> str:
    """'' if the arrays are what training reads: states (N, 5) and actions (N, 2), finite real numbers, and
    episode_ends strictly increasing positive integers ending at N; else what is wrong, in a few words."""
    st, ac, ends = (np.asarray(data[k]) for k in ("states", "actions", "episode_ends"))
    for name, a, cols in (("states", st, 5), ("actions", ac, 2)):
        if a.dtype.kind not in "fiu":
            return f"{name} are not numbers (dtype {a.dtype})"
        if a.ndim != 2 or a.shape[1] != cols:
            return f"{name} have shape {a.shape}, expected (N, {cols})"
        if not np.isfinite(a).all():
            return f"{name} hold {int((~np.isfinite(a)).sum())} non-finite values"
    if st.shape[0] != ac.shape[0]:
        return f"{st.shape[0]} states but {ac.shape[0]} actions"
    if ends.dtype.kind not in "iu" or ends.ndim != 1 or ends.size == 0:
        return "episode_ends is not a non-empty list of integers"
    if ends[0] <= 0 or (np.diff(ends) <= 0).any() or ends[-1] != st.shape[0]:
        return f"episode_ends must increase strictly and end at the number of steps {st.shape[0]}"
    return ""


def episodes(data: dict) -> list[dict]:
    """Split a dataset into per-episode dicts of states, actions, coverage (and the seed)."""
    ends = data["episode_ends"]
    starts = np.r_[0, ends[:-1]]
    return [dict(seed=int(data["seeds"][e]), states=data["states"][s:t], actions=data["actions"][s:t],
                 coverage=data["coverage"][s:t]) for e, (s, t) in enumerate(zip(starts, ends))]


def is_current(data: dict) -> bool:
    """Was `data` produced by the current source of the environment and the expert (same fingerprint)?"""
    return data["meta"].get("source_hash") == generator_source_hash()


# The expert's pymunk episodes are float64, but glibc's libm picks other variants of sin/cos (FMA or not) on
# another CPU, so regenerating the shipped episodes (recorded on an Intel Xeon with AVX-512) on an AMD EPYC with
# AVX2 moved the states by at most 5.7e-13 px over five episodes (lengths, success and coverage unchanged); the
# expert's feedback keeps that from growing. The tolerance is that measurement with a margin of about 2000 and
# still a million times below a pixel.
REGENERATION_ATOL = 1e-9


def regeneration_difference(regenerated: dict, shipped: dict) -> float:
    """Largest absolute difference between a regenerated and a shipped episode over states, actions and
    coverage; inf when their lengths differ (a different episode, not a rounding)."""
    worst = 0.0
    for k in ("states", "actions", "coverage"):
        a, b = np.asarray(regenerated[k]), np.asarray(shipped[k])
        if a.shape != b.shape:
            return float("inf")
        worst = max(worst, float(np.max(np.abs(a - b))) if a.size else 0.0)
    return worst


def standing(data: dict, n_check: int = 2) -> str:
    """'current' (same generator fingerprint); else 'verified' if today's expert regenerates the first `n_check`
    episodes bit for bit, 'verified (within tolerance)' if within `REGENERATION_ATOL` (another CPU's libm), else
    'stale' (the dataset no longer matches the code: regenerate it)."""
    if is_current(data):
        return "current"
    worst = 0.0
    for e in episodes(data)[:n_check]:
        r = expert_episode(e["seed"], int(data["meta"].get("max_steps", 300)))
        worst = max(worst, regeneration_difference(r, e))
        if worst > REGENERATION_ATOL:
            return "stale"
    return "verified" if worst == 0.0 else "verified (within tolerance)"


@dataclass(frozen=True)
class _Stats:
    n_episodes: int
    n_steps: int
    mean_length: float
    attempt_success_rate: float


def summary(data: dict) -> _Stats:
    lengths = np.diff(np.r_[0, data["episode_ends"]])
    return _Stats(len(lengths), int(data["episode_ends"][-1]), float(lengths.mean()),
                  float(np.mean(data["attempt_success"])))
