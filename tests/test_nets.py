"""ConditionalUnet1D and LSTMForecaster: shapes, parameter counts against a hand count, gradients, FiLM."""
import pytest
import torch

from bkediff_minimal.nets import ConditionalResidualBlock1D, ConditionalUnet1D, LSTMForecaster, count_parameters


def block_params(ci, co, cond, k):
    """Hand count of one ConditionalResidualBlock1D with FiLM scale+bias."""
    n = ci * co * k + co + 2 * co          # conv1 + GroupNorm(affine)
    n += co * co * k + co + 2 * co         # conv2 + GroupNorm
    n += cond * 2 * co + 2 * co            # FiLM linear: scale and bias per channel
    n += ci * co + co if ci != co else 0   # 1x1 residual conv
    return n


def unet_params(C, G, dsed, dims, k):
    """Hand count of the whole U-Net from the architecture description (Diffusion Policy)."""
    cond = dsed + G
    n = dsed * 4 * dsed + 4 * dsed + 4 * dsed * dsed + dsed  # step MLP
    all_dims = (C,) + tuple(dims)
    levels = list(zip(all_dims[:-1], all_dims[1:]))
    for i, (ci, co) in enumerate(levels):
        n += block_params(ci, co, cond, k) + block_params(co, co, cond, k)
        if i < len(levels) - 1:
            n += co * co * 3 + co  # stride-2 conv
    n += 2 * block_params(dims[-1], dims[-1], cond, k)
    for ci, co in reversed(levels[1:]):
        n += block_params(2 * co, ci, cond, k) + block_params(ci, ci, cond, k) + ci * ci * 4 + ci  # + transposed conv
    d0 = dims[0]
    n += d0 * d0 * k + d0 + 2 * d0 + d0 * C + C  # final Conv1dBlock + 1x1 conv
    return n


def test_block_parameter_count_matches_hand_count():
    assert count_parameters(ConditionalResidualBlock1D(8, 16, 12, 5)) == block_params(8, 16, 12, 5)
    assert count_parameters(ConditionalResidualBlock1D(16, 16, 12, 3)) == block_params(16, 16, 12, 3)


@pytest.mark.parametrize("dims,dsed", [((16, 32), 16), ((32, 64, 128), 32)])
def test_unet_parameter_count_formula(dims, dsed):
    m = ConditionalUnet1D(2, 10, dsed, dims, kernel_size=5)
    assert count_parameters(m) == unet_params(2, 10, dsed, dims, 5)


def test_diffusion_policy_default_size():
    # DP's PushT state config: down_dims (256, 512, 1024), kernel 5, input 2, global cond 2 x 5 obs = 10.
    # The formula (checked against the module above on small configs) gives ~6.5e7 parameters.
    n = unet_params(2, 10, 256, (256, 512, 1024), 5)
    assert 6.4e7 < n < 6.6e7


def test_shapes_and_bad_input():
    m = ConditionalUnet1D(2, 10, 16, (16, 32, 64))
    x = torch.randn(3, 16, 2)
    out = m(x, torch.randint(0, 100, (3,)), torch.randn(3, 10))
    assert out.shape == (3, 16, 2)
    assert m(x, torch.tensor(5), torch.randn(3, 10)).shape == (3, 16, 2)  # scalar step broadcast
    with pytest.raises(ValueError, match="global_cond"):
        m(x, torch.zeros(3, dtype=torch.long))
    with pytest.raises(ValueError, match="divisible"):
        m(torch.randn(3, 10, 2), torch.zeros(3, dtype=torch.long), torch.randn(3, 10))
    with pytest.raises(ValueError, match="input_dim"):
        m(torch.randn(3, 16, 3), torch.zeros(3, dtype=torch.long), torch.randn(3, 10))
    u = ConditionalUnet1D(2, 0, 16, (16, 32))
    assert u(x, torch.zeros(3, dtype=torch.long)).shape == (3, 16, 2)


def test_gradients_flow_to_every_parameter():
    torch.manual_seed(0)
    m = ConditionalUnet1D(2, 4, 16, (16, 32))
    out = m(torch.randn(4, 8, 2), torch.randint(0, 100, (4,)), torch.randn(4, 4))
    out.pow(2).sum().backward()
    for name, p in m.named_parameters():
        assert p.grad is not None and torch.isfinite(p.grad).all(), name
        assert p.grad.abs().sum() > 0, name


def test_film_conditions_the_output():
    torch.manual_seed(0)
    m = ConditionalUnet1D(2, 4, 16, (16, 32)).eval()
    x, t = torch.randn(2, 8, 2), torch.tensor([10, 10])
    c = torch.randn(2, 4)
    a, b = m(x, t, c), m(x, t, c + 1.0)
    assert (a - b).abs().max() > 1e-3  # the global condition changes the output
    assert (m(x, torch.tensor([50, 50]), c) - a).abs().max() > 1e-3  # so does the step
    # ... and only through FiLM: zeroing the FiLM layers removes the dependence on cond and step
    for mod in m.modules():
        if isinstance(mod, ConditionalResidualBlock1D):
            torch.nn.init.zeros_(mod.film[1].weight), torch.nn.init.zeros_(mod.film[1].bias)
    assert torch.allclose(m(x, t, c), m(x, torch.tensor([70, 3]), c - 2.0))


def test_float_steps_are_smooth():
    m = ConditionalUnet1D(2, 0, 16, (16, 32)).eval()
    x = torch.randn(1, 8, 2)
    a, b = m(x, torch.tensor([10.0])), m(x, torch.tensor([10.001]))
    assert (a - b).abs().max() < 1e-2


def test_lstm_forecaster():
    f = LSTMForecaster(6, hidden=32, horizon=16)
    past = torch.randn(5, 8, 6, requires_grad=True)
    y = f(past)
    assert y.shape == (5, 16, 6)
    y.sum().backward()
    assert past.grad.abs().sum() > 0
    assert LSTMForecaster(6, 8, 4, output_dim=2)(torch.randn(2, 8, 6)).shape == (2, 4, 2)
    with pytest.raises(ValueError, match="input_dim"):
        f(torch.randn(5, 8, 5))
    with pytest.raises(ValueError, match="hidden"):
        LSTMForecaster(6, 0)
