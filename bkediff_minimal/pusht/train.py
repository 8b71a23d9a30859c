"""Training a PushT diffusion policy (from the state or from images), one arm of the paper at a time.

The arm (`pusht.arms`: noise law, loss, alpha, parameterization) and the sizes come from the run's
`PolicyTrainConfig` (`pusht.train_config`); the reverse sampler always draws the arm's forward noise (substitution
III). With white noise the CM loss equals the MSE; with the ``-xi`` parameterization it is the MSE on xi.

Recipe (Diffusion Policy's state notebook / low-dim workspace, Chi et al. 2023): epsilon prediction, uniform step
t in [0, 100), AdamW (betas 0.95, 0.999, weight decay 1e-6; lr 1e-3 here, DP's 1e-4 in ``paper``), cosine
learning-rate schedule with linear warm-up (diffusers' ``get_scheduler('cosine')``), and an EMA of the weights
with DP's power-law decay ``decay_k = min(1 - (1 + k)^-ema_power, ema_max)`` (k = number of previous EMA updates;
ema_power 0.75, ema_max 0.9999), which is what is saved and evaluated.

Bookkeeping: the run's folder holds a checkpoint (`experiments.Checkpointer`: weights, EMA, optimizer, schedule,
random-generator state, history) written every `checkpoint_every` steps, so an interrupted run resumes exactly
(the batch order of epoch e is a fixed permutation seeded by (seed, e)); a checkpoint of another config raises.
History, per epoch: the mean training loss (the arm's loss), and on held-out demonstration episodes with fixed
steps and a fixed noise draw xi (eta = L xi): the arm's loss and the plain MSE of the predicted noise, for the
raw and the EMA weights. The MSE on the same draw is the cross-arm comparison (claims P8, P9): the arms' own
losses are on different scales.

The denoising step and the learning-rate schedule it shares with the other loops are `bkediff_minimal.training`,
the policy and its data `pusht.policy`, `pusht.spec`, `pusht.window_dataset`.
"""
from __future__ import annotations

import copy
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch

from ..diffusion import q_sample
from ..errors import DivergedError, InputFileError, check_int, check_number
from ..experiments import distributed
from ..experiments.artifacts import Checkpointer, cached
from ..experiments.progress import progress
from ..kernels import matern_gram, time_grid
from ..losses import loss_by_name, mse_loss
from ..training import adamw, cosine_lr, draw_steps_and_noise, ema_decay, ema_update, optimizer_step  # noqa: F401
from .arms import BASELINE, STANDARD_ARMS, parse_arm  # noqa: F401 (STANDARD_ARMS: re-exported)
from .dataset import contents_problem, fingerprint as dataset_fingerprint, load
from .frames import demonstration_frames
from .observations import WindowFrames
from .policy import DiffusionPolicy
from .replay_buffer import is_replay_zarr, read_replay_zarr
from .train_config import SPEC_FIELDS, SPEC_FIELDS_SINCE_RECORDS, PolicyTrainConfig  # noqa: F401 (re-exported)
from .window_dataset import PushTWindowDataset


