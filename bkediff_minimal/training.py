"""One denoising training step and one learning-rate schedule, shared by every training loop of the library.

Every diffusion model here (the toy function models, the PushT policies, the WIP forecaster) trains the same way
(the paper's Algorithm 1, substitutions I and II): draw a step t uniform over the N training steps and a noise
draw eta ~ N(0, C) from the forward noise (`draw_steps_and_noise`), noise the clean sample to
x_t = sqrt(abar_t) x_0 + sqrt(1 - abar_t) eta (`diffusion.q_sample`), and regress the prediction of eta with the
arm's loss (`denoising_loss`); the gradient step is `optimizer_step` (with `adamw`). The learning rate follows
`cosine_schedule`: a linear warm-up, then half a cosine to 0 (diffusers' ``get_cosine_schedule_with_warmup``).

`train_denoiser` is the smallest such loop (AdamW, constant learning rate), used by the toy and resolution
experiments; `pusht.train.train_policy` and `conwip.forecasters` add their own bookkeeping (EMA, checkpoints,
validation, data parallel shards) around the same step.
"""
from __future__ import annotations

import math
from typing import Callable

import torch

from .diffusion.forward import q_sample
from .diffusion.schedule import NoiseSchedule
from .experiments.progress import progress
from .losses import loss_by_name
from .noise import GaussianNoise

Predictor = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]  # (x_t, t) -> eta_hat
LossFn = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]  # (eta_hat, eta) -> scalar loss


def cosine_schedule(total_steps: int, warmup_steps: int = 0) -> Callable[[int], float]:
    """The learning-rate multiplier at optimizer step k: k / warmup_steps during the warm-up, then
    0.5 (1 + cos(pi p)), p = (k - warmup) / (total - warmup), which reaches 0 at k = total_steps and stays there
    (diffusers' ``get_cosine_schedule_with_warmup`` with half a cosine). For `torch.optim.lr_scheduler.LambdaLR`."""
    warmup_steps, total_steps = int(warmup_steps), int(total_steps)

    def f(k: int) -> float:
        if k < warmup_steps:
            return k / max(1, warmup_steps)
        p = min(1.0, (k - warmup_steps) / max(1, total_steps - warmup_steps))
        return max(0.0, 0.5 * (1.0 + math.cos(math.pi * p)))

    return f


def cosine_lr(optimizer: torch.optim.Optimizer, total_steps: int,
              warmup_steps: int = 0) -> torch.optim.lr_scheduler.LambdaLR:
    """`cosine_schedule` as a scheduler of `optimizer` (step it once per optimizer step)."""
    return torch.optim.lr_scheduler.LambdaLR(optimizer, cosine_schedule(total_steps, warmup_steps))


def draw_steps_and_noise(batch_size: int, shape: tuple, noise: GaussianNoise, schedule: NoiseSchedule,
                         generator: torch.Generator | None = None,
                         dtype: torch.dtype = torch.float32) -> tuple[torch.Tensor, torch.Tensor]:
    """A training batch's random draws, in this order: steps t ~ U{0..N-1} of shape (B,), then eta ~ N(0, C) of
    shape `shape` (B, t_p, d), both from `generator` (on the CPU, so the draws do not depend on the device)."""
    t = torch.randint(0, schedule.num_train_timesteps, (int(batch_size),), generator=generator)
    eta = noise.sample(tuple(shape), generator=generator).to(dtype)
    return t, eta


def denoising_loss(predict: Predictor, x0: torch.Tensor, t: torch.Tensor, eta: torch.Tensor,
                   schedule: NoiseSchedule, loss_fn: LossFn) -> torch.Tensor:
    """One Monte Carlo estimate of the denoising loss: loss_fn(predict(x_t, t), eta) at
    x_t = sqrt(abar_t) x_0 + sqrt(1 - abar_t) eta. `predict` returns the prediction of eta (a conditioned
    network closes over its condition; a xi-parameterized one colors its output first)."""
    xt, eta = q_sample(x0, t, None, schedule, eta=eta)
    return loss_fn(predict(xt, t), eta)


