"""The PushT study: every arm of the paper trained, evaluated and diagnosed, seed by seed (claims P1-P16).

A *unit* is one (arm, seed): train the policy (`train.train_policy`, resumable), roll it out on the evaluation
seeds with each sampler of the config (`evaluate.evaluate`, rollouts recorded), and evaluate the Kolmogorov
residuals along the headline sampler's rollouts (`diagnostics.episode_residuals`). A unit writes, in its folder,

    ckpt.pt, policy.pt        the training checkpoint and the EMA policy
    train.json                config, per-epoch history, wall time, samples/s, FLOPs per sample, matmul peak
    eval_<sampler>.npz/.json  per-episode traces (max reward, success step, rewards, per-call drift) and summary
    diag.npz / diag.json      per-call residuals and per-episode means, AUROC of residual vs failure
    done                      marker (with the source hash of the modules that produced the unit)

The plan and its config are `study_plan`. `run_plan` works through the plan in order; several processes may share
one plan (a unit is claimed by a file lock in its folder, `experiments.jobs`), so ``--jobs 2`` uses both cores.
`study_stats.collect` summarizes the finished units and `study_record.record` writes the recorded result under
``results/pusht/`` (summary, traces, the best seed's weights of the white-MSE and colored-CM arms, provenance,
claim records). Rollouts run
``max_steps`` (400) steps; the score of the paper's protocol is the max reward over the first ``score_steps``
(300): the first 300 steps of a 400-step rollout are the 300-step rollout, so one run gives both (P11).

On GPUs (`placement`): ``per-device`` gives every GPU its own worker (one unit per device at a time, claimed from the
shared plan as above); ``across`` trains one unit at a time data parallel over all of them (``torchrun``, NCCL;
`experiments.distributed`), rank 0 then evaluating it. Without a GPU both fall back to the CPU: ``--jobs`` workers,
or one unit across ``--jobs`` gloo processes. Rollouts and residuals always run on the CPU.
"""
from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable

import numpy as np

from ..experiments import distributed
from ..experiments.artifacts import atomic_write_text, cached, read_json_file, source_hash
from ..experiments.flops import count_flops, matmul_peak_gflops
from ..experiments.jobs import is_claimed, run_claimed
from . import diagnostics
from .arms import MIXED_ALPHAS
from .evaluate import PushTEvalConfig, evaluate
from .observations import FrameHistory
from .policy import DiffusionPolicy, policy_factory
from .study_plan import (
    EXPERIMENT,
    FULL_PLAN,
    PAPER_PLAN,
    PushTStudyConfig,
    parse_sampler,
    parse_unit,
    study_root,
    unit_name,
)
from .train import load_demonstrations, train_policy

if TYPE_CHECKING:
    from .policy import DiffusionPolicy

# torch and the training / evaluation modules are imported inside the functions that run a unit: the plan, the
# status command and the readers of the recorded study load without them.
__all__ = ["EXPERIMENT", "FULL_PLAN", "MIXED_ALPHAS", "PAPER_PLAN", "PLACEMENTS", "PushTStudyConfig", "Worker",
           "episode_metrics", "load_unit", "matmul_peak_gflops", "parse_sampler", "parse_unit", "placement",
           "plan_status", "run_plan", "run_plan_across", "run_unit", "run_unit_cached", "study_root",
           "training_flops_per_sample", "unit_command", "unit_name", "unit_source_hash"]


# ------------------------------------------------------------------------------------------- machine
def training_flops_per_sample(policy: DiffusionPolicy, batch: int = 16) -> float:
    """FLOPs of one training sample of `policy`, forward and backward (matmuls and convolutions, `count_flops`)."""
    import torch


    spec, model = policy.spec, policy.model
    x = torch.randn(batch, spec.pred_horizon, 2)
    t = torch.randint(0, spec.num_train_timesteps, (batch,))
    c = (FrameHistory(torch.randint(0, 256, (batch, spec.obs_horizon, 3, spec.crop_size, spec.crop_size),
                                    dtype=torch.uint8), torch.randn(batch, spec.obs_horizon, 2))
         if policy.image else torch.randn(batch, spec.obs_horizon, 5))
    flops = count_flops(lambda: ((policy.noise_from_output(model(x, t, *policy.condition(c))) - x) ** 2).mean()
                        .backward())
    model.zero_grad(set_to_none=True)
    return flops / batch