# ---------------------------------------------------------------------------------------------- pieces
def split_episodes(n_episodes: int, n_val: int, n_train: int = 0, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A fixed random split of episode indices: (train, val); n_train = 0 takes all the rest."""
    if not 1 <= n_val < n_episodes:
        raise ValueError(f"n_val_episodes must lie in [1, {n_episodes - 1}] for {n_episodes} episodes, got {n_val}")
    perm = np.random.default_rng(seed).permutation(n_episodes)
    val, rest = np.sort(perm[:n_val]), perm[n_val:]
    if n_train:
        if n_train > len(rest):
            raise ValueError(f"n_demos={n_train} exceeds the {len(rest)} episodes left after holding out {n_val}")
        rest = rest[:n_train]
    return np.sort(rest), val


def load_demonstrations(path: str | Path | None = None) -> dict:
    """The demonstration buffer (states, actions, episode_ends, ...): an ``.npz`` via `pusht.dataset.load` ('' =
    the shipped one), or Diffusion Policy's zarr replay buffer with its frames (`replay_buffer.read_replay_zarr`)."""
    if path and is_replay_zarr(path):
        data = read_replay_zarr(path)
        bad = contents_problem(data)
        if bad:
            raise InputFileError(f"not a usable replay buffer: {bad}", "dataset", str(path), "finite states and "
                                 "actions of increasing episodes")
        return data
    return load(Path(path) if path else None)


@dataclass
class TrainResult:
    policy: DiffusionPolicy  # with the EMA weights
    history: dict  # lists per epoch (see `train_policy`)
    policy_path: Path
    wall_s: float
    samples_per_s: float
    step: int = 0  # optimizer steps done (== config.steps when complete)


def _epoch_perm(seed: int, epoch: int, n: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(int(seed) * 1_000_003 + int(epoch))
    return torch.randperm(n, generator=g)


@torch.no_grad()
def _validate(model, policy, val, loss_fn) -> tuple[float, float]:
    obs, x0, t, eta = val
    out_loss, out_mse, n = 0.0, 0.0, 0
    for i in range(0, len(x0), 512):
        sl = slice(i, i + 512)
        xt, _ = q_sample(x0[sl], t[sl], policy.noise, policy.schedule, eta=eta[sl])
        eh = policy.noise_from_output(model(xt, t[sl], *policy.condition(obs[sl])))
        out_loss += float(loss_fn(eh, eta[sl])) * len(eh)
        out_mse += float(mse_loss(eh, eta[sl])) * len(eh)
        n += len(eh)
    return out_loss / n, out_mse / n


def observations(policy: DiffusionPolicy, ds: PushTWindowDataset, frames=None):
    """The windows' observations in the network's units, indexable by window: for a state policy the normalized
    histories (n, obs_horizon, 5); for an image policy a `WindowFrames` over `frames` (the buffer's frames)."""
    if not policy.image:
        return policy.obs_normalizer.normalize(ds.obs)
    if frames is None:
        raise ValueError("an image policy trains on frames: pass the buffer's frames (frames.demonstration_frames)")
    return WindowFrames(frames, ds.obs_rows, policy.obs_normalizer.normalize(ds.obs[..., :2]), policy.spec.crop_size)


def validation_draw(cfg: PolicyTrainConfig, policy: DiffusionPolicy, val_ds: PushTWindowDataset, frames=None):
    """The fixed validation draw (obs, x0, t, eta): the same windows, steps and white xi for every arm (eta = L xi
    for the arm's noise), normalized with `policy`'s normalizers (frames: centre crops)."""
    gv = torch.Generator().manual_seed(10_007 + cfg.split_seed)
    vo = observations(policy, val_ds, frames)
    va = policy.action_normalizer.normalize(val_ds.action)
    pick = torch.randperm(len(val_ds), generator=gv)[: cfg.n_val_windows]
    vt = torch.randint(0, cfg.num_train_timesteps, (len(pick),), generator=gv)
    vxi = torch.randn((len(pick), cfg.pred_horizon, 2), generator=gv)
    return vo[pick], va[pick], vt, policy.noise.color(vxi)


@torch.no_grad()
def per_mode_error(policy: DiffusionPolicy, cfg: PolicyTrainConfig, data: dict | None = None,
                   length_scale: float | None = None) -> dict:
    """Noise-prediction error of `policy` on the fixed validation draw, per eigenmode of the Matérn Gram K.

    The error e = eta_hat - eta (B, t_p, 2) is projected on the eigenvectors u_k of K (the colored noise's
    covariance, l = `length_scale` or the config's; used for white arms too, so every arm is measured in one
    basis), c_k = <u_k, e>. Returned per mode k (largest eigenvalue first): 'lambda' and 'mode_mse' = E c_k^2
    (mean over windows and channels), and 'rel' = mode_mse / var_k, var_k = E <u_k, eta>^2 the target's variance
    in that mode (lambda_k for colored, 1 for white noise): 1 is what predicting zero gives. Also 'mse' (the
    plain MSE = sum_k mode_mse / t_p) and summaries 'rel_top3' / 'rel_rest' (mean of rel over the 3 largest /
    the other modes) and 'mse_top3_share' (fraction of the MSE in the top 3 modes).
    """
    data = load_demonstrations(cfg.dataset) if data is None else data
    ends = np.asarray(data["episode_ends"])
    _, val_eps = split_episodes(len(ends), cfg.n_val_episodes, cfg.n_demos, cfg.split_seed)
    val_ds = PushTWindowDataset(data["states"], data["actions"], ends, val_eps, obs_horizon=cfg.obs_horizon,
                                pred_horizon=cfg.pred_horizon, action_horizon=cfg.action_horizon)
    frames = demonstration_frames(data, val_eps, show_progress=False) if policy.image else None
    obs, x0, t, eta = validation_draw(cfg, policy, val_ds, frames)
    policy.eval()
    errs = []
    for i in range(0, len(x0), 512):
        sl = slice(i, i + 512)
        xt, _ = q_sample(x0[sl], t[sl], policy.noise, policy.schedule, eta=eta[sl])
        errs.append(policy.eps(xt, t[sl], obs[sl]) - eta[sl])
    e = torch.cat(errs).double()
    K = matern_gram(time_grid(cfg.pred_horizon), nu=policy.spec.nu,
                    length_scale=cfg.length_scale if length_scale is None else length_scale, variance=cfg.variance)
    lam, U = np.linalg.eigh(K)
    order = np.argsort(lam)[::-1]
    lam, U = lam[order], torch.as_tensor(U[:, order])
    mode_mse = (torch.einsum("tk,btc->bkc", U, e) ** 2).mean((0, 2)).numpy()
    var = (torch.einsum("tk,btc->bkc", U, eta.double()) ** 2).mean((0, 2)).numpy()
    var_model = lam if policy.spec.noise == "colored" else np.ones_like(lam)  # population variance per mode
    rel = mode_mse / var_model
    return dict(lam=lam.tolist(), mode_mse=mode_mse.tolist(), rel=rel.tolist(), target_var=var.tolist(),
                mse=float(mode_mse.sum() / cfg.pred_horizon), rel_top3=float(rel[:3].mean()),
                rel_rest=float(rel[3:].mean()), mse_top3_share=float(mode_mse[:3].sum() / mode_mse.sum()))


HISTORY_KEYS = ("epoch", "step", "train_loss", "val_loss", "val_mse", "ema_val_loss", "ema_val_mse", "lr", "wall_s")


def train_policy(cfg: PolicyTrainConfig, workdir: str | Path, data: dict | None = None, show_progress: bool = True,
                 log: Callable[[str], None] | None = None, max_steps_this_call: int | None = None,
                 max_wall_s: float | None = None, device: str | torch.device | None = None) -> TrainResult:
    """Train (or resume) one arm in `workdir`; returns the EMA policy, saved as ``workdir/policy.pt``.

    `data` is a demonstration dict (states, actions, episode_ends); default `load_demonstrations(cfg.dataset)`.
    `max_steps_this_call` stops after that many steps, `max_wall_s` after that many seconds of this call (both
    leave a checkpoint; call again to continue: for tests and for long runs done in sittings).
    History (one entry per epoch and one at the end): epoch, step, train_loss (mean of the arm's loss over the
    epoch's batches), val_loss / val_mse (raw weights) and ema_val_loss / ema_val_mse (EMA weights) on the fixed
    held-out draw, lr, wall_s (training time so far).

    Data parallel (`experiments.distributed`): under ``torchrun --nproc_per_node N`` (or in any joined process group)
    each rank trains a `DistributedDataParallel` replica on its shard of every global batch of `batch_size` (which
    N must divide): the same epoch permutation and the same draws of steps and noise for the whole batch on every
    rank, of which a rank keeps rows [r B/N, (r+1) B/N), so N ranks take the steps one process with batch B takes.
    Rank 0 keeps the EMA, validates, checkpoints and logs; a checkpoint resumes on any world size. `device`:
    None is the CPU for one process and the local GPU under NCCL; 'auto', 'cpu', 'cuda', 'cuda:<i>'. The random
    draws are made on the CPU whatever the device, so the data and noise order does not depend on it.
    """
    ctx = distributed.setup(device)
    dev = ctx.device
    if max_steps_this_call is not None:
        check_int("max_steps_this_call", max_steps_this_call, 1)
    if max_wall_s is not None:
        check_number("max_wall_s", max_wall_s, 0.0)
    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    data = load_demonstrations(cfg.dataset) if data is None else data
    arm = cfg.arm_spec
    ends = np.asarray(data["episode_ends"])
    train_eps, val_eps = split_episodes(len(ends), cfg.n_val_episodes, cfg.n_demos, cfg.split_seed)
    kw = dict(obs_horizon=cfg.obs_horizon, pred_horizon=cfg.pred_horizon, action_horizon=cfg.action_horizon)
    train_ds = PushTWindowDataset(data["states"], data["actions"], ends, train_eps, **kw)
    val_ds = PushTWindowDataset(data["states"], data["actions"], ends, val_eps, **kw)

    torch.manual_seed(cfg.seed)  # network initialization
    policy = DiffusionPolicy(cfg.policy_spec())
    policy.fit_normalizers(train_ds.states, train_ds.actions)
    frames = (demonstration_frames(data, np.concatenate([train_eps, val_eps]), show_progress and ctx.is_main)
              if policy.image else None)
    obs_n = observations(policy, train_ds, frames)
    act_n = policy.action_normalizer.normalize(train_ds.action)
    loss_fn = loss_by_name(arm["loss"], policy.noise, arm["alpha"] if arm["loss"] == "mixed" else None)

    val = validation_draw(cfg, policy, val_ds, frames)
    pick = val[0]
    if dev.type != "cpu":
        policy.to(dev)
        act_n = act_n.to(dev)
        obs_n = obs_n if policy.image else obs_n.to(dev)  # frames stay in memory; each batch is moved
        val = tuple(v.to(dev) for v in val)
    # an image policy's random crops: their own generator, so the steps and noise draws are the state arms'
    crop_gen = torch.Generator().manual_seed(cfg.seed + 2) if policy.image else None

    def obs_batch(idx, rows):  # this rank's rows of the global batch idx (an image's crops drawn for all of it)
        return obs_n.batch(idx, crop_gen, keep=rows).to(dev) if policy.image else obs_n[idx[rows]]

    model = policy.model
    ema = copy.deepcopy(model).requires_grad_(False) if ctx.is_main else None  # the EMA lives on rank 0
    opt = adamw(model.parameters(), lr=cfg.lr, betas=(0.95, 0.999), eps=1e-8, weight_decay=cfg.weight_decay)
    sched = cosine_lr(opt, cfg.steps, cfg.warmup_steps)
    gen = torch.Generator().manual_seed(cfg.seed + 1)  # steps and noise of the training batches

    n = len(train_ds)
    B = min(cfg.batch_size, n)
    spe = max(1, n // B)  # steps per epoch (drop the last partial batch)
    rows = distributed.shard(B, ctx.rank, ctx.world_size)  # this rank's rows of every batch (all of them for one)
    history: dict[str, list] = {k: [] for k in HISTORY_KEYS}
    acc = [0.0, 0]  # running sum and count of the current epoch's batch losses
    wall0 = 0.0
    ckpt = Checkpointer(workdir)
    step, state = distributed.load_checkpoint(ckpt, ctx)  # read on rank 0, sent to every rank
    cfg_json = json.loads(cfg.to_json())
    if state is not None:
        if state.get("config") != cfg_json:
            old = state.get("config") or {}
            diff = sorted(k for k in set(old) | set(cfg_json) if old.get(k) != cfg_json.get(k))
            raise ValueError(f"checkpoint {ckpt.path} was written by another config (fields differ: {diff}); "
                             "use another workdir or delete the checkpoint")
        try:  # a checkpoint of the same config but broken inside (a wrong-shape tensor, a missing entry)
            model.load_state_dict(state["model"])
            if ema is not None:
                ema.load_state_dict(state["ema"])
            opt.load_state_dict(state["optimizer"])
            sched.load_state_dict(state["scheduler"])
            gen.set_state(state["generator"])
            if crop_gen is not None:
                crop_gen.set_state(state["crop_generator"])
            history = {k: list(state["history"].get(k, [])) for k in HISTORY_KEYS}
            acc = [float(state["acc"][0]), int(state["acc"][1])]
            wall0 = float(state["wall_s"])
        except (RuntimeError, KeyError, TypeError, ValueError, IndexError) as e:
            first = (str(e).strip().splitlines() or [type(e).__name__])
            detail = next((ln.strip() for ln in first if "size mismatch" in ln or "Missing" in ln), first[0])
            raise ValueError(f"checkpoint {ckpt.path} does not fit this training ({detail[:160]}); use another "
                             "workdir or delete the checkpoint") from None
    net = distributed.wrap(model, ctx)  # DDP for several ranks (averages the gradients); the model for one
    say = distributed.main_only(log, ctx) or (lambda s: None)
    say(f"{cfg.arm}: {n} training windows from {len(train_eps)} episodes, {len(pick)} validation windows from "
        f"{len(val_eps)} episodes; batch {B}"
        + (f" = {ctx.world_size} ranks x {B // ctx.world_size} ({ctx.backend})" if ctx.distributed else "")
        + f", {spe} steps/epoch; " + (f"resuming at step {step}" if step else "start"))
    if ctx.distributed and log is not None:
        log(distributed.rank_seeds_line(ctx, B, {"init seed": cfg.seed, "batch generator seed": cfg.seed + 1,
                                                 "epoch permutation seed": f"{cfg.seed} * 1000003 + epoch"}))

    def save_ckpt(k: int, wall: float) -> None:
        if not ctx.is_main:
            return
        extra = {} if crop_gen is None else {"crop_generator": crop_gen.get_state()}
        ckpt.save(k, model=model, ema=ema, optimizer=opt.state_dict(), scheduler=sched.state_dict(),
                  generator=gen.get_state(), history=history, acc=list(acc), wall_s=wall, config=cfg_json, **extra)

    stop = cfg.steps if max_steps_this_call is None else min(cfg.steps, step + int(max_steps_this_call))
    t_start = time.perf_counter()
    perm, perm_epoch = None, -1
    final_step = step
    show_progress = show_progress and ctx.is_main
    bar = (progress(range(step, stop), desc=f"pusht-train {cfg.arm}", total=cfg.steps, initial=step)
           if show_progress else range(step, stop))
    model.train()
    for k in bar:
        epoch, pos = divmod(k, spe)
        if epoch != perm_epoch:
            perm, perm_epoch = _epoch_perm(cfg.seed, epoch, n), epoch
        idx = perm[pos * B:(pos + 1) * B]  # the global batch; the steps and noise are drawn for all of it
        t, eta = draw_steps_and_noise(len(idx), (len(idx), *act_n.shape[1:]), policy.noise, policy.schedule,
                                      generator=gen, dtype=act_n.dtype)
        obs = obs_batch(idx, rows)
        idx, t, eta = idx[rows], t[rows].to(dev), eta[rows].to(dev)  # this rank's shard (all rows for one rank)
        loss = policy.compute_loss(act_n[idx], obs, t, eta, loss_fn, net=net)
        optimizer_step(loss, opt, sched)
        if ema is not None:
            ema_update(ema, model, ema_decay(k, cfg.ema_power, cfg.ema_max))
        loss_v = float(loss.detach())
        if ctx.distributed:
            loss_v = distributed.all_reduce_mean([loss_v], ctx)[0]  # the global batch's loss
        if not math.isfinite(loss_v):  # diverged: stop with the step, before a NaN checkpoint or policy exists
            raise DivergedError(f"training loss is {loss_v} at step {k + 1}", "lr", cfg.lr, "an lr that trains")
        acc[0] += loss_v
        acc[1] += 1
        if show_progress and hasattr(bar, "set_postfix"):
            bar.set_postfix(loss=f"{loss_v:.4f}", epoch=epoch)
        done = k + 1
        if (pos == spe - 1 or done == cfg.steps) and ctx.is_main:
            wall = wall0 + time.perf_counter() - t_start
            vl, vm = _validate(model, policy, val, loss_fn)
            el, em = _validate(ema, policy, val, loss_fn)
            for key, v in zip(HISTORY_KEYS, (epoch, done, acc[0] / max(acc[1], 1), vl, vm, el, em,
                                             sched.get_last_lr()[0], wall)):
                history[key].append(v)
            model.train()
        if pos == spe - 1 or done == cfg.steps:
            acc = [0.0, 0]
        out_of_time = max_wall_s is not None and time.perf_counter() - t_start > max_wall_s
        if ctx.distributed and max_wall_s is not None:
            out_of_time = distributed.any_rank(out_of_time, ctx)  # every rank stops at the same step
        if done % cfg.checkpoint_every == 0 or done == stop or out_of_time:
            save_ckpt(done, wall0 + time.perf_counter() - t_start)
        final_step = done
        if out_of_time:
            break
    if hasattr(bar, "close"):
        bar.close()
    wall = wall0 + time.perf_counter() - t_start
    if dev.type != "cpu":
        policy.cpu()
    if ema is not None:
        model.load_state_dict(ema.state_dict())  # the deployed policy is the EMA
    policy.eval()
    path = policy.save(workdir / "policy.pt") if ctx.is_main else workdir / "policy.pt"
    if ctx.distributed:  # rank 0's EMA weights and history on every rank
        history, weights = distributed.broadcast_object((history, model.state_dict()) if ctx.is_main else None, ctx)
        model.load_state_dict(weights)
    sps = (final_step - step) * B / (wall - wall0) if wall > wall0 else float("nan")  # this call's rate
    say(f"{cfg.arm}: step {final_step}/{cfg.steps}, wall {wall:.0f} s, {sps:.0f} samples/s; saved {path}")
    return TrainResult(policy=policy, history=history, policy_path=path, wall_s=wall, samples_per_s=sps,
                       step=final_step)


def train_cached(cfg: PolicyTrainConfig, data: dict | None = None, show_progress: bool = True,
                 refresh: bool = False) -> dict[str, Any]:
    """`train_policy` through the artifact cache (key: config, dataset fingerprint and the producing source).

    Returns the cached dict: history arrays, ``wall_s``, ``samples_per_s`` and ``policy_path`` (load it with
    `DiffusionPolicy.load`). An interrupted run resumes from its checkpoint in the cache's working folder.
    One process only: under torchrun use `train_policy` with a workdir (or the pusht-train command).
    """
    if distributed.current().distributed:  # the cache's lock would hold the other ranks outside the collectives
        raise RuntimeError("train_cached runs in one process; under torchrun call train_policy with a workdir "
                           "(or the pusht-train command)")
    data = load_demonstrations(cfg.dataset) if data is None else data
    key = {"config": json.loads(cfg.to_json()), "data": dataset_fingerprint(data)}

    def compute(work: Path) -> dict:
        r = train_policy(cfg, work, data=data, show_progress=show_progress)
        out = {k: np.asarray(v, dtype=float) for k, v in r.history.items()}
        out.update(wall_s=r.wall_s, samples_per_s=r.samples_per_s, policy_file="policy.pt")
        return out

    res = cached(f"pusht_policy/{cfg.arm}", key, compute, refresh=refresh)
    res["policy_path"] = str(Path(res["_dir"]) / res["policy_file"])
    return res