def adamw(params, lr: float, weight_decay: float = 1e-2, betas: tuple[float, float] = (0.9, 0.999),
          eps: float = 1e-8) -> torch.optim.AdamW:
    """torch's AdamW (Loshchilov & Hutter 2019, decoupled weight decay) with its multi-tensor ("foreach") update.

    Why foreach: on the CPU torch otherwise loops over the parameter tensors in Python, one tensor at a time, and
    for the small networks here that loop is a tenth of a training step. The foreach update does the same
    arithmetic on every tensor, in the same order, in one call: the same parameters to the last bit (a test
    checks), only faster."""
    return torch.optim.AdamW(params, lr=lr, betas=betas, eps=eps, weight_decay=weight_decay, foreach=True)


def optimizer_step(loss: torch.Tensor, optimizer: torch.optim.Optimizer,
                   scheduler: torch.optim.lr_scheduler.LRScheduler | None = None,
                   max_grad_norm: float | None = None) -> None:
    """Back-propagate `loss` and take one step: zero the gradients, backward, clip the gradient norm of the
    optimizer's parameters to `max_grad_norm` (if given), step the optimizer, then the scheduler (if given)."""
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    if max_grad_norm is not None:
        params = [p for group in optimizer.param_groups for p in group["params"]]
        torch.nn.utils.clip_grad_norm_(params, max_grad_norm)
    optimizer.step()
    if scheduler is not None:
        scheduler.step()


def train_denoiser(model: torch.nn.Module, data: torch.Tensor, noise: GaussianNoise, schedule: NoiseSchedule,
                   loss: str = "mse", alpha: float | None = None, steps: int = 1000, batch_size: int = 64,
                   lr: float = 1e-3, weight_decay: float = 1e-6, cond: torch.Tensor | None = None,
                   seed: int = 0, progress_desc: str | None = None) -> list[float]:
    """The training loop of the paper's Algorithm 1: x_t = sqrt(abar_t) x_0 + sqrt(1-abar_t) eta, eta from `noise`
    (substitution I), t uniform over the N steps, epsilon regression with `loss` in {'mse', 'cm', 'mixed'}
    (substitution II; `alpha` for 'mixed'). AdamW, constant learning rate. Returns the per-step training losses.
    """
    if data.ndim != 3 or data.shape[1] != noise.t_p:
        raise ValueError(f"data must have shape (n, t_p={noise.t_p}, d), got {tuple(data.shape)}")
    if int(steps) != steps or steps < 1 or int(batch_size) != batch_size or batch_size < 1:
        raise ValueError(f"steps and batch_size must be integers >= 1, got {steps!r}, {batch_size!r}")
    loss_fn = loss_by_name(loss, noise, alpha)
    g = torch.Generator().manual_seed(int(seed))
    opt = adamw(model.parameters(), lr=lr, weight_decay=weight_decay)
    model.train()
    history = []
    B = int(batch_size)
    for _ in progress(range(int(steps)), desc=progress_desc or f"train ({loss}, {noise.name})"):
        idx = torch.randint(0, data.shape[0], (B,), generator=g)
        x0 = data[idx]
        t, eta = draw_steps_and_noise(B, x0.shape, noise, schedule, generator=g, dtype=x0.dtype)
        c = None if cond is None else cond[idx]
        value = denoising_loss(lambda xt, tt, c=c: model(xt, tt, c), x0, t, eta, schedule, loss_fn)
        optimizer_step(value, opt)
        history.append(value.item())
    model.eval()
    return history


def ema_decay(k: int, power: float = 0.75, max_value: float = 0.9999) -> float:
    """Diffusion Policy's EMAModel decay for the k-th update (k = 0, 1, ...): 0 at k = 0 (a copy), then
    1 - (1 + k)^-power, capped at max_value."""
    if k <= 0:
        return 0.0
    return min(1.0 - (1.0 + k) ** -power, max_value)


@torch.no_grad()
def ema_update(ema: torch.nn.Module, model: torch.nn.Module, decay: float) -> None:
    """ema <- decay * ema + (1 - decay) * model, parameter by parameter; buffers copied.

    One multi-tensor call for all parameters instead of a Python loop over them (the same two operations per
    tensor, so the same result to the last bit)."""
    pe = list(ema.parameters())
    torch._foreach_mul_(pe, decay)
    torch._foreach_add_(pe, [p.detach() for p in model.parameters()], alpha=1.0 - decay)
    for be, bm in zip(ema.buffers(), model.buffers()):
        be.copy_(bm)