# ---------------------------------------------------------------------------------------------- unit
def _jdump(path: Path, obj: Any) -> None:
    atomic_write_text(path, json.dumps(obj, indent=1,
                                       default=lambda o: o.tolist() if hasattr(o, "tolist") else float(o)))


def _pad(rows: list, fill=np.nan) -> np.ndarray:
    n = max((len(r) for r in rows), default=0)
    out = np.full((len(rows), n), fill, dtype=float)
    for i, r in enumerate(rows):
        out[i, :len(r)] = r
    return out


def episode_metrics(ev: dict, score_steps: int) -> dict:
    """Scores of a recorded evaluation at the protocol length `score_steps` and at the full rollout length."""
    rewards = np.asarray(ev["rewards"], float)  # (N, max_steps), NaN after the episode ended
    success_step = np.asarray(ev["success_step"])
    max_r = np.nanmax(rewards[:, :score_steps], axis=1)
    succ = (success_step > 0) & (success_step <= score_steps)
    return dict(score=float(max_r.mean()), success_rate=float(succ.mean()), max_reward=max_r, success=succ,
                score_long=float(np.nanmax(rewards, axis=1).mean()), success_rate_long=float((success_step > 0).mean()))


def _train_stage(cfg: PushTStudyConfig, arm: str, seed: int, work: Path, data, log, max_wall_s,
                 device=None) -> dict | None:
    import torch

    ctx = distributed.setup(device)
    tcfg = cfg.train_config(arm, seed)
    path = work / "train.json"
    if path.exists():
        return json.loads(path.read_text())
    peak = matmul_peak_gflops()
    r = train_policy(tcfg, work, data=data, show_progress=log is print, log=log, max_wall_s=max_wall_s,
                     device=ctx.device)
    if r.step < tcfg.steps:
        return None  # out of time this sitting; the checkpoint is kept
    if not ctx.is_main:
        return {}  # rank 0 records the unit
    flops = training_flops_per_sample(r.policy)
    out = dict(arm=arm, seed=seed, config=json.loads(tcfg.to_json()), history=r.history, wall_s=r.wall_s,
               samples_per_s=r.samples_per_s, samples=tcfg.steps * tcfg.batch_size, flops_per_sample=flops,
               train_tflop=flops * tcfg.steps * tcfg.batch_size / 1e12, matmul_peak_gflops=peak,
               fraction_of_peak=flops * tcfg.steps * tcfg.batch_size / max(r.wall_s, 1e-9) / (peak * 1e9),
               torch_threads=torch.get_num_threads(), host=socket.gethostname(), load_avg=os.getloadavg())
    if ctx.distributed or ctx.device.type != "cpu":  # matmul_peak_gflops is the CPU's: fraction_of_peak is not
        out.update(device=str(ctx.device), world_size=ctx.world_size, backend=ctx.backend)
    _jdump(path, out)
    return out


def _eval_stage(cfg: PushTStudyConfig, work: Path, sampler: str) -> dict:
    js, npz = work / f"eval_{sampler}.json", work / f"eval_{sampler}.npz"
    if js.exists() and npz.exists():
        return json.loads(js.read_text())
    sp = parse_sampler(sampler)
    factory = policy_factory(work / "policy.pt", sp["sampler"], sp["num_inference_steps"], sp["ddim_eta"],
                             return_info=True)
    ecfg = PushTEvalConfig(n_episodes=cfg.n_episodes, max_steps=cfg.max_steps, n_workers=1,
                           batch_size=cfg.eval_batch_size)
    ev = evaluate(factory, ecfg, record_states=True, desc=f"eval {work.name} {sampler}")
    m = episode_metrics(ev, cfg.score_steps)
    drift = _pad([[d.get("drift_mean", np.nan) for d in calls] for calls in ev["diagnostics"]])
    lengths = np.asarray(ev["length"])
    states = [np.asarray(s) for s in ev["states"]]
    actions = [np.asarray(a) for a in ev["actions"]]
    np.savez_compressed(npz, seeds=ev["seeds"], rewards=ev["rewards"].astype(np.float32),
                        success_step=ev["success_step"], length=lengths, drift=drift,
                        states=_stack_ragged(states), actions=_stack_ragged(actions))
    summary = dict(sampler=sampler, **{k: m[k] for k in ("score", "success_rate", "score_long", "success_rate_long")},
                   max_reward=m["max_reward"], success=m["success"], success_step=ev["success_step"],
                   success_curve=ev["success_curve"], drift_episode=np.nanmean(drift, axis=1),
                   wall_s=ev["wall_s"], n_episodes=ev["n_episodes"], max_steps=cfg.max_steps,
                   score_steps=cfg.score_steps)
    _jdump(js, summary)
    return json.loads(js.read_text())


