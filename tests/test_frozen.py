"""The frozen inference copy of a network (`nets.frozen`): the eager network's bits, and never stale weights."""
from __future__ import annotations

import copy
import warnings

import numpy as np
import pytest
import torch

from bkediff_minimal.nets import ConditionalUnet1D, FrozenInference
from bkediff_minimal.pusht.policy import DiffusionPolicy


def _net(seed=0):
    torch.manual_seed(seed)
    return ConditionalUnet1D(2, global_cond_dim=10, diffusion_step_embed_dim=16, down_dims=(16, 32),
                             kernel_size=5).eval()


def _inputs(B, seed=1):
    g = torch.Generator().manual_seed(seed)
    return (torch.randn(B, 16, 2, generator=g), torch.randint(0, 100, (B,), generator=g),
            torch.randn(B, 10, generator=g))


@torch.no_grad()
def test_frozen_outputs_are_the_eager_bits_at_every_batch_size():
    net = _net()
    frozen = FrozenInference(net)
    for B in (25, 7, 1, 40):  # traced once, at B = 25: the sizes are read from the inputs
        x = _inputs(B, seed=B)
        assert torch.equal(frozen(*x), net(*x))
    assert frozen._frozen is not None


def test_a_weight_update_retraces():
    net, x = _net(), _inputs(5)
    frozen = FrozenInference(net)
    with torch.no_grad():
        before = frozen(*x)
    opt = torch.optim.SGD(net.parameters(), lr=0.1)
    net.train()
    net(*x).square().mean().backward()
    opt.step()
    net.eval()
    with torch.no_grad():
        after = frozen(*x)
        assert not torch.equal(after, before)
        assert torch.equal(after, net(*x))
        net.load_state_dict(_net(seed=3).state_dict())  # load_state_dict copies in place: versions move too
        assert torch.equal(frozen(*x), net(*x))


def test_with_gradients_or_in_training_mode_the_eager_network_runs():
    net, x = _net(), _inputs(3)
    frozen = FrozenInference(net)
    out = frozen(*x)
    assert out.requires_grad and frozen._frozen is None
    net.train()
    with torch.no_grad():
        frozen(*x)
    assert frozen._frozen is None


def test_an_untraceable_network_runs_eagerly_with_a_warning():
    class Raises(torch.nn.Module):
        def forward(self, x):
            if torch.jit.is_tracing():
                raise RuntimeError("no tracing here")
            return x + 1
    frozen = FrozenInference(Raises().eval())
    with torch.no_grad(), pytest.warns(RuntimeWarning, match="could not be traced"):
        assert torch.equal(frozen(torch.ones(2)), torch.full((2,), 2.0))
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("error")  # the failure is remembered: no second trace, no second warning
        assert torch.equal(frozen(torch.ones(2)), torch.full((2,), 2.0))


def test_policy_sampling_through_the_frozen_copy_is_bitwise_the_eager_sampling():
    torch.manual_seed(0)
    pol = DiffusionPolicy(down_dims=(16, 32), diffusion_step_embed_dim=16, sampler="ddim", num_inference_steps=5,
                          ddim_eta=1.0)
    rng = np.random.default_rng(0)
    pol.fit_normalizers(rng.uniform(0, 512, (50, 5)), rng.uniform(0, 512, (50, 2)))
    obs = rng.uniform(50, 450, (6, 2, 5))
    frozen = pol.sample(obs, generator=torch.Generator().manual_seed(7))["chunk"]
    assert pol._frozen_model._frozen is not None
    eager = copy.deepcopy(pol)
    eager._frozen_model = lambda *a: eager.model(*a)
    assert np.array_equal(frozen, eager.sample(obs, generator=torch.Generator().manual_seed(7))["chunk"])
    twin = copy.deepcopy(pol)  # a copy traces its own weights
    assert twin._frozen_model._frozen is None and twin._frozen_model.net is twin.model
    assert np.array_equal(frozen, twin.sample(obs, generator=torch.Generator().manual_seed(7))["chunk"])


def test_inference_mode_traces_too_and_gives_the_same_bits():
    net, x = _net(), _inputs(4)
    frozen = FrozenInference(net)
    with torch.inference_mode():
        out = frozen(*x)
    assert frozen._frozen is not None
    with torch.no_grad():
        assert torch.equal(out, net(*x)) and torch.equal(frozen(*x), out)


@torch.no_grad()
def test_an_edit_through_data_that_no_version_counter_sees_still_reaches_the_frozen_graph():
    net, x = _net(), _inputs(5)
    frozen = FrozenInference(net)
    frozen(*x)
    for p in net.parameters():
        p.data.mul_(1.1)  # .data bypasses the version counter: the key cannot see this edit
    assert torch.equal(frozen(*x), net(*x))  # the frozen constants share the parameters' storage
