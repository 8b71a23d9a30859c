"""WIP forecasters on the same windows: the paper's InfDiff forecaster and an LSTM baseline.

*InfDiff* (the paper's "Experiment 1"): Diffusion Policy's ``ConditionalUnet1D`` denoises the z-scored future
(horizon 16, 6 stations) conditioned on the flattened z-scored past window (8 x 6 = 48 numbers). Forward noise is
Matérn-3/2 colored over the horizon, ``ColoredNoise(16, length_scale=0.25, variance=2.0)`` on t_i = i/15
(substitution I); the loss is the Cameron-Martin loss ||L^{-1}(eta_theta - eta)||^2 / (t_p d) (substitution II);
samples come from DDIM with eta = 1 and the same colored reverse noise (substitution III) or from full DDPM.
The point forecast is the mean of the sample paths; the paths themselves give event probabilities (sampling and
metrics: `conwip.forecast_eval`). For comparison the same network is also trained on the same colored noise with
plain MSE.

*LSTM* (the paper's "LSTM+CONWIP" forecaster): ``LSTMForecaster`` maps the past window to the whole 16-step
forecast at once, trained with MSE on the same z-scored windows.

Both train with AdamW on random mini-batches of the training windows (the library's shared step and cosine schedule,
`training.optimizer_step` / `training.cosine_lr`; the diffusion loss is `training.denoising_loss`), keep the weights
of the best validation loss (the CM loss for InfDiff, as the paper's "best validation Cameron-Martin loss"; MSE for
the LSTM), run on one thread (with two cores shared by other jobs, two threads were ~10x slower here), and
checkpoint so an interrupted run resumes.

Under ``torchrun`` (or in a joined process group) the same loop trains data parallel (`experiments.distributed`):
every rank draws the same global batch of windows, steps and noise and keeps its shard of the rows, PyTorch's
`DistributedDataParallel` averages the gradients, and rank 0 writes the checkpoints; N ranks take the steps one
process with the same batch takes.
"""
from __future__ import annotations

import copy
import time
from pathlib import Path

import numpy as np
import torch

from ..diffusion import NoiseSchedule, q_sample
from ..experiments import distributed
from ..experiments.artifacts import Checkpointer, cached, load_state_dict, save_state_dict
from ..experiments.progress import progress
from ..losses import cameron_martin_loss, mse_loss
from ..nets import ConditionalUnet1D, LSTMForecaster
from ..noise import ColoredNoise, NoiseSpec, noise_law
from ..training import adamw, cosine_lr, denoising_loss, draw_steps_and_noise, optimizer_step
from .configs import ForecastConfig
from .datasets import WindowSplits, simulate_splits


# ------------------------------------------------------------------------------------------- builders
def forecast_noise(cfg: ForecastConfig) -> ColoredNoise:
    """The forecaster's noise: Matérn-3/2 over the horizon grid t_i = i/(H-1), by default l = 0.25, sigma^2 = 2
    (docs/DESIGN.md, "Mathematical conventions")."""
    return noise_law(NoiseSpec("colored", cfg.horizon, length_scale=cfg.length_scale, variance=cfg.variance))


class WhiteOutput(torch.nn.Module):
    """The xi-parameterization: the network predicts the white draw xi and eta_hat = L xi_hat (a fixed linear
    output layer). With eta = L xi the Cameron-Martin loss of eta_hat is the plain MSE on xi: the same minimiser as
    the eta-parameterization, but a well-conditioned output space (the PushT arm ``colored-cm-xi``)."""

    def __init__(self, net: torch.nn.Module, noise: ColoredNoise):
        super().__init__()
        self.net, self.noise = net, noise

    def forward(self, x, t, cond=None):
        return self.noise.color(self.net(x, t, cond))


#: the diffusion arms, name -> (loss, prediction); "cm" is the paper's literal InfDiff
ARMS = {"cm": ("cm", "eta"), "cm-xi": ("cm", "xi"), "mse": ("mse", "eta")}
ARM_FILES = {"cm": "infdiff.pt", "cm-xi": "infdiff_xi.pt", "mse": "infdiff_mse.pt"}
ARM_KEYS = {"cm": "infdiff", "cm-xi": "infdiff_xi", "mse": "infdiff_mse"}  #: result keys (``<key>_info``, train_s)