def _stack_ragged(rows: list[np.ndarray]) -> np.ndarray:
    """(N, T_max, D) with NaN padding."""
    n = max(len(r) for r in rows)
    out = np.full((len(rows), n, rows[0].shape[-1]), np.nan, dtype=np.float32)
    for i, r in enumerate(rows):
        out[i, :len(r)] = r
    return out


def _diag_stage(cfg: PushTStudyConfig, work: Path, sampler: str) -> dict:
    js = work / "diag.json"
    if js.exists():
        return json.loads(js.read_text())
    ev = np.load(work / f"eval_{sampler}.npz")
    policy = DiffusionPolicy.load(work / "policy.pt")
    per_call = {k: [] for k in ("rev", "rev_cm", "fwd")}
    t0 = time.perf_counter()
    episodes = []
    for i in range(len(ev["length"])):
        L = int(ev["length"][i])
        episodes.append(dict(states=ev["states"][i, :L + 1], actions=ev["actions"][i, :L], length=L,
                             seed=int(ev["seeds"][i])))  # the seed: an image policy's frames are replayed
    seeds = [cfg.residual_seed + i for i in range(len(episodes))]
    if cfg.eval_batch_size > 1:  # lockstep: the episodes' chunks share network calls (same draws per episode)
        results = diagnostics.episodes_residuals(policy, episodes, seeds, cfg.residual_steps, cfg.residual_probes)
    else:  # one episode per call, as the recorded study ran
        results = [diagnostics.episode_residuals(policy, e, cfg.residual_steps, cfg.residual_probes, seed=s)
                   for e, s in zip(episodes, seeds)]
    for r in results:
        for k in per_call:
            per_call[k].append(r[k].mean(axis=1))  # mean over the diffusion steps, per call
    wall = time.perf_counter() - t0
    arrays = {k: _pad(v) for k, v in per_call.items()}
    np.savez_compressed(work / "diag.npz", **arrays)
    summ = json.loads((work / f"eval_{sampler}.json").read_text())
    fail = ~np.asarray(summ["success"], bool)
    out = dict(sampler=sampler, steps=list(cfg.residual_steps), probes=cfg.residual_probes, wall_s=wall)
    drift_ep = np.asarray(summ["drift_episode"], float)
    for k, a in list(arrays.items()) + [("drift", None)]:
        ep = np.nanmean(a, axis=1) if a is not None else drift_ep
        out[f"{k}_episode"] = ep
        out[f"{k}_mean"] = float(np.nanmean(ep))
        out[f"{k}_auroc_failure"] = diagnostics.auroc(ep, fail)
    _jdump(js, out)
    return json.loads(js.read_text())


def run_unit(cfg: PushTStudyConfig, arm: str, seed: int, work: str | Path, data: dict | None = None,
             log: Callable[[str], None] | None = None, max_wall_s: float | None = None,
             device: str | None = None) -> dict | None:
    """Train, evaluate and diagnose one (arm, seed) in `work`; every stage resumes or is skipped when done.

    Returns the unit's summary (`load_unit`), or None if training stopped at `max_wall_s` (call again). `device`
    trains there (`train.train_policy`); in a process group (torchrun) the training is data parallel and rank 0
    alone evaluates and diagnoses (the other ranks return None after training).
    """
    work = Path(work)
    work.mkdir(parents=True, exist_ok=True)
    done = work / "done"
    if done.exists():
        return load_unit(work)
    if _train_stage(cfg, arm, seed, work, data, log, max_wall_s, device) is None:
        return None
    if not distributed.current().is_main:
        return None
    for s in cfg.samplers:
        _eval_stage(cfg, work, s)
    _diag_stage(cfg, work, cfg.samplers[0])
    _jdump(done, dict(source_hash=unit_source_hash(), finished=time.strftime("%Y-%m-%dT%H:%M:%S"),
                      host=socket.gethostname()))
    return load_unit(work)


