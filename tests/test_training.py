"""The shared training step (`bkediff_minimal.training`): the cosine schedule, the denoising loss and one step."""
import math

import pytest
import torch

from bkediff_minimal.diffusion import NoiseSchedule, q_sample
from bkediff_minimal.losses import cameron_martin_loss, mse_loss
from bkediff_minimal.nets import ConditionalUnet1D
from bkediff_minimal.noise import ColoredNoise, WhiteNoise
from bkediff_minimal.training import (
    adamw,
    cosine_lr,
    cosine_schedule,
    denoising_loss,
    draw_steps_and_noise,
    optimizer_step,
    train_denoiser,
)


def test_cosine_schedule_closed_forms():
    f = cosine_schedule(110, 10)
    assert f(0) == 0 and f(5) == 0.5 and f(10) == 1.0 and abs(f(60) - 0.5) < 1e-12 and abs(f(110)) < 1e-12
    assert f(200) == 0.0  # stays at 0 after the last step
    g = cosine_schedule(100)  # no warm-up: 0.5 (1 + cos(pi k / N))
    for k in (0, 1, 37, 99, 100):
        assert g(k) == pytest.approx(0.5 * (1 + math.cos(math.pi * k / 100)), abs=1e-15)
    opt = torch.optim.SGD([torch.nn.Parameter(torch.zeros(1))], lr=2.0)
    sched = cosine_lr(opt, 4, 2)
    lrs = []
    for _ in range(4):
        lrs.append(opt.param_groups[0]["lr"])
        opt.step()
        sched.step()
    assert lrs == pytest.approx([0.0, 1.0, 2.0, 1.0])


def test_draws_and_denoising_loss_match_the_forward_marginal():
    noise, sch = ColoredNoise(8), NoiseSchedule()
    g1, g2 = torch.Generator().manual_seed(3), torch.Generator().manual_seed(3)
    t, eta = draw_steps_and_noise(5, (5, 8, 2), noise, sch, generator=g1)
    t_ref = torch.randint(0, sch.num_train_timesteps, (5,), generator=g2)
    eta_ref = noise.sample((5, 8, 2), generator=g2).to(torch.float32)
    assert torch.equal(t, t_ref) and torch.equal(eta, eta_ref)
    x0 = torch.randn(5, 8, 2, generator=g1)
    pred = lambda xt, tt: 0.5 * xt  # any predictor of eta
    xt, _ = q_sample(x0, t, noise, sch, eta=eta)
    assert torch.equal(denoising_loss(pred, x0, t, eta, sch, mse_loss), mse_loss(0.5 * xt, eta))
    cm = lambda a, b: cameron_martin_loss(a, b, noise)
    assert torch.equal(denoising_loss(pred, x0, t, eta, sch, cm), cameron_martin_loss(0.5 * xt, eta, noise))


def test_optimizer_step_clips_and_steps_the_scheduler():
    w = torch.nn.Parameter(torch.tensor([3.0, 4.0]))
    opt = torch.optim.SGD([w], lr=1.0)
    sched = cosine_lr(opt, 2)
    optimizer_step((w * torch.tensor([30.0, 40.0])).sum(), opt, sched, max_grad_norm=1.0)  # grad (30, 40), norm 50
    assert torch.allclose(w.detach(), torch.tensor([3.0 - 0.6, 4.0 - 0.8]))
    assert opt.param_groups[0]["lr"] == pytest.approx(0.5)


def test_train_denoiser_is_the_documented_loop():
    """Two runs with one seed agree bit for bit, and the first step's loss is the loss of the first batch drawn
    as documented (batch indices, then steps, then noise, from one generator)."""
    torch.manual_seed(0)
    data = torch.randn(16, 8, 1)
    noise, sch = WhiteNoise(8), NoiseSchedule()
    nets = []
    for _ in range(2):
        torch.manual_seed(1)
        nets.append(ConditionalUnet1D(1, 0, diffusion_step_embed_dim=8, down_dims=(8, 16)))
    ref = ConditionalUnet1D(1, 0, diffusion_step_embed_dim=8, down_dims=(8, 16))
    ref.load_state_dict(nets[0].state_dict())
    h0 = train_denoiser(nets[0], data, noise, sch, steps=3, batch_size=4, seed=5)
    h1 = train_denoiser(nets[1], data, noise, sch, steps=3, batch_size=4, seed=5)
    assert h0 == h1 and len(h0) == 3
    g = torch.Generator().manual_seed(5)
    idx = torch.randint(0, 16, (4,), generator=g)
    t = torch.randint(0, sch.num_train_timesteps, (4,), generator=g)
    xt, eta = q_sample(data[idx], t, noise, sch, generator=g)
    ref.train()
    assert mse_loss(ref(xt, t, None), eta).item() == h0[0]


def test_adamw_and_ema_are_the_per_tensor_loops_to_the_last_bit():
    """The multi-tensor AdamW (`training.adamw`) and EMA update (`pusht.train.ema_update`) against torch's
    per-tensor AdamW and the plain loop: the same parameters, bit for bit, after steps with a warm EMA."""
    import copy

    from bkediff_minimal.pusht.train import ema_decay, ema_update

    torch.manual_seed(0)
    net0 = ConditionalUnet1D(2, global_cond_dim=10, diffusion_step_embed_dim=16, down_dims=(16, 32))
    runs = {}
    for name in ("foreach", "loop"):
        net, ema = copy.deepcopy(net0), copy.deepcopy(net0).requires_grad_(False)
        opt = adamw(net.parameters(), lr=1e-3, weight_decay=1e-6, betas=(0.95, 0.999)) if name == "foreach" else \
            torch.optim.AdamW(net.parameters(), lr=1e-3, weight_decay=1e-6, betas=(0.95, 0.999), foreach=False)
        g = torch.Generator().manual_seed(1)
        for k in range(6):
            x, c = torch.randn(8, 16, 2, generator=g), torch.randn(8, 10, generator=g)
            t = torch.randint(0, 100, (8,), generator=g)
            optimizer_step(mse_loss(net(x, t, c), x), opt)
            if name == "foreach":
                ema_update(ema, net, ema_decay(k))
            else:
                with torch.no_grad():
                    for pe, pm in zip(ema.parameters(), net.parameters()):
                        pe.mul_(ema_decay(k)).add_(pm, alpha=1.0 - ema_decay(k))
        runs[name] = [torch.cat([p.detach().flatten() for p in m.parameters()]) for m in (net, ema)]
    assert opt.param_groups[0]["foreach"] is False
    for a, b in zip(runs["foreach"], runs["loop"]):
        assert torch.equal(a, b)