def arm_lr(cfg: ForecastConfig, arm: str) -> float:
    """The learning rate of a diffusion arm (``cfg.lr`` for the paper's CM arm, ``lr_xi``, ``lr_mse``)."""
    return {"cm": cfg.lr, "cm-xi": cfg.lr_xi, "mse": cfg.lr_mse}[arm]


def make_infdiff(cfg: ForecastConfig, n_stations: int = 6, prediction: str = "eta") -> torch.nn.Module:
    """The InfDiff U-Net; ``prediction='xi'`` wraps it in `WhiteOutput` (eta_hat = L xi_hat)."""
    if prediction not in ("eta", "xi"):
        raise ValueError(f"prediction={prediction!r}; expected 'eta' or 'xi'")
    net = ConditionalUnet1D(n_stations, cfg.past * n_stations, diffusion_step_embed_dim=cfg.step_embed_dim,
                            down_dims=cfg.down_dims, kernel_size=cfg.kernel_size)
    return WhiteOutput(net, forecast_noise(cfg)) if prediction == "xi" else net


def make_lstm(cfg: ForecastConfig, n_stations: int = 6) -> LSTMForecaster:
    return LSTMForecaster(n_stations, hidden=cfg.lstm_hidden, horizon=cfg.horizon, num_layers=cfg.lstm_layers)


def make_splits(cfg: ForecastConfig):
    """One simulated run of the line of `cfg`, split into training, validation and test windows: (splits, trace)
    (`datasets.simulate_splits`)."""
    return simulate_splits(cfg.line_config(), cfg.n_steps, cfg.seed, cfg.past, cfg.horizon,
                           eval_stride=cfg.eval_stride)


def _tensors(splits: WindowSplits, part: str):
    w = getattr(splits, part)
    past = torch.tensor(splits.normalize(w.past), dtype=torch.float32)
    fut = torch.tensor(splits.normalize(w.future), dtype=torch.float32)
    return past, fut


# ------------------------------------------------------------------------------------------- training
def _train(model, loss_fn, val_fn, train_past, train_fut, steps, batch, lr, val_every, seed, workdir, desc,
           ctx: distributed.DistContext | None = None):
    """AdamW + cosine decay; keeps the best validation state; resumes from ``workdir/ckpt.pt``.

    ``loss_fn(net, past, fut, gen, rows)`` gets the global batch and the rows of this rank (`distributed.shard`);
    the validation runs on every rank (the replicas are equal), the checkpoint is written by rank 0."""
    ctx = distributed.current() if ctx is None else ctx
    rows = distributed.shard(batch, ctx.rank, ctx.world_size)
    torch.manual_seed(seed)
    opt = adamw(model.parameters(), lr=lr, weight_decay=1e-6)
    sched = cosine_lr(opt, steps)  # half a cosine from lr to 0 over the run, no warm-up
    ck = Checkpointer(workdir, f"{desc}_ckpt.pt") if workdir is not None else None
    start, hist = 0, {"step": [], "train": [], "val": []}
    best, best_state = float("inf"), None
    if ck is not None:
        start, st = distributed.load_checkpoint(ck, ctx)  # read on rank 0, sent to every rank
        if st is not None:
            model.load_state_dict(st["model"]), opt.load_state_dict(st["opt"]), sched.load_state_dict(st["sched"])
            hist = {k: list(v) for k, v in st["hist"].items()}
            best, best_state = float(st["best"]), st["best_state"]
    gen = torch.Generator().manual_seed(seed + start)
    n = len(train_past)
    running = []
    net = distributed.wrap(model, ctx)  # DDP for several ranks (averages the gradients); the model for one
    for step in (progress(range(start, steps), desc=desc) if ctx.is_main else range(start, steps)):
        model.train()
        idx = torch.randint(0, n, (batch,), generator=gen)  # the global batch (drawn alike on every rank)
        loss = loss_fn(net, train_past[idx], train_fut[idx], gen, rows)
        optimizer_step(loss, opt, sched, max_grad_norm=1.0)
        running.append(distributed.all_reduce_mean([loss.item()], ctx)[0] if ctx.distributed else loss.item())
        if (step + 1) % val_every == 0 or step + 1 == steps:
            model.eval()
            v = float(val_fn(model))
            hist["step"].append(step + 1), hist["train"].append(float(np.mean(running))), hist["val"].append(v)
            running = []
            if v < best:
                best, best_state = v, copy.deepcopy(model.state_dict())
            if ck is not None and ctx.is_main:
                ck.save(step + 1, model=model, opt=opt, sched=sched, hist=hist, best=best, best_state=best_state)
    if best_state is not None:
        model.load_state_dict(best_state)
    return {"history": hist, "best_val": best}


