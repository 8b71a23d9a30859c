"""The PushT evaluator: score any policy over seeded episodes, in parallel, with Diffusion Policy's convention.

A *policy* is a callable from the observation history (obs_horizon, obs_dim) to an action chunk (k, 2) (target
positions of the agent), or to ``(actions, info)`` where `info` is a dict of per-call diagnostics (numbers or
arrays) that the evaluator keeps. If it has a ``reset`` method it is called at the start of every episode, with
``seed=`` when its signature accepts one (so a stochastic policy is reproducible whichever worker runs it).

Convention (Diffusion Policy, Chi et al. 2023): the history is padded at the start by repeating the first
observation; the first `action_horizon` actions of each chunk are executed; an episode ends at success
(coverage > 0.95) or after `max_steps` environment steps. Reported:

* the **score**: mean over episodes of the episode's maximum reward (reward = clip(coverage / 0.95, 0, 1));
* the **success rate**: fraction of episodes reaching coverage > 0.95 (always at most the score);
* the **per-step success curve**: the fraction of episodes that have succeeded by step t, t = 1..max_steps;
* episode lengths, per-step rewards and, optionally, states.

Evaluation seeds are Diffusion Policy's test seeds, ``100000 + i`` (``EVAL_SEED_START``), drawn with its legacy
``np.random.RandomState`` start-state sampler (`env.sample_initial_state`); ``seed_convention='gym'`` draws the
start state of the same seed numbers as gym-pusht's own ``reset(seed)`` does instead (another, independent set of
start states). Demonstrations use other seeds (`dataset.DEMO_SEED_START`).

Batched evaluation (``batch_size > 1``, for policies with a list-of-seeds ``reset``, such as `DiffusionPolicy`):
the episodes of a worker are stepped in lockstep, one policy call per chunk for all of them (one batched reverse
chain), finished episodes masked out. Each episode draws its noise from its own generator, seeded as when it runs
alone, so batched and one-by-one evaluation agree up to floating-point rounding in the batched network (the same
rollouts to ~1e-6 in the actions; rollouts that pass near a contact can then part).
"""
from __future__ import annotations

import contextlib
import inspect
import json
import multiprocessing as mp
import os
import sys
import time
from dataclasses import dataclass
from typing import Any, Callable, ClassVar, Sequence

import numpy as np

from ..errors import UserError, check_int
from ..experiments.config import ExperimentConfig
from ..experiments.progress import progress
from .baselines import RandomPolicy as RandomPolicy, expert_factory as expert_factory  # re-exported
from .env import ENVIRONMENTS, SEED_CONVENTIONS, make_env
from .kinds import stack_history


def _observation(policy) -> str:
    """What `policy` reads: its ``observation`` attribute ('state' or 'image'), 'state' for plain callables."""
    return getattr(policy, "observation", "state")

EVAL_SEED_START = 100_000


@dataclass(frozen=True)
class PushTEvalConfig(ExperimentConfig):
    """Evaluation protocol (Diffusion Policy's by default: 50 episodes, 300 steps, n_obs 2, n_action 8)."""

    n_episodes: int = 50
    max_steps: int = 300
    obs_horizon: int = 2
    action_horizon: int = 8
    seed_start: int = EVAL_SEED_START
    n_workers: int = 2
    seed_convention: str = "dp"  # 'dp' (Diffusion Policy's legacy reset) or 'gym' (gym-pusht's reset(seed))
    batch_size: int = 1  # episodes stepped in lockstep per worker (1: one by one)
    env: str = "project"  # 'project' (pusht.env.PushTEnv) or 'gym-pusht' (the reference package's own, gym_env)
    SIZES: ClassVar[dict] = {
        "ci": dict(n_episodes=2, max_steps=40),
        "book": {},
        "paper": {},
    }

    def seeds(self) -> list[int]:
        return [self.seed_start + i for i in range(self.n_episodes)]

    def to_json(self) -> str:
        d = self.to_dict()
        if d["env"] == "project":  # recorded configs predate the field: written only when set
            del d["env"]
        return json.dumps(d, sort_keys=True, default=str)


def _validate(cfg: PushTEvalConfig) -> None:
    checks = [("n_episodes", cfg.n_episodes, 1, 100_000), ("max_steps", cfg.max_steps, 1, 100_000),
              ("obs_horizon", cfg.obs_horizon, 1, 1000), ("action_horizon", cfg.action_horizon, 1, 1000),
              ("n_workers", cfg.n_workers, 1, 64), ("batch_size", cfg.batch_size, 1, 100_000)]
    for name, v, lo, hi in checks:
        check_int(name, v, lo, hi)
    if cfg.seed_convention not in SEED_CONVENTIONS:
        raise ValueError(f"seed_convention={cfg.seed_convention!r}; expected one of {SEED_CONVENTIONS}")
    if cfg.env not in ENVIRONMENTS:
        raise ValueError(f"env={cfg.env!r}; expected one of {ENVIRONMENTS}")