def unit_source_hash() -> str:
    """Fingerprint of the code a unit runs (the import closure of this module and the data it names)."""
    return source_hash(run_unit)


def load_unit(work: str | Path) -> dict:
    """A finished unit's train.json, eval_*.json and diag.json in one dict (keys 'train', 'eval', 'diag', 'done')."""
    work = Path(work)
    def read(p: Path):  # a unit folder may be shared between machines: a broken file is named, not a traceback
        return read_json_file(p, "a study unit's results, written by pusht-study")

    out = {"name": work.name, "dir": str(work), "train": read(work / "train.json"),
           "eval": {p.stem[len("eval_"):]: read(p) for p in sorted(work.glob("eval_*.json"))},
           "diag": read(work / "diag.json") if (work / "diag.json").exists() else None,
           "done": read(work / "done") if (work / "done").exists() else None}
    return out


def run_unit_cached(cfg: PushTStudyConfig, arm: str, seed: int, show_progress: bool = True) -> dict:
    """`run_unit` through the artifact cache (for the book's live run): key = config, arm, seed, source. One
    process only (under torchrun: `run_unit`)."""
    if distributed.current().distributed:  # the cache's lock would hold the other ranks outside the collectives
        raise RuntimeError("run_unit_cached runs in one process; under torchrun call run_unit")

    def compute(work: Path) -> dict:
        run_unit(cfg, arm, seed, work, log=print if show_progress else None)
        return {"unit_dir": str(work), "name": unit_name(arm, seed)}

    res = cached(f"pusht_study_live/{unit_name(arm, seed)}", {"config": json.loads(cfg.to_json()), "arm": arm,
                 "seed": seed}, compute)
    return {**load_unit(res["_dir"]), "name": unit_name(arm, seed)}  # the unit's name, not the cache folder's


# -------------------------------------------------------------------------------------------- plan
def run_plan(cfg: PushTStudyConfig, root: str | Path, log: Callable[[str], None] = print,
             max_wall_s: float | None = None, device: str | None = None) -> int:
    """Work through `cfg.plan` in order, skipping finished units and units another process holds
    (`experiments.jobs.run_claimed`).

    Returns the number of units this call finished. `max_wall_s` bounds the whole call (training checkpoints).
    `device`: where the units train (None: the CPU).
    """
    data = load_demonstrations(cfg.train_config(*parse_unit(cfg.plan[0])).dataset)

    def run(u: str, work: Path, left: float | None) -> bool:
        log(f"[{time.strftime('%H:%M:%S')}] unit {u}: start (pid {os.getpid()})")
        r = run_unit(cfg, *parse_unit(u), work, data=data, log=log, max_wall_s=left, device=device)
        if r is None:
            log(f"unit {u}: out of time, checkpoint kept")
            return False
        ev = r["eval"][cfg.samplers[0]]
        log(f"[{time.strftime('%H:%M:%S')}] unit {u}: done, score {ev['score']:.3f}, success "
            f"{ev['success_rate']:.2f}, train {r['train']['wall_s']:.0f} s")
        return True

    return run_claimed(cfg.plan, lambda u: Path(root) / unit_name(*parse_unit(u)), _unit_done, run, max_wall_s)


def _unit_done(work: Path) -> bool:
    return (work / "done").exists()


# ------------------------------------------------------------------------------------------ devices
PLACEMENTS = ("per-device", "across")


@dataclass(frozen=True)
class Worker:
    """One worker of a study run: the device its units train on, the number of processes that train each unit
    (data parallel, > 1 only for ``across``) and the environment it runs with (``CUDA_VISIBLE_DEVICES``). CPU
    workers train on one thread per process."""

    device: str = "cpu"
    nproc: int = 1
    env: dict = field(default_factory=dict)