def diffusion_loss(model, past, fut, noise, schedule, gen, loss="cm", rows: slice | None = None):
    """One Monte Carlo estimate of the denoising loss: t ~ U{0..N-1}, eta ~ N(0, C), x_t = q_sample(x_0, t).

    t and eta are drawn (on the CPU) for the whole batch; `rows` keeps a rank's shard of it (data parallel)."""
    t, eta = draw_steps_and_noise(len(past), fut.shape, noise, schedule, generator=gen, dtype=fut.dtype)
    if rows is not None:
        past, fut, t, eta = past[rows], fut[rows], t[rows], eta[rows]
    t, eta = t.to(fut.device), eta.to(fut.device)
    loss_fn = (lambda e_hat, e: cameron_martin_loss(e_hat, e, noise)) if loss == "cm" else mse_loss
    return denoising_loss(lambda x_t, tt: model(x_t, tt, past.flatten(1)), fut, t, eta, schedule, loss_fn)


def train_infdiff(cfg: ForecastConfig, splits: WindowSplits, workdir=None, loss: str = "cm", device=None,
                  prediction: str = "eta", lr: float | None = None):
    """Train the InfDiff forecaster; returns (model, info) with the validation-loss history.

    ``loss='cm'`` is the paper's Cameron-Martin loss; ``'mse'`` trains the same network on the same colored noise
    with plain MSE (the arm most function-space diffusion work uses), for comparison. Validation uses the training
    loss; the CM loss on the validation draw is recorded for both (``history['val_cm']``). `device` as in
    `distributed.setup` (None: the CPU, or the local GPU of an NCCL group); the model comes back on the CPU.
    ``prediction='xi'``: the network predicts the white draw (`WhiteOutput`); `lr` overrides ``cfg.lr``.
    """
    if loss not in ("cm", "mse"):
        raise ValueError(f"loss={loss!r}; expected 'cm' or 'mse'")
    ctx = distributed.setup(device)
    torch.set_num_threads(1)
    noise, schedule = forecast_noise(cfg), NoiseSchedule(cfg.diffusion_steps)
    torch.manual_seed(cfg.train_seed)  # the initial weights: the same for every arm and run, whatever ran before
    model = make_infdiff(cfg, splits.train.past.shape[-1], prediction=prediction)
    tp, tf = _tensors(splits, "train")
    vp, vf = _tensors(splits, "val")
    g = torch.Generator().manual_seed(12345)  # a fixed validation draw of (window, t, eta)
    vi = torch.randperm(len(vp), generator=g)[: cfg.n_val]
    vp, vf = vp[vi], vf[vi]
    vt = torch.randint(0, schedule.num_train_timesteps, (len(vp),), generator=g)
    vx, veta = q_sample(vf, vt, noise, schedule, generator=g)
    if ctx.device.type != "cpu":
        model, tp, tf, vp, vt, vx, veta = (x.to(ctx.device) for x in (model, tp, tf, vp, vt, vx, veta))

    val_cm = []

    @torch.no_grad()
    def val_fn(m):
        e = m(vx, vt, vp.flatten(1))
        val_cm.append(float(cameron_martin_loss(e, veta, noise)))
        return val_cm[-1] if loss == "cm" else float(mse_loss(e, veta))

    desc = ("infdiff" if loss == "cm" else "infdiff_mse") + ("_xi" if prediction == "xi" else "")
    info = _train(model, lambda m, p, f, gen, rows: diffusion_loss(m, p, f, noise, schedule, gen, loss, rows), val_fn,
                  tp, tf, cfg.train_steps, cfg.batch_size, cfg.lr if lr is None else lr, cfg.val_every,
                  cfg.train_seed, workdir, desc, ctx)
    info["history"]["val_cm"] = val_cm[-len(info["history"]["val"]):]
    model.cpu().eval()
    return model, info