def _reset_policy(policy, seed: int) -> None:
    reset = getattr(policy, "reset", None)
    if reset is None:
        return
    try:
        params = inspect.signature(reset).parameters
    except (TypeError, ValueError):
        params = {}
    if "seed" in params:
        reset(seed=seed)
    else:
        reset()


def run_episode(policy, seed: int | None = None, state=None, max_steps: int = 300, obs_horizon: int = 2,
                action_horizon: int = 8, record_states: bool = False, seed_convention: str = "dp",
                env: str = "project") -> dict[str, Any]:
    """One episode of `policy` from the start state of `seed` (`seed_convention`) or from `state` (exact pose), in
    the environment `env` ('project' or 'gym-pusht'), observed as the policy reads (state, or frames)."""
    env = make_env(env, _observation(policy))
    if state is not None:
        obs, _ = env.reset(options={"reset_to_state": state, "exact": True})
    else:
        obs, _ = env.reset(seed=seed, options={"seed_convention": seed_convention})
    _reset_policy(policy, -1 if seed is None else int(seed))
    history = [obs] * obs_horizon
    rewards, coverage, states, actions, diags = [], [], [env.state()], [], []
    success_step = -1
    t = 0
    while t < max_steps and success_step < 0:
        out = policy(stack_history(history[-obs_horizon:]))
        if isinstance(out, tuple):
            chunk, info = out
            diags.append({k: np.asarray(v).tolist() for k, v in (info or {}).items()})
        else:
            chunk = out
        chunk = np.asarray(chunk, dtype=float).reshape(-1, 2)
        if len(chunk) == 0:
            raise ValueError("policy returned an empty action chunk; expected shape (k, 2) with k >= 1")
        for a in chunk[:action_horizon]:
            obs, r, term, _, info = env.step(a)
            t += 1
            history.append(obs)
            rewards.append(r)
            coverage.append(info["coverage"])
            actions.append(a)
            if record_states:
                states.append(env.state())
            if term:
                success_step = t
                break
            if t >= max_steps:
                break
        history = history[-obs_horizon:]
    res = dict(seed=-1 if seed is None else int(seed), rewards=np.array(rewards), coverage=np.array(coverage),
               max_reward=float(np.max(rewards)), success=success_step > 0, success_step=success_step,
               length=t, diagnostics=diags)
    if record_states:
        res["states"] = np.array(states)
        res["actions"] = np.array(actions)
    return res


# ------------------------------------------------------------------------------------------ parallel
_WORKER_POLICY = None


_WORKER_ERROR: BaseException | None = None


def _worker_init(factory) -> None:
    global _WORKER_POLICY, _WORKER_ERROR
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    _one_torch_thread()
    try:
        _WORKER_POLICY = factory()
    except Exception as e:  # noqa: BLE001 - raised by the first job: a failing initializer restarts forever
        _WORKER_ERROR = e
    _one_torch_thread()  # the factory may have imported torch itself


def _one_torch_thread() -> None:
    """Torch policies: one thread per worker, or the workers fight over the cores (torch is not imported here)."""
    torch = sys.modules.get("torch")
    if torch is not None:
        torch.set_num_threads(1)


def _worker_episode(args):
    if _WORKER_ERROR is not None:
        raise _WORKER_ERROR
    seed, kwargs = args
    return run_episode(_WORKER_POLICY, seed=seed, **kwargs)


def _worker_batch(args):
    if _WORKER_ERROR is not None:
        raise _WORKER_ERROR
    seeds, kwargs = args
    return run_episodes(_WORKER_POLICY, seeds, **kwargs)


def batchable(policy) -> bool:
    """Can `policy` run a lockstep batch (its ``reset`` takes a list of seeds and it has ``select``)?"""
    return callable(getattr(policy, "reset", None)) and callable(getattr(policy, "select", None))


