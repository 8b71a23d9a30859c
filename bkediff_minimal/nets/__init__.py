"""Denoising and forecasting networks: Diffusion Policy's ConditionalUnet1D, an LSTM baseline, and their frozen
inference copies (`frozen`)."""
from .conditional_unet1d import ConditionalResidualBlock1D, ConditionalUnet1D, SinusoidalPosEmb, count_parameters
from .frozen import FrozenInference
from .lstm import LSTMForecaster

__all__ = ["ConditionalUnet1D", "ConditionalResidualBlock1D", "SinusoidalPosEmb", "count_parameters",
           "LSTMForecaster", "FrozenInference"]