def train_lstm(cfg: ForecastConfig, splits: WindowSplits, workdir=None, device=None):
    """Train the LSTM baseline with MSE on the same z-scored windows; returns (model, info) (data parallel and
    `device` as in `train_infdiff`)."""
    ctx = distributed.setup(device)
    torch.set_num_threads(1)
    torch.manual_seed(cfg.train_seed)
    model = make_lstm(cfg, splits.train.past.shape[-1])
    tp, tf = _tensors(splits, "train")
    vp, vf = _tensors(splits, "val")
    if ctx.device.type != "cpu":
        model, tp, tf, vp, vf = (x.to(ctx.device) for x in (model, tp, tf, vp, vf))

    @torch.no_grad()
    def val_fn(m):
        return mse_loss(m(vp), vf)

    info = _train(model, lambda m, p, f, gen, rows: mse_loss(m(p[rows]), f[rows]), val_fn, tp, tf, cfg.lstm_steps,
                  cfg.batch_size, cfg.lstm_lr, cfg.val_every, cfg.train_seed, workdir, "lstm", ctx)
    model.cpu().eval()
    return model, info


def train_forecasters(cfg: ForecastConfig, refresh: bool = False) -> dict:
    """Train both forecasters on the same windows (cached: weights in ``result['_dir']``, histories, timings).

    One process only: under torchrun call `train_lstm` / `train_infdiff` with a workdir."""
    if distributed.current().distributed:  # the cache's lock would hold the other ranks outside the collectives
        raise RuntimeError("train_forecasters runs in one process; under torchrun call train_lstm / train_infdiff "
                           "with a workdir")

    def compute(work: Path) -> dict:
        splits, _ = make_splits(cfg)
        t0 = time.perf_counter()
        lstm, lstm_info = train_lstm(cfg, splits, work)
        train_s = {"lstm": time.perf_counter() - t0}
        save_state_dict(lstm, work / "lstm.pt")
        out = {"lstm_info": lstm_info}
        for arm, (loss, prediction) in ARMS.items():
            t0 = time.perf_counter()
            model, info = train_infdiff(cfg, splits, work, loss=loss, prediction=prediction, lr=arm_lr(cfg, arm))
            train_s[ARM_KEYS[arm]] = time.perf_counter() - t0
            save_state_dict(model, work / ARM_FILES[arm])
            out[f"{ARM_KEYS[arm]}_info"] = info
        return {**out, "train_s": train_s}

    return cached("conwip_forecasters", cfg, compute, refresh=refresh)


def load_forecasters(cfg: ForecastConfig, result: dict | None = None, arm: str = "cm"):
    """The trained (InfDiff, LSTM) networks of `train_forecasters(cfg)` (training them if not cached).

    ``arm='cm'``: the paper's InfDiff (colored noise + CM loss, the network predicts eta); ``'cm-xi'``: the same
    loss with the network predicting the white draw (eta_hat = L xi_hat); ``'mse'``: colored noise + MSE.
    """
    if arm not in ARMS:
        raise ValueError(f"arm={arm!r}; expected one of {sorted(ARMS)}")
    result = train_forecasters(cfg) if result is None else result
    d = Path(result["_dir"])
    diff = load_state_dict(make_infdiff(cfg, prediction=ARMS[arm][1]), d / ARM_FILES[arm]).eval()
    lstm = load_state_dict(make_lstm(cfg), d / "lstm.pt").eval()
    return diff, lstm