def run_episodes(policy, seeds: Sequence[int], max_steps: int = 300, obs_horizon: int = 2, action_horizon: int = 8,
                 record_states: bool = False, seed_convention: str = "dp",
                 env: str = "project") -> list[dict[str, Any]]:
    """Episodes of `seeds` stepped in lockstep: one policy call per chunk for every running episode.

    Returns one dict per seed, as `run_episode` does. `policy` must be `batchable`.
    """
    seeds = [int(s) for s in seeds]
    n = len(seeds)
    envs = [make_env(env, _observation(policy)) for _ in seeds]
    obs0 = [e.reset(seed=s, options={"seed_convention": seed_convention})[0] for e, s in zip(envs, seeds)]
    policy.reset(seed=seeds)
    hist = [[o] * obs_horizon for o in obs0]
    rec = [dict(rewards=[], coverage=[], states=[e.state()], actions=[], diags=[], success_step=-1, t=0)
           for e in envs]
    running = list(range(n))
    while running:
        out = policy(stack_history([stack_history(hist[i][-obs_horizon:]) for i in running]))
        chunks, info = out if isinstance(out, tuple) else (out, None)
        chunks = np.asarray(chunks, dtype=float).reshape(len(running), -1, 2)
        if chunks.shape[1] == 0:
            raise ValueError("policy returned an empty action chunk; expected shape (B, k, 2) with k >= 1")
        for j, i in enumerate(running):
            r = rec[i]
            if info is not None:
                r["diags"].append({k: np.asarray(v)[j].tolist() for k, v in info.items()})
            for a in chunks[j, :action_horizon]:
                obs, rew, term, _, inf = envs[i].step(a)
                r["t"] += 1
                hist[i].append(obs)
                r["rewards"].append(rew)
                r["coverage"].append(inf["coverage"])
                r["actions"].append(a)
                if record_states:
                    r["states"].append(envs[i].state())
                if term:
                    r["success_step"] = r["t"]
                    break
                if r["t"] >= max_steps:
                    break
            hist[i] = hist[i][-obs_horizon:]
        keep = [j for j, i in enumerate(running) if rec[i]["t"] < max_steps and rec[i]["success_step"] < 0]
        policy.select(keep)
        running = [running[j] for j in keep]
    results = []
    for s, r in zip(seeds, rec):
        res = dict(seed=s, rewards=np.array(r["rewards"]), coverage=np.array(r["coverage"]),
                   max_reward=float(np.max(r["rewards"])), success=r["success_step"] > 0,
                   success_step=r["success_step"], length=r["t"], diagnostics=r["diags"])
        if record_states:
            res["states"] = np.array(r["states"])
            res["actions"] = np.array(r["actions"])
        results.append(res)
    return results


def _check_seeds(seeds) -> None:
    if len(seeds) == 0:
        raise UserError("no seeds to evaluate", "seeds", list(seeds), "at least one seed")
    for s in (min(seeds), max(seeds)):  # the start-state samplers take seeds in [0, 2^32 - 1]
        check_int("seed", s, 0, 2**32 - 1)


def _check_factory(policy_factory) -> None:
    """Build the policy once in this process before a pool starts, so that a bad policy file fails here in one
    line instead of in every worker; the global random states are left as they were."""
    torch = sys.modules.get("torch")
    np_state = np.random.get_state()
    torch_state = torch.random.get_rng_state() if torch is not None else None
    try:
        policy_factory()
    finally:
        np.random.set_state(np_state)
        if torch_state is not None:
            torch.random.set_rng_state(torch_state)


@contextlib.contextmanager
def _one_thread_here():
    """One torch thread in this process for the duration (restored after), as every pool worker has."""
    torch = sys.modules.get("torch")
    threads = torch.get_num_threads() if torch is not None else None
    _one_torch_thread()
    try:
        yield
    finally:
        if threads is not None:
            torch.set_num_threads(threads)