def placement(mode: str, n_gpus: int, jobs: int = 1) -> list[Worker]:
    """The workers of a study run on a machine with `n_gpus` GPUs.

    ``per-device``: one worker per GPU, each seeing only its GPU (``CUDA_VISIBLE_DEVICES``) and training one unit at
    a time on it, the units claimed from the shared plan; with no GPU, `jobs` CPU workers of one thread each (the
    CPU study). ``across``: one worker that trains each unit data parallel over all `n_gpus` GPUs (one process per
    GPU, NCCL); with no GPU, over `jobs` CPU processes of one thread each (gloo), or in this process for ``jobs=1``.
    """
    if mode not in PLACEMENTS:
        raise ValueError(f"placement={mode!r}; expected one of {PLACEMENTS}")
    n_gpus, jobs = int(n_gpus), int(jobs)
    if n_gpus < 0 or jobs < 1:
        raise ValueError(f"need n_gpus >= 0 and jobs >= 1, got {n_gpus}, {jobs}")
    if mode == "per-device":
        if n_gpus:
            return [Worker("cuda:0", 1, {"CUDA_VISIBLE_DEVICES": str(i)}) for i in range(n_gpus)]
        return [Worker("cpu", 1, {}) for _ in range(jobs)]
    if n_gpus:
        return [Worker("cuda", n_gpus, {"CUDA_VISIBLE_DEVICES": ",".join(str(i) for i in range(n_gpus))})]
    return [Worker("cpu", jobs, {})]


def unit_command(profile: str, root: str | Path, unit: str, worker: Worker,
                 max_minutes: float | None = None, obs: str = "state") -> list[str]:
    """The command that trains, evaluates and diagnoses one unit with `worker`: ``torchrun --standalone
    --nproc-per-node <nproc> -m bkediff_minimal pusht-study --unit <unit> ...`` (plain python for one process)."""
    launcher = ([sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", str(worker.nproc)]
                if worker.nproc > 1 else [sys.executable])
    cmd = launcher + ["-m", "bkediff_minimal", "pusht-study", "--profile", profile, "--root", str(root), "--unit",
                      str(unit), "--device", worker.device, "--no-record", "--obs", obs]
    if max_minutes is not None:
        cmd += ["--max-minutes", f"{max_minutes:.6g}"]
    return cmd


def run_plan_across(cfg: PushTStudyConfig, root: str | Path, profile: str, worker: Worker,
                    log: Callable[[str], None] = print, max_wall_s: float | None = None) -> int:
    """`run_plan` with each unit trained data parallel over `worker.nproc` processes (`unit_command`), one unit at a
    time; this process holds the unit's claim while its job runs. Returns the number of units finished."""

    def run(u: str, work: Path, left: float | None) -> bool:
        cmd = unit_command(profile, root, u, worker, None if left is None else left / 60, obs=cfg.obs)
        log(f"[{time.strftime('%H:%M:%S')}] unit {u}: start on {worker.nproc} x {worker.device}")
        rc = subprocess.run(cmd, env={**os.environ, **worker.env}).returncode
        if rc != 0:
            raise RuntimeError(f"unit {u}: {' '.join(cmd)} exited with {rc}")
        if not _unit_done(work):
            log(f"unit {u}: out of time, checkpoint kept")
            return False
        log(f"[{time.strftime('%H:%M:%S')}] unit {u}: done")
        return True

    return run_claimed(cfg.plan, lambda u: Path(root) / unit_name(*parse_unit(u)), _unit_done, run, max_wall_s)


def plan_status(cfg: PushTStudyConfig, root: str | Path) -> list[dict]:
    """Per unit of the plan: 'done', 'running' (locked), 'started' (checkpoint) or 'todo', with the step reached."""
    import torch

    root = Path(root)
    rows = []
    for u in cfg.plan:
        arm, seed = parse_unit(u)
        w = root / unit_name(arm, seed)
        state = ("done" if (w / "done").exists() else "running" if is_claimed(w)
                 else "started" if (w / "ckpt.pt").exists() else "todo")
        step = None
        if (w / "ckpt.pt").exists() and state != "done":
            try:
                step = int(torch.load(w / "ckpt.pt", weights_only=True, map_location="cpu").get("step", -1))
            except Exception:
                step = None
        rows.append(dict(unit=u, state=state, step=step))
    return rows