def evaluate(policy_factory: Callable[[], Any], cfg: PushTEvalConfig | None = None, seeds: Sequence[int] | None = None,
             record_states: bool = False, desc: str = "evaluate") -> dict[str, Any]:
    """Score the policy built by `policy_factory()` (picklable, zero arguments) over `cfg`'s seeded episodes.

    Episodes run on `cfg.n_workers` processes (each builds its own policy once). Returns a dict of plain data and
    arrays (fit for `experiments.cached`): ``mean_score``, ``success_rate``, ``max_reward`` (N,), ``success`` (N,),
    ``success_step`` (N,; -1 if never), ``length`` (N,), ``success_curve`` (max_steps,), ``rewards`` (N, max_steps;
    NaN after the episode ended), ``seeds``, ``wall_s``, ``episodes_per_minute``, ``diagnostics`` (per episode, per
    policy call) and, with `record_states`, ``states``/``actions`` lists.
    """
    cfg = cfg or PushTEvalConfig.for_profile()
    _validate(cfg)
    if not callable(policy_factory):
        raise TypeError("policy_factory must be a zero-argument callable returning a policy")
    seeds = list(cfg.seeds() if seeds is None else seeds)
    _check_seeds(seeds)
    kwargs = dict(max_steps=cfg.max_steps, obs_horizon=cfg.obs_horizon, action_horizon=cfg.action_horizon,
                  record_states=record_states, seed_convention=cfg.seed_convention, env=cfg.env)
    t0 = time.perf_counter()
    jobs = [(s, kwargs) for s in seeds]
    n_workers = min(cfg.n_workers, len(seeds))
    if cfg.batch_size > 1:
        return _evaluate_batched(policy_factory, cfg, seeds, kwargs, n_workers, record_states, desc, t0)
    if n_workers <= 1:
        policy = policy_factory()
        with _one_thread_here():  # as in a worker: the score must not depend on the worker count
            results = [run_episode(policy, seed=s, **kwargs) for s in progress(seeds, desc=desc)]
    else:
        _check_factory(policy_factory)
        ctx = mp.get_context("fork") if "fork" in mp.get_all_start_methods() else mp.get_context()
        with ctx.Pool(n_workers, initializer=_worker_init, initargs=(policy_factory,)) as pool:
            results = list(progress(pool.imap(_worker_episode, jobs), total=len(jobs), desc=desc))
    wall = time.perf_counter() - t0
    return summarize(results, cfg.max_steps, wall_s=wall, n_workers=n_workers, record_states=record_states)


def _evaluate_batched(policy_factory, cfg, seeds, kwargs, n_workers, record_states, desc, t0) -> dict[str, Any]:
    """`evaluate` with lockstep batches of at most `cfg.batch_size` episodes, split over `n_workers` processes."""
    per = -(-len(seeds) // n_workers)  # each worker one share of the seeds, in batches of at most batch_size
    groups = [seeds[i:i + min(per, cfg.batch_size)] for i in range(0, len(seeds), min(per, cfg.batch_size))]
    if n_workers <= 1:
        _one_torch_thread()
        policy = policy_factory()
        if not batchable(policy):
            raise TypeError(f"batch_size={cfg.batch_size} needs a policy whose reset takes a list of seeds "
                            f"(got {type(policy).__name__}); use batch_size=1")
        results = [r for g in progress(groups, desc=desc) for r in run_episodes(policy, g, **kwargs)]
    else:
        _check_factory(policy_factory)
        ctx = mp.get_context("fork") if "fork" in mp.get_all_start_methods() else mp.get_context()
        with ctx.Pool(n_workers, initializer=_worker_init, initargs=(policy_factory,)) as pool:
            results = [r for rs in progress(pool.imap(_worker_batch, [(g, kwargs) for g in groups]),
                                            total=len(groups), desc=desc) for r in rs]
    wall = time.perf_counter() - t0
    return summarize(results, cfg.max_steps, wall_s=wall, n_workers=n_workers, record_states=record_states)


def summarize(results: list[dict], max_steps: int, wall_s: float = float("nan"), n_workers: int = 1,
              record_states: bool = False) -> dict[str, Any]:
    """Aggregate per-episode results of `run_episode` (see `evaluate`)."""
    n = len(results)
    rewards = np.full((n, max_steps), np.nan)
    for i, r in enumerate(results):
        rewards[i, : len(r["rewards"])] = r["rewards"]
    success_step = np.array([r["success_step"] for r in results])
    steps = np.arange(1, max_steps + 1)
    curve = np.array([(success_step > 0) & (success_step <= t) for t in steps]).mean(axis=1) if n else np.zeros(0)
    out = dict(
        seeds=np.array([r["seed"] for r in results]),
        max_reward=np.array([r["max_reward"] for r in results]),
        success=np.array([r["success"] for r in results]),
        success_step=success_step,
        length=np.array([r["length"] for r in results]),
        rewards=rewards,
        success_curve=curve,
        mean_score=float(np.mean([r["max_reward"] for r in results])),
        success_rate=float(np.mean([r["success"] for r in results])),
        n_episodes=n,
        max_steps=max_steps,
        wall_s=wall_s,
        n_workers=n_workers,
        episodes_per_minute=float(60.0 * n / wall_s) if wall_s and wall_s > 0 else float("nan"),
        diagnostics=[r["diagnostics"] for r in results],
    )
    if record_states:
        out["states"] = [r["states"] for r in results]
        out["actions"] = [r["actions"] for r in results]
    return out
